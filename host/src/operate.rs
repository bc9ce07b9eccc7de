//! Operating the appliance over the kerf link, as `kerf reset`, `kerf run` and the demo do it:
//! resetting a latched appliance until it is idle, arming and starting a loaded plan and
//! following the cut to its end with heartbeats and the operator's commands, and saying a status
//! in one line.

use std::sync::mpsc::{Receiver, TryRecvError};
use std::time::{Duration, Instant};

use kerf_protocol::link::codes::ErrorCode;
use kerf_protocol::link::message::{ApplianceState, HostMessage, Identity, Interlocks, Status};

use crate::link_client::{Client, LinkError};

/// How long [`cut`] waits for the robot controller's FRI application to command before arming.
pub const ARM_WAIT: Duration = Duration::from_secs(10);

/// The pace of the follow loop: a heartbeat and a status this often.
pub const FOLLOW_PERIOD: Duration = Duration::from_millis(100);

/// Why an operation stopped.
#[derive(Debug)]
pub enum OperateError {
    /// The link failed, or the appliance refused a command.
    Link(LinkError),
    /// The appliance stays latched: the cause of its fault is still present.
    StaysLatched(String),
}

impl From<LinkError> for OperateError {
    fn from(e: LinkError) -> Self {
        OperateError::Link(e)
    }
}

impl std::fmt::Display for OperateError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            OperateError::Link(e) => write!(f, "{e}"),
            OperateError::StaysLatched(why) => f.write_str(why),
        }
    }
}

/// This host's identity in the handshake.
pub fn identity() -> Identity {
    Identity {
        model: "kerf".try_into().unwrap_or_default(),
        serial: "host".try_into().unwrap_or_default(),
        version: env!("CARGO_PKG_VERSION").try_into().unwrap_or_default(),
    }
}

/// The interlocks open (not healthy) in `interlocks`, by name.
pub fn open_interlocks(interlocks: Interlocks) -> String {
    let names = [
        (Interlocks::ESTOP_CHAIN, "e-stop"),
        (Interlocks::GUARD_CLOSED, "guard"),
        (Interlocks::CLAMPED, "clamp"),
        (Interlocks::TOOL_PRESENT, "tool"),
        (Interlocks::SPINDLE_DRIVE_OK, "spindle drive"),
        (Interlocks::ROBOT_SAFETY_OK, "robot safety"),
        (Interlocks::ROBOT_LINK_OK, "robot link"),
        (Interlocks::ROBOT_QUALITY_OK, "robot link quality"),
        (Interlocks::HOST_HEARTBEAT, "host heartbeat"),
        (Interlocks::IO_LINK, "I/O link"),
    ];
    let open: Vec<&str> = names
        .iter()
        .filter(|(signal, _)| !interlocks.contains(*signal))
        .map(|(_, n)| *n)
        .collect();
    if open.is_empty() {
        "all closed".into()
    } else {
        format!("open: {}", open.join(", "))
    }
}

/// One line about `s`.
pub fn describe(s: &Status) -> String {
    let fault = s
        .active_fault
        .map(|f| format!(", fault {f}"))
        .unwrap_or_default();
    format!(
        "{:?}: point {}/{} of plan {}, spindle {}/{} rpm, interlocks {}{fault}",
        s.state,
        s.progress.point_index,
        s.progress.point_count,
        s.progress.plan_id,
        s.spindle.actual_rpm,
        s.spindle.commanded_rpm,
        open_interlocks(s.interlocks),
    )
}

/// What the operator asks during a cut.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Operator {
    /// Hold: retract and stop the spindle.
    Hold,
    /// Resume a held cut.
    Resume,
    /// Abort: retract and discard the plan.
    Abort,
}

/// How a cut ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// The plan was cut.
    Done,
    /// The operator aborted.
    Aborted,
    /// A fault latched (the state and the status tell which).
    Faulted,
}

/// Resets the appliance (signed, with heartbeats) until it is idle, for at most `within`; the
/// open interlocks when it stays latched.
pub fn reset_to_idle(client: &mut Client, within: Duration) -> Result<(), OperateError> {
    let t0 = Instant::now();
    loop {
        let s = client.status()?;
        if !matches!(s.state, ApplianceState::Fault | ApplianceState::EStop) {
            return Ok(());
        }
        client.request("the heartbeat", &HostMessage::Heartbeat { host_time_ms: 0 })?;
        match client.request("the reset", &HostMessage::Reset) {
            Ok(()) => {}
            Err(LinkError::Refused {
                code: ErrorCode::CauseNotCleared,
                ..
            }) if t0.elapsed() < within => {}
            Err(e) => return Err(e.into()),
        }
        if t0.elapsed() >= within {
            return Err(OperateError::StaysLatched(format!(
                "the appliance stays in {:?} ({}): clear the cause, then reset",
                s.state,
                describe(&s)
            )));
        }
        std::thread::sleep(FOLLOW_PERIOD);
    }
}

/// Arms the loaded plan `plan_id`, waiting up to `within` for the robot controller to command
/// (its FRI application may still be starting).
pub fn arm(client: &mut Client, plan_id: u32, within: Duration) -> Result<(), OperateError> {
    let t0 = Instant::now();
    loop {
        match client.request("arm", &HostMessage::Arm { plan_id }) {
            Err(LinkError::Refused {
                code: ErrorCode::RobotNotCommanding,
                ..
            }) if t0.elapsed() < within => std::thread::sleep(FOLLOW_PERIOD),
            outcome => return Ok(outcome?),
        }
    }
}

/// What following a cut sees.
#[derive(Debug)]
pub enum Seen<'a> {
    /// The appliance's status, once per [`FOLLOW_PERIOD`].
    Status(&'a Status),
    /// The appliance refused an operator's command (a hold while nothing moves, a resume while
    /// nothing is held); the cut goes on being followed.
    Refused(&'a LinkError),
}

/// Arms and starts the loaded plan `plan_id` and follows the cut to its end, sending heartbeats
/// and the operator's commands from `operator`, showing what it sees through `show`.
pub fn cut(
    client: &mut Client,
    plan_id: u32,
    operator: Option<&Receiver<Operator>>,
    show: &mut dyn FnMut(Seen<'_>),
) -> Result<(Outcome, Status), OperateError> {
    arm(client, plan_id, ARM_WAIT)?;
    client.request("start", &HostMessage::Start { plan_id })?;
    let t0 = Instant::now();
    let mut aborted = false;
    loop {
        let beat = HostMessage::Heartbeat {
            host_time_ms: t0.elapsed().as_millis() as u64,
        };
        client.request("the heartbeat", &beat)?;
        let s = client.status()?;
        show(Seen::Status(&s));
        match s.state {
            ApplianceState::Done => return Ok((Outcome::Done, s)),
            ApplianceState::Fault | ApplianceState::EStop => return Ok((Outcome::Faulted, s)),
            ApplianceState::Idle if aborted => return Ok((Outcome::Aborted, s)),
            _ => {}
        }
        let asked = operator.map_or(Err(TryRecvError::Empty), |o| o.try_recv());
        let command = match asked {
            Ok(Operator::Hold) => Some(("hold", HostMessage::Hold)),
            Ok(Operator::Resume) => Some(("resume", HostMessage::Resume)),
            Ok(Operator::Abort) => {
                aborted = true;
                Some(("abort", HostMessage::Abort))
            }
            Err(_) => None,
        };
        if let Some((what, m)) = command
            && let Err(e) = client.request(what, &m)
        {
            show(Seen::Refused(&e));
        }
        std::thread::sleep(FOLLOW_PERIOD);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_open_interlocks_are_named_and_all_closed_says_so() {
        assert_eq!(open_interlocks(Interlocks::all()), "all closed");
        let open = Interlocks::all().difference(Interlocks::GUARD_CLOSED | Interlocks::IO_LINK);
        assert_eq!(open_interlocks(open), "open: guard, I/O link");
    }
}
