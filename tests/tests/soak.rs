//! The soak: consecutive plan -> send -> cut -> evaluate cycles through the processes, on one
//! cell that stays up (`kerf-appliance run`, `kerf-sim robot`, `kerf-sim cart`, the host's link
//! client over TCP). Each cycle plans a different toolpath (a circle about the fixture whose
//! radius changes from cycle to cycle), sends it signed and chunked as a new plan id, arms,
//! starts and cuts it to `Done`, and evaluates it: every point cut, and the plan's acceptance and
//! completion in the event log. Per cycle it records the appliance's resident memory and open
//! file descriptors (`/proc`), the time to send the plan, the median round trip of a status
//! request and the time to cut. It asserts that memory and handles stay flat and the latencies
//! do not grow, and prints the figures. A cycle that does not end `Done` fails the soak: a stall
//! is a failure to explain, not to retry (the failure quotes the appliance's own timing notes,
//! `Cell::stall_since`, when there are any). Every plan must be accounted for in the event log.
//! `KERF_SOAK_CYCLES` sets the count (the figures in `docs/reliability-and-security.md`: 100); the normal test run does 3.

use std::time::{Duration, Instant};

use kerf_appliance::event_log::Source;
use kerf_protocol::link::message::{ApplianceState, EventKind, HostMessage};
use kerf_tests::cell::Cell;
use kerf_tests::documented::{documented, labels};

/// The columns of the soak's table (docs/reliability-and-security.md's).
const HEADER: [&str; 3] = ["figure", "first cycles", "last cycles"];

/// One cycle's figures.
struct CycleFigures {
    rss_kib: u64,
    fds: usize,
    send: Duration,
    status_round_trip: Duration,
    cut: Duration,
}

/// The appliance's resident memory, KiB.
fn rss_kib(pid: u32) -> u64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .unwrap_or_default()
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .unwrap_or_else(|| panic!("no VmRSS for process {pid}"))
}

/// The appliance's open file descriptors.
fn open_fds(pid: u32) -> usize {
    std::fs::read_dir(format!("/proc/{pid}/fd"))
        .map(|d| d.count())
        .unwrap_or_else(|e| panic!("/proc/{pid}/fd: {e}"))
}

fn median(mut values: Vec<Duration>) -> Duration {
    values.sort();
    values[values.len() / 2]
}

/// The median round trip of 20 status requests.
fn status_round_trip(cell: &mut Cell) -> Duration {
    median(
        (0..20)
            .map(|_| {
                let t0 = Instant::now();
                cell.client.status().unwrap_or_else(|e| cell.fail(e));
                t0.elapsed()
            })
            .collect(),
    )
}

/// Plans, sends, cuts and evaluates plan `plan_id`; its figures (any other end fails the test,
/// with the stall of the machine the event log shows, if any).
fn cycle(cell: &mut Cell, plan_id: u32) -> CycleFigures {
    let log_from = cell.events().len();
    // The plan: a different circle each cycle, 4 to 6 mm.
    let radius = 4.0 + f64::from(plan_id % 5) * 0.5;
    let points = kerf_sim::plans::circle(radius, 0.0, None);
    let t0 = Instant::now();
    cell.load(plan_id, &points);
    let send = t0.elapsed();
    cell.arm_loaded(plan_id);
    let t1 = Instant::now();
    cell.client
        .request("start", &HostMessage::Start { plan_id })
        .unwrap_or_else(|e| cell.fail(e));
    let end = cell.wait_for(Duration::from_secs(120), |s| {
        s.state == ApplianceState::Done || s.active_fault.is_some()
    });
    let cut = t1.elapsed();
    // The evaluation: this plan done whole (the event log's `CutComplete` is checked at the end).
    if end.state != ApplianceState::Done
        || (end.progress.plan_id, end.progress.point_count) != (plan_id, points.len() as u32)
    {
        let stall = cell
            .stall_since(log_from)
            .map_or(String::new(), |s| format!("; the appliance logged: {s}"));
        cell.fail(format!(
            "plan {plan_id} ({} points) ended {end:?}{stall}",
            points.len()
        ));
    }
    let status_round_trip = status_round_trip(cell);
    let pid = cell.appliance_pid();
    CycleFigures {
        rss_kib: rss_kib(pid),
        fds: open_fds(pid),
        send,
        status_round_trip,
        cut,
    }
}

/// Whether the event log shows plan `plan_id` accepted and then cut to the end (waiting for the
/// log's writer to catch up).
fn accounted_for(cell: &Cell, plan_id: u32) -> bool {
    cell.await_log(|events| {
        let at = events.iter().position(|l| {
            matches!(l.core_event(), Some(EventKind::PlanAccepted(plan)) if plan.plan_id == plan_id)
        })?;
        events[at..]
            .iter()
            .any(|l| l.core_event() == Some(&EventKind::CutComplete { plan_id }))
            .then_some(())
    })
    .is_some()
}

#[test]
fn consecutive_cycles_keep_memory_handles_and_latency_flat_and_every_plan_on_record() {
    let cycles: u32 = std::env::var("KERF_SOAK_CYCLES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(3)
        .max(2);
    // The simulators serve for the whole soak: a cycle takes about 13 s here.
    let mut cell = Cell::start_for(120 + 30 * cycles);
    let started = Instant::now();
    let mut figures = Vec::new();
    for number in 1..=cycles {
        let f = cycle(&mut cell, number);
        println!(
            "cycle {number}: RSS {} KiB, {} fds, send {} ms, status round trip {} µs, cut {:.1} s",
            f.rss_kib,
            f.fds,
            f.send.as_millis(),
            f.status_round_trip.as_micros(),
            f.cut.as_secs_f64()
        );
        figures.push(f);
    }
    let missing: Vec<u32> = (1..=cycles)
        .filter(|&id| !accounted_for(&cell, id))
        .collect();
    assert!(
        missing.is_empty(),
        "plans missing from the event log: {missing:?}"
    );
    // Flat: after the first cycle (buffers reach their size) memory grows by at most 1 MiB in
    // all, handles not at all, and the latencies of the last half stay within twice the first
    // half's (and 20 ms: this machine's scheduling noise) of them.
    let (first, last) = (&figures[0], &figures[figures.len() - 1]);
    let growth = last.rss_kib.saturating_sub(first.rss_kib);
    let half = figures.len() / 2;
    let halves = |f: fn(&CycleFigures) -> Duration| {
        (
            median(figures[..half].iter().map(f).collect()),
            median(figures[half..].iter().map(f).collect()),
        )
    };
    let (send_early, send_late) = halves(|f| f.send);
    let (rtt_early, rtt_late) = halves(|f| f.status_round_trip);
    println!(
        "soak: {cycles} cycles in {:.0} s; RSS {} -> {} KiB (+{growth}), fds {} -> {}; send median {} -> {} ms; status round trip median {} -> {} µs",
        started.elapsed().as_secs_f64(),
        first.rss_kib,
        last.rss_kib,
        first.fds,
        last.fds,
        send_early.as_millis(),
        send_late.as_millis(),
        rtt_early.as_micros(),
        rtt_late.as_micros(),
    );
    // The table docs/reliability-and-security.md shows, from these cycles.
    let cuts = |of: &[CycleFigures]| {
        let seconds: Vec<f64> = of.iter().map(|f| f.cut.as_secs_f64()).collect();
        let (lo, hi) = seconds
            .iter()
            .fold((f64::INFINITY, 0.0f64), |(lo, hi), &s| {
                (lo.min(s), hi.max(s))
            });
        format!("{lo:.1} to {hi:.1} s")
    };
    let rows = [
        [
            "appliance resident memory".to_string(),
            format!("{} KiB", first.rss_kib),
            format!("{} KiB (+{growth} over {cycles} cycles)", last.rss_kib),
        ],
        [
            "appliance open files".to_string(),
            first.fds.to_string(),
            last.fds.to_string(),
        ],
        [
            "time to send a plan (190 to 290 points, signed, chunked), median of each half".to_string(),
            format!("{} ms", send_early.as_millis()),
            format!("{} ms", send_late.as_millis()),
        ],
        [
            "status round trip (one FRI cycle: the loop takes the link's commands once per cycle), median".to_string(),
            format!("{:.2} ms", rtt_early.as_secs_f64() * 1e3),
            format!("{:.2} ms", rtt_late.as_secs_f64() * 1e3),
        ],
        [
            "time to cut a plan (arm to `Done`)".to_string(),
            cuts(&figures[..half]),
            cuts(&figures[half..]),
        ],
    ];
    println!("| {} |\n|---|---|---|", HEADER.join(" | "));
    for row in &rows {
        println!("| {} |", row.join(" | "));
    }
    let documented = documented("reliability-and-security.md", "soak");
    assert_eq!(
        documented[0], HEADER,
        "docs/reliability-and-security.md's soak columns"
    );
    assert_eq!(
        labels(&documented),
        rows.iter().map(|r| r[0].as_str()).collect::<Vec<_>>(),
        "docs/reliability-and-security.md's soak rows"
    );
    // What the FRI loop's timing recorded (late answers with the step that took the time).
    for line in cell.events().iter().filter(|l| l.source == Source::Fri) {
        println!("{line}");
    }
    assert!(growth <= 1024, "the appliance grew by {growth} KiB");
    assert!(
        figures.iter().all(|f| f.fds == first.fds),
        "open files changed: {:?}",
        figures.iter().map(|f| f.fds).collect::<Vec<_>>()
    );
    let slack = Duration::from_millis(20);
    assert!(
        send_late <= send_early * 2 + slack,
        "sending slowed from {send_early:?} to {send_late:?}"
    );
    assert!(
        rtt_late <= rtt_early * 2 + slack,
        "the status round trip slowed from {rtt_early:?} to {rtt_late:?}"
    );
}
