//! `kerf plan` as a user runs it: model files in, plan, report and PLY files out.

use kerf_host::calibration::fiducials::FiducialTouch;
use kerf_host::frames::{Base, Ct, Implant, Rigid, Scan};
use kerf_host::gap::distance_to_closed_polyline;
use kerf_host::mesh::TriMesh;
use kerf_host::mesh::io::{LoadOptions, Units, load, write_ply};
use kerf_host::registration::landmarks::{LandmarkFile, LandmarkPair};
use kerf_sim::phantom::{Phantom, PhantomParams, ScanParams};
use nalgebra::{Point3, Rotation3, Vector3};
use std::process::Command;

/// `kerf plan` of the case in `root` (models, landmarks, touches) into `out`, with `extra`.
fn plan_in(root: &std::path::Path, out: &std::path::Path, extra: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_kerf"))
        .arg("plan")
        .args([
            "--ct",
            "ct.ply",
            "--scan",
            "scan.ply",
            "--implant",
            "implant.ply",
            "--landmarks",
            "landmarks.json",
            "--calibration",
            "calibration.json",
        ])
        .args(extra)
        .arg("--out")
        .arg(out)
        .current_dir(root)
        .output()
        .unwrap()
}

/// `kerf review DIR --no-open`: exit code, standard output and standard error.
fn review(dir: &std::path::Path) -> (Option<i32>, String, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_kerf"))
        .args(["review", "--no-open"])
        .arg(dir)
        .output()
        .unwrap();
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[test]
fn plan_writes_its_files_and_review_page_and_a_refused_replan_replaces_them() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let params = PhantomParams {
        seed: 2,
        edge_mm: 1.2,
        ..Default::default()
    };
    let defective = Phantom::generate(&params);
    let intact = Phantom::generate(&params.intact());
    write_ply(
        &root.join("ct.ply"),
        &TriMesh::new(intact.vertices.clone(), intact.faces.clone()),
        &[],
    )
    .unwrap();
    let (iv, if_) = intact.implant_slab(params.defect_radius_mm * 1.6 + 10.0);
    write_ply(&root.join("implant.ply"), &TriMesh::new(iv, if_), &[]).unwrap();
    let s = defective.defect_scan(&ScanParams {
        spacing_mm: 0.6,
        ..Default::default()
    });
    write_ply(
        &root.join("scan.ply"),
        &TriMesh::new(s.vertices.clone(), s.faces.clone()),
        &[],
    )
    .unwrap();
    let truth = Rigid::<Scan, Ct>::from_isometry(s.ct_to_scan.inverse());
    let edge = defective.outer_contour_points();
    let picks = [edge[0], edge[edge.len() / 3], edge[2 * edge.len() / 3]];
    let pairs = picks
        .iter()
        .enumerate()
        .map(|(i, p)| LandmarkPair {
            name: format!("L{i}"),
            scan: (truth.inverse().apply(p) + Vector3::new(0.8, -0.5, 0.3))
                .coords
                .into(),
            ct: p.coords.into(),
        })
        .collect();
    std::fs::write(
        root.join("landmarks.json"),
        serde_json::to_string(&LandmarkFile { pairs }).unwrap(),
    )
    .unwrap();
    let base: Rigid<Implant, Base> = Rigid::from_parts(
        Rotation3::from_euler_angles(0.0, 0.1, 1.2),
        Vector3::new(650.0, 0.0, 200.0),
    );
    let fiducials: Vec<FiducialTouch> =
        [[20.0, 0.0, 60.0], [-30.0, 25.0, 55.0], [0.0, -30.0, 58.0]]
            .iter()
            .enumerate()
            .map(|(i, c)| FiducialTouch {
                name: format!("F{i}"),
                implant: *c,
                base: base.apply(&Point3::from(*c)).coords.into(),
            })
            .collect();
    std::fs::write(
        root.join("calibration.json"),
        serde_json::json!({ "fiducials": fiducials }).to_string(),
    )
    .unwrap();

    // The tool as `kerf calibrate tcp --json` writes it.
    std::fs::write(
        root.join("tool.json"),
        r#"{"tip_in_flange": [0.12, -0.08, 151.4], "rms_mm": 0.05}"#,
    )
    .unwrap();
    let out = root.join("plan");
    let o = plan_in(
        root,
        &out,
        &["--tool", "tool.json", "--tool-id", "3", "--depth", "6"],
    );
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{}\n{text}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(
        text.contains("predicted gap at the top") && text.contains("Base frame"),
        "{text}"
    );

    let plan: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("plan.json")).unwrap()).unwrap();
    assert_eq!(plan["format"], "kerf-plan-3");
    assert_eq!(plan["units"], "Millimetre");
    // The plan names the tool it was made for.
    assert_eq!(
        plan["parameters"]["tool"],
        serde_json::json!({"id": 3, "tip_mm": [0.12, -0.08, 151.4]})
    );
    assert_eq!(plan["frame"], "Base");
    let points = plan["points"].as_array().unwrap();
    assert!(points.len() > 1000);
    // Each point with its flags by name: the cut starts with a lead-in that starts a pass.
    let first = points[0]["flags"].as_array().unwrap();
    assert!(
        first.contains(&"LEAD_IN".into()) && first.contains(&"PASS_START".into()),
        "{}",
        points[0]
    );
    assert!(
        points
            .iter()
            .any(|p| p["flags"] == serde_json::json!(["CUTTING"]))
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    // The cut leaves the budget's clearance inside the contour, and the plan states it with the
    // insertion direction.
    let clearance = report["budget"]["clearance_mm"].as_f64().unwrap();
    let top = report["gap_top"]["mean_mm"].as_f64().unwrap();
    assert!(clearance > 0.1 && clearance < 0.5, "{clearance}");
    assert!(
        (top - clearance).abs() < 0.1,
        "top {top}, clearance {clearance}"
    );
    assert_eq!(plan["parameters"]["clearance_mm"].as_f64(), Some(clearance));
    let d: Vec<f64> =
        serde_json::from_value(plan["parameters"]["insertion_direction"].clone()).unwrap();
    assert!(
        (d.iter().map(|c| c * c).sum::<f64>() - 1.0).abs() < 1e-9,
        "{d:?}"
    );
    // Every transfer crosses at or above the safe plane: along the insertion direction, the
    // margin above the highest of the implant and the path.
    let plane = &plan["parameters"]["safe_plane"];
    let normal: Vec<f64> = serde_json::from_value(plane["normal"].clone()).unwrap();
    assert_eq!(normal, d);
    let highest = points
        .iter()
        .map(|p| {
            (0..3)
                .map(|k| p["position_mm"][k].as_f64().unwrap() * normal[k])
                .sum::<f64>()
        })
        .fold(f64::NEG_INFINITY, f64::max);
    let height = plane["height_mm"].as_f64().unwrap();
    assert!(
        height >= highest + kerf_host::plan::SAFE_MARGIN_MM - 1e-9,
        "plane {height} mm, highest point {highest} mm"
    );
    assert!(
        text.contains("error budget") && text.contains("clearance"),
        "{text}"
    );
    assert_eq!(report["transforms"].as_array().unwrap().len(), 4);
    let points_only = LoadOptions {
        units: Units::Mm,
        require_faces: false,
    };
    for name in [
        "contour.ply",
        "curve.ply",
        "toolpath.ply",
        "scan_curvature.ply",
    ] {
        let m = load(&out.join(name), points_only).unwrap_or_else(|e| panic!("{e}"));
        assert!(!m.vertices.is_empty(), "{name}");
    }
    // The curve the cut follows: a point every 0.25 mm round the contour, near it but for the
    // contour's outliers, which the fit does not follow.
    let curve = load(&out.join("curve.ply"), points_only).unwrap().vertices;
    let contour = load(&out.join("contour.ply"), points_only)
        .unwrap()
        .vertices;
    let length: f64 = (0..curve.len())
        .map(|i| (curve[(i + 1) % curve.len()] - curve[i]).norm())
        .sum();
    let spacing = length / curve.len() as f64;
    assert!((spacing - 0.25).abs() < 0.01, "spacing {spacing}");
    let mut off: Vec<f64> = curve
        .iter()
        .map(|c| distance_to_closed_polyline(c, &contour))
        .collect();
    off.sort_by(f64::total_cmp);
    let (median, p95) = (off[off.len() / 2], off[off.len() * 95 / 100]);
    println!(
        "curve to contour: median {median:.3} mm, 95th percentile {p95:.3} mm, max {:.3} mm",
        off[off.len() - 1]
    );
    assert!(
        median < 0.05 && p95 < 0.15,
        "curve to contour: median {median}, 95th percentile {p95}"
    );
    let toolpath = load(&out.join("toolpath.ply"), points_only).unwrap();
    assert_eq!(toolpath.vertices.len(), points.len());
    assert!(toolpath.normals.is_some(), "tool axes readable as normals");

    // The review page, with the 3D scene; `kerf review` names it.
    let page = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(page.contains("id=\"kerf-scene\"") && !page.contains("Refused"));
    let (code, said, _) = review(&out);
    assert_eq!(code, Some(0));
    assert!(
        said.starts_with("planned\n") && said.trim_end().ends_with("report.html"),
        "{said}"
    );

    // Planned again into the same folder with too small a clearance allowed: refused, with no
    // plan file left from the first plan, and the reason and the contour on the review page.
    let o = plan_in(root, &out, &["--max-clearance", "0.05"]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(3), "{stderr}");
    assert!(stderr.contains("kerf review"), "{stderr}");
    for stale in ["plan.json", "toolpath.ply", "curve.ply"] {
        assert!(
            !out.join(stale).exists(),
            "{stale} left from the first plan"
        );
    }
    let contour = load(&out.join("contour.ply"), points_only).unwrap();
    assert!(contour.vertices.len() > 100);
    let page = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(
        page.contains("Refused:</strong> error budget"),
        "the reason on the page"
    );
    let (code, said, _) = review(&out);
    assert_eq!(code, Some(0));
    assert!(
        said.starts_with("the plan was refused: error budget"),
        "{said}"
    );

    // A folder with no page is named, with what to give instead.
    let (code, _, err) = review(root);
    assert_eq!(code, Some(1));
    assert!(
        err.contains("no report.html") && err.contains("kerf plan --out"),
        "{err}"
    );
}

#[test]
fn a_missing_model_is_an_input_error_naming_it() {
    let o = Command::new(env!("CARGO_BIN_EXE_kerf"))
        .args([
            "plan",
            "--ct",
            "/nonexistent/ct.ply",
            "--scan",
            "s.ply",
            "--implant",
            "i.ply",
            "--landmarks",
            "l.json",
            "--out",
            "x",
        ])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("/nonexistent/ct.ply"));
}
