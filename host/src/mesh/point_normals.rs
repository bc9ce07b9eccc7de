//! Normals of a point set without faces (a scanner's point-cloud export): the smallest principal
//! direction of each point's `k` nearest neighbours, oriented away from the centre of the sphere
//! that best fits the whole set. The orientation rule assumes what a cranial scan is: a patch of a
//! convex surface seen from outside.

use nalgebra::{Matrix3, Point3, Vector3};
use rayon::prelude::*;

use crate::spatial::PointIndex;
use crate::sphere_fit::algebraic_centre;

/// Unit normals for a point set (see the module documentation); zero where fewer than three
/// neighbours exist.
pub fn estimate_point_normals(points: &[Point3<f64>], k: usize) -> Vec<Vector3<f64>> {
    let Ok(index) = PointIndex::new(points) else {
        return Vec::new();
    };
    let centre = algebraic_centre(points);
    points
        .par_iter()
        .map(|p| {
            let near = index.nearest_k(p, k.max(3));
            if near.len() < 3 {
                return Vector3::zeros();
            }
            let m = near
                .iter()
                .map(|&i| points[i as usize].coords)
                .sum::<Vector3<f64>>()
                / near.len() as f64;
            let mut cov = Matrix3::zeros();
            for &i in &near {
                let d = points[i as usize].coords - m;
                cov += d * d.transpose();
            }
            let eig = cov.symmetric_eigen();
            let smallest = (0..3)
                .min_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]))
                .unwrap_or(0);
            let n: Vector3<f64> = eig.eigenvectors.column(smallest).into_owned();
            match centre {
                Some(c) if n.dot(&(p - c)) < 0.0 => -n,
                _ => n,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cap_of_a_sphere_gets_outward_radial_normals() {
        let centre = Vector3::new(5.0, -3.0, 2.0);
        // Rings from 1: the pole row would be forty copies of one point.
        let points: Vec<Point3<f64>> = (1..40)
            .flat_map(|i| (0..40).map(move |j| (i, j)))
            .map(|(i, j)| {
                let (th, ph) = (
                    0.6 * i as f64 / 40.0,
                    std::f64::consts::TAU * j as f64 / 40.0,
                );
                Point3::from(
                    centre
                        + 80.0 * Vector3::new(th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos()),
                )
            })
            .collect();
        let fitted = algebraic_centre(&points).unwrap();
        assert!((fitted.coords - centre).norm() < 1e-6);
        for (p, n) in points.iter().zip(estimate_point_normals(&points, 12)) {
            let radial = (p.coords - centre).normalize();
            assert!(n.dot(&radial) > 0.999, "{n:?} vs {radial:?}");
        }
    }
}
