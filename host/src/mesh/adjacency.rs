//! Mesh connectivity in compressed rows: the faces around each vertex, the neighbours of each vertex.

use super::TriMesh;

/// A list per index, stored contiguously (compressed sparse rows).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Csr {
    start: Vec<u32>,
    items: Vec<u32>,
}

impl Csr {
    /// Rows from `(row, item)` pairs over `rows` rows (two passes over `pairs`).
    fn build<I: Iterator<Item = (u32, u32)> + Clone>(rows: usize, pairs: I) -> Self {
        let mut start = vec![0u32; rows + 1];
        for (r, _) in pairs.clone() {
            start[r as usize + 1] += 1;
        }
        for i in 0..rows {
            start[i + 1] += start[i];
        }
        let mut fill = start.clone();
        let mut items = vec![0u32; start[rows] as usize];
        for (r, item) in pairs {
            items[fill[r as usize] as usize] = item;
            fill[r as usize] += 1;
        }
        Self { start, items }
    }

    /// The items of row `i`.
    pub fn row(&self, i: u32) -> &[u32] {
        &self.items[self.start[i as usize] as usize..self.start[i as usize + 1] as usize]
    }

    /// Number of rows.
    pub fn rows(&self) -> usize {
        self.start.len() - 1
    }
}

/// The faces around each vertex.
pub fn vertex_faces(mesh: &TriMesh) -> Csr {
    let pairs = mesh
        .faces
        .iter()
        .enumerate()
        .flat_map(|(f, face)| face.iter().map(move |&v| (v, f as u32)));
    Csr::build(mesh.vertices.len(), pairs)
}

/// The neighbours of each vertex along mesh edges, each once, in ascending order (built in
/// parallel over blocks of vertices, then concatenated).
pub fn vertex_neighbours(mesh: &TriMesh) -> Csr {
    use rayon::prelude::*;
    let faces = vertex_faces(mesh);
    let n = mesh.vertices.len() as u32;
    let block = (n / 32).max(1024);
    let blocks: Vec<(Vec<u32>, Vec<u32>)> = (0..n.div_ceil(block))
        .into_par_iter()
        .map(|b| {
            let (mut lengths, mut items, mut row) =
                (Vec::new(), Vec::new(), Vec::with_capacity(32));
            for v in b * block..((b + 1) * block).min(n) {
                row.clear();
                row.extend(
                    faces
                        .row(v)
                        .iter()
                        .flat_map(|&f| mesh.faces[f as usize])
                        .filter(|&w| w != v),
                );
                row.sort_unstable();
                row.dedup();
                items.extend_from_slice(&row);
                lengths.push(row.len() as u32);
            }
            (lengths, items)
        })
        .collect();
    let mut start = Vec::with_capacity(n as usize + 1);
    start.push(0u32);
    let mut items = Vec::with_capacity(blocks.iter().map(|b| b.1.len()).sum());
    for (lengths, block_items) in blocks {
        for l in lengths {
            start.push(start[start.len() - 1] + l);
        }
        items.extend_from_slice(&block_items);
    }
    Csr { start, items }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::test_shapes::uv_sphere;

    #[test]
    fn rings_of_a_closed_mesh() {
        let s = uv_sphere(10.0, 6, 8);
        let faces = vertex_faces(&s);
        let neighbours = vertex_neighbours(&s);
        assert_eq!(faces.row(0).len(), 8, "the pole touches its fan");
        assert_eq!(neighbours.row(0).len(), 8);
        // On a closed triangle mesh each vertex has as many neighbours as faces.
        for v in 0..s.vertices.len() as u32 {
            assert_eq!(faces.row(v).len(), neighbours.row(v).len());
        }
    }
}
