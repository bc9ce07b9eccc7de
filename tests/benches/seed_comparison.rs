//! The seed's comparison, reproduced on six phantom specimens with the cell's error models: the
//! mean gap between the resized implant and the defect, beside the seed paper's manual, optical
//! tracking and 3-D scanning results (six specimens each).
//!
//! Run: `cargo bench -p kerf-tests --bench seed_comparison`. Each specimen (one of the six defect
//! shapes) is planned by the host from a 0.05 mm-noise scan, with the clearance its error budget
//! asks for; the implant is localized from fiducial touches with 0.1 mm touch error
//! (`kerf_host::calibration::fiducials::localize`: four fiducials touched once, the cell's own,
//! then each touched three times, then eight fiducials, to measure what each buys); the
//! tool tip carries a constant 0.1 mm TCP calibration error; the robot reaches each point with
//! ±0.1 mm repeatability (3 sigma, Gaussian); the cut simulator sweeps the cutter and the gap
//! simulator measures the top edge against the true defect edge; the seat simulator presses the
//! cut implant in along the plan's insertion direction. The errors are
//! `kerf_sim::error_model::ErrorModel`'s defaults; `KERF_ERRORS=file.json` overrides them.
//! Last, what each localization costs: the `seed-localization` table of `docs/simulators.md`.

mod support {
    pub mod localizing;
}

use kerf_host::budget::Localization;
use kerf_host::calibration::fiducials::localize;
use kerf_host::frames::{Ct, Rigid, Scan};
use kerf_host::mesh::TriMesh;
use kerf_host::plan::{CutDepth, PlanInputs, plan};
use kerf_host::toolpath::path::{BevelRule, PathParams};
use kerf_protocol::link::toolpath::PointFlags;
use kerf_sim::cut::CutterPose;
use kerf_sim::error_model::ErrorModel;
use kerf_sim::phantom::DefectShape;
use kerf_sim::scanner::Surface;
use kerf_sim::seat::{bone, press};
use kerf_sim::specimen::Specimen;
use kerf_tests::documented::{SEED_COMPARISON, SEED_LOCALIZATION};
use nalgebra::{Point3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use support::localizing::{LOCALIZING, Localizing, error_models, fixture_pose, touches};

/// The seed's mean gaps per specimen, mm (manual, optical tracking, 3-D scanning).
const SEED: [[f64; 6]; 3] = [
    [2.25, 4.02, 2.47, 1.92, 1.78, 2.42],
    [1.45, 1.59, 2.47, 1.78, 1.45, 1.71],
    [0.92, 0.71, 1.40, 1.14, 0.80, 1.13],
];

fn main() {
    let errors = error_models();
    let mut summaries = Vec::new();
    for localizing in LOCALIZING {
        println!(
            "\n{} fiducials, each touched {} time(s):\n",
            localizing.fiducials, localizing.touches_each
        );
        summaries.push(compare(&errors, localizing));
    }
    println!("\nwhat each localization costs:\n");
    println!("| localization | clearance | top mean | seated |");
    println!("|---|---|---|---|");
    for (label, s) in SEED_LOCALIZATION.iter().zip(&summaries) {
        let jams = if s.jams.is_empty() {
            String::new()
        } else {
            format!(" ({})", s.jams.join("; "))
        };
        println!(
            "| {label} | {:.2} to {:.2} mm | {:.2} mm | {} of {}{jams} |",
            s.clearance_mm.0, s.clearance_mm.1, s.top_mean_mm, s.seated, s.specimens
        );
    }
}

/// What one localization gave over the six specimens.
struct Summary {
    /// The smallest and largest clearance the budgets chose, mm.
    clearance_mm: (f64, f64),
    /// The top-face gap's mean over the specimens, mm.
    top_mean_mm: f64,
    /// Specimens that seat, of how many (a refused one counts, and does not seat).
    seated: usize,
    specimens: usize,
    /// Each one that jams (its shape, how high, how deep in bone) or was refused.
    jams: Vec<String>,
}

/// Plans, cuts, measures and seats the six specimens with the implant localized by `localizing`;
/// prints a table, and returns its summary.
fn compare(errors: &ErrorModel, localizing: Localizing) -> Summary {
    println!("| {} |", SEED_COMPARISON.join(" | "));
    println!("|{}", "---|".repeat(SEED_COMPARISON.len()));
    let mut kerf_means = Vec::new();
    let mut seated = 0;
    let mut jams = Vec::new();
    let mut clearance_mm = (f64::INFINITY, 0.0f64);
    for (k, shape) in DefectShape::ALL.iter().enumerate() {
        let seed = 11 + k as u64;
        let case = Specimen::with_errors(seed, *shape, 1.0, 0.5, errors);
        let ct = TriMesh::new(case.intact.vertices.clone(), case.intact.faces.clone());
        let implant = TriMesh::new(case.implant.0.clone(), case.implant.1.clone());
        let scan = TriMesh::new(case.scan.vertices.clone(), case.scan.faces.clone());
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        // The implant on its fixture in the base frame, and its localization from the touches.
        let truth = fixture_pose(k);
        let touches = touches(
            &truth,
            &case.defective.defect_centre,
            localizing,
            errors,
            &mut rng,
        );
        let fit = localize(&touches, 0.5).unwrap_or_else(|e| panic!("{e}"));
        let estimated = fit.transform;
        let params = PathParams {
            depth_mm: case.defective.params.thickness_mm,
            bevel: BevelRule::FollowWall,
            ..Default::default()
        };
        let inputs = PlanInputs {
            implant_to_base: estimated,
            depth: CutDepth::Given(params.depth_mm),
            localization: Some(Localization {
                fiducials: touches.iter().map(|t| Point3::from(t.implant)).collect(),
                fre_rms_mm: fit.fre_rms_mm,
            }),
            ..PlanInputs::new(
                &ct,
                &scan,
                &implant,
                Rigid::<Scan, Ct>::from_isometry(case.start),
            )
        };
        let p = match plan(&inputs, &params) {
            Ok(p) => p,
            Err(e) => {
                // A refusal is the system's answer for this specimen: nothing is cut.
                println!(
                    "| {} | {} | {:.2} | {:.2} | {:.2} | refused: {e} | | | | | | |",
                    k + 1,
                    shape.name(),
                    SEED[0][k],
                    SEED[1][k],
                    SEED[2][k]
                );
                jams.push(format!("{}: refused", shape.name()));
                continue;
            }
        };
        // What the robot does: each base-frame point with the TCP error and its repeatability;
        // seen from the implant, which sits at its true pose.
        let tcp_error = errors.tcp_offset(&mut rng);
        let to_implant = truth.inverse();
        let poses: Vec<CutterPose> = p
            .points
            .iter()
            .filter(|q| {
                !q.flags
                    .intersects(PointFlags::LEAD_IN | PointFlags::LEAD_OUT)
            })
            .map(|q| {
                let reached =
                    Point3::from(q.position_mm) + tcp_error + errors.repeatability(&mut rng);
                CutterPose {
                    tip: to_implant.apply(&reached),
                    axis: to_implant.apply_vector(&Vector3::from(q.axis)),
                }
            })
            .collect();
        let (t, b) = case.measure_cut(&poses, params.cutter_radius_mm).unwrap();
        let (t, b) = (t.expect("top"), b.expect("bottom"));
        let (v, f) = &case.implant;
        let implant_surface = Surface {
            vertices: v.clone(),
            faces: f.clone(),
        };
        let skull = Surface {
            vertices: case.defective.vertices.clone(),
            faces: case.defective.faces.clone(),
        };
        let top_side = case.defective.defect_centre.coords.normalize();
        let bone = bone(&skull).unwrap_or_else(|e| panic!("{e}"));
        let (seat, _) = press(
            &implant_surface,
            &bone,
            &poses,
            params.cutter_radius_mm,
            &top_side,
            &Vector3::from(p.report.insertion.direction),
        )
        .unwrap_or_else(|e| panic!("{e}"));
        let seat = seat.result;
        seated += usize::from(seat.seats);
        if !seat.seats {
            jams.push(format!(
                "{}: {:.2} mm up, {:.2} mm in bone",
                shape.name(),
                seat.jam_height_mm,
                seat.deepest_interference_mm
            ));
        }
        let clearance = p.report.budget.clearance_mm;
        clearance_mm = (clearance_mm.0.min(clearance), clearance_mm.1.max(clearance));
        kerf_means.push(t.mean_mm);
        println!(
            "| {} | {} | {:.2} | {:.2} | {:.2} | **{:.2}** | {:.2} | {:.2} | {:.2} | {} | {:.0} % | {:.3} |",
            k + 1,
            shape.name(),
            SEED[0][k],
            SEED[1][k],
            SEED[2][k],
            t.mean_mm,
            t.max_mm,
            b.mean_mm,
            p.report.budget.clearance_mm,
            if seat.seats {
                "seats".to_string()
            } else {
                format!("jams {:.2} mm up", seat.jam_height_mm)
            },
            100.0 * t.too_large,
            seat.deepest_interference_mm
        );
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    println!(
        "| mean | | {:.2} | {:.2} | {:.2} | **{:.2}** | | | | {seated} of {} | | |",
        mean(&SEED[0]),
        mean(&SEED[1]),
        mean(&SEED[2]),
        mean(&kerf_means),
        DefectShape::ALL.len()
    );
    Summary {
        clearance_mm,
        top_mean_mm: mean(&kerf_means),
        seated,
        specimens: DefectShape::ALL.len(),
        jams,
    }
}
