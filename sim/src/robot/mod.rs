//! The robot cell's side of FRI: an LBR iiwa 7 R800 behind a Sunrise controller.
//!
//! - [`kinematics`]: the arm's own forward kinematics (product of exponentials);
//! - [`controller`]: the FRI session, quality, limit checks and safety stops.

pub mod controller;
pub mod kinematics;
