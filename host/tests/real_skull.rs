//! The outer table, registration and the defect contour on a real CT skull (SkullFix case 000,
//! `shared/data/skulls/`).
//!
//! Ground truth is computed here independently of the library, by exact ray casting against the
//! mesh (parry) in 64 directions spread over the sphere (not the library's normal cone, no voxels):
//! of the directions in a vertex's outer hemisphere, the fraction that escapes the skull. A vertex
//! is clearly outer table at 50 % or more, clearly not at 5 % or less (an inner-table vertex may
//! glimpse the outside through a foramen or the defect); vertices in between (deep concavities,
//! rims) are counted apart and left out of the rates.

use kerf_host::contour::{ContourParams, extract};
use kerf_host::frames::{Ct, Rigid, Scan};
use kerf_host::gap::distance_to_closed_polyline;
use kerf_host::mesh::TriMesh;
use kerf_host::mesh::hygiene::keep_largest_components;
use kerf_host::mesh::io::{LoadOptions, load};
use kerf_host::registration::icp::{IcpParams, IcpTarget};
use kerf_host::registration::{OuterTableRule, StageTimes, register, select_outer_table};
use kerf_sim::initial_pose::after_landmarks;
use kerf_sim::real_case::{RealCase, RealCaseParams};
use nalgebra::{Point3, Rotation3, Unit, Vector3};
use parry3d_f64::query::{Ray, RayCast};
use parry3d_f64::shape::TriMesh as ParryMesh;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;
use std::path::PathBuf;

fn skull(name: &str) -> TriMesh {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data/skulls")
        .join(name);
    let mesh = load(&path, LoadOptions::SURFACE_MM).unwrap_or_else(|e| panic!("{e}"));
    keep_largest_components(&mesh, 1)
}

fn parry(mesh: &TriMesh) -> ParryMesh {
    ParryMesh::new(mesh.vertices.clone(), mesh.faces.clone()).unwrap()
}

/// 64 directions spread evenly over the sphere (Fibonacci lattice).
fn directions() -> Vec<Vector3<f64>> {
    let n = 64;
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..n)
        .map(|i| {
            let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
            let r = (1.0 - z * z).sqrt();
            Vector3::new(
                r * (golden * i as f64).cos(),
                r * (golden * i as f64).sin(),
                z,
            )
        })
        .collect()
}

/// Fraction of the directions in `n`'s hemisphere along which a ray from just outside `q` escapes.
fn escape_fraction(
    mesh: &ParryMesh,
    q: &Point3<f64>,
    n: &Vector3<f64>,
    dirs: &[Vector3<f64>],
) -> f64 {
    let origin = q + 0.02 * n;
    let hemisphere: Vec<&Vector3<f64>> = dirs.iter().filter(|d| d.dot(n) > 0.0).collect();
    let open = hemisphere
        .iter()
        .filter(|d| !mesh.intersects_local_ray(&Ray::new(origin, ***d), 1e4))
        .count();
    open as f64 / hemisphere.len().max(1) as f64
}

#[test]
fn outer_table_on_the_real_skullfix_skull_against_exact_visibility() {
    let ct = skull("skullfix_000_complete_skull_1mm.ply");
    let normals = ct.vertex_normals();
    let exact = parry(&ct);
    let dirs = directions();
    // Every 8th vertex is checked against the exact rule.
    let fractions: Vec<(usize, f64)> = (0..ct.vertices.len())
        .into_par_iter()
        .step_by(8)
        .map(|v| {
            (
                v,
                escape_fraction(&exact, &ct.vertices[v], &normals[v], &dirs),
            )
        })
        .collect();
    let (sample, truth): (Vec<usize>, Vec<bool>) = fractions
        .iter()
        .filter(|(_, f)| *f >= 0.5 || *f <= 0.05)
        .map(|(v, f)| (*v, *f >= 0.5))
        .unzip();
    let outer = truth.iter().filter(|&&t| t).count();
    let inner = truth.len() - outer;
    println!(
        "SkullFix 000 complete skull: {} vertices, sampled {} ({outer} clearly outer, {inner} clearly not, {} in between)",
        ct.vertices.len(),
        fractions.len(),
        fractions.len() - truth.len()
    );
    let mut figures = Vec::new();
    for rule in [OuterTableRule::Visibility, OuterTableRule::Seed] {
        let mask = select_outer_table(&ct, rule, &mut StageTimes::default()).unwrap();
        let inner_left = sample
            .iter()
            .zip(&truth)
            .filter(|(v, t)| !**t && mask[**v])
            .count() as f64
            / inner as f64;
        let outer_lost = sample
            .iter()
            .zip(&truth)
            .filter(|(v, t)| **t && !mask[**v])
            .count() as f64
            / outer as f64;
        println!(
            "  {rule:?}: keeps {} vertices; inner-table left {:.2} %, outer-table lost {:.2} %",
            mask.iter().filter(|&&m| m).count(),
            100.0 * inner_left,
            100.0 * outer_lost
        );
        figures.push((inner_left, outer_lost));
    }
    let (vis, seed) = (figures[0], figures[1]);
    assert!(
        vis.0 < 0.005,
        "visibility leaves {:.2} % of the inner table",
        100.0 * vis.0
    );
    assert!(
        vis.1 < 0.06,
        "visibility loses {:.2} % of the outer table",
        100.0 * vis.1
    );
    assert!(
        vis.0 + vis.1 < seed.0 + seed.1,
        "visibility must beat the seed rule on the real skull"
    );
}

#[test]
fn registration_on_the_real_skullfix_skull_with_a_synthetic_scan() {
    let ct = skull("skullfix_000_defective_skull_1mm.ply");
    let implant = skull("skullfix_000_implant.ply");
    // The implant fills the defect exactly, so its centroid is the defect's centre.
    let centre = implant
        .vertices
        .iter()
        .map(|p| p.coords)
        .sum::<Vector3<f64>>()
        / implant.vertices.len() as f64;
    let exact = parry(&ct);
    let dirs = directions();
    let normals = ct.vertex_normals();
    // Scan: points sampled on clearly outer faces (exact visibility) within 60 mm of the defect,
    // 4 per face at fixed barycentric positions, with 0.05 mm Gaussian noise per coordinate and
    // face normals as the scanner would export them.
    let visible: Vec<bool> = ct
        .vertices
        .par_iter()
        .zip(normals.par_iter())
        .map(|(q, n)| {
            (q.coords - centre).norm() < 60.0 && escape_fraction(&exact, q, n, &dirs) >= 0.5
        })
        .collect();
    let bary = [
        [0.6, 0.2, 0.2],
        [0.2, 0.6, 0.2],
        [0.2, 0.2, 0.6],
        [1.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0],
    ];
    let mut rng = ChaCha8Rng::seed_from_u64(20);
    let gauss = Normal::new(0.0, 0.05).unwrap();
    let mut points = Vec::new();
    let mut point_normals = Vec::new();
    for (f, face) in ct.faces.iter().enumerate() {
        if !face.iter().all(|&v| visible[v as usize]) {
            continue;
        }
        let [a, b, c] = ct.triangle(f);
        let n = ct.face_normal_scaled(f).normalize();
        for w in &bary {
            let noise = Vector3::new(
                gauss.sample(&mut rng),
                gauss.sample(&mut rng),
                gauss.sample(&mut rng),
            );
            points.push(Point3::from(
                a.coords * w[0] + b.coords * w[1] + c.coords * w[2] + noise,
            ));
            point_normals.push(n);
        }
    }
    assert!(points.len() > 20_000, "scan has {} points", points.len());
    let truth: Rigid<Ct, Scan> = Rigid::from_parts(
        Rotation3::from_euler_angles(0.2, -0.1, 0.25),
        Vector3::new(12.0, -7.0, 20.0),
    );
    let scan = TriMesh {
        vertices: points.iter().map(|p| truth.apply(p)).collect(),
        faces: Vec::new(),
        normals: Some(
            point_normals
                .iter()
                .map(|n| truth.apply_vector(n))
                .collect(),
        ),
    };
    let truth = truth.inverse();
    let off: Rigid<Ct, Ct> = {
        let r = Rotation3::from_axis_angle(
            &Unit::new_normalize(Vector3::new(1.0, 2.0, -1.0)),
            3f64.to_radians(),
        );
        Rigid::from_parts(
            r,
            centre - r * centre + Vector3::new(2.0, -2.0, 1.0).normalize() * 3.0,
        )
    };
    let r = register(
        &ct,
        &scan,
        off * truth,
        OuterTableRule::Visibility,
        &IcpParams::default(),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let (deg, _) = r.icp.transform.difference(&truth);
    // Error over the defect region: CT vertices within 40 mm of the defect centre.
    let worst = ct
        .vertices
        .iter()
        .filter(|p| (p.coords - centre).norm() < 40.0)
        .map(|p| (r.icp.transform.apply(&truth.inverse().apply(p)) - p).norm())
        .fold(0.0, f64::max);
    println!(
        "SkullFix 000 defective skull, {} scan points: rotation error {deg:.4} deg, worst error within 40 mm of the defect {worst:.4} mm, rms {:.4} mm, {} iterations, {:.2} s",
        scan.vertices.len(),
        r.icp.rms_mm,
        r.icp.iterations,
        r.times.total_s()
    );
    assert!(deg < 0.05, "rotation error {deg} deg");
    assert!(worst < 0.05, "error at the defect {worst} mm");
}

/// Distance from `p` to the nearest of `segments`.
fn distance_to_segments(p: &Point3<f64>, segments: &[[Point3<f64>; 2]]) -> f64 {
    segments
        .iter()
        .map(|[a, b]| {
            let ab = b - a;
            let t = ((p - a).dot(&ab) / ab.norm_squared().max(1e-18)).clamp(0.0, 1.0);
            (p - (a + t * ab)).norm()
        })
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn contour_on_the_real_skullfix_skull_with_a_synthetic_scan_matches_the_implant_rim() {
    // Single-stage surgery: the CT is the complete skull, the scan sees the opened skull and the
    // dura at the bottom of the hole; the truth is the implant's rim on the outer table
    // (`kerf_sim::real_case`: every surface meshed from the case's voxel masks alike).
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/skulls");
    let case = RealCase::skullfix(&dir, "000", &RealCaseParams::default())
        .unwrap_or_else(|e| panic!("{e}"));
    // The CT as shipped (the 1 mm mesh made from the same mask); `kerf-sim study` measures the
    // contour on the simulator's own mesh of the mask, for every case.
    let ct = skull("skullfix_000_complete_skull_1mm.ply");
    let mask = select_outer_table(&ct, OuterTableRule::Visibility, &mut StageTimes::default())
        .unwrap_or_else(|e| panic!("{e}"));
    let outer = IcpTarget::new(ct.select_vertices(&mask).0).expect("outer table");
    // The true rim put onto the CT model's outer table, where the contour lies: the error measured
    // is across the edge, not the 1 mm CT mesh's height off the bone (about 0.07 mm either way).
    let on_table = |p: &Point3<f64>| outer.signed_distance(p).map_or(*p, |(_, q)| q);
    let rim: Vec<[Point3<f64>; 2]> = case
        .outer_edge
        .iter()
        .map(|[a, b]| [on_table(a), on_table(b)])
        .collect();
    // Three scans, each with its own viewpoints, noise, outliers, holes and pose.
    for seed in 1..=3 {
        let (s, _) = case.rescan(seed).unwrap_or_else(|e| panic!("{e}"));
        let scan = TriMesh::new(s.vertices, s.faces);
        let truth = Rigid::<Scan, Ct>::from_isometry(s.ct_to_scan.inverse());
        let start = Rigid::from_isometry(after_landmarks(truth.isometry(), &case.centre, 3));
        let reg = register(
            &ct,
            &scan,
            start,
            OuterTableRule::Visibility,
            &IcpParams::default(),
        )
        .unwrap_or_else(|e| panic!("{e}"));
        let in_ct = scan.moved(|p| reg.icp.transform.apply(p));
        let (deg, mm) = reg.icp.transform.difference(&truth);
        assert!(
            deg < 0.05 && mm < 0.05,
            "scan {seed}: registration off by {deg} deg, {mm} mm"
        );
        let contour = extract(
            &in_ct,
            &outer,
            &outer.signed_distances(&in_ct.vertices),
            &ContourParams::default(),
        )
        .unwrap_or_else(|e| panic!("{e}"));
        let d: Vec<f64> = contour
            .points
            .iter()
            .map(|p| distance_to_segments(p, &rim))
            .collect();
        let mean = d.iter().sum::<f64>() / d.len() as f64;
        let mut sorted = d.clone();
        sorted.sort_by(f64::total_cmp);
        let median = sorted[sorted.len() / 2];
        let max = sorted[sorted.len() - 1];
        let within_half = d.iter().filter(|&&e| e <= 0.5).count() as f64 / d.len() as f64;
        // Coverage: every rim segment has the contour near it (no part of the edge missing).
        let uncovered = rim
            .iter()
            .map(|[a, b]| distance_to_closed_polyline(&nalgebra::center(a, b), &contour.points))
            .fold(0.0, f64::max);
        println!(
            "SkullFix 000, scan {seed}: {} vertices, contour {} points ({:.0} mm) against the implant's sharp rim ({} segments): mean {mean:.3} mm, median {median:.3} mm, {:.1} % within 0.5 mm, max {max:.3} mm, farthest rim point {uncovered:.3} mm",
            scan.vertices.len(),
            contour.points.len(),
            contour.length_mm,
            rim.len(),
            100.0 * within_half,
        );
        // The targets (mean 0.15 mm, max 0.5 mm); measured on scans 1-3: see the contour
        // table in `docs/planning.md`.
        assert!(mean <= 0.07, "scan {seed}: mean {mean} mm");
        assert!(median <= 0.05, "scan {seed}: median {median} mm");
        assert!(
            within_half >= 0.99,
            "scan {seed}: only {within_half} within 0.5 mm"
        );
        assert!(max <= 0.5, "scan {seed}: max {max} mm");
        assert!(
            uncovered <= 0.5,
            "scan {seed}: a rim point is {uncovered} mm from the contour"
        );
    }
}
