//! Parametric skull phantom: a closed two-table cranial shell with a through defect whose outer edge
//! is an exact crease of the mesh, and a simulated scan of the outer surface around the defect.
//!
//! Surface model (after the peer harness's `make_phantom.py`, re-implemented here): a radial surface
//! `P(u) = r(u) u` over unit directions `u`, `r(u)` = an ellipsoid radius plus smooth Gaussian bumps,
//! so that no rigid motion slides the surface onto itself. The defect is the set of directions within
//! `theta_b(psi)` of the defect axis, `theta_b` a sum of harmonics, seen through an optional swirl of
//! the azimuth (a rotation that grows with the polar angle), which bends a lobed outline into hooks
//! that are not star-shaped about the centre. [`DefectShape`] names the six outlines; one of them
//! sits beside a brow ridge, a strongly curved rim like the orbit's.
//!
//! Mesh: rings of vertices at polar angles from the defect outline out to the antipode, each ring
//! with as many vertices as its circumference needs, zipped together by strip triangulation; the
//! inner table is the outer one offset by the thickness along the surface normal, with reversed
//! faces; a wall of `K` rows joins the two outlines. The result is watertight and outward-wound.
//! Every vertex carries its [`Layer`], which is the ground truth for outer-table tests.

use nalgebra::{Point3, Vector3};

use crate::scanner::{Scan, finish, random_unit};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::{PI, TAU};

/// Which surface of the bone a vertex lies on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layer {
    /// Outer table (ectocranial surface), normals away from the head.
    Outer,
    /// Inner table (endocranial surface), normals into the cranial cavity.
    Inner,
    /// Defect wall between the two tables.
    Wall,
}

/// The outline of the defect.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DefectShape {
    /// Random harmonics 2, 3, 4, 5, 7 scaled by [`PhantomParams::irregularity`].
    #[default]
    Irregular,
    /// A circle on the skull (polar angle constant about the axis).
    Round,
    /// An oval: second harmonic, 20 %.
    Oval,
    /// A peanut: second harmonic, 33 %, concave on both flanks yet star-shaped.
    Peanut,
    /// Three lobes (35 %) bent into hooks by a swirl of the azimuth: concave and not star-shaped
    /// about its centre (rays from the centre cross the outline more than once).
    Hooked,
    /// The irregular outline beside a brow ridge (4 mm high, 6 mm wide) that runs 5 mm past the
    /// outline's widest side: the rim of the defect next to a strongly curved region.
    NearRim,
}

impl DefectShape {
    /// All shapes, in a fixed order.
    pub const ALL: [DefectShape; 6] = [
        DefectShape::Irregular,
        DefectShape::Round,
        DefectShape::Oval,
        DefectShape::Peanut,
        DefectShape::Hooked,
        DefectShape::NearRim,
    ];

    /// The shape's name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            DefectShape::Irregular => "irregular",
            DefectShape::Round => "round",
            DefectShape::Oval => "oval",
            DefectShape::Peanut => "peanut",
            DefectShape::Hooked => "hooked",
            DefectShape::NearRim => "near-rim",
        }
    }
}

/// Parameters of a phantom; every random draw derives from `seed`.
#[derive(Debug, Clone, PartialEq)]
pub struct PhantomParams {
    /// Seed of every random draw.
    pub seed: u64,
    /// Full lengths of the cranium ellipsoid along x, y, z, mm.
    pub axes_mm: [f64; 3],
    /// Bone thickness, mm.
    pub thickness_mm: f64,
    /// Number of bumps.
    pub bumps: usize,
    /// Largest bump amplitude, mm.
    pub bump_amplitude_mm: f64,
    /// Bump width range (Gaussian sigma), radians.
    pub bump_width_rad: [f64; 2],
    /// Mean defect radius, mm.
    pub defect_radius_mm: f64,
    /// Defect axis tilt from +z, degrees (range).
    pub defect_tilt_deg: [f64; 2],
    /// Outline of the defect.
    pub shape: DefectShape,
    /// Outline irregularity (harmonic amplitude scale) of [`DefectShape::Irregular`] and
    /// [`DefectShape::NearRim`].
    pub irregularity: f64,
    /// Target mesh edge length, mm.
    pub edge_mm: f64,
    /// The skull without its defect: a round pinhole of 0.5 mm stands for none.
    pub intact: bool,
}

impl PhantomParams {
    /// The same skull without its defect (a pinhole of 0.5 mm stands for none): the preoperative
    /// CT of single-stage surgery, where the defect is made in the operating room. Every random
    /// draw is the same, so bumps and defect axis match the defective phantom of these parameters.
    pub fn intact(&self) -> Self {
        Self {
            intact: true,
            ..self.clone()
        }
    }
}

impl Default for PhantomParams {
    fn default() -> Self {
        Self {
            seed: 1,
            axes_mm: [180.0, 150.0, 130.0],
            thickness_mm: 6.0,
            bumps: 40,
            bump_amplitude_mm: 2.0,
            bump_width_rad: [0.15, 0.3],
            defect_radius_mm: 28.0,
            defect_tilt_deg: [15.0, 35.0],
            shape: DefectShape::Irregular,
            irregularity: 0.12,
            edge_mm: 2.0,
            intact: false,
        }
    }
}

/// The analytic cranium: ellipsoid plus bumps, and an optional ridge.
#[derive(Debug, Clone)]
struct Cranium {
    semi_axes: Vector3<f64>,
    bump_dirs: Vec<Vector3<f64>>,
    bump_amps: Vec<f64>,
    bump_widths: Vec<f64>,
    ridge: Option<Ridge>,
}

/// A ridge along the small circle `asin(u . pole) = offset`, Gaussian in profile.
#[derive(Debug, Clone)]
struct Ridge {
    pole: Vector3<f64>,
    offset_rad: f64,
    width_rad: f64,
    height_mm: f64,
}

fn unit(v: Vector3<f64>) -> Vector3<f64> {
    v.normalize()
}

/// An orthonormal tangent basis at unit direction `u`.
fn tangent_basis(u: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let k = if u.z.abs() < 0.9 {
        Vector3::z()
    } else {
        Vector3::x()
    };
    let t1 = unit(u.cross(&k));
    (t1, u.cross(&t1))
}

impl Cranium {
    fn radius(&self, u: &Vector3<f64>) -> f64 {
        let e = u.component_div(&self.semi_axes);
        let mut r = 1.0 / e.norm();
        for ((d, a), w) in self
            .bump_dirs
            .iter()
            .zip(&self.bump_amps)
            .zip(&self.bump_widths)
        {
            let ang = u.dot(d).clamp(-1.0, 1.0).acos();
            r += a * (-ang * ang / (2.0 * w * w)).exp();
        }
        if let Some(ridge) = &self.ridge {
            let d = u.dot(&ridge.pole).clamp(-1.0, 1.0).asin() - ridge.offset_rad;
            r += ridge.height_mm * (-d * d / (2.0 * ridge.width_rad * ridge.width_rad)).exp();
        }
        r
    }

    fn point(&self, u: &Vector3<f64>) -> Vector3<f64> {
        self.radius(u) * u
    }

    /// Outward unit normal of the analytic surface at direction `u` (central differences).
    fn normal(&self, u: &Vector3<f64>) -> Vector3<f64> {
        let eps = 1e-5;
        let (t1, t2) = tangent_basis(u);
        let d1 = self.point(&unit(u + eps * t1)) - self.point(&unit(u - eps * t1));
        let d2 = self.point(&unit(u + eps * t2)) - self.point(&unit(u - eps * t2));
        let n = unit(d1.cross(&d2));
        if n.dot(u) < 0.0 { -n } else { n }
    }
}

/// The defect outline about its axis: directions with polar angle below `theta_b(psi)` in the
/// swirled azimuth `psi`.
#[derive(Debug, Clone)]
struct Outline {
    axis: Vector3<f64>,
    e1: Vector3<f64>,
    e2: Vector3<f64>,
    theta0: f64,
    harmonics: Vec<(f64, f64, f64)>,
    /// Swirl of the azimuth per radian of polar angle across the outline (0: none).
    swirl_rate: f64,
}

impl Outline {
    fn theta_b(&self, psi: f64) -> f64 {
        self.theta0
            * (1.0
                + self
                    .harmonics
                    .iter()
                    .map(|(k, a, ph)| a * (k * psi + ph).cos())
                    .sum::<f64>())
    }

    /// The swirl at polar angle `theta`: a rotation about the axis growing at `swirl_rate` per
    /// radian out to 1.5 `theta0`, then levelling off (a smoothstep in its rate) by 3 `theta0`.
    /// The rate is constant across the outline, so the map is close to linear over every
    /// triangle there and none folds over.
    fn swirl(&self, theta: f64) -> f64 {
        let (a, b) = (1.5 * self.theta0, 3.0 * self.theta0);
        let t = ((theta - a) / (b - a)).clamp(0.0, 1.0);
        let ramp = theta.min(a) + (b - a) * (t - t * t * t + t * t * t * t / 2.0);
        self.swirl_rate * ramp
    }

    fn direction(&self, theta: f64, psi: f64) -> Vector3<f64> {
        let a = psi + self.swirl(theta);
        theta.cos() * self.axis + theta.sin() * (a.cos() * self.e1 + a.sin() * self.e2)
    }

    /// Polar angle and (swirled) azimuth of a direction.
    fn polar(&self, u: &Vector3<f64>) -> (f64, f64) {
        let theta = u.dot(&self.axis).clamp(-1.0, 1.0).acos();
        (
            theta,
            u.dot(&self.e2).atan2(u.dot(&self.e1)) - self.swirl(theta),
        )
    }

    fn inside(&self, u: &Vector3<f64>) -> bool {
        let (theta, psi) = self.polar(u);
        theta < self.theta_b(psi)
    }
}

/// A generated phantom: the CT mesh of the defective skull with ground truth.
#[derive(Debug, Clone)]
pub struct Phantom {
    /// The parameters it was made from.
    pub params: PhantomParams,
    /// CT mesh vertices, mm, CT frame.
    pub vertices: Vec<Point3<f64>>,
    /// CT mesh faces, outward-wound.
    pub faces: Vec<[u32; 3]>,
    /// Layer of each vertex.
    pub layers: Vec<Layer>,
    /// Vertex indices of the outer defect edge (the crease), in order around the defect.
    pub outer_contour: Vec<u32>,
    /// Vertex indices of the inner defect edge, in order.
    pub inner_contour: Vec<u32>,
    /// Centre of the defect on the outer surface.
    pub defect_centre: Point3<f64>,
    cranium: Cranium,
    outline: Outline,
}

/// Triangulates the band between two closed rings given as (azimuth, vertex) sorted by azimuth.
fn zip_rings(a: &[(f64, u32)], b: &[(f64, u32)], faces: &mut Vec<[u32; 3]>) {
    let wrap = |r: &[(f64, u32)], i: usize| {
        let (ang, v) = r[i % r.len()];
        (ang + TAU * (i / r.len()) as f64, v)
    };
    let (mut i, mut j) = (0, 0);
    while i < a.len() || j < b.len() {
        let advance_a = j == b.len() || (i < a.len() && wrap(a, i + 1).0 < wrap(b, j + 1).0);
        if advance_a {
            faces.push([wrap(a, i).1, wrap(a, i + 1).1, wrap(b, j).1]);
            i += 1;
        } else {
            faces.push([wrap(a, i).1, wrap(b, j + 1).1, wrap(b, j).1]);
            j += 1;
        }
    }
}

/// Orients each face so that its normal agrees with `outward(centroid)`.
fn orient(
    vertices: &[Vector3<f64>],
    faces: &mut [[u32; 3]],
    outward: impl Fn(&Vector3<f64>) -> Vector3<f64>,
) {
    for f in faces.iter_mut() {
        let [a, b, c] = f.map(|i| vertices[i as usize]);
        let n = (b - a).cross(&(c - a));
        if n.dot(&outward(&((a + b + c) / 3.0))) < 0.0 {
            f.swap(1, 2);
        }
    }
}

/// Winds a consistently wound strip as a whole so that it meets `existing` (oriented) faces
/// along their shared edges in opposite directions, as a closed surface needs.
fn wind_against(existing: &[[u32; 3]], strip: &mut [[u32; 3]]) {
    let directed = |f: &[u32; 3]| [(f[0], f[1]), (f[1], f[2]), (f[2], f[0])];
    let edges: std::collections::HashSet<(u32, u32)> = existing.iter().flat_map(directed).collect();
    if strip.iter().flat_map(directed).any(|e| edges.contains(&e)) {
        strip.iter_mut().for_each(|f| f.swap(1, 2));
    }
}

impl Phantom {
    /// Generates the phantom (deterministic in `params`).
    pub fn generate(params: &PhantomParams) -> Phantom {
        let mut rng = ChaCha8Rng::seed_from_u64(params.seed);
        let semi_axes = Vector3::from(params.axes_mm) / 2.0;
        let bump_dirs: Vec<_> = (0..params.bumps).map(|_| random_unit(&mut rng)).collect();
        let bump_amps = (0..params.bumps)
            .map(|_| rng.random_range(-params.bump_amplitude_mm..=params.bump_amplitude_mm))
            .collect();
        let [w0, w1] = params.bump_width_rad;
        let bump_widths = (0..params.bumps)
            .map(|_| rng.random_range(w0..=w1))
            .collect();
        let mut cranium = Cranium {
            semi_axes,
            bump_dirs,
            bump_amps,
            bump_widths,
            ridge: None,
        };

        let [t0, t1] = params.defect_tilt_deg;
        let tilt = rng.random_range(t0..=t1).to_radians();
        let azimuth = rng.random_range(0.0..TAU);
        let axis = Vector3::new(
            tilt.sin() * azimuth.cos(),
            tilt.sin() * azimuth.sin(),
            tilt.cos(),
        );
        let (e1, e2) = tangent_basis(&axis);
        let mut harmonics: Vec<(f64, f64, f64)> = [2.0, 3.0, 4.0, 5.0, 7.0]
            .iter()
            .map(|&k: &f64| {
                let a = params.irregularity * rng.random_range(0.3..1.0) / (k / 2.0).sqrt();
                (k, a, rng.random_range(0.0..TAU))
            })
            .collect();
        let total: f64 = harmonics.iter().map(|h| h.1).sum();
        if total > 0.45 {
            harmonics.iter_mut().for_each(|h| h.1 *= 0.45 / total);
        }
        let phase = harmonics[0].2;
        let (harmonics, swirl_rate) = match params.shape {
            DefectShape::Irregular | DefectShape::NearRim => (harmonics, 0.0),
            DefectShape::Round => (Vec::new(), 0.0),
            DefectShape::Oval => (vec![(2.0, 0.2, phase)], 0.0),
            DefectShape::Peanut => (vec![(2.0, 0.33, phase)], 0.0),
            DefectShape::Hooked => (vec![(3.0, 0.35, phase)], 3.5),
        };
        let mut outline = Outline {
            axis,
            e1,
            e2,
            theta0: params.defect_radius_mm / cranium.radius(&axis),
            harmonics,
            swirl_rate,
        };
        if params.shape == DefectShape::NearRim {
            // Along the outline's widest azimuth, 5 mm past it; the axis itself is untouched.
            let (widest, theta_max) = (0..720)
                .map(|j| -PI + TAU * j as f64 / 720.0)
                .map(|psi| (psi, outline.theta_b(psi)))
                .fold((0.0, 0.0), |a, b| if b.1 > a.1 { b } else { a });
            let r = cranium.radius(&axis);
            cranium.ridge = Some(Ridge {
                pole: widest.cos() * e1 + widest.sin() * e2,
                offset_rad: theta_max + 5.0 / r,
                width_rad: 6.0 / r,
                height_mm: 4.0,
            });
        }
        if params.intact {
            outline.theta0 = 0.5 / cranium.radius(&axis);
            outline.harmonics.clear();
            outline.swirl_rate = 0.0;
        }

        let mean_r = (semi_axes.x + semi_axes.y + semi_axes.z) / 3.0;
        let h = params.edge_mm / mean_r;
        // Ring 0 is the outline itself, sampled at equal azimuth steps fine enough for its length.
        let contour_len: f64 = (0..2000)
            .map(|i| {
                let (p0, p1) = (
                    -PI + TAU * i as f64 / 2000.0,
                    -PI + TAU * (i + 1) as f64 / 2000.0,
                );
                (outline.direction(outline.theta_b(p1), p1)
                    - outline.direction(outline.theta_b(p0), p0))
                .norm()
            })
            .sum();
        let m0 = ((contour_len / h).round() as usize).max(12);
        let rings = ((PI - outline.theta0) / h).round().max(4.0) as usize;
        let mut dirs: Vec<Vector3<f64>> = Vec::new();
        let mut ring_members: Vec<Vec<(f64, u32)>> = Vec::new();
        for i in 0..rings {
            let s = i as f64 / rings as f64;
            let m = if i == 0 {
                m0
            } else {
                let theta_mid = outline.theta0 + s * (PI - outline.theta0);
                ((TAU * theta_mid.sin() / h).round() as usize).max(6)
            };
            let offset = if i % 2 == 1 { 0.5 } else { 0.0 };
            let mut ring = Vec::with_capacity(m);
            for j in 0..m {
                let psi = -PI + TAU * (j as f64 + offset) / m as f64;
                let theta = outline.theta_b(psi) + s * (PI - outline.theta_b(psi));
                ring.push((psi, dirs.len() as u32));
                dirs.push(outline.direction(theta, psi));
            }
            ring_members.push(ring);
        }
        let pole = dirs.len() as u32;
        dirs.push(-axis);
        let mut outer_faces = Vec::new();
        for w in ring_members.windows(2) {
            zip_rings(&w[0], &w[1], &mut outer_faces);
        }
        let last = ring_members.last().map(Vec::as_slice).unwrap_or_default();
        for k in 0..last.len() {
            outer_faces.push([last[k].1, last[(k + 1) % last.len()].1, pole]);
        }
        let outer: Vec<Vector3<f64>> = dirs.iter().map(|u| cranium.point(u)).collect();
        let normals: Vec<Vector3<f64>> = dirs.iter().map(|u| cranium.normal(u)).collect();
        orient(&outer, &mut outer_faces, |c| c.normalize());

        let nv = outer.len() as u32;
        let thickness = params.thickness_mm;
        let mut vertices: Vec<Vector3<f64>> = outer.clone();
        vertices.extend(outer.iter().zip(&normals).map(|(p, n)| p - thickness * n));
        let mut layers = vec![Layer::Outer; nv as usize];
        layers.extend(std::iter::repeat_n(Layer::Inner, nv as usize));
        let mut faces = outer_faces.clone();
        faces.extend(
            outer_faces
                .iter()
                .map(|f| [f[0] + nv, f[2] + nv, f[1] + nv]),
        );

        // Wall rows from the outer outline (row 0) to the inner outline (row K).
        let contour: Vec<u32> = ring_members[0].iter().map(|&(_, v)| v).collect();
        let k_rows = ((thickness / params.edge_mm).round() as usize).max(1);
        let mut rows: Vec<Vec<u32>> = vec![contour.clone()];
        for k in 1..k_rows {
            let row: Vec<u32> = contour
                .iter()
                .map(|&c| {
                    vertices.push(
                        outer[c as usize]
                            - (k as f64 / k_rows as f64) * thickness * normals[c as usize],
                    );
                    layers.push(Layer::Wall);
                    vertices.len() as u32 - 1
                })
                .collect();
            rows.push(row);
        }
        rows.push(contour.iter().map(|&c| c + nv).collect());
        let mut wall = Vec::new();
        for r in rows.windows(2) {
            let m = contour.len();
            for j in 0..m {
                let (a, b) = (r[0][j], r[0][(j + 1) % m]);
                let (c, d) = (r[1][(j + 1) % m], r[1][j]);
                wall.push([a, b, c]);
                wall.push([a, c, d]);
            }
        }
        // The wall faces out of the bone: into the defect, toward the defect axis.
        wind_against(&faces, &mut wall);
        faces.extend(wall);

        let defect_centre = Point3::from(cranium.point(&axis));
        Phantom {
            params: params.clone(),
            vertices: vertices.into_iter().map(Point3::from).collect(),
            faces,
            layers,
            outer_contour: contour.clone(),
            inner_contour: contour.iter().map(|&c| c + nv).collect(),
            defect_centre,
            cranium,
            outline,
        }
    }

    /// An oversized implant for this phantom: both tables of the skull within `radius_mm` of the
    /// defect centre (3-D distance), as a slab without side walls (vertices, faces). Call it on the
    /// intact phantom, whose tables span the defect.
    pub fn implant_slab(&self, radius_mm: f64) -> (Vec<Point3<f64>>, Vec<[u32; 3]>) {
        let keep: Vec<bool> = self
            .vertices
            .iter()
            .map(|v| (v - self.defect_centre).norm() <= radius_mm)
            .collect();
        let mut index = vec![u32::MAX; self.vertices.len()];
        let mut vertices = Vec::new();
        for (i, v) in self.vertices.iter().enumerate().filter(|(i, _)| keep[*i]) {
            index[i] = vertices.len() as u32;
            vertices.push(*v);
        }
        let faces = self
            .faces
            .iter()
            .map(|f| f.map(|i| index[i as usize]))
            .filter(|f| f.iter().all(|&i| i != u32::MAX))
            .collect();
        (vertices, faces)
    }

    /// Outer defect edge as points, mm.
    pub fn outer_contour_points(&self) -> Vec<Point3<f64>> {
        self.outer_contour
            .iter()
            .map(|&i| self.vertices[i as usize])
            .collect()
    }

    /// Simulates a scan of the outer surface around the defect, the defect itself left out (as
    /// the peer harness does); returns it in the scan frame with the true transform.
    pub fn scan(&self, params: &ScanParams) -> Scan {
        let mut rng = ChaCha8Rng::seed_from_u64(params.seed);
        let (points, faces, _) = self.outer_rings(params, &mut rng);
        let dirs: Vec<Vector3<f64>> = points.iter().map(|p| p.normalize()).collect();
        let keep: Vec<bool> = points
            .iter()
            .zip(&dirs)
            .map(|(p, u)| {
                (p - self.defect_centre.coords).norm() <= params.patch_radius_mm
                    && !self.outline.inside(u)
            })
            .collect();
        params.finish(points, faces, &keep, &mut rng)
    }

    /// Simulates a scan of an open defect, as in single-stage surgery: the outer surface around
    /// the defect, the defect wall down to the bone's thickness, and the floor (dura on the inner
    /// table's surface) inside it, one connected mesh. Use it with the intact skull
    /// ([`PhantomParams::intact`]) as the CT.
    pub fn defect_scan(&self, params: &ScanParams) -> Scan {
        let mut rng = ChaCha8Rng::seed_from_u64(params.seed);
        let r = self.cranium.radius(&self.outline.axis);
        let h = params.spacing_mm / r;
        let t = self.params.thickness_mm;
        let below =
            |u: &Vector3<f64>, depth: f64| self.cranium.point(u) - depth * self.cranium.normal(u);
        let columns = ((TAU * self.outline.theta0.sin() * 1.2 / h).round() as usize).max(24);
        let psis: Vec<f64> = (0..columns)
            .map(|j| -PI + TAU * j as f64 / columns as f64)
            .collect();
        let mut points: Vec<Vector3<f64>> = vec![below(&self.outline.axis, t)];
        let mut faces = Vec::new();
        let mut previous: Vec<(f64, u32)> = Vec::new();
        // Floor rings from the centre out to the outline, at the bone's depth.
        let floor_rings = ((self.outline.theta0 / h).round() as usize).max(2);
        for i in 1..=floor_rings {
            let s = i as f64 / floor_rings as f64;
            let m = if i == floor_rings {
                columns
            } else {
                ((columns as f64 * s).round() as usize).max(6)
            };
            let ring: Vec<(f64, u32)> = (0..m)
                .map(|j| {
                    let psi = if i == floor_rings {
                        psis[j]
                    } else {
                        -PI + TAU * (j as f64 + 0.5 * (i % 2) as f64) / m as f64
                    };
                    points.push(below(
                        &self.outline.direction(s * self.outline.theta_b(psi), psi),
                        t,
                    ));
                    (psi, points.len() as u32 - 1)
                })
                .collect();
            if previous.is_empty() {
                for k in 0..ring.len() {
                    faces.push([0, ring[k].1, ring[(k + 1) % ring.len()].1]);
                }
            } else {
                zip_rings(&previous, &ring, &mut faces);
            }
            previous = ring;
        }
        let radial = |c: &Vector3<f64>| c.normalize();
        orient(&points, &mut faces, radial);
        // Wall rows up to the rim, in the outline's columns; the wall faces the defect's axis.
        let floor_faces = faces.len();
        let rows = ((t / params.spacing_mm).round() as usize).max(2);
        for k in 1..=rows {
            let depth = t * (1.0 - k as f64 / rows as f64);
            let ring: Vec<(f64, u32)> = psis
                .iter()
                .map(|&psi| {
                    points.push(below(
                        &self.outline.direction(self.outline.theta_b(psi), psi),
                        depth,
                    ));
                    (psi, points.len() as u32 - 1)
                })
                .collect();
            zip_rings(&previous, &ring, &mut faces);
            previous = ring;
        }
        let (floor, wall) = faces.split_at_mut(floor_faces);
        wind_against(floor, wall);
        // The outer surface from the rim outward.
        let base = points.len() as u32;
        let (outer, outer_faces, first) = self.outer_rings(params, &mut rng);
        let first: Vec<(f64, u32)> = first.into_iter().map(|(psi, i)| (psi, i + base)).collect();
        let seam = faces.len();
        zip_rings(&previous, &first, &mut faces);
        points.extend(outer.iter().copied());
        orient(&points, &mut faces[seam..], radial);
        faces.extend(outer_faces.iter().map(|f| f.map(|i| i + base)));
        // Without the dura the floor (every point before the wall's first row) is not seen.
        let first_wall_point = 1
            + (1..=floor_rings)
                .map(|i| {
                    if i == floor_rings {
                        columns
                    } else {
                        ((columns as f64 * i as f64 / floor_rings as f64).round() as usize).max(6)
                    }
                })
                .sum::<usize>()
            - columns;
        let keep: Vec<bool> = points
            .iter()
            .enumerate()
            .map(|(i, p)| {
                (params.dura_visible || i >= first_wall_point)
                    && (p - self.defect_centre.coords).norm() <= params.patch_radius_mm + t
            })
            .collect();
        params.finish(points, faces, &keep, &mut rng)
    }

    /// Polar rings of the outer surface from the outline outward (from a random sub-step past it),
    /// each with as many points as its circumference needs; returns the points (CT frame, no
    /// noise), the outward faces and the first ring.
    #[allow(clippy::type_complexity)]
    fn outer_rings(
        &self,
        params: &ScanParams,
        rng: &mut ChaCha8Rng,
    ) -> (Vec<Vector3<f64>>, Vec<[u32; 3]>, Vec<(f64, u32)>) {
        let r = self.cranium.radius(&self.outline.axis);
        let h = params.spacing_mm / r;
        let theta_max = 2.0 * (params.patch_radius_mm / (2.0 * r)).asin().min(PI / 2.0) + 4.0 * h;
        let rings = ((theta_max - self.outline.theta0) / h).ceil().max(2.0) as usize;
        let sub_step = rng.random_range(0.0..1.0);
        let mut dirs = Vec::new();
        let mut members: Vec<Vec<(f64, u32)>> = Vec::new();
        for i in 0..rings {
            let m =
                ((TAU * (self.outline.theta0 + i as f64 * h).sin() / h).round() as usize).max(12);
            let offset = rng.random_range(0.0..1.0);
            let mut ring = Vec::with_capacity(m);
            for j in 0..m {
                let psi = -PI + TAU * (j as f64 + offset) / m as f64;
                let theta = self.outline.theta_b(psi) + (i as f64 + sub_step) * h;
                ring.push((psi, dirs.len() as u32));
                dirs.push(self.outline.direction(theta, psi));
            }
            members.push(ring);
        }
        let mut faces = Vec::new();
        for w in members.windows(2) {
            zip_rings(&w[0], &w[1], &mut faces);
        }
        let points: Vec<Vector3<f64>> = dirs.iter().map(|u| self.cranium.point(u)).collect();
        orient(&points, &mut faces, |c| c.normalize());
        let first = members.into_iter().next().unwrap_or_default();
        (points, faces, first)
    }
}

/// How the simulated scan is taken.
#[derive(Debug, Clone, PartialEq)]
pub struct ScanParams {
    /// Seed of the sampling, noise and pose.
    pub seed: u64,
    /// Patch radius around the defect centre (3-D distance), mm.
    pub patch_radius_mm: f64,
    /// Point spacing, mm.
    pub spacing_mm: f64,
    /// Gaussian noise per coordinate, mm.
    pub noise_mm: f64,
    /// True pose rotation drawn in [max/2, max], degrees.
    pub max_rotation_deg: f64,
    /// True pose translation drawn in [max/2, max], mm.
    pub max_translation_mm: f64,
    /// Whether [`Phantom::defect_scan`] sees the floor of the defect (the dura); without it the
    /// wall ends in the scan's inner rim, as when blood or fluid hides the dura.
    pub dura_visible: bool,
}

impl ScanParams {
    /// Crops to `keep`, adds this scan's noise and draws its true pose.
    fn finish(
        &self,
        points: Vec<Vector3<f64>>,
        faces: Vec<[u32; 3]>,
        keep: &[bool],
        rng: &mut ChaCha8Rng,
    ) -> Scan {
        finish(
            points,
            faces,
            keep,
            self.noise_mm,
            self.max_rotation_deg,
            self.max_translation_mm,
            rng,
        )
    }
}

impl Default for ScanParams {
    fn default() -> Self {
        Self {
            seed: 7,
            patch_radius_mm: 60.0,
            spacing_mm: 0.8,
            noise_mm: 0.05,
            max_rotation_deg: 15.0,
            max_translation_mm: 20.0,
            dura_visible: true,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    /// Signed volume of the phantom's mesh, mm³.
    fn signed_volume(p: &Phantom) -> f64 {
        p.faces
            .iter()
            .map(|f| {
                let [a, b, c] = f.map(|i| p.vertices[i as usize].coords);
                a.dot(&b.cross(&c)) / 6.0
            })
            .sum()
    }

    fn phantom() -> Phantom {
        Phantom::generate(&PhantomParams {
            edge_mm: 3.0,
            ..Default::default()
        })
    }

    #[test]
    fn phantom_is_watertight_outward_and_deterministic() {
        for shape in DefectShape::ALL {
            let p = Phantom::generate(&PhantomParams {
                edge_mm: 3.0,
                shape,
                ..Default::default()
            });
            assert_watertight_and_outward(&p);
        }
        let (p, again) = (phantom(), phantom());
        assert_eq!(again.vertices, p.vertices);
        assert_eq!(again.faces, p.faces);
    }

    /// The outline's points in the tangent plane at its centroid, and their polar angles about it.
    fn outline_angles(p: &Phantom) -> Vec<f64> {
        let pts: Vec<Vector3<f64>> = p.outer_contour_points().iter().map(|q| q.coords).collect();
        let c = pts.iter().sum::<Vector3<f64>>() / pts.len() as f64;
        let (e1, e2) = (p.outline.e1, p.outline.e2);
        pts.iter()
            .map(|q| (q - c).dot(&e2).atan2((q - c).dot(&e1)))
            .collect()
    }

    #[test]
    fn the_hooked_outline_is_not_star_shaped_and_the_others_are() {
        for shape in DefectShape::ALL {
            let p = Phantom::generate(&PhantomParams {
                edge_mm: 1.0,
                shape,
                ..Default::default()
            });
            let a = outline_angles(&p);
            let steps: Vec<f64> = (0..a.len())
                .map(|i| {
                    let d = a[(i + 1) % a.len()] - a[i];
                    (d + PI).rem_euclid(TAU) - PI
                })
                .collect();
            let backwards = steps.iter().filter(|&&d| d < 0.0).count();
            if shape == DefectShape::Hooked {
                assert!(
                    backwards > a.len() / 20,
                    "{shape:?}: only {backwards} of {} steps turn back",
                    a.len()
                );
            } else {
                assert_eq!(backwards, 0, "{shape:?} is star-shaped about its centroid");
            }
        }
    }

    #[test]
    fn the_near_rim_outline_runs_beside_a_strongly_curved_ridge() {
        let p = Phantom::generate(&PhantomParams {
            edge_mm: 1.0,
            shape: DefectShape::NearRim,
            ..Default::default()
        });
        let ridge = p.cranium.ridge.clone().expect("a ridge");
        // Second difference of the radius across the crest: curvature radius well under 20 mm,
        // against about 75 mm for the cranium, at 3 to 8 mm from the outline.
        let r = p.cranium.radius(&p.outline.axis);
        let crest = |d: f64| {
            let a = ridge.offset_rad + d;
            p.cranium
                .point(&(a.cos() * p.outline.axis + a.sin() * ridge.pole))
        };
        let h = 0.2 / r;
        let (a, b, c) = (crest(-h), crest(0.0), crest(h));
        let bend = (a + c - 2.0 * b).norm() / (0.2f64 * 0.2);
        assert!(
            1.0 / bend < 20.0,
            "ridge curvature radius {} mm",
            1.0 / bend
        );
        let gap = p
            .outer_contour_points()
            .iter()
            .map(|q| (q.coords - b).norm())
            .fold(f64::INFINITY, f64::min);
        assert!((3.0..8.0).contains(&gap), "crest {gap} mm from the outline");
    }

    fn assert_watertight_and_outward(p: &Phantom) {
        let mut edges: HashMap<(u32, u32), i32> = HashMap::new();
        for f in &p.faces {
            for k in 0..3 {
                *edges.entry((f[k], f[(k + 1) % 3])).or_default() += 1;
            }
        }
        for (&(a, b), &n) in &edges {
            assert_eq!(
                n, 1,
                "{:?}: edge {a}-{b} used {n} times in one direction",
                p.params.shape
            );
            assert_eq!(edges.get(&(b, a)), Some(&1), "edge {a}-{b} has no opposite");
        }
        let volume = signed_volume(p);
        assert!(volume > 0.0, "outward wound: volume {volume}");
        // Every face agrees with its layer's outward direction (the wall's with the bone's side).
        let wrong = p
            .faces
            .iter()
            .filter(|f| f.iter().all(|&i| p.layers[i as usize] == Layer::Outer))
            .filter(|f| {
                let [a, b, c] = f.map(|i| p.vertices[i as usize].coords);
                (b - a).cross(&(c - a)).dot(&a) <= 0.0
            })
            .count();
        assert_eq!(wrong, 0, "{:?}: outer faces wound inward", p.params.shape);
    }

    #[test]
    fn bone_volume_matches_thickness_times_area() {
        let p = phantom();
        let volume = signed_volume(&p);
        let outer_area: f64 = p
            .faces
            .iter()
            .filter(|f| f.iter().all(|&i| p.layers[i as usize] == Layer::Outer))
            .map(|f| {
                let [a, b, c] = f.map(|i| p.vertices[i as usize].coords);
                (b - a).cross(&(c - a)).norm() / 2.0
            })
            .sum();
        // A shell of thickness t under a surface of mean radius ~75 mm: V ~ A t (1 - t/R).
        let expected = outer_area * 6.0 * (1.0 - 6.0 / 75.0);
        assert!(
            (volume - expected).abs() / expected < 0.05,
            "{volume} vs {expected}"
        );
    }

    #[test]
    fn defect_scan_covers_floor_wall_and_outer_surface() {
        let p = phantom();
        let s = p.defect_scan(&ScanParams {
            noise_mm: 0.0,
            spacing_mm: 1.0,
            ..Default::default()
        });
        let inv = s.ct_to_scan.inverse();
        let (mut floor, mut outer) = (0, 0);
        for v in &s.vertices {
            let q = inv * v;
            let u = q.coords.normalize();
            let on_outer = (q.coords.norm() - p.cranium.radius(&u)).abs() < 1e-9;
            if p.outline.inside(&u) && !on_outer {
                floor += 1;
            }
            if on_outer && !p.outline.inside(&u) {
                outer += 1;
            }
        }
        assert!(floor > 500 && outer > 1000, "floor {floor} outer {outer}");
        // One connected, consistently wound mesh: every interior edge is used once each way.
        let mut edges: HashMap<(u32, u32), i32> = HashMap::new();
        for f in &s.faces {
            for k in 0..3 {
                *edges.entry((f[k], f[(k + 1) % 3])).or_default() += 1;
            }
        }
        assert!(
            edges.values().all(|&n| n == 1),
            "a directed edge is used twice: inconsistent winding"
        );
    }

    /// Regression: ring sizes were capped at four times the outline's, so a tiny outline (the
    /// intact skull) left 48 vertices per ring and chords millimetres off the surface.
    #[test]
    fn regression_intact_phantom_faces_follow_the_surface() {
        for params in [
            PhantomParams {
                edge_mm: 1.0,
                ..Default::default()
            }
            .intact(),
            PhantomParams {
                edge_mm: 1.0,
                ..Default::default()
            },
        ] {
            let p = Phantom::generate(&params);
            let worst = p
                .faces
                .iter()
                .filter(|f| f.iter().all(|&i| p.layers[i as usize] == Layer::Outer))
                .map(|f| {
                    let c = f
                        .iter()
                        .map(|&i| p.vertices[i as usize].coords)
                        .sum::<Vector3<f64>>()
                        / 3.0;
                    (p.cranium.radius(&c.normalize()) - c.norm()).abs()
                })
                .fold(0.0, f64::max);
            assert!(
                worst < 0.05,
                "a face centroid is {worst} mm off the surface"
            );
        }
    }

    #[test]
    fn intact_skull_keeps_the_bumps_and_the_axis() {
        let params = PhantomParams {
            edge_mm: 3.0,
            ..Default::default()
        };
        let (a, b) = (
            Phantom::generate(&params),
            Phantom::generate(&params.intact()),
        );
        assert_eq!(a.outline.axis, b.outline.axis);
        assert_eq!(a.cranium.bump_amps, b.cranium.bump_amps);
        assert!(b.outline.theta0 < 0.01);
    }

    #[test]
    fn scan_lies_on_the_outer_surface_under_the_true_pose() {
        let p = phantom();
        let s = p.scan(&ScanParams {
            noise_mm: 0.0,
            spacing_mm: 2.0,
            ..Default::default()
        });
        assert!(s.vertices.len() > 1000);
        let inv = s.ct_to_scan.inverse();
        for v in &s.vertices {
            let q = inv * v;
            let u = q.coords.normalize();
            assert!((q.coords.norm() - p.cranium.radius(&u)).abs() < 1e-9);
            assert!((q - p.defect_centre).norm() <= 60.0 + 1e-9);
            assert!(!p.outline.inside(&u));
        }
    }
}
