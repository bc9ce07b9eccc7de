//! The defect's outer edge, found without a manual step.
//!
//! In single-stage surgery the CT shows the intact skull and the scan shows the open defect. After
//! registration the scan lies on the CT's outer table everywhere except in the defect, where it
//! drops down the wall to the dura, a bone thickness below. So:
//! 1. each scan vertex gets its signed distance to the CT outer table (along the face normal);
//! 2. the depth threshold comes from the data: six robust sigmas (1.4826 MAD of the distances,
//!    which the intact bone dominates), and at least 0.2 mm;
//! 3. the defect is the largest connected region of vertices deeper than that (others are noise);
//! 4. its boundary loop (the shallowest ring of wall vertices) is traced over the scan's faces; when
//!    the dura is not seen the region is the wall alone, a ring with two loops, and the shallower
//!    loop is the edge; two loops at about the same depth, a region touching the scan's own rim
//!    (other than that inner rim), or no region at all is an error that says what was seen;
//! 5. each loop vertex is projected onto the CT's outer table: on a wall normal to the surface this
//!    lands on the rim itself, and the error is the threshold depth times the tangent of the wall's
//!    tilt (about 0.1 mm at 20 degrees).

use nalgebra::Point3;
use rayon::prelude::*;
use serde::Serialize;

use crate::mesh::TriMesh;
use crate::mesh::adjacency::vertex_neighbours;
use crate::registration::icp::IcpTarget;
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
}

impl Default for ContourParams {
    fn default() -> Self {
        Self {
            depth_sigmas: 6.0,
            min_depth_mm: 0.2,
            min_region_fraction: 0.01,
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
    /// The region has two boundary loops of comparable length (a ring-shaped region, or two
    /// defects joined): which one is the edge is not clear.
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

/// Extracts the defect edge from a scan already mapped into the CT frame.
pub fn extract(
    scan: &TriMesh,
    ct_outer: &IcpTarget,
    params: &ContourParams,
) -> Result<Contour, ContourError> {
    if scan.faces.is_empty() {
        return Err(ContourError::NoFaces);
    }
    let depth: Vec<f64> = scan
        .vertices
        .par_iter()
        .map(|p| ct_outer.signed_distance(p).map_or(f64::NAN, |(d, _)| d))
        .collect();
    let mut finite: Vec<f64> = depth.iter().copied().filter(|d| d.is_finite()).collect();
    let centre = median(&mut finite).unwrap_or(f64::NAN);
    let mut spread: Vec<f64> = finite.iter().map(|d| (d - centre).abs()).collect();
    let sigma = 1.4826 * median(&mut spread).unwrap_or(f64::NAN);
    let threshold = (params.depth_sigmas * sigma).max(params.min_depth_mm);
    let below: Vec<bool> = depth.iter().map(|&d| d < centre - threshold).collect();

    // The largest connected region of deep vertices.
    let neighbours = vertex_neighbours(scan);
    let mut label = vec![u32::MAX; scan.vertices.len()];
    let mut best = (0usize, u32::MAX);
    let mut stack = Vec::new();
    for seed in 0..scan.vertices.len() {
        if !below[seed] || label[seed] != u32::MAX {
            continue;
        }
        let id = seed as u32;
        let mut size = 0;
        stack.push(id);
        label[seed] = id;
        while let Some(v) = stack.pop() {
            size += 1;
            for &w in neighbours.row(v) {
                if below[w as usize] && label[w as usize] == u32::MAX {
                    label[w as usize] = id;
                    stack.push(w);
                }
            }
        }
        if size > best.0 {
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
    // The region may meet the scan's rim only at depth (the inner rim where an unseen dura
    // begins), never near the surface: there the defect runs out of the scan.
    let rim = scan.boundary_vertices();
    let on_rim = (0..region.len())
        .filter(|&i| region[i] && rim[i] && centre - depth[i] < 2.0 * threshold.max(1.0))
        .count();
    if on_rim > 0 {
        return Err(ContourError::LeavesTheScan {
            rim_vertices: on_rim,
        });
    }

    // Boundary loops of the region's faces (half-edges used once).
    let faces: Vec<[u32; 3]> = scan
        .faces
        .iter()
        .filter(|f| f.iter().all(|&v| region[v as usize]))
        .copied()
        .collect();
    let half_edges: std::collections::HashSet<(u32, u32)> = faces
        .iter()
        .flat_map(|f| (0..3).map(move |k| (f[k], f[(k + 1) % 3])))
        .collect();
    let mut next: std::collections::HashMap<u32, u32> = std::collections::HashMap::new();
    for &(a, b) in &half_edges {
        if !half_edges.contains(&(b, a)) {
            next.insert(a, b);
        }
    }
    let mut loops: Vec<Vec<u32>> = Vec::new();
    let mut visited = std::collections::HashSet::new();
    let mut starts: Vec<u32> = next.keys().copied().collect();
    starts.sort_unstable();
    for start in starts {
        if visited.contains(&start) {
            continue;
        }
        let mut chain = vec![start];
        visited.insert(start);
        let mut v = start;
        while let Some(&w) = next.get(&v) {
            if w == start || !visited.insert(w) {
                break;
            }
            chain.push(w);
            v = w;
        }
        loops.push(chain);
    }
    let length = |l: &[u32]| {
        (0..l.len())
            .map(|i| {
                (scan.vertices[l[(i + 1) % l.len()] as usize] - scan.vertices[l[i] as usize]).norm()
            })
            .sum::<f64>()
    };
    loops.sort_by(|a, b| length(b).total_cmp(&length(a)));
    let mean_depth = |l: &[u32]| {
        l.iter().map(|&v| centre - depth[v as usize]).sum::<f64>() / l.len().max(1) as f64
    };
    if loops.len() > 1 && length(&loops[1]) > 0.3 * length(&loops[0]) {
        // A ring-shaped region: the wall seen without its floor. Its upper loop is the edge, when
        // the two loops are clearly at different depths.
        let (a, b) = (mean_depth(&loops[0]), mean_depth(&loops[1]));
        if (a - b).abs() < 1.0 {
            return Err(ContourError::TwoLoops {
                first_mm: length(&loops[0]),
                second_mm: length(&loops[1]),
            });
        }
        if b < a {
            loops.swap(0, 1);
        }
    }
    let edge_loop = loops.into_iter().next().ok_or(ContourError::NoDefect {
        deepest_mm: -deepest,
        threshold_mm: threshold,
    })?;

    // Up the wall onto the CT's outer table.
    let points: Vec<Point3<f64>> = edge_loop
        .iter()
        .filter_map(|&v| {
            ct_outer
                .signed_distance(&scan.vertices[v as usize])
                .map(|(_, p)| p)
        })
        .collect();
    let length_mm = (0..points.len())
        .map(|i| (points[(i + 1) % points.len()] - points[i]).norm())
        .sum();
    let normals = scan.vertex_normals();
    let wall = (0..scan.vertices.len())
        .filter(|&i| region[i])
        .filter(|&i| {
            ct_outer
                .normal_at(&scan.vertices[i])
                .is_some_and(|n| n.dot(&normals[i]).abs() < 0.5)
        })
        .map(|i| (scan.vertices[i], centre - depth[i]))
        .collect();
    Ok(Contour {
        points,
        threshold_mm: threshold,
        sigma_mm: sigma,
        region_vertices: best.0,
        length_mm,
        wall,
    })
}
