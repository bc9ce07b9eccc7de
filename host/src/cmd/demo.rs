//! `kerf demo`: a phantom planned and cut end to end on this computer, with nothing to set up;
//! with `--skullfix`, a real skull's case (its cut at the planned feed takes 5 to 11 minutes).
//!
//! The simulators and the appliance run as child processes, all on loopback, as they would on
//! the cart: `kerf-sim specimen` writes a case (CT, scan, implant, landmarks, the implant's pose
//! on the fixture and its fiducial touches); `kerf plan` plans it into the robot base; `kerf-sim
//! cart` serves the cart's I/O and spindle drive, `kerf-appliance run` serves the kerf link on a
//! pseudo-terminal (a real serial line discipline) and drives `kerf-sim robot` over FRI on UDP;
//! this process sends the plan over the pseudo-terminal, resets, arms, starts and follows the cut;
//! then `kerf-sim cut` sweeps the robot's recorded trajectory through the implant and `kerf-sim
//! gap` measures the fit against the specimen's true defect edge. Everything lands in `--out`.

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use kerf_cell::loopback::{self, CellPorts, Running};
use kerf_cell::specimen::Specimen;
use kerf_host::link_client::Client;
use kerf_host::mesh::TriMesh;
use kerf_host::mesh::io::{LoadOptions, Units, VertexScalar, load, load_with_scalar, write_ply};
use kerf_host::review::{MeasuredCut, Review, page, residual_mm};
use kerf_protocol::link::codes::FaultCode;
use kerf_protocol::link::key_file::load_key_file;
use kerf_protocol::link::plan_file::PlanFile;
use nalgebra::{Point3, Vector3};

use super::demo_files::{self, Cut, Measured, PlanReport, SeatFile, Truth};
use kerf_host::operate::{Outcome, Seen, cut, describe, identity, reset_to_idle};

use super::link::{bar, failed, send_plan, stopped};
use super::{Failure, read_csv_columns};

/// Arguments of `kerf demo`.
#[derive(clap::Args)]
pub struct DemoArgs {
    /// Working folder (created; files of an earlier demo in it are replaced).
    #[arg(long, default_value = "kerf-demo")]
    out: PathBuf,
    /// Seed of the specimen (the same seed gives the same specimen).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Defect outline: irregular, round, oval, peanut, hooked, near-rim.
    #[arg(long, default_value = "irregular")]
    shape: String,
    /// A real SkullFix case instead of a phantom, from the folder of the cases' masks
    /// (`../shared/data/skulls`): planned with the wall-following bevel through the implant's
    /// measured thickness at the planned feed, as the real-anatomy study plans it.
    #[arg(long)]
    skullfix: Option<PathBuf>,
    /// The SkullFix case, with `--skullfix`.
    #[arg(long, default_value = "000", requires = "skullfix")]
    case: String,
    /// The plan's clearance inside the contour: `auto` (from the error budget) or mm, as `kerf
    /// plan --clearance` takes it (`0` aims at the contour itself).
    #[arg(long, default_value = "auto")]
    clearance: String,
    /// Print the summary as JSON on standard output.
    #[arg(long)]
    json: bool,
    /// The kerf link: a pseudo-terminal (the serial line discipline a cable has) or loopback TCP.
    #[arg(long, value_enum, default_value_t = DemoLink::Serial)]
    link: DemoLink,
}

/// How the demo's host reaches its appliance.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum DemoLink {
    /// A pseudo-terminal pair: the appliance opens its slave side as a serial port.
    Serial,
    /// TCP on loopback.
    Tcp,
}

/// The demo's kerf link, before the host opens its end.
enum Line {
    /// The pseudo-terminal pair and the slave side's path.
    Pty(nix::pty::OpenptyResult, PathBuf),
    /// The TCP address.
    Tcp(String),
}

impl Line {
    /// A pseudo-terminal pair in raw mode, or a free loopback TCP address.
    fn open(kind: DemoLink) -> Result<Line, Failure> {
        let term = |e: nix::Error| Failure::Input(format!("pseudo-terminal: {e}"));
        match kind {
            DemoLink::Serial => {
                let (pty, path) = loopback::raw_pty().map_err(term)?;
                Ok(Line::Pty(pty, path))
            }
            DemoLink::Tcp => Ok(Line::Tcp(format!("127.0.0.1:{}", free_port(false)?))),
        }
    }

    /// The appliance configuration's lines for it.
    fn config(&self) -> String {
        match self {
            Line::Pty(_, path) => format!("serial = \"{}\"\nbaud = 115200\n", path.display()),
            Line::Tcp(address) => format!("tcp = \"{address}\"\n"),
        }
    }

    /// What it is called.
    fn name(&self) -> String {
        match self {
            Line::Pty(_, path) => format!("the serial line {}", path.display()),
            Line::Tcp(address) => format!("tcp://{address}"),
        }
    }

    /// The host's end.
    fn connect(self, key: kerf_protocol::link::LinkKey) -> Result<Client, Failure> {
        match self {
            Line::Pty(pty, _) => {
                let master = File::from(pty.master);
                let reader = master.try_clone().map_err(io("pseudo-terminal"))?;
                Ok(Client::over(Box::new(reader), Box::new(master), key))
            }
            Line::Tcp(address) => Client::tcp(&address, key).map_err(failed),
        }
    }
}

/// The program `name` installed beside this one.
fn sibling(name: &str) -> Result<PathBuf, Failure> {
    let me = std::env::current_exe().map_err(|e| Failure::Input(e.to_string()))?;
    let path = me.with_file_name(name);
    if path.exists() {
        Ok(path)
    } else {
        Err(Failure::Input(format!(
            "kerf demo runs {name}, which is not beside {} (build the workspace: `cargo build --release`)",
            me.display()
        )))
    }
}

/// Runs `command` to its end; its standard output, or its error output in the failure.
fn run(what: &str, command: &mut Command) -> Result<String, Failure> {
    let out = command
        .output()
        .map_err(|e| Failure::Input(format!("{what}: cannot start: {e}")))?;
    if !out.status.success() {
        return Err(Failure::Refused(format!(
            "{what} failed: {}",
            String::from_utf8_lossy(&out.stderr).trim()
        )));
    }
    Ok(String::from_utf8_lossy(&out.stdout).into_owned())
}

/// A free loopback port (UDP or TCP).
fn free_port(udp: bool) -> Result<u16, Failure> {
    loopback::free_port(udp).map_err(|e| Failure::Input(format!("no free loopback port: {e}")))
}

/// Prints a step's heading.
struct Steps {
    start: Instant,
    count: usize,
    done: usize,
}

impl Steps {
    fn next(&mut self, what: &str) {
        self.done += 1;
        eprintln!(
            "[{}/{}] {what} ({:.1} s)",
            self.done,
            self.count,
            self.start.elapsed().as_secs_f64()
        );
    }
}

fn io(what: &str) -> impl Fn(std::io::Error) -> Failure + '_ {
    move |e| Failure::Input(format!("{what}: {e}"))
}

/// Waits until the appliance's error output (in `log`) says it serves the link.
fn wait_for_appliance(appliance: &mut Running, log: &Path) -> Result<(), Failure> {
    let t0 = Instant::now();
    loop {
        let text = std::fs::read_to_string(log).unwrap_or_default();
        if text.contains("serving the kerf link on") {
            return Ok(());
        }
        let exited = appliance.0.try_wait().ok().flatten();
        if exited.is_some() || t0.elapsed() > Duration::from_secs(10) {
            return Err(Failure::Refused(format!(
                "the appliance did not start: {}",
                text.trim()
            )));
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The per-point gaps `kerf-sim gap` wrote (`x_mm,y_mm,z_mm,gap_mm`).
fn read_gaps(path: &Path) -> Result<Vec<(Point3<f64>, f64)>, Failure> {
    Ok(read_csv_columns(path, &["x_mm", "y_mm", "z_mm", "gap_mm"])?
        .iter()
        .map(|v| (Point3::new(v[0], v[1], v[2]), v[3]))
        .collect())
}

/// `report.html` titled `title`, from the demo's files, the plan's `report`, the `measured` gaps
/// and the demo's duration.
fn write_report(
    title: &str,
    w: &Path,
    report: &serde_json::Value,
    measured: &Measured,
    seconds: f64,
    path: &Path,
) -> Result<(), Failure> {
    let options = LoadOptions {
        units: Units::Mm,
        require_faces: false,
    };
    let input = |e: kerf_host::mesh::io::MeshError| Failure::Input(e.to_string());
    let load_mesh = |p: PathBuf| load(&p, options).map_err(input);
    let (scan, curvature) = load_with_scalar(
        &w.join("plan/scan_curvature.ply"),
        options,
        "mean_curvature",
    )
    .map_err(input)?;
    let (contour, contour_gap) =
        load_with_scalar(&w.join("plan/contour.ply"), options, "gap_mm").map_err(input)?;
    let ct = load_mesh(w.join("case/ct.ply"))?;
    let implant = load_mesh(w.join("case/implant.ply"))?;
    // The residual map for MeshLab and ParaView too.
    write_ply(
        &w.join("scan_residual.ply"),
        &scan,
        &[VertexScalar {
            name: "residual_mm",
            values: &residual_mm(&ct, &scan.vertices).map_err(Failure::Input)?,
        }],
    )
    .map_err(input)?;
    let plan = PlanFile::read(&w.join("plan")).map_err(Failure::Input)?;
    let toolpath: Vec<(Point3<f64>, Vector3<f64>)> = plan
        .points
        .iter()
        .map(|q| (Point3::from(q.position_mm), Vector3::from(q.axis)))
        .collect();
    let (top, bottom) = (
        read_gaps(&w.join("cut/gap_top.csv"))?,
        read_gaps(&w.join("cut/gap_bottom.csv"))?,
    );
    // The measured gaps as points with a scalar, for MeshLab and ParaView.
    for (name, gaps) in [("gap_top.ply", &top), ("gap_bottom.ply", &bottom)] {
        let points = TriMesh {
            vertices: gaps.iter().map(|(p, _)| *p).collect(),
            faces: Vec::new(),
            normals: None,
        };
        let values: Vec<f64> = gaps.iter().map(|(_, g)| *g).collect();
        write_ply(
            &w.join(name),
            &points,
            &[VertexScalar {
                name: "gap_mm",
                values: &values,
            }],
        )
        .map_err(input)?;
    }
    let mut rows = Vec::new();
    for (face, g) in [("top", measured.top), ("bottom", measured.bottom)] {
        let Some(g) = g else {
            rows.push((
                format!("measured gap, {face}"),
                "none: the cut does not close around the part there".into(),
            ));
            continue;
        };
        rows.extend([
            (
                format!("measured gap, {face}: mean"),
                format!("{:.3} mm", g.mean_mm),
            ),
            (
                format!("measured gap, {face}: max"),
                format!("{:.3} mm", g.max_mm),
            ),
            (
                format!("measured gap, {face}: RMS"),
                format!("{:.3} mm", g.rms_mm),
            ),
            (
                format!("measured, {face}: under 1 mm"),
                format!("{:.0} %", 100.0 * g.under_1mm),
            ),
            (
                format!("measured, {face}: implant too large"),
                format!("{:.0} %", 100.0 * g.too_large),
            ),
        ]);
    }
    rows.push(("demo duration".into(), format!("{seconds:.0} s")));
    let page = page(&Review {
        title,
        report,
        scan: &scan,
        scan_curvature: &curvature,
        ct: &ct,
        implant: &implant,
        contour: &contour.vertices,
        contour_gap_mm: &contour_gap,
        toolpath_base: &toolpath,
        cut: Some(MeasuredCut {
            top: &top,
            bottom: &bottom,
            rows: &rows,
        }),
    })
    .map_err(Failure::Input)?;
    std::fs::write(path, page).map_err(io("report.html"))
}

/// Runs `kerf demo`.
pub fn run_demo(args: DemoArgs) -> Result<(), Failure> {
    let (sim, appliance_bin) = (sibling("kerf-sim")?, sibling("kerf-appliance")?);
    let me = std::env::current_exe().map_err(|e| Failure::Input(e.to_string()))?;
    let w = &args.out;
    std::fs::create_dir_all(w).map_err(io("the demo folder"))?;
    let w = w.canonicalize().map_err(io("the demo folder"))?;
    let mut steps = Steps {
        start: Instant::now(),
        count: 8,
        done: 0,
    };

    let case = w.join("case");
    let specimen = Specimen::in_folder(&case);
    let mut make = Command::new(&sim);
    make.args(["specimen", "--seed", &args.seed.to_string()]);
    match &args.skullfix {
        None => {
            steps.next(&format!(
                "specimen: a phantom with the {} defect outline (seed {})",
                args.shape, args.seed
            ));
            make.args(["--shape", &args.shape]);
        }
        Some(dir) => {
            steps.next(&format!(
                "specimen: SkullFix case {} from its masks, scanned with seed {}",
                args.case, args.seed
            ));
            make.arg("--skullfix").arg(dir).args(["--case", &args.case]);
        }
    }
    run("kerf-sim specimen", make.arg("--out").arg(&case))?;

    steps.next("plan: register the scan, extract the contour, plan the toolpath in the robot base");
    let plan_dir = w.join("plan");
    let mut plan = specimen.plan(&me, &plan_dir, true);
    plan.args(["--clearance", &args.clearance]);
    if args.skullfix.is_some() {
        // As the study plans a real skull: its walls followed, through the implant's measured
        // thickness, at the planned feed.
        plan.arg("--follow-wall");
    } else {
        let truth: Truth = demo_files::read(&specimen.truth, "the specimen's truth.json")?;
        // Through the implant: its thickness (the bone's) and half a millimetre more. One pass at
        // 8 mm/s keeps the demo near a minute. (The appliance's top feed is 10 mm/s; there the
        // axis, turning with the outline round its tightest bend, would ask a joint for more than
        // its limit, and the appliance refuses the plan.)
        let depth = truth.bone_thickness_mm + 0.5;
        plan.args(["--depth", &format!("{depth:.2}"), "--passes", "1"])
            .args(["--feed", "8"]);
    }
    let planned = run("kerf plan", &mut plan)?;
    for line in planned.lines() {
        eprintln!("      {line}");
    }

    let line = Line::open(args.link)?;
    steps.next(&format!(
        "cell: cart I/O, appliance on {}, robot controller over FRI",
        line.name()
    ));
    let key_path = w.join("link.key");
    std::fs::remove_file(&key_path).ok();
    kerf_host::link_key::generate_key_file(&key_path)
        .map_err(|e| Failure::Input(format!("link key: {e}")))?;
    let key = load_key_file(&key_path).map_err(|e| Failure::Input(e.to_string()))?;
    let ports =
        CellPorts::free().map_err(|e| Failure::Input(format!("no free loopback port: {e}")))?;
    let log_dir = w.join("appliance-log");
    std::fs::remove_dir_all(&log_dir).ok();
    let config = w.join("appliance.toml");
    std::fs::write(
        &config,
        ports.appliance_config(&line.config(), "appliance-log"),
    )
    .map_err(io("appliance.toml"))?;
    // Long enough for the longest real cut (11 minutes) and its spin-up, approach and retract.
    let serve_s = if args.skullfix.is_some() { 1800 } else { 600 };
    let _cart = Running(
        Command::new(&sim)
            .args(ports.cart_args(serve_s))
            .stdout(Stdio::null())
            .spawn()
            .map_err(io("kerf-sim cart"))?,
    );
    let appliance_log = w.join("appliance.log");
    let mut appliance = Running(
        Command::new(&appliance_bin)
            .arg("run")
            .arg("--config")
            .arg(&config)
            .stdout(Stdio::null())
            .stderr(File::create(&appliance_log).map_err(io("appliance.log"))?)
            .spawn()
            .map_err(io("kerf-appliance"))?,
    );
    wait_for_appliance(&mut appliance, &appliance_log)?;
    let trajectory = w.join("robot.csv");
    let mut robot = Running(
        Command::new(&sim)
            .args(ports.robot_args(serve_s))
            .arg("--log")
            .arg(&trajectory)
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .spawn()
            .map_err(io("kerf-sim robot"))?,
    );

    steps.next(&format!("send the plan over {}", line.name()));
    let mut client = line.connect(key)?;
    client.handshake(identity()).map_err(failed)?;
    reset_to_idle(&mut client, Duration::from_secs(20)).map_err(stopped)?;
    let mut plan_id = send_plan(&mut client, &plan_dir, false, false)?;

    steps.next("cut: arm, start, follow");
    let mut shown = Instant::now();
    let mut show = |seen: Seen<'_>| match seen {
        Seen::Status(s) if shown.elapsed() > Duration::from_millis(250) => {
            shown = Instant::now();
            eprint!(
                "\r      {:?} {} spindle {} rpm   ",
                s.state,
                bar(
                    s.progress.point_index as usize,
                    s.progress.point_count as usize
                ),
                s.spindle.actual_rpm
            );
        }
        Seen::Status(_) => {}
        Seen::Refused(e) => eprintln!("\n      {e}"),
    };
    // A cut that the robot link stopped (its FRI cycle missed, which a virtual machine's
    // scheduling does now and then) is on record, reset, sent again and cut once more from the
    // start along the same path; any other stop ends the demo.
    let mut interrupted = Vec::new();
    let (outcome, last) = loop {
        let (outcome, last) = cut(&mut client, plan_id, None, &mut show).map_err(stopped)?;
        match last.active_fault {
            Some(f @ (FaultCode::RobotQualityLow | FaultCode::RobotLinkLost))
                if outcome == Outcome::Faulted && interrupted.is_empty() =>
            {
                eprintln!(
                    "\n      the robot link stopped the cut safely ({}, at point {} of {}): the \
                     FRI cycle was missed (events.log's `fri` notes say by how much); reset, \
                     send again, cut again",
                    f.name(),
                    last.progress.point_index,
                    last.progress.point_count
                );
                interrupted.push(serde_json::json!({
                    "plan_id": plan_id,
                    "fault": f.name(),
                    "point_index": last.progress.point_index,
                }));
                // The controller aborted its FRI motion and does not start another by itself:
                // the operator starts it again (on the simulated controller, its standard input).
                if let Some(stdin) = robot.0.stdin.as_mut() {
                    writeln!(stdin, "start").map_err(io("kerf-sim robot"))?;
                }
                reset_to_idle(&mut client, Duration::from_secs(20)).map_err(stopped)?;
                plan_id = send_plan(&mut client, &plan_dir, false, false)?;
            }
            _ => break (outcome, last),
        }
    };
    eprintln!();
    // The robot writes its log when its standard input closes.
    drop(robot.0.stdin.take());
    let t0 = Instant::now();
    while robot.0.try_wait().ok().flatten().is_none() && t0.elapsed() < Duration::from_secs(20) {
        std::thread::sleep(Duration::from_millis(50));
    }
    drop(appliance);
    if outcome != Outcome::Done {
        return Err(Failure::Refused(format!(
            "the cut did not finish: {}; the appliance's events are in {}",
            describe(&last),
            log_dir.join("events.log").display()
        )));
    }

    steps.next("sweep the recorded robot trajectory through the implant");
    let cut_dir = w.join("cut");
    run(
        "kerf-sim cut",
        specimen
            .cut(&sim, &trajectory, &cut_dir)
            .arg("--planned")
            .arg(&plan_dir),
    )?;
    let cut_summary: Cut = demo_files::read(&cut_dir.join("cut.json"), "cut/cut.json")?;

    steps.next("measure the gap against the true defect edge");
    let gaps = run(
        "kerf-sim gap",
        Command::new(&sim)
            .args(["gap", "--json", "--truth"])
            .arg(&specimen.truth)
            .arg("--cut")
            .arg(&cut_dir),
    )?;
    let measured: Measured = demo_files::parse(&gaps, "kerf-sim gap's output")?;
    let report_text =
        std::fs::read_to_string(plan_dir.join("report.json")).map_err(io("plan/report.json"))?;
    let report_page: serde_json::Value = demo_files::parse(&report_text, "plan/report.json")?;
    let report: PlanReport = demo_files::parse(&report_text, "plan/report.json")?;

    steps.next("press the cut implant into the defective skull along the insertion direction");
    let seat_dir = w.join("seat");
    let pressed = run(
        "kerf-sim seat",
        &mut specimen.seat(&sim, &trajectory, report.insertion.direction, &seat_dir),
    )?;
    for line in pressed.lines() {
        eprintln!("      {line}");
    }
    let seat = demo_files::read::<SeatFile>(&seat_dir.join("seat.json"), "seat/seat.json")?
        .seat
        .result;
    let seconds = steps.start.elapsed().as_secs_f64();
    let summary = serde_json::json!({
        "specimen": match &args.skullfix {
            None => serde_json::json!({"seed": args.seed, "shape": args.shape}),
            Some(_) => serde_json::json!({"seed": args.seed, "skullfix_case": args.case}),
        },
        "link": match args.link { DemoLink::Serial => "serial", DemoLink::Tcp => "tcp" },
        "plan_id": plan_id,
        "points": last.progress.point_count,
        "interrupted": interrupted,
        "seconds": seconds,
        "predicted": {"top": report.gap_top, "bottom": report.gap_bottom},
        "measured": measured,
        "clearance_mm": report.budget.clearance_mm,
        "seat": seat,
        "stray_cuts": cut_summary.stray,
        "folder": w.display().to_string(),
    });
    let report_path = w.join("report.html");
    let title = match &args.skullfix {
        None => String::from("Kerf demo: plan and cut of a phantom"),
        Some(_) => format!("Kerf demo: plan and cut of SkullFix case {}", args.case),
    };
    write_report(&title, &w, &report_page, &measured, seconds, &report_path)?;
    let summary_path = w.join("summary.json");
    std::fs::write(
        &summary_path,
        serde_json::to_string_pretty(&summary).unwrap_or_default() + "\n",
    )
    .map_err(io("summary.json"))?;
    if args.json {
        println!("{summary}");
    } else {
        println!("gap between the cut implant and the true defect edge (mm):");
        println!("| face | mean | max | RMS | under 1 mm | too large | predicted mean |");
        println!("|---|---|---|---|---|---|---|");
        for (face, g, predicted) in [
            ("top", measured.top, report.gap_top),
            ("bottom", measured.bottom, report.gap_bottom),
        ] {
            let predicted =
                predicted.map_or("not cut through".into(), |p| format!("{:.3}", p.mean_mm));
            let Some(g) = g else {
                println!(
                    "| {face} | not measured: the cut does not close around the part there | | | | | {predicted} |"
                );
                continue;
            };
            println!(
                "| {face} | {:.3} | {:.3} | {:.3} | {:.0} % | {:.0} % | {predicted} |",
                g.mean_mm,
                g.max_mm,
                g.rms_mm,
                100.0 * g.under_1mm,
                100.0 * g.too_large,
            );
        }
        let stray = cut_summary.stray.stray;
        if stray > 0 {
            println!(
                "{stray} cutter positions reached into the kept implant away from the planned path (cut/cut.json's stray)"
            );
        } else {
            println!("no cutter position reached into the kept implant away from the planned path");
        }
        if seat.seats {
            println!(
                "the cut implant seats (clearance {:.3} mm)",
                report.budget.clearance_mm
            );
        } else {
            println!(
                "the cut implant does NOT seat: it jams {:.2} mm above its seat, {:.3} mm deep in bone at the seat",
                seat.jam_height_mm, seat.deepest_interference_mm
            );
        }
        println!(
            "done in {:.0} s; everything is in {} (report.html, summary.json, scan_residual.ply, gap_top.ply, gap_bottom.ply, plan/, cut/, seat/, robot.csv, appliance-log/)",
            steps.start.elapsed().as_secs_f64(),
            w.display()
        );
    }
    Ok(())
}
