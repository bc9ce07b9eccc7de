//! Mean curvature from a quadric height function fitted around each vertex (jet fitting).
//!
//! In the tangent frame of the area-weighted normal at vertex `p`, the neighbours `q` within
//! `radius` (found along mesh edges, at least the two-ring) give heights `z = (q - p) . n` over
//! `(x, y)`. Least squares fits `z = a x² + b xy + c y² + d x + e y + f`, weighted by
//! `exp(-|q - p|² / radius²)`. The mean curvature of that graph at the origin, with the normal
//! pointing along `+z`, is `H = -((1 + e²) 2a - 2 d e b + (1 + d²) 2c) / (2 (1 + d² + e²)^{3/2})`:
//! the sign makes a sphere with outward normals positive. Fitting the linear and constant terms
//! absorbs an imprecise normal and vertex noise. Runs in parallel over vertices.

use nalgebra::{Matrix6, Vector3, Vector6};
use rayon::prelude::*;

use crate::mesh::TriMesh;
use crate::mesh::adjacency::{Csr, vertex_neighbours};

/// Parameters of the quadric fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QuadricParams {
    /// Neighbourhood radius as a multiple of the mesh's median edge length.
    pub radius_in_edges: f64,
    /// Fewest neighbours a fit needs (more than the six unknowns).
    pub min_neighbours: usize,
}

impl Default for QuadricParams {
    fn default() -> Self {
        Self {
            radius_in_edges: 2.5,
            min_neighbours: 9,
        }
    }
}

/// Median edge length of a mesh (over a sample of faces), mm.
pub fn median_edge(mesh: &TriMesh) -> f64 {
    let mut e: Vec<f64> = mesh
        .faces
        .iter()
        .step_by((mesh.faces.len() / 5000).max(1))
        .map(|f| (mesh.vertices[f[0] as usize] - mesh.vertices[f[1] as usize]).norm())
        .collect();
    if e.is_empty() {
        return 0.0;
    }
    let mid = e.len() / 2;
    *e.select_nth_unstable_by(mid, f64::total_cmp).1
}

/// Mean curvature per vertex (`NaN` where too few neighbours exist for a fit).
pub fn mean_curvature(mesh: &TriMesh, params: &QuadricParams) -> Vec<f64> {
    let neighbours = vertex_neighbours(mesh);
    let normals = mesh.vertex_normals();
    let radius = params.radius_in_edges * median_edge(mesh);
    (0..mesh.vertices.len() as u32)
        .into_par_iter()
        .map_init(Vec::new, |scratch, v| {
            fit(mesh, &neighbours, &normals, v, radius, params, scratch)
        })
        .collect()
}

/// Gathers the vertices within `radius` of `v` reachable along edges (at least the two-ring).
fn gather(mesh: &TriMesh, neighbours: &Csr, v: u32, radius: f64, out: &mut Vec<u32>) {
    out.clear();
    out.push(v);
    let centre = mesh.vertices[v as usize];
    let mut head = 0;
    let mut ring_end = 1;
    let mut ring = 0;
    while head < out.len() {
        if head == ring_end {
            ring += 1;
            ring_end = out.len();
        }
        let u = out[head];
        head += 1;
        for &w in neighbours.row(u) {
            if out.contains(&w) {
                continue;
            }
            if ring < 2 || (mesh.vertices[w as usize] - centre).norm() <= radius {
                out.push(w);
            }
        }
        if out.len() > 512 {
            break;
        }
    }
}

fn fit(
    mesh: &TriMesh,
    neighbours: &Csr,
    normals: &[Vector3<f64>],
    v: u32,
    radius: f64,
    params: &QuadricParams,
    scratch: &mut Vec<u32>,
) -> f64 {
    gather(mesh, neighbours, v, radius, scratch);
    let n = normals[v as usize];
    if scratch.len() < params.min_neighbours || n.norm_squared() < 0.5 {
        return f64::NAN;
    }
    let helper = if n.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let t1 = n.cross(&helper).normalize();
    let t2 = n.cross(&t1);
    let p = mesh.vertices[v as usize];
    let inv_r2 = 1.0 / (radius * radius).max(1e-300);
    let mut ata = Matrix6::<f64>::zeros();
    let mut atb = Vector6::<f64>::zeros();
    for &w in scratch.iter() {
        let d = mesh.vertices[w as usize] - p;
        let (x, y, z) = (d.dot(&t1), d.dot(&t2), d.dot(&n));
        let weight = (-d.norm_squared() * inv_r2).exp();
        let row = Vector6::new(x * x, x * y, y * y, x, y, 1.0);
        ata += weight * row * row.transpose();
        atb += weight * z * row;
    }
    let Some(solution) = ata.cholesky().map(|c| c.solve(&atb)) else {
        return f64::NAN;
    };
    let [a, b, c, dx, dy] = [
        solution[0],
        solution[1],
        solution[2],
        solution[3],
        solution[4],
    ];
    let g = 1.0 + dx * dx + dy * dy;
    -((1.0 + dy * dy) * 2.0 * a - 2.0 * dx * dy * b + (1.0 + dx * dx) * 2.0 * c)
        / (2.0 * g * g.sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::test_shapes::uv_sphere;

    #[test]
    fn sphere_has_mean_curvature_one_over_r_within_one_percent() {
        for r in [10.0, 80.0] {
            let s = uv_sphere(r, 60, 120);
            let h = mean_curvature(&s, &QuadricParams::default());
            let worst = h.iter().map(|h| (h * r - 1.0).abs()).fold(0.0, f64::max);
            assert!(worst < 0.01, "radius {r}: worst relative error {worst}");
        }
    }

    #[test]
    fn an_inverted_sphere_has_negative_curvature() {
        let s = uv_sphere(20.0, 60, 120);
        let inverted = TriMesh::new(
            s.vertices.clone(),
            s.faces.iter().map(|f| [f[0], f[2], f[1]]).collect(),
        );
        let h = mean_curvature(&inverted, &QuadricParams::default());
        let worst = h.iter().map(|h| (h * 20.0 + 1.0).abs()).fold(0.0, f64::max);
        assert!(worst < 0.01, "worst relative error {worst}");
    }
}
