//! The seat: the cut implant lowered into the defective skull along the insertion direction,
//! as the surgeon presses it in. Independent of the planner: the implant's cut side comes from
//! the cut simulator's sweep, the bone from the defective skull's mesh.
//!
//! The cut side is sampled in layers: the implant's top face moved down the insertion direction
//! `d` by 0, `layer_mm`, 2 `layer_mm`, ... is cut by the same sweep as the top face
//! ([`crate::cut::edge`]), and the points of each layer's edge that lie inside the implant
//! (between its top and bottom faces) are the side there; the bottom face's edge closes the
//! stack. Lowered from far above, a side point `p` passes every point `p + h d` for `h >= 0`:
//! where that ray runs through bone deeper than `tolerance_mm`, the implant cannot pass, and it
//! jams at the highest such `h` over all side points. The interference once seated is how deep
//! the side points lie in the bone at `h = 0`.

use nalgebra::{Point3, Vector3};
use parry3d_f64::query::{PointQuery, Ray, RayCast};
use parry3d_f64::shape::TriMesh as ParryMesh;
use serde::Serialize;

use crate::cut::{CutterPose, Face, edge};
use crate::scanner::Surface;

/// How the seat is simulated.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SeatParams {
    /// Distance between the side's layers along the insertion direction, mm.
    pub layer_mm: f64,
    /// Interference the seat ignores (bone and implant give that much), mm.
    pub tolerance_mm: f64,
    /// Farthest above its seat the implant's path is followed, mm.
    pub reach_mm: f64,
}

impl Default for SeatParams {
    fn default() -> Self {
        Self {
            layer_mm: 0.5,
            tolerance_mm: 0.02,
            reach_mm: 60.0,
        }
    }
}

/// What lowering the implant found.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SeatResult {
    /// Whether it goes all the way down.
    pub seats: bool,
    /// How far above its seat it jams, mm (0 when it seats).
    pub jam_height_mm: f64,
    /// The side point that jams it first, implant frame (none when it seats).
    pub jam_point: Option<[f64; 3]>,
    /// Deepest interference once pressed to its seat, mm (how deep a side point lies in bone).
    pub deepest_interference_mm: f64,
    /// Share of the side points that lie in bone deeper than the tolerance at the seat.
    pub interfering_share: f64,
    /// Side points tested.
    pub side_points: usize,
}

/// Why the seat could not be simulated.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SeatError(pub String);

impl std::fmt::Display for SeatError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "seat: {}", self.0)
    }
}

impl std::error::Error for SeatError {}

/// The cut implant's side: points of the kept part's boundary in layers down the insertion
/// direction `d` (unit, out of the head), from the top face to the bottom face, implant frame.
/// `top_side` is the implant's top side (the cut simulator's); returns the points and the
/// number of layers that closed.
pub fn cut_side(
    vertices: &[Point3<f64>],
    faces: &[[u32; 3]],
    top_side: &Vector3<f64>,
    poses: &[CutterPose],
    radius_mm: f64,
    d: &Vector3<f64>,
    layer_mm: f64,
) -> Result<(Vec<Point3<f64>>, usize), SeatError> {
    if !(layer_mm.is_finite() && layer_mm > 0.0 && d.iter().all(|c| c.is_finite())) {
        return Err(SeatError(
            "the layer spacing must be a positive length and the direction finite".into(),
        ));
    }
    let face = |v: &[Point3<f64>], side: Vector3<f64>| {
        Face::of(v, faces, &side).map_err(|e| SeatError(e.to_string()))
    };
    let (top, bottom) = (face(vertices, *top_side)?, face(vertices, -top_side)?);
    let thickness = vertices
        .iter()
        .map(|p| p.coords.dot(d))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), h| {
            (lo.min(h), hi.max(h))
        });
    let depth_range = thickness.1 - thickness.0;
    let inside = |p: &Point3<f64>| {
        top.height(p).is_some_and(|h| h <= 1e-9) && bottom.height(p).is_some_and(|h| h <= 1e-9)
    };
    let mut side = Vec::new();
    let mut layers = 0;
    let mut s = 0.0;
    while s <= depth_range {
        let moved: Vec<Point3<f64>> = vertices.iter().map(|p| p - s * d).collect();
        let ring = if s == 0.0 {
            edge(&top, poses, radius_mm)
        } else {
            edge(&face(&moved, *top_side)?, poses, radius_mm)
        };
        if ring.is_empty() {
            break;
        }
        let before = side.len();
        side.extend(ring.into_iter().filter(|p| s == 0.0 || inside(p)));
        if side.len() == before {
            // The layer lies below the implant everywhere along the cut.
            break;
        }
        layers += 1;
        s += layer_mm;
    }
    let bottom_ring = edge(&bottom, poses, radius_mm);
    if !bottom_ring.is_empty() {
        layers += 1;
    }
    side.extend(bottom_ring);
    if side.is_empty() {
        return Err(SeatError(
            "the cut does not close around the implant on its top face: nothing to seat".into(),
        ));
    }
    Ok((side, layers))
}

/// Where the ray from `p` along the unit `dir` crosses `mesh`'s surface, up to `reach_mm`, in
/// order (an odd count from a closed mesh, followed out, means `p` is inside it).
pub(crate) fn crossings(
    mesh: &ParryMesh,
    p: &Point3<f64>,
    dir: &Vector3<f64>,
    reach_mm: f64,
) -> Vec<f64> {
    /// Step past a crossing before looking for the next, mm.
    const PAST_MM: f64 = 1e-6;
    let mut hits = Vec::new();
    let mut from = 0.0;
    while let Some(t) = mesh.cast_local_ray(&Ray::new(p + from * dir, *dir), reach_mm - from, false)
    {
        hits.push(from + t);
        from += t + PAST_MM;
    }
    hits
}

/// Lowers the implant's `side` points along `-d` into `skull` (the defective skull, closed,
/// implant frame) from `params.reach_mm` above the seat; also returns how deep each side point
/// lies in bone at the seat, mm (0 outside).
pub fn lower(
    skull: &ParryMesh,
    side: &[Point3<f64>],
    d: &Vector3<f64>,
    params: &SeatParams,
) -> (SeatResult, Vec<f64>) {
    let d = &d.normalize();
    /// Step of the depth samples along a stretch of the path that runs through bone, mm.
    const STEP_MM: f64 = 0.05;
    let depth_in_bone = |p: &Point3<f64>| skull.project_local_point(p, false).point - p;
    let mut jam: Option<(f64, Point3<f64>)> = None;
    let (mut deepest, mut interfering) = (0.0f64, 0usize);
    let mut depths = Vec::with_capacity(side.len());
    for p in side {
        // Every crossing of the skull's surface on the way up from the seat; whether the seat
        // is in bone, from the crossings all the way out.
        let all = crossings(skull, p, d, f64::INFINITY);
        let starts_inside = all.len() % 2 == 1;
        let hits = all.into_iter().filter(|t| *t <= params.reach_mm);
        let mut bounds = Vec::with_capacity(3);
        if starts_inside {
            bounds.push(0.0);
        }
        bounds.extend(hits);
        if bounds.len() % 2 == 1 {
            // Still in bone where the path stops being followed.
            bounds.push(params.reach_mm);
        }
        let at_seat = if starts_inside {
            depth_in_bone(p).norm()
        } else {
            0.0
        };
        deepest = deepest.max(at_seat);
        depths.push(at_seat);
        if at_seat > params.tolerance_mm {
            interfering += 1;
        }
        for stretch in bounds.chunks_exact(2) {
            let (a, b) = (stretch[0], stretch[1]);
            let steps = ((b - a) / STEP_MM).ceil().max(1.0) as usize;
            let highest_blocked = (0..=steps)
                .rev()
                .map(|k| a + (b - a) * k as f64 / steps as f64)
                .find(|&h| depth_in_bone(&(p + h * d)).norm() > params.tolerance_mm);
            if let Some(h) = highest_blocked
                && jam.is_none_or(|(best, _)| h > best)
            {
                jam = Some((h, *p));
            }
        }
    }
    let result = SeatResult {
        seats: jam.is_none(),
        jam_height_mm: jam.map_or(0.0, |(h, _)| h),
        jam_point: jam.map(|(_, p)| p.coords.into()),
        deepest_interference_mm: deepest,
        interfering_share: interfering as f64 / side.len().max(1) as f64,
        side_points: side.len(),
    };
    (result, depths)
}

/// How far inside the true bottom rim the insertion direction forces the implant's bottom edge,
/// mm, at each of `rim`'s points (segments of the inner rim, implant frame): the least distance
/// toward the defect's `centre`, across the rim (normal to its tangent and to `d`), at which a
/// point passes up along `d` clear of `skull`'s bone as [`lower`] tests it, found to 0.01 mm up
/// to `max_mm`. Where the wall is undercut (the hole widens toward the dura) no implant that
/// goes in along `d` reaches the rim: its gap there is at least this, whatever the cut.
pub fn insertion_floor(
    skull: &ParryMesh,
    rim: &[[Point3<f64>; 2]],
    d: &Vector3<f64>,
    centre: &Point3<f64>,
    max_mm: f64,
) -> Vec<f64> {
    let d = d.normalize();
    let params = SeatParams::default();
    let clear = |p: Point3<f64>| lower(skull, &[p], &d, &params).0.seats;
    rim.iter()
        .map(|[a, b]| {
            let Some(mut inward) = (b - a).cross(&d).try_normalize(1e-12) else {
                return 0.0;
            };
            if inward.dot(&(centre - a)) < 0.0 {
                inward = -inward;
            }
            // The rim point itself lies on the bone's surface: start a tolerance inside.
            let at = |s: f64| a + inward * s.max(params.tolerance_mm);
            if clear(at(0.0)) {
                return 0.0;
            }
            if !clear(at(max_mm)) {
                return max_mm;
            }
            let (mut blocked, mut passes) = (0.0, max_mm);
            while passes - blocked > 0.01 {
                let mid = 0.5 * (blocked + passes);
                if clear(at(mid)) {
                    passes = mid;
                } else {
                    blocked = mid;
                }
            }
            passes
        })
        .collect()
}

/// A seat and the side it was found on.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Seated {
    /// The insertion direction used, implant frame (out of the head).
    pub direction: [f64; 3],
    /// Layers of the cut side that closed around the part.
    pub layers: usize,
    /// What lowering the implant found.
    pub result: SeatResult,
}

/// A seat with the side points it tested and how deep each lies in bone at the seat, mm.
pub type SeatWithSide = (Seated, Vec<(Point3<f64>, f64)>);

/// The defective skull's bone, indexed for the ray and point queries of a seat.
pub fn bone(skull: &Surface) -> Result<ParryMesh, SeatError> {
    ParryMesh::new(skull.vertices.clone(), skull.faces.clone())
        .map_err(|e| SeatError(format!("the defective skull's mesh: {e}")))
}

/// Presses the implant cut by `poses` (implant frame, cutter `radius_mm`, top side `top_side`)
/// into the defective skull's `bone` ([`bone`]) along `direction`.
pub fn press(
    implant: &Surface,
    bone: &ParryMesh,
    poses: &[CutterPose],
    radius_mm: f64,
    top_side: &Vector3<f64>,
    direction: &Vector3<f64>,
) -> Result<SeatWithSide, SeatError> {
    let d = direction
        .try_normalize(1e-9)
        .filter(|d| d.iter().all(|c| c.is_finite()))
        .ok_or_else(|| SeatError("the insertion direction is not a direction".into()))?;
    let params = SeatParams::default();
    let (side, layers) = cut_side(
        &implant.vertices,
        &implant.faces,
        top_side,
        poses,
        radius_mm,
        &d,
        params.layer_mm,
    )?;
    let (result, depths) = lower(bone, &side, &d, &params);
    Ok((
        Seated {
            direction: d.into(),
            layers,
            result,
        },
        side.into_iter().zip(depths).collect(),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_shapes::closed_box;

    /// A closed box `half` mm to each side in x and y, from `z0` to `z1`.
    fn slab_box(half: f64, z0: f64, z1: f64) -> (Vec<Point3<f64>>, Vec<[u32; 3]>) {
        closed_box([-half, -half, z0], [half, half, z1])
    }

    /// Adds to `v`, `f` a plate from `z0` to `z1` around a square hole of half-width `hole`
    /// (walls along z), as four boxes.
    fn plate_layer(hole: f64, z0: f64, z1: f64, v: &mut Vec<Point3<f64>>, f: &mut Vec<[u32; 3]>) {
        let boxes = [
            ([-40.0, -hole], [-40.0, 40.0]),
            ([hole, 40.0], [-40.0, 40.0]),
            ([-hole, hole], [-40.0, -hole]),
            ([-hole, hole], [hole, 40.0]),
        ];
        for (x, y) in boxes {
            let base = v.len() as u32;
            let (bv, bf) = slab_box(1.0, z0, z1);
            v.extend(bv.iter().map(|p| {
                Point3::new(
                    (x[0] + x[1]) / 2.0 + p.x * (x[1] - x[0]) / 2.0,
                    (y[0] + y[1]) / 2.0 + p.y * (y[1] - y[0]) / 2.0,
                    p.z,
                )
            }));
            f.extend(bf.iter().map(|t| t.map(|i| i + base)));
        }
    }

    /// A skull plate 6 mm thick (z from 0 to 6) with a square hole of half-width `hole` through
    /// it, walls along z.
    fn plate_with_hole(hole: f64) -> ParryMesh {
        let (mut v, mut f) = (Vec::new(), Vec::new());
        plate_layer(hole, 0.0, 6.0, &mut v, &mut f);
        ParryMesh::new(v, f).unwrap()
    }

    /// A plate whose top 3 mm have a 19 mm hole and its bottom 3 mm a 20 mm one (half-widths):
    /// a wall undercut by 1 mm.
    fn undercut_plate() -> ParryMesh {
        let (mut v, mut f) = (Vec::new(), Vec::new());
        plate_layer(19.0, 3.0, 6.0, &mut v, &mut f);
        plate_layer(20.0, 0.0, 3.0, &mut v, &mut f);
        ParryMesh::new(v, f).unwrap()
    }

    /// The side of a square implant of half-width `half`, walls along z, in layers.
    fn square_side(half: f64) -> Vec<Point3<f64>> {
        let mut side = Vec::new();
        for layer in 0..=12 {
            let z = 6.0 - 0.5 * layer as f64;
            for k in 0..400 {
                let t = -half + 2.0 * half * k as f64 / 400.0;
                side.extend([
                    Point3::new(t, -half, z),
                    Point3::new(t, half, z),
                    Point3::new(-half, t, z),
                    Point3::new(half, t, z),
                ]);
            }
        }
        side
    }

    #[test]
    fn an_implant_smaller_than_the_hole_seats() {
        let skull = plate_with_hole(20.0);
        let (r, _) = lower(
            &skull,
            &square_side(19.8),
            &Vector3::z(),
            &SeatParams::default(),
        );
        assert!(r.seats && r.jam_height_mm == 0.0, "{r:?}");
        assert_eq!(r.deepest_interference_mm, 0.0);
    }

    /// An implant 0.1 mm too large on each side lies 0.1 mm deep in the wall at its seat and
    /// jams where its bottom layer first meets the plate's top, 6 mm up.
    #[test]
    fn an_implant_too_large_jams_where_it_meets_the_top_of_the_wall() {
        let skull = plate_with_hole(20.0);
        let (r, depths) = lower(
            &skull,
            &square_side(20.1),
            &Vector3::z(),
            &SeatParams::default(),
        );
        assert!(depths.iter().all(|d| *d <= 0.1 + 1e-6));
        assert!(!r.seats, "{r:?}");
        assert!((r.deepest_interference_mm - 0.1).abs() < 1e-6, "{r:?}");
        assert!((r.jam_height_mm - 6.0).abs() < 0.06, "{r:?}");
        // Within the tolerance it still seats.
        let (r, _) = lower(
            &skull,
            &square_side(20.015),
            &Vector3::z(),
            &SeatParams::default(),
        );
        assert!(r.seats, "{r:?}");
    }

    /// A hole that narrows toward the top (undercut) stops an implant as wide as its bottom
    /// where the narrow part begins, even though the implant fits its own seat.
    #[test]
    fn an_undercut_stops_an_implant_as_wide_as_the_bottom_of_the_hole() {
        let skull = undercut_plate();
        let mut side: Vec<Point3<f64>> = square_side(19.9)
            .into_iter()
            .filter(|p| p.z <= 3.0)
            .collect();
        side.extend(square_side(18.9).into_iter().filter(|p| p.z > 3.0));
        let (r, _) = lower(&skull, &side, &Vector3::z(), &SeatParams::default());
        assert!(!r.seats && r.deepest_interference_mm == 0.0, "{r:?}");
        assert!((r.jam_height_mm - 6.0).abs() < 0.06, "{r:?}");
    }

    /// The bottom rim of a hole whose top 3 mm are 1 mm narrower on each side: nothing that goes
    /// in along the hole's axis comes nearer the bottom rim than 1 mm; a straight hole's bottom
    /// rim is reached.
    #[test]
    fn the_insertion_floor_is_the_undercut_and_zero_for_a_straight_wall() {
        let undercut = undercut_plate();
        let straight = plate_with_hole(20.0);
        // Along the side x = 20, away from the corners, 1 mm up the wall.
        let rim: Vec<[Point3<f64>; 2]> = (-10..10)
            .map(|i| {
                let y = f64::from(i);
                [Point3::new(20.0, y, 1.0), Point3::new(20.0, y + 1.0, 1.0)]
            })
            .collect();
        let centre = Point3::new(0.0, 0.0, 1.0);
        let floor = insertion_floor(&undercut, &rim, &Vector3::z(), &centre, 5.0);
        assert!(
            floor.iter().all(|s| (s - 1.0).abs() <= 0.02),
            "undercut: {floor:?}"
        );
        let floor = insertion_floor(&straight, &rim, &Vector3::z(), &centre, 5.0);
        assert!(floor.iter().all(|s| *s == 0.0), "straight: {floor:?}");
    }
}
