//! The handheld scanner on any triangle mesh: what a structured-light scanner held above the
//! defect sees from a handful of viewpoints, resampled to its point spacing, with Gaussian noise,
//! sparse outliers, holes and a random pose, as one triangulated export.
//!
//! Model: the surface is first subdivided (each triangle into four, until the mean edge is at
//! most the spacing); a vertex is seen when, from at least one viewpoint, it faces the scanner at less
//! than the grazing limit and the segment to the viewpoint, past its first half millimetre, meets
//! no triangle of the scene (exact ray casts on the scene mesh, parry). Viewpoints sit at the stand-off distance on a cone
//! about the viewing direction. Holes are discs of the surface the scanner missed (specular or
//! wet patches); outliers are vertices thrown off the surface along a random direction.

use std::collections::HashMap;

use nalgebra::{Isometry3, Point3, Rotation3, Unit, Vector3};
use parry3d_f64::query::{Ray, RayCast};
use parry3d_f64::shape::TriMesh as ParryMesh;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::f64::consts::TAU;

/// Length of a line of sight near its own vertex that is not tested for occlusion, mm.
const SELF_CLEARANCE_MM: f64 = 0.5;

/// A triangle surface: vertices (mm) and outward-wound faces.
#[derive(Debug, Clone, Default)]
pub struct Surface {
    /// Vertices, mm.
    pub vertices: Vec<Point3<f64>>,
    /// Triangles, wound so that their normals point toward where a scanner can stand.
    pub faces: Vec<[u32; 3]>,
}

/// How the scan is taken.
#[derive(Debug, Clone, PartialEq)]
pub struct ScannerParams {
    /// Seed of the viewpoints' roll, the holes, the noise, the outliers and the pose.
    pub seed: u64,
    /// Number of viewpoints: one on the viewing direction, the rest on a cone about it.
    pub viewpoints: usize,
    /// Half-angle of the cone of viewpoints, degrees.
    pub cone_deg: f64,
    /// Distance from the aim point to each viewpoint, mm.
    pub standoff_mm: f64,
    /// Largest angle between a surface normal and the line of sight, degrees.
    pub grazing_deg: f64,
    /// Only the surface within this distance of the aim point is scanned, mm.
    pub patch_radius_mm: f64,
    /// Point spacing of the export (largest mean edge after subdivision), mm.
    pub spacing_mm: f64,
    /// Gaussian noise per coordinate, mm.
    pub noise_mm: f64,
    /// Fraction of vertices thrown off the surface.
    pub outlier_fraction: f64,
    /// How far outliers are thrown, mm (range).
    pub outlier_mm: [f64; 2],
    /// Number of holes.
    pub holes: usize,
    /// Hole radius, mm (range).
    pub hole_radius_mm: [f64; 2],
    /// Holes keep at least this distance from the aim point, mm (so they can be kept off the
    /// defect itself).
    pub hole_clearance_mm: f64,
    /// True pose rotation drawn in [max/2, max], degrees.
    pub max_rotation_deg: f64,
    /// True pose translation drawn in [max/2, max], mm.
    pub max_translation_mm: f64,
}

impl Default for ScannerParams {
    fn default() -> Self {
        Self {
            seed: 7,
            viewpoints: 5,
            cone_deg: 25.0,
            standoff_mm: 250.0,
            grazing_deg: 80.0,
            patch_radius_mm: 60.0,
            spacing_mm: 0.5,
            noise_mm: 0.05,
            outlier_fraction: 0.0005,
            outlier_mm: [1.0, 4.0],
            holes: 3,
            hole_radius_mm: [1.5, 3.0],
            hole_clearance_mm: 45.0,
            max_rotation_deg: 15.0,
            max_translation_mm: 20.0,
        }
    }
}

/// A simulated scan in the scan frame.
#[derive(Debug, Clone)]
pub struct Scan {
    /// Points, mm, scan frame.
    pub vertices: Vec<Point3<f64>>,
    /// Triangles, oriented toward the scanner (outward).
    pub faces: Vec<[u32; 3]>,
    /// The true transform from the scanned object's frame to the scan: `p_scan = ct_to_scan * p`.
    pub ct_to_scan: Isometry3<f64>,
}

/// Why a surface cannot be scanned.
#[derive(Debug, Clone, PartialEq)]
pub enum ScannerError {
    /// The scene's triangles do not form a mesh parry accepts (empty, or bad indices).
    BadScene(String),
    /// Nothing within the patch is visible from the viewpoints.
    NothingSeen,
}

impl std::fmt::Display for ScannerError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ScannerError::BadScene(why) => write!(f, "the scene is not a triangle mesh: {why}"),
            ScannerError::NothingSeen => f.write_str(
                "no surface within the patch is visible from the viewpoints; aim the scanner at the surface",
            ),
        }
    }
}

impl std::error::Error for ScannerError {}

/// Scans `surface` aimed at `aim` from along `view` (pointing from the surface to the scanner).
/// `occluders` are further triangles that hide the surface but are not exported.
pub fn scan(
    surface: &Surface,
    occluders: &Surface,
    aim: &Point3<f64>,
    view: &Unit<Vector3<f64>>,
    params: &ScannerParams,
) -> Result<Scan, ScannerError> {
    let mut rng = ChaCha8Rng::seed_from_u64(params.seed);
    let scene = scene_mesh(surface, occluders)?;
    let near = |p: &Point3<f64>| (p - aim).norm() <= params.patch_radius_mm;
    let patch = subdivide(
        &crop(surface, |p| {
            (p - aim).norm() <= params.patch_radius_mm + 2.0
        }),
        params.spacing_mm,
    );
    let normals = vertex_normals(&patch);
    let viewpoints = viewpoints(aim, view, params, &mut rng);
    let cos_grazing = params.grazing_deg.to_radians().cos();
    let mut keep: Vec<bool> = patch
        .vertices
        .iter()
        .zip(&normals)
        .map(|(p, n)| {
            near(p)
                && viewpoints.iter().any(|v| {
                    let to = v - p;
                    let dist = to.norm();
                    let dir = to / dist;
                    // The first half millimetre is skipped: a vertex normal is an average, and
                    // on a rough (marching-cubes) surface a ray grazing off it would hit the
                    // vertex's own neighbouring faces.
                    n.dot(&dir) > cos_grazing
                        && !scene.intersects_local_ray(
                            &Ray::new(p + SELF_CLEARANCE_MM * dir, dir),
                            dist - SELF_CLEARANCE_MM,
                        )
                })
        })
        .collect();
    // Holes: discs about random seen vertices away from the aim point.
    let candidates: Vec<usize> = (0..keep.len())
        .filter(|&i| keep[i] && (patch.vertices[i] - aim).norm() >= params.hole_clearance_mm)
        .collect();
    for _ in 0..params.holes {
        if candidates.is_empty() {
            break;
        }
        let centre = patch.vertices[candidates[rng.random_range(0..candidates.len())]];
        let [r0, r1] = params.hole_radius_mm;
        let radius = rng.random_range(r0..=r1.max(r0));
        for (k, p) in keep.iter_mut().zip(&patch.vertices) {
            if (p - centre).norm() < radius {
                *k = false;
            }
        }
    }
    if !keep.iter().any(|&k| k) {
        return Err(ScannerError::NothingSeen);
    }
    let mut scan = finish(
        patch.vertices.iter().map(|p| p.coords).collect(),
        patch.faces,
        &keep,
        params.noise_mm,
        params.max_rotation_deg,
        params.max_translation_mm,
        &mut rng,
    );
    let [o0, o1] = params.outlier_mm;
    for v in scan.vertices.iter_mut() {
        if rng.random_bool(params.outlier_fraction.clamp(0.0, 1.0)) {
            *v += random_unit(&mut rng) * rng.random_range(o0..=o1.max(o0));
        }
    }
    Ok(scan)
}

/// The scene the rays are cast against: the surface and the occluders in one mesh.
fn scene_mesh(surface: &Surface, occluders: &Surface) -> Result<ParryMesh, ScannerError> {
    let base = surface.vertices.len() as u32;
    let vertices = surface
        .vertices
        .iter()
        .chain(&occluders.vertices)
        .copied()
        .collect();
    let faces = surface
        .faces
        .iter()
        .copied()
        .chain(occluders.faces.iter().map(|f| f.map(|i| i + base)))
        .collect();
    ParryMesh::new(vertices, faces).map_err(|e| ScannerError::BadScene(e.to_string()))
}

/// The faces with a vertex accepted by `keep`, re-indexed.
fn crop(surface: &Surface, keep: impl Fn(&Point3<f64>) -> bool) -> Surface {
    let mut index = vec![u32::MAX; surface.vertices.len()];
    let mut out = Surface::default();
    for f in &surface.faces {
        if !f.iter().any(|&i| keep(&surface.vertices[i as usize])) {
            continue;
        }
        let g = f.map(|i| {
            if index[i as usize] == u32::MAX {
                index[i as usize] = out.vertices.len() as u32;
                out.vertices.push(surface.vertices[i as usize]);
            }
            index[i as usize]
        });
        out.faces.push(g);
    }
    out
}

/// Splits every triangle into four (edge midpoints shared, so no cracks) until the mean edge is
/// at most `spacing_mm`.
fn subdivide(surface: &Surface, spacing_mm: f64) -> Surface {
    let mut s = surface.clone();
    let mean_edge = |s: &Surface| {
        s.faces
            .iter()
            .map(|f| (s.vertices[f[0] as usize] - s.vertices[f[1] as usize]).norm())
            .sum::<f64>()
            / s.faces.len().max(1) as f64
    };
    while mean_edge(&s) > spacing_mm && s.faces.len() < 8_000_000 {
        let mut midpoint: HashMap<(u32, u32), u32> = HashMap::new();
        let mut faces = Vec::with_capacity(s.faces.len() * 4);
        for f in &s.faces {
            let mut mid = |a: u32, b: u32| {
                *midpoint.entry((a.min(b), a.max(b))).or_insert_with(|| {
                    s.vertices.push(nalgebra::center(
                        &s.vertices[a as usize],
                        &s.vertices[b as usize],
                    ));
                    s.vertices.len() as u32 - 1
                })
            };
            let (ab, bc, ca) = (mid(f[0], f[1]), mid(f[1], f[2]), mid(f[2], f[0]));
            faces.extend([[f[0], ab, ca], [ab, f[1], bc], [ca, bc, f[2]], [ab, bc, ca]]);
        }
        s.faces = faces;
    }
    s
}

/// Area-weighted vertex normals.
fn vertex_normals(s: &Surface) -> Vec<Vector3<f64>> {
    let mut n = vec![Vector3::zeros(); s.vertices.len()];
    for f in &s.faces {
        let [a, b, c] = f.map(|i| s.vertices[i as usize]);
        let fn_ = (b - a).cross(&(c - a));
        for &i in f {
            n[i as usize] += fn_;
        }
    }
    n.iter()
        .map(|v| v.try_normalize(1e-12).unwrap_or_else(Vector3::zeros))
        .collect()
}

/// One viewpoint on the viewing direction and the rest evenly around a cone about it.
fn viewpoints(
    aim: &Point3<f64>,
    view: &Unit<Vector3<f64>>,
    params: &ScannerParams,
    rng: &mut ChaCha8Rng,
) -> Vec<Point3<f64>> {
    let k = if view.z.abs() < 0.9 {
        Vector3::z()
    } else {
        Vector3::x()
    };
    let e1 = view.cross(&k).normalize();
    let e2 = view.cross(&e1);
    let roll = rng.random_range(0.0..TAU);
    let cone = params.cone_deg.to_radians();
    let around = params.viewpoints.saturating_sub(1).max(1) as f64;
    (0..params.viewpoints)
        .map(|i| {
            let dir = if i == 0 {
                view.into_inner()
            } else {
                let a = roll + TAU * i as f64 / around;
                cone.cos() * view.into_inner() + cone.sin() * (a.cos() * e1 + a.sin() * e2)
            };
            aim + params.standoff_mm * dir
        })
        .collect()
}

/// A uniformly random unit vector.
pub(crate) fn random_unit(rng: &mut ChaCha8Rng) -> Vector3<f64> {
    let n = Normal::new(0.0, 1.0).unwrap_or_else(|_| unreachable!("unit normal"));
    Vector3::new(n.sample(rng), n.sample(rng), n.sample(rng)).normalize()
}

/// Crops to `keep`, adds the noise, draws the true pose and maps into the scan frame.
pub(crate) fn finish(
    points: Vec<Vector3<f64>>,
    faces: Vec<[u32; 3]>,
    keep: &[bool],
    noise_mm: f64,
    max_rotation_deg: f64,
    max_translation_mm: f64,
    rng: &mut ChaCha8Rng,
) -> Scan {
    let noise = Normal::new(0.0, noise_mm.max(0.0)).unwrap_or_else(|_| unreachable!("sigma >= 0"));
    let mut index = vec![u32::MAX; points.len()];
    let mut kept = Vec::new();
    for (i, p) in points.iter().enumerate().filter(|(i, _)| keep[*i]) {
        index[i] = kept.len() as u32;
        let jitter = Vector3::new(noise.sample(rng), noise.sample(rng), noise.sample(rng));
        kept.push(p + jitter);
    }
    let faces: Vec<[u32; 3]> = faces
        .iter()
        .map(|f| f.map(|i| index[i as usize]))
        .filter(|f| f.iter().all(|&i| i != u32::MAX))
        .collect();
    let angle = rng.random_range(0.5..=1.0) * max_rotation_deg.to_radians();
    let rotation = Rotation3::from_axis_angle(&Unit::new_normalize(random_unit(rng)), angle);
    let translation = random_unit(rng) * rng.random_range(0.5..=1.0) * max_translation_mm;
    let ct_to_scan = Isometry3::from_parts(translation.into(), rotation.into());
    Scan {
        vertices: kept.iter().map(|p| ct_to_scan * Point3::from(*p)).collect(),
        faces,
        ct_to_scan,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A flat square of side `side` mm at z = 0 facing +z, with a cube-shaped box standing on it.
    fn plate(side: f64, n: usize) -> Surface {
        let mut s = Surface::default();
        for j in 0..=n {
            for i in 0..=n {
                s.vertices.push(Point3::new(
                    side * (i as f64 / n as f64 - 0.5),
                    side * (j as f64 / n as f64 - 0.5),
                    0.0,
                ));
            }
        }
        let w = n as u32 + 1;
        for j in 0..n as u32 {
            for i in 0..n as u32 {
                let a = j * w + i;
                s.faces.push([a, a + 1, a + w + 1]);
                s.faces.push([a, a + w + 1, a + w]);
            }
        }
        s
    }

    /// Scans a 200 mm plate of 10 mm cells, aimed at its centre from above, with no occluder.
    fn scan_plate(params: &ScannerParams) -> Scan {
        scan(
            &plate(200.0, 20),
            &Surface::default(),
            &Point3::origin(),
            &Vector3::z_axis(),
            params,
        )
        .unwrap()
    }

    fn still() -> ScannerParams {
        ScannerParams {
            noise_mm: 0.0,
            outlier_fraction: 0.0,
            holes: 0,
            max_rotation_deg: 0.0,
            max_translation_mm: 0.0,
            ..Default::default()
        }
    }

    #[test]
    fn a_plate_is_resampled_to_the_spacing_and_cropped_to_the_patch() {
        let s = scan_plate(&still());
        let edge = s
            .faces
            .iter()
            .map(|f| (s.vertices[f[0] as usize] - s.vertices[f[1] as usize]).norm())
            .fold(0.0, f64::max);
        assert!(edge <= 0.5 + 1e-9, "edge {edge}");
        assert!(s.vertices.iter().all(|p| p.coords.norm() <= 60.0 + 1e-9));
        // The 10 mm grid's diagonals are split 32 times to reach 0.5 mm: a 10/32 mm grid over
        // the 60 mm disc.
        let expected = std::f64::consts::PI * 3600.0 / (10.0 / 32.0f64).powi(2);
        let n = s.vertices.len() as f64;
        assert!((n - expected).abs() / expected < 0.02, "{n} vs {expected}");
    }

    #[test]
    fn a_plate_facing_away_is_not_seen() {
        let mut p = plate(200.0, 10);
        p.faces.iter_mut().for_each(|f| f.swap(1, 2));
        let e = scan(
            &p,
            &Surface::default(),
            &Point3::origin(),
            &Vector3::z_axis(),
            &still(),
        );
        assert_eq!(e.unwrap_err(), ScannerError::NothingSeen);
    }

    #[test]
    fn an_occluder_casts_a_shadow_and_holes_leave_gaps() {
        // A 40 mm square lid 30 mm above the plate's centre: the lines of sight from the centre
        // to the five viewpoints (0 and 25 degrees off the vertical) cross it 0 and 14 mm off
        // its centre, so the centre is hidden from every one of them.
        let mut lid = plate(40.0, 2);
        lid.vertices.iter_mut().for_each(|v| v.z = 30.0);
        let s = scan(
            &plate(200.0, 20),
            &lid,
            &Point3::origin(),
            &Vector3::z_axis(),
            &still(),
        )
        .unwrap();
        let hidden = |r: f64| !s.vertices.iter().any(|p| p.coords.norm() < r);
        assert!(hidden(2.0), "the shadowed centre is seen");
        assert!(!hidden(15.0), "the shadow is too large");
        let holed = scan_plate(&ScannerParams {
            holes: 4,
            hole_radius_mm: [3.0, 3.0],
            hole_clearance_mm: 0.0,
            ..still()
        });
        let full = scan_plate(&still());
        let lost = full.vertices.len() - holed.vertices.len();
        // Four discs of 3 mm on the 10/32 mm grid, 290 vertices each, fewer where they overlap.
        assert!(
            (600..=4 * 300).contains(&lost),
            "holes removed {lost} vertices"
        );
    }

    #[test]
    fn noise_and_outliers_have_the_stated_size() {
        let params = ScannerParams {
            noise_mm: 0.05,
            outlier_fraction: 0.01,
            outlier_mm: [2.0, 3.0],
            ..still()
        };
        let s = scan_plate(&params);
        let (mut inliers, mut outliers) = (Vec::new(), 0usize);
        for p in &s.vertices {
            if p.z.abs() > 1.0 {
                outliers += 1;
            } else if p.z.abs() < 0.3 {
                inliers.push(p.z);
            }
        }
        let sigma = (inliers.iter().map(|z| z * z).sum::<f64>() / inliers.len() as f64).sqrt();
        assert!((sigma - 0.05).abs() < 0.003, "sigma {sigma}");
        let rate = outliers as f64 / s.vertices.len() as f64;
        // Thrown 2-3 mm in a random direction: |z| > 1 mm for about 60 % of them.
        assert!((0.004..0.008).contains(&rate), "outlier rate {rate}");
    }
}
