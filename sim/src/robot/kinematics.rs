//! The simulated LBR iiwa 7 R800's own forward kinematics, independent of the appliance's: the
//! product of exponentials over the joint screws read off the URDF's zero posture (every joint on
//! the base's z line, the arm straight up), not Denavit-Hartenberg tables.
//!
//! At zero the joints' axes are, from the base: A1 `+z`, A2 `+y` at 340 mm, A3 `+z`, A4 `-y` at
//! 740 mm, A5 `+z`, A6 `+y` at 1,140 mm, A7 `+z`; the flange sits at 1,266 mm with the base's
//! orientation (`shared/specs/kuka-fri.md`: 0.340 + 0.400 + 0.400 + 0.126 m). mm and radians.

use nalgebra::{Isometry3, Point3, Rotation3, Translation3, Unit, UnitQuaternion, Vector3};

/// Joint position limits, degrees.
pub const POSITION_LIMIT_DEG: [f64; 7] = [170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 175.0];
/// Joint velocity limits, degrees per second.
pub const VELOCITY_LIMIT_DEG_S: [f64; 7] = [98.0, 98.0, 100.0, 130.0, 140.0, 180.0, 180.0];

/// Flange height at the zero posture, mm.
const FLANGE_MM: f64 = 1266.0;

/// Axis direction and a point on it, at the zero posture.
fn screw(joint: usize) -> (Vector3<f64>, Point3<f64>) {
    let on_z = |z: f64| Point3::new(0.0, 0.0, z);
    match joint {
        0 => (Vector3::z(), on_z(0.0)),
        1 => (Vector3::y(), on_z(340.0)),
        2 => (Vector3::z(), on_z(340.0)),
        3 => (-Vector3::y(), on_z(740.0)),
        4 => (Vector3::z(), on_z(740.0)),
        5 => (Vector3::y(), on_z(1140.0)),
        _ => (Vector3::z(), on_z(1140.0)),
    }
}

/// `exp([S] theta)` for a revolute screw: rotation about the axis through the point.
fn exp_screw(axis: &Vector3<f64>, point: &Point3<f64>, theta: f64) -> Isometry3<f64> {
    let r = Rotation3::from_axis_angle(&Unit::new_normalize(*axis), theta);
    let t = point.coords - r * point.coords;
    Isometry3::from_parts(
        Translation3::from(t),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

/// Base -> flange for joints `q`.
pub fn flange(q: &[f64; 7]) -> Isometry3<f64> {
    let home = Isometry3::translation(0.0, 0.0, FLANGE_MM);
    (0..7).rev().fold(home, |t, i| {
        let (w, p) = screw(i);
        exp_screw(&w, &p, q[i]) * t
    })
}

/// Whether `q` is inside the position limits.
pub fn within_limits(q: &[f64; 7]) -> bool {
    q.iter()
        .zip(POSITION_LIMIT_DEG)
        .all(|(a, l)| a.is_finite() && a.abs() <= l.to_radians())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    #[test]
    fn zero_posture_stands_straight_up() {
        let t = flange(&[0.0; 7]);
        assert!((t.translation.vector - Vector3::new(0.0, 0.0, 1266.0)).norm() < 1e-9);
        assert!(t.rotation.angle() < 1e-12);
    }

    #[test]
    fn a2_at_90_degrees_lays_the_arm_along_x() {
        // Rotating about +y by +90 degrees turns +z into +x: the 926 mm above A2 point along +x.
        let mut q = [0.0; 7];
        q[1] = FRAC_PI_2;
        let p = flange(&q).translation.vector;
        assert!((p - Vector3::new(926.0, 0.0, 340.0)).norm() < 1e-9, "{p:?}");
    }

    #[test]
    fn a4_at_90_degrees_folds_the_forearm_back_along_minus_x() {
        // A4's axis is -y: +90 degrees turns +z into -x for the 526 mm past it.
        let mut q = [0.0; 7];
        q[3] = FRAC_PI_2;
        let p = flange(&q).translation.vector;
        assert!(
            (p - Vector3::new(-526.0, 0.0, 740.0)).norm() < 1e-9,
            "{p:?}"
        );
    }

    #[test]
    fn a1_and_a7_turn_about_the_vertical() {
        let mut q = [0.0; 7];
        q[1] = FRAC_PI_2;
        q[0] = FRAC_PI_2;
        let p = flange(&q).translation.vector;
        assert!((p - Vector3::new(0.0, 926.0, 340.0)).norm() < 1e-9, "{p:?}");
        assert!(within_limits(&q));
        q[6] = 4.0;
        assert!(!within_limits(&q));
    }
}
