//! The `kerf-sim` subcommands.

pub mod robot;
pub mod specimen;
