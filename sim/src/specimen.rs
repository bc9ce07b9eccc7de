//! A planning case on a phantom, as the operating room would give it: the preoperative CT (the
//! intact skull), the scan of the opened defect, the oversized implant, and the start pose a
//! landmark pick leaves (2 degrees and 2 mm off the truth).

use nalgebra::{Isometry3, Point3};

use crate::cut::{BadFace, CutterPose, Face, edge};
use crate::error_model::ErrorModel;
use crate::gap::{GapSummary, signed_gaps, summarize};
use crate::initial_pose::after_landmarks;
use crate::phantom::{DefectShape, Phantom, PhantomParams, ScanParams};
use crate::scanner::Scan;

/// Margin of the oversized implant beyond the defect's mean radius, as a factor and in mm: the
/// implant is the intact skull's tables within `1.6 r + 10 mm` of the defect centre.
const IMPLANT_SCALE: f64 = 1.6;
/// See [`IMPLANT_SCALE`].
const IMPLANT_MARGIN_MM: f64 = 10.0;

/// A phantom planning case.
#[derive(Debug, Clone)]
pub struct Specimen {
    /// The skull with its defect (ground truth for the edge).
    pub defective: Phantom,
    /// The same skull before the defect was made: the CT.
    pub intact: Phantom,
    /// The oversized implant: vertices (CT frame, mm) and faces.
    pub implant: (Vec<Point3<f64>>, Vec<[u32; 3]>),
    /// The scan of the opened defect, with its true pose.
    pub scan: Scan,
    /// The scan -> CT start pose, 2 degrees and 2 mm off the truth about the defect centre.
    pub start: Isometry3<f64>,
}

impl Specimen {
    /// The case of `seed` and `shape` with meshes at `edge_mm` and a scan at `scan_spacing_mm`,
    /// with the default scanner noise.
    pub fn new(seed: u64, shape: DefectShape, edge_mm: f64, scan_spacing_mm: f64) -> Specimen {
        Self::with_errors(
            seed,
            shape,
            edge_mm,
            scan_spacing_mm,
            &ErrorModel::default(),
        )
    }

    /// The same with the scanner noise of `errors`.
    pub fn with_errors(
        seed: u64,
        shape: DefectShape,
        edge_mm: f64,
        scan_spacing_mm: f64,
        errors: &ErrorModel,
    ) -> Specimen {
        let params = PhantomParams {
            seed,
            shape,
            edge_mm,
            ..Default::default()
        };
        let defective = Phantom::generate(&params);
        let intact = Phantom::generate(&params.intact());
        let implant =
            intact.implant_slab(params.defect_radius_mm * IMPLANT_SCALE + IMPLANT_MARGIN_MM);
        let scan = defective.defect_scan(&ScanParams {
            spacing_mm: scan_spacing_mm,
            noise_mm: errors.scan_noise_mm,
            ..Default::default()
        });
        let start = after_landmarks(
            &scan.ct_to_scan.inverse(),
            &defective.defect_centre,
            seed + 6,
        );
        Specimen {
            defective,
            intact,
            implant,
            scan,
            start,
        }
    }

    /// The true scan -> CT pose.
    pub fn scan_to_ct(&self) -> Isometry3<f64> {
        self.scan.ct_to_scan.inverse()
    }

    /// Sweeps a cutter of `radius_mm` along `poses` (implant frame) through the implant and
    /// measures the resized implant against the true defect: the gap at its top face (against
    /// the outer table's rim) and at its bottom face (the inner table's); `None` for a face the
    /// cut does not close around.
    pub fn measure_cut(
        &self,
        poses: &[CutterPose],
        radius_mm: f64,
    ) -> Result<(Option<GapSummary>, Option<GapSummary>), BadFace> {
        let d = &self.defective;
        let outward = d.defect_centre.coords.normalize();
        let (v, f) = (&self.implant.0, &self.implant.1);
        let top = edge(&Face::of(v, f, &outward)?, poses, radius_mm);
        let bottom = edge(&Face::of(v, f, &-outward)?, poses, radius_mm);
        let inner: Vec<Point3<f64>> = d
            .inner_contour
            .iter()
            .map(|&i| d.vertices[i as usize])
            .collect();
        Ok((
            summarize(&signed_gaps(&d.outer_contour_points(), &top)),
            summarize(&signed_gaps(&inner, &bottom)),
        ))
    }
}
