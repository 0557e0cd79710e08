//! Writing: the vertex records in the reference layout (buffered, one pass) and the temporary file in the
//! target's directory that [`super::write_ply`] renames over the target (atomic replacement).

use std::ffi::OsStr;
use std::fs::{File, OpenOptions};
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use super::*;
use crate::gaussians::Gaussians;

pub(super) fn write_records<W: Write>(w: &mut W, g: &Gaussians) -> io::Result<()> {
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
pub(super) fn create_temp_file(dir: &Path, file_name: &OsStr) -> io::Result<(PathBuf, File)> {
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
