//! The limits the core enforces. The process fills them from its TOML configuration; tests and the
//! simulator use [`Limits::default`], which describes the reference cell: an LBR iiwa 7 R800 on the
//! cart, the implant fixture 620 mm in front of its base ([`FIXTURE_MM`]), a 2 mm burr whose
//! flutes reach 15 mm, on a 30,000 rpm spindle mounted at 60° to the flange's axis
//! ([`REFERENCE_TOOL_TIP_MM`], [`REFERENCE_TOOL_AXIS`]).
//!
//! Why the angle: a real skull's flanks lean 35 to 58° from the vertical all round the outline.
//! With the tool along the flange's axis, the wrist (276 mm up the tool axis from the tip)
//! circles 230 mm about the fixture as the axis leans round: leaning back toward the robot the
//! elbow folds past its limit, leaning away the wrist bends past its own. Mounted at an angle,
//! the tool's roll about its axis (joint 7) moves the wrist, and the arm keeps clear of both.

use kerf_protocol::link::message::ToolSpec;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use super::kinematics::{Arm, Joints};

/// Where the reference cell's fixture holds the implant, Base frame, mm: the ready posture holds
/// the cutter tip 50 mm above it with the tool axis vertical.
pub const FIXTURE_MM: [f64; 3] = [620.0, 0.0, 150.0];

pub use kerf_protocol::link::message::{REFERENCE_CUTTER_REACH_MM, REFERENCE_TOOL_TIP_MM};

/// The reference cell's ready posture, degrees: [`super::ready_posture::ready_posture`] for the
/// reference tool over [`FIXTURE_MM`] (a unit test recomputes it).
const REFERENCE_READY_DEG: Joints = [-46.65, 67.96, 68.3, -71.39, 0.41, 71.69, -93.34];

/// The reference tool's cutter direction in the flange frame, from the spindle to the tip: 60°
/// from the flange's axis toward its x.
pub const REFERENCE_TOOL_AXIS: [f64; 3] = [0.866_025_403_784_438_6, 0.0, 0.5];

/// The flange -> TCP transform of a tool whose tip is at `tip_mm` in the flange frame and whose
/// cutter points along `axis` (from the spindle toward the tip); its roll about that axis is
/// immaterial. `None` unless the axis has a length.
pub fn mount(tip_mm: [f64; 3], axis: [f64; 3]) -> Option<Isometry3<f64>> {
    let axis = Vector3::from(axis).try_normalize(1e-9)?;
    let rotation = UnitQuaternion::rotation_between(&Vector3::z(), &axis).unwrap_or_else(|| {
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), core::f64::consts::PI)
    });
    Some(Isometry3::from_parts(
        Translation3::from(Vector3::from(tip_mm)),
        rotation,
    ))
}

/// Everything the core checks against.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Work envelope in the Base frame: minimum corner, mm.
    pub envelope_min_mm: [f64; 3],
    /// Work envelope in the Base frame: maximum corner, mm.
    pub envelope_max_mm: [f64; 3],
    /// Longest allowed step between consecutive points, mm.
    pub max_segment_mm: f64,
    /// Shortest allowed step (coincident points are a planning error), mm.
    pub min_segment_mm: f64,
    /// Largest tool-axis tilt from the Base +z axis, degrees.
    pub max_tilt_deg: f64,
    /// Largest total cut depth, mm.
    pub max_depth_mm: f64,
    /// Largest number of depth passes.
    pub max_passes: u8,
    /// Allowed feed while cutting, mm/s (range).
    pub feed_mm_s: [f64; 2],
    /// Allowed spindle speed, rpm (range).
    pub spindle_rpm: [u32; 2],
    /// Radius of the mounted cutter, mm.
    pub cutter_radius_mm: f64,
    /// Largest difference between the plan's cutter radius and the mounted one, mm.
    pub cutter_radius_tolerance_mm: f64,
    /// The spindle is at speed within this fraction of the commanded speed.
    pub spindle_tolerance: f64,
    /// Longest time the spindle may take to reach speed, ms.
    pub spindle_ramp_timeout_ms: u32,
    /// Longest time the spindle may take to stop, ms.
    pub spindown_timeout_ms: u32,
    /// Margin kept from every joint position limit, degrees.
    pub joint_margin_deg: f64,
    /// Fraction of the joint velocity limits the path may use.
    pub joint_velocity_scale: f64,
    /// Path acceleration and deceleration, mm/s².
    pub path_accel_mm_s2: f64,
    /// Fastest the tool axis turns along the path, degrees/s: where it would turn faster at the
    /// feed, the motion slows (`motion::segment_length`), and the validation times it so.
    pub max_turn_deg_s: f64,
    /// Feed of non-cutting moves (approach, retract), mm/s.
    pub rapid_feed_mm_s: f64,
    /// Retract distance along the tool axis on hold, abort and end, mm.
    pub retract_mm: f64,
    /// Height above the first cutting point at which the approach starts, along the tool axis, mm.
    pub approach_mm: f64,
    /// The process's nominal cycle, ms: how long the loop waits for a monitoring message and how
    /// often it exchanges the cart's I/O. The motion's step is not this: it is the controller's
    /// `sendPeriod x receiveMultiplier`, as the controller reports them.
    pub cycle_ms: u32,
    /// Range of the controller's commanded step (`sendPeriod x receiveMultiplier`) the cell
    /// accepts, ms: arm and resume are refused outside it, and a change while armed latches.
    pub command_step_ms: [u32; 2],
    /// Largest deviation of a measured joint from its command, degrees.
    pub following_error_deg: f64,
    /// Host heartbeat timeout, ms.
    pub host_heartbeat_timeout_ms: u32,
    /// Cart I/O and spindle drive link timeout, ms.
    pub io_timeout_ms: u32,
    /// FRI monitoring message timeout, ms.
    pub robot_timeout_ms: u32,
    /// Plan points validated per control cycle (each runs the inverse kinematics once): bounds the
    /// cycle's compute while a committed plan is validated.
    pub validation_points_per_cycle: u32,
    /// Flange -> TCP: the cutter tip in the flange frame, its z axis along the cutter (from the
    /// spindle toward the tip).
    pub flange_to_tcp: Isometry3<f64>,
    /// The posture the arm works around, radians: the first inverse of a plan starts from it and
    /// every inverse is pulled toward it ([`super::ready_posture`]).
    pub ready: Joints,
    /// The mounted tool's identifier: a plan names the tool it was made for.
    pub tool_id: u32,
    /// How far a plan's tool tip may lie from `flange_to_tcp`'s, mm: the pivot calibration's
    /// repeatability with room to spare, well below a tool of another length.
    pub tool_tip_tolerance_mm: f64,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            envelope_min_mm: [350.0, -200.0, 0.0],
            envelope_max_mm: [750.0, 200.0, 400.0],
            max_segment_mm: 1.0,
            min_segment_mm: 0.0005,
            max_tilt_deg: 60.0,
            max_depth_mm: REFERENCE_CUTTER_REACH_MM,
            max_passes: 8,
            feed_mm_s: [0.5, 10.0],
            spindle_rpm: [5_000, 40_000],
            cutter_radius_mm: 1.0,
            cutter_radius_tolerance_mm: 0.01,
            spindle_tolerance: 0.05,
            spindle_ramp_timeout_ms: 3_000,
            spindown_timeout_ms: 5_000,
            joint_margin_deg: 5.0,
            joint_velocity_scale: 0.5,
            path_accel_mm_s2: 50.0,
            max_turn_deg_s: 30.0,
            rapid_feed_mm_s: 20.0,
            retract_mm: 15.0,
            approach_mm: 10.0,
            cycle_ms: 5,
            command_step_ms: [1, 10],
            following_error_deg: 1.0,
            host_heartbeat_timeout_ms: 1_000,
            io_timeout_ms: 100,
            robot_timeout_ms: 50,
            validation_points_per_cycle: 256,
            // A constant tip and a unit axis: always a mount.
            flange_to_tcp: mount(REFERENCE_TOOL_TIP_MM, REFERENCE_TOOL_AXIS)
                .unwrap_or_else(Isometry3::identity),
            ready: REFERENCE_READY_DEG.map(f64::to_radians),
            tool_id: 1,
            tool_tip_tolerance_mm: 0.5,
        }
    }
}

impl Limits {
    /// The arm with the mounted tool, working around the ready posture.
    pub fn arm(&self) -> Arm {
        Arm::new(self.flange_to_tcp, self.ready)
    }

    /// The path length a radian of the tool axis's turn counts for at `feed` (mm/s): the feed
    /// over [`Limits::max_turn_deg_s`].
    pub fn turn_mm_per_rad(&self, feed: f64) -> f64 {
        feed / self.max_turn_deg_s.to_radians()
    }

    /// The same for the straight moves (approach, transfer, retract), at the rapid feed.
    pub fn rapid_turn_mm_per_rad(&self) -> f64 {
        self.turn_mm_per_rad(self.rapid_feed_mm_s)
    }

    /// The mounted tool as a plan names it.
    pub fn tool(&self) -> ToolSpec {
        let t = self.flange_to_tcp.translation.vector;
        ToolSpec {
            id: self.tool_id,
            tip_mm: [t.x as f32, t.y as f32, t.z as f32],
        }
    }
}
