//! Principal axes of a point set: its centroid and the eigen-decomposition of its covariance,
//! for the best-fit planes and lines the simulators measure against.

use nalgebra::{Matrix3, Point3, Vector3};

/// The centroid of `points`, the eigenvalues of their mean covariance in decreasing order (mm²),
/// and the unit eigenvector of each.
pub(crate) fn principal_axes(points: &[Point3<f64>]) -> (Point3<f64>, [f64; 3], [Vector3<f64>; 3]) {
    let count = points.len().max(1) as f64;
    let centre = Point3::from(points.iter().map(|p| p.coords).sum::<Vector3<f64>>() / count);
    let cov = points.iter().fold(Matrix3::zeros(), |acc, p| {
        let d = p - centre;
        acc + d * d.transpose()
    }) / count;
    let eig = cov.symmetric_eigen();
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    (
        centre,
        order.map(|i| eig.eigenvalues[i]),
        order.map(|i| eig.eigenvectors.column(i).into_owned()),
    )
}
