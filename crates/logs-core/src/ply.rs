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

use std::ffi::OsStr;
use std::fs::{self, File, OpenOptions};
use std::io::{self, BufRead, BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use crate::error::Error;
use crate::gaussians::{num_sh_coeffs, Gaussians};
use crate::Result;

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

fn write_records<W: Write>(w: &mut W, g: &Gaussians) -> io::Result<()> {
    let names = property_names(g.sh_degree);
    let mut header = format!("ply\nformat binary_little_endian 1.0\nelement vertex {}\n", g.len());
    for name in &names {
        header.push_str("property float ");
        header.push_str(name);
        header.push('\n');
    }
    header.push_str("end_header\n");
    w.write_all(header.as_bytes())?;

    let k = g.num_sh_coeffs();
    let mut record = Vec::with_capacity(names.len() * 4);
    for i in 0..g.len() {
        record.clear();
        let mut put = |v: f32| record.extend_from_slice(&v.to_le_bytes());
        g.means[i].iter().for_each(|&v| put(v));
        (0..3).for_each(|_| put(0.0));
        let sh = g.sh_of(i);
        (0..3).for_each(|c| put(sh[c]));
        for c in 0..3 {
            (1..k).for_each(|coeff| put(sh[coeff * 3 + c]));
        }
        put(g.raw_opacities[i]);
        g.log_scales[i].iter().for_each(|&v| put(v));
        g.quats[i].iter().for_each(|&v| put(v));
        w.write_all(&record)?;
    }
    Ok(())
}

/// Create `dir/.<file_name>.<pid>.<n>.tmp` exclusively (never clobbering anything).
fn create_temp_file(dir: &Path, file_name: &OsStr) -> io::Result<(PathBuf, File)> {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let mut attempts = 0;
    loop {
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let mut temp_name = std::ffi::OsString::from(".");
        temp_name.push(file_name);
        temp_name.push(format!(".{}.{n}.tmp", std::process::id()));
        let temp_path = dir.join(temp_name);
        match OpenOptions::new().write(true).create_new(true).open(&temp_path) {
            Ok(file) => return Ok((temp_path, file)),
            Err(e) if e.kind() == io::ErrorKind::AlreadyExists && attempts < 100 => attempts += 1,
            Err(e) => return Err(e),
        }
    }
}

// ---------------------------------------------------------------------------------------------------------------
// Header
// ---------------------------------------------------------------------------------------------------------------

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Encoding {
    Ascii,
    BinaryLittleEndian,
    BinaryBigEndian,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Scalar {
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
    fn parse(s: &str) -> Option<Self> {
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

    fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::F64 => 8,
        }
    }

    fn is_float(self) -> bool {
        matches!(self, Self::F32 | Self::F64)
    }

    fn name(self) -> &'static str {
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
enum PropType {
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
struct PropDef {
    name: String,
    ty: PropType,
}

#[derive(Clone, Debug)]
struct ElementDef {
    name: String,
    count: u64,
    props: Vec<PropDef>,
}

impl ElementDef {
    /// The record size if every property is a scalar.
    fn fixed_stride(&self) -> Option<usize> {
        self.props.iter().map(|p| if let PropType::Scalar(s) = p.ty { Some(s.size()) } else { None }).sum()
    }
}

#[derive(Clone, Debug)]
struct Header {
    encoding: Encoding,
    elements: Vec<ElementDef>,
    /// Lines up to and including `end_header` (ASCII errors name file lines).
    lines: u64,
}

fn format_error(name: &str, message: impl Into<String>) -> Error {
    Error::Format { path: name.to_string(), message: message.into() }
}

fn read_error(name: &str, source: io::Error) -> Error {
    Error::Io { path: name.to_string(), source }
}

/// Read one header line (through `\n`) into `buf`, spending at most `budget` bytes. Returns whether the line was
/// terminated by `\n`; strips `\n` / `\r\n`.
fn read_header_line<R: BufRead>(r: &mut R, budget: &mut u64, buf: &mut Vec<u8>) -> io::Result<bool> {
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

fn read_header<R: BufRead>(r: &mut R, name: &str) -> Result<Header> {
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

/// Slots per record: `0..3` xyz, `3..6` f_dc, `6..6+R` f_rest (file numbering), then opacity, 3 scales, 4 rots.
struct VertexLayout {
    sh_degree: usize,
    n_rest: usize,
    /// Per file property, in file order: the slot it fills (`None`: skipped) and its type.
    props: Vec<(Option<usize>, PropType)>,
    /// The property name of each slot, for messages.
    slot_names: Vec<String>,
}

impl VertexLayout {
    fn new(element: &ElementDef, name: &str) -> Result<Self> {
        // `f_rest_<n>` with canonical decimal n; anything else starting with f_rest_ is an unknown property.
        let rest_index = |prop: &str| -> Option<usize> {
            let n: usize = prop.strip_prefix("f_rest_")?.parse().ok()?;
            (prop == format!("f_rest_{n}")).then_some(n)
        };
        let n_rest = element.props.iter().filter(|p| rest_index(&p.name).is_some()).count();
        let sh_degree = match n_rest {
            0 => 0,
            9 => 1,
            24 => 2,
            45 => 3,
            _ => {
                return Err(format_error(
                    name,
                    format!(
                        "the vertex element has {n_rest} f_rest_* properties; the 3DGS layout has 0, 9, 24 or 45 \
                         (SH degree 0, 1, 2, 3)"
                    ),
                ))
            }
        };
        let fixed = |prop: &str| -> Option<usize> {
            Some(match prop {
                "x" => 0,
                "y" => 1,
                "z" => 2,
                "f_dc_0" => 3,
                "f_dc_1" => 4,
                "f_dc_2" => 5,
                "opacity" => 6 + n_rest,
                "scale_0" => 7 + n_rest,
                "scale_1" => 8 + n_rest,
                "scale_2" => 9 + n_rest,
                "rot_0" => 10 + n_rest,
                "rot_1" => 11 + n_rest,
                "rot_2" => 12 + n_rest,
                "rot_3" => 13 + n_rest,
                _ => return None,
            })
        };
        let slot_names: Vec<String> = {
            let mut names = property_names(sh_degree);
            names.drain(3..6); // nx ny nz are not slots
            names
        };
        let mut filled = vec![false; slot_names.len()];
        let mut props = Vec::with_capacity(element.props.len());
        for p in &element.props {
            let slot = match rest_index(&p.name) {
                Some(j) if j < n_rest => Some(6 + j),
                Some(j) => {
                    let missing = (0..n_rest).find(|&m| !element.props.iter().any(|q| rest_index(&q.name) == Some(m)));
                    return Err(format_error(
                        name,
                        format!(
                            "the f_rest_* properties are not numbered 0..{}: found f_rest_{j}{}",
                            n_rest - 1,
                            missing.map(|m| format!(", f_rest_{m} is missing")).unwrap_or_default()
                        ),
                    ));
                }
                None => fixed(&p.name),
            };
            if let Some(slot) = slot {
                if !matches!(p.ty, PropType::Scalar(s) if s.is_float()) {
                    return Err(format_error(
                        name,
                        format!("vertex property '{}' has type '{}'; expected float or double", p.name, p.ty),
                    ));
                }
                filled[slot] = true;
            }
            props.push((slot, p.ty));
        }
        let missing: Vec<&str> = slot_names.iter().zip(&filled).filter(|(_, &f)| !f).map(|(n, _)| n.as_str()).collect();
        if !missing.is_empty() {
            return Err(format_error(name, format!("missing required vertex properties: {}", missing.join(", "))));
        }
        Ok(Self { sh_degree, n_rest, props, slot_names })
    }

    fn num_slots(&self) -> usize {
        self.slot_names.len()
    }
}

/// Collects decoded records into [`Gaussians`], checking every value.
struct Builder<'a> {
    layout: &'a VertexLayout,
    name: &'a str,
    g: Gaussians,
}

impl<'a> Builder<'a> {
    fn new(layout: &'a VertexLayout, count: usize, name: &'a str) -> Self {
        let reserve = count.min(MAX_RESERVED_VERTICES);
        let k = num_sh_coeffs(layout.sh_degree);
        let g = Gaussians {
            means: Vec::with_capacity(reserve),
            log_scales: Vec::with_capacity(reserve),
            quats: Vec::with_capacity(reserve),
            raw_opacities: Vec::with_capacity(reserve),
            sh: Vec::with_capacity(reserve * k * 3),
            sh_degree: layout.sh_degree,
        };
        Self { layout, name, g }
    }

    /// Add vertex `i` from its slot values (f32 and f64 file values, both exact in f64).
    fn push(&mut self, i: usize, values: &[f64]) -> Result<()> {
        let mut v = [0f32; 59];
        let v = &mut v[..values.len()];
        for (slot, (&x, out)) in values.iter().zip(v.iter_mut()).enumerate() {
            *out = x as f32;
            if !out.is_finite() {
                let problem = if x.is_nan() {
                    "NaN".to_string()
                } else if x.is_infinite() {
                    "infinite".to_string()
                } else {
                    format!("{x:e}, outside the f32 range")
                };
                let prop = &self.layout.slot_names[slot];
                return Err(format_error(self.name, format!("vertex {i}: property '{prop}' is {problem}")));
            }
        }
        let r = self.layout.n_rest;
        let quat = [v[10 + r], v[11 + r], v[12 + r], v[13 + r]];
        // The same threshold as `Gaussians::validate`.
        if quat.iter().map(|x| x * x).sum::<f32>() < 1e-20 {
            return Err(format_error(
                self.name,
                format!("vertex {i}: the rotation quaternion (rot_0..rot_3) is zero or too small to normalise"),
            ));
        }
        let g = &mut self.g;
        g.means.push([v[0], v[1], v[2]]);
        g.sh.extend_from_slice(&v[3..6]);
        let rest_per_channel = r / 3;
        for coeff in 0..rest_per_channel {
            for c in 0..3 {
                g.sh.push(v[6 + c * rest_per_channel + coeff]);
            }
        }
        g.raw_opacities.push(v[6 + r]);
        g.log_scales.push([v[7 + r], v[8 + r], v[9 + r]]);
        g.quats.push(quat);
        Ok(())
    }

    fn finish(self) -> Result<Gaussians> {
        // Every value was checked on the way in; this is a backstop for the sizes.
        self.g.validate().map_err(|e| format_error(self.name, e.to_string()))?;
        Ok(self.g)
    }
}

// ---------------------------------------------------------------------------------------------------------------
// Binary payload
// ---------------------------------------------------------------------------------------------------------------

fn truncated(name: &str, element: &str, index: u64, count: u64) -> Error {
    format_error(name, format!("truncated: the file ends inside {element} {index} of {count}"))
}

/// Fill `buf` as far as the reader goes; returns the number of bytes read (less than `buf.len()` only at EOF).
fn read_up_to<R: Read>(r: &mut R, buf: &mut [u8]) -> io::Result<usize> {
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
fn decode_float(bytes: &[u8], ty: Scalar, big_endian: bool) -> f64 {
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
fn decode_count(bytes: &[u8], ty: Scalar, big_endian: bool) -> Option<u64> {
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
fn read_variable_record<R: BufRead>(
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

enum RecordError {
    Io(io::Error),
    NegativeCount,
}

impl From<io::Error> for RecordError {
    fn from(e: io::Error) -> Self {
        Self::Io(e)
    }
}

fn record_error(e: RecordError, name: &str, element: &str, index: u64, count: u64) -> Error {
    match e {
        RecordError::Io(e) if e.kind() == io::ErrorKind::UnexpectedEof => truncated(name, element, index, count),
        RecordError::Io(e) => read_error(name, e),
        RecordError::NegativeCount => format_error(name, format!("{element} {index}: a list has a negative length")),
    }
}

fn skip_binary_element<R: BufRead>(r: &mut R, element: &ElementDef, big_endian: bool, name: &str) -> Result<()> {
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

fn read_binary_vertices<R: BufRead>(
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

/// The ASCII payload, one record per line (as every PLY writer writes it): a record's values must fill its line
/// exactly, so a row with a number too many or too few is an error at that row instead of shifting every later
/// record. Blank lines are skipped.
struct Tokens<'a, R> {
    r: R,
    name: &'a str,
    line: String,
    pos: usize,
    /// File line number of `line`.
    line_number: u64,
}

impl<'a, R: BufRead> Tokens<'a, R> {
    fn new(r: R, name: &'a str, header_lines: u64) -> Self {
        Self { r, name, line: String::new(), pos: 0, line_number: header_lines }
    }

    /// Move to the next line that holds a token; `false` at the end of the file.
    fn next_line(&mut self) -> Result<bool> {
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
    fn next_on_line(&mut self) -> Option<&str> {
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
fn short_line<R: BufRead>(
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
fn read_ascii_record<R: BufRead>(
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

fn skip_ascii_element<R: BufRead>(tokens: &mut Tokens<R>, element: &ElementDef) -> Result<()> {
    if element.props.is_empty() {
        return Ok(()); // records without properties take no tokens, however many there are
    }
    let props: Vec<_> = element.props.iter().map(|p| (None, p.ty)).collect();
    for index in 0..element.count {
        read_ascii_record(tokens, &props, &[], &mut [], &element.name, index, element.count)?;
    }
    Ok(())
}

fn read_ascii_vertices<R: BufRead>(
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

#[cfg(test)]
mod tests {
    use super::*;

    fn header_of(text: &str) -> Result<Header> {
        read_header(&mut text.as_bytes(), "test.ply")
    }

    #[test]
    fn header_parses_aliases_lists_and_comments() {
        let h = header_of(
            "ply\r\nformat binary_big_endian 1.0\r\ncomment hello world\r\nobj_info x\r\nelement vertex 3\r\n\
             property float32 x\r\nproperty float64 y\r\nproperty list uint8 int32 idx\r\nelement face 0\r\n\
             end_header\r\n",
        )
        .unwrap();
        assert_eq!(h.encoding, Encoding::BinaryBigEndian);
        assert_eq!(h.elements.len(), 2);
        assert_eq!(h.elements[0].count, 3);
        let types: Vec<_> = h.elements[0].props.iter().map(|p| p.ty).collect();
        assert_eq!(
            types,
            [
                PropType::Scalar(Scalar::F32),
                PropType::Scalar(Scalar::F64),
                PropType::List { count: Scalar::U8, item: Scalar::I32 }
            ]
        );
        assert_eq!(h.elements[0].fixed_stride(), None);
        assert_eq!(h.elements[1].fixed_stride(), Some(0));
    }

    #[test]
    fn header_errors() {
        let cases = [
            ("", "empty"),
            ("plyx\n", "does not start with"),
            ("ply", "does not start with"),
            ("ply\nformat binary_little_endian 1.0\nelement vertex 1\n", "truncated header"),
            ("ply\nformat binary_little_endian 2.0\nend_header\n", "version"),
            ("ply\nformat utf8 1.0\nend_header\n", "unknown encoding"),
            ("ply\nformat ascii 1.0\nformat binary_little_endian 1.0\nend_header\n", "contradicts"),
            ("ply\nelement vertex 1\nend_header\n", "no 'format' line"),
            ("ply\nformat ascii 1.0\nproperty float x\nend_header\n", "before any element"),
            ("ply\nformat ascii 1.0\nelement vertex -1\nend_header\n", "count is not a number"),
            ("ply\nformat ascii 1.0\nelement vertex 1\nelement vertex 1\nend_header\n", "duplicate element"),
            ("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty double x\nend_header\n", "duplicate"),
            ("ply\nformat ascii 1.0\nelement vertex 1\nproperty half x\nend_header\n", "unknown property type"),
            ("ply\nformat ascii 1.0\nelement v 1\nproperty list float int x\nend_header\n", "integer"),
            ("ply\nformat ascii 1.0\nbogus\nend_header\n", "unknown header keyword"),
            ("ply\nformat ascii 1.0\n\u{0}\u{ff}\nend_header\n", "unknown header keyword"),
        ];
        for (text, expected) in cases {
            let message = header_of(text).map(|_| ()).unwrap_err().to_string();
            assert!(message.contains(expected), "{text:?}: {message}");
            assert!(message.starts_with("test.ply: "), "{message}");
        }
        let mut not_utf8 = b"ply\nformat ascii 1.0\ncomment \xff\xfe\nend_header\n".to_vec();
        let message = read_header(&mut not_utf8.as_slice(), "t").unwrap_err().to_string();
        assert!(message.contains("not valid text"), "{message}");
        not_utf8.clear();
        not_utf8.extend_from_slice(b"ply\nformat ascii 1.0\n");
        not_utf8.extend(std::iter::repeat_n(b'c', MAX_HEADER_BYTES as usize + 10));
        let message = read_header(&mut not_utf8.as_slice(), "t").unwrap_err().to_string();
        assert!(message.contains("longer than"), "{message}");
    }

    #[test]
    fn end_header_without_newline_at_eof() {
        let h = header_of("ply\nformat ascii 1.0\nelement vertex 0\nend_header").unwrap();
        assert_eq!(h.elements[0].count, 0);
    }

    #[test]
    fn list_counts_decode_signed_and_unsigned() {
        assert_eq!(decode_count(&[0xff], Scalar::U8, false), Some(255));
        assert_eq!(decode_count(&[0xff], Scalar::I8, false), None);
        assert_eq!(decode_count(&[0x01, 0x02], Scalar::U16, true), Some(0x0102));
        assert_eq!(decode_count(&[0x01, 0x02], Scalar::U16, false), Some(0x0201));
        assert_eq!(decode_count(&[0, 0, 0, 0x80], Scalar::I32, false), None);
        assert_eq!(decode_count(&[0, 0, 0, 0x80], Scalar::U32, false), Some(0x8000_0000));
    }
}
