//! `kerf calibrate tcp` and `kerf localize` from files, with their refusals.

use nalgebra::{Rotation3, Unit, Vector3};
use std::process::Command;

fn kerf(args: &[&str], dir: &std::path::Path) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_kerf"))
        .args(args)
        .current_dir(dir)
        .output()
        .unwrap()
}

/// Flange -> base matrices tilting about a pivot at (600, -100, 250) with the tip at (2, -1.5, 180).
fn pivot_poses(count: usize, tilt_deg: f64) -> Vec<[[f64; 4]; 4]> {
    let tip = Vector3::new(2.0, -1.5, 180.0);
    let pivot = Vector3::new(600.0, -100.0, 250.0);
    (0..count)
        .map(|i| {
            let a = i as f64 / count as f64 * std::f64::consts::TAU;
            let r = Rotation3::from_axis_angle(
                &Unit::new_normalize(Vector3::new(a.cos(), a.sin(), 0.0)),
                tilt_deg.to_radians(),
            ) * Rotation3::from_axis_angle(&Vector3::z_axis(), 0.4 * i as f64);
            let t = pivot - r * tip;
            let m = r.matrix();
            [
                [m[(0, 0)], m[(0, 1)], m[(0, 2)], t.x],
                [m[(1, 0)], m[(1, 1)], m[(1, 2)], t.y],
                [m[(2, 0)], m[(2, 1)], m[(2, 2)], t.z],
                [0.0, 0.0, 0.0, 1.0],
            ]
        })
        .collect()
}

#[test]
fn calibrate_tcp_prints_the_tip_and_refuses_too_little_rotation() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(
        dir.path().join("poses.json"),
        serde_json::json!({ "poses": pivot_poses(12, 35.0) }).to_string(),
    )
    .unwrap();
    let o = kerf(
        &["calibrate", "tcp", "--poses", "poses.json", "--json"],
        dir.path(),
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let tip: Vec<f64> = v["tip_in_flange"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    assert!(
        (tip[0] - 2.0).abs() < 1e-6 && (tip[1] + 1.5).abs() < 1e-6 && (tip[2] - 180.0).abs() < 1e-6,
        "{tip:?}"
    );
    std::fs::write(
        dir.path().join("flat.json"),
        serde_json::json!({ "poses": pivot_poses(12, 3.0) }).to_string(),
    )
    .unwrap();
    let o = kerf(&["calibrate", "tcp", "--poses", "flat.json"], dir.path());
    assert_eq!(o.status.code(), Some(3));
    assert!(String::from_utf8_lossy(&o.stderr).contains("tilt the tool"));
}

#[test]
fn localize_writes_the_implant_pose_and_refuses_swapped_touches() {
    let dir = tempfile::tempdir().unwrap();
    let r = Rotation3::from_euler_angles(0.2, -0.1, 0.9);
    let t = Vector3::new(640.0, -90.0, 210.0);
    let centres = [[0.0, 0.0, 0.0], [55.0, 5.0, 0.0], [10.0, 40.0, 5.0]];
    let touch = |c: [f64; 3]| {
        let p = r * Vector3::from(c) + t;
        [p.x, p.y, p.z]
    };
    let fiducials: Vec<serde_json::Value> = centres
        .iter()
        .enumerate()
        .map(|(i, c)| serde_json::json!({ "name": format!("F{i}"), "implant": c, "base": touch(*c) }))
        .collect();
    std::fs::write(
        dir.path().join("touches.json"),
        serde_json::json!({ "fiducials": fiducials }).to_string(),
    )
    .unwrap();
    let o = kerf(
        &[
            "localize",
            "--touches",
            "touches.json",
            "--out",
            "implant_to_base.json",
        ],
        dir.path(),
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rec: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("implant_to_base.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(
        (rec["from"].as_str(), rec["to"].as_str()),
        (Some("Implant"), Some("Base"))
    );
    assert!((rec["matrix"][0][3].as_f64().unwrap() - 640.0).abs() < 1e-6);
    let mut swapped = fiducials.clone();
    let b = swapped[1]["base"].clone();
    swapped[1]["base"] = swapped[2]["base"].clone();
    swapped[2]["base"] = b;
    std::fs::write(
        dir.path().join("swapped.json"),
        serde_json::json!({ "fiducials": swapped }).to_string(),
    )
    .unwrap();
    let o = kerf(&["localize", "--touches", "swapped.json"], dir.path());
    assert_eq!(o.status.code(), Some(3));
    assert!(String::from_utf8_lossy(&o.stderr).contains("order of the touches"));
}
