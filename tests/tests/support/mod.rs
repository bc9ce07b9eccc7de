//! Shared by the geometry tests: a planned cut as the cut simulator takes it.

use kerf_host::budget::ClearanceRule;
use kerf_host::frames::{Ct, Rigid, Scan};
use kerf_host::mesh::TriMesh;
use kerf_host::plan::{CutDepth, Plan, PlanInputs, plan};
use kerf_host::toolpath::path::PathParams;
use kerf_sim::cut::CutterPose;
use nalgebra::{Isometry3, Point3, Vector3};

/// Plans the case to `depth` (the implant frame is the robot base) and returns the plan with its cutter
/// poses, leads and all (the cut simulator sweeps whatever the robot would), and the planner's
/// predicted mean gaps at the top and bottom faces.
pub fn planned_cut(
    ct: &TriMesh,
    scan: &TriMesh,
    implant: &TriMesh,
    start: Isometry3<f64>,
    params: &PathParams,
    depth: CutDepth,
) -> (Plan, Vec<CutterPose>, (f64, f64)) {
    // Aimed at the contour itself (no clearance): the geometry against the truth.
    let inputs = PlanInputs {
        depth,
        clearance: ClearanceRule::Given(0.0),
        ..PlanInputs::new(ct, scan, implant, Rigid::<Scan, Ct>::from_isometry(start))
    };
    let p = plan(&inputs, params).unwrap_or_else(|e| panic!("{e}"));
    let poses = p
        .points
        .iter()
        .map(|q| CutterPose {
            tip: Point3::from(q.position_mm),
            axis: Vector3::from(q.axis),
        })
        .collect();
    let predicted = (
        p.report.gap_top.expect("predicted top").mean_mm,
        p.report.gap_bottom.expect("predicted bottom").mean_mm,
    );
    (p, poses, predicted)
}
