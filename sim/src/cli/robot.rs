//! `kerf-sim robot`: the Sunrise controller on UDP, with faults, logging the TCP each period.

use std::io::BufRead;
use std::io::Write;
use std::net::{SocketAddr, UdpSocket};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use kerf_appliance::core::limits::{Limits, mount};
use kerf_protocol::fri::{FriVersion, SafetyState};
use kerf_sim::robot::controller::ControllerParams;
use kerf_sim::robot::udp::{Faults, LogRow, run as serve};
use nalgebra::Isometry3;

/// The FRI version named on the command line (`1.15` or `2.7`).
pub fn version(name: &str) -> Result<FriVersion, String> {
    match name {
        "1.15" | "1" => Ok(FriVersion::V1),
        "2.7" | "2" => Ok(FriVersion::V2),
        other => Err(format!("unknown FRI version {other:?}; 1.15 or 2.7")),
    }
}

/// The safety stop level named on the command line (0, 1 or 2).
pub fn stop_level(level: u8) -> Result<SafetyState, String> {
    match level {
        0 => Ok(SafetyState::SafetyStopLevel0),
        1 => Ok(SafetyState::SafetyStopLevel1),
        2 => Ok(SafetyState::SafetyStopLevel2),
        other => Err(format!("safety stop level {other}: 0, 1 or 2")),
    }
}

/// Writes the log as CSV: time, session, quality, safety, seven joints (rad), TCP position (mm)
/// and the TCP's z axis (out of the tool).
pub fn write_log(path: &Path, log: &[LogRow]) -> std::io::Result<()> {
    let mut out = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(
        out,
        "time_ms,session,quality,safety,q1,q2,q3,q4,q5,q6,q7,x_mm,y_mm,z_mm,zx,zy,zz"
    )?;
    for r in log {
        let z = r.tcp.rotation * nalgebra::Vector3::z();
        let t = r.tcp.translation.vector;
        let q: Vec<String> = r.measured.iter().map(|v| format!("{v:.9}")).collect();
        writeln!(
            out,
            "{},{:?},{:?},{:?},{},{:.6},{:.6},{:.6},{:.9},{:.9},{:.9}",
            r.time_ms,
            r.session,
            r.quality,
            r.safety,
            q.join(","),
            t.x,
            t.y,
            t.z,
            z.x,
            z.y,
            z.z
        )?;
    }
    out.flush()
}

/// What a line on standard input may name: a fault from then on, or the operator starting a new
/// FRI motion.
pub const STDIN_FAULTS: &str = "silent, safety-stop, drives-off, loss P (each way, 0 to 1), latency MS, start (a new FRI motion after an abort)";

/// Starts the fault `line` names (see [`STDIN_FAULTS`]) at `now_ms`.
pub fn trigger(faults: &mut Faults, line: &str, now_ms: u64) -> Result<(), String> {
    let mut words = line.split_whitespace();
    let (name, value) = (words.next().unwrap_or(""), words.next());
    let number = |what: &str| {
        value
            .and_then(|v| v.parse::<f64>().ok())
            .filter(|v| v.is_finite() && *v >= 0.0)
            .ok_or_else(|| format!("{name} takes {what}, not {value:?}"))
    };
    match name {
        "silent" => faults.silent_after_ms = Some(now_ms),
        "safety-stop" => faults.safety_stop_at_ms = Some((now_ms, SafetyState::SafetyStopLevel1)),
        "drives-off" => faults.drives_off_at_ms = Some(now_ms),
        "loss" => {
            let p = number("a probability")?;
            if p > 1.0 {
                return Err(format!("loss {p}: a probability is at most 1"));
            }
            faults.loss_to_client = p;
            faults.loss_from_client = p;
        }
        "latency" => faults.latency_ms = number("milliseconds")? as u64,
        "start" => faults.start_motion_at_ms = Some(now_ms),
        other => return Err(format!("unknown fault {other:?}; {STDIN_FAULTS}")),
    }
    Ok(())
}

/// The mounted tool (flange -> TCP) from `--tool-tip-mm` and `--tool-axis`, the reference cell's
/// without them.
pub fn tool(tip_mm: Option<&[f64]>, axis: Option<&[f64]>) -> Result<Isometry3<f64>, String> {
    match (tip_mm, axis) {
        (Some(&[x, y, z]), Some(&[a, b, c])) => mount([x, y, z], [a, b, c])
            .filter(|_| [x, y, z].iter().all(|v| v.is_finite()))
            .ok_or_else(|| String::from("--tool-tip-mm must be finite and --tool-axis not zero")),
        (None, None) => Ok(Limits::default().flange_to_tcp),
        _ => Err(String::from(
            "--tool-tip-mm and --tool-axis go together, three numbers each",
        )),
    }
}

/// Serves until `duration` passes (or, with `until_stdin_closes`, standard input closes, each
/// line read before starting the fault it names, see [`STDIN_FAULTS`]), at
/// SCHED_FIFO `realtime_priority` if given and granted; returns the log.
#[allow(clippy::too_many_arguments)]
pub fn run(
    bind: SocketAddr,
    client: SocketAddr,
    version: FriVersion,
    period_ms: u32,
    receive_multiplier: u32,
    flange_to_tcp: Isometry3<f64>,
    faults: Faults,
    duration: Duration,
    until_stdin_closes: bool,
    realtime_priority: Option<u8>,
) -> Result<Vec<LogRow>, String> {
    let stop = Arc::new(AtomicBool::new(false));
    let faults = Arc::new(Mutex::new(faults));
    if until_stdin_closes {
        let (stop, faults) = (Arc::clone(&stop), Arc::clone(&faults));
        let start = std::time::Instant::now();
        std::thread::spawn(move || {
            for line in std::io::stdin().lock().lines().map_while(Result::ok) {
                let now = start.elapsed().as_millis() as u64;
                if let Ok(mut f) = faults.lock()
                    && let Err(e) = trigger(&mut f, &line, now)
                {
                    eprintln!("kerf-sim robot: {e}");
                }
            }
            stop.store(true, Ordering::Relaxed);
        });
    }
    let socket = UdpSocket::bind(bind).map_err(|e| format!("bind {bind}: {e}"))?;
    let params = ControllerParams {
        version,
        send_period_ms: period_ms,
        receive_multiplier,
        ..Default::default()
    };
    if let Some(priority) = realtime_priority {
        run_at_fifo_priority(priority);
    }
    serve(
        params,
        &socket,
        client,
        &faults,
        flange_to_tcp,
        &stop,
        Some(duration),
    )
    .map_err(|e| format!("FRI socket: {e}"))
}

/// Locks the process's memory and puts the calling thread under SCHED_FIFO at `priority` (as
/// the appliance does, `kerf_appliance::realtime`), or says on standard error why not.
fn run_at_fifo_priority(priority: u8) {
    use nix::sys::mman::{MlockAllFlags, mlockall};
    use thread_priority::{
        RealtimeThreadSchedulePolicy, ThreadPriority, ThreadPriorityValue, ThreadSchedulePolicy,
    };
    let granted = mlockall(MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE)
        .map_err(|e| format!("memory not locked: {e}"))
        .and_then(|()| ThreadPriorityValue::try_from(priority))
        .and_then(|value| {
            thread_priority::set_thread_priority_and_policy(
                thread_priority::thread_native_id(),
                ThreadPriority::Crossplatform(value),
                ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
            )
            .map_err(|e| format!("SCHED_FIFO priority {priority} not granted: {e:?}"))
        });
    if let Err(e) = granted {
        eprintln!("kerf-sim robot: {e}; running without real-time guarantees");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stdin_faults_set_loss_each_way_and_latency_and_refuse_what_they_cannot_read() {
        let mut f = Faults::default();
        trigger(&mut f, "loss 0.1", 5).unwrap_or_else(|e| panic!("{e}"));
        trigger(&mut f, " latency 15 ", 6).unwrap_or_else(|e| panic!("{e}"));
        trigger(&mut f, "silent", 7).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(
            (f.loss_to_client, f.loss_from_client, f.latency_ms),
            (0.1, 0.1, 15)
        );
        assert_eq!(f.silent_after_ms, Some(7));
        for bad in ["loss", "loss 1.5", "loss -0.1", "latency x", "lost 0.1"] {
            assert!(trigger(&mut f, bad, 8).is_err(), "{bad:?} was taken");
        }
    }
}
