//! `docs/operating.md`, run: its commands in its order, as processes against the simulated cell
//! (`kerf-sim cart` and `kerf-sim robot`), each command's exit code and output checked. A
//! specimen stands in for the patient's files, the implant on its fixture and its fiducial
//! touches; pivot poses about a known tool tip stand in for the calibration's.

use std::io::Write;
use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use kerf_cell::loopback::{CellPorts, Running, free_port};
use kerf_cell::specimen::Specimen;
use kerf_tests::binary;
use kerf_tests::process::{run_with, said, spawn_piped, succeed};
use nalgebra::{Matrix4, Point3, Rotation3, Vector3};

/// The simulated cell's tool tip in the flange frame, mm (the appliance's reference tool).
const TIP_MM: [f64; 3] = kerf_protocol::link::message::REFERENCE_TOOL_TIP_MM;

/// Runs `kerf run` (`cmd`) as an operator would: `h` once it reports cutting, `r` once it reports
/// the hold complete; its output once it ends. Each key waits for what `kerf run` prints, at
/// most a minute.
fn run_holding_and_resuming(cmd: &mut Command) -> Output {
    let mut child = spawn_piped(cmd);
    let mut stdin = child.stdin.take().expect("stdin");
    let mut stderr = child.stderr.take().expect("stderr");
    let (tx, rx) = std::sync::mpsc::channel::<Vec<u8>>();
    let reader = std::thread::spawn(move || {
        let mut buf = [0u8; 4096];
        while let Ok(n) = std::io::Read::read(&mut stderr, &mut buf) {
            if n == 0 || tx.send(buf[..n].to_vec()).is_err() {
                break;
            }
        }
    });
    let mut seen = Vec::new();
    let await_text = |text: &str, seen: &mut Vec<u8>| {
        let t0 = Instant::now();
        while !String::from_utf8_lossy(seen).contains(text) {
            match rx.recv_timeout(Duration::from_secs(60).saturating_sub(t0.elapsed())) {
                Ok(bytes) => seen.extend(bytes),
                Err(_) => return false,
            }
        }
        true
    };
    for (state, key) in [("Cutting", "h"), ("Held:", "r")] {
        if !await_text(state, &mut seen) {
            break;
        }
        writeln!(stdin, "{key}").expect("a key to kerf run");
    }
    drop(stdin);
    let out = child.wait_with_output().unwrap_or_else(|e| panic!("{e}"));
    reader.join().expect("the reader");
    seen.extend(rx.try_iter().flatten());
    Output {
        stderr: seen,
        ..out
    }
}

/// Twelve flange -> base poses tilting the tool about two axes with its tip in one divot.
fn pivot_poses() -> serde_json::Value {
    let divot = Point3::new(600.0, 20.0, 180.0);
    let poses: Vec<[[f64; 4]; 4]> = (0..12)
        .map(|k| {
            let a = std::f64::consts::TAU * k as f64 / 12.0;
            let tilt = 0.35 * Vector3::new(a.cos(), a.sin(), 0.0);
            let r = Rotation3::new(tilt) * Rotation3::from_axis_angle(&Vector3::x_axis(), 3.1);
            let origin = divot - r * Vector3::from(TIP_MM);
            let m = Matrix4::new(
                r[(0, 0)],
                r[(0, 1)],
                r[(0, 2)],
                origin.x,
                r[(1, 0)],
                r[(1, 1)],
                r[(1, 2)],
                origin.y,
                r[(2, 0)],
                r[(2, 1)],
                r[(2, 2)],
                origin.z,
                0.0,
                0.0,
                0.0,
                1.0,
            );
            std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)]))
        })
        .collect();
    serde_json::json!({ "poses": poses })
}

/// Waits until the appliance's standard error says it serves the link (at most 10 s).
fn wait_until_serving(appliance: &mut Running, log: &Path) {
    let t0 = Instant::now();
    loop {
        let text = std::fs::read_to_string(log).unwrap_or_default();
        if text.contains("serving the kerf link on") {
            return;
        }
        let exited = appliance.0.try_wait().ok().flatten();
        assert!(
            exited.is_none() && t0.elapsed() < Duration::from_secs(10),
            "the appliance did not start: {text}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn the_cell_is_operated_with_the_documented_commands_alone() {
    let dir = tempfile::tempdir().unwrap();
    let w = dir.path();
    let case = w.join("case");
    succeed(
        Command::new(binary("kerf-sim"))
            .args(["specimen", "--seed", "1", "--out"])
            .arg(&case),
    );
    let kerf = |args: &[&std::ffi::OsStr]| {
        let mut cmd = Command::new(binary("kerf"));
        cmd.args(args).current_dir(w);
        cmd
    };

    // 1. The link key.
    succeed(&mut kerf(&[
        "keygen".as_ref(),
        "--out".as_ref(),
        "link.key".as_ref(),
    ]));
    use std::os::unix::fs::PermissionsExt;
    let mode = std::fs::metadata(w.join("link.key"))
        .unwrap()
        .permissions()
        .mode();
    assert_eq!(mode & 0o077, 0, "the key is the owner's alone: {mode:o}");

    // 2. The tool's pivot calibration.
    std::fs::write(w.join("pivot.json"), pivot_poses().to_string()).unwrap();
    let out = run_with(
        &mut kerf(&[
            "calibrate".as_ref(),
            "tcp".as_ref(),
            "--poses".as_ref(),
            "pivot.json".as_ref(),
            "--json".as_ref(),
        ]),
        "",
    );
    assert!(out.status.success(), "{}", said(&out));
    std::fs::write(w.join("tool.json"), &out.stdout).unwrap();
    let calibration: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let tip: [f64; 3] = serde_json::from_value(calibration["tip_in_flange"].clone()).unwrap();
    for k in 0..3 {
        assert!((tip[k] - TIP_MM[k]).abs() < 0.01, "{tip:?}");
    }

    // 3. The appliance's configuration, with the calibrated tool, checked.
    let ports = CellPorts::free().unwrap();
    let link_port = free_port(false).unwrap();
    let address = format!("127.0.0.1:{link_port}");
    let [a, b, c] = kerf_appliance::core::limits::REFERENCE_TOOL_AXIS;
    let config = format!(
        "{}tool_id = 1\ntool_tip_mm = [{}, {}, {}]\ntool_axis = [{a}, {b}, {c}]\n",
        ports.appliance_config(&format!("tcp = \"{address}\"\n"), "log"),
        tip[0],
        tip[1],
        tip[2]
    );
    std::fs::write(w.join("appliance.toml"), config).unwrap();
    let checked = succeed(
        Command::new(binary("kerf-appliance"))
            .args(["check-config", "--config"])
            .arg(w.join("appliance.toml")),
    );
    assert!(checked.contains("tool_id: 1"), "{checked}");

    // 4. Start: the cart, the appliance, the robot controller; the appliance boots latched.
    let _cart = Running(
        Command::new(binary("kerf-sim"))
            .args(ports.cart_args(300))
            .stdout(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let appliance_log = w.join("appliance.log");
    let mut appliance = Running(
        Command::new(binary("kerf-appliance"))
            .args(["run", "--config"])
            .arg(w.join("appliance.toml"))
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&appliance_log).unwrap())
            .spawn()
            .unwrap(),
    );
    wait_until_serving(&mut appliance, &appliance_log);
    let trajectory = w.join("robot.csv");
    let mut robot = Running(
        Command::new(binary("kerf-sim"))
            .args(ports.robot_args(300))
            .arg("--log")
            .arg(&trajectory)
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let link: Vec<&std::ffi::OsStr> = vec![
        "--tcp".as_ref(),
        address.as_ref(),
        "--key".as_ref(),
        "link.key".as_ref(),
    ];
    let with_link = |args: &[&str]| {
        let mut all: Vec<&std::ffi::OsStr> = args.iter().map(|a| a.as_ref()).collect();
        all.extend(&link);
        kerf(&all)
    };
    let status = succeed(&mut with_link(&["status"]));
    assert!(
        status.contains("Fault") && status.contains("PowerOn"),
        "{status}"
    );

    // 5. Reset, confirmed; refused while the simulators are still connecting.
    let t0 = Instant::now();
    loop {
        let out = run_with(&mut with_link(&["reset"]), "reset\n");
        if out.status.success() {
            assert!(said(&out).contains("reset: Idle"), "{}", said(&out));
            break;
        }
        assert!(
            said(&out).contains("cause is still present") && t0.elapsed() < Duration::from_secs(20),
            "{}",
            said(&out)
        );
        std::thread::sleep(Duration::from_millis(200));
    }

    // 6. Localize the implant from its fiducial touches.
    let localized = succeed(&mut kerf(&[
        "localize".as_ref(),
        "--touches".as_ref(),
        case.join("touches.json").as_os_str(),
        "--out".as_ref(),
        "implant_to_base.json".as_ref(),
    ]));
    assert!(
        localized.contains("fiducial registration error"),
        "{localized}"
    );

    // 7. Plan, for this tool (one pass at 8 mm/s keeps the simulated cut short; at the
    // appliance's top feed, 10 mm/s, the axis turning round this outline's tightest bend would
    // ask a joint for more than its limit, and the appliance refuses the plan).
    let files = |name: &str| case.join(name).into_os_string();
    let planned = succeed(&mut kerf(&[
        "plan".as_ref(),
        "--ct".as_ref(),
        &files("ct.ply"),
        "--scan".as_ref(),
        &files("scan.ply"),
        "--implant".as_ref(),
        &files("implant.ply"),
        "--landmarks".as_ref(),
        &files("landmarks.json"),
        "--calibration".as_ref(),
        &files("touches.json"),
        "--tool".as_ref(),
        "tool.json".as_ref(),
        "--tool-id".as_ref(),
        "1".as_ref(),
        "--passes".as_ref(),
        "1".as_ref(),
        "--feed".as_ref(),
        "8".as_ref(),
        "--out".as_ref(),
        "plan".as_ref(),
    ]));
    assert!(planned.contains("Base frame"), "{planned}");

    // 8. Send: checked against the appliance's limits, validated as a whole, loaded.
    let sent = succeed(&mut with_link(&["send", "--plan", "plan"]));
    assert!(sent.contains("accepted and loaded"), "{sent}");
    // The verdict tells the operator how long the cut takes, before it is armed.
    assert!(sent.contains("s at its feed"), "{sent}");

    // 9. Run, hold once it cuts (`h`), resume once held (`r`), to the end. A robot link that a
    // missed FRI cycle stopped (a virtual machine's scheduling does that now and then) is
    // recovered as the page says, once: the controller's FRI motion started again, reset, send,
    // run.
    let mut cut = run_holding_and_resuming(&mut with_link(&["run", "--yes"]));
    if cut.status.success() {
        let followed = said(&cut);
        let at = |state: &str| {
            followed
                .find(state)
                .unwrap_or_else(|| panic!("no {state} in {followed}"))
        };
        assert!(
            at("Cutting") < at("Holding")
                && at("Holding") < at("Held")
                && at("Held") < at("Resuming"),
            "{followed}"
        );
        assert!(followed[at("Resuming")..].contains("Cutting"), "{followed}");
    }
    let robot_stopped = |out: &Output| {
        ["RobotQualityLow", "RobotLinkLost"]
            .iter()
            .any(|f| said(out).contains(f))
    };
    if !cut.status.success() && robot_stopped(&cut) {
        if let Some(stdin) = robot.0.stdin.as_mut() {
            writeln!(stdin, "start").unwrap();
        }
        let t0 = Instant::now();
        while !run_with(&mut with_link(&["reset", "--yes"]), "")
            .status
            .success()
        {
            assert!(
                t0.elapsed() < Duration::from_secs(20),
                "no reset after the robot fault"
            );
            std::thread::sleep(Duration::from_millis(200));
        }
        succeed(&mut with_link(&["send", "--plan", "plan"]));
        cut = run_with(&mut with_link(&["run", "--yes"]), "");
    }
    assert!(cut.status.success(), "{}", said(&cut));
    assert!(said(&cut).contains("cut:"), "{}", said(&cut));
    let done = succeed(&mut with_link(&["status"]));
    assert!(done.contains("Done"), "{done}");

    // 10. Evaluate the cut: the robot writes its log when its standard input closes.
    drop(robot.0.stdin.take());
    let t0 = Instant::now();
    while robot.0.try_wait().ok().flatten().is_none() && t0.elapsed() < Duration::from_secs(20) {
        std::thread::sleep(Duration::from_millis(50));
    }
    succeed(&mut Specimen::in_folder(&case).cut(&binary("kerf-sim"), &trajectory, &w.join("cut")));
    let evaluated = run_with(
        &mut kerf(&[
            "evaluate".as_ref(),
            "--contour".as_ref(),
            "plan/contour.ply".as_ref(),
            "--edge".as_ref(),
            "cut/top_edge.csv".as_ref(),
            "--json".as_ref(),
        ]),
        "",
    );
    assert!(evaluated.status.success(), "{}", said(&evaluated));
    let figures: serde_json::Value = serde_json::from_slice(&evaluated.stdout).unwrap();
    let mean = figures["mean_mm"].as_f64().unwrap();
    assert!(mean > 0.1 && mean < 0.4, "{figures}");
}
