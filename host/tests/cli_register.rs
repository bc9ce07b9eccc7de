//! `kerf register` as a user runs it: files in, transform and figures out, and a clear error with a
//! non-zero exit for each bad input.

use kerf_host::frames::{Ct, Rigid, Scan, TransformRecord};
use kerf_host::mesh::TriMesh;
use kerf_host::mesh::io::write_ply;
use kerf_host::registration::landmarks::{LandmarkFile, LandmarkPair};
use kerf_sim::phantom::{Phantom, PhantomParams, ScanParams};
use nalgebra::{Matrix4, Vector3};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

struct Files {
    _dir: tempfile::TempDir,
    ct: PathBuf,
    scan: PathBuf,
    landmarks: PathBuf,
    truth: Rigid<Scan, Ct>,
    root: PathBuf,
}

fn files(scan_scale: f64) -> Files {
    let dir = tempfile::tempdir().unwrap();
    let phantom = Phantom::generate(&PhantomParams {
        edge_mm: 2.0,
        ..Default::default()
    });
    let s = phantom.scan(&ScanParams {
        spacing_mm: 1.0,
        ..Default::default()
    });
    let truth = Rigid::<Scan, Ct>::from_isometry(s.ct_to_scan.inverse());
    let root = dir.path().to_owned();
    let ct = root.join("ct.ply");
    let scan = root.join("scan.ply");
    write_ply(
        &ct,
        &TriMesh::new(phantom.vertices.clone(), phantom.faces.clone()),
        &[],
    )
    .unwrap();
    let scaled = s.vertices.iter().map(|p| p * scan_scale).collect();
    write_ply(&scan, &TriMesh::new(scaled, s.faces), &[]).unwrap();
    // Three landmarks, each picked 1 mm off.
    let edge = phantom.outer_contour_points();
    let picks = [phantom.defect_centre, edge[0], edge[edge.len() / 2]];
    let pairs = picks
        .iter()
        .enumerate()
        .map(|(i, ct)| {
            let mut offset = Vector3::zeros();
            offset[i] = 1.0;
            let scan = (truth.inverse().apply(ct) + offset) * scan_scale;
            LandmarkPair {
                name: format!("p{i}"),
                scan: scan.coords.into(),
                ct: ct.coords.into(),
            }
        })
        .collect();
    let landmarks = root.join("landmarks.json");
    std::fs::write(
        &landmarks,
        serde_json::to_string(&LandmarkFile { pairs }).unwrap(),
    )
    .unwrap();
    Files {
        _dir: dir,
        ct,
        scan,
        landmarks,
        truth,
        root,
    }
}

fn kerf(args: &[&std::ffi::OsStr]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_kerf"))
        .args(args)
        .output()
        .unwrap()
}

fn register_args<'a>(f: &'a Files, extra: &[&'a str]) -> Vec<&'a std::ffi::OsStr> {
    let mut v: Vec<&std::ffi::OsStr> = vec![
        "register".as_ref(),
        "--ct".as_ref(),
        f.ct.as_os_str(),
        "--scan".as_ref(),
        f.scan.as_os_str(),
        "--landmarks".as_ref(),
        f.landmarks.as_os_str(),
    ];
    v.extend(extra.iter().map(|s| std::ffi::OsStr::new(*s)));
    v
}

fn read_record(path: &Path) -> Rigid<Scan, Ct> {
    let r: TransformRecord = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    assert_eq!((r.from.as_str(), r.to.as_str()), ("Scan", "Ct"));
    Rigid::from_matrix(&Matrix4::from_fn(|i, j| r.matrix[i][j])).unwrap()
}

/// `kerf register --json` of the files' scan, starting from the transform in `init`.
fn register_from(f: &Files, init: &std::path::Path) -> std::process::Output {
    kerf(&[
        "register".as_ref(),
        "--ct".as_ref(),
        f.ct.as_os_str(),
        "--scan".as_ref(),
        f.scan.as_os_str(),
        "--init".as_ref(),
        init.as_os_str(),
        "--json".as_ref(),
    ])
}

#[test]
fn register_writes_the_transform_and_prints_the_figures() {
    let f = files(1.0);
    let out = f.root.join("T.json");
    let o = kerf(&register_args(&f, &["--out", out.to_str().unwrap()]));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for needle in [
        "fiducial registration error",
        "residual rms",
        "predicted uncertainty",
        "ICP",
        "registration total",
    ] {
        assert!(text.contains(needle), "missing {needle:?} in:\n{text}");
    }
    let (deg, mm) = read_record(&out).difference(&f.truth);
    assert!(deg < 0.1 && mm < 0.2, "{deg} deg {mm} mm");

    // Starting again from the written transform gives the same answer; --json is machine-readable.
    let o = register_from(&f, &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(v["registration"]["icp"]["rms_mm"].as_f64().unwrap() < 0.1);
    assert_eq!(v["transform"]["from"], "Scan");
    assert!(v["registration"]["times"]["icp_s"].as_f64().is_some());
}

/// Another tool's transform: a plain row-major 4x4 array, the truth itself; and one that is not
/// rigid, refused with the reason.
#[test]
fn a_plain_4x4_array_from_another_tool_is_an_initial_pose() {
    let f = files(1.0);
    let m = f.truth.matrix();
    let rows: Vec<Vec<f64>> = (0..4)
        .map(|i| (0..4).map(|j| m[(i, j)]).collect())
        .collect();
    let plain = f.root.join("plain.json");
    std::fs::write(&plain, serde_json::to_string(&rows).unwrap()).unwrap();
    let o = register_from(&f, &plain);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(v["registration"]["icp"]["rms_mm"].as_f64().unwrap() < 0.1);
    let mut scaled = rows.clone();
    scaled[0][0] *= 2.0;
    std::fs::write(&plain, serde_json::to_string(&scaled).unwrap()).unwrap();
    let o = register_from(&f, &plain);
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("plain.json") && err.contains("not a rigid transform"),
        "{err}"
    );
}

#[test]
fn kerf_version_names_the_build() {
    let o = kerf(&["--version".as_ref()]);
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success()
            && text.starts_with(&format!("kerf {} (build ", env!("CARGO_PKG_VERSION"))),
        "{text}"
    );
}

#[test]
fn a_scan_in_metres_is_refused_with_the_hint_and_accepted_with_the_unit() {
    let f = files(0.001);
    let o = kerf(&register_args(&f, &[]));
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("scan.ply") && err.contains("--scan-units m"),
        "{err}"
    );
    let o = kerf(&register_args(&f, &["--scan-units", "m"]));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn a_malformed_landmark_file_names_itself() {
    let f = files(1.0);
    std::fs::write(&f.landmarks, "{\"pairs\": [{\"name\": \"nasion\"}]}").unwrap();
    let o = kerf(&register_args(&f, &[]));
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("landmarks.json") && err.contains("pairs"),
        "{err}"
    );
}

#[test]
fn an_empty_scan_is_refused() {
    let f = files(1.0);
    std::fs::write(&f.scan, "ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\nend_header\n").unwrap();
    let o = kerf(&register_args(&f, &[]));
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("no vertices"));
}

#[test]
fn a_registration_that_does_not_fit_exits_3() {
    let f = files(1.0);
    let other = Phantom::generate(&PhantomParams {
        seed: 5,
        edge_mm: 2.0,
        ..Default::default()
    });
    write_ply(&f.ct, &TriMesh::new(other.vertices, other.faces), &[]).unwrap();
    let o = kerf(&register_args(&f, &[]));
    assert_eq!(
        o.status.code(),
        Some(3),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
    assert!(String::from_utf8_lossy(&o.stderr).contains("refused"));
}
