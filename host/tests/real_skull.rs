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

/// The implant's outer rim, the true defect edge, as segments: the boundary edges of the implant
/// faces that lie on the complete skull's outer table (within 1 mm of it, normals within 45
/// degrees of its own) that touch the defect wall (within 1 mm of the defective skull), their
/// ends put onto the outer table. Marching cubes rounds the voxel corner, so these sit about
/// 0.15 mm inside the sharp edge.
fn implant_rim(
    implant: &TriMesh,
    outer: &IcpTarget,
    defective: &IcpTarget,
) -> Vec<[Point3<f64>; 2]> {
    let on_outer: Vec<bool> = (0..implant.faces.len())
        .into_par_iter()
        .map(|f| {
            let [a, b, c] = implant.triangle(f);
            let centroid = Point3::from((a.coords + b.coords + c.coords) / 3.0);
            let n = implant.face_normal_scaled(f).normalize();
            outer
                .signed_distance(&centroid)
                .is_some_and(|(d, _)| d.abs() < 1.0)
                && outer
                    .normal_at(&centroid)
                    .is_some_and(|m| m.dot(&n) > 45f64.to_radians().cos())
        })
        .collect();
    let half_edges: std::collections::HashSet<(u32, u32)> = implant
        .faces
        .iter()
        .zip(&on_outer)
        .filter(|&(_, &o)| o)
        .flat_map(|(f, _)| (0..3).map(move |k| (f[k], f[(k + 1) % 3])))
        .collect();
    let on_table = |v: u32| {
        outer
            .signed_distance(&implant.vertices[v as usize])
            .map(|(_, p)| p)
    };
    half_edges
        .iter()
        .filter(|(a, b)| !half_edges.contains(&(*b, *a)))
        .filter(|(a, _)| {
            defective
                .signed_distance(&implant.vertices[*a as usize])
                .is_some_and(|(d, _)| d.abs() < 1.0)
        })
        .filter_map(|&(a, b)| Some([on_table(a)?, on_table(b)?]))
        .collect()
}

/// The rim segments moved to the implant's sharp edge, the corner of its voxel mask that the
/// blur and the meshing round: each end to where the implant's side, fitted across the rim (its
/// vertices 1 to 3 mm under the outer table, within 3 mm of the end and 0.5 mm of the plane
/// normal to the rim there, as a straight line of offset against depth), meets the table. Where
/// the side is not straight across (RMS over 0.1 mm) or the move would exceed 1 mm, the end stays.
/// The profile across the rim stays straight where the side curves along it (a burr hole).
fn sharp_rim(
    implant: &TriMesh,
    outer: &IcpTarget,
    rim: &[[Point3<f64>; 2]],
) -> Vec<[Point3<f64>; 2]> {
    let side: Vec<Point3<f64>> = implant
        .vertices
        .par_iter()
        .filter(|p| {
            outer
                .signed_distance(p)
                .is_some_and(|(d, _)| (-3.0..=-1.0).contains(&d))
        })
        .copied()
        .collect();
    let sharpen = |e: &Point3<f64>, along: &Vector3<f64>| -> Point3<f64> {
        let Some(n) = outer.normal_at(e) else {
            return *e;
        };
        let Some(t) = (along - along.dot(&n) * n).try_normalize(1e-9) else {
            return *e;
        };
        let m = n.cross(&t);
        // (offset across the rim, height above the table) of the side's vertices in the slab.
        let profile: Vec<(f64, f64)> = side
            .iter()
            .map(|p| p - e)
            .filter(|d| d.norm() < 3.0 && d.dot(&t).abs() <= 0.5)
            .map(|d| (d.dot(&m), d.dot(&n)))
            .collect();
        if profile.len() < 6 {
            return *e;
        }
        let k = profile.len() as f64;
        let (mu, mh) = profile
            .iter()
            .fold((0.0, 0.0), |(a, b), (u, h)| (a + u / k, b + h / k));
        let shh: f64 = profile.iter().map(|(_, h)| (h - mh).powi(2)).sum();
        let suh: f64 = profile.iter().map(|(u, h)| (u - mu) * (h - mh)).sum();
        if shh < 1e-9 {
            return *e;
        }
        let slope = suh / shh;
        let rms = (profile
            .iter()
            .map(|(u, h)| (u - mu - slope * (h - mh)).powi(2))
            .sum::<f64>()
            / k)
            .sqrt();
        let at_table = mu - slope * mh;
        if rms > 0.1 || at_table.abs() > 1.0 {
            return *e;
        }
        outer
            .signed_distance(&(e + at_table * m))
            .map_or(*e, |(_, p)| p)
    };
    rim.par_iter()
        .map(|[a, b]| {
            let along = b - a;
            [sharpen(a, &along), sharpen(b, &along)]
        })
        .collect()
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

/// The defective skull's and the implant's voxel masks meshed the same way on their native grid
/// (0.3 mm blur, level 0.5, as the shipped implant mesh was), cropped 35 mm around the implant.
/// The shipped defective-skull mesh was resampled to 1 mm first: at the two burr-hole caps its lip
/// overhangs the implant's rounded corner by up to a millimetre, so the two meshes disagree on
/// where the edge is; meshed alike they meet where the voxels meet.
fn native_masks() -> (TriMesh, TriMesh) {
    let read = |name: &str| {
        let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("../../shared/data/skulls")
            .join(name);
        kerf_sim::volume::Volume::read_nrrd(&path).unwrap_or_else(|e| panic!("{e}"))
    };
    let implant = read("skullfix_000_implant.nrrd");
    let defective = read("skullfix_000_defective_skull.nrrd");
    let implant_samples: Vec<Point3<f64>> = (0..implant.values.len())
        .filter(|&i| implant.values[i] > 0.0)
        .map(|i| {
            let [nx, ny, _] = implant.sizes;
            let ijk = Vector3::new(
                (i % nx) as f64,
                ((i / nx) % ny) as f64,
                (i / (nx * ny)) as f64,
            );
            implant.position(&ijk)
        })
        .collect();
    let mesh = |v: &kerf_sim::volume::Volume| {
        let s = v
            .crop_around(&implant_samples, 35.0)
            .map(|x| f32::from(x > 0.0))
            .blurred(0.3)
            .isosurface(0.5);
        keep_largest_components(&TriMesh::new(s.vertices, s.faces), 1)
    };
    (mesh(&defective), mesh(&implant))
}

#[test]
fn contour_on_the_real_skullfix_skull_with_a_synthetic_scan_matches_the_implant_rim() {
    // Single-stage surgery: the CT is the complete skull, the scan sees the opened skull (the
    // defective skull) and the dura at the bottom of the hole (the implant's inner surface).
    let ct = skull("skullfix_000_complete_skull_1mm.ply");
    let (defective, implant) = native_masks();
    let mask = select_outer_table(&ct, OuterTableRule::Visibility, &mut StageTimes::default())
        .unwrap_or_else(|e| panic!("{e}"));
    let outer = IcpTarget::new(ct.select_vertices(&mask).0).expect("outer table");
    let centre = Point3::from(
        implant
            .vertices
            .iter()
            .map(|p| p.coords)
            .sum::<Vector3<f64>>()
            / implant.vertices.len() as f64,
    );
    let normals = ct.vertex_normals();
    let view = Unit::new_normalize(
        (0..ct.vertices.len())
            .filter(|&i| mask[i] && (ct.vertices[i] - centre).norm() < 25.0)
            .map(|i| normals[i])
            .sum::<Vector3<f64>>(),
    );
    // The opened skull as the scanner sees it: the defective skull, and the dura, the implant's
    // bottom (its faces away from the scanner and off the wall), turned to face up.
    let wall = IcpTarget::new(defective.clone()).expect("defective skull");
    let mut surface = kerf_sim::scanner::Surface {
        vertices: defective.vertices.clone(),
        faces: defective.faces.clone(),
    };
    let base = surface.vertices.len() as u32;
    surface.vertices.extend(implant.vertices.iter().copied());
    for f in 0..implant.faces.len() {
        let [a, b, c] = implant.triangle(f);
        let centroid = Point3::from((a.coords + b.coords + c.coords) / 3.0);
        if implant.face_normal_scaled(f).normalize().dot(&view) < -0.3
            && wall
                .signed_distance(&centroid)
                .is_some_and(|(d, _)| d.abs() > 1.0)
        {
            let [a, b, c] = implant.faces[f];
            surface.faces.push([a + base, c + base, b + base]);
        }
    }
    let rounded_rim = implant_rim(&implant, &outer, &wall);
    let rim = sharp_rim(&implant, &outer, &rounded_rim);
    // Three scans, each with its own viewpoints, noise, outliers, holes and pose.
    for seed in 1..=3 {
        let s = kerf_sim::scanner::scan(
            &surface,
            &kerf_sim::scanner::Surface::default(),
            &centre,
            &view,
            &kerf_sim::scanner::ScannerParams {
                seed,
                patch_radius_mm: 75.0,
                hole_clearance_mm: 60.0,
                ..Default::default()
            },
        )
        .unwrap_or_else(|e| panic!("{e}"));
        let scan = TriMesh::new(s.vertices, s.faces);
        let truth = Rigid::<Scan, Ct>::from_isometry(s.ct_to_scan.inverse());
        let start = Rigid::from_isometry(kerf_sim::initial_pose::perturb(
            truth.isometry(),
            &centre,
            2.0,
            2.0,
            3,
        ));
        let reg = register(
            &ct,
            &scan,
            start,
            OuterTableRule::Visibility,
            &IcpParams::default(),
        )
        .unwrap_or_else(|e| panic!("{e}"));
        let in_ct = TriMesh::new(
            scan.vertices
                .iter()
                .map(|p| reg.icp.transform.apply(p))
                .collect(),
            scan.faces.clone(),
        );
        let (deg, mm) = reg.icp.transform.difference(&truth);
        assert!(
            deg < 0.05 && mm < 0.05,
            "scan {seed}: registration off by {deg} deg, {mm} mm"
        );
        let contour =
            extract(&in_ct, &outer, &ContourParams::default()).unwrap_or_else(|e| panic!("{e}"));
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
        let rounded_mean = contour
            .points
            .iter()
            .map(|p| distance_to_segments(p, &rounded_rim))
            .sum::<f64>()
            / d.len() as f64;
        // Coverage: every rim segment has the contour near it (no part of the edge missing).
        let uncovered = rim
            .iter()
            .map(|[a, b]| distance_to_closed_polyline(&nalgebra::center(a, b), &contour.points))
            .fold(0.0, f64::max);
        println!(
            "SkullFix 000, scan {seed}: {} vertices, contour {} points ({:.0} mm) against the implant's sharp rim ({} segments): mean {mean:.3} mm, median {median:.3} mm, {:.1} % within 0.5 mm, max {max:.3} mm, farthest rim point {uncovered:.3} mm (mean {rounded_mean:.3} mm against the rounded rim)",
            scan.vertices.len(),
            contour.points.len(),
            contour.length_mm,
            rim.len(),
            100.0 * within_half,
        );
        // Measured on scans 1-3: mean 0.059-0.062 mm, median 0.036-0.038, all within 0.5 mm,
        // max 0.39-0.50 mm (the targets: mean 0.15, max 0.5). The farthest rim point is
        // about 1.1 mm from the contour where the implant's top, meshed, leaves short doubled
        // pieces of rim beside the edge.
        assert!(mean <= 0.08, "scan {seed}: mean {mean} mm");
        assert!(median <= 0.05, "scan {seed}: median {median} mm");
        assert!(max <= 0.5, "scan {seed}: max {max} mm");
        assert!(
            uncovered <= 1.3,
            "scan {seed}: a rim point is {uncovered} mm from the contour"
        );
    }
}
