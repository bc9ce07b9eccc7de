//! Per-vertex mean curvature `H = (k1 + k2) / 2` in 1/mm, positive where the surface is convex with
//! respect to its face orientation: a sphere with outward normals has `H = +1/R`, and the inner
//! table of a skull (normals into the cavity) is negative.
//!
//! - [`cotangent`]: the discrete Laplace-Beltrami operator with cotangent weights and mixed Voronoi
//!   areas (Meyer, Desbrun, Schröder, Barr 2003): one ring, exact on regular meshes, noisy on
//!   irregular ones.
//! - [`quadric`]: a height-function quadric fitted over a metric radius around each vertex (jet
//!   fitting, Cazals and Pouget 2003): larger support, accurate on irregular and noisy meshes. The
//!   default.

pub mod cotangent;
pub mod quadric;
