//! `kerf plan`: models in, plan and report out.
//!
//! Writes into `--out DIR`:
//! - `plan.json`: the toolpath `kerf send` streams ([`kerf_protocol::link::plan_file`]); the
//!   frame is `Implant` when no calibration was given, which cannot be sent;
//! - `report.json`: every transform, residual, parameter, stage time and the predicted gap;
//! - `contour.ply` (the extracted edge's points, with the predicted top gap at each as `gap_mm`),
//!   `curve.ply` (the closed curve fitted to them, which the cut follows, a point every
//!   0.25 mm), `toolpath.ply` (points with the tool axis as `nx ny nz` and the `flags`),
//!   `scan_curvature.ply` (the review page's share of the registered scan, 30,000 vertices
//!   spread over it, with the mean curvature at each): for MeshLab and ParaView;
//! - `report.html`: the review page, figures and the plan in 3D ([`kerf_host::review`]; `kerf
//!   review DIR` shows it).
//!
//! A refused plan writes `report.json` with the reason, `report.html` with the reason and what
//! was found (the scan, registered once the registration succeeded, and the contour once it was
//! extracted), and, once the contour was found, `contour.ply` (the point the reason names is its
//! index there); no `plan.json`. An earlier plan's files in `--out` are removed first, so that
//! none passes for this plan's when it stops.

use std::path::{Path, PathBuf};

use kerf_host::budget::{CellErrors, ClearanceRule, Localization};
use kerf_host::calibration::fiducials::{FiducialTouch, localize};
use kerf_host::curvature::quadric::{QuadricParams, mean_curvature};
use kerf_host::frames::{Base, Implant, Rigid};
use kerf_host::mesh::TriMesh;
use kerf_host::mesh::io::{LoadOptions, Units, VertexScalar, load, write_ply};
use kerf_host::plan::{CutDepth, MAX_CLEARANCE_MM, PlanInputs, plan};
use kerf_host::plan_summary::{SummaryLine, summary};
use kerf_host::registration::initial_pose;
use kerf_host::review::{Review, page, scan_share};
use kerf_host::toolpath::path::{BevelRule, PathParams};
use kerf_protocol::link::message::{CoordinateFrame, LengthUnit, REFERENCE_CUTTER_REACH_MM};
use kerf_protocol::link::plan_file::{FORMAT, PlanFile, PlanFileParameters, ToolFile};
use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

use super::{Failure, read_edge};

/// What `report.json` says of a refused plan.
#[derive(Serialize)]
struct RefusedReport {
    /// The refusal's message.
    refused: String,
    /// Points of `contour.ply`, when the contour was found.
    contour_points: Option<usize>,
}

/// Arguments of `kerf plan`.
#[derive(clap::Args)]
pub struct PlanArgs {
    /// CT skull model (preoperative, intact), mm.
    #[arg(long)]
    ct: PathBuf,
    /// Scan of the open defect.
    #[arg(long)]
    scan: PathBuf,
    /// Implant model (designed on the CT, same frame).
    #[arg(long)]
    implant: PathBuf,
    /// Landmark pairs for the initial pose (see `kerf register --help`).
    #[arg(long, required_unless_present = "init", conflicts_with = "init")]
    landmarks: Option<PathBuf>,
    /// Initial scan -> CT transform instead of landmarks: `kerf register --out`'s file, or a plain
    /// row-major 4x4 JSON array (mm) from another tool.
    #[arg(long)]
    init: Option<PathBuf>,
    /// Implant localization: JSON `{"fiducials": [{"name", "implant": [x, y, z], "base": [x, y, z]}]}`;
    /// without it the plan stays in the implant frame and cannot be cut.
    #[arg(long)]
    calibration: Option<PathBuf>,
    /// Output folder (created).
    #[arg(long)]
    out: PathBuf,
    /// Unit of the CT, scan and implant files.
    #[arg(long, value_enum, default_value_t = Units::Mm)]
    units: Units,
    /// Unit of the scan file when it differs from `--units` (a scanner that exports metres).
    #[arg(long, value_enum)]
    scan_units: Option<Units>,
    /// Point spacing along the path, mm.
    #[arg(long, default_value_t = 0.2)]
    spacing: f64,
    /// Bevel of the tool axis from the contour plane's normal, degrees.
    #[arg(long, default_value_t = 20.0)]
    bevel: f64,
    /// Tilt the tool axis along the scanned defect wall where the scan shows it (the --bevel
    /// elsewhere), so the implant's edge gets the defect's own bevel.
    #[arg(long)]
    follow_wall: bool,
    /// Cutter radius, mm.
    #[arg(long, default_value_t = 1.0)]
    cutter_radius: f64,
    /// How deep the cutter cuts (its flutes' length), mm: a deeper cut is refused, as the
    /// appliance would refuse it (its `max_depth_mm`).
    #[arg(long, default_value_t = REFERENCE_CUTTER_REACH_MM)]
    cutter_reach: f64,
    /// Cut depth below the implant's top, mm; by default the implant's own thickness along the
    /// contour, so the cut goes through (the through-cut allowance is added on the last pass).
    #[arg(long)]
    depth: Option<f64>,
    /// Depth passes.
    #[arg(long, default_value_t = 2)]
    passes: usize,
    /// Feed while cutting, mm/s.
    #[arg(long, default_value_t = 4.0)]
    feed: f64,
    /// Spindle speed, rpm.
    #[arg(long, default_value_t = 30_000)]
    spindle_rpm: u32,
    /// Clearance between the cut and the defect's edge, mm, or `auto`: three sigmas of the
    /// error budget at the 99th-percentile station (see the report's `budget`).
    #[arg(long, default_value = "auto", value_parser = parse_clearance)]
    clearance: ClearanceRule,
    /// Largest clearance `auto` may choose, mm; a budget that needs more is refused.
    #[arg(long, default_value_t = MAX_CLEARANCE_MM)]
    max_clearance: f64,
    /// The cell's fiducial touch error, one sigma per axis, mm.
    #[arg(long, default_value_t = CellErrors::default().touch_sigma_mm)]
    touch_sigma: f64,
    /// The TCP calibration's residual, three sigma, mm (`kerf calibrate` reports it).
    #[arg(long, default_value_t = CellErrors::default().tcp_3sigma_mm)]
    tcp_residual: f64,
    /// The robot's repeatability, three sigma, mm (its data sheet; the LBR iiwa 7 R800's 0.1).
    #[arg(long, default_value_t = CellErrors::default().robot_3sigma_mm)]
    robot_repeatability: f64,
    /// The tool's pivot calibration (`kerf calibrate tcp --json`'s output: `tip_in_flange`); the
    /// plan names this tool and the appliance refuses it for another. Without it, the reference
    /// cell's tool (its spindle at 60° to the flange, the tip at 104, 0, 110 mm).
    #[arg(long)]
    tool: Option<PathBuf>,
    /// The tool's identifier, as the appliance's configuration names the mounted tool.
    #[arg(long, default_value_t = ToolFile::REFERENCE.id)]
    tool_id: u32,
    /// The measured top edge of a first cut of this plan (implant frame: CSV `x_mm,y_mm,z_mm`
    /// such as `kerf-sim cut`'s `top_edge.csv`, or a PLY of points): plan the recut of the
    /// stretches still too large instead of the cut, aimed through the cell's error the edge shows.
    #[arg(long)]
    recut: Option<PathBuf>,
    /// Print the report (`report.json`'s content) on standard output instead of the summary.
    #[arg(long)]
    json: bool,
}

/// Insertion limits and reliefs printed, the largest first (the report has them all).
const SHOWN: usize = 3;

/// The tool tip in the flange frame from a pivot calibration file (`tip_in_flange`, mm).
fn read_tool_tip(path: &Path) -> Result<[f64; 3], Failure> {
    let at = |why: String| Failure::Input(format!("{}: {why}", path.display()));
    let text = std::fs::read_to_string(path).map_err(|e| at(e.to_string()))?;
    let value: serde_json::Value = serde_json::from_str(&text).map_err(|e| at(e.to_string()))?;
    let tip: [f64; 3] = serde_json::from_value(value["tip_in_flange"].clone()).map_err(|_| {
        at("no `tip_in_flange` [x, y, z]: give `kerf calibrate tcp --json`'s output".into())
    })?;
    if !tip.iter().all(|v| v.is_finite()) || tip[2] <= 0.0 {
        return Err(at(format!(
            "tip_in_flange {tip:?} is not a tool tip beyond the flange (finite, z > 0 mm)"
        )));
    }
    Ok(tip)
}

/// `auto` or a clearance in mm, zero or more.
fn parse_clearance(text: &str) -> Result<ClearanceRule, String> {
    if text == "auto" {
        return Ok(ClearanceRule::Auto);
    }
    match text.parse::<f64>() {
        Ok(mm) if mm.is_finite() && (0.0..=2.0).contains(&mm) => Ok(ClearanceRule::Given(mm)),
        _ => Err(format!("{text:?}: `auto` or a clearance in mm from 0 to 2")),
    }
}

/// The calibration file.
#[derive(Deserialize)]
struct CalibrationFile {
    fiducials: Vec<FiducialTouch>,
}

/// Writes `report.html`, the review page.
fn write_review(out: &Path, review: &Review<'_>) -> Result<(), Failure> {
    let path = out.join("report.html");
    let text = page(review).map_err(Failure::Input)?;
    std::fs::write(&path, text).map_err(|e| Failure::Input(format!("{}: {e}", path.display())))
}

/// Spacing of `curve.ply`'s points along the fitted curve, mm.
const CURVE_SPACING_MM: f64 = 0.25;

fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), Failure> {
    let text = serde_json::to_string_pretty(value).map_err(|e| Failure::Input(e.to_string()))?;
    std::fs::write(path, text + "\n")
        .map_err(|e| Failure::Input(format!("{}: {e}", path.display())))
}

/// Runs the command.
pub fn run(args: PlanArgs) -> Result<(), Failure> {
    // An earlier plan's outputs must not pass for this one's if it stops half-way.
    for stale in [
        "plan.json",
        "report.json",
        "report.html",
        "contour.ply",
        "curve.ply",
        "toolpath.ply",
        "scan_curvature.ply",
    ] {
        let _ = std::fs::remove_file(args.out.join(stale));
    }
    let input = |e: kerf_host::mesh::io::MeshError| Failure::Input(e.to_string());
    let surface = LoadOptions {
        units: args.units,
        require_faces: true,
    };
    let scan_units = args.scan_units.unwrap_or(args.units);
    let scan_surface = LoadOptions {
        units: scan_units,
        ..surface
    };
    // The three models are read at once; an error is reported in the order CT, scan, implant.
    let (ct, (scan, implant)) = rayon::join(
        || load(&args.ct, surface),
        || {
            rayon::join(
                || load(&args.scan, scan_surface),
                || load(&args.implant, surface),
            )
        },
    );
    let (ct, scan, implant) = (
        ct.map_err(input)?,
        scan.map_err(input)?,
        implant.map_err(input)?,
    );
    let (initial, _) = initial_pose::find(
        args.landmarks.as_deref(),
        args.init.as_deref(),
        (scan_units.to_mm(), args.units.to_mm()),
        (&scan, &ct),
    )?;
    let (implant_to_base, frame, localization): (Rigid<Implant, Base>, CoordinateFrame, _) =
        match &args.calibration {
            Some(path) => {
                let text = std::fs::read_to_string(path)
                    .map_err(|e| Failure::Input(format!("{}: {e}", path.display())))?;
                let file: CalibrationFile = serde_json::from_str(&text).map_err(|e| {
                    Failure::Input(format!("{}: not a calibration file ({e})", path.display()))
                })?;
                let fit = localize(&file.fiducials, 0.5)
                    .map_err(|e| Failure::Refused(format!("{}: {e}", path.display())))?;
                let localization = Localization {
                    fiducials: file
                        .fiducials
                        .iter()
                        .map(|t| Point3::from(t.implant))
                        .collect(),
                    fre_rms_mm: fit.fre_rms_mm,
                };
                (fit.transform, CoordinateFrame::Base, Some(localization))
            }
            None => {
                eprintln!(
                    "warning: no --calibration: the plan stays in the implant frame and the appliance will refuse it"
                );
                (Rigid::identity(), CoordinateFrame::Implant, None)
            }
        };
    let params = PathParams {
        spacing_mm: args.spacing,
        bevel_deg: args.bevel,
        bevel: if args.follow_wall {
            BevelRule::FollowWall
        } else {
            BevelRule::Fixed
        },
        cutter_radius_mm: args.cutter_radius,
        cutter_reach_mm: args.cutter_reach,
        passes: args.passes,
        ..Default::default()
    };
    let cell = CellErrors {
        touch_sigma_mm: args.touch_sigma,
        tcp_3sigma_mm: args.tcp_residual,
        robot_3sigma_mm: args.robot_repeatability,
    };
    let figures = [
        args.max_clearance,
        cell.touch_sigma_mm,
        cell.tcp_3sigma_mm,
        cell.robot_3sigma_mm,
    ];
    if figures.iter().any(|v| !v.is_finite() || *v < 0.0) {
        return Err(Failure::Input(
            "--max-clearance, --touch-sigma, --tcp-residual and --robot-repeatability are mm, zero or more".into(),
        ));
    }
    if !(args.cutter_reach.is_finite() && args.cutter_reach > 0.0) {
        return Err(Failure::Input(format!(
            "--cutter-reach {}: how deep the cutter cuts, mm, above zero",
            args.cutter_reach
        )));
    }
    let measured = args.recut.as_deref().map(read_edge).transpose()?;
    let tool = match &args.tool {
        Some(path) => ToolFile {
            id: args.tool_id,
            tip_mm: read_tool_tip(path)?,
        },
        None => {
            if args.calibration.is_some() {
                let [x, y, z] = ToolFile::REFERENCE.tip_mm;
                eprintln!(
                    "warning: no --tool: the plan names the reference tool (tip {x}, {y}, {z} mm in the flange frame); the appliance refuses it for another"
                );
            }
            ToolFile {
                id: args.tool_id,
                ..ToolFile::REFERENCE
            }
        }
    };
    let inputs = PlanInputs {
        recut: measured.as_deref(),
        implant_to_base,
        depth: args.depth.map_or(CutDepth::ThroughImplant, CutDepth::Given),
        localization,
        cell,
        clearance: args.clearance,
        max_clearance_mm: args.max_clearance,
        ..PlanInputs::new(&ct, &scan, &implant, initial)
    };
    std::fs::create_dir_all(&args.out)
        .map_err(|e| Failure::Input(format!("{}: {e}", args.out.display())))?;
    let ply = |name: &str, mesh: &TriMesh, scalars: &[VertexScalar<'_>]| {
        write_ply(&args.out.join(name), mesh, scalars).map_err(|e| Failure::Input(e.to_string()))
    };
    // The scan's mean curvature is for review only (the page and scan_curvature.ply), on the
    // page's share of the scan, and a rigid motion leaves it as it is: it is taken in the scan's
    // frame while the plan is made.
    let share = scan_share(scan.vertices.len());
    let (planned, curvature) = rayon::join(
        || plan(&inputs, &params),
        || mean_curvature(&scan, &share, &QuadricParams::default()),
    );
    let scan_shown = TriMesh::new(
        share.iter().map(|&i| scan.vertices[i]).collect(),
        Vec::new(),
    );
    let p = match planned {
        Ok(p) => p,
        Err(refusal) => {
            // What was found is written for review; no plan file is.
            let report = RefusedReport {
                refused: refusal.to_string(),
                contour_points: refusal.contour.as_ref().map(Vec::len),
            };
            write_json(&args.out.join("report.json"), &report)?;
            let contour = refusal.contour.as_deref().unwrap_or_default();
            if !contour.is_empty() {
                ply(
                    "contour.ply",
                    &TriMesh::new(contour.to_vec(), Vec::new()),
                    &[],
                )?;
            }
            // Where the landmarks put the scan when the registration itself was refused.
            let to_ct = refusal.registration.as_deref().unwrap_or(&initial);
            let scan_ct = scan_shown.moved(|p| to_ct.apply(p));
            let report =
                serde_json::to_value(&report).map_err(|e| Failure::Input(e.to_string()))?;
            write_review(
                &args.out,
                &Review {
                    title: "Kerf plan: refused",
                    report: &report,
                    scan: &scan_ct,
                    scan_curvature: &curvature,
                    ct: &ct,
                    implant: &implant,
                    contour,
                    contour_gap_mm: &[],
                    toolpath_base: &[],
                    cut: None,
                },
            )?;
            eprintln!(
                "what was found is on the review page: kerf review {}",
                args.out.display()
            );
            return Err(Failure::Refused(refusal.to_string()));
        }
    };

    let file = PlanFile {
        format: FORMAT.into(),
        frame,
        units: LengthUnit::Millimetre,
        parameters: PlanFileParameters {
            cutter_radius_mm: args.cutter_radius,
            cut_depth_mm: p.report.path.depth_mm,
            passes: p.report.path.passes,
            bevel_deg: args.bevel,
            bevel_follows_wall: args.follow_wall,
            feed_mm_s: args.feed,
            spindle_rpm: args.spindle_rpm,
            spacing_mm: args.spacing,
            clearance_mm: p.report.budget.clearance_mm,
            // The safe plane's normal is the insertion direction in the base frame: one value.
            insertion_direction: Some(p.safe_plane.normal),
            safe_plane: p.safe_plane,
            tool,
        },
        points: p.points.clone(),
    };
    write_json(&args.out.join("plan.json"), &file)?;
    write_json(&args.out.join("report.json"), &p.report)?;
    let gaps: Vec<f64> = p.gaps_top.clone();
    ply(
        "contour.ply",
        &TriMesh::new(p.contour.clone(), Vec::new()),
        &[VertexScalar {
            name: "gap_mm",
            values: &gaps,
        }],
    )?;
    let curve: Vec<Point3<f64>> = p
        .report
        .curve
        .sample(CURVE_SPACING_MM)
        .into_iter()
        .map(|(_, q)| q)
        .collect();
    ply("curve.ply", &TriMesh::new(curve, Vec::new()), &[])?;
    let tool = TriMesh::new(
        p.points
            .iter()
            .map(|q| Point3::from(q.position_mm))
            .collect(),
        Vec::new(),
    );
    let axis: [Vec<f64>; 3] = [0, 1, 2].map(|k| p.points.iter().map(|q| q.axis[k]).collect());
    let flags: Vec<f64> = p.points.iter().map(|q| f64::from(q.flags.bits())).collect();
    ply(
        "toolpath.ply",
        &tool,
        &[
            VertexScalar {
                name: "nx",
                values: &axis[0],
            },
            VertexScalar {
                name: "ny",
                values: &axis[1],
            },
            VertexScalar {
                name: "nz",
                values: &axis[2],
            },
            VertexScalar {
                name: "flags",
                values: &flags,
            },
        ],
    )?;
    let to_ct = &p.report.registration.icp.transform;
    let scan_ct = scan_shown.moved(|p| to_ct.apply(p));
    let report = serde_json::to_value(&p.report).map_err(|e| Failure::Input(e.to_string()))?;
    let toolpath: Vec<(Point3<f64>, Vector3<f64>)> = p
        .points
        .iter()
        .map(|q| (Point3::from(q.position_mm), Vector3::from(q.axis)))
        .collect();
    // The scan's PLY and the review page are written at once.
    let (scan_written, page_written) = rayon::join(
        || {
            ply(
                "scan_curvature.ply",
                &scan_ct,
                &[VertexScalar {
                    name: "mean_curvature",
                    values: &curvature,
                }],
            )
        },
        || {
            write_review(
                &args.out,
                &Review {
                    title: "Kerf plan",
                    report: &report,
                    scan: &scan_ct,
                    scan_curvature: &curvature,
                    ct: &ct,
                    implant: &implant,
                    contour: &p.contour,
                    contour_gap_mm: &p.gaps_top,
                    toolpath_base: &toolpath,
                    cut: None,
                },
            )
        },
    );
    scan_written?;
    page_written?;

    let r = &p.report;
    if args.json {
        let text = serde_json::to_string(r).map_err(|e| Failure::Input(e.to_string()))?;
        println!("{text}");
        return Ok(());
    }
    for line in summary(&p, SHOWN) {
        match line {
            SummaryLine::Info(text) => println!("{text}"),
            SummaryLine::Warning(text) => eprintln!("warning: {text}"),
        }
    }
    println!(
        "toolpath: {} points in the {frame:?} frame; wrote {} (its review page: kerf review {})",
        p.points.len(),
        args.out.display(),
        args.out.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_clearance_is_auto_or_millimetres_from_0_to_2() {
        assert_eq!(parse_clearance("auto"), Ok(ClearanceRule::Auto));
        assert_eq!(parse_clearance("0.25"), Ok(ClearanceRule::Given(0.25)));
        for bad in ["-0.1", "3", "NaN", "wide"] {
            assert!(parse_clearance(bad).is_err(), "{bad}");
        }
    }
}
