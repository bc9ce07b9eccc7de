//! The automatic defect contour against the phantom's true outer defect edge: intact CT, scan of
//! the open defect, registration, extraction, then the distance of every extracted point, and of
//! the curve fitted to them, to the true edge polyline. The test prints `docs/planning.md`'s
//! `contour-accuracy` table and holds the documented one to its format.

use kerf_host::contour::{ContourError, ContourParams, extract};
use kerf_host::curve::ClosedCurve;
use kerf_host::frames::{Ct, Rigid, Scan};
use kerf_host::gap::distance_to_closed_polyline;
use kerf_host::mesh::TriMesh;
use kerf_host::registration::icp::{IcpParams, IcpTarget};
use kerf_host::registration::{OuterTableRule, StageTimes, register, select_outer_table};
use kerf_sim::contour_error::{MEASURED_ACROSS_SIGMA_MM, contour_error};
use kerf_sim::initial_pose::after_landmarks;
use kerf_sim::phantom::{DefectShape, Phantom, PhantomParams, ScanParams};
use kerf_tests::documented::{CONTOUR_ACCURACY, documented, labels};

struct Outcome {
    mean_mm: f64,
    max_mm: f64,
    curve_max_mm: f64,
    curve_across_sigma_mm: f64,
}

/// Runs the whole chain on a phantom of `seed` and `shape`; returns the edge errors.
fn run(seed: u64, shape: DefectShape, dura_visible: bool) -> Result<Outcome, ContourError> {
    let params = PhantomParams {
        seed,
        edge_mm: 1.0,
        shape,
        ..Default::default()
    };
    let defective = Phantom::generate(&params);
    let intact = Phantom::generate(&params.intact());
    let ct = TriMesh::new(intact.vertices.clone(), intact.faces.clone());
    let s = defective.defect_scan(&ScanParams {
        spacing_mm: 0.5,
        seed: seed + 100,
        dura_visible,
        ..Default::default()
    });
    let scan = TriMesh::new(s.vertices, s.faces);
    let truth = Rigid::<Scan, Ct>::from_isometry(s.ct_to_scan.inverse());
    let start = Rigid::from_isometry(after_landmarks(
        truth.isometry(),
        &defective.defect_centre,
        seed,
    ));
    let reg = register(
        &ct,
        &scan,
        start,
        OuterTableRule::Visibility,
        &IcpParams::default(),
    )
    .expect("registration");
    let mask = select_outer_table(&ct, OuterTableRule::Visibility, &mut StageTimes::default())
        .expect("outer table");
    let target = IcpTarget::new(ct.select_vertices(&mask).0).expect("target");
    let in_ct = scan.moved(|p| reg.icp.transform.apply(p));
    let contour = extract(
        &in_ct,
        &target,
        &target.signed_distances(&in_ct.vertices),
        &ContourParams::default(),
    )?;
    let true_edge = defective.outer_contour_points();
    let d: Vec<f64> = contour
        .points
        .iter()
        .map(|p| distance_to_closed_polyline(p, &true_edge))
        .collect();
    let curve: Vec<_> = ClosedCurve::fit(&contour.points)
        .expect("curve")
        .sample(0.5)
        .into_iter()
        .map(|(_, p)| p)
        .collect();
    let curve_max_mm = curve
        .iter()
        .map(|p| distance_to_closed_polyline(p, &true_edge))
        .fold(0.0, f64::max);
    let rim: Vec<_> = (0..true_edge.len())
        .map(|i| [true_edge[i], true_edge[(i + 1) % true_edge.len()]])
        .collect();
    let outward = defective.defect_centre.coords.normalize();
    Ok(Outcome {
        mean_mm: d.iter().sum::<f64>() / d.len() as f64,
        max_mm: d.iter().copied().fold(0.0, f64::max),
        curve_max_mm,
        curve_across_sigma_mm: contour_error(&curve, &rim, &outward).across_sigma_mm,
    })
}

/// The columns of the `contour-accuracy` table.
const HEADER: [&str; 5] = [
    "phantom",
    "edge mean",
    "edge max",
    "fitted curve max",
    "fitted curve across the edge (sigma)",
];

/// Six outlines with the dura seen, then the first without it, where the wall's upper loop is the
/// edge: each within 0.15 mm on average and 0.5 mm at its worst, extracted points and fitted
/// curve alike; the curve's offset across the edge (the offset a gap is made of) a robust sigma
/// within the worst measured on the real skulls (`MEASURED_ACROSS_SIGMA_MM`,
/// `docs/real-anatomy.md`).
#[test]
fn extracted_edges_lie_on_the_true_defect_edge_for_six_outlines_and_without_the_dura() {
    let table = documented("planning.md", "contour-accuracy");
    assert_eq!(table[0], HEADER, "the documented table's columns");
    assert_eq!(
        labels(&table),
        CONTOUR_ACCURACY,
        "the documented table's rows"
    );
    let runs = (1..)
        .zip(DefectShape::ALL)
        .map(|(seed, shape)| (seed, shape, true))
        .chain([(5, DefectShape::Irregular, false)]);
    println!("| {} |", HEADER.join(" | "));
    println!("|{}", "---|".repeat(HEADER.len()));
    for (row, (seed, shape, dura_visible)) in CONTOUR_ACCURACY.iter().zip(runs) {
        let o = run(seed, shape, dura_visible).unwrap_or_else(|e| panic!("{row}: {e}"));
        println!(
            "| {row} | {:.3} mm | {:.2} mm | {:.2} mm | {:.3} mm |",
            o.mean_mm, o.max_mm, o.curve_max_mm, o.curve_across_sigma_mm
        );
        assert!(o.mean_mm <= 0.15, "{row}: mean {} mm", o.mean_mm);
        assert!(o.max_mm <= 0.5, "{row}: max {} mm", o.max_mm);
        assert!(
            o.curve_max_mm <= 0.5,
            "{row}: curve max {} mm",
            o.curve_max_mm
        );
        assert!(
            o.curve_across_sigma_mm <= MEASURED_ACROSS_SIGMA_MM,
            "{row}: the curve's offset across the edge, sigma {} mm",
            o.curve_across_sigma_mm
        );
    }
}

#[test]
fn a_scan_without_a_defect_is_an_error_that_says_so() {
    let params = PhantomParams {
        edge_mm: 1.5,
        ..Default::default()
    };
    let intact = Phantom::generate(&params.intact());
    let ct = TriMesh::new(intact.vertices.clone(), intact.faces.clone());
    let mask =
        select_outer_table(&ct, OuterTableRule::Visibility, &mut StageTimes::default()).unwrap();
    let target = IcpTarget::new(ct.select_vertices(&mask).0).unwrap();
    // The intact phantom's own outer surface near the (absent) defect, already in the CT frame.
    let s = intact.scan(&ScanParams {
        max_rotation_deg: 0.0,
        max_translation_mm: 0.0,
        ..Default::default()
    });
    let scan = TriMesh::new(s.vertices, s.faces);
    match extract(
        &scan,
        &target,
        &target.signed_distances(&scan.vertices),
        &ContourParams::default(),
    ) {
        Err(e @ ContourError::NoDefect { .. }) => assert!(e.to_string().contains("no defect")),
        other => panic!("{other:?}"),
    }
}
