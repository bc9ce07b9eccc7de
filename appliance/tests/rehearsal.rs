//! The motion rehearsed with a robot that is where it is commanded (`motion::rehearse`), as the
//! real-anatomy study runs it on every accepted plan.

use kerf_appliance::core::kinematics::IkTolerance;
use kerf_appliance::core::limits::Limits;
use kerf_appliance::core::motion::rehearse;
use kerf_appliance::core::validate::{target, validate};
use kerf_protocol::link::toolpath::{PointFlags, QuantizedPoint, ToolpathPoint};

/// Cycle of the reference cell, s.
const DT: f64 = 0.005;

#[test]
fn the_reference_circle_is_validated_and_followed_to_its_end() {
    let limits = Limits::default();
    let points = kerf_sim::plans::circle(25.0, 0.1, None);
    assert!(
        validate(
            &kerf_sim::plans::parameters(4.0),
            &points,
            &limits,
            &limits.arm()
        )
        .is_ok()
    );
    assert_eq!(rehearse(&points, 4.0, &limits, DT), Ok(()));
}

#[test]
fn a_path_that_leaves_the_arms_reach_stops_where_the_inverse_first_fails() {
    let limits = Limits::default();
    let arm = limits.arm();
    // Straight out along x from the fixture, the axis vertical, 0.5 mm apart.
    let [x, y, z] = kerf_sim::plans::FIXTURE_MM;
    let points: Vec<QuantizedPoint> = (0..1600)
        .map(|i| {
            ToolpathPoint {
                position_mm: [x + 0.5 * f64::from(i), y, z],
                axis: [0.0, 0.0, 1.0],
                flags: PointFlags::CUTTING,
            }
            .quantize()
            .expect("a finite point")
        })
        .collect();
    let mut q = limits.ready;
    let far = IkTolerance {
        max_iterations: 400,
        ..IkTolerance::default()
    };
    let first_unreachable = points
        .iter()
        .position(|p| match arm.inverse(&target(p), &q, &far) {
            Ok(next) => {
                q = next;
                false
            }
            Err(_) => true,
        })
        .expect("the line leaves the arm's reach");
    let stopped = rehearse(&points, 4.0, &limits, DT).expect_err("the rehearsal stops");
    // Within a millimetre and a half: at the edge of reach the inverse converges slowly, and a
    // cycle's few iterations from a nearer start land a point or two either side.
    assert!(
        stopped.abs_diff(first_unreachable) <= 3,
        "stopped approaching point {stopped}, the first out of reach is {first_unreachable}"
    );
}
