//! The core's compute per FRI cycle and the whole-plan validation, on this machine.
//!
//! Run: `cargo bench -p kerf-appliance --bench control_cycle`. Goals: per control cycle
//! (interpolation + inverse kinematics + supervision) median at most 50 µs and 99.9th percentile at
//! most 200 µs for a 5 ms cycle; validation of 16,384 points at most 1 s. The plan is a 25 mm
//! circle at 0.2 mm spacing, tool axis 20° outward, stepping down 0.1 mm per turn to 16,384 points.

use std::time::Instant;

use kerf_appliance::core::interface::Inputs;
use kerf_appliance::core::limits::Limits;
use kerf_appliance::core::machine::Machine;
use kerf_appliance::core::store::{CAPACITY, Store};
use kerf_appliance::core::validate::validate;
use kerf_protocol::link::message::{ApplianceState, HostMessage, PlanHeader, PlanRef};
use kerf_protocol::link::toolpath::{ChunkEncoder, PlanDigest};

fn percentile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

fn main() {
    let limits = Limits::default();
    let arm = limits.arm();
    let points = kerf_sim::plans::circle(25.0, 0.1, Some(CAPACITY));

    let mut runs = Vec::new();
    for _ in 0..5 {
        let t = Instant::now();
        let summary = validate(&kerf_sim::plans::parameters(4.0), &points, &limits, &arm);
        runs.push(t.elapsed().as_secs_f64());
        assert!(summary.is_ok(), "{summary:?}");
    }
    runs.sort_by(f64::total_cmp);
    println!(
        "validation of {} points: median {:.3} s (5 runs, min {:.3} s)",
        points.len(),
        runs[2],
        runs[0]
    );

    // The cut, on the core's own clock: ideal robot and spindle, healthy I/O.
    let mut m = Machine::new(limits, Box::new(Store::new()));
    let mut inputs = Inputs::healthy(0, limits.ready);
    let mut now = 0u64;
    let send = |m: &mut Machine<Box<Store>>, msg: HostMessage, now: u64| m.handle(&msg, now);
    // The host's heartbeat is an interlock: alive before the reset.
    m.host_alive(now);
    m.poll(now, &inputs);
    let reset = send(&mut m, HostMessage::Reset, now);
    assert!(reset.is_ok(), "reset: {reset:?}");
    let digest = PlanDigest::of_plan(1, &kerf_sim::plans::parameters(4.0), &points);
    let begun = send(
        &mut m,
        HostMessage::PlanHeader(PlanHeader {
            plan_id: 1,
            point_count: points.len() as u32,
            parameters: kerf_sim::plans::parameters(4.0),
            digest,
        }),
        now,
    );
    assert!(begun.is_ok(), "plan header: {begun:?}");
    for chunk in ChunkEncoder::new(1, &points, 1024) {
        let appended = send(&mut m, HostMessage::Chunk(chunk), now);
        assert!(appended.is_ok(), "chunk: {appended:?}");
    }
    // The commit checks the digest; the validation then runs a slice per cycle.
    let t = Instant::now();
    let committed = send(
        &mut m,
        HostMessage::Commit(PlanRef { plan_id: 1, digest }),
        now,
    );
    assert!(committed.is_ok(), "{committed:?}");
    let commit_s = t.elapsed().as_secs_f64();
    let mut slice_us = Vec::new();
    let verdict = loop {
        now += 5;
        inputs.io.received_ms = Some(now);
        if let Some(r) = inputs.robot.as_mut() {
            r.received_ms = now;
            r.sequence += 1;
        }
        let t = Instant::now();
        m.poll(now, &inputs);
        slice_us.push(t.elapsed().as_secs_f64() * 1e6);
        if let Some(v) = m.take_verdict() {
            break v;
        }
    };
    assert!(verdict.rejection.is_none(), "{verdict:?}");
    slice_us.sort_by(f64::total_cmp);
    println!(
        "commit: digest {:.3} s, then validation in {} cycles of {} points: {:.3} s in all, median cycle {:.0} µs, longest {:.0} µs",
        commit_s,
        slice_us.len(),
        m.limits().validation_points_per_cycle,
        slice_us.iter().sum::<f64>() / 1e6,
        percentile(&slice_us, 0.5),
        slice_us[slice_us.len() - 1]
    );
    for command in [
        HostMessage::Arm { plan_id: 1 },
        HostMessage::Start { plan_id: 1 },
    ] {
        let taken = send(&mut m, command.clone(), now);
        assert!(taken.is_ok(), "{command:?}: {taken:?}");
    }
    let mut cycle_us = Vec::new();
    let cycles: u32 = 40_000;
    for i in 0..cycles {
        now += 5;
        inputs.io.received_ms = Some(now);
        if let Some(r) = inputs.robot.as_mut() {
            r.received_ms = now;
            r.sequence += 1;
        }
        if i.is_multiple_of(20) {
            m.host_alive(now);
        }
        let t = Instant::now();
        let out = m.poll(now, &inputs);
        cycle_us.push(t.elapsed().as_secs_f64() * 1e6);
        inputs.io.spindle_rpm = if out.spindle_enable {
            out.spindle_rpm
        } else {
            0
        };
        if let (Some(r), Some(q)) = (inputs.robot.as_mut(), out.joints) {
            r.measured = q;
        }
        assert!(
            !matches!(out.state, ApplianceState::Fault | ApplianceState::EStop),
            "faulted: {:?}",
            m.fault()
        );
    }
    let cutting = m.state();
    cycle_us.sort_by(f64::total_cmp);
    println!(
        "control cycle over {cycles} cycles (spindle ramp, approach, cutting; ends in {cutting:?}): median {:.1} µs, 99th {:.1} µs, 99.9th {:.1} µs, max {:.1} µs",
        percentile(&cycle_us, 0.5),
        percentile(&cycle_us, 0.99),
        percentile(&cycle_us, 0.999),
        cycle_us[cycle_us.len() - 1]
    );
}
