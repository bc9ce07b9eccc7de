//! A newcomer's path through the files: `kerf-sim specimen` writes a case, `kerf plan` plans it
//! from those files alone (with the specimen's landmarks for the start pose), the planned top
//! edge lies on the specimen's true defect edge (`truth.json`), and `kerf-sim cut` and
//! `kerf-sim gap` measure what the plan, run as a robot log, cuts.

use std::process::Command;

use kerf_cell::specimen::Specimen;
use kerf_protocol::link::plan_file::PlanFile;
use kerf_tests::binary;

fn edge(json: &serde_json::Value, key: &str) -> Vec<[f64; 3]> {
    serde_json::from_value(json[key].clone()).unwrap()
}

fn distance_to_polyline(p: &[f64; 3], line: &[[f64; 3]]) -> f64 {
    let sub = |a: &[f64; 3], b: &[f64; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    let dot = |a: &[f64; 3], b: &[f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    (0..line.len())
        .map(|i| {
            let (a, b) = (&line[i], &line[(i + 1) % line.len()]);
            let ab = sub(b, a);
            let t = (dot(&sub(p, a), &ab) / dot(&ab, &ab).max(1e-18)).clamp(0.0, 1.0);
            let q = [a[0] + t * ab[0], a[1] + t * ab[1], a[2] + t * ab[2]];
            dot(&sub(p, &q), &sub(p, &q)).sqrt()
        })
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn a_specimen_written_by_the_simulator_is_planned_by_kerf_from_its_files() {
    let dir = tempfile::tempdir().unwrap();
    let case = dir.path().join("case");
    let run = |cmd: &mut Command| {
        let out = cmd.output().unwrap();
        assert!(
            out.status.success(),
            "{cmd:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        out
    };
    run(Command::new(binary("kerf-sim"))
        .args(["specimen", "--seed", "5", "--shape", "hooked", "--out"])
        .arg(&case));
    // The same seed gives the same bytes.
    let again = dir.path().join("again");
    run(Command::new(binary("kerf-sim"))
        .args(["specimen", "--seed", "5", "--shape", "hooked", "--out"])
        .arg(&again));
    for f in [
        "ct.ply",
        "scan.ply",
        "implant.ply",
        "truth.json",
        "landmarks.json",
    ] {
        assert_eq!(
            std::fs::read(case.join(f)).unwrap(),
            std::fs::read(again.join(f)).unwrap(),
            "{f}"
        );
    }
    let plan_dir = dir.path().join("plan");
    let planned = run(Specimen::in_folder(&case)
        .plan(&binary("kerf"), &plan_dir, false)
        .arg("--json")
        .args(["--depth", "6"])
        // Aimed at the contour itself: the files' round trip against the truth's edge.
        .args(["--clearance", "0"]));
    let truth: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(case.join("truth.json")).unwrap()).unwrap();
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(plan_dir.join("report.json")).unwrap())
            .unwrap();
    let outer = edge(&truth, "outer_edge");
    assert!(outer.len() > 100);
    let top = &report["gap_top"];
    println!("kerf plan on the simulator's files: predicted top gap {top}");
    // `--json` prints the report itself.
    let printed: serde_json::Value = serde_json::from_slice(&planned.stdout).unwrap();
    assert_eq!(&printed["gap_top"], top);
    assert!(top["mean_mm"].as_f64().unwrap() < 0.1, "{top}");
    // The extracted contour (CT frame) against the simulator's true outer edge.
    let contour = kerf_host::mesh::io::load(
        &plan_dir.join("contour.ply"),
        kerf_host::mesh::io::LoadOptions {
            units: kerf_host::mesh::io::Units::Mm,
            require_faces: false,
        },
    )
    .unwrap();
    let d: Vec<f64> = contour
        .vertices
        .iter()
        .map(|p| distance_to_polyline(&[p.x, p.y, p.z], &outer))
        .collect();
    let mean = d.iter().sum::<f64>() / d.len() as f64;
    let max = d.iter().copied().fold(0.0, f64::max);
    println!(
        "contour against truth.json: mean {mean:.3} mm, max {max:.3} mm over {} points",
        d.len()
    );
    assert!(mean < 0.15 && max < 0.5, "mean {mean} max {max}");

    // The plan's points as the robot's log records them (TCP position, its z axis out of the
    // tool), swept through the implant and measured against the truth.
    let plan = PlanFile::read(&plan_dir).unwrap();
    let mut log = String::from("time_ms,x_mm,y_mm,z_mm,zx,zy,zz\n");
    for (k, p) in plan.points.iter().enumerate() {
        let ([x, y, z], [ax, ay, az]) = (p.position_mm, p.axis);
        log += &format!("{k},{x},{y},{z},{},{},{}\n", -ax, -ay, -az);
    }
    std::fs::write(dir.path().join("log.csv"), log).unwrap();
    let cut = dir.path().join("cut");
    run(Command::new(binary("kerf-sim"))
        .arg("cut")
        .arg("--implant")
        .arg(case.join("implant.ply"))
        .arg("--trajectory")
        .arg(dir.path().join("log.csv"))
        .args(["--cutter-radius", "1.0", "--out"])
        .arg(&cut));
    let out = run(Command::new(binary("kerf-sim"))
        .args(["gap", "--json", "--truth"])
        .arg(case.join("truth.json"))
        .arg("--cut")
        .arg(&cut));
    let gaps: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    println!("kerf-sim gap: {gaps}");
    let top = &gaps["top"];
    assert!(top["mean_mm"].as_f64().unwrap() < 0.15, "{top}");
    assert!(top["max_mm"].as_f64().unwrap() < 0.5, "{top}");
    assert!(cut.join("gap_top.csv").exists() && cut.join("gap.json").exists());
    // `kerf evaluate`: the cut edge against the extracted contour (what a scan of the cut part
    // would give in the operating room), close to the truth's figure.
    let scored = plan_dir.join("contour_gap.ply");
    let out = run(Command::new(binary("kerf"))
        .arg("evaluate")
        .arg("--contour")
        .arg(plan_dir.join("contour.ply"))
        .arg("--edge")
        .arg(cut.join("top_edge.csv"))
        .arg("--json")
        .arg("--out")
        .arg(&scored));
    let evaluated: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    println!("kerf evaluate: {evaluated}");
    let mean = evaluated["mean_mm"].as_f64().unwrap();
    assert!(
        (mean - top["mean_mm"].as_f64().unwrap()).abs() < 0.1 && mean < 0.2,
        "{evaluated}"
    );
    assert!(scored.exists());
    // A log that is not a robot log is refused with the reason.
    std::fs::write(dir.path().join("bad.csv"), "a,b\n1,2\n").unwrap();
    let out = Command::new(binary("kerf-sim"))
        .arg("cut")
        .arg("--implant")
        .arg(case.join("implant.ply"))
        .arg("--trajectory")
        .arg(dir.path().join("bad.csv"))
        .args(["--cutter-radius", "1.0", "--out"])
        .arg(&cut)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("no `x_mm` column"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
