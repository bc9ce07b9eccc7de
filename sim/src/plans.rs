//! Reference toolpaths for the cell, written straight in the robot base frame (no planner): what
//! the appliance's tests, benches and the FRI loop cut. The reference cutter is 1 mm in radius at
//! 30,000 rpm.

use kerf_protocol::link::message::{
    CoordinateFrame, LengthUnit, PlanParameters, REFERENCE_TOOL_TIP_MM, SafePlane, ToolSpec,
};
use kerf_protocol::link::toolpath::{PointFlags, QuantizedPoint, ToolpathPoint};
use nalgebra::{Point3, Vector3};

/// Where the implant fixture holds the implant in the reference cell, Base frame, mm (the
/// appliance's, over which its ready posture holds the cutter).
pub use kerf_appliance::core::limits::FIXTURE_MM;

/// Height of the reference cell's safe plane above the fixture, mm: the reference implant's top
/// lies less than 15 mm above it.
pub const SAFE_HEIGHT_MM: f64 = 20.0;

/// The reference cell's tool: identifier 1, its tip at [`REFERENCE_TOOL_TIP_MM`] (the
/// appliance's default limits).
pub const REFERENCE_TOOL: ToolSpec = ToolSpec {
    id: 1,
    tip_mm: [
        REFERENCE_TOOL_TIP_MM[0] as f32,
        REFERENCE_TOOL_TIP_MM[1] as f32,
        REFERENCE_TOOL_TIP_MM[2] as f32,
    ],
};

/// The reference cut's parameters at `feed_mm_s`.
pub fn parameters(feed_mm_s: f32) -> PlanParameters {
    PlanParameters {
        frame: CoordinateFrame::Base,
        unit: LengthUnit::Millimetre,
        cutter_radius_mm: 1.0,
        cut_depth_mm: 3.0,
        passes: 1,
        bevel_deg: 20.0,
        feed_mm_s,
        spindle_rpm: 30_000,
        safe_plane: SafePlane {
            normal: [0.0, 0.0, 1.0],
            height_mm: (FIXTURE_MM[2] + SAFE_HEIGHT_MM) as f32,
        },
        tool: REFERENCE_TOOL,
    }
}

/// `points` points of a circle of `radius_mm` about the fixture at 0.2 mm spacing, stepping down
/// `descent_mm` per turn, the tool axis tilted 20° outward from +z, every point cutting; with
/// `points = None` one closed turn.
pub fn circle(radius_mm: f64, descent_mm: f64, points: Option<usize>) -> Vec<QuantizedPoint> {
    let per_turn = (std::f64::consts::TAU * radius_mm / 0.2).round() as usize;
    let count = points.unwrap_or(per_turn + 1);
    (0..count)
        .map(|i| {
            let turns = i as f64 / per_turn as f64;
            let a = std::f64::consts::TAU * turns;
            let radial = Vector3::new(a.cos(), a.sin(), 0.0);
            let bevel = 20f64.to_radians();
            let axis = (bevel.cos() * Vector3::z() + bevel.sin() * radial).normalize();
            let p =
                Point3::from(FIXTURE_MM) + radius_mm * radial - Vector3::z() * descent_mm * turns;
            ToolpathPoint {
                position_mm: p.coords.into(),
                axis: axis.into(),
                flags: PointFlags::CUTTING
                    | if i == 0 {
                        PointFlags::PASS_START
                    } else {
                        PointFlags::empty()
                    },
            }
            .quantize()
            .unwrap_or_default()
        })
        .collect()
}
