//! `kerf demo` end to end, as a newcomer runs it: host -> pseudo-terminal serial link (then the
//! same over TCP) -> `kerf-appliance` -> FRI over UDP -> `kerf-sim robot`, with `kerf-sim cart`
//! for the I/O; the
//! robot's recorded trajectory swept through the implant by `kerf-sim cut` and measured by
//! `kerf-sim gap` against the specimen's true defect edge (the bounds: mean gap at most
//! 0.3 mm, max at most 0.8 mm on the default specimen with the default error models), and
//! pressed into the defective skull by `kerf-sim seat` (it must seat).

use std::process::Command;

use kerf_appliance::event_log::{EventLog, LogLine};
use kerf_protocol::link::message::{ApplianceState, EventKind};
use kerf_tests::binary;

/// Runs `kerf demo` over `link` and checks what it measured and recorded.
fn demo_over(link: &str) {
    let dir = tempfile::tempdir().unwrap();
    // Build the siblings `kerf demo` runs.
    binary("kerf-sim");
    let out = Command::new(binary("kerf"))
        .args(["demo", "--json", "--link", link, "--out"])
        .arg(dir.path())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "kerf demo failed: {stderr}");
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    println!("{summary:#}");
    let over = if link == "tcp" {
        "tcp://"
    } else {
        "the serial line /dev/"
    };
    for step in [
        "[1/8]",
        &format!("[4/8] send the plan over {over}"),
        "[8/8] press the cut implant",
    ] {
        assert!(stderr.contains(step), "no step {step} shown: {stderr}");
    }
    let top = &summary["measured"]["top"];
    let mean = top["mean_mm"].as_f64().unwrap();
    let max = top["max_mm"].as_f64().unwrap();
    assert!(mean <= 0.3, "mean gap {mean} mm");
    assert!(max <= 0.8, "max gap {max} mm");
    // No move that is not on the planned path (approach, retract) cuts into the kept
    // implant.
    let stray = &summary["stray_cuts"];
    assert!(stray["checked"].as_u64().unwrap() > 1000, "{stray}");
    assert_eq!(stray["stray"], 0, "stray cuts: {stray}");
    // The cut implant seats, none of its edge too large by more than 0.02 mm.
    let seat = &summary["seat"];
    assert_eq!(seat["seats"], true, "the cut implant does not seat: {seat}");
    assert!(
        seat["deepest_interference_mm"].as_f64().unwrap() <= 0.02,
        "{seat}"
    );
    assert!(
        top["worst_interference_mm"].as_f64().unwrap() >= -0.02,
        "{top}"
    );
    // The appliance's event log tells the cut.
    let log = EventLog::read(&dir.path().join("appliance-log")).unwrap();
    let core: Vec<&EventKind> = log.iter().filter_map(LogLine::core_event).collect();
    let entered = |state: ApplianceState| {
        core.iter()
            .any(|k| matches!(k, EventKind::StateChanged { to, .. } if *to == state))
    };
    assert!(
        core.iter().any(|k| matches!(k, EventKind::PlanAccepted(_)))
            && entered(ApplianceState::Cutting)
            && core
                .iter()
                .any(|k| matches!(k, EventKind::CutComplete { .. }))
            && entered(ApplianceState::Done),
        "the event log does not tell the cut (accepted, cutting, complete, done): {core:?}"
    );
    for file in [
        "summary.json",
        "robot.csv",
        "plan/plan.json",
        "cut/gap.json",
        "seat/seat.json",
        "seat/side.csv",
    ] {
        assert!(dir.path().join(file).exists(), "{file}");
    }
    // The per-vertex scalars for MeshLab and ParaView: curvature, registration residual, gap.
    for (file, scalar) in [
        ("plan/scan_curvature.ply", "mean_curvature"),
        ("scan_residual.ply", "residual_mm"),
        ("gap_top.ply", "gap_mm"),
        ("gap_bottom.ply", "gap_mm"),
    ] {
        let bytes = std::fs::read(dir.path().join(file)).unwrap_or_else(|e| panic!("{file}: {e}"));
        let header = String::from_utf8_lossy(&bytes[..bytes.len().min(400)]).to_string();
        assert!(
            header.contains(&format!("property float {scalar}\n")),
            "{file}: {header}"
        );
    }
}

#[test]
fn the_demo_plans_sends_cuts_and_measures_the_default_specimen_within_the_gap_bounds() {
    // One after the other: each runs the cell's four processes in real time.
    demo_over("serial");
    demo_over("tcp");
}
