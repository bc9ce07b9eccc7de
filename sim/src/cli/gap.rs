//! `kerf-sim gap`: the gap between a cut and the true defect edges.

use std::io::Write;
use std::path::Path;

use nalgebra::Point3;
use serde::Serialize;

use kerf_sim::files::{read_points_csv, write_json};
use kerf_sim::gap::{GapSummary, signed_gaps, summarize};

/// What `gap.json` says; a face is absent where the cut does not close around the part.
#[derive(Serialize)]
struct Gaps {
    format: &'static str,
    units: &'static str,
    top: Option<GapSummary>,
    bottom: Option<GapSummary>,
}

/// The points of `truth.json`'s field `name`.
fn edge(truth: &serde_json::Value, name: &str, path: &Path) -> Result<Vec<Point3<f64>>, String> {
    let points: Vec<[f64; 3]> = serde_json::from_value(truth[name].clone())
        .map_err(|_| format!("{}: no `{name}` list of [x, y, z]", path.display()))?;
    Ok(points.into_iter().map(Point3::from).collect())
}

/// Measures the cut in `cut` (from `kerf-sim cut`) against `truth`; writes `gap.json` and the
/// per-point gaps (`gap_top.csv`, `gap_bottom.csv`) into `cut`, and prints the summary.
pub fn run(truth: &Path, cut: &Path, json: bool) -> Result<(), String> {
    let text = std::fs::read_to_string(truth).map_err(|e| format!("{}: {e}", truth.display()))?;
    let value: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| format!("{}: {e}", truth.display()))?;
    let mut summaries = Vec::new();
    for (face, field) in [("top", "outer_edge"), ("bottom", "inner_edge")] {
        let true_edge = edge(&value, field, truth)?;
        let path = cut.join(format!("{face}_edge.csv"));
        let cut_edge = read_points_csv(&path).map_err(|e| e.to_string())?;
        let gaps = signed_gaps(&true_edge, &cut_edge);
        let per_point = cut.join(format!("gap_{face}.csv"));
        let mut out = std::io::BufWriter::new(
            std::fs::File::create(&per_point)
                .map_err(|e| format!("{}: {e}", per_point.display()))?,
        );
        let write = |out: &mut std::io::BufWriter<std::fs::File>| -> std::io::Result<()> {
            writeln!(out, "x_mm,y_mm,z_mm,gap_mm")?;
            for (p, g) in true_edge.iter().zip(&gaps) {
                writeln!(out, "{:.6},{:.6},{:.6},{g:.6}", p.x, p.y, p.z)?;
            }
            out.flush()
        };
        write(&mut out).map_err(|e| format!("{}: {e}", per_point.display()))?;
        summaries.push(summarize(&gaps));
    }
    let gaps = Gaps {
        format: "kerf-gap-1",
        units: "mm",
        top: summaries[0],
        bottom: summaries[1],
    };
    let path = cut.join("gap.json");
    write_json(&path, &gaps).map_err(|e| format!("{}: {e}", path.display()))?;
    if json {
        println!(
            "{}",
            serde_json::to_string_pretty(&gaps).map_err(|e| e.to_string())?
        );
        return Ok(());
    }
    for (face, s) in [("top", gaps.top), ("bottom", gaps.bottom)] {
        match s {
            Some(s) => println!(
                "{face}: mean {:.3} mm, max {:.3} mm, std {:.3} mm, rms {:.3} mm, under 1 mm {:.1} %, under 2 mm {:.1} %, too large at {:.1} % (worst {:.3} mm)",
                s.mean_mm,
                s.max_mm,
                s.std_mm,
                s.rms_mm,
                100.0 * s.under_1mm,
                100.0 * s.under_2mm,
                100.0 * s.too_large,
                s.worst_interference_mm
            ),
            None => println!("{face}: the cut does not close around the part on this face"),
        }
    }
    Ok(())
}
