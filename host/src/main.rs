//! `kerf`: the planning host's command line.

mod cmd;

use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

use cmd::Failure;

/// Kerf resizes an oversized cranial implant to fit the skull defect: scan, plan, cut.
#[derive(Parser)]
#[command(name = "kerf", version = concat!(env!("CARGO_PKG_VERSION"), " (build ", env!("KERF_BUILD"), ")"), about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Register the intraoperative scan to the CT model (landmarks, outer table, robust ICP).
    Register(cmd::register::RegisterArgs),
    /// Plan the cut: registration, defect contour, curve, toolpath, predicted gap, report files.
    Plan(Box<cmd::plan::PlanArgs>),
    /// Calibrate the tool.
    #[command(subcommand)]
    Calibrate(Calibrate),
    /// Locate the implant in the robot base from fiducial touches.
    Localize(cmd::calibrate::LocalizeArgs),
    /// Score a cut implant's measured edge against the defect contour the plan extracted.
    Evaluate(cmd::evaluate::EvaluateArgs),
    /// Send a plan to the appliance over the kerf link; it validates it as a whole.
    Send(cmd::link::SendArgs),
    /// Arm and start the loaded plan after confirmation and follow the cut.
    Run(cmd::link::RunArgs),
    /// One look at the appliance.
    Status(cmd::link::StatusArgs),
    /// Clear the appliance's latched fault (signed, after confirmation; refused while its cause
    /// is present).
    Reset(cmd::link::ResetArgs),
    /// Plan and cut a phantom end to end with the simulated cell (no arguments needed).
    Demo(cmd::demo::DemoArgs),
    /// Show a plan or demo folder's review page (report.html): its path, opened where there is a
    /// desktop.
    Review(cmd::review::ReviewArgs),
    /// Print the kerf-link protocol this build speaks (version and schema hash).
    Protocol,
    /// Create a new pre-shared link key file (mode 0600; never overwrites).
    Keygen {
        /// Where to write the key.
        #[arg(long)]
        out: PathBuf,
    },
}

#[derive(Subcommand)]
enum Calibrate {
    /// The tool tip from ten or more flange poses pivoting in one divot.
    Tcp(cmd::calibrate::TcpArgs),
}

fn main() -> ExitCode {
    let outcome = match Cli::parse().command {
        Command::Register(args) => cmd::register::run(args),
        Command::Plan(args) => cmd::plan::run(*args),
        Command::Calibrate(Calibrate::Tcp(args)) => cmd::calibrate::run_tcp(args),
        Command::Localize(args) => cmd::calibrate::run_localize(args),
        Command::Evaluate(args) => cmd::evaluate::run(args),
        Command::Send(args) => cmd::link::run_send(args),
        Command::Run(args) => cmd::link::run_cut(args),
        Command::Status(args) => cmd::link::run_status(args),
        Command::Reset(args) => cmd::link::run_reset(args),
        Command::Demo(args) => cmd::demo::run_demo(args),
        Command::Review(args) => cmd::review::run(args),
        Command::Protocol => {
            println!("{}", kerf_protocol::link::ProtocolInfo);
            Ok(())
        }
        Command::Keygen { out } => kerf_host::link_key::generate_key_file(&out)
            .map(|()| {
                println!(
                    "wrote a new link key to {}; copy it to the appliance's key file",
                    out.display()
                )
            })
            .map_err(|e| Failure::Input(format!("cannot create key file {}: {e}", out.display()))),
    };
    match outcome {
        Ok(()) => ExitCode::SUCCESS,
        Err(f) => f.report(),
    }
}
