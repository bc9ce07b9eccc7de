//! Every fault in every state: the core on a simulated clock against the rig in
//! `support/`, one fault injected at a time in each of the states idle, loaded, armed, spindle
//! ramp, approach, cutting and held; for each, the state it ends in within 5 s, the cycles from
//! the injection to the spindle off and to the last motion command that moved, and the event that
//! records it. The table is published in `appliance/FAULT_TABLE.md`, and this test keeps it equal
//! to what the core does (`KERF_BLESS=1 cargo test -p kerf-appliance --test fault_table` writes it
//! again after a deliberate change).
//!
//! Asserted for every row: whatever latches stops the spindle and the motion within one cycle of
//! the core seeing it (at once for a signal, at its timeout for a silent link) and is in the
//! event queue; every lost interlock latches in every state; a lost host heartbeat never latches;
//! robot packet loss of 1 % and 10 % changes nothing.

mod support;

use kerf_protocol::link::codes::FaultCode;
use kerf_protocol::link::message::{ApplianceState as S, EventKind, HostMessage};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use support::{Rig, circle};

/// Cycles watched after the injection (5 s at the default 5 ms cycle): longer than every timeout.
const WATCH_CYCLES: u32 = 1_000;

/// A fault: its name, how it is injected, the probability a robot message is lost each cycle.
struct Fault {
    name: &'static str,
    inject: fn(&mut Rig),
    robot_loss: f64,
    /// The timeout after which the core sees it, ms (0: the cycle it happens; `None`: when the
    /// physics gets there, e.g. a stalling spindle slowing out of its band).
    seen_after_ms: Option<u64>,
}

fn robot(rig: &mut Rig) -> &mut kerf_appliance::core::interface::RobotInputs {
    rig.inputs
        .robot
        .as_mut()
        .unwrap_or_else(|| panic!("the rig always has a robot"))
}

fn faults() -> Vec<Fault> {
    let signal = |name, inject: fn(&mut Rig)| Fault {
        name,
        inject,
        robot_loss: 0.0,
        seen_after_ms: Some(0),
    };
    let loss = |name, robot_loss| Fault {
        name,
        inject: |_| {},
        robot_loss,
        seen_after_ms: None,
    };
    vec![
        signal("e-stop", |r| r.inputs.io.estop_closed = false),
        signal("guard open", |r| r.inputs.io.guard_closed = false),
        signal("clamp released", |r| r.inputs.io.clamped = false),
        signal("tool missing", |r| r.inputs.io.tool_present = false),
        signal("spindle drive fault", |r| {
            r.inputs.io.spindle_drive_ok = false
        }),
        Fault {
            name: "spindle at half speed (stall, not at speed)",
            inject: |r| r.spindle_capacity = 0.5,
            robot_loss: 0.0,
            seen_after_ms: None,
        },
        loss("robot packet loss 1 %", 0.01),
        loss("robot packet loss 10 %", 0.10),
        loss("robot packet loss 50 %", 0.50),
        Fault {
            name: "robot silent",
            inject: |r| r.robot_alive = false,
            robot_loss: 0.0,
            seen_after_ms: Some(50),
        },
        signal("robot safety stop", |r| robot(r).safety_ok = false),
        signal("robot quality below GOOD (latency above the cycle)", |r| {
            robot(r).quality_good = false
        }),
        signal("robot leaves commanding", |r| {
            robot(r).session = kerf_protocol::fri::SessionState::MonitoringReady
        }),
        Fault {
            name: "host heartbeat lost",
            inject: |r| r.host_alive = false,
            robot_loss: 0.0,
            seen_after_ms: Some(1_000),
        },
        Fault {
            name: "I/O link lost",
            inject: |r| r.io_alive = false,
            robot_loss: 0.0,
            seen_after_ms: Some(100),
        },
    ]
}

fn armed() -> Rig {
    let mut rig = Rig::loaded(&circle(5.0));
    rig.send(HostMessage::Arm { plan_id: 7 }).unwrap();
    rig
}

fn spindle_ramp() -> Rig {
    let mut rig = armed();
    rig.send(HostMessage::Start { plan_id: 7 }).unwrap();
    rig.cycle();
    rig
}

fn approach() -> Rig {
    let mut rig = spindle_ramp();
    assert!(rig.run_until(|r| r.state() == S::Approach, 10_000));
    rig
}

fn held() -> Rig {
    let mut rig = Rig::cutting(&circle(5.0));
    rig.send(HostMessage::Hold).unwrap();
    assert!(rig.run_until(|r| r.state() == S::Held, 10_000));
    rig
}

/// How a rig is brought into a state.
type MakeRig = fn() -> Rig;

fn states() -> Vec<(&'static str, MakeRig)> {
    vec![
        ("Idle", Rig::idle),
        ("Loaded", || Rig::loaded(&circle(5.0))),
        ("Armed", armed),
        ("SpindleRamp", spindle_ramp),
        ("Approach", approach),
        ("Cutting", || Rig::cutting(&circle(5.0))),
        ("Held", held),
    ]
}

/// What one fault did in one state.
struct Row {
    state: S,
    fault: Option<FaultCode>,
    /// Cycles from the injection to the first with the spindle off (`None`: it stayed on; 0: it
    /// was off already).
    spindle_off: Option<u32>,
    /// The last cycle whose joint command differed from the one before (0: none moved).
    last_motion: u32,
    /// Cycles until a fault latched (`None`: none did).
    latched: Option<u32>,
    event: Option<EventKind>,
}

fn measure(make: MakeRig, fault: &Fault) -> Row {
    let mut rig = make();
    rig.cycle();
    while rig.machine.pop_event().is_some() {}
    let before = rig.state();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    (fault.inject)(&mut rig);
    let mut row = Row {
        state: before,
        fault: None,
        spindle_off: (!rig.out.spindle_enable).then_some(0),
        last_motion: 0,
        latched: None,
        event: None,
    };
    let mut last = rig.out.joints;
    for cycle in 1..=WATCH_CYCLES {
        if fault.robot_loss > 0.0 {
            rig.robot_alive = !rng.random_bool(fault.robot_loss);
        }
        rig.cycle();
        if row.spindle_off.is_none() && !rig.out.spindle_enable {
            row.spindle_off = Some(cycle);
        }
        // Motion is a joint command that differs from the last one (no command: the robot
        // holds where its interpolator is).
        if let Some(q) = rig.out.joints {
            if last.is_some_and(|l| l != q) {
                row.last_motion = cycle;
            }
            last = Some(q);
        }
        if row.latched.is_none() && rig.machine.fault().is_some() {
            row.latched = Some(cycle);
        }
    }
    row.state = rig.state();
    row.fault = rig.machine.fault();
    row.event = std::iter::from_fn(|| rig.machine.pop_event())
        .map(|e| e.kind)
        .find(|k| {
            matches!(
                k,
                EventKind::FaultRaised(_)
                    | EventKind::StateChanged {
                        to: S::Holding | S::Fault | S::EStop,
                        ..
                    }
            )
        });
    row
}

#[test]
fn every_fault_in_every_state_ends_safe_and_on_record() {
    let cycle_ms = u64::from(Rig::new().machine.limits().cycle_ms);
    let mut table = String::from(
        "# Kerf appliance: every fault in every state\n\n\
         Generated by `appliance/tests/fault_table.rs` (the core on a simulated clock, default limits: \
         5 ms cycle, robot timeout 50 ms, I/O timeout 100 ms, host heartbeat timeout 1 s, spindle \
         ramp timeout 3 s), which fails when this file and the core disagree. Each row: one fault \
         injected in one state, watched for 5 s. \"Spindle off after\" and \"last motion after\" \
         count cycles from the injection; a silent link is seen at its timeout, a stalling spindle \
         when it leaves its speed band. Power loss (kill -9 and restart) is a process test: \
         `tests/tests/appliance_process.rs` (SAF-AUTH-4).\n\n\
         | fault | in state | ends in | spindle off after | last motion after | event |\n|---|---|---|---|---|---|\n",
    );
    let cycles = |c: u32| {
        let unit = if c == 1 { "cycle" } else { "cycles" };
        format!("{c} {unit} ({} ms)", u64::from(c) * cycle_ms)
    };
    for fault in faults() {
        for (state_name, make) in states() {
            let row = measure(make, &fault);
            let ends = match row.fault {
                Some(code) => format!("{:?} ({code:?})", row.state),
                None => format!("{:?}", row.state),
            };
            let spindle = match row.spindle_off {
                Some(0) => "was off".to_string(),
                Some(c) => cycles(c),
                None => "stays on".to_string(),
            };
            let motion = match row.last_motion {
                0 => "none moved".to_string(),
                c if c == WATCH_CYCLES => "still moving".to_string(),
                c => cycles(c),
            };
            let event = row
                .event
                .as_ref()
                .map_or("none".to_string(), |e| format!("{e:?}"));
            table.push_str(&format!(
                "| {} | {state_name} | {ends} | {spindle} | {motion} | {event} |\n",
                fault.name
            ));

            let what = format!("{} in {state_name}", fault.name);
            if let (Some(code), Some(latched)) = (row.fault, row.latched) {
                // The core sees a signal the cycle it changes, a silent link at its timeout.
                if let Some(ms) = fault.seen_after_ms {
                    let seen = (ms / cycle_ms) as u32 + 1;
                    assert!(
                        latched <= seen + 1,
                        "{what}: latched after {latched} cycles"
                    );
                }
                // A latch stops the spindle and the motion in the cycle it happens, on record.
                assert!(
                    row.spindle_off.is_some_and(|c| c <= latched),
                    "{what}: latched after {latched} cycles, spindle {spindle}"
                );
                assert!(
                    row.last_motion < latched,
                    "{what}: latched after {latched} cycles, motion {motion}"
                );
                assert_eq!(
                    row.event,
                    Some(EventKind::FaultRaised(code)),
                    "{what}: the event"
                );
            }
            match fault.name {
                "e-stop" => assert_eq!(row.state, S::EStop, "{what}"),
                "guard open"
                | "clamp released"
                | "tool missing"
                | "spindle drive fault"
                | "robot silent"
                | "robot safety stop"
                | "I/O link lost" => {
                    assert_eq!(row.state, S::Fault, "{what}: latched");
                }
                "host heartbeat lost" => {
                    assert!(row.fault.is_none(), "{what}: never latches");
                }
                "robot packet loss 1 %" | "robot packet loss 10 %" => {
                    assert!(row.fault.is_none(), "{what}: changes nothing");
                }
                _ => {}
            }
        }
    }
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("FAULT_TABLE.md");
    if std::env::var_os("KERF_BLESS").is_some() {
        std::fs::write(&path, &table).unwrap();
    }
    let published = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        published == table,
        "appliance/FAULT_TABLE.md is not what the core does; the table now:\n{table}"
    );
}
