//! Tests of the PLY reader and writer (interoperability with `ply-rs-bw`, malformed input, atomic writes).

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
