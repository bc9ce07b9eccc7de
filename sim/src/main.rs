//! `kerf-sim`: simulators of everything outside the two Kerf programs.

mod cli;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::{Parser, Subcommand};
use kerf_sim::robot::udp::Faults;

/// Where the cutter went: a robot log or a plan, and the implant's pose in the base.
#[derive(clap::Args)]
struct CutterSource {
    /// The robot's log (`kerf-sim robot --log`): TCP position and z axis per period, base frame.
    #[arg(
        long,
        required_unless_present = "plan",
        conflicts_with = "plan",
        requires = "cutter_radius"
    )]
    trajectory: Option<PathBuf>,
    /// A plan as `kerf plan` wrote it (`plan.json` or its directory): every point, in the
    /// plan's frame, with its cutter radius. Given more than once, the plans are cut one after
    /// the other (a cut and its recut).
    #[arg(long)]
    plan: Vec<PathBuf>,
    /// Cutter radius, mm (with --trajectory).
    #[arg(long, conflicts_with = "plan")]
    cutter_radius: Option<f64>,
    /// The implant's pose in the robot base (JSON: a row-major 4x4 `implant_to_base`);
    /// identity when absent (a plan in the base frame needs it).
    #[arg(long)]
    implant_pose: Option<PathBuf>,
}

impl CutterSource {
    /// The source the arguments name.
    fn source(&self) -> Result<cli::cut::Source<'_>, String> {
        match (&self.trajectory, self.plan.as_slice(), self.cutter_radius) {
            (Some(t), [], Some(r)) => Ok(cli::cut::Source::Trajectory(t, r)),
            (None, [_, ..], None) => Ok(cli::cut::Source::Plans(&self.plan)),
            _ => Err("give --trajectory with --cutter-radius, or --plan".to_string()),
        }
    }
}

/// Kerf simulators.
#[derive(Parser)]
#[command(name = "kerf-sim", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print the kerf-link protocol this build speaks (version and schema hash).
    Protocol,
    /// Write a specimen: ct.ply (intact skull), defective.ply, implant.ply (oversized),
    /// scan.ply (the open defect, scan frame), truth.json (true scan pose, defect edges),
    /// landmarks.json, implant_pose.json (the implant on the cell's fixture, for `cut
    /// --implant-pose`) and touches.json (its fiducials as the tool touched them, for `kerf plan
    /// --calibration`); a phantom, or with --skullfix a real CT case.
    Specimen {
        /// Seed of every random draw (the same seed gives the same bytes).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Defect outline: irregular, round, oval, peanut, hooked, near-rim.
        #[arg(long, default_value = "irregular")]
        shape: String,
        /// Make the case from the SkullFix files in this directory instead (the case's three NRRD
        /// masks: complete skull, defective skull, implant).
        #[arg(long)]
        skullfix: Option<PathBuf>,
        /// The SkullFix case number.
        #[arg(long, default_value = "000")]
        case: String,
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
    },
    /// Sweep the cutter along a recorded trajectory (the robot's CSV log) or a plan through the
    /// implant and write the resized implant's edges at its top and bottom faces.
    Cut {
        /// The implant mesh (PLY), implant frame.
        #[arg(long)]
        implant: PathBuf,
        #[command(flatten)]
        source: CutterSource,
        /// The plan the trajectory followed (more than once: the plans it followed in order):
        /// report every position whose cutter reaches into the kept implant away from the
        /// planned path (cut.json's `stray`).
        #[arg(long, requires = "trajectory")]
        planned: Vec<PathBuf>,
        /// Output directory (top_edge.csv, bottom_edge.csv, cut.json).
        #[arg(long)]
        out: PathBuf,
    },
    /// Press the cut implant into the defective skull along the insertion direction: whether it
    /// seats, how high it jams, the deepest interference, and the gaps once seated (seat.json).
    Seat {
        /// The implant mesh (PLY), implant frame.
        #[arg(long)]
        implant: PathBuf,
        /// The defective skull (the specimen's defective.ply), CT (= implant) frame.
        #[arg(long)]
        skull: PathBuf,
        #[command(flatten)]
        source: CutterSource,
        /// Insertion direction out of the head, implant frame, `x,y,z`; by default the plan's,
        /// else the truth's outward direction.
        #[arg(long, value_delimiter = ',')]
        direction: Option<Vec<f64>>,
        /// The specimen's truth.json (its edges give the gaps once seated).
        #[arg(long)]
        truth: Option<PathBuf>,
        /// Output directory (seat.json).
        #[arg(long)]
        out: PathBuf,
    },
    /// Run the whole chain over real SkullFix cases and print one table (study.md, study.json):
    /// each case made from its masks, scanned with each seed, planned by `kerf plan` with each
    /// bevel rule, cut and measured against its true rims.
    Study {
        /// The SkullFix directory (skullfix_NNN_{complete_skull,defective_skull,implant}.nrrd).
        #[arg(long)]
        skullfix: PathBuf,
        /// `all` (every case in the directory) or case numbers, comma-separated.
        #[arg(long, default_value = "all")]
        cases: String,
        /// Scan seeds: a range (1-3) or a list (1,2,5).
        #[arg(long, default_value = "1-3")]
        seeds: String,
        /// Bevel rules to plan with.
        #[arg(long, value_enum, value_delimiter = ',', default_values_t = [cli::study::Bevel::Fixed, cli::study::Bevel::Wall])]
        bevel: Vec<cli::study::Bevel>,
        /// Cases made and measured at once.
        #[arg(long, default_value_t = 2)]
        jobs: usize,
        /// The `kerf` program (default: beside this one).
        #[arg(long)]
        kerf: Option<PathBuf>,
        /// Output directory (specimens, plans, study.md, study.json).
        #[arg(long)]
        out: PathBuf,
        /// More arguments for every `kerf plan`, after `--`.
        #[arg(last = true)]
        plan_args: Vec<String>,
    },
    /// Serve the cart's I/O and spindle drive on Modbus TCP (register map: `kerf_sim::cart`).
    Cart {
        /// Address to serve on.
        #[arg(long, default_value = "127.0.0.1:5020")]
        bind: SocketAddr,
        /// Serve for this long, s.
        #[arg(long, default_value_t = 60.0)]
        duration_s: f64,
        #[command(flatten)]
        faults: cli::cart::CartFaults,
        /// Also start each fault a line on standard input names, when it is read (estop, guard,
        /// clamp, tool, stall, drive-fault, silent).
        #[arg(long)]
        faults_from_stdin: bool,
    },
    /// Measure the gap between a cut (from `kerf-sim cut`) and the true defect edges.
    Gap {
        /// The specimen's truth.json.
        #[arg(long)]
        truth: PathBuf,
        /// The directory `kerf-sim cut` wrote.
        #[arg(long)]
        cut: PathBuf,
        /// Print the summary as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Play the Sunrise controller of an LBR iiwa 7 R800 over FRI on UDP.
    Robot {
        /// The controller's FRI address: every datagram leaves from it (a client configured with
        /// the controller's address hears only that).
        #[arg(long, default_value = "127.0.0.1:30201")]
        bind: SocketAddr,
        /// The FRI client's address (the appliance).
        #[arg(long, default_value = "127.0.0.1:30200")]
        client: SocketAddr,
        /// FRI version: 1.15 or 2.7.
        #[arg(long, default_value = "2.7")]
        fri: String,
        /// Send period, ms.
        #[arg(long, default_value_t = 5)]
        period_ms: u32,
        /// The client answers every this-many-th monitoring message (FRI receiveMultiplier).
        #[arg(long, default_value_t = 1)]
        receive_multiplier: u32,
        /// The cutter tip in the flange frame, mm, as `x,y,z` (default: the reference cell's).
        #[arg(long, value_delimiter = ',', num_args = 3, requires = "tool_axis")]
        tool_tip_mm: Option<Vec<f64>>,
        /// The cutter's direction in the flange frame, spindle to tip, as `x,y,z`.
        #[arg(long, value_delimiter = ',', num_args = 3, requires = "tool_tip_mm")]
        tool_axis: Option<Vec<f64>>,
        /// Run for this long, s.
        #[arg(long, default_value_t = 60.0)]
        duration_s: f64,
        /// Write the trajectory (every period) as CSV here.
        #[arg(long)]
        log: Option<PathBuf>,
        /// Probability of losing a monitoring message.
        #[arg(long, default_value_t = 0.0)]
        loss_out: f64,
        /// Probability of losing a command.
        #[arg(long, default_value_t = 0.0)]
        loss_in: f64,
        /// Extra latency of every monitoring message, ms.
        #[arg(long, default_value_t = 0)]
        latency_ms: u64,
        /// Probability of sending a monitoring message twice.
        #[arg(long, default_value_t = 0.0)]
        duplicate: f64,
        /// Go silent after this many ms.
        #[arg(long)]
        silent_after_ms: Option<u64>,
        /// Safety stop at this time, ms.
        #[arg(long)]
        safety_stop_at_ms: Option<u64>,
        /// Level of that safety stop (0, 1, 2).
        #[arg(long, default_value_t = 1)]
        safety_stop_level: u8,
        /// Switch the drives off at this time, ms.
        #[arg(long)]
        drives_off_at_ms: Option<u64>,
        /// Change the operation mode at this time, ms.
        #[arg(long)]
        mode_change_at_ms: Option<u64>,
        /// Stop (and write the log) when standard input closes, as well as at --duration-s; each
        /// line before starts the fault it names then (silent, safety-stop, drives-off, loss P,
        /// latency MS).
        #[arg(long)]
        until_stdin_closes: bool,
        /// Lock the memory and run the controller's loop at this SCHED_FIFO priority (1-99), as
        /// the real controller has a real-time computer of its own; without the privilege it
        /// warns and runs anyway.
        #[arg(long, value_parser = clap::value_parser!(u8).range(1..=99))]
        realtime_priority: Option<u8>,
        /// Seed of the random faults.
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
}

/// The `--duration-s` value as a duration, refused unless a positive number of seconds.
fn seconds(value: f64) -> Result<Duration, String> {
    if value.is_finite() && value > 0.0 {
        Ok(Duration::from_secs_f64(value))
    } else {
        Err(format!(
            "--duration-s {value}: a positive number of seconds"
        ))
    }
}

fn main() -> ExitCode {
    let outcome = match Cli::parse().command {
        Command::Protocol => {
            println!("{}", kerf_protocol::link::ProtocolInfo);
            Ok(())
        }
        Command::Specimen {
            seed,
            shape,
            skullfix,
            case,
            out,
        } => match skullfix {
            Some(dir) => cli::specimen::run_skullfix(&dir, &case, seed, &out),
            None => cli::specimen::shape(&shape).and_then(|s| cli::specimen::run(seed, s, &out)),
        }
        .map(|files| files.iter().for_each(|f| println!("wrote {}", f.display()))),
        Command::Cut {
            implant,
            source,
            planned,
            out,
        } => source
            .source()
            .and_then(|s| {
                cli::cut::run(&implant, &s, source.implant_pose.as_deref(), &planned, &out)
            })
            .map(|files| files.iter().for_each(|f| println!("wrote {}", f.display()))),
        Command::Seat {
            implant,
            skull,
            source,
            direction,
            truth,
            out,
        } => source.source().and_then(|s| {
            let direction = match direction.as_deref() {
                None => None,
                Some(&[x, y, z]) => Some(nalgebra::Vector3::new(x, y, z)),
                Some(_) => return Err("--direction: three numbers, x,y,z".to_string()),
            };
            cli::seat::run(&cli::seat::SeatArgs {
                implant: &implant,
                skull: &skull,
                source: s,
                pose: source.implant_pose.as_deref(),
                direction,
                truth: truth.as_deref(),
                out: &out,
            })
            .map(|_| ())
        }),
        Command::Study {
            skullfix,
            cases,
            seeds,
            bevel,
            jobs,
            kerf,
            out,
            plan_args,
        } => (|| {
            let kerf = match kerf {
                Some(k) => k,
                None => std::env::current_exe()
                    .map_err(|e| format!("where is kerf-sim: {e}"))?
                    .with_file_name("kerf"),
            };
            let args = cli::study::StudyArgs {
                cases: cli::study::cases(&skullfix, &cases)?,
                seeds: cli::study::seeds(&seeds)?,
                skullfix,
                bevels: bevel,
                jobs,
                out,
                kerf,
                plan_args,
            };
            let command: Vec<String> = std::env::args().collect();
            let text = cli::study::run(&args, &command.join(" "))?;
            println!("{text}");
            Ok(())
        })(),
        Command::Gap { truth, cut, json } => cli::gap::run(&truth, &cut, json),
        Command::Cart {
            bind,
            duration_s,
            faults,
            faults_from_stdin,
        } => seconds(duration_s).and_then(|d| cli::cart::run(bind, faults, faults_from_stdin, d)),
        Command::Robot {
            bind,
            client,
            fri,
            period_ms,
            receive_multiplier,
            tool_tip_mm,
            tool_axis,
            duration_s,
            log,
            loss_out,
            loss_in,
            latency_ms,
            duplicate,
            silent_after_ms,
            safety_stop_at_ms,
            safety_stop_level,
            drives_off_at_ms,
            mode_change_at_ms,
            until_stdin_closes,
            realtime_priority,
            seed,
        } => (|| {
            let version = cli::robot::version(&fri)?;
            let tool = cli::robot::tool(tool_tip_mm.as_deref(), tool_axis.as_deref())?;
            let level = cli::robot::stop_level(safety_stop_level)?;
            let duration = seconds(duration_s)?;
            let faults = Faults {
                seed,
                loss_to_client: loss_out,
                loss_from_client: loss_in,
                latency_ms,
                duplicate,
                silent_after_ms,
                safety_stop_at_ms: safety_stop_at_ms.map(|t| (t, level)),
                drives_off_at_ms,
                mode_change_at_ms,
                start_motion_at_ms: None,
            };
            let rows = cli::robot::run(
                bind,
                client,
                version,
                period_ms,
                receive_multiplier,
                tool,
                faults,
                duration,
                until_stdin_closes,
                realtime_priority,
            )?;
            if let Some(path) = log {
                cli::robot::write_log(&path, &rows)
                    .map_err(|e| format!("{}: {e}", path.display()))?;
                println!("wrote {} periods to {}", rows.len(), path.display());
            }
            Ok(())
        })(),
    };
    match outcome {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("kerf-sim: {e}");
            ExitCode::from(1)
        }
    }
}
