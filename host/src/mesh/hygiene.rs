//! Mesh hygiene that real scans and CT exports need: merging duplicate vertices (STL stores every
//! corner separately; scanners split meshes into patches), dropping degenerate faces, and keeping the
//! largest connected components (CT meshes carry hundreds of tiny shells: cavities and bone islands).

use std::collections::HashMap;

use super::TriMesh;

/// What a clean-up did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct HygieneReport {
    /// Vertices merged into another within the tolerance.
    pub merged_vertices: usize,
    /// Faces dropped for repeated corners or (near) zero area.
    pub degenerate_faces: usize,
    /// Vertices no face uses any more, removed.
    pub unreferenced_vertices: usize,
}

/// Merges vertices closer than `tolerance_mm`, drops degenerate faces and unreferenced vertices.
///
/// Vertices are bucketed on a grid of cell `tolerance_mm` and compared with the 27 neighbouring
/// cells, so two vertices within the tolerance always merge, whatever the grid alignment.
pub fn clean(mesh: &TriMesh, tolerance_mm: f64) -> (TriMesh, HygieneReport) {
    let mut report = HygieneReport::default();
    let cell = tolerance_mm.max(1e-9);
    let key = |p: &nalgebra::Point3<f64>| {
        [
            (p.x / cell).floor() as i64,
            (p.y / cell).floor() as i64,
            (p.z / cell).floor() as i64,
        ]
    };
    let mut grid: HashMap<[i64; 3], Vec<u32>> = HashMap::with_capacity(mesh.vertices.len());
    let mut representative = vec![0u32; mesh.vertices.len()];
    for (i, p) in mesh.vertices.iter().enumerate() {
        let k = key(p);
        let mut found = None;
        'search: for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    if let Some(bucket) = grid.get(&[k[0] + dx, k[1] + dy, k[2] + dz])
                        && let Some(&j) = bucket
                            .iter()
                            .find(|&&j| (mesh.vertices[j as usize] - p).norm() <= tolerance_mm)
                    {
                        found = Some(j);
                        break 'search;
                    }
                }
            }
        }
        representative[i] = match found {
            Some(j) => {
                report.merged_vertices += 1;
                j
            }
            None => {
                grid.entry(k).or_default().push(i as u32);
                i as u32
            }
        };
    }
    let area_eps = (tolerance_mm * tolerance_mm).max(1e-18);
    let mut faces = Vec::with_capacity(mesh.faces.len());
    for f in &mesh.faces {
        let m = f.map(|i| representative[i as usize]);
        let [a, b, c] = m.map(|i| mesh.vertices[i as usize]);
        let degenerate = m[0] == m[1]
            || m[1] == m[2]
            || m[0] == m[2]
            || (b - a).cross(&(c - a)).norm() <= area_eps;
        if degenerate {
            report.degenerate_faces += 1;
        } else {
            faces.push(m);
        }
    }
    let mut used = vec![false; mesh.vertices.len()];
    faces
        .iter()
        .flatten()
        .for_each(|&i| used[i as usize] = true);
    if faces.is_empty() {
        // A point set: keep every representative.
        representative.iter().for_each(|&i| used[i as usize] = true);
    }
    let merged = TriMesh {
        vertices: mesh.vertices.clone(),
        faces,
        normals: mesh.normals.clone(),
    };
    let (out, _) = merged.select_vertices(&used);
    report.unreferenced_vertices =
        mesh.vertices.len() - report.merged_vertices - out.vertices.len();
    (out, report)
}

/// Labels each face with its connected component (faces sharing a vertex are connected); returns
/// the labels and the face count of each component.
pub fn face_components(mesh: &TriMesh) -> (Vec<u32>, Vec<usize>) {
    let mut parent: Vec<u32> = (0..mesh.vertices.len() as u32).collect();
    fn root(parent: &mut [u32], mut i: u32) -> u32 {
        while parent[i as usize] != i {
            parent[i as usize] = parent[parent[i as usize] as usize];
            i = parent[i as usize];
        }
        i
    }
    for f in &mesh.faces {
        let a = root(&mut parent, f[0]);
        for &v in &f[1..] {
            let b = root(&mut parent, v);
            if a != b {
                parent[b as usize] = a;
            }
        }
    }
    let mut label_of_root: HashMap<u32, u32> = HashMap::new();
    let mut sizes = Vec::new();
    let labels = mesh
        .faces
        .iter()
        .map(|f| {
            let r = root(&mut parent, f[0]);
            let next = label_of_root.len() as u32;
            let label = *label_of_root.entry(r).or_insert(next);
            if label as usize == sizes.len() {
                sizes.push(0);
            }
            sizes[label as usize] += 1;
            label
        })
        .collect();
    (labels, sizes)
}

/// Keeps the `count` connected components with the most faces (and the vertices they use).
pub fn keep_largest_components(mesh: &TriMesh, count: usize) -> TriMesh {
    let (labels, sizes) = face_components(mesh);
    let mut order: Vec<usize> = (0..sizes.len()).collect();
    order.sort_by_key(|&c| std::cmp::Reverse(sizes[c]));
    let mut keep_component = vec![false; sizes.len()];
    order
        .iter()
        .take(count)
        .for_each(|&c| keep_component[c] = true);
    let faces: Vec<[u32; 3]> = mesh
        .faces
        .iter()
        .zip(&labels)
        .filter(|(_, l)| keep_component[**l as usize])
        .map(|(f, _)| *f)
        .collect();
    let mut used = vec![false; mesh.vertices.len()];
    faces
        .iter()
        .flatten()
        .for_each(|&i| used[i as usize] = true);
    let (out, _) = TriMesh {
        vertices: mesh.vertices.clone(),
        faces,
        normals: mesh.normals.clone(),
    }
    .select_vertices(&used);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::test_shapes::uv_sphere;
    use nalgebra::Point3;

    /// A "triangle soup" as STL stores it: every face with its own three vertices.
    fn soup(mesh: &TriMesh) -> TriMesh {
        let vertices = mesh
            .faces
            .iter()
            .flat_map(|f| f.map(|i| mesh.vertices[i as usize]))
            .collect();
        let faces = (0..mesh.faces.len() as u32)
            .map(|f| [3 * f, 3 * f + 1, 3 * f + 2])
            .collect();
        TriMesh::new(vertices, faces)
    }

    #[test]
    fn soup_merges_back_to_the_indexed_mesh() {
        let sphere = uv_sphere(20.0, 20, 40);
        let (clean_mesh, report) = clean(&soup(&sphere), 1e-6);
        assert_eq!(clean_mesh.vertices.len(), sphere.vertices.len());
        assert_eq!(clean_mesh.faces.len(), sphere.faces.len());
        assert_eq!(
            report.merged_vertices,
            3 * sphere.faces.len() - sphere.vertices.len()
        );
        assert_eq!(report.degenerate_faces, 0);
    }

    #[test]
    fn degenerate_faces_and_orphans_are_dropped() {
        let mut m = uv_sphere(5.0, 8, 16);
        let n = m.faces.len();
        m.faces.push([0, 0, 1]);
        m.vertices.push(Point3::new(100.0, 0.0, 0.0));
        m.vertices.push(Point3::new(100.0, 1e-9, 0.0));
        m.vertices.push(Point3::new(100.0, 0.0, 1e-12));
        let k = m.vertices.len() as u32;
        m.faces.push([k - 3, k - 2, k - 1]); // collapses on merge
        let (c, r) = clean(&m, 1e-6);
        assert_eq!(c.faces.len(), n);
        assert_eq!(r.degenerate_faces, 2);
        assert_eq!(c.vertices.len(), m.vertices.len() - 3);
    }

    #[test]
    fn largest_component_is_kept() {
        let big = uv_sphere(20.0, 20, 40);
        let small = uv_sphere(2.0, 6, 8);
        let mut both = big.clone();
        let off = both.vertices.len() as u32;
        both.vertices.extend(
            small
                .vertices
                .iter()
                .map(|p| p + nalgebra::Vector3::new(50.0, 0.0, 0.0)),
        );
        both.faces
            .extend(small.faces.iter().map(|f| f.map(|i| i + off)));
        let (_, sizes) = face_components(&both);
        assert_eq!(sizes.len(), 2);
        let kept = keep_largest_components(&both, 1);
        assert_eq!(kept.faces.len(), big.faces.len());
        assert_eq!(kept.vertices.len(), big.vertices.len());
    }
}
