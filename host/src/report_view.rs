//! What the review page's figures and its 3D view share: the plane the CT-frame views look at,
//! the colour scale of a gap map, and the points a figure thins a long series to.

use nalgebra::{Matrix3, Point3, Vector3};

/// The plane the CT-frame views look at: centroid and two in-plane axes.
pub(crate) struct View {
    centre: Point3<f64>,
    u: Vector3<f64>,
    v: Vector3<f64>,
}

impl View {
    /// The points' best-fit plane (principal axes).
    pub(crate) fn of(points: &[Point3<f64>]) -> View {
        let n = points.len().max(1) as f64;
        let centre = Point3::from(points.iter().map(|p| p.coords).sum::<Vector3<f64>>() / n);
        let covariance = points.iter().fold(Matrix3::zeros(), |m, p| {
            let d = p - centre;
            m + d * d.transpose()
        });
        let eigen = covariance.symmetric_eigen();
        let mut order = [0, 1, 2];
        order.sort_by(|&a, &b| eigen.eigenvalues[b].total_cmp(&eigen.eigenvalues[a]));
        View {
            centre,
            u: eigen.eigenvectors.column(order[0]).into_owned(),
            v: eigen.eigenvectors.column(order[1]).into_owned(),
        }
    }

    /// The plane's unit normal (of either sign).
    pub(crate) fn normal(&self) -> Vector3<f64> {
        self.u.cross(&self.v)
    }

    pub(crate) fn project(&self, p: &Point3<f64>) -> (f64, f64) {
        let d = p - self.centre;
        (d.dot(&self.u), d.dot(&self.v))
    }
}

/// The `q` quantile of the finite `values` (0 when there are none).
pub(crate) fn quantile(values: &[f64], q: f64) -> f64 {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// The colour scale of a gap map: the largest magnitude among the finite `gaps`, at least
/// 0.05 mm (so that a near-uniform gap does not fill the whole scale), mm.
pub(crate) fn gap_scale(gaps: impl Iterator<Item = f64>) -> f64 {
    quantile(&gaps.map(f64::abs).collect::<Vec<_>>(), 1.0).max(0.05)
}

/// At most `max` evenly spaced indices of `0..n`.
pub(crate) fn thinned(n: usize, max: usize) -> impl Iterator<Item = usize> {
    let step = n.div_ceil(max.max(1)).max(1);
    (0..n).step_by(step)
}
