//! Plans of 2,000 points sent by the host's link client to the appliance's session and core
//! through a line that damages the bytes both ways (`kerf_sim::line`): bit errors from 1e-5 to
//! 1e-3 per bit, dropped and duplicated bytes, error bursts, and the line cut at a random byte of
//! each plan's first connection (the host then connects again and sends the plan again).
//!
//! Per line and endpoint it prints the send attempts and retransmissions the plans took, the
//! attempts that failed or were rejected, the median time per plan, and the number that must be
//! zero: plans the appliance accepted whose stored toolpath differs from what the host sent.
//!
//! Three endpoints: the appliance's session and core in this process (every line), and the
//! appliance process with its link on a serial cable (a pseudo-terminal) or on TCP (the clean
//! line, bit errors 1e-4, bursts and the cut in the normal run, every line with
//! `KERF_LINK_NOISE_PLANS`). On the cable a cut is an unplugged cable: the appliance sees no
//! disconnection, the host connects again and says hello again. On TCP a cut closes the
//! connection, and the host connects again.
//!
//! The normal run sends 3 plans per line; `KERF_LINK_NOISE_PLANS=N` sends N and prints the
//! `link-noise` table of `docs/reliability-and-security.md`.

use std::os::unix::net::UnixStream;
use std::time::{Duration, Instant};

use kerf_host::link_client::{Client, LinkError};
use kerf_protocol::link::LinkKey;
use kerf_protocol::link::message::{ApplianceState, EventKind, HostMessage, PlanParameters};
use kerf_protocol::link::toolpath::PlanDigest;
use kerf_protocol::link::toolpath::QuantizedPoint;
use kerf_sim::line::LineNoise;
use kerf_tests::cell::{Cell, KEY_HEX};
use kerf_tests::documented::{documented, labels};
use kerf_tests::noisy_link::{Appliance, Relays, client_on, noisy_connection, noisy_tcp};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Send attempts per plan before the host gives up on it.
const ATTEMPTS_PER_PLAN: usize = 8;
const POINTS: usize = 2_000;

/// What one line did to the plans crossing it.
#[derive(Debug, Default)]
struct Figures {
    plans: usize,
    transferred: usize,
    attempts: usize,
    retransmissions: u32,
    /// Attempts that failed or whose plan the appliance rejected.
    failed: usize,
    /// Accepted, but the stored toolpath is not the one sent: must be zero.
    accepted_wrong: usize,
    /// Bits flipped, bytes dropped or duplicated, and bursts, both ways.
    damaged: u64,
    seconds: Vec<f64>,
}

impl Figures {
    fn median_s(&mut self) -> f64 {
        self.seconds.sort_by(f64::total_cmp);
        self.seconds
            .get(self.seconds.len() / 2)
            .copied()
            .unwrap_or(f64::NAN)
    }
}

/// An open connection; dropping it closes the host's end (the relays and the server's thread
/// then end too).
struct Connection {
    client: Client,
    host_end: UnixStream,
    relays: Option<Relays>,
}

impl Drop for Connection {
    fn drop(&mut self) {
        self.host_end.shutdown(std::net::Shutdown::Both).ok();
    }
}

/// The host's client on `host_end`, handshake done.
fn open(host_end: UnixStream, relays: Relays) -> Option<Connection> {
    let key = LinkKey::from_hex(KEY_HEX).ok()?;
    // A failed handshake drops `host_end` here, which closes it.
    let client = client_on(&host_end, key).ok()?;
    Some(Connection {
        client,
        host_end,
        relays: Some(relays),
    })
}

/// Where the plans go.
trait Endpoint {
    /// A connection across `noise` both ways (damage drawn from `seed`), handshake done.
    fn connect(&self, noise: LineNoise, seed: u64) -> Option<Connection>;
    /// Whether the appliance accepted plan `plan_id` holding exactly `points` (sent with
    /// `parameters`).
    fn holds(&self, plan_id: u32, parameters: &PlanParameters, points: &[QuantizedPoint]) -> bool;
    /// Waits (at most 10 s) for a validation in progress to end.
    fn settle(&self, connection: Option<&mut Connection>);
}

/// The appliance's session and core in this process: the stored toolpath is compared point for
/// point.
impl Endpoint for Appliance {
    fn connect(&self, noise: LineNoise, seed: u64) -> Option<Connection> {
        let (host_end, appliance_end, relays) = noisy_connection(noise, noise, seed).ok()?;
        self.serve(appliance_end);
        open(host_end, relays)
    }

    fn holds(&self, plan_id: u32, _: &PlanParameters, points: &[QuantizedPoint]) -> bool {
        let guard = self.lock();
        let machine = &guard.0;
        machine.state() == ApplianceState::Loaded
            && machine.loaded().map(|l| l.plan.plan_id) == Some(plan_id)
            && machine.stored_points() == points
    }

    fn settle(&self, _: Option<&mut Connection>) {
        let t0 = Instant::now();
        while self.lock().0.state() == ApplianceState::Validating
            && t0.elapsed() < Duration::from_secs(10)
        {
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

/// The appliance process on a serial cable or on TCP: the plan it logged as accepted must carry
/// the digest of the points sent (the appliance accepts a plan only if its stored points hash to
/// the committed digest; the in-process endpoint checks that step point for point).
impl Endpoint for Cell {
    fn connect(&self, noise: LineNoise, seed: u64) -> Option<Connection> {
        let (host_end, relays) = match &self.serial {
            Some(cable) => cable.connect(noise, noise, seed).ok()?,
            None => noisy_tcp(&self.address, noise, noise, seed).ok()?,
        };
        open(host_end, relays)
    }

    fn holds(&self, plan_id: u32, parameters: &PlanParameters, points: &[QuantizedPoint]) -> bool {
        let digest = PlanDigest::of_plan(plan_id, parameters, points);
        let accepted = self
            .await_log(|events| {
                events.iter().find_map(|l| match l.core_event() {
                    Some(EventKind::PlanAccepted(plan)) if plan.plan_id == plan_id => Some(*plan),
                    _ => None,
                })
            })
            .unwrap_or_else(|| {
                panic!("plan {plan_id}: accepted, but its PlanAccepted is not in the event log")
            });
        accepted.digest == digest
    }

    fn settle(&self, connection: Option<&mut Connection>) {
        let Some(c) = connection else { return };
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(10) {
            match c.client.status() {
                Ok(s) if s.state != ApplianceState::Validating => return,
                Err(LinkError::Lost(_)) => return,
                _ => std::thread::sleep(Duration::from_millis(20)),
            }
        }
    }
}

/// Closes `connection` and adds what its lines did to `figures`.
fn close(connection: Option<Connection>, figures: &mut Figures) {
    let Some(mut c) = connection else { return };
    let relays = c.relays.take();
    drop(c);
    if let Some((up, down)) = relays.map(Relays::join) {
        for l in [up, down] {
            figures.damaged += l.bits_flipped + l.dropped + l.duplicated + l.bursts;
        }
    }
}

/// Sends `plans` plans across `noise` (with `cut`, each plan's first connection is cut at a
/// random byte) and counts what happened.
fn run(endpoint: &dyn Endpoint, noise: LineNoise, cut: bool, plans: usize, seed: u64) -> Figures {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut figures = Figures {
        plans,
        ..Default::default()
    };
    let mut connection: Option<Connection> = None;
    let mut connections = 0u64;
    for plan in 0..plans {
        // Unique across the lines: one appliance process may take them all.
        let plan_id = seed as u32 * 1000 + plan as u32 + 1;
        let points = kerf_sim::plans::circle(20.0 + plan as f64 * 0.1, 0.1, Some(POINTS));
        let parameters = kerf_sim::plans::parameters(4.0);
        let t0 = Instant::now();
        let mut first_connection = true;
        for _ in 0..ATTEMPTS_PER_PLAN {
            if connection.is_none() {
                let mut line = noise;
                if cut && first_connection {
                    line.cut_after_bytes = Some(rng.random_range(0..10_000));
                }
                first_connection = false;
                connections += 1;
                connection = endpoint.connect(line, seed * 1000 + connections);
            }
            let Some(c) = connection.as_mut() else {
                figures.failed += 1;
                continue;
            };
            figures.attempts += 1;
            let before = c.client.retransmissions;
            // The core boots latched; a reset in any other state is refused and harmless.
            let outcome = match c.client.request("the reset", &HostMessage::Reset) {
                Ok(()) | Err(LinkError::Refused { .. }) => {
                    c.client
                        .send_plan(plan_id, &parameters, &points, false, &mut |_, _| {})
                }
                Err(e) => Err(e),
            };
            figures.retransmissions += c.client.retransmissions - before;
            match outcome {
                Ok(verdict) if verdict.rejection.is_none() => {
                    if endpoint.holds(plan_id, &parameters, &points) {
                        figures.transferred += 1;
                        figures.seconds.push(t0.elapsed().as_secs_f64());
                    } else {
                        figures.accepted_wrong += 1;
                    }
                    break;
                }
                Ok(_) => figures.failed += 1,
                Err(e) => {
                    figures.failed += 1;
                    eprintln!("attempt failed: {e}");
                    if matches!(e, LinkError::Lost(_)) {
                        close(connection.take(), &mut figures);
                    }
                }
            }
        }
        // Whatever the last attempt left (receiving, validating) is abandoned before the next.
        endpoint.settle(connection.as_mut());
    }
    close(connection.take(), &mut figures);
    figures
}

/// The columns of `docs/reliability-and-security.md`'s `link-noise` table, which the test prints:
/// each endpoint's cell is send attempts / retransmissions / failed attempts, then the median
/// seconds per plan.
const HEADER: [&str; 6] = [
    "line (both ways)",
    "plans",
    "in-process",
    "serial cable, process",
    "TCP, process",
    "accepted but different (all three)",
];

/// The endpoints, in the table's order.
const ENDPOINTS: [&str; 3] = ["in-process", "serial", "TCP"];

/// The lines the processes take in the normal run (every line with `KERF_LINK_NOISE_PLANS`).
const SHORT: [&str; 4] = [
    "clean",
    "bit errors 1e-4",
    "bursts of 16 bytes, 1e-4 per byte",
    "bit errors 1e-5, cut mid-plan",
];

/// Every line: its name, its noise both ways, and whether each plan's first connection is cut.
fn lines() -> Vec<(&'static str, LineNoise, bool)> {
    let bits = |bit_error_rate| LineNoise {
        bit_error_rate,
        ..Default::default()
    };
    vec![
        ("clean", LineNoise::default(), false),
        ("bit errors 1e-5", bits(1e-5), false),
        ("bit errors 1e-4", bits(1e-4), false),
        ("bit errors 1e-3", bits(1e-3), false),
        (
            "bytes dropped 1e-4",
            LineNoise {
                drop_rate: 1e-4,
                ..Default::default()
            },
            false,
        ),
        (
            "bytes duplicated 1e-4",
            LineNoise {
                duplicate_rate: 1e-4,
                ..Default::default()
            },
            false,
        ),
        (
            "bursts of 16 bytes, 1e-4 per byte",
            LineNoise {
                burst_rate: 1e-4,
                burst_len: 16,
                ..Default::default()
            },
            false,
        ),
        ("bit errors 1e-5, cut mid-plan", bits(1e-5), true),
    ]
}

/// Plans per line: 3, or `KERF_LINK_NOISE_PLANS` (and then the processes take every line).
fn plans_per_line() -> (usize, bool) {
    match std::env::var("KERF_LINK_NOISE_PLANS")
        .ok()
        .and_then(|v| v.parse().ok())
    {
        Some(plans) => (plans, true),
        None => (3, false),
    }
}

/// An appliance process whose own client has hung up once the cell is idle: the appliance
/// serves one TCP host at a time.
fn idle(mut cell: Cell) -> Cell {
    cell.reset_until_idle();
    cell.client.close();
    cell
}

/// One endpoint's cell of the table: attempts / retransmissions / failed, median s per plan.
fn table_cell(figures: Option<&mut Figures>) -> String {
    match figures {
        Some(f) => {
            let median = f.median_s();
            format!(
                "{} / {} / {}, {median:.2} s",
                f.attempts, f.retransmissions, f.failed
            )
        }
        None => "–".into(),
    }
}

/// Every line through the appliance's session and core in this process, and the process lines
/// through the appliance process on a serial cable and on TCP: every plan arrives, and none is
/// accepted different from the plan sent. Prints the documented table, and holds the document's
/// table to its columns and lines.
#[test]
fn no_plan_accepted_through_a_noisy_line_differs_from_the_plan_sent() {
    let documented = documented("reliability-and-security.md", "link-noise");
    assert_eq!(documented[0], HEADER, "the documented table's columns");
    let names: Vec<&str> = lines().iter().map(|(name, ..)| *name).collect();
    assert_eq!(labels(&documented), names, "the documented table's lines");

    assert!(
        SHORT.iter().all(|short| names.contains(short)),
        "every line the processes take is a line"
    );

    let (plans, all) = plans_per_line();
    let processes = [
        idle(Cell::start_on_serial(3600)),
        idle(Cell::start_for(3600)),
    ];
    println!("| {} |", HEADER.join(" | "));
    println!("|{}", "---|".repeat(HEADER.len()));
    for (index, (name, noise, cut)) in lines().into_iter().enumerate() {
        let seed = index as u64 + 1;
        let appliance = Appliance::new(LinkKey::from_hex(KEY_HEX).unwrap());
        let mut row = vec![Some(run(&appliance, noise, cut, plans, seed))];
        for cell in &processes {
            let runs = all || SHORT.contains(&name);
            row.push(runs.then(|| run(cell, noise, cut, plans, seed)));
        }
        let cells: Vec<String> = row.iter_mut().map(|f| table_cell(f.as_mut())).collect();
        let wrong: usize = row.iter().flatten().map(|f| f.accepted_wrong).sum();
        println!("| {name} | {plans} | {} | **{wrong}** |", cells.join(" | "));
        for (endpoint, f) in ENDPOINTS.iter().zip(&row) {
            let Some(f) = f else { continue };
            assert_eq!(
                f.accepted_wrong, 0,
                "{name}, {endpoint}: a plan was accepted different from the plan sent"
            );
            assert_eq!(
                f.transferred, f.plans,
                "{name}, {endpoint}: every plan arrives"
            );
            // A clean line damages nothing; at 1e-4 per bit and more, a plan's 100 kbit cannot
            // cross untouched (fewer events are left to chance: the processes' byte streams
            // depend on timing).
            if name == "clean" || noise.bit_error_rate >= 1e-4 {
                assert_eq!(
                    f.damaged > 0,
                    name != "clean",
                    "{name}, {endpoint}: {} damage events",
                    f.damaged
                );
            }
        }
    }
}
