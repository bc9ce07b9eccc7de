//! The appliance's state as a type that carries each state's data: a loaded plan exactly in the
//! states that may cut it, the controller's step exactly while armed or moving, the motion in
//! progress exactly while the tool or the spindle moves, the point to resume from exactly while
//! held. The reported [`ApplianceState`] is derived from it ([`Mode::state`]), never stored
//! beside it.

use kerf_protocol::link::message::ApplianceState;

use super::kinematics::TcpState;
use super::motion::{Line, PathFollower};
use super::plan_lifecycle::{LoadedPlan, Validating};

/// What the appliance is doing, with what it needs to do it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Mode {
    /// A fault latched: spindle off, motion frozen until an authenticated reset; `estop` for the
    /// e-stop chain (it stays the state whatever latches after it). The plan that was loaded, if
    /// any, is kept for the status until the reset drops it.
    Latched {
        /// The e-stop chain opened.
        estop: bool,
        /// The plan loaded when the fault latched.
        plan: Option<LoadedPlan>,
    },
    /// No plan.
    Idle,
    /// A plan's chunks arriving.
    Receiving,
    /// The received plan being validated, a slice per cycle.
    Validating(Validating),
    /// A validated plan, ready to arm.
    Loaded(LoadedPlan),
    /// Armed at the controller's commanded step (`sendPeriod x receiveMultiplier`), ms.
    Armed {
        /// The plan.
        plan: LoadedPlan,
        /// The step armed with: it must not change until the cut ends.
        step_ms: u32,
    },
    /// The spindle or the tool moving.
    Moving {
        /// The plan.
        plan: LoadedPlan,
        /// The step armed with.
        step_ms: u32,
        /// The motion in progress.
        motion: Motion,
    },
    /// Stopped by a hold, out of the part, the spindle off; a resume re-approaches `resume`.
    Held {
        /// The plan.
        plan: LoadedPlan,
        /// The point where the cut stopped.
        resume: usize,
    },
    /// The plan cut to its end.
    Done(LoadedPlan),
}

/// The motion in progress.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Motion {
    /// The spindle coming up to speed, then the approach to point `from` (`resuming`: after a
    /// hold).
    SpinUp {
        /// The point the cut starts or resumes at.
        from: usize,
        /// A resume after a hold.
        resuming: bool,
    },
    /// Straight moves (`line`, then on to each of `next` in turn): up along the current tool
    /// axis out of any kerf the tool stands in, across to above the point along its axis, down
    /// onto it; then the cut from it.
    Approach {
        /// The move under way.
        line: Line,
        /// The moves after it.
        next: [Option<TcpState>; 2],
        /// The point the cut goes on from.
        from: usize,
    },
    /// Along the path up to `end` (exclusive): the next transfer's point, or the plan's end;
    /// `stopping`: decelerating on the path for a hold.
    Path {
        /// The interpolator.
        follower: PathFollower,
        /// The stretch's end.
        end: usize,
        /// A hold decelerating on the path.
        stopping: bool,
    },
    /// Straight up along the tool axis, then the spindle off.
    Retract {
        /// The move.
        line: Line,
        /// Where the machine goes once the spindle has stopped.
        then: AfterStop,
    },
    /// Waiting for the spindle to stop.
    Spindown {
        /// Where the machine goes then.
        then: AfterStop,
    },
}

/// Where a motion that ends with the spindle stopped leads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AfterStop {
    /// Held, to resume at point `resume`.
    Held {
        /// The point where the cut stopped.
        resume: usize,
    },
    /// The cut is complete.
    Done,
    /// Aborted: the plan is dropped.
    Unload,
    /// The disk failed: the fault latches.
    Fault,
}

impl Mode {
    /// The state reported to the host and in the event log.
    pub fn state(&self) -> ApplianceState {
        use ApplianceState as S;
        match self {
            Mode::Latched { estop: true, .. } => S::EStop,
            Mode::Latched { estop: false, .. } => S::Fault,
            Mode::Idle => S::Idle,
            Mode::Receiving => S::Receiving,
            Mode::Validating(_) => S::Validating,
            Mode::Loaded(_) => S::Loaded,
            Mode::Armed { .. } => S::Armed,
            Mode::Held { .. } => S::Held,
            Mode::Done(_) => S::Done,
            Mode::Moving { motion, .. } => match motion {
                Motion::SpinUp {
                    resuming: false, ..
                } => S::SpindleRamp,
                Motion::SpinUp { resuming: true, .. } => S::Resuming,
                Motion::Approach { .. } => S::Approach,
                Motion::Path {
                    stopping: false, ..
                } => S::Cutting,
                Motion::Path { stopping: true, .. } => S::Holding,
                Motion::Retract {
                    then: AfterStop::Held { .. },
                    ..
                }
                | Motion::Spindown {
                    then: AfterStop::Held { .. },
                } => S::Holding,
                Motion::Retract { .. } | Motion::Spindown { .. } => S::Retract,
            },
        }
    }

    /// A fault is latched.
    pub fn latched(&self) -> bool {
        matches!(self, Mode::Latched { .. })
    }

    /// The spindle or the tool is moving.
    pub fn moving(&self) -> bool {
        matches!(self, Mode::Moving { .. })
    }

    /// A hold would stop something: the spindle coming up, the tool on its way or cutting.
    pub fn holdable(&self) -> bool {
        matches!(
            self,
            Mode::Moving {
                motion: Motion::SpinUp { .. }
                    | Motion::Approach { .. }
                    | Motion::Path {
                        stopping: false,
                        ..
                    },
                ..
            }
        )
    }

    /// The controller's step armed with, while armed or moving.
    pub fn armed_step_ms(&self) -> Option<u32> {
        match self {
            Mode::Armed { step_ms, .. } | Mode::Moving { step_ms, .. } => Some(*step_ms),
            _ => None,
        }
    }

    /// The motion in progress, while moving.
    pub fn motion(&self) -> Option<Motion> {
        match self {
            Mode::Moving { motion, .. } => Some(*motion),
            _ => None,
        }
    }

    /// Replaces the motion in progress with `next` (while moving: the plan and the armed step
    /// stay; in any other mode nothing changes).
    pub fn set_motion(&mut self, next: Motion) {
        if let Mode::Moving { motion, .. } = self {
            *motion = next;
        }
    }

    /// The loaded plan, in the states that have one.
    pub fn plan(&self) -> Option<&LoadedPlan> {
        match self {
            Mode::Latched { plan, .. } => plan.as_ref(),
            Mode::Loaded(plan)
            | Mode::Done(plan)
            | Mode::Armed { plan, .. }
            | Mode::Moving { plan, .. }
            | Mode::Held { plan, .. } => Some(plan),
            Mode::Idle | Mode::Receiving | Mode::Validating(_) => None,
        }
    }
}
