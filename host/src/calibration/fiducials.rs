//! Implant localization: fiducials whose centres are known in the implant frame are touched with
//! the calibrated tool in the robot base frame; the paired-point fit gives `Implant -> Base` with
//! its fiducial registration error. Each fiducial is a divot (or a sphere seated in the tool's ball
//! tip), so the touched tool-tip position is the fiducial centre.

use nalgebra::{Matrix3, Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::frames::{Base, Implant};
use crate::registration::landmarks::{PairedFit, PairedPointError, fit_rigid};

/// One fiducial: its centre in the implant model and where the tool touched it in the base frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FiducialTouch {
    /// The fiducial's name.
    pub name: String,
    /// Centre in the implant frame, mm.
    pub implant: [f64; 3],
    /// Tool-tip position when touching it, base frame, mm.
    pub base: [f64; 3],
}

/// Why the implant could not be localized.
#[derive(Debug, Clone, PartialEq)]
pub enum LocalizationError {
    /// The paired-point fit failed (too few, collinear, non-finite).
    Fit(PairedPointError),
    /// The touches do not match the fiducials' layout (wrong order, missed divot, moved implant).
    FreTooLarge {
        /// RMS fiducial registration error, mm.
        fre_rms_mm: f64,
        /// Limit, mm.
        limit_mm: f64,
    },
}

impl std::fmt::Display for LocalizationError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            LocalizationError::Fit(e) => write!(f, "implant localization: {e}"),
            LocalizationError::FreTooLarge {
                fre_rms_mm,
                limit_mm,
            } => write!(
                f,
                "implant localization refused: fiducial registration error {fre_rms_mm:.3} mm exceeds {limit_mm:.3} mm; \
                 check the order of the touches and that the implant did not move"
            ),
        }
    }
}

impl std::error::Error for LocalizationError {}

/// Localizes the implant from three or more fiducial touches; refuses an FRE above `max_fre_mm`.
pub fn localize(
    touches: &[FiducialTouch],
    max_fre_mm: f64,
) -> Result<PairedFit<Implant, Base>, LocalizationError> {
    let implant: Vec<Point3<f64>> = touches.iter().map(|t| Point3::from(t.implant)).collect();
    let base: Vec<Point3<f64>> = touches.iter().map(|t| Point3::from(t.base)).collect();
    let fit = fit_rigid::<Implant, Base>(&implant, &base).map_err(LocalizationError::Fit)?;
    if fit.fre_rms_mm > max_fre_mm {
        return Err(LocalizationError::FreTooLarge {
            fre_rms_mm: fit.fre_rms_mm,
            limit_mm: max_fre_mm,
        });
    }
    Ok(fit)
}

/// The expected target registration error at `target` (3D RMS, mm) of a paired-point fit on
/// `fiducials` (implant frame) whose touches each err by `fle_rms_mm` (3D RMS): Fitzpatrick,
/// West and Maurer (1998), `TRE^2 = FLE^2 / N (1 + 1/3 sum_k d_k^2 / f_k^2)`, with `d_k` the
/// target's distance from the configuration's principal axis `k` and `f_k` the fiducials' RMS
/// distance from it. A target far from the fiducials' centroid, or off a thin configuration's
/// plane, is located worse than the fiducials themselves.
pub fn target_error_mm(fiducials: &[Point3<f64>], fle_rms_mm: f64, target: &Point3<f64>) -> f64 {
    let n = fiducials.len() as f64;
    if fiducials.is_empty() {
        return f64::INFINITY;
    }
    let centroid = fiducials.iter().map(|p| p.coords).sum::<Vector3<f64>>() / n;
    let covariance = fiducials
        .iter()
        .map(|p| (p.coords - centroid) * (p.coords - centroid).transpose())
        .sum::<Matrix3<f64>>();
    let axes = covariance.symmetric_eigen().eigenvectors;
    let off_axis = |p: &Vector3<f64>, axis: &Vector3<f64>| (p - axis * p.dot(axis)).norm_squared();
    let sum: f64 = (0..3)
        .map(|k| {
            let axis = axes.column(k).into_owned();
            let f2 = fiducials
                .iter()
                .map(|p| off_axis(&(p.coords - centroid), &axis))
                .sum::<f64>()
                / n;
            off_axis(&(target.coords - centroid), &axis) / f2.max(1e-12)
        })
        .sum();
    fle_rms_mm * ((1.0 + sum / 3.0) / n).sqrt()
}

/// The touch error (3D RMS, mm) that a fit's fiducial registration error implies: the expected
/// `FRE^2` is `(1 - 2/N) FLE^2` (Fitzpatrick et al. 1998); none with three touches or fewer.
pub fn touch_error_from_fre(fre_rms_mm: f64, touches: usize) -> Option<f64> {
    (touches > 3).then(|| fre_rms_mm / (1.0 - 2.0 / touches as f64).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frames::Rigid;
    use nalgebra::{Rotation3, Vector3};

    fn touches(swap: bool) -> (Vec<FiducialTouch>, Rigid<Implant, Base>) {
        let truth: Rigid<Implant, Base> = Rigid::from_parts(
            Rotation3::from_euler_angles(0.1, 0.4, -1.0),
            Vector3::new(650.0, -80.0, 230.0),
        );
        let centres = [
            [0.0, 0.0, 0.0],
            [60.0, 5.0, 2.0],
            [10.0, 45.0, -3.0],
            [40.0, 40.0, 8.0],
        ];
        let noise = [
            [0.05, 0.0, 0.0],
            [0.0, -0.05, 0.0],
            [0.0, 0.0, 0.05],
            [-0.03, 0.03, 0.0],
        ];
        let mut t: Vec<FiducialTouch> = centres
            .iter()
            .zip(noise)
            .enumerate()
            .map(|(i, (c, n))| FiducialTouch {
                name: format!("F{i}"),
                implant: *c,
                base: (truth.apply(&Point3::from(*c)) + Vector3::from(n))
                    .coords
                    .into(),
            })
            .collect();
        if swap {
            let b = t[1].base;
            t[1].base = t[2].base;
            t[2].base = b;
        }
        (t, truth)
    }

    #[test]
    fn recovers_the_implant_pose_with_its_fre() {
        let (t, truth) = touches(false);
        let fit = localize(&t, 0.5).unwrap();
        let (deg, mm) = fit.transform.difference(&truth);
        assert!(deg < 0.1 && mm < 0.1, "{deg} deg {mm} mm");
        assert!(fit.fre_rms_mm > 0.0 && fit.fre_rms_mm < 0.1);
    }

    /// The formula's prediction holds against the fits' actual errors over many noisy touch
    /// sets: at the centroid and 60 mm out, within 10 % over 2,000 trials.
    #[test]
    fn the_target_error_matches_the_fits_actual_error() {
        use rand::SeedableRng;
        use rand_distr::{Distribution, Normal};
        let (touches, truth) = touches(false);
        let centres: Vec<Point3<f64>> = touches.iter().map(|t| Point3::from(t.implant)).collect();
        let sigma = 0.1;
        let noise = Normal::new(0.0, sigma).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let centroid = Point3::from(
            centres.iter().map(|p| p.coords).sum::<Vector3<f64>>() / centres.len() as f64,
        );
        for target in [centroid, centroid + Vector3::new(60.0, 0.0, 10.0)] {
            let mut sum = 0.0;
            let trials = 2000;
            for _ in 0..trials {
                let noisy: Vec<FiducialTouch> = touches
                    .iter()
                    .map(|t| {
                        let exact = truth.apply(&Point3::from(t.implant));
                        let e = Vector3::from_fn(|_, _| noise.sample(&mut rng));
                        FiducialTouch {
                            base: (exact + e).coords.into(),
                            ..t.clone()
                        }
                    })
                    .collect();
                let fit = localize(&noisy, 1.0).unwrap();
                sum += (fit.transform.apply(&target) - truth.apply(&target)).norm_squared();
            }
            let actual = (sum / trials as f64).sqrt();
            let predicted = target_error_mm(&centres, sigma * 3f64.sqrt(), &target);
            assert!(
                (predicted / actual - 1.0).abs() < 0.1,
                "predicted {predicted:.4} mm, actual {actual:.4} mm"
            );
        }
    }

    #[test]
    fn touches_in_the_wrong_order_are_refused() {
        let (t, _) = touches(true);
        assert!(matches!(
            localize(&t, 0.5),
            Err(LocalizationError::FreTooLarge { .. })
        ));
        assert!(matches!(
            localize(&t[..2], 0.5),
            Err(LocalizationError::Fit(PairedPointError::TooFewPairs {
                count: 2
            }))
        ));
    }
}
