//! Robust point-to-plane ICP of a scan onto the CT outer table.
//!
//! Each iteration matches every scan point (mapped by the current pose) to its nearest target vertex
//! (k-d tree), keeps the pair when it is within the distance gate and the normals agree within
//! `max_normal_angle_deg`, and weights its point-to-plane residual `r = n . (T p - q)` with Tukey's
//! biweight at a scale from the residuals' median absolute deviation. The weighted Gauss-Newton step
//! over the six pose parameters is solved about the matches' centroid (well conditioned) and applied
//! on the left. Work is spread over all cores.
//!
//! Coarse to fine: the first levels use a random subset of the scan (a prefix of a seeded shuffle)
//! until the pose settles; the last level uses every point until the pose step itself is below the
//! tolerances (rotation and translation), which is the convergence rule. The result is refused (an
//! error with the figures) when the overlap or the residual is implausible, when the problem is
//! ill-conditioned (a featureless scan), or when the iteration cap is reached first.

use nalgebra::{Matrix6, Point3, Rotation3, Vector3, Vector6};
use rayon::prelude::*;
use serde::Serialize;

use crate::frames::{Ct, Rigid, Scan};
use crate::mesh::TriMesh;
use crate::mesh::adjacency::{Csr, vertex_faces};
use crate::spatial::PointIndex;
use crate::stats::median;

/// The target: the outer-table surface (vertices, triangles), indexed.
///
/// A query finds the closest point on the triangles around the nearest vertex: the residual is the
/// distance to that triangle's plane, so the objective is the distance to the mesh itself (no
/// curvature bias from a vertex's tangent plane, and creases such as the defect rim keep the normals
/// of their own faces). Between iterations the pose moves little, so each scan point first tries
/// the face it matched last time: when its projection still falls inside that face, that is the
/// answer, at the cost of one barycentric test.
pub struct IcpTarget {
    mesh: TriMesh,
    faces: Vec<FaceFrame>,
    rings: Csr,
    index: PointIndex,
    spacing_mm: f64,
    longest_edge_mm: f64,
}

/// A triangle prepared for projections: corner, edges, unit normal, inverse Gram terms.
#[derive(Clone, Copy)]
struct FaceFrame {
    a: Vector3<f64>,
    e0: Vector3<f64>,
    e1: Vector3<f64>,
    normal: Vector3<f64>,
    d00: f64,
    d01: f64,
    d11: f64,
    inv_den: f64,
}

impl FaceFrame {
    fn new([a, b, c]: [Point3<f64>; 3]) -> Self {
        let (e0, e1) = (b - a, c - a);
        let (d00, d01, d11) = (e0.dot(&e0), e0.dot(&e1), e1.dot(&e1));
        let den = d00 * d11 - d01 * d01;
        Self {
            a: a.coords,
            e0,
            e1,
            normal: e0
                .cross(&e1)
                .try_normalize(0.0)
                .unwrap_or_else(Vector3::zeros),
            d00,
            d01,
            d11,
            inv_den: if den > 0.0 { 1.0 / den } else { 0.0 },
        }
    }

    /// The point of the triangle closest to `p` (Ericson, Real-Time Collision Detection, 5.1.5).
    fn closest_point(&self, p: &Point3<f64>) -> Point3<f64> {
        let a = self.a;
        let (ab, ac) = (self.e0, self.e1);
        let ap = p.coords - a;
        let (d1, d2) = (ab.dot(&ap), ac.dot(&ap));
        if d1 <= 0.0 && d2 <= 0.0 {
            return Point3::from(a);
        }
        let bp = ap - ab;
        let (d3, d4) = (ab.dot(&bp), ac.dot(&bp));
        if d3 >= 0.0 && d4 <= d3 {
            return Point3::from(a + ab);
        }
        let vc = d1 * d4 - d3 * d2;
        if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
            return Point3::from(a + ab * (d1 / (d1 - d3)));
        }
        let cp = ap - ac;
        let (d5, d6) = (ab.dot(&cp), ac.dot(&cp));
        if d6 >= 0.0 && d5 <= d6 {
            return Point3::from(a + ac);
        }
        let vb = d5 * d2 - d1 * d6;
        if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
            return Point3::from(a + ac * (d2 / (d2 - d6)));
        }
        let va = d3 * d6 - d5 * d4;
        if va <= 0.0 && d4 - d3 >= 0.0 && d5 - d6 >= 0.0 {
            return Point3::from(a + ab + (ac - ab) * ((d4 - d3) / ((d4 - d3) + (d5 - d6))));
        }
        let denom = 1.0 / (va + vb + vc);
        Point3::from(a + ab * (vb * denom) + ac * (vc * denom))
    }

    /// The projection of `p` onto the face's plane when it falls inside the face.
    fn project_inside(&self, p: &Point3<f64>) -> Option<Point3<f64>> {
        let q = p.coords - self.a;
        let (d20, d21) = (q.dot(&self.e0), q.dot(&self.e1));
        let v = (self.d11 * d20 - self.d01 * d21) * self.inv_den;
        let w = (self.d00 * d21 - self.d01 * d20) * self.inv_den;
        (v >= 0.0 && w >= 0.0 && v + w <= 1.0 && self.inv_den > 0.0)
            .then(|| Point3::from(self.a + v * self.e0 + w * self.e1))
    }
}

/// Points in a run that pass the face found on to the next, in [`IcpTarget::signed_distances`]
/// and in the ICP's matching.
const HINT_RUN: usize = 4096;
/// Farthest from a face's plane that a point may lie for the face before it to answer, mm.
const HINT_REACH_MM: f64 = 0.5;

/// The closest point of the target to a query.
struct Closest {
    point: Point3<f64>,
    normal: Vector3<f64>,
    face: u32,
}

impl Closest {
    /// The signed distance of `p` to it (positive on its normal's side) and the point.
    fn signed(&self, p: &Point3<f64>) -> (f64, Point3<f64>) {
        (self.normal.dot(&(p - self.point)), self.point)
    }
}

impl IcpTarget {
    /// Indexes a target surface (CT frame); `None` without vertices or faces.
    pub fn new(mesh: TriMesh) -> Option<Self> {
        if mesh.faces.is_empty() {
            return None;
        }
        let index = PointIndex::new(&mesh.vertices).ok()?;
        let faces = (0..mesh.faces.len())
            .map(|f| FaceFrame::new(mesh.triangle(f)))
            .collect();
        let rings = vertex_faces(&mesh);
        let spacing_mm = match mesh.median_edge_length() {
            e if e > 0.0 => e,
            _ => 1.0,
        };
        let longest_edge_mm = (0..mesh.faces.len())
            .flat_map(|f| {
                let [a, b, c] = mesh.triangle(f);
                [(b - a).norm(), (c - b).norm(), (a - c).norm()]
            })
            .fold(0.0, f64::max);
        Some(Self {
            mesh,
            faces,
            rings,
            index,
            spacing_mm,
            longest_edge_mm,
        })
    }

    /// Number of target vertices.
    pub fn len(&self) -> usize {
        self.mesh.vertices.len()
    }

    /// Whether the target is empty (never true for a constructed target).
    pub fn is_empty(&self) -> bool {
        self.mesh.vertices.is_empty()
    }

    /// Median edge length of the target, mm.
    pub fn spacing_mm(&self) -> f64 {
        self.spacing_mm
    }

    /// Signed distance from `p` to the surface (positive on the side its normals point to) and the
    /// closest point.
    pub fn signed_distance(&self, p: &Point3<f64>) -> Option<(f64, Point3<f64>)> {
        Some(self.closest(p, &Vector3::zeros(), -2.0, None)?.signed(p))
    }

    /// [`IcpTarget::signed_distance`] of each of `points`, in parallel. Points next to each other
    /// in the list lie near each other (a scan's vertices): each first tries the face the point
    /// before it found, and takes it when it projects into that face within
    /// 0.5 mm of its plane (there no other face is nearer by more than a few
    /// micrometres on a skull's curvature); else it asks the index.
    pub fn signed_distances(&self, points: &[Point3<f64>]) -> Vec<Option<(f64, Point3<f64>)>> {
        points
            .par_chunks(HINT_RUN)
            .flat_map_iter(|run| {
                let mut hint: Option<u32> = None;
                run.iter().map(move |p| {
                    let hinted = hint
                        .and_then(|f| self.inside_face(p, f))
                        .filter(|c| (p - c.point).norm() <= HINT_REACH_MM);
                    let c = hinted.or_else(|| self.closest(p, &Vector3::zeros(), -2.0, None))?;
                    hint = Some(c.face);
                    Some(c.signed(p))
                })
            })
            .collect()
    }

    /// Unit normal of the surface triangle closest to `p`.
    pub fn normal_at(&self, p: &Point3<f64>) -> Option<Vector3<f64>> {
        self.closest(p, &Vector3::zeros(), -2.0, None)
            .map(|c| c.normal)
    }

    /// A distance `p` lies at least from every face of the target: its nearest vertex's, less
    /// the longest edge (each point of a triangle lies within its longest edge of each corner).
    fn distance_lower_bound(&self, p: &Point3<f64>) -> f64 {
        self.index.nearest(p).1.sqrt() - self.longest_edge_mm
    }

    /// The projection of `p` onto face `f`'s plane, when it falls inside the face.
    fn inside_face(&self, p: &Point3<f64>, f: u32) -> Option<Closest> {
        let frame = &self.faces[f as usize];
        frame.project_inside(p).map(|point| Closest {
            point,
            normal: frame.normal,
            face: f,
        })
    }

    /// The closest point on the target among faces whose normal is within the angle of
    /// `direction` (`cos_max`): inside the face `hint` if `p` still projects into it, else on the
    /// triangles around the vertex nearest to `p`.
    fn closest(
        &self,
        p: &Point3<f64>,
        direction: &Vector3<f64>,
        cos_max: f64,
        hint: Option<u32>,
    ) -> Option<Closest> {
        let compatible = |f: u32| self.faces[f as usize].normal.dot(direction) >= cos_max;
        if let Some(c) = hint
            .filter(|&f| compatible(f))
            .and_then(|f| self.inside_face(p, f))
        {
            return Some(c);
        }
        let on_ring = |j: u32| {
            self.rings
                .row(j)
                .iter()
                .filter(|&&f| compatible(f))
                .map(|&f| {
                    let point = self.faces[f as usize].closest_point(p);
                    (f, point, (p - point).norm_squared())
                })
                .min_by(|x, y| x.2.total_cmp(&y.2))
        };
        // Near a crease (the defect rim) the nearest vertex may carry only faces of the other side:
        // then look around the next nearest vertices.
        on_ring(self.index.nearest(p).0)
            .or_else(|| {
                self.index
                    .nearest_k(p, 6)
                    .into_iter()
                    .skip(1)
                    .filter_map(on_ring)
                    .min_by(|x, y| x.2.total_cmp(&y.2))
            })
            .map(|(f, point, _)| Closest {
                point,
                normal: self.faces[f as usize].normal,
                face: f,
            })
    }
}

/// Parameters of the ICP.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct IcpParams {
    /// Largest distance of a correspondence at the start, mm.
    pub max_correspondence_mm: f64,
    /// Largest angle between matched normals, degrees.
    pub max_normal_angle_deg: f64,
    /// Iteration cap over all levels.
    pub max_iterations: usize,
    /// Convergence: rotation step below this, radians.
    pub rotation_tolerance_rad: f64,
    /// Convergence: translation step below this, mm.
    pub translation_tolerance_mm: f64,
    /// Points of the coarse levels (prefixes of one random shuffle), run in turn before the level
    /// with every point: each brings the pose into the next one's basin at a fraction of its cost.
    pub subset_points: [usize; 2],
    /// Refuse a result where fewer scan points than this fraction found a match.
    pub min_overlap: f64,
    /// Refuse a result whose inlier RMS residual is above this, mm.
    pub max_rms_mm: f64,
    /// Refuse a result whose predicted uncertainty (one sigma, worst direction, at the patch
    /// radius) is above this, mm: the surface does not pin the pose down.
    pub max_uncertainty_mm: f64,
    /// Seed of the subset shuffle.
    pub seed: u64,
}

impl Default for IcpParams {
    fn default() -> Self {
        Self {
            max_correspondence_mm: 5.0,
            max_normal_angle_deg: 45.0,
            max_iterations: 100,
            rotation_tolerance_rad: 5e-5,
            translation_tolerance_mm: 1e-3,
            subset_points: [10_000, 80_000],
            min_overlap: 0.3,
            max_rms_mm: 0.5,
            max_uncertainty_mm: 0.05,
            seed: 0x6b65_7266,
        }
    }
}

/// Why the ICP stopped successfully.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum StopReason {
    /// The pose step fell below both tolerances on the full point set.
    Converged,
}

/// A registration that passed every check.
#[derive(Debug, Clone, Serialize)]
pub struct IcpResult {
    /// The scan -> CT transform.
    #[serde(skip)]
    pub transform: Rigid<Scan, Ct>,
    /// RMS of the inliers' point-to-plane residuals, mm.
    pub rms_mm: f64,
    /// Fraction of scan points with a correspondence (inliers) at the end.
    pub overlap: f64,
    /// Inlier count at the end.
    pub inliers: usize,
    /// Iterations over all levels.
    pub iterations: usize,
    /// Robust residual scale at the end (1.4826 MAD), mm.
    pub residual_scale_mm: f64,
    /// Ratio of the smallest to the largest eigenvalue of the scaled normal matrix.
    pub conditioning: f64,
    /// Predicted pose uncertainty: one sigma of the displacement, in the worst direction, of a
    /// point at the patch radius (residual scale over the root of the smallest eigenvalue), mm.
    pub uncertainty_mm: f64,
    /// Why it stopped.
    pub stop: StopReason,
    /// Every iteration, in order.
    pub history: Vec<Iteration>,
}

/// One ICP iteration, for reports.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Iteration {
    /// Scan points used.
    pub points: usize,
    /// Rotation of the pose step, degrees.
    pub rotation_step_deg: f64,
    /// Translation of the pose step, mm.
    pub translation_step_mm: f64,
    /// Correspondences with non-zero weight.
    pub inliers: usize,
    /// Robust residual scale, mm.
    pub residual_scale_mm: f64,
    /// Correspondence distance gate used, mm.
    pub gate_mm: f64,
}

/// Why the ICP refused to return a pose.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub enum IcpError {
    /// Not enough scan or target points.
    TooFewPoints {
        /// Scan points.
        scan: usize,
        /// Target points.
        target: usize,
    },
    /// Too few scan points found a correspondence: the scan does not overlap the CT here.
    NoOverlap {
        /// Fraction that matched.
        overlap: f64,
        /// Required fraction.
        required: f64,
    },
    /// The residual is implausibly large for a correct registration.
    ImplausibleResidual {
        /// Inlier RMS, mm.
        rms_mm: f64,
        /// Limit, mm.
        limit_mm: f64,
    },
    /// The surface does not pin down all six degrees of freedom (e.g. a plane or a sphere).
    IllConditioned {
        /// Predicted uncertainty, mm (see [`IcpResult::uncertainty_mm`]).
        uncertainty_mm: f64,
        /// Limit, mm.
        limit_mm: f64,
    },
    /// The pose was still moving when the iteration cap was reached.
    NotConverged {
        /// Iterations run.
        iterations: usize,
        /// Last rotation step, degrees.
        last_rotation_step_deg: f64,
        /// Last translation step, mm.
        last_translation_step_mm: f64,
        /// The last step was within a hundred times the tolerances: the pose was close
        /// and still sliding slowly, not lost.
        creeping: bool,
    },
}

impl std::fmt::Display for IcpError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            IcpError::TooFewPoints { scan, target } => write!(
                f,
                "registration needs points: the scan has {scan} and the CT outer table {target}"
            ),
            IcpError::NoOverlap { overlap, required } => write!(
                f,
                "registration refused: only {:.1} % of the scan matched the CT (at least {:.0} % required); \
                 check the landmarks, that the scan shows this skull and that it is not mirrored",
                overlap * 100.0,
                required * 100.0
            ),
            IcpError::ImplausibleResidual { rms_mm, limit_mm } => write!(
                f,
                "registration refused: residual RMS {rms_mm:.3} mm exceeds {limit_mm:.3} mm; \
                 the scan does not fit the CT (wrong landmarks, wrong patient, or moved tissue)"
            ),
            IcpError::IllConditioned {
                uncertainty_mm,
                limit_mm,
            } => write!(
                f,
                "registration refused: the scanned surface does not pin the pose down (predicted uncertainty \
                 {uncertainty_mm:.3} mm, limit {limit_mm:.3} mm); scan a larger area with more shape"
            ),
            IcpError::NotConverged {
                iterations,
                last_rotation_step_deg,
                last_translation_step_mm,
                creeping: true,
            } => write!(
                f,
                "registration did not converge in {iterations} iterations: the pose was close and still \
                 creeping (last step {last_rotation_step_deg:.2e} deg, {last_translation_step_mm:.2e} mm), \
                 sliding along a direction the scanned surface barely pins down (a smooth, near-spherical \
                 or flat patch). Scan a larger area with more shape (edges, changes of curvature)"
            ),
            IcpError::NotConverged {
                iterations,
                last_rotation_step_deg,
                last_translation_step_mm,
                creeping: false,
            } => write!(
                f,
                "registration did not converge in {iterations} iterations (last step {last_rotation_step_deg:.2e} deg, \
                 {last_translation_step_mm:.2e} mm): the initial pose is too far off. Check the landmarks (scan and \
                 CT columns swapped, CT points taken in another frame) and that the scan is of this skull and not \
                 mirrored; or start closer"
            ),
        }
    }
}

impl std::error::Error for IcpError {}

/// One correspondence: scan point mapped to CT, target point and normal, residual.
#[derive(Clone, Copy)]
struct Pair {
    p: Vector3<f64>,
    n: Vector3<f64>,
    r: f64,
}

/// The outcome of one linearization.
struct Step {
    delta: Rigid<Ct, Ct>,
    /// The point `delta` turns about, CT frame.
    centre: Vector3<f64>,
    rotation_rad: f64,
    translation_mm: f64,
    inliers: usize,
    rms_mm: f64,
    scale_mm: f64,
    conditioning: f64,
    uncertainty_mm: f64,
}

/// How far the pose has moved over a level's steps, as two sums from which a bound on any
/// point's displacement follows: a step turning by `theta` about `c` and moving by `t` displaces
/// a point `p` (CT frame) by at most `theta (|p| + |c|) + |t|`.
#[derive(Debug, Clone, Copy, Default)]
struct Moved {
    /// Sum of the steps' angles, radians.
    turned_rad: f64,
    /// Sum of `theta |c| + |t|`, mm.
    shifted_mm: f64,
}

impl Moved {
    fn add(&mut self, step: &Step) {
        self.turned_rad += step.rotation_rad;
        self.shifted_mm += step.rotation_rad * step.centre.norm() + step.translation_mm;
    }

    /// The most a point now at `p` can have moved since the pose had moved by `then`, mm (its
    /// distance from the origin changed by no more than that, 1 mm allowed for it).
    fn since(&self, then: Moved, p: &Point3<f64>) -> f64 {
        (self.turned_rad - then.turned_rad) * (p.coords.norm() + 1.0)
            + (self.shifted_mm - then.shifted_mm)
    }
}

/// What a level's earlier steps learnt of one scan point.
#[derive(Debug, Clone, Copy)]
struct Memory {
    /// The face it matched last (`u32::MAX`: none yet): most points still project into it.
    face: u32,
    /// When the gate rejected it: its distance to the target then (or a lower bound on it), and
    /// how far the pose had moved by then. A point that cannot have come within the gate since
    /// is not matched again (the scan over the open defect, or past the CT, is most of what
    /// misses its last face).
    beyond: Option<(f64, Moved)>,
}

impl Default for Memory {
    fn default() -> Self {
        Self {
            face: u32::MAX,
            beyond: None,
        }
    }
}

impl Memory {
    /// Whether the point, now at `p`, is still farther than `gate_mm` from the target.
    fn still_beyond(&self, p: &Point3<f64>, moved: Moved, gate_mm: f64) -> bool {
        self.beyond
            .is_some_and(|(distance_mm, then)| distance_mm - moved.since(then, p) > gate_mm)
    }
}

/// A reproducible shuffle (SplitMix64 keys), so level subsets are uniform random prefixes.
fn shuffled(n: usize, seed: u64) -> Vec<u32> {
    let mut keyed: Vec<(u64, u32)> = (0..n as u32)
        .map(|i| {
            let mut z = seed.wrapping_add(u64::from(i).wrapping_mul(0x9e37_79b9_7f4a_7c15));
            z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
            (z ^ (z >> 31), i)
        })
        .collect();
    keyed.sort_unstable();
    keyed.into_iter().map(|(_, i)| i).collect()
}

/// Registers `scan` (with unit normals, scan frame) onto `target`, starting from `initial`.
pub fn register(
    scan: &[Point3<f64>],
    scan_normals: &[Vector3<f64>],
    target: &IcpTarget,
    initial: Rigid<Scan, Ct>,
    params: &IcpParams,
) -> Result<IcpResult, IcpError> {
    if scan.len() < 6 || target.len() < 6 || scan_normals.len() != scan.len() {
        return Err(IcpError::TooFewPoints {
            scan: scan.len(),
            target: target.len(),
        });
    }
    let order = shuffled(scan.len(), params.seed);
    let natural: Vec<u32> = (0..scan.len() as u32).collect();
    let mut levels: Vec<usize> = params
        .subset_points
        .iter()
        .map(|&count| count.max(100))
        .filter(|&count| count < scan.len())
        .collect();
    levels.push(scan.len());

    let cos_max = params.max_normal_angle_deg.to_radians().cos();
    let mut pose = initial;
    let mut gate = params.max_correspondence_mm;
    let mut iterations = 0;
    let mut last = (f64::INFINITY, f64::INFINITY);
    let mut last_uncertainty = 0.0;
    let mut history = Vec::new();
    for (level, &count) in levels.iter().enumerate() {
        let final_level = level + 1 == levels.len();
        // A coarse level only brings the pose into the basin of the next one.
        let factor = if final_level { 1.0 } else { NEAR_FACTOR };
        // A coarse level is a random subset; the full level keeps the scan's own order, which is
        // spatially coherent and so keeps the nearest-neighbour queries cache-friendly.
        let subset = if final_level {
            &natural[..]
        } else {
            &order[..count]
        };
        let mut memory = vec![Memory::default(); count];
        let mut moved = Moved::default();
        loop {
            if iterations >= params.max_iterations {
                // A pose that keeps sliding along a direction the surface does not constrain is
                // reported as what it is.
                if last_uncertainty > params.max_uncertainty_mm {
                    return Err(IcpError::IllConditioned {
                        uncertainty_mm: last_uncertainty,
                        limit_mm: params.max_uncertainty_mm,
                    });
                }
                return Err(not_converged(iterations, last, params));
            }
            iterations += 1;
            let step = linearize(
                scan,
                scan_normals,
                subset,
                &mut memory,
                moved,
                target,
                &pose,
                gate,
                cos_max,
            )
            .ok_or(IcpError::NoOverlap {
                overlap: 0.0,
                required: params.min_overlap,
            })?;
            pose = step.delta * pose;
            moved.add(&step);
            last = (step.rotation_rad, step.translation_mm);
            // What the geometry alone allows (residuals at the noise floor): a pose still far off
            // has large residuals, which must not read as an ill-conditioned surface.
            last_uncertainty =
                step.uncertainty_mm * NOISE_FLOOR_MM / step.scale_mm.max(NOISE_FLOOR_MM);
            history.push(Iteration {
                points: count,
                rotation_step_deg: step.rotation_rad.to_degrees(),
                translation_step_mm: step.translation_mm,
                inliers: step.inliers,
                residual_scale_mm: step.scale_mm,
                gate_mm: gate,
            });
            // The gate follows the residual scale once the pose is close: nothing beyond a few
            // vertex spacings plus six robust sigmas is a true correspondence.
            gate = gate.min(2.0 * target.spacing_mm + 6.0 * step.scale_mm);
            let converged = step.rotation_rad < factor * params.rotation_tolerance_rad
                && step.translation_mm < factor * params.translation_tolerance_mm;
            if converged && final_level {
                let overlap = step.inliers as f64 / count as f64;
                if overlap < params.min_overlap {
                    return Err(IcpError::NoOverlap {
                        overlap,
                        required: params.min_overlap,
                    });
                }
                if step.uncertainty_mm.is_nan() || step.uncertainty_mm > params.max_uncertainty_mm {
                    return Err(IcpError::IllConditioned {
                        uncertainty_mm: step.uncertainty_mm,
                        limit_mm: params.max_uncertainty_mm,
                    });
                }
                if step.rms_mm > params.max_rms_mm {
                    return Err(IcpError::ImplausibleResidual {
                        rms_mm: step.rms_mm,
                        limit_mm: params.max_rms_mm,
                    });
                }
                return Ok(IcpResult {
                    transform: pose,
                    rms_mm: step.rms_mm,
                    overlap,
                    inliers: step.inliers,
                    iterations,
                    residual_scale_mm: step.scale_mm,
                    conditioning: step.conditioning,
                    uncertainty_mm: step.uncertainty_mm,
                    stop: StopReason::Converged,
                    history,
                });
            }
            if converged {
                break;
            }
        }
    }
    Err(not_converged(iterations, last, params))
}

/// A step within this many times the tolerances: the pose is in the final basin. The coarse
/// level stops there; a capped run that far along was creeping, not lost.
const NEAR_FACTOR: f64 = 100.0;

/// The iteration cap's error after `iterations`, the last step `(rotation rad, translation mm)`.
fn not_converged(iterations: usize, last: (f64, f64), params: &IcpParams) -> IcpError {
    IcpError::NotConverged {
        iterations,
        last_rotation_step_deg: last.0.to_degrees(),
        last_translation_step_mm: last.1,
        creeping: last.0 < NEAR_FACTOR * params.rotation_tolerance_rad
            && last.1 < NEAR_FACTOR * params.translation_tolerance_mm,
    }
}

/// No scanner is better than this, mm: the residual scale's floor in the predicted uncertainty.
const NOISE_FLOOR_MM: f64 = 0.02;

/// Correspondences per chunk of the ICP's sums (fixed, so the sums are deterministic).
const REDUCTION_CHUNK: usize = 4096;

/// Largest rotation of one ICP step, radians (1 degree).
const MAX_STEP_RAD: f64 = core::f64::consts::PI / 180.0;
/// Largest translation of one ICP step, mm.
const MAX_STEP_MM: f64 = 2.0;

/// One scan point `p` (its normal `direction`, both in the CT frame) matched to the target:
/// its pair, or none where no face within the gate faces its way. `memory` is the point's own
/// (its last face, tried first, and when the gate last rejected it); `before`, a face to try
/// when it has none yet.
#[allow(clippy::too_many_arguments)]
fn match_point(
    p: Point3<f64>,
    direction: Vector3<f64>,
    memory: &mut Memory,
    before: Option<u32>,
    moved: Moved,
    target: &IcpTarget,
    gate: f64,
    cos_max: f64,
) -> Option<Pair> {
    if memory.still_beyond(&p, moved, gate) {
        return None;
    }
    let hint = (memory.face != u32::MAX).then_some(memory.face).or(before);
    let Some(c) = target.closest(&p, &direction, cos_max, hint) else {
        // No face near it faces its way (the scan over the open defect, mostly): where
        // no face at all lies within the gate, none will until the pose has moved it.
        let lower = target.distance_lower_bound(&p);
        if lower > gate {
            memory.beyond = Some((lower, moved));
        }
        return None;
    };
    memory.face = c.face;
    let distance2 = (p - c.point).norm_squared();
    if distance2 > gate * gate {
        memory.beyond = Some((distance2.sqrt(), moved));
        return None;
    }
    memory.beyond = None;
    Some(Pair {
        p: p.coords,
        n: c.normal,
        r: c.signed(&p).0,
    })
}

/// Matches the subset, weights the residuals and solves one Gauss-Newton step.
#[allow(clippy::too_many_arguments)]
fn linearize(
    scan: &[Point3<f64>],
    scan_normals: &[Vector3<f64>],
    subset: &[u32],
    memory: &mut [Memory],
    moved: Moved,
    target: &IcpTarget,
    pose: &Rigid<Scan, Ct>,
    gate: f64,
    cos_max: f64,
) -> Option<Step> {
    // A point with no face of its own yet tries the face the point before it in its run
    // matched: the full level keeps the scan's order, where neighbours lie side by side.
    let pairs: Vec<Pair> = subset
        .par_chunks(HINT_RUN)
        .zip(memory.par_chunks_mut(HINT_RUN))
        .flat_map_iter(|(run, memories)| {
            let mut before: Option<u32> = None;
            run.iter().zip(memories).filter_map(move |(&i, memory)| {
                let pair = match_point(
                    pose.apply(&scan[i as usize]),
                    pose.apply_vector(&scan_normals[i as usize]),
                    memory,
                    before,
                    moved,
                    target,
                    gate,
                    cos_max,
                );
                if memory.face != u32::MAX {
                    before = Some(memory.face);
                }
                pair
            })
        })
        .collect();
    if pairs.len() < 6 {
        return None;
    }
    let mut abs: Vec<f64> = pairs.iter().map(|q| q.r.abs()).collect();
    let scale = (1.4826 * median(&mut abs)?).max(1e-4);
    let c = 4.685 * scale;
    let weight = |r: f64| {
        let u = r / c;
        if u.abs() >= 1.0 {
            0.0
        } else {
            (1.0 - u * u).powi(2)
        }
    };
    // Sums run over fixed chunks in order, so the result does not depend on how the threads
    // split the work: the same inputs give the same pose to the last bit.
    let (sw, sp) = pairs
        .par_chunks(REDUCTION_CHUNK)
        .map(|chunk| {
            chunk.iter().fold((0.0, Vector3::zeros()), |(sw, sp), q| {
                let w = weight(q.r);
                (sw + w, sp + w * q.p)
            })
        })
        .collect::<Vec<_>>()
        .into_iter()
        .fold((0.0, Vector3::zeros()), |a, b| (a.0 + b.0, a.1 + b.1));
    if sw <= 0.0 {
        return None;
    }
    let centre = sp / sw;
    // Rotation columns scaled by the patch radius so the conditioning compares like with like.
    let radius = (pairs
        .iter()
        .map(|q| (q.p - centre).norm_squared())
        .sum::<f64>()
        / pairs.len() as f64)
        .sqrt()
        .max(1.0);
    let zero = || {
        (
            Matrix6::<f64>::zeros(),
            Vector6::<f64>::zeros(),
            0usize,
            0.0f64,
        )
    };
    let (h, g, inliers, sq) = pairs
        .par_chunks(REDUCTION_CHUNK)
        .map(|chunk| {
            chunk
                .iter()
                .fold(zero(), |(mut h, mut g, mut n, mut sq), q| {
                    let w = weight(q.r);
                    if w > 0.0 {
                        let a = (q.p - centre).cross(&q.n) / radius;
                        let j = Vector6::new(a.x, a.y, a.z, q.n.x, q.n.y, q.n.z);
                        h += w * j * j.transpose();
                        g += w * q.r * j;
                        n += 1;
                        sq += q.r * q.r;
                    }
                    (h, g, n, sq)
                })
        })
        .collect::<Vec<_>>()
        .into_iter()
        .fold(zero(), |a, b| (a.0 + b.0, a.1 + b.1, a.2 + b.2, a.3 + b.3));
    let eigen = h.symmetric_eigen().eigenvalues;
    let (min_e, max_e) = eigen.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), &e| {
        (lo.min(e), hi.max(e))
    });
    let conditioning = if max_e > 0.0 { min_e / max_e } else { 0.0 };
    let x = h.cholesky()?.solve(&(-g));
    // A trust region: no step turns by more than 1 degree or moves by more than 2 mm. Far from
    // the solution the linearization is poor, and the correspondences a misaligned scan finds in
    // an open defect (wall and dura, which the intact CT lacks) would throw an undamped step off.
    let (omega, t) = (
        Vector3::new(x[0], x[1], x[2]) / radius,
        Vector3::new(x[3], x[4], x[5]),
    );
    let shrink = 1.0f64
        .min(MAX_STEP_RAD / omega.norm().max(1e-300))
        .min(MAX_STEP_MM / t.norm().max(1e-300));
    let (omega, t) = (omega * shrink, t * shrink);
    let rotation = Rotation3::new(omega);
    // Rotate about the centroid: p' = R (p - c) + c + t.
    let delta = Rigid::from_parts(rotation, centre - rotation * centre + t);
    Some(Step {
        delta,
        centre,
        rotation_rad: omega.norm(),
        translation_mm: t.norm(),
        inliers,
        rms_mm: (sq / inliers.max(1) as f64).sqrt(),
        scale_mm: scale,
        conditioning,
        // No scanner is better than 0.02 mm: a noise-free residual must not hide a weak direction.
        uncertainty_mm: if min_e > 0.0 {
            scale.max(NOISE_FLOOR_MM) / min_e.sqrt()
        } else {
            f64::INFINITY
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::test_shapes::uv_sphere;

    /// The scan's distances in a run, each point starting from the face the point before it
    /// found, are the distances each point finds alone: on a sphere of a skull's radius (80 mm)
    /// meshed about 1 mm apart, rows of points 0.1 mm apart along the surface, from 0.6 mm
    /// inside it to 0.6 mm outside (beyond the hint's reach too).
    #[test]
    fn distances_that_start_from_the_neighbours_face_are_each_points_own() {
        let target = IcpTarget::new(uv_sphere(80.0, 250, 500)).expect("sphere");
        let points: Vec<Point3<f64>> = (0..13)
            .flat_map(|k| {
                let r = 80.0 - 0.6 + 0.1 * k as f64;
                (0..20).flat_map(move |row| {
                    let theta = 1.2 + 0.01 * row as f64;
                    (0..400).map(move |j| {
                        let phi = 0.3 + 0.1 * j as f64 / 80.0;
                        Point3::new(
                            r * theta.sin() * phi.cos(),
                            r * theta.sin() * phi.sin(),
                            r * theta.cos(),
                        )
                    })
                })
            })
            .collect();
        let in_runs = target.signed_distances(&points);
        let mut moved = 0;
        for (p, found) in points.iter().zip(&in_runs) {
            let (d, q) = found.expect("a distance");
            let (own_d, own_q) = target.signed_distance(p).expect("its own distance");
            assert!(
                (d - own_d).abs() < 1e-3 && (q - own_q).norm() < 1e-2,
                "at {p}: {d} at {q} against its own {own_d} at {own_q}"
            );
            moved += usize::from((q - own_q).norm() > 1e-6);
        }
        // Where the neighbour's face was taken it is, all but rarely, the point's own.
        assert!(
            moved < points.len() / 100,
            "{moved} of {} differ",
            points.len()
        );
    }
}
