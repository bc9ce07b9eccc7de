//! Triangle meshes and point sets in millimetres: the data type, loading and saving, hygiene.
//!
//! - [`adjacency`]: vertex-face and vertex-vertex connectivity;
//! - [`io`]: STL, PLY and OBJ readers and writers with errors that name the file and the reason;
//! - [`hygiene`]: merging duplicate vertices, dropping degenerate faces, keeping large components;
//! - [`point_normals`]: normals of a point set without faces.

pub mod adjacency;
mod file_error;
pub mod hygiene;
pub mod io;
mod obj;
mod ply;
pub mod point_normals;

use std::collections::HashMap;

use nalgebra::{Point3, Vector3};
use rayon::slice::ParallelSliceMut;

/// A triangle mesh (or, with no faces, a point set) in millimetres.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TriMesh {
    /// Vertex positions, mm.
    pub vertices: Vec<Point3<f64>>,
    /// Triangles as vertex indices, counter-clockwise seen from outside (normal by right-hand rule).
    pub faces: Vec<[u32; 3]>,
    /// Per-vertex unit normals read from the file, if it had them.
    pub normals: Option<Vec<Vector3<f64>>>,
}

/// Axis-aligned bounds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bounds {
    /// Minimum corner.
    pub min: Point3<f64>,
    /// Maximum corner.
    pub max: Point3<f64>,
}

impl Bounds {
    /// The box's edge lengths.
    pub fn extent(&self) -> Vector3<f64> {
        self.max - self.min
    }
}

impl TriMesh {
    /// A mesh from vertices and faces.
    pub fn new(vertices: Vec<Point3<f64>>, faces: Vec<[u32; 3]>) -> Self {
        Self {
            vertices,
            faces,
            normals: None,
        }
    }

    /// The bounding box, or `None` without vertices.
    pub fn bounds(&self) -> Option<Bounds> {
        let first = *self.vertices.first()?;
        Some(self.vertices.iter().fold(
            Bounds {
                min: first,
                max: first,
            },
            |b, p| Bounds {
                min: b.min.inf(p),
                max: b.max.sup(p),
            },
        ))
    }

    /// The three corners of face `f`.
    pub fn triangle(&self, f: usize) -> [Point3<f64>; 3] {
        self.faces[f].map(|i| self.vertices[i as usize])
    }

    /// The (unnormalized) normal of face `f`: its length is twice the face area.
    pub fn face_normal_scaled(&self, f: usize) -> Vector3<f64> {
        let [a, b, c] = self.triangle(f);
        (b - a).cross(&(c - a))
    }

    /// Median edge length over a sample of faces (every face of small meshes), mm; 0 without faces.
    pub fn median_edge_length(&self) -> f64 {
        let mut e: Vec<f64> = self
            .faces
            .iter()
            .step_by((self.faces.len() / 5000).max(1))
            .map(|f| (self.vertices[f[0] as usize] - self.vertices[f[1] as usize]).norm())
            .collect();
        crate::stats::median(&mut e).unwrap_or(0.0)
    }

    /// Total surface area, mm².
    pub fn area(&self) -> f64 {
        (0..self.faces.len())
            .map(|f| self.face_normal_scaled(f).norm() / 2.0)
            .sum()
    }

    /// Area-weighted vertex normals (unit; zero for vertices with no face of non-zero area).
    pub fn vertex_normals(&self) -> Vec<Vector3<f64>> {
        let mut n = vec![Vector3::zeros(); self.vertices.len()];
        for f in 0..self.faces.len() {
            let w = self.face_normal_scaled(f);
            for &i in &self.faces[f] {
                n[i as usize] += w;
            }
        }
        for v in &mut n {
            let len = v.norm();
            if len > 0.0 {
                *v /= len;
            }
        }
        n
    }

    /// The normals to use: those read from the file, else area-weighted ones from the faces, else
    /// (a point set) estimated from 12 nearest neighbours.
    pub fn normals_or_computed(&self) -> Vec<Vector3<f64>> {
        match &self.normals {
            Some(n) => n.clone(),
            None if self.faces.is_empty() => {
                point_normals::estimate_point_normals(&self.vertices, 12)
            }
            None => self.vertex_normals(),
        }
    }

    /// Signed volume enclosed by the faces (positive for a closed, outward-wound mesh), mm³.
    pub fn signed_volume(&self) -> f64 {
        (0..self.faces.len())
            .map(|f| {
                let [a, b, c] = self.triangle(f);
                a.coords.dot(&b.coords.cross(&c.coords)) / 6.0
            })
            .sum()
    }

    /// The same faces over the vertices moved by `to` (a rigid motion into another frame).
    pub fn moved(&self, to: impl Fn(&Point3<f64>) -> Point3<f64>) -> TriMesh {
        TriMesh::new(self.vertices.iter().map(to).collect(), self.faces.clone())
    }

    /// Flags the vertices on boundary edges (edges used by one face only): the rim of an open scan,
    /// where coverage is partial and normals are least reliable.
    pub fn boundary_vertices(&self) -> Vec<bool> {
        let mut edges: Vec<u64> = self
            .faces
            .iter()
            .flat_map(|f| (0..3).map(move |k| (f[k], f[(k + 1) % 3])))
            .map(|(a, b)| (u64::from(a.min(b)) << 32) | u64::from(a.max(b)))
            .collect();
        edges.par_sort_unstable();
        let mut boundary = vec![false; self.vertices.len()];
        for run in edges.chunk_by(|a, b| a == b).filter(|run| run.len() == 1) {
            boundary[(run[0] >> 32) as usize] = true;
            boundary[(run[0] & 0xffff_ffff) as usize] = true;
        }
        boundary
    }

    /// The sub-mesh of the vertices where `keep` is true and the faces whose three vertices are kept;
    /// returns it with the map from new to old vertex indices.
    pub fn select_vertices(&self, keep: &[bool]) -> (TriMesh, Vec<u32>) {
        let mut new_index = vec![u32::MAX; self.vertices.len()];
        let mut old_index = Vec::new();
        for (i, _) in keep.iter().enumerate().filter(|(_, k)| **k) {
            new_index[i] = old_index.len() as u32;
            old_index.push(i as u32);
        }
        let faces = self
            .faces
            .iter()
            .filter_map(|f| {
                let m = f.map(|i| new_index[i as usize]);
                m.iter().all(|&i| i != u32::MAX).then_some(m)
            })
            .collect();
        let vertices = old_index
            .iter()
            .map(|&i| self.vertices[i as usize])
            .collect();
        let normals = self
            .normals
            .as_ref()
            .map(|n| old_index.iter().map(|&i| n[i as usize]).collect());
        (
            TriMesh {
                vertices,
                faces,
                normals,
            },
            old_index,
        )
    }
}

/// The boundary loops of a face set: the directed edges that no face uses the other way, walked
/// into closed circuits. Where a loop touches itself at a vertex (two faces meeting only there)
/// the walk goes on through it, so a pinched loop stays one loop. Each starts at its lowest vertex
/// index (deterministic). Where a few faces are wound against their neighbours (a scanner's mesh
/// can have them) a walk stops short of its start; such runs are joined end to start, nearest
/// first, where the next run starts within [`JOIN_MM`] of where one ends.
pub fn boundary_loops(vertices: &[Point3<f64>], faces: &[[u32; 3]]) -> Vec<Vec<u32>> {
    // The directed edges as sorted keys (a scan has millions: a sort and binary searches are
    // several times faster than a hash set).
    let key = |a: u32, b: u32| (u64::from(a) << 32) | u64::from(b);
    let mut half_edges: Vec<u64> = faces
        .iter()
        .flat_map(|f| (0..3).map(move |k| key(f[k], f[(k + 1) % 3])))
        .collect();
    half_edges.par_sort_unstable();
    half_edges.dedup();
    // Sorted, each vertex's outgoing edges are one run: `first[v]..first[v + 1]`.
    let count = half_edges.last().map_or(0, |&e| (e >> 32) as usize + 1);
    let mut first = vec![0usize; count + 1];
    for &e in &half_edges {
        first[(e >> 32) as usize + 1] += 1;
    }
    for v in 0..count {
        first[v + 1] += first[v];
    }
    let has_edge = |a: u32, b: u32| {
        let a = a as usize;
        a < count && half_edges[first[a]..first[a + 1]].contains(&key(a as u32, b))
    };
    let mut outgoing: HashMap<u32, Vec<u32>> = HashMap::new();
    for &e in &half_edges {
        let (a, b) = ((e >> 32) as u32, e as u32);
        if !has_edge(b, a) {
            outgoing.entry(a).or_default().push(b);
        }
    }
    outgoing
        .values_mut()
        .for_each(|v| v.sort_unstable_by(|a, b| b.cmp(a)));
    let mut starts: Vec<u32> = outgoing.keys().copied().collect();
    starts.sort_unstable();
    let mut loops = Vec::new();
    let mut open = Vec::new();
    for start in starts {
        let mut chain = Vec::new();
        let mut v = start;
        while let Some(w) = outgoing.get_mut(&v).and_then(Vec::pop) {
            chain.push(v);
            v = w;
        }
        if chain.is_empty() {
            continue;
        }
        if v == start {
            loops.push(chain);
        } else {
            chain.push(v);
            open.push(chain);
        }
    }
    let at = |v: u32| {
        vertices
            .get(v as usize)
            .copied()
            .unwrap_or_else(Point3::origin)
    };
    open.reverse();
    while let Some(mut chain) = open.pop() {
        loop {
            let end = at(chain[chain.len() - 1]);
            let own = (at(chain[0]) - end).norm();
            let next = open
                .iter()
                .enumerate()
                .map(|(k, c)| (k, (at(c[0]) - end).norm()))
                .min_by(|a, b| a.1.total_cmp(&b.1));
            match next {
                Some((k, d)) if d < own && d <= JOIN_MM => {
                    let more = open.remove(k);
                    let skip = usize::from(more.first() == chain.last());
                    chain.extend(&more[skip..]);
                }
                _ => break,
            }
        }
        loops.push(chain);
    }
    loops
}

/// Farthest apart the end of one boundary run and the start of the next may be to be joined, mm.
pub const JOIN_MM: f64 = 2.0;

/// Length of a closed loop of vertex indices, mm.
pub fn loop_length(vertices: &[Point3<f64>], l: &[u32]) -> f64 {
    (0..l.len())
        .map(|i| (vertices[l[(i + 1) % l.len()] as usize] - vertices[l[i] as usize]).norm())
        .sum()
}

/// A flat square of `side` x `side` cells of `spacing_mm`, two triangles each, in the z = 0
/// plane from the origin: a test surface.
#[cfg(test)]
pub(crate) fn plate(side: u32, spacing_mm: f64) -> TriMesh {
    let vertices: Vec<Point3<f64>> = (0..=side)
        .flat_map(|i| {
            (0..=side).map(move |j| {
                Point3::new(spacing_mm * f64::from(i), spacing_mm * f64::from(j), 0.0)
            })
        })
        .collect();
    let at = |i: u32, j: u32| i * (side + 1) + j;
    let faces: Vec<[u32; 3]> = (0..side)
        .flat_map(|i| {
            (0..side).flat_map(move |j| {
                [
                    [at(i, j), at(i + 1, j), at(i + 1, j + 1)],
                    [at(i, j), at(i + 1, j + 1), at(i, j + 1)],
                ]
            })
        })
        .collect();
    TriMesh::new(vertices, faces)
}

#[cfg(test)]
pub(crate) mod test_shapes {
    use super::*;

    /// An icosphere-like UV sphere of radius `r` with outward faces.
    pub fn uv_sphere(r: f64, rings: usize, segments: usize) -> TriMesh {
        let mut v = vec![Point3::new(0.0, 0.0, r)];
        for i in 1..rings {
            let th = std::f64::consts::PI * i as f64 / rings as f64;
            for j in 0..segments {
                let ph = std::f64::consts::TAU * j as f64 / segments as f64;
                v.push(Point3::new(
                    r * th.sin() * ph.cos(),
                    r * th.sin() * ph.sin(),
                    r * th.cos(),
                ));
            }
        }
        v.push(Point3::new(0.0, 0.0, -r));
        let idx = |i: usize, j: usize| (1 + (i - 1) * segments + j % segments) as u32;
        let mut f = Vec::new();
        for j in 0..segments {
            f.push([0, idx(1, j), idx(1, j + 1)]);
        }
        for i in 1..rings - 1 {
            for j in 0..segments {
                f.push([idx(i, j), idx(i + 1, j), idx(i + 1, j + 1)]);
                f.push([idx(i, j), idx(i + 1, j + 1), idx(i, j + 1)]);
            }
        }
        let last = (v.len() - 1) as u32;
        for j in 0..segments {
            f.push([idx(rings - 1, j), last, idx(rings - 1, j + 1)]);
        }
        TriMesh::new(v, f)
    }

    #[test]
    fn a_closed_mesh_has_no_boundary_and_an_open_one_has_its_rim() {
        let s = uv_sphere(10.0, 10, 20);
        assert!(!s.boundary_vertices().iter().any(|&b| b));
        let mut open = s.clone();
        open.faces.truncate(20); // the top cap's fan: its rim is the first ring
        let rim = open.boundary_vertices();
        assert_eq!(rim.iter().filter(|&&b| b).count(), 20);
        assert!(!rim[0], "the pole is inside the cap");
    }

    #[test]
    fn sphere_normals_point_outward_and_volume_is_positive() {
        let s = uv_sphere(10.0, 40, 80);
        let n = s.vertex_normals();
        let worst = s
            .vertices
            .iter()
            .zip(&n)
            .map(|(p, n)| (p.coords / 10.0 - n).norm())
            .fold(0.0, f64::max);
        // Area weighting is first-order accurate on the diagonally split quads of a UV sphere
        // (4.5 degree steps here): within 0.02 rad.
        assert!(worst < 0.02, "worst normal error {worst}");
        let exact = 4.0 / 3.0 * std::f64::consts::PI * 1000.0;
        assert!((s.signed_volume() - exact).abs() / exact < 0.01);
        assert!((s.area() - 4.0 * std::f64::consts::PI * 100.0).abs() / 1256.0 < 0.01);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 3 x 3 plate of 1 mm squares less its middle square: the outer rim (12 edges) and the
    /// hole's (4), each walked from its lowest vertex, the same way round as its faces' edges.
    #[test]
    fn a_plate_with_a_hole_has_its_rim_and_the_hole_as_two_loops() {
        let mesh = plate(3, 1.0);
        // The middle square is the fifth, its two triangles faces 8 and 9.
        let faces: Vec<[u32; 3]> = mesh
            .faces
            .iter()
            .enumerate()
            .filter(|(k, _)| *k != 8 && *k != 9)
            .map(|(_, f)| *f)
            .collect();
        let loops = boundary_loops(&mesh.vertices, &faces);
        let mut lengths: Vec<usize> = loops.iter().map(Vec::len).collect();
        lengths.sort_unstable();
        assert_eq!(lengths, [4, 12]);
        let directed: Vec<(u32, u32)> = faces
            .iter()
            .flat_map(|f| (0..3).map(move |k| (f[k], f[(k + 1) % 3])))
            .collect();
        for l in &loops {
            assert_eq!(
                l[0],
                *l.iter().min().unwrap(),
                "starts at its lowest vertex"
            );
            for k in 0..l.len() {
                let (a, b) = (l[k], l[(k + 1) % l.len()]);
                assert!(directed.contains(&(a, b)), "{a} -> {b} is a face's edge");
                assert!(!directed.contains(&(b, a)), "{b} -> {a} has no face");
            }
        }
        let hole = loops.iter().find(|l| l.len() == 4).unwrap();
        let mut corners = hole.clone();
        corners.sort_unstable();
        assert_eq!(corners, [5, 6, 9, 10]);
        assert!((loop_length(&mesh.vertices, hole) - 4.0).abs() < 1e-12);
    }
}
