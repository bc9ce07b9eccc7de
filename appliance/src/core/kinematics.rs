//! The LBR iiwa 7 R800: forward kinematics, the geometric Jacobian, and an inverse for a cutter
//! position and tool axis (rotation about the spindle axis is free), in mm and radians.
//!
//! Model: standard Denavit-Hartenberg `T_i = Rz(q_i) Tz(d_i) Rx(alpha_i)` with `a = 0`,
//! `d = [340, 0, 400, 0, 400, 0, 126] mm`, `alpha = [-90, 90, 90, -90, -90, 90, 0]°` (public URDFs,
//! `shared/specs/kuka-fri.md`), then the flange -> TCP transform. The task is five-dimensional
//! (position, and the axis up to its roll), the arm has seven joints: the inverse is damped least
//! squares on the six-row task `[p; L (z x z*)]` with the angular rows projected off the spindle
//! axis, and a null-space pull toward the arm's ready posture resolves the redundancy smoothly.
//! Every loop is bounded; nothing allocates.
//!
//! Shoulder (joints 1-3), elbow (4) and wrist (5-7) are those of a spherical-revolute-spherical
//! arm: for a flange pose, the elbow lies on a circle about the shoulder-wrist line, and
//! [`Arm::posture`] gives the joints in closed form for a point on it (its swivel) and a choice of
//! the three joints' signs. [`super::ready_posture`] searches that family.

use nalgebra::{
    Isometry3, Matrix3, Matrix6, Point3, Rotation3, SMatrix, SVector, Translation3, UnitQuaternion,
    Vector3,
};

/// Number of joints.
pub const JOINTS: usize = 7;

/// Joint angles, radians.
pub type Joints = [f64; JOINTS];

/// DH offsets along z, mm.
const D_MM: [f64; JOINTS] = [340.0, 0.0, 400.0, 0.0, 400.0, 0.0, 126.0];
/// DH twists, degrees.
const ALPHA_DEG: [f64; JOINTS] = [-90.0, 90.0, 90.0, -90.0, -90.0, 90.0, 0.0];
/// Joint position limits, degrees (symmetric).
pub const POSITION_LIMIT_DEG: [f64; JOINTS] = [170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 175.0];
/// Joint velocity limits, degrees per second.
pub const VELOCITY_LIMIT_DEG_S: [f64; JOINTS] = [98.0, 98.0, 100.0, 130.0, 140.0, 180.0, 180.0];

/// Length that weighs the axis rows against the position rows of the task, mm per radian.
const AXIS_WEIGHT_MM: f64 = 100.0;

/// The arm with its tool.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Arm {
    /// Flange -> TCP.
    pub flange_to_tcp: Isometry3<f64>,
    /// The posture the arm works around: the first inverse starts from it and every inverse is
    /// pulled toward it in the null space.
    pub ready: Joints,
}

/// The signs of joints 2, 4 and 6 in [`Arm::posture`] (shoulder, elbow and wrist
/// configurations): each joint's other sign gives another posture for the same flange pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Branch {
    /// Joint 2 positive.
    pub shoulder: bool,
    /// Joint 4 positive.
    pub elbow: bool,
    /// Joint 6 positive.
    pub wrist: bool,
}

impl Branch {
    /// All eight.
    pub const ALL: [Branch; 8] = {
        let mut all = [Branch {
            shoulder: true,
            elbow: true,
            wrist: true,
        }; 8];
        let mut k = 0;
        while k < 8 {
            all[k] = Branch {
                shoulder: k & 1 == 0,
                elbow: k & 2 == 0,
                wrist: k & 4 == 0,
            };
            k += 1;
        }
        all
    };
}

/// The turn about z and the bend after it, the bend's sign `positive`, that carry z onto the unit
/// `d` (a pair of an SRS arm's joints: 1-2, 3-4, 5-6); `None` where `d` lies on z, which leaves
/// the turn undefined.
fn turn_and_bend(d: &Vector3<f64>, positive: bool) -> Option<[f64; 2]> {
    let s = if positive { 1.0 } else { -1.0 };
    let bend = s * libm::acos(d.z.clamp(-1.0, 1.0));
    Some([angle_of(s * d.x, s * d.y)?, bend])
}

/// The angle of `(x, y)`; `None` where its length is too near zero to define one.
fn angle_of(x: f64, y: f64) -> Option<f64> {
    (libm::hypot(x, y) > 1e-9).then(|| libm::atan2(y, x))
}

/// The rotation of joint `i` at angle `q` followed by its twist: [`dh`]'s.
fn joint_rotation(q: f64, i: usize) -> Rotation3<f64> {
    dh(q, i).rotation.to_rotation_matrix()
}

/// Where the TCP is and where the cutter points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TcpState {
    /// Cutter tip, Base frame, mm.
    pub position: Point3<f64>,
    /// Tool axis from the tip toward the spindle (the TCP's -z), unit.
    pub axis: Vector3<f64>,
}

/// Why no joint solution was found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IkError {
    /// The iteration did not reach the target (out of reach, or a singular posture).
    NotReached,
    /// The target has non-finite coordinates.
    NonFinite,
}

/// How closely the inverse must meet its target.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkTolerance {
    /// Position, mm.
    pub position_mm: f64,
    /// Axis, radians.
    pub axis_rad: f64,
    /// Iteration cap.
    pub max_iterations: usize,
}

impl Default for IkTolerance {
    fn default() -> Self {
        Self {
            position_mm: 1e-3,
            axis_rad: 1e-5,
            max_iterations: 60,
        }
    }
}

/// Joint `i`'s link at angle `q`: the joint's rotation about z, then up the link's offset and
/// round its twist about x.
fn dh(q: f64, i: usize) -> Isometry3<f64> {
    let rz = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), q);
    let rx = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), ALPHA_DEG[i].to_radians());
    Isometry3::from_parts(Translation3::new(0.0, 0.0, 0.0), rz)
        * Isometry3::from_parts(Translation3::new(0.0, 0.0, D_MM[i]), rx)
}

impl Arm {
    /// The arm with `flange_to_tcp`, working around `ready`.
    pub fn new(flange_to_tcp: Isometry3<f64>, ready: Joints) -> Self {
        Self {
            flange_to_tcp,
            ready,
        }
    }

    /// Base -> flange for joints `q`.
    pub fn flange(&self, q: &Joints) -> Isometry3<f64> {
        (0..JOINTS).fold(Isometry3::identity(), |t, i| t * dh(q[i], i))
    }

    /// The TCP for joints `q`.
    pub fn tcp(&self, q: &Joints) -> TcpState {
        let t = self.flange(q) * self.flange_to_tcp;
        TcpState {
            position: Point3::from(t.translation.vector),
            axis: -(t.rotation * Vector3::z()),
        }
    }

    /// The TCP and the geometric Jacobian (rows: linear velocity in mm/rad, then angular).
    fn tcp_and_jacobian(&self, q: &Joints) -> (Isometry3<f64>, SMatrix<f64, 6, JOINTS>) {
        let mut frames = [Isometry3::identity(); JOINTS];
        let mut t = Isometry3::identity();
        for (i, frame) in frames.iter_mut().enumerate() {
            *frame = t;
            t *= dh(q[i], i);
        }
        let tcp = t * self.flange_to_tcp;
        let p = tcp.translation.vector;
        let mut j = SMatrix::<f64, 6, JOINTS>::zeros();
        for (i, frame) in frames.iter().enumerate() {
            let z = frame.rotation * Vector3::z();
            let v = z.cross(&(p - frame.translation.vector));
            j.fixed_view_mut::<3, 1>(0, i).copy_from(&v);
            j.fixed_view_mut::<3, 1>(3, i).copy_from(&z);
        }
        (tcp, j)
    }

    /// Joints that put the cutter tip at `target.position` with the tool axis `target.axis`,
    /// starting from `seed` and pulled toward the ready posture in the null space.
    pub fn inverse(
        &self,
        target: &TcpState,
        seed: &Joints,
        tolerance: &IkTolerance,
    ) -> Result<Joints, IkError> {
        let finite = target
            .position
            .iter()
            .chain(target.axis.iter())
            .all(|v| v.is_finite());
        let Some(axis) = target.axis.try_normalize(1e-12).filter(|_| finite) else {
            return Err(IkError::NonFinite);
        };
        let z_target = -axis;
        let mut q = SVector::<f64, JOINTS>::from_column_slice(seed);
        let rest = SVector::<f64, JOINTS>::from_column_slice(&self.ready);
        for _ in 0..tolerance.max_iterations {
            let (tcp, j) = self.tcp_and_jacobian(&q.into());
            let z = tcp.rotation * Vector3::z();
            let e_p = target.position.coords - tcp.translation.vector;
            let e_a = z.cross(&z_target);
            if e_p.norm() <= tolerance.position_mm && e_a.norm() <= tolerance.axis_rad {
                return Ok(q.into());
            }
            // Angular rows off the spindle axis (its roll is free), weighed against millimetres.
            let off_axis = Matrix3::identity() - z * z.transpose();
            let mut task = j;
            let angular = off_axis * j.fixed_view::<3, JOINTS>(3, 0) * AXIS_WEIGHT_MM;
            task.fixed_view_mut::<3, JOINTS>(3, 0).copy_from(&angular);
            let mut e = SVector::<f64, 6>::zeros();
            e.fixed_view_mut::<3, 1>(0, 0).copy_from(&e_p);
            e.fixed_view_mut::<3, 1>(3, 0)
                .copy_from(&(e_a * AXIS_WEIGHT_MM));
            // Damping grows near singularities and far from the target (Nakamura & Hanafusa).
            let lambda2 = 1e-4 + 1e-6 * e.norm_squared();
            let a: Matrix6<f64> = task * task.transpose() + Matrix6::identity() * lambda2;
            let Some(chol) = a.cholesky() else {
                return Err(IkError::NotReached);
            };
            let pinv = task.transpose() * chol.inverse();
            let null = SMatrix::<f64, JOINTS, JOINTS>::identity() - pinv * task;
            let mut dq = pinv * e + null * ((rest - q) * 0.1);
            let largest = dq.amax();
            if largest > 0.2 {
                dq *= 0.2 / largest;
            }
            q += dq;
        }
        Err(IkError::NotReached)
    }

    /// The joints one motion cycle of `dt` seconds commands for `pose`, from `from`: the inverse
    /// warm from `from` (at most 12 iterations), inside every position limit, each joint's step
    /// within its velocity limit over `dt`; `None` otherwise.
    pub fn cycle_joints(&self, pose: &TcpState, from: &Joints, dt: f64) -> Option<Joints> {
        let tolerance = IkTolerance {
            max_iterations: 12,
            ..IkTolerance::default()
        };
        self.inverse(pose, from, &tolerance).ok().filter(|q| {
            outside_limits(q, 0.0).is_none()
                && (0..JOINTS)
                    .all(|k| (q[k] - from[k]).abs() <= VELOCITY_LIMIT_DEG_S[k].to_radians() * dt)
        })
    }

    /// The joints, in closed form, that put the flange at `flange` with the elbow at `swivel`
    /// (radians about the shoulder-wrist line, 0 where the elbow is highest) in `branch`;
    /// `None` where the wrist is out of reach or a posture is singular (the arm stretched, the
    /// upper arm, forearm or flange on the axis before it). Joint 7 is what the flange's roll
    /// makes it; no joint limit is checked.
    pub fn posture(flange: &Isometry3<f64>, swivel: f64, branch: Branch) -> Option<Joints> {
        let (upper, fore) = (D_MM[2], D_MM[4]);
        let shoulder = Vector3::new(0.0, 0.0, D_MM[0]);
        let rf = flange.rotation.to_rotation_matrix();
        let wrist = flange.translation.vector - rf * Vector3::new(0.0, 0.0, D_MM[6]);
        let reach = wrist - shoulder;
        let l = reach.norm();
        if !(l > (upper - fore).abs() + 1e-6 && l < upper + fore - 1e-6) {
            return None;
        }
        let n = reach / l;
        let along = (upper * upper - fore * fore + l * l) / (2.0 * l);
        let radius = libm::sqrt((upper * upper - along * along).max(0.0));
        let up = Vector3::z() - n * n.z;
        let u = up
            .try_normalize(1e-9)
            .unwrap_or_else(|| (Vector3::x() - n * n.x).normalize());
        let v = n.cross(&u);
        let elbow = shoulder + n * along + (u * libm::cos(swivel) + v * libm::sin(swivel)) * radius;
        let du = (elbow - shoulder) / upper;
        let mut q = [0.0; JOINTS];
        [q[0], q[1]] = turn_and_bend(&du, branch.shoulder)?;
        let r2 = joint_rotation(q[0], 0) * joint_rotation(q[1], 1);
        let f2 = r2.transpose() * (wrist - elbow) / fore;
        // Joint 3's twist turns the other way.
        [q[2], q[3]] = turn_and_bend(&Vector3::new(-f2.x, -f2.y, f2.z), branch.elbow)?;
        let r4 = r2 * joint_rotation(q[2], 2) * joint_rotation(q[3], 3);
        let m = r4.transpose() * rf;
        [q[4], q[5]] = turn_and_bend(&(m * Vector3::z()), branch.wrist)?;
        let r6 = joint_rotation(q[4], 4) * joint_rotation(q[5], 5);
        let rest = r6.transpose() * m;
        q[6] = angle_of(rest[(0, 0)], rest[(1, 0)])?;
        Some(q)
    }
}

/// Whether `q` keeps `margin_deg` from every position limit; the first joint that does not.
pub fn outside_limits(q: &Joints, margin_deg: f64) -> Option<usize> {
    (0..JOINTS).find(|&i| q[i].abs() > (POSITION_LIMIT_DEG[i] - margin_deg).to_radians())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A posture with a straight tool's cutter pointing down in front of the robot, elbow up.
    const STRAIGHT_READY: Joints = [
        0.0,
        core::f64::consts::FRAC_PI_6,
        0.0,
        -core::f64::consts::FRAC_PI_2,
        0.0,
        core::f64::consts::FRAC_PI_3,
        0.0,
    ];

    /// The arm with a straight tool 150 mm along the flange's axis.
    fn arm() -> Arm {
        Arm::new(Isometry3::translation(0.0, 0.0, 150.0), STRAIGHT_READY)
    }

    #[test]
    fn zero_posture_stands_straight_up() {
        let t = arm().tcp(&[0.0; JOINTS]);
        let height = 340.0 + 400.0 + 400.0 + 126.0 + 150.0;
        assert!(
            (t.position - Point3::new(0.0, 0.0, height)).norm() < 1e-9,
            "{:?}",
            t.position
        );
        assert!(
            (t.axis + Vector3::z()).norm() < 1e-12,
            "cutter points up: axis -z"
        );
    }

    #[test]
    fn closed_form_postures_put_the_flange_where_asked_and_one_is_the_posture_it_came_from() {
        let a = arm();
        let postures = [
            STRAIGHT_READY,
            [0.3, 0.5, -0.2, -1.2, 0.4, 0.9, -0.3],
            [-1.1, -0.7, 0.9, 1.5, -2.0, -1.3, 2.5],
            [2.0, 1.2, -1.4, -0.4, 1.1, 0.2, -1.0],
        ];
        for q in postures {
            let flange = a.flange(&q);
            let mut nearest = f64::INFINITY;
            for step in 0..720 {
                let swivel = (f64::from(step) * 0.5 - 180.0).to_radians();
                for branch in Branch::ALL {
                    let Some(p) = Arm::posture(&flange, swivel, branch) else {
                        continue;
                    };
                    let f = a.flange(&p);
                    assert!((f.translation.vector - flange.translation.vector).norm() < 1e-6);
                    assert!(f.rotation.angle_to(&flange.rotation) < 1e-9);
                    let d = (0..JOINTS).map(|k| (p[k] - q[k]).abs()).fold(0.0, f64::max);
                    nearest = nearest.min(d);
                }
            }
            assert!(nearest < 1.0_f64.to_radians(), "{q:?}: nearest {nearest}");
        }
    }

    #[test]
    fn closed_form_refuses_a_wrist_out_of_reach() {
        let far = Isometry3::translation(1200.0, 0.0, 340.0);
        assert!(
            Branch::ALL
                .iter()
                .all(|&b| Arm::posture(&far, 0.0, b).is_none())
        );
    }

    #[test]
    fn elbow_bend_moves_the_tip_by_the_forearm_length() {
        // A4 at 90 degrees folds the forearm (400 + 126 + 150 mm past A4) to horizontal.
        let mut q = [0.0; JOINTS];
        q[3] = core::f64::consts::FRAC_PI_2;
        let t = arm().tcp(&q);
        assert!(
            (t.position.z - (340.0 + 400.0)).abs() < 1e-9,
            "{:?}",
            t.position
        );
        assert!(((t.position.x.powi(2) + t.position.y.powi(2)).sqrt() - 676.0).abs() < 1e-9);
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let a = arm();
        let q = [0.3, 0.5, -0.2, -1.2, 0.4, 0.9, -0.3];
        let (_, j) = a.tcp_and_jacobian(&q);
        for i in 0..JOINTS {
            let mut dq = q;
            dq[i] += 1e-6;
            let dp = (a.tcp(&dq).position - a.tcp(&q).position) / 1e-6;
            for r in 0..3 {
                assert!((dp[r] - j[(r, i)]).abs() < 1e-3, "joint {i} row {r}");
            }
        }
    }

    #[test]
    fn inverse_reaches_a_tilted_target_and_forward_confirms_it() {
        let a = arm();
        let target = TcpState {
            position: Point3::new(560.0, 40.0, 180.0),
            axis: Vector3::new(0.3, -0.2, 1.0).normalize(),
        };
        let q = a
            .inverse(&target, &STRAIGHT_READY, &IkTolerance::default())
            .unwrap();
        let t = a.tcp(&q);
        assert!((t.position - target.position).norm() < 1e-3);
        assert!(t.axis.dot(&target.axis) > 1.0 - 1e-9);
        assert_eq!(outside_limits(&q, 5.0), None);
    }

    #[test]
    fn inverse_refuses_a_target_out_of_reach() {
        let target = TcpState {
            position: Point3::new(2000.0, 0.0, 200.0),
            axis: Vector3::z(),
        };
        let e = arm().inverse(&target, &STRAIGHT_READY, &IkTolerance::default());
        assert_eq!(e, Err(IkError::NotReached));
        let nan = TcpState {
            position: Point3::new(f64::NAN, 0.0, 0.0),
            axis: Vector3::z(),
        };
        assert_eq!(
            arm().inverse(&nan, &STRAIGHT_READY, &IkTolerance::default()),
            Err(IkError::NonFinite)
        );
    }
}
