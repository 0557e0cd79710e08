//! Gaussian maps as PLY files in the layout of the reference 3DGS code (`save_ply` / `load_ply` in
//! graphdeco-inria/gaussian-splatting `scene/gaussian_model.py`), which every 3DGS viewer reads.
//!
//! # Layout
//! `binary_little_endian 1.0`, one `element vertex N` with `float` properties in this order:
//! `x y z nx ny nz f_dc_0 f_dc_1 f_dc_2 f_rest_0 … f_rest_{3(K−1)−1} opacity scale_0 scale_1 scale_2
//! rot_0 rot_1 rot_2 rot_3`, K = (degree+1)². Meaning, in terms of [`Gaussians`]:
//! - `x y z` = `means`; `nx ny nz` are written as 0 and ignored on reading;
//! - `f_dc_c` = `sh[coeff 0][channel c]`;
//! - `f_rest` is CHANNEL-major: `f_rest_{c·(K−1) + (k−1)}` = `sh[coeff k][channel c]` for k ≥ 1. (The reference
//!   keeps `features_rest` as `(N, K−1, 3)` and saves `features_rest.transpose(1, 2).flatten(start_dim=1)`,
//!   i.e. `(N, 3, K−1)` flattened; `load_ply` reshapes to `(N, 3, K−1)` and transposes back.) Our `sh` is
//!   coefficient-major, so both directions transpose;
//! - `opacity` = `raw_opacities` (the logit), `scale_i` = `log_scales`, `rot_0..3` = `quats` (wxyz, as stored,
//!   not normalised).
//!
//! # Reading
//! The SH degree is inferred from the number of `f_rest_*` properties (0, 9, 24, 45 → degree 0..3). Properties
//! may come in any order, as `float`/`float32` or `double`/`float64`; unknown properties (normals, colours,
//! anything other tools add, also list properties) are skipped, and so are elements other than `vertex`.
//! `binary_little_endian`, `binary_big_endian` and `ascii` payloads are read; an ASCII record is one line (a row
//! with a value too many or too few, or more rows than declared, is an error at that row). Every malformed input — bad magic,
//! header errors, duplicate or missing properties, a wrong `f_rest` count, truncation, non-finite values
//! (including doubles outside the f32 range), zero quaternions — is an [`Error::Format`] naming the file and the
//! problem; nothing here panics on input.
//!
//! # Why a hand-written parser and not `ply-rs-bw`
//! `ply-rs-bw` 4 was evaluated and is not used for reading or writing:
//! - its header model stores properties in an `IndexMap` keyed by name, so a header declaring the same property
//!   twice is silently collapsed into one, which shifts every following value of every record (garbage, not an
//!   error) — and the duplicate cannot be detected after the fact;
//! - its payload path dispatches every value through `PropertyAccess::set_*` with the property *name*, i.e. a
//!   string lookup per value (62 per Gaussian at SH degree 3), where the format is fixed-stride records that can
//!   be decoded with precomputed offsets. Measured: 3.0 s for 100k Gaussians at SH degree 3 with its
//!   `DefaultElement`, against about 45 ms here (release).
//!
//! The 3DGS layout needs only a small part of PLY (a line-based header and fixed-stride scalar records), so this
//! module parses the header itself (with a size limit), and decodes the vertex records in 1 MiB chunks with a
//! precomputed (offset, type, slot) plan. Lists in skipped properties and elements are still handled (record
//! by record). The tests use `ply-rs-bw` as an independent reader/writer to check interoperability.
//!
//! # Writing
//! [`write_ply`] validates the Gaussians, writes the file to a temporary file in the same directory (buffered,
//! one pass), syncs it to disk and renames it over `path`, so `path` is either untouched or holds the whole new
//! file; the temporary file is removed on every failure.
//!
//! # Files
//! [`header`]: the header parser; [`layout`]: the vertex decoding plan and the checked builder; [`binary`] and
//! [`ascii`]: the payloads; [`write`]: the records and the temporary file; this file: the public entry points.

use std::fs::{self, File};
use std::io::{self, BufReader, BufWriter, Read, Write};
use std::path::Path;

use crate::error::Error;
use crate::gaussians::{num_sh_coeffs, Gaussians};
use crate::Result;

mod ascii;
mod binary;
mod header;
mod layout;
#[cfg(test)]
mod tests;
mod write;

use ascii::*;
use binary::*;
use header::*;
use layout::*;
use write::*;

/// A header longer than this is rejected (the 3DGS header is about 1.5 KiB).
const MAX_HEADER_BYTES: u64 = 1 << 20;
/// Buffer size for reading and writing, and the size of the chunks vertex records are decoded in.
const IO_BUFFER_BYTES: usize = 1 << 20;
/// Capacity reserved up front at most, so a header claiming billions of vertices cannot allocate before the
/// data is there.
const MAX_RESERVED_VERTICES: usize = 1 << 16;

/// Read a Gaussian map from a 3DGS PLY file.
pub fn read_ply(path: &Path) -> Result<Gaussians> {
    let name = path.display().to_string();
    let file = File::open(path).map_err(|source| Error::Io { path: name.clone(), source })?;
    read_ply_from(file, &name)
}

/// Read a Gaussian map in the 3DGS PLY layout from `reader` (buffered here); `name_for_errors` is the `path`
/// of every error.
pub fn read_ply_from<R: Read>(reader: R, name_for_errors: &str) -> Result<Gaussians> {
    let name = name_for_errors;
    let mut r = BufReader::with_capacity(IO_BUFFER_BYTES, reader);
    let header = read_header(&mut r, name)?;
    let Some(vertex_index) = header.elements.iter().position(|e| e.name == "vertex") else {
        return Err(format_error(name, "the header has no 'element vertex'"));
    };
    let layout = VertexLayout::new(&header.elements[vertex_index], name)?;
    let vertex_count = usize::try_from(header.elements[vertex_index].count)
        .map_err(|_| format_error(name, "the vertex count does not fit in memory"))?;
    let mut builder = Builder::new(&layout, vertex_count, name);
    match header.encoding {
        Encoding::Ascii => {
            let mut tokens = Tokens::new(r, name, header.lines);
            for element in &header.elements[..vertex_index] {
                skip_ascii_element(&mut tokens, element)?;
            }
            read_ascii_vertices(&mut tokens, &layout, vertex_count, &mut builder)?;
            if vertex_index + 1 == header.elements.len() && tokens.next_line()? {
                let line = tokens.line_number;
                return Err(format_error(
                    name,
                    format!("line {line}: more rows than the header's {vertex_count} vertices"),
                ));
            }
        }
        Encoding::BinaryLittleEndian | Encoding::BinaryBigEndian => {
            let big_endian = header.encoding == Encoding::BinaryBigEndian;
            for element in &header.elements[..vertex_index] {
                skip_binary_element(&mut r, element, big_endian, name)?;
            }
            read_binary_vertices(&mut r, &layout, vertex_count, big_endian, &mut builder)?;
        }
    }
    builder.finish()
}

/// Write a Gaussian map as a 3DGS PLY file, atomically: the data goes to a temporary file next to `path`, which
/// is synced and renamed over `path`. On failure `path` is untouched and no temporary file is left.
pub fn write_ply(path: &Path, g: &Gaussians) -> Result<()> {
    g.validate()?;
    let name = path.display().to_string();
    let io_error = |source: io::Error| Error::Io { path: name.clone(), source };
    let file_name = path
        .file_name()
        .ok_or_else(|| io_error(io::Error::new(io::ErrorKind::InvalidInput, "the path does not name a file")))?;
    let dir = match path.parent() {
        Some(parent) if !parent.as_os_str().is_empty() => parent,
        _ => Path::new("."),
    };
    let (temp_path, file) = create_temp_file(dir, file_name).map_err(io_error)?;
    let result = (|| -> io::Result<()> {
        let mut w = BufWriter::with_capacity(IO_BUFFER_BYTES, file);
        write_records(&mut w, g)?;
        let file = w.into_inner().map_err(|e| e.into_error())?;
        file.sync_all()?;
        drop(file);
        fs::rename(&temp_path, path)
    })();
    if let Err(source) = result {
        let _ = fs::remove_file(&temp_path);
        return Err(io_error(source));
    }
    Ok(())
}

/// Write a Gaussian map in the 3DGS PLY layout to `writer` (buffered here, flushed at the end);
/// `name_for_errors` is the `path` of an I/O error. Not atomic: use [`write_ply`] for files.
pub fn write_ply_to<W: Write>(writer: W, g: &Gaussians, name_for_errors: &str) -> Result<()> {
    g.validate()?;
    let mut w = BufWriter::with_capacity(IO_BUFFER_BYTES, writer);
    write_records(&mut w, g)
        .and_then(|()| w.flush())
        .map_err(|source| Error::Io { path: name_for_errors.to_string(), source })
}

/// The vertex property names of the 3DGS layout for an SH degree, in file order.
pub fn property_names(sh_degree: usize) -> Vec<String> {
    let rest = 3 * (num_sh_coeffs(sh_degree) - 1);
    let mut names: Vec<String> =
        ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"].map(String::from).into();
    names.extend((0..rest).map(|j| format!("f_rest_{j}")));
    names.extend(["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"].map(String::from));
    names
}

// ---------------------------------------------------------------------------------------------------------------
// Writing
// ---------------------------------------------------------------------------------------------------------------
