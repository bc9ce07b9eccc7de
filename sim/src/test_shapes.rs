//! Shapes the unit tests share.

use nalgebra::Point3;

/// The closed box from `lo` to `hi` (outward-wound triangles).
pub fn closed_box(lo: [f64; 3], hi: [f64; 3]) -> (Vec<Point3<f64>>, Vec<[u32; 3]>) {
    let v = (0..8)
        .map(|i| {
            let pick = |bit: usize, k: usize| if i & bit == 0 { lo[k] } else { hi[k] };
            Point3::new(pick(1, 0), pick(2, 1), pick(4, 2))
        })
        .collect();
    let f = vec![
        [0, 2, 1],
        [1, 2, 3],
        [4, 5, 6],
        [5, 7, 6],
        [0, 1, 4],
        [1, 5, 4],
        [2, 6, 3],
        [3, 6, 7],
        [0, 4, 2],
        [2, 4, 6],
        [1, 3, 5],
        [3, 7, 5],
    ];
    (v, f)
}
