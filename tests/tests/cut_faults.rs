//! Faults during a real cut, through the processes: `kerf-appliance run` cutting a plan through
//! `kerf-sim robot` (FRI over UDP) and `kerf-sim cart` (Modbus TCP), commanded by the host's link
//! client over TCP. Each fault is injected while the state is `Cutting`; each test asserts the
//! documented safe state (README, "signal lost"), the spindle command off where the fault
//! latches, and the event log's record. The tests take turns: each runs four processes in real
//! time on a 2-core machine.

use std::sync::Mutex;
use std::time::{Duration, Instant};

use kerf_protocol::link::codes::FaultCode;
use kerf_protocol::link::message::{ApplianceState, HostMessage};
use kerf_tests::cell::Cell;

/// One cell at a time.
static TURN: Mutex<()> = Mutex::new(());

/// Starts a cut, lets `inject` break something, and waits for `state`; the time it took.
fn fault_during_the_cut(
    inject: impl FnOnce(&mut Cell),
    state: ApplianceState,
    fault: Option<FaultCode>,
) -> (Cell, Duration) {
    let _turn = TURN.lock().unwrap_or_else(|e| e.into_inner());
    let mut cell = Cell::start();
    cell.start_cutting();
    let t0 = Instant::now();
    inject(&mut cell);
    let s = cell.wait_for(Duration::from_secs(10), |s| s.state == state);
    let reaction = t0.elapsed();
    assert_eq!(s.active_fault, fault, "{s:?}");
    if fault.is_some() {
        assert_eq!(s.spindle.commanded_rpm, 0, "spindle still commanded: {s:?}");
    }
    println!("{state:?} {fault:?}: seen by the host {reaction:?} after the injection");
    (cell, reaction)
}

/// The event log records `what` (its writer thread may be a moment behind the state).
fn logged(cell: &Cell, what: &str) {
    let t0 = Instant::now();
    loop {
        let events = cell.events();
        if events.iter().any(|l| l.contains(what)) {
            return;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(3),
            "no {what} in the event log: {events:#?}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn an_estop_mid_cut_latches_estop_with_the_spindle_off() {
    let (cell, _) = fault_during_the_cut(
        |c| c.cart_fault("estop"),
        ApplianceState::EStop,
        Some(FaultCode::EStop),
    );
    logged(&cell, "FaultRaised(EStop)");
    logged(&cell, "from: Cutting, to: EStop");
}

#[test]
fn the_guard_opened_mid_cut_latches_guard_open() {
    let (cell, _) = fault_during_the_cut(
        |c| c.cart_fault("guard"),
        ApplianceState::Fault,
        Some(FaultCode::GuardOpen),
    );
    logged(&cell, "FaultRaised(GuardOpen)");
}

#[test]
fn a_spindle_stall_mid_cut_latches_spindle_stall() {
    let (cell, _) = fault_during_the_cut(
        |c| c.cart_fault("stall"),
        ApplianceState::Fault,
        Some(FaultCode::SpindleStall),
    );
    logged(&cell, "FaultRaised(SpindleStall)");
}

#[test]
fn the_robot_going_silent_mid_cut_latches_robot_link_lost() {
    let (cell, _) = fault_during_the_cut(
        |c| c.robot_fault("silent"),
        ApplianceState::Fault,
        Some(FaultCode::RobotLinkLost),
    );
    logged(&cell, "FaultRaised(RobotLinkLost)");
}

#[test]
fn the_host_link_lost_mid_cut_holds_retracted_and_resumes_to_the_end() {
    let (mut cell, _) = fault_during_the_cut(
        |c| c.reconnect_after(Duration::from_millis(1_500)),
        ApplianceState::Held,
        None,
    );
    logged(&cell, "from: Cutting, to: Holding");
    logged(&cell, "from: Holding, to: Held");
    // Held: the spindle stopped, nothing latched; the operator resumes and the cut completes.
    let s = cell.wait_for(Duration::from_secs(10), |s| {
        s.spindle.actual_rpm == 0 || s.active_fault.is_some()
    });
    assert_eq!(
        (s.state, s.active_fault, s.spindle.commanded_rpm),
        (ApplianceState::Held, None, 0),
        "{s:?}\n{:#?}",
        cell.events()
    );
    cell.client
        .request("resume", &HostMessage::Resume)
        .unwrap_or_else(|e| panic!("{e}"));
    let end = cell.wait_for(Duration::from_secs(90), |s| {
        s.state == ApplianceState::Done || s.active_fault.is_some()
    });
    assert_eq!(
        end.state,
        ApplianceState::Done,
        "{end:?}\n{:#?}",
        cell.events()
    );
    logged(&cell, "to: Done");
}
