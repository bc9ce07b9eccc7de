//! `kerf-appliance`: the cutting cart's firmware process.
//!
//! This build carries the wire formats only; the safety core, link server and FRI relay are not in it
//! yet, so it offers no command that could move anything.

use clap::{Parser, Subcommand};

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
}

fn main() {
    match Cli::parse().command {
        Command::Protocol => println!("{}", kerf_protocol::link::ProtocolInfo),
    }
}
