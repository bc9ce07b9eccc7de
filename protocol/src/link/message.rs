//! The kerf-link messages: host -> appliance commands and appliance -> host replies, telemetry and events.
//!
//! Every message is postcard-encoded inside a frame (see [`super::frame`]). Variant order is part of the
//! wire format and of the schema hash: append new variants, never reorder. Variant 0 of both directions
//! is the handshake, so that a peer with another schema can still read the version and hash.

use heapless::{String, Vec};
use postcard::experimental::max_size::MaxSize;
use postcard_schema::Schema;
use serde::{Deserialize, Serialize};

use super::codes::{ErrorCode, FaultCode};

/// Maximum bytes of encoded points in one toolpath chunk.
pub const CHUNK_DATA_MAX: usize = 1024;
/// Maximum length of an identity string (model, serial, firmware, host name).
pub const IDENTITY_LEN: usize = 32;

/// SHA-256 digest of a plan (see [`super::toolpath::PlanDigest`]).
pub type Digest = [u8; 32];

/// The coordinate frames of the system; a toolpath is streamed in [`CoordinateFrame::Base`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Schema, MaxSize)]
pub enum CoordinateFrame {
    /// Handheld scanner.
    Scan,
    /// Preoperative CT model.
    Ct,
    /// Implant model.
    Implant,
    /// Robot base.
    Base,
    /// Robot flange.
    Flange,
    /// Tool centre point.
    Tcp,
}

/// Length unit of a plan; the appliance accepts millimetres only.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Schema, MaxSize)]
pub enum LengthUnit {
    /// Millimetres (the system's unit).
    Millimetre,
    /// Metres (KUKA's unit; refused by the appliance, present so a wrong plan is caught, not misread).
    Metre,
}

/// Who is speaking: a device or host identity.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, Schema, MaxSize)]
pub struct Identity {
    /// Model or program name.
    pub model: String<IDENTITY_LEN>,
    /// Serial number or host name.
    pub serial: String<IDENTITY_LEN>,
    /// Firmware or software version.
    pub version: String<IDENTITY_LEN>,
}

/// Host -> appliance: opens a session.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, Schema, MaxSize)]
pub struct Hello {
    /// [`super::PROTOCOL_VERSION`] of the host.
    pub protocol_version: u16,
    /// [`super::SCHEMA_HASH`] of the host.
    pub schema_hash: [u8; 8],
    /// The host.
    pub host: Identity,
}

/// An axis-aligned box in the Base frame, in mm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Schema, MaxSize)]
pub struct WorkEnvelope {
    /// Minimum corner.
    pub min_mm: [f32; 3],
    /// Maximum corner.
    pub max_mm: [f32; 3],
}

/// What the appliance accepts: the host plans within these limits.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Schema, MaxSize)]
pub struct Capabilities {
    /// Toolpath store capacity in points.
    pub max_points: u32,
    /// Largest frame the appliance accepts, in bytes on the wire.
    pub max_frame_len: u16,
    /// Work envelope in the Base frame.
    pub envelope: WorkEnvelope,
    /// Maximum feed in mm/s.
    pub max_feed_mm_s: f32,
    /// Spindle speed range in rpm.
    pub spindle_rpm: [u32; 2],
    /// Maximum tool-axis tilt from the Base z axis, degrees.
    pub max_tilt_deg: f32,
    /// Maximum total cut depth in mm.
    pub max_depth_mm: f32,
    /// Mounted cutter radius in mm.
    pub cutter_radius_mm: f32,
    /// Maximum distance between consecutive points in mm.
    pub max_segment_mm: f32,
    /// The mounted tool.
    pub tool: ToolSpec,
    /// How far a plan's tool tip may lie from the mounted tool's, mm.
    pub tool_tip_tolerance_mm: f32,
}

/// Appliance -> host: answers [`Hello`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Schema, MaxSize)]
pub struct Welcome {
    /// [`super::PROTOCOL_VERSION`] of the appliance.
    pub protocol_version: u16,
    /// [`super::SCHEMA_HASH`] of the appliance.
    pub schema_hash: [u8; 8],
    /// The appliance.
    pub device: Identity,
    /// Its limits.
    pub capabilities: Capabilities,
    /// Last authentication counter it accepted; the host's next must be greater.
    pub last_auth_counter: u64,
}

/// The cutting parameters of a plan (everything but the points).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Schema, MaxSize)]
pub struct PlanParameters {
    /// Frame of the points (must be Base).
    pub frame: CoordinateFrame,
    /// Unit of the points (must be mm).
    pub unit: LengthUnit,
    /// Cutter radius the path was compensated for, mm.
    pub cutter_radius_mm: f32,
    /// Total cut depth, mm.
    pub cut_depth_mm: f32,
    /// Number of depth passes.
    pub passes: u8,
    /// Bevel angle of the tool axis, degrees.
    pub bevel_deg: f32,
    /// Feed along the path while cutting, mm/s.
    pub feed_mm_s: f32,
    /// Spindle speed, rpm.
    pub spindle_rpm: u32,
    /// The plane every transfer between two places keeps at or above.
    pub safe_plane: SafePlane,
    /// The tool the plan was made for.
    pub tool: ToolSpec,
}

/// The reference cell's cutter tip in the flange frame, mm: a spindle on a bracket 50 mm out
/// along the flange's axis, 120 mm long and leaning 60° from that axis toward the flange's x (the
/// appliance's default limits, `kerf_appliance::core::limits`).
pub const REFERENCE_TOOL_TIP_MM: [f64; 3] = [104.0, 0.0, 110.0];

/// How deep the reference cell's cutter cuts, mm: the length of its flutes (the appliance's
/// default `max_depth_mm`, and the planner's default cutter reach).
pub const REFERENCE_CUTTER_REACH_MM: f64 = 15.0;

/// A tool: its identifier and its tip in the flange frame. The plan names the tool it was made
/// for (the pivot calibration's tip); the appliance refuses a plan for another than its own.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Schema, MaxSize)]
pub struct ToolSpec {
    /// The tool's identifier (its holder's or serial number, as the cell configures it).
    pub id: u32,
    /// The cutter tip in the flange frame, mm.
    pub tip_mm: [f32; 3],
}

impl ToolSpec {
    /// The squared distance between this tool's tip and `other`'s, mm² (NaN when a coordinate
    /// is not finite, so that no tolerance accepts it).
    pub fn tip_offset_sq(&self, other: &ToolSpec) -> f64 {
        (0..3)
            .map(|k| f64::from(self.tip_mm[k]) - f64::from(other.tip_mm[k]))
            .map(|d| d * d)
            .sum()
    }
}

/// The safe plane of a plan, Base frame: the implant and its fixture lie below it. A move that is
/// not cutting leaves along the tool axis up to the plane, crosses at or above it, and comes down
/// along the next tool axis: never a straight chord through a domed implant.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Schema, MaxSize)]
pub struct SafePlane {
    /// Unit normal pointing away from the implant (up).
    pub normal: [f32; 3],
    /// The plane is `normal . x = height_mm`, mm.
    pub height_mm: f32,
}

/// Host -> appliance: announces a plan; chunks follow.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Schema, MaxSize)]
pub struct PlanHeader {
    /// Plan identifier chosen by the host.
    pub plan_id: u32,
    /// Number of points that follow.
    pub point_count: u32,
    /// Cutting parameters.
    pub parameters: PlanParameters,
    /// Digest over parameters and points ([`super::toolpath::PlanDigest`]).
    pub digest: Digest,
}

/// Host -> appliance: a run of consecutive points, coded by [`super::toolpath`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, Schema, MaxSize)]
pub struct ToolpathChunk {
    /// Plan the points belong to.
    pub plan_id: u32,
    /// Index of the first point in the plan.
    pub first_index: u32,
    /// Number of points coded in `data`.
    pub point_count: u16,
    /// Coded points; the first is absolute, so a chunk decodes on its own.
    pub data: Vec<u8, CHUNK_DATA_MAX>,
}

/// Names a plan by id and digest (commit, check).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Schema, MaxSize)]
pub struct PlanRef {
    /// Plan identifier.
    pub plan_id: u32,
    /// Its digest; must match what the appliance received.
    pub digest: Digest,
}

/// Host -> appliance.
///
/// Commands that change what the machine may do next or discard a plan (plan header, commit, arm,
/// start, resume, abort, reset) must carry an authentication tag; see [`HostMessage::requires_auth`].
/// Hold never needs one, and an unsigned abort still stops: the appliance takes it as a hold (the tool
/// retracts, the plan stays loaded). A command that makes the machine safer is never refused for want of
/// a key; one that throws a plan away is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Schema, MaxSize)]
#[allow(clippy::large_enum_variant)] // no allocation anywhere: a chunk travels inline, not boxed
pub enum HostMessage {
    /// Open a session.
    Hello(Hello),
    /// Announce a plan (authenticated: it discards any plan loaded).
    PlanHeader(PlanHeader),
    /// Points of the announced plan.
    Chunk(ToolpathChunk),
    /// Validate the received plan as a whole and load it (authenticated).
    Commit(PlanRef),
    /// Validate the received plan and report, without loading or arming anything.
    Check(PlanRef),
    /// Arm the loaded plan (authenticated).
    Arm {
        /// Plan to arm.
        plan_id: u32,
    },
    /// Start cutting the armed plan (authenticated).
    Start {
        /// Plan to start.
        plan_id: u32,
    },
    /// Retract along the tool axis, then stop the spindle; resumable.
    Hold,
    /// Resume after a hold: spin up, wait for speed, re-approach (authenticated).
    Resume,
    /// Retract and end the cut; the plan is unloaded (authenticated; unsigned, it is taken as a hold).
    Abort,
    /// Clear a latched fault whose cause has cleared (authenticated).
    Reset,
    /// Host is alive; the appliance holds when heartbeats stop.
    Heartbeat {
        /// Host clock, ms.
        host_time_ms: u64,
    },
    /// Ask for one [`Status`] now.
    GetStatus,
}

impl HostMessage {
    /// Whether the receiver must refuse this message without a valid authentication tag.
    pub const fn requires_auth(&self) -> bool {
        matches!(
            self,
            HostMessage::PlanHeader(_)
                | HostMessage::Abort
                | HostMessage::Commit(_)
                | HostMessage::Arm { .. }
                | HostMessage::Start { .. }
                | HostMessage::Resume
                | HostMessage::Reset
        )
    }
}

/// The appliance's states (see the appliance's state machine).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Schema, MaxSize)]
pub enum ApplianceState {
    /// A fault is latched (also the power-on state).
    Fault,
    /// E-stop pressed: latched.
    EStop,
    /// Ready for a plan.
    Idle,
    /// Receiving chunks.
    Receiving,
    /// A validated plan is loaded.
    Loaded,
    /// Armed: interlocks checked, waiting for start.
    Armed,
    /// Spindle ramping to speed.
    SpindleRamp,
    /// Moving to the first cutting point.
    Approach,
    /// Cutting.
    Cutting,
    /// Retracting and stopping the spindle on hold.
    Holding,
    /// Held: spindle stopped, tool retracted.
    Held,
    /// Spinning up and re-approaching after a hold.
    Resuming,
    /// Retracting after the end or an abort.
    Retract,
    /// Plan finished.
    Done,
    /// Validating a committed (or checked) plan, a bounded slice of points per cycle; the verdict
    /// follows as its own message.
    Validating,
}

/// Interlock signals as a bit set ([`bitflags`]); a set bit means the signal is healthy, and
/// `all()` is every signal. On the wire it is its `u16` (a newtype struct in the schema).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, Schema, MaxSize)]
pub struct Interlocks(u16);

bitflags::bitflags! {
    impl Interlocks: u16 {
        /// E-stop chain closed.
        const ESTOP_CHAIN = 1 << 0;
        /// Guard closed.
        const GUARD_CLOSED = 1 << 1;
        /// Implant fixture clamped.
        const CLAMPED = 1 << 2;
        /// Tool present.
        const TOOL_PRESENT = 1 << 3;
        /// Spindle drive healthy.
        const SPINDLE_DRIVE_OK = 1 << 4;
        /// Robot in normal operation, no safety stop.
        const ROBOT_SAFETY_OK = 1 << 5;
        /// Robot FRI monitoring messages fresh (the last within the robot timeout).
        const ROBOT_LINK_OK = 1 << 6;
        /// Host heartbeat fresh.
        const HOST_HEARTBEAT = 1 << 7;
        /// Cart I/O link alive.
        const IO_LINK = 1 << 8;
        /// Robot FRI connection quality, as the controller reports it, GOOD or better.
        const ROBOT_QUALITY_OK = 1 << 9;
    }
}

/// Spindle telemetry.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, Schema, MaxSize)]
pub struct SpindleStatus {
    /// Commanded speed, rpm.
    pub commanded_rpm: u32,
    /// Measured speed, rpm.
    pub actual_rpm: u32,
    /// Within tolerance of the commanded speed.
    pub at_speed: bool,
}

/// Progress through the loaded plan.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, Schema, MaxSize)]
pub struct Progress {
    /// Loaded plan (0 when none).
    pub plan_id: u32,
    /// Index of the point being approached.
    pub point_index: u32,
    /// Points in the plan.
    pub point_count: u32,
}

/// Tool centre point in the Base frame.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, Schema, MaxSize)]
pub struct TcpPose {
    /// Position, mm.
    pub position_mm: [f32; 3],
    /// Unit tool axis (spindle direction, pointing from the cutter tip into the spindle).
    pub axis: [f32; 3],
}

/// Appliance -> host: periodic and on-request telemetry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Schema, MaxSize)]
pub struct Status {
    /// Appliance clock, ms.
    pub time_ms: u64,
    /// State.
    pub state: ApplianceState,
    /// Interlock signals.
    pub interlocks: Interlocks,
    /// Spindle.
    pub spindle: SpindleStatus,
    /// Progress.
    pub progress: Progress,
    /// Measured tool pose.
    pub tcp: TcpPose,
    /// The latched fault, if any.
    pub active_fault: Option<FaultCode>,
}

/// Something that happened on the appliance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Schema, MaxSize)]
pub enum EventKind {
    /// The state changed.
    StateChanged {
        /// Previous state.
        from: ApplianceState,
        /// New state.
        to: ApplianceState,
    },
    /// A fault latched.
    FaultRaised(FaultCode),
    /// A fault was cleared by reset.
    FaultCleared(FaultCode),
    /// A plan was validated and loaded.
    PlanAccepted(PlanRef),
    /// A plan was rejected as a whole.
    PlanRejected {
        /// The plan.
        plan: PlanRef,
        /// Why.
        rejection: Rejection,
    },
    /// The last point of a plan was cut.
    CutComplete {
        /// The plan.
        plan_id: u32,
    },
}

/// Appliance -> host: an event, numbered so that the host sees any it missed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Schema, MaxSize)]
pub struct Event {
    /// Event number, increasing from boot.
    pub number: u32,
    /// Appliance clock, ms.
    pub time_ms: u64,
    /// What happened.
    pub kind: EventKind,
}

/// Why a plan was refused, and where.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Schema, MaxSize)]
pub struct Rejection {
    /// The reason.
    pub code: ErrorCode,
    /// Index of the offending point, when a point is at fault.
    pub point_index: Option<u32>,
}

/// Appliance -> host: the outcome of validating a plan (commit or check).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Schema, MaxSize)]
pub struct PlanVerdict {
    /// The plan.
    pub plan: PlanRef,
    /// True for a check-only validation (nothing was loaded).
    pub check_only: bool,
    /// `None` when the plan passed; the reason otherwise.
    pub rejection: Option<Rejection>,
    /// What a plan that passed needs of the machine, as the validation measured it (`None` for
    /// a refused plan).
    pub needs: Option<PlanNeeds>,
}

/// What a validated plan needs of the machine.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Schema, MaxSize)]
pub struct PlanNeeds {
    /// Path length, mm.
    pub length_mm: f32,
    /// The cut's time at the planned feed, slower where the tool axis turns, without the
    /// accelerations, s.
    pub duration_s: f32,
    /// The largest joint speed along the path, as a share of its limit.
    pub peak_joint_speed: f32,
    /// The least distance of any joint from its position limit along the path, degrees.
    pub joint_margin_deg: f32,
}

/// Appliance -> host.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Schema, MaxSize)]
pub enum ApplianceMessage {
    /// Answer to Hello.
    Welcome(Welcome),
    /// The host frame with this sequence number was accepted.
    Ack {
        /// Sequence number of the host frame.
        seq: u32,
    },
    /// The host frame with this sequence number was refused.
    Nack {
        /// Sequence number of the host frame (0 when it could not be read).
        seq: u32,
        /// Why.
        code: ErrorCode,
        /// Code-specific detail (e.g. the next expected point index).
        detail: u32,
    },
    /// Telemetry.
    Status(Status),
    /// An event.
    Event(Event),
    /// A validation outcome.
    Verdict(PlanVerdict),
}
