//! `kerf-sim cut`: a recorded trajectory, or a plan as planned, swept through the implant.

use std::path::{Path, PathBuf};

use nalgebra::{
    Isometry3, Matrix3, Matrix4, Point3, Rotation3, Translation3, UnitQuaternion, Vector3,
};
use serde::Serialize;

use kerf_sim::cut::{CutterPose, Face, edge};
use kerf_sim::files::{
    PlanFrame, PlannedCut, join_over_planes, read_plan, read_ply, read_trajectory, write_json,
    write_points_csv,
};
use kerf_sim::scanner::Surface;
use kerf_sim::stray_cut::{StrayCuts, stray_cuts};
use parry3d_f64::shape::TriMesh as ParryMesh;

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
    /// Positions that reach into the kept implant away from the planned path (with a plan to
    /// compare with).
    stray: Option<StrayCuts>,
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

/// Where the cutter's positions come from.
pub enum Source<'a> {
    /// A robot log (base frame) and the cutter's radius, mm.
    Trajectory(&'a Path, f64),
    /// Plan files as `kerf plan` wrote them, cut one after the other (a cut and its recut): their
    /// frame, axes and cutter radius, the stretches joined over the safe planes.
    Plans(&'a [PathBuf]),
}

/// A source's cutter positions in the implant frame.
pub struct Positions {
    /// The positions, in order.
    pub poses: Vec<CutterPose>,
    /// The planned stretches (a plan's source; none for a robot log).
    pub stretches: Vec<Vec<CutterPose>>,
    /// The cutter's radius, mm.
    pub radius_mm: f64,
    /// The plan's insertion direction, implant frame (none for a robot log, or a plan without it).
    pub insertion: Option<Vector3<f64>>,
}

/// The cutter positions of `source` in the implant frame (the implant posed in the base by the
/// file `pose`), the cutter's radius, and the plan's insertion direction.
pub fn positions(source: &Source<'_>, pose: Option<&Path>) -> Result<Positions, String> {
    let (in_frame, stretches, radius_mm, in_base, insertion) = match source {
        Source::Trajectory(path, radius_mm) => {
            let poses = read_trajectory(path).map_err(|e| e.to_string())?;
            if poses.is_empty() {
                return Err(format!("{}: no cutter positions", path.display()));
            }
            (poses, Vec::new(), *radius_mm, true, None)
        }
        Source::Plans(paths) => {
            let mut plans = Vec::new();
            for path in paths.iter() {
                let plan = read_plan(path).map_err(|e| e.to_string())?;
                let in_base = plan.frame == PlanFrame::Base;
                let why = match (in_base, pose) {
                    (true, None) => Some(
                        "the plan is in the robot base frame; give --implant-pose (the specimen's implant_pose.json)",
                    ),
                    (false, Some(_)) => {
                        Some("the plan is in the implant frame; --implant-pose does not apply")
                    }
                    _ => None,
                };
                if let Some(why) = why {
                    return Err(format!("{}: {why}", path.display()));
                }
                let radius = plans.first().map(|p: &PlannedCut| p.cutter_radius_mm);
                if let Some(first) = radius.filter(|r| *r != plan.cutter_radius_mm) {
                    return Err(format!(
                        "{}: cutter radius {} mm, the first plan's {first} mm: plans cut one after the other share the cutter",
                        path.display(),
                        plan.cutter_radius_mm,
                    ));
                }
                plans.push(plan);
            }
            let Some(first) = plans.first() else {
                return Err("no plan given".into());
            };
            let (radius_mm, in_base, insertion) = (
                first.cutter_radius_mm,
                first.frame == PlanFrame::Base,
                first.insertion,
            );
            let motion = join_over_planes(
                plans
                    .iter()
                    .flat_map(|p| p.stretches.iter().map(|s| (s.as_slice(), p.safe_plane))),
            );
            let stretches = plans.into_iter().flat_map(|p| p.stretches).collect();
            (motion, stretches, radius_mm, in_base, insertion)
        }
    };
    if !(radius_mm.is_finite() && radius_mm > 0.0) {
        return Err(format!(
            "--cutter-radius {radius_mm}: a positive radius in mm"
        ));
    }
    let to_implant = match pose.filter(|_| in_base) {
        Some(p) => read_pose(p)?.inverse(),
        None => Isometry3::identity(),
    };
    let to_implant_frame = |poses: &[CutterPose]| -> Vec<CutterPose> {
        poses
            .iter()
            .map(|p| CutterPose {
                tip: to_implant * p.tip,
                axis: to_implant * p.axis,
            })
            .collect()
    };
    Ok(Positions {
        poses: to_implant_frame(&in_frame),
        stretches: stretches.iter().map(|s| to_implant_frame(s)).collect(),
        radius_mm,
        insertion: insertion.map(|d| to_implant * d),
    })
}

/// The kept part's edges after a sweep: on the top face, on the bottom face, and the top side.
pub type CutEdges = (Vec<Point3<f64>>, Vec<Point3<f64>>, Vector3<f64>);

/// The kept part's edges on the implant's top and bottom faces after the cutter of `radius_mm`
/// swept along `poses` (implant frame), and the top side (the mean tool axis).
pub fn sweep(implant: &Surface, poses: &[CutterPose], radius_mm: f64) -> Result<CutEdges, String> {
    let top_side = poses
        .iter()
        .map(|p| p.axis)
        .sum::<Vector3<f64>>()
        .try_normalize(1e-9)
        .ok_or("the tool axes cancel out: no top side")?;
    let face = |side: Vector3<f64>| {
        Face::of(&implant.vertices, &implant.faces, &side).map_err(|e| e.to_string())
    };
    let top = edge(&face(top_side)?, poses, radius_mm);
    let bottom = edge(&face(-top_side)?, poses, radius_mm);
    Ok((top, bottom, top_side))
}

/// How far a robot's tip may be from the planned path and still be on it, mm: the TCP
/// calibration and the robot's repeatability (0.1 mm each at three sigma) with room to spare.
const ON_PATH_MM: f64 = 0.5;

/// Sweeps the cutter along `source`'s positions through `implant` (posed in the base by the file
/// `pose`, identity if none); with `planned` (the plan the trajectory followed), also finds the
/// positions that reach into the kept implant away from the planned path; writes the edges and
/// `cut.json` into `out`.
pub fn run(
    implant: &Path,
    source: &Source<'_>,
    pose: Option<&Path>,
    planned: &[PathBuf],
    out: &Path,
) -> Result<Vec<PathBuf>, String> {
    let Positions {
        poses, radius_mm, ..
    } = positions(source, pose)?;
    let mesh = read_ply(implant).map_err(|e| e.to_string())?;
    if mesh.faces.is_empty() {
        return Err(format!("{}: the implant has no faces", implant.display()));
    }
    let (top, bottom, top_side) = sweep(&mesh, &poses, radius_mm)?;
    let stray = match planned {
        [] => None,
        plans => {
            let plan = positions(&Source::Plans(plans), pose)?;
            let solid = ParryMesh::new(mesh.vertices.clone(), mesh.faces.clone())
                .map_err(|e| format!("{}: {e}", implant.display()))?;
            let found = stray_cuts(
                &solid,
                &top,
                &top_side,
                &poses,
                &plan.stretches,
                radius_mm,
                ON_PATH_MM,
            );
            if let Some(first) = found.first {
                let [x, y, z] = first.point;
                eprintln!(
                    "warning: {} cutter positions reach into the kept implant away from the planned path; the first, position {}, at ({x:.2}, {y:.2}, {z:.2}) mm in the implant frame, {:.2} mm off the path",
                    found.stray, first.index, first.from_path_mm
                );
            }
            Some(found)
        }
    };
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
        stray,
    };
    let path = out.join("cut.json");
    write_json(&path, &summary).map_err(|e| format!("{}: {e}", path.display()))?;
    written.push(path);
    Ok(written)
}
