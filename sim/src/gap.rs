//! The gap between the cut implant and the defect, along the defect's true edge: for each true
//! edge point, the distance to the cut edge (a closed polyline), signed positive where the implant
//! falls short of the edge (a gap) and negative where it reaches beyond it (too large to fit), the
//! side read in the edge's best-fit plane (point in polygon).

use nalgebra::{Point3, Vector3};

use crate::principal_axes::principal_axes;
use serde::Serialize;

/// Summary of the gap along the edge.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GapSummary {
    /// Edge points measured.
    pub points: usize,
    /// Largest |gap|, mm.
    pub max_mm: f64,
    /// Mean |gap|, mm.
    pub mean_mm: f64,
    /// Standard deviation of |gap|, mm.
    pub std_mm: f64,
    /// RMS of the gap, mm.
    pub rms_mm: f64,
    /// Fraction of points with |gap| under 0.5 mm.
    pub under_half_mm: f64,
    /// Fraction of points with |gap| under 1 mm.
    pub under_1mm: f64,
    /// Fraction under 2 mm.
    pub under_2mm: f64,
    /// Fraction where the implant is too large (negative gap).
    pub too_large: f64,
    /// Most negative gap (deepest interference), mm (0 when none).
    pub worst_interference_mm: f64,
}

/// The point of the segment from `a` to `b` nearest `p`.
pub fn closest_on_segment(p: &Point3<f64>, a: &Point3<f64>, b: &Point3<f64>) -> Point3<f64> {
    let ab = b - a;
    let t = ((p - a).dot(&ab) / ab.norm_squared().max(1e-18)).clamp(0.0, 1.0);
    a + ab * t
}

/// Distance from `p` to the segment from `a` to `b`, mm.
pub fn distance_to_segment(p: &Point3<f64>, a: &Point3<f64>, b: &Point3<f64>) -> f64 {
    (p - closest_on_segment(p, a, b)).norm()
}

/// A plane basis (u, v) of the best fit through `points`.
fn plane(points: &[Point3<f64>]) -> (Point3<f64>, Vector3<f64>, Vector3<f64>) {
    let (centre, _, [u, v, _]) = principal_axes(points);
    (centre, u, v)
}

/// Whether `p` lies inside the closed polygon `poly`, both seen in the plane (origin, u, v).
pub(crate) fn inside(
    p: &Point3<f64>,
    poly: &[Point3<f64>],
    origin: &Point3<f64>,
    u: &Vector3<f64>,
    v: &Vector3<f64>,
) -> bool {
    let to2 = |q: &Point3<f64>| ((q - origin).dot(u), (q - origin).dot(v));
    let (x, y) = to2(p);
    let mut inside = false;
    for i in 0..poly.len() {
        let (x0, y0) = to2(&poly[i]);
        let (x1, y1) = to2(&poly[(i + 1) % poly.len()]);
        if (y0 > y) != (y1 > y) && x < x0 + (y - y0) * (x1 - x0) / (y1 - y0) {
            inside = !inside;
        }
    }
    inside
}

/// The signed gap at each point of `truth` (the defect edge) to the cut edge `cut`.
pub fn signed_gaps(truth: &[Point3<f64>], cut: &[Point3<f64>]) -> Vec<f64> {
    if cut.len() < 3 {
        return Vec::new();
    }
    let (origin, u, v) = plane(cut);
    truth
        .iter()
        .map(|p| {
            let d = (0..cut.len())
                .map(|i| distance_to_segment(p, &cut[i], &cut[(i + 1) % cut.len()]))
                .fold(f64::INFINITY, f64::min);
            if inside(p, cut, &origin, &u, &v) {
                -d
            } else {
                d
            }
        })
        .collect()
}

/// Summarizes signed gaps.
pub fn summarize(gaps: &[f64]) -> Option<GapSummary> {
    if gaps.is_empty() {
        return None;
    }
    let n = gaps.len() as f64;
    let abs: Vec<f64> = gaps.iter().map(|g| g.abs()).collect();
    let mean = abs.iter().sum::<f64>() / n;
    let var = abs.iter().map(|a| (a - mean).powi(2)).sum::<f64>() / n;
    Some(GapSummary {
        points: gaps.len(),
        max_mm: abs.iter().copied().fold(0.0, f64::max),
        mean_mm: mean,
        std_mm: var.sqrt(),
        rms_mm: (gaps.iter().map(|g| g * g).sum::<f64>() / n).sqrt(),
        under_half_mm: abs.iter().filter(|&&a| a < 0.5).count() as f64 / n,
        under_1mm: abs.iter().filter(|&&a| a < 1.0).count() as f64 / n,
        under_2mm: abs.iter().filter(|&&a| a < 2.0).count() as f64 / n,
        too_large: gaps.iter().filter(|&&g| g < 0.0).count() as f64 / n,
        worst_interference_mm: gaps.iter().copied().fold(0.0, f64::min),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn circle(r: f64, n: usize) -> Vec<Point3<f64>> {
        (0..n)
            .map(|i| {
                let a = std::f64::consts::TAU * i as f64 / n as f64;
                Point3::new(r * a.cos(), r * a.sin(), 3.0)
            })
            .collect()
    }

    #[test]
    fn a_cut_smaller_by_an_offset_has_that_gap_everywhere() {
        let g = signed_gaps(&circle(25.0, 500), &circle(24.7, 4000));
        let s = summarize(&g).unwrap();
        assert!(
            (s.mean_mm - 0.3).abs() < 1e-3 && (s.max_mm - 0.3).abs() < 1e-3,
            "{s:?}"
        );
        assert_eq!(s.too_large, 0.0);
        assert_eq!(s.under_1mm, 1.0);
    }

    #[test]
    fn a_cut_larger_than_the_defect_is_negative_where_it_does_not_fit() {
        let g = signed_gaps(&circle(25.0, 500), &circle(25.4, 4000));
        let s = summarize(&g).unwrap();
        assert!(g.iter().all(|&x| (x + 0.4).abs() < 1e-3), "{s:?}");
        assert_eq!(s.too_large, 1.0);
        assert!((s.worst_interference_mm + 0.4).abs() < 1e-3);
    }
}
