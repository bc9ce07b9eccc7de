//! The safety requirements, one test each, named after the requirement's ID (the README's safety
//! table maps each ID to its test). The core runs on a simulated clock against the rig in
//! `support/`: healthy inputs, then one thing broken at a time.

mod support;

use kerf_protocol::fri::SessionState;

use kerf_appliance::core::interface::Refusal;
use kerf_appliance::core::kinematics::VELOCITY_LIMIT_DEG_S;
use kerf_protocol::link::codes::{ErrorCode, FaultCode};
use kerf_protocol::link::message::{
    ApplianceState as S, EventKind, HostMessage, Interlocks, PlanRef,
};
use kerf_protocol::link::toolpath::{PlanDigest, PointFlags, ToolpathPoint};
use support::{Rig, circle, parameters, two_stretches};

fn events(rig: &mut Rig) -> Vec<EventKind> {
    std::iter::from_fn(|| rig.machine.pop_event())
        .map(|e| e.kind)
        .collect()
}

#[test]
fn saf_boot_1_boots_latched_with_the_spindle_off_and_nothing_commanded_to_move() {
    let mut rig = Rig::new();
    rig.run_ms(2_000);
    assert_eq!(rig.state(), S::Fault);
    assert_eq!(rig.machine.fault(), Some(FaultCode::PowerOn));
    assert!(!rig.out.spindle_enable);
    assert!(
        rig.commands.windows(2).all(|w| w[0] == w[1]),
        "no motion while latched"
    );
    // Nothing but a reset leaves the latch.
    assert_eq!(
        rig.send(HostMessage::Arm { plan_id: 1 }).unwrap_err().code,
        ErrorCode::FaultLatched
    );
}

#[test]
fn saf_reset_1_reset_needs_the_cause_cleared_and_starts_nothing() {
    let mut rig = Rig::new();
    rig.inputs.io.guard_closed = false;
    rig.run_ms(50);
    assert_eq!(
        rig.send(HostMessage::Reset).unwrap_err().code,
        ErrorCode::CauseNotCleared
    );
    assert_eq!(rig.state(), S::Fault);
    rig.inputs.io.guard_closed = true;
    rig.run_ms(50);
    rig.send(HostMessage::Reset).unwrap();
    assert_eq!(rig.state(), S::Idle);
    let before = rig.commands.len();
    rig.run_ms(3_000);
    assert_eq!(
        rig.state(),
        S::Idle,
        "nothing starts by itself after a reset"
    );
    assert!(!rig.out.spindle_enable);
    assert!(rig.commands[before..].windows(2).all(|w| w[0] == w[1]));
}

/// Breaks one input mid-cut; checks the spindle is off and the joint command frozen in the
/// cycle the loss is seen, the state and fault latched, and the latch kept once it heals.
fn stops_and_latches(
    break_it: impl Fn(&mut Rig),
    heal: impl Fn(&mut Rig),
    state: S,
    fault: FaultCode,
) {
    let mut rig = Rig::cutting(&circle(5.0));
    rig.run_ms(500);
    assert_eq!(rig.state(), S::Cutting);
    let frozen = *rig.commands.last().unwrap();
    break_it(&mut rig);
    rig.cycle();
    assert!(!rig.out.spindle_enable, "spindle off in the same cycle");
    assert_eq!(rig.out.spindle_rpm, 0);
    assert_eq!(rig.state(), state);
    assert_eq!(rig.machine.fault(), Some(fault));
    let n = rig.commands.len();
    rig.run_ms(500);
    assert!(
        rig.commands[n - 1..]
            .iter()
            .all(|q| *q == rig.commands[n - 1]),
        "motion frozen"
    );
    assert!(
        rig.commands[n - 1]
            .iter()
            .zip(frozen)
            .all(|(a, b)| (a - b).abs() < 1e-3)
    );
    heal(&mut rig);
    rig.run_ms(500);
    assert_eq!(rig.state(), state, "still latched after the cause cleared");
    assert!(events(&mut rig).contains(&EventKind::FaultRaised(fault)));
}

#[test]
fn saf_estop_1_estop_stops_spindle_and_motion_within_one_cycle_latched() {
    stops_and_latches(
        |r| r.inputs.io.estop_closed = false,
        |r| r.inputs.io.estop_closed = true,
        S::EStop,
        FaultCode::EStop,
    );
}

#[test]
fn saf_guard_1_guard_open_stops_and_latches() {
    stops_and_latches(
        |r| r.inputs.io.guard_closed = false,
        |r| r.inputs.io.guard_closed = true,
        S::Fault,
        FaultCode::GuardOpen,
    );
}

#[test]
fn saf_clamp_1_clamp_released_stops_and_latches() {
    stops_and_latches(
        |r| r.inputs.io.clamped = false,
        |r| r.inputs.io.clamped = true,
        S::Fault,
        FaultCode::ClampReleased,
    );
}

#[test]
fn saf_tool_1_tool_missing_stops_and_latches() {
    stops_and_latches(
        |r| r.inputs.io.tool_present = false,
        |r| r.inputs.io.tool_present = true,
        S::Fault,
        FaultCode::ToolMissing,
    );
}

#[test]
fn saf_drive_1_spindle_drive_fault_stops_and_latches() {
    stops_and_latches(
        |r| r.inputs.io.spindle_drive_ok = false,
        |r| r.inputs.io.spindle_drive_ok = true,
        S::Fault,
        FaultCode::SpindleDriveFault,
    );
}

#[test]
fn saf_robot_1_robot_safety_stop_stops_and_latches() {
    stops_and_latches(
        |r| r.inputs.robot.as_mut().unwrap().safety_ok = false,
        |r| r.inputs.robot.as_mut().unwrap().safety_ok = true,
        S::Fault,
        FaultCode::RobotSafetyStop,
    );
}

#[test]
fn saf_robot_2_robot_connection_quality_below_good_stops_and_latches() {
    stops_and_latches(
        |r| r.inputs.robot.as_mut().unwrap().quality_good = false,
        |r| r.inputs.robot.as_mut().unwrap().quality_good = true,
        S::Fault,
        FaultCode::RobotQualityLow,
    );
}

#[test]
fn saf_robot_3_robot_link_silent_beyond_its_timeout_stops_and_latches() {
    let mut rig = Rig::cutting(&circle(5.0));
    rig.run_ms(300);
    rig.robot_alive = false;
    let timeout = u64::from(rig.machine.limits().robot_timeout_ms);
    let lost_at = rig.now_ms;
    assert!(rig.run_until(|r| r.state() == S::Fault, 1_000));
    assert_eq!(rig.machine.fault(), Some(FaultCode::RobotLinkLost));
    assert!(
        rig.now_ms - lost_at <= timeout + 2 * 5,
        "reacted {} ms after the last message",
        rig.now_ms - lost_at
    );
    assert!(!rig.out.spindle_enable);
}

#[test]
fn saf_robot_4_robot_leaving_commanding_mode_during_motion_latches() {
    stops_and_latches(
        |r| r.inputs.robot.as_mut().unwrap().session = SessionState::MonitoringReady,
        |r| r.inputs.robot.as_mut().unwrap().session = SessionState::CommandingActive,
        S::Fault,
        FaultCode::RobotNotCommanding,
    );
}

#[test]
fn saf_io_1_io_link_silent_beyond_its_timeout_stops_and_latches() {
    let mut rig = Rig::cutting(&circle(5.0));
    rig.run_ms(300);
    rig.io_alive = false;
    let lost_at = rig.now_ms;
    assert!(rig.run_until(|r| r.state() == S::Fault, 1_000));
    assert_eq!(rig.machine.fault(), Some(FaultCode::IoLinkLost));
    assert!(rig.now_ms - lost_at <= u64::from(rig.machine.limits().io_timeout_ms) + 10);
    assert!(!rig.out.spindle_enable);
}

#[test]
fn saf_follow_1_following_error_beyond_its_limit_latches() {
    stops_and_latches(
        |r| r.robot_lag_rad = 0.05,
        |r| r.robot_lag_rad = 0.0,
        S::Fault,
        FaultCode::FollowingError,
    );
}

#[test]
fn saf_spindle_1_no_motion_until_the_spindle_is_at_speed() {
    let mut rig = Rig::loaded(&circle(5.0));
    rig.send(HostMessage::Arm { plan_id: 7 }).unwrap();
    rig.send(HostMessage::Start { plan_id: 7 }).unwrap();
    let start = rig.commands.len();
    assert!(rig.run_until(|r| r.state() == S::Approach, 5_000));
    let tolerance = rig.machine.limits().spindle_tolerance;
    // Nothing commanded during the ramp but the position held (the first approach step is
    // the last command).
    let during = &rig.commands[start..rig.commands.len().saturating_sub(1).max(start)];
    assert!(
        during.windows(2).all(|w| w[0] == w[1]),
        "still during the ramp"
    );
    assert!(
        (rig.spindle_rpm - 30_000.0).abs() <= tolerance * 30_000.0,
        "at speed when the motion starts: {}",
        rig.spindle_rpm
    );
}

#[test]
fn saf_spindle_2_spindle_not_at_speed_within_the_timeout_latches_without_moving() {
    let mut rig = Rig::loaded(&circle(5.0));
    rig.spindle_capacity = 0.8;
    rig.send(HostMessage::Arm { plan_id: 7 }).unwrap();
    rig.send(HostMessage::Start { plan_id: 7 }).unwrap();
    let start = rig.commands.len();
    assert!(rig.run_until(|r| r.state() == S::Fault, 10_000));
    assert_eq!(rig.machine.fault(), Some(FaultCode::SpindleNotAtSpeed));
    assert!(
        rig.commands[start..].windows(2).all(|w| w[0] == w[1]),
        "never moved"
    );
    assert!(!rig.out.spindle_enable);
}

#[test]
fn saf_spindle_3_spindle_stall_while_cutting_stops_and_latches() {
    let mut rig = Rig::cutting(&circle(5.0));
    rig.run_ms(500);
    // The drive loses half its torque: the speed sags out of the 5 % band within a few cycles.
    rig.spindle_capacity = 0.5;
    let mut last = *rig.commands.last().unwrap();
    while rig.state() == S::Cutting {
        last = *rig.commands.last().unwrap();
        rig.cycle();
        assert!(rig.now_ms < 60_000);
    }
    assert_eq!(
        (rig.state(), rig.machine.fault()),
        (S::Fault, Some(FaultCode::SpindleStall))
    );
    assert!(
        !rig.out.spindle_enable,
        "spindle off in the cycle the stall is seen"
    );
    assert!(
        rig.spindle_rpm > 0.9 * 0.95 * 30_000.0 * 0.5,
        "seen as soon as the speed left the band"
    );
    let n = rig.commands.len();
    rig.run_ms(300);
    assert!(
        rig.commands[n - 1..].iter().all(|q| *q == last),
        "motion frozen at the last command"
    );
}

#[test]
fn saf_hold_1_hold_retracts_along_the_tool_axis_then_stops_the_spindle() {
    let mut rig = Rig::cutting(&circle(5.0));
    rig.run_ms(1_000);
    let at_hold = rig.tcp();
    rig.send(HostMessage::Hold).unwrap();
    let mut spindle_off_at = None;
    let mut lift_at_spindle_off = 0.0;
    while rig.state() != S::Held {
        rig.cycle();
        let lift = (rig.tcp().position - at_hold.position).dot(&at_hold.axis);
        if spindle_off_at.is_none() && !rig.out.spindle_enable {
            spindle_off_at = Some(rig.now_ms);
            lift_at_spindle_off = lift;
        }
        assert!(rig.now_ms < 60_000, "reaches Held");
    }
    let retract = rig.machine.limits().retract_mm;
    assert!(
        lift_at_spindle_off > retract - 0.5,
        "spindle stopped only after the retract ({lift_at_spindle_off} mm)"
    );
    let lateral = (rig.tcp().position - at_hold.position) - at_hold.axis * retract;
    assert!(
        lateral.norm() < 1.0,
        "retracted along the tool axis: {} mm sideways",
        lateral.norm()
    );
    assert!(rig.spindle_rpm < 100.0);
}

#[test]
fn saf_resume_1_resume_spins_up_before_moving_and_finishes_the_cut() {
    let mut rig = Rig::cutting(&circle(5.0));
    rig.run_ms(1_000);
    rig.send(HostMessage::Hold).unwrap();
    assert!(rig.run_until(|r| r.state() == S::Held, 60_000));
    rig.send(HostMessage::Resume).unwrap();
    assert_eq!(rig.state(), S::Resuming);
    let start = rig.commands.len();
    assert!(rig.run_until(|r| r.state() == S::Approach, 5_000));
    assert!(
        rig.commands[start..rig.commands.len() - 1]
            .windows(2)
            .all(|w| w[0] == w[1]),
        "no motion before speed"
    );
    assert!(
        rig.run_until(|r| r.state() == S::Done, 60_000),
        "the resumed cut finishes"
    );
    assert!(events(&mut rig).contains(&EventKind::CutComplete { plan_id: 7 }));
}

#[test]
fn saf_approach_1_a_tool_stopped_in_the_part_leaves_along_its_axis_before_moving_across() {
    // A fault stops the tool in its kerf; the operator clears it, resets, loads and starts again.
    let mut rig = Rig::cutting(&circle(5.0));
    rig.run_ms(1_000);
    rig.inputs.io.guard_closed = false;
    rig.cycle();
    assert_eq!(rig.machine.fault(), Some(FaultCode::GuardOpen));
    rig.inputs.io.guard_closed = true;
    assert!(
        rig.run_until(|r| r.spindle_rpm < 1.0, 10_000),
        "the spindle stops"
    );
    let stopped = rig.tcp();
    rig.send(HostMessage::Reset).unwrap();
    let verdict = rig.load(8, &circle(5.0), &parameters());
    assert_eq!(verdict.rejection, None);
    rig.send(HostMessage::Arm { plan_id: 8 }).unwrap();
    rig.send(HostMessage::Start { plan_id: 8 }).unwrap();
    let from = rig.commands.len();
    assert!(rig.run_until(|r| r.state() == S::Cutting, 20_000));
    // Every command until the tool has risen the approach distance along its own axis stays
    // on that axis: it leaves through the kerf, never sideways through the part.
    let arm = rig.machine.limits().arm();
    let clearance = rig.machine.limits().approach_mm;
    let mut risen = false;
    for q in &rig.commands[from..] {
        let offset = arm.tcp(q).position - stopped.position;
        let lift = offset.dot(&stopped.axis);
        if lift >= clearance - 0.05 {
            risen = true;
            break;
        }
        let sideways = (offset - stopped.axis * lift).norm();
        assert!(
            sideways < 0.2,
            "{sideways:.2} mm sideways at {lift:.2} mm up"
        );
    }
    assert!(
        risen,
        "the approach rose {clearance} mm before it moved across"
    );
}

/// A domed implant 15 mm high over a 40 mm cut circle (the sphere through the circle and the
/// dome's top, the fixture's z at the circle): whether `p` lies in the part the cut keeps (inside
/// the sphere, above the circle's plane, more than the cutter's radius inside the circle).
fn in_kept_dome(p: &nalgebra::Point3<f64>) -> bool {
    let [cx, cy, cz] = kerf_sim::plans::FIXTURE_MM;
    let (rim, rise) = (40.0, 15.0);
    let radius = (rim * rim + rise * rise) / (2.0 * rise);
    let centre = nalgebra::Point3::new(cx, cy, cz + rise - radius);
    let across = ((p.x - cx).powi(2) + (p.y - cy).powi(2)).sqrt();
    (p - centre).norm() < radius && p.z > cz && across < rim - 1.0
}

#[test]
fn saf_transfer_1_no_move_between_two_places_passes_through_a_domed_implant() {
    // The cut starts at one side of the dome; a fault stops it on the far side, in the part;
    // after the reset the same plan starts again at the first side. A straight chord 10 mm above
    // both ends would cross the dome's top 5 mm inside it.
    let points = circle(40.0);
    let mut rig = Rig::cutting(&points);
    let arm = rig.machine.limits().arm();
    let far = nalgebra::Point3::from(points[points.len() / 2].dequantize().position_mm);
    assert!(
        rig.run_until(|r| (r.tcp().position - far).norm() < 1.0, 120_000),
        "the cut reaches the far side"
    );
    rig.inputs.io.guard_closed = false;
    rig.cycle();
    assert_eq!(rig.machine.fault(), Some(FaultCode::GuardOpen));
    rig.inputs.io.guard_closed = true;
    assert!(rig.run_until(|r| r.spindle_rpm < 1.0, 10_000));
    rig.send(HostMessage::Reset).unwrap();
    assert_eq!(rig.load(8, &points, &parameters()).rejection, None);
    rig.send(HostMessage::Arm { plan_id: 8 }).unwrap();
    rig.send(HostMessage::Start { plan_id: 8 }).unwrap();
    let restart = rig.commands.len();
    assert!(rig.run_until(|r| r.state() == S::Cutting, 30_000));
    let plane = kerf_sim::plans::FIXTURE_MM[2] + kerf_sim::plans::SAFE_HEIGHT_MM;
    let highest = rig.commands[restart..]
        .iter()
        .map(|q| arm.tcp(q).position.z)
        .fold(f64::NEG_INFINITY, f64::max);
    assert!(
        (highest - plane).abs() < 0.05,
        "the transfer crossed at the safe plane ({highest:.2} mm, plane {plane} mm)"
    );
    // The first approach (from the ready pose) and the one after the reset: every commanded
    // position, the cutter's tip and its axis 10 mm up, outside the part the cut keeps.
    for (k, q) in rig.commands.iter().enumerate() {
        let tcp = arm.tcp(q);
        for up in 0..=10 {
            let p = tcp.position + tcp.axis * f64::from(up);
            assert!(
                !in_kept_dome(&p),
                "command {k}: the cutter at {p:?} is in the part"
            );
        }
    }
}

#[test]
fn saf_transfer_2_a_plan_in_two_stretches_crosses_between_them_over_the_safe_plane() {
    let (points, quarter) = two_stretches();
    let mut rig = Rig::cutting(&points);
    let from = rig.commands.len();
    assert!(rig.run_until(|r| r.state() == S::Done, 120_000));
    assert!(events(&mut rig).contains(&EventKind::CutComplete { plan_id: 7 }));
    let arm = rig.machine.limits().arm();
    let tips: Vec<_> = rig.commands[from..].iter().map(|q| arm.tcp(q)).collect();
    // Both stretches cut: every planned point within 5 µm of the commanded motion (straight
    // between two commands).
    let to_segment =
        |p: &nalgebra::Point3<f64>, a: &nalgebra::Point3<f64>, b: &nalgebra::Point3<f64>| {
            let ab = b - a;
            let t = ((p - a).dot(&ab) / ab.norm_squared().max(1e-18)).clamp(0.0, 1.0);
            (p - (a + ab * t)).norm()
        };
    for (i, p) in points.iter().enumerate() {
        let p = nalgebra::Point3::from(p.dequantize().position_mm);
        let nearest = tips
            .windows(2)
            .map(|w| to_segment(&p, &w[0].position, &w[1].position))
            .fold(f64::INFINITY, f64::min);
        assert!(
            nearest < 0.005,
            "point {i}: the cutter passed {nearest:.4} mm away"
        );
    }
    // Between them the tool rose to the safe plane, and nothing of it entered the dome.
    let plane = kerf_sim::plans::FIXTURE_MM[2] + kerf_sim::plans::SAFE_HEIGHT_MM;
    let highest = tips
        .iter()
        .map(|t| t.position.z)
        .fold(f64::NEG_INFINITY, f64::max);
    assert!((highest - plane).abs() < 0.05, "crossed at {highest:.2} mm");
    for (k, t) in tips.iter().enumerate() {
        for up in 0..=10 {
            let p = t.position + t.axis * f64::from(up);
            assert!(
                !in_kept_dome(&p),
                "command {k}: the cutter at {p:?} is in the part"
            );
        }
    }
    // A transfer is no lead-out.
    let mut bad = points.clone();
    bad[quarter].flags = PointFlags::TRANSFER | PointFlags::LEAD_OUT;
    let limits = *rig.machine.limits();
    let r =
        kerf_appliance::core::validate::validate(&parameters(), &bad, &limits, &arm).unwrap_err();
    assert_eq!(
        (r.code, r.point_index),
        (ErrorCode::BadFlags, Some(quarter as u32))
    );
    // Without the flag the jump is a segment far too long.
    let mut joined = points.clone();
    joined[quarter].flags = PointFlags::CUTTING;
    let r = kerf_appliance::core::validate::validate(&parameters(), &joined, &limits, &arm)
        .unwrap_err();
    assert_eq!(
        (r.code, r.point_index),
        (ErrorCode::SegmentTooLong, Some(quarter as u32))
    );
}

#[test]
fn saf_host_1_host_heartbeat_lost_mid_cut_holds_without_latching() {
    let mut rig = Rig::cutting(&circle(5.0));
    rig.run_ms(500);
    rig.host_alive = false;
    assert!(rig.run_until(|r| r.state() == S::Held, 60_000));
    assert_eq!(rig.machine.fault(), None, "a hold, not a fault");
    assert!(!rig.out.spindle_enable);
}

#[test]
fn saf_vel_1_every_commanded_joint_step_is_within_the_velocity_limits() {
    let mut rig = Rig::cutting(&circle(5.0));
    assert!(rig.run_until(|r| r.state() == S::Done, 60_000));
    let dt = 0.005;
    for w in rig.commands.windows(2) {
        for k in 0..7 {
            let speed = (w[1][k] - w[0][k]).abs().to_degrees() / dt;
            assert!(
                speed <= VELOCITY_LIMIT_DEG_S[k] + 1e-9,
                "joint {k} at {speed} deg/s"
            );
        }
    }
}

#[test]
fn saf_cut_1_the_cutter_follows_the_validated_path() {
    let points = circle(5.0);
    let mut rig = Rig::cutting(&points);
    let mut worst: f64 = 0.0;
    while rig.state() == S::Cutting {
        rig.cycle();
        let p = rig.tcp().position;
        let d = points
            .windows(2)
            .map(|w| {
                let (a, b) = (w[0].dequantize().position_mm, w[1].dequantize().position_mm);
                let (a, b) = (nalgebra::Point3::from(a), nalgebra::Point3::from(b));
                let t = ((p - a).dot(&(b - a)) / (b - a).norm_squared()).clamp(0.0, 1.0);
                (p - (a + (b - a) * t)).norm()
            })
            .fold(f64::INFINITY, f64::min);
        worst = worst.max(d);
        assert!(rig.now_ms < 60_000);
    }
    assert!(worst < 0.005, "cutter {worst} mm off the path");
    assert!(rig.run_until(|r| r.state() == S::Done, 30_000));
}

#[test]
fn saf_plan_1_a_point_outside_the_envelope_rejects_the_whole_plan_with_its_index() {
    let mut points = circle(5.0);
    let mut p = points[40].dequantize();
    p.position_mm[2] = 900.0;
    points[40] = p.quantize().unwrap();
    let mut rig = Rig::idle();
    let v = rig.load(3, &points, &parameters());
    let r = v.rejection.expect("rejected");
    assert_eq!(
        (r.code, r.point_index),
        (ErrorCode::OutsideEnvelope, Some(40))
    );
    assert_eq!(v.needs, None, "a refused plan needs nothing of the machine");
    assert_eq!(rig.state(), S::Idle);
    assert!(rig.machine.loaded().is_none(), "nothing loaded");
    assert_eq!(
        rig.send(HostMessage::Arm { plan_id: 3 }).unwrap_err().code,
        ErrorCode::WrongState
    );
}

/// The validation of a long plan is spread over cycles, each checking a bounded number of points,
/// so a maximum-size commit never stalls the control cycle; the verdict and the offending index
/// are those of validating the plan at once.
#[test]
fn saf_plan_5_validation_runs_in_bounded_slices_with_the_verdict_of_the_whole() {
    let mut points = kerf_sim::plans::circle(25.0, 0.1, Some(3_000));
    let mut p = points[2_345].dequantize();
    p.position_mm[1] = 900.0;
    points[2_345] = p.quantize().unwrap();
    let mut rig = Rig::idle();
    let limits = *rig.machine.limits();
    let arm = limits.arm();
    let whole = kerf_appliance::core::validate::validate(&parameters(), &points, &limits, &arm);
    let before = rig.now_ms;
    let v = rig.load(6, &points, &parameters());
    let cycles = (rig.now_ms - before) / u64::from(limits.cycle_ms);
    assert_eq!(v.rejection, whole.err());
    assert_eq!(
        v.rejection.map(|r| (r.code, r.point_index)),
        Some((ErrorCode::OutsideEnvelope, Some(2_345)))
    );
    let per_cycle = u64::from(limits.validation_points_per_cycle);
    assert_eq!(cycles, 2_346u64.div_ceil(per_cycle), "cycles of validation");
    assert_eq!(rig.state(), S::Idle);
    assert!(rig.machine.loaded().is_none());
}

#[test]
fn saf_plan_2_a_plan_whose_digest_differs_is_rejected() {
    let points = circle(5.0);
    let mut rig = Rig::idle();
    let digest = PlanDigest::of_plan(4, &parameters(), &points);
    let mut wrong = digest;
    wrong[0] ^= 1;
    rig.send(HostMessage::PlanHeader(
        kerf_protocol::link::message::PlanHeader {
            plan_id: 4,
            point_count: points.len() as u32,
            parameters: parameters(),
            digest: wrong,
        },
    ))
    .unwrap();
    for chunk in kerf_protocol::link::toolpath::ChunkEncoder::new(4, &points, 1024) {
        rig.send(HostMessage::Chunk(chunk)).unwrap();
    }
    let v = rig.conclude(HostMessage::Commit(PlanRef { plan_id: 4, digest }));
    assert_eq!(v.rejection.map(|r| r.code), Some(ErrorCode::DigestMismatch));
    assert!(rig.machine.loaded().is_none());
}

#[test]
fn saf_plan_3_an_unreachable_or_too_fast_path_is_rejected_with_its_index() {
    // Far beyond the arm's reach (inside a widened envelope): unreachable.
    let mut far = circle(5.0);
    let mut p = far[10].dequantize();
    p.position_mm = [560.0, 0.0, 1500.0];
    far[10] = p.quantize().unwrap();
    let limits = kerf_appliance::core::limits::Limits {
        envelope_min_mm: [-3000.0; 3],
        envelope_max_mm: [3000.0; 3],
        max_segment_mm: 5000.0,
        ..Default::default()
    };
    let mut high = parameters();
    high.safe_plane.height_mm = 2000.0;
    let arm = limits.arm();
    let r = kerf_appliance::core::validate::validate(&high, &far, &limits, &arm).unwrap_err();
    assert_eq!((r.code, r.point_index), (ErrorCode::Unreachable, Some(10)));
    // Joints allowed a hundredth of their velocity limits: at 4 mm/s the first segment is too
    // fast.
    let slow = kerf_appliance::core::limits::Limits {
        joint_velocity_scale: 0.01,
        ..Default::default()
    };
    let r = kerf_appliance::core::validate::validate(&parameters(), &circle(5.0), &slow, &arm)
        .unwrap_err();
    assert_eq!((r.code, r.point_index), (ErrorCode::JointVelocity, Some(1)));
}

/// The 5 mm circle with its tool axis swung by 10° per point (0.2 mm) about the path's tangent
/// from point 20 to 24, 40° in all, as round a tight corner of a bevelled outline: at 4 mm/s the
/// axis would turn at 200°/s.
fn swung_circle() -> Vec<kerf_protocol::link::toolpath::QuantizedPoint> {
    let mut points = circle(5.0);
    let count = points.len();
    for (i, q) in points.iter_mut().enumerate() {
        let mut t: ToolpathPoint = q.dequantize();
        let a = std::f64::consts::TAU * i as f64 / (count - 1) as f64;
        let tangent = nalgebra::Unit::new_normalize(nalgebra::Vector3::new(-a.sin(), a.cos(), 0.0));
        let swing = (i.clamp(20, 24) - 20) as f64 * 10f64.to_radians();
        let axis = nalgebra::Rotation3::from_axis_angle(&tangent, -swing)
            * nalgebra::Vector3::from(t.axis);
        t.axis = axis.into();
        *q = t.quantize().unwrap();
    }
    points
}

#[test]
fn saf_turn_1_a_tool_axis_that_turns_faster_than_the_feed_carries_the_tip_slows_the_motion() {
    let points = swung_circle();
    let limits = kerf_appliance::core::limits::Limits::default();
    let arm = limits.arm();
    let summary = kerf_appliance::core::validate::validate(&parameters(), &points, &limits, &arm);
    let summary = summary.unwrap_or_else(|r| panic!("refused: {r:?}"));
    // The swing takes 40° at 30°/s, not 0.8 mm at 4 mm/s.
    let at_feed = summary.length_mm / f64::from(parameters().feed_mm_s);
    let swing_s = 40.0 / limits.max_turn_deg_s - 0.8 / f64::from(parameters().feed_mm_s);
    assert!(
        (summary.duration_s - at_feed - swing_s).abs() < 0.05,
        "{summary:?}, {at_feed} s at the feed"
    );
    let mut rig = Rig::cutting(&points);
    assert!(rig.run_until(|r| r.state() == S::Done, 60_000));
    let dt = 0.005;
    let axes: Vec<_> = rig.commands.iter().map(|q| arm.tcp(q)).collect();
    let fastest = axes
        .windows(2)
        .map(|w| w[0].axis.angle(&w[1].axis).to_degrees() / dt)
        .fold(0.0, f64::max);
    assert!(
        fastest <= limits.max_turn_deg_s * 1.01,
        "turned at {fastest} deg/s"
    );
    for w in rig.commands.windows(2) {
        for k in 0..7 {
            let speed = (w[1][k] - w[0][k]).abs().to_degrees() / dt;
            assert!(speed <= VELOCITY_LIMIT_DEG_S[k] * limits.joint_velocity_scale + 1e-9);
        }
    }
}

#[test]
fn saf_plan_6_a_plan_without_a_clear_safe_plane_is_rejected_with_its_index() {
    let limits = kerf_appliance::core::limits::Limits::default();
    let arm = limits.arm();
    let validate = |parameters: &kerf_protocol::link::message::PlanParameters,
                    points: &[kerf_protocol::link::toolpath::QuantizedPoint]| {
        kerf_appliance::core::validate::validate(parameters, points, &limits, &arm)
            .err()
            .map(|r| (r.code, r.point_index))
    };
    let points = circle(5.0);
    assert_eq!(validate(&parameters(), &points), None);
    for normal in [[0.0, 0.0, 0.0], [0.0, 0.0, 2.0], [f32::NAN, 0.0, 1.0]] {
        let mut p = parameters();
        p.safe_plane.normal = normal;
        assert_eq!(
            validate(&p, &points),
            Some((ErrorCode::SafePlaneInvalid, None))
        );
    }
    let mut p = parameters();
    p.safe_plane.height_mm = f32::INFINITY;
    assert_eq!(
        validate(&p, &points),
        Some((ErrorCode::SafePlaneInvalid, None))
    );
    // The plane below the path's points.
    let mut low = parameters();
    low.safe_plane.height_mm = (kerf_sim::plans::FIXTURE_MM[2] - 1.0) as f32;
    assert_eq!(
        validate(&low, &points),
        Some((ErrorCode::SafePlaneNotClear, Some(0)))
    );
    // The plane so high that the point above the path on it lies outside the envelope.
    let mut high = parameters();
    high.safe_plane.height_mm = (limits.envelope_max_mm[2] + 1.0) as f32;
    assert_eq!(
        validate(&high, &points),
        Some((ErrorCode::SafePlaneNotClear, Some(0)))
    );
    // A plane tilted so far that one point's axis does not rise toward it.
    let mut tilted = parameters();
    let lean = 80f32.to_radians();
    tilted.safe_plane.normal = [lean.sin(), 0.0, lean.cos()];
    tilted.safe_plane.height_mm = 660.0;
    let (code, index) = validate(&tilted, &points).expect("rejected");
    assert_eq!(code, ErrorCode::SafePlaneNotClear);
    let i = index.expect("with the point's index") as usize;
    let axis = nalgebra::Vector3::from(points[i].dequantize().axis);
    let normal = nalgebra::Vector3::from(tilted.safe_plane.normal.map(f64::from));
    assert!(axis.dot(&normal) < kerf_appliance::core::validate::MIN_AXIS_RISE);
}

#[test]
fn saf_plan_7_a_plan_for_another_tool_is_rejected() {
    let limits = kerf_appliance::core::limits::Limits::default();
    let arm = limits.arm();
    let points = circle(5.0);
    let verdict = |tool: kerf_protocol::link::message::ToolSpec| {
        let p = kerf_protocol::link::message::PlanParameters {
            tool,
            ..parameters()
        };
        kerf_appliance::core::validate::validate(&p, &points, &limits, &arm)
            .err()
            .map(|r| (r.code, r.point_index))
    };
    let mounted = limits.tool();
    assert_eq!(verdict(mounted), None);
    // The pivot calibration's scatter is within the tolerance; a tool 1 mm longer is not.
    let [x, y, z] = mounted.tip_mm;
    for (tip, accepted) in [
        ([x + 0.2, y - 0.2, z + 0.3], true),
        ([x, y, z + 1.0], false),
        ([x + 0.6, y, z], false),
        ([f32::NAN, y, z], false),
    ] {
        let tool = kerf_protocol::link::message::ToolSpec {
            tip_mm: tip,
            ..mounted
        };
        let expected = (!accepted).then_some((ErrorCode::ToolMismatch, None));
        assert_eq!(verdict(tool), expected, "{tip:?}");
    }
    let other = kerf_protocol::link::message::ToolSpec {
        id: mounted.id + 1,
        ..mounted
    };
    assert_eq!(verdict(other), Some((ErrorCode::ToolMismatch, None)));
}

#[test]
fn saf_plan_4_check_only_validates_and_reports_without_loading_or_arming() {
    let points = circle(5.0);
    let mut rig = Rig::idle();
    let digest = PlanDigest::of_plan(5, &parameters(), &points);
    rig.send(HostMessage::PlanHeader(
        kerf_protocol::link::message::PlanHeader {
            plan_id: 5,
            point_count: points.len() as u32,
            parameters: parameters(),
            digest,
        },
    ))
    .unwrap();
    for chunk in kerf_protocol::link::toolpath::ChunkEncoder::new(5, &points, 1024) {
        rig.send(HostMessage::Chunk(chunk)).unwrap();
    }
    let v = rig.conclude(HostMessage::Check(PlanRef { plan_id: 5, digest }));
    assert!(v.check_only && v.rejection.is_none());
    // The verdict reports what the plan needs of the machine, as the whole-plan validation
    // measures it.
    let limits = rig.machine.limits();
    let summary =
        kerf_appliance::core::validate::validate(&parameters(), &points, limits, &limits.arm())
            .unwrap();
    assert_eq!(v.needs, Some(summary.needs()));
    assert!(summary.duration_s > 1.0, "{summary:?}");
    assert!(rig.machine.loaded().is_none());
    assert_eq!(
        rig.send(HostMessage::Arm { plan_id: 5 }).unwrap_err().code,
        ErrorCode::WrongState
    );
    rig.run_ms(1_000);
    assert!(!rig.out.spindle_enable);
}

/// Regression (the cut-fault tests): a start accepted while the controller's FRI application was
/// still starting latched `RobotNotCommanding` at the first motion.
#[test]
fn saf_arm_2_arm_and_start_need_the_robot_commanding() {
    let mut rig = Rig::loaded(&circle(5.0));
    rig.inputs.robot.as_mut().unwrap().session = SessionState::MonitoringReady;
    rig.cycle();
    assert_eq!(
        rig.send(HostMessage::Arm { plan_id: 7 }).unwrap_err().code,
        ErrorCode::RobotNotCommanding
    );
    assert_eq!(rig.state(), S::Loaded, "refused, nothing latched");
    rig.inputs.robot.as_mut().unwrap().session = SessionState::CommandingActive;
    rig.cycle();
    rig.send(HostMessage::Arm { plan_id: 7 }).unwrap();
    rig.inputs.robot.as_mut().unwrap().session = SessionState::MonitoringReady;
    rig.cycle();
    assert_eq!(
        rig.send(HostMessage::Start { plan_id: 7 })
            .unwrap_err()
            .code,
        ErrorCode::RobotNotCommanding
    );
    assert!(!rig.out.spindle_enable);
}

#[test]
fn saf_arm_1_arm_and_start_need_healthy_interlocks_and_the_loaded_plan() {
    let mut rig = Rig::loaded(&circle(5.0));
    assert_eq!(
        rig.send(HostMessage::Start { plan_id: 7 })
            .unwrap_err()
            .code,
        ErrorCode::WrongState
    );
    assert_eq!(
        rig.send(HostMessage::Arm { plan_id: 8 }).unwrap_err().code,
        ErrorCode::PlanIdMismatch
    );
    rig.host_alive = false;
    rig.run_ms(1_500);
    let refusal = rig.send(HostMessage::Arm { plan_id: 7 });
    // A command is not a sign of life by itself (the link session gives one for each frame of
    // an authenticated session): with the heartbeat stale, arming is refused.
    assert_eq!(
        refusal,
        Err(Refusal {
            code: ErrorCode::InterlockOpen,
            detail: u32::from(Interlocks::HOST_HEARTBEAT.bits())
        })
    );
    rig.machine.host_alive(rig.now_ms);
    let armed = rig.send(HostMessage::Arm { plan_id: 7 });
    assert!(armed.is_ok(), "{armed:?}");
    rig.send(HostMessage::Abort).unwrap();
    let mut rig = Rig::loaded(&circle(5.0));
    rig.inputs.io.tool_present = false;
    rig.cycle();
    assert_eq!(
        rig.state(),
        S::Fault,
        "an open interlock latches even when idle"
    );
}

/// The TCP speed while cutting at a steady feed, from the commands the robot took and the
/// controller's own clock (its periods): mm/s.
fn cutting_speed(mut rig: Rig) -> f64 {
    // Past the acceleration, then a second of the cut.
    rig.run_ms(500);
    let arm = rig.machine.limits().arm();
    let (t0, n0) = (rig.now_ms, rig.commands.len());
    rig.run_ms(1_000);
    assert_eq!(rig.state(), S::Cutting, "still cutting");
    let path: f64 = rig.commands[n0 - 1..]
        .windows(2)
        .map(|w| (arm.tcp(&w[1]).position - arm.tcp(&w[0]).position).norm())
        .sum();
    path / ((rig.now_ms - t0) as f64 / 1000.0)
}

#[test]
fn saf_fri_1_the_motion_step_is_the_controllers_send_period_times_its_receive_multiplier() {
    let feed = f64::from(support::parameters().feed_mm_s);
    // The controller at 5 ms x 1, 5 ms x 2 and 10 ms x 1; the core configured for 5 ms (its
    // default) in every case, so a step taken from its own cycle would cut at twice the feed.
    for (period_ms, multiplier) in [(5, 1), (5, 2), (10, 1), (2, 4)] {
        let mut rig = Rig::new();
        rig.period_ms = period_ms;
        rig.multiplier = multiplier;
        rig.run_ms(40);
        rig.send(HostMessage::Reset).unwrap();
        let verdict = rig.load(7, &circle(5.0), &support::parameters());
        assert_eq!(verdict.rejection, None);
        rig.send(HostMessage::Arm { plan_id: 7 }).unwrap();
        rig.send(HostMessage::Start { plan_id: 7 }).unwrap();
        assert!(
            rig.run_until(|r| r.state() == S::Cutting, 10_000),
            "{period_ms} ms x {multiplier}: {:?} {:?}",
            rig.state(),
            rig.machine.fault()
        );
        let speed = cutting_speed(rig);
        assert!(
            (speed - feed).abs() <= 0.02 * feed,
            "{period_ms} ms x {multiplier}: cut at {speed:.3} mm/s, the plan's feed is {feed}"
        );
    }
}

#[test]
fn saf_fri_2_arm_needs_the_controllers_step_in_range_and_a_change_while_armed_latches() {
    // 20 ms x 1: outside the default 1..=10 ms.
    let mut rig = Rig::new();
    rig.period_ms = 20;
    rig.run_ms(100);
    rig.send(HostMessage::Reset).unwrap();
    assert_eq!(
        rig.load(7, &circle(5.0), &support::parameters()).rejection,
        None
    );
    assert_eq!(
        rig.send(HostMessage::Arm { plan_id: 7 }),
        Err(Refusal {
            code: ErrorCode::RobotTimingOutOfRange,
            detail: 20
        })
    );
    // 5 ms x 1 arms; the controller then switches to a multiplier of 2.
    let mut rig = Rig::loaded(&circle(5.0));
    rig.send(HostMessage::Arm { plan_id: 7 }).unwrap();
    rig.multiplier = 2;
    rig.run_ms(20);
    assert_eq!(rig.machine.fault(), Some(FaultCode::RobotTimingChanged));
    // And while cutting.
    let mut rig = Rig::cutting(&circle(5.0));
    rig.period_ms = 10;
    let before = rig.commands.len();
    rig.run_ms(100);
    assert_eq!(rig.machine.fault(), Some(FaultCode::RobotTimingChanged));
    assert!(
        rig.commands[before..].windows(2).all(|w| w[0] == w[1]),
        "no motion once latched"
    );
}

#[test]
fn saf_fri_3_a_repeated_counter_moves_nothing_and_an_unexpected_rate_latches() {
    let mut rig = Rig::cutting(&circle(5.0));
    rig.run_ms(300);
    // Each message delivered three times (a copy from another sender, a duplicating switch):
    // the copies are counted and move nothing.
    let one = |rig: &mut Rig| {
        rig.cycle();
        let copy = rig.inputs;
        for _ in 0..2 {
            let out = rig.machine.poll(rig.now_ms, &copy);
            assert!(!out.answer, "a copy is not answered");
        }
    };
    let steps_before = rig.commands.len();
    for _ in 0..100 {
        one(&mut rig);
    }
    assert_eq!(
        rig.commands.len() - steps_before,
        100,
        "one step per period"
    );
    // And each step the feed's: 100 periods of 5 ms at 4 mm/s are 2 mm of path.
    let arm = rig.machine.limits().arm();
    let path: f64 = rig.commands[steps_before - 1..]
        .windows(2)
        .map(|w| (arm.tcp(&w[1]).position - arm.tcp(&w[0]).position).norm())
        .sum();
    assert!((path - 2.0).abs() < 0.04, "{path} mm in 0.5 s at 4 mm/s");
    assert!(rig.machine.robot_pace().duplicates() >= 200);
    assert_eq!(rig.state(), S::Cutting);
    // New counters at twice the send period: an unexpected rate.
    for _ in 0..50 {
        rig.cycle();
        let mut extra = rig.inputs;
        if let Some(r) = extra.robot.as_mut() {
            r.sequence += 1;
            rig.inputs.robot = Some(*r);
        }
        rig.machine.poll(rig.now_ms, &extra);
    }
    assert_eq!(rig.machine.fault(), Some(FaultCode::RobotRateUnexpected));
}

#[test]
fn saf_fri_4_standing_still_holds_the_last_command_and_a_measured_jump_latches_in_every_state() {
    // A cut ends; the robot holds where the retract ended.
    let mut rig = Rig::cutting(&circle(2.0));
    assert!(rig.run_until(|r| r.state() == S::Done, 60_000));
    let held = rig.out.joints.unwrap();
    // A fault latches (the guard), and clears.
    rig.inputs.io.guard_closed = false;
    rig.cycle();
    assert_eq!(rig.state(), S::Fault);
    rig.inputs.io.guard_closed = true;
    // A measured position 0.01 rad off (a spoofed message) around the reset: the command stays
    // where it was.
    rig.robot_lag_rad = 0.01;
    rig.cycle();
    assert_eq!(rig.send(HostMessage::Reset), Ok(()));
    rig.run_ms(50);
    assert_eq!(rig.state(), S::Idle);
    assert_eq!(
        rig.out.joints,
        Some(held),
        "the command never follows a measurement"
    );
    // A jump beyond the following-error limit latches even when idle.
    let mut rig = Rig::idle();
    rig.run_ms(20);
    rig.inputs.robot.as_mut().unwrap().measured[1] += 0.2;
    rig.cycle();
    assert_eq!(rig.machine.fault(), Some(FaultCode::FollowingError));
    // And while the controller only monitors (not commanding): a step beyond the velocity
    // limits between two messages.
    let mut rig = Rig::idle();
    rig.inputs.robot.as_mut().unwrap().session = SessionState::MonitoringReady;
    rig.run_ms(20);
    rig.inputs.robot.as_mut().unwrap().measured[1] += 0.2;
    rig.cycle();
    assert_eq!(rig.machine.fault(), Some(FaultCode::FollowingError));
}

#[test]
fn saf_spindle_4_a_spindle_turning_while_commanded_off_latches_in_every_state() {
    for rig in [Rig::idle(), Rig::loaded(&circle(5.0))] {
        let mut rig = rig;
        // Another Modbus master switches the drive on.
        rig.inputs.io.spindle_rpm = 30_000;
        rig.spindle_capacity = 0.0;
        let mut inputs = rig.inputs;
        inputs.robot = None;
        rig.machine.poll(rig.now_ms, &inputs);
        assert_eq!(rig.machine.fault(), Some(FaultCode::SpindleTurningWhileOff));
        assert_eq!(rig.state(), S::Fault);
        // No reset while it still turns.
        assert_eq!(
            rig.send(HostMessage::Reset).map_err(|r| r.code),
            Err(ErrorCode::CauseNotCleared)
        );
    }
}

#[test]
fn saf_spindle_5_an_overspeed_is_its_own_fault_not_a_stall() {
    let mut rig = Rig::cutting(&circle(5.0));
    rig.spindle_capacity = 1.1;
    assert!(rig.run_until(|r| r.machine.fault().is_some(), 2_000));
    assert_eq!(rig.machine.fault(), Some(FaultCode::SpindleOverspeed));
    assert!(!rig.out.spindle_enable);
}

#[test]
fn saf_log_1_a_failed_disk_retracts_stops_the_spindle_and_latches() {
    let mut rig = Rig::cutting(&circle(5.0));
    rig.run_ms(200);
    let depth = rig.tcp().position;
    rig.machine.storage_failed(rig.now_ms);
    rig.cycle();
    assert!(!rig.out.spindle_enable, "spindle off at once");
    assert_eq!(rig.state(), S::Retract);
    assert!(rig.run_until(|r| r.state() == S::Fault, 10_000));
    assert_eq!(rig.machine.fault(), Some(FaultCode::StorageFailed));
    // No reset clears it: the event log would stay dead.
    assert_eq!(
        rig.send(HostMessage::Reset).map_err(|r| r.code),
        Err(ErrorCode::CauseNotCleared)
    );
    let up = rig.tcp().position - depth;
    let axis = rig.tcp().axis;
    assert!(
        (up.dot(&axis) - rig.machine.limits().retract_mm).abs() < 0.05,
        "retracted along the tool axis: {up:?}"
    );
    // Idle: latched at once.
    let mut rig = Rig::idle();
    rig.machine.storage_failed(rig.now_ms);
    assert_eq!(rig.state(), S::Fault);
}
