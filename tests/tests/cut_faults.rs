//! Every fault of the safety model during a real cut, through the processes: `kerf-appliance run`
//! cutting a plan through `kerf-sim robot` (FRI over UDP, 10 ms cycle) and `kerf-sim cart` (Modbus
//! TCP), commanded by the host's link client over TCP. Each row injects one fault into a
//! simulator (or kills the appliance) in the state it names and measures the reaction: the state
//! reached, the latched fault, the time from the injection to the core's event (its line in the
//! event log, by the wall clock both sides share), the time until the host saw it, the spindle's
//! command and whether the robot still moved. The test prints the table `docs/reliability-and-security.md` shows and
//! fails on any row whose outcome differs from the documented one; each row runs once (a stall is
//! a failure to explain, not to retry: the failure quotes the appliance's timing notes when it
//! logged a stall of its FRI loop or of the controller's messages).

use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use kerf_appliance::event_log::{Entry, LogLine};
use kerf_protocol::link::codes::FaultCode;
use kerf_protocol::link::message::{ApplianceState, EventKind, HostMessage, Status};
use kerf_tests::cell::{Cell, log_tail};
use kerf_tests::documented::{documented, labels};

/// What the safety model documents for a fault (`docs/appliance.md`, "signal lost").
#[derive(Debug, Clone, Copy, PartialEq)]
enum Outcome {
    /// The fault latches in this state, spindle commanded off, motion stopped.
    Latches(ApplianceState, FaultCode),
    /// The cut holds: retracted, spindle stopped, nothing latched; a resume finishes it.
    HoldsThenResumes,
    /// Nothing to react to: the cut completes.
    Completes,
}

/// Where the fault is injected.
#[derive(Debug, Clone, Copy, PartialEq)]
enum During {
    /// While the cutter is cutting.
    Cutting,
    /// Armed, just before the start (the spindle then spins up against it).
    Armed,
}

/// One row of the table.
struct Row {
    fault: &'static str,
    during: During,
    inject: fn(&mut Cell),
    expect: Outcome,
}

fn rows() -> Vec<Row> {
    let latches = Outcome::Latches;
    let (fault, estop) = (ApplianceState::Fault, ApplianceState::EStop);
    vec![
        Row {
            fault: "e-stop chain opens",
            during: During::Cutting,
            inject: |c| c.cart_fault("estop"),
            expect: latches(estop, FaultCode::EStop),
        },
        Row {
            fault: "guard opens",
            during: During::Cutting,
            inject: |c| c.cart_fault("guard"),
            expect: latches(fault, FaultCode::GuardOpen),
        },
        Row {
            fault: "fixture clamp released",
            during: During::Cutting,
            inject: |c| c.cart_fault("clamp"),
            expect: latches(fault, FaultCode::ClampReleased),
        },
        Row {
            fault: "tool missing",
            during: During::Cutting,
            inject: |c| c.cart_fault("tool"),
            expect: latches(fault, FaultCode::ToolMissing),
        },
        Row {
            fault: "spindle stalls (half speed)",
            during: During::Cutting,
            inject: |c| c.cart_fault("stall"),
            expect: latches(fault, FaultCode::SpindleStall),
        },
        Row {
            fault: "spindle drive faults",
            during: During::Cutting,
            inject: |c| c.cart_fault("drive-fault"),
            expect: latches(fault, FaultCode::SpindleDriveFault),
        },
        Row {
            fault: "spindle cannot reach speed",
            during: During::Armed,
            inject: |c| c.cart_fault("stall"),
            expect: latches(fault, FaultCode::SpindleNotAtSpeed),
        },
        Row {
            fault: "cart I/O coupler silent",
            during: During::Cutting,
            inject: |c| c.cart_fault("silent"),
            expect: latches(fault, FaultCode::IoLinkLost),
        },
        // The controller reports its quality below GOOD at 3 missed replies in 20: at 1 % lost
        // each way that comes about twice in a 15 s cut, at 0.1 % once in some 500 cuts.
        Row {
            fault: "robot packets lost, 0.1 % each way",
            during: During::Cutting,
            inject: |c| c.robot_fault("loss 0.001"),
            expect: Outcome::Completes,
        },
        Row {
            fault: "robot packets lost, 10 % each way",
            during: During::Cutting,
            inject: |c| c.robot_fault("loss 0.1"),
            expect: latches(fault, FaultCode::RobotQualityLow),
        },
        Row {
            fault: "robot packets lost, 50 % each way",
            during: During::Cutting,
            inject: |c| c.robot_fault("loss 0.5"),
            expect: latches(fault, FaultCode::RobotQualityLow),
        },
        Row {
            fault: "robot replies 15 ms late (cycle 10 ms)",
            during: During::Cutting,
            inject: |c| c.robot_fault("latency 15"),
            expect: latches(fault, FaultCode::RobotQualityLow),
        },
        Row {
            fault: "robot controller silent",
            during: During::Cutting,
            inject: |c| c.robot_fault("silent"),
            expect: latches(fault, FaultCode::RobotLinkLost),
        },
        Row {
            fault: "robot safety stop",
            during: During::Cutting,
            inject: |c| c.robot_fault("safety-stop"),
            expect: latches(fault, FaultCode::RobotSafetyStop),
        },
        Row {
            fault: "robot drives off",
            during: During::Cutting,
            inject: |c| c.robot_fault("drives-off"),
            expect: latches(fault, FaultCode::RobotSafetyStop),
        },
        Row {
            fault: "host link closed for 1.5 s",
            during: During::Cutting,
            inject: |c| c.reconnect_after(Duration::from_millis(1_500)),
            expect: Outcome::HoldsThenResumes,
        },
        Row {
            fault: "appliance killed (kill -9) and restarted",
            during: During::Cutting,
            inject: |c| {
                c.kill_appliance();
                c.restart_appliance();
            },
            expect: latches(fault, FaultCode::PowerOn),
        },
    ]
}

/// What a row measured.
struct Measured {
    state: ApplianceState,
    fault: Option<FaultCode>,
    /// Injection to the core's first event after it, from the event log's wall clock.
    to_event: Option<Duration>,
    /// Injection to the host seeing the final state.
    seen_by_host: Duration,
    spindle_commanded_rpm: u32,
    /// How far the tool moved in the 0.5 s after the reaction, mm.
    moved_after_mm: f64,
    /// What went wrong, empty when the outcome is the documented one.
    wrong: Vec<String>,
    /// The appliance logged that its FRI loop stalled, or that the controller did: the machine,
    /// not the fault, decided the row.
    stalled: Option<LogLine>,
}

fn unix_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

/// The core event a row waits for.
#[derive(Debug, Clone, Copy)]
enum Logged {
    /// The machine entered a state.
    Entered(ApplianceState),
    /// A fault latched.
    Raised(FaultCode),
    /// The plan was cut to its end.
    CutComplete,
}

impl Logged {
    fn is(self, kind: &EventKind) -> bool {
        match (self, kind) {
            (Logged::Entered(state), EventKind::StateChanged { to, .. }) => *to == state,
            (Logged::Raised(code), EventKind::FaultRaised(raised)) => *raised == code,
            (Logged::CutComplete, EventKind::CutComplete { .. }) => true,
            _ => false,
        }
    }
}

/// Waits up to 3 s for the wall-clock time of the first core event at or after
/// `since_unix_ms` that is `what`.
fn wait_logged(cell: &Cell, what: Logged, since_unix_ms: u64) -> Option<u64> {
    cell.await_log(|events| {
        events.iter().find_map(|line| {
            let kind = line.core_event()?;
            (line.unix_ms >= since_unix_ms && what.is(kind)).then_some(line.unix_ms)
        })
    })
}

fn tcp_mm(s: &Status) -> [f64; 3] {
    s.tcp.position_mm.map(f64::from)
}

fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    a.iter()
        .zip(&b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt()
}

/// Runs one row on a fresh cell.
fn run(row: &Row) -> Measured {
    let mut cell = Cell::start();
    match row.during {
        During::Cutting => {
            cell.start_cutting();
        }
        During::Armed => cell.arm(),
    }
    let lines_before = cell.events();
    let boots_before = lines_before
        .iter()
        .filter(|l| l.event == Entry::Boot)
        .count();
    let injected_unix_ms = unix_ms();
    let t0 = Instant::now();
    (row.inject)(&mut cell);
    if row.during == During::Armed {
        cell.client
            .request("start", &HostMessage::Start { plan_id: 1 })
            .unwrap_or_else(|e| cell.fail(e));
    }
    let mut wrong = Vec::new();
    let (s, what) = match row.expect {
        Outcome::Latches(state, code) => (
            cell.wait_for(Duration::from_secs(15), |s| {
                s.active_fault.is_some() || s.state == ApplianceState::Done
            }),
            if state == ApplianceState::EStop {
                Logged::Entered(state)
            } else {
                Logged::Raised(code)
            },
        ),
        Outcome::HoldsThenResumes => (
            cell.wait_for(Duration::from_secs(15), |s| {
                s.state == ApplianceState::Held || s.active_fault.is_some()
            }),
            Logged::Entered(ApplianceState::Held),
        ),
        Outcome::Completes => (
            cell.wait_for(Duration::from_secs(90), |s| {
                s.state == ApplianceState::Done || s.active_fault.is_some()
            }),
            Logged::CutComplete,
        ),
    };
    let seen_by_host = t0.elapsed();
    // After a restart the boot itself latches PowerOn; its event follows the new Boot line.
    let to_event = wait_logged(&cell, what, injected_unix_ms)
        .map(|at| Duration::from_millis(at.saturating_sub(injected_unix_ms)));
    if to_event.is_none() {
        wrong.push(format!("no {what:?} in the event log"));
    }
    let before = tcp_mm(&s);
    std::thread::sleep(Duration::from_millis(500));
    let later = cell.wait_for(Duration::from_secs(1), |_| true);
    let moved_after_mm = distance(before, tcp_mm(&later));
    let (state, fault) = (s.state, s.active_fault);
    match row.expect {
        Outcome::Latches(expected_state, code) => {
            if (state, fault) != (expected_state, Some(code)) {
                wrong.push(format!(
                    "expected {expected_state:?}({code:?}), got {state:?}({fault:?})"
                ));
            }
            if s.spindle.commanded_rpm != 0 {
                wrong.push("the spindle is still commanded".into());
            }
            if moved_after_mm > 0.01 {
                wrong.push(format!("the tool moved {moved_after_mm:.3} mm after"));
            }
        }
        Outcome::HoldsThenResumes => {
            if (state, fault) != (ApplianceState::Held, None) {
                wrong.push(format!("expected Held, got {state:?}({fault:?})"));
            }
            let stopped = cell.wait_for(Duration::from_secs(10), |s| {
                s.spindle.actual_rpm == 0 || s.active_fault.is_some()
            });
            if stopped.active_fault.is_some() {
                wrong.push(format!("latched while held: {stopped:?}"));
            }
            match cell.client.request("resume", &HostMessage::Resume) {
                Err(e) => wrong.push(format!("resume refused: {e}")),
                Ok(()) => {
                    let end = cell.wait_for(Duration::from_secs(90), |s| {
                        s.state == ApplianceState::Done || s.active_fault.is_some()
                    });
                    if end.state != ApplianceState::Done {
                        wrong.push(format!("resumed, it ended {end:?}"));
                    }
                }
            }
        }
        Outcome::Completes => {
            if (state, fault) != (ApplianceState::Done, None) {
                wrong.push(format!("expected Done, got {state:?}({fault:?})"));
            }
        }
    }
    if row.fault.contains("kill -9") {
        // The log survives whole: every line before the kill, then a second boot.
        let after = cell.events();
        if !after.starts_with(&lines_before) {
            wrong.push("the event log lost lines across the kill".into());
        }
        let boots = after.iter().filter(|l| l.event == Entry::Boot).count();
        if boots != boots_before + 1 {
            wrong.push(format!("{boots} boots logged, {boots_before} before"));
        }
    }
    let stalled = cell.stall_since(0);
    if !wrong.is_empty() {
        wrong.push(format!("event log tail:\n{}", log_tail(&cell.events(), 12)));
    }
    Measured {
        state,
        fault,
        to_event,
        seen_by_host,
        spindle_commanded_rpm: s.spindle.commanded_rpm,
        moved_after_mm,
        wrong,
        stalled,
    }
}

/// The columns of the table this test prints (`docs/reliability-and-security.md`'s).
const HEADER: [&str; 7] = [
    "fault",
    "injected",
    "state reached",
    "to the core's event",
    "seen by the host",
    "spindle commanded",
    "tool moved after",
];

/// Requirement `SAF-FAULT-1`: every fault of the safety model, injected through the simulators
/// into a running cell, ends in its documented state with the spindle commanded off and the
/// robot still, and the event log records it.
#[test]
fn saf_fault_1_every_fault_during_a_cut_reaches_its_documented_state() {
    // The documented table has this test's columns and rows.
    let table = documented("reliability-and-security.md", "cut-faults");
    assert_eq!(
        table[0], HEADER,
        "docs/reliability-and-security.md's columns"
    );
    let faults: Vec<&str> = rows().iter().map(|r| r.fault).collect();
    assert_eq!(
        labels(&table),
        faults,
        "docs/reliability-and-security.md's rows"
    );
    let only = std::env::var("KERF_FAULT_ROWS").ok();
    let mut failures = Vec::new();
    println!("| {} |", HEADER.join(" | "));
    println!("|{}", "---|".repeat(HEADER.len()));
    for row in rows() {
        if only.as_deref().is_some_and(|o| !row.fault.contains(o)) {
            continue;
        }
        let m = run(&row);
        let state = match m.fault {
            Some(f) => format!("`{:?}({f:?})`", m.state),
            None => format!("`{:?}`", m.state),
        };
        println!(
            "| {} | {:?} | {state} | {} | {} ms | {} rpm | {:.3} mm |",
            row.fault,
            row.during,
            m.to_event
                .map_or("-".to_string(), |d| format!("{} ms", d.as_millis())),
            m.seen_by_host.as_millis(),
            m.spindle_commanded_rpm,
            m.moved_after_mm,
        );
        if !m.wrong.is_empty() {
            let stall = m
                .stalled
                .as_ref()
                .map_or(String::new(), |s| format!(" (the appliance logged: {s})"));
            failures.push(format!("{}: {}{stall}", row.fault, m.wrong.join("; ")));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n\n"));
}
