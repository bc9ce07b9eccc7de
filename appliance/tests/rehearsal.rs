//! The motion rehearsed with a robot that is where it is commanded (`rehearsal::rehearse`), as
//! `kerf-appliance check-plan` and the real-anatomy study run it on every accepted plan.

mod support;

use kerf_appliance::core::kinematics::IkTolerance;
use kerf_appliance::core::limits::Limits;
use kerf_appliance::core::rehearsal::{Move, rehearse};
use kerf_appliance::core::validate::{target, validate};
use kerf_protocol::link::message::{ApplianceState, HostMessage};
use kerf_protocol::link::toolpath::{PointFlags, QuantizedPoint, ToolpathPoint};
use kerf_sim::plans::parameters;
use support::{Rig, two_stretches};

/// Cycle of the reference cell, s.
const DT: f64 = 0.005;

#[test]
fn the_reference_circle_is_validated_and_followed_to_its_end() {
    let limits = Limits::default();
    let points = kerf_sim::plans::circle(25.0, 0.1, None);
    assert!(validate(&parameters(4.0), &points, &limits, &limits.arm()).is_ok());
    assert_eq!(
        rehearse(&parameters(4.0), &points, &limits, DT, |_| ()),
        Ok(())
    );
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
    let stopped =
        rehearse(&parameters(4.0), &points, &limits, DT, |_| ()).expect_err("the rehearsal stops");
    assert_eq!(stopped.during, Move::Cut);
    let stopped = stopped.point;
    // Within a millimetre and a half: at the edge of reach the inverse converges slowly, and a
    // cycle's few iterations from a nearer start land a point or two either side.
    assert!(
        stopped.abs_diff(first_unreachable) <= 3,
        "stopped approaching point {stopped}, the first out of reach is {first_unreachable}"
    );
}

/// Consecutive repeats dropped: the machine holds its last command while the spindle comes up
/// and once the cut has ended.
fn moves(joints: &[[f64; 7]]) -> Vec<[f64; 7]> {
    let mut out: Vec<[f64; 7]> = Vec::new();
    for q in joints {
        if out.last() != Some(q) {
            out.push(*q);
        }
    }
    out
}

#[test]
fn the_rehearsal_commands_the_joints_the_machine_commands_cycle_for_cycle() {
    // From the ready posture over the safe plane to the first point, the first stretch, the
    // transfer over the dome, the second stretch, the retract: every move the machine makes.
    let (points, _) = two_stretches();
    let mut rig = Rig::loaded(&points);
    rig.send(HostMessage::Arm { plan_id: 7 }).unwrap();
    rig.send(HostMessage::Start { plan_id: 7 }).unwrap();
    assert!(
        rig.run_until(|r| r.state() == ApplianceState::Done, 120_000),
        "the machine cuts the plan to its end"
    );
    let limits = Limits::default();
    let mut rehearsed = Vec::new();
    let followed = rehearse(&parameters(4.0), &points, &limits, DT, |q| {
        rehearsed.push(*q)
    });
    assert_eq!(followed, Ok(()));
    let (machine, rehearsal) = (moves(&rig.commands), moves(&rehearsed));
    assert!(rehearsal.len() > 1000, "{} moving cycles", rehearsal.len());
    assert_eq!(machine.len(), rehearsal.len(), "moving cycles");
    assert!(machine == rehearsal, "the same joints in every cycle");
}

#[test]
fn an_approach_over_a_safe_plane_out_of_the_arms_reach_stops_the_rehearsal_before_the_cut() {
    // Every point of the path is within reach; the safe plane, 1 m up, is not. The whole-plan
    // validation (with an envelope that holds the points above the path on the plane) accepts
    // the plan; the rehearsal follows the approach over the plane as the machine would, and
    // stops it before the first point.
    let (points, _) = two_stretches();
    let mut high = parameters(4.0);
    high.safe_plane.height_mm = 1_000.0;
    let limits = Limits {
        envelope_min_mm: [-2_000.0, -2_000.0, 0.0],
        envelope_max_mm: [2_000.0, 2_000.0, 1_100.0],
        ..Limits::default()
    };
    let verdict = validate(&high, &points, &limits, &limits.arm());
    assert!(verdict.is_ok(), "{verdict:?}");
    let stopped = rehearse(&high, &points, &limits, DT, |_| ()).expect_err("the rehearsal stops");
    assert_eq!(stopped.during, Move::Approach);
    assert_eq!(stopped.point, 0);
}
