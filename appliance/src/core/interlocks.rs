//! The interlocks: what the core reads each cycle, and what losing each signal does.
//!
//! Every input is normally closed: a healthy signal is a closed contact, so a cut wire or a dead
//! module reads as tripped. [`POLICY`] is the table `docs/appliance.md` publishes: for each signal, the
//! fault it latches (or the hold it causes) and how fast the core reacts. "Stop" means the motion
//! command freezes and the spindle is disabled in the same cycle the loss is seen.

use kerf_protocol::link::codes::FaultCode;
use kerf_protocol::link::message::Interlocks;

/// What losing a signal does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reaction {
    /// Spindle off and motion frozen in the cycle the loss is seen; the fault latches until an
    /// authenticated reset after the signal is healthy again.
    LatchStop(FaultCode),
    /// Decelerate, retract along the tool axis, stop the spindle, wait for resume (not latched:
    /// the machine is safe without it, only unattended).
    Hold,
}

/// One row of the interlock table.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Policy {
    /// The signal's bit in [`Interlocks`].
    pub signal: u16,
    /// Its name.
    pub name: &'static str,
    /// What losing it does.
    pub reaction: Reaction,
}

/// The interlock table, in priority order (the first lost signal decides the fault): a silent
/// link comes before the signals it carries, whose state is then unknown.
pub const POLICY: [Policy; 10] = [
    Policy {
        signal: Interlocks::IO_LINK,
        name: "cart I/O link",
        reaction: Reaction::LatchStop(FaultCode::IoLinkLost),
    },
    Policy {
        signal: Interlocks::ESTOP_CHAIN,
        name: "e-stop chain",
        reaction: Reaction::LatchStop(FaultCode::EStop),
    },
    Policy {
        signal: Interlocks::GUARD_CLOSED,
        name: "guard closed",
        reaction: Reaction::LatchStop(FaultCode::GuardOpen),
    },
    Policy {
        signal: Interlocks::CLAMPED,
        name: "implant clamped",
        reaction: Reaction::LatchStop(FaultCode::ClampReleased),
    },
    Policy {
        signal: Interlocks::TOOL_PRESENT,
        name: "tool present",
        reaction: Reaction::LatchStop(FaultCode::ToolMissing),
    },
    Policy {
        signal: Interlocks::SPINDLE_DRIVE_OK,
        name: "spindle drive healthy",
        reaction: Reaction::LatchStop(FaultCode::SpindleDriveFault),
    },
    Policy {
        signal: Interlocks::ROBOT_LINK_OK,
        name: "robot FRI link alive (monitoring messages within the timeout)",
        reaction: Reaction::LatchStop(FaultCode::RobotLinkLost),
    },
    Policy {
        signal: Interlocks::ROBOT_SAFETY_OK,
        name: "robot safety state normal",
        reaction: Reaction::LatchStop(FaultCode::RobotSafetyStop),
    },
    Policy {
        signal: Interlocks::ROBOT_QUALITY_OK,
        name: "robot FRI connection quality GOOD or better",
        reaction: Reaction::LatchStop(FaultCode::RobotQualityLow),
    },
    Policy {
        signal: Interlocks::HOST_HEARTBEAT,
        name: "host heartbeat",
        reaction: Reaction::Hold,
    },
];

/// The first lost signal whose reaction latches a fault.
pub fn first_fault(interlocks: Interlocks) -> Option<FaultCode> {
    POLICY.iter().find_map(|p| match p.reaction {
        Reaction::LatchStop(code) if !interlocks.healthy(p.signal) => Some(code),
        _ => None,
    })
}

/// The signal a fault code latches on, if it is an interlock's.
pub fn signal_of(fault: FaultCode) -> Option<u16> {
    POLICY.iter().find_map(|p| match p.reaction {
        Reaction::LatchStop(code) if code == fault => Some(p.signal),
        _ => None,
    })
}
