//! The appliance's state machine, driven by time and inputs only.
//!
//! Each FRI cycle the process calls [`Machine::poll`] with the cart's I/O, the spindle drive and
//! the robot's latest monitoring data, and sends what [`Outputs`] says: the spindle enable and
//! speed, and the joint command. Host messages that passed the link's checks (framing,
//! authentication, replay) go to [`Machine::handle`]. Nothing here blocks, allocates or panics.
//!
//! States (see the README's diagram): boot latched in `Fault(PowerOn)`; an authenticated reset
//! with every interlock healthy leads to `Idle`, and nothing starts by itself after it.
//! `Idle -> Receiving -> Validating -> Loaded` (commit: the digest, then the whole-plan
//! validation, a bounded slice of points per cycle; the verdict is taken with
//! [`Machine::take_verdict`]) `-> Armed` (arm,
//! interlocks and robot commanding) `-> SpindleRamp` (start) `-> Approach -> Cutting -> Retract ->
//! Done`. A hold (operator, or the host's heartbeat lost) decelerates on the path, retracts along
//! the tool axis, then stops the spindle (`Holding -> Held`); a resume spins up, waits for speed and
//! re-approaches the point where the cut stopped (`Resuming -> Approach -> Cutting`). Abort retracts
//! and unloads. Any latched fault freezes the motion command and disables the spindle in the cycle
//! it is seen (`Fault`, or `EStop` for the e-stop chain).

use heapless::Deque;
use kerf_protocol::link::codes::{ErrorCode, FaultCode};
use kerf_protocol::link::message::{
    ApplianceState, Event, EventKind, HostMessage, Interlocks, PlanRef, PlanVerdict, Progress,
    Rejection, SpindleStatus, Status, TcpPose,
};
use nalgebra::Vector3;

use super::interlocks::{first_fault, signal_of};
use super::kinematics::{Arm, IkTolerance, JOINTS, Joints, READY, TcpState, VELOCITY_LIMIT_DEG_S};
use super::limits::Limits;
use super::motion::{Line, PathFollower, Profile};
use super::spindle::{Spindle, SpindleEvent};
use super::store::Store;
use super::validate::{Summary, Validation, target};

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

/// The robot controller's latest monitoring data.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotInputs {
    /// Measured joint positions, radians.
    pub measured: Joints,
    /// The FRI session is COMMANDING_ACTIVE.
    pub commanding: bool,
    /// Connection quality is GOOD or EXCELLENT.
    pub quality_good: bool,
    /// Safety state NORMAL_OPERATION and drives on.
    pub safety_ok: bool,
    /// When it arrived, ms.
    pub received_ms: u64,
}

/// Everything the core reads in a cycle.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Inputs {
    /// Cart I/O and spindle drive.
    pub io: IoInputs,
    /// Robot (`None`: no monitoring message yet).
    pub robot: Option<RobotInputs>,
}

impl Inputs {
    /// A cell where everything is fine at `now_ms`: I/O closed and fresh, the robot at `measured`,
    /// commanding with good quality and no safety stop (for the simulator, tests and benches).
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
                commanding: true,
                quality_good: true,
                safety_ok: true,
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
    /// Joint command for the robot (`None`: nothing to command; the FRI client then repeats the
    /// measured position).
    pub joints: Option<Joints>,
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
    /// Along the path.
    Path(PathFollower),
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
    measured: Option<Joints>,
    robot_received_ms: Option<u64>,
    robot_commanding: bool,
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
            measured: None,
            robot_received_ms: None,
            robot_commanding: false,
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
        if to != self.state {
            let from = self.state;
            self.state = to;
            self.emit(EventKind::StateChanged { from, to });
        }
    }

    /// Latches `fault`: spindle off, motion frozen, now.
    fn latch(&mut self, fault: FaultCode) {
        if self.fault.is_none() {
            self.fault = Some(fault);
            self.emit(EventKind::FaultRaised(fault));
        }
        self.spindle.stop(self.now_ms);
        self.motion = Motion::None;
        self.hold_requested = false;
        if let Some(pending) = self.validating.take() {
            let rejection = Rejection {
                code: ErrorCode::FaultLatched,
                point_index: None,
            };
            self.conclude(pending.plan, pending.check_only, Err(rejection));
        }
        let to = if fault == FaultCode::EStop {
            ApplianceState::EStop
        } else {
            ApplianceState::Fault
        };
        self.enter(to);
    }

    fn evaluate_interlocks(&self, inputs: &Inputs, now_ms: u64) -> Interlocks {
        let l = &self.limits;
        let fresh = |t: u64, timeout: u32| now_ms.saturating_sub(t) <= u64::from(timeout);
        let io_alive = inputs
            .io
            .received_ms
            .is_some_and(|t| fresh(t, l.io_timeout_ms));
        let robot = inputs
            .robot
            .filter(|r| fresh(r.received_ms, l.robot_timeout_ms));
        let bits = [
            (Interlocks::ESTOP_CHAIN, io_alive && inputs.io.estop_closed),
            (Interlocks::GUARD_CLOSED, io_alive && inputs.io.guard_closed),
            (Interlocks::CLAMPED, io_alive && inputs.io.clamped),
            (Interlocks::TOOL_PRESENT, io_alive && inputs.io.tool_present),
            (
                Interlocks::SPINDLE_DRIVE_OK,
                io_alive && inputs.io.spindle_drive_ok,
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

    /// States a hold can stop: the spindle running or coming up, the tool on its way or cutting.
    fn holdable(&self) -> bool {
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

    /// The current TCP from the last command (or the measured joints).
    fn current_tcp(&self) -> TcpState {
        let q = self.commanded.or(self.measured).unwrap_or(READY);
        self.arm.tcp(&q)
    }

    /// One control cycle. The motion advances one cycle per new monitoring message from the
    /// robot (a new `received_ms`): the controller sets the pace, as in FRI, and a cycle without
    /// one holds the last command instead of running ahead of the arm.
    pub fn poll(&mut self, now_ms: u64, inputs: &Inputs) -> Outputs {
        self.now_ms = now_ms;
        self.interlocks = self.evaluate_interlocks(inputs, now_ms);
        let fresh = inputs
            .robot
            .is_some_and(|r| self.robot_received_ms != Some(r.received_ms));
        if let Some(r) = inputs.robot {
            self.measured = Some(r.measured);
            self.robot_received_ms = Some(r.received_ms);
        }
        self.robot_commanding = inputs.robot.is_some_and(|r| r.commanding);
        if !self.latched() {
            if let Some(fault) = first_fault(self.interlocks) {
                self.latch(fault);
            } else if self.moving() && !inputs.robot.is_some_and(|r| r.commanding) {
                self.latch(FaultCode::RobotNotCommanding);
            } else if self.moving() && self.following_error(inputs) {
                self.latch(FaultCode::FollowingError);
            }
        }
        if !self.latched() && !self.interlocks.healthy(Interlocks::HOST_HEARTBEAT) {
            self.hold_requested |= self.holdable();
        }
        self.supervise_spindle(inputs.io.spindle_rpm);
        self.step_validation();
        if !self.latched() && fresh {
            // Standing still is commanding where the robot is.
            self.commanded = self.commanded.or(self.measured);
            self.step_motion();
        }
        Outputs {
            spindle_enable: self.spindle.enabled(),
            spindle_rpm: self.spindle.commanded_rpm(),
            joints: if inputs.robot.is_some_and(|r| r.commanding) {
                self.commanded
            } else {
                None
            },
            state: self.state,
        }
    }

    fn following_error(&self, inputs: &Inputs) -> bool {
        let (Some(r), Some(c)) = (inputs.robot, self.commanded) else {
            return false;
        };
        let limit = self.limits.following_error_deg.to_radians();
        (0..JOINTS).any(|k| (r.measured[k] - c[k]).abs() > limit)
    }

    fn supervise_spindle(&mut self, rpm: u32) {
        match self.spindle.update(rpm, self.now_ms) {
            SpindleEvent::RampTimeout if !self.latched() => {
                self.latch(FaultCode::SpindleNotAtSpeed)
            }
            SpindleEvent::Stalled if !self.latched() => self.latch(FaultCode::SpindleStall),
            SpindleEvent::SpindownTimeout => {
                // Latch even when already latched for another cause: the spindle is still
                // turning. The first fault stays the reported one.
                self.latch(FaultCode::SpindleSpindownTimeout);
            }
            _ => {}
        }
    }

    /// Commands joints for `pose`, within the velocity limits; latches `InternalLimit` otherwise.
    fn command(&mut self, pose: &TcpState) -> bool {
        let seed = self.commanded.or(self.measured).unwrap_or(READY);
        let tol = IkTolerance {
            max_iterations: 12,
            ..IkTolerance::default()
        };
        let dt = f64::from(self.limits.cycle_ms) / 1000.0;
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

    fn approach_to(&mut self, index: usize) {
        let Some(point) = self.store.points().get(index) else {
            return;
        };
        let first = target(point);
        let above = TcpState {
            position: first.position + first.axis * self.limits.approach_mm,
            axis: first.axis,
        };
        // A tool that a fault stopped inside the part (then reset) leaves along its own axis,
        // through the kerf it cut, before it moves across: never sideways through the part.
        let from = self.current_tcp();
        let clear = TcpState {
            position: from.position + from.axis * self.limits.approach_mm,
            axis: from.axis,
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

    fn step_motion(&mut self) {
        let dt = f64::from(self.limits.cycle_ms) / 1000.0;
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
                if !self.command(&pose) {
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
                        Motion::Path(PathFollower::new(from_index))
                    }
                };
            }
            Motion::Path(mut follower) => {
                let stopping = self.state == ApplianceState::Holding;
                let feed = self.plan_feed();
                let step = follower.step(self.store.points(), dt, feed, accel, stopping);
                if !self.command(&step.pose) {
                    return;
                }
                self.progress_index = step.index;
                self.motion = Motion::Path(follower);
                if step.done {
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
                if !self.command(&pose) {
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
                    if then == ApplianceState::Idle {
                        self.loaded = None;
                        self.store.clear();
                    }
                    self.enter(then);
                }
            }
        }
    }

    /// Handles a host command that passed the link's checks.
    pub fn handle(&mut self, message: &HostMessage, now_ms: u64) -> Result<(), Refusal> {
        self.now_ms = now_ms;
        // Any command from the host is a sign of life.
        self.last_host_ms = Some(now_ms);
        self.interlocks.0 |= Interlocks::HOST_HEARTBEAT;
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
        if self.robot_commanding {
            Ok(())
        } else {
            Err(Refusal::of(ErrorCode::RobotNotCommanding))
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
            && self.spindle.phase() == super::spindle::Phase::Off;
        if !cleared {
            return Err(Refusal {
                code: ErrorCode::CauseNotCleared,
                detail: u32::from(!self.interlocks.0 & Interlocks::ALL),
            });
        }
        self.fault = None;
        self.emit(EventKind::FaultCleared(fault));
        self.loaded = None;
        self.store.clear();
        self.commanded = None;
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
