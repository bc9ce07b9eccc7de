//! Whole-plan validation before anything moves (grbl's rule): every check runs over every point,
//! and the first failure rejects the plan as a whole with its numbered reason and the index of
//! the offending point. Checks, in order: frame and units; finite parameters; the mounted
//! cutter; depth and passes; feed; spindle speed; the safe plane; the tool (its identifier and
//! tip); then per point: defined flags, finite, inside the envelope, tool-axis tilt, below the
//! safe plane with its axis rising toward it and the point above it on the plane inside the
//! envelope, segment length, reachable by the arm with the tool axis, every joint inside its
//! limits with the margin, and every joint's speed at the planned feed inside its share of the
//! velocity limit (each segment timed as the motion takes it: slower where the tool axis turns,
//! `motion::segment_length`). The inverse kinematics runs along the whole path, each point
//! starting from the previous solution, as the motion will.
//! [`Validation`] does the same in slices of a bounded number of points, one slice per control
//! cycle.

use kerf_protocol::link::codes::ErrorCode;
use kerf_protocol::link::message::{
    CoordinateFrame, LengthUnit, PlanNeeds, PlanParameters, Rejection,
};
use kerf_protocol::link::toolpath::{PointFlags, QuantizedPoint};
use nalgebra::{Point3, Vector3};

use super::kinematics::{
    Arm, IkTolerance, JOINTS, Joints, TcpState, VELOCITY_LIMIT_DEG_S, outside_limits,
};
use super::limits::Limits;
use super::motion::segment_length;

/// What a valid plan needs of the machine.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Summary {
    /// Points.
    pub points: u32,
    /// Path length, mm.
    pub length_mm: f64,
    /// Time at the planned feed, s (without acceleration), slower where the tool axis turns.
    pub duration_s: f64,
    /// Smallest distance of any joint from its limit along the path, degrees.
    pub joint_margin_deg: f64,
    /// Largest joint speed as a fraction of its limit.
    pub peak_joint_speed: f64,
    /// Joints at the first point (where the approach goes).
    pub first_joints: Joints,
}

impl Summary {
    /// What the plan needs of the machine, as the verdict tells the host.
    pub fn needs(&self) -> PlanNeeds {
        PlanNeeds {
            length_mm: self.length_mm as f32,
            duration_s: self.duration_s as f32,
            peak_joint_speed: self.peak_joint_speed as f32,
            joint_margin_deg: self.joint_margin_deg as f32,
        }
    }
}

fn reject(code: ErrorCode, index: Option<usize>) -> Rejection {
    Rejection {
        code,
        point_index: index.map(|i| i as u32),
    }
}

/// Validates the plan's parameters against the limits.
pub fn check_parameters(p: &PlanParameters, limits: &Limits) -> Result<(), Rejection> {
    if p.frame != CoordinateFrame::Base {
        return Err(reject(ErrorCode::WrongFrame, None));
    }
    if p.unit != LengthUnit::Millimetre {
        return Err(reject(ErrorCode::WrongUnits, None));
    }
    let values = [p.cutter_radius_mm, p.cut_depth_mm, p.bevel_deg, p.feed_mm_s];
    if !values.iter().all(|v| v.is_finite()) {
        return Err(reject(ErrorCode::NonFinite, None));
    }
    if (f64::from(p.cutter_radius_mm) - limits.cutter_radius_mm).abs()
        > limits.cutter_radius_tolerance_mm
    {
        return Err(reject(ErrorCode::CutterRadiusOutOfRange, None));
    }
    let depth = f64::from(p.cut_depth_mm);
    if depth <= 0.0 || depth > limits.max_depth_mm || p.passes == 0 || p.passes > limits.max_passes
    {
        return Err(reject(ErrorCode::DepthExceeded, None));
    }
    let feed = f64::from(p.feed_mm_s);
    if feed < limits.feed_mm_s[0] || feed > limits.feed_mm_s[1] {
        return Err(reject(ErrorCode::FeedOutOfRange, None));
    }
    if p.spindle_rpm < limits.spindle_rpm[0] || p.spindle_rpm > limits.spindle_rpm[1] {
        return Err(reject(ErrorCode::SpindleSpeedOutOfRange, None));
    }
    if safe_plane(p).is_none() {
        return Err(reject(ErrorCode::SafePlaneInvalid, None));
    }
    let mounted = limits.tool();
    // NaN compares false: a non-finite tip is a mismatch too.
    let tolerance = limits.tool_tip_tolerance_mm;
    let within = p.tool.tip_offset_sq(&mounted) <= tolerance * tolerance;
    if p.tool.id != mounted.id || !within {
        return Err(reject(ErrorCode::ToolMismatch, None));
    }
    Ok(())
}

/// Smallest rise of a tool axis toward the safe plane's normal (the cosine of 75°): an axis
/// flatter than this would travel too far to reach the plane.
pub const MIN_AXIS_RISE: f64 = 0.25;

/// The plan's safe plane as a unit normal and a height, mm; `None` unless the normal is unit
/// within 0.1 % and the height finite.
pub fn safe_plane(p: &PlanParameters) -> Option<(Vector3<f64>, f64)> {
    let n = Vector3::from(p.safe_plane.normal.map(f64::from));
    let h = f64::from(p.safe_plane.height_mm);
    (n.iter().all(|v| v.is_finite()) && (n.norm() - 1.0).abs() <= 1e-3 && h.is_finite())
        .then(|| (n.normalize(), h))
}

/// The point on the safe plane `(normal, height)` above `t` along its tool axis, at least
/// `min_mm` up the axis; `None` when the axis does not rise toward the plane by
/// [`MIN_AXIS_RISE`].
pub fn above_on_plane(t: &TcpState, plane: (Vector3<f64>, f64), min_mm: f64) -> Option<TcpState> {
    let (n, h) = plane;
    let rise = n.dot(&t.axis);
    (rise >= MIN_AXIS_RISE).then(|| TcpState {
        position: t.position + t.axis * ((h - n.dot(&t.position.coords)) / rise).max(min_mm),
        axis: t.axis,
    })
}

/// Whether `p` lies inside the work envelope.
fn within(p: &Point3<f64>, limits: &Limits) -> bool {
    (0..3).all(|k| (limits.envelope_min_mm[k]..=limits.envelope_max_mm[k]).contains(&p[k]))
}

/// A stored point as position and unit tool axis.
pub fn target(point: &QuantizedPoint) -> TcpState {
    let p = point.dequantize();
    TcpState {
        position: Point3::from(p.position_mm),
        axis: Vector3::from(p.axis),
    }
}

/// Validates the whole plan at once; on success, what it needs of the machine.
pub fn validate(
    parameters: &PlanParameters,
    points: &[QuantizedPoint],
    limits: &Limits,
    arm: &Arm,
) -> Result<Summary, Rejection> {
    let mut validation = Validation::begin(parameters, points, limits)?;
    loop {
        if let Some(verdict) = validation.step(points, limits, arm, usize::MAX) {
            return verdict;
        }
    }
}

/// Whole-plan validation in slices: [`Validation::step`] checks at most a given number of points
/// per call, so that the control cycle that runs it stays bounded however long the plan is. The
/// checks and their order are those of [`validate`]; so are the verdict and the offending index.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Validation {
    next: usize,
    feed: f64,
    cos_tilt: f64,
    /// The safe plane: unit normal and height, mm.
    plane: (Vector3<f64>, f64),
    previous: Option<(TcpState, Joints)>,
    summary: Summary,
}

impl Validation {
    /// Checks the parameters and that there are points; the per-point checks follow in `step`.
    pub fn begin(
        parameters: &PlanParameters,
        points: &[QuantizedPoint],
        limits: &Limits,
    ) -> Result<Self, Rejection> {
        check_parameters(parameters, limits)?;
        if points.is_empty() {
            return Err(reject(ErrorCode::EmptyPlan, None));
        }
        let plane = safe_plane(parameters).ok_or(reject(ErrorCode::SafePlaneInvalid, None))?;
        Ok(Self {
            plane,
            next: 0,
            feed: f64::from(parameters.feed_mm_s),
            cos_tilt: libm::cos(limits.max_tilt_deg.to_radians()),
            previous: None,
            summary: Summary {
                points: points.len() as u32,
                length_mm: 0.0,
                duration_s: 0.0,
                joint_margin_deg: f64::INFINITY,
                peak_joint_speed: 0.0,
                first_joints: limits.ready,
            },
        })
    }

    /// Points checked so far.
    pub fn checked(&self) -> usize {
        self.next
    }

    /// Checks up to `budget` more points of `points` (the same slice as at `begin`); the verdict
    /// once the last point is checked or one fails, `None` while points remain.
    pub fn step(
        &mut self,
        points: &[QuantizedPoint],
        limits: &Limits,
        arm: &Arm,
        budget: usize,
    ) -> Option<Result<Summary, Rejection>> {
        let end = self.next.saturating_add(budget).min(points.len());
        for point in points.get(self.next..end).unwrap_or(&[]) {
            if let Err(rejection) = self.check_point(self.next, point, limits, arm) {
                self.next = points.len();
                return Some(Err(rejection));
            }
            self.next += 1;
        }
        (self.next == points.len()).then_some(Ok(self.summary))
    }

    fn check_point(
        &mut self,
        i: usize,
        point: &QuantizedPoint,
        limits: &Limits,
        arm: &Arm,
    ) -> Result<(), Rejection> {
        let flags = point.flags;
        if !PointFlags::all().contains(flags)
            || flags.contains(PointFlags::LEAD_IN | PointFlags::LEAD_OUT)
            || flags.contains(PointFlags::TRANSFER | PointFlags::LEAD_OUT)
        {
            return Err(reject(ErrorCode::BadFlags, Some(i)));
        }
        let t = target(point);
        if !t
            .position
            .iter()
            .chain(t.axis.iter())
            .all(|v| v.is_finite())
        {
            return Err(reject(ErrorCode::NonFinite, Some(i)));
        }
        if !within(&t.position, limits) {
            return Err(reject(ErrorCode::OutsideEnvelope, Some(i)));
        }
        if t.axis.z < self.cos_tilt * t.axis.norm() {
            return Err(reject(ErrorCode::TiltExceeded, Some(i)));
        }
        let (normal, height) = self.plane;
        let below = normal.dot(&t.position.coords) < height;
        let transfer = above_on_plane(&t, self.plane, 0.0).filter(|a| within(&a.position, limits));
        if !below || transfer.is_none() {
            return Err(reject(ErrorCode::SafePlaneNotClear, Some(i)));
        }
        // A transfer is no segment: the motion goes over the safe plane.
        let segment = self
            .previous
            .filter(|_| !flags.contains(PointFlags::TRANSFER))
            .map(|(p, _)| (t.position - p.position).norm());
        if let Some(s) = segment {
            if s > limits.max_segment_mm {
                return Err(reject(ErrorCode::SegmentTooLong, Some(i)));
            }
            if s < limits.min_segment_mm {
                return Err(reject(ErrorCode::SegmentTooShort, Some(i)));
            }
        }
        // Along a segment the solution starts from the previous point's; the first point and a
        // transfer's end, farther from any start, get more iterations.
        let tolerance = IkTolerance::default();
        let far = IkTolerance {
            max_iterations: 400,
            ..tolerance
        };
        let (seed, tol) = match (&self.previous, segment) {
            (Some((_, q)), Some(_)) => (*q, tolerance),
            (Some((_, q)), None) => (*q, far),
            (None, _) => (arm.ready, far),
        };
        let q = arm
            .inverse(&t, &seed, &tol)
            .map_err(|_| reject(ErrorCode::Unreachable, Some(i)))?;
        if outside_limits(&q, limits.joint_margin_deg).is_some() {
            return Err(reject(ErrorCode::JointLimit, Some(i)));
        }
        let summary = &mut self.summary;
        for (k, angle) in q.iter().enumerate() {
            let limit = super::kinematics::POSITION_LIMIT_DEG[k];
            summary.joint_margin_deg = summary
                .joint_margin_deg
                .min(limit - angle.to_degrees().abs());
        }
        if let (Some(s), Some((p0, q0))) = (segment, &self.previous) {
            // Timed as the motion will take it: slower where the axis turns.
            let length = segment_length(p0, &t, limits.turn_mm_per_rad(self.feed));
            let dt = length / self.feed;
            summary.duration_s += dt;
            for k in 0..JOINTS {
                let speed = (q[k] - q0[k]).abs().to_degrees() / dt;
                let share = speed / VELOCITY_LIMIT_DEG_S[k];
                summary.peak_joint_speed = summary.peak_joint_speed.max(share);
                if share > limits.joint_velocity_scale {
                    return Err(reject(ErrorCode::JointVelocity, Some(i)));
                }
            }
            summary.length_mm += s;
        } else if self.previous.is_none() {
            summary.first_joints = q;
        }
        self.previous = Some((t, q));
        Ok(())
    }
}
