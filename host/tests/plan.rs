//! The whole planning pipeline on a phantom: intact CT, scan of the open defect, oversized implant,
//! landmark-quality start, known implant pose in the robot base.

use kerf_host::frames::{Base, Ct, Implant, Rigid, Scan};
use kerf_host::mesh::TriMesh;
use kerf_host::plan::{PlanInputs, plan};
use kerf_host::toolpath::path::PathParams;
use kerf_protocol::link::toolpath::PointFlags;
use kerf_sim::phantom::{Phantom, PhantomParams, ScanParams};
use nalgebra::{Point3, Rotation3, Vector3};

#[test]
fn a_phantom_plan_has_the_predicted_gaps_and_lands_in_the_base_frame() {
    let params = PhantomParams {
        seed: 3,
        edge_mm: 1.0,
        ..Default::default()
    };
    let defective = Phantom::generate(&params);
    let intact = Phantom::generate(&params.intact());
    let ct = TriMesh::new(intact.vertices.clone(), intact.faces.clone());
    let (iv, if_) = intact.implant_slab(params.defect_radius_mm * 1.6 + 10.0);
    let implant = TriMesh::new(iv, if_);
    let s = defective.defect_scan(&ScanParams {
        spacing_mm: 0.5,
        ..Default::default()
    });
    let scan = TriMesh::new(s.vertices, s.faces);
    let truth = Rigid::<Scan, Ct>::from_isometry(s.ct_to_scan.inverse());
    let initial = Rigid::from_isometry(kerf_sim::initial_pose::perturb(
        truth.isometry(),
        &defective.defect_centre,
        2.0,
        2.0,
        9,
    ));
    let implant_to_base: Rigid<Implant, Base> = Rigid::from_parts(
        Rotation3::from_euler_angles(0.1, -0.2, 0.4),
        Vector3::new(600.0, -120.0, 240.0),
    );
    // The phantom's bone is 6 mm thick: cut through all of it.
    let path_params = PathParams {
        depth_mm: 6.0,
        ..Default::default()
    };
    let inputs = PlanInputs {
        ct: &ct,
        scan: &scan,
        implant: &implant,
        initial,
        implant_to_base,
    };
    let p = plan(&inputs, &path_params).unwrap_or_else(|e| panic!("{e}"));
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
    // normal at this rim): the prediction is the small difference, not the 2.2 mm.
    assert!(
        bottom.points > 50,
        "the scanned wall at the implant's bottom was found"
    );
    assert!(bottom.mean_mm < 1.0 && bottom.max_mm < 1.5, "{bottom:?}");

    // Every transform is recorded, and the points are in the base frame.
    assert_eq!(r.transforms.len(), 4);
    assert_eq!(
        (r.transforms[3].from.as_str(), r.transforms[3].to.as_str()),
        ("Scan", "Base")
    );
    let first_cut = p
        .points
        .iter()
        .position(|q| q.flags.0 == PointFlags::CUTTING)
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
    assert!((tilt - 20.0).abs() < 1e-6, "tilt {tilt}");
    assert!(r.times.registration.icp_s > 0.0 && r.times.contour_s > 0.0);
}
