//! Measure and recut: the implant sits 0.3 mm from where its localization put it, so
//! the first cut lands 0.3 mm off and leaves the implant too large along part of its edge; it does
//! not seat. `kerf plan --recut` with the cut's measured top edge plans a pass over the stretches
//! still too large, aimed through the error the edge shows; the appliance's validation accepts
//! it; the two cuts one after the other leave an implant that seats, nothing of it too large.

use std::path::Path;
use std::process::Command;

use kerf_appliance::core::limits::Limits;
use kerf_appliance::core::validate::validate;
use kerf_cell::specimen::Specimen;
use kerf_protocol::link::plan_file::PlanFile;
use kerf_protocol::link::toolpath::PointFlags;
use kerf_tests::binary;
use kerf_tests::process::succeed;

/// How far the implant truly sits from its localized pose, base x, mm.
const SHIFT_MM: f64 = 0.3;

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// `kerf plan` on the case, into `out`, with `extra` arguments.
fn plan(case: &Path, out: &Path, extra: &[&std::ffi::OsStr]) -> Command {
    let depth = json(&case.join("truth.json"))["bone_thickness_mm"]
        .as_f64()
        .unwrap()
        + 0.5;
    let mut cmd = Specimen::in_folder(case).plan(&binary("kerf"), out, true);
    cmd.args(["--depth", &format!("{depth:.2}"), "--passes", "1"])
        .args(extra);
    cmd
}

/// `kerf-sim WHAT` (`cut` or `seat`) of `plans` cut one after the other through the case's
/// implant posed by `shifted`, into `out`.
fn over_plans(what: &str, case: &Path, shifted: &Path, plans: &[&Path], out: &Path) -> Command {
    let mut cmd = Command::new(binary("kerf-sim"));
    cmd.arg(what)
        .arg("--implant")
        .arg(case.join("implant.ply"))
        .arg("--implant-pose")
        .arg(shifted)
        .arg("--out")
        .arg(out);
    for p in plans {
        cmd.arg("--plan").arg(p);
    }
    cmd
}

/// `kerf-sim seat` of the plans cut one after the other: seat.json's content.
fn seat(case: &Path, shifted: &Path, plans: &[&Path], out: &Path) -> serde_json::Value {
    succeed(
        over_plans("seat", case, shifted, plans, out)
            .arg("--skull")
            .arg(case.join("defective.ply"))
            .arg("--truth")
            .arg(case.join("truth.json")),
    );
    json(&out.join("seat.json"))
}

#[test]
fn a_recut_after_a_first_cut_shifted_by_0_3_mm_brings_the_implant_to_seat() {
    let dir = tempfile::tempdir().unwrap();
    let w = dir.path();
    let case = w.join("case");
    succeed(
        Command::new(binary("kerf-sim"))
            .args(["specimen", "--seed", "1", "--out"])
            .arg(&case),
    );
    let first = w.join("plan");
    succeed(&mut plan(&case, &first, &[]));
    // The implant truly sits SHIFT_MM along the base's x from where the touches put it.
    let mut pose = json(&case.join("implant_pose.json"));
    let x = pose["implant_to_base"][0][3].as_f64().unwrap();
    pose["implant_to_base"][0][3] = serde_json::json!(x + SHIFT_MM);
    let shifted = w.join("shifted_pose.json");
    std::fs::write(&shifted, pose.to_string()).unwrap();

    let cut = w.join("cut");
    succeed(&mut over_plans("cut", &case, &shifted, &[&first], &cut));
    let once = seat(&case, &shifted, &[&first], &w.join("seat_once"));
    let result = &once["seat"]["result"];
    assert_eq!(result["seats"], false, "the shifted cut seats: {once}");
    let too_large = once["top"]["too_large"].as_f64().unwrap();
    assert!(too_large > 0.05, "{once}");

    let recut = w.join("recut");
    let text = succeed(&mut plan(
        &case,
        &recut,
        &["--recut".as_ref(), cut.join("top_edge.csv").as_os_str()],
    ));
    assert!(text.contains("recut: the first cut lies"), "{text}");
    let report = json(&recut.join("report.json"))["recut"].clone();
    // The edge shows the shift: its part across the implant's top as a rigid motion. Its part
    // along the top's normal (the implant lies tilted in the base) moves the bevelled edge out
    // all around, which no rigid motion is.
    let offset = report["offset_mm"].as_f64().unwrap();
    assert!((offset - SHIFT_MM).abs() < 0.06, "{report}");
    let (recut_mm, outline_mm) = (
        report["recut_mm"].as_f64().unwrap(),
        report["outline_mm"].as_f64().unwrap(),
    );
    assert!(
        recut_mm > 0.1 * outline_mm && recut_mm < 0.9 * outline_mm,
        "only the stretches too large: {report}"
    );

    // The appliance validates the recut like any plan: stretches joined by transfers.
    let file = PlanFile::read(&recut).unwrap();
    let (parameters, points) = file.to_wire().unwrap();
    let stretches = report["stretches"].as_array().unwrap().len();
    let transfers = points
        .iter()
        .filter(|p| p.flags.contains(PointFlags::TRANSFER))
        .count();
    assert_eq!(transfers, stretches - 1);
    let limits = Limits::default();
    let summary = validate(&parameters, &points, &limits, &limits.arm());
    assert!(summary.is_ok(), "{summary:?}");

    let twice = seat(&case, &shifted, &[&first, &recut], &w.join("seat_twice"));
    let result = &twice["seat"]["result"];
    assert_eq!(result["seats"], true, "after the recut: {twice}");
    assert!(
        result["deepest_interference_mm"].as_f64().unwrap() <= 0.02,
        "{twice}"
    );
    let top = &twice["top"];
    assert!(
        top["worst_interference_mm"].as_f64().unwrap() <= 0.02,
        "{twice}"
    );
    // A recut planned from the second cut's edge has nothing left to do.
    let cut2 = w.join("cut_twice");
    succeed(&mut over_plans(
        "cut",
        &case,
        &shifted,
        &[&first, &recut],
        &cut2,
    ));
    let again = plan(
        &case,
        &w.join("recut_again"),
        &["--recut".as_ref(), cut2.join("top_edge.csv").as_os_str()],
    )
    .output()
    .unwrap();
    let said = String::from_utf8_lossy(&again.stderr);
    assert!(
        !again.status.success() && said.contains("nothing to recut"),
        "{said}"
    );
}
