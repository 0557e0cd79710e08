//! The PLY header: a line-based parser with a size limit ([`super::MAX_HEADER_BYTES`]), every malformed or
//! duplicate declaration an [`Error::Format`] naming the file; the element and property model.

use std::io::{self, BufRead, Read};

use super::*;
use crate::error::Error;
use crate::Result;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Encoding {
    Ascii,
    BinaryLittleEndian,
    BinaryBigEndian,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    pub(super) fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "char" | "int8" => Self::I8,
            "uchar" | "uint8" => Self::U8,
            "short" | "int16" => Self::I16,
            "ushort" | "uint16" => Self::U16,
            "int" | "int32" => Self::I32,
            "uint" | "uint32" => Self::U32,
            "float" | "float32" => Self::F32,
            "double" | "float64" => Self::F64,
            _ => return None,
        })
    }

    pub(super) fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::F64 => 8,
        }
    }

    pub(super) fn is_float(self) -> bool {
        matches!(self, Self::F32 | Self::F64)
    }

    pub(super) fn name(self) -> &'static str {
        match self {
            Self::I8 => "char",
            Self::U8 => "uchar",
            Self::I16 => "short",
            Self::U16 => "ushort",
            Self::I32 => "int",
            Self::U32 => "uint",
            Self::F32 => "float",
            Self::F64 => "double",
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum PropType {
    Scalar(Scalar),
    List { count: Scalar, item: Scalar },
}

impl std::fmt::Display for PropType {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Scalar(s) => f.write_str(s.name()),
            Self::List { count, item } => write!(f, "list {} {}", count.name(), item.name()),
        }
    }
}

#[derive(Clone, Debug)]
pub(super) struct PropDef {
    pub(super) name: String,
    pub(super) ty: PropType,
}

#[derive(Clone, Debug)]
pub(super) struct ElementDef {
    pub(super) name: String,
    pub(super) count: u64,
    pub(super) props: Vec<PropDef>,
}

impl ElementDef {
    /// The record size if every property is a scalar.
    pub(super) fn fixed_stride(&self) -> Option<usize> {
        self.props.iter().map(|p| if let PropType::Scalar(s) = p.ty { Some(s.size()) } else { None }).sum()
    }
}

#[derive(Clone, Debug)]
pub(super) struct Header {
    pub(super) encoding: Encoding,
    pub(super) elements: Vec<ElementDef>,
    /// Lines up to and including `end_header` (ASCII errors name file lines).
    pub(super) lines: u64,
}

pub(super) fn format_error(name: &str, message: impl Into<String>) -> Error {
    Error::Format { path: name.to_string(), message: message.into() }
}

pub(super) fn read_error(name: &str, source: io::Error) -> Error {
    Error::Io { path: name.to_string(), source }
}

/// Read one header line (through `\n`) into `buf`, spending at most `budget` bytes. Returns whether the line was
/// terminated by `\n`; strips `\n` / `\r\n`.
pub(super) fn read_header_line<R: BufRead>(r: &mut R, budget: &mut u64, buf: &mut Vec<u8>) -> io::Result<bool> {
    buf.clear();
    let n = r.by_ref().take(*budget).read_until(b'\n', buf)?;
    *budget -= n as u64;
    let terminated = buf.last() == Some(&b'\n');
    if terminated {
        buf.pop();
    }
    if buf.last() == Some(&b'\r') {
        buf.pop();
    }
    Ok(terminated)
}

pub(super) fn read_header<R: BufRead>(r: &mut R, name: &str) -> Result<Header> {
    let mut buf = Vec::new();
    let mut magic_budget = 8;
    let terminated = read_header_line(r, &mut magic_budget, &mut buf).map_err(|e| read_error(name, e))?;
    if !terminated || buf != b"ply" {
        return Err(format_error(
            name,
            if buf.is_empty() && !terminated {
                "the file is empty (expected a PLY header)".to_string()
            } else {
                "not a PLY file: it does not start with the line 'ply'".to_string()
            },
        ));
    }

    let mut budget = MAX_HEADER_BYTES;
    let mut encoding = None;
    let mut elements: Vec<ElementDef> = Vec::new();
    let mut lines = 1;
    for line_number in 2.. {
        lines = line_number;
        let terminated = read_header_line(r, &mut budget, &mut buf).map_err(|e| read_error(name, e))?;
        let line = std::str::from_utf8(&buf)
            .map_err(|_| format_error(name, format!("header line {line_number} is not valid text")))?;
        let tokens: Vec<&str> = line.split_ascii_whitespace().collect();
        if !terminated && tokens != ["end_header"] {
            return Err(format_error(
                name,
                if budget == 0 {
                    format!("the header is longer than {MAX_HEADER_BYTES} bytes (no 'end_header' line)")
                } else {
                    "truncated header: the file ends before the 'end_header' line".to_string()
                },
            ));
        }
        let bad_line = |what: &str| format_error(name, format!("header line {line_number} ('{line}'): {what}"));
        match tokens.first().copied() {
            None | Some("comment") | Some("obj_info") => {}
            Some("end_header") => break,
            Some("format") => {
                let [_, enc, version] = tokens[..] else {
                    return Err(bad_line("expected 'format <encoding> <version>'"));
                };
                let enc = match enc {
                    "ascii" => Encoding::Ascii,
                    "binary_little_endian" => Encoding::BinaryLittleEndian,
                    "binary_big_endian" => Encoding::BinaryBigEndian,
                    _ => return Err(bad_line("unknown encoding")),
                };
                if version.split('.').next() != Some("1") {
                    return Err(bad_line("unsupported PLY version (expected 1.0)"));
                }
                if encoding.is_some_and(|e| e != enc) {
                    return Err(bad_line("contradicts an earlier format line"));
                }
                encoding = Some(enc);
            }
            Some("element") => {
                let [_, element_name, count] = tokens[..] else {
                    return Err(bad_line("expected 'element <name> <count>'"));
                };
                let count: u64 = count.parse().map_err(|_| bad_line("the element count is not a number"))?;
                if elements.iter().any(|e| e.name == element_name) {
                    return Err(bad_line("duplicate element name"));
                }
                elements.push(ElementDef { name: element_name.to_string(), count, props: Vec::new() });
            }
            Some("property") => {
                let (ty, prop_name) = match tokens[..] {
                    [_, "list", count, item, prop_name] => {
                        let (Some(count), Some(item)) = (Scalar::parse(count), Scalar::parse(item)) else {
                            return Err(bad_line("unknown property type"));
                        };
                        if count.is_float() {
                            return Err(bad_line("a list count type must be an integer type"));
                        }
                        (PropType::List { count, item }, prop_name)
                    }
                    [_, ty, prop_name] => {
                        let ty = Scalar::parse(ty).ok_or_else(|| bad_line("unknown property type"))?;
                        (PropType::Scalar(ty), prop_name)
                    }
                    _ => return Err(bad_line("expected 'property <type> <name>' or 'property list <t> <t> <name>'")),
                };
                let Some(element) = elements.last_mut() else {
                    return Err(bad_line("property before any element"));
                };
                if element.props.iter().any(|p| p.name == prop_name) {
                    return Err(bad_line(&format!("duplicate property '{prop_name}' in element '{}'", element.name)));
                }
                element.props.push(PropDef { name: prop_name.to_string(), ty });
            }
            Some(_) => return Err(bad_line("unknown header keyword")),
        }
    }
    let Some(encoding) = encoding else {
        return Err(format_error(name, "the header has no 'format' line"));
    };
    Ok(Header { encoding, elements, lines })
}

// ---------------------------------------------------------------------------------------------------------------
// Vertex layout: which file property goes to which value slot
// ---------------------------------------------------------------------------------------------------------------
