//! Shared by the geometry tests: a planned cut as the cut simulator takes it.

use kerf_host::budget::ClearanceRule;
use std::f64::consts::PI;

use kerf_host::frames::{Base, Ct, Implant, Rigid, Scan};
use kerf_host::mesh::TriMesh;
use kerf_host::plan::{CutDepth, Plan, PlanInputs, plan};
use kerf_host::toolpath::path::PathParams;
use kerf_sim::cut::CutterPose;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

/// Plans the case to `depth`, the implant on the fixture with its outward direction `up` along
/// the robot base's +z (as the cell holds it: the tool's tilt is measured from there), and
/// returns the plan with its cutter poses in the implant frame, leads and all (the cut simulator
/// sweeps whatever the robot would), and the planner's predicted mean gaps at the top and bottom
/// faces.
pub fn planned_cut(
    ct: &TriMesh,
    scan: &TriMesh,
    implant: &TriMesh,
    start: Isometry3<f64>,
    up: &Vector3<f64>,
    params: &PathParams,
    depth: CutDepth,
) -> (Plan, Vec<CutterPose>, (f64, f64)) {
    let fixture = UnitQuaternion::rotation_between(up, &Vector3::z())
        .unwrap_or_else(|| UnitQuaternion::from_axis_angle(&Vector3::x_axis(), PI));
    let implant_to_base = Rigid::<Implant, Base>::from_isometry(Isometry3::from_parts(
        Translation3::identity(),
        fixture,
    ));
    // Aimed at the contour itself (no clearance): the geometry against the truth.
    let inputs = PlanInputs {
        depth,
        clearance: ClearanceRule::Given(0.0),
        implant_to_base,
        ..PlanInputs::new(ct, scan, implant, Rigid::<Scan, Ct>::from_isometry(start))
    };
    let p = plan(&inputs, params).unwrap_or_else(|e| panic!("{e}"));
    let to_implant = implant_to_base.inverse();
    let poses = p
        .points
        .iter()
        .map(|q| CutterPose {
            tip: to_implant.apply(&Point3::from(q.position_mm)),
            axis: to_implant.apply_vector(&Vector3::from(q.axis)),
        })
        .collect();
    let predicted = (
        p.report.gap_top.expect("predicted top").mean_mm,
        p.report.gap_bottom.expect("predicted bottom").mean_mm,
    );
    (p, poses, predicted)
}
