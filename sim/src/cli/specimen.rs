//! `kerf-sim specimen`: a phantom planning case on disk.

use std::path::{Path, PathBuf};

use nalgebra::{Point3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::Serialize;

use kerf_sim::files::{matrix, points, write_json, write_ply};
use kerf_sim::phantom::{DefectShape, Layer};
use kerf_sim::specimen::Specimen;

/// Landmark picking error, mm (Gaussian per coordinate).
const LANDMARK_SIGMA_MM: f64 = 0.5;

#[derive(Serialize)]
struct Truth {
    format: &'static str,
    seed: u64,
    shape: &'static str,
    units: &'static str,
    /// CT -> scan, row-major 4x4: `p_scan = M p_ct`.
    ct_to_scan: [[f64; 4]; 4],
    defect_centre: [f64; 3],
    /// The defect edge at the top of the wall (outer table), CT frame, in order.
    outer_edge: Vec<[f64; 3]>,
    /// The defect edge at the bottom of the wall (inner table).
    inner_edge: Vec<[f64; 3]>,
    bone_thickness_mm: f64,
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

/// Writes the specimen of `seed` and `shape` into `out`.
pub fn run(seed: u64, shape: DefectShape, out: &Path) -> Result<Vec<PathBuf>, String> {
    std::fs::create_dir_all(out).map_err(|e| format!("{}: {e}", out.display()))?;
    let case = Specimen::new(seed, shape, 1.0, 0.5);
    let d = &case.defective;
    let meshes: [(&str, MeshRef); 4] = [
        ("ct.ply", (&case.intact.vertices, &case.intact.faces)),
        ("defective.ply", (&d.vertices, &d.faces)),
        ("implant.ply", (&case.implant.0, &case.implant.1)),
        ("scan.ply", (&case.scan.vertices, &case.scan.faces)),
    ];
    let mut written = Vec::new();
    for (name, (vertices, faces)) in meshes {
        let path = out.join(name);
        write_ply(&path, vertices, faces).map_err(failed(&path))?;
        written.push(path);
    }
    let inner: Vec<Point3<f64>> = d
        .inner_contour
        .iter()
        .map(|&i| d.vertices[i as usize])
        .collect();
    let truth = Truth {
        format: "kerf-specimen-1",
        seed,
        shape: shape.name(),
        units: "mm",
        ct_to_scan: matrix(&case.scan.ct_to_scan),
        defect_centre: [d.defect_centre.x, d.defect_centre.y, d.defect_centre.z],
        outer_edge: points(&d.outer_contour_points()),
        inner_edge: points(&inner),
        bone_thickness_mm: d.params.thickness_mm,
    };
    let path = out.join("truth.json");
    write_json(&path, &truth).map_err(failed(&path))?;
    written.push(path);
    // Four landmarks on the intact bone around the defect, picked with 0.5 mm error in each.
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x6c61_6e64);
    let noise = Normal::new(0.0, LANDMARK_SIGMA_MM).map_err(|e| e.to_string())?;
    let a = d.defect_centre.coords.normalize();
    let u = a.cross(&Vector3::z()).normalize();
    let v = a.cross(&u);
    let mut jitter = || {
        Vector3::new(
            noise.sample(&mut rng),
            noise.sample(&mut rng),
            noise.sample(&mut rng),
        )
    };
    let pairs = (0..4)
        .map(|k| {
            let phi = std::f64::consts::FRAC_PI_2 * k as f64 + 0.3;
            let aim = d.defect_centre + 45.0 * (phi.cos() * u + phi.sin() * v);
            // The intact skull's outer-table vertex nearest to the aim: a point on the bone.
            let on_ct = case
                .intact
                .vertices
                .iter()
                .zip(&case.intact.layers)
                .filter(|(_, l)| **l == Layer::Outer)
                .map(|(p, _)| *p)
                .min_by(|x, y| (x - aim).norm().total_cmp(&(y - aim).norm()))
                .unwrap_or(aim);
            let ct = on_ct + jitter();
            let scan = case.scan.ct_to_scan * on_ct + jitter();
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
    Ok(written)
}
