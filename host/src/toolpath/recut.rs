//! A correcting pass after a cut: the stretches of the outline where the cut implant is still
//! larger than planned, measured on its edge.
//!
//! The measured top edge (implant frame: a scan of the cut implant registered to its model, or
//! `kerf-sim cut`'s `top_edge.csv`) is compared with the planned top edge, the stations:
//! 1. **The cell's systematic error**: the rigid motion that carries the planned edge onto the
//!    measured one, by point-to-point ICP from the identity (each station to its nearest measured
//!    point). A cell that cut the whole outline off by a localization or tool error cuts the recut
//!    off by the same: the recut is aimed through this motion's inverse.
//! 2. **Too large**: how far the measured edge lies outward of each station, along the outline's
//!    outward normal there (the nearest measured point's offset). Beyond the threshold (half the
//!    clearance, at least [`MIN_THRESHOLD_MM`]) the implant has used up more than half of the
//!    margin the error budget left it, and the station is recut.
//! 3. **The stretches**: runs of such stations, widened by [`OVERLAP_MM`] each way (the recut
//!    blends into the edge already right) and merged where they come closer than that; the whole
//!    outline as one stretch where they meet around it.

use nalgebra::{Point3, Vector3};
use serde::Serialize;

use super::path::Stretch;
use crate::frames::{Implant, Rigid};
use crate::registration::landmarks::fit_rigid;
use crate::spatial::PointIndex;

/// The smallest excess over the plan that is recut, mm: below it the measurement's own error.
pub const MIN_THRESHOLD_MM: f64 = 0.05;
/// How far each recut stretch goes on past its too-large stations each way, mm.
pub const OVERLAP_MM: f64 = 3.0;
/// ICP iterations fitting the systematic error.
const ICP_ITERATIONS: usize = 50;

/// What the measured edge says.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RecutReport {
    /// The cell's systematic error, the rigid motion from the planned edge to the measured one:
    /// how far it moves the outline's centre, mm.
    pub offset_mm: f64,
    /// Its rotation, degrees.
    pub rotation_deg: f64,
    /// Stations whose excess over the plan exceeded the threshold.
    pub stations_too_large: usize,
    /// The largest excess, mm.
    pub worst_mm: f64,
    /// The threshold, mm.
    pub threshold_mm: f64,
    /// Where the recut goes.
    pub stretches: Vec<Stretch>,
    /// Their length, mm.
    pub recut_mm: f64,
    /// The outline's length, mm.
    pub outline_mm: f64,
}

/// The recut of a measured edge.
#[derive(Debug, Clone)]
pub struct Recut {
    /// The measured edge as the planned one moved rigidly: `measured ≈ error · planned`.
    pub error: Rigid<Implant, Implant>,
    /// Each station's excess over the plan, mm (negative: the implant is smaller there).
    pub excess_mm: Vec<f64>,
    /// The report.
    pub report: RecutReport,
}

/// Why no recut could be worked out.
#[derive(Debug, Clone, PartialEq)]
pub enum RecutError {
    /// Too few measured edge points, or not finite.
    BadEdge(String),
    /// The measured edge is far from the plan (another implant, another frame).
    TooFar {
        /// The median distance from a station to the measured edge, mm.
        median_mm: f64,
    },
}

impl std::fmt::Display for RecutError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RecutError::BadEdge(why) => write!(f, "the measured edge: {why}"),
            RecutError::TooFar { median_mm } => write!(
                f,
                "the measured edge lies {median_mm:.1} mm from the planned one (median): not this \
                 plan's cut, or not in the implant frame; measure the cut implant registered to \
                 its model"
            ),
        }
    }
}

impl std::error::Error for RecutError {}

/// Farthest the measured edge may lie from the planned one and still be its cut, mm (median).
const MAX_MEDIAN_MM: f64 = 3.0;

/// The recut: `planned` the stations in path order, `outward` their outward normals along the
/// top (unit), `measured` the measured top edge, `clearance_mm` the plan's clearance and
/// `spacing_mm` the stations' spacing.
pub fn recut(
    planned: &[Point3<f64>],
    outward: &[Vector3<f64>],
    measured: &[Point3<f64>],
    clearance_mm: f64,
    spacing_mm: f64,
) -> Result<Recut, RecutError> {
    if measured.len() < 3 || !measured.iter().all(|p| p.iter().all(|c| c.is_finite())) {
        return Err(RecutError::BadEdge(format!(
            "{} points, or some not finite: a closed edge needs at least three finite points",
            measured.len()
        )));
    }
    let index = PointIndex::new(measured).map_err(|e| RecutError::BadEdge(e.to_string()))?;
    let mut distances: Vec<f64> = planned.iter().map(|p| index.nearest(p).1.sqrt()).collect();
    distances.sort_by(f64::total_cmp);
    let median_mm = distances.get(distances.len() / 2).copied().unwrap_or(0.0);
    if median_mm > MAX_MEDIAN_MM {
        return Err(RecutError::TooFar { median_mm });
    }
    let mut error: Rigid<Implant, Implant> = Rigid::identity();
    for _ in 0..ICP_ITERATIONS {
        let moved: Vec<Point3<f64>> = planned.iter().map(|p| error.apply(p)).collect();
        let nearest: Vec<Point3<f64>> = moved
            .iter()
            .map(|p| measured[index.nearest(p).0 as usize])
            .collect();
        let Ok(step) = fit_rigid::<Implant, Implant>(&moved, &nearest) else {
            break;
        };
        error = step.transform * error;
        let (turned_deg, moved_mm) = step.transform.difference(&Rigid::identity());
        if moved_mm < 1e-6 && turned_deg < 1e-6 {
            break;
        }
    }
    let excess_mm: Vec<f64> = planned
        .iter()
        .zip(outward)
        .map(|(p, w)| (measured[index.nearest(p).0 as usize] - p).dot(w))
        .collect();
    let threshold_mm = (0.5 * clearance_mm).max(MIN_THRESHOLD_MM);
    let n = planned.len();
    let too_large: Vec<bool> = excess_mm.iter().map(|e| *e > threshold_mm).collect();
    let reach = (OVERLAP_MM / spacing_mm).ceil() as usize;
    let stretches = widened_runs(&too_large, reach);
    let recut_mm = stretches
        .iter()
        .map(|s| s.stations(n).count().saturating_sub(1) as f64 * spacing_mm)
        .sum();
    let (rotation_deg, _) = error.difference(&Rigid::identity());
    let centre = Point3::from(planned.iter().map(|p| p.coords).sum::<Vector3<f64>>() / n as f64);
    let offset_mm = (error.apply(&centre) - centre).norm();
    Ok(Recut {
        error,
        report: RecutReport {
            offset_mm,
            rotation_deg,
            stations_too_large: too_large.iter().filter(|t| **t).count(),
            worst_mm: excess_mm.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            threshold_mm,
            stretches,
            recut_mm,
            outline_mm: n as f64 * spacing_mm,
        },
        excess_mm,
    })
}

/// The runs of `marked` stations around a closed outline, each widened by `reach` stations both
/// ways, those that then touch or overlap merged; one stretch around the whole outline (from
/// station 0 back to it) when they cover it.
fn widened_runs(marked: &[bool], reach: usize) -> Vec<Stretch> {
    let n = marked.len();
    if n == 0 || !marked.contains(&true) {
        return Vec::new();
    }
    // Widening is a dilation around the loop: a station is covered when a marked one lies within
    // `reach` of it.
    let reach = reach.min(n);
    let covered: Vec<bool> = (0..n)
        .map(|i| (0..=2 * reach).any(|k| marked[(i + n + k - reach) % n]))
        .collect();
    let Some(gap) = (0..n).find(|&i| !covered[i]) else {
        return vec![Stretch { first: 0, last: n }];
    };
    // Walk once around from just after an uncovered station: no run crosses the walk's start.
    let mut runs = Vec::new();
    let mut open: Option<usize> = None;
    for k in gap + 1..=gap + n {
        match (covered[k % n], open) {
            (true, None) => open = Some(k),
            (false, Some(first)) => {
                runs.push(Stretch { first, last: k - 1 });
                open = None;
            }
            _ => {}
        }
    }
    // Stations counted from the walk's start: bring each run's first back below n.
    let mut runs: Vec<Stretch> = runs
        .into_iter()
        .map(|s| Stretch {
            first: s.first % n,
            last: s.last - (s.first - s.first % n),
        })
        .collect();
    runs.sort_by_key(|s| s.first);
    runs
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Translation3};

    /// A circle of radius 20 in the plane z = 0, `n` stations, with its outward normals.
    fn circle(n: usize) -> (Vec<Point3<f64>>, Vec<Vector3<f64>>) {
        (0..n)
            .map(|i| {
                let t = std::f64::consts::TAU * i as f64 / n as f64;
                let w = Vector3::new(t.cos(), t.sin(), 0.0);
                (Point3::from(20.0 * w), w)
            })
            .unzip()
    }

    #[test]
    fn a_shifted_cut_is_found_as_the_shift_and_recut_on_its_too_large_side() {
        let (planned, outward) = circle(628);
        let shift = Vector3::new(0.3, 0.0, 0.0);
        let measured: Vec<Point3<f64>> = circle(2000).0.iter().map(|p| p + shift).collect();
        let r = recut(&planned, &outward, &measured, 0.2, 0.2).unwrap();
        let found = r.error.apply(&Point3::origin()).coords;
        assert!((found - shift).norm() < 0.005, "{found:?}");
        assert!(r.report.rotation_deg < 0.01, "{}", r.report.rotation_deg);
        // Too large by more than 0.1 mm (half the clearance) where cos t > 1/3: t within ±70.5°.
        assert_eq!(r.report.stretches.len(), 1, "{:?}", r.report.stretches);
        let expected = 2.0 * (1.0f64 / 3.0).acos() * 20.0 + 2.0 * OVERLAP_MM;
        assert!(
            (r.report.recut_mm - expected).abs() < 1.0,
            "{} mm, expected {expected:.1}",
            r.report.recut_mm
        );
        assert!((r.report.worst_mm - 0.3).abs() < 0.01);
        let s = r.report.stretches[0];
        let stations: Vec<usize> = s.stations(planned.len()).collect();
        assert!(stations.contains(&0), "the stretch is about t = 0");
        assert!(stations.iter().all(|&i| r.excess_mm[i] > 0.0));
    }

    #[test]
    fn a_rotated_and_shifted_edge_is_found_as_that_motion() {
        let (planned, outward) = circle(628);
        // An elongated outline so that the rotation is seen.
        let squash = |p: &Point3<f64>| Point3::new(p.x * 1.5, p.y, p.z);
        let planned: Vec<Point3<f64>> = planned.iter().map(squash).collect();
        let motion = nalgebra::Isometry3::from_parts(
            Translation3::new(0.1, -0.2, 0.0),
            Rotation3::from_axis_angle(&Vector3::z_axis(), 0.5f64.to_radians()).into(),
        );
        let measured: Vec<Point3<f64>> =
            circle(3000).0.iter().map(|p| motion * squash(p)).collect();
        let r = recut(&planned, &outward, &measured, 0.2, 0.2).unwrap();
        assert!(
            (r.report.rotation_deg - 0.5).abs() < 0.02,
            "{}",
            r.report.rotation_deg
        );
        let p = Point3::new(30.0, 0.0, 0.0);
        assert!((r.error.apply(&p) - motion * p).norm() < 0.01);
    }

    #[test]
    fn an_edge_within_the_threshold_asks_for_nothing() {
        let (planned, outward) = circle(628);
        let measured: Vec<Point3<f64>> = circle(2000)
            .0
            .iter()
            .map(|p| p + 0.04 * (p.coords / 20.0))
            .collect();
        let r = recut(&planned, &outward, &measured, 0.0, 0.2).unwrap();
        assert!(r.report.stretches.is_empty());
        assert_eq!(r.report.stations_too_large, 0);
    }

    #[test]
    fn an_edge_of_another_part_is_refused() {
        let (planned, outward) = circle(100);
        let far: Vec<Point3<f64>> = planned
            .iter()
            .map(|p| p + Vector3::new(10.0, 0.0, 0.0))
            .collect();
        assert!(matches!(
            recut(&planned, &outward, &far, 0.2, 0.2),
            Err(RecutError::TooFar { .. })
        ));
        assert!(matches!(
            recut(&planned, &outward, &far[..2], 0.2, 0.2),
            Err(RecutError::BadEdge(_))
        ));
    }

    #[test]
    fn runs_widen_merge_and_wrap() {
        let mut marked = vec![false; 100];
        for i in [10, 11, 12, 20, 98, 99, 0] {
            marked[i] = true;
        }
        // 10..12 and 20 merge once widened by 4; 98..0 wraps around station 0.
        assert_eq!(
            widened_runs(&marked, 4),
            vec![
                Stretch { first: 6, last: 24 },
                Stretch {
                    first: 94,
                    last: 104
                }
            ]
        );
        assert_eq!(
            widened_runs(&[true, false, false], 1),
            vec![Stretch { first: 0, last: 3 }]
        );
        assert!(widened_runs(&[false; 5], 3).is_empty());
    }
}
