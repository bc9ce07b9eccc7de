//! The Sunrise controller's side of an FRI session, as a pure state machine (the UDP runner and
//! the fault injection around it live in the `robot` command).
//!
//! Every send period the controller emits a monitoring message (`Controller::monitoring`), and the
//! client answers every `receive_multiplier`-th one (`Controller::command`). From the replies the
//! controller derives the connection quality over the last [`QUALITY_WINDOW`] expected replies (a
//! reply counts when it reflects the message it answers and arrives before the next message goes
//! out): all of them EXCELLENT, 90 % GOOD, 70 % FAIR, less POOR. The session moves as
//! `shared/specs/kuka-fri.md` says: IDLE for [`ControllerParams::idle_periods`] before the
//! session opens (and again once it closes, [`Controller::close`]), MONITORING_WAIT while the
//! quality is below GOOD, MONITORING_READY at GOOD or better, COMMANDING_WAIT when the robot
//! application's FRI motion starts ([`ControllerParams::ready_periods`] periods at GOOD; the
//! first motion starts by itself, each later one only on [`Controller::start_motion`]),
//! COMMANDING_ACTIVE once the commands have held the interpolated position for
//! [`ControllerParams::settle_periods`] periods, and back to MONITORING_READY when the quality
//! drops below GOOD while commanding or a safety stop comes (the motion is aborted: the robot
//! stops on its path, and nothing restarts by itself). In COMMANDING_WAIT/ACTIVE every command
//! must hold seven finite joint positions inside the position limits whose step from the last is
//! inside the velocity limits over the command period; a violation is a safety stop (SS1),
//! reported in the monitoring message, and the robot stops where it was.
//!
//! The interpolated (ipo) position is the robot application's own motion: where the FRI motion
//! started, constant while it runs (it does not follow the client's commands); the measured
//! position follows the commands. The timestamp is Unix time; the measured torques are a gravity
//! load of the arm's pose, and the tracking performance drops as a command's step nears the
//! joint velocity limits.

use std::collections::VecDeque;

use heapless::{String as HString, Vec as HVec};
use kerf_protocol::fri::{COMMAND_MESSAGE_ID, FriVersion, MONITORING_MESSAGE_ID};
use kerf_protocol::fri::{
    CartesianVector, ClientCommandMode, CommandMessage, ConnectionInfo, ConnectionQuality,
    ControlMode, DriveState, JointValues, MessageHeader, MessageIpoData, MessageMonitorData,
    MonitoringMessage, OperationMode, OverlayType, RedundancyInformation, RedundancyStrategy,
    RobotInfo, SafetyState, SessionState, TimeStamp, Transformation,
};

use super::kinematics::{VELOCITY_LIMIT_DEG_S, flange, within_limits};

/// Expected replies over which the quality is measured.
pub const QUALITY_WINDOW: usize = 20;

/// How the controller is set up.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControllerParams {
    /// FRI framing of the controller's Sunrise version.
    pub version: FriVersion,
    /// Send period, ms.
    pub send_period_ms: u32,
    /// The client answers every this-many monitoring messages.
    pub receive_multiplier: u32,
    /// Joint positions at start, radians (by default the reference cell's ready posture).
    pub start_joints: [f64; 7],
    /// Periods at GOOD or better in MONITORING_READY before the application starts commanding.
    pub ready_periods: u32,
    /// Operation mode reported.
    pub operation_mode: OperationMode,
    /// Periods in IDLE before the session opens.
    pub idle_periods: u32,
    /// Periods in COMMANDING_WAIT the commands must hold the interpolated position.
    pub settle_periods: u32,
}

impl Default for ControllerParams {
    fn default() -> Self {
        Self {
            version: FriVersion::V2,
            send_period_ms: 5,
            receive_multiplier: 1,
            start_joints: kerf_appliance::core::limits::Limits::default().ready,
            ready_periods: 20,
            operation_mode: OperationMode::TestMode1,
            idle_periods: 5,
            settle_periods: 20,
        }
    }
}

/// Why a command was refused with a safety stop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Violation {
    /// The command in a commanding state had no joint position (or not seven).
    MissingJointPosition,
    /// A joint outside its position limits (or non-finite).
    PositionLimit,
    /// A joint's step from the last command beyond its velocity limit over the command period.
    VelocityLimit {
        /// The joint.
        joint: usize,
        /// Its speed, degrees per second.
        speed_deg_s: f64,
    },
}

/// Everything a monitoring message reports, as the controller has it.
#[derive(Debug, Clone, PartialEq)]
pub struct Snapshot {
    /// Header.
    pub header: MessageHeader,
    /// Session state.
    pub session: SessionState,
    /// Connection quality.
    pub quality: ConnectionQuality,
    /// Send period, ms.
    pub send_period_ms: u32,
    /// Receive multiplier.
    pub receive_multiplier: u32,
    /// Safety state.
    pub safety: SafetyState,
    /// Drives on.
    pub drives_on: bool,
    /// Operation mode.
    pub operation_mode: OperationMode,
    /// Measured joints, radians.
    pub measured: [f64; 7],
    /// Last commanded joints, radians (1.x reports them).
    pub commanded: [f64; 7],
    /// Measured, commanded and external torques, N m.
    pub torques: [[f64; 7]; 3],
    /// External force (N) and torque (N m) at the flange, 2.x reports them.
    pub external_force: [f64; 6],
    /// Interpolator position, radians.
    pub ipo: [f64; 7],
    /// Tracking performance, 0..1.
    pub tracking_performance: f64,
    /// Controller clock.
    pub timestamp: TimeStamp,
}

fn joints(values: &[f64; 7]) -> JointValues {
    // Seven values always fit the seven-joint bound.
    JointValues::from_slice(values).unwrap_or_default()
}

/// The flange's pose in the base at `q` as FRI 2.x carries it: x, y, z in metres, then the
/// quaternion qw, qx, qy, qz.
fn flange_pose(q: &[f64; 7], timestamp: TimeStamp) -> Transformation {
    let t = flange(q);
    let (p, r) = (t.translation.vector / 1000.0, t.rotation);
    let mut elements = HVec::new();
    for v in [p.x, p.y, p.z, r.w, r.i, r.j, r.k] {
        // Seven values always fit the twelve-element bound.
        let _ = elements.push(v);
    }
    Transformation {
        name: HString::try_from("flange").unwrap_or_default(),
        elements,
        timestamp: Some(timestamp),
    }
}

/// The redundancy an LBR reports: E1, the angle of A3.
fn redundancy(q: &[f64; 7]) -> RedundancyInformation {
    RedundancyInformation {
        strategy: RedundancyStrategy::E1,
        value: q[2],
    }
}

impl Snapshot {
    /// The monitoring message of this snapshot in `version`'s field set, as the captures in
    /// `shared/data/fri/` carry it: 1.x adds the commanded joint position, 2.x the measured and
    /// interpolated flange poses, the redundancy and the external force; no interpolator data once
    /// IDLE.
    pub fn message(&self, version: FriVersion) -> MonitoringMessage {
        let v2 = version == FriVersion::V2;
        let drive = if self.drives_on {
            DriveState::Active
        } else {
            DriveState::Off
        };
        let mut drive_state = HVec::new();
        for _ in 0..7 {
            let _ = drive_state.push(drive);
        }
        MonitoringMessage {
            header: self.header,
            robot_info: Some(RobotInfo {
                number_of_joints: Some(7),
                safety_state: Some(self.safety),
                drive_state,
                operation_mode: Some(self.operation_mode),
                control_mode: Some(ControlMode::Position),
            }),
            monitor_data: Some(MessageMonitorData {
                measured_joint_position: Some(joints(&self.measured)),
                measured_torque: Some(joints(&self.torques[0])),
                commanded_joint_position: (!v2).then(|| joints(&self.commanded)),
                commanded_torque: Some(joints(&self.torques[1])),
                external_torque: Some(joints(&self.torques[2])),
                external_force: v2.then(|| CartesianVector {
                    element: HVec::from_slice(&self.external_force).unwrap_or_default(),
                }),
                read_io_request: HVec::new(),
                measured_cartesian_pose: v2.then(|| flange_pose(&self.measured, self.timestamp)),
                measured_redundancy_information: v2.then(|| redundancy(&self.measured)),
                timestamp: Some(self.timestamp),
            }),
            connection_info: Some(ConnectionInfo {
                session_state: self.session,
                quality: self.quality,
                send_period: Some(self.send_period_ms),
                receive_multiplier: Some(self.receive_multiplier),
            }),
            // No interpolator runs once the session has ended.
            ipo_data: (self.session != SessionState::Idle).then(|| MessageIpoData {
                joint_position: Some(joints(&self.ipo)),
                cartesian_pose: v2.then(|| flange_pose(&self.ipo, self.timestamp)),
                redundancy_information: v2.then(|| redundancy(&self.ipo)),
                client_command_mode: Some(ClientCommandMode::Position),
                overlay_type: Some(OverlayType::Joint),
                tracking_performance: Some(self.tracking_performance),
            }),
            requested_transformations: HVec::new(),
            end_of_message_data: None,
        }
    }
}

/// The controller.
#[derive(Debug, Clone)]
pub struct Controller {
    params: ControllerParams,
    session: SessionState,
    quality: ConnectionQuality,
    sequence: u32,
    reflected: u32,
    measured: [f64; 7],
    commanded: [f64; 7],
    /// The robot application's interpolated position.
    ipo: [f64; 7],
    /// IDLE periods left before the session opens.
    idle_left: u32,
    /// Messages sent since the session opened.
    opened_messages: u32,
    /// The session was closed.
    closed: bool,
    /// The robot application runs an FRI motion (or waits to start one).
    motion: bool,
    /// Commands in COMMANDING_WAIT that held the interpolated position.
    settled: u32,
    /// Tracking performance of the last command.
    tracking: f64,
    /// Unix time at the controller's time 0.
    epoch: std::time::Duration,
    safety: SafetyState,
    drives_on: bool,
    operation_mode: OperationMode,
    /// Whether each expected reply came in time, newest last.
    replies: VecDeque<bool>,
    /// The sequence number of the monitoring message a reply is awaited for.
    awaiting: Option<u32>,
    ready_periods: u32,
    now_ms: u64,
    violation: Option<Violation>,
}

impl Controller {
    /// A controller about to open the session (IDLE for `idle_periods`, then MONITORING_WAIT at
    /// quality POOR), its robot application ready to start an FRI motion.
    pub fn new(params: ControllerParams) -> Self {
        Self {
            session: if params.idle_periods == 0 {
                SessionState::MonitoringWait
            } else {
                SessionState::Idle
            },
            quality: ConnectionQuality::Poor,
            sequence: 0,
            reflected: 0,
            measured: params.start_joints,
            commanded: params.start_joints,
            ipo: params.start_joints,
            idle_left: params.idle_periods,
            opened_messages: 0,
            closed: false,
            motion: true,
            settled: 0,
            tracking: 1.0,
            epoch: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .unwrap_or_default(),
            safety: SafetyState::NormalOperation,
            drives_on: true,
            operation_mode: params.operation_mode,
            replies: VecDeque::new(),
            awaiting: None,
            ready_periods: 0,
            now_ms: 0,
            violation: None,
            params,
        }
    }

    /// The session state.
    pub fn session(&self) -> SessionState {
        self.session
    }

    /// The connection quality.
    pub fn quality(&self) -> ConnectionQuality {
        self.quality
    }

    /// The safety state.
    pub fn safety(&self) -> SafetyState {
        self.safety
    }

    /// Measured joints, radians.
    pub fn measured(&self) -> [f64; 7] {
        self.measured
    }

    /// The last violation that caused a safety stop.
    pub fn violation(&self) -> Option<Violation> {
        self.violation
    }

    /// Performs a safety stop of `level` (injected, or on a violation): the FRI motion is
    /// aborted, the robot stops where it is.
    pub fn safety_stop(&mut self, level: SafetyState) {
        self.safety = level;
        self.abort_motion();
    }

    /// Ends the FRI motion (commanding ends, the robot stops on its path); the application does
    /// not start another by itself.
    fn abort_motion(&mut self) {
        if matches!(
            self.session,
            SessionState::CommandingWait | SessionState::CommandingActive
        ) {
            self.session = SessionState::MonitoringReady;
        }
        self.motion = false;
        self.ready_periods = 0;
        self.settled = 0;
    }

    /// The robot application starts a new FRI motion (the operator restarted it after an
    /// abort): COMMANDING_WAIT again once the quality is GOOD and the robot healthy.
    pub fn start_motion(&mut self) {
        self.motion = true;
    }

    /// Clears a safety stop (the operator acknowledged it on the pendant).
    pub fn acknowledge(&mut self) {
        self.safety = SafetyState::NormalOperation;
        self.violation = None;
    }

    /// Switches the drives (off: a drive fault or the enabling switch released).
    pub fn set_drives(&mut self, on: bool) {
        self.drives_on = on;
        if !on {
            self.safety_stop(self.safety);
        }
    }

    /// Changes the operation mode (the controller ends commanding, as Sunrise does).
    pub fn set_operation_mode(&mut self, mode: OperationMode) {
        self.operation_mode = mode;
        self.safety_stop(self.safety);
    }

    /// Ends the session (the application stopped FRI): IDLE from now on.
    pub fn close(&mut self) {
        self.abort_motion();
        self.session = SessionState::Idle;
        self.closed = true;
        self.awaiting = None;
    }

    fn update_quality(&mut self) {
        let timely = self.replies.iter().filter(|&&r| r).count();
        let n = self.replies.len();
        self.quality = if n < QUALITY_WINDOW {
            if n > 0 && timely == n {
                ConnectionQuality::Fair
            } else {
                ConnectionQuality::Poor
            }
        } else if timely == n {
            ConnectionQuality::Excellent
        } else if timely * 10 >= n * 9 {
            ConnectionQuality::Good
        } else if timely * 10 >= n * 7 {
            ConnectionQuality::Fair
        } else {
            ConnectionQuality::Poor
        };
    }

    fn record_reply(&mut self, timely: bool) {
        self.replies.push_back(timely);
        while self.replies.len() > QUALITY_WINDOW {
            self.replies.pop_front();
        }
    }

    /// The monitoring message for the period starting at `now_ms` (call once per send period).
    pub fn monitoring(&mut self, now_ms: u64) -> MonitoringMessage {
        self.now_ms = now_ms;
        if self.session == SessionState::Idle && !self.closed {
            if self.idle_left == 0 {
                self.session = SessionState::MonitoringWait;
            } else {
                self.idle_left -= 1;
            }
        } else if self.session != SessionState::Idle {
            // The reply to the previous expected message, if it did not come, counts as missed.
            if self.awaiting.take().is_some() {
                self.record_reply(false);
            }
            self.update_quality();
            let good = matches!(
                self.quality,
                ConnectionQuality::Good | ConnectionQuality::Excellent
            );
            let healthy = good && self.safety == SafetyState::NormalOperation && self.drives_on;
            self.session = match self.session {
                SessionState::MonitoringWait if good => SessionState::MonitoringReady,
                SessionState::MonitoringReady if !good => SessionState::MonitoringWait,
                SessionState::MonitoringReady if healthy && self.motion => {
                    self.ready_periods += 1;
                    if self.ready_periods >= self.params.ready_periods {
                        // The motion starts where the robot stands.
                        self.ipo = self.measured;
                        self.settled = 0;
                        SessionState::CommandingWait
                    } else {
                        SessionState::MonitoringReady
                    }
                }
                SessionState::CommandingWait | SessionState::CommandingActive if !good => {
                    self.abort_motion();
                    SessionState::MonitoringReady
                }
                s => s,
            };
            if !matches!(
                self.session,
                SessionState::CommandingWait | SessionState::CommandingActive
            ) {
                // No FRI motion: the application holds the robot where it is.
                self.ipo = self.measured;
                self.commanded = self.measured;
            }
        }
        self.sequence = self.sequence.wrapping_add(1);
        // The client answers every receive_multiplier-th message since the session opened (it
        // counts what it receives, and answers nothing in IDLE).
        if self.session != SessionState::Idle {
            self.opened_messages += 1;
            if self
                .opened_messages
                .is_multiple_of(self.params.receive_multiplier.max(1))
            {
                self.awaiting = Some(self.sequence);
            }
        }
        let unix = self.epoch + std::time::Duration::from_millis(now_ms);
        self.snapshot(TimeStamp {
            sec: unix.as_secs() as u32,
            nanosec: unix.subsec_nanos(),
        })
        .message(self.params.version)
    }

    /// The joint torques the drives measure holding the arm at `q` against gravity, N m: the
    /// shoulder, elbow and wrist carry the links above them (a planar approximation of the
    /// LBR iiwa 7's masses).
    fn gravity_torques(q: &[f64; 7]) -> [f64; 7] {
        let (a2, a4, a6) = (q[1], q[1] + q[3], q[1] + q[3] + q[5]);
        [
            0.0,
            -(38.0 * a2.sin() + 14.0 * a4.sin() + 1.2 * a6.sin()),
            0.0,
            -(14.0 * a4.sin() + 1.2 * a6.sin()),
            0.0,
            -1.2 * a6.sin(),
            0.0,
        ]
    }

    fn snapshot(&self, timestamp: TimeStamp) -> Snapshot {
        Snapshot {
            header: MessageHeader {
                message_identifier: MONITORING_MESSAGE_ID,
                sequence_counter: self.sequence,
                reflected_sequence_counter: self.reflected,
            },
            session: self.session,
            quality: self.quality,
            send_period_ms: self.params.send_period_ms,
            receive_multiplier: self.params.receive_multiplier,
            safety: self.safety,
            drives_on: self.drives_on,
            operation_mode: self.operation_mode,
            measured: self.measured,
            commanded: self.commanded,
            torques: {
                let gravity = Self::gravity_torques(&self.measured);
                // The cutting load, small against gravity.
                let external = core::array::from_fn(|k| {
                    0.05 * ((self.sequence + k as u32) as f64 * 0.1).sin()
                });
                [gravity, gravity, external]
            },
            // The cutting load at the flange: about a newton along the tool, no torque.
            external_force: [
                0.0,
                0.0,
                1.0 + 0.2 * (self.sequence as f64 * 0.1).sin(),
                0.0,
                0.0,
                0.0,
            ],
            ipo: self.ipo,
            tracking_performance: self.tracking,
            timestamp,
        }
    }

    /// A command datagram's message, received before the next monitoring message goes out.
    pub fn command(&mut self, message: &CommandMessage) -> Result<(), Violation> {
        if message.header.message_identifier != COMMAND_MESSAGE_ID {
            return Ok(());
        }
        if self.awaiting == Some(message.header.reflected_sequence_counter) {
            // Answered before the next message went out: in time.
            self.record_reply(true);
            self.awaiting = None;
        }
        self.reflected = message.header.sequence_counter;
        if !matches!(
            self.session,
            SessionState::CommandingWait | SessionState::CommandingActive
        ) {
            return Ok(());
        }
        let q = message
            .command_data
            .as_ref()
            .and_then(|d| d.joint_position.as_ref())
            .filter(|j| j.value.len() == 7)
            .map(|j| {
                let mut q = [0.0; 7];
                q.copy_from_slice(&j.value);
                q
            });
        let outcome = match q {
            None => Err(Violation::MissingJointPosition),
            Some(q) if !within_limits(&q) => Err(Violation::PositionLimit),
            Some(q) => {
                let dt =
                    f64::from(self.params.send_period_ms * self.params.receive_multiplier.max(1))
                        / 1000.0;
                match (0..7)
                    .map(|k| (k, (q[k] - self.commanded[k]).abs().to_degrees() / dt))
                    .find(|&(k, speed)| speed > VELOCITY_LIMIT_DEG_S[k])
                {
                    Some((joint, speed_deg_s)) => {
                        Err(Violation::VelocityLimit { joint, speed_deg_s })
                    }
                    None => Ok(q),
                }
            }
        };
        match outcome {
            Ok(q) => {
                if self.session == SessionState::CommandingWait {
                    // Commanding starts once the commands have settled on the ipo position.
                    let settled = (0..7).all(|k| (q[k] - self.ipo[k]).abs() < 1e-6);
                    self.settled = if settled { self.settled + 1 } else { 0 };
                    if self.settled >= self.params.settle_periods {
                        self.session = SessionState::CommandingActive;
                    }
                }
                let dt =
                    f64::from(self.params.send_period_ms * self.params.receive_multiplier.max(1))
                        / 1000.0;
                let effort = (0..7)
                    .map(|k| {
                        (q[k] - self.commanded[k]).abs().to_degrees()
                            / (VELOCITY_LIMIT_DEG_S[k] * dt)
                    })
                    .fold(0.0, f64::max);
                self.tracking = (1.0 - 0.5 * effort).clamp(0.0, 1.0);
                // The position controller reaches each command by the next period.
                self.commanded = q;
                self.measured = q;
                Ok(())
            }
            Err(v) => {
                self.violation = Some(v);
                self.safety_stop(SafetyState::SafetyStopLevel1);
                Err(v)
            }
        }
    }

    /// The framing this controller speaks.
    pub fn version(&self) -> FriVersion {
        self.params.version
    }
}
