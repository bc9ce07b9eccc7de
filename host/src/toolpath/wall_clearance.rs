//! The least outward lean of each station's flank that keeps it clear of the scanned wall below
//! the station, down to the implant's bottom.
//!
//! The flank is a straight line down the tool axis from the station's top point `P`. In the
//! station's cross-section (the plane of the insertion direction `d` and the outline's outward
//! normal `w`), a flank leaning out by `lean` (the tangent of its angle from `d`, toward the
//! waste) lies `h lean` inward of `P` at a depth `h` below it. A scanned wall point `q` at depth
//! `h = (P - q) . d` and outward offset `o = (q - P) . w` is cleared by the plan's clearance `c`
//! when `o + h lean >= c`, that is `lean >= (c - o) / h` (the top point is already `c` inside
//! the contour, so a flank along a straight wall needs only the wall's own lean). A wall fitted
//! near the top tells the bevel there; on thick bone the wall below can narrow the hole (a wall that curves in toward the dura), and a flank along the
//! top's fit then runs into it: the implant, wider there than the hole, jams.
//!
//! Beside the station the outline itself curves away from its tangent; wall points there are
//! measured from the outline (its bend from the neighbouring stations), so that a straight wall
//! under a curved outline asks for nothing. The scan is noisy, so the wall's offset is the
//! median of its points in each 0.5 mm band of depth (three points at least), and the lean a
//! station needs is the largest over its bands from 1 mm down (the lip above is rounded); the
//! result is the largest over five stations each way (a millimetre at the default 0.2 mm
//! spacing), then ramped (at most `RAMP_PER_MM` per millimetre along the path) so that the axis
//! turns smoothly.

use nalgebra::{Point3, Vector3};

use crate::spatial::PointIndex;
use crate::stats::median;

/// Half-width of a station's cross-section: wall points farther along the outline are another
/// station's, mm.
const SLAB_MM: f64 = 0.75;
/// Farthest a wall point may lie from the station's top point across the edge, mm.
const REACH_MM: f64 = 12.0;
/// A wall point counts when its normal faces into the hole from the station's side: its
/// component along the outline's outward normal is below minus this (the floor faces up, the
/// far wall the other way).
const FACING: f64 = 0.2;
/// Shallowest depth below the top point taken: above it the sawn lip is rounded, mm.
const FROM_DEPTH_MM: f64 = 1.0;
/// Points this close above the implant's bottom are the rounded corner where the wall meets
/// the floor the implant rests on (the dura), not the wall, mm.
const FLOOR_MM: f64 = 0.5;
/// Step between the depths queried, mm.
const STEP_MM: f64 = 0.5;
/// Wall points queried per depth.
const PER_DEPTH: usize = 24;
/// Points a depth band needs for its median to count.
const AGREEING: usize = 3;
/// Window along the path over which the largest lean is taken, stations each way.
const WINDOW_STATIONS: usize = 5;
/// Fastest change of the lean along the path, per mm: a tilt that jumps between neighbouring
/// stations makes the cutter sweep across the edge between them.
const RAMP_PER_MM: f64 = 0.1;

/// The least outward lean per station that keeps the flank `clearance_mm` inside the wall (0
/// where the wall asks for none or was not seen), from
/// the scan's points below the outer table with their normals (`wall`: the wall at any slope
/// and the floor; only points facing into the hole from the station's side count, and none
/// within `FLOOR_MM` of the implant's bottom).
/// `points` are the stations' top points, `outward` their outward normals in the plane across
/// `d`, `depths` how far down each station's flank the implant reaches (none: not known), `wall`
/// the scanned wall's points and `index` an index over them.
pub fn least_lean(
    points: &[Point3<f64>],
    outward: &[Vector3<f64>],
    d: &Vector3<f64>,
    depths: &[Option<f64>],
    wall: &[(Point3<f64>, Vector3<f64>)],
    index: &PointIndex,
    clearance_mm: f64,
) -> Vec<f64> {
    let n = points.len();
    let needed: Vec<f64> = (0..n)
        .map(|i| {
            let (p, w) = (points[i], outward[i]);
            let Some(bottom) = depths.get(i).copied().flatten() else {
                return 0.0;
            };
            let (before, after) = (points[(i + n - 1) % n], points[(i + 1) % n]);
            let along = (after - before)
                .try_normalize(1e-12)
                .unwrap_or_else(Vector3::zeros);
            // The outline's own bend: beside the station it curves away from its tangent, and a
            // wall point there is measured from the outline, not from the tangent.
            let half = ((after - before).norm() / 2.0).max(1e-9);
            let bend = (after - 2.0 * p.coords + before.coords).coords.dot(&w) / (half * half);
            let mut ids: Vec<u32> = Vec::new();
            let bottom = bottom - FLOOR_MM;
            let mut h = FROM_DEPTH_MM;
            while h <= bottom {
                ids.extend(index.nearest_k(&(p - h * d), PER_DEPTH));
                h += STEP_MM;
            }
            ids.sort_unstable();
            ids.dedup();
            // The wall's offset per depth band: the median of the band's points, so that the
            // scan's noise does not read as a wall leaning in.
            let mut bands: std::collections::BTreeMap<i64, Vec<f64>> = Default::default();
            for r in ids
                .iter()
                .map(|&k| wall[k as usize])
                .filter(|(_, normal)| normal.dot(&w) < -FACING)
                .map(|(q, _)| q - p)
                .filter(|r| r.dot(&along).abs() <= SLAB_MM && r.dot(&w).abs() <= REACH_MM)
            {
                let depth = -r.dot(d);
                if (FROM_DEPTH_MM..=bottom).contains(&depth) {
                    let offset = r.dot(&w) - bend * r.dot(&along).powi(2) / 2.0;
                    bands
                        .entry((depth / STEP_MM).floor() as i64)
                        .or_default()
                        .push(offset);
                }
            }
            bands
                .iter_mut()
                .filter(|(_, offsets)| offsets.len() >= AGREEING)
                .filter_map(|(band, offsets)| {
                    let depth = (*band as f64 + 0.5) * STEP_MM;
                    median(offsets).map(|o| (clearance_mm - o) / depth)
                })
                .fold(0.0, f64::max)
        })
        .collect();
    // Index i + j - WINDOW_STATIONS around the loop, for j in 0..=2 WINDOW_STATIONS.
    let back = n - WINDOW_STATIONS % n.max(1);
    let mut lean: Vec<f64> = (0..n)
        .map(|i| {
            (0..=2 * WINDOW_STATIONS)
                .map(|j| needed[(i + j + back) % n])
                .fold(0.0, f64::max)
        })
        .collect();
    // Ramps: the lean changes by at most RAMP_PER_MM per millimetre of path, never below what
    // a station needs (twice round the loop each way, so that a ramp crosses the start).
    let step = |i: usize, j: usize| (points[i] - points[j]).norm() * RAMP_PER_MM;
    for _ in 0..2 {
        for i in 0..n {
            let before = (i + n - 1) % n;
            lean[i] = lean[i].max(lean[before] - step(i, before));
        }
        for i in (0..n).rev() {
            let after = (i + 1) % n;
            lean[i] = lean[i].max(lean[after] - step(i, after));
        }
    }
    lean
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::TAU;

    /// A round hole of radius 20 mm at the top (z = 0) whose wall curves in to 19 mm at 6 mm
    /// depth (radius `20 - h^2 / 36`), scanned as points: a flank from the top edge must lean
    /// out by `h / 36` to clear it at depth `h`, so by 5.5 / 36 down to half a millimetre above
    /// the implant's bottom at 6 mm, and by nothing on a straight wall.
    #[test]
    fn a_wall_that_narrows_below_makes_the_flank_lean_out_to_clear_it() {
        let radius = |h: f64| 20.0 - h * h / 36.0;
        let wall: Vec<(Point3<f64>, Vector3<f64>)> = (0..=60)
            .flat_map(|k| {
                let h = 0.1 * k as f64;
                (0..1257).map(move |j| {
                    let t = TAU * j as f64 / 1257.0;
                    let inward = -Vector3::new(t.cos(), t.sin(), 0.0);
                    (
                        Point3::new(radius(h) * t.cos(), radius(h) * t.sin(), -h),
                        inward,
                    )
                })
            })
            .collect();
        let count = 628;
        let points: Vec<Point3<f64>> = (0..count)
            .map(|i| {
                let t = TAU * i as f64 / count as f64;
                Point3::new(20.0 * t.cos(), 20.0 * t.sin(), 0.0)
            })
            .collect();
        let outward: Vec<Vector3<f64>> = points.iter().map(|p| p.coords.normalize()).collect();
        // The lean at `stations` over `wall`, down to `bottom`, keeping `clearance`.
        let lean = |stations: &[Point3<f64>],
                    wall: &[(Point3<f64>, Vector3<f64>)],
                    bottom: f64,
                    clearance: f64| {
            let at: Vec<Point3<f64>> = wall.iter().map(|(p, _)| *p).collect();
            let index = PointIndex::new(&at).unwrap();
            let depths = vec![Some(bottom); stations.len()];
            least_lean(
                stations,
                &outward,
                &Vector3::z(),
                &depths,
                wall,
                &index,
                clearance,
            )
        };
        for l in &lean(&points, &wall, 6.0, 0.0) {
            assert!((l - 5.5 / 36.0).abs() < 0.01, "lean {l}");
        }
        // Down to 3 mm only (a thinner implant): the deepest band is 2 to 2.5 mm, 2.25 / 36.
        let thin = lean(&points, &wall, 3.0, 0.0);
        assert!(
            thin.iter().all(|l| (l - 2.25 / 36.0).abs() < 0.01),
            "{:?}",
            &thin[..3]
        );
        // A straight wall asks for nothing.
        let straight: Vec<(Point3<f64>, Vector3<f64>)> = wall
            .iter()
            .map(|(q, n)| {
                let r = Vector3::new(q.x, q.y, 0.0).normalize() * 20.0;
                (Point3::new(r.x, r.y, q.z), *n)
            })
            .collect();
        let upright = lean(&points, &straight, 6.0, 0.0);
        assert!(
            upright.iter().all(|l| l.abs() < 2e-3),
            "{:?}",
            &upright[..3]
        );
        // Stations 0.3 mm inside the straight wall keep that clearance with no lean; asked for
        // 0.4 mm they lean out to find it at the shallowest band (1 to 1.5 mm down).
        let inset: Vec<Point3<f64>> = points.iter().map(|p| p * (19.7 / 20.0)).collect();
        for (clearance, expected) in [(0.3, 0.0), (0.4, 0.1 / 1.25)] {
            let kept = lean(&inset, &straight, 6.0, clearance);
            assert!(
                kept.iter().all(|l| (l - expected).abs() < 5e-3),
                "clearance {clearance}: {:?}",
                &kept[..3]
            );
        }
    }
}
