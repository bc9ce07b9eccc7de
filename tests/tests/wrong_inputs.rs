//! `kerf plan` given the wrong inputs, as a tired operator might pick them, a test per input: each
//! is refused with a message that names the cause, with a non-zero exit, and no plan is written.
//! Each test prints its row (input, exit code, seconds, the message); the table is in
//! `docs/planning.md`.
//!
//! Every stage has a bound (the ICP's iterations, the curve fit's orders and each order's SVD
//! iterations), so a wrong input ends in seconds; the wall time each took is printed, and the
//! bound asserted here is 10 s, in a debug build (unbounded, a wrong input runs for 15 minutes and
//! more).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use kerf_sim::files::{read_ply, write_ply};
use kerf_tests::binary;
use kerf_tests::process::{said, succeed};
use nalgebra::Point3;

/// A phantom case written by `kerf-sim specimen`.
fn specimen(dir: &Path, seed: &str, shape: &str) -> PathBuf {
    let out = dir.join(format!("{shape}-{seed}"));
    succeed(
        Command::new(binary("kerf-sim"))
            .args(["specimen", "--seed", seed, "--shape", shape, "--out"])
            .arg(&out),
    );
    out
}

/// The PLY at `from` with each vertex mapped by `map` (and the faces flipped when `flip`).
fn transformed(from: &Path, to: &Path, map: impl Fn(Point3<f64>) -> Point3<f64>, flip: bool) {
    let surface = read_ply(from).unwrap_or_else(|e| panic!("{e}"));
    let vertices: Vec<Point3<f64>> = surface.vertices.into_iter().map(map).collect();
    let faces: Vec<[u32; 3]> = surface
        .faces
        .into_iter()
        .map(|[a, b, c]| if flip { [a, c, b] } else { [a, b, c] })
        .collect();
    write_ply(to, &vertices, &faces).unwrap_or_else(|e| panic!("{e}"));
}

/// The landmark file at `from` with each pair's scan and CT points mapped.
fn landmarks(from: &Path, to: &Path, map: impl Fn([f64; 3], [f64; 3]) -> ([f64; 3], [f64; 3])) {
    let text = std::fs::read_to_string(from).unwrap_or_else(|e| panic!("{e}"));
    let mut file: serde_json::Value = serde_json::from_str(&text).expect("landmarks JSON");
    for pair in file["pairs"].as_array_mut().expect("pairs") {
        let point =
            |key: &str| -> [f64; 3] { serde_json::from_value(pair[key].clone()).expect("a point") };
        let (scan, ct) = map(point("scan"), point("ct"));
        pair["scan"] = serde_json::json!(scan);
        pair["ct"] = serde_json::json!(ct);
    }
    std::fs::write(to, file.to_string()).unwrap_or_else(|e| panic!("{e}"));
}

/// The phantom case, another skull's and every wrong file made from them, once for all tests.
struct Fixture {
    _work: tempfile::TempDir,
    work: PathBuf,
    case: PathBuf,
    other: PathBuf,
}

impl Fixture {
    /// A file of the case.
    fn at(&self, name: &str) -> String {
        self.case.join(name).to_string_lossy().into_owned()
    }

    /// A file made from the case.
    fn made(&self, name: &str) -> String {
        self.work.join(name).to_string_lossy().into_owned()
    }
}

fn fixture() -> &'static Fixture {
    static FIXTURE: OnceLock<Fixture> = OnceLock::new();
    FIXTURE.get_or_init(|| {
        let work = tempfile::tempdir().expect("a temporary folder");
        let w = work.path().to_path_buf();
        let case = specimen(&w, "5", "round");
        let other = specimen(&w, "7", "oval");
        let at = |name: &str| case.join(name);
        let made = |name: &str| w.join(name);
        let mirror = |p: Point3<f64>| Point3::new(-p.x, p.y, p.z);
        transformed(&at("scan.ply"), &made("mirrored.ply"), mirror, true);
        landmarks(&at("landmarks.json"), &made("mirrored.json"), |s, c| {
            ([-s[0], s[1], s[2]], c)
        });
        transformed(&at("scan.ply"), &made("metres.ply"), |p| p / 1000.0, false);
        landmarks(&at("landmarks.json"), &made("swapped.json"), |s, c| (c, s));
        // Two pairs named the wrong way round: their CT points exchanged.
        let text = std::fs::read_to_string(at("landmarks.json")).expect("landmarks.json");
        let mut misnamed: serde_json::Value = serde_json::from_str(&text).expect("landmarks JSON");
        let first = misnamed["pairs"][0]["ct"].clone();
        misnamed["pairs"][0]["ct"] = misnamed["pairs"][1]["ct"].clone();
        misnamed["pairs"][1]["ct"] = first;
        std::fs::write(made("misnamed.json"), misnamed.to_string()).expect("misnamed.json");
        landmarks(&at("landmarks.json"), &made("elsewhere.json"), |s, c| {
            (s, [c[0] + 40.0, c[1], c[2]])
        });
        transformed(
            &at("implant.ply"),
            &made("far_implant.ply"),
            |p| Point3::new(p.x + 80.0, p.y, p.z),
            false,
        );
        // The CT without the region the scan shows: no triangle within 40 mm of the defect.
        let truth: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(at("truth.json")).expect("truth.json"))
                .expect("truth JSON");
        let centre: [f64; 3] =
            serde_json::from_value(truth["defect_centre"].clone()).expect("defect_centre");
        let centre = Point3::from(centre);
        let ct = read_ply(&at("ct.ply")).expect("ct.ply");
        let kept: Vec<[u32; 3]> = ct
            .faces
            .iter()
            .copied()
            .filter(|f| (ct.vertices[f[0] as usize] - centre).norm() > 40.0)
            .collect();
        write_ply(&made("cropped_ct.ply"), &ct.vertices, &kept).expect("cropped CT");
        Fixture {
            _work: work,
            work: w,
            case,
            other,
        }
    })
}

/// `kerf plan` with `--ct`, `--scan`, `--implant` and `--landmarks` (the case's files where
/// `None`) must exit with `code` within 10 s, name each of `names`, and write no plan.
fn refused(input: &str, files: [Option<String>; 4], code: i32, names: &[&str]) {
    refused_with(input, files, &[], code, names);
}

/// [`refused`] with further options after the files.
fn refused_with(
    input: &str,
    [ct, scan, implant, marks]: [Option<String>; 4],
    options: &[&str],
    code: i32,
    names: &[&str],
) {
    let f = fixture();
    let or = |given: Option<String>, default: &str| given.unwrap_or_else(|| f.at(default));
    let out_dir = tempfile::tempdir().expect("an output folder");
    let out_dir = out_dir.path().join("plan");
    let t0 = Instant::now();
    let out = Command::new(binary("kerf"))
        .args([
            "plan",
            "--ct",
            &or(ct, "ct.ply"),
            "--scan",
            &or(scan, "scan.ply"),
        ])
        .args(["--implant", &or(implant, "implant.ply")])
        .args(["--landmarks", &or(marks, "landmarks.json")])
        .args(["--calibration", &f.at("touches.json")])
        .args(options)
        .arg("--out")
        .arg(&out_dir)
        .output()
        .expect("kerf plan");
    let took = t0.elapsed();
    let text = said(&out);
    let message = text
        .lines()
        .rfind(|l| !l.starts_with("warning"))
        .unwrap_or("");
    println!(
        "| {input} | {} | {:.1} | {message} |",
        out.status.code().unwrap_or(-1),
        took.as_secs_f64()
    );
    assert_eq!(out.status.code(), Some(code), "{input}: {text}");
    for name in names {
        assert!(text.contains(name), "{input}: no {name:?} in {text}");
    }
    assert!(took < Duration::from_secs(10), "{input}: {took:?}");
    assert!(
        !out_dir.join("plan.json").exists(),
        "{input}: a refused plan wrote plan.json"
    );
}

#[test]
fn the_ct_given_as_the_scan_is_refused_as_a_closed_surface() {
    let ct = Some(fixture().at("ct.ply"));
    refused(
        "the CT given as the scan",
        [None, ct, None, None],
        3,
        &["closed surface", "--scan"],
    );
}

#[test]
fn the_implant_given_as_the_scan_is_refused_as_no_defect_rim() {
    let implant = Some(fixture().at("implant.ply"));
    refused(
        "the implant given as the scan",
        [None, implant, None, None],
        3,
        &["not a defect's rim", "--scan"],
    );
}

#[test]
fn a_scan_of_another_skull_is_refused_as_not_this_skull() {
    let other = Some(
        fixture()
            .other
            .join("scan.ply")
            .to_string_lossy()
            .into_owned(),
    );
    refused(
        "a scan of another skull",
        [None, other, None, None],
        3,
        &["the scan shows this skull"],
    );
}

#[test]
fn a_mirrored_scan_is_refused_naming_mirroring() {
    let f = fixture();
    refused(
        "a mirrored scan (landmarks picked on it)",
        [
            None,
            Some(f.made("mirrored.ply")),
            None,
            Some(f.made("mirrored.json")),
        ],
        3,
        &["the scan is mirrored", "mirrored.json"],
    );
}

#[test]
fn a_scan_in_metres_is_refused_with_the_unit_option() {
    refused(
        "a scan in metres without --scan-units",
        [None, Some(fixture().made("metres.ply")), None, None],
        1,
        &["metres.ply", "probably in metres", "--scan-units m"],
    );
}

#[test]
fn landmarks_with_swapped_columns_are_refused_naming_the_swap() {
    refused(
        "the landmarks' scan and CT columns swapped",
        [None, None, None, Some(fixture().made("swapped.json"))],
        3,
        &["swapped.json", "columns are swapped", "exchange them"],
    );
}

#[test]
fn misnamed_landmark_pairs_are_refused_as_no_rigid_motion() {
    refused(
        "two landmark pairs named the wrong way round",
        [None, None, None, Some(fixture().made("misnamed.json"))],
        3,
        &["do not fit one rigid motion", "named wrongly"],
    );
}

#[test]
fn ct_landmarks_in_another_frame_are_refused_naming_the_frame() {
    refused(
        "the CT landmarks taken in another frame",
        [None, None, None, Some(fixture().made("elsewhere.json"))],
        3,
        &[
            "elsewhere.json",
            "do not lie on the CT model",
            "another frame",
        ],
    );
}

#[test]
fn an_implant_far_from_the_defect_is_refused_as_not_under_it() {
    refused(
        "an implant far from the defect",
        [None, None, Some(fixture().made("far_implant.ply")), None],
        3,
        &["implant", "lies under the defect"],
    );
}

#[test]
fn a_ct_without_the_scanned_region_is_refused_as_not_covering_the_scan() {
    refused(
        "a CT without the skull region the scan shows",
        [Some(fixture().made("cropped_ct.ply")), None, None, None],
        3,
        &[
            "past an open edge of the CT mesh",
            "covers the whole scanned area",
        ],
    );
}

#[test]
fn a_cutter_shorter_than_the_implant_is_thick_is_refused_naming_its_reach() {
    refused_with(
        "a cutter that reaches 2 mm, the implant thicker",
        [None, None, None, None],
        &["--cutter-reach", "2"],
        3,
        &["the cutter reaches 2 mm", "--cutter-reach", "--depth"],
    );
}
