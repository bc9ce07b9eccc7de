//! Pivot calibration: the tool tip offset in the flange frame from flange poses whose tip rests in
//! one divot. Every pose satisfies `R_i t + p_i = c` (tip offset `t` in Flange, pivot `c` in Base);
//! stacking `[R_i  -I] [t; c] = -p_i` gives a linear least-squares problem in six unknowns, solved
//! by SVD. The residual of each pose is reported, and the poses must rotate enough: with too little
//! rotation the tip offset along the unrotated directions is undetermined.

use nalgebra::{DMatrix, DVector, Point3, Vector3};
use serde::Serialize;

use crate::frames::{Base, Flange, Rigid};

/// Requirements on the pose set.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PivotParams {
    /// Fewest poses accepted.
    pub min_poses: usize,
    /// Smallest accepted rotation spread in the weakest direction, degrees: the poses must tilt the
    /// tool about two different axes.
    pub min_rotation_spread_deg: f64,
    /// Largest accepted RMS residual, mm.
    pub max_rms_mm: f64,
}

impl Default for PivotParams {
    fn default() -> Self {
        Self {
            min_poses: 10,
            min_rotation_spread_deg: 15.0,
            max_rms_mm: 0.5,
        }
    }
}

/// A pivot calibration.
#[derive(Debug, Clone, Serialize)]
pub struct PivotCalibration {
    /// Tool tip in the flange frame, mm.
    pub tip_in_flange: [f64; 3],
    /// The pivot point in the base frame, mm.
    pub pivot_in_base: [f64; 3],
    /// RMS of the per-pose tip residuals, mm.
    pub rms_mm: f64,
    /// Largest per-pose residual, mm.
    pub max_mm: f64,
    /// Rotation spanned in the weakest direction, degrees (see [`PivotParams`]).
    pub rotation_spread_deg: f64,
    /// Poses used.
    pub poses: usize,
}

/// Why a pivot calibration was refused.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub enum PivotError {
    /// Too few poses.
    TooFewPoses {
        /// Given.
        count: usize,
        /// Required.
        required: usize,
    },
    /// The poses do not rotate enough to determine the tip.
    TooLittleRotation {
        /// Rotation spread in the weakest direction, degrees.
        spread_deg: f64,
        /// Required, degrees.
        required_deg: f64,
    },
    /// The poses do not agree on one pivot (moved divot, slipping tip, wrong data).
    ResidualTooLarge {
        /// RMS residual, mm.
        rms_mm: f64,
        /// Limit, mm.
        limit_mm: f64,
    },
    /// A pose contains a NaN or infinite value.
    NonFinite,
}

impl std::fmt::Display for PivotError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PivotError::TooFewPoses { count, required } => {
                write!(
                    f,
                    "pivot calibration needs {required} poses or more, {count} given"
                )
            }
            PivotError::TooLittleRotation {
                spread_deg,
                required_deg,
            } => write!(
                f,
                "the poses span only {spread_deg:.1} deg in their weakest direction (at least {required_deg:.0} deg \
                 needed); tilt the tool about two different axes around the divot"
            ),
            PivotError::ResidualTooLarge { rms_mm, limit_mm } => write!(
                f,
                "the poses do not share one pivot (RMS {rms_mm:.3} mm > {limit_mm:.3} mm): did the tip slip \
                 or the divot move?"
            ),
            PivotError::NonFinite => f.write_str("a pose has a NaN or infinite value"),
        }
    }
}

impl std::error::Error for PivotError {}

/// The rotation the poses span in their weakest direction, as an angle: with `M` the mean of
/// `(R_i - R̄)ᵀ (R_i - R̄)`, `2 asin(sqrt(λ_min(M)))`. Rotating about one axis only leaves the tip
/// offset along that axis undetermined, and this angle is then zero.
fn rotation_spread_deg(poses: &[Rigid<Flange, Base>]) -> f64 {
    let rotations: Vec<nalgebra::Matrix3<f64>> = poses
        .iter()
        .map(|p| *p.isometry().rotation.to_rotation_matrix().matrix())
        .collect();
    let mean = rotations.iter().sum::<nalgebra::Matrix3<f64>>() / rotations.len() as f64;
    let m = rotations
        .iter()
        .map(|r| (r - mean).transpose() * (r - mean))
        .sum::<nalgebra::Matrix3<f64>>()
        / rotations.len() as f64;
    let smallest = m.symmetric_eigen().eigenvalues.min().max(0.0);
    2.0 * smallest.sqrt().min(1.0).asin().to_degrees()
}

/// Calibrates the tip from flange poses (`Flange -> Base`).
pub fn calibrate(
    poses: &[Rigid<Flange, Base>],
    params: &PivotParams,
) -> Result<PivotCalibration, PivotError> {
    if poses.len() < params.min_poses {
        return Err(PivotError::TooFewPoses {
            count: poses.len(),
            required: params.min_poses,
        });
    }
    if !poses
        .iter()
        .all(|p| p.matrix().iter().all(|v| v.is_finite()))
    {
        return Err(PivotError::NonFinite);
    }
    let spread = rotation_spread_deg(poses);
    if spread < params.min_rotation_spread_deg {
        return Err(PivotError::TooLittleRotation {
            spread_deg: spread,
            required_deg: params.min_rotation_spread_deg,
        });
    }
    let n = poses.len();
    let mut a = DMatrix::<f64>::zeros(3 * n, 6);
    let mut b = DVector::<f64>::zeros(3 * n);
    for (i, pose) in poses.iter().enumerate() {
        let r = pose.isometry().rotation.to_rotation_matrix();
        let t = pose.isometry().translation.vector;
        for row in 0..3 {
            for col in 0..3 {
                a[(3 * i + row, col)] = r[(row, col)];
            }
            a[(3 * i + row, 3 + row)] = -1.0;
            b[3 * i + row] = -t[row];
        }
    }
    let x = a
        .svd(true, true)
        .solve(&b, 1e-12)
        .map_err(|_| PivotError::TooLittleRotation {
            spread_deg: spread,
            required_deg: params.min_rotation_spread_deg,
        })?;
    let tip = Vector3::new(x[0], x[1], x[2]);
    let pivot = Point3::new(x[3], x[4], x[5]);
    let residuals: Vec<f64> = poses
        .iter()
        .map(|p| (p.apply(&Point3::from(tip)) - pivot).norm())
        .collect();
    let rms = (residuals.iter().map(|r| r * r).sum::<f64>() / n as f64).sqrt();
    if rms > params.max_rms_mm {
        return Err(PivotError::ResidualTooLarge {
            rms_mm: rms,
            limit_mm: params.max_rms_mm,
        });
    }
    Ok(PivotCalibration {
        tip_in_flange: tip.into(),
        pivot_in_base: pivot.coords.into(),
        rms_mm: rms,
        max_mm: residuals.iter().copied().fold(0.0, f64::max),
        rotation_spread_deg: spread,
        poses: n,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Unit};

    /// Poses tilting about the pivot by up to `tilt_deg`, with `noise_mm` on the flange position.
    fn poses(
        count: usize,
        tilt_deg: f64,
        noise_mm: f64,
    ) -> (Vec<Rigid<Flange, Base>>, Vector3<f64>, Point3<f64>) {
        let tip = Vector3::new(2.0, -1.5, 180.0);
        let pivot = Point3::new(600.0, -100.0, 250.0);
        let poses = (0..count)
            .map(|i| {
                let a = i as f64 / count as f64 * std::f64::consts::TAU;
                let axis = Unit::new_normalize(Vector3::new(a.cos(), a.sin(), 0.0));
                let tilt =
                    tilt_deg.to_radians() * (0.5 + 0.5 * ((i * 7) % count) as f64 / count as f64);
                let r = Rotation3::from_axis_angle(&axis, tilt)
                    * Rotation3::from_axis_angle(&Vector3::z_axis(), 0.3 * i as f64);
                let wobble = noise_mm
                    * Vector3::new(
                        (i as f64 * 1.3).sin(),
                        (i as f64 * 2.1).cos(),
                        (i as f64 * 0.7).sin(),
                    );
                // Flange position such that the tip lands on the pivot: p = c - R t.
                Rigid::from_parts(r, pivot.coords - r * tip + wobble)
            })
            .collect();
        (poses, tip, pivot)
    }

    #[test]
    fn recovers_the_tip_and_pivot_from_tilted_poses() {
        let (p, tip, pivot) = poses(12, 40.0, 0.05);
        let c = calibrate(&p, &PivotParams::default()).unwrap();
        assert!(
            (Vector3::from(c.tip_in_flange) - tip).norm() < 0.1,
            "{:?}",
            c.tip_in_flange
        );
        assert!((Point3::from(c.pivot_in_base) - pivot).norm() < 0.1);
        assert!(c.rms_mm > 0.0 && c.rms_mm < 0.1, "{}", c.rms_mm);
        assert!(c.rotation_spread_deg > 15.0, "{}", c.rotation_spread_deg);
    }

    #[test]
    fn too_few_poses_and_too_little_rotation_are_refused() {
        let (p, _, _) = poses(8, 40.0, 0.0);
        assert!(matches!(
            calibrate(&p, &PivotParams::default()),
            Err(PivotError::TooFewPoses {
                count: 8,
                required: 10
            })
        ));
        let (p, _, _) = poses(12, 5.0, 0.0);
        assert!(matches!(
            calibrate(&p, &PivotParams::default()),
            Err(PivotError::TooLittleRotation { .. })
        ));
    }

    #[test]
    fn a_slipping_tip_is_refused() {
        let (mut p, _, _) = poses(12, 40.0, 0.0);
        p[3] = Rigid::from_isometry(nalgebra::Translation3::new(3.0, 0.0, 0.0) * *p[3].isometry());
        assert!(matches!(
            calibrate(&p, &PivotParams::default()),
            Err(PivotError::ResidualTooLarge { .. })
        ));
    }
}
