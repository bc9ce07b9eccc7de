//! The two-scan chain on a phantom: a first scan with four drape fiducials is registered to the
//! CT by ICP, the defect scan (a tight patch with little intact bone) is chained to it through the
//! fiducials, and the chained pose is checked against the defect scan's true pose.

use kerf_host::frames::{Ct, DrapeScan, Rigid, Scan};
use kerf_host::mesh::TriMesh;
use kerf_host::registration::icp::IcpParams;
use kerf_host::registration::two_scan::{DrapeFiducials, TwoScanError, chain, fit_fiducials};
use kerf_host::registration::{OuterTableRule, register};
use kerf_sim::phantom::{Phantom, PhantomParams, ScanParams};
use nalgebra::{Isometry3, Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// Four 4 mm spheres on the drape, 12 mm above the skull and 45 mm around the defect (CT frame).
fn fiducial_centres(phantom: &Phantom) -> Vec<Point3<f64>> {
    let a = phantom.defect_centre.coords.normalize();
    let u = a.cross(&Vector3::z()).normalize();
    let v = a.cross(&u);
    (0..4)
        .map(|k| {
            let phi = 0.3 + k as f64 * std::f64::consts::FRAC_PI_2 + 0.2 * (k % 2) as f64;
            phantom.defect_centre + 45.0 * (phi.cos() * u + phi.sin() * v) + 12.0 * a
        })
        .collect()
}

/// Points a scanner sees on each sphere (the cap facing away from the skull), with 0.05 mm noise,
/// mapped into the scan by `ct_to_scan`.
fn sphere_points(
    centres: &[Point3<f64>],
    ct_to_scan: &Isometry3<f64>,
    seed: u64,
) -> Vec<Point3<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let noise = Normal::new(0.0, 0.05).unwrap();
    let mut points = Vec::new();
    for c in centres {
        let up = c.coords.normalize();
        let mut taken = 0;
        while taken < 400 {
            let d = Vector3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            );
            if d.norm() > 1.0 || d.norm() < 0.1 || d.normalize().dot(&up) < -0.2 {
                continue;
            }
            let jitter = Vector3::new(
                noise.sample(&mut rng),
                noise.sample(&mut rng),
                noise.sample(&mut rng),
            );
            points.push(ct_to_scan * (c + 4.0 * d.normalize() + jitter));
            taken += 1;
        }
    }
    points
}

struct Setup {
    ct: TriMesh,
    phantom: Phantom,
    drape_to_ct: Rigid<DrapeScan, Ct>,
    drape_centres: Vec<Point3<f64>>,
    scan_fiducial_points: Vec<Point3<f64>>,
    scan_seeds: Vec<Point3<f64>>,
    truth: Rigid<Scan, Ct>,
}

fn setup() -> Setup {
    let params = PhantomParams {
        seed: 4,
        edge_mm: 1.0,
        ..Default::default()
    };
    let phantom = Phantom::generate(&params);
    let intact = Phantom::generate(&params.intact());
    let ct = TriMesh::new(intact.vertices.clone(), intact.faces.clone());
    let centres = fiducial_centres(&phantom);
    let offset = Vector3::new(1.0, -1.0, 0.5);

    // The first scan: the skull around the defect site, and the spheres.
    let first = intact.scan(&ScanParams {
        seed: 11,
        ..Default::default()
    });
    let first_truth: Rigid<Scan, Ct> = Rigid::from_isometry(first.ct_to_scan.inverse());
    let start = Rigid::from_isometry(kerf_sim::initial_pose::after_landmarks(
        first_truth.isometry(),
        &phantom.defect_centre,
        4,
    ));
    let reg = register(
        &ct,
        &TriMesh::new(first.vertices, first.faces),
        start,
        OuterTableRule::Visibility,
        &IcpParams::default(),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let drape_to_ct: Rigid<DrapeScan, Ct> = Rigid::from_isometry(*reg.icp.transform.isometry());
    let fiducials = DrapeFiducials::default();
    let drape_points = sphere_points(&centres, &first.ct_to_scan, 21);
    let drape_seeds: Vec<Point3<f64>> = centres
        .iter()
        .map(|c| first.ct_to_scan * c + offset)
        .collect();
    let drape_centres: Vec<Point3<f64>> = fit_fiducials(&drape_points, &drape_seeds, &fiducials)
        .unwrap_or_else(|e| panic!("{e}"))
        .iter()
        .map(|s| Point3::from(s.centre))
        .collect();

    // The defect scan: a tight patch (35 mm) around the open defect, and the same spheres.
    let second = phantom.defect_scan(&ScanParams {
        seed: 12,
        patch_radius_mm: 35.0,
        ..Default::default()
    });
    Setup {
        scan_fiducial_points: sphere_points(&centres, &second.ct_to_scan, 22),
        scan_seeds: centres
            .iter()
            .map(|c| second.ct_to_scan * c - offset)
            .collect(),
        truth: Rigid::from_isometry(second.ct_to_scan.inverse()),
        ct,
        phantom,
        drape_to_ct,
        drape_centres,
    }
}

#[test]
fn the_defect_scan_reaches_the_ct_through_the_drape_fiducials() {
    let s = setup();
    let fiducials = DrapeFiducials::default();
    let scan_centres: Vec<Point3<f64>> =
        fit_fiducials(&s.scan_fiducial_points, &s.scan_seeds, &fiducials)
            .unwrap_or_else(|e| panic!("{e}"))
            .iter()
            .map(|sp| Point3::from(sp.centre))
            .collect();
    let c = chain(&s.drape_to_ct, &s.drape_centres, &scan_centres, &fiducials)
        .unwrap_or_else(|e| panic!("{e}"));
    // Error of the chained pose over the defect region (CT vertices within 40 mm of its centre).
    let worst =
        s.ct.vertices
            .iter()
            .filter(|p| (*p - s.phantom.defect_centre).norm() < 40.0)
            .map(|p| (c.scan_to_ct.apply(&s.truth.inverse().apply(p)) - p).norm())
            .fold(0.0, f64::max);
    println!(
        "two-scan chain: FRE {:.3} mm RMS, worst error at the defect {worst:.3} mm",
        c.scan_to_drape.fre_rms_mm
    );
    assert!(
        c.scan_to_drape.fre_rms_mm < 0.05,
        "FRE {}",
        c.scan_to_drape.fre_rms_mm
    );
    assert!(worst < 0.1, "worst error {worst} mm");
}

#[test]
fn a_sphere_that_moved_between_the_scans_is_refused() {
    let s = setup();
    let fiducials = DrapeFiducials::default();
    let mut scan_centres: Vec<Point3<f64>> =
        fit_fiducials(&s.scan_fiducial_points, &s.scan_seeds, &fiducials)
            .unwrap()
            .iter()
            .map(|sp| Point3::from(sp.centre))
            .collect();
    scan_centres[2] += Vector3::new(0.0, 1.5, 0.0);
    match chain(&s.drape_to_ct, &s.drape_centres, &scan_centres, &fiducials) {
        Err(e @ TwoScanError::FreTooLarge { .. }) => assert!(e.to_string().contains("moved")),
        other => panic!("expected a refusal, got {other:?}"),
    }
}

#[test]
fn a_seed_off_the_sphere_is_an_error_that_says_so() {
    let s = setup();
    let mut seeds = s.scan_seeds.clone();
    seeds[1] += Vector3::new(0.0, 0.0, 30.0);
    match fit_fiducials(&s.scan_fiducial_points, &seeds, &DrapeFiducials::default()) {
        Err(TwoScanError::Sphere {
            index: 1,
            points: 0,
            ..
        }) => {}
        other => panic!("expected no points near seed 1, got {other:?}"),
    }
}
