//! `kerf-appliance`: the cutting cart's firmware process.
//!
//! `kerf-appliance run --config appliance.toml` serves the kerf link, relays motion to the robot
//! over FRI and drives the cart's I/O, with the safety core in charge of everything
//! (`kerf_appliance::process`); it boots latched and moves nothing until the host resets it with
//! healthy interlocks and then loads, arms and starts a validated plan.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;

use clap::{Parser, Subcommand};
use kerf_appliance::config::Config;
use kerf_appliance::process::Appliance;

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
