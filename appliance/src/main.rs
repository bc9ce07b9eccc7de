//! `kerf-appliance`: the cutting cart's firmware process.
//!
//! `kerf-appliance run --config appliance.toml` serves the kerf link, relays motion to the robot
//! over FRI and drives the cart's I/O, with the safety core in charge of everything
//! (`kerf_appliance::process`); it boots latched and moves nothing until the host resets it with
//! healthy interlocks and then loads, arms and starts a validated plan. `kerf-appliance check-plan
//! --plan DIR` validates a plan file as the appliance would before loading it, and energizes
//! nothing.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;

use clap::{Parser, Subcommand};
use kerf_appliance::config::Config;
use kerf_appliance::core::limits::Limits;
use kerf_appliance::core::rehearsal::{Checked, check};
use kerf_appliance::process::Appliance;
use kerf_protocol::link::plan_file::PlanFile;

/// Kerf cutting appliance.
#[derive(Parser)]
#[command(name = "kerf-appliance", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print the kerf-link protocol this build speaks (version and schema hash).
    Protocol,
    /// Run the appliance: the kerf link, the FRI client, the cart I/O and the event log.
    Run {
        /// The configuration file (TOML; see `kerf_appliance::config`).
        #[arg(long)]
        config: PathBuf,
    },
    /// Read and check a configuration file, print the limits it gives, and exit.
    CheckConfig {
        /// The configuration file.
        #[arg(long)]
        config: PathBuf,
    },
    /// Validate a plan file as the appliance would before loading it (every check, the inverse
    /// kinematics along the whole path), print the verdict and exit: non-zero when refused.
    /// Nothing is connected or energized.
    CheckPlan {
        /// The plan (`plan.json` or the folder `kerf plan` wrote).
        #[arg(long)]
        plan: PathBuf,
        /// The configuration whose limits apply; without it, the reference cell's.
        #[arg(long)]
        config: Option<PathBuf>,
    },
}

/// `check-plan`: the plan at `plan` validated with `config`'s limits (the reference cell's
/// without one), then its motion rehearsed with a robot where commanded; what it needs of the
/// machine, or why it is refused or where its motion would stop.
fn check_plan(plan: &std::path::Path, config: Option<&std::path::Path>) -> Result<(), String> {
    let limits = match config {
        Some(path) => Config::read(path)?.limits()?,
        None => Limits::default(),
    };
    let (parameters, points) = PlanFile::read(plan)?.to_wire()?;
    match check(&parameters, &points, &limits) {
        Ok(Checked { summary: s, motion }) => {
            println!(
                "the plan validates: {} points, {:.1} mm, {:.1} s at its feed; joints at most {:.0} % of their velocity limits, at least {:.1}° from their position limits",
                s.points,
                s.length_mm,
                s.duration_s,
                100.0 * s.peak_joint_speed,
                s.joint_margin_deg
            );
            motion.map_err(|stop| {
                format!(
                    "but its motion, rehearsed from the ready posture with a robot where commanded, finds no joints within their limits {stop}: the appliance would stop there with InternalLimit"
                )
            })?;
            println!(
                "its motion, rehearsed from the ready posture with a robot where commanded, follows it to the end: the approach, every stretch and transfer, the retract"
            );
            Ok(())
        }
        Err(r) => Err(format!(
            "the plan is refused: {} {} ({}){}",
            r.code.number(),
            r.code.name(),
            r.code.description(),
            r.point_index
                .map_or(String::new(), |i| format!(" at point {i}"))
        )),
    }
}

fn main() -> ExitCode {
    let outcome = match Cli::parse().command {
        Command::Protocol => {
            println!("{}", kerf_protocol::link::ProtocolInfo);
            Ok(())
        }
        Command::CheckConfig { config } => Config::read(&config)
            .and_then(|c| c.limits())
            .map(|limits| println!("{limits:#?}")),
        Command::CheckPlan { plan, config } => check_plan(&plan, config.as_deref()),
        Command::Run { config } => {
            Config::read(&config)
                .and_then(Appliance::start)
                .and_then(|appliance| {
                    if let Some(address) = appliance.link_address() {
                        println!("kerf link on tcp://{address}");
                    }
                    for name in appliance.link_names() {
                        eprintln!("kerf-appliance: serving the kerf link on {name}");
                    }
                    appliance.run(&AtomicBool::new(false))
                })
        }
    };
    match outcome {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("kerf-appliance: {e}");
            ExitCode::from(1)
        }
    }
}
