//! Calibration of the tool and localization of the implant in the robot base frame.
//!
//! - [`pivot`]: the tool centre point from ten or more flange poses pivoting about one point;
//! - [`fiducials`]: the implant's pose from fiducial spheres touched with the calibrated tool.

pub mod fiducials;
pub mod pivot;
