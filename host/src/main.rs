//! `kerf`: the planning host's command line.

mod cmd;

use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

/// Kerf resizes an oversized cranial implant to fit the skull defect: scan, plan, cut.
#[derive(Parser)]
#[command(name = "kerf", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print the kerf-link protocol this build speaks (version and schema hash).
    Protocol,
    /// Register the intraoperative scan to the CT model (landmarks, outer table, robust ICP).
    Register(cmd::register::RegisterArgs),
    /// Create a new pre-shared link key file (mode 0600; never overwrites).
    Keygen {
        /// Where to write the key.
        #[arg(long)]
        out: PathBuf,
    },
}

fn main() -> ExitCode {
    match Cli::parse().command {
        Command::Register(args) => match cmd::register::run(args) {
            Ok(()) => ExitCode::SUCCESS,
            Err(f) => f.report(),
        },
        Command::Protocol => {
            println!("{}", kerf_protocol::link::ProtocolInfo);
            ExitCode::SUCCESS
        }
        Command::Keygen { out } => match kerf_host::link_key::generate_key_file(&out) {
            Ok(()) => {
                println!(
                    "wrote a new link key to {}; copy it to the appliance's key file",
                    out.display()
                );
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("error: cannot create key file {}: {e}", out.display());
                ExitCode::FAILURE
            }
        },
    }
}
