//! The whole planning pipeline on a phantom: intact CT, scan of the open defect, oversized implant,
//! landmark-quality start, known implant pose in the robot base.

use kerf_host::budget::ClearanceRule;
use kerf_host::frames::{Base, Ct, Implant, Rigid, Scan};
use kerf_host::gap::distance_to_closed_polyline;
use kerf_host::mesh::TriMesh;
use kerf_host::plan::{CutDepth, Plan, PlanInputs, plan};
use kerf_host::toolpath::path::{BevelRule, PathParams};
use kerf_protocol::link::toolpath::PointFlags;
use kerf_sim::phantom::{DefectShape, Phantom};
use kerf_sim::specimen::Specimen;
use nalgebra::{Point3, Rotation3, Vector3};

/// Plans the cut of phantom seed 3 (6 mm bone, cut through) with `bevel`; returns the plan, the
/// defective phantom and the implant's pose in the base frame.
fn phantom_plan(bevel: BevelRule) -> (Plan, Phantom, Rigid<Implant, Base>) {
    let case = Specimen::new(3, DefectShape::Irregular, 1.0, 0.5);
    let ct = TriMesh::new(case.intact.vertices.clone(), case.intact.faces.clone());
    let implant = TriMesh::new(case.implant.0.clone(), case.implant.1.clone());
    let scan = TriMesh::new(case.scan.vertices.clone(), case.scan.faces.clone());
    let initial = Rigid::<Scan, Ct>::from_isometry(case.start);
    let implant_to_base: Rigid<Implant, Base> = Rigid::from_parts(
        Rotation3::from_euler_angles(0.1, -0.2, 0.4),
        Vector3::new(600.0, -120.0, 240.0),
    );
    // The phantom's bone is 6 mm thick: cut through all of it.
    let path_params = PathParams {
        depth_mm: 6.0,
        bevel,
        ..Default::default()
    };
    // Aimed at the contour itself (no clearance): the pipeline's geometry against the truth.
    let inputs = PlanInputs {
        implant_to_base,
        depth: CutDepth::Given(path_params.depth_mm),
        clearance: ClearanceRule::Given(0.0),
        ..PlanInputs::new(&ct, &scan, &implant, initial)
    };
    let p = plan(&inputs, &path_params).unwrap_or_else(|e| panic!("{e}"));
    (p, case.defective, implant_to_base)
}

#[test]
fn a_phantom_plan_has_the_predicted_gaps_and_lands_in_the_base_frame() {
    let (p, _, implant_to_base) = phantom_plan(BevelRule::Fixed);
    let r = &p.report;
    let top = r.gap_top.expect("top gap");
    let bottom = r.gap_bottom.expect("bottom gap");
    println!(
        "top gap {top:?}\nbottom gap {bottom:?}\ncontour outliers {}",
        r.contour_outliers
    );
    // At the top the plan follows the extracted edge to a tenth of a millimetre.
    assert!(top.mean_mm < 0.1 && top.max_mm < 0.4, "{top:?}");
    // At the bottom the uniform 20 degree bevel leans in by 6 x tan 20 = 2.2 mm, and so does the
    // phantom's wall, which follows the skull's normal (about 21 degrees from the contour plane's
    // normal at this rim): the prediction is the small difference, not the 2.2 mm, and the flank
    // leaning out where a band of the scanned wall below asks (0.34 mm mean, 1.11 mm max here:
    // the contour's own error, divided by the shallowest band's depth, reads as a lean too).
    assert!(
        bottom.points > 50,
        "the scanned wall at the implant's bottom was found"
    );
    assert!(bottom.mean_mm < 0.4 && bottom.max_mm < 1.2, "{bottom:?}");

    // Every transform is recorded, and the points are in the base frame.
    assert_eq!(r.transforms.len(), 4);
    assert_eq!(
        (r.transforms[3].from.as_str(), r.transforms[3].to.as_str()),
        ("Scan", "Base")
    );
    let first_cut = p
        .points
        .iter()
        .position(|q| q.flags == PointFlags::CUTTING)
        .unwrap();
    let station = Point3::from(p.stations[0]);
    let in_base = implant_to_base.apply(&station);
    assert!(
        (Point3::from(p.points[first_cut].position_mm) - in_base).norm() < 8.0,
        "first cut near the first station"
    );
    // The bevel is 20 degrees from the contour plane's normal, in the base frame too.
    let normal = implant_to_base.apply_vector(&Vector3::from(r.curve.normal));
    let tilt = Vector3::from(p.points[first_cut].axis)
        .dot(&normal)
        .abs()
        .acos()
        .to_degrees();
    // (The axis is taken across the insertion direction, here within 1e-4 degrees of it.)
    assert!((tilt - 20.0).abs() < 1e-3, "tilt {tilt}");
    assert!(r.times.registration.icp_s > 0.0 && r.times.contour_s > 0.0);
}

/// For every cutting point of `plan`, the angle between its tool axis and the phantom's true wall
/// surface at the nearest station (out of the plane of the wall's direction and the rim's
/// tangent), degrees, and the distance from where the cut surface (the line
/// through the station along the axis) reaches the bone's depth to the true inner edge, mm.
fn against_the_true_wall(
    plan: &Plan,
    phantom: &Phantom,
    implant_to_base: &Rigid<Implant, Base>,
) -> (Vec<f64>, Vec<f64>) {
    // The phantom's wall runs from each outer edge vertex to its inner one (along the skull's
    // normal there): the true bevel, which varies around the rim.
    // Its surface there is the plane of that direction and the rim's tangent, given by its
    // normal.
    let outer: Vec<Point3<f64>> = phantom
        .outer_contour
        .iter()
        .map(|&o| phantom.vertices[o as usize])
        .collect();
    let m = outer.len();
    let walls: Vec<(Point3<f64>, Vector3<f64>, Vector3<f64>)> = outer
        .iter()
        .zip(&phantom.inner_contour)
        .enumerate()
        .map(|(k, (&o, &i))| {
            let wall = (o - phantom.vertices[i as usize]).normalize();
            let tangent = outer[(k + 1) % m] - outer[(k + m - 1) % m];
            (o, wall, wall.cross(&tangent).normalize())
        })
        .collect();
    let inner = phantom
        .inner_contour
        .iter()
        .map(|&i| phantom.vertices[i as usize])
        .collect::<Vec<_>>();
    let to_implant = implant_to_base.inverse();
    let first_pass = plan
        .points
        .iter()
        .filter(|q| q.flags == PointFlags::CUTTING)
        .take(plan.stations.len());
    first_pass
        .zip(&plan.stations)
        .map(|(q, station)| {
            let axis = to_implant.apply_vector(&Vector3::from(q.axis));
            let (_, wall, normal) = walls
                .iter()
                .min_by(|a, b| (a.0 - station).norm().total_cmp(&(b.0 - station).norm()))
                .unwrap();
            let bottom = station - (phantom.params.thickness_mm / axis.dot(wall)) * axis;
            (
                axis.dot(normal).clamp(-1.0, 1.0).asin().abs().to_degrees(),
                distance_to_closed_polyline(&bottom, &inner),
            )
        })
        .unzip()
}

fn median_and_max(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    (v[v.len() / 2], v[v.len() - 1])
}

#[test]
fn the_wall_following_bevel_lies_along_the_true_wall_and_meets_the_bottom_edge() {
    let (fixed, phantom, implant_to_base) = phantom_plan(BevelRule::Fixed);
    let (follow, _, _) = phantom_plan(BevelRule::FollowWall);
    let (fixed_angle, fixed_bottom) = against_the_true_wall(&fixed, &phantom, &implant_to_base);
    let (angle, bottom) = against_the_true_wall(&follow, &phantom, &implant_to_base);
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (angle_median, angle_max) = median_and_max(angle.clone());
    let (_, bottom_max) = median_and_max(bottom.clone());
    println!(
        "tool axis against the true wall: median {angle_median:.2} deg, worst {angle_max:.2} deg (fixed 20 deg: mean {:.2} deg); \
         bottom edge against the true inner edge: mean {:.3} mm, max {bottom_max:.3} mm (fixed: mean {:.3} mm, max {:.3} mm)",
        mean(&fixed_angle),
        mean(&bottom),
        mean(&fixed_bottom),
        median_and_max(fixed_bottom.clone()).1,
    );
    // Measured: median 2.9, worst 9.0 degrees out of the wall's surface; the flank leans out
    // where a band of the scanned wall below asks it to, which on this straight wall is the
    // contour's own error read as a lean (the price of a flank that clears a wall curving in
    // below, as real ones do).
    assert!(
        angle_median < 3.5 && angle_max < 9.5,
        "median {angle_median} worst {angle_max}"
    );
    // Both rules lean the flank out where the scanned wall below asks (so the fixed bevel meets
    // the bottom better than its 20 degrees alone would); the wall's own bevel still does best
    // (measured 0.32 mm mean, 0.83 mm max, against 0.40 mm mean).
    assert!(
        mean(&bottom) < 0.4 && bottom_max < 0.9 && mean(&bottom) < mean(&fixed_bottom),
        "bottom edge mean {} max {bottom_max} against the fixed bevel's {}",
        mean(&bottom),
        mean(&fixed_bottom)
    );
    // The top is unchanged: the axis turns about the top edge.
    let top = follow.report.gap_top.expect("top gap");
    assert!(top.mean_mm < 0.1 && top.max_mm < 0.4, "{top:?}");
}
