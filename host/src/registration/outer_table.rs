//! The CT model's outer table (ectocranial surface): the only part a surface scan can see, and so the
//! only part the scan may register to (otherwise it can lock onto the inner table 4-8 mm below).
//!
//! Two rules, both over vertices with outward (out-of-bone) normals:
//! - [`seed_rule`], the seed paper's reference rule: keep `q` when `(q - o) . n > 0`, `o` the
//!   vertex centroid. It assumes the skull is star-shaped about `o` and fails where it is not: the
//!   orbits and the skull base face the centroid although they are outer surface, and inner-table
//!   patches that happen to face away from it are kept.
//! - [`visible_from_outside`]: keep `q` when the outside world is visible from it. Rays leave `q`
//!   along the normal and along a cone around it through a voxel occupancy grid of the surface; a
//!   ray that leaves the grid without meeting an occupied voxel escapes. `q` is outer when most rays
//!   escape. An inner-table vertex looks into the cranial cavity and its rays end on the opposite
//!   inner table, wherever the centroid is; an outer-table vertex in an orbit or behind the zygoma
//!   still sees out through most of its cone.

use nalgebra::{Point3, Rotation3, Unit, Vector3};
use rayon::prelude::*;
use std::sync::atomic::{AtomicBool, Ordering};

use crate::mesh::TriMesh;
use crate::mesh::adjacency::{Csr, vertex_neighbours};

/// The reference rule: `(q - o) . n > 0` with `o` the vertex centroid.
pub fn seed_rule(mesh: &TriMesh, normals: &[Vector3<f64>]) -> Vec<bool> {
    let n = mesh.vertices.len().max(1) as f64;
    let o = mesh.vertices.iter().map(|p| p.coords).sum::<Vector3<f64>>() / n;
    mesh.vertices
        .iter()
        .zip(normals)
        .map(|(q, n)| (q.coords - o).dot(n) > 0.0)
        .collect()
}

/// Parameters of [`visible_from_outside`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VisibilityParams {
    /// Rays on the cone around the normal (the normal ray is always cast too).
    pub cone_rays: usize,
    /// Half-angle of the cone, degrees.
    pub cone_half_angle_deg: f64,
    /// Fraction of all rays that must escape.
    pub min_escape_fraction: f64,
    /// Edge of the occupancy voxels, mm.
    pub voxel_mm: f64,
    /// One vertex in this many is ray-cast; the others inherit the nearest seed's verdict.
    pub seed_stride: usize,
}

impl Default for VisibilityParams {
    fn default() -> Self {
        Self {
            cone_rays: 6,
            cone_half_angle_deg: 35.0,
            min_escape_fraction: 0.5,
            voxel_mm: 1.5,
            seed_stride: 16,
        }
    }
}

/// Why the visibility rule could not run.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BadMesh(pub String);

impl std::fmt::Display for BadMesh {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "cannot test the CT mesh for visibility: {}", self.0)
    }
}

impl std::error::Error for BadMesh {}

/// Unit directions: the normal, then `count` directions on a cone of `half_angle` about it.
fn cone(normal: &Vector3<f64>, count: usize, half_angle: f64) -> Vec<Vector3<f64>> {
    let helper = if normal.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let axis = Unit::new_normalize(normal.cross(&helper));
    let tilted = Rotation3::from_axis_angle(&axis, half_angle) * normal;
    let spin = Unit::new_unchecked(*normal);
    std::iter::once(*normal)
        .chain((0..count).map(|k| {
            Rotation3::from_axis_angle(&spin, std::f64::consts::TAU * k as f64 / count as f64)
                * tilted
        }))
        .collect()
}

/// A box of cubic voxels: where a point falls.
struct VoxelGrid {
    origin: Vector3<f64>,
    voxel: f64,
    dims: [usize; 3],
}

impl VoxelGrid {
    fn coords(&self, p: &Vector3<f64>) -> [i64; 3] {
        [0, 1, 2].map(|k| ((p[k] - self.origin[k]) / self.voxel).floor() as i64)
    }

    fn index(&self, c: [i64; 3]) -> Option<usize> {
        (0..3)
            .all(|k| c[k] >= 0 && (c[k] as usize) < self.dims[k])
            .then(|| (c[0] as usize * self.dims[1] + c[1] as usize) * self.dims[2] + c[2] as usize)
    }

    fn cell(&self, p: &Vector3<f64>) -> Option<usize> {
        self.index(self.coords(p))
    }
}

/// Voxels touched by the mesh surface.
struct Occupancy {
    grid: VoxelGrid,
    occupied: Vec<bool>,
}

impl Occupancy {
    /// Marks the voxel of every vertex, and samples every triangle longer than half a voxel at
    /// half-voxel steps, so that no voxel the surface passes through stays free.
    fn new(mesh: &TriMesh, voxel: f64) -> Result<Self, BadMesh> {
        let b = mesh
            .bounds()
            .ok_or_else(|| BadMesh("the mesh has no vertices".into()))?;
        let origin = b.min.coords - Vector3::repeat(2.0 * voxel);
        let size = b.extent() + Vector3::repeat(4.0 * voxel);
        let dims = [0, 1, 2].map(|k| (size[k] / voxel).ceil() as usize + 1);
        let cells = dims[0]
            .checked_mul(dims[1])
            .and_then(|n| n.checked_mul(dims[2]));
        let cells = cells.filter(|&n| n <= 1 << 31).ok_or_else(|| {
            BadMesh(format!(
                "occupancy grid of {dims:?} voxels is too large; raise the voxel size"
            ))
        })?;
        let grid = VoxelGrid {
            origin,
            voxel,
            dims,
        };
        // Marking is idempotent, so the faces mark the grid in parallel, in any order.
        let marked: Vec<AtomicBool> = (0..cells).map(|_| AtomicBool::new(false)).collect();
        let mark = |p: &Point3<f64>| {
            if let Some(cell) = grid.cell(&p.coords) {
                marked[cell].store(true, Ordering::Relaxed);
            }
        };
        mesh.vertices.par_iter().for_each(mark);
        (0..mesh.faces.len()).into_par_iter().for_each(|f| {
            let [a, b, c] = mesh.triangle(f);
            let longest = (b - a).norm().max((c - a).norm()).max((c - b).norm());
            let n = (2.0 * longest / voxel).ceil() as usize;
            if n > 1 {
                for i in 0..=n {
                    for j in 0..=n - i {
                        mark(
                            &(a + (b - a) * (i as f64 / n as f64)
                                + (c - a) * (j as f64 / n as f64)),
                        );
                    }
                }
            }
        });
        Ok(Self {
            grid,
            occupied: marked.into_iter().map(AtomicBool::into_inner).collect(),
        })
    }

    /// Whether a ray from `start` along unit `dir` leaves the grid without meeting an occupied voxel
    /// after the first free one (the run of occupied voxels at the start is the vertex's own surface).
    fn escapes(&self, start: &Vector3<f64>, dir: &Vector3<f64>) -> bool {
        // Amanatides-Woo voxel traversal.
        let grid = &self.grid;
        let mut c = grid.coords(start);
        let step = [0, 1, 2].map(|k| if dir[k] >= 0.0 { 1i64 } else { -1 });
        let mut t_max = [0.0f64; 3];
        let mut t_delta = [f64::INFINITY; 3];
        for k in 0..3 {
            if dir[k].abs() > 1e-12 {
                let boundary = grid.origin[k] + (c[k] + i64::from(step[k] > 0)) as f64 * grid.voxel;
                t_max[k] = (boundary - start[k]) / dir[k];
                t_delta[k] = grid.voxel / dir[k].abs();
            } else {
                t_max[k] = f64::INFINITY;
            }
        }
        let mut left_own_surface = false;
        let mut own_run = 0;
        loop {
            let Some(cell) = grid.index(c) else {
                return true;
            };
            if self.occupied[cell] {
                if left_own_surface {
                    return false;
                }
                own_run += 1;
                if own_run > 3 {
                    return false;
                }
            } else {
                left_own_surface = true;
            }
            let k = if t_max[0] < t_max[1] {
                if t_max[0] < t_max[2] { 0 } else { 2 }
            } else if t_max[1] < t_max[2] {
                1
            } else {
                2
            };
            c[k] += step[k];
            t_max[k] += t_delta[k];
        }
    }
}

/// Casts the vertex's rays, stopping as soon as the verdict is certain.
fn sees_outside(
    grid: &Occupancy,
    q: &Point3<f64>,
    n: &Vector3<f64>,
    params: &VisibilityParams,
) -> bool {
    if n.norm_squared() < 0.5 {
        return false;
    }
    let total = params.cone_rays + 1;
    let needed = (params.min_escape_fraction * total as f64).ceil() as usize;
    let (mut escaped, mut blocked) = (0, 0);
    for dir in cone(n, params.cone_rays, params.cone_half_angle_deg.to_radians()) {
        if grid.escapes(&q.coords, &dir) {
            escaped += 1;
        } else {
            blocked += 1;
        }
        if escaped >= needed || blocked > total - needed {
            break;
        }
    }
    escaped >= needed
}

/// The visibility rule (see the module documentation).
///
/// Rays are cast from a sample of seed vertices (one in `params.seed_stride`, and every vertex of a
/// component too small to hold one); each other vertex takes the verdict of the seed nearest to it
/// along mesh edges (multi-source breadth-first search). The two tables meet only at rims and
/// walls, so a verdict never crosses from one table to the other except within a few edges of a rim.
pub fn visible_from_outside(
    mesh: &TriMesh,
    normals: &[Vector3<f64>],
    params: &VisibilityParams,
) -> Result<Vec<bool>, BadMesh> {
    let grid = Occupancy::new(mesh, params.voxel_mm)?;
    let n = mesh.vertices.len();
    let stride = params.seed_stride.max(1);
    let seeds: Vec<u32> = (0..n as u32).step_by(stride).collect();
    let seed_verdicts: Vec<bool> = seeds
        .par_iter()
        .map(|&v| {
            sees_outside(
                &grid,
                &mesh.vertices[v as usize],
                &normals[v as usize],
                params,
            )
        })
        .collect();
    let mut verdict: Vec<Option<bool>> = vec![None; n];
    for (&v, &ok) in seeds.iter().zip(&seed_verdicts) {
        verdict[v as usize] = Some(ok);
    }
    let neighbours = vertex_neighbours(mesh);
    let mut queue: std::collections::VecDeque<u32> = seeds.iter().copied().collect();
    while let Some(v) = queue.pop_front() {
        let label = verdict[v as usize];
        for &w in neighbours.row(v) {
            if verdict[w as usize].is_none() {
                verdict[w as usize] = label;
                queue.push_back(w);
            }
        }
    }
    // Vertices no seed reached (tiny separate shells): decide each on its own.
    let mut outer: Vec<bool> = verdict
        .par_iter()
        .enumerate()
        .map(|(v, known)| {
            known.unwrap_or_else(|| sees_outside(&grid, &mesh.vertices[v], &normals[v], params))
        })
        .collect();
    overrule_lone_seeds(&mut outer, &verdict, &seeds, &neighbours);
    Ok(outer)
}

/// Seeds a patch of one verdict may hold and still be taken as its seeds' misjudgement.
const LONE_SEEDS: usize = 2;

/// Gives each patch of one verdict (a connected set of vertices) that holds at most
/// [`LONE_SEEDS`] seeds inside a surface of the other verdict that surface's verdict. A table is
/// one large surface and the two meet along rims and walls; a patch of a seed or two is the
/// verdict of its seeds' rays alone, one blocked by a voxel of the coarse grid (on SkullFix 033,
/// a hole 3 mm wide in the outer table beside the defect, over which the contour's edge points
/// were moved a millimetre to the hole's border) or one that slipped out through a gap. A
/// patch that reaches no vertex of the other verdict (a shell of its own) keeps its verdict.
fn overrule_lone_seeds(
    outer: &mut [bool],
    verdict: &[Option<bool>],
    seeds: &[u32],
    neighbours: &Csr,
) {
    let is_seed = {
        let mut s = vec![false; outer.len()];
        seeds.iter().for_each(|&v| s[v as usize] = true);
        s
    };
    let mut seen = vec![false; outer.len()];
    let mut stack = Vec::new();
    for start in 0..outer.len() {
        if seen[start] || verdict[start].is_none() {
            continue;
        }
        let label = outer[start];
        let (mut patch, mut patch_seeds, mut bordered) = (Vec::new(), 0, false);
        seen[start] = true;
        stack.push(start as u32);
        while let Some(v) = stack.pop() {
            patch.push(v);
            patch_seeds += usize::from(is_seed[v as usize]);
            for &w in neighbours.row(v) {
                if outer[w as usize] != label {
                    bordered = true;
                } else if !seen[w as usize] {
                    seen[w as usize] = true;
                    stack.push(w);
                }
            }
        }
        if bordered && patch_seeds <= LONE_SEEDS {
            patch.iter().for_each(|&v| outer[v as usize] = !label);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 30 x 30 grid of vertices, 1 mm apart, two triangles per square.
    fn grid() -> TriMesh {
        let side = 30;
        let vertices = (0..side * side)
            .map(|i| Point3::new((i % side) as f64, (i / side) as f64, 0.0))
            .collect();
        let faces = (0..side - 1)
            .flat_map(|y| (0..side - 1).map(move |x| (x, y)))
            .flat_map(|(x, y)| {
                let v = (y * side + x) as u32;
                let s = side as u32;
                [[v, v + 1, v + s + 1], [v, v + s + 1, v + s]]
            })
            .collect();
        TriMesh::new(vertices, faces)
    }

    /// Regression (SkullFix 033): a seed whose rays a coarse voxel blocked left a hole in the
    /// outer table beside the defect. A patch holding one seed, inside either verdict, takes the
    /// surrounding verdict; a large region of the other verdict (a table) keeps its own.
    #[test]
    fn regression_a_lone_seeds_patch_takes_the_verdict_around_it() {
        let mesh = grid();
        let side = 30;
        let at = |x: usize, y: usize| y * side + x;
        // The left third is the other table; one seed misjudged in each.
        let mut outer: Vec<bool> = (0..side * side).map(|i| i % side >= 10).collect();
        let hole = [(22, 22), (23, 22), (22, 23), (23, 23)];
        let island = [(4, 15), (5, 15), (4, 16)];
        hole.iter().for_each(|&(x, y)| outer[at(x, y)] = false);
        island.iter().for_each(|&(x, y)| outer[at(x, y)] = true);
        let seeds: Vec<u32> = (0..side * side)
            .filter(|&i| (i % side) % 4 == 1 && (i / side) % 4 == 1)
            .map(|i| i as u32)
            .chain([at(22, 22) as u32, at(4, 15) as u32])
            .collect();
        let verdict: Vec<Option<bool>> = outer.iter().map(|&o| Some(o)).collect();
        overrule_lone_seeds(&mut outer, &verdict, &seeds, &vertex_neighbours(&mesh));
        assert!(hole.iter().all(|&(x, y)| outer[at(x, y)]), "the hole stays");
        assert!(
            island.iter().all(|&(x, y)| !outer[at(x, y)]),
            "the island stays"
        );
        let left = (0..side * side).filter(|&i| i % side < 10);
        assert!(
            left.clone().all(|i| !outer[i]),
            "the other table lost vertices"
        );
        assert!(
            (0..side * side)
                .filter(|&i| i % side >= 10)
                .all(|i| outer[i])
        );
    }

    #[test]
    fn cone_directions_are_unit_and_at_the_half_angle() {
        let n = Vector3::new(0.3, -0.5, 0.8).normalize();
        let dirs = cone(&n, 6, 0.5);
        assert_eq!(dirs.len(), 7);
        for d in &dirs[1..] {
            assert!((d.norm() - 1.0).abs() < 1e-12);
            assert!((d.dot(&n).acos() - 0.5).abs() < 1e-12);
        }
    }
}
