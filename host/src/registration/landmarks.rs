//! Paired-point rigid registration (Arun, Horn, Umeyama: the SVD of the cross-covariance), with the
//! reflection case handled, and the landmark file format.
//!
//! Landmark file (JSON, millimetres): `{"pairs": [{"name": "nasion", "scan": [x, y, z],
//! "ct": [x, y, z]}, ...]}` with at least three pairs that are not collinear.

use nalgebra::{Matrix3, Point3, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::Path;

use crate::frames::{Frame, Rigid};

/// Why paired points gave no transform.
#[derive(Debug, Clone, PartialEq)]
pub enum PairedPointError {
    /// Fewer than three pairs.
    TooFewPairs {
        /// How many were given.
        count: usize,
    },
    /// The two lists differ in length.
    LengthMismatch,
    /// A coordinate is NaN or infinite.
    NonFinite,
    /// The points are (nearly) collinear or coincident: rotation about their line is undetermined.
    Degenerate,
}

impl std::fmt::Display for PairedPointError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PairedPointError::TooFewPairs { count } => {
                write!(f, "{count} point pairs given; at least 3 are needed")
            }
            PairedPointError::LengthMismatch => f.write_str("the two point lists differ in length"),
            PairedPointError::NonFinite => f.write_str("a landmark coordinate is NaN or infinite"),
            PairedPointError::Degenerate => f.write_str(
                "the landmarks are (nearly) collinear; pick three or more spread over the skull",
            ),
        }
    }
}

impl std::error::Error for PairedPointError {}

/// A rigid fit with its fiducial registration error.
#[derive(Debug, Clone, Copy)]
pub struct PairedFit<F: Frame, T: Frame> {
    /// The transform mapping `from` points onto `to` points.
    pub transform: Rigid<F, T>,
    /// RMS distance between mapped `from` points and `to` points (fiducial registration error), mm.
    pub fre_rms_mm: f64,
    /// Largest such distance, mm.
    pub fre_max_mm: f64,
    /// RMS distance of the best fit that may also mirror (a reflection in place of the
    /// rotation), mm: well below `fre_rms_mm` when one point set is the other's mirror image,
    /// equal to it otherwise.
    pub mirror_rms_mm: f64,
}

/// Least-squares rigid transform mapping `from[i]` onto `to[i]` (no scaling).
pub fn fit_rigid<F: Frame, T: Frame>(
    from: &[Point3<f64>],
    to: &[Point3<f64>],
) -> Result<PairedFit<F, T>, PairedPointError> {
    if from.len() != to.len() {
        return Err(PairedPointError::LengthMismatch);
    }
    if from.len() < 3 {
        return Err(PairedPointError::TooFewPairs { count: from.len() });
    }
    if !from
        .iter()
        .chain(to)
        .all(|p| p.coords.iter().all(|c| c.is_finite()))
    {
        return Err(PairedPointError::NonFinite);
    }
    let n = from.len() as f64;
    let ca = from.iter().map(|p| p.coords).sum::<Vector3<f64>>() / n;
    let cb = to.iter().map(|p| p.coords).sum::<Vector3<f64>>() / n;
    let mut cov = Matrix3::zeros();
    for (a, b) in from.iter().zip(to) {
        cov += (b.coords - cb) * (a.coords - ca).transpose();
    }
    let svd = cov.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err(PairedPointError::Degenerate);
    };
    let mut s = svd.singular_values;
    s.as_mut_slice().sort_by(|a, b| b.total_cmp(a));
    let spread = from
        .iter()
        .map(|p| (p.coords - ca).norm_squared())
        .sum::<f64>();
    // Rank 2 is enough for a unique rotation; below that the points are collinear.
    if spread <= 0.0 || s[1] <= 1e-9 * s[0].max(1e-300) {
        return Err(PairedPointError::Degenerate);
    }
    // Reflection case: force det(R) = +1 by flipping the axis of the smallest singular value.
    let d = (u * v_t).determinant().signum();
    let mut correction = Matrix3::identity();
    let smallest = (0..3)
        .min_by(|&i, &j| svd.singular_values[i].total_cmp(&svd.singular_values[j]))
        .unwrap_or(2);
    correction[(smallest, smallest)] = d;
    let r = u * correction * v_t;
    let rotation = nalgebra::Rotation3::from_matrix_unchecked(r);
    let translation = cb - rotation * ca;
    let transform = Rigid::from_parts(rotation, translation);
    let errors: Vec<f64> = from
        .iter()
        .zip(to)
        .map(|(a, b)| (transform.apply(a) - b).norm())
        .collect();
    let fre_rms_mm = (errors.iter().map(|e| e * e).sum::<f64>() / n).sqrt();
    // Without the correction the least-squares map is a reflection exactly when d < 0.
    let mirror_rms_mm = if d < 0.0 {
        let m = u * v_t;
        let sum: f64 = from
            .iter()
            .zip(to)
            .map(|(a, b)| (m * (a.coords - ca) - (b.coords - cb)).norm_squared())
            .sum();
        (sum / n).sqrt()
    } else {
        fre_rms_mm
    };
    Ok(PairedFit {
        transform,
        fre_rms_mm,
        fre_max_mm: errors.iter().copied().fold(0.0, f64::max),
        mirror_rms_mm,
    })
}

/// One landmark seen in both the scan and the CT.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LandmarkPair {
    /// Anatomical or fiducial name.
    pub name: String,
    /// Position in the scan, mm.
    pub scan: [f64; 3],
    /// Position in the CT, mm.
    pub ct: [f64; 3],
}

/// A landmark file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LandmarkFile {
    /// The pairs.
    pub pairs: Vec<LandmarkPair>,
}

/// Reads a landmark file; errors name the file.
pub fn read_landmarks(path: &Path) -> Result<LandmarkFile, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    serde_json::from_str(&text).map_err(|e| {
        format!(
            "{}: not a landmark file ({e}); expected {{\"pairs\": [{{\"name\": ..., \"scan\": [x, y, z], \"ct\": [x, y, z]}}, ...]}}",
            path.display()
        )
    })
}

/// Where a landmark file's points lie against the models: the median distance from each column's
/// points to the nearest vertex of a model, mm. A point picked on a model lies on it; a CT column
/// on the scan is a swap, on neither model another frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Placement {
    /// The CT column to the CT.
    pub ct_on_ct_mm: f64,
    /// The scan column to the CT.
    pub scan_on_ct_mm: f64,
    /// The CT column to the scan.
    pub ct_on_scan_mm: f64,
}

/// The [`Placement`] of the `scan` and `ct` columns against the two models' vertices (each
/// landmark's nearest vertex by a full pass: a handful of points do not repay an index).
pub fn placement(
    scan: &[Point3<f64>],
    ct: &[Point3<f64>],
    scan_model: &[Point3<f64>],
    ct_model: &[Point3<f64>],
) -> Placement {
    let median = |points: &[Point3<f64>], model: &[Point3<f64>]| {
        let mut d: Vec<f64> = points
            .iter()
            .map(|p| {
                model
                    .par_iter()
                    .map(|v| (v - p).norm_squared())
                    .reduce(|| f64::INFINITY, f64::min)
                    .sqrt()
            })
            .collect();
        d.sort_by(f64::total_cmp);
        d.get(d.len() / 2).copied().unwrap_or(0.0)
    };
    Placement {
        ct_on_ct_mm: median(ct, ct_model),
        scan_on_ct_mm: median(scan, ct_model),
        ct_on_scan_mm: median(ct, scan_model),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frames::{Ct, Scan};
    use nalgebra::{Rotation3, Vector3};

    fn truth() -> Rigid<Scan, Ct> {
        Rigid::from_parts(
            Rotation3::from_euler_angles(0.4, -0.2, 1.3),
            Vector3::new(10.0, -20.0, 5.0),
        )
    }

    #[test]
    fn recovers_a_known_transform_exactly_from_three_points() {
        let a = [
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(80.0, 0.0, 0.0),
            Point3::new(0.0, 60.0, 10.0),
        ];
        let b: Vec<_> = a.iter().map(|p| truth().apply(p)).collect();
        let fit = fit_rigid::<Scan, Ct>(&a, &b).unwrap();
        let (deg, mm) = fit.transform.difference(&truth());
        assert!(deg < 1e-9 && mm < 1e-9, "{deg} deg {mm} mm");
        assert!(fit.fre_rms_mm < 1e-9);
    }

    #[test]
    fn a_mirror_image_fits_a_reflection_far_better_than_a_rotation() {
        let a = [
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(80.0, 0.0, 0.0),
            Point3::new(0.0, 60.0, 10.0),
            Point3::new(30.0, 20.0, 40.0),
            Point3::new(-20.0, 35.0, 25.0),
        ];
        let rigid: Vec<_> = a.iter().map(|p| truth().apply(p)).collect();
        let fit = fit_rigid::<Scan, Ct>(&a, &rigid).unwrap();
        assert!(fit.fre_rms_mm < 1e-9 && fit.mirror_rms_mm < 1e-9);
        let mirrored: Vec<_> = a.iter().map(|p| Point3::new(-p.x, p.y, p.z)).collect();
        let fit = fit_rigid::<Scan, Ct>(&mirrored, &rigid).unwrap();
        assert!(fit.mirror_rms_mm < 1e-9, "{}", fit.mirror_rms_mm);
        assert!(fit.fre_rms_mm > 5.0, "{}", fit.fre_rms_mm);
    }

    #[test]
    fn placement_tells_a_column_on_its_model_from_one_on_the_other_or_on_neither() {
        let grid = |z: f64| -> Vec<Point3<f64>> {
            (0..400)
                .map(|k| Point3::new(f64::from(k % 20), f64::from(k / 20), z))
                .collect()
        };
        let (scan_model, ct_model) = (grid(0.0), grid(50.0));
        let on_scan = [Point3::new(3.2, 4.1, 0.0), Point3::new(10.0, 12.0, 0.3)];
        let on_ct = [Point3::new(5.0, 5.0, 50.0), Point3::new(1.0, 17.0, 50.2)];
        let right = placement(&on_scan, &on_ct, &scan_model, &ct_model);
        assert!(right.ct_on_ct_mm < 0.5 && right.scan_on_ct_mm > 40.0);
        let swapped = placement(&on_ct, &on_scan, &scan_model, &ct_model);
        assert!(swapped.ct_on_ct_mm > 40.0 && swapped.ct_on_scan_mm < 0.5);
        assert!(swapped.scan_on_ct_mm < 0.5);
    }

    #[test]
    fn coplanar_points_do_not_produce_a_reflection() {
        // Four coplanar points: the SVD can return a reflection; the result must be a rotation.
        let a = [
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(50.0, 0.0, 0.0),
            Point3::new(0.0, 50.0, 0.0),
            Point3::new(50.0, 50.0, 0.0),
        ];
        let b: Vec<_> = a
            .iter()
            .map(|p| truth().apply(p) + Vector3::new(0.01, -0.02, 0.015))
            .collect();
        let fit = fit_rigid::<Scan, Ct>(&a, &b).unwrap();
        assert!(
            (fit.transform
                .isometry()
                .rotation
                .to_rotation_matrix()
                .matrix()
                .determinant()
                - 1.0)
                .abs()
                < 1e-12
        );
        assert!(fit.transform.difference(&truth()).0 < 0.05);
    }

    #[test]
    fn noisy_landmarks_report_their_fre() {
        let a = [
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(80.0, 0.0, 0.0),
            Point3::new(0.0, 60.0, 10.0),
            Point3::new(30.0, 30.0, 40.0),
        ];
        let noise = [
            Vector3::new(1.0, 0.0, 0.0),
            Vector3::new(0.0, -1.0, 0.0),
            Vector3::new(0.0, 0.0, 1.0),
            Vector3::new(-1.0, 1.0, 0.0),
        ];
        let b: Vec<_> = a
            .iter()
            .zip(noise)
            .map(|(p, n)| truth().apply(p) + n)
            .collect();
        let fit = fit_rigid::<Scan, Ct>(&a, &b).unwrap();
        assert!(
            fit.fre_rms_mm > 0.3 && fit.fre_rms_mm < 1.2,
            "{}",
            fit.fre_rms_mm
        );
    }

    #[test]
    fn degenerate_inputs_are_refused() {
        let p = |x| Point3::new(x, 2.0 * x, 0.0);
        assert_eq!(
            fit_rigid::<Scan, Ct>(&[p(0.0), p(1.0)], &[p(0.0), p(1.0)]).unwrap_err(),
            PairedPointError::TooFewPairs { count: 2 }
        );
        let line = [p(0.0), p(1.0), p(5.0)];
        assert_eq!(
            fit_rigid::<Scan, Ct>(&line, &line).unwrap_err(),
            PairedPointError::Degenerate
        );
        let nan = [p(0.0), p(1.0), Point3::new(f64::NAN, 0.0, 0.0)];
        assert_eq!(
            fit_rigid::<Scan, Ct>(&nan, &line).unwrap_err(),
            PairedPointError::NonFinite
        );
        assert_eq!(
            fit_rigid::<Scan, Ct>(&line, &line[..2]).unwrap_err(),
            PairedPointError::LengthMismatch
        );
    }
}
