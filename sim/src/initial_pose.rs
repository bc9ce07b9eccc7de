//! Simulated initial-pose error: what landmark picking or a coarse alignment leaves for the ICP.

use nalgebra::{Isometry3, Point3, Rotation3, Unit, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// `pose` (mapping into the frame where `centre` lies) moved by exactly `deg` about a random axis
/// through `centre` and exactly `mm` along a random direction, both drawn from `seed`.
pub fn perturb(
    pose: &Isometry3<f64>,
    centre: &Point3<f64>,
    deg: f64,
    mm: f64,
    seed: u64,
) -> Isometry3<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut unit = || loop {
        let v = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        if (1e-3..=1.0).contains(&v.norm_squared()) {
            return v.normalize();
        }
    };
    let axis = Unit::new_normalize(unit());
    let direction = unit();
    let r = Rotation3::from_axis_angle(&axis, deg.to_radians());
    let delta = Isometry3::from_parts(
        (centre.coords - r * centre.coords + mm * direction).into(),
        r.into(),
    );
    delta * pose
}

/// What picking landmarks leaves of the scan -> CT pose: the true pose `scan_to_ct` moved by
/// [`LANDMARK_DEG`] and [`LANDMARK_MM`] about the defect's `centre` (CT frame), drawn from `seed`.
pub fn after_landmarks(
    scan_to_ct: &Isometry3<f64>,
    centre: &Point3<f64>,
    seed: u64,
) -> Isometry3<f64> {
    perturb(scan_to_ct, centre, LANDMARK_DEG, LANDMARK_MM, seed)
}

/// The rotation a landmark pick leaves for the ICP, degrees.
pub const LANDMARK_DEG: f64 = 2.0;
/// The translation a landmark pick leaves for the ICP, mm.
pub const LANDMARK_MM: f64 = 2.0;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_perturbation_has_exactly_the_asked_size() {
        let pose = Isometry3::new(Vector3::new(1.0, 2.0, 3.0), Vector3::new(0.1, 0.2, 0.3));
        let centre = Point3::new(10.0, -20.0, 30.0);
        for seed in 0..20 {
            let moved = perturb(&pose, &centre, 3.0, 2.0, seed);
            let delta = moved * pose.inverse();
            assert!((delta.rotation.angle().to_degrees() - 3.0).abs() < 1e-9);
            assert!(((delta * centre) - centre).norm() - 2.0 < 1e-9);
            assert!(((delta * centre) - centre).norm() > 2.0 - 1e-9);
        }
    }
}
