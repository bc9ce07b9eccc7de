//! The cutting path: bevelled tool axes, cutter-radius compensation, depth passes, lead-in and
//! lead-out, in the implant frame (the caller maps it to the robot base).
//!
//! For each contour point `P` on the top surface (surface normal `m`, curve tangent `τ`, the
//! contour's plane normal `n_o` and centre `c`):
//! - the rule's tool axis (from the cutter tip toward the spindle) is `n_o` tilted by the bevel
//!   angle toward `t`, the outline's outward normal in the contour plane (from its winding):
//!   `V = cos β n_o + sin β t` ([`BevelRule::Fixed`]); or, with [`BevelRule::FollowWall`], the
//!   scanned wall's direction up across the edge at `P`, so the implant's edge gets the defect's
//!   own bevel where it varies, the fixed rule where the wall was not seen, averaged over 2 mm of
//!   the path so the robot turns smoothly;
//! - the axis used ([`tool_axes`]) lies in the station's cross-section, the plane of the insertion
//!   direction `d` and the outline's outward normal across it: its lean out of `d` is the rule's,
//!   raised to what the scanned wall below asks (`wall_clearance`) and bounded by what the tool
//!   may lean there (`lean_limit`);
//! - the cut surface is the line through `P` along `V`; the cutter axis runs parallel to it at the
//!   cutter radius, on the waste side: offset `r w` with `w = ±(τ × V)` normalized and pointing
//!   out of the loop (along its outward normal in the plane, from its winding; not away from `c`,
//!   which points into the part along the inner side of a hook), so the cutter's flank passes
//!   through the contour;
//! - pass `k` of `n` puts the tip `depth · k / n` below the top surface measured along `m` (the last
//!   pass adds the through-cut allowance), moving along the offset axis.
//!
//! Each pass starts in the waste `lead_in_mm` outward from the first point (stepping down there from
//! the previous pass's depth), moves in to it, runs once around (closing on the first point), and
//! leaves outward by `lead_in_mm`. No step is longer than twice the spacing. Between two
//! stations the axis turns in step with the tip, so that the cutter's line sweeps from one
//! station's cut line to the next (with the next axis already in place, the tip's move would
//! carry that axis through the first station's tip, its line `h Δ` inside the edge at a height
//! `h` above the tip for a change `Δ` of lean: several millimetres into the kept part's top face
//! on a thick implant). A recut
//! ([`Cover::Stretches`]) cuts stretches of the outline only, each in one pass at the full depth
//! between its own lead-in and lead-out, the next one's first point flagged `TRANSFER`.
//!
//! **Reliefs.** The cutter cannot make an inner corner of the outline sharper than its radius: at
//! a concavity tighter than that (or a slot narrower than the cutter) the offset path folds over
//! itself. The path keeps the fold: the cutter still reaches every contour point, and cuts past the
//! outline on the far side of the corner, as CNC "dog-bone" reliefs do, so that the implant still
//! goes in (a fillet left there would be implant too large for its corner). Each relief is
//! reported ([`Relief`]): where it is and how far the cut goes past the outline there. Only an
//! outline that crosses itself is refused.

use nalgebra::{Point3, Vector3};
use serde::Serialize;

use kerf_protocol::link::message::REFERENCE_CUTTER_REACH_MM;
use kerf_protocol::link::toolpath::{PointFlags, ToolpathPoint};

use super::projection::SurfacePoint;

/// How the tool axis is tilted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Default)]
pub enum BevelRule {
    /// The seed's rule: a constant [`PathParams::bevel_deg`] from the contour plane's normal,
    /// outward.
    #[default]
    Fixed,
    /// Along the scanned defect wall where it was fitted; the fixed rule elsewhere.
    FollowWall,
}

/// Cutting parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PathParams {
    /// Distance between consecutive cutting points, mm.
    pub spacing_mm: f64,
    /// Tilt of the tool axis from the contour plane's normal, degrees.
    pub bevel_deg: f64,
    /// Whether the axis keeps that tilt or follows the scanned wall.
    pub bevel: BevelRule,
    /// Cutter radius, mm.
    pub cutter_radius_mm: f64,
    /// How deep the cutter cuts (its flutes' length), mm: a plan deeper than this is refused.
    pub cutter_reach_mm: f64,
    /// Total cut depth below the top surface (the implant's thickness), mm.
    pub depth_mm: f64,
    /// Extra depth on the last pass so the cut goes through, mm.
    pub through_mm: f64,
    /// Number of depth passes.
    pub passes: usize,
    /// Lead-in and lead-out length in the waste, mm.
    pub lead_in_mm: f64,
}

impl Default for PathParams {
    fn default() -> Self {
        Self {
            spacing_mm: 0.2,
            bevel_deg: 20.0,
            bevel: BevelRule::Fixed,
            cutter_radius_mm: 1.0,
            cutter_reach_mm: REFERENCE_CUTTER_REACH_MM,
            depth_mm: 3.0,
            through_mm: 0.5,
            passes: 2,
            lead_in_mm: 4.0,
        }
    }
}

/// Why no path was generated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PathError {
    /// Fewer than three contour points.
    TooFewPoints,
    /// A parameter is out of range (non-positive spacing, radius, depth or passes; bevel beyond 60°).
    BadParameter(&'static str),
    /// The outline itself crosses itself near this contour point: there is no inside to keep.
    OutlineCrossesItself {
        /// Index of the contour point (the lowest of the crossing pair's).
        point: usize,
    },
}

impl std::fmt::Display for PathError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PathError::TooFewPoints => f.write_str("the contour has fewer than three points"),
            PathError::BadParameter(what) => write!(f, "toolpath parameter out of range: {what}"),
            PathError::OutlineCrossesItself { point } => write!(
                f,
                "the defect outline crosses itself near contour point {point} (contour.ply): the \
                 scan's rim is ambiguous there; rescan the defect's edge"
            ),
        }
    }
}

impl std::error::Error for PathError {}

/// A stretch of the outline where the cutter cuts past it (an inner corner or a slot tighter than
/// the cutter): the implant is relieved there so that it goes in, and leaves a gap.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Relief {
    /// First contour station of the stretch (path order).
    pub first: usize,
    /// Last contour station of the stretch.
    pub last: usize,
    /// The station cut deepest, and its point on the implant's top (implant frame, mm).
    pub deepest: usize,
    /// That station's point, implant frame, mm.
    pub point: [f64; 3],
    /// How far the cut goes past the outline there, mm (the gap the relief leaves at most).
    pub depth_mm: f64,
    /// Length of the stretch along the outline, mm.
    pub length_mm: f64,
    /// The stations' points, implant frame, mm.
    pub points: Vec<[f64; 3]>,
}

/// A planned path: the points, and the cutter-centre lines at the top surface for the gap model.
#[derive(Debug, Clone)]
pub struct CutPath {
    /// Every point in order, implant frame.
    pub points: Vec<ToolpathPoint>,
    /// Number of contour stations per pass.
    pub stations: usize,
    /// The reliefs, in path order.
    pub reliefs: Vec<Relief>,
    /// Where the insertion direction limited the bevel, in path order.
    pub insertion_limits: Vec<InsertionLimit>,
}

/// The contour's frame: centre, plane normal (pointing out of the implant's top) and the
/// direction the implant goes in along.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContourFrame {
    /// Centre, mm.
    pub centre: Point3<f64>,
    /// Unit normal of the contour plane, pointing away from the implant.
    pub normal: Vector3<f64>,
    /// Unit insertion direction, pointing away from the head (the implant goes in along its
    /// opposite): no tool axis leans into the implant relative to it.
    pub insertion: Vector3<f64>,
}

/// Why a station's tool axis was turned from what its bevel rule asked.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum LimitCause {
    /// The axis would lean into the part relative to the insertion direction (an undercut wall),
    /// and the implant could not pass: it stands along the insertion direction and leaves a gap
    /// below its top.
    Undercut,
    /// The flank, a straight line down from the top edge, would have run into the scanned wall
    /// below (a wall that narrows the hole toward the dura), or leaned into the part where the
    /// wall below asks for a lean: the axis leans out until the flank clears the wall down to the
    /// implant's bottom.
    WallBelow,
    /// The axis would have leaned out further than the tool may (tilted past the appliance's
    /// limit, or, across a notch of the outline, over the kept part beyond it): it leans as far
    /// as it may, and the flank below may leave a wall inside it.
    ToolLean,
}

/// A stretch of the outline where the tool axis was turned from its bevel rule so that the
/// implant goes in along the insertion direction.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct InsertionLimit {
    /// Why.
    pub cause: LimitCause,
    /// First station of the stretch (path order).
    pub first: usize,
    /// Last station of the stretch.
    pub last: usize,
    /// The station whose axis turned most, and its point on the implant's top (implant frame).
    pub point: [f64; 3],
    /// How far that axis turned, degrees.
    pub turned_deg: f64,
    /// Length of the stretch along the outline, mm.
    pub length_mm: f64,
}

/// The tool axes of a loop, and how far each was turned to let the implant in.
#[derive(Debug, Clone, PartialEq)]
pub struct ToolAxes {
    /// Unit tool axis per station, tip to spindle.
    pub axes: Vec<Vector3<f64>>,
    /// How far the insertion limit turned each station's axis, degrees (0 where it did not).
    pub turned_deg: Vec<f64>,
    /// Each axis's outward lean: the tangent of its angle from the insertion direction, toward
    /// the outline's outward normal across it.
    pub leans: Vec<f64>,
    /// Why, where it did.
    pub causes: Vec<Option<LimitCause>>,
}

/// What the scan showed of the defect's wall at each station.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Walls<'a> {
    /// The wall's direction up across the edge where it was fitted (used by
    /// [`BevelRule::FollowWall`]; may be empty).
    pub axes: &'a [Option<Vector3<f64>>],
    /// The least outward lean of the flank (the tangent of its angle from the insertion
    /// direction, toward the waste) that keeps it clear of the scanned wall down to the
    /// implant's bottom (may be empty: none).
    pub least_lean: &'a [f64],
    /// The most each axis may lean out from the insertion direction (the same tangent; may be
    /// empty: no limit): the tool's tilt, and its cutter clear of the kept part across a notch.
    pub max_lean: &'a [f64],
}

/// Smallest turn reported as an insertion limit, degrees.
const INSERTION_TURN_MIN_DEG: f64 = 0.5;

/// Half the stretch of outline whose direction gives a station's outward normal, mm: a noisy
/// outline's neighbouring points can turn its direction by tens of degrees, and the tool axis
/// leaning along it would turn with it.
pub const NORMAL_BASELINE_MM: f64 = 1.0;

/// Unit in-plane normals of the closed outline `points` (spaced about `spacing_mm` apart)
/// pointing out of the loop, from its tangent over [`NORMAL_BASELINE_MM`] either way and its
/// winding about `plane_normal` around `centre` (the direction out of the centre points into the
/// part along the inner side of a hook, an outline that is not star-shaped).
pub fn outward_normals(
    points: &[Point3<f64>],
    centre: &Point3<f64>,
    plane_normal: &Vector3<f64>,
    spacing_mm: f64,
) -> Vec<Vector3<f64>> {
    let k = (NORMAL_BASELINE_MM / spacing_mm).round().max(1.0) as usize;
    let n = points.len();
    let winding: f64 = (0..n)
        .map(|i| {
            let (a, b) = (points[i] - centre, points[(i + 1) % n] - centre);
            a.cross(&b).dot(plane_normal)
        })
        .sum::<f64>()
        .signum();
    let k = k.clamp(1, (n / 4).max(1));
    (0..n)
        .map(|i| {
            let tangent = points[(i + k) % n] - points[(i + n - k % n) % n];
            let normal = winding * tangent.cross(plane_normal);
            (normal - normal.dot(plane_normal) * plane_normal)
                .try_normalize(1e-12)
                .unwrap_or_else(Vector3::zeros)
        })
        .collect()
}

/// The station of a (non-empty) run where `score` is largest.
pub(crate) fn worst_of(run: &[usize], score: impl Fn(usize) -> f64) -> usize {
    run.iter()
        .copied()
        .max_by(|a, b| score(*a).total_cmp(&score(*b)))
        .unwrap_or(run[0])
}

/// The runs of consecutive stations of a loop of `n` for which `flagged` holds, in loop order
/// from a station outside every run (so that none wraps around the start).
pub(crate) fn runs(n: usize, flagged: impl Fn(usize) -> bool) -> Vec<Vec<usize>> {
    let Some(start) = (0..n).find(|&i| !flagged(i)) else {
        return Vec::new();
    };
    let mut out = Vec::new();
    let mut k = 0;
    while k < n {
        let i = start + k;
        if !flagged(i % n) {
            k += 1;
            continue;
        }
        let run: Vec<usize> = (i..start + n)
            .map(|j| j % n)
            .take_while(|&j| flagged(j))
            .collect();
        k += run.len();
        out.push(run);
    }
    out.sort_by_key(|r| r[0]);
    out
}

/// One contour point prepared for cutting.
struct Station {
    /// The contour point on the top surface.
    point: Point3<f64>,
    /// Unit tool axis, tip to spindle.
    axis: Vector3<f64>,
    /// Unit direction from the contour to the cutter axis, into the waste.
    offset: Vector3<f64>,
    /// Unit surface normal at the point.
    normal: Vector3<f64>,
}

/// Largest tilt of a followed wall from the contour plane's normal, degrees (as for the fixed
/// bevel); a steeper fitted wall is taken as a misfit and the fixed rule used there.
const MAX_BEVEL_DEG: f64 = 60.0;

/// Length of path over which followed wall axes are averaged, mm.
const WALL_AXIS_SMOOTHING_MM: f64 = 2.0;

/// The tool axis at each contour station (unit, tip to spindle): the fixed bevel, or the scanned
/// wall where [`BevelRule::FollowWall`] has it, averaged along the path, taken in the station's
/// cross-section (the plane of the insertion direction and the outline's outward normal: an axis
/// tilted along the outline slides its flank off a curved rim, by `(h tan t)^2 / 2R` at a depth
/// `h` on a rim of radius `R`); then, where that axis leans into the implant relative to the
/// insertion direction (going up along it, the implant's side would move inward: an undercut
/// the implant could not pass), or less than the wall below asks, or more than the tool may
/// ([`Walls`]), turned within that plane to the bound. The axes do not depend on the cut's
/// depth.
pub fn tool_axes(
    contour: &[SurfacePoint],
    frame: &ContourFrame,
    params: &PathParams,
    walls: &Walls<'_>,
) -> Result<ToolAxes, PathError> {
    let n = contour.len();
    if n < 3 {
        return Err(PathError::TooFewPoints);
    }
    check(params)?;
    let beta = params.bevel_deg.to_radians();
    let n_o = frame.normal.normalize();
    // The fixed bevel leans out across the outline (its outward normal in the contour plane).
    let points: Vec<Point3<f64>> = contour.iter().map(|s| s.point).collect();
    let fixed: Vec<Vector3<f64>> = outward_normals(&points, &frame.centre, &n_o, params.spacing_mm)
        .iter()
        .map(|w| (beta.cos() * n_o + beta.sin() * w).normalize())
        .collect();
    let ruled = match params.bevel {
        BevelRule::Fixed => fixed,
        BevelRule::FollowWall => {
            let steep = MAX_BEVEL_DEG.to_radians().cos();
            let raw: Vec<Vector3<f64>> = (0..n)
                .map(|i| match walls.axes.get(i).copied().flatten() {
                    Some(a) if a.normalize().dot(&n_o) >= steep => a.normalize(),
                    _ => fixed[i],
                })
                .collect();
            let k = (WALL_AXIS_SMOOTHING_MM / (2.0 * params.spacing_mm)).ceil() as usize;
            // Index i + j - k around the loop, for j in 0..=2k.
            let back = n - k % n;
            (0..n)
                .map(|i| {
                    let sum: Vector3<f64> = (0..=2 * k).map(|j| raw[(i + j + back) % n]).sum();
                    sum.normalize()
                })
                .collect()
        }
    };
    let d = frame.insertion.normalize();
    let out_of_loop = outward_normals(&points, &frame.centre, &d, params.spacing_mm);
    let mut causes = Vec::with_capacity(n);
    let mut leans = Vec::with_capacity(n);
    let (axes, turned_deg) = ruled
        .iter()
        .zip(&out_of_loop)
        .enumerate()
        .map(|(i, (a, w))| {
            let most = walls
                .max_lean
                .get(i)
                .copied()
                .unwrap_or(f64::INFINITY)
                .max(0.0);
            let asked = walls.least_lean.get(i).copied().unwrap_or(0.0).max(0.0);
            let least = asked.min(most);
            // The rule's lean in the station's cross-section (the plane of d and w); none for an
            // axis level with the outline or below it.
            let (up, out) = (a.dot(&d), a.dot(w));
            let rule = if up > 1e-6 {
                out / up
            } else {
                f64::NEG_INFINITY
            };
            let cause = if rule > most || asked > most {
                Some(LimitCause::ToolLean)
            } else if rule < least && least > 0.0 {
                Some(LimitCause::WallBelow)
            } else if rule < least {
                Some(LimitCause::Undercut)
            } else {
                None
            };
            causes.push(cause);
            let lean = rule.clamp(least, most);
            leans.push(lean);
            let axis = (d + lean * w).try_normalize(1e-9).unwrap_or(d);
            let turned = if cause.is_some() {
                a.angle(&axis).to_degrees()
            } else {
                0.0
            };
            (axis, turned)
        })
        .unzip();
    Ok(ToolAxes {
        axes,
        turned_deg,
        leans,
        causes,
    })
}

/// What of the outline a path cuts.
#[derive(Debug, Clone, PartialEq)]
pub enum Cover {
    /// All of it, once around in each depth pass, the waste still in place.
    Loop,
    /// These stretches only (a recut after the waste is gone): each one pass at the full depth,
    /// between a lead-in and a lead-out, the next after a transfer.
    Stretches(Vec<Stretch>),
}

/// A stretch of the outline: stations `first` to `last` in path order, counted on around the
/// outline past its last station (`last` may exceed it: station `k` is `k mod n`; the whole
/// outline, closed, is `0..=n`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Stretch {
    /// First station.
    pub first: usize,
    /// Last station, not before the first.
    pub last: usize,
}

impl Stretch {
    /// Its stations in order, on an outline of `n`.
    pub fn stations(&self, n: usize) -> impl Iterator<Item = usize> + use<> {
        let n = n.max(1);
        (self.first..=self.last.max(self.first)).map(move |k| k % n)
    }
}

/// Generates the path for a closed contour given as points on the top surface, in order, spaced
/// roughly `params.spacing_mm` apart, with what the scan showed of the wall at each (see
/// [`Walls`]), over what `cover` says.
pub fn generate(
    contour: &[SurfacePoint],
    frame: &ContourFrame,
    params: &PathParams,
    walls: &Walls<'_>,
    cover: &Cover,
) -> Result<CutPath, PathError> {
    let tool = tool_axes(contour, frame, params, walls)?;
    let n = contour.len();
    let r = params.cutter_radius_mm;
    let n_o = frame.normal.normalize();
    // The waste side is the loop's in-plane outward normal.
    let points: Vec<Point3<f64>> = contour.iter().map(|s| s.point).collect();
    let outward = outward_normals(&points, &frame.centre, &n_o, params.spacing_mm);
    let stations: Vec<Station> = (0..n)
        .map(|i| {
            let p = contour[i].point;
            let tangent = (contour[(i + 1) % n].point - contour[(i + n - 1) % n].point).normalize();
            let t = outward[i];
            let axis = tool.axes[i];
            let mut w = tangent.cross(&axis).normalize();
            if w.dot(&t) < 0.0 {
                w = -w;
            }
            Station {
                point: p,
                axis,
                offset: w,
                normal: contour[i].normal,
            }
        })
        .collect();
    check_outline(&stations, &n_o)?;
    let reliefs = reliefs(&stations, r, params.spacing_mm);

    // How deep pass `pass` goes at station `s` (none: pass 0). The last one adds the through-cut
    // allowance and what the cutter's flat end, tilted from the surface by the axis's angle `θ`
    // to `m`, rises above its centre (`r sin θ`): all of it is then through a bottom face
    // parallel to the top.
    let pass_depth = |pass: usize, s: &Station| {
        let d = params.depth_mm * pass as f64 / params.passes as f64;
        if pass == params.passes {
            d + params.through_mm + r * s.axis.cross(&s.normal).norm()
        } else {
            d
        }
    };
    // The tip at a station, `depth` below the surface along `m`: m . (r w - s V) = -depth.
    let tip = |s: &Station, depth: f64| {
        let along = (depth + r * s.normal.dot(&s.offset)) / s.axis.dot(&s.normal).max(0.2);
        Point3::from(s.point.coords + r * s.offset - along * s.axis)
    };
    // A point of the lead at station `s`, `k` lead lengths outward from it, in the waste.
    let lead = |s: &Station, k: f64, depth: f64, flags: PointFlags| ToolpathPoint {
        position_mm: (tip(s, depth).coords + k * params.lead_in_mm * s.offset).into(),
        axis: s.axis.into(),
        flags,
    };
    let steps = |length: f64| (length / params.spacing_mm).ceil().max(1.0) as usize;
    let lead_steps = steps(params.lead_in_mm);
    // The lead-in at the first of `order`'s stations (its first point flagged `start` too), the
    // cut along them at pass `pass`'s depth, and the lead-out at the last.
    let stretch =
        |points: &mut Vec<ToolpathPoint>, order: &[usize], pass: usize, start: PointFlags| {
            let (Some(&first), Some(&end)) = (order.first(), order.last()) else {
                return;
            };
            let mut start = start;
            for s in 0..lead_steps {
                let k = 1.0 - s as f64 / lead_steps as f64;
                let flags = PointFlags::LEAD_IN | PointFlags::CUTTING | std::mem::take(&mut start);
                let depth = pass_depth(pass, &stations[first]);
                points.push(lead(&stations[first], k, depth, flags));
            }
            // The cutter's axis line by two of its points: the tip, and where it passes the
            // station's top point (at the cutter radius from it, into the waste).
            let top = |s: &Station| s.point + r * s.offset;
            let mut last = tip(&stations[first], pass_depth(pass, &stations[first]));
            let mut last_top = top(&stations[first]);
            points.push(cutting(last, &stations[first].axis));
            for station in order[1..].iter().map(|&i| &stations[i]) {
                let next = tip(station, pass_depth(pass, station));
                // Within a relief's fold consecutive tips can lie farther apart than the spacing, or
                // almost on each other where the fold turns back.
                let step = (next - last).norm();
                if step < MIN_STEP_MM {
                    continue;
                }
                // Both of the line's points move evenly, so the line sweeps from one station's
                // to the next: a tip moved with the next station's axis already in place would
                // carry that axis's line through the previous station's tip, `h` times the
                // change of lean inside the edge at a height `h`.
                let next_top = top(station);
                let pieces = (step / (2.0 * params.spacing_mm)).ceil().max(1.0) as usize;
                for k in 1..pieces {
                    let t = k as f64 / pieces as f64;
                    let between = last + (next - last) * t;
                    let axis = (last_top + (next_top - last_top) * t - between)
                        .try_normalize(1e-9)
                        .unwrap_or(station.axis);
                    points.push(cutting(between, &axis));
                }
                points.push(cutting(next, &station.axis));
                last = next;
                last_top = next_top;
            }
            for s in 1..=lead_steps {
                let k = s as f64 / lead_steps as f64;
                let flags = PointFlags::LEAD_OUT | PointFlags::CUTTING;
                let depth = pass_depth(pass, &stations[end]);
                points.push(lead(&stations[end], k, depth, flags));
            }
        };
    let mut points = Vec::new();
    match cover {
        Cover::Loop => {
            let order: Vec<usize> = (0..n).chain(std::iter::once(0)).collect();
            for pass in 1..=params.passes {
                let depth = pass_depth(pass, &stations[0]);
                // Step down in the waste from the previous pass's depth (none before the first
                // pass). The pass's first point carries PASS_START. The step-down leaves the
                // previous pass's last point (already there) and ends on the lead-in's first
                // (pushed next): neither twice.
                let previous = pass_depth(pass - 1, &stations[0]);
                let down = if pass == 1 {
                    0
                } else {
                    steps(depth - previous)
                };
                let mut start = PointFlags::PASS_START;
                for s in 1..down {
                    let d = previous + (depth - previous) * s as f64 / down as f64;
                    let flags =
                        PointFlags::LEAD_IN | PointFlags::CUTTING | std::mem::take(&mut start);
                    points.push(lead(&stations[0], 1.0, d, flags));
                }
                stretch(&mut points, &order, pass, start);
            }
        }
        Cover::Stretches(stretches) => {
            // One pass each, at the full depth: the waste beside them is gone, and what is left
            // to cut is a sliver. Each after the first starts with a transfer.
            for (k, s) in stretches.iter().enumerate() {
                let order: Vec<usize> = s.stations(n).collect();
                let transfer = if k == 0 {
                    PointFlags::empty()
                } else {
                    PointFlags::TRANSFER
                };
                stretch(
                    &mut points,
                    &order,
                    params.passes,
                    PointFlags::PASS_START | transfer,
                );
            }
        }
    }
    let (turned, causes) = (&tool.turned_deg, &tool.causes);
    let limited = |cause: LimitCause| {
        runs(n, move |i| {
            turned[i] > INSERTION_TURN_MIN_DEG && causes[i] == Some(cause)
        })
        .into_iter()
        .map(move |run| (cause, run))
    };
    let mut insertion_limits: Vec<InsertionLimit> = limited(LimitCause::Undercut)
        .chain(limited(LimitCause::WallBelow))
        .chain(limited(LimitCause::ToolLean))
        .map(|(cause, run)| {
            let most = worst_of(&run, |i| tool.turned_deg[i]);
            InsertionLimit {
                cause,
                first: run[0],
                last: run[run.len() - 1],
                point: stations[most].point.coords.into(),
                turned_deg: tool.turned_deg[most],
                length_mm: run.len() as f64 * params.spacing_mm,
            }
        })
        .collect();
    insertion_limits.sort_by_key(|l| l.first);
    Ok(CutPath {
        points,
        stations: n,
        reliefs,
        insertion_limits,
    })
}

/// A cutting point at `tip` with tool axis `axis`.
fn cutting(tip: Point3<f64>, axis: &Vector3<f64>) -> ToolpathPoint {
    ToolpathPoint {
        position_mm: tip.coords.into(),
        axis: (*axis).into(),
        flags: PointFlags::CUTTING,
    }
}

/// Consecutive cutting points closer than this are merged, mm (well above the appliance's
/// shortest segment).
const MIN_STEP_MM: f64 = 0.01;

/// A station whose point the cutter passes closer than its radius by more than this, mm, is in a
/// relief (the discrete stations alone leave about spacing^2 / 8r).
const RELIEF_MIN_MM: f64 = 0.02;

/// The reliefs of the loop: the runs of stations whose point lies inside the cutter's reach by
/// more than [`RELIEF_MIN_MM`], measured to every cutter axis line near it (the cutter removes
/// what lies within its radius of its axis).
fn reliefs(stations: &[Station], r: f64, spacing_mm: f64) -> Vec<Relief> {
    let n = stations.len();
    let axes: Vec<(Point3<f64>, Vector3<f64>)> = stations
        .iter()
        .map(|s| (s.point + r * s.offset, s.axis))
        .collect();
    // The axes bucketed on a grid of three radii: only those within that of a point can reach it.
    let cell = 3.0 * r;
    let key = |p: &Point3<f64>| (p.coords / cell).map(|c| c.floor() as i64);
    let mut grid: std::collections::HashMap<(i64, i64, i64), Vec<usize>> =
        std::collections::HashMap::new();
    for (k, (c, _)) in axes.iter().enumerate() {
        let g = key(c);
        grid.entry((g.x, g.y, g.z)).or_default().push(k);
    }
    let depth: Vec<f64> = stations
        .iter()
        .map(|s| {
            let g = key(&s.point);
            let mut nearest = f64::INFINITY;
            for (dx, dy, dz) in (0..27).map(|n| (n % 3 - 1, (n / 3) % 3 - 1, n / 9 - 1)) {
                for &k in grid
                    .get(&(g.x + dx, g.y + dy, g.z + dz))
                    .into_iter()
                    .flatten()
                {
                    let (c, a) = &axes[k];
                    if (c - s.point).norm_squared() < cell * cell {
                        let d = s.point - c;
                        nearest = nearest.min((d - d.dot(a) * a).norm());
                    }
                }
            }
            (r - nearest).max(0.0)
        })
        .collect();
    let mut out = Vec::new();
    for run in runs(n, |i| depth[i] > RELIEF_MIN_MM) {
        let deepest = worst_of(&run, |i| depth[i]);
        out.push(Relief {
            first: run[0],
            last: run[run.len() - 1],
            deepest,
            point: stations[deepest].point.coords.into(),
            depth_mm: depth[deepest],
            length_mm: run.len() as f64 * spacing_mm,
            points: run
                .iter()
                .map(|&j| stations[j].point.coords.into())
                .collect(),
        });
    }
    out
}

fn check(p: &PathParams) -> Result<(), PathError> {
    let finite = [
        p.spacing_mm,
        p.bevel_deg,
        p.cutter_radius_mm,
        p.depth_mm,
        p.through_mm,
        p.lead_in_mm,
    ];
    if !finite.iter().all(|v| v.is_finite()) {
        return Err(PathError::BadParameter("a parameter is NaN or infinite"));
    }
    if p.spacing_mm <= 0.0 {
        return Err(PathError::BadParameter("spacing must be positive"));
    }
    if p.cutter_radius_mm <= 0.0 {
        return Err(PathError::BadParameter("cutter radius must be positive"));
    }
    if p.depth_mm <= 0.0 || p.through_mm < 0.0 {
        return Err(PathError::BadParameter("depth must be positive"));
    }
    if p.passes == 0 {
        return Err(PathError::BadParameter("at least one pass"));
    }
    if !(0.0..=60.0).contains(&p.bevel_deg) {
        return Err(PathError::BadParameter(
            "bevel must be between 0 and 60 degrees",
        ));
    }
    Ok(())
}

/// The outline projected on the contour plane must be simple (no two of its segments cross); the
/// lowest crossing station is named, the same on every run.
fn check_outline(stations: &[Station], n_o: &Vector3<f64>) -> Result<(), PathError> {
    let points: Vec<Point3<f64>> = stations.iter().map(|s| s.point).collect();
    match crossings(&points, n_o).iter().map(|(i, j)| *i.min(j)).min() {
        Some(point) => Err(PathError::OutlineCrossesItself { point }),
        None => Ok(()),
    }
}

/// Every pair of segments of the closed outline `points` (segment `i` from point `i` to the
/// next) that cross, projected on the plane of normal `n_o`, each pair once with `i < j`.
pub fn crossings(points: &[Point3<f64>], n_o: &Vector3<f64>) -> Vec<(usize, usize)> {
    let helper = if n_o.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let u = n_o.cross(&helper).normalize();
    let v = n_o.cross(&u);
    let flat: Vec<[f64; 2]> = points
        .iter()
        .map(|p| [p.coords.dot(&u), p.coords.dot(&v)])
        .collect();
    let n = flat.len();
    if n < 4 {
        return Vec::new();
    }
    let cross = |a: [f64; 2], b: [f64; 2], c: [f64; 2]| {
        (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
    };
    // Bucket segments on a grid of the mean segment length so the check is near-linear.
    let mean = (0..n)
        .map(|i| (flat[(i + 1) % n][0] - flat[i][0]).hypot(flat[(i + 1) % n][1] - flat[i][1]))
        .sum::<f64>()
        / n as f64;
    let cell = (4.0 * mean).max(1e-6);
    let mut grid: std::collections::BTreeMap<(i64, i64), Vec<usize>> =
        std::collections::BTreeMap::new();
    for i in 0..n {
        let (a, b) = (flat[i], flat[(i + 1) % n]);
        for x in ((a[0].min(b[0]) / cell).floor() as i64)..=((a[0].max(b[0]) / cell).floor() as i64)
        {
            for y in
                ((a[1].min(b[1]) / cell).floor() as i64)..=((a[1].max(b[1]) / cell).floor() as i64)
            {
                grid.entry((x, y)).or_default().push(i);
            }
        }
    }
    let mut found = std::collections::BTreeSet::new();
    for segments in grid.values() {
        for (k, &i) in segments.iter().enumerate() {
            for &j in &segments[k + 1..] {
                let adjacent = (i + 1) % n == j || (j + 1) % n == i || i == j;
                if adjacent {
                    continue;
                }
                let (a, b, c, d) = (flat[i], flat[(i + 1) % n], flat[j], flat[(j + 1) % n]);
                let crosses =
                    cross(a, b, c) * cross(a, b, d) < 0.0 && cross(c, d, a) * cross(c, d, b) < 0.0;
                if crosses {
                    found.insert((i.min(j), i.max(j)));
                }
            }
        }
    }
    found.into_iter().collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::TAU;

    /// A circle of radius `rad` on the plane z = 0 (surface normal +z), `count` points.
    fn circle(rad: f64, count: usize) -> Vec<SurfacePoint> {
        (0..count)
            .map(|i| {
                let t = TAU * i as f64 / count as f64;
                SurfacePoint {
                    point: Point3::new(rad * t.cos(), rad * t.sin(), 0.0),
                    normal: Vector3::z(),
                }
            })
            .collect()
    }

    fn frame() -> ContourFrame {
        ContourFrame {
            centre: Point3::origin(),
            normal: Vector3::z(),
            insertion: Vector3::z(),
        }
    }

    /// Whether `p` lies inside the closed outline `poly` in the plane z = 0.
    fn inside(p: &Point3<f64>, poly: &[Point3<f64>]) -> bool {
        let mut inside = false;
        for i in 0..poly.len() {
            let (a, b) = (poly[i], poly[(i + 1) % poly.len()]);
            if (a.y > p.y) != (b.y > p.y) && p.x < a.x + (p.y - a.y) * (b.x - a.x) / (b.y - a.y) {
                inside = !inside;
            }
        }
        inside
    }

    /// Regression (the cut simulator on the hooked phantom: 2 mm cut away along each hook's inner
    /// side): the waste side came from the direction out of the contour's centre, which points
    /// into the part along the inner side of a hook. A C-shaped outline (its centre outside the
    /// part) must have every cutter axis outside it.
    #[test]
    fn on_an_outline_that_is_not_star_shaped_the_cutter_stays_in_the_waste() {
        let arc = |rad: f64, from: f64, to: f64, count: usize| -> Vec<SurfacePoint> {
            (0..count)
                .map(|i| {
                    let t = (from + (to - from) * i as f64 / count as f64).to_radians();
                    SurfacePoint {
                        point: Point3::new(rad * t.cos(), rad * t.sin(), 0.0),
                        normal: Vector3::z(),
                    }
                })
                .collect()
        };
        let mut outline = arc(20.0, 0.0, 300.0, 600);
        outline.extend(arc(10.0, 300.0, 0.0, 300));
        let centroid =
            outline.iter().map(|s| s.point.coords).sum::<Vector3<f64>>() / outline.len() as f64;
        let c_frame = ContourFrame {
            centre: Point3::from(centroid),
            normal: Vector3::z(),
            insertion: Vector3::z(),
        };
        let params = PathParams {
            bevel_deg: 0.0,
            ..Default::default()
        };
        let path = generate(&outline, &c_frame, &params, &Walls::default(), &Cover::Loop)
            .expect("a valid path");
        let polygon: Vec<Point3<f64>> = outline.iter().map(|s| s.point).collect();
        let cutting: Vec<&ToolpathPoint> = path
            .points
            .iter()
            .filter(|p| p.flags == PointFlags::CUTTING)
            .collect();
        assert!(!cutting.is_empty());
        for p in cutting {
            let tip = Point3::new(p.position_mm[0], p.position_mm[1], 0.0);
            assert!(
                !inside(&tip, &polygon),
                "the cutter at {tip:?} is inside the part"
            );
        }
    }

    #[test]
    fn every_cutting_point_has_the_bevel_and_the_cutter_flank_on_the_contour() {
        let contour = circle(30.0, 942); // 0.2 mm spacing
        let params = PathParams::default();
        let path = generate(&contour, &frame(), &params, &Walls::default(), &Cover::Loop).unwrap();
        let cutting: Vec<&ToolpathPoint> = path
            .points
            .iter()
            .filter(|p| {
                !p.flags
                    .intersects(PointFlags::LEAD_IN | PointFlags::LEAD_OUT)
            })
            .collect();
        assert_eq!(cutting.len(), params.passes * (path.stations + 1));
        for (k, p) in cutting.iter().enumerate() {
            let axis = Vector3::from(p.axis);
            assert!((axis.norm() - 1.0).abs() < 1e-12);
            let tilt = axis.dot(&Vector3::z()).acos().to_degrees();
            assert!((tilt - 20.0).abs() < 1e-9, "tilt {tilt}");
            // The axis leans outward (toward centre -> P).
            let tip = Point3::from(p.position_mm);
            assert!(axis.dot(&Vector3::new(tip.x, tip.y, 0.0).normalize()) > 0.0);
            // The cutter axis line passes at exactly the cutter radius from the contour point.
            let contour_point = contour[k % (path.stations + 1) % contour.len()].point;
            let d = contour_point - tip;
            let dist = (d - d.dot(&axis) * axis).norm();
            assert!(
                (dist - params.cutter_radius_mm).abs() < 1e-9,
                "point {k}: {dist}"
            );
        }
    }

    #[test]
    fn passes_step_down_and_the_last_goes_through() {
        let params = PathParams {
            passes: 3,
            ..Default::default()
        };
        let path = generate(
            &circle(25.0, 785),
            &frame(),
            &params,
            &Walls::default(),
            &Cover::Loop,
        )
        .unwrap();
        let starts: Vec<&ToolpathPoint> = path
            .points
            .iter()
            .filter(|p| p.flags.contains(PointFlags::PASS_START))
            .collect();
        assert_eq!(starts.len(), 3);
        // Depth of the first cutting point of each pass, along the surface normal.
        let depths: Vec<f64> = path
            .points
            .iter()
            .enumerate()
            .filter(|(_, p)| p.flags.contains(PointFlags::PASS_START))
            .map(|(i, _)| {
                -path.points[i..]
                    .iter()
                    .find(|p| p.flags == PointFlags::CUTTING)
                    .unwrap()
                    .position_mm[2]
            })
            .collect();
        assert!(
            (depths[0] - 1.0).abs() < 1e-9 && (depths[1] - 2.0).abs() < 1e-9,
            "{depths:?}"
        );
        // The last pass adds the through-cut allowance and the rise of the cutter's flat end,
        // tilted by the bevel: r sin 20°.
        let end_rise = params.cutter_radius_mm * 20f64.to_radians().sin();
        assert!((depths[2] - 3.5 - end_rise).abs() < 1e-9, "{depths:?}");
    }

    /// Regression (SkullFix 084 through the cut simulator: the top face cut up to 6.5 mm inside
    /// the outline where the lean changed between two stations): the points added between two
    /// stations whose tips lie far apart carried the second station's axis, so the first of them
    /// stood at the first station's tip with the second's lean, its line `h Δ` inside the edge at
    /// a height `h`. On a 10 mm deep cut whose lean jumps from 0 to 1 (45 degrees) halfway round,
    /// every cutting point's line must cross the top outside the contour by the cutter radius
    /// (within 0.05 mm: the stations' lines meet the top at different heights).
    #[test]
    fn regression_a_lean_that_changes_between_stations_turns_with_the_tip_not_before_it() {
        let contour = circle(25.0, 785);
        let lean: Vec<f64> = contour
            .iter()
            .map(|s| if s.point.y > 0.0 { 1.0 } else { 0.0 })
            .collect();
        let params = PathParams {
            bevel_deg: 0.0,
            depth_mm: 10.0,
            ..Default::default()
        };
        let walls = Walls {
            axes: &[],
            least_lean: &lean,
            max_lean: &[],
        };
        let path = generate(&contour, &frame(), &params, &walls, &Cover::Loop).unwrap();
        let mut between = 0;
        for p in path
            .points
            .iter()
            .filter(|p| p.flags == PointFlags::CUTTING)
        {
            let (tip, axis) = (Point3::from(p.position_mm), Vector3::from(p.axis));
            let at_top = tip - axis * (tip.z / axis.z);
            let radius = at_top.coords.norm();
            assert!(
                radius > 25.0 + params.cutter_radius_mm - 0.05,
                "the line through {tip} crosses the top {radius} mm from the centre"
            );
            let lean = (axis - axis.z * Vector3::z()).norm() / axis.z;
            between += usize::from(lean > 0.05 && lean < 0.95);
        }
        assert!(between > 40, "{between} points between the two leans");
    }

    #[test]
    fn a_recut_cuts_its_stretches_only_each_at_full_depth_the_next_after_a_transfer() {
        let params = PathParams {
            passes: 1,
            ..PathParams::default()
        };
        let contour = circle(25.0, 785);
        // A stretch across the start of the loop (775..=795, wrapping) and one opposite it.
        let stretches = vec![
            Stretch {
                first: 380,
                last: 400,
            },
            Stretch {
                first: 775,
                last: 795,
            },
        ];
        let path = generate(
            &contour,
            &frame(),
            &params,
            &Walls::default(),
            &Cover::Stretches(stretches),
        )
        .unwrap();
        let flagged = |mask: PointFlags| -> Vec<usize> {
            (0..path.points.len())
                .filter(|&i| path.points[i].flags.contains(mask))
                .collect()
        };
        assert_eq!(flagged(PointFlags::PASS_START).len(), 2);
        let transfers = flagged(PointFlags::TRANSFER);
        assert_eq!(transfers.len(), 1);
        // Each stretch leads in from the waste at the full depth (3.5 mm with the through-cut, and
        // the rise of the cutter's flat end tilted by the bevel) and
        // cuts its stations only: the cutting points lie within their angles.
        let angle = |p: &ToolpathPoint| p.position_mm[1].atan2(p.position_mm[0]).to_degrees();
        for (range, (from, to)) in [
            (0..transfers[0], (380.0, 400.0)),
            (transfers[0]..path.points.len(), (775.0, 795.0)),
        ] {
            let per_station = 360.0 / 785.0;
            for p in &path.points[range] {
                if p.flags == PointFlags::CUTTING {
                    let end_rise = params.cutter_radius_mm * 20f64.to_radians().sin();
                    assert!((p.position_mm[2] + 3.5 + end_rise).abs() < 1e-9, "{p:?}");
                    let a = (angle(p) - from * per_station).rem_euclid(360.0);
                    assert!(
                        a <= (to - from) * per_station + 0.5,
                        "{:.2} degrees past the stretch's start",
                        a
                    );
                }
            }
        }
        // The second stretch leads in from 4 mm out in the waste, and the last leads out as far.
        let radius = |p: &ToolpathPoint| p.position_mm[0].hypot(p.position_mm[1]);
        let on_outline = |p: &&ToolpathPoint| p.flags == PointFlags::CUTTING;
        let lead_in = &path.points[transfers[0]];
        let entered = path.points[transfers[0]..].iter().find(on_outline);
        let left = path.points.iter().rev().find(on_outline);
        let lead_out = &path.points[path.points.len() - 1];
        assert!(radius(lead_in) > radius(entered.unwrap()) + 3.5);
        assert!(radius(lead_out) > radius(left.unwrap()) + 3.5);
    }

    /// Regression: the step-down between passes began on the previous pass's last point, so two
    /// consecutive points coincided and the appliance refused the plan (SegmentTooShort).
    #[test]
    fn no_two_consecutive_points_coincide_across_passes() {
        let params = PathParams {
            passes: 3,
            ..PathParams::default()
        };
        let path = generate(
            &circle(15.0, 300),
            &frame(),
            &params,
            &Walls::default(),
            &Cover::Loop,
        )
        .unwrap();
        for (i, w) in path.points.windows(2).enumerate() {
            let d = (Point3::from(w[1].position_mm) - Point3::from(w[0].position_mm)).norm();
            assert!(d > 1e-3, "points {i} and {} are {d} mm apart", i + 1);
        }
    }

    #[test]
    fn leads_start_and_end_in_the_waste() {
        let path = generate(
            &circle(30.0, 942),
            &frame(),
            &PathParams::default(),
            &Walls::default(),
            &Cover::Loop,
        )
        .unwrap();
        let radius =
            |p: &ToolpathPoint| (p.position_mm[0].powi(2) + p.position_mm[1].powi(2)).sqrt();
        // Each lead point lies outward of the loop's first cutting point at the same depth.
        let mut loop_start = 0.0;
        for (i, p) in path.points.iter().enumerate() {
            if p.flags == PointFlags::CUTTING
                && !path.points[i - 1].flags.contains(PointFlags::CUTTING)
            {
                unreachable!("cutting points follow a lead-in");
            }
            if p.flags == PointFlags::CUTTING
                && path.points[i - 1].flags.contains(PointFlags::LEAD_IN)
            {
                loop_start = radius(p);
            }
        }
        assert!(loop_start > 0.0);
        for (i, p) in path.points.iter().enumerate() {
            if p.flags.contains(PointFlags::LEAD_IN) {
                let entry = path.points[i..]
                    .iter()
                    .find(|q| q.flags == PointFlags::CUTTING)
                    .unwrap();
                assert!(radius(p) >= radius(entry) - 1e-9, "lead-in inside the cut");
            }
        }
        let first = path.points.first().unwrap();
        assert!(
            first
                .flags
                .contains(PointFlags::LEAD_IN | PointFlags::PASS_START)
        );
        assert!(
            path.points
                .last()
                .unwrap()
                .flags
                .contains(PointFlags::LEAD_OUT)
        );
        // Consecutive points never jump more than the spacing.
        for w in path.points.windows(2) {
            let d = (Vector3::from(w[1].position_mm) - Vector3::from(w[0].position_mm)).norm();
            assert!(d < 1.5, "jump of {d} mm");
        }
    }

    /// A circle of radius 30 mm with a notch 3 mm deep and about 1.2 mm wide at `angle`: its
    /// bottom is far tighter than the 1 mm cutter.
    fn notched(angle: f64) -> Vec<SurfacePoint> {
        (0..942)
            .map(|i| {
                let t = TAU * i as f64 / 942.0;
                let from = (t - angle + TAU / 2.0).rem_euclid(TAU) - TAU / 2.0;
                let rad = 30.0 - 3.0 * (-(from * 30.0 / 0.6).powi(2)).exp();
                SurfacePoint {
                    point: Point3::new(rad * t.cos(), rad * t.sin(), 0.0),
                    normal: Vector3::z(),
                }
            })
            .collect()
    }

    /// Regression (SkullFix cases refused with "the cutter path crosses itself ... use a smaller
    /// cutter", naming a different point on each run): an inner corner tighter than the cutter is
    /// relieved, not refused. The cutter still reaches every contour point (nothing of the implant
    /// is left too large), cuts past the outline only at the notch, and the relief is reported
    /// there, the same on every run.
    #[test]
    fn a_notch_tighter_than_the_cutter_is_relieved_and_reported() {
        let params = PathParams {
            bevel_deg: 0.0,
            ..Default::default()
        };
        let contour = notched(1.0);
        let path = generate(&contour, &frame(), &params, &Walls::default(), &Cover::Loop)
            .expect("relieved, not refused");
        assert_eq!(path.reliefs.len(), 1, "{:?}", path.reliefs);
        let relief = &path.reliefs[0];
        let bottom = Point3::new(27.0 * 1f64.cos(), 27.0 * 1f64.sin(), 0.0);
        assert!(
            (Point3::from(relief.point) - bottom).norm() < 2.5,
            "relief at {:?}",
            relief.point
        );
        assert!(
            relief.depth_mm > 0.3 && relief.depth_mm <= params.cutter_radius_mm,
            "{relief:?}"
        );
        // The first pass's cutter axes (vertical here): how close each contour point comes to one.
        let axes: Vec<Point3<f64>> = path
            .points
            .iter()
            .take_while(|p| !p.flags.contains(PointFlags::LEAD_OUT))
            .filter(|p| p.flags == PointFlags::CUTTING)
            .map(|p| Point3::new(p.position_mm[0], p.position_mm[1], 0.0))
            .collect();
        for s in &contour {
            let nearest = axes
                .iter()
                .map(|a| (a - s.point).norm())
                .fold(f64::INFINITY, f64::min);
            assert!(
                nearest <= params.cutter_radius_mm + 0.01,
                "the cutter misses the contour at {:?} by {} mm",
                s.point,
                nearest - params.cutter_radius_mm
            );
            if (s.point - bottom).norm() > 4.0 {
                assert!(
                    nearest >= params.cutter_radius_mm - RELIEF_MIN_MM,
                    "cut past the outline away from the notch, at {:?}",
                    s.point
                );
            }
        }
        for w in path.points.windows(2) {
            let d = (Point3::from(w[1].position_mm) - Point3::from(w[0].position_mm)).norm();
            assert!(
                d >= MIN_STEP_MM && d <= 2.0 * params.spacing_mm + 1e-9,
                "a step of {d} mm"
            );
        }
        let again = generate(&contour, &frame(), &params, &Walls::default(), &Cover::Loop)
            .expect("relieved");
        assert_eq!(again.reliefs, path.reliefs);
    }

    /// A wall that leans over the defect (undercut, on the half x > 0 of a circle) would give an
    /// implant wider at the bottom than at the top: it could not go in. Its axes are turned
    /// upright along the insertion direction and the stretch is reported; the other half keeps
    /// the wall's own outward bevel, and no axis leans into the part.
    #[test]
    fn an_undercut_wall_is_cut_upright_along_the_insertion_direction_and_reported() {
        let contour = circle(25.0, 785);
        let walls: Vec<Option<Vector3<f64>>> = contour
            .iter()
            .map(|s| {
                let radial = s.point.coords.normalize();
                let lean = if s.point.x > 0.0 { -0.3 } else { 0.3 };
                Some((Vector3::z() + lean * radial).normalize())
            })
            .collect();
        let params = PathParams {
            bevel: BevelRule::FollowWall,
            ..Default::default()
        };
        let walls = Walls {
            axes: &walls,
            least_lean: &[],
            max_lean: &[],
        };
        let tool = tool_axes(&contour, &frame(), &params, &walls).unwrap();
        for (s, (a, turned)) in contour.iter().zip(tool.axes.iter().zip(&tool.turned_deg)) {
            let radial = s.point.coords.normalize();
            assert!(
                a.dot(&radial) > -1e-9,
                "leans into the part at {:?}",
                s.point
            );
            if s.point.x > 2.0 {
                assert!(a.dot(&radial).abs() < 1e-9 && *turned > 16.0, "{a:?}");
            }
            if s.point.x < -2.0 {
                assert!((a.dot(&radial) - 0.3 / 1.09f64.sqrt()).abs() < 1e-3);
                assert_eq!(*turned, 0.0);
            }
        }
        let path = generate(&contour, &frame(), &params, &walls, &Cover::Loop).unwrap();
        assert_eq!(
            path.insertion_limits.len(),
            1,
            "{:?}",
            path.insertion_limits
        );
        let limit = &path.insertion_limits[0];
        assert!(
            limit.point[0] > 0.0 && (limit.length_mm - 78.5).abs() < 6.0,
            "{limit:?}"
        );
    }

    /// Where the wall below asks the flank to lean out (here by 0.2 on the half y > 0 of a
    /// circle cut upright), the axis leans out by exactly that, the stretch is reported as the
    /// wall's, and the other half keeps its axis.
    #[test]
    fn a_flank_leans_out_as_far_as_the_wall_below_asks_and_is_reported() {
        let contour = circle(25.0, 785);
        let lean: Vec<f64> = contour
            .iter()
            .map(|s| if s.point.y > 0.0 { 0.2 } else { 0.0 })
            .collect();
        let params = PathParams {
            bevel_deg: 0.0,
            ..Default::default()
        };
        let walls = Walls {
            axes: &[],
            least_lean: &lean,
            max_lean: &[],
        };
        let tool = tool_axes(&contour, &frame(), &params, &walls).unwrap();
        for (s, a) in contour.iter().zip(&tool.axes) {
            let out = a.dot(&s.point.coords.normalize()) / a.z;
            let expected = if s.point.y > 0.0 { 0.2 } else { 0.0 };
            assert!((out - expected).abs() < 1e-9, "lean {out} at {:?}", s.point);
        }
        let path = generate(&contour, &frame(), &params, &walls, &Cover::Loop).unwrap();
        assert_eq!(
            path.insertion_limits.len(),
            1,
            "{:?}",
            path.insertion_limits
        );
        let limit = &path.insertion_limits[0];
        assert_eq!(limit.cause, LimitCause::WallBelow);
        assert!((limit.turned_deg - 0.2f64.atan().to_degrees()).abs() < 1e-6);
    }

    #[test]
    fn an_outline_that_crosses_itself_is_refused_and_names_its_lowest_crossing() {
        // A figure eight: no inside to keep.
        let eight: Vec<SurfacePoint> = (0..600)
            .map(|i| {
                let t = TAU * (i as f64 + 0.5) / 600.0;
                SurfacePoint {
                    point: Point3::new(20.0 * t.sin(), 10.0 * (2.0 * t).sin(), 0.0),
                    normal: Vector3::z(),
                }
            })
            .collect();
        let refused = generate(
            &eight,
            &frame(),
            &PathParams::default(),
            &Walls::default(),
            &Cover::Loop,
        );
        assert_eq!(
            refused.unwrap_err(),
            PathError::OutlineCrossesItself { point: 299 },
        );
    }

    /// The figure eight's two lobes meet once, at its middle (segments 299 and 599, the seam);
    /// a circle crosses nowhere.
    #[test]
    fn crossings_finds_each_crossing_pair_once() {
        let eight: Vec<Point3<f64>> = (0..600)
            .map(|i| {
                let t = TAU * (i as f64 + 0.5) / 600.0;
                Point3::new(20.0 * t.sin(), 10.0 * (2.0 * t).sin(), 0.0)
            })
            .collect();
        assert_eq!(crossings(&eight, &Vector3::z()), vec![(299, 599)]);
        let round: Vec<Point3<f64>> = circle(30.0, 100).iter().map(|s| s.point).collect();
        assert!(crossings(&round, &Vector3::z()).is_empty());
    }

    #[test]
    fn bad_parameters_are_refused() {
        let c = circle(30.0, 100);
        for p in [
            PathParams {
                spacing_mm: 0.0,
                ..Default::default()
            },
            PathParams {
                cutter_radius_mm: -1.0,
                ..Default::default()
            },
            PathParams {
                passes: 0,
                ..Default::default()
            },
            PathParams {
                bevel_deg: 80.0,
                ..Default::default()
            },
            PathParams {
                depth_mm: f64::NAN,
                ..Default::default()
            },
        ] {
            assert!(
                matches!(
                    generate(&c, &frame(), &p, &Walls::default(), &Cover::Loop),
                    Err(PathError::BadParameter(_))
                ),
                "{p:?}"
            );
        }
        assert_eq!(
            generate(
                &c[..2],
                &frame(),
                &PathParams::default(),
                &Walls::default(),
                &Cover::Loop
            )
            .unwrap_err(),
            PathError::TooFewPoints
        );
    }
}
