//! Simulators of everything outside the two Kerf programs, with their own geometry: they share
//! nothing with the code they check but the wire formats in `kerf-protocol`.
//!
//! - [`phantom`]: parametric skull phantoms with a crease-edged defect and exact scans of them;
//! - [`scanner`]: the handheld scanner on any mesh (viewpoints, occlusion, noise, outliers, holes);
//! - [`initial_pose`]: the error a landmark-based initial pose leaves;
//! - [`error_model`]: the cell's error models (repeatability, TCP, touches, scanner noise);
//! - [`specimen`]: a whole planning case (CT, defect scan, implant, start pose);
//! - [`fixture`]: the implant's true pose on the cell's fixture and its fiducial touches;
//! - [`real_case`]: the same from a real CT's voxel masks (SkullFix), with its true edges;
//! - [`robot`]: the robot controller (its own iiwa kinematics, FRI over UDP, fault injection);
//! - [`plans`]: reference toolpaths for the cell, in the base frame;
//! - [`cut`]: what the swept cutter leaves of the implant at its top and bottom faces;
//! - [`gap`]: the gap between the cut implant and the defect edge;
//! - [`contour_error`]: how far a planned contour lies from the true rim, across the edge too;
//! - [`stray_cut`]: cutter positions that reach into the kept implant away from the planned path;
//! - [`seat`]: the cut implant pressed into the defective skull along the insertion direction;
//! - [`files`]: the PLY, JSON and CSV files the simulators write;
//! - [`cart`]: the cart's I/O and spindle drive over Modbus TCP;
//! - [`line`](mod@line): the host's link line and the damage it does (bit errors, drops, bursts, a cut).
//! - [`volume`]: CT volumes (NRRD) and their surfaces on the native voxel grid;
//! - [`stats`]: order statistics of measured figures.

pub mod cart;
pub mod contour_error;
pub mod cut;
pub mod error_model;
pub mod files;
pub mod fixture;
pub mod gap;
pub mod initial_pose;
pub mod line;
pub mod phantom;
pub mod plans;
mod principal_axes;
pub mod real_case;
pub mod robot;
pub mod scanner;
pub mod seat;
pub mod specimen;
pub mod stats;
pub mod stray_cut;
#[cfg(test)]
mod test_shapes;
pub mod volume;
