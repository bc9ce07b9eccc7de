//! Mean curvature from a quadric height function fitted around each vertex (jet fitting).
//!
//! In the tangent frame of the area-weighted normal at vertex `p`, the neighbours `q` within
//! `radius` (found along mesh edges, at least the two-ring) give heights `z = (q - p) . n` over
//! `(x, y)`. Least squares fits `z = a x² + b xy + c y² + d x + e y + f`, weighted by
//! `(1 - |q - p|² / radius²)²` (floored, so the two-ring beyond the radius still counts a little). The mean curvature of that graph at the origin, with the normal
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
            radius_in_edges: 2.0,
            min_neighbours: 9,
        }
    }
}

/// Mean curvature at the vertices `at` (indices into `mesh.vertices`), in their order (`NaN`
/// where too few neighbours exist for a fit).
pub fn mean_curvature(mesh: &TriMesh, at: &[usize], params: &QuadricParams) -> Vec<f64> {
    let neighbours = vertex_neighbours(mesh);
    let normals = mesh.vertex_normals();
    let radius = params.radius_in_edges * mesh.median_edge_length();
    let n = mesh.vertices.len();
    at.par_iter()
        .map(|&v| v as u32)
        // Few, large jobs: each allocates its scratch once.
        .with_min_len(at.len() / 64 + 1)
        .map_init(
            || Neighbourhood {
                list: Vec::new(),
                seen: vec![0; n],
                stamp: 0,
            },
            |scratch, v| fit(mesh, &neighbours, &normals, v, radius, params, scratch),
        )
        .collect()
}

/// Per-thread scratch for gathering a neighbourhood: the list, and a stamp per vertex marking the
/// vertices already in it (no clearing between vertices).
struct Neighbourhood {
    list: Vec<u32>,
    seen: Vec<u32>,
    stamp: u32,
}

/// Gathers the vertices within `radius` of `v` reachable along edges (at least the two-ring).
fn gather(mesh: &TriMesh, neighbours: &Csr, v: u32, radius: f64, out: &mut Neighbourhood) {
    out.stamp = out.stamp.wrapping_add(1);
    if out.stamp == 0 {
        out.seen.iter_mut().for_each(|s| *s = 0);
        out.stamp = 1;
    }
    out.list.clear();
    out.list.push(v);
    out.seen[v as usize] = out.stamp;
    let centre = mesh.vertices[v as usize];
    let radius2 = radius * radius;
    let (mut head, mut ring_end, mut ring) = (0, 1, 0);
    while head < out.list.len() && out.list.len() <= 512 {
        if head == ring_end {
            ring += 1;
            ring_end = out.list.len();
        }
        let u = out.list[head];
        head += 1;
        for &w in neighbours.row(u) {
            if out.seen[w as usize] == out.stamp {
                continue;
            }
            out.seen[w as usize] = out.stamp;
            if ring < 2 || (mesh.vertices[w as usize] - centre).norm_squared() <= radius2 {
                out.list.push(w);
            }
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
    scratch: &mut Neighbourhood,
) -> f64 {
    gather(mesh, neighbours, v, radius, scratch);
    let n = normals[v as usize];
    if scratch.list.len() < params.min_neighbours || n.norm_squared() < 0.5 {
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
    // Normal equations, upper triangle only (the matrix is symmetric).
    let mut upper = [0.0f64; 21];
    let mut atb = Vector6::<f64>::zeros();
    for &w in &scratch.list {
        let d = mesh.vertices[w as usize] - p;
        let (x, y, z) = (d.dot(&t1), d.dot(&t2), d.dot(&n));
        // A smooth compact weight, (1 - d²/r²)² clamped at zero (no exponential per point).
        let u = (1.0 - d.norm_squared() * inv_r2).max(0.05);
        let weight = u * u;
        let row = [x * x, x * y, y * y, x, y, 1.0];
        let mut k = 0;
        for i in 0..6 {
            let wi = weight * row[i];
            atb[i] += wi * z;
            for r in &row[i..] {
                upper[k] += wi * r;
                k += 1;
            }
        }
    }
    let mut ata = Matrix6::<f64>::zeros();
    let mut k = 0;
    for i in 0..6 {
        for j in i..6 {
            ata[(i, j)] = upper[k];
            ata[(j, i)] = upper[k];
            k += 1;
        }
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

    /// Every vertex's index: the curvature of the whole mesh.
    fn every_vertex(mesh: &TriMesh) -> Vec<usize> {
        (0..mesh.vertices.len()).collect()
    }

    #[test]
    fn sphere_has_mean_curvature_one_over_r_within_one_percent() {
        for r in [10.0, 80.0] {
            let s = uv_sphere(r, 60, 120);
            let h = mean_curvature(&s, &every_vertex(&s), &QuadricParams::default());
            let worst = h.iter().map(|h| (h * r - 1.0).abs()).fold(0.0, f64::max);
            assert!(worst < 0.01, "radius {r}: worst relative error {worst}");
        }
    }

    #[test]
    fn ellipsoid_matches_its_analytic_mean_curvature() {
        // Semi-axes of a skull-sized ellipsoid; H = h³ (a² + b² + c² - |p|²) / (2 a² b² c²) with
        // h = 1 / sqrt(x²/a⁴ + y²/b⁴ + z²/c⁴).
        let (a, b, c) = (90.0, 75.0, 65.0);
        let unit = uv_sphere(1.0, 150, 300);
        let e = TriMesh::new(
            unit.vertices
                .iter()
                .map(|p| nalgebra::Point3::new(a * p.x, b * p.y, c * p.z))
                .collect(),
            unit.faces.clone(),
        );
        let h = mean_curvature(&e, &every_vertex(&e), &QuadricParams::default());
        let mut rel: Vec<f64> = e
            .vertices
            .iter()
            .zip(&h)
            .map(|(p, h)| {
                let hh = 1.0
                    / (p.x * p.x / a.powi(4) + p.y * p.y / b.powi(4) + p.z * p.z / c.powi(4))
                        .sqrt();
                let truth = hh.powi(3) * (a * a + b * b + c * c - p.coords.norm_squared())
                    / (2.0 * a * a * b * b * c * c);
                (h - truth).abs() / truth
            })
            .collect();
        rel.sort_by(f64::total_cmp);
        assert!(
            rel[rel.len() / 2] < 0.005,
            "median relative error {}",
            rel[rel.len() / 2]
        );
        assert!(
            rel[rel.len() * 99 / 100] < 0.02,
            "p99 relative error {}",
            rel[rel.len() * 99 / 100]
        );
    }

    #[test]
    fn an_inverted_sphere_has_negative_curvature() {
        let s = uv_sphere(20.0, 60, 120);
        let inverted = TriMesh::new(
            s.vertices.clone(),
            s.faces.iter().map(|f| [f[0], f[2], f[1]]).collect(),
        );
        let h = mean_curvature(
            &inverted,
            &every_vertex(&inverted),
            &QuadricParams::default(),
        );
        let worst = h.iter().map(|h| (h * 20.0 + 1.0).abs()).fold(0.0, f64::max);
        assert!(worst < 0.01, "worst relative error {worst}");
    }
}
