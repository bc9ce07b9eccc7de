//! `kerf-sim study`: the whole chain over a set of real cases, as a user runs it, in one table.
//!
//! For each SkullFix case the simulator makes the case from its masks ([`RealCase`]), and for each
//! scan seed writes the specimen files; `kerf plan` (the program under test, run as a separate
//! process) plans the cut with each bevel rule; the cut simulator sweeps the plan's cutter through
//! the oversized implant, and the gap simulator measures the cut edges against the true rims; the
//! appliance's own validation, with the reference cell's limits, says whether the cell would take
//! the plan. The planner's own code is never linked here: the study sees only what a user sees,
//! its files and its exit status.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use nalgebra::{Matrix4, Point3, Vector3};
use parry3d_f64::shape::TriMesh as ParryMesh;
use serde::Serialize;

use kerf_appliance::core::limits::Limits;
use kerf_appliance::core::rehearsal::check;
use kerf_cell::specimen::Specimen;
use kerf_protocol::link::plan_file::PlanFile;
use kerf_sim::contour_error::contour_error;
use kerf_sim::files::{read_ply, write_json};
use kerf_sim::gap::{GapSummary, signed_gaps, summarize};
use kerf_sim::real_case::{RealCase, RealCaseParams};
use kerf_sim::stats::median;

use kerf_sim::seat::{SeatResult, bone, insertion_floor, press};

use crate::cli::cut::{Positions, Source, positions, sweep};
use crate::cli::specimen::write_skullfix;

/// The planner's bevel rule for a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Bevel {
    /// The fixed bevel (`kerf plan` without `--follow-wall`).
    Fixed,
    /// The wall-following bevel (`kerf plan --follow-wall`).
    Wall,
}

/// What the study runs.
pub struct StudyArgs {
    /// The SkullFix directory.
    pub skullfix: PathBuf,
    /// Case numbers (`000`, ...).
    pub cases: Vec<String>,
    /// Scan seeds.
    pub seeds: Vec<u64>,
    /// Bevel rules.
    pub bevels: Vec<Bevel>,
    /// Cases made and measured at once.
    pub jobs: usize,
    /// Where the specimens, plans, `study.md` and `study.json` go.
    pub out: PathBuf,
    /// The `kerf` program.
    pub kerf: PathBuf,
    /// More arguments for every `kerf plan`.
    pub plan_args: Vec<String>,
}

/// A predicted gap as the plan's report gives it.
#[derive(Debug, Clone, Copy, Serialize)]
struct Predicted {
    mean_mm: f64,
    max_mm: f64,
}

/// What the appliance's validation says of a plan, with the reference cell's limits.
#[derive(Debug, Clone, Serialize)]
struct Verdict {
    /// The appliance would load it.
    accepted: bool,
    /// Why not: the published error code's name.
    code: Option<String>,
    /// The point the rejection names.
    point: Option<u32>,
    /// The cut's duration at the plan's feed, s, when accepted.
    duration_s: Option<f64>,
    /// Where the appliance's motion, rehearsed with a robot that is where it is commanded, finds
    /// no joints for a cycle (it would latch `InternalLimit`), when accepted; `None`: it follows
    /// the plan to the end.
    motion_stops_at: Option<u32>,
}

/// The appliance's verdict on the plan in `plan_dir`: checked as `kerf-appliance check-plan`
/// checks it, or refused with why the plan file cannot be read as a plan in the robot base.
fn verdict(plan_dir: &Path) -> Verdict {
    let refused = |code: String, point| Verdict {
        accepted: false,
        code: Some(code),
        point,
        duration_s: None,
        motion_stops_at: None,
    };
    let (parameters, points) = match PlanFile::read(plan_dir).and_then(|p| p.to_wire()) {
        Ok(wire) => wire,
        Err(e) => return refused(e, None),
    };
    match check(&parameters, &points, &Limits::default()) {
        Ok(checked) => Verdict {
            accepted: true,
            code: None,
            point: None,
            duration_s: Some(checked.summary.duration_s),
            motion_stops_at: checked.motion.err().map(|stop| stop.point as u32),
        },
        Err(rejection) => refused(format!("{:?}", rejection.code), rejection.point_index),
    }
}

/// A verdict in the table: `accepts` (and where its motion stops, if it does), or the code and
/// the point.
fn verdict_cell(verdict: &Option<Verdict>) -> String {
    match verdict {
        None => "–".into(),
        Some(v) if v.accepted => match v.motion_stops_at {
            None => "accepts".into(),
            Some(point) => format!("accepts; motion stops at point {point}"),
        },
        Some(v) => match (&v.code, v.point) {
            (Some(code), Some(point)) => format!("{code} at point {point}"),
            (code, _) => code.clone().unwrap_or_default(),
        },
    }
}

/// One case, seed and bevel.
#[derive(Debug, Clone, Serialize)]
struct Run {
    case: String,
    seed: u64,
    bevel: Bevel,
    /// `kerf plan` wrote a plan.
    planned: bool,
    /// Its message when it did not.
    reason: Option<String>,
    /// Wall time of `kerf plan`, s.
    plan_s: f64,
    /// Registration error at the true outer rim (the estimated pose against the truth), mm.
    registration_mean_mm: Option<f64>,
    /// Its largest value, mm.
    registration_max_mm: Option<f64>,
    /// Mean distance of the contour the cut follows (the fitted curve, `curve.ply`) to the true
    /// outer rim, mm.
    contour_mean_mm: Option<f64>,
    /// The largest of: a curve point's distance to the true rim, a rim point's to the curve.
    contour_max_mm: Option<f64>,
    /// The curve's offset from the true rim across the edge as a robust sigma, mm: what the
    /// budget's contour term estimates.
    contour_sigma_mm: Option<f64>,
    /// The budget's contour term at the median station, one sigma, mm.
    budget_contour_mm: Option<f64>,
    /// The same largest distance for the extracted edge's points (`contour.ply`), the ones the
    /// planner dropped as outliers before the fit included, mm.
    extracted_max_mm: Option<f64>,
    /// Reliefs the plan reports.
    reliefs: Option<usize>,
    predicted_top: Option<Predicted>,
    predicted_bottom: Option<Predicted>,
    /// The simulated cut's gap at the outer rim.
    top: Option<GapSummary>,
    /// Its largest value farther than the cutter's diameter from every relief and every station
    /// a steep wall's inset moved, mm.
    top_max_away_mm: Option<f64>,
    /// The simulated cut's gap at the inner rim.
    bottom: Option<GapSummary>,
    /// The least gap at the inner rim that the plan's insertion direction leaves any implant
    /// that goes in along it (the wall's undercut), and the least along nearby directions.
    bottom_floor: Option<Floor>,
    /// The clearance the plan chose, mm.
    clearance_mm: Option<f64>,
    /// The cut implant pressed into the defective skull along the plan's insertion direction.
    seat: Option<SeatResult>,
    /// The appliance's validation of the plan, with the reference cell's limits.
    appliance: Option<Verdict>,
}

/// What `study.json` holds.
#[derive(Serialize)]
struct Study {
    format: &'static str,
    /// Every case, seed and bevel measured.
    runs: Vec<Run>,
    /// The cases that could not be made or measured, and why.
    failures: Vec<String>,
}

/// The case numbers in `dir` that have all three masks, or those `list` names (`all` or
/// comma-separated).
pub fn cases(dir: &Path, list: &str) -> Result<Vec<String>, String> {
    if list != "all" {
        return Ok(list.split(',').map(|c| c.trim().to_string()).collect());
    }
    let entries = std::fs::read_dir(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let mut found: Vec<String> = entries
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter_map(|n| {
            n.strip_prefix("skullfix_")?
                .strip_suffix("_implant.nrrd")
                .map(str::to_string)
        })
        .filter(|c| {
            ["complete_skull", "defective_skull"]
                .iter()
                .all(|m| dir.join(format!("skullfix_{c}_{m}.nrrd")).is_file())
        })
        .collect();
    found.sort();
    if found.is_empty() {
        return Err(format!(
            "{}: no SkullFix case (skullfix_NNN_{{complete_skull,defective_skull,implant}}.nrrd)",
            dir.display()
        ));
    }
    Ok(found)
}

/// Seeds from `1-3` or `1,2,5`.
pub fn seeds(text: &str) -> Result<Vec<u64>, String> {
    let bad = || format!("--seeds {text:?}: a range such as 1-3 or a list such as 1,2,5");
    let seeds: Vec<u64> = match text.split_once('-') {
        Some((a, b)) => {
            let (a, b): (u64, u64) = (
                a.trim().parse().map_err(|_| bad())?,
                b.trim().parse().map_err(|_| bad())?,
            );
            (a..=b).collect()
        }
        None => text
            .split(',')
            .map(|s| s.trim().parse().map_err(|_| bad()))
            .collect::<Result<_, _>>()?,
    };
    if seeds.is_empty() {
        return Err(bad());
    }
    Ok(seeds)
}

/// The 4x4 matrix of the report's transform `from` -> `to`.
fn transform(report: &serde_json::Value, from: &str, to: &str) -> Option<Matrix4<f64>> {
    let t = report["transforms"]
        .as_array()?
        .iter()
        .find(|t| t["from"] == from && t["to"] == to)?;
    let rows: [[f64; 4]; 4] = serde_json::from_value(t["matrix"].clone()).ok()?;
    Some(Matrix4::from_fn(|r, c| rows[r][c]))
}

/// The report's predicted gap on `face` (`gap_top`, `gap_bottom`).
fn predicted(report: &serde_json::Value, face: &str) -> Option<Predicted> {
    Some(Predicted {
        mean_mm: report[face]["mean_mm"].as_f64()?,
        max_mm: report[face]["max_mm"].as_f64()?,
    })
}

/// Plans, cuts and measures one scan of `case` with `bevel`; `dir` holds the scan's files,
/// `models` the case's meshes.
fn run_one(
    args: &StudyArgs,
    case: &RealCase,
    name: &str,
    seed: u64,
    bevel: Bevel,
    models: &Path,
    dir: &Path,
) -> Result<Run, String> {
    let plan_dir = dir.join(match bevel {
        Bevel::Fixed => "fixed",
        Bevel::Wall => "wall",
    });
    let mut command = Specimen::split(models, dir).plan(&args.kerf, &plan_dir, true);
    command.args(&args.plan_args);
    if bevel == Bevel::Wall {
        command.arg("--follow-wall");
    }
    let started = Instant::now();
    let output = command
        .output()
        .map_err(|e| format!("{}: {e}", args.kerf.display()))?;
    let plan_s = started.elapsed().as_secs_f64();
    let mut run = Run {
        case: name.to_string(),
        seed,
        bevel,
        planned: output.status.success(),
        reason: None,
        plan_s,
        registration_mean_mm: None,
        registration_max_mm: None,
        contour_mean_mm: None,
        contour_max_mm: None,
        contour_sigma_mm: None,
        budget_contour_mm: None,
        extracted_max_mm: None,
        reliefs: None,
        predicted_top: None,
        predicted_bottom: None,
        bottom_floor: None,
        top: None,
        top_max_away_mm: None,
        bottom: None,
        clearance_mm: None,
        seat: None,
        appliance: None,
    };
    if !run.planned {
        let text = String::from_utf8_lossy(&output.stderr);
        run.reason = Some(
            text.lines()
                .rev()
                .find(|l| !l.trim().is_empty())
                .unwrap_or("no message")
                .trim()
                .to_string(),
        );
        if output.status.code() != Some(3) {
            return Err(format!(
                "case {name} seed {seed}: kerf plan failed ({}): {}",
                output.status,
                run.reason.unwrap_or_default()
            ));
        }
    }
    let rim_points: Vec<Point3<f64>> = case.outer_edge.iter().map(|[a, _]| *a).collect();
    let report_path = plan_dir.join("report.json");
    let mut relieved: Vec<Point3<f64>> = Vec::new();
    if let Ok(text) = std::fs::read_to_string(&report_path) {
        let report: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| format!("{}: {e}", report_path.display()))?;
        if let Some(estimate) = transform(&report, "Scan", "Ct") {
            let ct_to_scan = case.scan.ct_to_scan.to_homogeneous();
            let errors: Vec<f64> = rim_points
                .iter()
                .map(|p| (estimate * ct_to_scan).transform_point(p) - p)
                .map(|d| d.norm())
                .collect();
            run.registration_mean_mm = Some(errors.iter().sum::<f64>() / errors.len() as f64);
            run.registration_max_mm = Some(errors.iter().copied().fold(0.0, f64::max));
        }
        run.reliefs = report["reliefs"].as_array().map(Vec::len);
        relieved = report["reliefs"]
            .as_array()
            .into_iter()
            .flatten()
            .filter_map(|r| serde_json::from_value::<Vec<[f64; 3]>>(r["points"].clone()).ok())
            .flatten()
            .map(Point3::from)
            .collect();
        // The stations a steep wall's inset moved inward leave a wider gap by design, as reliefs do.
        relieved.extend(
            report["insertion"]["steep_walls"]
                .as_array()
                .into_iter()
                .flatten()
                .filter_map(|w| serde_json::from_value::<Vec<[f64; 3]>>(w["points"].clone()).ok())
                .flatten()
                .map(Point3::from),
        );
        run.clearance_mm = report["budget"]["clearance_mm"].as_f64();
        run.budget_contour_mm = report["budget"]["terms"]
            .as_array()
            .and_then(|terms| terms.iter().find(|t| t["name"] == "contour"))
            .and_then(|t| t["median_mm"].as_f64());
        run.predicted_top = predicted(&report, "gap_top");
        run.predicted_bottom = predicted(&report, "gap_bottom");
    }
    if let Ok(curve) = read_ply(&plan_dir.join("curve.ply")) {
        let error = contour_error(&curve.vertices, &case.outer_edge, &case.outward);
        run.contour_mean_mm = Some(error.mean_mm);
        run.contour_max_mm = Some(error.max_mm);
        run.contour_sigma_mm = Some(error.across_sigma_mm);
    }
    if let Ok(contour) = read_ply(&plan_dir.join("contour.ply")) {
        run.extracted_max_mm =
            Some(contour_error(&contour.vertices, &case.outer_edge, &case.outward).max_mm);
    }
    if run.planned {
        run.appliance = Some(verdict(&plan_dir));
        let Positions {
            poses,
            radius_mm,
            insertion,
            ..
        } = positions(
            &Source::Plans(std::slice::from_ref(&plan_dir)),
            Some(&dir.join("implant_pose.json")),
        )?;
        let (top, bottom, top_side) = sweep(&case.implant, &poses, radius_mm)?;
        let direction = insertion.unwrap_or(case.outward.into_inner());
        // A seat that cannot be simulated is this run's finding, not the study's end.
        let skull = bone(&case.defective);
        match skull
            .clone()
            .and_then(|b| press(&case.implant, &b, &poses, radius_mm, &top_side, &direction))
        {
            Ok((seated, _)) => run.seat = Some(seated.result),
            Err(e) => run.reason = Some(e.to_string()),
        }
        let inner_points: Vec<Point3<f64>> = case.inner_edge.iter().map(|[a, _]| *a).collect();
        let gaps = signed_gaps(&rim_points, &top);
        run.top = summarize(&gaps);
        let reach = 2.0 * radius_mm;
        run.top_max_away_mm = (!gaps.is_empty()).then(|| {
            rim_points
                .iter()
                .zip(&gaps)
                .filter(|(p, _)| relieved.iter().all(|q| (*p - q).norm() > reach))
                .map(|(_, g)| g.abs())
                .fold(0.0, f64::max)
        });
        run.bottom = summarize(&signed_gaps(&inner_points, &bottom));
        run.bottom_floor = skull
            .ok()
            .and_then(|b| bottom_floor(&b, case, &inner_points, &direction));
    }
    Ok(run)
}

/// The inner rim's [`insertion_floor`] in the defective skull's `bone` along the plan's
/// `direction` (implant frame), its mean and max, and the least mean over the directions within
/// [`FLOOR_SEARCH_DEG`] of it (every 10° of tilt, azimuths about 10° apart); the defect's centre
/// is the mean of the rim's `points`. `None` without a rim.
fn bottom_floor(
    bone: &ParryMesh,
    case: &RealCase,
    points: &[Point3<f64>],
    direction: &Vector3<f64>,
) -> Option<Floor> {
    /// Farthest inside the rim the floor is looked for, mm.
    const MAX_FLOOR_MM: f64 = 10.0;
    let d = direction
        .try_normalize(1e-12)
        .filter(|_| !points.is_empty())?;
    let centre =
        Point3::from(points.iter().map(|p| p.coords).sum::<Vector3<f64>>() / points.len() as f64);
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    let along = insertion_floor(bone, &case.inner_edge, &d, &centre, MAX_FLOOR_MM);
    let along_mean = mean(&along);
    let u = d
        .cross(&Vector3::x())
        .try_normalize(1e-6)
        .unwrap_or_else(|| d.cross(&Vector3::y()).normalize());
    let v = d.cross(&u);
    let (mut least, mut least_tilt) = (along_mean, 0);
    for ring in 1..=(FLOOR_SEARCH_DEG / 10) {
        let tilt = f64::from(ring * 10).to_radians();
        let azimuths = 6 * ring;
        for k in 0..azimuths {
            let phi = std::f64::consts::TAU * f64::from(k) / f64::from(azimuths);
            let tilted = d * tilt.cos() + (u * phi.cos() + v * phi.sin()) * tilt.sin();
            let floor = mean(&insertion_floor(
                bone,
                &case.inner_edge,
                &tilted,
                &centre,
                MAX_FLOOR_MM,
            ));
            if floor < least {
                (least, least_tilt) = (floor, ring * 10);
            }
        }
    }
    Some(Floor {
        mean_mm: along_mean,
        max_mm: along.iter().copied().fold(0.0, f64::max),
        least_mean_mm: least,
        least_tilt_deg: least_tilt,
    })
}

/// How far around the plan's insertion direction the study looks for a smaller floor, degrees.
const FLOOR_SEARCH_DEG: u32 = 30;

/// The bottom face's insertion floor ([`insertion_floor`]), mm.
#[derive(Debug, Clone, Copy, Serialize)]
struct Floor {
    /// Along the plan's insertion direction, mean over the inner rim.
    mean_mm: f64,
    /// Along it, max.
    max_mm: f64,
    /// The least mean along any direction within [`FLOOR_SEARCH_DEG`] of it.
    least_mean_mm: f64,
    /// How far that direction is tilted from the plan's, degrees.
    least_tilt_deg: u32,
}

/// Every scan and bevel of case `name`.
fn run_case(args: &StudyArgs, name: &str, report: &dyn Fn(&Run)) -> Result<Vec<Run>, String> {
    let first = args.seeds[0];
    let made = RealCase::skullfix(
        &args.skullfix,
        name,
        &RealCaseParams {
            seed: first,
            ..Default::default()
        },
    )?;
    let models = args.out.join(name);
    let mut runs = Vec::new();
    for &seed in &args.seeds {
        let mut case = made.clone();
        if seed != first {
            (case.scan, case.start) = made.rescan(seed)?;
        }
        let dir = models.join(format!("seed{seed}"));
        write_skullfix(&case, name, seed, (seed == first).then_some(&*models), &dir)?;
        for &bevel in &args.bevels {
            let run = run_one(args, &case, name, seed, bevel, &models, &dir)?;
            report(&run);
            runs.push(run);
        }
    }
    Ok(runs)
}

/// `value` to `places` decimals; one that rounds to zero prints without a sign.
fn fixed(value: f64, places: usize) -> String {
    let text = format!("{value:.places$}");
    match text.strip_prefix('-') {
        Some(zero) if zero.chars().all(|c| c == '0' || c == '.') => zero.into(),
        _ => text,
    }
}

/// A figure to three decimals, or a dash.
fn mm(value: Option<f64>) -> String {
    value.map_or("–".into(), |v| fixed(v, 3))
}

/// A share as a percentage, or a dash.
fn share(value: Option<f64>) -> String {
    value.map_or("–".into(), |v| format!("{:.0} %", 100.0 * v))
}

/// A seat in the table: `seats`, or where it jams.
fn seated(seat: Option<SeatResult>) -> String {
    match seat {
        None => "–".into(),
        Some(s) if s.seats => "seats".into(),
        Some(s) => format!("jams {:.2} mm up", s.jam_height_mm),
    }
}

/// The study's table in Markdown, a row per run, and its figures per bevel rule.
fn markdown(runs: &[Run], command: &str) -> String {
    let mut out = format!(
        "# Kerf study\n\n`{command}`\n\nGaps in mm against the true rims; top = outer table, bottom = inner table. \
         Too large = share of the rim where the cut implant reaches beyond the defect.\n\n\
         Seat = the cut implant pressed in along the plan's insertion direction: `seats`, or the height at which it jams.\n\n\
         Appliance = the appliance's validation of the plan with the reference cell's limits: `accepts`, or its error code and the point it names.\n\n\
         | case | seed | bevel | plan | appliance | reliefs | reg. mean / max | contour mean / max | edge points max | clearance | seat | interference | top predicted | top mean | top max | top max away from reliefs and insets | top < 0.5 | top < 1 | top too large | bottom predicted | bottom mean | bottom max | bottom too large | bottom floor | least floor within 30° | plan s |\n\
         |---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n"
    );
    for r in runs {
        let plan = if r.planned {
            "planned".to_string()
        } else {
            r.reason.clone().unwrap_or_else(|| "refused".into())
        };
        out += &format!(
            "| {} | {} | {:?} | {} | {} | {} | {} / {} | {} / {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {:.2} |\n",
            r.case,
            r.seed,
            r.bevel,
            plan.replace('|', "/"),
            verdict_cell(&r.appliance),
            r.reliefs.map_or("–".into(), |n| n.to_string()),
            mm(r.registration_mean_mm),
            mm(r.registration_max_mm),
            mm(r.contour_mean_mm),
            mm(r.contour_max_mm),
            mm(r.extracted_max_mm),
            mm(r.clearance_mm),
            seated(r.seat),
            mm(r.seat.map(|s| s.deepest_interference_mm)),
            mm(r.predicted_top.map(|p| p.mean_mm)),
            mm(r.top.map(|g| g.mean_mm)),
            mm(r.top.map(|g| g.max_mm)),
            mm(r.top_max_away_mm),
            share(r.top.map(|g| g.under_half_mm)),
            share(r.top.map(|g| g.under_1mm)),
            share(r.top.map(|g| g.too_large)),
            mm(r.predicted_bottom.map(|p| p.mean_mm)),
            mm(r.bottom.map(|g| g.mean_mm)),
            mm(r.bottom.map(|g| g.max_mm)),
            share(r.bottom.map(|g| g.too_large)),
            mm(r.bottom_floor.map(|f| f.mean_mm)),
            r.bottom_floor.map_or("–".into(), |f| format!(
                "{} at {}°",
                mm(Some(f.least_mean_mm)),
                f.least_tilt_deg
            )),
            r.plan_s
        );
    }
    out + "\n" + &figures(runs)
}

/// `lo to hi unit` over `values` to two decimals, with how many are within `target` when one is
/// given.
fn spread(values: &[f64], unit: &str, target: Option<f64>) -> String {
    spread_to(values, unit, target, 2)
}

/// [`spread`] to `places` decimals (a percentage to one).
fn spread_to(values: &[f64], unit: &str, target: Option<f64>, places: usize) -> String {
    let (lo, hi) = values
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
            (lo.min(v), hi.max(v))
        });
    if values.is_empty() {
        return "–".into();
    }
    let mut text = if unit == "%" {
        format!("{} to {} %", fixed(100.0 * lo, 1), fixed(100.0 * hi, 1))
    } else {
        format!("{} to {} {unit}", fixed(lo, places), fixed(hi, places))
    };
    if let Some(t) = target {
        let within = values.iter().filter(|&&v| v <= t).count();
        text += &format!("; {within} of {} within {t}", values.len());
    }
    text
}

/// A row of the figures table: its label, its target, and its value over one bevel's runs.
type Figure = (&'static str, &'static str, fn(&[&Run]) -> String);

/// The rows of the figures table, in order.
const FIGURES: [Figure; 20] = [
    ("planned with the 1 mm cutter", "all", |runs| {
        let planned = runs.iter().filter(|r| r.planned).count();
        format!("{planned} of {}", runs.len())
    }),
    (
        "accepted by the reference cell's appliance",
        "all",
        |runs| {
            let accepted = runs
                .iter()
                .filter(|r| r.appliance.as_ref().is_some_and(|v| v.accepted))
                .count();
            let mut codes: std::collections::BTreeMap<String, usize> = Default::default();
            for code in runs
                .iter()
                .filter_map(|r| r.appliance.as_ref()?.code.clone())
            {
                *codes.entry(code).or_default() += 1;
            }
            let refused: Vec<String> = codes.iter().map(|(c, n)| format!("{c} {n}")).collect();
            if refused.is_empty() {
                format!("{accepted} of {}", runs.len())
            } else {
                format!(
                    "{accepted} of {}; refused: {}",
                    runs.len(),
                    refused.join(", ")
                )
            }
        },
    ),
    (
        "followed to the end by the appliance's motion (a robot where commanded)",
        "all",
        |runs| {
            let followed = runs
                .iter()
                .filter_map(|r| r.appliance.as_ref())
                .filter(|v| v.accepted && v.motion_stops_at.is_none())
                .count();
            format!("{followed} of {}", runs.len())
        },
    ),
    ("runs with reliefs (reported)", "reported", |runs| {
        let counts: Vec<usize> = runs
            .iter()
            .filter_map(|r| r.reliefs)
            .filter(|&n| n > 0)
            .collect();
        format!(
            "{} (up to {} each)",
            counts.len(),
            counts.iter().max().unwrap_or(&0)
        )
    }),
    ("registration error at the rim, max", "", |runs| {
        let worst = runs
            .iter()
            .filter_map(|r| r.registration_max_mm)
            .reduce(f64::max);
        worst.map_or("–".into(), |w| format!("{w:.3} mm"))
    }),
    (
        "contour (the fitted curve) mean against the true rim",
        "0.15 mm",
        |runs| {
            let v: Vec<f64> = runs.iter().filter_map(|r| r.contour_mean_mm).collect();
            spread(&v, "mm", Some(0.15))
        },
    ),
    (
        "contour (the fitted curve) max, either way",
        "0.5 mm",
        |runs| {
            let v: Vec<f64> = runs.iter().filter_map(|r| r.contour_max_mm).collect();
            spread(&v, "mm", Some(0.5))
        },
    ),
    (
        "contour error across the edge as a sigma: measured (the curve against the true rim) / the budget's contour term",
        "",
        |runs| {
            let measured: Vec<f64> = runs.iter().filter_map(|r| r.contour_sigma_mm).collect();
            let budget: Vec<f64> = runs.iter().filter_map(|r| r.budget_contour_mm).collect();
            format!(
                "{} / {}",
                spread_to(&measured, "mm", None, 3),
                spread_to(&budget, "mm", None, 3)
            )
        },
    ),
    ("extracted edge points max, outliers included", "", |runs| {
        let v: Vec<f64> = runs.iter().filter_map(|r| r.extracted_max_mm).collect();
        spread(&v, "mm", None)
    }),
    ("clearance chosen", "", |runs| {
        let v: Vec<f64> = runs.iter().filter_map(|r| r.clearance_mm).collect();
        spread(&v, "mm", None)
    }),
    ("seats", "all", |runs| {
        let seats = runs
            .iter()
            .filter(|r| r.seat.is_some_and(|s| s.seats))
            .count();
        let mut text = format!("{seats} of {}", runs.len());
        for r in runs.iter().filter(|r| !r.seat.is_some_and(|s| s.seats)) {
            text += &format!("; {} seed {} {}", r.case, r.seed, seated(r.seat));
        }
        text
    }),
    ("top-face gap mean", "0.3 mm", |runs| {
        let v: Vec<f64> = runs
            .iter()
            .filter_map(|r| r.top.map(|g| g.mean_mm))
            .collect();
        spread(&v, "mm", Some(0.3))
    }),
    (
        "top-face gap mean, planner's prediction less the simulated cut's",
        "",
        |runs| {
            let v: Vec<f64> = runs
                .iter()
                .filter_map(|r| Some(r.predicted_top?.mean_mm - r.top?.mean_mm))
                .collect();
            spread(&v, "mm", None)
        },
    ),
    ("top-face gap max", "", |runs| {
        let v: Vec<f64> = runs
            .iter()
            .filter_map(|r| r.top.map(|g| g.max_mm))
            .collect();
        spread(&v, "mm", None)
    }),
    (
        "top-face gap max away from reliefs and steep-wall insets",
        "0.8 mm",
        |runs| {
            let v: Vec<f64> = runs.iter().filter_map(|r| r.top_max_away_mm).collect();
            spread(&v, "mm", Some(0.8))
        },
    ),
    (
        "top face too large (share of the rim)",
        "none beyond 0.02 mm",
        |runs| {
            let v: Vec<f64> = runs
                .iter()
                .filter_map(|r| r.top.map(|g| g.too_large))
                .collect();
            let by = runs
                .iter()
                .filter_map(|r| r.top.map(|g| -g.worst_interference_mm))
                .fold(0.0, f64::max);
            format!("{}; by at most {by:.2} mm", spread(&v, "%", None))
        },
    ),
    ("bottom-face gap mean", "0.5 mm", |runs| {
        let v: Vec<f64> = runs
            .iter()
            .filter_map(|r| r.bottom.map(|g| g.mean_mm))
            .collect();
        format!(
            "{} ({} runs measured)",
            spread(&v, "mm", Some(0.5)),
            v.len()
        )
    }),
    (
        "bottom-face gap the plan's insertion direction forces (the wall's undercut), mean",
        "",
        |runs| {
            let v: Vec<f64> = runs
                .iter()
                .filter_map(|r| r.bottom_floor.map(|f| f.mean_mm))
                .collect();
            spread(&v, "mm", Some(0.5))
        },
    ),
    (
        "the same, the least along any direction within 30° of the plan's",
        "",
        |runs| {
            let v: Vec<f64> = runs
                .iter()
                .filter_map(|r| r.bottom_floor.map(|f| f.least_mean_mm))
                .collect();
            spread(&v, "mm", Some(0.5))
        },
    ),
    ("plan time, median", "3 s", |runs| {
        let mut times: Vec<f64> = runs.iter().map(|r| r.plan_s).collect();
        median(&mut times).map_or("–".into(), |t| format!("{t:.1} s"))
    }),
];

/// The study's figures, a column per bevel rule measured: the table `docs/real-anatomy.md` shows.
fn figures(runs: &[Run]) -> String {
    let columns: Vec<(Bevel, Vec<&Run>)> = [Bevel::Fixed, Bevel::Wall]
        .into_iter()
        .map(|b| (b, runs.iter().filter(|r| r.bevel == b).collect::<Vec<_>>()))
        .filter(|(_, of)| !of.is_empty())
        .collect();
    let name = |b: Bevel| match b {
        Bevel::Fixed => "fixed bevel",
        Bevel::Wall => "wall-following bevel",
    };
    let mut out = String::from("| figure |");
    columns
        .iter()
        .for_each(|(b, _)| out += &format!(" {} |", name(*b)));
    out += " target |\n|---|";
    columns.iter().for_each(|_| out += "---|");
    out += "---|\n";
    for (label, target, value) in FIGURES {
        out += &format!("| {label} |");
        columns
            .iter()
            .for_each(|(_, of)| out += &format!(" {} |", value(of)));
        out += &format!(" {target} |\n");
    }
    out
}

/// Runs the study and writes `study.md` and `study.json` into `args.out`; returns the Markdown. A
/// case that cannot be made or measured is listed with its reason, and the others go on.
pub fn run(args: &StudyArgs, command: &str) -> Result<String, String> {
    if !args.kerf.is_file() {
        return Err(format!(
            "{}: no kerf program there; build it (cargo build --release) or give --kerf",
            args.kerf.display()
        ));
    }
    std::fs::create_dir_all(&args.out).map_err(|e| format!("{}: {e}", args.out.display()))?;
    let total = args.cases.len() * args.seeds.len() * args.bevels.len();
    let done = AtomicUsize::new(0);
    let progress = Mutex::new(());
    let report = |r: &Run| {
        let n = done.fetch_add(1, Ordering::SeqCst) + 1;
        let _line = progress.lock();
        let filled = 30 * n / total.max(1);
        let outcome = if r.planned {
            format!(
                "planned, {}, top mean {} max {}",
                seated(r.seat),
                mm(r.top.map(|g| g.mean_mm)),
                mm(r.top.map(|g| g.max_mm))
            )
        } else {
            "refused".to_string()
        };
        eprintln!(
            "[{}{}] {n}/{total} case {} seed {} {:?}: {outcome} ({:.1} s)",
            "#".repeat(filled),
            " ".repeat(30 - filled),
            r.case,
            r.seed,
            r.bevel,
            r.plan_s
        );
        let _ = std::io::stderr().flush();
    };
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Result<Vec<Run>, String>>> = Mutex::new(Vec::new());
    std::thread::scope(|scope| {
        for _ in 0..args.jobs.clamp(1, args.cases.len().max(1)) {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::SeqCst);
                    let Some(name) = args.cases.get(i) else { break };
                    let outcome =
                        run_case(args, name, &report).map_err(|e| format!("case {name}: {e}"));
                    if let Ok(mut all) = results.lock() {
                        all.push(outcome);
                    }
                }
            });
        }
    });
    let mut runs = Vec::new();
    let mut failures = Vec::new();
    for outcome in results.into_inner().map_err(|_| "a study thread failed")? {
        match outcome {
            Ok(case_runs) => runs.extend(case_runs),
            Err(e) => failures.push(e),
        }
    }
    failures.sort();
    runs.sort_by(|a, b| {
        (a.case.as_str(), a.seed, a.bevel as u8).cmp(&(b.case.as_str(), b.seed, b.bevel as u8))
    });
    let mut text = markdown(&runs, command);
    if !failures.is_empty() {
        text += "\n## Not measured\n\n";
        failures.iter().for_each(|f| text += &format!("- {f}\n"));
    }
    let md = args.out.join("study.md");
    std::fs::write(&md, &text).map_err(|e| format!("{}: {e}", md.display()))?;
    let json = args.out.join("study.json");
    write_json(
        &json,
        &Study {
            format: "kerf-study-1",
            runs,
            failures,
        },
    )
    .map_err(|e| format!("{}: {e}", json.display()))?;
    Ok(text)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn regression_a_figure_that_rounds_to_zero_prints_without_a_minus_sign() {
        assert_eq!(fixed(-0.004, 2), "0.00");
        assert_eq!(fixed(-0.0, 3), "0.000");
        assert_eq!(fixed(-0.006, 2), "-0.01");
        assert_eq!(fixed(0.004, 2), "0.00");
        assert_eq!(spread(&[-0.001, 0.06], "mm", None), "0.00 to 0.06 mm");
    }
}
