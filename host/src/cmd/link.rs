//! `kerf send`, `kerf run` and `kerf status`: the appliance over the kerf link.

use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, TryRecvError, channel};
use std::time::{Duration, Instant};

use kerf_host::link_client::{Client, LinkError};
use kerf_host::plan_file::{PlanFile, check_fits};
use kerf_protocol::link::LinkKey;
use kerf_protocol::link::codes::ErrorCode;
use kerf_protocol::link::key_file::load_key_file;
use kerf_protocol::link::message::{ApplianceState, HostMessage, Identity, Interlocks, Status};

use super::Failure;

/// Where the appliance is and the key to sign with.
#[derive(clap::Args, Clone)]
pub struct LinkArgs {
    /// The appliance's kerf link on TCP, `HOST:PORT`.
    #[arg(long, conflicts_with = "serial", required_unless_present = "serial")]
    tcp: Option<String>,
    /// The appliance's kerf link on a serial port.
    #[arg(long)]
    serial: Option<PathBuf>,
    /// Serial baud rate.
    #[arg(long, default_value_t = 115_200)]
    baud: u32,
    /// The pre-shared link key file (`kerf keygen`; mode 0600).
    #[arg(long)]
    key: PathBuf,
}

/// Arguments of `kerf send`.
#[derive(clap::Args)]
pub struct SendArgs {
    /// The plan (`plan.json` or the folder `kerf plan` wrote).
    #[arg(long)]
    plan: PathBuf,
    #[command(flatten)]
    link: LinkArgs,
    /// Validate on the appliance only (nothing is loaded).
    #[arg(long)]
    check: bool,
    /// Print the verdict as JSON.
    #[arg(long)]
    json: bool,
}

/// Arguments of `kerf run`.
#[derive(clap::Args)]
pub struct RunArgs {
    #[command(flatten)]
    link: LinkArgs,
    /// Arm and start without asking (the operator confirmed otherwise).
    #[arg(long)]
    yes: bool,
    /// Print the outcome as JSON when the cut ends.
    #[arg(long)]
    json: bool,
}

/// Arguments of `kerf reset`.
#[derive(clap::Args)]
pub struct ResetArgs {
    #[command(flatten)]
    link: LinkArgs,
    /// Reset without asking (the operator confirmed otherwise).
    #[arg(long)]
    yes: bool,
}

/// Arguments of `kerf status`.
#[derive(clap::Args)]
pub struct StatusArgs {
    #[command(flatten)]
    link: LinkArgs,
    /// Print the status as JSON.
    #[arg(long)]
    json: bool,
}

/// How a link failure ends the command: the appliance's refusals are refusals (exit 3), the rest
/// is the link (exit 4).
pub fn failed(e: LinkError) -> Failure {
    match e {
        LinkError::Refused { .. } | LinkError::Mismatch(_) => Failure::Refused(e.to_string()),
        _ => Failure::Link(e.to_string()),
    }
}

/// This host's identity in the handshake.
pub fn identity() -> Identity {
    Identity {
        model: "kerf".try_into().unwrap_or_default(),
        serial: "host".try_into().unwrap_or_default(),
        version: env!("CARGO_PKG_VERSION").try_into().unwrap_or_default(),
    }
}

/// Opens the link and shakes hands.
fn connect(args: &LinkArgs) -> Result<Client, Failure> {
    let key: LinkKey = load_key_file(&args.key).map_err(|e| Failure::Input(e.to_string()))?;
    let mut client = match (&args.tcp, &args.serial) {
        (Some(address), _) => Client::tcp(address, key),
        (None, Some(path)) => Client::serial(path, args.baud, key),
        (None, None) => return Err(Failure::Input("name --tcp or --serial".into())),
    }
    .map_err(failed)?;
    client.handshake(identity()).map_err(failed)?;
    Ok(client)
}

/// The interlocks open (not healthy) in `interlocks`, by name.
pub fn open_interlocks(interlocks: Interlocks) -> String {
    let names = [
        (Interlocks::ESTOP_CHAIN, "e-stop"),
        (Interlocks::GUARD_CLOSED, "guard"),
        (Interlocks::CLAMPED, "clamp"),
        (Interlocks::TOOL_PRESENT, "tool"),
        (Interlocks::SPINDLE_DRIVE_OK, "spindle drive"),
        (Interlocks::ROBOT_SAFETY_OK, "robot safety"),
        (Interlocks::ROBOT_LINK_OK, "robot link"),
        (Interlocks::ROBOT_QUALITY_OK, "robot link quality"),
        (Interlocks::HOST_HEARTBEAT, "host heartbeat"),
        (Interlocks::IO_LINK, "I/O link"),
    ];
    let open: Vec<&str> = names
        .iter()
        .filter(|(signal, _)| !interlocks.contains(*signal))
        .map(|(_, n)| *n)
        .collect();
    if open.is_empty() {
        "all closed".into()
    } else {
        format!("open: {}", open.join(", "))
    }
}

/// One line about `s`.
pub fn describe(s: &Status) -> String {
    let fault = s
        .active_fault
        .map(|f| format!(", fault {f}"))
        .unwrap_or_default();
    format!(
        "{:?}: point {}/{} of plan {}, spindle {}/{} rpm, interlocks {}{fault}",
        s.state,
        s.progress.point_index,
        s.progress.point_count,
        s.progress.plan_id,
        s.spindle.actual_rpm,
        s.spindle.commanded_rpm,
        open_interlocks(s.interlocks),
    )
}

/// A progress bar for `done` of `total`.
pub fn bar(done: usize, total: usize) -> String {
    let width = 30;
    let filled = (done * width)
        .checked_div(total)
        .unwrap_or(width)
        .min(width);
    format!(
        "[{}{}] {done}/{total}",
        "#".repeat(filled),
        "-".repeat(width - filled)
    )
}

/// Streams the plan in `path` over `client`, with progress and the verdict on standard error (on
/// standard output as JSON with `json`); exits 3 with the reason and point index when the
/// appliance rejects it.
pub fn send_plan(
    client: &mut Client,
    path: &Path,
    check: bool,
    json: bool,
) -> Result<u32, Failure> {
    let plan = PlanFile::read(path).map_err(Failure::Input)?;
    let (parameters, points) = plan.to_wire().map_err(Failure::Input)?;
    if let Some(welcome) = &client.welcome {
        check_fits(&parameters, points.len(), &welcome.capabilities).map_err(Failure::Refused)?;
    }
    let plan_id = (std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(1, |d| d.as_secs()) as u32)
        .max(1);
    let mut shown = Instant::now();
    let mut progress = |done: usize, total: usize| {
        if !json && (shown.elapsed() > Duration::from_millis(100) || done == total) {
            shown = Instant::now();
            eprint!("\rsending plan {plan_id}: {}", bar(done, total));
            if done == total {
                eprintln!();
            }
        }
    };
    let verdict = client
        .send_plan(plan_id, &parameters, &points, check, &mut progress)
        .map_err(failed)?;
    if json {
        println!(
            "{}",
            serde_json::json!({
                "plan_id": plan_id,
                "points": points.len(),
                "check_only": verdict.check_only,
                "accepted": verdict.rejection.is_none(),
                "rejection": verdict.rejection.map(|r| serde_json::json!({
                    "code": r.code.number(),
                    "name": r.code.name(),
                    "point_index": r.point_index,
                })),
            })
        );
    }
    match verdict.rejection {
        None => {
            if !json {
                eprintln!(
                    "plan {plan_id} ({} points) {} by the appliance; digest confirmed",
                    points.len(),
                    if check {
                        "validated"
                    } else {
                        "accepted and loaded"
                    }
                );
            }
            Ok(plan_id)
        }
        Some(r) => Err(Failure::Refused(format!(
            "the appliance rejected plan {plan_id}: {}{}",
            r.code,
            r.point_index
                .map(|i| format!(" at point {i}"))
                .unwrap_or_default()
        ))),
    }
}

/// Runs `kerf send`.
pub fn run_send(args: SendArgs) -> Result<(), Failure> {
    let mut client = connect(&args.link)?;
    send_plan(&mut client, &args.plan, args.check, args.json).map(|_| ())
}

/// Runs `kerf reset`: shows the latched fault and the open interlocks, asks the operator to
/// confirm, and sends one signed reset; the appliance refuses it (`CauseNotCleared`) while the
/// cause is present, and that refusal is this command's (exit 3) with what is still open.
pub fn run_reset(args: ResetArgs) -> Result<(), Failure> {
    let mut client = connect(&args.link)?;
    let s = client.status().map_err(failed)?;
    if !matches!(s.state, ApplianceState::Fault | ApplianceState::EStop) {
        println!("nothing to reset: {}", describe(&s));
        return Ok(());
    }
    let fault = s
        .active_fault
        .map_or("none named".into(), |f| f.to_string());
    eprintln!(
        "latched: {fault}; interlocks {}",
        open_interlocks(s.interlocks)
    );
    if !args.yes {
        eprint!("Type `reset` and Enter to clear the latch (nothing moves or starts): ");
        std::io::stderr().flush().ok();
        let mut answer = String::new();
        std::io::stdin().lock().read_line(&mut answer).ok();
        if answer.trim() != "reset" {
            return Err(Failure::Refused("not confirmed; nothing reset".into()));
        }
    }
    match client.request("the reset", &HostMessage::Reset) {
        Ok(()) => {}
        Err(LinkError::Refused {
            code: ErrorCode::CauseNotCleared,
            ..
        }) => {
            let now = client.status().map_err(failed)?;
            return Err(Failure::Refused(format!(
                "the appliance refused the reset: the cause is still present (interlocks {}); clear it, then reset again",
                open_interlocks(now.interlocks)
            )));
        }
        Err(e) => return Err(failed(e)),
    }
    let after = client.status().map_err(failed)?;
    println!("reset: {}", describe(&after));
    Ok(())
}

/// Runs `kerf status`.
pub fn run_status(args: StatusArgs) -> Result<(), Failure> {
    let mut client = connect(&args.link)?;
    let s = client.status().map_err(failed)?;
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "state": format!("{:?}", s.state),
                "fault": s.active_fault.map(|f| f.name()),
                "interlocks": s.interlocks.bits(),
                "plan_id": s.progress.plan_id,
                "point_index": s.progress.point_index,
                "point_count": s.progress.point_count,
                "spindle_rpm": s.spindle.actual_rpm,
                "tcp_mm": s.tcp.position_mm,
            })
        );
    } else {
        let w = client.welcome.as_ref();
        println!(
            "appliance {} {} ({})",
            w.map_or("?", |w| w.device.model.as_str()),
            w.map_or("?", |w| w.device.version.as_str()),
            w.map_or("?", |w| w.device.serial.as_str())
        );
        println!("{}", describe(&s));
    }
    Ok(())
}

/// What the operator typed during a cut.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Operator {
    /// `h`: hold.
    Hold,
    /// `r`: resume.
    Resume,
    /// `a`: abort.
    Abort,
}

/// The operator's keys from standard input (one per line).
pub fn operator_keys() -> Receiver<Operator> {
    let (tx, rx) = channel();
    std::thread::spawn(move || {
        for line in std::io::stdin().lock().lines().map_while(Result::ok) {
            let key = match line.trim() {
                "h" => Operator::Hold,
                "r" => Operator::Resume,
                "a" => Operator::Abort,
                _ => continue,
            };
            if tx.send(key).is_err() {
                return;
            }
        }
    });
    rx
}

/// How a cut ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// The plan was cut.
    Done,
    /// The operator aborted.
    Aborted,
    /// A fault latched (the state and the status tell which).
    Faulted,
}

/// Resets the appliance (signed) until it is idle; the open interlocks if it will not.
pub fn reset_to_idle(client: &mut Client, within: Duration) -> Result<(), Failure> {
    let t0 = Instant::now();
    loop {
        let s = client.status().map_err(failed)?;
        if !matches!(s.state, ApplianceState::Fault | ApplianceState::EStop) {
            return Ok(());
        }
        client
            .request("the heartbeat", &HostMessage::Heartbeat { host_time_ms: 0 })
            .map_err(failed)?;
        match client.request("the reset", &HostMessage::Reset) {
            Ok(()) => {}
            Err(LinkError::Refused {
                code: ErrorCode::CauseNotCleared,
                ..
            }) if t0.elapsed() < within => {}
            Err(e) => return Err(failed(e)),
        }
        if t0.elapsed() >= within {
            return Err(Failure::Refused(format!(
                "the appliance stays in {:?} ({}): clear the cause, then reset",
                s.state,
                describe(&s)
            )));
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Arms (waiting up to 10 s for the robot controller to command) and starts the loaded plan, and
/// follows the cut to its end, sending heartbeats and the operator's keys, showing each status
/// through `show`.
pub fn cut(
    client: &mut Client,
    plan_id: u32,
    keys: Option<&Receiver<Operator>>,
    show: &mut dyn FnMut(&Status),
) -> Result<(Outcome, Status), Failure> {
    // The robot controller's FRI application may still be starting: arm once it commands.
    let t0 = Instant::now();
    loop {
        match client.request("arm", &HostMessage::Arm { plan_id }) {
            Err(LinkError::Refused {
                code: ErrorCode::RobotNotCommanding,
                ..
            }) if t0.elapsed() < Duration::from_secs(10) => {
                std::thread::sleep(Duration::from_millis(100));
            }
            outcome => break outcome.map_err(failed)?,
        }
    }
    client
        .request("start", &HostMessage::Start { plan_id })
        .map_err(failed)?;
    let t0 = Instant::now();
    let mut aborted = false;
    loop {
        let beat = HostMessage::Heartbeat {
            host_time_ms: t0.elapsed().as_millis() as u64,
        };
        client.request("the heartbeat", &beat).map_err(failed)?;
        let s = client.status().map_err(failed)?;
        show(&s);
        match s.state {
            ApplianceState::Done => return Ok((Outcome::Done, s)),
            ApplianceState::Fault | ApplianceState::EStop => return Ok((Outcome::Faulted, s)),
            ApplianceState::Idle if aborted => return Ok((Outcome::Aborted, s)),
            _ => {}
        }
        let key = keys.map_or(Err(TryRecvError::Empty), |k| k.try_recv());
        let command = match key {
            Ok(Operator::Hold) => Some(("hold", HostMessage::Hold)),
            Ok(Operator::Resume) => Some(("resume", HostMessage::Resume)),
            Ok(Operator::Abort) => {
                aborted = true;
                Some(("abort", HostMessage::Abort))
            }
            Err(_) => None,
        };
        if let Some((what, m)) = command
            && let Err(e) = client.request(what, &m)
        {
            eprintln!("\n{e}");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Runs `kerf run`.
pub fn run_cut(args: RunArgs) -> Result<(), Failure> {
    let mut client = connect(&args.link)?;
    let s = client.status().map_err(failed)?;
    if s.state != ApplianceState::Loaded {
        return Err(Failure::Refused(format!(
            "nothing to run: the appliance is {:?}, not Loaded ({}); send a plan first",
            s.state,
            describe(&s)
        )));
    }
    let plan_id = s.progress.plan_id;
    if !args.yes {
        eprint!(
            "plan {plan_id}: {} points loaded. Type `cut` and Enter to arm and start the spindle: ",
            s.progress.point_count
        );
        std::io::stderr().flush().ok();
        let mut answer = String::new();
        std::io::stdin().lock().read_line(&mut answer).ok();
        if answer.trim() != "cut" {
            return Err(Failure::Refused("not confirmed; nothing armed".into()));
        }
    }
    eprintln!("cutting; keys: h Enter hold, r Enter resume, a Enter abort");
    let keys = operator_keys();
    let (outcome, last) = cut(&mut client, plan_id, Some(&keys), &mut |s| {
        eprint!("\r{:<100}", describe(s));
    })?;
    eprintln!();
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "plan_id": plan_id,
                "outcome": format!("{outcome:?}"),
                "state": format!("{:?}", last.state),
                "fault": last.active_fault.map(|f| f.name()),
                "point_index": last.progress.point_index,
                "point_count": last.progress.point_count,
            })
        );
    }
    match outcome {
        Outcome::Done => {
            if !args.json {
                println!("plan {plan_id} cut: {}", describe(&last));
            }
            Ok(())
        }
        Outcome::Aborted => Err(Failure::Refused(format!("aborted: {}", describe(&last)))),
        Outcome::Faulted => Err(Failure::Refused(format!(
            "the cut stopped on a fault: {}",
            describe(&last)
        ))),
    }
}
