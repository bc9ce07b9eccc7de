//! The `kerf` subcommands: each parses nothing itself (clap did), calls the library, prints.

pub mod calibrate;
pub mod demo;
pub mod evaluate;
pub mod link;
pub mod plan;
pub mod register;

use std::process::ExitCode;

/// How a command failed, and the exit code that says so.
pub enum Failure {
    /// Bad input: a file that cannot be read or makes no sense (exit 1).
    Input(String),
    /// The computation refused to give a result (exit 3): e.g. a registration that did not
    /// converge, or the appliance refused a plan or a command.
    Refused(String),
    /// The kerf link failed: it could not be opened, dropped, or went unanswered (exit 4).
    Link(String),
}

impl Failure {
    /// Prints the message and returns the exit code.
    pub fn report(self) -> ExitCode {
        match self {
            Failure::Input(m) => {
                eprintln!("error: {m}");
                ExitCode::from(1)
            }
            Failure::Refused(m) => {
                eprintln!("refused: {m}");
                ExitCode::from(3)
            }
            Failure::Link(m) => {
                eprintln!("link: {m}");
                ExitCode::from(4)
            }
        }
    }
}
