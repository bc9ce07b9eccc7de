//! `kerf-appliance check-plan`: a plan file validated as the appliance would before loading it,
//! with the reference cell's limits or a configuration's, connecting to nothing: the verdict on
//! standard output and exit 0, or the refusal's number, name and point and exit 1.

use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::Command;

use kerf_protocol::link::plan_file::{
    FORMAT, PlanFile, PlanFileParameters, SafePlaneFile, ToolFile,
};
use kerf_protocol::link::toolpath::ToolpathPoint;
use kerf_tests::binary;

/// The 5 mm circle at the reference fixture as a plan file in `dir`, its point `moved` (if any)
/// put 1 m above the cell.
fn plan_file(dir: &Path, moved: Option<usize>) -> PathBuf {
    let wire = kerf_sim::plans::parameters(4.0);
    let mut points: Vec<ToolpathPoint> = kerf_sim::plans::circle(5.0, 0.0, None)
        .iter()
        .map(|q| q.dequantize())
        .collect();
    if let Some(i) = moved {
        points[i].position_mm[2] += 1000.0;
    }
    let plan = PlanFile {
        format: FORMAT.into(),
        frame: wire.frame,
        units: wire.unit,
        parameters: PlanFileParameters {
            cutter_radius_mm: f64::from(wire.cutter_radius_mm),
            cut_depth_mm: f64::from(wire.cut_depth_mm),
            passes: usize::from(wire.passes),
            bevel_deg: f64::from(wire.bevel_deg),
            bevel_follows_wall: false,
            feed_mm_s: f64::from(wire.feed_mm_s),
            spindle_rpm: wire.spindle_rpm,
            spacing_mm: 0.2,
            clearance_mm: 0.0,
            insertion_direction: None,
            safe_plane: SafePlaneFile {
                normal: wire.safe_plane.normal.map(f64::from),
                height_mm: f64::from(wire.safe_plane.height_mm),
            },
            tool: ToolFile::REFERENCE,
        },
        points,
    };
    let path = dir.join(format!("plan{}.json", moved.map_or(0, |i| i + 1)));
    std::fs::write(&path, serde_json::to_string(&plan).unwrap()).unwrap();
    path
}

/// `kerf-appliance check-plan` with `args`: exit status, standard output, standard error.
fn check(args: &[&std::ffi::OsStr]) -> (Option<i32>, String, String) {
    let out = Command::new(binary("kerf-appliance"))
        .arg("check-plan")
        .args(args)
        .output()
        .unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

#[test]
fn a_plan_file_is_validated_as_the_appliance_would_and_a_refusal_names_its_code_and_point() {
    let dir = tempfile::tempdir().unwrap();
    let good = plan_file(dir.path(), None);
    let (code, out, err) = check(&["--plan".as_ref(), good.as_os_str()]);
    assert_eq!(code, Some(0), "{out}{err}");
    assert!(out.contains("the plan validates: 158 points"), "{out}");
    assert!(out.contains("follows it to the end"), "{out}");

    // A point 1 m above the cell: the whole plan is refused, the point named.
    let far = plan_file(dir.path(), Some(40));
    let (code, out, err) = check(&["--plan".as_ref(), far.as_os_str()]);
    assert_eq!(code, Some(1), "{out}{err}");
    assert!(
        err.contains("OutsideEnvelope") && err.contains("at point 40"),
        "{err}"
    );

    // A cell whose cutter reaches 2 mm deep refuses the 3 mm cut the reference cell takes.
    let key = dir.path().join("link.key");
    std::fs::write(&key, format!("{}\n", "5a".repeat(32))).unwrap();
    std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).unwrap();
    let config = dir.path().join("appliance.toml");
    std::fs::write(
        &config,
        "[link]\ntcp = \"127.0.0.1:0\"\nkey_file = \"link.key\"\n\
         [fri]\nversion = \"2.7\"\nbind = \"127.0.0.1:0\"\ncontroller = \"127.0.0.1:9\"\n\
         [cart]\naddress = \"127.0.0.1:9\"\n[log]\ndir = \"log\"\n\
         [limits]\nmax_depth_mm = 2.0\n",
    )
    .unwrap();
    let (code, out, err) = check(&[
        "--plan".as_ref(),
        good.as_os_str(),
        "--config".as_ref(),
        config.as_os_str(),
    ]);
    assert_eq!(code, Some(1), "{out}{err}");
    assert!(err.contains("DepthExceeded"), "{err}");
}
