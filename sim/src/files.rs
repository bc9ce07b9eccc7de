//! What the simulators write for the programs under test: binary PLY meshes, the specimen's
//! ground truth and landmark pairs as JSON, the robot's trajectory as CSV. The formats are the
//! interface (as the wire formats are); nothing here is shared with the host's readers.

use std::io::{self, Write};
use std::path::Path;

use nalgebra::{Isometry3, Point3};
use serde::Serialize;

/// Writes a binary little-endian PLY with float positions and int faces.
pub fn write_ply(path: &Path, vertices: &[Point3<f64>], faces: &[[u32; 3]]) -> io::Result<()> {
    let mut out = io::BufWriter::new(std::fs::File::create(path)?);
    write!(
        out,
        "ply\nformat binary_little_endian 1.0\ncomment kerf-sim\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nelement face {}\nproperty list uchar int vertex_indices\nend_header\n",
        vertices.len(),
        faces.len()
    )?;
    for v in vertices {
        for c in [v.x, v.y, v.z] {
            out.write_all(&(c as f32).to_le_bytes())?;
        }
    }
    for f in faces {
        out.write_all(&[3u8])?;
        for &i in f {
            out.write_all(&(i as i32).to_le_bytes())?;
        }
    }
    out.flush()
}

/// A rigid transform as a row-major 4x4 matrix.
pub fn matrix(t: &Isometry3<f64>) -> [[f64; 4]; 4] {
    let m = t.to_homogeneous();
    let mut rows = [[0.0; 4]; 4];
    for (r, row) in rows.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = m[(r, c)];
        }
    }
    rows
}

/// Points as `[x, y, z]` arrays.
pub fn points(p: &[Point3<f64>]) -> Vec<[f64; 3]> {
    p.iter().map(|q| [q.x, q.y, q.z]).collect()
}

/// Writes `value` as pretty JSON.
pub fn write_json(path: &Path, value: &impl Serialize) -> io::Result<()> {
    let text = serde_json::to_string_pretty(value).map_err(io::Error::other)?;
    std::fs::write(path, text + "\n")
}
