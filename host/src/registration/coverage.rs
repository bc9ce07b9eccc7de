//! Whether the CT covers the scanned region. A whole skull's mesh from a CT is closed (the defect
//! is a hole through the bone whose edge the surface wraps), so scan points far from the CT sit
//! over the defect, where the contour looks for them. A CT mesh that ends inside the scanned
//! region (cropped, or the CT's field of view cut the skull there) leaves scan points past its
//! open edge too, which the contour would take for the defect: they are counted here.

use nalgebra::Point3;
use rayon::prelude::*;

use crate::mesh::TriMesh;
use crate::spatial::PointIndex;

/// A scan point farther than this from the CT's outer table is not covered by it, mm.
pub const UNCOVERED_MM: f64 = 2.0;
/// An uncovered point whose nearest CT point is within this of an open edge of the CT lies past
/// that edge, mm.
pub const EDGE_MM: f64 = 2.0;
/// The share of the scan past an open edge of the CT above which the CT is refused: the defect's
/// own hole has no open edge, so even a few per cent past one is a CT cut off in the scan.
pub const MAX_SHARE_PAST_EDGE: f64 = 0.05;

/// The share of `scan` (points in the CT frame, each with its signed distance to the CT's outer
/// table and its closest point there: `to_table`,
/// [`crate::registration::icp::IcpTarget::signed_distances`]) that lies
/// past an open edge of `ct`: farther than [`UNCOVERED_MM`] from the table, its nearest point
/// there within [`EDGE_MM`] of a vertex on an open edge of `ct`. Zero for a closed CT.
pub fn share_past_open_edge(
    ct: &TriMesh,
    scan: &[Point3<f64>],
    to_table: &[Option<(f64, Point3<f64>)>],
) -> f64 {
    let edge: Vec<Point3<f64>> = ct
        .boundary_vertices()
        .iter()
        .zip(&ct.vertices)
        .filter(|(open, _)| **open)
        .map(|(_, p)| *p)
        .collect();
    let (Ok(edge), false) = (PointIndex::new(&edge), scan.is_empty()) else {
        return 0.0;
    };
    let past = scan
        .par_iter()
        .zip(to_table)
        .filter(|(p, d)| match d {
            Some((_, nearest)) => {
                (*p - nearest).norm() > UNCOVERED_MM && edge.nearest(nearest).1 <= EDGE_MM * EDGE_MM
            }
            None => false,
        })
        .count();
    past as f64 / scan.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::registration::icp::IcpTarget;

    /// The share of `scan` past an open edge of `ct`, its distances to `target` taken here.
    fn share_past_open(ct: &TriMesh, target: &IcpTarget, scan: &[Point3<f64>]) -> f64 {
        share_past_open_edge(ct, scan, &target.signed_distances(scan))
    }

    /// A flat grid 100 mm square at z = 0, 1 mm apart, without the triangles whose first vertex
    /// is within `hole_mm` of the centre.
    fn grid(hole_mm: f64) -> TriMesh {
        let n = 101;
        let vertices: Vec<Point3<f64>> = (0..n * n)
            .map(|k| Point3::new((k % n) as f64 - 50.0, (k / n) as f64 - 50.0, 0.0))
            .collect();
        let mut faces = Vec::new();
        for j in 0..n - 1 {
            for i in 0..n - 1 {
                let a = (j * n + i) as u32;
                let (b, c, d) = (a + 1, a + n as u32, a + n as u32 + 1);
                if vertices[a as usize].coords.norm() > hole_mm {
                    faces.push([a, b, d]);
                    faces.push([a, d, c]);
                }
            }
        }
        // Only the vertices the triangles use, as a mesh exported from a CT has.
        let mut used = vec![false; vertices.len()];
        faces
            .iter()
            .flatten()
            .for_each(|&v| used[v as usize] = true);
        let mut renumbered = vec![0u32; vertices.len()];
        let mut kept = Vec::new();
        for (v, p) in vertices.iter().enumerate().filter(|(v, _)| used[*v]) {
            renumbered[v] = kept.len() as u32;
            kept.push(*p);
        }
        let faces = faces
            .iter()
            .map(|f| f.map(|v| renumbered[v as usize]))
            .collect();
        TriMesh::new(kept, faces)
    }

    /// A scan 60 mm across, 0.5 mm apart, `lift_mm` above the grid.
    fn scan(lift_mm: f64) -> Vec<Point3<f64>> {
        (0..121 * 121)
            .map(|k| {
                let (i, j) = ((k % 121) as f64, (k / 121) as f64);
                Point3::new(i * 0.5 - 30.0, j * 0.5 - 30.0, lift_mm)
            })
            .filter(|p| p.coords.xy().norm() <= 30.0)
            .collect()
    }

    #[test]
    fn a_ct_cut_off_inside_the_scan_leaves_the_scan_past_its_edge() {
        // A hole 20 mm across in the grid: the scan over it lies past its open edge.
        let ct = grid(10.0);
        let target = IcpTarget::new(ct.clone()).unwrap();
        let share = share_past_open(&ct, &target, &scan(0.0));
        // Past the edge: over the hole, beyond 2 mm of its rim (about (8/30)^2 of the scan).
        assert!(share > 0.05 && share < 0.12, "{share}");
    }

    #[test]
    fn a_scan_over_a_closed_ct_or_on_it_is_not_past_an_edge() {
        // The grid's own outer border is open but far from the scan: the scan lies on the CT.
        let ct = grid(-1.0);
        let target = IcpTarget::new(ct.clone()).unwrap();
        assert_eq!(share_past_open(&ct, &target, &scan(0.5)), 0.0);
        // Far from the CT but not near its open edge (scalp, a drape): not this check's concern.
        assert_eq!(share_past_open(&ct, &target, &scan(10.0)), 0.0);
    }
}
