//! `kerf-sim`: simulators of everything outside the two Kerf programs.
//!
//! This build carries the wire formats only; the specimen, scanner, robot, cart and cut simulators
//! are not in it yet.

use clap::{Parser, Subcommand};

/// Kerf simulators.
#[derive(Parser)]
#[command(name = "kerf-sim", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print the kerf-link protocol this build speaks (version and schema hash).
    Protocol,
}

fn main() {
    match Cli::parse().command {
        Command::Protocol => println!("{}", kerf_protocol::link::ProtocolInfo),
    }
}
