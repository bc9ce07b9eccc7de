//! OBJ reader (Kerf's own: it takes positions and faces only, and every error names its line; a
//! general OBJ crate panics on a texture index near `usize::MAX`, the mesh fuzz target's
//! regression input).
//!
//! Reads `v x y z` (a fourth coordinate or vertex colours after the three are ignored) and
//! `f` with indices written `i`, `i/t`, `i//n` or `i/t/n`: positive indices count from 1,
//! negative ones back from the last vertex so far. Polygons are fan-triangulated. Every other
//! statement (`vt`, `vn`, `o`, `g`, `s`, `usemtl`, `mtllib`, lines, points, curves) is read past.

use nalgebra::Point3;

use super::TriMesh;
use super::file_error::MeshErrorKind;

/// Reads an OBJ file.
pub(super) fn read(bytes: &[u8]) -> Result<TriMesh, MeshErrorKind> {
    let text = std::str::from_utf8(bytes).map_err(|e| {
        MeshErrorKind::Parse(format!("OBJ file is not text (byte {})", e.valid_up_to()))
    })?;
    let mut mesh = TriMesh::default();
    let mut polygon: Vec<u32> = Vec::new();
    for (number, raw) in text.lines().enumerate() {
        let line = number + 1;
        let statement = raw.split('#').next().unwrap_or_default();
        let mut words = statement.split_ascii_whitespace();
        match words.next() {
            Some("v") => {
                let mut xyz = [0.0; 3];
                for c in &mut xyz {
                    let word = words.next().ok_or_else(|| {
                        MeshErrorKind::Parse(format!(
                            "line {line}: a vertex needs three coordinates"
                        ))
                    })?;
                    *c = word.parse().map_err(|_| {
                        MeshErrorKind::Parse(format!("line {line}: `{word}` is not a number"))
                    })?;
                }
                mesh.vertices.push(Point3::from(xyz));
            }
            Some("f") => {
                polygon.clear();
                for word in words {
                    polygon.push(vertex_index(word, mesh.vertices.len(), line)?);
                }
                if polygon.len() < 3 {
                    return Err(MeshErrorKind::Parse(format!(
                        "line {line}: a face has {} vertices; a face needs at least 3",
                        polygon.len()
                    )));
                }
                for k in 1..polygon.len() - 1 {
                    mesh.faces.push([polygon[0], polygon[k], polygon[k + 1]]);
                }
            }
            _ => {}
        }
    }
    Ok(mesh)
}

/// The vertex (from 0) that the face word `word` on `line` names, `count` vertices read so far
/// (a face may only name a vertex before it).
fn vertex_index(word: &str, count: usize, line: usize) -> Result<u32, MeshErrorKind> {
    let position = word.split('/').next().unwrap_or_default();
    let index: i64 = position.parse().map_err(|_| {
        MeshErrorKind::Parse(format!("line {line}: `{word}` is not a vertex index"))
    })?;
    let count_i = i64::try_from(count).unwrap_or(i64::MAX);
    let resolved = if index > 0 {
        index - 1
    } else {
        count_i.saturating_add(index)
    };
    if index == 0 || resolved < 0 || resolved >= count_i {
        return Err(MeshErrorKind::Parse(format!(
            "line {line}: vertex index {index} names no vertex ({count} read so far; OBJ counts \
             from 1, and back from -1)"
        )));
    }
    u32::try_from(resolved).map_err(|_| {
        MeshErrorKind::Parse(format!("line {line}: vertex index {index} is too large"))
    })
}
