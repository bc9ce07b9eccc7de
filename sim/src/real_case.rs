//! A planning case from real CT data (SkullFix, `shared/data/skulls/`): the CT model, a scan of
//! the opened skull, an oversized implant, and the true defect edges, all from one case's voxel
//! masks.
//!
//! - **CT**: the complete skull's mask meshed on a 1 mm grid, as a hospital's
//!   segmentation gives it.
//! - **Opened skull**: the defective skull's mask meshed on its native grid
//!   ([`crate::volume`]), cropped about the defect; the dura is the true implant's bottom, turned
//!   to face up. The scanner ([`crate::scanner`]) scans both.
//! - **Oversized implant**: the complete skull's voxels within `implant_margin_mm` of the true
//!   implant's, meshed the same way: the bone's two tables inside a dilated outline.
//! - **Truth**: the true implant's rims on the outer and inner tables (the boundaries of its faces
//!   that lie on the complete skull's surface), chained in order, each point moved to the voxel
//!   corner that the blur and meshing round: where the implant's side, fitted across the rim,
//!   meets the surface, and at a corner of the outline, where its two straight sides meet.
//!
//! All surfaces come from the masks meshed alike, so the bone and the implant meet where their
//! voxels meet (the shipped 1 mm defective-skull mesh overhangs the implant's corner by up to a
//! millimetre at tight walls).

use std::collections::{HashMap, HashSet};
use std::path::Path;

use nalgebra::{Isometry3, Point3, Unit, Vector3};
use parry3d_f64::query::PointQueryWithLocation;
use parry3d_f64::shape::TriMesh as ParryMesh;

use crate::initial_pose::after_landmarks;
use crate::principal_axes::principal_axes;
use crate::scanner::{Scan, ScannerParams, Surface, scan};
use crate::volume::{Connectivity, Volume};

/// How a real case is made.
#[derive(Debug, Clone, PartialEq)]
pub struct RealCaseParams {
    /// Seed of the scan (viewpoints, noise, outliers, holes, pose) and of the start pose.
    pub seed: u64,
    /// Margin of the oversized implant beyond the true one, mm.
    pub implant_margin_mm: f64,
    /// Margin of the scanned bone beyond the true implant, mm (the scan's patch lies within it).
    pub crop_margin_mm: f64,
    /// Gaussian blur before meshing, mm (the shipped meshes' 0.3 mm).
    pub blur_mm: f64,
}

impl Default for RealCaseParams {
    fn default() -> Self {
        Self {
            seed: 1,
            implant_margin_mm: 8.0,
            crop_margin_mm: 35.0,
            blur_mm: 0.3,
        }
    }
}

/// A planning case from one SkullFix case.
#[derive(Debug, Clone)]
pub struct RealCase {
    /// The CT model: the complete skull's shipped mesh, CT frame, mm.
    pub ct: Surface,
    /// The opened skull on the native grid, cropped about the defect.
    pub defective: Surface,
    /// The true implant (the bone that was removed) on the native grid.
    pub true_implant: Surface,
    /// The oversized implant to be resized.
    pub implant: Surface,
    /// What the scanner sees: the opened skull and the dura.
    pub scene: Surface,
    /// The scan of the opened skull and the dura, with its true pose.
    pub scan: Scan,
    /// The true defect edge on the outer table, as segments, mm.
    pub outer_edge: Vec<[Point3<f64>; 2]>,
    /// The true defect edge on the inner table, as segments, mm.
    pub inner_edge: Vec<[Point3<f64>; 2]>,
    /// Centre of the true implant, mm.
    pub centre: Point3<f64>,
    /// The mean outward direction of the implant's top (the scanner looks down it).
    pub outward: Unit<Vector3<f64>>,
    /// The scan -> CT start pose, 2 degrees and 2 mm off the truth about the centre.
    pub start: Isometry3<f64>,
}

/// Closest points on a surface with its smoothed normal there.
struct Nearest {
    mesh: ParryMesh,
    faces: Vec<[u32; 3]>,
    normals: Vec<Vector3<f64>>,
}

/// Rounds of neighbour averaging of the vertex normals: a surface net's faces tilt by the voxel
/// steps; three rounds smooth the normal over about a millimetre and a half.
const NORMAL_SMOOTHING_ROUNDS: usize = 3;

impl Nearest {
    fn new(s: &Surface) -> Result<Nearest, String> {
        let mut normals = vec![Vector3::zeros(); s.vertices.len()];
        for f in &s.faces {
            let [a, b, c] = f.map(|i| s.vertices[i as usize]);
            let n = (b - a).cross(&(c - a));
            f.iter().for_each(|&i| normals[i as usize] += n);
        }
        for _ in 0..NORMAL_SMOOTHING_ROUNDS {
            let unit: Vec<Vector3<f64>> = normals
                .iter()
                .map(|n| n.try_normalize(1e-18).unwrap_or_default())
                .collect();
            normals.iter_mut().for_each(|n| *n = Vector3::zeros());
            for f in &s.faces {
                let sum: Vector3<f64> = f.iter().map(|&i| unit[i as usize]).sum();
                f.iter().for_each(|&i| normals[i as usize] += sum);
            }
        }
        let normals = normals
            .iter()
            .map(|n| n.try_normalize(1e-18).unwrap_or_default())
            .collect();
        let mesh = ParryMesh::new(s.vertices.clone(), s.faces.clone())
            .map_err(|e| format!("surface for closest points: {e}"))?;
        Ok(Nearest {
            mesh,
            faces: s.faces.clone(),
            normals,
        })
    }

    /// The closest point on the surface to `p`, its distance and the smoothed normal there (the
    /// mean of its face's vertex normals).
    fn closest(&self, p: &Point3<f64>) -> (Point3<f64>, f64, Vector3<f64>) {
        let (projection, (face, _)) = self.mesh.project_local_point_and_get_location(p, false);
        let normal = self.faces[face as usize]
            .iter()
            .map(|&i| self.normals[i as usize])
            .sum::<Vector3<f64>>()
            .try_normalize(1e-18)
            .unwrap_or_default();
        (projection.point, (projection.point - p).norm(), normal)
    }
}

/// Reads `name` in `dir` as a volume.
fn volume(dir: &Path, name: &str) -> Result<Volume, String> {
    Volume::read_nrrd(&dir.join(name)).map_err(|e| format!("{}: {e}", dir.join(name).display()))
}

/// The CT model a hospital's segmentation gives: the complete skull's mask (its largest
/// component) blurred by `blur_mm`, resampled to 1 mm and meshed at level one half, closed where
/// the bone meets the scan's field of view.
fn ct_model(complete: &Volume, blur_mm: f64) -> Surface {
    complete
        .map(|v| f32::from(v > 0.0))
        .largest_component()
        .blurred(blur_mm)
        .resampled(CT_SPACING_MM)
        .isosurface(0.5)
}

/// How far beyond the rim's farthest point the scan reaches, mm.
const SCAN_BEYOND_RIM_MM: f64 = 35.0;

/// The CT model's grid spacing, mm (the SkullFix meshes' 1 mm).
const CT_SPACING_MM: f64 = 1.0;

/// The mask's surface: blurred by `blur_mm`, at level one half.
fn mesh(mask: &Volume, blur_mm: f64) -> Surface {
    mask.blurred(blur_mm).isosurface(0.5)
}

impl RealCase {
    /// The case `case` (e.g. `"000"`) of the SkullFix files in `dir`:
    /// `skullfix_{case}_{complete_skull,defective_skull,implant}.nrrd`.
    pub fn skullfix(dir: &Path, case: &str, params: &RealCaseParams) -> Result<RealCase, String> {
        let implant_volume = volume(dir, &format!("skullfix_{case}_implant.nrrd"))?;
        let defective_volume = volume(dir, &format!("skullfix_{case}_defective_skull.nrrd"))?;
        let complete_volume = volume(dir, &format!("skullfix_{case}_complete_skull.nrrd"))?;
        if implant_volume.sizes != defective_volume.sizes
            || implant_volume.sizes != complete_volume.sizes
        {
            return Err(format!(
                "SkullFix case {case}: the three volumes are on different grids"
            ));
        }
        let ct = ct_model(&complete_volume, params.blur_mm);

        let samples: Vec<Point3<f64>> = (0..implant_volume.values.len())
            .filter(|&i| implant_volume.values[i] > 0.0)
            .map(|i| implant_volume.position_of(i))
            .collect();
        if samples.is_empty() {
            return Err(format!("SkullFix case {case}: the implant mask is empty"));
        }
        let centre = Point3::from(
            samples.iter().map(|p| p.coords).sum::<Vector3<f64>>() / samples.len() as f64,
        );
        let near = |v: &Volume, margin: f64| v.crop_around(&samples, margin);
        let defective = mesh(
            &near(&defective_volume, params.crop_margin_mm).largest_component(),
            params.blur_mm,
        );
        let reach = params.implant_margin_mm + 2.0;
        let true_mask = near(&implant_volume, reach).largest_component();
        let true_implant = mesh(&true_mask, params.blur_mm);
        let complete_mask = near(&complete_volume, reach).map(|v| f32::from(v > 0.0));
        let implant = mesh(
            &complete_mask
                .within_distance_of(&true_mask, params.implant_margin_mm)
                .largest_component(),
            params.blur_mm,
        );
        let complete = Nearest::new(&mesh(&complete_mask, params.blur_mm))?;

        // The scanner looks down the mean normal of the implant's faces on the complete
        // skull's outer side (those that point away from the head's centre of mass).
        let head = Point3::from(
            ct.vertices.iter().map(|p| p.coords).sum::<Vector3<f64>>() / ct.vertices.len() as f64,
        );
        let away = (centre - head)
            .try_normalize(1e-9)
            .ok_or("the implant sits at the head's centre")?;
        let face_normal = |f: &[u32; 3]| {
            let [a, b, c] = f.map(|i| true_implant.vertices[i as usize]);
            (b - a).cross(&(c - a))
        };
        let outward = Unit::try_new(
            true_implant
                .faces
                .iter()
                .map(face_normal)
                .filter(|n| n.dot(&away) > 0.0)
                .sum::<Vector3<f64>>(),
            1e-9,
        )
        .ok_or("the implant has no outer faces")?;

        let bone = Nearest::new(&defective)?;
        let outer_edge = rim(&true_implant, &complete, &bone, &outward);
        let inner_edge = rim(&true_implant, &complete, &bone, &-outward);
        if outer_edge.len() < 3 || inner_edge.len() < 3 {
            return Err(format!(
                "SkullFix case {case}: the implant's rims were not found on the complete skull"
            ));
        }
        for (name, edge, side) in [
            ("outer", &outer_edge, outward.into_inner()),
            ("inner", &inner_edge, -outward.into_inner()),
        ] {
            let junction = voxel_rim(&implant_volume, &defective_volume, &side);
            let (worst, at) = farthest_from(edge, &junction);
            if worst > RIM_AGREEMENT_MM {
                return Err(format!(
                    "SkullFix case {case}: the {name} rim's point ({:.1}, {:.1}, {:.1}) lies {} from every voxel where implant, bone and background meet: the true rim is wrong there",
                    at.x,
                    at.y,
                    at.z,
                    if worst.is_finite() {
                        format!("{worst:.2} mm")
                    } else {
                        "over 4 mm".to_string()
                    }
                ));
            }
        }

        // The opened skull with the dura, the implant's bottom turned up (off the wall).
        let mut seen = defective.clone();
        let base = seen.vertices.len() as u32;
        seen.vertices.extend(true_implant.vertices.iter().copied());
        for f in &true_implant.faces {
            let [a, b, c] = f.map(|i| true_implant.vertices[i as usize]);
            let centroid = Point3::from((a.coords + b.coords + c.coords) / 3.0);
            let n = face_normal(f).try_normalize(1e-18).unwrap_or_default();
            if n.dot(&outward) < -0.3 && bone.closest(&centroid).1 > 1.0 {
                seen.faces.push([f[0] + base, f[2] + base, f[1] + base]);
            }
        }
        let mut case = RealCase {
            ct,
            defective,
            true_implant,
            implant,
            scene: seen,
            scan: Scan {
                vertices: Vec::new(),
                faces: Vec::new(),
                ct_to_scan: Isometry3::identity(),
            },
            outer_edge,
            inner_edge,
            centre,
            outward,
            start: Isometry3::identity(),
        };
        (case.scan, case.start) = case.rescan(params.seed)?;
        Ok(case)
    }

    /// Another scan of the same opened skull with `seed`, and its start pose.
    pub fn rescan(&self, seed: u64) -> Result<(Scan, Isometry3<f64>), String> {
        // The surgeon scans the whole defect and the bone around it: the patch reaches well past
        // the farthest point of the rim (a large defect's rim lies beyond a fixed patch), and the
        // scanner's dropouts fall outside the rim.
        let reach = self
            .outer_edge
            .iter()
            .map(|[a, _]| (a - self.centre).norm())
            .fold(0.0, f64::max);
        let scan = scan(
            &self.scene,
            &Surface::default(),
            &self.centre,
            &self.outward,
            &ScannerParams {
                seed,
                patch_radius_mm: (reach + SCAN_BEYOND_RIM_MM).max(75.0),
                hole_clearance_mm: (reach + 15.0).max(60.0),
                ..Default::default()
            },
        )
        .map_err(|e| format!("scanning the real case: {e}"))?;
        let start = after_landmarks(&scan.ct_to_scan.inverse(), &self.centre, seed + 6);
        Ok((scan, start))
    }

    /// The true scan -> CT pose.
    pub fn scan_to_ct(&self) -> Isometry3<f64> {
        self.scan.ct_to_scan.inverse()
    }
}

/// Farthest a true rim point may lie from the voxel definition of the rim, mm: a check against
/// gross errors (a fragment of rim at a pit or on the other table lies millimetres off), above
/// the blur, the sharpening to the voxel corner and the voxels' own half-diagonal.
const RIM_AGREEMENT_MM: f64 = 1.5;

/// The rim on the side `side` points to, by a second, simple definition: the centres of the
/// implant voxels that touch (share a face, an edge or a corner with) a voxel of the defective
/// skull and one of the background (neither mask) on that side of them.
fn voxel_rim(implant: &Volume, defective: &Volume, side: &Vector3<f64>) -> Vec<Point3<f64>> {
    let inside = |v: &Volume, w: usize| v.values[w] > 0.0;
    (0..implant.values.len())
        .filter(|&v| inside(implant, v))
        .filter(|&v| {
            let here = implant.position_of(v);
            let (mut bone, mut background) = (false, false);
            for w in implant.neighbours(v, Connectivity::Full) {
                let in_bone = inside(defective, w);
                bone |= in_bone;
                background |= !in_bone
                    && !inside(implant, w)
                    && (implant.position_of(w) - here).normalize().dot(side) > 0.5;
            }
            bone && background
        })
        .map(|v| implant.position_of(v))
        .collect()
}

/// The point of `edge` farthest from every point of `reference`, and that distance (infinite
/// when `reference` is empty).
fn farthest_from(edge: &[[Point3<f64>; 2]], reference: &[Point3<f64>]) -> (f64, Point3<f64>) {
    let cell = 4.0;
    let key = |p: &Point3<f64>| (p.coords / cell).map(|c| c.floor() as i64);
    let mut grid: HashMap<(i64, i64, i64), Vec<Point3<f64>>> = HashMap::new();
    for p in reference {
        let k = key(p);
        grid.entry((k.x, k.y, k.z)).or_default().push(*p);
    }
    edge.iter()
        .map(|[a, _]| {
            let k = key(a);
            let mut nearest = f64::INFINITY;
            for dx in -1..=1 {
                for dy in -1..=1 {
                    for dz in -1..=1 {
                        for q in grid
                            .get(&(k.x + dx, k.y + dy, k.z + dz))
                            .into_iter()
                            .flatten()
                        {
                            nearest = nearest.min((a - q).norm());
                        }
                    }
                }
            }
            (nearest, *a)
        })
        .fold(
            (0.0, Point3::origin()),
            |w, c| if c.0 > w.0 { c } else { w },
        )
}

/// The true implant's rim on the side `side` points to (the outer table's for the outward
/// direction, the inner's for its opposite): the boundary of its faces that lie on the complete
/// skull (within 0.5 mm, normals within 45 degrees, facing `side`) beside the bone (start within
/// 1 mm of it), chained in order, each point put on the complete skull and moved to the voxel
/// corner ([`sharpen`]); where the blur rounds a corner of the outline, the corner
/// ([`sharpen_corners`]).
fn rim(
    implant: &Surface,
    complete: &Nearest,
    bone: &Nearest,
    side: &Vector3<f64>,
) -> Vec<[Point3<f64>; 2]> {
    let on_surface: Vec<bool> = implant
        .faces
        .iter()
        .map(|f| {
            let [a, b, c] = f.map(|i| implant.vertices[i as usize]);
            let Some(n) = (b - a).cross(&(c - a)).try_normalize(1e-18) else {
                return false;
            };
            let centroid = Point3::from((a.coords + b.coords + c.coords) / 3.0);
            let (_, d, m) = complete.closest(&centroid);
            n.dot(side) > 0.0 && d < 0.5 && n.dot(&m) > 45f64.to_radians().cos()
        })
        .collect();
    let half_edges: HashSet<(u32, u32)> = implant
        .faces
        .iter()
        .zip(&on_surface)
        .filter(|&(_, &on)| on)
        .flat_map(|(f, _)| (0..3).map(move |k| (f[k], f[(k + 1) % 3])))
        .collect();
    let mut boundary: Vec<(u32, u32)> = half_edges
        .iter()
        .filter(|(a, b)| !half_edges.contains(&(*b, *a)))
        .filter(|(a, _)| bone.closest(&implant.vertices[*a as usize]).1 < 1.0)
        .copied()
        .collect();
    // The same rim on every run (a hash set's order is not).
    boundary.sort_unstable();
    let mut segments = Vec::new();
    // At a pinch the rim keeps to the faces it follows (the leftmost turn seen from outside, the
    // faces lying left of their boundary): a notch that touches the rim at one vertex is a loop
    // of its own, not a detour of the rim.
    let turn = |before: u32, here: u32, after: u32| {
        let [a, b, c] = [before, here, after].map(|v| implant.vertices[v as usize]);
        let n = complete.closest(&b).2;
        let (din, dout) = (b - a, c - b);
        din.cross(&dout).dot(&n).atan2(din.dot(&dout))
    };
    let runs = chains(&boundary, turn);
    let length = |chain: &[u32], closed: bool| -> f64 {
        (0..chain.len() - usize::from(!closed))
            .map(|k| {
                let (a, b) = (chain[k], chain[(k + 1) % chain.len()]);
                (implant.vertices[b as usize] - implant.vertices[a as usize]).norm()
            })
            .sum()
    };
    let longest = runs
        .iter()
        .map(|(c, closed)| length(c, *closed))
        .fold(0.0, f64::max);
    for (chain, closed) in runs {
        // A run much shorter than the rim is not the rim: a loop is a hole in the faces on the
        // surface (a pit beside the rim, a face the blur tilts), an open run a stretch of the
        // faces' boundary that strays down the wall toward the other table.
        if length(&chain, closed) < HOLE_SHARE * longest {
            continue;
        }
        let on: Vec<(Point3<f64>, Vector3<f64>)> = chain
            .iter()
            .map(|&v| {
                let (p, _, n) = complete.closest(&implant.vertices[v as usize]);
                (p, n)
            })
            .collect();
        let (count, last) = (on.len(), on.len() - 1);
        let sharp: Vec<Option<Point3<f64>>> = (0..count)
            .map(|k| {
                let (before, after) = if closed {
                    (
                        (k + count - TANGENT_REACH % count) % count,
                        (k + TANGENT_REACH) % count,
                    )
                } else {
                    (
                        k.saturating_sub(TANGENT_REACH),
                        (k + TANGENT_REACH).min(last),
                    )
                };
                let (p, n) = &on[k];
                sharpen(
                    p,
                    n,
                    &(on[after].0 - on[before].0),
                    &implant.vertices,
                    complete,
                )
            })
            .collect();
        let points = sharpen_corners(&on, &sharp, closed, complete);
        let ends = if closed {
            points.len()
        } else {
            points.len() - 1
        };
        segments.extend((0..ends).map(|k| [points[k], points[(k + 1) % points.len()]]));
    }
    segments
}

/// Boundary runs shorter than this share of the longest run are not the rim: holes in the faces
/// on the surface (a pit, a face the blur tilts more than 45 degrees) or strays down the wall.
const HOLE_SHARE: f64 = 0.25;

/// Vertices on each side of a rim point whose chord gives the rim's direction there: the rim of
/// a surface net turns at every voxel step, so one edge's direction is off by up to 45 degrees.
const TANGENT_REACH: usize = 3;

/// The half-edges `edges` chained into vertex runs, each with whether it closes on itself, every
/// edge in exactly one run: runs start where more edges leave a vertex than arrive (the ends of
/// an open rim), then anywhere. At a pinch (two edges leave a vertex) a run takes the edge that
/// `turn(before, here, after)` ranks highest, and a loop that comes back to a vertex of its run
/// becomes a run of its own.
fn chains(edges: &[(u32, u32)], turn: impl Fn(u32, u32, u32) -> f64) -> Vec<(Vec<u32>, bool)> {
    let mut leaving: HashMap<u32, Vec<u32>> = HashMap::new();
    let mut balance: HashMap<u32, i64> = HashMap::new();
    for &(a, b) in edges {
        leaving.entry(a).or_default().push(b);
        *balance.entry(a).or_default() += 1;
        *balance.entry(b).or_default() -= 1;
    }
    let mut starts: Vec<u32> = leaving.keys().copied().collect();
    starts.sort_unstable_by_key(|v| (balance[v] <= 0, *v));
    let mut take = |before: Option<u32>, here: u32| {
        let out = leaving.get_mut(&here)?;
        let pick = (0..out.len()).max_by(|&i, &j| {
            let rank = |k: usize| before.map_or(0.0, |b| turn(b, here, out[k]));
            rank(i).total_cmp(&rank(j))
        })?;
        Some(out.swap_remove(pick))
    };
    let mut runs = Vec::new();
    for start in starts {
        while let Some(first) = take(None, start) {
            let mut run = vec![start];
            let mut index = HashMap::from([(start, 0usize)]);
            let (mut next, mut closed) = (Some(first), false);
            let mut before;
            while let Some(w) = next {
                match index.get(&w).copied() {
                    Some(0) => {
                        closed = true;
                        break;
                    }
                    Some(k) => {
                        // The run came back to w: run[k..] is a loop of its own.
                        let inner = run.split_off(k);
                        inner.iter().for_each(|v| {
                            index.remove(v);
                        });
                        runs.push((inner, true));
                        before = run[k - 1];
                    }
                    None => before = run[run.len() - 1],
                }
                index.insert(w, run.len());
                run.push(w);
                next = take(Some(before), w);
            }
            runs.push((run, closed));
        }
    }
    runs
}

/// Length of rim on each side of a corner whose sharpened points give that side's line, mm.
const CORNER_SIDE_MM: f64 = 2.0;

/// Farthest a rounded point may lie from the corner that replaces it, mm: the blur rounds a
/// corner over well under a millimetre, and the side fit fails within about one slab of it.
const CORNER_REACH_MM: f64 = 2.0;

/// The rim `on` (points on the surface, with normals) with each point where [`sharpen`] moved it
/// (`sharp`), and each stretch the side fit failed on between two straight sides that meet at
/// more than 30 degrees replaced by their corner: across a corner of the outline the side is
/// two walls, which no profile across the rim fits, and the blur rounds the corner off (by about
/// half a millimetre at a right angle). The corner is where the lines through the last
/// `CORNER_SIDE_MM` of sharpened points on either side meet in the surface's tangent plane; a
/// stretch keeps its points where a side is not straight (RMS over 0.1 mm), the sides are near
/// parallel, or a point of the stretch lies more than `CORNER_REACH_MM` from the corner.
fn sharpen_corners(
    on: &[(Point3<f64>, Vector3<f64>)],
    sharp: &[Option<Point3<f64>>],
    closed: bool,
    surface: &Nearest,
) -> Vec<Point3<f64>> {
    let count = on.len();
    let point = |k: usize| sharp[k].unwrap_or(on[k].0);
    let Some(first_fit) = (0..count).find(|&k| sharp[k].is_some()) else {
        return (0..count).map(point).collect();
    };
    // A closed rim is walked from the end of a stretch, so that no stretch and no side it needs
    // is split by the walk's start.
    let origin = if closed {
        (0..count)
            .find(|&k| sharp[k].is_some() && sharp[(k + count - 1) % count].is_none())
            .unwrap_or(first_fit)
    } else {
        0
    };
    let order: Vec<usize> = (0..count).map(|k| (origin + k) % count).collect();
    let mut out = Vec::with_capacity(count);
    let mut k = 0;
    while k < count {
        let here = order[k];
        if sharp[here].is_some() {
            out.push(point(here));
            k += 1;
            continue;
        }
        let end = (k..count)
            .find(|&j| sharp[order[j]].is_some())
            .unwrap_or(count);
        let stretch: Vec<usize> = order[k..end].to_vec();
        let behind = side_line(on, sharp, &order[..k], true);
        let ahead = if end < count {
            side_line(on, sharp, &order[end..], false)
        } else if closed {
            side_line(on, sharp, &order[..k], false)
        } else {
            None
        };
        let normal = on[stretch[stretch.len() / 2]].1;
        let corner = behind
            .zip(ahead)
            .and_then(|(b, a)| meet(&b, &a, &normal))
            .map(|c| surface.closest(&c).0)
            .filter(|c| {
                stretch
                    .iter()
                    .all(|&j| (on[j].0 - c).norm() <= CORNER_REACH_MM)
            });
        match corner {
            Some(c) => out.push(c),
            None => out.extend(stretch.iter().map(|&j| point(j))),
        }
        k = end;
    }
    out
}

/// The line (a point and unit direction) through the sharpened points of `run` within
/// `CORNER_SIDE_MM` of its end (`at_end`) or its start, or `None` if fewer than 3 or not straight.
fn side_line(
    on: &[(Point3<f64>, Vector3<f64>)],
    sharp: &[Option<Point3<f64>>],
    run: &[usize],
    at_end: bool,
) -> Option<(Point3<f64>, Vector3<f64>)> {
    let ordered: Vec<usize> = if at_end {
        run.iter().rev().copied().collect()
    } else {
        run.to_vec()
    };
    let anchor = on[*ordered.first()?].0;
    let points: Vec<Point3<f64>> = ordered
        .iter()
        .take_while(|&&j| (on[j].0 - anchor).norm() <= CORNER_SIDE_MM)
        .filter_map(|&j| sharp[j])
        .collect();
    if points.len() < 3 {
        return None;
    }
    let (mean, spread, [along, ..]) = principal_axes(&points);
    let across = spread[1].max(0.0) + spread[2].max(0.0);
    (across.sqrt() <= 0.1).then_some((mean, along))
}

/// Where the lines `a` and `b`, projected into the plane of normal `n`, meet; `None` if they lie
/// within 30 degrees of parallel.
fn meet(
    a: &(Point3<f64>, Vector3<f64>),
    b: &(Point3<f64>, Vector3<f64>),
    n: &Vector3<f64>,
) -> Option<Point3<f64>> {
    let flat = |v: &Vector3<f64>| (v - v.dot(n) * n).try_normalize(1e-9);
    let (da, db) = (flat(&a.1)?, flat(&b.1)?);
    let sine = da.cross(&db).dot(n);
    if sine.abs() < 30f64.to_radians().sin() {
        return None;
    }
    // a.0 + s da = b.0 + u db in the plane: s = ((b.0 - a.0) x db) . n / (da x db) . n.
    let s = (b.0 - a.0).cross(&db).dot(n) / sine;
    Some(a.0 + s * da)
}

/// The rim point `e` (on a surface of normal `n`, the rim running along `along`) moved to where
/// the implant's side, fitted across the rim (its vertices 1 to 3 mm beneath the surface, within
/// 3 mm of `e` and 0.5 mm of the plane normal to the rim, as a straight line of offset against
/// depth), meets the surface; `None` where the side is not straight across (RMS over 0.1 mm) or
/// the move would exceed 1 mm. The profile across the rim stays straight where the
/// side curves along it (a burr hole).
fn sharpen(
    e: &Point3<f64>,
    n: &Vector3<f64>,
    along: &Vector3<f64>,
    implant: &[Point3<f64>],
    surface: &Nearest,
) -> Option<Point3<f64>> {
    let t = (along - along.dot(n) * n).try_normalize(1e-9)?;
    let m = n.cross(&t);
    // (offset across the rim, height above the surface) of the side's vertices in the slab.
    let profile: Vec<(f64, f64)> = implant
        .iter()
        .map(|p| p - e)
        .filter(|d| d.norm() < 3.0 && d.dot(&t).abs() <= 0.5 && (-3.0..=-1.0).contains(&d.dot(n)))
        .map(|d| (d.dot(&m), d.dot(n)))
        .collect();
    if profile.len() < 6 {
        return None;
    }
    let k = profile.len() as f64;
    let (mu, mh) = profile
        .iter()
        .fold((0.0, 0.0), |(a, b), (u, h)| (a + u / k, b + h / k));
    let shh: f64 = profile.iter().map(|(_, h)| (h - mh).powi(2)).sum();
    let suh: f64 = profile.iter().map(|(u, h)| (u - mu) * (h - mh)).sum();
    if shh < 1e-9 {
        return None;
    }
    let slope = suh / shh;
    let rms = (profile
        .iter()
        .map(|(u, h)| (u - mu - slope * (h - mh)).powi(2))
        .sum::<f64>()
        / k)
        .sqrt();
    let at_surface = mu - slope * mh;
    (rms <= 0.1 && at_surface.abs() <= 1.0).then(|| surface.closest(&(e + at_surface * m)).0)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Each run's edges, as pairs.
    fn edges_of(runs: &[(Vec<u32>, bool)]) -> Vec<(u32, u32)> {
        let mut edges: Vec<(u32, u32)> = runs
            .iter()
            .flat_map(|(run, closed)| {
                let ends = if *closed { run.len() } else { run.len() - 1 };
                (0..ends).map(move |k| (run[k], run[(k + 1) % run.len()]))
            })
            .collect();
        edges.sort_unstable();
        edges
    }

    #[test]
    fn chains_put_every_edge_in_one_run_through_open_ends_and_pinches() {
        let any = |_: u32, _: u32, _: u32| 0.0;
        let open = [(5, 6), (6, 7), (7, 8)];
        assert_eq!(chains(&open, any), vec![(vec![5, 6, 7, 8], false)]);
        let square = [(3, 0), (0, 1), (2, 3), (1, 2)];
        let runs = chains(&square, any);
        assert_eq!(runs.len(), 1);
        assert!(runs[0].1, "a loop closes");
        assert_eq!(edges_of(&runs), vec![(0, 1), (1, 2), (2, 3), (3, 0)]);
        // A figure of eight pinched at vertex 0: two edges leave it.
        let mut eight = vec![(0, 1), (1, 2), (2, 0), (0, 3), (3, 4), (4, 0)];
        let runs = chains(&eight, any);
        eight.sort_unstable();
        assert_eq!(edges_of(&runs), eight);
        assert!(runs.iter().all(|(_, closed)| *closed));
    }

    #[test]
    fn a_run_that_comes_back_to_a_pinch_leaves_the_loop_it_made_as_a_run_of_its_own() {
        // Pinched at 5, the run starts at 1: 1 -> 2 -> 5, then (preferring the larger vertex)
        // 5 -> 3 -> 4 -> 5 back to the pinch, then 5 -> 1.
        let edges = [(5, 1), (1, 2), (2, 5), (5, 3), (3, 4), (4, 5)];
        let mut runs = chains(&edges, |_, _, after| f64::from(after));
        runs.sort();
        assert_eq!(runs, vec![(vec![1, 2, 5], true), (vec![5, 3, 4], true)]);
    }

    /// A flat surface 40 mm square at z = 0.
    fn flat() -> Nearest {
        let vertices = [(-20.0, -20.0), (20.0, -20.0), (20.0, 20.0), (-20.0, 20.0)]
            .iter()
            .map(|&(x, y)| Point3::new(x, y, 0.0))
            .collect();
        Nearest::new(&Surface {
            vertices,
            faces: vec![[0, 1, 2], [0, 2, 3]],
        })
        .expect("surface")
    }

    #[test]
    fn a_right_angled_corner_the_blur_rounded_becomes_the_meeting_of_its_sides() {
        // Along -x to a corner at the origin, then along -y; the rim rounds it with a 0.6 mm arc,
        // where the side fit failed (None).
        let radius = 0.6;
        let mut on = Vec::new();
        let mut sharp = Vec::new();
        for k in 0..10 {
            let p = Point3::new(4.0 - 0.35 * k as f64, radius, 0.0);
            on.push((p - Vector3::new(0.0, 0.3, 0.0), Vector3::z()));
            sharp.push(Some(Point3::new(p.x, 0.0, 0.0)));
        }
        for k in 1..6 {
            let a = std::f64::consts::FRAC_PI_2 * k as f64 / 6.0;
            let p = Point3::new(radius * (1.0 - a.sin()), radius * a.cos(), 0.0);
            on.push((p, Vector3::z()));
            sharp.push(None);
        }
        for k in 0..10 {
            let p = Point3::new(radius, -0.35 * k as f64, 0.0);
            on.push((p, Vector3::z()));
            sharp.push(Some(Point3::new(0.0, p.y - 0.3, 0.0)));
        }
        let out = sharpen_corners(&on, &sharp, false, &flat());
        assert_eq!(out.len(), 21, "the five rounded points become one");
        assert!(out[10].coords.norm() < 1e-9, "corner at {:?}", out[10]);

        // The same corner on a closed rim whose first point is the last of the first side: the
        // walk starts after the rounded stretch, so both sides are whole.
        let mut turned: Vec<usize> = (9..25).collect();
        turned.extend(0..9);
        let (on_turned, sharp_turned): (Vec<_>, Vec<_>) =
            turned.iter().map(|&k| (on[k], sharp[k])).unzip();
        let out = sharpen_corners(&on_turned, &sharp_turned, true, &flat());
        assert_eq!(out.len(), 21);
        assert!(
            out.iter().any(|p| p.coords.norm() < 1e-9),
            "no corner in {out:?}"
        );

        // A straight rim with a gap in its fit keeps the gap's points.
        let line: Vec<(Point3<f64>, Vector3<f64>)> = (0..20)
            .map(|k| (Point3::new(0.3 * k as f64, 0.1, 0.0), Vector3::z()))
            .collect();
        let fitted: Vec<Option<Point3<f64>>> = (0..20)
            .map(|k| (!(8..11).contains(&k)).then(|| Point3::new(0.3 * k as f64, 0.0, 0.0)))
            .collect();
        let out = sharpen_corners(&line, &fitted, true, &flat());
        assert_eq!(out.len(), 20);
        assert!(out.iter().any(|p| (p - line[9].0).norm() < 1e-9));
    }
}
