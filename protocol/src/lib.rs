//! Every wire format Kerf speaks, shared by the host, the appliance and the simulators.
//!
//! - [`link`]: the kerf link between the planning host and the cutting appliance (serial or TCP):
//!   postcard messages in COBS frames with a CRC-32, compact toolpath chunks, HMAC-authenticated
//!   state-changing commands.
//! - [`fri`]: KUKA's Fast Robot Interface datagrams (1.x and 2.x framings) between the appliance and
//!   the LBR iiwa controller.
//!
//! `#![no_std]` and allocation-free: every buffer is bounded and every decoder refuses what exceeds
//! its bound. The `use-std` feature adds `std::error::Error` impls and two files the link's ends
//! share: the link key's (`link::key_file`) and the plan's (`link::plan_file`).
#![cfg_attr(not(feature = "use-std"), no_std)]
#![warn(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

pub mod fri;
pub mod link;
