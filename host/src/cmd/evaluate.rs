//! `kerf evaluate`: how well a cut implant fits, from its measured edge.
//!
//! The edge of the cut implant at one face (measured: a scan of the cut part, or `kerf-sim cut`'s
//! `top_edge.csv`), in the implant frame, is scored against the defect contour `kerf plan`
//! extracted (`contour.ply`, the same frame): for every contour point, the distance to the cut
//! edge. The figures are the planner's (`kerf plan` predicts them before the cut): max, mean,
//! standard deviation, RMS, under 1 mm and 2 mm. `--out` writes the contour with its per-point gap
//! as a PLY scalar for MeshLab or ParaView.

use std::path::PathBuf;

use super::{Failure, read_edge};
use kerf_host::gap::predict;
use kerf_host::mesh::TriMesh;
use kerf_host::mesh::io::{LoadOptions, Units, VertexScalar, load, write_ply};

/// Arguments of `kerf evaluate`.
#[derive(clap::Args)]
pub struct EvaluateArgs {
    /// The defect contour `kerf plan` wrote (`contour.ply`), implant (CT) frame.
    #[arg(long)]
    contour: PathBuf,
    /// The cut edge, in order along it: CSV with `x_mm,y_mm,z_mm` columns, or a PLY of points.
    #[arg(long)]
    edge: PathBuf,
    /// Write the contour with its per-point gap (`gap_mm`) here (PLY).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print the figures as JSON.
    #[arg(long)]
    json: bool,
}

/// Runs the command.
pub fn run(args: EvaluateArgs) -> Result<(), Failure> {
    let options = LoadOptions {
        units: Units::Mm,
        require_faces: false,
    };
    let contour = load(&args.contour, options).map_err(|e| Failure::Input(e.to_string()))?;
    let edge = read_edge(&args.edge)?;
    let (gaps, stats) = predict(&contour.vertices, &edge);
    let stats = stats
        .ok_or_else(|| Failure::Input(format!("{}: no contour points", args.contour.display())))?;
    if let Some(out) = &args.out {
        write_ply(
            out,
            &TriMesh::new(contour.vertices.clone(), Vec::new()),
            &[VertexScalar {
                name: "gap_mm",
                values: &gaps,
            }],
        )
        .map_err(|e| Failure::Input(e.to_string()))?;
    }
    if args.json {
        println!(
            "{}",
            serde_json::to_string(&stats).map_err(|e| Failure::Input(e.to_string()))?
        );
    } else {
        println!(
            "gap over {} contour points: mean {:.3} mm, max {:.3} mm, std {:.3}, rms {:.3}, {:.0} % under 1 mm, {:.0} % under 2 mm",
            stats.points,
            stats.mean_mm,
            stats.max_mm,
            stats.std_mm,
            stats.rms_mm,
            100.0 * stats.under_1mm,
            100.0 * stats.under_2mm
        );
    }
    Ok(())
}
