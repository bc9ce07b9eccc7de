//! The cell's error models: what the simulators add to the ideal, each documented with its source
//! and configurable (defaults here; a JSON file of the same fields overrides them).
//!
//! - **Robot repeatability**: ±0.1 mm (3σ) for the LBR iiwa 7 R800 (KUKA's datasheet, ISO 9283),
//!   drawn per reached point, Gaussian per axis.
//! - **TCP calibration error**: a constant offset of the cutter tip from where the controller
//!   thinks it is (what a pivot calibration leaves), 0.1 mm in a random direction per run.
//! - **Fiducial touch error**: each touch of a fiducial with the TCP, Gaussian per axis, σ 0.1 mm.
//! - **Scanner noise**: Gaussian per coordinate on the handheld scan, σ 0.05 mm (a metrology-grade
//!   handheld scanner's stated accuracy).
//! - **Robot-held scanner's calibration**: where a scanner the robot holds places its points in the
//!   base, a constant offset of 0.4 mm in a random direction per scan: the mean measurement error
//!   Zhou et al. report for a fringe-projection scanner on an industrial robot after a joint
//!   hand-eye and kinematic calibration (Sensors 2025, 25(15), 4661). Only the measurement of
//!   what a scan of the implant on its fixture would buy uses it (`tests/benches/localization.rs`).

use std::path::Path;

use nalgebra::Vector3;
use rand::Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

/// The error models, mm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ErrorModel {
    /// Robot repeatability, 3σ, mm.
    pub repeatability_3sigma_mm: f64,
    /// TCP calibration error (a constant offset), mm.
    pub tcp_error_mm: f64,
    /// Fiducial touch error, σ per axis, mm.
    pub touch_sigma_mm: f64,
    /// Scanner noise, σ per coordinate, mm.
    pub scan_noise_mm: f64,
    /// A robot-held scanner's calibration to the base (a constant offset), mm.
    pub scanner_calibration_mm: f64,
}

impl Default for ErrorModel {
    fn default() -> Self {
        Self {
            repeatability_3sigma_mm: 0.1,
            tcp_error_mm: 0.1,
            touch_sigma_mm: 0.1,
            scan_noise_mm: 0.05,
            scanner_calibration_mm: 0.4,
        }
    }
}

/// A Gaussian draw per axis with standard deviation `sigma` (none for zero).
fn gaussian(rng: &mut impl Rng, sigma: f64) -> Vector3<f64> {
    match Normal::new(0.0, sigma) {
        Ok(n) if sigma > 0.0 => Vector3::new(n.sample(rng), n.sample(rng), n.sample(rng)),
        _ => Vector3::zeros(),
    }
}

/// A unit vector in a uniformly random direction.
fn random_direction(rng: &mut impl Rng) -> Vector3<f64> {
    gaussian(rng, 1.0)
        .try_normalize(1e-12)
        .unwrap_or_else(Vector3::x)
}

impl ErrorModel {
    /// Reads a model from a JSON file; fields left out keep their defaults.
    pub fn from_json(path: &Path) -> Result<ErrorModel, String> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        let model: ErrorModel =
            serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
        let values = [
            model.repeatability_3sigma_mm,
            model.tcp_error_mm,
            model.touch_sigma_mm,
            model.scan_noise_mm,
            model.scanner_calibration_mm,
        ];
        if values.iter().any(|v| !v.is_finite() || *v < 0.0) {
            return Err(format!(
                "{}: every error must be a finite number of mm, zero or more",
                path.display()
            ));
        }
        Ok(model)
    }

    /// Where the robot ends up relative to a commanded point: its repeatability, one draw.
    pub fn repeatability(&self, rng: &mut impl Rng) -> Vector3<f64> {
        gaussian(rng, self.repeatability_3sigma_mm / 3.0)
    }

    /// The run's TCP calibration offset: `tcp_error_mm` in a random direction.
    pub fn tcp_offset(&self, rng: &mut impl Rng) -> Vector3<f64> {
        random_direction(rng) * self.tcp_error_mm
    }

    /// One scan's calibration offset of a robot-held scanner: `scanner_calibration_mm` in a random
    /// direction.
    pub fn scanner_offset(&self, rng: &mut impl Rng) -> Vector3<f64> {
        random_direction(rng) * self.scanner_calibration_mm
    }

    /// One fiducial touch's error.
    pub fn touch(&self, rng: &mut impl Rng) -> Vector3<f64> {
        gaussian(rng, self.touch_sigma_mm)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn the_draws_have_the_configured_spread() {
        let m = ErrorModel::default();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let n = 20_000;
        let rms = |f: &mut dyn FnMut(&mut ChaCha8Rng) -> Vector3<f64>, rng: &mut ChaCha8Rng| {
            ((0..n).map(|_| f(rng).norm_squared()).sum::<f64>() / (3 * n) as f64).sqrt()
        };
        let r = rms(&mut |g| m.repeatability(g), &mut rng);
        assert!((r - 0.1 / 3.0).abs() < 0.002, "repeatability sigma {r}");
        let t = rms(&mut |g| m.touch(g), &mut rng);
        assert!((t - 0.1).abs() < 0.005, "touch sigma {t}");
        assert!((m.tcp_offset(&mut rng).norm() - 0.1).abs() < 1e-12);
        assert!((m.scanner_offset(&mut rng).norm() - 0.4).abs() < 1e-12);
    }

    #[test]
    fn a_model_file_overrides_what_it_names_and_refuses_what_it_does_not_know() {
        let dir = std::env::temp_dir().join(format!("kerf-errors-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let path = dir.join("errors.json");
        std::fs::write(&path, r#"{"tcp_error_mm": 0.3}"#).expect("write");
        let m = ErrorModel::from_json(&path).expect("valid");
        assert_eq!(m.tcp_error_mm, 0.3);
        assert_eq!(m.scan_noise_mm, 0.05);
        std::fs::write(&path, r#"{"tcp_eror_mm": 0.3}"#).expect("write");
        assert!(ErrorModel::from_json(&path).is_err());
        std::fs::write(&path, r#"{"touch_sigma_mm": -1}"#).expect("write");
        assert!(ErrorModel::from_json(&path).is_err());
        std::fs::remove_dir_all(&dir).ok();
    }
}
