//! The defect's outer edge, found without a manual step.
//!
//! In single-stage surgery the CT shows the intact skull and the scan shows the open defect. After
//! registration the scan lies on the CT's outer table everywhere except in the defect, where it
//! drops down the wall to the dura, a bone thickness below. So:
//! 1. each scan vertex gets its signed distance to the CT outer table (along the face normal);
//! 2. the depth threshold comes from the data: six robust sigmas of the scan's noise, and at least
//!    0.2 mm. The defect only ever lies below the CT, so the noise is measured on the other side,
//!    where only intact bone is: sigma = 1.4826 times the median height of the vertices above the
//!    outer table (the half-normal's median is 0.6745 sigma). This holds however much of the scan
//!    the defect covers (a tight scan of a large defect is mostly defect);
//! 3. the defect is the largest connected region of vertices deeper than that which meets the
//!    intact surface (others are noise, or dura seen apart from the wall);
//! 4. the edge is where the intact surface ends around that region: the boundary loop of the
//!    intact faces that runs beside the region, traced over the scan's faces. Where the wall is
//!    seen it is the last ring above the threshold depth; where the wall is hidden (an overhang,
//!    a shadow) it is the scan's own boundary at the rim, which is the edge too. Two loops that
//!    both run beside the region at length, a region touching the scan's outer rim near the
//!    surface, or no region at all is an error that says what was seen;
//! 5. each loop vertex is projected onto the CT's outer table, then moved to where the scanned
//!    wall meets the table (a plane fitted to the wall between 1 and 3 mm deep, cut with the
//!    table's tangent plane): a sawn and scanned edge is rounded, and on an undercut wall the last
//!    intact ring lies up to a millimetre short of the edge the implant must meet;
//! 6. two running medians along the edge (coordinate-wise over 1.5 mm each way, then across the
//!    edge over five points) remove the stray points a ragged scan boundary leaves.

use nalgebra::{Matrix3, Point3, Vector3};
use rayon::prelude::*;
use serde::Serialize;

use crate::mesh::adjacency::vertex_neighbours;
use crate::mesh::{TriMesh, boundary_loops, loop_length};
use crate::registration::icp::IcpTarget;
use crate::spatial::PointIndex;
use crate::stats::median;

/// Parameters of the extraction.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ContourParams {
    /// Depth threshold in robust sigmas of the scan-to-CT distances.
    pub depth_sigmas: f64,
    /// Smallest depth threshold, mm.
    pub min_depth_mm: f64,
    /// Smallest defect region, as a fraction of the scan's vertices.
    pub min_region_fraction: f64,
    /// Depths below the outer table between which the wall is fitted to sharpen the edge, mm:
    /// below the lip the scan rounds, above the floor.
    pub wall_depth_mm: [f64; 2],
    /// Half-width along the edge of the median filter that removes stray edge points, mm.
    pub median_window_mm: f64,
}

impl Default for ContourParams {
    fn default() -> Self {
        Self {
            depth_sigmas: 6.0,
            min_depth_mm: 0.2,
            min_region_fraction: 0.01,
            wall_depth_mm: [1.0, 3.0],
            median_window_mm: 1.5,
        }
    }
}

/// An extracted contour with what the extraction saw.
#[derive(Debug, Clone, Serialize)]
pub struct Contour {
    /// The edge points on the CT's outer table, in order around the defect, mm.
    #[serde(skip)]
    pub points: Vec<Point3<f64>>,
    /// Depth threshold used, mm.
    pub threshold_mm: f64,
    /// Robust sigma of the scan-to-CT distances, mm.
    pub sigma_mm: f64,
    /// Scan vertices in the defect region.
    pub region_vertices: usize,
    /// Length of the edge, mm.
    pub length_mm: f64,
    /// The defect wall's scan vertices (region vertices whose normal is more than 60 degrees from
    /// the outer table's) with their depth below the CT's outer table, mm.
    #[serde(skip)]
    pub wall: Vec<(Point3<f64>, f64)>,
    /// Every scan vertex deeper than the threshold below the CT's outer table (the wall, seen at
    /// any slope, and the floor), mm, with its unit normal (out of the bone).
    #[serde(skip)]
    pub deep: Vec<(Point3<f64>, Vector3<f64>)>,
    /// Per edge point, the scanned wall's direction up across the edge (unit, out of the bone
    /// toward the scanner) where the wall was fitted there.
    #[serde(skip)]
    pub wall_axes: Vec<Option<Vector3<f64>>>,
}

impl Contour {
    /// The scanned wall at `depth_mm` below the outer table (wall vertices within half a
    /// millimetre of that depth): the defect edge at an implant face that deep.
    pub fn wall_at_depth(&self, depth_mm: f64) -> Vec<Point3<f64>> {
        self.wall
            .iter()
            .filter(|(_, d)| (d - depth_mm).abs() <= 0.5)
            .map(|(p, _)| *p)
            .collect()
    }
}

/// Why no contour was extracted.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub enum ContourError {
    /// Nothing in the scan lies below the CT's outer table by more than the threshold.
    NoDefect {
        /// Deepest scan vertex below the CT, mm.
        deepest_mm: f64,
        /// Threshold, mm.
        threshold_mm: f64,
    },
    /// The defect region reaches the edge of the scan: the scan does not show the whole defect.
    LeavesTheScan {
        /// Region vertices on the scan's rim.
        rim_vertices: usize,
    },
    /// The intact surface ends beside the region along two loops of comparable length (an island
    /// of intact bone inside the defect, or two defects joined): which is the edge is not clear.
    TwoLoops {
        /// Length of the longest loop, mm.
        first_mm: f64,
        /// Length of the second, mm.
        second_mm: f64,
    },
    /// The scan has no faces to trace a boundary over.
    NoFaces,
}

impl std::fmt::Display for ContourError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ContourError::NoDefect {
                deepest_mm,
                threshold_mm,
            } => write!(
                f,
                "no defect found: the scan lies on the CT everywhere (deepest {deepest_mm:.2} mm below it, \
                 threshold {threshold_mm:.2} mm); is the scan registered, and does it show the open defect?"
            ),
            ContourError::LeavesTheScan { rim_vertices } => write!(
                f,
                "the defect reaches the edge of the scan ({rim_vertices} rim vertices): scan the whole defect \
                 with a margin of intact bone around it"
            ),
            ContourError::TwoLoops {
                first_mm,
                second_mm,
            } => write!(
                f,
                "the defect region has two boundaries ({first_mm:.0} mm and {second_mm:.0} mm long); \
                 cannot tell which is the defect edge"
            ),
            ContourError::NoFaces => {
                f.write_str("the scan has no faces; the contour needs a scan mesh")
            }
        }
    }
}

impl std::error::Error for ContourError {}

/// Extracts the defect edge from a scan already mapped into the CT frame, given each scan
/// vertex's signed distance to the CT's outer table `ct_outer` with its closest point there
/// (`to_table`, [`IcpTarget::signed_distances`] of the scan's vertices).
pub fn extract(
    scan: &TriMesh,
    ct_outer: &IcpTarget,
    to_table: &[Option<(f64, Point3<f64>)>],
    params: &ContourParams,
) -> Result<Contour, ContourError> {
    if scan.faces.is_empty() {
        return Err(ContourError::NoFaces);
    }
    let depth: Vec<f64> = to_table
        .iter()
        .map(|d| d.map_or(f64::NAN, |(d, _)| d))
        .collect();
    let mut above: Vec<f64> = depth.iter().copied().filter(|&d| d > 0.0).collect();
    let sigma = 1.4826 * median(&mut above).unwrap_or(0.0);
    let threshold = (params.depth_sigmas * sigma).max(params.min_depth_mm);
    let below: Vec<bool> = depth.iter().map(|&d| d < -threshold).collect();

    // The largest connected region of deep vertices that meets the intact surface (a deep piece
    // on its own, such as dura the scanner saw apart from the wall, has no edge on the bone).
    let neighbours = vertex_neighbours(scan);
    let mut label = vec![u32::MAX; scan.vertices.len()];
    let mut best = (0usize, u32::MAX);
    let mut stack = Vec::new();
    for seed in 0..scan.vertices.len() {
        if !below[seed] || label[seed] != u32::MAX {
            continue;
        }
        let id = seed as u32;
        let (mut size, mut meets_surface) = (0, false);
        stack.push(id);
        label[seed] = id;
        while let Some(v) = stack.pop() {
            size += 1;
            for &w in neighbours.row(v) {
                if below[w as usize] {
                    if label[w as usize] == u32::MAX {
                        label[w as usize] = id;
                        stack.push(w);
                    }
                } else if depth[w as usize].is_finite() {
                    meets_surface = true;
                }
            }
        }
        if meets_surface && size > best.0 {
            best = (size, id);
        }
    }
    let deepest = depth
        .iter()
        .copied()
        .filter(|d| d.is_finite())
        .fold(0.0, f64::min);
    let minimum = (params.min_region_fraction * scan.vertices.len() as f64).ceil() as usize;
    if best.0 < minimum.max(3) {
        return Err(ContourError::NoDefect {
            deepest_mm: -deepest,
            threshold_mm: threshold,
        });
    }
    let region: Vec<bool> = label.iter().map(|&l| l == best.1).collect();
    // The region may meet the scan's outer rim (its longest boundary loop) only at depth (the
    // inner rim where an unseen dura begins), never near the surface: there the defect runs out
    // of the scan. Holes and shadows inside the scan are other loops.
    let mut rim = vec![false; scan.vertices.len()];
    let scan_loops = boundary_loops(&scan.vertices, &scan.faces);
    if let Some(outer_rim) = scan_loops
        .iter()
        .max_by(|a, b| loop_length(&scan.vertices, a).total_cmp(&loop_length(&scan.vertices, b)))
    {
        outer_rim.iter().for_each(|&v| rim[v as usize] = true);
    }
    let on_rim = (0..region.len())
        .filter(|&i| region[i] && rim[i] && -depth[i] < 2.0 * threshold.max(1.0))
        .count();
    if on_rim > 0 {
        return Err(ContourError::LeavesTheScan {
            rim_vertices: on_rim,
        });
    }

    // The edge is where the intact surface ends around the region: the boundary loop of the
    // intact faces (all three vertices within the threshold of the table) that runs beside the
    // region. Where the wall is seen this is the last ring above the threshold depth; where it is
    // hidden (an overhang, a shadow) it is the scan's own boundary at the rim, which is the edge
    // too. The patch's outer rim and holes in the intact bone do not run beside the region.
    let intact_faces: Vec<[u32; 3]> = scan
        .faces
        .iter()
        .filter(|f| f.iter().all(|&v| depth[v as usize] >= -threshold))
        .copied()
        .collect();
    let beside_region = |v: u32| neighbours.row(v).iter().any(|&w| region[w as usize]);
    let beside_length = |l: &[u32]| {
        (0..l.len())
            .filter(|&i| beside_region(l[i]))
            .map(|i| {
                (scan.vertices[l[(i + 1) % l.len()] as usize] - scan.vertices[l[i] as usize]).norm()
            })
            .sum::<f64>()
    };
    let mut loops = boundary_loops(&scan.vertices, &intact_faces);
    loops.sort_by(|a, b| beside_length(b).total_cmp(&beside_length(a)));
    if loops.len() > 1 && beside_length(&loops[1]) > 0.3 * beside_length(&loops[0]) {
        return Err(ContourError::TwoLoops {
            first_mm: beside_length(&loops[0]),
            second_mm: beside_length(&loops[1]),
        });
    }
    let edge_loop = match loops.into_iter().next() {
        Some(l) if l.len() >= 3 => l,
        _ => {
            return Err(ContourError::NoDefect {
                deepest_mm: -deepest,
                threshold_mm: threshold,
            });
        }
    };

    // Up the wall onto the CT's outer table.
    let on_table: Vec<Point3<f64>> = edge_loop
        .iter()
        .filter_map(|&v| {
            ct_outer
                .signed_distance(&scan.vertices[v as usize])
                .map(|(_, p)| p)
        })
        .collect();
    let normals = scan.vertex_normals();
    let wall: Vec<(Point3<f64>, f64)> = (0..scan.vertices.len())
        .filter(|&i| region[i])
        .filter(|&i| {
            ct_outer
                .normal_at(&scan.vertices[i])
                .is_some_and(|n| n.dot(&normals[i]).abs() < 0.5)
        })
        .map(|i| (scan.vertices[i], -depth[i]))
        .collect();
    // Every deep vertex may show the wall, not only the region's: where a shadow hides the lip,
    // the wall below it is a piece of its own.
    let region_depths: Vec<(Point3<f64>, f64)> = (0..scan.vertices.len())
        .filter(|&i| below[i])
        .map(|i| (scan.vertices[i], -depth[i]))
        .collect();
    let (sharp, wall_axes): (Vec<Point3<f64>>, Vec<Option<Vector3<f64>>>) =
        sharpen(&on_table, &region_depths, ct_outer, params)
            .into_iter()
            .unzip();
    let deep = (0..scan.vertices.len())
        .filter(|&i| below[i])
        .map(|i| (scan.vertices[i], normals[i]))
        .collect();
    let points = median_filter(&sharp, params.median_window_mm, ct_outer);
    let length_mm = (0..points.len())
        .map(|i| (points[(i + 1) % points.len()] - points[i]).norm())
        .sum();
    Ok(Contour {
        points,
        threshold_mm: threshold,
        sigma_mm: sigma,
        region_vertices: best.0,
        length_mm,
        wall,
        deep,
        wall_axes,
    })
}

/// Neighbours on each side that the median filters take however far apart they are: a lone
/// point a millimetre off with its neighbours more than the window away would be its own median.
const MEDIAN_MIN_NEIGHBOURS: usize = 2;

/// The loop's points within `half_window_mm` of point `i` along the loop (and at least
/// `MEDIAN_MIN_NEIGHBOURS` each way), `i` first, and the window's two ends.
fn window(
    points: &[Point3<f64>],
    i: usize,
    half_window_mm: f64,
) -> (Vec<Point3<f64>>, [Point3<f64>; 2]) {
    let n = points.len();
    let mut window = vec![points[i]];
    let mut ends = [points[i]; 2];
    for (end, step) in ends.iter_mut().zip([1, n - 1]) {
        let (mut j, mut walked, mut taken) = (i, 0.0, 0);
        loop {
            let k = (j + step) % n;
            walked += (points[k] - points[j]).norm();
            if (walked > half_window_mm && taken >= MEDIAN_MIN_NEIGHBOURS)
                || k == i
                || window.len() >= n
            {
                break;
            }
            window.push(points[k]);
            *end = points[k];
            taken += 1;
            j = k;
        }
    }
    (window, ends)
}

/// The loop filtered by two running medians over `half_window_mm` each way, put back on the
/// table: the scan's ragged boundary (its faces, pinches, a wall plane fitted across a corner)
/// leaves single points a millimetre off, which a median removes while keeping corners, unlike a
/// mean. First the coordinate-wise median, which evens the spacing along the loop; then the median
/// of the offsets across the edge (in the table, normal to the chord) of each point and its
/// `MEDIAN_MIN_NEIGHBOURS` neighbours each way, which removes a point the first keeps because it
/// sits mid-order in one coordinate (few points, so a tight bend does not bias it inward).
fn median_filter(
    points: &[Point3<f64>],
    half_window_mm: f64,
    ct_outer: &IcpTarget,
) -> Vec<Point3<f64>> {
    if points.len() < 5 || half_window_mm <= 0.0 {
        return points.to_vec();
    }
    let on_table = |m: Point3<f64>| ct_outer.signed_distance(&m).map_or(m, |(_, p)| p);
    let along: Vec<Point3<f64>> = (0..points.len())
        .into_par_iter()
        .map(|i| {
            let (window, _) = window(points, i, half_window_mm);
            let mut m = Point3::origin();
            for axis in 0..3 {
                let mut values: Vec<f64> = window.iter().map(|p| p[axis]).collect();
                m[axis] = median(&mut values).unwrap_or(points[i][axis]);
            }
            on_table(m)
        })
        .collect();
    (0..along.len())
        .into_par_iter()
        .map(|i| {
            let (window, [ahead, behind]) = window(&along, i, 0.0);
            let Some(across) = ct_outer
                .normal_at(&along[i])
                .and_then(|normal| normal.cross(&(ahead - behind)).try_normalize(1e-9))
            else {
                return along[i];
            };
            let mut offsets: Vec<f64> =
                window.iter().map(|p| (p - along[i]).dot(&across)).collect();
            on_table(along[i] + median(&mut offsets).unwrap_or(0.0) * across)
        })
        .collect()
}

/// Radii about an edge point within which the wall is fitted, mm: the first whose wall is a
/// plane wins (the smaller ones for the curved walls of burr holes and tight corners).
const NEIGHBOURHOODS_MM: [f64; 3] = [4.0, 3.0, 2.2];

/// Puts each edge point where the scanned wall meets the outer table: the wall's profile across
/// the edge, fitted to the region's vertices near it between the depths `params.wall_depth_mm`
/// (below the rounded lip, above the floor, whatever the wall's bevel), cut with the table's
/// tangent plane; the closest point of that line, back on the table. A sawn edge is never quite
/// sharp and the scan rounds it further, so the last intact ring lies up to a millimetre short
/// of the edge on an undercut wall; the wall itself is what the implant must meet. A point keeps
/// its place where the wall is not seen (fewer than 6 vertices in its profile), is not straight
/// across even 2.2 mm about it (residual over 0.15 mm), lies within 30 degrees of the table, or would move
/// more than 1.5 mm.
fn sharpen(
    points: &[Point3<f64>],
    region: &[(Point3<f64>, f64)],
    ct_outer: &IcpTarget,
    params: &ContourParams,
) -> Vec<(Point3<f64>, Option<Vector3<f64>>)> {
    let [d0, d1] = params.wall_depth_mm;
    let below_lip: Vec<Point3<f64>> = region
        .iter()
        .filter(|(_, d)| (d0..=d1).contains(d))
        .map(|(p, _)| *p)
        .collect();
    let Ok(index) = PointIndex::new(&below_lip) else {
        return points.iter().map(|p| (*p, None)).collect();
    };
    let count = points.len();
    (0..count)
        .into_par_iter()
        .map(|i| {
            let q = &points[i];
            let Some(n) = ct_outer.normal_at(q) else {
                return (*q, None);
            };
            let Some(t) =
                (points[(i + 2) % count] - points[(i + count - 2) % count]).try_normalize(1e-9)
            else {
                return (*q, None);
            };
            let nearest: Vec<Point3<f64>> = index
                .nearest_k(q, 128)
                .into_iter()
                .map(|i| below_lip[i as usize])
                .collect();
            let fitted = NEIGHBOURHOODS_MM
                .iter()
                .find_map(|&radius| {
                    let near: Vec<Point3<f64>> = nearest
                        .iter()
                        .filter(|p| (*p - q).norm() <= radius)
                        .copied()
                        .collect();
                    wall_meets_table(q, &n, &t, &near, radius * 0.1875)
                })
                .and_then(|(x, rise)| ct_outer.signed_distance(&x).map(|(_, p)| (p, rise)));
            fitted
                .filter(|(x, _)| (x - q).norm() <= 1.5)
                .map_or((*q, None), |(x, rise)| (x, Some(rise)))
        })
        .collect()
}

/// The point nearest `q` where the wall's profile across the edge meets the table, and the
/// profile's direction up the wall (unit, toward the table's side of `n`): the wall
/// points in a 1.5 mm slab across the edge (normal to its tangent `t`) are fitted with a line in
/// that slab's plane, which with `t` spans the local wall plane; it is cut with the plane through
/// `q` with normal `n`. The profile across the edge is straight even where the wall curves along
/// it (a burr hole). `None` for too few points, a bent profile or a wall near the table's plane.
fn wall_meets_table(
    q: &Point3<f64>,
    n: &Vector3<f64>,
    t: &Vector3<f64>,
    wall: &[Point3<f64>],
    half_slab: f64,
) -> Option<(Point3<f64>, Vector3<f64>)> {
    let profile: Vec<Vector3<f64>> = wall
        .iter()
        .map(|p| p - q)
        .filter(|d| t.dot(d).abs() <= half_slab)
        .map(|d| d - t.dot(&d) * t)
        .collect();
    if profile.len() < 6 {
        return None;
    }
    let mean = profile.iter().sum::<Vector3<f64>>() / profile.len() as f64;
    let cov = profile.iter().fold(Matrix3::zeros(), |acc, d| {
        let e = d - mean;
        acc + e * e.transpose()
    }) / profile.len() as f64;
    let eig = cov.symmetric_eigen();
    let along = eig.eigenvalues.imax();
    let across = (0..3)
        .filter(|&i| i != along)
        .max_by(|&i, &j| eig.eigenvalues[i].total_cmp(&eig.eigenvalues[j]))?;
    if eig.eigenvalues[across].max(0.0).sqrt() > 0.15 {
        return None;
    }
    let mut rise: Vector3<f64> = eig.eigenvectors.column(along).into_owned();
    if rise.dot(n) < 0.0 {
        rise = -rise;
    }
    let m = t.cross(&rise).try_normalize(1e-9)?;
    let c = q.coords + mean;
    let cos = n.dot(&m);
    if cos.abs() > 30f64.to_radians().cos() {
        return None;
    }
    // x = q + alpha n + beta m with n.(x - q) = 0 and m.(x - c) = 0.
    let h = m.dot(&(c - q.coords));
    let beta = h / (1.0 - cos * cos);
    Some((q + (-cos * beta) * n + beta * m, rise))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A flat table 100 mm square at z = 0.
    fn flat_table() -> IcpTarget {
        let corners = [(-50.0, -50.0), (50.0, -50.0), (50.0, 50.0), (-50.0, 50.0)];
        let vertices = corners
            .iter()
            .map(|&(x, y)| Point3::new(x, y, 0.0))
            .collect();
        IcpTarget::new(TriMesh::new(vertices, vec![[0, 1, 2], [0, 2, 3]])).expect("table")
    }

    /// Regression (SkullFix 000, 1.42 mm off): a point 1 mm off the edge whose neighbours both lie
    /// farther than the window was its own median, so the filter kept it.
    #[test]
    fn median_filter_removes_a_lone_point_whose_neighbours_lie_beyond_the_window() {
        let radius = 10.0;
        let count = 40; // 1.57 mm apart, more than the 1.5 mm window
        let mut points: Vec<Point3<f64>> = (0..count)
            .map(|i| {
                let a = std::f64::consts::TAU * i as f64 / count as f64;
                Point3::new(radius * a.cos(), radius * a.sin(), 0.0)
            })
            .collect();
        points[7] = Point3::from(points[7].coords * (radius + 1.0) / radius);
        let filtered = median_filter(&points, 1.5, &flat_table());
        let off = (filtered[7].coords.xy().norm() - radius).abs();
        assert!(off < 0.2, "the lone point is still {off} mm off the edge");
    }
}
