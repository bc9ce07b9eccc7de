//! Motion along straight moves (approach, retract) and along the stored path, at a feed with an
//! acceleration limit: each cycle the speed rises by at most `a dt`, never exceeds the feed, and
//! never exceeds `sqrt(2 a d)` with `d` the distance left, so every move ends at rest on its last
//! point. Positions are interpolated linearly, tool axes by normalized linear interpolation (the
//! stored points are at most a millimetre apart, where the difference to a slerp is negligible).
//! Along the path a segment counts for its [`segment_length`]: the tip's travel, or more where
//! the tool axis turns further than the feed carries the tip, so that the axis never turns faster
//! than the cell's `max_turn_deg_s` (round a tight corner of a bevelled outline the tip moves a
//! tenth of a millimetre while the axis swings by degrees). A straight move counts the same way:
//! an approach that turns the axis over a short chord takes the time the turn needs.

use kerf_protocol::link::toolpath::{PointFlags, QuantizedPoint};
use nalgebra::Vector3;

use super::kinematics::TcpState;
use super::validate::{MIN_AXIS_RISE, above_on_plane, target};

/// The speed law shared by every move.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Profile {
    /// Current speed, mm/s.
    pub speed_mm_s: f64,
}

impl Profile {
    /// At rest.
    pub const REST: Profile = Profile { speed_mm_s: 0.0 };

    /// The distance to travel this cycle: accelerate toward `feed`, or decelerate when `stopping`
    /// or to end at rest after `remaining_mm`.
    pub fn advance(
        &mut self,
        dt_s: f64,
        feed: f64,
        accel: f64,
        remaining_mm: f64,
        stopping: bool,
    ) -> f64 {
        let target = if stopping { 0.0 } else { feed };
        let mut v = if self.speed_mm_s < target {
            (self.speed_mm_s + accel * dt_s).min(target)
        } else {
            (self.speed_mm_s - accel * dt_s).max(target)
        };
        v = v.min(libm::sqrt(2.0 * accel * remaining_mm.max(0.0)));
        // The last cycles of a move would crawl: finish it when within one cycle's travel at the
        // acceleration step.
        let step = (v * dt_s).min(remaining_mm.max(0.0));
        if !stopping && remaining_mm - step < 0.5 * accel * dt_s * dt_s {
            self.speed_mm_s = 0.0;
            return remaining_mm.max(0.0);
        }
        self.speed_mm_s = v;
        step
    }

    /// Whether at rest.
    pub fn at_rest(&self) -> bool {
        self.speed_mm_s <= 0.0
    }
}

/// The length a path segment from `a` to `b` counts for, mm: the tip's travel, or the axis's turn
/// (radians) times `turn_mm_per_rad` where that is more. At a feed `f` with `turn_mm_per_rad =
/// f / w`, the tip moves at most at `f` and the axis turns at most at `w`; the validation times
/// each segment by the same length.
pub fn segment_length(a: &TcpState, b: &TcpState, turn_mm_per_rad: f64) -> f64 {
    let travel = (b.position - a.position).norm();
    let turn = libm::atan2(a.axis.cross(&b.axis).norm(), a.axis.dot(&b.axis));
    travel.max(turn * turn_mm_per_rad)
}

fn lerp(a: &TcpState, b: &TcpState, f: f64) -> TcpState {
    let axis = (a.axis * (1.0 - f) + b.axis * f)
        .try_normalize(1e-12)
        .unwrap_or(b.axis);
    TcpState {
        position: a.position + (b.position - a.position) * f,
        axis,
    }
}

/// A straight move between two poses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Line {
    from: TcpState,
    to: TcpState,
    length_mm: f64,
    travelled_mm: f64,
    profile: Profile,
}

impl Line {
    /// A move from `from` to `to`, starting at `profile`'s speed, its length that of
    /// [`segment_length`] with `turn_mm_per_rad`.
    pub fn new(from: TcpState, to: TcpState, profile: Profile, turn_mm_per_rad: f64) -> Self {
        Self {
            from,
            to,
            length_mm: segment_length(&from, &to, turn_mm_per_rad),
            travelled_mm: 0.0,
            profile,
        }
    }

    /// The pose after one more cycle, and whether the move is complete.
    pub fn step(&mut self, dt_s: f64, feed: f64, accel: f64) -> (TcpState, bool) {
        let remaining = self.length_mm - self.travelled_mm;
        self.travelled_mm += self.profile.advance(dt_s, feed, accel, remaining, false);
        let f = if self.length_mm > 0.0 {
            (self.travelled_mm / self.length_mm).min(1.0)
        } else {
            1.0
        };
        (lerp(&self.from, &self.to, f), f >= 1.0)
    }
}

/// Following the stored path from a point onward.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathFollower {
    /// Segment being travelled: from point `index` to `index + 1`.
    index: usize,
    /// Distance along it, mm.
    offset_mm: f64,
    profile: Profile,
}

/// Where a path step landed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathStep {
    /// The pose.
    pub pose: TcpState,
    /// The point being approached (the segment's end).
    pub index: usize,
    /// The last point was reached.
    pub done: bool,
    /// The motion came to rest (stopping, or done).
    pub at_rest: bool,
}

impl PathFollower {
    /// At rest on point `index`.
    pub fn new(index: usize) -> Self {
        Self {
            index,
            offset_mm: 0.0,
            profile: Profile::REST,
        }
    }

    /// One cycle along `points` at `feed`, each segment counted by its [`segment_length`] with
    /// `turn_mm_per_rad`; with `stopping`, decelerates to rest on the path.
    pub fn step(
        &mut self,
        points: &[QuantizedPoint],
        dt_s: f64,
        feed: f64,
        accel: f64,
        turn_mm_per_rad: f64,
        stopping: bool,
    ) -> PathStep {
        let length = |i: usize| {
            segment_length(
                &target(&points[i]),
                &target(&points[i + 1]),
                turn_mm_per_rad,
            )
        };
        let last = points.len().saturating_sub(1);
        // Distance left, looked ahead only as far as stopping from this speed needs.
        let horizon =
            self.profile.speed_mm_s * self.profile.speed_mm_s / (2.0 * accel) + feed * dt_s + 1.0;
        let mut remaining = -self.offset_mm;
        let mut i = self.index;
        while i < last && remaining < horizon {
            remaining += length(i);
            i += 1;
        }
        let ahead = if i >= last { remaining } else { f64::INFINITY };
        let mut travel = self.profile.advance(dt_s, feed, accel, ahead, stopping);
        // Walk the travel along the segments (what would overrun the last point is dropped); the
        // segment the walk stops on, and its length.
        let mut on = None;
        while self.index < last {
            let length = length(self.index);
            if self.offset_mm + travel < length {
                self.offset_mm += travel;
                on = Some(length);
                break;
            }
            travel -= length - self.offset_mm;
            self.index += 1;
            self.offset_mm = 0.0;
        }
        let done = self.index >= last;
        let pose = match on {
            Some(length) if !done => {
                let (a, b) = (target(&points[self.index]), target(&points[self.index + 1]));
                lerp(&a, &b, self.offset_mm / length.max(1e-12))
            }
            _ => target(&points[last]),
        };
        PathStep {
            pose,
            index: (self.index + 1).min(last),
            done,
            at_rest: self.profile.at_rest(),
        }
    }

    /// The point index the follower stands on or is leaving.
    pub fn index(&self) -> usize {
        self.index
    }

    /// The speed profile.
    pub fn profile(&self) -> Profile {
        self.profile
    }
}

/// The end (exclusive) of the stretch of `points` from `index`: the next point after it that
/// starts a transfer, or the plan's end.
pub fn stretch_end(points: &[QuantizedPoint], index: usize) -> usize {
    points
        .iter()
        .enumerate()
        .skip(index + 1)
        .find(|(_, p)| p.flags.contains(PointFlags::TRANSFER))
        .map_or(points.len(), |(i, _)| i)
}

/// The straight moves from `from` onto `to` over the safe plane `(normal, height)`: up along
/// `from`'s tool axis (out of any kerf the tool stands in; straight up the plane's normal where
/// that axis does not rise toward it) to the plane, at least `min_mm`; across to above `to` on
/// the plane along `to`'s axis, at least `min_mm`; down onto `to`. A straight chord between two
/// points over a domed implant would pass through it. `None` where `to`'s axis does not rise
/// toward the plane.
pub fn over_safe_plane(
    from: &TcpState,
    to: &TcpState,
    plane: (Vector3<f64>, f64),
    min_mm: f64,
) -> Option<[TcpState; 3]> {
    let (n, h) = plane;
    let up = if n.dot(&from.axis) >= MIN_AXIS_RISE {
        from.axis
    } else {
        n
    };
    let rise = ((h - n.dot(&from.position.coords)) / n.dot(&up)).max(min_mm);
    let clear = TcpState {
        position: from.position + up * rise,
        axis: from.axis,
    };
    Some([clear, above_on_plane(to, plane, min_mm)?, *to])
}

/// The retract from `from`: `retract_mm` up its tool axis.
pub fn retracted(from: &TcpState, retract_mm: f64) -> TcpState {
    TcpState {
        position: from.position + from.axis * retract_mm,
        axis: from.axis,
    }
}
