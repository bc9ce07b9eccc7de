//! The gap the plan predicts between the cut implant and the defect, at the implant's top and
//! bottom faces: for every defect-edge point, the distance to the planned cut edge at that face.
//!
//! The planned cut edge at the top is the polyline of contour points the cutter's flank passes
//! through; at the bottom it is the same flank lines followed down the tool axis to the implant's
//! thickness. The defect edge at the top is the extracted contour; at the bottom, the scanned wall at
//! the same depth. Statistics: max, mean, standard deviation, RMS, and the fractions under 1 and
//! 2 mm (the figures the seed paper reports).

use nalgebra::Point3;
use serde::Serialize;

/// Gap statistics over a set of edge points, mm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GapStats {
    /// Points scored.
    pub points: usize,
    /// Largest gap.
    pub max_mm: f64,
    /// Mean gap.
    pub mean_mm: f64,
    /// Standard deviation.
    pub std_mm: f64,
    /// Root mean square.
    pub rms_mm: f64,
    /// Fraction of points with a gap under 1 mm.
    pub under_1mm: f64,
    /// Fraction under 2 mm.
    pub under_2mm: f64,
}

impl GapStats {
    /// Statistics of `gaps` (all finite; `None` when empty).
    pub fn of(gaps: &[f64]) -> Option<Self> {
        if gaps.is_empty() {
            return None;
        }
        let n = gaps.len() as f64;
        let mean = gaps.iter().sum::<f64>() / n;
        let rms = (gaps.iter().map(|g| g * g).sum::<f64>() / n).sqrt();
        Some(Self {
            points: gaps.len(),
            max_mm: gaps.iter().copied().fold(0.0, f64::max),
            mean_mm: mean,
            std_mm: (gaps.iter().map(|g| (g - mean).powi(2)).sum::<f64>() / n).sqrt(),
            rms_mm: rms,
            under_1mm: gaps.iter().filter(|&&g| g < 1.0).count() as f64 / n,
            under_2mm: gaps.iter().filter(|&&g| g < 2.0).count() as f64 / n,
        })
    }
}

/// Distance from `p` to the closed polyline `line`.
pub fn distance_to_closed_polyline(p: &Point3<f64>, line: &[Point3<f64>]) -> f64 {
    (0..line.len())
        .map(|i| {
            let (a, b) = (line[i], line[(i + 1) % line.len()]);
            let ab = b - a;
            let t = if ab.norm_squared() > 0.0 {
                ((p - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0)
            } else {
                0.0
            };
            (a + t * ab - p).norm()
        })
        .fold(f64::INFINITY, f64::min)
}

/// The gaps of `edge` points to the planned cut edge `planned`, with their statistics.
pub fn predict(edge: &[Point3<f64>], planned: &[Point3<f64>]) -> (Vec<f64>, Option<GapStats>) {
    let gaps: Vec<f64> = edge
        .iter()
        .map(|p| distance_to_closed_polyline(p, planned))
        .collect();
    let stats = GapStats::of(&gaps);
    (gaps, stats)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_known_offset_is_the_gap() {
        // Planned edge: a 30 mm circle; defect edge 0.4 mm outside it everywhere.
        let circle = |r: f64, n: usize| -> Vec<Point3<f64>> {
            (0..n)
                .map(|i| {
                    let t = std::f64::consts::TAU * i as f64 / n as f64;
                    Point3::new(r * t.cos(), r * t.sin(), 0.0)
                })
                .collect()
        };
        let (gaps, stats) = predict(&circle(30.4, 500), &circle(30.0, 2000));
        let s = stats.unwrap();
        assert!(
            (s.mean_mm - 0.4).abs() < 1e-3 && (s.max_mm - 0.4).abs() < 1e-3,
            "{s:?}"
        );
        assert!(s.std_mm < 1e-3 && (s.rms_mm - 0.4).abs() < 1e-3);
        assert_eq!((s.under_1mm, s.under_2mm), (1.0, 1.0));
        assert_eq!(gaps.len(), 500);
        let far = GapStats::of(&[0.5, 1.5, 2.5, 3.5]).unwrap();
        assert_eq!((far.under_1mm, far.under_2mm), (0.25, 0.5));
        assert!(GapStats::of(&[]).is_none());
    }
}
