//! `kerf send`, `kerf run` and `kerf status`: the appliance over the kerf link.

use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, channel};
use std::time::{Duration, Instant};

use kerf_host::appliance_limits::check_fits;
use kerf_host::link_client::{Client, LinkError};
use kerf_host::operate::{
    OperateError, Operator, Outcome, Seen, cut, describe, identity, open_interlocks,
};
use kerf_protocol::link::LinkKey;
use kerf_protocol::link::codes::ErrorCode;
use kerf_protocol::link::key_file::load_key_file;
use kerf_protocol::link::message::{ApplianceState, HostMessage};
use kerf_protocol::link::plan_file::PlanFile;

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
                "needs": verdict.needs,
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
                if let Some(n) = verdict.needs {
                    eprintln!(
                        "  the cut: {:.0} mm of path, about {:.0} s at its feed; joints at most {:.0} % of their speed limits, at least {:.1}° from their position limits",
                        n.length_mm,
                        n.duration_s,
                        100.0 * n.peak_joint_speed,
                        n.joint_margin_deg
                    );
                }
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

/// How an operation's failure ends the command: a latch whose cause stays is a refusal
/// (exit 3), a link failure as [`failed`] says.
pub fn stopped(e: OperateError) -> Failure {
    match e {
        OperateError::Link(e) => failed(e),
        OperateError::StaysLatched(why) => Failure::Refused(why),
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
    let (outcome, last) = cut(&mut client, plan_id, Some(&keys), &mut |seen| match seen {
        Seen::Status(s) => eprint!("\r{:<100}", describe(s)),
        Seen::Refused(e) => eprintln!("\n{e}"),
    })
    .map_err(stopped)?;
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
