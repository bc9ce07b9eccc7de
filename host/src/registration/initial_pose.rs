//! The initial scan -> CT pose that registration starts from: fitted to hand-picked landmark
//! pairs (refused when the pairs are mirrored, swapped, off the CT model or do not fit one rigid
//! motion), or read from a transform file.

use std::path::Path;

use nalgebra::{Matrix4, Point3};

use crate::frames::{Ct, Rigid, Scan};
use crate::mesh::TriMesh;

/// Why there is no initial pose.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PoseError {
    /// A file cannot be read or makes no sense.
    Input(String),
    /// The landmark pairs were read but cannot be trusted (mirrored, swapped, off the model, no
    /// rigid fit).
    Refused(String),
}

impl std::fmt::Display for PoseError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PoseError::Input(m) | PoseError::Refused(m) => f.write_str(m),
        }
    }
}

/// An initial scan -> CT pose, and the landmark fit's registration error (rms, max, mm) when
/// it came from landmarks.
pub type InitialPose = (Rigid<Scan, Ct>, Option<(f64, f64)>);

/// Worst landmark pair's distance from the rigid fit beyond which the pairs are refused, mm: a
/// landmark picked by hand is off by a few millimetres at most.
pub const MAX_LANDMARK_FRE_MM: f64 = 10.0;

/// A rigid landmark fit worse than this (rms, mm) and [`MIRROR_RATIO`] times worse than the fit
/// that may mirror is a mirrored scan: hand-picked landmarks on the right scan fit within a few
/// millimetres, on a mirror image the fit that mirrors is the one within them.
pub const MIRROR_MIN_RMS_MM: f64 = 1.0;
/// See [`MIRROR_MIN_RMS_MM`].
pub const MIRROR_RATIO: f64 = 3.0;

/// The initial scan -> CT pose: fitted to the landmark pairs in `landmarks` (each point scaled
/// to mm by its model's unit, `scan_mm` and `ct_mm`), with the fit's registration error (rms,
/// max, mm); or read from `init` ([`read_scan_to_ct`]).
pub fn find(
    landmarks: Option<&Path>,
    init: Option<&Path>,
    (scan_mm, ct_mm): (f64, f64),
    (scan_model, ct_model): (&TriMesh, &TriMesh),
) -> Result<InitialPose, PoseError> {
    match (landmarks, init) {
        (Some(path), _) => {
            let file = super::landmarks::read_landmarks(path).map_err(PoseError::Input)?;
            let scan: Vec<Point3<f64>> = file
                .pairs
                .iter()
                .map(|p| Point3::from(p.scan) * scan_mm)
                .collect();
            let ct: Vec<Point3<f64>> = file
                .pairs
                .iter()
                .map(|p| Point3::from(p.ct) * ct_mm)
                .collect();
            let fit = super::landmarks::fit_rigid(&scan, &ct)
                .map_err(|e| PoseError::Input(format!("{}: {e}", path.display())))?;
            check_placement(path, &scan, &ct, scan_model, ct_model)?;
            if fit.fre_rms_mm > MIRROR_MIN_RMS_MM
                && fit.mirror_rms_mm * MIRROR_RATIO < fit.fre_rms_mm
            {
                return Err(PoseError::Refused(format!(
                    "{}: the landmark pairs fit a mirror image (rms {:.1} mm) far better than a \
                     rigid motion ({:.1} mm): the scan is mirrored (one axis flipped, left and \
                     right swapped); export it again without mirroring",
                    path.display(),
                    fit.mirror_rms_mm,
                    fit.fre_rms_mm
                )));
            }
            if fit.fre_max_mm > MAX_LANDMARK_FRE_MM {
                return Err(PoseError::Refused(format!(
                    "{}: the landmark pairs do not fit one rigid motion (worst pair {:.1} mm off, \
                     limit {MAX_LANDMARK_FRE_MM} mm): a pair named wrongly, points picked on \
                     different features, or a mirrored scan",
                    path.display(),
                    fit.fre_max_mm
                )));
            }
            Ok((fit.transform, Some((fit.fre_rms_mm, fit.fre_max_mm))))
        }
        (None, Some(path)) => Ok((read_scan_to_ct(path)?, None)),
        (None, None) => Err(PoseError::Input("give --landmarks or --init".into())),
    }
}

/// A landmark lies on the model it was picked on: the model's nearest vertex within this, mm
/// (a hand-picked point is on the surface; the vertices are about 1 mm apart).
pub const ON_MODEL_MM: f64 = 3.0;

/// Refuses landmarks whose CT column is not on the CT model: swapped (each column on the other
/// model), or on neither (another frame or unit than the model's). A scan column off the scan
/// is left to the checks of the scan itself, whose messages name a wrong scan file.
fn check_placement(
    path: &Path,
    scan: &[Point3<f64>],
    ct: &[Point3<f64>],
    scan_model: &TriMesh,
    ct_model: &TriMesh,
) -> Result<(), PoseError> {
    for (model, name) in [(scan_model, "scan"), (ct_model, "CT")] {
        if model.vertices.is_empty() {
            return Err(PoseError::Input(format!(
                "the {name} model has no vertices"
            )));
        }
    }
    let place = super::landmarks::placement(scan, ct, &scan_model.vertices, &ct_model.vertices);
    let refuse = |what: String| Err(PoseError::Refused(format!("{}: {what}", path.display())));
    let on = |mm: f64| mm <= ON_MODEL_MM;
    if !on(place.ct_on_ct_mm) && on(place.scan_on_ct_mm) && on(place.ct_on_scan_mm) {
        return refuse(format!(
            "the landmarks' scan and CT columns are swapped: the \"ct\" points lie on the scan and \
             the \"scan\" points on the CT (median {:.1} mm off the CT model); exchange them",
            place.ct_on_ct_mm
        ));
    }
    if !on(place.ct_on_ct_mm) {
        return refuse(format!(
            "the CT landmarks do not lie on the CT model (median {:.1} mm off it): taken in \
             another frame or unit than the CT model's (a RAS/LPS flip, another export); pick them \
             on the CT model as loaded",
            place.ct_on_ct_mm
        ));
    }
    Ok(())
}

/// An initial scan -> CT transform, mm: a transform file (`kerf register --out`: `{"from": "Scan",
/// "to": "Ct", "matrix": [[4 x 4]]}`) or a plain row-major 4x4 JSON array, as other tools write
/// one.
pub fn read_scan_to_ct(path: &Path) -> Result<Rigid<Scan, Ct>, PoseError> {
    let bad = |m: String| PoseError::Input(format!("{}: {m}", path.display()));
    let text = std::fs::read_to_string(path).map_err(|e| bad(e.to_string()))?;
    let value: serde_json::Value = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
    let expected = "expected {\"from\": \"Scan\", \"to\": \"Ct\", \"matrix\": [[4 x 4]]} or a row-major 4x4 array";
    let matrix = if value.is_array() {
        value
    } else {
        let (from, to) = (value["from"].as_str(), value["to"].as_str());
        if (from, to) != (Some("Scan"), Some("Ct")) {
            return Err(bad(format!(
                "maps {} -> {}, but Scan -> Ct is needed ({expected})",
                from.unwrap_or("?"),
                to.unwrap_or("?")
            )));
        }
        value["matrix"].clone()
    };
    let rows: [[f64; 4]; 4] = serde_json::from_value(matrix)
        .map_err(|e| bad(format!("not a 4x4 matrix ({e}); {expected}")))?;
    let m = Matrix4::from_fn(|i, j| rows[i][j]);
    Rigid::from_matrix(&m).ok_or_else(|| {
        bad(
            "the matrix is not a rigid transform (rotation, translation in mm, last row 0 0 0 1)"
                .into(),
        )
    })
}
