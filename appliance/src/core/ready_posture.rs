//! The ready posture the arm works around (where the robot waits before a cut, the first
//! inverse's start, the null space's pull): of every posture that holds the cutter tip
//! [`READY_HEIGHT_MM`] above the fixture with the tool axis vertical, the one
//! farthest from the joint limits and from the elbow's and wrist's singularities (joints 4 and 6
//! at 0°), each as a share of the joint's range: the least of these first, their mean among
//! postures equal in the least (the elbow's fold, fixed by where the wrist is, often decides the
//! least for a whole circle of swivels).
//!
//! The family is searched in closed form ([`Arm::posture`]) over a grid of the elbow's swivel and
//! the tool's roll about its axis, in every branch of the shoulder, elbow and wrist: where the
//! tool is mounted at an angle to the flange, the roll moves the wrist, and with it the posture
//! a plan's tilted axes leave room for. A plan's axes lean 35 to 58° from the vertical on a real
//! skull: the ready posture is the centre they lean about. The grid and its order are fixed, so
//! the result is deterministic; nothing allocates.

use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

use super::kinematics::{Arm, Branch, JOINTS, Joints, POSITION_LIMIT_DEG};

/// How far above the fixture the ready posture holds the cutter tip, mm: clear of any implant.
pub const READY_HEIGHT_MM: f64 = 50.0;

/// Grid step of the swivel and the roll, degrees.
const GRID_DEG: f64 = 3.0;

/// How far `q` is from every joint limit and from the elbow's and wrist's singularities, each
/// as a share of the joint's range (0 at a limit or a singularity): the least, and the mean.
pub fn clearance(q: &Joints) -> (f64, f64) {
    let share = |k: usize| q[k].abs() / POSITION_LIMIT_DEG[k].to_radians();
    let terms = (0..JOINTS)
        .map(|k| 1.0 - share(k))
        .chain([share(3), share(5)]);
    let (least, sum) = terms.fold((f64::INFINITY, 0.0), |(l, s), t| (l.min(t), s + t));
    (least, sum / (JOINTS + 2) as f64)
}

/// Whether clearance `a` is better than `b`: a larger least, or an equal least (within 1e-9)
/// and a larger mean.
fn better(a: (f64, f64), b: (f64, f64)) -> bool {
    a.0 > b.0 + 1e-9 || (a.0 >= b.0 - 1e-9 && a.1 > b.1)
}

/// The ready posture for a tool mounted at `flange_to_tcp` over a fixture at `fixture` (Base
/// frame, mm), with its least [`clearance`]; `None` when no posture reaches it inside every joint
/// limit.
pub fn ready_posture(
    flange_to_tcp: &Isometry3<f64>,
    fixture: &Point3<f64>,
) -> Option<(Joints, f64)> {
    let steps = (360.0 / GRID_DEG) as usize;
    let at = |k: usize| (k as f64 * GRID_DEG - 180.0).to_radians();
    let tcp_to_flange = flange_to_tcp.inverse();
    let mut best: Option<(Joints, (f64, f64))> = None;
    for roll in (0..steps).map(at) {
        // The cutter points down (TCP z along -z); the roll turns its x about the vertical.
        let x = Vector3::new(libm::cos(roll), libm::sin(roll), 0.0);
        let z = -Vector3::z();
        let frame = Rotation3::from_basis_unchecked(&[x, z.cross(&x), z]);
        let tcp = Isometry3::from_parts(
            Translation3::from(fixture.coords + Vector3::z() * READY_HEIGHT_MM),
            UnitQuaternion::from_rotation_matrix(&frame),
        );
        let flange = tcp * tcp_to_flange;
        for swivel in (0..steps).map(at) {
            for branch in Branch::ALL {
                let Some(q) = Arm::posture(&flange, swivel, branch) else {
                    continue;
                };
                let score = clearance(&q);
                if best.is_none_or(|(_, b)| better(score, b)) {
                    best = Some((q, score));
                }
            }
        }
    }
    best.map(|(q, (least, _))| (q, least))
        .filter(|&(_, least)| least > 0.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::kinematics::{IkTolerance, TcpState};
    use crate::core::limits::{FIXTURE_MM, Limits};

    #[test]
    fn the_reference_cells_ready_posture_is_the_searched_one() {
        let limits = Limits::default();
        let fixture = Point3::from(FIXTURE_MM);
        let (q, score) = ready_posture(&limits.flange_to_tcp, &fixture).unwrap();
        for k in 0..JOINTS {
            assert!(
                (q[k] - limits.ready[k]).abs() < 0.01_f64.to_radians(),
                "joint {}: searched {:.3}°, configured {:.3}° (searched {:?}, {score})",
                k + 1,
                q[k].to_degrees(),
                limits.ready[k].to_degrees(),
                q.map(f64::to_degrees)
            );
        }
        assert!(score > 0.35, "clearance {score}");
        let t = limits.arm().tcp(&q);
        let above = fixture + Vector3::z() * READY_HEIGHT_MM;
        assert!((t.position - above).norm() < 1e-6, "{:?}", t.position);
        assert!(t.axis.z > 1.0 - 1e-9, "{:?}", t.axis);
    }

    #[test]
    fn a_straight_tool_gets_a_ready_posture_with_its_cutter_down_over_the_fixture() {
        let straight = Isometry3::translation(0.0, 0.0, 150.0);
        let fixture = Point3::new(560.0, 50.0, 200.0);
        let (q, score) = ready_posture(&straight, &fixture).unwrap();
        assert!(score > 0.2, "clearance {score}");
        let arm = Arm::new(straight, q);
        let t = arm.tcp(&q);
        let above = fixture + Vector3::z() * READY_HEIGHT_MM;
        assert!((t.position - above).norm() < 1e-6);
        assert!(t.axis.z > 1.0 - 1e-9);
        // The inverse from there stays there.
        let target = TcpState {
            position: above,
            axis: Vector3::z(),
        };
        let again = arm.inverse(&target, &q, &IkTolerance::default()).unwrap();
        assert!((0..JOINTS).all(|k| (again[k] - q[k]).abs() < 1e-3));
    }

    #[test]
    fn a_fixture_out_of_reach_has_no_ready_posture() {
        let limits = Limits::default();
        assert_eq!(
            ready_posture(&limits.flange_to_tcp, &Point3::new(1500.0, 0.0, 100.0)),
            None
        );
    }
}
