//! The `kerf-sim` subcommands.

pub mod cart;
pub mod cut;
pub mod gap;
pub mod robot;
pub mod seat;
pub mod specimen;
pub mod study;
