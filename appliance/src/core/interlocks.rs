//! The interlocks: what the core reads each cycle, and what losing each signal does.
//!
//! Every input is normally closed: a healthy signal is a closed contact, so a cut wire or a dead
//! module reads as tripped. [`POLICY`] is the table `docs/appliance.md` publishes: for each signal, the
//! fault it latches (or the hold it causes) and how fast the core reacts. "Stop" means the motion
//! command freezes and the spindle is disabled in the same cycle the loss is seen.
//! [`Supervisor`] evaluates the signals each cycle.

use kerf_protocol::link::codes::FaultCode;
use kerf_protocol::link::message::Interlocks;

use super::interface::{IoInputs, RobotInputs};
use super::limits::Limits;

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
    /// The signal.
    pub signal: Interlocks,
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
        Reaction::LatchStop(code) if !interlocks.contains(p.signal) => Some(code),
        _ => None,
    })
}

/// The signal a fault code latches on, if it is an interlock's.
pub fn signal_of(fault: FaultCode) -> Option<Interlocks> {
    POLICY.iter().find_map(|p| match p.reaction {
        Reaction::LatchStop(code) if code == fault => Some(p.signal),
        _ => None,
    })
}

/// Interlock supervision: which signals are healthy at each cycle, from the cart's I/O, the age
/// of the controller's last monitoring message and the host's last sign of life.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Supervisor {
    interlocks: Interlocks,
    last_host_ms: Option<u64>,
}

impl Default for Supervisor {
    fn default() -> Self {
        Self::new()
    }
}

impl Supervisor {
    /// Nothing seen yet: every signal open.
    pub const fn new() -> Self {
        Self {
            interlocks: Interlocks::empty(),
            last_host_ms: None,
        }
    }

    /// The interlocks as last evaluated (the host's heartbeat as of its last sign of life).
    pub fn interlocks(&self) -> Interlocks {
        self.interlocks
    }

    /// The open signals, as the bits of a refusal's detail.
    pub fn open(&self) -> u32 {
        u32::from((Interlocks::all() - self.interlocks).bits())
    }

    /// The authenticated host is alive at `now_ms`: the dead-man's sign of life.
    pub fn host_alive(&mut self, now_ms: u64) {
        self.last_host_ms = Some(now_ms);
        self.interlocks.insert(Interlocks::HOST_HEARTBEAT);
    }

    /// Evaluates every signal at `now_ms`: the I/O's contacts while its link is fresh, the robot's
    /// from its last new monitoring message while that is fresh, the host's heartbeat.
    pub fn evaluate(
        &mut self,
        limits: &Limits,
        io: &IoInputs,
        robot: Option<&RobotInputs>,
        now_ms: u64,
    ) -> Interlocks {
        let fresh = |t: u64, timeout: u32| now_ms.saturating_sub(t) <= u64::from(timeout);
        let io_alive = io
            .received_ms
            .is_some_and(|t| fresh(t, limits.io_timeout_ms));
        let robot = robot.filter(|r| fresh(r.received_ms, limits.robot_timeout_ms));
        let host = self
            .last_host_ms
            .is_some_and(|t| fresh(t, limits.host_heartbeat_timeout_ms));
        let signals = [
            (Interlocks::ESTOP_CHAIN, io_alive && io.estop_closed),
            (Interlocks::GUARD_CLOSED, io_alive && io.guard_closed),
            (Interlocks::CLAMPED, io_alive && io.clamped),
            (Interlocks::TOOL_PRESENT, io_alive && io.tool_present),
            (
                Interlocks::SPINDLE_DRIVE_OK,
                io_alive && io.spindle_drive_ok,
            ),
            (
                Interlocks::ROBOT_SAFETY_OK,
                robot.is_some_and(|r| r.safety_ok),
            ),
            (Interlocks::ROBOT_LINK_OK, robot.is_some()),
            (
                Interlocks::ROBOT_QUALITY_OK,
                robot.is_some_and(|r| r.quality_good),
            ),
            (Interlocks::HOST_HEARTBEAT, host),
            (Interlocks::IO_LINK, io_alive),
        ];
        let mut healthy = Interlocks::empty();
        for (signal, ok) in signals {
            healthy.set(signal, ok);
        }
        self.interlocks = healthy;
        self.interlocks
    }
}
