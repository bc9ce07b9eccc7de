//! Nearest-neighbour search over a fixed point set (kiddo's immutable k-d tree).

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::Point3;

/// A static point set indexed for nearest-neighbour queries.
pub struct PointIndex {
    tree: ImmutableKdTree<f64, 3>,
}

/// Why an index could not be built.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EmptyPointSet;

impl std::fmt::Display for EmptyPointSet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("cannot index an empty point set")
    }
}

impl std::error::Error for EmptyPointSet {}

impl PointIndex {
    /// Indexes `points` (built in parallel).
    pub fn new(points: &[Point3<f64>]) -> Result<Self, EmptyPointSet> {
        if points.is_empty() {
            return Err(EmptyPointSet);
        }
        let coords: Vec<[f64; 3]> = points.iter().map(|p| [p.x, p.y, p.z]).collect();
        ImmutableKdTree::new_from_slice_parallel(&coords)
            .map(|tree| Self { tree })
            .map_err(|_| EmptyPointSet)
    }

    /// Index of the nearest point and its squared distance.
    pub fn nearest(&self, p: &Point3<f64>) -> (u32, f64) {
        let n = self
            .tree
            .query(&[p.x, p.y, p.z])
            .nearest_one::<SquaredEuclidean<f64>>()
            .execute();
        (n.item, n.distance)
    }

    /// Indices of the `k` nearest points, nearest first.
    pub fn nearest_k(&self, p: &Point3<f64>, k: usize) -> Vec<u32> {
        let Some(k) = std::num::NonZero::new(k) else {
            return Vec::new();
        };
        self.tree
            .query(&[p.x, p.y, p.z])
            .nearest_n::<SquaredEuclidean<f64>>(k)
            .execute()
            .into_iter()
            .map(|n| n.item)
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_matches_brute_force() {
        let pts: Vec<Point3<f64>> = (0..500)
            .map(|i| {
                let t = i as f64;
                Point3::new(
                    (t * 0.37).sin() * 10.0,
                    (t * 0.11).cos() * 7.0,
                    (t * 0.05).sin() * 3.0,
                )
            })
            .collect();
        let index = PointIndex::new(&pts).unwrap();
        for q in [
            Point3::new(0.1, 0.2, 0.3),
            Point3::new(-5.0, 4.0, 1.0),
            Point3::new(9.0, -6.0, -2.0),
        ] {
            let brute = (0..pts.len())
                .min_by(|&a, &b| (pts[a] - q).norm().total_cmp(&(pts[b] - q).norm()))
                .unwrap();
            let (i, d2) = index.nearest(&q);
            assert_eq!(i as usize, brute);
            assert!((d2 - (pts[brute] - q).norm_squared()).abs() < 1e-9);
            assert_eq!(index.nearest_k(&q, 3)[0] as usize, brute);
        }
        assert!(PointIndex::new(&[]).is_err());
    }
}
