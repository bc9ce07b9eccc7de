//! `kerf-sim cut`: a recorded trajectory swept through the implant.

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix3, Matrix4, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::Serialize;

use kerf_sim::cut::{CutterPose, Face, edge};
use kerf_sim::files::{read_ply, read_trajectory, write_json, write_points_csv};

/// One face of the cut.
#[derive(Serialize)]
struct FaceCut {
    /// Whether the cut closes around the part on this face (it was cut free).
    closed: bool,
    /// Points of the edge written.
    points: usize,
}

/// What `cut.json` says.
#[derive(Serialize)]
struct CutSummary {
    format: &'static str,
    units: &'static str,
    cutter_radius_mm: f64,
    /// Cutter positions in the trajectory.
    positions: usize,
    /// The implant's top side (the mean tool axis, implant frame).
    top_side: [f64; 3],
    top: FaceCut,
    bottom: FaceCut,
}

/// The rigid transform in a JSON file's `implant_to_base` (row-major 4x4).
fn read_pose(path: &Path) -> Result<Isometry3<f64>, String> {
    let at = |e: String| format!("{}: {e}", path.display());
    let text = std::fs::read_to_string(path).map_err(|e| at(e.to_string()))?;
    let value: serde_json::Value = serde_json::from_str(&text).map_err(|e| at(e.to_string()))?;
    let rows: [[f64; 4]; 4] = serde_json::from_value(value["implant_to_base"].clone())
        .map_err(|_| at("no `implant_to_base` 4x4 matrix".into()))?;
    let m = Matrix4::from_fn(|r, c| rows[r][c]);
    let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    let rigid = (r.transpose() * r - Matrix3::identity()).norm() < 1e-6
        && (r.determinant() - 1.0).abs() < 1e-6
        && m.row(3)
            .iter()
            .zip([0.0, 0.0, 0.0, 1.0])
            .all(|(a, b)| (a - b).abs() < 1e-9);
    if !rigid {
        return Err(at(
            "`implant_to_base` is not a rigid transform (rotation and translation in mm)".into(),
        ));
    }
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    Ok(Isometry3::from_parts(
        Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]),
        rotation,
    ))
}

/// Sweeps the cutter of `radius_mm` along the trajectory in `trajectory` (base frame) through
/// `implant` (posed in the base by the file `pose`, identity if none); writes the edges and
/// `cut.json` into `out`.
pub fn run(
    implant: &Path,
    trajectory: &Path,
    radius_mm: f64,
    pose: Option<&Path>,
    out: &Path,
) -> Result<Vec<PathBuf>, String> {
    if !(radius_mm.is_finite() && radius_mm > 0.0) {
        return Err(format!(
            "--cutter-radius {radius_mm}: a positive radius in mm"
        ));
    }
    let mesh = read_ply(implant).map_err(|e| e.to_string())?;
    if mesh.faces.is_empty() {
        return Err(format!("{}: the implant has no faces", implant.display()));
    }
    let in_base = read_trajectory(trajectory).map_err(|e| e.to_string())?;
    if in_base.is_empty() {
        return Err(format!("{}: no cutter positions", trajectory.display()));
    }
    let to_implant = match pose {
        Some(p) => read_pose(p)?.inverse(),
        None => Isometry3::identity(),
    };
    let poses: Vec<CutterPose> = in_base
        .iter()
        .map(|p| CutterPose {
            tip: to_implant * p.tip,
            axis: to_implant * p.axis,
        })
        .collect();
    let top_side = poses
        .iter()
        .map(|p| p.axis)
        .sum::<Vector3<f64>>()
        .try_normalize(1e-9)
        .ok_or("the tool axes cancel out: no top side")?;
    let face = |side: Vector3<f64>| {
        Face::of(&mesh.vertices, &mesh.faces, &side).map_err(|e| e.to_string())
    };
    let top = edge(&face(top_side)?, &poses, radius_mm);
    let bottom = edge(&face(-top_side)?, &poses, radius_mm);
    std::fs::create_dir_all(out).map_err(|e| format!("{}: {e}", out.display()))?;
    let mut written = Vec::new();
    for (name, points) in [("top_edge.csv", &top), ("bottom_edge.csv", &bottom)] {
        let path = out.join(name);
        write_points_csv(&path, points).map_err(|e| format!("{}: {e}", path.display()))?;
        written.push(path);
    }
    let summary = CutSummary {
        format: "kerf-cut-1",
        units: "mm",
        cutter_radius_mm: radius_mm,
        positions: poses.len(),
        top_side: [top_side.x, top_side.y, top_side.z],
        top: FaceCut {
            closed: !top.is_empty(),
            points: top.len(),
        },
        bottom: FaceCut {
            closed: !bottom.is_empty(),
            points: bottom.len(),
        },
    };
    let path = out.join("cut.json");
    write_json(&path, &summary).map_err(|e| format!("{}: {e}", path.display()))?;
    written.push(path);
    Ok(written)
}
