//! The appliance's state machine, driven by time and inputs only.
//!
//! For each monitoring message from the robot controller (and each cycle without one) the process
//! calls [`Machine::poll`] with the cart's I/O, the spindle drive and that message, and sends what
//! [`Outputs`] says: the spindle enable and speed, the joint command, and whether to answer the
//! controller. Host messages that passed the link's checks (framing, authentication, replay) go
//! to [`Machine::handle`]. Nothing here blocks, allocates or panics.
//!
//! The motion's time base is the controller's (see [`super::robot_pace`]): one step of
//! `sendPeriod x receiveMultiplier` per answered new message. The joint command never follows a
//! measured position: standing still is holding the last command (or, before the first one of a
//! commanding session, the controller's own interpolated position), and the measured position
//! is supervised against it in every state.
//!
//! States (listed in `docs/appliance.md`): boot latched in `Fault(PowerOn)`; an authenticated reset
//! with every interlock healthy leads to `Idle`, and nothing starts by itself after it.
//! `Idle -> Receiving -> Validating -> Loaded` (commit: the digest, then the whole-plan
//! validation, a bounded slice of points per cycle; the verdict is taken with
//! [`Machine::take_verdict`]) `-> Armed` (arm,
//! interlocks and robot commanding) `-> SpindleRamp` (start) `-> Approach -> Cutting -> Retract ->
//! Done`. A hold (operator, or the host's heartbeat lost) decelerates on the path, retracts along
//! the tool axis, then stops the spindle (`Holding -> Held`); a resume spins up, waits for speed and
//! re-approaches the point where the cut stopped (`Resuming -> Approach -> Cutting`). Every approach
//! goes over the plan's safe plane; so does the move to a point flagged `TRANSFER`, the start of
//! the next stretch (`Cutting -> Approach -> Cutting`, the spindle kept at speed). Abort retracts
//! and unloads. Any latched fault freezes the motion command and disables the spindle in the cycle
//! it is seen (`Fault`, or `EStop` for the e-stop chain).

use heapless::Deque;
use kerf_protocol::fri::SessionState;
use kerf_protocol::link::codes::{ErrorCode, FaultCode};
use kerf_protocol::link::message::{
    ApplianceState, Event, EventKind, HostMessage, Interlocks, PlanRef, PlanVerdict, Progress,
    Rejection, SpindleStatus, Status, TcpPose,
};
use kerf_protocol::link::toolpath::PointFlags;
use nalgebra::Vector3;

use super::interlocks::{first_fault, signal_of};
use super::kinematics::{Arm, IkTolerance, JOINTS, Joints, READY, TcpState, VELOCITY_LIMIT_DEG_S};
use super::limits::Limits;
use super::motion::{Line, PathFollower, Profile};
use super::robot_pace::{Arrival, RobotPace, step_ms};
use super::spindle::{Spindle, SpindleEvent};
use super::store::Store;
use super::validate::{self, Summary, Validation, target};

/// Events kept until the process drains them.
pub const EVENT_QUEUE: usize = 64;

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
    const fn of(code: ErrorCode) -> Self {
        Self { code, detail: 0 }
    }
}

/// A plan being validated, a slice per cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
struct PendingVerdict {
    plan: PlanRef,
    check_only: bool,
    validation: Validation,
}

/// The motion in progress.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Motion {
    /// Standing still.
    None,
    /// Straight moves (`line`, then on to each of `next` in turn): up along the current tool
    /// axis out of any kerf the tool stands in, across to above the point along its axis, down
    /// onto it; then the cut from it.
    Approach {
        line: Line,
        next: [Option<TcpState>; 2],
        from_index: usize,
    },
    /// Along the path, up to `end` (exclusive): the next transfer's point, or the plan's end.
    Path { follower: PathFollower, end: usize },
    /// Straight up along the tool axis; `then` is the state once the spindle has stopped.
    Retract { line: Line, then: ApplianceState },
    /// Waiting for the spindle to stop before entering `then`.
    Spindown { then: ApplianceState },
}

/// The appliance core.
#[derive(Debug, Clone)]
pub struct Machine {
    limits: Limits,
    arm: Arm,
    state: ApplianceState,
    fault: Option<FaultCode>,
    store: Store,
    loaded: Option<(PlanRef, Summary)>,
    validating: Option<PendingVerdict>,
    /// Points validated per cycle now (at most the limit's `validation_points_per_cycle`).
    validation_budget: u32,
    verdict: Option<PlanVerdict>,
    spindle: Spindle,
    motion: Motion,
    hold_requested: bool,
    resume_index: usize,
    progress_index: usize,
    commanded: Option<Joints>,
    /// The last new monitoring message.
    robot: Option<RobotInputs>,
    pace: RobotPace,
    /// The commanded step armed with, ms: it must not change until the cut ends.
    armed_step_ms: Option<u32>,
    /// The disk failed: no reset until a restart.
    disk_failed: bool,
    interlocks: Interlocks,
    last_host_ms: Option<u64>,
    now_ms: u64,
    events: Deque<Event, EVENT_QUEUE>,
    event_number: u32,
    events_dropped: u32,
}

impl Machine {
    /// A machine just powered on: latched in `Fault(PowerOn)`.
    pub fn new(limits: Limits) -> Self {
        let mut m = Self {
            arm: Arm::new(limits.flange_to_tcp),
            spindle: Spindle::new(
                limits.spindle_tolerance,
                limits.spindle_ramp_timeout_ms,
                limits.spindown_timeout_ms,
            ),
            state: ApplianceState::Fault,
            fault: None,
            store: Store::new(),
            loaded: None,
            validating: None,
            validation_budget: limits.validation_points_per_cycle,
            limits,
            verdict: None,
            motion: Motion::None,
            hold_requested: false,
            resume_index: 0,
            progress_index: 0,
            commanded: None,
            robot: None,
            pace: RobotPace::new(),
            armed_step_ms: None,
            disk_failed: false,
            interlocks: Interlocks(0),
            last_host_ms: None,
            now_ms: 0,
            events: Deque::new(),
            event_number: 0,
            events_dropped: 0,
        };
        m.latch(FaultCode::PowerOn);
        m
    }

    /// The state.
    pub fn state(&self) -> ApplianceState {
        self.state
    }

    /// The latched fault.
    pub fn fault(&self) -> Option<FaultCode> {
        self.fault
    }

    /// The interlocks as last evaluated.
    pub fn interlocks(&self) -> Interlocks {
        self.interlocks
    }

    /// The loaded plan and what validation found.
    pub fn loaded(&self) -> Option<&(PlanRef, Summary)> {
        self.loaded.as_ref()
    }

    /// The points in the toolpath store (the loaded plan's, once one is loaded).
    pub fn stored_points(&self) -> &[kerf_protocol::link::toolpath::QuantizedPoint] {
        self.store.points()
    }

    /// The limits.
    pub fn limits(&self) -> &Limits {
        &self.limits
    }

    /// Sets the points validated per cycle from the next poll on, between 1 and the limit's
    /// `validation_points_per_cycle`: a process whose build or CPU is slower than the limit
    /// assumes lowers it so that a slice fits its cycle.
    pub fn set_validation_budget(&mut self, points: u32) {
        self.validation_budget = points.clamp(1, self.limits.validation_points_per_cycle.max(1));
    }

    /// The verdict on the last committed or checked plan, once (the session sends it to the host).
    pub fn take_verdict(&mut self) -> Option<PlanVerdict> {
        self.verdict.take()
    }

    /// The next event, oldest first.
    pub fn pop_event(&mut self) -> Option<Event> {
        self.events.pop_front()
    }

    /// Events dropped because the queue was full (the numbers show the gap too).
    pub fn events_dropped(&self) -> u32 {
        self.events_dropped
    }

    fn emit(&mut self, kind: EventKind) {
        let event = Event {
            number: self.event_number,
            time_ms: self.now_ms,
            kind,
        };
        self.event_number = self.event_number.wrapping_add(1);
        if self.events.is_full() {
            self.events.pop_front();
            self.events_dropped = self.events_dropped.saturating_add(1);
        }
        // Cannot fail: a slot was just freed if the queue was full.
        let _ = self.events.push_back(event);
    }

    fn enter(&mut self, to: ApplianceState) {
        if matches!(
            to,
            ApplianceState::Idle | ApplianceState::Loaded | ApplianceState::Done
        ) {
            // Nothing armed any more: the next arm takes the controller's step again.
            self.armed_step_ms = None;
        }
        if to != self.state {
            let from = self.state;
            self.state = to;
            self.emit(EventKind::StateChanged { from, to });
        }
    }

    /// Latches `fault`: spindle off, motion frozen, now.
    fn latch(&mut self, fault: FaultCode) {
        self.raise(fault);
        self.motion = Motion::None;
        // An e-stop stays the state whatever latches after it.
        let to = if fault == FaultCode::EStop || self.state == ApplianceState::EStop {
            ApplianceState::EStop
        } else {
            ApplianceState::Fault
        };
        self.enter(to);
    }

    /// Records `fault` (the first one stays the reported one), stops the spindle and ends any
    /// validation and hold request: what every fault does before the motion is decided.
    fn raise(&mut self, fault: FaultCode) {
        if self.fault.is_none() {
            self.fault = Some(fault);
            self.emit(EventKind::FaultRaised(fault));
        }
        self.spindle.stop(self.now_ms);
        self.hold_requested = false;
        self.armed_step_ms = None;
        if let Some(pending) = self.validating.take() {
            let rejection = Rejection {
                code: ErrorCode::FaultLatched,
                point_index: None,
            };
            self.conclude(pending.plan, pending.check_only, Err(rejection));
        }
    }

    /// The disk failed (the event log or the authentication counter could not be written): the
    /// robot and the cart still work, so the spindle stops at once, a tool on its way or in the
    /// part retracts along its axis, and `StorageFailed` latches once it is clear (at once when
    /// nothing moves). No reset clears it: the appliance must restart on a working disk.
    pub fn storage_failed(&mut self, now_ms: u64) {
        self.now_ms = now_ms;
        self.disk_failed = true;
        if self.latched() || self.fault.is_some() {
            return;
        }
        let moving = self.moving();
        let motion = self.motion;
        self.raise(FaultCode::StorageFailed);
        self.motion = match motion {
            Motion::Retract { line, .. } => Motion::Retract {
                line,
                then: ApplianceState::Fault,
            },
            Motion::Spindown { .. } => Motion::Spindown {
                then: ApplianceState::Fault,
            },
            _ if moving => {
                self.enter(ApplianceState::Retract);
                self.retract(ApplianceState::Fault);
                self.motion
            }
            _ => {
                self.enter(ApplianceState::Fault);
                Motion::None
            }
        };
    }

    fn evaluate_interlocks(&self, io: &IoInputs, now_ms: u64) -> Interlocks {
        let l = &self.limits;
        let fresh = |t: u64, timeout: u32| now_ms.saturating_sub(t) <= u64::from(timeout);
        let io_alive = io.received_ms.is_some_and(|t| fresh(t, l.io_timeout_ms));
        let robot = self
            .robot
            .filter(|r| fresh(r.received_ms, l.robot_timeout_ms));
        let bits = [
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
            (
                Interlocks::HOST_HEARTBEAT,
                self.last_host_ms
                    .is_some_and(|t| fresh(t, l.host_heartbeat_timeout_ms)),
            ),
            (Interlocks::IO_LINK, io_alive),
        ];
        Interlocks(
            bits.iter()
                .filter(|(_, ok)| *ok)
                .fold(0, |acc, (bit, _)| acc | bit),
        )
    }

    fn moving(&self) -> bool {
        matches!(
            self.state,
            ApplianceState::SpindleRamp
                | ApplianceState::Approach
                | ApplianceState::Cutting
                | ApplianceState::Holding
                | ApplianceState::Resuming
                | ApplianceState::Retract
        )
    }

    /// Whether a hold would stop something now: the spindle running or coming up, the tool on its
    /// way or cutting.
    pub fn holdable(&self) -> bool {
        matches!(
            self.state,
            ApplianceState::SpindleRamp
                | ApplianceState::Approach
                | ApplianceState::Cutting
                | ApplianceState::Resuming
        )
    }

    fn latched(&self) -> bool {
        matches!(self.state, ApplianceState::Fault | ApplianceState::EStop)
    }

    /// The joints the robot holds: the last command of this commanding session, or before it the
    /// controller's interpolated position.
    fn holding(&self) -> Option<Joints> {
        self.commanded.or(self.robot.and_then(|r| r.ipo))
    }

    /// The current TCP from the position the robot holds (or, when the controller has sent
    /// neither a command's position nor an interpolated one, the measured joints).
    fn current_tcp(&self) -> TcpState {
        let q = self
            .holding()
            .or(self.robot.map(|r| r.measured))
            .unwrap_or(READY);
        self.arm.tcp(&q)
    }

    /// The controller's pace: duplicates, repeated and out-of-order counters, and how many
    /// datagrams it ignored for them.
    pub fn robot_pace(&self) -> &RobotPace {
        &self.pace
    }

    /// Takes this poll's monitoring message: whether it is answered, the step (ms) the motion
    /// advances by, if it does, and the fault the message shows (latched after the interlocks,
    /// which come first: a controller that drops the quality also ends commanding).
    fn receive_robot(&mut self, r: &RobotInputs) -> (bool, Option<u32>, Option<FaultCode>) {
        let arrival = self.pace.arrive(
            r.session,
            r.sequence,
            r.send_period_ms,
            r.receive_multiplier,
            self.now_ms,
            self.limits.robot_timeout_ms,
        );
        let (answer, too_fast) = match arrival {
            Arrival::Fresh { answer, too_fast } => (answer, too_fast),
            Arrival::Idle => (false, false),
            Arrival::Duplicate | Arrival::OutOfOrder => return (false, None, None),
        };
        let jumped = self.measured_jumped(r);
        self.robot = Some(*r);
        if !r.commanding_session() {
            // The commanding session ended: the next one starts at the controller's position.
            self.commanded = None;
        }
        let fault = if too_fast {
            Some(FaultCode::RobotRateUnexpected)
        } else if jumped {
            Some(FaultCode::FollowingError)
        } else if self.armed_step_ms.is_some_and(|armed| armed != r.step_ms()) {
            Some(FaultCode::RobotTimingChanged)
        } else if self.moving() && !r.commanding() {
            Some(FaultCode::RobotNotCommanding)
        } else {
            None
        };
        let step = (answer && !r.stale && arrival != Arrival::Idle).then(|| r.step_ms());
        (answer, step, fault)
    }

    /// Whether the measured position `r` reports is off what the robot should be at: the
    /// position it holds while commanding (beyond the following-error limit), or, while it is
    /// not commanded, a step from the last message's beyond the joint velocity limits over the
    /// controller's time between them.
    fn measured_jumped(&self, r: &RobotInputs) -> bool {
        let limit = self.limits.following_error_deg.to_radians();
        if r.commanding_session()
            && let Some(reference) = self.commanded.or(r.ipo)
        {
            return (0..JOINTS).any(|k| (r.measured[k] - reference[k]).abs() > limit);
        }
        let Some(last) = self.robot else {
            return false;
        };
        // The controller's time between the two (a counter that restarted counts as one period).
        let periods = r.sequence.wrapping_sub(last.sequence).clamp(1, 1_000);
        let dt = f64::from(periods.saturating_mul(r.send_period_ms.max(1))) / 1000.0;
        (0..JOINTS).any(|k| {
            (r.measured[k] - last.measured[k]).abs()
                > VELOCITY_LIMIT_DEG_S[k].to_radians() * dt + limit
        })
    }

    /// One control cycle, with this poll's monitoring message if one arrived. The motion
    /// advances one step of `sendPeriod x receiveMultiplier` for each new message the client
    /// answers: the controller sets the pace, as in FRI, and a poll without one holds the last
    /// command instead of running ahead of the arm.
    pub fn poll(&mut self, now_ms: u64, inputs: &Inputs) -> Outputs {
        self.now_ms = now_ms;
        let (answer, step, robot_fault) = match &inputs.robot {
            Some(r) => self.receive_robot(r),
            None => (false, None, None),
        };
        self.interlocks = self.evaluate_interlocks(&inputs.io, now_ms);
        if !self.latched()
            && let Some(fault) = first_fault(self.interlocks).or(robot_fault)
        {
            self.latch(fault);
        }
        if !self.latched() && !self.interlocks.healthy(Interlocks::HOST_HEARTBEAT) {
            self.hold_requested |= self.holdable();
        }
        self.supervise_spindle(inputs.io.spindle_rpm);
        self.step_validation();
        if !self.latched()
            && let Some(step_ms) = step
        {
            self.step_motion(f64::from(step_ms) / 1000.0);
        }
        Outputs {
            spindle_enable: self.spindle.enabled(),
            spindle_rpm: self.spindle.commanded_rpm(),
            joints: if self.robot.is_some_and(|r| r.commanding()) {
                self.commanded
            } else {
                None
            },
            answer,
            state: self.state,
        }
    }

    fn supervise_spindle(&mut self, rpm: u32) {
        match self.spindle.update(rpm, self.now_ms) {
            SpindleEvent::RampTimeout if !self.latched() => {
                self.latch(FaultCode::SpindleNotAtSpeed)
            }
            SpindleEvent::Stalled if !self.latched() => self.latch(FaultCode::SpindleStall),
            SpindleEvent::Overspeed if !self.latched() => self.latch(FaultCode::SpindleOverspeed),
            // Latch even when already latched for another cause: the spindle is still turning.
            // The first fault stays the reported one.
            SpindleEvent::SpindownTimeout => self.latch(FaultCode::SpindleSpindownTimeout),
            SpindleEvent::TurningWhileOff => self.latch(FaultCode::SpindleTurningWhileOff),
            _ => {}
        }
    }

    /// Commands joints for `pose`, each joint's step within its velocity limit over the step of
    /// `dt` seconds; latches `InternalLimit` otherwise.
    fn command(&mut self, pose: &TcpState, dt: f64) -> bool {
        let seed = self.holding().unwrap_or(READY);
        let tol = IkTolerance {
            max_iterations: 12,
            ..IkTolerance::default()
        };
        let q = self
            .arm
            .inverse(pose, &seed, &READY, &tol)
            .ok()
            .filter(|q| {
                super::kinematics::outside_limits(q, 0.0).is_none()
                    && (0..JOINTS).all(|k| {
                        (q[k] - seed[k]).abs() <= VELOCITY_LIMIT_DEG_S[k].to_radians() * dt
                    })
            });
        match q {
            Some(q) => {
                self.commanded = Some(q);
                true
            }
            None => {
                self.latch(FaultCode::InternalLimit);
                false
            }
        }
    }

    fn plan_feed(&self) -> f64 {
        self.store
            .parameters()
            .map_or(self.limits.feed_mm_s[0], |p| f64::from(p.feed_mm_s))
    }

    /// The end (exclusive) of the stretch from `index`: the next point after it that starts a
    /// transfer, or the plan's end.
    fn stretch_end(&self, index: usize) -> usize {
        let points = self.store.points();
        points
            .iter()
            .enumerate()
            .skip(index + 1)
            .find(|(_, p)| p.flags.contains(PointFlags::TRANSFER))
            .map_or(points.len(), |(i, _)| i)
    }

    /// Starts the approach to point `index` (where a resume then starts too).
    fn approach_to(&mut self, index: usize) {
        // Validation refused a plan without a safe plane, and every point whose axis does not rise
        // toward it: should either be missing, the machine stops rather than move.
        let plane = self.store.parameters().and_then(validate::safe_plane);
        let (Some(point), Some(plane)) = (self.store.points().get(index), plane) else {
            self.latch(FaultCode::InternalLimit);
            return;
        };
        self.resume_index = index;
        let first = target(point);
        let from = self.current_tcp();
        // The tool leaves along its own axis (a tool that a fault stopped inside the part, then
        // reset, comes out through the kerf it cut) up to the safe plane, crosses at or above it
        // and comes down along the next point's axis: a straight chord between two points over a
        // domed implant would pass through it. A tool whose axis does not rise (a start pose
        // away from the part) goes straight up the plane's normal.
        let (n, h) = plane;
        let up = if n.dot(&from.axis) >= validate::MIN_AXIS_RISE {
            from.axis
        } else {
            n
        };
        let rise = ((h - n.dot(&from.position.coords)) / n.dot(&up)).max(self.limits.approach_mm);
        let clear = TcpState {
            position: from.position + up * rise,
            axis: from.axis,
        };
        let Some(above) = validate::above_on_plane(&first, plane, self.limits.approach_mm) else {
            self.latch(FaultCode::InternalLimit);
            return;
        };
        self.motion = Motion::Approach {
            line: Line::new(from, clear, Profile::REST),
            next: [Some(above), Some(first)],
            from_index: index,
        };
        self.enter(ApplianceState::Approach);
    }

    fn retract(&mut self, then: ApplianceState) {
        let from = self.current_tcp();
        let to = TcpState {
            position: from.position + from.axis * self.limits.retract_mm,
            axis: from.axis,
        };
        self.motion = Motion::Retract {
            line: Line::new(from, to, Profile::REST),
            then,
        };
    }

    /// One step of `dt` seconds along the motion in progress.
    fn step_motion(&mut self, dt: f64) {
        let accel = self.limits.path_accel_mm_s2;
        let rapid = self.limits.rapid_feed_mm_s;
        if self.hold_requested {
            self.hold_requested = false;
            match self.state {
                ApplianceState::SpindleRamp
                | ApplianceState::Resuming
                | ApplianceState::Approach => {
                    self.enter(ApplianceState::Holding);
                    self.retract(ApplianceState::Held);
                }
                ApplianceState::Cutting => self.enter(ApplianceState::Holding),
                _ => {}
            }
        }
        match self.motion {
            Motion::None => match self.state {
                ApplianceState::SpindleRamp | ApplianceState::Resuming
                    if self.spindle.phase() == super::spindle::Phase::AtSpeed =>
                {
                    self.approach_to(self.resume_index);
                }
                _ => {}
            },
            Motion::Approach {
                mut line,
                next,
                from_index,
            } => {
                let (pose, done) = line.step(dt, rapid, accel);
                if !self.command(&pose, dt) {
                    return;
                }
                self.motion = match (done, next) {
                    (false, _) => Motion::Approach {
                        line,
                        next,
                        from_index,
                    },
                    (true, [Some(to), later]) => Motion::Approach {
                        line: Line::new(pose, to, Profile::REST),
                        next: [later, None],
                        from_index,
                    },
                    (true, [None, _]) => {
                        self.enter(ApplianceState::Cutting);
                        Motion::Path {
                            follower: PathFollower::new(from_index),
                            end: self.stretch_end(from_index),
                        }
                    }
                };
            }
            Motion::Path { mut follower, end } => {
                let stopping = self.state == ApplianceState::Holding;
                let feed = self.plan_feed();
                let stretch = self.store.points().get(..end).unwrap_or(&[]);
                let step = follower.step(stretch, dt, feed, accel, stopping);
                if !self.command(&step.pose, dt) {
                    return;
                }
                self.progress_index = step.index;
                self.motion = Motion::Path { follower, end };
                if step.done && end < self.store.points().len() {
                    // The stretch ends; the next begins after a transfer over the safe plane.
                    self.approach_to(end);
                } else if step.done {
                    if let Some((plan, _)) = self.loaded {
                        self.emit(EventKind::CutComplete {
                            plan_id: plan.plan_id,
                        });
                    }
                    self.enter(ApplianceState::Retract);
                    self.retract(ApplianceState::Done);
                } else if stopping && step.at_rest {
                    self.resume_index = follower.index();
                    self.retract(ApplianceState::Held);
                }
            }
            Motion::Retract { mut line, then } => {
                let (pose, done) = line.step(dt, rapid, accel);
                if !self.command(&pose, dt) {
                    return;
                }
                self.motion = if done {
                    self.spindle.stop(self.now_ms);
                    Motion::Spindown { then }
                } else {
                    Motion::Retract { line, then }
                };
            }
            Motion::Spindown { then } => {
                if self.spindle.phase() == super::spindle::Phase::Off {
                    self.motion = Motion::None;
                    self.armed_step_ms = None;
                    if then == ApplianceState::Idle {
                        self.loaded = None;
                        self.store.clear();
                    }
                    self.enter(then);
                }
            }
        }
    }

    /// The authenticated host is alive at `now_ms` (the link session calls it for every frame on
    /// an authenticated session): the dead-man's sign of life.
    pub fn host_alive(&mut self, now_ms: u64) {
        self.last_host_ms = Some(now_ms);
        self.interlocks.0 |= Interlocks::HOST_HEARTBEAT;
    }

    /// Handles a host command that passed the link's checks.
    pub fn handle(&mut self, message: &HostMessage, now_ms: u64) -> Result<(), Refusal> {
        self.now_ms = now_ms;
        use ApplianceState as S;
        match message {
            HostMessage::Hello(_) | HostMessage::Heartbeat { .. } | HostMessage::GetStatus => {
                Ok(())
            }
            HostMessage::Hold => {
                self.hold_requested |= self.holdable();
                Ok(())
            }
            HostMessage::Abort => {
                match self.state {
                    S::SpindleRamp | S::Approach | S::Cutting | S::Holding | S::Resuming => {
                        self.enter(S::Retract);
                        self.retract(S::Idle);
                    }
                    S::Held | S::Loaded | S::Armed | S::Receiving | S::Validating | S::Done => {
                        self.validating = None;
                        self.loaded = None;
                        self.store.clear();
                        self.enter(S::Idle);
                    }
                    _ => {}
                }
                Ok(())
            }
            HostMessage::Reset => self.reset(),
            _ if self.latched() => Err(Refusal::of(ErrorCode::FaultLatched)),
            HostMessage::PlanHeader(header) => {
                if !matches!(self.state, S::Idle | S::Receiving | S::Loaded | S::Done) {
                    return Err(Refusal::of(ErrorCode::WrongState));
                }
                self.loaded = None;
                let begun = self.store.begin(header);
                self.enter(if begun.is_ok() { S::Receiving } else { S::Idle });
                begun.map_err(|e| Refusal {
                    code: e.code,
                    detail: e.index.unwrap_or(0),
                })
            }
            HostMessage::Chunk(chunk) => {
                if self.state != S::Receiving {
                    return Err(Refusal::of(ErrorCode::WrongState));
                }
                self.store.append(chunk).map_err(|e| Refusal {
                    code: e.code,
                    detail: e.index.unwrap_or(0),
                })
            }
            HostMessage::Commit(plan) | HostMessage::Check(plan) => {
                let check_only = matches!(message, HostMessage::Check(_));
                if self.state != S::Receiving {
                    return Err(Refusal::of(ErrorCode::WrongState));
                }
                self.verify(plan, check_only);
                Ok(())
            }
            HostMessage::Arm { plan_id } => {
                if self.state != S::Loaded {
                    return Err(Refusal::of(ErrorCode::WrongState));
                }
                self.require_plan(*plan_id)?;
                self.require_interlocks()?;
                self.require_commanding()?;
                self.armed_step_ms = Some(self.require_timing()?);
                self.enter(S::Armed);
                Ok(())
            }
            HostMessage::Start { plan_id } => {
                if self.state != S::Armed {
                    return Err(Refusal::of(ErrorCode::WrongState));
                }
                self.require_plan(*plan_id)?;
                self.require_interlocks()?;
                self.require_commanding()?;
                self.start_spindle();
                self.resume_index = 0;
                self.progress_index = 0;
                self.enter(S::SpindleRamp);
                Ok(())
            }
            HostMessage::Resume => {
                if self.state != S::Held {
                    return Err(Refusal::of(ErrorCode::WrongState));
                }
                self.require_interlocks()?;
                self.require_commanding()?;
                self.armed_step_ms = Some(self.require_timing()?);
                self.start_spindle();
                self.enter(S::Resuming);
                Ok(())
            }
        }
    }

    fn start_spindle(&mut self) {
        let rpm = self.store.parameters().map_or(0, |p| p.spindle_rpm);
        self.spindle.start(rpm, self.now_ms);
    }

    /// Every interlock healthy, or a refusal naming the open ones (bits of [`Interlocks`]).
    fn require_interlocks(&self) -> Result<(), Refusal> {
        if self.interlocks.healthy(Interlocks::ALL) {
            return Ok(());
        }
        Err(Refusal {
            code: ErrorCode::InterlockOpen,
            detail: u32::from(!self.interlocks.0 & Interlocks::ALL),
        })
    }

    /// The robot controller commanding: motion is about to be asked of it.
    fn require_commanding(&self) -> Result<(), Refusal> {
        if self.robot.is_some_and(|r| r.commanding()) {
            Ok(())
        } else {
            Err(Refusal::of(ErrorCode::RobotNotCommanding))
        }
    }

    /// The controller's commanded step (`sendPeriod x receiveMultiplier`) inside the configured
    /// range: the step, or a refusal with the step (ms) as its detail.
    fn require_timing(&self) -> Result<u32, Refusal> {
        let step = self.robot.map_or(0, |r| r.step_ms());
        let [low, high] = self.limits.command_step_ms;
        if (low..=high).contains(&step) {
            Ok(step)
        } else {
            Err(Refusal {
                code: ErrorCode::RobotTimingOutOfRange,
                detail: step,
            })
        }
    }

    fn require_plan(&self, plan_id: u32) -> Result<(), Refusal> {
        match self.loaded {
            Some((plan, _)) if plan.plan_id == plan_id => Ok(()),
            Some(_) => Err(Refusal::of(ErrorCode::PlanIdMismatch)),
            None => Err(Refusal::of(ErrorCode::NoPlanLoaded)),
        }
    }

    /// Checks the digest and begins the whole-plan validation, which [`Machine::poll`] runs a
    /// slice per cycle; a digest or parameter failure is the verdict at once.
    fn verify(&mut self, plan: &PlanRef, check_only: bool) {
        let begun = self
            .store
            .finish(plan)
            .map_err(|e| Rejection {
                code: e.code,
                point_index: e.index,
            })
            .and_then(|()| match self.store.parameters() {
                Some(p) => Validation::begin(p, self.store.points(), &self.limits),
                None => Err(Rejection {
                    code: ErrorCode::NoPlanHeader,
                    point_index: None,
                }),
            });
        let pending = |validation| PendingVerdict {
            plan: *plan,
            check_only,
            validation,
        };
        match begun {
            Ok(validation) => {
                self.validating = Some(pending(validation));
                self.enter(ApplianceState::Validating);
            }
            Err(rejection) => self.conclude(*plan, check_only, Err(rejection)),
        }
    }

    /// One slice of the validation in progress; its verdict when it ends.
    fn step_validation(&mut self) {
        let Some(mut pending) = self.validating.take() else {
            return;
        };
        let budget = self.validation_budget as usize;
        match pending
            .validation
            .step(self.store.points(), &self.limits, &self.arm, budget)
        {
            Some(outcome) => self.conclude(pending.plan, pending.check_only, outcome),
            None => self.validating = Some(pending),
        }
    }

    /// The verdict: a passing commit loads the plan, a failing one clears the store; a check
    /// returns to receiving either way (nothing loaded, nothing armed).
    fn conclude(&mut self, plan: PlanRef, check_only: bool, outcome: Result<Summary, Rejection>) {
        let rejection = outcome.err();
        match (check_only, outcome) {
            (false, Ok(summary)) => {
                self.loaded = Some((plan, summary));
                self.emit(EventKind::PlanAccepted(plan));
                self.enter(ApplianceState::Loaded);
            }
            (false, Err(rejection)) => {
                self.store.clear();
                self.emit(EventKind::PlanRejected { plan, rejection });
                self.enter(ApplianceState::Idle);
            }
            (true, _) => self.enter(ApplianceState::Receiving),
        }
        self.verdict = Some(PlanVerdict {
            plan,
            check_only,
            rejection,
        });
    }

    /// Clears a latched fault when its cause has cleared and every interlock is healthy.
    fn reset(&mut self) -> Result<(), Refusal> {
        let Some(fault) = self.fault.filter(|_| self.latched()) else {
            return Err(Refusal::of(ErrorCode::WrongState));
        };
        let cleared = self.interlocks.healthy(Interlocks::ALL)
            && signal_of(fault).is_none_or(|s| self.interlocks.healthy(s))
            && self.spindle.stopped()
            && !self.disk_failed;
        if !cleared {
            return Err(Refusal {
                code: ErrorCode::CauseNotCleared,
                detail: u32::from(!self.interlocks.0 & Interlocks::ALL),
            });
        }
        self.fault = None;
        self.emit(EventKind::FaultCleared(fault));
        self.pace.refill();
        self.loaded = None;
        self.store.clear();
        // The robot keeps holding the last command: a reset moves nothing.
        self.motion = Motion::None;
        self.enter(ApplianceState::Idle);
        Ok(())
    }

    /// The status report.
    pub fn status(&self, inputs: &Inputs) -> Status {
        let tcp = self.current_tcp();
        let axis: Vector3<f32> = tcp.axis.cast();
        Status {
            time_ms: self.now_ms,
            state: self.state,
            interlocks: self.interlocks,
            spindle: SpindleStatus {
                commanded_rpm: self.spindle.commanded_rpm(),
                actual_rpm: inputs.io.spindle_rpm,
                at_speed: self.spindle.in_band(inputs.io.spindle_rpm),
            },
            progress: Progress {
                plan_id: self.loaded.map_or(0, |(p, _)| p.plan_id),
                point_index: self.progress_index as u32,
                point_count: self.store.points().len() as u32,
            },
            tcp: TcpPose {
                position_mm: [
                    tcp.position.x as f32,
                    tcp.position.y as f32,
                    tcp.position.z as f32,
                ],
                axis: [axis.x, axis.y, axis.z],
            },
            active_fault: self.fault,
        }
    }
}
