//! From the fitted contour to the cutting toolpath on the implant.
//!
//! - [`projection`]: closest points on the implant's top surface (exact, on the triangles);
//! - [`path`]: bevelled, cutter-compensated passes with lead-in and lead-out, checked for
//!   self-intersection;
//! - [`wall_clearance`]: how far each flank must lean out to clear the scanned wall below it;
//! - [`lean_limit`]: how far each tool axis may lean out before its cutter meets the kept part.

pub mod lean_limit;
pub mod path;
pub mod projection;
pub mod recut;
pub mod wall_clearance;
