//! The whole geometry chain measured by the simulators' own geometry: a phantom is planned by the
//! host (registration, contour, curve, projection, toolpath), the planned cutter positions are
//! swept through the implant by the cut simulator, and the gap simulator measures the resized
//! implant's edges against the phantom's true defect edges (top: the outer table's rim; bottom:
//! the inner table's).

mod support;

use kerf_host::mesh::TriMesh;
use kerf_host::plan::CutDepth;
use kerf_host::toolpath::path::{BevelRule, PathParams};
use kerf_sim::gap::GapSummary;
use kerf_sim::phantom::DefectShape;
use kerf_sim::specimen::Specimen;
use nalgebra::Vector3;

/// The simulators' top and bottom gaps, and the planner's own predictions of their means.
fn measured(bevel: BevelRule) -> (GapSummary, GapSummary, (f64, f64)) {
    let case = Specimen::new(3, DefectShape::Irregular, 1.0, 0.5);
    let ct = TriMesh::new(case.intact.vertices.clone(), case.intact.faces.clone());
    let implant = TriMesh::new(case.implant.0.clone(), case.implant.1.clone());
    let scan = TriMesh::new(case.scan.vertices.clone(), case.scan.faces.clone());
    let params = PathParams {
        depth_mm: case.defective.params.thickness_mm,
        bevel,
        ..Default::default()
    };
    let (_, loop_poses, predicted) = support::planned_cut(
        &ct,
        &scan,
        &implant,
        case.start,
        &Vector3::z(),
        &params,
        CutDepth::Given(params.depth_mm),
    );
    let (top, bottom) = case
        .measure_cut(&loop_poses, params.cutter_radius_mm)
        .unwrap();
    (
        top.expect("top gap"),
        bottom.expect("bottom gap"),
        predicted,
    )
}

#[test]
fn the_simulated_cut_of_a_planned_phantom_fits_its_defect() {
    let (top, bottom, predicted) = measured(BevelRule::Fixed);
    let (top_w, bottom_w, predicted_w) = measured(BevelRule::FollowWall);
    // The planner's report predicts what the cut will measure.
    for (what, p, m) in [
        ("top, fixed", predicted.0, top.mean_mm),
        ("bottom, fixed", predicted.1, bottom.mean_mm),
        ("top, wall", predicted_w.0, top_w.mean_mm),
        ("bottom, wall", predicted_w.1, bottom_w.mean_mm),
    ] {
        println!("{what}: planner predicted {p:.3} mm, simulators measured {m:.3} mm");
        assert!((p - m).abs() < 0.05, "{what}: predicted {p} measured {m}");
    }
    for (name, s) in [
        ("top, fixed bevel", top),
        ("bottom, fixed bevel", bottom),
        ("top, wall bevel", top_w),
        ("bottom, wall bevel", bottom_w),
    ] {
        println!(
            "{name}: mean {:.3} mm, max {:.3} mm, rms {:.3} mm, under 1 mm {:.0} %, too large at {:.1} % (worst {:.3} mm)",
            s.mean_mm,
            s.max_mm,
            s.rms_mm,
            100.0 * s.under_1mm,
            100.0 * s.too_large,
            s.worst_interference_mm
        );
    }
    assert!(top.mean_mm < 0.1 && top.max_mm < 0.5, "{top:?}");
    assert!(top_w.mean_mm < 0.1 && top_w.max_mm < 0.5, "{top_w:?}");
    // The flank leans out where a band of the scanned wall below asks (measured 0.35 mm mean,
    // 0.79 mm max): on this straight wall the contour's own error, over the shallowest band's
    // depth, reads as a lean.
    assert!(
        bottom_w.mean_mm < 0.4 && bottom_w.max_mm < 0.9,
        "{bottom_w:?}"
    );
    assert!(
        bottom_w.mean_mm < bottom.mean_mm,
        "the wall bevel fits the bottom better"
    );
}
