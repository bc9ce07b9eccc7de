//! `kerf-sim seat`: the cut implant pressed into the defective skull along the insertion
//! direction; whether it seats, where it jams, and the gaps once seated (`seat.json`), with the
//! side points tested and how deep each lies in bone at the seat (`side.csv`).

use std::path::{Path, PathBuf};

use nalgebra::{Point3, Vector3};
use serde::Serialize;

use kerf_sim::files::{read_ply, write_json};
use kerf_sim::gap::{GapSummary, signed_gaps, summarize};
use kerf_sim::seat::{Seated, bone, press};

use super::cut::{Positions, Source, positions, sweep};

/// What `seat.json` says.
#[derive(Serialize)]
struct SeatSummary {
    format: &'static str,
    units: &'static str,
    seat: Seated,
    /// The gap once seated at the top face (against the truth), when a truth was given.
    top: Option<GapSummary>,
    /// The same at the bottom face.
    bottom: Option<GapSummary>,
}

/// The arguments of `kerf-sim seat`.
pub struct SeatArgs<'a> {
    /// The implant mesh, implant frame.
    pub implant: &'a Path,
    /// The defective skull's mesh, CT (= implant) frame.
    pub skull: &'a Path,
    /// Where the cutter went.
    pub source: Source<'a>,
    /// The implant's pose in the base (for a plan or log in the base frame).
    pub pose: Option<&'a Path>,
    /// The insertion direction, implant frame; else the plan's, else the truth's outward.
    pub direction: Option<Vector3<f64>>,
    /// The specimen's truth (its edges, for the gaps; its outward direction).
    pub truth: Option<&'a Path>,
    /// Output directory.
    pub out: &'a Path,
}

/// The edge of `truth.json`'s field `name`.
fn truth_points(truth: &serde_json::Value, name: &str) -> Vec<Point3<f64>> {
    serde_json::from_value::<Vec<[f64; 3]>>(truth[name].clone())
        .unwrap_or_default()
        .into_iter()
        .map(Point3::from)
        .collect()
}

/// Runs the command: writes `seat.json` into `out` and prints it.
pub fn run(args: &SeatArgs<'_>) -> Result<Vec<PathBuf>, String> {
    let Positions {
        poses,
        radius_mm,
        insertion,
        ..
    } = positions(&args.source, args.pose)?;
    let implant = read_ply(args.implant).map_err(|e| e.to_string())?;
    let skull = read_ply(args.skull).map_err(|e| e.to_string())?;
    for (what, mesh, path) in [
        ("implant", &implant, args.implant),
        ("defective skull", &skull, args.skull),
    ] {
        if mesh.faces.is_empty() {
            return Err(format!("{}: the {what} has no faces", path.display()));
        }
    }
    let truth: Option<serde_json::Value> = match args.truth {
        Some(path) => Some(
            serde_json::from_str(
                &std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?,
            )
            .map_err(|e| format!("{}: {e}", path.display()))?,
        ),
        None => None,
    };
    let outward = truth
        .as_ref()
        .and_then(|t| serde_json::from_value::<[f64; 3]>(t["outward"].clone()).ok())
        .map(Vector3::from);
    let direction =
        args.direction.or(insertion).or(outward).ok_or(
            "no insertion direction: give --direction, a plan that states one, or --truth",
        )?;
    let (top, bottom, top_side) = sweep(&implant, &poses, radius_mm)?;
    let (seated, side) = bone(&skull)
        .and_then(|bone| press(&implant, &bone, &poses, radius_mm, &top_side, &direction))
        .map_err(|e| e.to_string())?;
    let gaps = |name: &str, cut: &[Point3<f64>]| {
        truth
            .as_ref()
            .and_then(|t| summarize(&signed_gaps(&truth_points(t, name), cut)))
    };
    let summary = SeatSummary {
        format: "kerf-seat-1",
        units: "mm",
        seat: seated,
        top: gaps("outer_edge", &top),
        bottom: gaps("inner_edge", &bottom),
    };
    std::fs::create_dir_all(args.out).map_err(|e| format!("{}: {e}", args.out.display()))?;
    let path = args.out.join("seat.json");
    write_json(&path, &summary).map_err(|e| format!("{}: {e}", path.display()))?;
    let side_path = args.out.join("side.csv");
    let text: String = std::iter::once("x_mm,y_mm,z_mm,in_bone_mm\n".to_string())
        .chain(
            side.iter()
                .map(|(p, d)| format!("{:.4},{:.4},{:.4},{d:.4}\n", p.x, p.y, p.z)),
        )
        .collect();
    std::fs::write(&side_path, text).map_err(|e| format!("{}: {e}", side_path.display()))?;
    let r = &seated.result;
    if r.seats {
        println!(
            "seats: pressed along ({:.3}, {:.3}, {:.3}) it goes all the way in ({} side points in {} layers)",
            seated.direction[0],
            seated.direction[1],
            seated.direction[2],
            r.side_points,
            seated.layers
        );
    } else {
        println!(
            "does not seat: it jams {:.2} mm above its seat; at the seat it would lie {:.3} mm deep in bone along {:.1} % of its side",
            r.jam_height_mm,
            r.deepest_interference_mm,
            100.0 * r.interfering_share
        );
    }
    for (face, g) in [("top", summary.top), ("bottom", summary.bottom)] {
        if let Some(g) = g {
            println!(
                "gap once seated at the {face}: mean {:.3} mm, max {:.3} mm, {:.0} % under 0.5 mm, {:.0} % under 1 mm, too large along {:.1} %",
                g.mean_mm,
                g.max_mm,
                100.0 * g.under_half_mm,
                100.0 * g.under_1mm,
                100.0 * g.too_large
            );
        }
    }
    Ok(vec![path, side_path])
}
