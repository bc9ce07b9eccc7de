//! `kerf plan`: models in, plan and report out.
//!
//! Writes into `--out DIR`:
//! - `plan.json`: the toolpath `kerf send` streams ([`kerf_host::plan_file`]); the frame is
//!   `Implant` when no calibration was given, which cannot be sent;
//! - `report.json`: every transform, residual, parameter, stage time and the predicted gap;
//! - `contour.ply`, `toolpath.ply` (points with the tool axis as `nx ny nz` and the `flags`),
//!   `scan_curvature.ply` (the registered scan with its mean curvature per vertex): for MeshLab and
//!   ParaView.
//!
//! A refused plan writes `report.json` with the reason and, once the contour was found,
//! `contour.ply` (the point the reason names is its index there); no `plan.json` (a stale one is
//! removed).

use std::path::{Path, PathBuf};

use kerf_host::calibration::fiducials::{FiducialTouch, localize};
use kerf_host::curvature::quadric::{QuadricParams, mean_curvature};
use kerf_host::frames::{Base, Implant, Rigid};
use kerf_host::mesh::TriMesh;
use kerf_host::mesh::io::{LoadOptions, Units, VertexScalar, load, write_ply};
use kerf_host::plan::{CutDepth, PlanInputs, plan};
use kerf_host::plan_file::{FORMAT, PlanFile, PlanFileParameters};
use kerf_host::registration::landmarks::{fit_rigid, read_landmarks};
use kerf_host::toolpath::path::{BevelRule, PathParams};
use nalgebra::Point3;
use serde::{Deserialize, Serialize};

use super::Failure;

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
    #[arg(long)]
    landmarks: PathBuf,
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
    /// Print the report (`report.json`'s content) on standard output instead of the summary.
    #[arg(long)]
    json: bool,
}

/// The calibration file.
#[derive(Deserialize)]
struct CalibrationFile {
    fiducials: Vec<FiducialTouch>,
}

fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), Failure> {
    let text = serde_json::to_string_pretty(value).map_err(|e| Failure::Input(e.to_string()))?;
    std::fs::write(path, text + "\n")
        .map_err(|e| Failure::Input(format!("{}: {e}", path.display())))
}

/// Runs the command.
pub fn run(args: PlanArgs) -> Result<(), Failure> {
    let input = |e: kerf_host::mesh::io::MeshError| Failure::Input(e.to_string());
    let surface = LoadOptions {
        units: args.units,
        require_faces: true,
    };
    let ct = load(&args.ct, surface).map_err(input)?;
    let scan = load(&args.scan, surface).map_err(input)?;
    let implant = load(&args.implant, surface).map_err(input)?;
    let landmarks = read_landmarks(&args.landmarks).map_err(Failure::Input)?;
    let scale = args.units.to_mm();
    let scan_points: Vec<Point3<f64>> = landmarks
        .pairs
        .iter()
        .map(|p| Point3::from(p.scan) * scale)
        .collect();
    let ct_points: Vec<Point3<f64>> = landmarks
        .pairs
        .iter()
        .map(|p| Point3::from(p.ct) * scale)
        .collect();
    let initial = fit_rigid(&scan_points, &ct_points)
        .map_err(|e| Failure::Input(format!("{}: {e}", args.landmarks.display())))?
        .transform;
    let (implant_to_base, frame): (Rigid<Implant, Base>, &str) = match &args.calibration {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .map_err(|e| Failure::Input(format!("{}: {e}", path.display())))?;
            let file: CalibrationFile = serde_json::from_str(&text).map_err(|e| {
                Failure::Input(format!("{}: not a calibration file ({e})", path.display()))
            })?;
            let fit = localize(&file.fiducials, 0.5)
                .map_err(|e| Failure::Refused(format!("{}: {e}", path.display())))?;
            (fit.transform, "Base")
        }
        None => {
            eprintln!(
                "warning: no --calibration: the plan stays in the implant frame and the appliance will refuse it"
            );
            (Rigid::identity(), "Implant")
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
        passes: args.passes,
        ..Default::default()
    };
    let inputs = PlanInputs {
        ct: &ct,
        scan: &scan,
        implant: &implant,
        initial,
        implant_to_base,
        depth: args.depth.map_or(CutDepth::ThroughImplant, CutDepth::Given),
    };
    std::fs::create_dir_all(&args.out)
        .map_err(|e| Failure::Input(format!("{}: {e}", args.out.display())))?;
    let ply = |name: &str, mesh: &TriMesh, scalars: &[VertexScalar<'_>]| {
        write_ply(&args.out.join(name), mesh, scalars).map_err(|e| Failure::Input(e.to_string()))
    };
    let p = match plan(&inputs, &params) {
        Ok(p) => p,
        Err(refusal) => {
            // What was found is written for review; no plan file is.
            let _ = std::fs::remove_file(args.out.join("plan.json"));
            write_json(
                &args.out.join("report.json"),
                &RefusedReport {
                    refused: refusal.to_string(),
                    contour_points: refusal.contour.as_ref().map(Vec::len),
                },
            )?;
            if let Some(contour) = &refusal.contour {
                ply(
                    "contour.ply",
                    &TriMesh::new(contour.clone(), Vec::new()),
                    &[],
                )?;
            }
            return Err(Failure::Refused(refusal.to_string()));
        }
    };

    let file = PlanFile {
        format: FORMAT.into(),
        frame: frame.into(),
        units: "mm".into(),
        parameters: PlanFileParameters {
            cutter_radius_mm: args.cutter_radius,
            cut_depth_mm: p.report.path.depth_mm,
            passes: args.passes,
            bevel_deg: args.bevel,
            bevel_follows_wall: args.follow_wall,
            feed_mm_s: args.feed,
            spindle_rpm: args.spindle_rpm,
            spacing_mm: args.spacing,
        },
        points: p
            .points
            .iter()
            .map(|q| {
                [
                    q.position_mm[0],
                    q.position_mm[1],
                    q.position_mm[2],
                    q.axis[0],
                    q.axis[1],
                    q.axis[2],
                    f64::from(q.flags.0),
                ]
            })
            .collect(),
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
    let tool = TriMesh::new(
        p.points
            .iter()
            .map(|q| Point3::from(q.position_mm))
            .collect(),
        Vec::new(),
    );
    let axis: [Vec<f64>; 3] = [0, 1, 2].map(|k| p.points.iter().map(|q| q.axis[k]).collect());
    let flags: Vec<f64> = p.points.iter().map(|q| f64::from(q.flags.0)).collect();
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
    let to_ct = p.report.registration.icp.transform;
    let scan_ct = TriMesh::new(
        scan.vertices.iter().map(|v| to_ct.apply(v)).collect(),
        scan.faces.clone(),
    );
    let curvature = mean_curvature(&scan_ct, &QuadricParams::default());
    ply(
        "scan_curvature.ply",
        &scan_ct,
        &[VertexScalar {
            name: "mean_curvature",
            values: &curvature,
        }],
    )?;

    let r = &p.report;
    if args.json {
        let text = serde_json::to_string(r).map_err(|e| Failure::Input(e.to_string()))?;
        println!("{text}");
        return Ok(());
    }
    println!(
        "registration: rms {:.4} mm, overlap {:.1} %, uncertainty {:.4} mm",
        r.registration.icp.rms_mm,
        100.0 * r.registration.icp.overlap,
        r.registration.icp.uncertainty_mm
    );
    println!(
        "contour: {} points, {:.1} mm long, threshold {:.3} mm; curve order {} ({:?}), rms {:.4} mm",
        p.contour.len(),
        r.contour.length_mm,
        r.contour.threshold_mm,
        r.curve.order,
        r.curve.parametrization,
        r.curve.rms_mm
    );
    for (face, gap) in [("top", r.gap_top), ("bottom", r.gap_bottom)] {
        match gap {
            Some(g) => println!(
                "predicted gap at the {face}: mean {:.3} mm, max {:.3} mm, std {:.3}, rms {:.3}, {:.0} % under 1 mm, {:.0} % under 2 mm",
                g.mean_mm,
                g.max_mm,
                g.std_mm,
                g.rms_mm,
                100.0 * g.under_1mm,
                100.0 * g.under_2mm
            ),
            None if face == "bottom" && r.depth.stations_not_through > 0 => println!(
                "predicted gap at the bottom: none, the cut does not go through the implant at {} of {} stations",
                r.depth.stations_not_through,
                p.stations.len()
            ),
            None => println!("predicted gap at the {face}: no scanned edge at that depth"),
        }
    }
    let thickness = r
        .depth
        .thickness_mm
        .map_or("no bottom found".to_string(), |[lo, hi]| {
            format!("{lo:.2} to {hi:.2} mm")
        });
    match r.depth.rule {
        CutDepth::ThroughImplant => println!(
            "depth: {:.2} mm, through the implant (its thickness along the contour: {thickness}), plus {:.2} mm on the last pass",
            r.path.depth_mm, r.path.through_mm
        ),
        CutDepth::Given(_) => println!(
            "depth: {:.2} mm as given, plus {:.2} mm on the last pass (the implant's thickness along the contour: {thickness})",
            r.path.depth_mm, r.path.through_mm
        ),
    }
    if r.depth.stations_not_through > 0 {
        eprintln!(
            "warning: the cut does not go through the implant at {} of {} stations: the implant will not come free there",
            r.depth.stations_not_through,
            p.stations.len()
        );
    }
    for relief in &r.reliefs {
        let [x, y, z] = relief.point;
        println!(
            "relief at stations {}-{} ({:.1} mm of the outline, deepest at ({x:.2}, {y:.2}, {z:.2}) mm in the implant frame): the cut goes {:.2} mm past the outline so that the implant goes in",
            relief.first, relief.last, relief.length_mm, relief.depth_mm
        );
    }
    println!(
        "toolpath: {} points in the {frame} frame; wrote {}",
        p.points.len(),
        args.out.display()
    );
    Ok(())
}
