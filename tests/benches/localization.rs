//! What each way of localizing the implant on its fixture buys: the localization's error at the
//! defect's rim, measured against the truth on the six phantom specimens of the seed's comparison.
//!
//! Run: `cargo bench -p kerf-tests --bench localization`. For each specimen (one per defect
//! shape, held as the seed's comparison holds it), many draws of each option:
//! - fiducial touches with the error model's touch error, fitted by
//!   `kerf_host::calibration::fiducials::localize`: four fiducials touched once, four touched
//!   three times each (the cell's own), eight touched once; beside each, the error that
//!   Fitzpatrick's formula predicts from the true touch error (`target_error_mm`, what the error
//!   budget counts);
//! - a scan of the implant on the fixture by a scanner the robot holds
//!   (`kerf_sim::fixture::robot_held_scan`), registered onto the implant model by the planner's
//!   ICP (`kerf_host::registration::register_to_target`) from the cell's touches' pose: once with
//!   the scanner's calibration to the base exact (the ICP's own error on the implant's surface),
//!   once with the error model's (0.4 mm).
//!
//! The figure is the 3D RMS, over the true top rim's points, of the distance between where the
//! localized implant puts each point and where it is. The errors are
//! `kerf_sim::error_model::ErrorModel`'s defaults; `KERF_ERRORS=file.json` overrides them. The
//! table is the `localization-error` table of `docs/simulators.md`.

mod support {
    pub mod localizing;
}

use kerf_host::calibration::fiducials::{localize, target_error_mm};
use kerf_host::frames::{Base, Ct, Implant, Rigid, Scan};
use kerf_host::mesh::TriMesh;
use kerf_host::registration::icp::{IcpParams, IcpTarget};
use kerf_host::registration::{StageTimes, register_to_target};
use kerf_sim::error_model::ErrorModel;
use kerf_sim::fixture::robot_held_scan;
use kerf_sim::phantom::DefectShape;
use kerf_sim::scanner::Surface;
use kerf_sim::specimen::Specimen;
use kerf_tests::documented::{LOCALIZATION_BY_SCAN, SEED_LOCALIZATION};
use nalgebra::Point3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use support::localizing::{LOCALIZING, error_models, fixture_pose, touches};

/// Draws of each fiducial option per specimen.
const TOUCH_DRAWS: usize = 200;

/// Scans per specimen for each scanner calibration.
const SCAN_DRAWS: usize = 10;

/// One option's errors at the rim over every draw and specimen, mm (3D RMS per draw), what was
/// predicted for each specimen (none for a scan), and the specimens of the draws refused.
#[derive(Default)]
struct Measured {
    errors_mm: Vec<f64>,
    predicted_mm: Vec<f64>,
    refused: Vec<&'static str>,
}

impl Measured {
    /// Its table row: mean and worst draw, the mean prediction, the refusals.
    fn row(&self, label: &str) -> String {
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
        let worst = self.errors_mm.iter().copied().fold(0.0, f64::max);
        let predicted = if self.predicted_mm.is_empty() {
            "-".to_string()
        } else {
            format!("{:.3} mm", mean(&self.predicted_mm))
        };
        let refused = if self.refused.is_empty() {
            String::new()
        } else {
            let mut on = self.refused.clone();
            on.dedup();
            format!(" ({} refused, on {})", self.refused.len(), on.join(", "))
        };
        format!(
            "| {label} | {:.3} mm | {worst:.3} mm | {predicted} | {}{refused} |",
            mean(&self.errors_mm),
            self.errors_mm.len()
        )
    }
}

/// 3D RMS over `rim` (implant frame) of where `estimated` puts each point against `truth`.
fn rim_error_mm(
    rim: &[Point3<f64>],
    estimated: &Rigid<Implant, Base>,
    truth: &Rigid<Implant, Base>,
) -> f64 {
    let sum: f64 = rim
        .iter()
        .map(|p| (estimated.apply(p) - truth.apply(p)).norm_squared())
        .sum();
    (sum / rim.len() as f64).sqrt()
}

fn main() {
    let errors = error_models();
    let exact_scanner = ErrorModel {
        scanner_calibration_mm: 0.0,
        ..errors
    };
    let mut touched: Vec<Measured> = LOCALIZING.iter().map(|_| Measured::default()).collect();
    let mut scanned: Vec<Measured> = vec![Measured::default(), Measured::default()];
    for (k, shape) in DefectShape::ALL.iter().enumerate() {
        let seed = 11 + k as u64;
        let case = Specimen::with_errors(seed, *shape, 1.0, 0.5, &errors);
        let truth = fixture_pose(k);
        let centre = case.defective.defect_centre;
        let rim = case.defective.outer_contour_points();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for (localizing, measured) in LOCALIZING.iter().zip(&mut touched) {
            // The touched points in the implant frame are the same in every draw; only where the
            // base sees them moves.
            let mut fiducials: Vec<Point3<f64>> = Vec::new();
            for _ in 0..TOUCH_DRAWS {
                let touches = touches(&truth, &centre, *localizing, &errors, &mut rng);
                let fit = localize(&touches, 0.5).unwrap_or_else(|e| panic!("{e}"));
                measured
                    .errors_mm
                    .push(rim_error_mm(&rim, &fit.transform, &truth));
                fiducials = touches.iter().map(|t| Point3::from(t.implant)).collect();
            }
            let touch_rms_mm = errors.touch_sigma_mm * 3f64.sqrt();
            let predicted: f64 = rim
                .iter()
                .map(|p| target_error_mm(&fiducials, touch_rms_mm, p).powi(2))
                .sum::<f64>()
                / rim.len() as f64;
            measured.predicted_mm.push(predicted.sqrt());
        }
        let (v, f) = &case.implant;
        let implant = Surface {
            vertices: v.clone(),
            faces: f.clone(),
        };
        let target = IcpTarget::new(TriMesh::new(v.clone(), f.clone()))
            .unwrap_or_else(|| panic!("{}: the implant has no triangles", shape.name()));
        for (model, measured) in [&exact_scanner, &errors].into_iter().zip(&mut scanned) {
            for _ in 0..SCAN_DRAWS {
                let start = localize(
                    &touches(&truth, &centre, LOCALIZING[1], &errors, &mut rng),
                    0.5,
                )
                .unwrap_or_else(|e| panic!("{e}"));
                let scan = robot_held_scan(
                    &implant,
                    truth.isometry(),
                    &centre,
                    &centre.coords,
                    model,
                    &mut rng,
                )
                .unwrap_or_else(|e| panic!("{}: {e}", shape.name()));
                let scan = TriMesh::new(scan.vertices, scan.faces);
                // The scan is in the base and the target in the implant frame: the registration
                // maps base -> implant, from the touches' pose.
                let initial =
                    Rigid::<Scan, Ct>::from_isometry(*start.transform.inverse().isometry());
                match register_to_target(
                    &target,
                    &scan,
                    &scan.boundary_vertices(),
                    initial,
                    &IcpParams::default(),
                    StageTimes::default(),
                ) {
                    Ok(r) => {
                        let estimated = Rigid::<Implant, Base>::from_isometry(
                            *r.icp.transform.inverse().isometry(),
                        );
                        measured
                            .errors_mm
                            .push(rim_error_mm(&rim, &estimated, &truth));
                    }
                    Err(e) => {
                        println!("{}: refused: {e}", shape.name());
                        measured.refused.push(shape.name());
                    }
                }
            }
        }
        println!("{} measured", shape.name());
    }
    println!("\nthe localization's error at the rim, 3D RMS over the rim's points:\n");
    println!("| localization | mean | worst draw | predicted | draws |");
    println!("|---|---|---|---|---|");
    let labels = SEED_LOCALIZATION.iter().chain(&LOCALIZATION_BY_SCAN);
    for (label, measured) in labels.zip(touched.iter().chain(&scanned)) {
        println!("{}", measured.row(label));
    }
}
