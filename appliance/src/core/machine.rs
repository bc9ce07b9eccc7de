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
//!
//! The machine ties the concerns together; each lives in its own module: the interlocks'
//! supervision ([`super::interlocks::Supervisor`]), the plan's lifecycle
//! ([`super::plan_lifecycle`]), the spindle ([`super::spindle`]), the interpolation
//! ([`super::motion`]). The state is one value of [`Mode`], which carries each state's data, and
//! every change of it is one `StateChanged` event.

use core::borrow::BorrowMut;

use kerf_protocol::link::codes::{ErrorCode, FaultCode};
use kerf_protocol::link::message::{
    ApplianceState, Event, EventKind, HostMessage, Interlocks, PlanVerdict, Progress,
    SpindleStatus, Status, TcpPose,
};
use kerf_protocol::link::toolpath::QuantizedPoint;
use nalgebra::Vector3;

use super::events::EventQueue;
use super::interface::{Inputs, Outputs, Refusal, RobotInputs};
use super::interlocks::{Supervisor, first_fault, signal_of};
use super::kinematics::{Arm, JOINTS, Joints, TcpState, VELOCITY_LIMIT_DEG_S};
use super::limits::Limits;
use super::mode::{AfterStop, Mode, Motion};
use super::motion::{Line, PathFollower, Profile, over_safe_plane, retracted, stretch_end};
use super::plan_lifecycle::{Committed, Concluded, LoadedPlan, PlanLifecycle};
use super::robot_pace::{Arrival, RobotPace};
use super::spindle::{Phase, Spindle, SpindleEvent};
use super::store::Store;
use super::validate::{self, target};

/// The appliance core. The toolpath store `S` is the caller's: a `&'static mut Store` on a
/// microcontroller, a `Box<Store>` in a process (about 330 kB: never on a stack).
#[derive(Debug)]
pub struct Machine<S> {
    limits: Limits,
    arm: Arm,
    mode: Mode,
    /// The first fault since the last reset: the latched one, or the failed disk whose retract
    /// is under way.
    fault: Option<FaultCode>,
    /// The disk failed: no reset until a restart.
    disk_failed: bool,
    plans: PlanLifecycle<S>,
    supervisor: Supervisor,
    spindle: Spindle,
    /// The last joint command of this commanding session.
    commanded: Option<Joints>,
    /// The last new monitoring message.
    robot: Option<RobotInputs>,
    pace: RobotPace,
    /// The point the cut last commanded.
    progress_index: usize,
    /// The state the last `StateChanged` event reported.
    reported: ApplianceState,
    events: EventQueue,
    now_ms: u64,
}

impl<S: BorrowMut<Store>> Machine<S> {
    /// A machine just powered on, its toolpath store `store` (cleared): latched in
    /// `Fault(PowerOn)`.
    pub fn new(limits: Limits, store: S) -> Self {
        let mut m = Self {
            arm: limits.arm(),
            spindle: Spindle::new(
                limits.spindle_tolerance,
                limits.spindle_ramp_timeout_ms,
                limits.spindown_timeout_ms,
            ),
            mode: Mode::Latched {
                estop: false,
                plan: None,
            },
            fault: None,
            disk_failed: false,
            plans: PlanLifecycle::new(store, limits.validation_points_per_cycle),
            limits,
            supervisor: Supervisor::new(),
            commanded: None,
            robot: None,
            pace: RobotPace::new(),
            progress_index: 0,
            reported: ApplianceState::Fault,
            events: EventQueue::new(),
            now_ms: 0,
        };
        m.latch(FaultCode::PowerOn);
        m
    }

    /// The state.
    pub fn state(&self) -> ApplianceState {
        self.mode.state()
    }

    /// The latched fault.
    pub fn fault(&self) -> Option<FaultCode> {
        self.fault
    }

    /// The interlocks as last evaluated.
    pub fn interlocks(&self) -> Interlocks {
        self.supervisor.interlocks()
    }

    /// The loaded plan and what validation found.
    pub fn loaded(&self) -> Option<&LoadedPlan> {
        self.mode.plan()
    }

    /// The points in the toolpath store (the loaded plan's, once one is loaded).
    pub fn stored_points(&self) -> &[QuantizedPoint] {
        self.plans.points()
    }

    /// The limits.
    pub fn limits(&self) -> &Limits {
        &self.limits
    }

    /// Sets the points validated per cycle from the next poll on, between 1 and the limit's
    /// `validation_points_per_cycle`: a process whose build or CPU is slower than the limit
    /// assumes lowers it so that a slice fits its cycle.
    pub fn set_validation_budget(&mut self, points: u32) {
        self.plans.set_budget(points);
    }

    /// The verdict on the last committed or checked plan, once (the session sends it to the host).
    pub fn take_verdict(&mut self) -> Option<PlanVerdict> {
        self.plans.take_verdict()
    }

    /// The next event, oldest first.
    pub fn pop_event(&mut self) -> Option<Event> {
        self.events.pop()
    }

    /// Events dropped because the queue was full (the numbers show the gap too).
    pub fn events_dropped(&self) -> u32 {
        self.events.dropped()
    }

    /// Whether a hold would stop something now: the spindle running or coming up, the tool on its
    /// way or cutting.
    pub fn holdable(&self) -> bool {
        self.mode.holdable()
    }

    /// The controller's pace: duplicates, repeated and out-of-order counters, and how many
    /// datagrams it ignored for them.
    pub fn robot_pace(&self) -> &RobotPace {
        &self.pace
    }

    fn emit(&mut self, kind: EventKind) {
        self.events.push(kind, self.now_ms);
    }

    /// Reports a change of state since the last report: every public entry point ends with it.
    fn settle(&mut self) {
        let to = self.mode.state();
        if to != self.reported {
            let from = self.reported;
            self.reported = to;
            self.emit(EventKind::StateChanged { from, to });
        }
    }

    /// Latches `fault`: spindle off, motion frozen, now.
    fn latch(&mut self, fault: FaultCode) {
        self.raise(fault);
        let estop = fault == FaultCode::EStop || self.mode.state() == ApplianceState::EStop;
        let plan = self.mode.plan().copied();
        self.mode = Mode::Latched { estop, plan };
    }

    /// Records `fault` (the first one stays the reported one), stops the spindle and ends any
    /// validation: what every fault does before the motion is decided.
    fn raise(&mut self, fault: FaultCode) {
        if self.fault.is_none() {
            self.fault = Some(fault);
            self.emit(EventKind::FaultRaised(fault));
        }
        self.spindle.stop(self.now_ms);
        if let Mode::Validating(validating) = self.mode {
            let concluded = self.plans.abandon(validating);
            self.concluded(concluded);
        }
    }

    /// The disk failed (the event log or the authentication counter could not be written): the
    /// robot and the cart still work, so the spindle stops at once, a tool on its way or in the
    /// part retracts along its axis, and `StorageFailed` latches once it is clear (at once when
    /// nothing moves). No reset clears it: the appliance must restart on a working disk.
    pub fn storage_failed(&mut self, now_ms: u64) {
        self.now_ms = now_ms;
        self.disk_failed = true;
        if self.mode.latched() || self.fault.is_some() {
            return;
        }
        self.raise(FaultCode::StorageFailed);
        match self.mode.motion() {
            Some(Motion::Retract { line, .. }) => self.mode.set_motion(Motion::Retract {
                line,
                then: AfterStop::Fault,
            }),
            Some(Motion::Spindown { .. }) => self.mode.set_motion(Motion::Spindown {
                then: AfterStop::Fault,
            }),
            Some(_) => self.mode.set_motion(self.retract(AfterStop::Fault)),
            None => {
                let plan = self.mode.plan().copied();
                self.mode = Mode::Latched { estop: false, plan };
            }
        }
        self.settle();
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
            .unwrap_or(self.arm.ready);
        self.arm.tcp(&q)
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
        } else if self
            .mode
            .armed_step_ms()
            .is_some_and(|armed| armed != r.step_ms())
        {
            Some(FaultCode::RobotTimingChanged)
        } else if self.mode.moving() && !r.commanding() {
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
        let interlocks =
            self.supervisor
                .evaluate(&self.limits, &inputs.io, self.robot.as_ref(), now_ms);
        if !self.mode.latched()
            && let Some(fault) = first_fault(interlocks).or(robot_fault)
        {
            self.latch(fault);
        }
        if !interlocks.contains(Interlocks::HOST_HEARTBEAT) {
            self.hold();
        }
        self.supervise_spindle(inputs.io.spindle_rpm);
        self.step_validation();
        if let Some(step_ms) = step {
            self.step_motion(f64::from(step_ms) / 1000.0);
        }
        self.settle();
        Outputs {
            spindle_enable: self.spindle.enabled(),
            spindle_rpm: self.spindle.commanded_rpm(),
            joints: if self.robot.is_some_and(|r| r.commanding()) {
                self.commanded
            } else {
                None
            },
            answer,
            state: self.mode.state(),
        }
    }

    fn supervise_spindle(&mut self, rpm: u32) {
        let latched = self.mode.latched();
        match self.spindle.update(rpm, self.now_ms) {
            SpindleEvent::RampTimeout if !latched => self.latch(FaultCode::SpindleNotAtSpeed),
            SpindleEvent::Stalled if !latched => self.latch(FaultCode::SpindleStall),
            SpindleEvent::Overspeed if !latched => self.latch(FaultCode::SpindleOverspeed),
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
        let seed = self.holding().unwrap_or(self.arm.ready);
        match self.arm.cycle_joints(pose, &seed, dt) {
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
        self.plans
            .parameters()
            .map_or(self.limits.feed_mm_s[0], |p| f64::from(p.feed_mm_s))
    }

    /// The approach to point `index`, or `None` with `InternalLimit` latched.
    fn approach_to(&mut self, index: usize) -> Option<Motion> {
        // Validation refused a plan without a safe plane, and every point whose axis does not rise
        // toward it: should either be missing, the machine stops rather than move. The tool goes
        // up along its own axis first: a tool that a fault stopped inside the part, then reset,
        // comes out through the kerf it cut.
        let from = self.current_tcp();
        let legs = self
            .plans
            .parameters()
            .and_then(validate::safe_plane)
            .zip(self.plans.points().get(index))
            .and_then(|(plane, point)| {
                over_safe_plane(&from, &target(point), plane, self.limits.approach_mm)
            });
        let Some([clear, above, first]) = legs else {
            self.latch(FaultCode::InternalLimit);
            return None;
        };
        Some(Motion::Approach {
            line: Line::new(
                from,
                clear,
                Profile::REST,
                self.limits.rapid_turn_mm_per_rad(),
            ),
            next: [Some(above), Some(first)],
            from: index,
        })
    }

    /// The retract along the tool axis from where the robot holds, then `then`.
    fn retract(&self, then: AfterStop) -> Motion {
        let from = self.current_tcp();
        let to = retracted(&from, self.limits.retract_mm);
        Motion::Retract {
            line: Line::new(from, to, Profile::REST, self.limits.rapid_turn_mm_per_rad()),
            then,
        }
    }

    /// A hold (operator, or the host's heartbeat lost), when one would stop something: the
    /// spindle coming up or the tool on its way retracts at once, a cut decelerates on the path.
    fn hold(&mut self) {
        let motion = match self.mode.motion() {
            Some(Motion::SpinUp { from, .. } | Motion::Approach { from, .. }) => {
                self.retract(AfterStop::Held { resume: from })
            }
            Some(Motion::Path {
                follower,
                end,
                stopping: false,
            }) => Motion::Path {
                follower,
                end,
                stopping: true,
            },
            _ => return,
        };
        self.mode.set_motion(motion);
    }

    /// An abort: a moving tool retracts and the plan is then dropped (a disk failure's retract
    /// still ends latched); a standing one drops the plan at once.
    fn abort(&mut self) {
        let motion = match self.mode.motion() {
            Some(Motion::Retract { line, then }) if then != AfterStop::Fault => Motion::Retract {
                line,
                then: AfterStop::Unload,
            },
            Some(Motion::Spindown { then }) if then != AfterStop::Fault => Motion::Spindown {
                then: AfterStop::Unload,
            },
            Some(Motion::Retract { .. } | Motion::Spindown { .. }) => return,
            Some(_) => self.retract(AfterStop::Unload),
            None if self.mode.latched() => return,
            None => {
                self.plans.unload();
                self.mode = Mode::Idle;
                return;
            }
        };
        self.mode.set_motion(motion);
    }

    /// One step of `dt` seconds along the motion in progress.
    fn step_motion(&mut self, dt: f64) {
        let (Some(motion), Some(&plan)) = (self.mode.motion(), self.mode.plan()) else {
            return;
        };
        let accel = self.limits.path_accel_mm_s2;
        let rapid = self.limits.rapid_feed_mm_s;
        let next = match motion {
            Motion::SpinUp { from, .. } => {
                if self.spindle.phase() != Phase::AtSpeed {
                    return;
                }
                self.approach_to(from)
            }
            Motion::Approach {
                mut line,
                next,
                from,
            } => {
                let (pose, done) = line.step(dt, rapid, accel);
                if !self.command(&pose, dt) {
                    return;
                }
                Some(match (done, next) {
                    (false, _) => Motion::Approach { line, next, from },
                    (true, [Some(to), later]) => Motion::Approach {
                        line: Line::new(
                            pose,
                            to,
                            Profile::REST,
                            self.limits.rapid_turn_mm_per_rad(),
                        ),
                        next: [later, None],
                        from,
                    },
                    (true, [None, _]) => Motion::Path {
                        follower: PathFollower::new(from),
                        end: stretch_end(self.plans.points(), from),
                        stopping: false,
                    },
                })
            }
            Motion::Path {
                mut follower,
                end,
                stopping,
            } => {
                let feed = self.plan_feed();
                let stretch = self.plans.points().get(..end).unwrap_or(&[]);
                let turn = self.limits.turn_mm_per_rad(feed);
                let step = follower.step(stretch, dt, feed, accel, turn, stopping);
                if !self.command(&step.pose, dt) {
                    return;
                }
                self.progress_index = step.index;
                if step.done && end >= self.plans.points().len() {
                    self.emit(EventKind::CutComplete {
                        plan_id: plan.plan.plan_id,
                    });
                    Some(self.retract(AfterStop::Done))
                } else if stopping && (step.done || step.at_rest) {
                    let resume = if step.done { end } else { follower.index() };
                    Some(self.retract(AfterStop::Held { resume }))
                } else if step.done {
                    // The stretch ends; the next begins after a transfer over the safe plane.
                    self.approach_to(end)
                } else {
                    Some(Motion::Path {
                        follower,
                        end,
                        stopping,
                    })
                }
            }
            Motion::Retract { mut line, then } => {
                let (pose, done) = line.step(dt, rapid, accel);
                if !self.command(&pose, dt) {
                    return;
                }
                if done {
                    self.spindle.stop(self.now_ms);
                    Some(Motion::Spindown { then })
                } else {
                    Some(Motion::Retract { line, then })
                }
            }
            Motion::Spindown { then } => {
                if self.spindle.phase() != Phase::Off {
                    return;
                }
                self.mode = match then {
                    AfterStop::Held { resume } => Mode::Held { plan, resume },
                    AfterStop::Done => Mode::Done(plan),
                    AfterStop::Unload => {
                        self.plans.unload();
                        Mode::Idle
                    }
                    AfterStop::Fault => Mode::Latched {
                        estop: false,
                        plan: Some(plan),
                    },
                };
                return;
            }
        };
        // `None`: the step latched a fault, which is the mode now.
        if let Some(motion) = next {
            self.mode.set_motion(motion);
        }
    }

    /// The authenticated host is alive at `now_ms` (the link session calls it for every frame on
    /// an authenticated session): the dead-man's sign of life.
    pub fn host_alive(&mut self, now_ms: u64) {
        self.supervisor.host_alive(now_ms);
    }

    /// Handles a host command that passed the link's checks.
    pub fn handle(&mut self, message: &HostMessage, now_ms: u64) -> Result<(), Refusal> {
        self.now_ms = now_ms;
        let handled = self.decide(message);
        self.settle();
        handled
    }

    fn decide(&mut self, message: &HostMessage) -> Result<(), Refusal> {
        match message {
            HostMessage::Hello(_) | HostMessage::Heartbeat { .. } | HostMessage::GetStatus => {
                Ok(())
            }
            HostMessage::Hold => {
                self.hold();
                Ok(())
            }
            HostMessage::Abort => {
                self.abort();
                Ok(())
            }
            HostMessage::Reset => self.reset(),
            _ if self.mode.latched() => Err(Refusal::of(ErrorCode::FaultLatched)),
            HostMessage::PlanHeader(header) => {
                if !matches!(
                    self.mode,
                    Mode::Idle | Mode::Receiving | Mode::Loaded(_) | Mode::Done(_)
                ) {
                    return Err(Refusal::of(ErrorCode::WrongState));
                }
                let begun = self.plans.begin(header);
                self.mode = if begun.is_ok() {
                    Mode::Receiving
                } else {
                    Mode::Idle
                };
                begun
            }
            HostMessage::Chunk(chunk) => {
                if self.mode != Mode::Receiving {
                    return Err(Refusal::of(ErrorCode::WrongState));
                }
                self.plans.append(chunk)
            }
            HostMessage::Commit(plan) | HostMessage::Check(plan) => {
                if self.mode != Mode::Receiving {
                    return Err(Refusal::of(ErrorCode::WrongState));
                }
                let check_only = matches!(message, HostMessage::Check(_));
                match self.plans.commit(plan, check_only, &self.limits) {
                    Committed::Validating(validating) => self.mode = Mode::Validating(validating),
                    Committed::Concluded(concluded) => self.concluded(concluded),
                }
                Ok(())
            }
            HostMessage::Arm { plan_id } => {
                let Mode::Loaded(plan) = self.mode else {
                    return Err(Refusal::of(ErrorCode::WrongState));
                };
                require_plan(&plan, *plan_id)?;
                self.require_interlocks()?;
                self.require_commanding()?;
                let step_ms = self.require_timing()?;
                self.mode = Mode::Armed { plan, step_ms };
                Ok(())
            }
            HostMessage::Start { plan_id } => {
                let Mode::Armed { plan, step_ms } = self.mode else {
                    return Err(Refusal::of(ErrorCode::WrongState));
                };
                require_plan(&plan, *plan_id)?;
                self.require_interlocks()?;
                self.require_commanding()?;
                self.start_spindle();
                self.progress_index = 0;
                self.mode = Mode::Moving {
                    plan,
                    step_ms,
                    motion: Motion::SpinUp {
                        from: 0,
                        resuming: false,
                    },
                };
                Ok(())
            }
            HostMessage::Resume => {
                let Mode::Held { plan, resume } = self.mode else {
                    return Err(Refusal::of(ErrorCode::WrongState));
                };
                self.require_interlocks()?;
                self.require_commanding()?;
                let step_ms = self.require_timing()?;
                self.start_spindle();
                self.mode = Mode::Moving {
                    plan,
                    step_ms,
                    motion: Motion::SpinUp {
                        from: resume,
                        resuming: true,
                    },
                };
                Ok(())
            }
        }
    }

    fn start_spindle(&mut self) {
        let rpm = self.plans.parameters().map_or(0, |p| p.spindle_rpm);
        self.spindle.start(rpm, self.now_ms);
    }

    /// Every interlock healthy, or a refusal naming the open ones (bits of [`Interlocks`]).
    fn require_interlocks(&self) -> Result<(), Refusal> {
        if self.interlocks().is_all() {
            return Ok(());
        }
        Err(Refusal {
            code: ErrorCode::InterlockOpen,
            detail: self.supervisor.open(),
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

    /// One slice of the validation in progress; its verdict when it ends.
    fn step_validation(&mut self) {
        let Mode::Validating(mut validating) = self.mode else {
            return;
        };
        match self.plans.step(&mut validating, &self.limits, &self.arm) {
            Some(concluded) => self.concluded(concluded),
            None => self.mode = Mode::Validating(validating),
        }
    }

    /// Enters what a validation's end leads to: a passing commit loads the plan, a failing one
    /// leaves nothing; a check returns to receiving either way (nothing loaded, nothing armed).
    fn concluded(&mut self, concluded: Concluded) {
        self.mode = match concluded {
            Concluded::Loaded(loaded) => {
                self.emit(EventKind::PlanAccepted(loaded.plan));
                Mode::Loaded(loaded)
            }
            Concluded::Rejected { plan, rejection } => {
                self.emit(EventKind::PlanRejected { plan, rejection });
                Mode::Idle
            }
            Concluded::Checked => Mode::Receiving,
        };
    }

    /// Clears a latched fault when its cause has cleared and every interlock is healthy.
    fn reset(&mut self) -> Result<(), Refusal> {
        let Some(fault) = self.fault.filter(|_| self.mode.latched()) else {
            return Err(Refusal::of(ErrorCode::WrongState));
        };
        let interlocks = self.interlocks();
        let cleared = interlocks.is_all()
            && signal_of(fault).is_none_or(|s| interlocks.contains(s))
            && self.spindle.stopped()
            && !self.disk_failed;
        if !cleared {
            return Err(Refusal {
                code: ErrorCode::CauseNotCleared,
                detail: self.supervisor.open(),
            });
        }
        self.fault = None;
        self.emit(EventKind::FaultCleared(fault));
        self.pace.refill();
        self.plans.unload();
        // The robot keeps holding the last command: a reset moves nothing.
        self.mode = Mode::Idle;
        Ok(())
    }

    /// The status report.
    pub fn status(&self, inputs: &Inputs) -> Status {
        let tcp = self.current_tcp();
        let axis: Vector3<f32> = tcp.axis.cast();
        Status {
            time_ms: self.now_ms,
            state: self.mode.state(),
            interlocks: self.interlocks(),
            spindle: SpindleStatus {
                commanded_rpm: self.spindle.commanded_rpm(),
                actual_rpm: inputs.io.spindle_rpm,
                at_speed: self.spindle.in_band(inputs.io.spindle_rpm),
            },
            progress: Progress {
                plan_id: self.mode.plan().map_or(0, |p| p.plan.plan_id),
                point_index: self.progress_index as u32,
                point_count: self.plans.points().len() as u32,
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

/// The loaded plan is the one the host names.
fn require_plan(plan: &LoadedPlan, plan_id: u32) -> Result<(), Refusal> {
    if plan.plan.plan_id == plan_id {
        Ok(())
    } else {
        Err(Refusal::of(ErrorCode::PlanIdMismatch))
    }
}
