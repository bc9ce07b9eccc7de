//! The planning pipeline, from loaded models to a toolpath in the robot base frame, with every
//! transform, residual, parameter and timing recorded.
//!
//! Stages: CT outer table and scan registration ([`crate::registration`]); the defect contour in the
//! CT frame ([`crate::contour`]); the periodic closed curve through it, refitted once without the
//! points farther than three robust sigmas from the first fit ([`crate::curve`]); stations at the
//! path spacing projected onto the implant's top ([`crate::toolpath::projection`]); the bevelled,
//! compensated passes ([`crate::toolpath::path`]); the predicted gap at the top and bottom faces
//! ([`crate::gap`]); finally the map into the robot base by the implant localization. The implant
//! frame is the CT frame (the implant is designed on the CT).

use std::time::Instant;

use nalgebra::{Point3, Vector3};
use parry3d_f64::query::{Ray, RayCast};
use parry3d_f64::shape::TriMesh as ParryMesh;
use serde::Serialize;

use kerf_protocol::link::toolpath::ToolpathPoint;

use crate::budget::{
    BudgetInputs, BudgetTooLarge, CellErrors, ClearanceRule, ErrorBudget, Localization,
    error_budget,
};
use crate::contour::{self, Contour, ContourError, ContourParams};
use crate::curve::{ClosedCurve, CurveError};
use crate::frames::{Base, Ct, Implant, Rigid, Scan, TransformRecord};
use crate::gap::{self, GapStats};
use crate::mesh::TriMesh;
use crate::registration::coverage;
use crate::registration::icp::{IcpParams, IcpTarget};
use crate::registration::{self, OuterTableRule, Registration, RegistrationError, StageTimes};
use crate::spatial::PointIndex;
use crate::stats::median;
use crate::toolpath::path::{
    self, ContourFrame, Cover, InsertionLimit, PathError, PathParams, Relief, Walls,
};
use crate::toolpath::projection::{NoTopSurface, SurfacePoint, TopSurface};
use crate::toolpath::recut::{self, RecutError, RecutReport};
use crate::toolpath::{lean_limit, wall_clearance};
use kerf_protocol::link::plan_file::SafePlaneFile;

/// Why planning stopped, stage by stage.
#[derive(Debug)]
pub enum PlanError {
    /// The scan is a closed surface, not the open patch a scan of the defect is.
    ScanClosed,
    /// Registration refused.
    Registration(RegistrationError),
    /// The CT ends inside the scanned region: this share of the scan lies past an open edge of
    /// its mesh.
    CtCutOff {
        /// The share of the scan past the edge.
        share: f64,
    },
    /// No contour.
    Contour(ContourError),
    /// No curve.
    Curve(CurveError),
    /// No top surface on the implant.
    Implant(NoTopSurface),
    /// The implant's triangles could not be indexed for ray casting (the bottom face's gap).
    ImplantMesh(String),
    /// No toolpath.
    Path(PathError),
    /// No bottom face below the contour on the implant, so no depth to cut through.
    NoBottom,
    /// The error budget is too large to promise a fit.
    Budget(BudgetTooLarge),
    /// The measured edge of a cut could not be compared with the plan.
    Recut(RecutError),
    /// The measured edge is nowhere larger than the plan by more than the threshold.
    NothingToRecut {
        /// The largest excess over the plan, mm.
        worst_mm: f64,
        /// The threshold, mm.
        threshold_mm: f64,
    },
    /// The cut goes deeper than the cutter reaches.
    BeyondReach {
        /// The depth the cut needs, mm.
        depth_mm: f64,
        /// How deep the cutter cuts, mm.
        reach_mm: f64,
    },
}

impl std::fmt::Display for PlanError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PlanError::ScanClosed => write!(
                f,
                "scan: the scan is a closed surface, with no border; a handheld scan of the open \
                 defect is a patch with a border. Was the CT or the implant model given as --scan? \
                 Give the scan of the defect"
            ),
            PlanError::Registration(e) => write!(f, "registration: {e}"),
            PlanError::CtCutOff { share } => write!(
                f,
                "CT: {:.0} % of the registered scan lies past an open edge of the CT mesh: the \
                 CT ends inside the scanned region (cropped, or its field of view cut the skull \
                 there), and the scan beyond it would be taken for the defect. Give a CT model \
                 that covers the whole scanned area",
                share * 100.0
            ),
            PlanError::Contour(e) => write!(f, "defect contour: {e}"),
            PlanError::Curve(e) => write!(f, "contour curve: {e}"),
            PlanError::Implant(e) => write!(f, "implant: {e}"),
            PlanError::ImplantMesh(e) => write!(
                f,
                "implant: its triangles cannot be indexed to find its bottom face ({e}); \
                 repair the model (duplicate or degenerate faces)"
            ),
            PlanError::Path(e) => write!(f, "toolpath: {e}"),
            PlanError::Budget(e) => write!(f, "error budget: {e}"),
            PlanError::Recut(e) => write!(f, "recut: {e}"),
            PlanError::NothingToRecut {
                worst_mm,
                threshold_mm,
            } => write!(
                f,
                "recut: nothing to recut, the cut edge is nowhere larger than the plan by more \
                 than {threshold_mm:.2} mm (at most {worst_mm:.2} mm); press the implant in"
            ),
            PlanError::BeyondReach { depth_mm, reach_mm } => write!(
                f,
                "depth: the cut must go {depth_mm:.1} mm deep (the implant's thickness along its \
                 flanks, or --depth), but the cutter reaches {reach_mm} mm (--cutter-reach); the \
                 appliance would refuse the plan. Mount a cutter whose flutes reach deeper and \
                 give its reach, or cut less deep with --depth (the implant is then not cut \
                 through)"
            ),
            PlanError::NoBottom => write!(
                f,
                "implant: no bottom face found within {THICKNESS_REACH_MM} mm below the contour, so the depth to cut through is unknown; check that the implant model is closed and lies under the defect, or give --depth"
            ),
        }
    }
}

impl std::error::Error for PlanError {}

/// A refused plan: why, and the defect contour when it was found (CT frame), so that the place
/// the message names can be looked at.
#[derive(Debug)]
pub struct Refusal {
    /// Why.
    pub error: PlanError,
    /// The scan -> CT registration, once it succeeded (boxed: refusals stay small to return).
    pub registration: Option<Box<Rigid<Scan, Ct>>>,
    /// The contour, once extracted.
    pub contour: Option<Vec<Point3<f64>>>,
}

impl From<PlanError> for Refusal {
    fn from(error: PlanError) -> Self {
        Refusal {
            error,
            registration: None,
            contour: None,
        }
    }
}

impl std::fmt::Display for Refusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        self.error.fmt(f)
    }
}

impl std::error::Error for Refusal {}

/// Seconds per planning stage.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct PlanTimes {
    /// Registration, all its stages.
    pub registration: StageTimes,
    /// Contour extraction.
    pub contour_s: f64,
    /// Curve fit.
    pub curve_s: f64,
    /// Projection onto the implant.
    pub projection_s: f64,
    /// Toolpath generation.
    pub toolpath_s: f64,
    /// Gap prediction.
    pub gap_s: f64,
}

/// Everything a report needs besides the point lists.
#[derive(Debug, Clone, Serialize)]
pub struct PlanReport {
    /// Scan -> CT registration.
    pub registration: Registration,
    /// The contour extraction.
    pub contour: Contour,
    /// The fitted curve.
    pub curve: ClosedCurve,
    /// Contour points dropped as outliers before the final fit.
    pub contour_outliers: usize,
    /// Toolpath parameters.
    pub path: PathParams,
    /// Where the cut goes past the outline so that the implant goes in (inner corners and slots
    /// tighter than the cutter), implant frame.
    pub reliefs: Vec<Relief>,
    /// Predicted gap at the implant's top face.
    pub gap_top: Option<GapStats>,
    /// Predicted gap at the implant's bottom face, where each flank leaves it (against the scanned
    /// wall followed down to that depth); none when the cut does not go through everywhere.
    pub gap_bottom: Option<GapStats>,
    /// The cut's depth, and whether it goes through.
    pub depth: DepthReport,
    /// The error expected across the edge and the clearance it led to.
    pub budget: ErrorBudget,
    /// The direction the implant goes in along, and where it limited the bevel.
    pub insertion: InsertionReport,
    /// For a recut: what the measured edge of the first cut showed, and where the recut goes.
    pub recut: Option<RecutReport>,
    /// Every transform the plan went through.
    pub transforms: Vec<TransformRecord>,
    /// Seconds per stage.
    pub times: PlanTimes,
}

/// A plan: the toolpath in the robot base frame and what produced it.
#[derive(Debug, Clone)]
pub struct Plan {
    /// Toolpath points, robot base frame.
    pub points: Vec<ToolpathPoint>,
    /// Extracted contour, CT frame.
    pub contour: Vec<Point3<f64>>,
    /// Stations on the implant's top, implant frame (the planned top edge).
    pub stations: Vec<Point3<f64>>,
    /// Per-contour-point predicted top gap, mm.
    pub gaps_top: Vec<f64>,
    /// The safe plane, robot base frame.
    pub safe_plane: SafePlaneFile,
    /// The report.
    pub report: PlanReport,
}

/// The defect's edge at the implant's bottom: down each fitted wall profile from its edge point
/// (the wall's straight line) to `depth_at` that point below the outer table (measured along the
/// table's normal), where the scan showed the wall near the edge; the scanned wall points at the
/// median depth where too few profiles were fitted. At the bone's full depth the scanned points
/// crowd the rounded corner with the dura, so the profile's line is the better estimate of where
/// the implant's bottom must end.
fn defect_edge_at_depth(
    contour: &Contour,
    table: &IcpTarget,
    depth_at: impl Fn(&Point3<f64>) -> f64,
) -> Vec<Point3<f64>> {
    let along_walls: Vec<Point3<f64>> = contour
        .points
        .iter()
        .zip(&contour.wall_axes)
        .filter_map(|(q, rise)| {
            let rise = (*rise)?;
            let n = table.normal_at(q)?;
            let down = rise.dot(&n);
            (down > 0.2).then(|| q - rise * (depth_at(q) / down))
        })
        .collect();
    if along_walls.len() * 2 >= contour.points.len() {
        along_walls
    } else {
        let mut depths: Vec<f64> = contour.points.iter().map(&depth_at).collect();
        contour.wall_at_depth(median(&mut depths).unwrap_or(0.0))
    }
}

/// Where each station's cutter flank, followed down its tool axis, leaves the implant's bottom
/// face, and how deep that is below the station along its surface normal; none where no bottom is
/// found within `reach_mm` along the normal. A station lies on the top face and its axis points
/// out of it, so the ray starts inside the implant and its first hit is where it leaves.
fn bottom_edge(
    implant: &ParryMesh,
    stations: &[SurfacePoint],
    axes: &[Vector3<f64>],
    reach_mm: f64,
) -> Vec<Option<(Point3<f64>, f64)>> {
    /// Start of the ray below the top face, mm, so that it does not hit the top itself.
    const BELOW_TOP_MM: f64 = 0.05;
    stations
        .iter()
        .zip(axes)
        .map(|(s, axis)| {
            let cos = axis.dot(&s.normal).max(0.2);
            let ray = Ray::new(s.point - BELOW_TOP_MM * axis, -axis);
            let along = implant.cast_local_ray(&ray, reach_mm / cos, false)? + BELOW_TOP_MM;
            let bottom = s.point - along * axis;
            Some((bottom, (s.point - bottom).dot(&s.normal)))
        })
        .collect()
}

/// How deep the cut goes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub enum CutDepth {
    /// Through the implant: its own thickness along the contour (the deepest station's), measured
    /// down each station's flank; the through-cut allowance is added on the last pass.
    ThroughImplant,
    /// This depth below the top, mm (the through-cut allowance added on the last pass).
    Given(f64),
}

/// The depth the plan cuts to, and whether that goes through the implant.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DepthReport {
    /// What was asked; the depth it resolved to is the path parameters' `depth_mm`.
    pub rule: CutDepth,
    /// The implant's thickness along the contour, thinnest and thickest, mm (none where no
    /// bottom was found below a station).
    pub thickness_mm: Option<[f64; 2]>,
    /// Stations where the cut, allowance included, does not reach the implant's bottom face (or
    /// no bottom was found): there the bottom face is not cut through and no gap is predicted.
    pub stations_not_through: usize,
}

/// Where the insertion direction came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum InsertionRule {
    /// The mean of the scanned walls' directions: the axis the defect was cut along.
    Walls,
    /// The contour plane's normal (too few walls were fitted, or they disagree with it by more
    /// than `MAX_INSERTION_TILT_DEG` (45°)).
    ContourNormal,
}

/// The insertion direction and what it did to the bevel.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct InsertionReport {
    /// Unit direction out of the head, implant frame: the implant goes in along its opposite.
    pub direction: [f64; 3],
    /// Where it came from.
    pub rule: InsertionRule,
    /// Its angle from the contour plane's normal, degrees.
    pub tilt_deg: f64,
    /// Stretches where the tool axis was turned so that the implant goes in.
    pub limits: Vec<InsertionLimit>,
    /// Stations whose flank the scanned wall below the wall fit asked to lean out (where the
    /// scan saw no wall below, nothing was asked).
    pub stations_leaning_for_wall: usize,
    /// Stretches where the wall narrows the hole faster than the tool can lean.
    pub steep_walls: Vec<SteepWall>,
}

/// A stretch where the scanned wall below narrows the hole faster than the tool can lean to
/// follow it (the axis would tilt past [`MAX_TOOL_TILT_DEG`] from the base's +z): the flank
/// leans as far as it may, and the implant meets the wall there.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SteepWall {
    /// First station of the stretch (path order).
    pub first: usize,
    /// Last station of the stretch.
    pub last: usize,
    /// The station where the wall lies deepest inside the flank, implant frame, mm.
    pub point: [f64; 3],
    /// How far the wall lies inside the flank there, beyond the clearance, mm.
    pub overlap_mm: f64,
    /// How far the outline was moved inward there for it, mm (at most
    /// [`wall_clearance::MAX_INSET_MM`], less where a tight inner corner would loop); the top
    /// gap grows by it.
    pub inset_mm: f64,
    /// Length of the stretch along the outline, mm.
    pub length_mm: f64,
    /// The points of the stations moved inward for it (the stretch and the insets ramping down
    /// beside it, to 0.02 mm), before the move, implant frame, mm.
    pub points: Vec<[f64; 3]>,
}

/// Stations each way of a loop whose insets are halved to undo it.
const LOOP_WINDOW_MM: f64 = 2.0;
/// Times the insets are halved where the moved outline loops.
const LOOP_TRIES: usize = 6;

/// The planned outline's frame for moving its stations inward.
struct Outline<'a> {
    centre: &'a Point3<f64>,
    /// The contour plane's normal.
    up: &'a Vector3<f64>,
    top: &'a TopSurface,
    spacing_mm: f64,
}

/// `on` (outline order) moved inward along the top surface by `by(i)` mm at station `i`, back
/// onto the top surface: across the outline (its outward normal about `up`, over a millimetre
/// either way so that a station's noise does not turn its move), in the surface's tangent plane.
fn inward(
    on: &[SurfacePoint],
    outline: &Outline<'_>,
    by: impl Fn(usize) -> f64,
) -> Vec<SurfacePoint> {
    let points: Vec<Point3<f64>> = on.iter().map(|s| s.point).collect();
    path::outward_normals(&points, outline.centre, outline.up, outline.spacing_mm)
        .iter()
        .zip(on)
        .enumerate()
        .map(|(i, (w, s))| {
            let along_top = (w - w.dot(&s.normal) * s.normal)
                .try_normalize(1e-9)
                .unwrap_or(*w);
            outline.top.project(&(s.point - by(i) * along_top))
        })
        .collect()
}

/// Longest loop of the moved outline cut off along its chord, mm of outline: a corner tighter
/// than its inset; a longer loop is not a corner.
const LOOP_CHORD_MAX_MM: f64 = 10.0;

/// `moved` with each loop of `loops` (pairs of crossing segments, as [`path::crossings`] gives
/// them) of at most `longest` stations cut off: its stations spread along the chord between the
/// two that stay, back onto the top surface, as an offset curve has its swallowtail trimmed at a
/// corner tighter than the offset. False where a loop was longer.
fn without_loops(
    moved: &mut [SurfacePoint],
    loops: &[(usize, usize)],
    top: &TopSurface,
    longest: usize,
) -> bool {
    let n = moved.len();
    let mut all = true;
    for &(i, j) in loops {
        // The loop is the shorter way round between the two segments: stations from + 1 to
        // from + count; from and from + count + 1 stay.
        let (from, count) = if j - i <= n / 2 {
            (i, j - i)
        } else {
            (j, n - (j - i))
        };
        if count > longest {
            all = false;
            continue;
        }
        let (a, b) = (moved[from].point, moved[(from + count + 1) % n].point);
        for k in 1..=count {
            let t = k as f64 / (count + 1) as f64;
            moved[(from + k) % n] = top.project(&(a + (b - a) * t));
        }
    }
    all
}

/// Rounds of loop trimming before an inset is halved instead.
const TRIM_ROUNDS: usize = 3;

/// The stations moved inward where the wall still overlaps the flank or a steep flank needs more
/// than the clearance (`asked_mm` per station, the two added, smoothed by
/// [`wall_clearance::inset`]), with the inset each was given, mm. Where the moved
/// outline loops (a corner tighter than the inset), the loop is trimmed off ([`without_loops`]);
/// around a loop too long to trim, the insets are halved until it does not loop, and where
/// halving does not undo it, the inset is dropped.
fn inset_for_steep_walls(
    stations: Vec<SurfacePoint>,
    asked_mm: &[f64],
    outline: &Outline<'_>,
) -> (Vec<SurfacePoint>, Vec<f64>) {
    let points: Vec<Point3<f64>> = stations.iter().map(|s| s.point).collect();
    let mut inset = wall_clearance::inset(&points, asked_mm);
    let n = stations.len();
    if inset.iter().all(|d| *d <= 0.0) {
        return (stations, vec![0.0; n]);
    }
    let window = (LOOP_WINDOW_MM / outline.spacing_mm).ceil() as usize % n.max(1);
    let longest = (LOOP_CHORD_MAX_MM / outline.spacing_mm).ceil() as usize;
    for attempt in 0..=LOOP_TRIES {
        let moved = inward(&stations, outline, |i| inset[i]);
        let moved_points: Vec<Point3<f64>> = moved.iter().map(|s| s.point).collect();
        let mut loops = path::crossings(&moved_points, outline.up);
        if loops.is_empty() {
            return (moved, inset);
        }
        let mut trimmed = moved.clone();
        for _ in 0..TRIM_ROUNDS {
            if !without_loops(&mut trimmed, &loops, outline.top, longest) {
                break;
            }
            let points: Vec<Point3<f64>> = trimmed.iter().map(|s| s.point).collect();
            loops = path::crossings(&points, outline.up);
            if loops.is_empty() {
                return (trimmed, inset);
            }
        }
        let factor = if attempt + 1 < LOOP_TRIES { 0.5 } else { 0.0 };
        for (i, j) in loops {
            for k in
                (0..=2 * window).flat_map(|o| [(i + n + o - window) % n, (j + n + o - window) % n])
            {
                inset[k] *= factor;
            }
        }
    }
    (stations, vec![0.0; n])
}

/// Least overlap of the wall with a flank that [`SteepWall`] reports, mm.
const STEEP_WALL_MIN_MM: f64 = 0.02;

/// The stretches of stations (`points`, path order) whose flank the wall overlaps by more than
/// [`STEEP_WALL_MIN_MM`] (`overlap_mm` per station), with the inset each station was given
/// (`inset_mm`).
fn steep_walls(
    points: &[Point3<f64>],
    overlap_mm: &[f64],
    inset_mm: &[f64],
    spacing_mm: f64,
) -> Vec<SteepWall> {
    let n = points.len();
    path::runs(n, |i| overlap_mm[i] > STEEP_WALL_MIN_MM)
        .into_iter()
        .map(|run| {
            let worst = path::worst_of(&run, |i| overlap_mm[i]);
            let moved = |i: &usize| inset_mm[*i] > STEEP_WALL_MIN_MM;
            let before = (1..n).map(|k| (run[0] + n - k) % n).take_while(moved);
            let after = (1..n)
                .map(|k| (run[run.len() - 1] + k) % n)
                .take_while(moved);
            let mut stations: Vec<usize> = before.chain(run.iter().copied()).chain(after).collect();
            stations.sort_unstable();
            stations.dedup();
            SteepWall {
                first: run[0],
                last: run[run.len() - 1],
                point: points[worst].coords.into(),
                overlap_mm: overlap_mm[worst],
                inset_mm: inset_mm[worst],
                length_mm: run.len() as f64 * spacing_mm,
                points: stations.iter().map(|&i| points[i].coords.into()).collect(),
            }
        })
        .collect()
}

/// Largest angle between the walls' mean direction and the contour's normal taken as the
/// insertion direction, degrees.
const MAX_INSERTION_TILT_DEG: f64 = 45.0;

/// The insertion direction: the mean of the scanned walls' directions where at least half the
/// contour has one (a defect sawn along an axis has its walls along it, whatever their lean on
/// the skull), the contour's normal `up` otherwise.
fn insertion_direction(
    wall_axes: &[Option<Vector3<f64>>],
    up: &Vector3<f64>,
) -> (Vector3<f64>, InsertionRule) {
    let known: Vec<Vector3<f64>> = wall_axes.iter().flatten().map(|a| a.normalize()).collect();
    let mean = known.iter().sum::<Vector3<f64>>().try_normalize(1e-9);
    match mean {
        Some(d)
            if 2 * known.len() >= wall_axes.len()
                && d.angle(up) <= MAX_INSERTION_TILT_DEG.to_radians() =>
        {
            (d, InsertionRule::Walls)
        }
        _ => (*up, InsertionRule::ContourNormal),
    }
}

/// Largest tilt of a tool axis from the base's +z that a plan asks, degrees: 3° inside the
/// appliance's default limit (60°), for the implant's pose on the fixture.
pub const MAX_TOOL_TILT_DEG: f64 = 57.0;

/// The largest outward lean (the tangent of its angle from `d`, toward `w`) whose axis
/// `d + lean w` stays within `limit_deg` of `base_up`: 0 where `d` itself is beyond it.
fn tilt_lean_limit(
    d: &Vector3<f64>,
    w: &Vector3<f64>,
    base_up: &Vector3<f64>,
    limit_deg: f64,
) -> f64 {
    let limit = limit_deg.to_radians();
    let tilt = |lean: f64| (d + lean * w).angle(base_up);
    if tilt(0.0) > limit {
        return 0.0;
    }
    // The tilt grows with the lean once past its least; bisect on the angle of the lean.
    let (mut lo, mut hi) = (0.0_f64, std::f64::consts::FRAC_PI_2);
    if tilt(hi.tan()) <= limit {
        return f64::INFINITY;
    }
    for _ in 0..40 {
        let mid = 0.5 * (lo + hi);
        if tilt(mid.tan()) <= limit {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    lo.tan()
}

/// How far the safe plane lies above the highest point of the implant and the path, mm.
pub const SAFE_MARGIN_MM: f64 = 10.0;

/// The safe plane, robot base frame: its normal the insertion direction (out of the head), its
/// height [`SAFE_MARGIN_MM`] above the highest of the implant's vertices and the path's points
/// (`points`, base frame).
fn safe_plane(
    implant: &TriMesh,
    implant_to_base: &Rigid<Implant, Base>,
    insertion: &Vector3<f64>,
    points: &[ToolpathPoint],
) -> SafePlaneFile {
    let normal = implant_to_base.apply_vector(insertion).normalize();
    let highest = implant
        .vertices
        .iter()
        .map(|v| implant_to_base.apply(v))
        .chain(points.iter().map(|p| Point3::from(p.position_mm)))
        .map(|p| normal.dot(&p.coords))
        .fold(f64::NEG_INFINITY, f64::max);
    SafePlaneFile {
        normal: normal.into(),
        height_mm: highest + SAFE_MARGIN_MM,
    }
}

/// Farthest below a station the implant's bottom is looked for, mm.
const THICKNESS_REACH_MM: f64 = 40.0;

/// Inputs of [`plan`].
pub struct PlanInputs<'a> {
    /// CT skull model (intact, preoperative), CT frame.
    pub ct: &'a TriMesh,
    /// Scan of the open defect, scan frame.
    pub scan: &'a TriMesh,
    /// Implant model, implant (= CT) frame.
    pub implant: &'a TriMesh,
    /// Initial scan -> CT pose (from landmarks).
    pub initial: Rigid<Scan, Ct>,
    /// Implant -> robot base (from fiducial localization); identity when uncalibrated.
    pub implant_to_base: Rigid<Implant, Base>,
    /// How deep to cut (the path parameters' depth is replaced by the depth this resolves to).
    pub depth: CutDepth,
    /// The implant's localization (its fiducials and the fit's error); none for a plan left in
    /// the implant frame.
    pub localization: Option<Localization>,
    /// The cell's error figures.
    pub cell: CellErrors,
    /// How the clearance is chosen.
    pub clearance: ClearanceRule,
    /// The largest clearance the budget may ask for, mm.
    pub max_clearance_mm: f64,
    /// The measured top edge of a first cut of this plan, implant frame: plan the recut of the
    /// stretches still too large instead of the cut (see [`crate::toolpath::recut`]).
    pub recut: Option<&'a [Point3<f64>]>,
}

/// The largest clearance the automatic rule may choose, mm: beyond it the implant sits loose.
pub const MAX_CLEARANCE_MM: f64 = 0.5;

impl<'a> PlanInputs<'a> {
    /// The inputs for these models with the defaults: no localization (the implant frame),
    /// through the implant, the default cell, the automatic clearance up to
    /// [`MAX_CLEARANCE_MM`].
    pub fn new(
        ct: &'a TriMesh,
        scan: &'a TriMesh,
        implant: &'a TriMesh,
        initial: Rigid<Scan, Ct>,
    ) -> Self {
        Self {
            ct,
            scan,
            implant,
            initial,
            implant_to_base: Rigid::identity(),
            depth: CutDepth::ThroughImplant,
            localization: None,
            cell: CellErrors::default(),
            clearance: ClearanceRule::Auto,
            max_clearance_mm: MAX_CLEARANCE_MM,
            recut: None,
        }
    }
}

/// Runs the pipeline.
pub fn plan(inputs: &PlanInputs<'_>, path_params: &PathParams) -> Result<Plan, Refusal> {
    let scan_rim = inputs.scan.boundary_vertices();
    if !scan_rim.contains(&true) {
        return Err(PlanError::ScanClosed.into());
    }
    let mut times = PlanTimes::default();
    let mut stage_times = StageTimes::default();
    let target =
        registration::outer_table_target(inputs.ct, OuterTableRule::Visibility, &mut stage_times)
            .map_err(PlanError::Registration)?;
    let mut registration = registration::register_to_target(
        &target,
        inputs.scan,
        &scan_rim,
        inputs.initial,
        &IcpParams::default(),
        stage_times,
    )
    .map_err(PlanError::Registration)?;
    registration.ct_vertices = inputs.ct.vertices.len();
    times.registration = registration.times;
    let scan_to_ct = registration.icp.transform;

    let t = Instant::now();
    let scan_in_ct = inputs.scan.moved(|p| scan_to_ct.apply(p));
    let to_table = target.signed_distances(&scan_in_ct.vertices);
    let share = coverage::share_past_open_edge(inputs.ct, &scan_in_ct.vertices, &to_table);
    let registered = |error: PlanError| Refusal {
        error,
        registration: Some(Box::new(scan_to_ct)),
        contour: None,
    };
    if share > coverage::MAX_SHARE_PAST_EDGE {
        return Err(registered(PlanError::CtCutOff { share }));
    }
    // The implant's ray-casting mesh is built beside the contour, which runs mostly on one core.
    let (contour, implant_mesh) = rayon::join(
        || contour::extract(&scan_in_ct, &target, &to_table, &ContourParams::default()),
        || {
            ParryMesh::new(
                inputs.implant.vertices.clone(),
                inputs.implant.faces.clone(),
            )
        },
    );
    let contour = contour.map_err(|e| registered(PlanError::Contour(e)))?;
    times.contour_s = t.elapsed().as_secs_f64();
    let refused = |error: PlanError| Refusal {
        contour: Some(contour.points.clone()),
        ..registered(error)
    };

    let t = Instant::now();
    let first = ClosedCurve::fit(&contour.points).map_err(|e| refused(PlanError::Curve(e)))?;
    // A curve as a polyline 0.25 mm apart, to measure distances to it.
    let dense = |c: &ClosedCurve| -> Vec<Point3<f64>> {
        c.sample(0.25).into_iter().map(|(_, p)| p).collect()
    };
    let first_line = dense(&first);
    let r: Vec<f64> = contour
        .points
        .iter()
        .map(|p| gap::distance_to_closed_polyline(p, &first_line))
        .collect();
    let scale = 1.4826 * median(&mut r.clone()).unwrap_or(0.0).max(1e-3);
    let kept: Vec<Point3<f64>> = contour
        .points
        .iter()
        .zip(&r)
        .filter(|(_, d)| **d <= 3.0 * scale.max(0.05))
        .map(|(p, _)| *p)
        .collect();
    let outliers = contour.points.len() - kept.len();
    let curve = ClosedCurve::fit(&kept).map_err(|e| refused(PlanError::Curve(e)))?;
    times.curve_s = t.elapsed().as_secs_f64();

    let t = Instant::now();
    let normal = Vector3::from(curve.normal);
    // The curve's normal is oriented by the contour's winding; the implant's top faces where the
    // outer table's normals point along the contour.
    let outward: Vector3<f64> = contour
        .points
        .iter()
        .filter_map(|p| target.normal_at(p))
        .sum();
    let up = if normal.dot(&outward) < 0.0 {
        -normal
    } else {
        normal
    };
    let top = TopSurface::new(inputs.implant, &up).map_err(|e| refused(PlanError::Implant(e)))?;
    let on_contour: Vec<SurfacePoint> = curve
        .sample(path_params.spacing_mm)
        .iter()
        .map(|(_, p)| top.project(p))
        .collect();
    let centre = Point3::from(curve.centre);
    let contour_points: Vec<Point3<f64>> = on_contour.iter().map(|s| s.point).collect();
    let mut budget = error_budget(
        &BudgetInputs {
            contour: &contour.points,
            curve: &dense(&curve),
            stations: &contour_points,
            registration_sigma_mm: registration.uncertainty_mm,
            localization: inputs.localization.as_ref(),
            cell: inputs.cell,
        },
        inputs.clearance,
        inputs.max_clearance_mm,
    )
    .map_err(|e| refused(PlanError::Budget(e)))?;
    // The planned outline: the contour moved inward by the clearance along the top (the budget's
    // errors are across the edge in the surface), back onto it.
    let outline = Outline {
        centre: &centre,
        up: &up,
        top: &top,
        spacing_mm: path_params.spacing_mm,
    };
    let stations = inward(&on_contour, &outline, |_| budget.clearance_mm);
    times.projection_s = t.elapsed().as_secs_f64();

    let t = Instant::now();
    // Each station takes the wall axis of the nearest contour point (the implant frame is the CT's).
    let wall_axes: Vec<Option<Vector3<f64>>> = match PointIndex::new(&contour.points) {
        Ok(index) => stations
            .iter()
            .map(|s| contour.wall_axes[index.nearest(&s.point).0 as usize])
            .collect(),
        Err(_) => Vec::new(),
    };
    let (insertion, insertion_rule) = insertion_direction(&contour.wall_axes, &up);
    let frame = ContourFrame {
        centre,
        normal: up,
        insertion,
    };
    let station_points: Vec<Point3<f64>> = stations.iter().map(|s| s.point).collect();
    let implant_mesh = implant_mesh.map_err(|e| refused(PlanError::ImplantMesh(e.to_string())))?;
    // The tool axes do not depend on the depth: they give the implant's thickness down each
    // flank, and so the depth that cuts through.
    let mut params = *path_params;
    let ruled = Walls {
        axes: &wall_axes,
        least_lean: &[],
        max_lean: &[],
    };
    let first_axes = path::tool_axes(&stations, &frame, &params, &ruled)
        .map_err(|e| refused(PlanError::Path(e)))?
        .axes;
    // Each flank leans out as far as the scanned wall below it asks, down to where the rule's
    // flank leaves the implant's bottom, measured along the insertion direction (the depth the
    // wall's bands are measured in).
    let reach: Vec<Option<f64>> =
        bottom_edge(&implant_mesh, &stations, &first_axes, THICKNESS_REACH_MM)
            .iter()
            .zip(&station_points)
            .map(|(b, p)| b.map(|(bottom, _)| (p - bottom).dot(&insertion)))
            .collect();
    // The most each axis may lean: within MAX_TOOL_TILT_DEG of the base's +z, and with the
    // cutter clear of the kept part.
    let outward = path::outward_normals(&station_points, &centre, &insertion, params.spacing_mm);
    let base_up = inputs.implant_to_base.inverse().apply_vector(&Vector3::z());
    let clear_of_part = lean_limit::max_lean(
        &station_points,
        &outward,
        &insertion,
        &reach,
        params.cutter_radius_mm + lean_limit::MARGIN_MM,
    );
    let max_lean: Vec<f64> = outward
        .iter()
        .zip(&clear_of_part)
        .map(|(w, part)| tilt_lean_limit(&insertion, w, &base_up, MAX_TOOL_TILT_DEG).min(*part))
        .collect();
    let wall = wall_clearance::off_the_implant_surface(&contour.deep, &implant_mesh, &insertion);
    let clear = wall_clearance::least_lean(
        &station_points,
        &outward,
        &insertion,
        &reach,
        &wall,
        &max_lean,
        &wall_clearance::TopEdge {
            clearance_mm: budget.clearance_mm,
            sigma_mm: &budget.station_contour_sigma_mm,
        },
    );

    // A steep flank moves across the edge by its lean times the errors along the insertion
    // direction: where that needs more than the clearance, the station moves in by the rest.
    let leans = path::tool_axes(
        &stations,
        &frame,
        &params,
        &Walls {
            axes: &wall_axes,
            least_lean: &clear.lean,
            max_lean: &max_lean,
        },
    )
    .map_err(|e| refused(PlanError::Path(e)))?
    .leans;
    let flank_margin = budget.flank_margin(&leans);
    // Where the wall narrows the hole faster than a flank may lean, the outline moves inward by
    // what the wall still overlaps (smoothed along the path): a wider gap at the top there
    // instead of an implant that jams.
    let asked: Vec<f64> = clear
        .overlap_mm
        .iter()
        .zip(&flank_margin)
        .map(|(o, m)| o + m)
        .collect();
    let (stations, inset) = inset_for_steep_walls(stations, &asked, &outline);
    let steep_walls = steep_walls(
        &station_points,
        &clear.overlap_mm,
        &inset,
        params.spacing_mm,
    );
    let station_points: Vec<Point3<f64>> = stations.iter().map(|s| s.point).collect();
    let least_lean = clear.lean;
    let leaning = least_lean.iter().filter(|l| **l > 0.0).count();
    let walls = Walls {
        axes: &wall_axes,
        least_lean: &least_lean,
        max_lean: &max_lean,
    };
    let axes = path::tool_axes(&stations, &frame, &params, &walls)
        .map_err(|e| refused(PlanError::Path(e)))?
        .axes;
    let bottom = bottom_edge(&implant_mesh, &stations, &axes, THICKNESS_REACH_MM);
    let thickness = bottom.iter().flatten().map(|(_, d)| *d).fold(None, |m, d| {
        let [lo, hi] = m.unwrap_or([d, d]);
        Some([lo.min(d), hi.max(d)])
    });
    params.depth_mm = match (inputs.depth, thickness) {
        (CutDepth::Given(mm), _) => mm,
        (CutDepth::ThroughImplant, Some([_, thickest])) => thickest,
        (CutDepth::ThroughImplant, None) => return Err(refused(PlanError::NoBottom)),
    };
    if params.depth_mm > params.cutter_reach_mm {
        return Err(refused(PlanError::BeyondReach {
            depth_mm: params.depth_mm,
            reach_mm: params.cutter_reach_mm,
        }));
    }
    let cut = path::generate(&stations, &frame, &params, &walls, &Cover::Loop)
        .map_err(|e| refused(PlanError::Path(e)))?;
    // A recut: the stretches the measured edge shows still too large, each in one pass, aimed
    // through the inverse of the cell's systematic error so that the same cell lands it on plan.
    let (cut_points, recut) = match inputs.recut {
        None => (cut.points.clone(), None),
        Some(measured) => {
            let r = recut::recut(
                &station_points,
                &path::outward_normals(&station_points, &centre, &up, params.spacing_mm),
                measured,
                budget.clearance_mm,
                params.spacing_mm,
            )
            .map_err(|e| refused(PlanError::Recut(e)))?;
            if r.report.stretches.is_empty() {
                return Err(refused(PlanError::NothingToRecut {
                    worst_mm: r.report.worst_mm,
                    threshold_mm: r.report.threshold_mm,
                }));
            }
            params.passes = 1;
            let cover = Cover::Stretches(r.report.stretches.clone());
            let pass = path::generate(&stations, &frame, &params, &walls, &cover)
                .map_err(|e| refused(PlanError::Path(e)))?;
            let aim = r.error.inverse();
            let points = pass
                .points
                .iter()
                .map(|p| ToolpathPoint {
                    position_mm: aim.apply(&Point3::from(p.position_mm)).coords.into(),
                    axis: aim.apply_vector(&Vector3::from(p.axis)).into(),
                    flags: p.flags,
                })
                .collect();
            (points, Some(r.report))
        }
    };
    times.toolpath_s = t.elapsed().as_secs_f64();

    let t = Instant::now();
    let top_edge = station_points;
    let (gaps_top, gap_top) = gap::predict(&contour.points, &top_edge);
    let reached = params.depth_mm + params.through_mm;
    let through: Vec<(Point3<f64>, f64)> = bottom
        .iter()
        .flatten()
        .copied()
        .filter(|(_, d)| *d <= reached)
        .collect();
    let depth = DepthReport {
        rule: inputs.depth,
        thickness_mm: thickness,
        stations_not_through: stations.len() - through.len(),
    };
    let gap_bottom = if depth.stations_not_through == 0 {
        let station_points: Vec<Point3<f64>> = through.iter().map(|(p, _)| *p).collect();
        // Each contour point is followed down to the bottom's depth at the nearest station.
        let stations_index = PointIndex::new(&top_edge).ok();
        let depth_at = |q: &Point3<f64>| {
            stations_index
                .as_ref()
                .and_then(|index| through.get(index.nearest(q).0 as usize))
                .map_or(params.depth_mm, |(_, d)| *d)
        };
        gap::predict(
            &defect_edge_at_depth(&contour, &target, depth_at),
            &station_points,
        )
        .1
    } else {
        None
    };
    times.gap_s = t.elapsed().as_secs_f64();

    let to_base = |p: &ToolpathPoint| ToolpathPoint {
        position_mm: inputs
            .implant_to_base
            .apply(&Point3::from(p.position_mm))
            .coords
            .into(),
        axis: inputs
            .implant_to_base
            .apply_vector(&Vector3::from(p.axis))
            .into(),
        flags: p.flags,
    };
    let points: Vec<ToolpathPoint> = cut_points.iter().map(to_base).collect();
    let safe_plane = safe_plane(inputs.implant, &inputs.implant_to_base, &insertion, &points);
    let ct_is_implant: Rigid<Ct, Implant> = Rigid::identity();
    let report = PlanReport {
        transforms: vec![
            scan_to_ct.record(),
            ct_is_implant.record(),
            inputs.implant_to_base.record(),
            (inputs.implant_to_base * ct_is_implant * scan_to_ct).record(),
        ],
        registration,
        contour_outliers: outliers,
        contour,
        curve,
        path: params,
        reliefs: cut.reliefs.clone(),
        gap_top,
        gap_bottom,
        depth,
        budget,
        insertion: InsertionReport {
            direction: insertion.into(),
            rule: insertion_rule,
            tilt_deg: insertion.angle(&up).to_degrees(),
            limits: cut.insertion_limits.clone(),
            steep_walls,
            stations_leaning_for_wall: leaning,
        },
        recut,
        times,
    };
    Ok(Plan {
        points,
        contour: report.contour.points.clone(),
        stations: top_edge,
        gaps_top,
        safe_plane,
        report,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A square outline 20 mm across on a flat top (z = 0), counter-clockwise, its stations
    /// 0.2 mm apart, moved inward by a steep wall's full inset everywhere: its sharp corners are
    /// tighter than the inset, and the moved outline loops there. The loops are trimmed off; the
    /// inset stays whole (halved around each loop, it would leave the wall 1.5 mm over the flank
    /// and the implant would jam) and the outline does not cross itself.
    #[test]
    fn regression_a_steep_walls_inset_round_a_sharp_corner_is_trimmed_not_halved() {
        let plate = TriMesh {
            vertices: vec![
                Point3::new(-50.0, -50.0, 0.0),
                Point3::new(50.0, -50.0, 0.0),
                Point3::new(50.0, 50.0, 0.0),
                Point3::new(-50.0, 50.0, 0.0),
            ],
            faces: vec![[0, 1, 2], [0, 2, 3]],
            normals: None,
        };
        let up = Vector3::z();
        let top = TopSurface::new(&plate, &up).unwrap();
        let corners = [(-10.0, -10.0), (10.0, -10.0), (10.0, 10.0), (-10.0, 10.0)];
        let stations: Vec<SurfacePoint> = (0..4)
            .flat_map(|c| {
                let (a, b) = (corners[c], corners[(c + 1) % 4]);
                (0..100).map(move |k| {
                    let t = k as f64 / 100.0;
                    SurfacePoint {
                        point: Point3::new(a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t, 0.0),
                        normal: Vector3::z(),
                    }
                })
            })
            .collect();
        let centre = Point3::origin();
        let outline = Outline {
            centre: &centre,
            up: &up,
            top: &top,
            spacing_mm: 0.2,
        };
        let overlap = vec![wall_clearance::MAX_INSET_MM; stations.len()];
        let (moved, inset) = inset_for_steep_walls(stations, &overlap, &outline);
        assert!(
            inset
                .iter()
                .all(|d| (d - wall_clearance::MAX_INSET_MM).abs() < 1e-12),
            "an inset was cut: {:?}",
            inset.iter().copied().fold(f64::INFINITY, f64::min)
        );
        let points: Vec<Point3<f64>> = moved.iter().map(|s| s.point).collect();
        assert!(path::crossings(&points, &up).is_empty());
        // Along the sides the stations move in by the whole inset; at a corner, moved along the
        // normal averaged round it, by the inset along the diagonal.
        let inset_mm = wall_clearance::MAX_INSET_MM;
        for p in &points {
            let inside = 10.0 - p.x.abs().max(p.y.abs());
            let from_corner = 10.0 - p.x.abs().min(p.y.abs());
            let least = if from_corner > 2.0 {
                inset_mm
            } else {
                inset_mm / 2f64.sqrt()
            };
            assert!(
                inside > least - 0.05,
                "{p} is {inside} mm inside the square"
            );
        }
    }

    /// The axis `d + lean w` (w across d) reaches the tilt limit from the base's +z at the
    /// lean the geometry gives: `tan(limit)` from an upright `d`, `tan(limit - tilt)` from a
    /// `d` already tilted toward `w`, `tan(limit + tilt)` from one tilted away; none from a `d`
    /// beyond the limit.
    #[test]
    fn the_most_a_flank_may_lean_keeps_its_axis_within_the_tilt_limit() {
        let up = Vector3::z();
        // d tilted by `deg` toward +x, and the outward normal across it toward +x.
        let tilted = |deg: f64| {
            let (s, c) = deg.to_radians().sin_cos();
            (Vector3::new(s, 0.0, c), Vector3::new(c, 0.0, -s))
        };
        for (tilt, expected_deg) in [(0.0, 57.0), (10.0, 47.0), (-10.0, 67.0)] {
            let (d, w) = tilted(tilt);
            let lean = tilt_lean_limit(&d, &w, &up, 57.0);
            assert!(
                (lean.atan().to_degrees() - expected_deg).abs() < 1e-6,
                "tilt {tilt}: lean {lean}"
            );
            assert!(((d + lean * w).angle(&up).to_degrees() - 57.0).abs() < 1e-6);
        }
        let (beyond, w) = tilted(60.0);
        assert_eq!(tilt_lean_limit(&beyond, &w, &up, 57.0), 0.0);
        // Leaning across the plane of the tilt: the limit is reached with the axis turned aside.
        let (d, _) = tilted(30.0);
        let lean = tilt_lean_limit(&d, &Vector3::y(), &up, 57.0);
        // cos 57° = cos 30° / |d + lean y|.
        let expected = ((30f64.to_radians().cos() / 57f64.to_radians().cos()).powi(2) - 1.0).sqrt();
        assert!((lean - expected).abs() < 1e-6, "{lean} against {expected}");
    }
}
