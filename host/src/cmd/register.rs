//! `kerf register`: scan -> CT registration with per-stage figures.

use std::path::{Path, PathBuf};
use std::time::Instant;

use kerf_host::frames::TransformRecord;
use kerf_host::mesh::io::{LoadOptions, Units, load};
use kerf_host::registration::icp::IcpParams;
use kerf_host::registration::initial_pose;
use kerf_host::registration::{OuterTableRule, register};
use serde::Serialize;

use super::Failure;

/// Arguments of `kerf register`.
#[derive(clap::Args)]
pub struct RegisterArgs {
    /// CT skull model (STL, PLY or OBJ), mm.
    #[arg(long)]
    ct: PathBuf,
    /// Intraoperative scan (mesh or point set).
    #[arg(long)]
    scan: PathBuf,
    /// Landmark pairs for the initial pose: JSON `{"pairs": [{"name", "scan": [x, y, z], "ct": [x, y, z]}]}`,
    /// each point in the unit of its model.
    #[arg(long, required_unless_present = "init", conflicts_with = "init")]
    landmarks: Option<PathBuf>,
    /// Initial scan -> CT transform instead of landmarks: a transform file written by `--out`, or a
    /// plain row-major 4x4 JSON array (mm) from another tool.
    #[arg(long)]
    init: Option<PathBuf>,
    /// Where to write the scan -> CT transform (JSON).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print one JSON document instead of text.
    #[arg(long)]
    json: bool,
    /// Unit of the CT file.
    #[arg(long, value_enum, default_value_t = Units::Mm)]
    ct_units: Units,
    /// Unit of the scan file.
    #[arg(long, value_enum, default_value_t = Units::Mm)]
    scan_units: Units,
    /// Which CT vertices the scan may match.
    #[arg(long, value_enum, default_value_t = OuterTableRule::Visibility)]
    outer_table: OuterTableRule,
    /// ICP iteration cap.
    #[arg(long, default_value_t = 100)]
    max_iterations: usize,
}

/// Everything `kerf register` reports.
#[derive(Serialize)]
struct Report {
    transform: TransformRecord,
    initial: TransformRecord,
    landmark_fre_rms_mm: Option<f64>,
    landmark_fre_max_mm: Option<f64>,
    load_s: f64,
    landmarks_s: f64,
    registration: kerf_host::registration::Registration,
}

/// Runs the command.
pub fn run(args: RegisterArgs) -> Result<(), Failure> {
    let t = Instant::now();
    let input = |e: kerf_host::mesh::io::MeshError| Failure::Input(e.to_string());
    let ct = load(
        &args.ct,
        LoadOptions {
            units: args.ct_units,
            require_faces: true,
        },
    )
    .map_err(input)?;
    let scan = load(
        &args.scan,
        LoadOptions {
            units: args.scan_units,
            require_faces: false,
        },
    )
    .map_err(input)?;
    let load_s = t.elapsed().as_secs_f64();

    let t = Instant::now();
    let (initial, fre) = initial_pose::find(
        args.landmarks.as_deref(),
        args.init.as_deref(),
        (args.scan_units.to_mm(), args.ct_units.to_mm()),
        (&scan, &ct),
    )?;
    let landmarks_s = t.elapsed().as_secs_f64();

    let params = IcpParams {
        max_iterations: args.max_iterations,
        ..Default::default()
    };
    let registration = register(&ct, &scan, initial, args.outer_table, &params)
        .map_err(|e| Failure::Refused(e.to_string()))?;
    let report = Report {
        transform: registration.icp.transform.record(),
        initial: initial.record(),
        landmark_fre_rms_mm: fre.map(|f| f.0),
        landmark_fre_max_mm: fre.map(|f| f.1),
        load_s,
        landmarks_s,
        registration,
    };
    if let Some(out) = &args.out {
        let text = serde_json::to_string_pretty(&report.transform)
            .map_err(|e| Failure::Input(e.to_string()))?;
        std::fs::write(out, text + "\n")
            .map_err(|e| Failure::Input(format!("{}: {e}", out.display())))?;
    }
    if args.json {
        let text =
            serde_json::to_string_pretty(&report).map_err(|e| Failure::Input(e.to_string()))?;
        println!("{text}");
    } else {
        print_text(&report, args.out.as_deref());
    }
    Ok(())
}

fn print_text(r: &Report, out: Option<&Path>) {
    let g = &r.registration;
    println!("scan -> CT transform (p_ct = T p_scan, mm):");
    for row in &r.transform.matrix {
        println!(
            "  {:>12.6} {:>12.6} {:>12.6} {:>12.4}",
            row[0], row[1], row[2], row[3]
        );
    }
    if let (Some(rms), Some(max)) = (r.landmark_fre_rms_mm, r.landmark_fre_max_mm) {
        println!("landmarks: fiducial registration error rms {rms:.3} mm, max {max:.3} mm");
    }
    println!(
        "ICP: residual rms {:.4} mm, overlap {:.1} %, {} inliers of {} scan points, {} iterations, predicted uncertainty {:.4} mm",
        g.icp.rms_mm,
        100.0 * g.icp.overlap,
        g.icp.inliers,
        g.scan_points,
        g.icp.iterations,
        g.icp.uncertainty_mm
    );
    println!(
        "outer table: {} of {} CT vertices",
        g.outer_table_vertices, g.ct_vertices
    );
    let t = &g.times;
    println!(
        "time: load {:.3} s, landmarks {:.3} s, CT normals {:.3} s, outer table {:.3} s, scan prep {:.3} s, target index {:.3} s, ICP {:.3} s; registration total {:.3} s",
        r.load_s,
        r.landmarks_s,
        t.ct_normals_s,
        t.outer_table_s,
        t.scan_normals_s,
        t.target_index_s,
        t.icp_s,
        t.total_s()
    );
    if let Some(out) = out {
        println!("wrote {}", out.display());
    }
}
