//! The cut: what a cylindrical cutter swept along a recorded trajectory leaves of the implant, at
//! its top and bottom faces. Independent of the planner's geometry, and of what the trajectory
//! is: approach, leads, passes and retracts are all just cutter positions.
//!
//! Each trajectory sample is the cutter's tip and axis (from the tip toward the spindle); the
//! cutter moves continuously between samples (positions are added so that no point of it moves
//! more than 0.05 mm between two); each position removes the face's points within the cutter
//! radius of its axis and above its tip. The face is
//! sampled on a grid (rays down `side` onto its triangles, 0.2 mm apart); the part kept is the
//! connected set of remaining samples around the centroid of where the axes cross the face (the
//! inside of a closed cut); its boundary is traced by marching squares, each crossing found by
//! bisection along the face to a micrometre, and returned as the longest closed loop, in order.

use std::collections::HashMap;

use nalgebra::{Isometry3, Point3, Unit, Vector3};
use parry3d_f64::query::{Ray, RayCast};
use parry3d_f64::shape::TriMesh as ParryMesh;

/// One cutter position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CutterPose {
    /// Tip, mm.
    pub tip: Point3<f64>,
    /// Unit axis from the tip toward the spindle.
    pub axis: Vector3<f64>,
}

impl CutterPose {
    /// From a TCP pose whose z axis points out of the tool (spindle -> tip).
    pub fn from_tcp(tcp: &Isometry3<f64>) -> Self {
        Self {
            tip: Point3::from(tcp.translation.vector),
            axis: -(tcp.rotation * Vector3::z()),
        }
    }
}

/// A face of the implant: its triangles.
pub struct Face {
    mesh: ParryMesh,
    side: Unit<Vector3<f64>>,
    vertices: Vec<Point3<f64>>,
}

/// Why a face could not be built.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BadFace(pub String);

impl std::fmt::Display for BadFace {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "implant face: {}", self.0)
    }
}

impl std::error::Error for BadFace {}

impl Face {
    /// The implant's triangles that face `side` (top: away from the head; bottom: its opposite);
    /// rays coming down `side` meet the face first.
    pub fn of(
        vertices: &[Point3<f64>],
        faces: &[[u32; 3]],
        side: &Vector3<f64>,
    ) -> Result<Face, BadFace> {
        let keep: Vec<[u32; 3]> = faces
            .iter()
            .filter(|f| {
                let [a, b, c] = f.map(|i| vertices[i as usize]);
                (b - a)
                    .cross(&(c - a))
                    .try_normalize(1e-18)
                    .is_some_and(|n| n.dot(side) > 0.0)
            })
            .copied()
            .collect();
        let used: Vec<Point3<f64>> = keep
            .iter()
            .flat_map(|f| f.map(|i| vertices[i as usize]))
            .collect();
        let side =
            Unit::try_new(*side, 1e-12).ok_or_else(|| BadFace("no side direction".into()))?;
        let mesh = ParryMesh::new(vertices.to_vec(), keep).map_err(|e| BadFace(e.to_string()))?;
        Ok(Face {
            mesh,
            side,
            vertices: used,
        })
    }

    /// The face's point under `p` along `side` (the first one a ray coming down `side` meets).
    fn under(&self, p: &Point3<f64>, reach_mm: f64) -> Option<Point3<f64>> {
        let ray = Ray::new(
            p + self.side.into_inner() * reach_mm,
            -self.side.into_inner(),
        );
        self.mesh
            .cast_local_ray(&ray, 2.0 * reach_mm, false)
            .map(|t| ray.point_at(t))
    }

    /// How far `p` lies above the face along its side (negative below it), measured from the
    /// face's point under `p`; none where no face lies under it.
    pub fn height(&self, p: &Point3<f64>) -> Option<f64> {
        /// Farthest from the face a point is measured, mm.
        const REACH_MM: f64 = 200.0;
        self.under(p, REACH_MM)
            .map(|q| (p - q).dot(&self.side.into_inner()))
    }

    /// Where the line through `pose` along its axis crosses the face, coming from the face's side.
    fn crossing(&self, pose: &CutterPose, reach_mm: f64) -> Option<Point3<f64>> {
        let down = if pose.axis.dot(&self.side) > 0.0 {
            -pose.axis
        } else {
            pose.axis
        };
        let ray = Ray::new(pose.tip - down * reach_mm, down);
        self.mesh
            .cast_local_ray(&ray, 2.0 * reach_mm, false)
            .map(|t| ray.point_at(t))
    }
}

/// What a grid sample of the face is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Sample {
    /// No face under the sample.
    Off,
    /// A cutter position removed it.
    Removed,
    /// Still there.
    Left,
}

/// Spacing of the face's sample grid, mm: it decides which features the trace resolves (a
/// kept sliver narrower than this may be missed), not where the edge is (bisection).
const GRID_MM: f64 = 0.2;
/// Bisection steps along a grid edge: 0.2 mm / 2^18, under a nanometre.
const BISECTIONS: usize = 18;

/// The cutter positions indexed by where their axes cross the face, in cells of twice the
/// cutter radius plus the tilt's reach.
struct Sweep<'a> {
    poses: &'a [CutterPose],
    radius_mm: f64,
    cell_mm: f64,
    cells: HashMap<[i64; 3], Vec<u32>>,
    /// Mean of the axes' crossings with the face (none when no axis crosses it).
    centre: Option<Point3<f64>>,
}

impl<'a> Sweep<'a> {
    fn new(face: &Face, poses: &'a [CutterPose], radius_mm: f64, reach_mm: f64) -> Sweep<'a> {
        // A cylinder meets the face within r / cos(tilt) of its axis's crossing; tilts up to 70
        // degrees from the face's side are covered.
        let cell_mm = radius_mm / 20f64.to_radians().sin() + GRID_MM;
        let mut cells: HashMap<[i64; 3], Vec<u32>> = HashMap::new();
        let (mut sum, mut count) = (Vector3::zeros(), 0usize);
        for (i, pose) in poses.iter().enumerate() {
            if let Some(c) = face.crossing(pose, reach_mm) {
                cells
                    .entry(cell_of(&c, cell_mm))
                    .or_default()
                    .push(i as u32);
                sum += c.coords;
                count += 1;
            }
        }
        Sweep {
            poses,
            radius_mm,
            cell_mm,
            cells,
            centre: (count > 0).then(|| Point3::from(sum / count as f64)),
        }
    }

    /// Whether some cutter position removed the face's point `p`.
    fn removes(&self, p: &Point3<f64>) -> bool {
        let [x, y, z] = cell_of(p, self.cell_mm);
        (-1..=1).any(|dx| {
            (-1..=1).any(|dy| {
                (-1..=1).any(|dz| {
                    self.cells
                        .get(&[x + dx, y + dy, z + dz])
                        .is_some_and(|ids| {
                            ids.iter().any(|&i| {
                                let pose = &self.poses[i as usize];
                                let d = p - pose.tip;
                                let along = d.dot(&pose.axis);
                                along >= 0.0 && (d - pose.axis * along).norm() < self.radius_mm
                            })
                        })
                })
            })
        })
    }
}

fn cell_of(p: &Point3<f64>, cell_mm: f64) -> [i64; 3] {
    [p.x, p.y, p.z].map(|c| (c / cell_mm).floor() as i64)
}

/// Largest step between the cutter positions the sweep tests, mm: the tip, and any point of the
/// cutter up to [`CUTTER_LENGTH_MM`] above it, moves at most this far.
const STEP_MM: f64 = 0.05;
/// Length of the cutter above its tip that the sweep follows between positions, mm.
const CUTTER_LENGTH_MM: f64 = 20.0;

/// The trajectory with positions added between neighbours (tip along the chord, axis turned
/// evenly between them) so that the cutter moves at most [`STEP_MM`] from one to the next: the
/// robot moves continuously between the samples of a plan or a log, and so does the cut.
fn densified(trajectory: &[CutterPose]) -> Vec<CutterPose> {
    let mut out = Vec::with_capacity(trajectory.len());
    for (i, pose) in trajectory.iter().enumerate() {
        if let Some(next) = trajectory.get(i + 1) {
            let turn = pose.axis.angle(&next.axis);
            let travel = (next.tip - pose.tip).norm() + turn * CUTTER_LENGTH_MM;
            let steps = (travel / STEP_MM).ceil().max(1.0) as usize;
            for k in 0..steps {
                let t = k as f64 / steps as f64;
                let axis = pose
                    .axis
                    .lerp(&next.axis, t)
                    .try_normalize(1e-12)
                    .unwrap_or(pose.axis);
                out.push(CutterPose {
                    tip: pose.tip + (next.tip - pose.tip) * t,
                    axis,
                });
            }
        } else {
            out.push(*pose);
        }
    }
    out
}

/// The kept part's edge on one face: the longest closed loop of the boundary of what the
/// trajectory left around its centre, in order; empty if the face is not crossed or the cut does
/// not close around the part on it (the part still joins the face's rim: not cut through).
pub fn edge(face: &Face, trajectory: &[CutterPose], radius_mm: f64) -> Vec<Point3<f64>> {
    let side = face.side.into_inner();
    let Some(e1) = side
        .cross(&Vector3::x())
        .try_normalize(1e-6)
        .or_else(|| side.cross(&Vector3::y()).try_normalize(1e-6))
    else {
        return Vec::new();
    };
    let e2 = side.cross(&e1);
    if face.vertices.is_empty() {
        return Vec::new();
    }
    let origin = Point3::from(
        face.vertices.iter().map(|p| p.coords).sum::<Vector3<f64>>() / face.vertices.len() as f64,
    );
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    let mut reach: f64 = 10.0;
    for p in &face.vertices {
        let d = p - origin;
        for (k, e) in [e1, e2].iter().enumerate() {
            lo[k] = lo[k].min(d.dot(e));
            hi[k] = hi[k].max(d.dot(e));
        }
        reach = reach.max(d.dot(&side).abs() + 10.0);
    }
    let trajectory = densified(trajectory);
    let trajectory = trajectory.as_slice();
    let sweep = Sweep::new(face, trajectory, radius_mm, reach + 50.0);
    let at = |u: f64, v: f64| origin + u * e1 + v * e2;
    let remains = |u: f64, v: f64| face.under(&at(u, v), reach).filter(|p| !sweep.removes(p));
    let (nu, nv) = (
        ((hi[0] - lo[0]) / GRID_MM).ceil() as usize + 1,
        ((hi[1] - lo[1]) / GRID_MM).ceil() as usize + 1,
    );
    let node = |i: usize, j: usize| (lo[0] + i as f64 * GRID_MM, lo[1] + j as f64 * GRID_MM);
    let sample: Vec<Sample> = (0..nu * nv)
        .map(|k| {
            let (u, v) = node(k % nu, k / nu);
            match face.under(&at(u, v), reach) {
                None => Sample::Off,
                Some(p) if sweep.removes(&p) => Sample::Removed,
                Some(_) => Sample::Left,
            }
        })
        .collect();
    let left = |k: usize| sample[k] == Sample::Left;
    // The kept part: the remaining samples connected to the one nearest the axes' crossings.
    let Some(centre) = sweep.centre.map(|c| c.coords) else {
        return Vec::new();
    };
    let (cu, cv) = (
        (centre - origin.coords).dot(&e1),
        (centre - origin.coords).dot(&e2),
    );
    let Some(seed) = (0..nu * nv).filter(|&k| left(k)).min_by(|&a, &b| {
        let d = |k: usize| {
            let (u, v) = node(k % nu, k / nu);
            (u - cu).powi(2) + (v - cv).powi(2)
        };
        d(a).total_cmp(&d(b))
    }) else {
        return Vec::new();
    };
    let neighbours = |k: usize| -> [Option<usize>; 4] {
        let (i, j) = (k % nu, k / nu);
        [
            (i > 0).then(|| k - 1),
            (i + 1 < nu).then(|| k + 1),
            (j > 0).then(|| k - nu),
            (j + 1 < nv).then(|| k + nu),
        ]
    };
    let mut kept = vec![false; nu * nv];
    let mut stack = vec![seed];
    kept[seed] = true;
    while let Some(k) = stack.pop() {
        for n in neighbours(k).into_iter().flatten() {
            if left(n) && !kept[n] {
                kept[n] = true;
                stack.push(n);
            }
        }
    }
    // A kept part that reaches the face's own rim (the samples off the face that the grid's
    // border reaches; a ray slipping between two triangles is not a rim) was not cut free: the
    // cut does not close around it on this face.
    let mut outside = vec![false; nu * nv];
    let mut stack: Vec<usize> = (0..nu * nv)
        .filter(|&k| {
            let (i, j) = (k % nu, k / nu);
            (i == 0 || j == 0 || i + 1 == nu || j + 1 == nv) && sample[k] == Sample::Off
        })
        .collect();
    stack.iter().for_each(|&k| outside[k] = true);
    while let Some(k) = stack.pop() {
        for n in neighbours(k).into_iter().flatten() {
            if sample[n] == Sample::Off && !outside[n] {
                outside[n] = true;
                stack.push(n);
            }
        }
    }
    let open =
        (0..nu * nv).any(|k| kept[k] && neighbours(k).iter().any(|n| n.is_none_or(|n| outside[n])));
    if open {
        return Vec::new();
    }
    // Marching squares: a crossing on every grid edge between a kept sample and another,
    // bisected along the face; each cell links the crossings on its sides into segments.
    let is_kept = |i: usize, j: usize| kept[i + j * nu];
    let crossing = |(i0, j0): (usize, usize), (i1, j1): (usize, usize)| -> Point3<f64> {
        let (a, b) = (node(i0, j0), node(i1, j1));
        let (mut inside, mut outside) = if is_kept(i0, j0) { (a, b) } else { (b, a) };
        for _ in 0..BISECTIONS {
            let mid = ((inside.0 + outside.0) / 2.0, (inside.1 + outside.1) / 2.0);
            if remains(mid.0, mid.1).is_some() {
                inside = mid;
            } else {
                outside = mid;
            }
        }
        face.under(&at(inside.0, inside.1), reach)
            .unwrap_or_else(|| at(inside.0, inside.1))
    };
    // Edge ids: 2 (i + j nu) for the edge to (i + 1, j), plus 1 for the edge to (i, j + 1).
    let mut links: HashMap<usize, Vec<usize>> = HashMap::new();
    for j in 0..nv.saturating_sub(1) {
        for i in 0..nu.saturating_sub(1) {
            let corners = [
                is_kept(i, j),
                is_kept(i + 1, j),
                is_kept(i + 1, j + 1),
                is_kept(i, j + 1),
            ];
            let sides = [
                2 * (i + j * nu),
                2 * ((i + 1) + j * nu) + 1,
                2 * (i + (j + 1) * nu),
                2 * (i + j * nu) + 1,
            ];
            let cut: Vec<usize> = (0..4)
                .filter(|&s| corners[s] != corners[(s + 1) % 4])
                .map(|s| sides[s])
                .collect();
            // Two crossings join; four (a saddle) join so that the kept corners stay apart.
            let pairs: Vec<(usize, usize)> = match cut.len() {
                2 => vec![(cut[0], cut[1])],
                4 if corners[0] => vec![(sides[0], sides[3]), (sides[1], sides[2])],
                4 => vec![(sides[0], sides[1]), (sides[2], sides[3])],
                _ => Vec::new(),
            };
            for (a, b) in pairs {
                links.entry(a).or_default().push(b);
                links.entry(b).or_default().push(a);
            }
        }
    }
    // The longest loop of linked crossings.
    let mut seen = std::collections::HashSet::new();
    let mut best: Vec<usize> = Vec::new();
    let mut ids: Vec<usize> = links.keys().copied().collect();
    ids.sort_unstable();
    for start in ids {
        if seen.contains(&start) {
            continue;
        }
        let mut chain = vec![start];
        seen.insert(start);
        let mut at_id = start;
        while let Some(&next) = links[&at_id].iter().find(|n| !seen.contains(*n)) {
            chain.push(next);
            seen.insert(next);
            at_id = next;
        }
        if chain.len() > best.len() {
            best = chain;
        }
    }
    best.iter()
        .map(|&id| {
            let k = id / 2;
            let (i, j) = (k % nu, k / nu);
            if id % 2 == 0 {
                crossing((i, j), (i + 1, j))
            } else {
                crossing((i, j), (i, j + 1))
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A flat slab 3 mm thick (z from 0 to 3), 80 mm square, as two faces.
    fn slab() -> (Vec<Point3<f64>>, Vec<[u32; 3]>) {
        let v = vec![
            Point3::new(-40.0, -40.0, 3.0),
            Point3::new(40.0, -40.0, 3.0),
            Point3::new(40.0, 40.0, 3.0),
            Point3::new(-40.0, 40.0, 3.0),
            Point3::new(-40.0, -40.0, 0.0),
            Point3::new(40.0, -40.0, 0.0),
            Point3::new(40.0, 40.0, 0.0),
            Point3::new(-40.0, 40.0, 0.0),
        ];
        let f = vec![[0, 1, 2], [0, 2, 3], [4, 6, 5], [4, 7, 6]];
        (v, f)
    }

    fn ring(radius: f64, bevel_deg: f64, n: usize) -> Vec<CutterPose> {
        (0..n)
            .map(|i| {
                let a = std::f64::consts::TAU * i as f64 / n as f64;
                let radial = Vector3::new(a.cos(), a.sin(), 0.0);
                let b = bevel_deg.to_radians();
                CutterPose {
                    tip: Point3::new(radius * a.cos(), radius * a.sin(), -0.5),
                    axis: (b.cos() * Vector3::z() + b.sin() * radial).normalize(),
                }
            })
            .collect()
    }

    /// A closed rectangular path around x in [-30, 30], y in [10, 30] at `step` mm, with `axis`.
    fn square(axis: Vector3<f64>, step: f64) -> Vec<CutterPose> {
        let corners = [(-30.0, 10.0), (30.0, 10.0), (30.0, 30.0), (-30.0, 30.0)];
        (0..4)
            .flat_map(|k| {
                let (a, b) = (corners[k], corners[(k + 1) % 4]);
                let n = (f64::hypot(b.0 - a.0, b.1 - a.1) / step) as usize;
                (0..n).map(move |i| {
                    let t = i as f64 / n as f64;
                    CutterPose {
                        tip: Point3::new(a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1), -0.5),
                        axis,
                    }
                })
            })
            .collect()
    }

    /// The edge points along the rectangle's first side (y = 10, away from the corners); there
    /// must be some.
    fn first_side(e: &[Point3<f64>]) -> Vec<&Point3<f64>> {
        let side: Vec<&Point3<f64>> = e
            .iter()
            .filter(|p| p.y < 15.0 && p.x.abs() < 25.0)
            .collect();
        assert!(
            side.len() > 200,
            "the cut did not close: {} edge points",
            e.len()
        );
        side
    }

    #[test]
    fn a_vertical_circular_cut_leaves_a_circle_smaller_by_the_cutter_radius() {
        let (v, f) = slab();
        let top = Face::of(&v, &f, &Vector3::z()).unwrap();
        let e = edge(&top, &ring(25.0, 0.0, 2000), 1.0);
        assert!(e.len() > 500, "{} edge points", e.len());
        for p in &e {
            assert!(
                (Vector3::new(p.x, p.y, 0.0).norm() - 24.0).abs() < 2e-3,
                "{p:?}"
            );
            assert!((p.z - 3.0).abs() < 1e-9);
        }
    }

    #[test]
    fn a_bevelled_cut_is_wider_at_the_top_than_at_the_bottom() {
        // Tip at (R, 0, -0.5) with the axis tilted 20 degrees outward: the axis crosses the
        // bottom at R + 0.5 tan 20 and the top at R + 3.5 tan 20; the edge is r / cos 20 inward.
        let (v, f) = slab();
        let (top, bottom) = (
            Face::of(&v, &f, &Vector3::z()).unwrap(),
            Face::of(&v, &f, &-Vector3::z()).unwrap(),
        );
        let t = 20f64.to_radians().tan();
        let c = 20f64.to_radians().cos();
        for (face, depth) in [(top, 3.5), (bottom, 0.5)] {
            let e = edge(&face, &ring(25.0, 20.0, 2000), 1.0);
            assert!(e.len() > 500);
            let expected = 25.0 + depth * t - 1.0 / c;
            for p in &e {
                let r = Vector3::new(p.x, p.y, 0.0).norm();
                assert!(
                    (r - expected).abs() < 2e-3,
                    "radius {r} expected {expected}"
                );
            }
        }
    }

    #[test]
    fn a_straight_cut_leaves_a_straight_edge_offset_by_the_radius() {
        let (v, f) = slab();
        let top = Face::of(&v, &f, &Vector3::z()).unwrap();
        let e = edge(&top, &square(Vector3::z(), 0.05), 1.5);
        let on_first = first_side(&e);
        for p in on_first {
            assert!(
                (p.y - 11.5).abs() < 1e-3,
                "kept side is inside: y = {}",
                p.y
            );
        }
    }

    /// Regression (real SkullFix plan): an axis that leans toward the part and along the path
    /// turns the cutter's ellipse on the face, and the edge is where the ellipse reaches farthest
    /// across the path, not straight across from the axis (found here by walking round the
    /// cylinder's circle to the face).
    #[test]
    fn a_cutter_leaning_along_the_path_leaves_its_widest_reach_across_it() {
        let (v, f) = slab();
        let top = Face::of(&v, &f, &Vector3::z()).unwrap();
        let axis = Vector3::new(0.5, 0.4, 1.0).normalize();
        let r = 1.5;
        let b1 = axis.cross(&Vector3::x()).normalize();
        let b2 = axis.cross(&b1);
        let tip = Point3::new(0.0, 10.0, -0.5);
        let widest = (0..100_000)
            .map(|k| {
                let th = std::f64::consts::TAU * k as f64 / 100_000.0;
                let q = tip + r * (th.cos() * b1 + th.sin() * b2);
                (q + axis * ((3.0 - q.z) / axis.z)).y
            })
            .fold(f64::NEG_INFINITY, f64::max);
        let e = edge(&top, &square(axis, 0.02), r);
        let on_first = first_side(&e);
        for p in on_first {
            assert!(
                (p.y - widest).abs() < 1e-3,
                "edge at y = {}, widest reach {widest}",
                p.y
            );
        }
    }

    /// A long move given by its two ends still cuts all the way along: the robot moves between
    /// samples, and a plan's points are a few tenths of a millimetre apart, farther at depth
    /// where the axis turns.
    #[test]
    fn the_cut_is_continuous_between_sparse_samples() {
        let (v, f) = slab();
        let top = Face::of(&v, &f, &Vector3::z()).unwrap();
        let corners = [
            (-30.0, 10.0),
            (30.0, 10.0),
            (30.0, 30.0),
            (-30.0, 30.0),
            (-30.0, 10.0),
        ];
        let path: Vec<CutterPose> = corners
            .iter()
            .map(|&(x, y)| CutterPose {
                tip: Point3::new(x, y, -0.5),
                axis: Vector3::z(),
            })
            .collect();
        let e = edge(&top, &path, 1.0);
        assert!(first_side(&e).iter().all(|p| (p.y - 11.0).abs() < 1e-3));
    }

    /// Leads, an approach from far above and a retract are cutter positions like any other:
    /// those outside the part's edge change nothing.
    #[test]
    fn leads_approach_and_retract_leave_the_edge_as_it_is() {
        let (v, f) = slab();
        let top = Face::of(&v, &f, &Vector3::z()).unwrap();
        let mut path: Vec<CutterPose> = (0..=100)
            .map(|i| CutterPose {
                tip: Point3::new(35.0, 0.0, 60.0 - 0.605 * i as f64),
                axis: Vector3::z(),
            })
            .collect();
        path.extend((0..=100).map(|i| CutterPose {
            tip: Point3::new(35.0 - 0.1 * i as f64, 0.0, -0.5),
            axis: Vector3::z(),
        }));
        path.extend(ring(25.0, 0.0, 2000));
        path.extend((0..=100).map(|i| CutterPose {
            tip: Point3::new(25.0 + 0.1 * i as f64, 0.0, -0.5 + 0.6 * i as f64),
            axis: Vector3::z(),
        }));
        let e = edge(&top, &path, 1.0);
        assert!(e.len() > 500);
        for p in &e {
            let r = Vector3::new(p.x, p.y, 0.0).norm();
            assert!((r - 24.0).abs() < 2e-3, "radius {r}");
        }
    }
}
