//! ASCII payloads: one record per line (a value too many or too few is an error at that row), tokens read
//! without allocating per value, other elements skipped.

use std::io::{self, BufRead};

use super::*;
use crate::error::Error;
use crate::Result;

/// The ASCII payload, one record per line (as every PLY writer writes it): a record's values must fill its line
/// exactly, so a row with a number too many or too few is an error at that row instead of shifting every later
/// record. Blank lines are skipped.
pub(super) struct Tokens<'a, R> {
    pub(super) r: R,
    pub(super) name: &'a str,
    pub(super) line: String,
    pub(super) pos: usize,
    /// File line number of `line`.
    pub(super) line_number: u64,
}

impl<'a, R: BufRead> Tokens<'a, R> {
    pub(super) fn new(r: R, name: &'a str, header_lines: u64) -> Self {
        Self { r, name, line: String::new(), pos: 0, line_number: header_lines }
    }

    /// Move to the next line that holds a token; `false` at the end of the file.
    pub(super) fn next_line(&mut self) -> Result<bool> {
        loop {
            self.line.clear();
            self.pos = 0;
            match self.r.read_line(&mut self.line) {
                Ok(0) => return Ok(false),
                Ok(_) => self.line_number += 1,
                Err(e) if e.kind() == io::ErrorKind::InvalidData => {
                    return Err(format_error(self.name, "the ASCII payload is not valid text"))
                }
                Err(e) => return Err(read_error(self.name, e)),
            }
            if self.line.bytes().any(|b| !b.is_ascii_whitespace()) {
                return Ok(true);
            }
        }
    }

    /// The next token of the current line, or `None` at its end.
    pub(super) fn next_on_line(&mut self) -> Option<&str> {
        let rest = &self.line[self.pos..];
        let start = self.pos + (rest.len() - rest.trim_start_matches(|c: char| c.is_ascii_whitespace()).len());
        let rest = &self.line[start..];
        let len = rest.find(|c: char| c.is_ascii_whitespace()).unwrap_or(rest.len());
        if len == 0 {
            return None;
        }
        self.pos = start + len;
        Some(&self.line[start..start + len])
    }
}

/// A record's line ran out of values: the file was cut there (the last line), or the row is short.
pub(super) fn short_line<R: BufRead>(
    tokens: &mut Tokens<R>,
    element: &str,
    index: u64,
    count: u64,
    line: u64,
    taken: usize,
) -> Error {
    let at_end = tokens.r.fill_buf().map(|rest| rest.is_empty()).unwrap_or(false);
    if at_end && !tokens.line.ends_with('\n') {
        return truncated(tokens.name, element, index, count);
    }
    format_error(tokens.name, format!("{element} {index} (line {line}): the line ends after {taken} values"))
}

/// Consume one ASCII record (one line); store float slots into `values`.
pub(super) fn read_ascii_record<R: BufRead>(
    tokens: &mut Tokens<R>,
    props: &[(Option<usize>, PropType)],
    slot_names: &[String],
    values: &mut [f64],
    element: &str,
    index: u64,
    count: u64,
) -> Result<()> {
    let name = tokens.name;
    if !tokens.next_line()? {
        return Err(truncated(name, element, index, count));
    }
    let line = tokens.line_number;
    let mut taken = 0usize;
    for &(slot, ty) in props {
        let Some(token) = tokens.next_on_line() else {
            return Err(short_line(tokens, element, index, count, line, taken));
        };
        taken += 1;
        match ty {
            PropType::Scalar(s) => {
                if let Some(slot) = slot {
                    let parsed = if s == Scalar::F32 { token.parse::<f32>().map(f64::from) } else { token.parse() };
                    values[slot] = parsed.map_err(|_| {
                        format_error(
                            name,
                            format!("{element} {index}: property '{}': '{token}' is not a number", slot_names[slot]),
                        )
                    })?;
                }
            }
            PropType::List { .. } => {
                let n: u64 = token.parse().map_err(|_| {
                    format_error(
                        name,
                        format!("{element} {index}: list length '{token}' is not a non-negative integer"),
                    )
                })?;
                for _ in 0..n {
                    if tokens.next_on_line().is_none() {
                        return Err(short_line(tokens, element, index, count, line, taken));
                    }
                    taken += 1;
                }
            }
        }
    }
    if tokens.next_on_line().is_some() {
        return Err(format_error(
            name,
            format!("{element} {index} (line {line}): more values than the header's properties ({taken})"),
        ));
    }
    Ok(())
}

pub(super) fn skip_ascii_element<R: BufRead>(tokens: &mut Tokens<R>, element: &ElementDef) -> Result<()> {
    if element.props.is_empty() {
        return Ok(()); // records without properties take no tokens, however many there are
    }
    let props: Vec<_> = element.props.iter().map(|p| (None, p.ty)).collect();
    for index in 0..element.count {
        read_ascii_record(tokens, &props, &[], &mut [], &element.name, index, element.count)?;
    }
    Ok(())
}

pub(super) fn read_ascii_vertices<R: BufRead>(
    tokens: &mut Tokens<R>,
    layout: &VertexLayout,
    count: usize,
    builder: &mut Builder,
) -> Result<()> {
    let mut values = vec![0f64; layout.num_slots()];
    for i in 0..count {
        read_ascii_record(tokens, &layout.props, &layout.slot_names, &mut values, "vertex", i as u64, count as u64)?;
        builder.push(i, &values)?;
    }
    Ok(())
}
