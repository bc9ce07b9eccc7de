//! What the core exchanges with the process each cycle: the inputs it reads (the cart's I/O, the
//! spindle drive, the robot controller's monitoring message), the outputs it commands, and the
//! reason it gives for refusing a host command.

use kerf_protocol::fri::SessionState;
use kerf_protocol::link::codes::ErrorCode;
use kerf_protocol::link::message::ApplianceState;

use super::kinematics::Joints;
use super::robot_pace::step_ms;

/// The cart's I/O and the spindle drive, as last read.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct IoInputs {
    /// E-stop chain closed.
    pub estop_closed: bool,
    /// Guard closed.
    pub guard_closed: bool,
    /// Implant fixture clamped.
    pub clamped: bool,
    /// Tool present.
    pub tool_present: bool,
    /// Spindle drive reports no fault.
    pub spindle_drive_ok: bool,
    /// Measured spindle speed, rpm.
    pub spindle_rpm: u32,
    /// When the I/O link last delivered, ms (`None`: never).
    pub received_ms: Option<u64>,
}

/// One monitoring message from the robot controller, as the core reads it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotInputs {
    /// Measured joint positions, radians.
    pub measured: Joints,
    /// The controller's interpolated position (its robot application's own motion), radians:
    /// what the robot holds while the client commands nothing else.
    pub ipo: Option<Joints>,
    /// The FRI session state.
    pub session: SessionState,
    /// Connection quality is GOOD or EXCELLENT.
    pub quality_good: bool,
    /// Safety state NORMAL_OPERATION and drives on.
    pub safety_ok: bool,
    /// The controller's sequence counter.
    pub sequence: u32,
    /// The controller's send period, ms (0: not reported).
    pub send_period_ms: u32,
    /// The controller's receive multiplier (0: not reported).
    pub receive_multiplier: u32,
    /// Newer messages were already queued behind this one (the loop was late): it is counted and
    /// answered, but moves nothing.
    pub stale: bool,
    /// When it arrived, ms.
    pub received_ms: u64,
}

impl RobotInputs {
    /// The session is COMMANDING_ACTIVE.
    pub fn commanding(&self) -> bool {
        self.session == SessionState::CommandingActive
    }

    /// The session is COMMANDING_WAIT or COMMANDING_ACTIVE: the controller takes the client's
    /// joint command.
    pub fn commanding_session(&self) -> bool {
        matches!(
            self.session,
            SessionState::CommandingWait | SessionState::CommandingActive
        )
    }

    /// The commanded step this message announces, ms.
    pub fn step_ms(&self) -> u32 {
        step_ms(self.send_period_ms, self.receive_multiplier)
    }
}

/// Everything the core reads in a cycle.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Inputs {
    /// Cart I/O and spindle drive.
    pub io: IoInputs,
    /// The monitoring message received for this poll (`None`: none arrived since the last poll).
    pub robot: Option<RobotInputs>,
}

impl Inputs {
    /// A cell where everything is fine at `now_ms`: I/O closed and fresh, the robot at `measured`
    /// (its interpolator there too), commanding with good quality and no safety stop, a 5 ms send
    /// period answered every message, the message of the period `now_ms` falls in (sequence
    /// `now_ms / 5`: polls within one period see the same message again) (for the simulator,
    /// tests and benches).
    pub fn healthy(now_ms: u64, measured: Joints) -> Self {
        Self {
            io: IoInputs {
                estop_closed: true,
                guard_closed: true,
                clamped: true,
                tool_present: true,
                spindle_drive_ok: true,
                spindle_rpm: 0,
                received_ms: Some(now_ms),
            },
            robot: Some(RobotInputs {
                measured,
                ipo: Some(measured),
                session: SessionState::CommandingActive,
                quality_good: true,
                safety_ok: true,
                sequence: (now_ms / 5) as u32,
                send_period_ms: 5,
                receive_multiplier: 1,
                stale: false,
                received_ms: now_ms,
            }),
        }
    }
}

/// Everything the core commands in a cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outputs {
    /// Spindle drive enable.
    pub spindle_enable: bool,
    /// Spindle speed set-point, rpm.
    pub spindle_rpm: u32,
    /// Joint command for the robot (`None`: nothing commanded in this commanding session yet, or
    /// not commanding; the FRI client then sends the controller's interpolated position while
    /// commanding, and while monitoring nothing in FRI 2.x, the controller's commanded position
    /// in 1.x).
    pub joints: Option<Joints>,
    /// Whether the FRI client answers this poll's monitoring message.
    pub answer: bool,
    /// State after this cycle.
    pub state: ApplianceState,
}

/// A refused host command: the code and its detail for the nack.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Refusal {
    /// The reason.
    pub code: ErrorCode,
    /// Code-specific detail (0 when none).
    pub detail: u32,
}

impl Refusal {
    /// A refusal with no detail.
    pub const fn of(code: ErrorCode) -> Self {
        Self { code, detail: 0 }
    }
}
