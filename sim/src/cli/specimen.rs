//! `kerf-sim specimen`: a planning case on disk, from a phantom or from a real CT (SkullFix).

use std::path::{Path, PathBuf};

use nalgebra::{Point3, Vector3};
use parry3d_f64::query::{Ray, RayCast};
use parry3d_f64::shape::TriMesh as ParryMesh;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::Serialize;

use kerf_sim::error_model::ErrorModel;
use kerf_sim::files::{matrix, points, write_json, write_ply};
use kerf_sim::fixture::{Fixture, Touch, across};
use kerf_sim::phantom::{DefectShape, Layer};
use kerf_sim::real_case::{RealCase, RealCaseParams};
use kerf_sim::specimen::Specimen;

/// Landmark picking error, mm (Gaussian per coordinate).
const LANDMARK_SIGMA_MM: f64 = 0.5;

#[derive(Serialize)]
struct Truth {
    format: &'static str,
    seed: u64,
    /// The defect outline's name, or `skullfix-NNN` for a real case.
    shape: String,
    units: &'static str,
    /// CT -> scan, row-major 4x4: `p_scan = M p_ct`.
    ct_to_scan: [[f64; 4]; 4],
    defect_centre: [f64; 3],
    /// Away from the head at the defect (the implant's top faces this way).
    outward: [f64; 3],
    /// Points along the defect edge at the top of the wall (outer table), CT frame; in order for
    /// a phantom, in no particular order for a real case.
    outer_edge: Vec<[f64; 3]>,
    /// Points along the defect edge at the bottom of the wall (inner table).
    inner_edge: Vec<[f64; 3]>,
    /// The phantom's bone thickness; none for a real case.
    bone_thickness_mm: Option<f64>,
}

#[derive(Serialize)]
struct Pair {
    name: String,
    scan: [f64; 3],
    ct: [f64; 3],
}

#[derive(Serialize)]
struct Landmarks {
    pairs: Vec<Pair>,
}

/// The implant's true pose on the fixture (what `kerf-sim cut --implant-pose` reads).
#[derive(Serialize)]
struct ImplantPose {
    /// Implant (CT) frame -> robot base, row-major 4x4.
    implant_to_base: [[f64; 4]; 4],
}

/// The fiducial touches (what `kerf plan --calibration` reads).
#[derive(Serialize)]
struct Touches {
    fiducials: Vec<Touch>,
}

/// The shape named on the command line.
pub fn shape(name: &str) -> Result<DefectShape, String> {
    DefectShape::ALL
        .into_iter()
        .find(|s| s.name() == name)
        .ok_or_else(|| {
            let names: Vec<&str> = DefectShape::ALL.iter().map(|s| s.name()).collect();
            format!("unknown shape {name:?}; one of {}", names.join(", "))
        })
}

/// A mesh's vertices and faces, borrowed.
type MeshRef<'a> = (&'a [Point3<f64>], &'a [[u32; 3]]);

/// The error of writing `path`.
fn failed(path: &Path) -> impl Fn(std::io::Error) -> String + '_ {
    move |e| format!("{}: {e}", path.display())
}

/// A planning case, whichever kind, as the files need it.
struct Case<'a> {
    ct: MeshRef<'a>,
    defective: MeshRef<'a>,
    implant: MeshRef<'a>,
    scan: MeshRef<'a>,
    truth: Truth,
    /// Where a landmark aimed at a point lands on the CT's outer table.
    on_ct: &'a dyn Fn(&Point3<f64>) -> Point3<f64>,
}

/// Writes the specimen of `seed` and `shape` into `out`.
pub fn run(seed: u64, shape: DefectShape, out: &Path) -> Result<Vec<PathBuf>, String> {
    let case = Specimen::new(seed, shape, 1.0, 0.5);
    let d = &case.defective;
    let inner: Vec<Point3<f64>> = d
        .inner_contour
        .iter()
        .map(|&i| d.vertices[i as usize])
        .collect();
    let outer_table: Vec<Point3<f64>> = case
        .intact
        .vertices
        .iter()
        .zip(&case.intact.layers)
        .filter(|(_, l)| **l == Layer::Outer)
        .map(|(p, _)| *p)
        .collect();
    // The intact skull's outer-table vertex nearest to the aim: a point on the bone.
    let on_ct = |aim: &Point3<f64>| {
        outer_table
            .iter()
            .copied()
            .min_by(|x, y| (x - aim).norm().total_cmp(&(y - aim).norm()))
            .unwrap_or(*aim)
    };
    let outward = d.defect_centre.coords.normalize();
    write(
        &Case {
            ct: (&case.intact.vertices, &case.intact.faces),
            defective: (&d.vertices, &d.faces),
            implant: (&case.implant.0, &case.implant.1),
            scan: (&case.scan.vertices, &case.scan.faces),
            truth: Truth {
                format: "kerf-specimen-1",
                seed,
                shape: shape.name().to_string(),
                units: "mm",
                ct_to_scan: matrix(&case.scan.ct_to_scan),
                defect_centre: [d.defect_centre.x, d.defect_centre.y, d.defect_centre.z],
                outward: [outward.x, outward.y, outward.z],
                outer_edge: points(&d.outer_contour_points()),
                inner_edge: points(&inner),
                bone_thickness_mm: Some(d.params.thickness_mm),
            },
            on_ct: &on_ct,
        },
        Some(out),
        out,
    )
}

/// Writes SkullFix case `name` (e.g. `000`) from the files in `dir` into `out`, scanned with
/// `seed` (see [`RealCase`]).
pub fn run_skullfix(dir: &Path, name: &str, seed: u64, out: &Path) -> Result<Vec<PathBuf>, String> {
    let case = RealCase::skullfix(
        dir,
        name,
        &RealCaseParams {
            seed,
            ..Default::default()
        },
    )?;
    write_skullfix(&case, name, seed, Some(out), out)
}

/// Writes the real case `case` (SkullFix `name`, scanned with `seed`): its meshes into `models`
/// (none: already written, the study shares one case's meshes between its scans), its scan,
/// truth, landmarks and fixture files into `scan_dir`.
pub fn write_skullfix(
    case: &RealCase,
    name: &str,
    seed: u64,
    models: Option<&Path>,
    scan_dir: &Path,
) -> Result<Vec<PathBuf>, String> {
    let ct_mesh = ParryMesh::new(case.ct.vertices.clone(), case.ct.faces.clone())
        .map_err(|e| format!("the CT mesh: {e}"))?;
    let up = case.outward.into_inner();
    // The first bone a ray coming down toward the aim meets: the outer table.
    let on_ct = |aim: &Point3<f64>| {
        let ray = Ray::new(aim + 60.0 * up, -up);
        ct_mesh
            .cast_local_ray(&ray, 120.0, false)
            .map_or(*aim, |t| ray.point_at(t))
    };
    let start_points =
        |edge: &[[Point3<f64>; 2]]| -> Vec<Point3<f64>> { edge.iter().map(|[a, _]| *a).collect() };
    write(
        &Case {
            ct: (&case.ct.vertices, &case.ct.faces),
            defective: (&case.defective.vertices, &case.defective.faces),
            implant: (&case.implant.vertices, &case.implant.faces),
            scan: (&case.scan.vertices, &case.scan.faces),
            truth: Truth {
                format: "kerf-specimen-1",
                seed,
                shape: format!("skullfix-{name}"),
                units: "mm",
                ct_to_scan: matrix(&case.scan.ct_to_scan),
                defect_centre: [case.centre.x, case.centre.y, case.centre.z],
                outward: [up.x, up.y, up.z],
                outer_edge: points(&start_points(&case.outer_edge)),
                inner_edge: points(&start_points(&case.inner_edge)),
                bone_thickness_mm: None,
            },
            on_ct: &on_ct,
        },
        models,
        scan_dir,
    )
}

/// Writes `case`'s CT, opened-skull and implant meshes into `models` (unless none), and its scan,
/// truth, landmarks and fixture files into `out`.
fn write(case: &Case<'_>, models: Option<&Path>, out: &Path) -> Result<Vec<PathBuf>, String> {
    let mut written = Vec::new();
    for dir in models.iter().copied().chain([out]) {
        std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    }
    let mut meshes: Vec<(&Path, &str, MeshRef)> = vec![(out, "scan.ply", case.scan)];
    if let Some(models) = models {
        meshes.extend([
            (models, "ct.ply", case.ct),
            (models, "defective.ply", case.defective),
            (models, "implant.ply", case.implant),
        ]);
    }
    for (dir, name, (vertices, faces)) in meshes {
        let path = dir.join(name);
        write_ply(&path, vertices, faces).map_err(failed(&path))?;
        written.push(path);
    }
    let path = out.join("truth.json");
    write_json(&path, &case.truth).map_err(failed(&path))?;
    written.push(path);
    // Four landmarks on the intact bone around the defect, picked with 0.5 mm error in each.
    let mut rng = ChaCha8Rng::seed_from_u64(case.truth.seed ^ 0x6c61_6e64);
    let noise = Normal::new(0.0, LANDMARK_SIGMA_MM).map_err(|e| e.to_string())?;
    let centre = Point3::from(case.truth.defect_centre);
    let a = Vector3::from(case.truth.outward).normalize();
    let (u, v) = across(&a);
    let mut jitter = || {
        Vector3::new(
            noise.sample(&mut rng),
            noise.sample(&mut rng),
            noise.sample(&mut rng),
        )
    };
    let ct_to_scan = nalgebra::Matrix4::from_fn(|r, c| case.truth.ct_to_scan[r][c]);
    let pairs = (0..4)
        .map(|k| {
            let phi = std::f64::consts::FRAC_PI_2 * k as f64 + 0.3;
            let on_ct = (case.on_ct)(&(centre + 45.0 * (phi.cos() * u + phi.sin() * v)));
            let ct = on_ct + jitter();
            let scan = ct_to_scan.transform_point(&on_ct) + jitter();
            Pair {
                name: format!("L{}", k + 1),
                scan: [scan.x, scan.y, scan.z],
                ct: [ct.x, ct.y, ct.z],
            }
        })
        .collect();
    let path = out.join("landmarks.json");
    write_json(&path, &Landmarks { pairs }).map_err(failed(&path))?;
    written.push(path);
    // The implant on the cell's fixture: its true pose, and its fiducials as the tool touched them.
    let fixture = Fixture::hold(&centre, &a, &ErrorModel::default(), &mut rng);
    let path = out.join("implant_pose.json");
    write_json(
        &path,
        &ImplantPose {
            implant_to_base: matrix(&fixture.implant_to_base),
        },
    )
    .map_err(failed(&path))?;
    written.push(path);
    let path = out.join("touches.json");
    write_json(
        &path,
        &Touches {
            fiducials: fixture.touches,
        },
    )
    .map_err(failed(&path))?;
    written.push(path);
    Ok(written)
}
