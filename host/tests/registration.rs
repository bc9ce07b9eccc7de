//! Scan-to-CT registration against ground truth: the simulator's phantoms (known pose, known outer
//! and inner tables, known defect edge) and the failures that must be refused.

use kerf_host::frames::{Ct, Rigid, Scan};
use kerf_host::mesh::TriMesh;
use kerf_host::registration::icp::{IcpError, IcpParams, IcpTarget};
use kerf_host::registration::landmarks::fit_rigid;
use kerf_host::registration::{
    OuterTableRule, Registration, RegistrationError, StageTimes, register, select_outer_table,
};
use kerf_sim::phantom::{Layer, Phantom, PhantomParams, ScanParams};
use nalgebra::{Point3, Rotation3, Vector3};
use std::sync::OnceLock;

struct Case {
    phantom: Phantom,
    ct: TriMesh,
    scan: TriMesh,
    truth: Rigid<Scan, Ct>,
}

/// A 1 mm-edge phantom (about 330k faces) and a 0.6 mm scan with 0.05 mm noise, built once.
fn case() -> &'static Case {
    static CASE: OnceLock<Case> = OnceLock::new();
    CASE.get_or_init(|| {
        let phantom = Phantom::generate(&PhantomParams {
            edge_mm: 1.0,
            ..Default::default()
        });
        let s = phantom.scan(&ScanParams {
            spacing_mm: 0.6,
            ..Default::default()
        });
        let truth = Rigid::<Scan, Ct>::from_isometry(s.ct_to_scan.inverse());
        Case {
            ct: TriMesh::new(phantom.vertices.clone(), phantom.faces.clone()),
            scan: TriMesh::new(s.vertices, s.faces),
            phantom,
            truth,
        }
    })
}

/// Largest displacement of the true outer defect edge under `estimate` compared to the truth, mm.
fn contour_error(c: &Case, estimate: &Rigid<Scan, Ct>) -> f64 {
    c.phantom
        .outer_contour_points()
        .iter()
        .map(|p| (estimate.apply(&c.truth.inverse().apply(p)) - p).norm())
        .fold(0.0, f64::max)
}

/// The truth moved by `deg` about a random axis through the scan centroid and `mm` along a random
/// direction (both seeded).
fn start(c: &Case, deg: f64, mm: f64, seed: u64) -> Rigid<Scan, Ct> {
    let centre = c
        .scan
        .vertices
        .iter()
        .map(|p| c.truth.apply(p).coords)
        .sum::<Vector3<f64>>()
        / c.scan.vertices.len() as f64;
    Rigid::from_isometry(kerf_sim::initial_pose::perturb(
        c.truth.isometry(),
        &Point3::from(centre),
        deg,
        mm,
        seed,
    ))
}

#[test]
fn a_noise_free_scan_registers_to_within_the_mesh_faceting() {
    // With exact scan points the only error left is the CT mesh's chords (1 mm edges).
    let c = case();
    let s = c.phantom.scan(&ScanParams {
        spacing_mm: 0.6,
        noise_mm: 0.0,
        ..Default::default()
    });
    let exact = Case {
        phantom: c.phantom.clone(),
        ct: c.ct.clone(),
        scan: TriMesh::new(s.vertices, s.faces),
        truth: Rigid::from_isometry(s.ct_to_scan.inverse()),
    };
    let r = register(
        &exact.ct,
        &exact.scan,
        start(&exact, 3.0, 3.0, 1),
        OuterTableRule::Visibility,
        &IcpParams::default(),
    )
    .unwrap();
    let (deg, _) = r.icp.transform.difference(&exact.truth);
    let edge = contour_error(&exact, &r.icp.transform);
    assert!(deg < 0.005, "rotation error {deg} deg");
    assert!(edge < 0.006, "defect edge error {edge} mm");
    assert!(r.icp.rms_mm < 0.002, "rms {}", r.icp.rms_mm);
}

/// Registers from several starts; asserts they agree and are near the truth; returns the poses.
fn converges_from(deg: f64, mm: f64, seeds: std::ops::RangeInclusive<u64>) -> Vec<Rigid<Scan, Ct>> {
    let c = case();
    let poses: Vec<_> = seeds
        .map(|seed| {
            let r = register(
                &c.ct,
                &c.scan,
                start(c, deg, mm, seed),
                OuterTableRule::Visibility,
                &IcpParams::default(),
            )
            .unwrap_or_else(|e| panic!("seed {seed}: {e}"));
            assert!(
                (r.icp.rms_mm - 0.05).abs() < 0.005,
                "rms {} should be the scan noise",
                r.icp.rms_mm
            );
            assert!(r.icp.overlap > 0.95, "overlap {}", r.icp.overlap);
            // 20k points at 0.05 mm noise: the statistical error at the edge is a few hundredths
            // (the benchmark's 300k-point scans reach 0.003 mm).
            let edge = contour_error(c, &r.icp.transform);
            assert!(edge < 0.05, "seed {seed}: defect edge error {edge} mm");
            assert!(
                r.icp.uncertainty_mm < 0.05,
                "uncertainty {}",
                r.icp.uncertainty_mm
            );
            r.icp.transform
        })
        .collect();
    // Converged poses agree to a few times the convergence tolerance (2e-6 rad = 1.1e-4 deg).
    for p in &poses[1..] {
        let (deg, mm) = p.difference(&poses[0]);
        assert!(
            deg < 5e-4 && mm < 1e-3,
            "starts converge to different poses: {deg} deg, {mm} mm"
        );
    }
    poses
}

#[test]
fn phantom_registration_from_3_deg_3_mm_converges_to_one_pose_near_the_truth() {
    converges_from(3.0, 3.0, 1..=3);
}

#[test]
fn phantom_registration_from_5_deg_5_mm_converges_to_one_pose_near_the_truth() {
    converges_from(5.0, 5.0, 11..=13);
}

#[test]
fn outer_table_rules_against_the_phantom_layers() {
    let c = case();
    for (rule, max_inner_left, max_outer_lost) in [
        (OuterTableRule::Visibility, 0.005, 0.01),
        (OuterTableRule::Seed, 0.001, 0.001),
    ] {
        let mask = select_outer_table(&c.ct, rule, &mut StageTimes::default()).unwrap();
        let count = |layer: Layer, kept: bool| {
            c.phantom
                .layers
                .iter()
                .zip(&mask)
                .filter(|(l, m)| **l == layer && **m == kept)
                .count()
        };
        let outer = c
            .phantom
            .layers
            .iter()
            .filter(|l| **l == Layer::Outer)
            .count();
        let inner = c
            .phantom
            .layers
            .iter()
            .filter(|l| **l == Layer::Inner)
            .count();
        let inner_left = count(Layer::Inner, true) as f64 / inner as f64;
        let outer_lost = count(Layer::Outer, false) as f64 / outer as f64;
        println!(
            "{rule:?}: inner left {:.4} %, outer lost {:.4} %",
            100.0 * inner_left,
            100.0 * outer_lost
        );
        assert!(
            inner_left <= max_inner_left,
            "{rule:?}: inner left {inner_left}"
        );
        assert!(
            outer_lost <= max_outer_lost,
            "{rule:?}: outer lost {outer_lost}"
        );
    }
}

#[test]
fn the_scan_cannot_lock_onto_the_inner_table() {
    // Start 4 mm deep along the defect axis: closer to the inner table (6 mm down) than to the outer.
    let c = case();
    let axis = c.phantom.defect_centre.coords.normalize();
    let deep: Rigid<Ct, Ct> = Rigid::from_parts(Rotation3::identity(), -4.0 * axis);
    let r = register(
        &c.ct,
        &c.scan,
        deep * c.truth,
        OuterTableRule::Visibility,
        &IcpParams::default(),
    )
    .unwrap();
    let (deg, mm) = r
        .icp
        .transform
        .difference(&converges_from(3.0, 3.0, 1..=1)[0]);
    assert!(
        deg < 5e-4 && mm < 1e-3,
        "{deg} deg {mm} mm from the outer-table pose"
    );
}

#[test]
fn landmarks_then_icp() {
    // Three landmarks picked with 1.5 mm error, as a surgeon would with a pointer.
    let c = case();
    let edge = c.phantom.outer_contour_points();
    let ct_points = [c.phantom.defect_centre, edge[0], edge[edge.len() / 3]];
    let errors = [
        Vector3::new(1.5, 0.0, 0.0),
        Vector3::new(0.0, -1.5, 0.0),
        Vector3::new(0.0, 0.0, 1.5),
    ];
    let scan_points: Vec<Point3<f64>> = ct_points
        .iter()
        .zip(errors)
        .map(|(p, e)| c.truth.inverse().apply(p) + e)
        .collect();
    let init = fit_rigid::<Scan, Ct>(&scan_points, &ct_points).unwrap();
    assert!(init.fre_rms_mm > 0.5);
    let r = register(
        &c.ct,
        &c.scan,
        init.transform,
        OuterTableRule::Visibility,
        &IcpParams::default(),
    )
    .unwrap();
    assert!(contour_error(c, &r.icp.transform) < 0.05);
}

#[test]
fn a_scan_of_another_skull_is_refused() {
    // The same scan against a phantom of another seed: other bumps, other defect.
    let c = case();
    let other = Phantom::generate(&PhantomParams {
        seed: 2,
        edge_mm: 1.0,
        ..Default::default()
    });
    let ct = TriMesh::new(other.vertices, other.faces);
    match register(
        &ct,
        &c.scan,
        c.truth,
        OuterTableRule::Visibility,
        &IcpParams::default(),
    ) {
        Err(RegistrationError::Icp(e)) => println!("refused: {e}"),
        Err(e) => panic!("unexpected error {e}"),
        Ok(r) => panic!(
            "a pose was returned: rms {} mm, overlap {}",
            r.icp.rms_mm, r.icp.overlap
        ),
    }
}

/// The phantom's scan registered with `params` from 3 degrees and 3 mm off (start seed 1).
fn from_3_deg_3_mm(params: &IcpParams) -> Result<Registration, RegistrationError> {
    let c = case();
    register(
        &c.ct,
        &c.scan,
        start(c, 3.0, 3.0, 1),
        OuterTableRule::Visibility,
        params,
    )
}

#[test]
fn the_iteration_cap_is_an_error_with_the_last_step() {
    let params = IcpParams {
        max_iterations: 2,
        ..Default::default()
    };
    match from_3_deg_3_mm(&params) {
        Err(RegistrationError::Icp(
            e @ IcpError::NotConverged {
                iterations: 2,
                last_rotation_step_deg,
                creeping: false,
                ..
            },
        )) => {
            assert!(last_rotation_step_deg > 0.0);
            assert!(e.to_string().contains("too far off"), "{e}");
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn regression_a_pose_stopped_one_step_short_of_converging_was_called_too_far_off() {
    // The cap one iteration before the run converges: the pose is within the tolerances' basin
    // and still creeping, which the error must say instead of blaming the initial pose.
    let converged = from_3_deg_3_mm(&IcpParams::default()).unwrap_or_else(|e| panic!("{e}"));
    let params = IcpParams {
        max_iterations: converged.icp.iterations - 1,
        ..Default::default()
    };
    match from_3_deg_3_mm(&params) {
        Err(RegistrationError::Icp(e @ IcpError::NotConverged { creeping: true, .. })) => {
            let message = e.to_string();
            assert!(message.contains("creeping"), "{message}");
            assert!(!message.contains("too far off"), "{message}");
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_featureless_sphere_is_ill_conditioned() {
    // A sphere turns onto itself: rotation is undetermined, and the registration must say so.
    let sphere = |r: f64, rings: usize| {
        let mut v = Vec::new();
        let mut f = Vec::new();
        let segments = 2 * rings;
        for i in 0..=rings {
            for j in 0..segments {
                let (th, ph) = (
                    std::f64::consts::PI * i as f64 / rings as f64,
                    std::f64::consts::TAU * j as f64 / segments as f64,
                );
                v.push(Point3::new(
                    r * th.sin() * ph.cos(),
                    r * th.sin() * ph.sin(),
                    r * th.cos(),
                ));
            }
        }
        let idx = |i: usize, j: usize| (i * segments + j % segments) as u32;
        for i in 0..rings {
            for j in 0..segments {
                f.push([idx(i, j), idx(i + 1, j), idx(i + 1, j + 1)]);
                f.push([idx(i, j), idx(i + 1, j + 1), idx(i, j + 1)]);
            }
        }
        TriMesh::new(v, f)
    };
    let ct = sphere(80.0, 200);
    // A noisy cap (0.05 mm, deterministic), as a scanner would see it.
    let cap = TriMesh::new(
        sphere(80.0, 120)
            .vertices
            .into_iter()
            .filter(|p| p.z > 50.0)
            .enumerate()
            .map(|(i, p)| {
                p * (1.0 + 0.05 / 80.0 * ((i as f64 * 12.9898).sin() * 43758.5453).fract())
            })
            .collect(),
        Vec::new(),
    );
    let normals: Vec<Vector3<f64>> = cap.vertices.iter().map(|p| p.coords.normalize()).collect();
    let target = IcpTarget::new(ct).unwrap();
    let small: Rigid<Scan, Ct> = Rigid::from_parts(
        Rotation3::from_axis_angle(&Vector3::x_axis(), 0.01),
        Vector3::zeros(),
    );
    let result = kerf_host::registration::icp::register(
        &cap.vertices,
        &normals,
        &target,
        small,
        &IcpParams::default(),
    );
    match result {
        Err(IcpError::IllConditioned { .. }) => {}
        Err(e) => panic!("{e}"),
        Ok(r) => panic!(
            "a pose was returned (uncertainty {:.3e} mm)",
            r.uncertainty_mm
        ),
    }
}

/// Regression (the six-specimen comparison's specimen 4): without damping, the ICP diverges from
/// 2 deg / 2 mm starts on the open-defect scan of a peanut-shaped defect (three of five starts),
/// its first steps pulled off by the dura and wall, which the intact CT does not have.
#[test]
fn regression_icp_diverged_from_close_starts_on_a_scan_with_a_large_open_defect() {
    use kerf_sim::phantom::DefectShape;
    use kerf_sim::specimen::Specimen;
    let case = Specimen::new(14, DefectShape::Peanut, 1.0, 0.5);
    let ct = TriMesh::new(case.intact.vertices.clone(), case.intact.faces.clone());
    let scan = TriMesh::new(case.scan.vertices.clone(), case.scan.faces.clone());
    let truth = Rigid::<Scan, Ct>::from_isometry(case.scan_to_ct());
    for s in [0u64, 1, 2, 3, 20] {
        let start = Rigid::from_isometry(kerf_sim::initial_pose::after_landmarks(
            truth.isometry(),
            &case.defective.defect_centre,
            s,
        ));
        let r = register(
            &ct,
            &scan,
            start,
            OuterTableRule::Visibility,
            &IcpParams::default(),
        )
        .unwrap_or_else(|e| panic!("start {s}: {e}"));
        let worst = ct
            .vertices
            .iter()
            .filter(|p| (*p - case.defective.defect_centre).norm() < 40.0)
            .map(|p| (r.icp.transform.apply(&truth.inverse().apply(p)) - p).norm())
            .fold(0.0, f64::max);
        assert!(worst < 0.05, "start {s}: {worst} mm at the defect");
    }
}

/// Regression: the ICP's parallel sums followed the threads' work split, so the same inputs gave
/// poses differing in the last bits, enough to move threshold decisions downstream (a contour
/// point, a gap statistic) between runs.
#[test]
fn regression_registration_was_not_bitwise_repeatable() {
    let c = case();
    let run = || {
        register(
            &c.ct,
            &c.scan,
            start(c, 3.0, 3.0, 4),
            OuterTableRule::Visibility,
            &IcpParams::default(),
        )
        .unwrap_or_else(|e| panic!("{e}"))
        .icp
        .transform
        .matrix()
    };
    let first = run();
    for _ in 0..3 {
        assert_eq!(run(), first, "the same inputs gave another pose");
    }
}
