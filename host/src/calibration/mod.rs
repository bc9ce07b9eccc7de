//! Calibration of the tool and localization of the implant in the robot base frame.
//!
//! - [`pivot`]: the tool centre point from ten or more flange poses pivoting about one point;
//! - [`sphere_fit`]: a sphere's centre and radius from points on it (fiducials seen in a scan);
//! - [`fiducials`]: the implant's pose from fiducial spheres touched with the calibrated tool.

pub mod fiducials;
pub mod pivot;
pub mod sphere_fit;
