//! The robot cell's side of FRI: an LBR iiwa 7 R800 behind a Sunrise controller.
//!
//! - [`kinematics`]: the arm's own forward kinematics (product of exponentials);
//! - [`controller`]: the FRI session, quality, limit checks and safety stops;
//! - [`udp`]: the controller on a UDP socket in real time, with fault injection and a log.

pub mod controller;
pub mod kinematics;
pub mod udp;
