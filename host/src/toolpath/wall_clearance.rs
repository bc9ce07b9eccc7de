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
//! near the top tells the bevel there; on thick bone the wall below can narrow the hole (a wall
//! that ramps in toward the dura, or curves in), and a flank along the top's fit then runs into
//! it: the implant, wider there than the hole, jams.
//!
//! Each wall point is the wall of the station whose flank passes nearest it, among the stations
//! it faces (round a corner the next side's flanks crowd round it). A wall that ramps
//! in lies far inward of its station at depth, and where the outline turns a corner the next
//! side's wall crosses a station's cross-section: only the nearest flank tells which station a
//! point asks. The flanks move with the leans they are given, so the attribution is made again
//! from the leans found, three times. The scan is noisy and sparse, so the wall's offset is
//! the median, in each 0.5 mm band of depth (three points at least), of the points of the
//! station and its neighbours within 0.8 mm, and the lean a station needs is the largest over
//! its bands from 1 mm down (the lip above is rounded) to the implant's bottom, where the trend
//! of the deepest bands is carried down (the points beside the bottom face are the floor).
//! Where the deepest band seen lies `h` down and the bottom `H`, the chord from the top point is
//! carried `H / h` times its length, and its ends' errors with it (the scan's noise at the edge,
//! `TopEdge::sigma_mm`): the lean takes three sigmas of that beyond what the clearance covers.
//! Below its deepest band the wall is taken to go on along that chord, so where the cap stops a
//! flank short of it, the overlap is taken at the bottom.
//! Where the scan saw no wall below a station (a shadow), the wall either side tells it, across
//! up to 20 mm. The result is the largest over five stations each way (a millimetre at the
//! default 0.2 mm spacing), then ramped (at most `RAMP_PER_MM` per millimetre along the path) so
//! that the axis turns smoothly, and capped at what the tool may lean (`toolpath::lean_limit`,
//! the tool's tilt); where the wall asks more, the overlap left says by how much.

use std::collections::BTreeMap;

use nalgebra::{Point3, Vector3};
use parry3d_f64::query::PointQuery;
use parry3d_f64::shape::TriMesh as ParryMesh;
use rayon::prelude::*;

use crate::spatial::PointIndex;
use crate::stats::median;

/// Farthest a wall point may lie inward of its station's flank, mm: farther, it is not the
/// wall (a stray point, or the far side of a narrow neck).
const REACH_MM: f64 = 12.0;
/// A wall point counts when its normal faces into the hole from its station's side: its
/// component along the outline's outward normal is below minus this (the floor faces up, the
/// far wall the other way).
const FACING: f64 = 0.2;
/// Shallowest depth below the top point taken: above it the sawn lip is rounded, mm.
const FROM_DEPTH_MM: f64 = 1.0;
/// Scanned points this close to the implant's surface are the floor the implant rests on (the
/// dura, under its bottom face) or the rounded corner where the wall meets it, not the wall, mm.
pub const FLOOR_MM: f64 = 0.5;
/// Height of a depth band, mm.
const STEP_MM: f64 = 0.5;
/// Spacing of the flank samples a wall point is matched to, along the insertion direction, mm.
const SAMPLE_MM: f64 = 0.25;
/// How many flank samples nearest a wall point are searched, in turn, for the first whose
/// station it faces: near a corner the next side's flanks crowd round it.
const CANDIDATES: [usize; 3] = [32, 128, 512];
/// Attributions of the wall to the flanks, each from the leans the last one found.
const ROUNDS: usize = 3;
/// Stations each way whose wall points a station's bands pool (0.8 mm at the default 0.2 mm
/// spacing): a scan has a few points per station.
const POOL_STATIONS: usize = 4;
/// Points a depth band needs for its median to count.
const AGREEING: usize = 3;
/// Longest stretch of unseen wall across which the seen wall's ask is carried, mm.
const UNSEEN_MM: f64 = 20.0;
/// Window along the path over which the largest lean is taken, stations each way.
const WINDOW_STATIONS: usize = 5;
/// Fastest change of the lean along the path, per mm: a tilt that jumps between neighbouring
/// stations makes the cutter sweep across the edge between them.
const RAMP_PER_MM: f64 = 0.1;
/// Most an inset changes per millimetre of outline (about 11 degrees off the contour).
pub const INSET_RAMP_PER_MM: f64 = 0.2;

/// The planned top edge as the wall's clearance needs it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TopEdge<'a> {
    /// How far the stations lie inside the contour, mm.
    pub clearance_mm: f64,
    /// Each station's error across the edge from the contour alone (the error budget's contour
    /// term), one sigma, mm; none: 0.
    pub sigma_mm: &'a [f64],
}

/// A wall point matched to its station's flank: the station, the depth band, and the point's
/// depth below the station's top point and offset out from it, mm.
struct Matched {
    station: usize,
    band: i64,
    depth: f64,
    offset: f64,
}

/// What the scan shows of one station's wall.
#[derive(Debug, Clone, PartialEq)]
struct SeenWall {
    /// (depth, offset) per band, shallowest first, the trend carried to the bottom last.
    bands: Vec<(f64, f64)>,
    /// The deepest band measured: its depth, mm, and how many points its median is of.
    deepest: Option<(f64, usize)>,
}

/// What the scanned wall asks of each station's flank.
#[derive(Debug, Clone, PartialEq)]
pub struct WallClearance {
    /// The least outward lean (tangent of the angle from the insertion direction), at most the
    /// station's cap.
    pub lean: Vec<f64>,
    /// How far the wall still lies inside the flank at that lean, beyond the clearance (0 where
    /// the lean clears it), mm: where the wall narrows the hole faster than the tool can lean,
    /// the implant meets it there.
    pub overlap_mm: Vec<f64>,
}

/// The least outward lean per station that keeps the flank `top.clearance_mm` inside the wall
/// (0 where the wall asks for none or was not seen), and more where the scan saw the wall only
/// partway down (the chord's error carried to the bottom, from `top.sigma_mm`:
/// `unseen_margin`), from the scan's points below the outer table
/// with their normals (`wall`, as [`off_the_implant_surface`] keeps them: the wall at any
/// slope). `points` are the stations' top points, `outward` their outward normals in the plane
/// across `d`, `depths` how far down each station's flank the implant reaches (none: not known),
/// `max_lean` the most each may lean (the tool's tilt); where the wall asks more than that,
/// [`WallClearance::overlap_mm`] says by how much.
pub fn least_lean(
    points: &[Point3<f64>],
    outward: &[Vector3<f64>],
    d: &Vector3<f64>,
    depths: &[Option<f64>],
    wall: &[(Point3<f64>, Vector3<f64>)],
    max_lean: &[f64],
    top: &TopEdge<'_>,
) -> WallClearance {
    let n = points.len();
    let cap = |i: usize| max_lean.get(i).copied().unwrap_or(f64::INFINITY).max(0.0);
    // What a station's band (depth h, offset o) asks of a flank leaning `lean`: the lean that
    // clears it, and how far it lies inside a flank at `lean`.
    let asks = |bands: &[(f64, f64)], f: &dyn Fn(f64, f64) -> f64| {
        bands.iter().map(|&(h, o)| f(h, o)).fold(0.0, f64::max)
    };
    let mut lean = vec![0.0; n];
    let mut seen = Vec::new();
    for _ in 0..ROUNDS {
        seen = wall_bands(points, outward, d, depths, wall, &lean);
        let needed: Vec<Option<f64>> = seen
            .iter()
            .enumerate()
            .map(|(i, s)| {
                let bottom = depths.get(i).copied().flatten();
                let sigma = top.sigma_mm.get(i).copied().unwrap_or(0.0);
                (!s.bands.is_empty()).then(|| {
                    asks(&s.bands, &|h, o| (top.clearance_mm - o) / h)
                        + unseen_margin(s, bottom, sigma)
                })
            })
            .collect();
        lean = smoothed(points, &across_unseen(points, &needed), RAMP_PER_MM)
            .iter()
            .enumerate()
            .map(|(i, l)| l.min(cap(i)))
            .collect();
    }
    // The wall below a band is taken to go on along the line from the contour through it (the
    // lean the band asks assumes it), so a flank capped short of that lean is overlapped most at
    // the implant's bottom.
    let overlap_mm: Vec<f64> = seen
        .iter()
        .zip(&lean)
        .enumerate()
        .map(|(i, (s, l))| {
            let bottom = depths.get(i).copied().flatten();
            asks(&s.bands, &|h, o| {
                let down = bottom.map_or(h, |bottom| bottom.max(h));
                down * ((top.clearance_mm - o) / h - l)
            })
        })
        .collect();
    WallClearance { lean, overlap_mm }
}

/// The lean that covers the error of the chord carried below the deepest band the scan saw: a
/// lean from the top point to a band `h` down is off by the two ends' error over `h`, so at the
/// implant's `bottom` the flank is off by `bottom / h` times it. The clearance covers three
/// sigmas of it once (at the top point); the rest, spread over the bottom's depth, is the lean
/// this adds: `3 sigma (1/h - 1/bottom)`. `sigma` is the top point's (`top_sigma_mm`, the scan's
/// noise at the edge) and the band's median of `k` points of the same scan in quadrature,
/// `top_sigma_mm sqrt(1 + 1.2533^2 / k)`. None where the wall was seen to the bottom.
fn unseen_margin(seen: &SeenWall, bottom: Option<f64>, top_sigma_mm: f64) -> f64 {
    match (seen.deepest, bottom) {
        (Some((h, k)), Some(bottom)) if bottom > h && h > 0.0 && k > 0 => {
            let sigma = top_sigma_mm * (1.0 + 1.2533f64.powi(2) / k as f64).sqrt();
            3.0 * sigma * (1.0 / h - 1.0 / bottom)
        }
        _ => 0.0,
    }
}

/// `needed` per station with the stations whose wall the scan did not see (none) given the
/// ask of the seen wall on either side, interpolated along the path, across at most
/// [`UNSEEN_MM`] (a wall hidden under a shadow or an overhang is most likely the wall beside
/// it); 0 across longer stretches or where nothing was seen.
fn across_unseen(points: &[Point3<f64>], needed: &[Option<f64>]) -> Vec<f64> {
    let n = needed.len();
    let Some(start) = (0..n).find(|&i| needed[i].is_some()) else {
        return vec![0.0; n];
    };
    let mut out: Vec<f64> = needed.iter().map(|v| v.unwrap_or(0.0)).collect();
    let mut k = 0;
    while k < n {
        let i = (start + k) % n;
        // The next seen station after i, and the path length to it.
        let mut gap = Vec::new();
        let mut length = 0.0;
        let mut j = (i + 1) % n;
        while needed[j].is_none() {
            length += (points[j] - points[(j + n - 1) % n]).norm();
            gap.push(j);
            j = (j + 1) % n;
        }
        length += (points[j] - points[(j + n - 1) % n]).norm();
        if !gap.is_empty() && length <= UNSEEN_MM {
            let (a, b) = (out[i], out[j]);
            let mut along = 0.0;
            for &g in &gap {
                along += (points[g] - points[(g + n - 1) % n]).norm();
                out[g] = a + (b - a) * along / length;
            }
        }
        k += gap.len() + 1;
    }
    out
}

/// The median offset of each station's own wall points per depth band, as (depth, offset),
/// each point matched to the flank (as `lean` places them) that passes nearest it.
fn wall_bands(
    points: &[Point3<f64>],
    outward: &[Vector3<f64>],
    d: &Vector3<f64>,
    depths: &[Option<f64>],
    wall: &[(Point3<f64>, Vector3<f64>)],
    lean: &[f64],
) -> Vec<SeenWall> {
    let n = points.len();
    // Every flank sampled down its depth: (station, point).
    let samples: Vec<(usize, Point3<f64>)> = (0..n)
        .flat_map(|i| {
            let bottom = depths.get(i).copied().flatten().unwrap_or(0.0);
            let count = (bottom / SAMPLE_MM).floor().max(0.0) as usize;
            let (p, w, l) = (points[i], outward[i], lean[i]);
            (0..=count).map(move |k| {
                let h = k as f64 * SAMPLE_MM;
                (i, p - h * d - h * l * w)
            })
        })
        .collect();
    let at: Vec<Point3<f64>> = samples.iter().map(|(_, q)| *q).collect();
    let Ok(index) = PointIndex::new(&at) else {
        let unseen = SeenWall {
            bands: Vec::new(),
            deepest: None,
        };
        return vec![unseen; n];
    };
    // Each wall point's station, depth band and (depth, offset), matched in parallel and
    // gathered in the wall's order.
    let matched: Vec<Option<Matched>> = wall
        .par_iter()
        .map(|(q, normal)| {
            if !faces_across(normal, d) {
                return None;
            }
            // The nearest flank on whose side the point faces (a corner's next side is not it):
            // the nearest sample when it faces (most points), else the first among the nearest
            // samples, more of them asked while none is.
            let faces = |(i, _): &(usize, Point3<f64>)| normal.dot(&outward[*i]) < -FACING;
            let faced = |k: usize| {
                index
                    .nearest_k(q, k)
                    .into_iter()
                    .map(|k| samples[k as usize])
                    .find(faces)
            };
            let nearest = samples[index.nearest(q).0 as usize];
            let (i, sample) = Some(nearest)
                .filter(faces)
                .or_else(|| CANDIDATES.iter().find_map(|&k| faced(k)))?;
            let (p, w) = (points[i], outward[i]);
            let bottom = depths.get(i).copied().flatten()?;
            let r = q - p;
            let (depth, offset) = (-r.dot(d), r.dot(&w));
            ((q - sample).norm() <= REACH_MM && (FROM_DEPTH_MM..=bottom).contains(&depth)).then(
                || Matched {
                    station: i,
                    band: (depth / STEP_MM).floor() as i64,
                    depth,
                    offset,
                },
            )
        })
        .collect();
    let mut bands: Vec<BTreeMap<i64, Vec<(f64, f64)>>> = vec![BTreeMap::new(); n];
    for m in matched.into_iter().flatten() {
        bands[m.station]
            .entry(m.band)
            .or_default()
            .push((m.depth, m.offset));
    }
    // The scan's noise must not read as a wall leaning in: the median of each band, over the
    // points of the stations within POOL_STATIONS each way (each offset from its own station).
    (0..n)
        .map(|i| {
            let mut pooled: BTreeMap<i64, Vec<(f64, f64)>> = BTreeMap::new();
            for j in 0..=2 * POOL_STATIONS {
                let station = &bands[(i + j + n - POOL_STATIONS % n) % n];
                for (band, found) in station {
                    pooled.entry(*band).or_default().extend(found);
                }
            }
            // Each band with enough points at its points' median depth, as (depth, offset,
            // points), shallowest first: the deepest band may be only partly filled.
            let measured: Vec<(f64, f64, usize)> = pooled
                .values()
                .filter(|found| found.len() >= AGREEING)
                .filter_map(|found| {
                    let mut depth: Vec<f64> = found.iter().map(|(h, _)| *h).collect();
                    let mut offset: Vec<f64> = found.iter().map(|(_, o)| *o).collect();
                    Some((median(&mut depth)?, median(&mut offset)?, found.len()))
                })
                .collect();
            let deepest = measured.last().map(|&(h, _, k)| (h, k));
            let measured: Vec<(f64, f64)> = measured.into_iter().map(|(h, o, _)| (h, o)).collect();
            let bands = match depths.get(i).copied().flatten() {
                Some(bottom) => carried_to_bottom(measured, bottom),
                None => measured,
            };
            SeenWall { bands, deepest }
        })
        .collect()
}

/// Depth over which the deepest bands' trend is fitted, mm.
const TREND_MM: f64 = 2.0;
/// Farthest the trend is carried down to the implant's bottom, mm: the floor's points lie within
/// [`FLOOR_MM`] of the implant's surface, and a band is [`STEP_MM`] high; a wall seen no deeper
/// than this above the bottom is a shadow, not the floor.
const CARRY_MM: f64 = FLOOR_MM + 2.0 * STEP_MM;

/// `bands` (depth, offset; shallowest first) with one more at the implant's `bottom` where the
/// wall narrows the hole toward it: the line fitted to the bands of the deepest [`TREND_MM`],
/// carried down at most [`CARRY_MM`]. The scan's points beside the implant's bottom face are not
/// taken (they are the floor, [`FLOOR_MM`]), so the deepest band lies above the bottom, where a
/// wall that ramps in has moved on inward.
fn carried_to_bottom(mut bands: Vec<(f64, f64)>, bottom: f64) -> Vec<(f64, f64)> {
    let Some(&(deepest, last)) = bands.last() else {
        return bands;
    };
    let trend: Vec<(f64, f64)> = bands
        .iter()
        .copied()
        .filter(|(h, _)| *h >= deepest - TREND_MM)
        .collect();
    if trend.len() < 2 || bottom <= deepest || bottom - deepest > CARRY_MM {
        return bands;
    }
    let n = trend.len() as f64;
    let (mean_h, mean_o) = trend
        .iter()
        .fold((0.0, 0.0), |(a, b), (h, o)| (a + h / n, b + o / n));
    let (sxy, sxx) = trend.iter().fold((0.0, 0.0), |(xy, xx), (h, o)| {
        (xy + (h - mean_h) * (o - mean_o), xx + (h - mean_h).powi(2))
    });
    let slope = if sxx > 0.0 { sxy / sxx } else { 0.0 };
    if slope < 0.0 {
        let at_bottom = mean_o + slope * (bottom - mean_h);
        bands.push((bottom, at_bottom.min(last)));
    }
    bands
}

/// How far to move each station inward so that a flank at its lean clears the wall where the
/// wall still overlaps it (`overlap_mm`, as [`least_lean`] gives it), mm: the largest overlap
/// over five stations each way (`WINDOW_STATIONS`), ramped along the path at
/// [`INSET_RAMP_PER_MM`] so that the outline bends smoothly.
pub fn inset(points: &[Point3<f64>], overlap_mm: &[f64]) -> Vec<f64> {
    let capped: Vec<f64> = overlap_mm.iter().map(|o| o.min(MAX_INSET_MM)).collect();
    smoothed(points, &capped, INSET_RAMP_PER_MM)
}

/// Most a station is moved inward for a steep wall, mm.
pub const MAX_INSET_MM: f64 = 1.0;

/// The largest of `needed` over [`WINDOW_STATIONS`] each way, then ramped along the path (at
/// most `ramp_per_mm` per millimetre of path, never below what a station needs).
fn smoothed(points: &[Point3<f64>], needed: &[f64], ramp_per_mm: f64) -> Vec<f64> {
    let n = needed.len();
    // Index i + j - WINDOW_STATIONS around the loop, for j in 0..=2 WINDOW_STATIONS.
    let back = n - WINDOW_STATIONS % n.max(1);
    let mut lean: Vec<f64> = (0..n)
        .map(|i| {
            (0..=2 * WINDOW_STATIONS)
                .map(|j| needed[(i + j + back) % n])
                .fold(0.0, f64::max)
        })
        .collect();
    // Twice round the loop each way, so that a ramp crosses the start.
    let step = |i: usize, j: usize| (points[i] - points[j]).norm() * ramp_per_mm;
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

/// Whether a scanned point with unit `normal` can face a station: the outward normals lie across
/// `d`, so a point whose normal is within [`FACING`] of `d` (the floor, a lip) faces none.
fn faces_across(normal: &Vector3<f64>, d: &Vector3<f64>) -> bool {
    (normal - d * normal.dot(d)).norm() >= FACING * (1.0 - 1e-9)
}

/// The scanned points that can face a station across the insertion direction `d` (a normal
/// more than 0.2 off `d`) and lie at least [`FLOOR_MM`] from the implant's surface (the implant in
/// the scan's frame): the wall the implant's side can meet. The dura under the implant's bottom
/// face and the rounded corners beside it are dropped; so is the lip along its top, which the
/// flank's bands skip anyway.
pub fn off_the_implant_surface(
    deep: &[(Point3<f64>, Vector3<f64>)],
    implant: &ParryMesh,
    d: &Vector3<f64>,
) -> Vec<(Point3<f64>, Vector3<f64>)> {
    deep.par_iter()
        .filter(|(q, normal)| {
            faces_across(normal, d) && {
                let projection = implant.project_local_point(q, false);
                (projection.point - q).norm() >= FLOOR_MM
            }
        })
        .copied()
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::TAU;

    /// Stations 0.2 mm apart round a top edge of radius 20 mm at z = 0, with their outward
    /// normals.
    fn round_top_edge() -> (Vec<Point3<f64>>, Vec<Vector3<f64>>) {
        let points: Vec<Point3<f64>> = (0..628)
            .map(|i| {
                let t = TAU * i as f64 / 628.0;
                Point3::new(20.0 * t.cos(), 20.0 * t.sin(), 0.0)
            })
            .collect();
        let outward = points.iter().map(|p| p.coords.normalize()).collect();
        (points, outward)
    }

    /// A round hole of radius 20 mm at the top (z = 0) whose wall curves in to 19 mm at 6 mm
    /// depth (radius `20 - h^2 / 36`), scanned as points: a flank from the top edge must lean
    /// out by `h / 36` to clear it at depth `h`, so by about 6 / 36 down to the implant's
    /// bottom at 6 mm (the deepest band's points reach it), and by nothing on a straight wall.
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
        let (points, outward) = round_top_edge();
        // The lean at `stations` over `wall`, down to `bottom`, keeping `clearance`.
        let lean = |stations: &[Point3<f64>],
                    wall: &[(Point3<f64>, Vector3<f64>)],
                    bottom: f64,
                    clearance: f64| {
            let depths = vec![Some(bottom); stations.len()];
            least_lean(
                stations,
                &outward,
                &Vector3::z(),
                &depths,
                wall,
                &[],
                &TopEdge {
                    clearance_mm: clearance,
                    sigma_mm: &[],
                },
            )
            .lean
        };
        for l in &lean(&points, &wall, 6.0, 0.0) {
            assert!((l - 6.0 / 36.0).abs() < 0.01, "lean {l}");
        }
        // Down to 3 mm only (a thinner implant): about 3 / 36.
        let thin = lean(&points, &wall, 3.0, 0.0);
        assert!(
            thin.iter().all(|l| (l - 3.0 / 36.0).abs() < 0.01),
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

    /// A round hole whose wall ramps in at 0.5 mm per mm of depth, scanned down to 5.2 mm only
    /// (the points beside the implant's bottom face are the floor, not taken), with the tool
    /// allowed to lean 0.3: the wall lies `0.5 h - 0.3 h` inside the flank at depth `h`, 1.2 mm
    /// at the implant's bottom at 6 mm. The overlap is taken there, not at the deepest band seen
    /// (1.02 mm; 0.975 mm at that band's middle): an inset that stops short of it leaves the
    /// implant's bottom corner in the bone.
    #[test]
    fn regression_a_wall_ramping_in_overlaps_most_at_the_implants_bottom_below_the_last_scanned_band()
     {
        let wall: Vec<(Point3<f64>, Vector3<f64>)> = (0..=52)
            .flat_map(|k| {
                let h = 0.1 * k as f64;
                (0..1257).map(move |j| {
                    let t = TAU * j as f64 / 1257.0;
                    let out = Vector3::new(t.cos(), t.sin(), 0.0);
                    let normal = (-out + Vector3::z() * 0.5).normalize();
                    (
                        Point3::from(out * (20.0 - 0.5 * h)) - Vector3::z() * h,
                        normal,
                    )
                })
            })
            .collect();
        let (points, outward) = round_top_edge();
        let clear = least_lean(
            &points,
            &outward,
            &Vector3::z(),
            &vec![Some(6.0); points.len()],
            &wall,
            &vec![0.3; points.len()],
            &TopEdge {
                clearance_mm: 0.0,
                sigma_mm: &[],
            },
        );
        for (lean, overlap) in clear.lean.iter().zip(&clear.overlap_mm) {
            assert!((lean - 0.3).abs() < 1e-9, "lean {lean}");
            assert!((overlap - 1.2).abs() < 0.05, "overlap {overlap}");
        }
    }

    /// A square hole, 40 mm across at the top (z = 0), 6 mm deep, stations every 0.2 mm round
    /// its top edge. Its two sides across y ramp in at `ramp_deg` from the insertion direction
    /// (+z), the two across x stand straight; `unseen` drops the scan of a stretch of the +y side
    /// (x in -5..5). Returns each station's point with its lean and overlap.
    fn square_hole(ramp_deg: f64, max_lean: f64, unseen: bool) -> Vec<(Point3<f64>, f64, f64)> {
        let (half, depth) = (20.0, 6.0);
        let slope = ramp_deg.to_radians().tan();
        let (sin, cos) = ramp_deg.to_radians().sin_cos();
        let mut wall = Vec::new();
        for k in 0..=60 {
            let h = 0.1 * k as f64;
            let narrowed = half - h * slope;
            for j in 0..=400 {
                let t = -half + 0.1 * j as f64;
                // The ramps span the width between the straight sides.
                if t.abs() <= half {
                    if !(unseen && t.abs() < 5.0) {
                        wall.push((Point3::new(t, narrowed, -h), Vector3::new(0.0, -cos, sin)));
                    }
                    wall.push((Point3::new(t, -narrowed, -h), Vector3::new(0.0, cos, sin)));
                }
                if t.abs() <= narrowed {
                    wall.push((Point3::new(half, t, -h), -Vector3::x()));
                    wall.push((Point3::new(-half, t, -h), Vector3::x()));
                }
            }
        }
        // Counter-clockwise from (half, -half): the +x side, then +y, -x, -y.
        let corners = [
            (Point3::new(half, -half, 0.0), Vector3::y()),
            (Point3::new(half, half, 0.0), -Vector3::x()),
            (Point3::new(-half, half, 0.0), -Vector3::y()),
            (Point3::new(-half, -half, 0.0), Vector3::x()),
        ];
        let (mut points, mut outward) = (Vec::new(), Vec::new());
        for (corner, along) in corners {
            let w = along.cross(&Vector3::z());
            for k in 0..200 {
                points.push(corner + 0.2 * k as f64 * along);
                outward.push(if k == 0 { (w - along).normalize() } else { w });
            }
        }
        let depths = vec![Some(depth); points.len()];
        let caps = vec![max_lean; points.len()];
        let clear = least_lean(
            &points,
            &outward,
            &Vector3::z(),
            &depths,
            &wall,
            &caps,
            &TopEdge {
                clearance_mm: 0.0,
                sigma_mm: &[],
            },
        );
        points
            .into_iter()
            .zip(clear.lean)
            .zip(clear.overlap_mm)
            .map(|((p, l), o)| (p, l, o))
            .collect()
    }

    /// A straight wall seen only 1 to 2 mm down a 6 mm implant: its lean is known at the top
    /// point and at the deepest band (1.7 mm, the median depth of its points), each end with the
    /// scan's noise at the edge (0.02 mm here; the band's median, of hundreds of points, adds
    /// almost none). Carried to the bottom, the line's error grows 6 / 1.7 times: the flank
    /// leans 3 sigma (1/1.7 - 1/6) beyond the wall's own lean (none). Seen to the bottom, it
    /// leans no more.
    #[test]
    fn a_wall_seen_only_near_the_top_leans_the_flank_by_the_error_of_carrying_it_down() {
        let wall = |deepest: usize| -> Vec<(Point3<f64>, Vector3<f64>)> {
            (10..deepest)
                .flat_map(|k| {
                    let h = 0.1 * k as f64;
                    (0..1257).map(move |j| {
                        let t = TAU * j as f64 / 1257.0;
                        let inward = -Vector3::new(t.cos(), t.sin(), 0.0);
                        (Point3::new(20.0 * t.cos(), 20.0 * t.sin(), -h), inward)
                    })
                })
                .collect()
        };
        let (points, outward) = round_top_edge();
        let sigma = vec![0.02; points.len()];
        let lean = |wall: &[(Point3<f64>, Vector3<f64>)], sigma_mm: &[f64]| {
            least_lean(
                &points,
                &outward,
                &Vector3::z(),
                &vec![Some(6.0); points.len()],
                wall,
                &[],
                &TopEdge {
                    clearance_mm: 0.0,
                    sigma_mm,
                },
            )
            .lean
        };
        let expected = 3.0 * 0.02 * (1.0 / 1.7 - 1.0 / 6.0);
        for l in lean(&wall(20), &sigma) {
            assert!((l - expected).abs() < 0.003, "lean {l} against {expected}");
        }
        // With no contour error, or with the wall seen to the bottom, nothing more.
        assert!(lean(&wall(20), &[]).iter().all(|l| l.abs() < 1e-3));
        assert!(lean(&wall(60), &sigma).iter().all(|l| l.abs() < 2e-3));
    }

    /// A steep wall's overlap of 2 mm at one station of a straight outline (0.2 mm apart) is
    /// inset by at most [`MAX_INSET_MM`], over the window each way, then ramped down at
    /// [`INSET_RAMP_PER_MM`]; far from it nothing moves.
    #[test]
    fn an_overlap_is_inset_at_most_the_cap_and_ramped_along_the_outline() {
        let points: Vec<Point3<f64>> = (0..200)
            .map(|i| Point3::new(0.2 * i as f64, 0.0, 0.0))
            .collect();
        let mut overlap = vec![0.0; 200];
        overlap[100] = 2.0;
        let inset = inset(&points, &overlap);
        for (i, d) in inset.iter().enumerate() {
            let beyond_window = (i as f64 - 100.0).abs() - WINDOW_STATIONS as f64;
            let expected =
                (MAX_INSET_MM - 0.2 * beyond_window.max(0.0) * INSET_RAMP_PER_MM).max(0.0);
            assert!(
                (d - expected).abs() < 1e-9,
                "station {i}: {d} against {expected}"
            );
        }
        assert_eq!(inset[100], MAX_INSET_MM);
        assert_eq!(inset[0], 0.0);
    }

    /// On SkullFix 012 the wall ramps in at 55° from the insertion direction along half the
    /// outline, 8.6 mm inward of the top edge at 6 mm down: a query of the scanned points nearest
    /// the line straight below each station never reaches it, and the implant jams. Each point
    /// asks the station whose flank passes nearest it: the ramped sides
    /// lean by the ramp, and the straight sides, whose cross-sections the ramps cross at the
    /// corners, do not lean away from the corners (the lean ramps down at 0.1 per mm).
    #[test]
    fn regression_a_wall_ramping_in_at_55_degrees_is_reached_and_the_next_side_is_not_taken() {
        let ramp = 55f64.to_radians().tan();
        for (p, lean, overlap) in square_hole(55.0, f64::INFINITY, false) {
            let from_corner = 20.0 - p.x.abs().max(p.y.abs()).min(p.x.abs().min(p.y.abs()));
            let on_ramp = (p.y.abs() - 20.0).abs() < 1e-9 && p.x.abs() < 20.0 - 1e-9;
            if on_ramp {
                assert!((lean - ramp).abs() < 0.03, "{p}: lean {lean}, ramp {ramp}");
            } else if from_corner > ramp / RAMP_PER_MM + 1.5 {
                assert!(lean < 0.02, "{p}: lean {lean}");
            }
            assert!(overlap < 0.02, "{p}: overlap {overlap}");
        }
    }

    /// The tool may lean 45° at most: the ramped sides lean that far, and the wall stays inside
    /// the flank by `h (tan 55° - 1)` at the implant's bottom (6 mm), which the overlap reports;
    /// the straight sides are untouched.
    #[test]
    fn a_wall_steeper_than_the_tool_may_lean_is_reported_as_overlap() {
        let expected = 6.0 * (55f64.to_radians().tan() - 1.0);
        for (p, lean, overlap) in square_hole(55.0, 1.0, false) {
            assert!(lean <= 1.0 + 1e-12, "{p}: lean {lean}");
            if (p.y.abs() - 20.0).abs() < 1e-9 && p.x.abs() < 19.0 {
                assert!((lean - 1.0).abs() < 1e-9, "{p}: lean {lean}");
                assert!(
                    (overlap - expected).abs() < 0.1,
                    "{p}: overlap {overlap}, expected {expected}"
                );
            } else if p.x.abs() > 19.9 && p.y.abs() < 18.0 {
                assert!(overlap < 0.02, "{p}: overlap {overlap}");
            }
        }
    }

    /// A 10 mm stretch of the ramped side that the scan did not see leans as the seen wall on
    /// either side does, not upright.
    #[test]
    fn an_unseen_stretch_of_wall_leans_as_the_wall_either_side_of_it() {
        let ramp = 30f64.to_radians().tan();
        let leans: Vec<(Point3<f64>, f64)> = square_hole(30.0, f64::INFINITY, true)
            .into_iter()
            .filter(|(p, _, _)| (p.y - 20.0).abs() < 1e-9 && p.x.abs() < 5.0)
            .map(|(p, l, _)| (p, l))
            .collect();
        assert!(leans.len() > 40);
        for (p, lean) in leans {
            assert!((lean - ramp).abs() < 0.03, "{p}: lean {lean}, ramp {ramp}");
        }
    }
}
