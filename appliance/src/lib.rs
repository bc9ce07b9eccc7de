//! The Kerf appliance: the cutting cart's firmware.
//!
//! The [`core`] is `no_std` and allocation-free: a state machine driven by time and inputs only
//! (`Appliance::poll(now, inputs) -> outputs`, `Appliance::handle(frame)`), so the same code runs on
//! a microcontroller (`thumbv7em-none-eabihf`), in a unit test with a simulated clock, and in the
//! `kerf-appliance` process, which adds the serial/TCP link server, the FRI client socket, the cart
//! I/O and spindle drivers, configuration and the event log.
#![no_std]
#![warn(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

#[cfg(feature = "std")]
pub mod auth_counter;
#[cfg(feature = "std")]
pub mod cart_io;
#[cfg(feature = "std")]
pub mod config;
pub mod core;
#[cfg(feature = "std")]
pub mod event_log;
#[cfg(feature = "std")]
pub mod fri_client;
#[cfg(feature = "std")]
pub mod link;
#[cfg(feature = "std")]
pub mod link_service;
#[cfg(feature = "std")]
pub mod process;
#[cfg(feature = "std")]
pub mod realtime;
