//! The review page of a plan, and of its cut once there is one: `report.html` assembled from the
//! plan's report (`report.json`'s content), its point sets and the models it was planned on.
//! `kerf plan` writes it for every plan, a refused one too (the reason first, then the scan and
//! the contour as far as they were found); the demo adds the cut's measured gaps.
//!
//! The implant model is in the CT frame (it was designed on the CT), so it is drawn as it is.

use nalgebra::{Point3, Vector3};
use rayon::prelude::*;
use serde_json::Value;

use crate::frames::{Base, Ct, Frame, Implant, Rigid, TransformRecord};
use crate::mesh::TriMesh;
use crate::registration::icp::IcpTarget;
use crate::report::{ReportInputs, html};
use crate::report_scene::{SCAN_POINTS, Scene};
use crate::report_view::thinned;
use crate::spatial::PointIndex;

/// What the review page of a plan shows.
pub struct Review<'a> {
    /// Page title.
    pub title: &'a str,
    /// The plan's `report.json` (a refused plan's names the reason as `refused`).
    pub report: &'a Value,
    /// The scan in the CT frame: registered, or at its initial pose when the registration failed.
    pub scan: &'a TriMesh,
    /// Mean curvature per scan vertex, 1/mm.
    pub scan_curvature: &'a [f64],
    /// The CT model.
    pub ct: &'a TriMesh,
    /// The implant model (CT frame).
    pub implant: &'a TriMesh,
    /// The contour's stations, CT frame (empty when it was not found).
    pub contour: &'a [Point3<f64>],
    /// Predicted gap at each station, mm (empty for a refused plan).
    pub contour_gap_mm: &'a [f64],
    /// Toolpath points and tool axes, robot base (empty for a refused plan).
    pub toolpath_base: &'a [(Point3<f64>, Vector3<f64>)],
    /// The cut's measured gaps, after a cut.
    pub cut: Option<MeasuredCut<'a>>,
}

/// What a simulated or scanned cut measured.
pub struct MeasuredCut<'a> {
    /// Gap along the true edge at the top face: edge point (CT frame) and gap, mm.
    pub top: &'a [(Point3<f64>, f64)],
    /// The same at the bottom face.
    pub bottom: &'a [(Point3<f64>, f64)],
    /// Its figures as (name, value) rows, after the plan's.
    pub rows: &'a [(String, String)],
}

/// Each point's distance to the `ct` surface (the closest point on the triangles around its
/// nearest vertex, as the registration measures it), mm: the registration residual once
/// registered. The CT is indexed as a registration target (faster to build than a hierarchy of
/// its triangles).
pub fn residual_mm(ct: &TriMesh, points: &[Point3<f64>]) -> Result<Vec<f64>, String> {
    let target = IcpTarget::new(ct.clone()).ok_or("the CT model has no triangles")?;
    Ok(points
        .par_iter()
        .map(|p| target.signed_distance(p).map_or(f64::NAN, |(d, _)| d.abs()))
        .collect())
}

/// The indices of the share of a scan of `count` vertices that the page shows (at most
/// 30,000, evenly spread over the scan's order): a plan takes the scan's curvature there only.
pub fn scan_share(count: usize) -> Vec<usize> {
    thinned(count, SCAN_POINTS).collect()
}

/// The page.
pub fn page(r: &Review<'_>) -> Result<String, String> {
    // The page carries the 3D view's share of the scan; the residual is measured on that share.
    let keep = scan_share(r.scan.vertices.len());
    let scan: Vec<Point3<f64>> = keep.iter().map(|&i| r.scan.vertices[i]).collect();
    let curvature: Vec<f64> = keep
        .iter()
        .map(|&i| r.scan_curvature.get(i).copied().unwrap_or(0.0))
        .collect();
    let residual = residual_mm(r.ct, &scan)?;
    let records = transforms(r.report)?;
    let toolpath_ct: Vec<(Point3<f64>, Vector3<f64>)> = if r.toolpath_base.is_empty() {
        Vec::new()
    } else {
        let base_to_ct = base_to_ct(&records)?;
        r.toolpath_base
            .iter()
            .map(|(p, a)| (base_to_ct.apply(p), base_to_ct.apply_vector(a)))
            .collect()
    };
    let relief = contour_in_reliefs(r.report, &records, r.contour)?;
    let mut table = plan_rows(r.report, r.contour.len(), r.toolpath_base.len());
    let (top, bottom): (&[_], &[_]) = match &r.cut {
        Some(cut) => {
            table.extend(cut.rows.iter().cloned());
            (cut.top, cut.bottom)
        }
        None => (&[], &[]),
    };
    html(&ReportInputs {
        title: r.title,
        refused: r.report["refused"].as_str(),
        scene: Scene {
            scan: &scan,
            scan_curvature: &curvature,
            scan_residual: &residual,
            ct: &r.ct.vertices,
            contour: r.contour,
            contour_gap_mm: r.contour_gap_mm,
            contour_relief: &relief,
            toolpath: &toolpath_ct,
            implant: (&r.implant.vertices, &r.implant.faces),
            gaps_top: top,
        },
        toolpath_base: r.toolpath_base,
        gaps_bottom: bottom,
        table: &table,
    })
}

/// The plan's figures as (name, value) rows ("-" for one the report does not have).
fn plan_rows(
    report: &Value,
    contour_points: usize,
    toolpath_points: usize,
) -> Vec<(String, String)> {
    let mm = |v: &Value| v.as_f64().map_or("-".into(), |x| format!("{x:.3} mm"));
    let pct = |v: &Value| {
        v.as_f64()
            .map_or("-".into(), |x| format!("{:.0} %", 100.0 * x))
    };
    let registration = &report["registration"];
    let count = |v: &Value| v.as_array().map_or("-".into(), |a| a.len().to_string());
    let mut rows: Vec<(String, String)> = [
        ("registration RMS", mm(&registration["icp"]["rms_mm"])),
        ("registration overlap", pct(&registration["icp"]["overlap"])),
        (
            "registration uncertainty",
            mm(&registration["uncertainty_mm"]),
        ),
        ("contour length", mm(&report["contour"]["length_mm"])),
        ("contour points", contour_points.to_string()),
        ("toolpath points", toolpath_points.to_string()),
        ("clearance", mm(&report["budget"]["clearance_mm"])),
        ("cut depth", mm(&report["path"]["depth_mm"])),
        ("reliefs", count(&report["reliefs"])),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect();
    // A planned face with no prediction is one the cut does not go through.
    let planned = report["depth"].is_object();
    for face in ["top", "bottom"] {
        let predicted = &report[format!("gap_{face}").as_str()];
        for (what, key) in [("mean", "mean_mm"), ("max", "max_mm")] {
            let value = if planned && predicted.is_null() {
                "not cut through: none predicted".into()
            } else {
                mm(&predicted[key])
            };
            rows.push((format!("predicted gap, {face}: {what}"), value));
        }
    }
    rows
}

/// The plan report's transforms (a refused plan's report may have none).
fn transforms(report: &Value) -> Result<Vec<TransformRecord>, String> {
    if report["transforms"].is_null() {
        return Ok(Vec::new());
    }
    serde_json::from_value(report["transforms"].clone())
        .map_err(|e| format!("the plan report's transforms: {e}"))
}

/// The robot base -> CT transform from the plan report's chain (CT -> implant -> base).
fn base_to_ct(records: &[TransformRecord]) -> Result<Rigid<Base, Ct>, String> {
    let ct_to_base =
        find_transform::<Implant, Base>(records)? * find_transform::<Ct, Implant>(records)?;
    Ok(ct_to_base.inverse())
}

/// The rigid `F -> T` transform among the plan report's `records`.
fn find_transform<F: Frame, T: Frame>(records: &[TransformRecord]) -> Result<Rigid<F, T>, String> {
    records.iter().find_map(Rigid::from_record).ok_or_else(|| {
        format!(
            "the plan report has no rigid {} -> {} transform",
            F::NAME,
            T::NAME
        )
    })
}

/// Whether each contour point (CT frame) lies in one of the plan report's reliefs. A relief names
/// its stretch by the implant-frame points of its stations (the toolpath's stations are not the
/// contour's points); each stretch marks the contour points between the ones nearest its first and
/// its last station, the shorter way round.
fn contour_in_reliefs(
    report: &Value,
    records: &[TransformRecord],
    contour: &[Point3<f64>],
) -> Result<Vec<bool>, String> {
    let mut relieved = vec![false; contour.len()];
    let reliefs = report["reliefs"].as_array().map_or(&[][..], Vec::as_slice);
    if reliefs.is_empty() {
        return Ok(relieved);
    }
    let Ok(index) = PointIndex::new(contour) else {
        return Ok(relieved);
    };
    let implant_to_ct = find_transform::<Ct, Implant>(records)?.inverse();
    let n = contour.len();
    for relief in reliefs {
        let points: Vec<[f64; 3]> = serde_json::from_value(relief["points"].clone())
            .map_err(|e| format!("a relief's points in the plan report: {e}"))?;
        let (Some(first), Some(last)) = (points.first(), points.last()) else {
            continue;
        };
        let nearest = |p: &[f64; 3]| index.nearest(&implant_to_ct.apply(&Point3::from(*p))).0;
        let (first, last) = (nearest(first) as usize, nearest(last) as usize);
        let forward = (last + n - first) % n;
        let (start, span) = if forward <= n - forward {
            (first, forward)
        } else {
            (last, n - forward)
        };
        for k in 0..=span {
            relieved[(start + k) % n] = true;
        }
    }
    Ok(relieved)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn a_relief_marks_the_contour_points_nearest_its_stations_across_the_contour_start() {
        // Ten contour points on a circle of radius 10 (CT frame); the implant frame is the CT
        // shifted by 5 mm along z, so a relief's points are the contour's less 5 mm in z.
        let contour: Vec<Point3<f64>> = (0..10)
            .map(|i| {
                let a = i as f64 * std::f64::consts::TAU / 10.0;
                Point3::new(10.0 * a.cos(), 10.0 * a.sin(), 0.0)
            })
            .collect();
        let ct_to_implant =
            Rigid::<Ct, Implant>::from_parts(Default::default(), Vector3::new(0.0, 0.0, -5.0));
        let at = |i: usize, off: f64| {
            let p = ct_to_implant.apply(&contour[i]);
            [p.x * (1.0 + off), p.y * (1.0 + off), p.z]
        };
        // A relief over points 8, 9, 0, 1 (its stations a little off the contour, as projected
        // stations are, and more of them than contour points), and one at point 4 alone.
        let report = json!({
            "transforms": [ct_to_implant.record()],
            "reliefs": [
                {"points": [at(8, 0.02), at(9, -0.02), at(9, 0.01), at(0, 0.02), at(1, 0.0)]},
                {"points": [at(4, 0.03)]},
            ],
        });
        let relieved =
            contour_in_reliefs(&report, &transforms(&report).unwrap(), &contour).unwrap();
        let marked: Vec<usize> = (0..10).filter(|&i| relieved[i]).collect();
        assert_eq!(marked, [0, 1, 4, 8, 9]);
        // A refused plan's report has no reliefs (and no transforms).
        assert_eq!(
            contour_in_reliefs(&json!({"refused": "why"}), &[], &contour[..3]).unwrap(),
            [false; 3]
        );
        // Nor has a refusal before the contour was found.
        assert!(contour_in_reliefs(&report, &[], &[]).unwrap().is_empty());
    }

    #[test]
    fn a_face_not_cut_through_says_so_and_a_missing_figure_shows_a_dash() {
        let report = json!({
            "registration": {"icp": {"rms_mm": 0.07, "overlap": 0.7}, "uncertainty_mm": 0.008},
            "depth": {"stations_not_through": 12},
            "gap_top": {"mean_mm": 0.3, "max_mm": 0.5},
            "gap_bottom": null,
        });
        let rows = plan_rows(&report, 10, 20);
        let value = |name: &str| {
            rows.iter()
                .find(|(n, _)| n == name)
                .map(|(_, v)| v.as_str())
                .unwrap_or_else(|| panic!("no row {name}"))
        };
        assert_eq!(value("registration RMS"), "0.070 mm");
        assert_eq!(value("registration overlap"), "70 %");
        assert_eq!(value("predicted gap, top: max"), "0.500 mm");
        assert_eq!(
            value("predicted gap, bottom: mean"),
            "not cut through: none predicted"
        );
        assert_eq!(value("clearance"), "-");
        // A refused plan predicts nothing: dashes, not "not cut through".
        let refused = plan_rows(&json!({"refused": "why"}), 10, 0);
        assert!(
            refused
                .iter()
                .filter(|(n, _)| n.starts_with("predicted"))
                .all(|(_, v)| v == "-")
        );
    }
}
