//! From the fitted contour to the cutting toolpath on the implant.
//!
//! - [`projection`]: closest points on the implant's top surface (exact, on the triangles);
//! - [`path`]: bevelled, cutter-compensated passes with lead-in and lead-out, checked for
//!   self-intersection.

pub mod path;
pub mod projection;
