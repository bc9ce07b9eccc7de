//! A plan's motion rehearsed before it is cut: followed as the machine will follow it, cycle by
//! cycle, with a robot that is where it is commanded ([`rehearse`]), and [`check`], the whole-plan
//! validation then the rehearsal, as `kerf-appliance check-plan` and the real-anatomy study run
//! them on a plan file.

use kerf_protocol::link::message::{PlanParameters, Rejection};
use kerf_protocol::link::toolpath::QuantizedPoint;

use super::kinematics::{Arm, Joints, TcpState};
use super::limits::Limits;
use super::motion::{Line, PathFollower, Profile, over_safe_plane, retracted, stretch_end};
use super::validate::{Summary, safe_plane, target, validate};

/// What a rehearsal's motion was doing where it stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Move {
    /// Moving over the safe plane to the point (the approach, or a transfer between stretches).
    Approach,
    /// Cutting toward the point.
    Cut,
    /// Retracting from the point, the plan's last, at the end of the cut.
    Retract,
}

/// Where a rehearsal stops: the machine would latch `InternalLimit` there.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RehearsalStop {
    /// The point being approached, cut toward or retracted from.
    pub point: usize,
    /// The move under way.
    pub during: Move,
}

impl core::fmt::Display for RehearsalStop {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let during = match self.during {
            Move::Approach => "moving over the safe plane to",
            Move::Cut => "cutting toward",
            Move::Retract => "retracting from",
        };
        write!(f, "{during} point {}", self.point)
    }
}

/// Most cycles a rehearsal runs: 14 hours at 5 ms.
const MAX_REHEARSAL_CYCLES: u64 = 10_000_000;

/// A robot that is where it is commanded, stepped as the machine steps it.
struct Rehearsal<'a> {
    arm: Arm,
    limits: &'a Limits,
    dt: f64,
    joints: Joints,
    cycles: u64,
    each_cycle: &'a mut dyn FnMut(&Joints),
}

impl Rehearsal<'_> {
    /// One cycle's joints for `pose` (the machine's [`Arm::cycle_joints`]); `false` where there
    /// are none or the rehearsal ran out of cycles.
    fn command(&mut self, pose: &TcpState) -> bool {
        self.cycles += 1;
        match self.arm.cycle_joints(pose, &self.joints, self.dt) {
            Some(q) if self.cycles < MAX_REHEARSAL_CYCLES => {
                self.joints = q;
                (self.each_cycle)(&q);
                true
            }
            _ => false,
        }
    }

    /// Straight moves from where the tool stands through `poses` in turn, at the rapid feed.
    fn lines(&mut self, poses: &[TcpState]) -> bool {
        let turn = self.limits.rapid_turn_mm_per_rad();
        let mut at = self.arm.tcp(&self.joints);
        for to in poses {
            let mut line = Line::new(at, *to, Profile::REST, turn);
            loop {
                let (pose, done) = line.step(
                    self.dt,
                    self.limits.rapid_feed_mm_s,
                    self.limits.path_accel_mm_s2,
                );
                if !self.command(&pose) {
                    return false;
                }
                if done {
                    at = pose;
                    break;
                }
            }
        }
        true
    }
}

/// Follows a validated plan (`parameters`, `points`) as the machine will, with a robot that is
/// where it is commanded, cycles of `dt` seconds, from the ready posture: over the safe plane to
/// the first point, along each stretch at the plan's feed, over the safe plane to the next
/// stretch (a `TRANSFER` point starts it), and the retract at the end; each cycle through
/// [`Arm::cycle_joints`] as the machine commands it, each cycle's joints given to `each_cycle`.
/// `Err` with where a cycle has no joints (the machine would latch `InternalLimit` there) or the
/// rehearsal runs out of cycles.
pub fn rehearse(
    parameters: &PlanParameters,
    points: &[QuantizedPoint],
    limits: &Limits,
    dt: f64,
    mut each_cycle: impl FnMut(&Joints),
) -> Result<(), RehearsalStop> {
    let stop = |point, during| RehearsalStop { point, during };
    let feed = f64::from(parameters.feed_mm_s);
    let turn = limits.turn_mm_per_rad(feed);
    let mut robot = Rehearsal {
        arm: limits.arm(),
        limits,
        dt,
        joints: limits.ready,
        cycles: 0,
        each_cycle: &mut each_cycle,
    };
    let mut start = 0;
    while start < points.len() {
        let from = robot.arm.tcp(&robot.joints);
        let legs = safe_plane(parameters)
            .and_then(|plane| {
                over_safe_plane(&from, &target(&points[start]), plane, limits.approach_mm)
            })
            .ok_or(stop(start, Move::Approach))?;
        if !robot.lines(&legs) {
            return Err(stop(start, Move::Approach));
        }
        let end = stretch_end(points, start);
        let mut follower = PathFollower::new(start);
        loop {
            let step = follower.step(
                &points[..end],
                dt,
                feed,
                limits.path_accel_mm_s2,
                turn,
                false,
            );
            if !robot.command(&step.pose) {
                return Err(stop(step.index, Move::Cut));
            }
            if step.done {
                break;
            }
        }
        start = end;
    }
    let last = points.len().saturating_sub(1);
    let end = retracted(&robot.arm.tcp(&robot.joints), limits.retract_mm);
    if robot.lines(&[end]) {
        Ok(())
    } else {
        Err(stop(last, Move::Retract))
    }
}

/// What checking a plan before loading it finds: what the validation accepted it with, and
/// whether its rehearsed motion follows it to the end.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Checked {
    /// What the plan needs of the machine.
    pub summary: Summary,
    /// `Err` with where the motion would stop.
    pub motion: Result<(), RehearsalStop>,
}

/// The plan validated as the appliance validates it before loading it, with `limits`, then its
/// motion rehearsed at the cell's cycle; the validation's refusal otherwise.
pub fn check(
    parameters: &PlanParameters,
    points: &[QuantizedPoint],
    limits: &Limits,
) -> Result<Checked, Rejection> {
    let summary = validate(parameters, points, limits, &limits.arm())?;
    let dt = f64::from(limits.cycle_ms) / 1000.0;
    Ok(Checked {
        summary,
        motion: rehearse(parameters, points, limits, dt, |_| ()),
    })
}
