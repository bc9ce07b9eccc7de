//! Numbered error codes (why a command or plan was refused) and fault codes (why the appliance stopped),
//! in the manner of grbl's error and alarm tables. The numbers are the wire values and are published in
//! `protocol/ERROR_CODES.md`; a test keeps that table equal to these definitions.

use postcard_schema::Schema;
use postcard_schema::schema::NamedType;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

macro_rules! numbered_codes {
    ($(#[$doc:meta])* $name:ident { $($variant:ident = $num:literal, $text:literal;)+ }) => {
        $(#[$doc])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        #[repr(u16)]
        pub enum $name {
            $(#[doc = $text] $variant = $num,)+
        }

        impl $name {
            /// Every code, in numeric order.
            pub const ALL: &'static [$name] = &[$($name::$variant),+];

            /// The published number (the wire value).
            pub const fn number(self) -> u16 {
                self as u16
            }

            /// The code for a published number.
            pub const fn from_number(number: u16) -> Option<Self> {
                match number {
                    $($num => Some($name::$variant),)+
                    _ => None,
                }
            }

            /// The code's name, as in the published table.
            pub const fn name(self) -> &'static str {
                match self {
                    $($name::$variant => stringify!($variant),)+
                }
            }

            /// What the code means and what to do about it.
            pub const fn description(self) -> &'static str {
                match self {
                    $($name::$variant => $text,)+
                }
            }
        }

        impl core::fmt::Display for $name {
            fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
                write!(f, "{} {}: {}", self.number(), self.name(), self.description())
            }
        }

        /// On the wire (postcard) the published number; in a human-readable format (the event
        /// log's JSON) the name, and a number is read as well.
        impl Serialize for $name {
            fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                if s.is_human_readable() {
                    s.serialize_str(self.name())
                } else {
                    s.serialize_u16(self.number())
                }
            }
        }

        impl<'de> Deserialize<'de> for $name {
            fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                struct Code;
                impl serde::de::Visitor<'_> for Code {
                    type Value = $name;
                    fn expecting(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
                        write!(f, "a {} (its name or number)", stringify!($name))
                    }
                    fn visit_u64<E: serde::de::Error>(self, n: u64) -> Result<$name, E> {
                        u16::try_from(n)
                            .ok()
                            .and_then($name::from_number)
                            .ok_or_else(|| E::invalid_value(serde::de::Unexpected::Unsigned(n), &self))
                    }
                    fn visit_str<E: serde::de::Error>(self, name: &str) -> Result<$name, E> {
                        $name::ALL
                            .iter()
                            .copied()
                            .find(|c| c.name() == name)
                            .ok_or_else(|| E::invalid_value(serde::de::Unexpected::Str(name), &self))
                    }
                }
                if d.is_human_readable() {
                    d.deserialize_any(Code)
                } else {
                    d.deserialize_u16(Code)
                }
            }
        }

        impl Schema for $name {
            const SCHEMA: &'static NamedType = u16::SCHEMA;
        }

        impl postcard::experimental::max_size::MaxSize for $name {
            const POSTCARD_MAX_SIZE: usize = u16::POSTCARD_MAX_SIZE;
        }
    };
}

numbered_codes!(
    /// Why the appliance refused a frame, a command or a plan (sent in a nack or a plan verdict).
    ErrorCode {
        FrameTooLong = 1, "Frame longer than the maximum frame size; it was discarded up to the next delimiter.";
        FrameEncoding = 2, "Frame is not valid COBS; it was discarded.";
        FrameCrc = 3, "Frame CRC-32 does not match its content (corrupted on the line); resend.";
        FrameMalformed = 4, "Frame content does not decode as a kerf-link message, or has trailing bytes.";
        VersionMismatch = 5, "Protocol versions differ; update the host or the appliance.";
        SchemaMismatch = 6, "Message schema hashes differ; host and appliance were built from different protocol definitions.";
        NoHandshake = 7, "Command before a successful handshake; send Hello first.";
        LinkBusy = 8, "Another host holds the authenticated session; this connection is closed. Close the other session, or wait for its heartbeat timeout, then connect again.";
        HandshakeTimeout = 9, "The connection did not authenticate (a signed frame after Hello) within the handshake timeout; it is closed. Check the link key.";
        AuthMissing = 20, "State-changing command without an authentication tag.";
        AuthInvalid = 21, "Authentication tag does not verify (wrong key or modified in flight).";
        AuthReplay = 22, "Authentication counter not greater than the last accepted one (replayed or stale command).";
        NoPlanHeader = 30, "Toolpath chunk or commit without a plan header.";
        PlanIdMismatch = 31, "Plan id does not match the plan being received or loaded.";
        ChunkOutOfOrder = 32, "Chunk does not start at the next expected point; resend from the index in the detail field.";
        ChunkMalformed = 33, "Chunk data does not decode to its declared number of points.";
        PlanTooLarge = 34, "Plan has more points than the appliance's toolpath store holds.";
        PlanIncomplete = 35, "Commit or check before all points were received.";
        DigestMismatch = 36, "Digest of the received plan differs from the header's or the commit's digest.";
        EmptyPlan = 37, "Plan has no points.";
        WrongFrame = 50, "Toolpath is not expressed in the robot Base frame.";
        WrongUnits = 51, "Toolpath units are not millimetres.";
        NonFinite = 52, "A plan parameter or point is NaN or infinite.";
        OutsideEnvelope = 53, "Point outside the configured work envelope (detail: point index).";
        SegmentTooLong = 54, "Distance between consecutive points above the limit (detail: point index).";
        SegmentTooShort = 55, "Consecutive points coincide (detail: point index).";
        TiltExceeded = 56, "Tool axis tilted from vertical beyond the limit (detail: point index).";
        DepthExceeded = 57, "Cut depth or pass count outside the tool's limits.";
        FeedOutOfRange = 58, "Feed rate outside the configured limits.";
        SpindleSpeedOutOfRange = 59, "Spindle speed outside the spindle's limits.";
        CutterRadiusOutOfRange = 60, "Cutter radius does not match the mounted tool.";
        Unreachable = 61, "The robot cannot reach the point with the tool axis (detail: point index).";
        JointLimit = 62, "Reaching the point needs a joint beyond its limit and margin (detail: point index).";
        JointVelocity = 63, "At the planned feed a joint would exceed its velocity limit (detail: point index).";
        BadFlags = 64, "Point flags undefined or inconsistent (detail: point index).";
        SafePlaneInvalid = 65, "The plan's safe plane has no unit normal or no finite height.";
        SafePlaneNotClear = 66, "A point is not below the safe plane, its tool axis does not rise toward it, or the point above it on the plane is outside the envelope (detail: point index).";
        ToolMismatch = 67, "The plan was made for another tool: its identifier differs from the mounted tool's, or its tool tip lies beyond the tolerance from the configured one. Plan again with this cell's tool calibration, or mount and configure the plan's tool.";
        WrongState = 80, "Command not allowed in the appliance's current state.";
        InterlockOpen = 81, "An interlock is not healthy; close it before arming or starting.";
        NoPlanLoaded = 82, "No validated plan is loaded.";
        FaultLatched = 83, "A fault is latched; clear its cause, then send an authenticated reset.";
        CauseNotCleared = 84, "Reset refused: the cause of the latched fault is still present.";
        RobotNotCommanding = 85, "The robot controller is not commanding (FRI COMMANDING_ACTIVE): start its FRI application, wait for it, then arm or start.";
        RobotTimingOutOfRange = 86, "The controller's command period (sendPeriod x receiveMultiplier, detail: ms) is outside the configured range; set the FRI application's period to match the cell configuration.";
    }
);

numbered_codes!(
    /// Why the appliance stopped, in the manner of grbl alarms. A latched fault needs its cause cleared
    /// and an authenticated reset.
    FaultCode {
        PowerOn = 1, "Appliance booted; faults latch at power-on until an operator reset with healthy interlocks.";
        EStop = 2, "Emergency-stop chain open: spindle off and motion stopped at once.";
        GuardOpen = 3, "Guard opened.";
        ClampReleased = 4, "Implant fixture clamp released.";
        ToolMissing = 5, "Tool-present sensor reports no cutter.";
        SpindleDriveFault = 6, "Spindle drive (VFD) reports a fault.";
        SpindleNotAtSpeed = 7, "Spindle did not reach commanded speed within the timeout.";
        SpindleStall = 8, "Spindle speed dropped out of tolerance while cutting (overload or stall).";
        SpindleSpindownTimeout = 9, "Spindle did not stop within the spindown timeout.";
        RobotSafetyStop = 10, "Robot controller reports a safety stop.";
        RobotLinkLost = 11, "No valid FRI monitoring message within the timeout.";
        RobotQualityLow = 12, "FRI connection quality dropped below GOOD while commanding.";
        RobotNotCommanding = 13, "Robot controller left commanding mode during motion.";
        FollowingError = 14, "Measured joints deviate from the commanded joints beyond the limit.";
        HostHeartbeatLost = 15, "No host heartbeat within the timeout.";
        IoLinkLost = 16, "Cart I/O or spindle drive link silent beyond the timeout.";
        InternalLimit = 17, "Motion would violate a joint position or velocity limit; stopped before commanding it.";
        RobotTimingChanged = 18, "The controller's sendPeriod or receiveMultiplier changed while armed or moving: the motion's time base is no longer the one armed.";
        RobotRateUnexpected = 19, "Fresh FRI monitoring messages arrived faster than the controller's send period allows (a second sender or a duplicating network).";
        SpindleTurningWhileOff = 20, "The spindle turns while commanded off (another master on the drive, or a drive that ignores its run command).";
        SpindleOverspeed = 21, "The spindle runs faster than its command beyond the tolerance (set-point changed by another master, or a drive fault).";
        StorageFailed = 22, "The event log or the authentication counter could not be written (disk full or failed): the tool retracted and the spindle stopped; free or replace the disk, then restart the appliance (no reset clears it).";
    }
);
