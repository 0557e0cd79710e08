//! Binary payloads (little and big endian): fixed-stride vertex records decoded in 1 MiB chunks with the
//! precomputed plan, records with lists read one by one, other elements skipped; truncation is an error
//! naming the element and record.

use std::io::{self, BufRead, Read};

use super::*;
use crate::error::Error;
use crate::Result;

pub(super) fn truncated(name: &str, element: &str, index: u64, count: u64) -> Error {
    format_error(name, format!("truncated: the file ends inside {element} {index} of {count}"))
}

/// Fill `buf` as far as the reader goes; returns the number of bytes read (less than `buf.len()` only at EOF).
pub(super) fn read_up_to<R: Read>(r: &mut R, buf: &mut [u8]) -> io::Result<usize> {
    let mut filled = 0;
    while filled < buf.len() {
        match r.read(&mut buf[filled..]) {
            Ok(0) => break,
            Ok(n) => filled += n,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(filled)
}

/// Decode a float scalar (`F32` or `F64`, the only types mapped to slots) at the start of `bytes`.
pub(super) fn decode_float(bytes: &[u8], ty: Scalar, big_endian: bool) -> f64 {
    match ty {
        Scalar::F64 => {
            let mut b = [0u8; 8];
            b.copy_from_slice(&bytes[..8]);
            if big_endian {
                f64::from_be_bytes(b)
            } else {
                f64::from_le_bytes(b)
            }
        }
        _ => {
            let mut b = [0u8; 4];
            b.copy_from_slice(&bytes[..4]);
            f64::from(if big_endian { f32::from_be_bytes(b) } else { f32::from_le_bytes(b) })
        }
    }
}

/// Decode an integer list count; `None` if negative.
pub(super) fn decode_count(bytes: &[u8], ty: Scalar, big_endian: bool) -> Option<u64> {
    let mut b = [0u8; 4];
    let n = ty.size();
    if big_endian {
        b[4 - n..].copy_from_slice(&bytes[..n]);
    } else {
        b[..n].copy_from_slice(&bytes[..n]);
    }
    let unsigned = if big_endian { u32::from_be_bytes(b) } else { u32::from_le_bytes(b) };
    let signed = match ty {
        Scalar::I8 => i64::from(unsigned as u8 as i8),
        Scalar::I16 => i64::from(unsigned as u16 as i16),
        Scalar::I32 => i64::from(unsigned as i32),
        _ => i64::from(unsigned),
    };
    u64::try_from(signed).ok()
}

/// Read one record with list properties (variable size), storing float slots into `values`.
pub(super) fn read_variable_record<R: BufRead>(
    r: &mut R,
    props: &[(Option<usize>, PropType)],
    big_endian: bool,
    values: &mut [f64],
) -> std::result::Result<(), RecordError> {
    let mut scalar = [0u8; 8];
    for &(slot, ty) in props {
        match ty {
            PropType::Scalar(s) => {
                r.read_exact(&mut scalar[..s.size()])?;
                if let Some(slot) = slot {
                    values[slot] = decode_float(&scalar, s, big_endian);
                }
            }
            PropType::List { count, item } => {
                r.read_exact(&mut scalar[..count.size()])?;
                let n = decode_count(&scalar, count, big_endian).ok_or(RecordError::NegativeCount)?;
                let bytes = n * item.size() as u64;
                if io::copy(&mut r.by_ref().take(bytes), &mut io::sink())? < bytes {
                    return Err(RecordError::Io(io::ErrorKind::UnexpectedEof.into()));
                }
            }
        }
    }
    Ok(())
}

pub(super) enum RecordError {
    Io(io::Error),
    NegativeCount,
}

impl From<io::Error> for RecordError {
    fn from(e: io::Error) -> Self {
        Self::Io(e)
    }
}

pub(super) fn record_error(e: RecordError, name: &str, element: &str, index: u64, count: u64) -> Error {
    match e {
        RecordError::Io(e) if e.kind() == io::ErrorKind::UnexpectedEof => truncated(name, element, index, count),
        RecordError::Io(e) => read_error(name, e),
        RecordError::NegativeCount => format_error(name, format!("{element} {index}: a list has a negative length")),
    }
}

pub(super) fn skip_binary_element<R: BufRead>(
    r: &mut R,
    element: &ElementDef,
    big_endian: bool,
    name: &str,
) -> Result<()> {
    match element.fixed_stride() {
        Some(stride) => {
            let bytes = element
                .count
                .checked_mul(stride as u64)
                .ok_or_else(|| format_error(name, format!("element '{}' has an impossible size", element.name)))?;
            let skipped = io::copy(&mut r.by_ref().take(bytes), &mut io::sink()).map_err(|e| read_error(name, e))?;
            if skipped < bytes {
                return Err(truncated(name, &element.name, skipped / stride.max(1) as u64, element.count));
            }
        }
        None => {
            let props: Vec<_> = element.props.iter().map(|p| (None, p.ty)).collect();
            for index in 0..element.count {
                read_variable_record(r, &props, big_endian, &mut [])
                    .map_err(|e| record_error(e, name, &element.name, index, element.count))?;
            }
        }
    }
    Ok(())
}

pub(super) fn read_binary_vertices<R: BufRead>(
    r: &mut R,
    layout: &VertexLayout,
    count: usize,
    big_endian: bool,
    builder: &mut Builder,
) -> Result<()> {
    let name = builder.name;
    let mut values = vec![0f64; layout.num_slots()];
    let strides: Option<Vec<usize>> =
        layout.props.iter().map(|&(_, ty)| if let PropType::Scalar(s) = ty { Some(s.size()) } else { None }).collect();
    let Some(strides) = strides else {
        for i in 0..count {
            read_variable_record(r, &layout.props, big_endian, &mut values)
                .map_err(|e| record_error(e, name, "vertex", i as u64, count as u64))?;
            builder.push(i, &values)?;
        }
        return Ok(());
    };
    // Fixed-stride records: decode with a precomputed (offset, type, slot) plan, in chunks.
    let stride: usize = strides.iter().sum();
    let mut plan = Vec::new();
    let mut offset = 0;
    for (&(slot, ty), size) in layout.props.iter().zip(&strides) {
        if let (Some(slot), PropType::Scalar(s)) = (slot, ty) {
            plan.push((offset, s, slot));
        }
        offset += size;
    }
    let chunk_records = (IO_BUFFER_BYTES / stride).max(1);
    let mut buf = vec![0u8; chunk_records.min(count) * stride];
    let mut done = 0;
    while done < count {
        let n = chunk_records.min(count - done);
        let chunk = &mut buf[..n * stride];
        let got = read_up_to(r, chunk).map_err(|e| read_error(name, e))?;
        if got < chunk.len() {
            return Err(truncated(name, "vertex", (done + got / stride) as u64, count as u64));
        }
        for (j, record) in chunk.chunks_exact(stride).enumerate() {
            for &(offset, ty, slot) in &plan {
                values[slot] = decode_float(&record[offset..], ty, big_endian);
            }
            builder.push(done + j, &values)?;
        }
        done += n;
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------------------------
// ASCII payload
// ---------------------------------------------------------------------------------------------------------------
