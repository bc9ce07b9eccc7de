//! The most each station's tool axis may lean out before its cutter meets the part that is
//! kept: above the station, across a notch, or below it, across a narrow lobe.
//!
//! A tool axis leaning out by `lean` (the tangent of its angle from the insertion direction `d`,
//! toward the waste along the outline's outward normal `w`) rises `x / lean` above the station's
//! top point `P` at a distance `x` out from it, seen along `d`, and its flank lies `h lean`
//! inward of `P` at a depth `h` below it.
//!
//! - Above: along a straight or convex outline all that lies out of the station is waste. Across
//!   a notch (the outline turning back, where the bone juts into the defect) the axis crosses
//!   the outline again a few millimetres out and passes over the kept implant beyond it. Over
//!   the kept part, or within the clearance `c` of its rim ahead, the axis must stay `c` above
//!   the rim there (its nearest station's top point, `z` above `P` along `d`):
//!   `lean <= x / (z + c)`.
//! - Below: the flank moves inward as it goes down. Across a lobe narrower than the flanks'
//!   travel (a rounded end of a long defect), the flanks from either side meet before the
//!   implant's bottom, and from there on each cutter's waste side is the other side's kept part:
//!   on SkullFix 000 they cut a lobe 9 mm across off its neck. Each flank may take half the
//!   width to `c` short of the far rim, `x`, at the station's depth `T`: `lean <= x / 2T` (the
//!   far side's flank may lean as far: its bevel alone does not bound it, the wall below it may
//!   ask more).

use nalgebra::{Point3, Vector3};
use rayon::prelude::*;

use crate::spatial::PointIndex;

/// How far beyond the cutter's radius the axis keeps from the kept part, mm.
pub const MARGIN_MM: f64 = 0.5;
/// Distance out from the station, seen along `d`, over which the axis is followed, mm (the
/// cutter's flutes and the shank above them).
const REACH_MM: f64 = 40.0;
/// Spacing of the samples along the axis's track, mm.
const STEP_MM: f64 = 0.25;
/// Rounding allowed for in the distance a track keeps from the stations between lookups, mm.
const LOOKUP_SLACK_MM: f64 = 1e-9;
/// Height of the rows in which the outline's inside is found, mm.
const ROW_MM: f64 = 0.1;

/// The outline seen along `d`: its inside by scanlines, its stations by a plane index.
struct Outline {
    /// Two unit axes across `d`.
    across: [Vector3<f64>; 2],
    /// Lowest second coordinate of the outline (the first row's bottom).
    v_min: f64,
    /// Per row, the first coordinates where the outline crosses it, sorted.
    rows: Vec<Vec<f64>>,
    /// The stations projected along `d` (third coordinate 0).
    index: PointIndex,
}

impl Outline {
    /// `points` seen along `d`; none when there are none.
    fn new(points: &[Point3<f64>], d: &Vector3<f64>) -> Option<Self> {
        let e1 = d
            .cross(&Vector3::x())
            .try_normalize(1e-6)
            .unwrap_or_else(|| d.cross(&Vector3::y()).normalize());
        let across = [e1, d.cross(&e1)];
        let plane: Vec<Point3<f64>> = points
            .iter()
            .map(|p| Point3::new(p.coords.dot(&across[0]), p.coords.dot(&across[1]), 0.0))
            .collect();
        let index = PointIndex::new(&plane).ok()?;
        let v_min = plane.iter().map(|p| p.y).fold(f64::INFINITY, f64::min);
        let v_max = plane.iter().map(|p| p.y).fold(f64::NEG_INFINITY, f64::max);
        let count = ((v_max - v_min) / ROW_MM).ceil() as usize + 1;
        let mut rows = vec![Vec::new(); count];
        let n = plane.len();
        for i in 0..n {
            let (a, b) = (plane[i], plane[(i + 1) % n]);
            let (low, high) = (a.y.min(b.y), a.y.max(b.y));
            let first = ((low - v_min) / ROW_MM - 0.5).ceil().max(0.0) as usize;
            for (k, row) in rows.iter_mut().enumerate().skip(first) {
                let v = v_min + (k as f64 + 0.5) * ROW_MM;
                if v >= high {
                    break;
                }
                if v >= low {
                    row.push(a.x + (b.x - a.x) * (v - a.y) / (b.y - a.y));
                }
            }
        }
        for row in &mut rows {
            row.sort_by(f64::total_cmp);
        }
        Some(Self {
            across,
            v_min,
            rows,
            index,
        })
    }

    /// `p` in the plane across `d`.
    fn seen(&self, p: &Point3<f64>) -> Point3<f64> {
        Point3::new(
            p.coords.dot(&self.across[0]),
            p.coords.dot(&self.across[1]),
            0.0,
        )
    }

    /// Whether a point of the plane lies inside the outline (an odd count of crossings before
    /// it on its row).
    fn inside(&self, q: &Point3<f64>) -> bool {
        let k = ((q.y - self.v_min) / ROW_MM).floor();
        if k < 0.0 {
            return false;
        }
        self.rows
            .get(k as usize)
            .is_some_and(|row| row.iter().take_while(|u| **u < q.x).count() % 2 == 1)
    }
}

/// The most each station (`points`, the stations' top points in path order, `outward` their
/// outward normals across `d`, `depths` how far down each flank the implant reaches) may lean
/// out so that its cutter stays `clearance_mm` clear of the kept implant (infinite where nothing
/// is in the way).
pub fn max_lean(
    points: &[Point3<f64>],
    outward: &[Vector3<f64>],
    d: &Vector3<f64>,
    depths: &[Option<f64>],
    clearance_mm: f64,
) -> Vec<f64> {
    let n = points.len();
    let Some(outline) = Outline::new(points, d) else {
        return vec![f64::INFINITY; n];
    };
    let samples = (REACH_MM / STEP_MM) as usize;
    // The first rim the track from station i meets, `sign` out (1) or in (-1): each sample's
    // distance x, whether it is over the kept part or near the rim ahead, and its nearest
    // station (looked up where it may be near, and over the kept part when `station_over`).
    // A sample `D` from every station keeps at least `D - x` from them `x` farther on, so no
    // lookup is needed until the track may have come within the clearance.
    let walk = |i: usize,
                sign: f64,
                station_over: bool,
                stop: &mut dyn FnMut(f64, bool, bool, Option<usize>) -> bool| {
        let p = outline.seen(&points[i]);
        let Some(track) =
            (sign * outline.seen(&Point3::from(outward[i])).coords).try_normalize(1e-9)
        else {
            return;
        };
        let mut beyond_reach_mm = f64::NEG_INFINITY;
        for k in 1..=samples {
            let x = k as f64 * STEP_MM;
            let q = p + x * track;
            let over = x >= clearance_mm && outline.inside(&q);
            beyond_reach_mm -= STEP_MM;
            let (near, j) = if beyond_reach_mm > LOOKUP_SLACK_MM && !(over && station_over) {
                (false, None)
            } else {
                let (j, distance_sq) = outline.index.nearest(&q);
                let j = j as usize;
                beyond_reach_mm = distance_sq.sqrt() - clearance_mm;
                // The rim ahead of the station, not its own stretch beside it.
                let ahead = (outline.seen(&points[j]) - p).dot(&track) >= clearance_mm;
                (ahead && distance_sq < clearance_mm * clearance_mm, Some(j))
            };
            if stop(x, over, near, j) {
                return;
            }
        }
    };
    (0..n)
        .into_par_iter()
        .map(|i| {
            let mut limit = f64::INFINITY;
            walk(i, 1.0, true, &mut |x, over, near, j| {
                if let Some(j) = j.filter(|_| over || near) {
                    let rise = (points[j] - points[i]).dot(d) + clearance_mm;
                    if rise > 0.0 {
                        limit = limit.min(x / rise);
                    }
                }
                false
            });
            if let Some(depth) = depths.get(i).copied().flatten().filter(|t| *t > 0.0) {
                walk(i, -1.0, false, &mut |x, inside, near, _| {
                    let across = near || (x >= clearance_mm && !inside);
                    if across {
                        limit = limit.min(x / (2.0 * depth));
                    }
                    across
                });
            }
            limit
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A square outline 40 mm across (z = 0, counter-clockwise about +z), its +y side notched
    /// by a slot 3 mm wide and 8 mm deep into the part, with the slot's far (+x) side `raised`
    /// mm higher; stations every 0.1 mm. Returns each station's point, outward normal and the
    /// lean it may take for a 1.5 mm clearance.
    fn notched(raised: f64) -> Vec<(Point3<f64>, Vector3<f64>, f64)> {
        let corners = [
            (-20.0, -20.0, 0.0),
            (20.0, -20.0, 0.0),
            (20.0, 20.0, 0.0),
            (1.5, 20.0, raised),
            (1.5, 12.0, raised),
            (-1.5, 12.0, 0.0),
            (-1.5, 20.0, 0.0),
            (-20.0, 20.0, 0.0),
        ];
        let (mut points, mut outward) = (Vec::new(), Vec::new());
        for k in 0..corners.len() {
            let (a, b) = (corners[k], corners[(k + 1) % corners.len()]);
            let (a, b) = (Point3::new(a.0, a.1, a.2), Point3::new(b.0, b.1, b.2));
            let along = b - a;
            let steps = (along.xy().norm() / 0.1).round() as usize;
            let w = Vector3::new(along.y, -along.x, 0.0).normalize();
            for s in 0..steps {
                points.push(a + along * (s as f64 / steps as f64));
                outward.push(w);
            }
        }
        let limit = max_lean(&points, &outward, &Vector3::z(), &[], 1.5);
        points
            .into_iter()
            .zip(outward)
            .zip(limit)
            .map(|((p, w), l)| (p, w, l))
            .collect()
    }

    /// The slot's sides face each other 3 mm apart: an axis leaning across the slot comes
    /// within the 1.5 mm clearance of the far side 1.5 to 1.75 mm out, so it may lean 1 to
    /// 1.17 (45 to 49°) on a flat top, and 0.43 to 0.5 where the far side stands 2 mm higher;
    /// the square's outer sides lean as they will.
    #[test]
    fn an_axis_leaning_across_a_notch_keeps_clear_of_its_far_side() {
        for raised in [0.0, 2.0] {
            for (p, w, limit) in notched(raised) {
                let in_slot = p.x.abs() < 1.6 && (14.0..19.5).contains(&p.y);
                let outer = p.x.abs() > 19.9 || p.y < -19.9 || (p.y > 19.9 && p.x.abs() > 5.0);
                if in_slot && w.x > 0.5 {
                    // The near (-x) side leans toward the far side.
                    let rise = raised + 1.5;
                    assert!(
                        (1.5 / rise - 1e-9..=1.75 / rise + 1e-9).contains(&limit),
                        "raised {raised}: {p}: limit {limit}"
                    );
                } else if in_slot && w.x < -0.5 && raised > 0.0 {
                    // The far side, higher, leans over the lower near side's rim more freely.
                    assert!(limit > 1.0, "{p}: limit {limit}");
                } else if outer {
                    assert!(limit.is_infinite(), "{p}: limit {limit}");
                }
            }
        }
    }

    /// A strip of implant 6 mm wide and 40 mm long (z = 0), its flanks reaching 6 mm down:
    /// the width to the 1.5 mm clearance short of the far side's rim is 4.5 to 4.75 mm, of which
    /// each side's flank may take half, so it may lean 0.375 to 0.4; with no depth known it is
    /// not limited (nothing lies out of the strip).
    #[test]
    fn a_flank_leaning_across_a_narrow_strip_stops_short_of_its_far_side() {
        let corners: [(f64, f64); 4] = [(-20.0, -3.0), (20.0, -3.0), (20.0, 3.0), (-20.0, 3.0)];
        let (mut points, mut outward) = (Vec::new(), Vec::new());
        for k in 0..4 {
            let (a, b) = (corners[k], corners[(k + 1) % 4]);
            let (a, b) = (Point3::new(a.0, a.1, 0.0), Point3::new(b.0, b.1, 0.0));
            let along = b - a;
            let steps = (along.norm() / 0.1).round() as usize;
            for s in 0..steps {
                points.push(a + along * (s as f64 / steps as f64));
                outward.push(Vector3::new(along.y, -along.x, 0.0).normalize());
            }
        }
        let depths = vec![Some(6.0); points.len()];
        let limited = max_lean(&points, &outward, &Vector3::z(), &depths, 1.5);
        let free = max_lean(&points, &outward, &Vector3::z(), &[], 1.5);
        for ((p, limit), free) in points.iter().zip(&limited).zip(&free) {
            if p.x.abs() < 15.0 {
                assert!(
                    (4.5 / 12.0 - 1e-9..=4.75 / 12.0 + 1e-9).contains(limit),
                    "{p}: limit {limit}"
                );
            }
            assert!(free.is_infinite(), "{p}: limit {free}");
        }
    }
}
