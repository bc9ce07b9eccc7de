//! Cutter positions that reach into the kept implant away from the planned path: a move that
//! is not cutting (an approach, a transfer, a retract, a re-approach after a hold) drawn as a
//! straight line between two points can pass through a domed implant, and what it cuts there is
//! lost. Independent of the planner and of the appliance: it compares where the cutter went (a
//! robot log) with where the plan put it.
//!
//! The kept implant is the implant's solid inside the cut's top edge (seen along the top side);
//! a trajectory position is on the planned path when its tip lies within `tolerance_mm` of a
//! segment between two consecutive planned tips; any other position whose cutter (its axis and
//! its rim, from the tip up to `CUTTER_LENGTH_MM`) has a point in the kept implant is a stray
//! cut.

use std::collections::HashMap;

use nalgebra::{Point3, Vector3};
use parry3d_f64::shape::TriMesh as ParryMesh;
use serde::Serialize;

use crate::cut::CutterPose;
use crate::fixture::across;
use crate::gap::{distance_to_segment, inside as inside_polygon};
use crate::seat::crossings;

/// Length of the cutter above its tip that is checked, mm.
const CUTTER_LENGTH_MM: f64 = 10.0;
/// Step along the cutter between checked points, mm.
const ALONG_MM: f64 = 1.0;
/// Points checked around the cutter's rim at each step.
const AROUND: usize = 6;
/// Side of the cells indexing the planned segments, mm.
const CELL_MM: f64 = 2.0;
/// The rim is checked this far inside the cutter's radius: a cutter that only touches the edge
/// it cut is not in the part, mm.
const EDGE_MARGIN_MM: f64 = 0.05;

/// One stray cutter position.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Stray {
    /// Its index in the trajectory.
    pub index: usize,
    /// The cutter's point in the kept implant, implant frame, mm.
    pub point: [f64; 3],
    /// How far its tip is from the planned path, mm.
    pub from_path_mm: f64,
}

/// What the check found.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StrayCuts {
    /// Trajectory positions checked.
    pub checked: usize,
    /// Positions off the planned path whose cutter reaches into the kept implant.
    pub stray: usize,
    /// The first of them.
    pub first: Option<Stray>,
}

/// Whether `p` lies inside the closed `mesh` (crossings of a ray, counted).
fn inside(mesh: &ParryMesh, p: &Point3<f64>) -> bool {
    let dir = Vector3::new(0.267, 0.534, 0.802).normalize();
    crossings(mesh, p, &dir, f64::INFINITY).len() % 2 == 1
}

/// The trajectory's stray cuts: `implant` is the implant's closed mesh, `outline` the cut's top
/// edge and `side` the top side (implant frame), `planned` the plan's positions in order, in
/// stretches (no segment joins two stretches: the transfer between them is not planned path).
pub fn stray_cuts(
    implant: &ParryMesh,
    outline: &[Point3<f64>],
    side: &Vector3<f64>,
    trajectory: &[CutterPose],
    planned: &[Vec<CutterPose>],
    radius_mm: f64,
    tolerance_mm: f64,
) -> StrayCuts {
    let key = |p: &Point3<f64>| [p.x, p.y, p.z].map(|c| (c / CELL_MM).floor() as i64);
    let mut cells: HashMap<[i64; 3], Vec<usize>> = HashMap::new();
    // Each segment goes into every cell it passes through (sampled at half a cell), so that a
    // long planned step is found from anywhere along it.
    let segments: Vec<[&CutterPose; 2]> = planned
        .iter()
        .flat_map(|stretch| stretch.windows(2).map(|w| [&w[0], &w[1]]))
        .collect();
    for (i, w) in segments.iter().enumerate() {
        let samples = ((w[1].tip - w[0].tip).norm() / (0.5 * CELL_MM))
            .ceil()
            .max(1.0) as usize;
        for k in 0..=samples {
            let cell = cells
                .entry(key(&w[0].tip.lerp(&w[1].tip, k as f64 / samples as f64)))
                .or_default();
            if cell.last() != Some(&i) {
                cell.push(i);
            }
        }
    }
    let from_path = |p: &Point3<f64>| {
        let [x, y, z] = key(p);
        let mut best = f64::INFINITY;
        for n in 0..27 {
            let cell = [x + n % 3 - 1, y + (n / 3) % 3 - 1, z + n / 9 - 1];
            for &i in cells.get(&cell).into_iter().flatten() {
                let [a, b] = segments[i];
                best = best.min(distance_to_segment(p, &a.tip, &b.tip));
            }
        }
        best
    };
    let (u, v) = across(&side.normalize());
    let origin = Point3::origin();
    let within_outline = |q: &Point3<f64>| inside_polygon(q, outline, &origin, &u, &v);
    let mut found = StrayCuts {
        checked: trajectory.len(),
        stray: 0,
        first: None,
    };
    for (index, pose) in trajectory.iter().enumerate() {
        let off = from_path(&pose.tip);
        if off <= tolerance_mm {
            continue;
        }
        let a = pose.axis.normalize();
        let (e1, e2) = across(&a);
        let steps = (CUTTER_LENGTH_MM / ALONG_MM) as usize;
        let reaching = (0..=steps).find_map(|s| {
            let centre = pose.tip + a * (s as f64 * ALONG_MM);
            std::iter::once(centre)
                .chain((0..AROUND).map(|k| {
                    let t = std::f64::consts::TAU * k as f64 / AROUND as f64;
                    centre + (radius_mm - EDGE_MARGIN_MM) * (t.cos() * e1 + t.sin() * e2)
                }))
                .find(|q| within_outline(q) && inside(implant, q))
        });
        if let Some(q) = reaching {
            found.stray += 1;
            found.first.get_or_insert(Stray {
                index,
                point: q.coords.into(),
                from_path_mm: off,
            });
        }
    }
    found
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_shapes::closed_box;

    /// A slab 6 mm thick (z from 0 to 6), 80 mm square, closed.
    fn slab() -> ParryMesh {
        let (v, f) = closed_box([-40.0, -40.0, 0.0], [40.0, 40.0, 6.0]);
        ParryMesh::new(v, f).unwrap()
    }

    fn circle(radius: f64, z: f64, n: usize) -> Vec<CutterPose> {
        (0..=n)
            .map(|i| {
                let t = std::f64::consts::TAU * i as f64 / n as f64;
                CutterPose {
                    tip: Point3::new(radius * t.cos(), radius * t.sin(), z),
                    axis: Vector3::z(),
                }
            })
            .collect()
    }

    /// A round cut of radius 25 through the slab, its kept part inside a 24 mm outline: the
    /// planned path itself and a retract straight up are clean; a transfer straight across
    /// the part at 3 mm above the slab's bottom is caught where it enters the kept part.
    #[test]
    fn a_transfer_through_the_kept_part_is_caught_and_the_planned_path_is_not() {
        let implant = slab();
        let outline: Vec<Point3<f64>> = circle(24.0, 6.0, 400).iter().map(|p| p.tip).collect();
        let planned = circle(25.0, -0.5, 800);
        let check = |trajectory: &[CutterPose]| {
            stray_cuts(
                &implant,
                &outline,
                &Vector3::z(),
                trajectory,
                std::slice::from_ref(&planned),
                1.0,
                0.5,
            )
        };
        let clean = check(&planned);
        assert_eq!(clean.stray, 0, "{clean:?}");
        let mut retract = planned.clone();
        retract.extend((1..=40).map(|k| CutterPose {
            tip: Point3::new(25.0, 0.0, -0.5 + 0.5 * k as f64),
            axis: Vector3::z(),
        }));
        assert_eq!(check(&retract).stray, 0);
        let mut across = planned.clone();
        across.extend((0..=100).map(|k| CutterPose {
            tip: Point3::new(25.0 - 0.5 * k as f64, 0.0, 3.0),
            axis: Vector3::z(),
        }));
        let caught = check(&across);
        assert!(caught.stray > 80, "{caught:?}");
        let first = caught.first.unwrap();
        assert!((first.point[0] - 23.0).abs() < 1.01, "{first:?}");
    }

    /// A plan in two stretches on opposite sides of the part: a trajectory that goes straight
    /// from one to the other through the part is caught (the join is no planned path), one that
    /// goes over the top is not.
    #[test]
    fn the_join_between_two_stretches_is_not_planned_path() {
        let implant = slab();
        let outline: Vec<Point3<f64>> = circle(24.0, 6.0, 400).iter().map(|p| p.tip).collect();
        let ring = circle(25.0, -0.5, 800);
        let planned = vec![ring[..200].to_vec(), ring[400..600].to_vec()];
        let across = |z: f64| -> Vec<CutterPose> {
            let (a, b) = (ring[199].tip, ring[400].tip);
            (0..=100)
                .map(|k| CutterPose {
                    tip: Point3::new(
                        a.x + (b.x - a.x) * k as f64 / 100.0,
                        a.y + (b.y - a.y) * k as f64 / 100.0,
                        z,
                    ),
                    axis: Vector3::z(),
                })
                .collect()
        };
        let check = |hop: Vec<CutterPose>| {
            let trajectory: Vec<CutterPose> =
                [planned[0].clone(), hop, planned[1].clone()].concat();
            stray_cuts(
                &implant,
                &outline,
                &Vector3::z(),
                &trajectory,
                &planned,
                1.0,
                0.5,
            )
        };
        assert!(check(across(3.0)).stray > 50);
        assert_eq!(check(across(20.0)).stray, 0);
    }

    /// Regression: planned segments were indexed at their midpoints only, so a position on a
    /// planned step longer than about 3 mm, far from its middle, counted as off the path (and
    /// stray where the planned cutter itself reaches into the kept part).
    #[test]
    fn a_long_planned_step_is_on_the_path_along_its_whole_length() {
        let implant = slab();
        let square = |half: f64| {
            [
                [1.0, 1.0],
                [-1.0, 1.0],
                [-1.0, -1.0],
                [1.0, -1.0],
                [1.0, 1.0],
            ]
            .map(|[x, y]| Point3::new(half * x, half * y, 3.0))
        };
        let outline = square(20.0)[..4].to_vec();
        let planned: Vec<CutterPose> = square(21.0)
            .iter()
            .map(|&tip| CutterPose {
                tip,
                axis: Vector3::z(),
            })
            .collect();
        let followed: Vec<CutterPose> = planned
            .windows(2)
            .flat_map(|w| {
                (0..84).map(move |k| CutterPose {
                    tip: w[0].tip.lerp(&w[1].tip, k as f64 / 84.0),
                    axis: Vector3::z(),
                })
            })
            .collect();
        // A 1.2 mm cutter along the plan reaches 0.2 mm into the kept part: what the plan asked.
        let found = stray_cuts(
            &implant,
            &outline,
            &Vector3::z(),
            &followed,
            &[planned],
            1.2,
            0.5,
        );
        assert_eq!((found.checked, found.stray), (336, 0), "{found:?}");
    }
}
