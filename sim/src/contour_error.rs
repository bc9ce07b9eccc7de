//! How far a contour (the planner's edge, closed and in order) lies from the defect's true rim:
//! its mean and largest distance, and its offset across the edge (the offset a gap is made of).

use nalgebra::{Point3, Vector3};

use crate::gap::{closest_on_segment, distance_to_segment};
use crate::stats::median;

/// Distance from `p` to the nearest of `segments`.
fn to_segments(p: &Point3<f64>, segments: &[[Point3<f64>; 2]]) -> f64 {
    segments
        .iter()
        .map(|[a, b]| distance_to_segment(p, a, b))
        .fold(f64::INFINITY, f64::min)
}

/// The largest offset across the edge, as a robust sigma ([`ContourError::across_sigma_mm`]), of
/// the planner's fitted curve from the true rim over the development set, rounded up (the six
/// phantoms, 0.03 to 0.05 mm; the twelve SkullFix cases, 0.046 to 0.072 mm): the contour and
/// study tests fail where a case exceeds it, mm.
pub const MEASURED_ACROSS_SIGMA_MM: f64 = 0.075;

/// How far a contour lies from the true rim.
pub struct ContourError {
    /// Mean distance of its points to the rim, mm.
    pub mean_mm: f64,
    /// The largest distance either way (a point to the rim, a rim point to the contour), mm.
    pub max_mm: f64,
    /// Its points' offset from the rim across the edge (normal to the rim and to the defect's
    /// outward direction, the offset the gap is made of; not the CT table's height over the
    /// bone) as a robust sigma: 1.4826 times the median absolute deviation, mm.
    pub across_sigma_mm: f64,
}

/// How far `contour` (closed, in order) lies from `rim`, whose defect faces `outward`.
pub fn contour_error(
    contour: &[Point3<f64>],
    rim: &[[Point3<f64>; 2]],
    outward: &Vector3<f64>,
) -> ContourError {
    // Each point's nearest rim point, and the rim's direction there.
    let nearest: Vec<Option<(Point3<f64>, Vector3<f64>)>> = contour
        .iter()
        .map(|p| {
            rim.iter()
                .map(|[a, b]| (closest_on_segment(p, a, b), b - a))
                .min_by(|(x, _), (y, _)| (p - x).norm().total_cmp(&(p - y).norm()))
        })
        .collect();
    let forward: Vec<f64> = contour
        .iter()
        .zip(&nearest)
        .map(|(p, n)| n.map_or(f64::INFINITY, |(on, _)| (p - on).norm()))
        .collect();
    let closed: Vec<[Point3<f64>; 2]> = (0..contour.len())
        .map(|i| [contour[i], contour[(i + 1) % contour.len()]])
        .collect();
    let back = rim
        .iter()
        .map(|[a, _]| to_segments(a, &closed))
        .fold(0.0, f64::max);
    let across: Vec<f64> = contour
        .iter()
        .zip(&nearest)
        .filter_map(|(p, n)| {
            let (on, along) = (*n)?;
            let normal = along.cross(outward).try_normalize(1e-12)?;
            Some((p - on).dot(&normal))
        })
        .collect();
    let centre = median(&mut across.clone()).unwrap_or(0.0);
    let mut deviation: Vec<f64> = across.iter().map(|e| (e - centre).abs()).collect();
    ContourError {
        mean_mm: forward.iter().sum::<f64>() / forward.len().max(1) as f64,
        max_mm: forward.iter().copied().fold(back, f64::max),
        across_sigma_mm: 1.4826 * median(&mut deviation).unwrap_or(0.0),
    }
}
