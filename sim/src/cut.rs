//! The cut: what a cylindrical cutter swept along a recorded trajectory leaves of the implant, at
//! its top and bottom faces. Independent of the planner's geometry.
//!
//! Each trajectory sample is the cutter's tip and axis (from the tip toward the spindle). Where the
//! axis line crosses a face (exact ray cast on the face's triangles) the cutter's cross-section is
//! an ellipse, and the kept part's edge there is the point of it on the kept side where its
//! boundary runs along the path (the swept envelope; straight across from the crossing, at
//! `r / |n × a|`, only when the axis does not lean both toward the part and along the path). Points inside any other sample's cylinder (an inner corner, where the
//! envelope folds) are removed. The kept side is the one toward the path's centroid (a closed cut
//! around the part).

use nalgebra::{Isometry3, Point3, Vector3};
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
    /// The implant's triangles whose normal points along `side` (top: away from the head;
    /// bottom: its opposite), more than 60 degrees from the face's plane.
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
                    .is_some_and(|n| n.dot(side) > 0.5)
            })
            .copied()
            .collect();
        let mesh = ParryMesh::new(vertices.to_vec(), keep).map_err(|e| BadFace(e.to_string()))?;
        Ok(Face { mesh })
    }

    /// Where the line through `pose` along its axis crosses the face, and the face's normal there.
    fn crossing(&self, pose: &CutterPose, reach_mm: f64) -> Option<(Point3<f64>, Vector3<f64>)> {
        let origin = pose.tip - pose.axis * reach_mm;
        let ray = Ray::new(origin, pose.axis);
        self.mesh
            .cast_local_ray_and_get_normal(&ray, 2.0 * reach_mm, false)
            .map(|hit| (ray.point_at(hit.time_of_impact), hit.normal.normalize()))
    }
}

/// The kept part's edge on one face, in the trajectory's order.
pub fn edge(face: &Face, trajectory: &[CutterPose], radius_mm: f64) -> Vec<Point3<f64>> {
    let reach = 50.0;
    let crossings: Vec<Option<(Point3<f64>, Vector3<f64>)>> =
        trajectory.iter().map(|p| face.crossing(p, reach)).collect();
    let hits: Vec<Point3<f64>> = crossings.iter().flatten().map(|(c, _)| *c).collect();
    if hits.len() < 3 {
        return Vec::new();
    }
    let centroid =
        Point3::from(hits.iter().map(|p| p.coords).sum::<Vector3<f64>>() / hits.len() as f64);
    let n = trajectory.len();
    let mut candidates = Vec::new();
    for i in 0..n {
        let Some((c, m)) = crossings[i] else {
            continue;
        };
        // Path tangent from the neighbouring crossings.
        let prev =
            (1..n).find_map(|k| crossings[(i + n - k) % n].filter(|(p, _)| (p - c).norm() > 1e-6));
        let next =
            (1..n).find_map(|k| crossings[(i + k) % n].filter(|(p, _)| (p - c).norm() > 1e-6));
        let (Some((p0, _)), Some((p1, _))) = (prev, next) else {
            continue;
        };
        let Some(t) = (p1 - p0).try_normalize(1e-12) else {
            continue;
        };
        let Some(mut inward) = m.cross(&t).try_normalize(1e-12) else {
            continue;
        };
        if inward.dot(&(centroid - c)) < 0.0 {
            inward = -inward;
        }
        if let Some(p) = envelope_point(&c, &t, &inward, &trajectory[i].axis, radius_mm) {
            candidates.push(p);
        }
    }
    // Remove what another position's cylinder cut away (inner corners).
    let inside_a_cutter = |p: &Point3<f64>| {
        trajectory.iter().any(|pose| {
            let d = p - pose.tip;
            let along = d.dot(&pose.axis);
            along > 0.0 && (d - pose.axis * along).norm() < radius_mm - 1e-3
        })
    };
    candidates
        .into_iter()
        .filter(|p| !inside_a_cutter(p))
        .collect()
}

/// The point of the cutter's cross-section with the face (the ellipse where the cylinder of
/// `radius_mm` about the axis `a` through `c` meets the face's tangent plane, spanned by the path
/// direction `t` and the in-face normal `inward`) where its boundary runs along the path, on the
/// `inward` side: the swept cutter's envelope there. In the plane's coordinates `y` the ellipse
/// is `yᵀ G y = r²` with `G_ij = (P e_i)·(P e_j)`, `P = I - a aᵀ`; its normal `G y` is across the
/// path where `y ∝ G⁻¹ inward`. When the axis leans both toward the part and along the path the
/// ellipse is turned, and this point is not straight across from `c`.
fn envelope_point(
    c: &Point3<f64>,
    t: &Vector3<f64>,
    inward: &Vector3<f64>,
    a: &Vector3<f64>,
    radius_mm: f64,
) -> Option<Point3<f64>> {
    let project = |e: &Vector3<f64>| e - a * a.dot(e);
    let (pi, pt) = (project(inward), project(t));
    let g = nalgebra::Matrix2::new(pi.dot(&pi), pi.dot(&pt), pt.dot(&pi), pt.dot(&pt));
    let d = g.try_inverse()? * nalgebra::Vector2::new(1.0, 0.0);
    let scale = radius_mm / d.x.max(1e-12).sqrt();
    Some(c + scale * (d.x * inward + d.y * t))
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

    #[test]
    fn a_vertical_circular_cut_leaves_a_circle_smaller_by_the_cutter_radius() {
        let (v, f) = slab();
        let top = Face::of(&v, &f, &Vector3::z()).unwrap();
        let e = edge(&top, &ring(25.0, 0.0, 2000), 1.0);
        assert!(e.len() > 1900);
        for p in &e {
            assert!(
                (Vector3::new(p.x, p.y, 0.0).norm() - 24.0).abs() < 1e-6,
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

    /// Regression (real SkullFix plan: the cut simulator read 0.1 mm more gap than the plan):
    /// an axis that leans toward the part and along the path turns the ellipse; the envelope of a
    /// straight pass is then where the ellipse reaches farthest across the path, found here by
    /// walking round the cylinder's circle to the plane.
    #[test]
    fn a_cutter_leaning_along_the_path_leaves_its_widest_reach_across_it() {
        let (v, f) = slab();
        let top = Face::of(&v, &f, &Vector3::z()).unwrap();
        let axis = Vector3::new(0.5, 0.4, 1.0).normalize();
        let r = 1.5;
        let mut path: Vec<CutterPose> = (0..=600)
            .map(|i| CutterPose {
                tip: Point3::new(-30.0 + 0.1 * i as f64, 10.0, -0.5),
                axis,
            })
            .collect();
        path.extend((0..=600).map(|i| CutterPose {
            tip: Point3::new(30.0 - 0.1 * i as f64, 30.0, -0.5),
            axis: Vector3::z(),
        }));
        // The cylinder's circle about the tip, each point carried along the axis to the top face.
        let b1 = axis.cross(&Vector3::x()).normalize();
        let b2 = axis.cross(&b1);
        let tip = Point3::new(0.0, 10.0, -0.5);
        let widest = (0..100_000)
            .map(|k| {
                let th = std::f64::consts::TAU * k as f64 / 100_000.0;
                let q = tip + r * (th.cos() * b1 + th.sin() * b2);
                let on_top = q + axis * ((3.0 - q.z) / axis.z);
                on_top.y
            })
            .fold(f64::NEG_INFINITY, f64::max);
        let e = edge(&top, &path, r);
        let on_first: Vec<&Point3<f64>> = e
            .iter()
            .filter(|p| p.y < 20.0 && p.x.abs() < 25.0)
            .collect();
        assert!(on_first.len() > 400);
        for p in on_first {
            assert!(
                (p.y - widest).abs() < 1e-6,
                "edge at y = {}, widest reach {widest}",
                p.y
            );
        }
    }

    #[test]
    fn a_straight_cut_leaves_a_straight_edge_offset_by_the_radius() {
        // An open straight pass along x at y = 10 (kept side toward the centroid of the path's
        // crossings is undefined for a line, so the pass closes back along y = 30).
        let (v, f) = slab();
        let top = Face::of(&v, &f, &Vector3::z()).unwrap();
        let mut path: Vec<CutterPose> = (0..=600)
            .map(|i| CutterPose {
                tip: Point3::new(-30.0 + 0.1 * i as f64, 10.0, -0.5),
                axis: Vector3::z(),
            })
            .collect();
        path.extend((0..=600).map(|i| CutterPose {
            tip: Point3::new(30.0 - 0.1 * i as f64, 30.0, -0.5),
            axis: Vector3::z(),
        }));
        let e = edge(&top, &path, 1.5);
        let on_first: Vec<&Point3<f64>> = e
            .iter()
            .filter(|p| p.y < 20.0 && p.x.abs() < 25.0)
            .collect();
        assert!(on_first.len() > 400);
        assert!(
            on_first.iter().all(|p| (p.y - 11.5).abs() < 1e-9),
            "kept side is toward y = 20"
        );
    }
}
