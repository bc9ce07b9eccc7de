//! Mean curvature from the cotangent Laplacian with mixed Voronoi areas (Meyer et al. 2003).
//!
//! `Δx_i = 1/(2 A_i) Σ_j (cot α_ij + cot β_ij) (x_j - x_i)` and `H_i = -½ Δx_i · n_i` with `n_i` the
//! area-weighted vertex normal. `A_i` is the mixed area: the Voronoi area of `x_i` in each
//! non-obtuse triangle, half the triangle's area at an obtuse corner, a quarter otherwise. Vertices
//! on a boundary get `NaN` (the operator needs a closed ring).

use nalgebra::Vector3;

use crate::mesh::TriMesh;

/// Mean curvature per vertex (`NaN` on boundaries and isolated vertices).
pub fn mean_curvature(mesh: &TriMesh) -> Vec<f64> {
    let n = mesh.vertices.len();
    let mut laplace = vec![Vector3::zeros(); n];
    let mut area = vec![0.0; n];
    for f in &mesh.faces {
        let p = f.map(|i| mesh.vertices[i as usize].coords);
        let e = [p[2] - p[1], p[0] - p[2], p[1] - p[0]]; // edge opposite each corner
        let twice_area = e[0].cross(&e[1]).norm();
        if twice_area <= 0.0 {
            continue;
        }
        // cot of the angle at corner k = (u . v) / |u x v| with u, v the edges leaving it.
        let cot = |k: usize| -e[(k + 1) % 3].dot(&e[(k + 2) % 3]) / twice_area;
        let obtuse = (0..3).find(|&k| e[(k + 1) % 3].dot(&e[(k + 2) % 3]) > 0.0);
        for k in 0..3 {
            let (i, j, l) = (k, (k + 1) % 3, (k + 2) % 3);
            // Edge (i, j) is opposite corner l; edge (i, l) opposite corner j.
            laplace[f[i] as usize] += cot(l) * (p[j] - p[i]) + cot(j) * (p[l] - p[i]);
            area[f[i] as usize] += match obtuse {
                None => {
                    (cot(l) * (p[j] - p[i]).norm_squared() + cot(j) * (p[l] - p[i]).norm_squared())
                        / 8.0
                }
                Some(o) if o == i => twice_area / 4.0,
                Some(_) => twice_area / 8.0,
            };
        }
    }
    let normals = mesh.vertex_normals();
    let boundary = mesh.boundary_vertices();
    (0..n)
        .map(|i| {
            if boundary[i] || area[i] <= 0.0 {
                f64::NAN
            } else {
                -0.25 * laplace[i].dot(&normals[i]) / area[i]
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::test_shapes::uv_sphere;

    #[test]
    fn sphere_has_mean_curvature_one_over_r() {
        let s = uv_sphere(25.0, 60, 120);
        let h = mean_curvature(&s);
        let mut rel: Vec<f64> = h.iter().map(|h| (h * 25.0 - 1.0).abs()).collect();
        rel.sort_by(f64::total_cmp);
        assert!(
            rel[rel.len() / 2] < 0.01,
            "median relative error {}",
            rel[rel.len() / 2]
        );
        // Inside out: the sign flips.
        let inverted = TriMesh::new(
            s.vertices.clone(),
            s.faces.iter().map(|f| [f[0], f[2], f[1]]).collect(),
        );
        assert!(mean_curvature(&inverted)[500] < 0.0);
    }
}
