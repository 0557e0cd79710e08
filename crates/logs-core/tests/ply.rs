//! PLY map I/O: bit-exact round trips, the reference 3DGS layout (channel-major `f_rest`), tolerant reading
//! (any property order, doubles, unknown properties and elements, three encodings), malformed input as errors
//! (never panics), atomic writes, and interoperability with an independent PLY library (`ply-rs-bw`).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use logs_core::ply::{property_names, read_ply, read_ply_from, write_ply, write_ply_to};
use logs_core::rng::Rng;
use logs_core::se3::Pose;
use logs_core::synthetic::{random_scene, SceneSpec};
use logs_core::{Camera, Error, Gaussians};

// ------------------------------------------------------------------------------------------------------------
// Helpers
// ------------------------------------------------------------------------------------------------------------

/// A fresh directory under the system temp dir, removed on drop.
struct TempDir(PathBuf);

impl TempDir {
    fn new(tag: &str) -> Self {
        static COUNTER: AtomicU64 = AtomicU64::new(0);
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let dir = std::env::temp_dir().join(format!("logs-ply-test-{}-{n}-{tag}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Self(dir)
    }

    fn path(&self) -> &Path {
        &self.0
    }

    fn entries(&self) -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(&self.0)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        names
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn scene(seed: u64, count: usize, sh_degree: usize) -> Gaussians {
    let camera = Camera::new(300.0, 310.0, 160.0, 120.0, 320, 240).unwrap();
    let spec = SceneSpec {
        count,
        sh_degree,
        depth: (1.0, 8.0),
        log_scale: (-5.0, 0.5),
        raw_opacity: (-4.0, 4.0),
        sh_rest: 0.5,
    };
    let g = random_scene(seed, &spec, &camera, &Pose::identity());
    g.validate().unwrap();
    g
}

/// Every parameter as raw bits (so -0.0 ≠ 0.0 and the comparison is exact).
fn bits(g: &Gaussians) -> (usize, Vec<u32>) {
    let mut all = Vec::new();
    all.extend(g.means.as_flattened().iter().map(|v| v.to_bits()));
    all.extend(g.log_scales.as_flattened().iter().map(|v| v.to_bits()));
    all.extend(g.quats.as_flattened().iter().map(|v| v.to_bits()));
    all.extend(g.raw_opacities.iter().map(|v| v.to_bits()));
    all.extend(g.sh.iter().map(|v| v.to_bits()));
    (g.sh_degree, all)
}

fn assert_same(a: &Gaussians, b: &Gaussians) {
    assert_eq!(a.len(), b.len());
    assert_eq!(a.sh_degree, b.sh_degree);
    assert_eq!(a.sh.len(), b.sh.len());
    assert!(bits(a) == bits(b), "parameters differ");
}

fn to_bytes(g: &Gaussians) -> Vec<u8> {
    let mut out = Vec::new();
    write_ply_to(&mut out, g, "<memory>").unwrap();
    out
}

fn read_bytes(bytes: &[u8]) -> logs_core::Result<Gaussians> {
    read_ply_from(bytes, "test.ply")
}

fn err_message(bytes: &[u8]) -> String {
    match read_bytes(bytes) {
        Ok(g) => panic!("expected an error, read {} Gaussians", g.len()),
        Err(e @ Error::Format { .. }) => {
            let message = e.to_string();
            assert!(message.starts_with("test.ply: "), "the message should name the file: {message}");
            message
        }
        Err(e) => panic!("expected a Format error, got {e:?}"),
    }
}

fn header_len(bytes: &[u8]) -> usize {
    let marker = b"end_header\n";
    bytes.windows(marker.len()).position(|w| w == marker).unwrap() + marker.len()
}

/// The values of Gaussian `i` in the file's property order (`property_names`), written from the spec
/// independently of the library: f_rest channel-major, normals 0.
fn file_row(g: &Gaussians, i: usize) -> Vec<f64> {
    let k = g.num_sh_coeffs();
    let sh = g.sh_of(i);
    let mut row: Vec<f64> = g.means[i].iter().map(|&v| v as f64).collect();
    row.extend([0.0; 3]);
    row.extend((0..3).map(|c| sh[c] as f64));
    for c in 0..3 {
        row.extend((1..k).map(|coeff| sh[coeff * 3 + c] as f64));
    }
    row.push(g.raw_opacities[i] as f64);
    row.extend(g.log_scales[i].iter().map(|&v| v as f64));
    row.extend(g.quats[i].iter().map(|&v| v as f64));
    row
}

/// A property value for the test encoder.
#[derive(Clone, Debug)]
enum V {
    S(f64),
    L(Vec<f64>),
}

#[derive(Clone)]
/// An element for the test encoder: `(type declaration, name)` per property ("float", "list uchar int", …).
struct Elem {
    name: String,
    props: Vec<(String, String)>,
    rows: Vec<Vec<V>>,
}

fn put_scalar(out: &mut Vec<u8>, ty: &str, v: f64, big_endian: bool) {
    macro_rules! put {
        ($t:ty) => {{
            let x = v as $t;
            out.extend_from_slice(&if big_endian { x.to_be_bytes() } else { x.to_le_bytes() });
        }};
    }
    match ty {
        "char" | "int8" => put!(i8),
        "uchar" | "uint8" => put!(u8),
        "short" | "int16" => put!(i16),
        "ushort" | "uint16" => put!(u16),
        "int" | "int32" => put!(i32),
        "uint" | "uint32" => put!(u32),
        "float" | "float32" => put!(f32),
        "double" | "float64" => put!(f64),
        _ => panic!("test encoder: unknown type {ty}"),
    }
}

fn ascii_scalar(ty: &str, v: f64) -> String {
    match ty {
        // Display of f32/f64 is the shortest string that parses back to the same value.
        "float" | "float32" => format!("{}", v as f32),
        "double" | "float64" => format!("{v}"),
        _ => format!("{}", v as i64),
    }
}

/// Encode a PLY file (`format` is "ascii", "binary_little_endian" or "binary_big_endian").
fn encode(format: &str, elems: &[Elem]) -> Vec<u8> {
    let mut out = format!("ply\nformat {format} 1.0\ncomment written by the test encoder\n").into_bytes();
    for e in elems {
        writeln!(out, "element {} {}", e.name, e.rows.len()).unwrap();
        for (ty, name) in &e.props {
            writeln!(out, "property {ty} {name}").unwrap();
        }
    }
    out.extend_from_slice(b"end_header\n");
    let big_endian = format == "binary_big_endian";
    for e in elems {
        for row in &e.rows {
            assert_eq!(row.len(), e.props.len());
            let mut words = Vec::new();
            for ((ty, _), v) in e.props.iter().zip(row) {
                let types: Vec<&str> = ty.split_whitespace().collect();
                match (v, types.as_slice()) {
                    (V::S(x), [t]) => {
                        if format == "ascii" {
                            words.push(ascii_scalar(t, *x));
                        } else {
                            put_scalar(&mut out, t, *x, big_endian);
                        }
                    }
                    (V::L(xs), ["list", count_ty, item_ty]) => {
                        if format == "ascii" {
                            words.push(xs.len().to_string());
                            words.extend(xs.iter().map(|&x| ascii_scalar(item_ty, x)));
                        } else {
                            put_scalar(&mut out, count_ty, xs.len() as f64, big_endian);
                            xs.iter().for_each(|&x| put_scalar(&mut out, item_ty, x, big_endian));
                        }
                    }
                    _ => panic!("test encoder: value {v:?} does not fit type {ty}"),
                }
            }
            if format == "ascii" {
                writeln!(out, "{}", words.join(" ")).unwrap();
            }
        }
    }
    out
}

/// The standard vertex element of `g` (all float, reference order).
fn vertex_elem(g: &Gaussians) -> Elem {
    Elem {
        name: "vertex".into(),
        props: property_names(g.sh_degree).into_iter().map(|n| ("float".to_string(), n)).collect(),
        rows: (0..g.len()).map(|i| file_row(g, i).into_iter().map(V::S).collect()).collect(),
    }
}

/// Apply `edit` to the (type, name) list and rows of a standard vertex element, keeping them aligned.
fn edited_vertex(g: &Gaussians, edit: impl Fn(&mut Vec<(String, String)>, &mut Vec<Vec<V>>)) -> Vec<u8> {
    let mut e = vertex_elem(g);
    edit(&mut e.props, &mut e.rows);
    encode("binary_little_endian", &[e])
}

fn remove_property(props: &mut Vec<(String, String)>, rows: &mut [Vec<V>], name: &str) {
    let j = props.iter().position(|(_, n)| n == name).unwrap();
    props.remove(j);
    rows.iter_mut().for_each(|r| {
        r.remove(j);
    });
}

// ------------------------------------------------------------------------------------------------------------
// Round trips and layout
// ------------------------------------------------------------------------------------------------------------

#[test]
fn round_trip_every_degree_is_bit_exact() {
    let dir = TempDir::new("roundtrip");
    for degree in 0..=3 {
        let mut g = scene(100 + degree as u64, 57, degree);
        // Awkward values: signed zero, subnormal, extremes, an unnormalised quaternion.
        g.means[0] = [-0.0, f32::MIN_POSITIVE / 8.0, f32::MAX];
        g.log_scales[1] = [-1e-38, 30.0, -30.0];
        g.quats[2] = [1e-9, -3e7, 0.0, -0.0];
        g.raw_opacities[3] = -0.0;
        g.sh[5] = f32::MIN;
        g.validate().unwrap();

        let path = dir.path().join(format!("map_deg{degree}.ply"));
        write_ply(&path, &g).unwrap();
        let back = read_ply(&path).unwrap();
        assert_same(&g, &back);

        let file_bytes = std::fs::read(&path).unwrap();
        let memory_bytes = to_bytes(&g);
        assert_eq!(file_bytes, memory_bytes, "write_ply and write_ply_to must produce the same bytes");
        let floats_per_vertex = 17 + 3 * ((degree + 1) * (degree + 1) - 1);
        assert_eq!(file_bytes.len(), header_len(&file_bytes) + g.len() * floats_per_vertex * 4);
        assert_same(&g, &read_bytes(&memory_bytes).unwrap());
    }
    assert_eq!(dir.entries(), ["map_deg0.ply", "map_deg1.ply", "map_deg2.ply", "map_deg3.ply"]);
}

#[test]
fn a_map_read_holds_no_spare_capacity() {
    // More vertices than the reader reserves up front (65536), so its arrays grow past their size.
    let g = scene(7, 70_001, 1);
    let back = read_bytes(&to_bytes(&g)).unwrap();
    assert_same(&g, &back);
    assert_eq!(back.means.capacity(), back.len());
    assert_eq!(back.log_scales.capacity(), back.len());
    assert_eq!(back.quats.capacity(), back.len());
    assert_eq!(back.raw_opacities.capacity(), back.len());
    assert_eq!(back.sh.capacity(), back.len() * 4 * 3);
}

#[test]
fn empty_map_round_trips_with_its_degree() {
    for degree in 0..=3 {
        let g = Gaussians { sh_degree: degree, ..Default::default() };
        let back = read_bytes(&to_bytes(&g)).unwrap();
        assert_eq!(back, g);
    }
}

#[test]
fn header_is_the_reference_layout() {
    let g = scene(7, 2, 1);
    let bytes = to_bytes(&g);
    let header = std::str::from_utf8(&bytes[..header_len(&bytes)]).unwrap();
    let mut expected = String::from("ply\nformat binary_little_endian 1.0\nelement vertex 2\n");
    for name in ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"] {
        expected += &format!("property float {name}\n");
    }
    for j in 0..9 {
        expected += &format!("property float f_rest_{j}\n");
    }
    for name in ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"] {
        expected += &format!("property float {name}\n");
    }
    expected += "end_header\n";
    assert_eq!(header, expected);
    assert_eq!(property_names(3).len(), 62);
    assert_eq!(property_names(0).len(), 17);
}

#[test]
fn f_rest_is_channel_major_on_a_hand_built_case() {
    // Degree 1, one Gaussian, sh[coeff k][channel c] = 10·k + c + 1.
    let sh: Vec<f32> = (0..4).flat_map(|k| (0..3).map(move |c| (10 * k + c + 1) as f32)).collect();
    let g =
        Gaussians::new(vec![[1.0, 2.0, 3.0]], vec![[-1.0, -2.0, -3.0]], vec![[0.5, 0.1, 0.2, 0.3]], vec![0.7], sh, 1)
            .unwrap();
    let bytes = to_bytes(&g);
    let payload: Vec<f32> =
        bytes[header_len(&bytes)..].chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap())).collect();
    #[rustfmt::skip]
    let expected = [
        1.0, 2.0, 3.0,                                      // x y z
        0.0, 0.0, 0.0,                                      // nx ny nz
        1.0, 2.0, 3.0,                                      // f_dc_0..2 = sh[0][c]
        11.0, 21.0, 31.0,                                   // f_rest_0..2 = sh[1..4][R]
        12.0, 22.0, 32.0,                                   // f_rest_3..5 = sh[1..4][G]
        13.0, 23.0, 33.0,                                   // f_rest_6..8 = sh[1..4][B]
        0.7,                                                // opacity
        -1.0, -2.0, -3.0,                                   // scale_0..2
        0.5, 0.1, 0.2, 0.3,                                 // rot_0..3 (wxyz, unnormalised)
    ];
    assert_eq!(payload, expected);

    // And reading: a hand-built degree-3 file with f_rest_j = 100 + j.
    let mut names = property_names(3);
    names.retain(|n| n.starts_with("f_rest_"));
    let mut row = vec![0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 2.0, 3.0];
    row.extend((0..45).map(|j| 100.0 + j as f64));
    row.extend([0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]);
    let e = Elem {
        name: "vertex".into(),
        props: property_names(3).into_iter().map(|n| ("float".into(), n)).collect(),
        rows: vec![row.into_iter().map(V::S).collect()],
    };
    let g = read_bytes(&encode("binary_little_endian", &[e])).unwrap();
    assert_eq!(g.sh_degree, 3);
    for k in 0..16 {
        for c in 0..3 {
            let expected = if k == 0 { (c + 1) as f32 } else { (100 + c * 15 + (k - 1)) as f32 };
            assert_eq!(g.sh[k * 3 + c], expected, "sh[coeff {k}][channel {c}]");
        }
    }
}

#[test]
fn reads_shuffled_properties_doubles_unknown_properties_and_elements_in_every_encoding() {
    let g = scene(11, 23, 2);
    let mut rng = Rng::new(5);
    let base = vertex_elem(&g);
    // Shuffle the property order (Fisher–Yates), declare about half as double, add unknown properties.
    let mut order: Vec<usize> = (0..base.props.len()).collect();
    for i in (1..order.len()).rev() {
        order.swap(i, (rng.next_u64() % (i as u64 + 1)) as usize);
    }
    let mut props: Vec<(String, String)> = order
        .iter()
        .map(|&j| {
            let ty = if rng.unit() < 0.5 { "double" } else { "float" };
            (ty.to_string(), base.props[j].1.clone())
        })
        .collect();
    let mut rows: Vec<Vec<V>> = base.rows.iter().map(|r| order.iter().map(|&j| r[j].clone()).collect()).collect();
    let extras: [(&str, &str, V); 6] = [
        ("uchar", "red", V::S(200.0)),
        ("float", "f_rest_x", V::S(f64::NAN)), // not an f_rest_<n>: unknown, and NaN in it is fine
        ("double", "confidence", V::S(0.25)),
        ("list uchar int", "neighbours", V::L(vec![3.0, 1.0, 4.0])),
        ("float32", "f_rest_07", V::S(1.0)), // non-canonical number: unknown
        ("int16", "label", V::S(-7.0)),
    ];
    for (n, (ty, name, v)) in extras.into_iter().enumerate() {
        let at = (n * 7) % (props.len() + 1);
        props.insert(at, (ty.to_string(), name.to_string()));
        rows.iter_mut().for_each(|r| r.insert(at, v.clone()));
    }
    let before = Elem {
        name: "camera".into(),
        props: vec![("float".into(), "fx".into()), ("list uint8 float".into(), "distortion".into())],
        rows: vec![vec![V::S(500.0), V::L(vec![0.1, -0.2])], vec![V::S(510.0), V::L(vec![])]],
    };
    let fixed_before = Elem {
        name: "exposure".into(),
        props: vec![("double".into(), "ev".into()), ("ushort".into(), "iso".into())],
        rows: vec![vec![V::S(1.5), V::S(100.0)]; 3],
    };
    let after = Elem {
        name: "face".into(),
        props: vec![("list uchar uint".into(), "vertex_indices".into())],
        rows: vec![vec![V::L(vec![0.0, 1.0, 2.0])]],
    };
    let vertex = Elem { name: "vertex".into(), props, rows };
    for format in ["binary_little_endian", "binary_big_endian", "ascii"] {
        let bytes = encode(format, &[before.clone(), fixed_before.clone(), vertex.clone()]);
        assert_same(&g, &read_bytes(&bytes).unwrap());
        let bytes = encode(format, &[vertex.clone(), after.clone()]);
        assert_same(&g, &read_bytes(&bytes).unwrap());
    }
    // Trailing bytes after the last element are ignored.
    let mut bytes = to_bytes(&g);
    bytes.extend_from_slice(b"trailing");
    assert_same(&g, &read_bytes(&bytes).unwrap());
}

#[test]
fn header_with_crlf_line_endings_and_float_aliases() {
    let g = scene(3, 4, 1);
    let bytes = to_bytes(&g);
    let h = header_len(&bytes);
    let header = std::str::from_utf8(&bytes[..h]).unwrap().replace("property float ", "property float32 ");
    let mut crlf = header.replace('\n', "\r\n").into_bytes();
    crlf.extend_from_slice(&bytes[h..]);
    assert_same(&g, &read_bytes(&crlf).unwrap());
}

// ------------------------------------------------------------------------------------------------------------
// Malformed input
// ------------------------------------------------------------------------------------------------------------

#[test]
fn every_truncation_is_an_error() {
    let g = scene(21, 3, 1);
    let bytes = to_bytes(&g);
    let h = header_len(&bytes);
    let stride = (17 + 9) * 4;
    for cut in 0..bytes.len() {
        let message = err_message(&bytes[..cut]);
        if cut >= h {
            let vertex = (cut - h) / stride;
            assert!(message.contains(&format!("truncated: the file ends inside vertex {vertex} of 3")), "{message}");
        }
    }
    // The record-by-record path (list properties in the vertex element and before it), both byte orders.
    for format in ["binary_little_endian", "binary_big_endian"] {
        let mut vertex = vertex_elem(&g);
        vertex.props.insert(4, ("list ushort double".into(), "extra".into()));
        vertex.rows.iter_mut().enumerate().for_each(|(i, r)| r.insert(4, V::L(vec![1.0; i])));
        let before = Elem {
            name: "meta".into(),
            props: vec![("list int uchar".into(), "tag".into())],
            rows: vec![vec![V::L(vec![1.0, 2.0])]],
        };
        let bytes = encode(format, &[before, vertex]);
        assert_same(&g, &read_bytes(&bytes).unwrap());
        for cut in 0..bytes.len() {
            err_message(&bytes[..cut]);
        }
    }
    // ASCII: dropping the last number(s) is an error (cutting inside a number just gives another number).
    let ascii = encode("ascii", &[vertex_elem(&g)]);
    let text = std::str::from_utf8(&ascii).unwrap().trim_end();
    let mut cut = text.len();
    let h = header_len(&ascii);
    for _ in 0..60 {
        cut = text[..cut].rfind([' ', '\n']).unwrap();
        let message = err_message(&ascii[..cut]);
        let vertex = text[h..cut].split_ascii_whitespace().count() / 26;
        assert!(message.contains(&format!("truncated: the file ends inside vertex {vertex} of 3")), "{message}");
    }
}

#[test]
fn bad_magic_and_empty_files() {
    assert!(err_message(b"").contains("empty"));
    for bad in
        [&b"PLY\nformat ascii 1.0\n"[..], b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR", b"ply", b"plyformat ascii 1.0\n", b"x"]
    {
        let message = err_message(bad);
        assert!(message.contains("not a PLY file"), "{message}");
    }
    // A long binary blob without newlines is rejected after a few bytes, not read to the end.
    assert!(err_message(&[0xAB; 1 << 16]).contains("not a PLY file"));
}

#[test]
fn missing_required_properties_are_named() {
    let g = scene(4, 3, 1);
    for name in property_names(1) {
        if name.starts_with("n") || name.starts_with("f_rest") {
            continue;
        }
        let bytes = edited_vertex(&g, |props, rows| remove_property(props, rows, &name));
        let message = err_message(&bytes);
        assert!(message.contains(&format!("missing required vertex properties: {name}")), "{message}");
    }
    // Several at once are all listed; the normals are optional.
    let bytes = edited_vertex(&g, |props, rows| {
        for name in ["nx", "ny", "nz", "opacity", "rot_3"] {
            remove_property(props, rows, name);
        }
    });
    assert!(err_message(&bytes).contains("missing required vertex properties: opacity, rot_3"));
    let bytes = edited_vertex(&g, |props, rows| {
        for name in ["nx", "ny", "nz"] {
            remove_property(props, rows, name);
        }
    });
    assert_same(&g, &read_bytes(&bytes).unwrap());
    // No vertex element at all.
    let e = Elem { name: "points".into(), props: vec![("float".into(), "x".into())], rows: vec![] };
    assert!(err_message(&encode("binary_little_endian", &[e])).contains("no 'element vertex'"));
}

#[test]
fn wrong_f_rest_count_is_an_error_naming_the_count() {
    let g = scene(5, 2, 2); // 24 f_rest
    for keep in [1usize, 8, 10, 23] {
        let bytes = edited_vertex(&g, |props, rows| {
            for j in keep..24 {
                remove_property(props, rows, &format!("f_rest_{j}"));
            }
        });
        let message = err_message(&bytes);
        assert!(message.contains(&format!("has {keep} f_rest_* properties")), "{message}");
    }
    // 24 of them, but numbered with a gap.
    let bytes = edited_vertex(&g, |props, _| {
        let j = props.iter().position(|(_, n)| n == "f_rest_13").unwrap();
        props[j].1 = "f_rest_30".into();
    });
    let message = err_message(&bytes);
    assert!(message.contains("found f_rest_30, f_rest_13 is missing"), "{message}");
}

#[test]
fn non_finite_and_out_of_range_values_are_errors_naming_vertex_and_property() {
    let g = scene(6, 4, 1);
    let set = |name: &'static str, ty: &'static str, vertex: usize, value: f64| {
        edited_vertex(&g, move |props, rows| {
            let j = props.iter().position(|(_, n)| n == name).unwrap();
            props[j].0 = ty.into();
            rows[vertex][j] = V::S(value);
        })
    };
    let cases = [
        (set("opacity", "float", 1, f64::NAN), "vertex 1: property 'opacity' is NaN"),
        (set("x", "double", 0, f64::INFINITY), "vertex 0: property 'x' is infinite"),
        (set("f_rest_4", "float", 3, f64::NEG_INFINITY), "vertex 3: property 'f_rest_4' is infinite"),
        (set("scale_2", "double", 2, 1e300), "vertex 2: property 'scale_2' is 1e300, outside the f32 range"),
    ];
    for (bytes, expected) in cases {
        let message = err_message(&bytes);
        assert!(message.contains(expected), "{message}");
    }
    // A double that rounds to a finite f32 is fine, and so is NaN in a property we skip (the normals).
    assert!(read_bytes(&set("scale_2", "double", 2, 3.4e38)).is_ok());
    assert!(read_bytes(&set("nx", "float", 2, f64::NAN)).is_ok());
    // ASCII spellings.
    let mut e = vertex_elem(&g);
    e.rows[2][18] = V::S(f64::NAN); // opacity (9 + 9 f_rest)
    let ascii = encode("ascii", &[e]);
    let message = err_message(&ascii);
    assert!(message.contains("vertex 2: property 'opacity' is NaN"), "{message}");
    let text = String::from_utf8(encode("ascii", &[vertex_elem(&g)])).unwrap();
    // Make y of the first vertex a non-number.
    let pos = text.find("end_header\n").unwrap() + 11;
    let row_end = pos + text[pos..].find('\n').unwrap();
    let mut words: Vec<&str> = text[pos..row_end].split(' ').collect();
    words[1] = "1.5.3";
    let bad = format!("{}{}{}", &text[..pos], words.join(" "), &text[row_end..]);
    let message = err_message(bad.as_bytes());
    assert!(message.contains("vertex 0: property 'y': '1.5.3' is not a number"), "{message}");
}

#[test]
fn zero_quaternion_is_an_error() {
    let g = scene(8, 3, 0);
    let bytes = edited_vertex(&g, |props, rows| {
        for name in ["rot_0", "rot_1", "rot_2", "rot_3"] {
            let j = props.iter().position(|(_, n)| n == name).unwrap();
            rows[1][j] = V::S(0.0);
        }
    });
    let message = err_message(&bytes);
    assert!(message.contains("vertex 1: the rotation quaternion (rot_0..rot_3) is zero"), "{message}");
}

#[test]
fn required_properties_must_be_float_scalars() {
    let g = scene(9, 2, 0);
    for (name, ty, value) in [("x", "int", V::S(1.0)), ("rot_0", "list uchar float", V::L(vec![1.0]))] {
        let bytes = edited_vertex(&g, |props, rows| {
            let j = props.iter().position(|(_, n)| n == name).unwrap();
            props[j].0 = ty.into();
            rows.iter_mut().for_each(|r| r[j] = value.clone());
        });
        let message = err_message(&bytes);
        assert!(message.contains(&format!("vertex property '{name}' has type '{ty}'; expected float or double")));
    }
}

#[test]
fn absurd_counts_fail_fast_without_allocating() {
    let g = scene(10, 1, 0);
    let bytes = to_bytes(&g);
    let text = String::from_utf8_lossy(&bytes[..header_len(&bytes)]).into_owned();
    let mut huge = text.replace("element vertex 1", "element vertex 18446744073709551615").into_bytes();
    huge.extend_from_slice(&bytes[header_len(&bytes)..]);
    let message = err_message(&huge);
    assert!(message.contains("truncated: the file ends inside vertex 1 of 18446744073709551615"), "{message}");
    let overflowing = text.replace(
        "element vertex 1\n",
        "element blob 18446744073709551615\nproperty double a\nproperty double b\nelement vertex 1\n",
    );
    assert!(err_message(overflowing.as_bytes()).contains("element 'blob' has an impossible size"));
    let too_big = text.replace("element vertex 1", "element vertex 99999999999999999999999");
    assert!(err_message(too_big.as_bytes()).contains("element count is not a number"));
    // Many records of an element without properties take no bytes (and no time).
    let empty_records = text.replace("element vertex 1\n", "element nothing 18446744073709551615\nelement vertex 1\n");
    let mut with_payload = empty_records.into_bytes();
    with_payload.extend_from_slice(&bytes[header_len(&bytes)..]);
    assert_same(&g, &read_bytes(&with_payload).unwrap());
    let ascii = String::from_utf8(encode("ascii", &[vertex_elem(&g)])).unwrap();
    let ascii = ascii.replace("element vertex 1\n", "element nothing 18446744073709551615\nelement vertex 1\n");
    assert_same(&g, &read_bytes(ascii.as_bytes()).unwrap());
}

/// Random corruptions of small valid files (byte flips, insertions, deletions, truncations) never panic; every
/// outcome is `Ok` or an `Error`, and an `Ok` map is always valid.
#[test]
fn corrupted_files_never_panic() {
    let mut rng = Rng::new(99);
    let originals = [
        to_bytes(&scene(12, 3, 1)),
        encode("ascii", &[vertex_elem(&scene(13, 2, 0))]),
        encode("binary_big_endian", &[vertex_elem(&scene(14, 2, 2))]),
    ];
    let mut outcomes = [0usize; 2];
    for trial in 0..3000 {
        let mut bytes = originals[trial % originals.len()].clone();
        let h = header_len(&bytes);
        for _ in 0..1 + rng.next_u64() % 4 {
            // Mostly in the header, where the structure is.
            let at = if rng.unit() < 0.7 { rng.next_u64() as usize % h } else { rng.next_u64() as usize % bytes.len() };
            match rng.next_u64() % 4 {
                0 => bytes[at] = rng.next_u64() as u8,
                1 => bytes[at] = b"0123456789 \n.-ef_"[rng.next_u64() as usize % 17],
                2 => {
                    bytes.remove(at);
                }
                _ => bytes.insert(at, b"0 \n9x"[rng.next_u64() as usize % 5]),
            }
            if bytes.is_empty() {
                break;
            }
        }
        if rng.unit() < 0.2 {
            bytes.truncate(rng.next_u64() as usize % (bytes.len() + 1));
        }
        match read_bytes(&bytes) {
            Ok(g) => {
                g.validate().unwrap();
                outcomes[0] += 1;
            }
            Err(_) => outcomes[1] += 1,
        }
    }
    assert!(outcomes[1] > 1000, "{outcomes:?}");
}

// ------------------------------------------------------------------------------------------------------------
// Writing
// ------------------------------------------------------------------------------------------------------------

#[test]
fn write_into_a_missing_directory_fails_and_creates_nothing() {
    let dir = TempDir::new("missing");
    let path = dir.path().join("no").join("such").join("map.ply");
    match write_ply(&path, &scene(1, 3, 0)) {
        Err(Error::Io { path: p, .. }) => assert_eq!(p, path.display().to_string()),
        other => panic!("expected an Io error, got {other:?}"),
    }
    assert!(dir.entries().is_empty());
    assert!(matches!(read_ply(&path), Err(Error::Io { .. })));
}

#[test]
fn writes_leave_no_temporary_files_and_replace_atomically() {
    let dir = TempDir::new("atomic");
    let path = dir.path().join("map.ply");
    let first = scene(2, 40, 3);
    let second = scene(3, 7, 1);
    write_ply(&path, &first).unwrap();
    assert_eq!(dir.entries(), ["map.ply"]);
    write_ply(&path, &second).unwrap();
    assert_eq!(dir.entries(), ["map.ply"]);
    assert_same(&second, &read_ply(&path).unwrap());

    // Invalid Gaussians: an Input error before anything is touched.
    let before = std::fs::read(&path).unwrap();
    let mut bad = first.clone();
    bad.means[3][1] = f32::NAN;
    assert!(matches!(write_ply(&path, &bad), Err(Error::Input(_))));
    let mut bad = first.clone();
    bad.raw_opacities.pop();
    assert!(matches!(write_ply(&path, &bad), Err(Error::Input(_))));
    assert_eq!(std::fs::read(&path).unwrap(), before);
    assert_eq!(dir.entries(), ["map.ply"]);

    // The target is a directory: the rename fails, the temporary file is removed.
    let sub = dir.path().join("sub.ply");
    std::fs::create_dir(&sub).unwrap();
    std::fs::write(sub.join("keep"), b"x").unwrap();
    assert!(matches!(write_ply(&sub, &first), Err(Error::Io { .. })));
    assert_eq!(dir.entries(), ["map.ply", "sub.ply"]);
    assert!(sub.join("keep").exists());

    // A path without a file name.
    assert!(matches!(write_ply(&dir.path().join(".."), &first), Err(Error::Io { .. })));
    assert_eq!(dir.entries(), ["map.ply", "sub.ply"]);
}

/// A writer that fails after `budget` bytes.
struct FailingWriter {
    budget: usize,
}

impl Write for FailingWriter {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        if self.budget == 0 {
            return Err(std::io::Error::other("disk full"));
        }
        let n = buf.len().min(self.budget);
        self.budget -= n;
        Ok(n)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

#[test]
fn write_errors_name_the_destination() {
    let g = scene(4, 5000, 3);
    for budget in [0, 100, 1 << 20] {
        match write_ply_to(FailingWriter { budget }, &g, "stream") {
            Err(Error::Io { path, source }) => {
                assert_eq!(path, "stream");
                assert_eq!(source.to_string(), "disk full");
            }
            other => panic!("expected an Io error, got {other:?}"),
        }
    }
}

// ------------------------------------------------------------------------------------------------------------
// Interoperability with an independent PLY implementation (ply-rs-bw)
// ------------------------------------------------------------------------------------------------------------

#[test]
fn files_are_readable_by_ply_rs_bw() {
    use ply_rs_bw::parser::Parser;
    use ply_rs_bw::ply::{DefaultElement, Property};

    let g = scene(15, 31, 3);
    let bytes = to_bytes(&g);
    let ply = Parser::<DefaultElement>::new().read_ply(&mut bytes.as_slice()).unwrap();
    let names = property_names(3);
    let declared: Vec<&String> = ply.header.elements["vertex"].properties.keys().collect();
    assert_eq!(declared, names.iter().collect::<Vec<_>>());
    let vertices = &ply.payload["vertex"];
    assert_eq!(vertices.len(), g.len());
    for (i, v) in vertices.iter().enumerate() {
        for (name, expected) in names.iter().zip(file_row(&g, i)) {
            match v[name] {
                Property::Float(x) => assert_eq!(x.to_bits(), (expected as f32).to_bits(), "vertex {i} {name}"),
                ref other => panic!("{name}: {other:?}"),
            }
        }
    }
}

#[test]
fn reads_files_written_by_ply_rs_bw() {
    use ply_rs_bw::ply::{
        Addable, DefaultElement, ElementDef, Encoding, Ply, Property, PropertyDef, PropertyType, ScalarType,
    };
    use ply_rs_bw::writer::Writer;

    let g = scene(16, 9, 1);
    for encoding in [Encoding::BinaryLittleEndian, Encoding::BinaryBigEndian, Encoding::Ascii] {
        let mut ply = Ply::<DefaultElement>::new();
        ply.header.encoding = encoding;
        let mut element = ElementDef::new("vertex".to_string());
        // Reverse order, doubles for everything with an even index.
        let names = property_names(1);
        for (j, name) in names.iter().enumerate().rev() {
            let ty = if j % 2 == 0 { ScalarType::Double } else { ScalarType::Float };
            element.properties.add(PropertyDef::new(name.clone(), PropertyType::Scalar(ty)));
        }
        ply.header.elements.add(element);
        let rows = (0..g.len())
            .map(|i| {
                let mut v = DefaultElement::new();
                for (j, (name, x)) in names.iter().zip(file_row(&g, i)).enumerate().rev() {
                    let p = if j % 2 == 0 { Property::Double(x) } else { Property::Float(x as f32) };
                    v.insert(name.clone(), p);
                }
                v
            })
            .collect();
        ply.payload.insert("vertex".to_string(), rows);
        let mut bytes = Vec::new();
        Writer::new().write_ply(&mut bytes, &mut ply).unwrap();
        assert_same(&g, &read_bytes(&bytes).unwrap());
    }
}

// ------------------------------------------------------------------------------------------------------------
// Speed (run with: cargo test --release -p logs-core --test ply -- --ignored --nocapture)
// ------------------------------------------------------------------------------------------------------------

#[test]
#[ignore = "timing; run in release"]
fn speed_100k_sh3() {
    let g = scene(17, 100_000, 3);
    let dir = TempDir::new("speed");
    let path = dir.path().join("big.ply");
    let mut best = [f64::INFINITY; 3];
    for _ in 0..5 {
        let t = std::time::Instant::now();
        write_ply(&path, &g).unwrap();
        best[0] = best[0].min(t.elapsed().as_secs_f64());
        let t = std::time::Instant::now();
        let back = read_ply(&path).unwrap();
        best[1] = best[1].min(t.elapsed().as_secs_f64());
        assert_same(&g, &back);
        let t = std::time::Instant::now();
        write_ply_to(std::io::sink(), &g, "sink").unwrap();
        best[2] = best[2].min(t.elapsed().as_secs_f64());
    }
    let size = std::fs::metadata(&path).unwrap().len();
    println!(
        "100k Gaussians, SH degree 3, {:.1} MB: write_ply {:.1} ms (incl. fsync), read_ply {:.1} ms, \
         encode only {:.1} ms",
        size as f64 / 1e6,
        best[0] * 1e3,
        best[1] * 1e3,
        best[2] * 1e3
    );
    // For comparison: ply-rs-bw's generic reader on the same file.
    let t = std::time::Instant::now();
    let mut file = std::io::BufReader::new(std::fs::File::open(&path).unwrap());
    let ply = ply_rs_bw::parser::Parser::<ply_rs_bw::ply::DefaultElement>::new().read_ply(&mut file).unwrap();
    println!("ply-rs-bw DefaultElement read: {:.1} ms", t.elapsed().as_secs_f64() * 1e3);
    assert_eq!(ply.payload["vertex"].len(), g.len());
    assert!(best[1] < 1.0, "reading 100k Gaussians took {:.3} s", best[1]);
}

/// ASCII rows are records: a row with a value too many or too few, or a row beyond the declared count, is an
/// error at that row (it used to shift every later vertex by one value).
#[test]
fn ascii_rows_with_the_wrong_number_of_values_are_errors() {
    let g = scene(31, 3, 0);
    let text = String::from_utf8(encode("ascii", &[vertex_elem(&g)])).unwrap();
    let h = text.find("end_header\n").unwrap() + 11;
    let header_lines = text[..h].lines().count();
    let rows: Vec<&str> = text[h..].lines().collect();
    assert_eq!(rows.len(), 3);
    let with_rows = |rows: &[String]| format!("{}{}\n", &text[..h], rows.join("\n"));
    let mut longer: Vec<String> = rows.iter().map(|r| r.to_string()).collect();
    longer[1].push_str(" 0.5");
    let message = err_message(with_rows(&longer).as_bytes());
    let line = header_lines + 2;
    assert!(
        message.contains(&format!("vertex 1 (line {line}): more values than the header's properties")),
        "{message}"
    );
    let mut shorter: Vec<String> = rows.iter().map(|r| r.to_string()).collect();
    shorter[0] = shorter[0].rsplit_once(' ').unwrap().0.to_string();
    let message = err_message(with_rows(&shorter).as_bytes());
    let line = header_lines + 1;
    assert!(message.contains(&format!("vertex 0 (line {line}): the line ends after")), "{message}");
    let mut extra: Vec<String> = rows.iter().map(|r| r.to_string()).collect();
    extra.push(rows[0].to_string());
    let message = err_message(with_rows(&extra).as_bytes());
    assert!(message.contains("more rows than the header's 3 vertices"), "{message}");
    // Blank lines and CRLF line ends are still fine.
    let mut spaced: Vec<String> = rows.iter().map(|r| format!("{r}\r")).collect();
    spaced.insert(1, String::new());
    assert_same(&g, &read_bytes(with_rows(&spaced).as_bytes()).unwrap());
}
