//! The whole geometry chain on real anatomy (SkullFix case 000, `kerf_sim::real_case`): the host
//! plans the resizing of an oversized implant cut from the complete skull 8 mm beyond the true
//! one (registration, contour, curve, projection, toolpath), the cut simulator sweeps the planned
//! cutter through that implant, and the gap simulator measures the resized implant's edges against
//! the true implant's rims on the outer and inner tables.

mod support;

use std::path::PathBuf;

use kerf_host::mesh::TriMesh;
use kerf_host::mesh::hygiene::keep_largest_components;
use kerf_host::plan::CutDepth;
use kerf_host::toolpath::path::{BevelRule, PathParams};
use kerf_sim::cut::{Face, edge};
use kerf_sim::gap::{GapSummary, signed_gaps, summarize};
use kerf_sim::real_case::{RealCase, RealCaseParams};
use nalgebra::Point3;

/// The measured top and bottom gaps of the cut planned with `bevel`, and the planner's own
/// predictions of their means.
fn cut(case: &RealCase, bevel: BevelRule) -> (GapSummary, GapSummary, (f64, f64)) {
    let ct = keep_largest_components(
        &TriMesh::new(case.ct.vertices.clone(), case.ct.faces.clone()),
        1,
    );
    let implant = TriMesh::new(case.implant.vertices.clone(), case.implant.faces.clone());
    let scan = TriMesh::new(case.scan.vertices.clone(), case.scan.faces.clone());
    // Through the implant, as `kerf plan` cuts by default.
    let params = PathParams {
        bevel,
        ..Default::default()
    };
    let (_, poses, predicted) = support::planned_cut(
        &ct,
        &scan,
        &implant,
        case.start,
        &case.outward.into_inner(),
        &params,
        CutDepth::ThroughImplant,
    );
    let (v, f) = (&case.implant.vertices, &case.implant.faces);
    let top = edge(
        &Face::of(v, f, &case.outward).expect("top face"),
        &poses,
        params.cutter_radius_mm,
    );
    let bottom = edge(
        &Face::of(v, f, &-case.outward.into_inner()).expect("bottom face"),
        &poses,
        params.cutter_radius_mm,
    );
    let truth = |segments: &[[Point3<f64>; 2]]| -> Vec<Point3<f64>> {
        segments.iter().map(|[a, _]| *a).collect()
    };
    (
        summarize(&signed_gaps(&truth(&case.outer_edge), &top)).expect("top gap"),
        summarize(&signed_gaps(&truth(&case.inner_edge), &bottom)).expect("bottom gap"),
        predicted,
    )
}

#[test]
fn the_simulated_cut_of_a_planned_real_skull_implant_measured_against_its_defect() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/skulls");
    let case = RealCase::skullfix(&dir, "000", &RealCaseParams::default())
        .unwrap_or_else(|e| panic!("{e}"));
    let (top, bottom, predicted) = cut(&case, BevelRule::Fixed);
    let (top_w, bottom_w, predicted_w) = cut(&case, BevelRule::FollowWall);
    for (name, s, p) in [
        ("top, fixed bevel", top, predicted.0),
        ("bottom, fixed bevel", bottom, predicted.1),
        ("top, wall bevel", top_w, predicted_w.0),
        ("bottom, wall bevel", bottom_w, predicted_w.1),
    ] {
        println!(
            "SkullFix 000 {name}: mean {:.3} mm, max {:.3} mm, rms {:.3} mm, under 1 mm {:.1} %, too large at {:.1} % (worst {:.3} mm); planner predicted mean {p:.3} mm",
            s.mean_mm,
            s.max_mm,
            s.rms_mm,
            100.0 * s.under_1mm,
            100.0 * s.too_large,
            s.worst_interference_mm
        );
    }
    // Measured (limits of the planner on this case; `docs/real-anatomy.md` has every case),
    // aimed at the contour itself (no clearance), with the CT meshed from the complete skull's
    // mask, the cut through the implant and the implant held top up on the fixture: top 0.134
    // mm mean / 1.22 mm max with the fixed bevel, 0.125 / 1.23 mm with the wall bevel (the
    // outline moved inward where the wall is steeper than a flank may lean); too large along 41 %
    // of the edge (no clearance), worst at the two burr-hole necks, where the bone's cusp is
    // sharper than the 1 mm cutter can follow. Bottom: 2.09 mm mean with the fixed 20 degrees
    // (the walls lean up to 55 degrees), 1.00 mm with the wall bevel; too large along 0.7 to
    // 2.3 %. The planner predicts the top at 0.13 and 0.12 mm and the bottom from the scanned
    // wall's profile followed down to where each flank leaves the implant: 1.76 mm and 1.04 mm. The bounds
    // below hold what is measured.
    for s in [top, top_w] {
        assert!(s.mean_mm < 0.25 && s.max_mm < 2.0, "{s:?}");
    }
    assert!(
        bottom_w.mean_mm < 1.15 && bottom_w.too_large < 0.2,
        "{bottom_w:?}"
    );
    assert!(
        bottom_w.mean_mm < bottom.mean_mm / 1.5,
        "the wall bevel fits the bottom better: {bottom_w:?} vs {bottom:?}"
    );
    // The fixed bevel's bottom is predicted 0.32 mm short (1.76 against 2.09 mm), which the gap
    // model does not account for; the others within 0.1 mm.
    for (name, predicted, measured, within) in [
        ("top, fixed bevel", predicted.0, top.mean_mm, 0.1),
        ("top, wall bevel", predicted_w.0, top_w.mean_mm, 0.1),
        ("bottom, fixed bevel", predicted.1, bottom.mean_mm, 0.5),
        ("bottom, wall bevel", predicted_w.1, bottom_w.mean_mm, 0.1),
    ] {
        assert!(
            (predicted - measured).abs() < within,
            "the planner predicts the {name} gap: {predicted} vs {measured}"
        );
    }
}
