//! The appliance core drives the simulated robot over real FRI datagrams on loopback UDP: the
//! controller in its own thread and real time (`kerf_sim::robot::udp`), the appliance's FRI client
//! and core in this one, the cart's I/O healthy and a first-order spindle. The robot's own log
//! (its measured joints through its own kinematics) must show the planned cut, at the plan's
//! feed whatever the controller's send period and receive multiplier and whatever cycle the
//! appliance is configured for.

use std::net::UdpSocket;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use kerf_appliance::core::interface::Inputs;
use kerf_appliance::core::kinematics::{IkTolerance, TcpState};
use kerf_appliance::core::limits::Limits;
use kerf_appliance::core::machine::Machine;
use kerf_appliance::core::store::Store;
use kerf_appliance::fri_client::FriClient;
use kerf_protocol::fri::{FriVersion, SafetyState};
use kerf_protocol::link::codes::FaultCode;
use kerf_protocol::link::message::{ApplianceState, HostMessage, PlanParameters};
use kerf_protocol::link::toolpath::QuantizedPoint;
use kerf_sim::robot::controller::ControllerParams;
use kerf_sim::robot::udp::{Faults, LogRow, run};
use kerf_tests::core_plan::stream_plan;
use nalgebra::{Point3, Vector3};

const CENTRE: [f64; 3] = kerf_sim::plans::FIXTURE_MM;
/// The circle's radius, mm: at 8 mm/s its 20° tool axis turns at `8 / 10 sin 20°` rad/s (16°/s),
/// within the appliance's `max_turn_deg_s`, so the whole circle runs at the plan's feed.
const RADIUS: f64 = 10.0;

fn parameters() -> PlanParameters {
    kerf_sim::plans::parameters(8.0)
}

fn circle() -> Vec<QuantizedPoint> {
    kerf_sim::plans::circle(RADIUS, 0.0, None)
}

/// The cell's timing: the controller's send period and receive multiplier, and the cycle the
/// appliance is configured for.
#[derive(Debug, Clone, Copy)]
struct Timing {
    period_ms: u32,
    multiplier: u32,
    appliance_cycle_ms: u32,
}

const DEFAULT_TIMING: Timing = Timing {
    period_ms: 5,
    multiplier: 1,
    appliance_cycle_ms: 5,
};

/// Runs the robot simulator with `faults` and the appliance against it, both on FRI `version`,
/// until `until` holds for the machine or `max` passes; returns the machine and the robot's log.
fn session(
    version: FriVersion,
    faults: Faults,
    max: Duration,
    until: impl Fn(&Machine<Box<Store>>) -> bool,
) -> (Machine<Box<Store>>, Vec<LogRow>) {
    session_timed(version, DEFAULT_TIMING, faults, max, until)
}

/// [`session`] with the cell's `timing`.
fn session_timed(
    version: FriVersion,
    timing: Timing,
    faults: Faults,
    max: Duration,
    until: impl Fn(&Machine<Box<Store>>) -> bool,
) -> (Machine<Box<Store>>, Vec<LogRow>) {
    let limits = Limits {
        cycle_ms: timing.appliance_cycle_ms,
        robot_timeout_ms: 100,
        ..Limits::default()
    };
    let points = circle();
    // The robot starts 10 mm above the first point, the cutter along its axis.
    let first = points[0].dequantize();
    let above = TcpState {
        position: Point3::from(first.position_mm) + Vector3::from(first.axis) * 10.0,
        axis: Vector3::from(first.axis),
    };
    let start_joints = limits
        .arm()
        .inverse(
            &above,
            &limits.ready,
            &IkTolerance {
                max_iterations: 400,
                ..Default::default()
            },
        )
        .unwrap();
    let robot_socket = UdpSocket::bind("127.0.0.1:0").unwrap();
    let controller = robot_socket.local_addr().unwrap();
    let mut client = FriClient::bind("127.0.0.1:0".parse().unwrap(), version, controller).unwrap();
    let client_addr = client.local_addr().unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let robot = {
        let stop = stop.clone();
        let tcp = limits.flange_to_tcp;
        std::thread::spawn(move || {
            let params = ControllerParams {
                version,
                start_joints,
                send_period_ms: timing.period_ms,
                receive_multiplier: timing.multiplier,
                ..Default::default()
            };
            run(
                params,
                &robot_socket,
                client_addr,
                &std::sync::Mutex::new(faults),
                tcp,
                &stop,
                Some(Duration::from_secs(120)),
            )
            .unwrap()
        })
    };

    let mut m = Machine::new(limits, Box::new(Store::new()));
    let t0 = Instant::now();
    let mut inputs = Inputs::healthy(0, limits.ready);
    inputs.robot = None;
    let mut latest = None;
    let mut spindle_rpm = 0.0f64;
    let mut last_heartbeat = 0;
    let mut plan_sent = false;
    let mut started = false;
    while t0.elapsed() < max && !until(&m) {
        let received = client
            .receive(Duration::from_millis(u64::from(
                limits.cycle_ms.max(timing.period_ms) * 4,
            )))
            .unwrap();
        let now = t0.elapsed().as_millis() as u64;
        inputs.robot = received
            .as_ref()
            .and_then(|r| FriClient::robot_inputs(&r.message, now, false));
        if inputs.robot.is_some() {
            latest = inputs.robot;
        }
        inputs.io.received_ms = Some(now);
        inputs.io.spindle_rpm = spindle_rpm.round() as u32;
        let out = m.poll(now, &inputs);
        let target = if out.spindle_enable {
            f64::from(out.spindle_rpm)
        } else {
            0.0
        };
        spindle_rpm += (target - spindle_rpm) * (5.0 / 150.0);
        if let Some(r) = &received
            && out.answer
        {
            client.answer(r, out.joints).unwrap();
        }
        if now >= last_heartbeat + 100 {
            last_heartbeat = now;
            m.host_alive(now);
        }
        let commanding = latest.is_some_and(|r: kerf_appliance::core::interface::RobotInputs| {
            r.commanding() && r.quality_good
        });
        if let Some(verdict) = m.take_verdict() {
            assert!(verdict.rejection.is_none(), "{verdict:?}");
        }

        match m.state() {
            ApplianceState::Fault if m.fault() == Some(FaultCode::PowerOn) && commanding => {
                let _ = m.handle(&HostMessage::Reset, now);
            }
            ApplianceState::Idle if !plan_sent => {
                plan_sent = true;
                stream_plan(&mut m, 1, &parameters(), &points, now);
            }
            ApplianceState::Loaded if commanding && !started => {
                started = true;
                m.handle(&HostMessage::Arm { plan_id: 1 }, now).unwrap();
                m.handle(&HostMessage::Start { plan_id: 1 }, now).unwrap();
            }
            _ => {}
        }
    }
    stop.store(true, Ordering::Relaxed);
    (m, robot.join().unwrap())
}

#[test]
fn the_appliance_cuts_a_circle_through_the_simulated_robot_over_fri() {
    for version in [FriVersion::V1, FriVersion::V2] {
        let (m, log) = session(version, Faults::default(), Duration::from_secs(60), |m| {
            m.state() == ApplianceState::Done
        });
        assert_eq!(
            m.state(),
            ApplianceState::Done,
            "FRI {version:?}: fault {:?}",
            m.fault()
        );
        assert!(
            log.iter().all(|r| r.safety == SafetyState::NormalOperation),
            "FRI {version:?}: no safety stop"
        );
        // On the cut's plane the robot's own TCP lies on the circle, all the way round.
        let mut bins = [false; 36];
        let mut worst: f64 = 0.0;
        for row in log
            .iter()
            .filter(|r| (r.tcp.translation.z - CENTRE[2]).abs() < 0.01)
        {
            let d = Vector3::new(
                row.tcp.translation.x - CENTRE[0],
                row.tcp.translation.y - CENTRE[1],
                0.0,
            );
            worst = worst.max((d.norm() - RADIUS).abs());
            let a = d.y.atan2(d.x).to_degrees().rem_euclid(360.0);
            bins[(a / 10.0) as usize % 36] = true;
        }
        println!(
            "FRI {version:?}: robot TCP on the cutting plane: worst radial error {worst:.4} mm"
        );
        assert!(
            bins.iter().all(|b| *b),
            "FRI {version:?}: the cut went all the way round: {bins:?}"
        );
        assert!(
            worst < 0.01,
            "FRI {version:?}: TCP {worst} mm off the circle"
        );
    }
}

#[test]
fn the_appliance_latches_when_the_simulated_robot_goes_silent() {
    let faults = Faults {
        silent_after_ms: Some(1_500),
        ..Default::default()
    };
    let (m, _) = session(FriVersion::V2, faults, Duration::from_secs(10), |m| {
        m.fault() == Some(FaultCode::RobotLinkLost)
    });
    assert_eq!(m.fault(), Some(FaultCode::RobotLinkLost));
    assert!(matches!(m.state(), ApplianceState::Fault));
}

/// The TCP speed the robot's own log shows over the middle of the cut on the cutting plane, mm/s.
fn cutting_speed(log: &[LogRow]) -> f64 {
    let on_plane: Vec<&LogRow> = log
        .iter()
        .filter(|r| (r.tcp.translation.z - CENTRE[2]).abs() < 0.01)
        .collect();
    let n = on_plane.len();
    assert!(n > 100, "{n} periods on the cutting plane");
    let middle = &on_plane[n / 5..n - n / 5];
    let path: f64 = middle
        .windows(2)
        .map(|w| (w[1].tcp.translation.vector - w[0].tcp.translation.vector).norm())
        .sum();
    let seconds = (middle[middle.len() - 1].time_ms - middle[0].time_ms) as f64 / 1000.0;
    path / seconds
}

#[test]
fn saf_fri_1_the_robot_cuts_at_the_plans_feed_whatever_the_controllers_period_and_multiplier() {
    let feed = f64::from(parameters().feed_mm_s);
    for timing in [
        DEFAULT_TIMING,
        Timing {
            multiplier: 2,
            ..DEFAULT_TIMING
        },
        Timing {
            period_ms: 10,
            appliance_cycle_ms: 10,
            ..DEFAULT_TIMING
        },
        // The demo's appliance setting (10 ms) against a 5 ms controller.
        Timing {
            appliance_cycle_ms: 10,
            ..DEFAULT_TIMING
        },
    ] {
        let (m, log) = session_timed(
            FriVersion::V2,
            timing,
            Faults::default(),
            Duration::from_secs(60),
            |m| m.state() == ApplianceState::Done,
        );
        assert_eq!(
            m.state(),
            ApplianceState::Done,
            "{timing:?}: {:?}",
            m.fault()
        );
        let speed = cutting_speed(&log);
        println!("{timing:?}: the robot cut at {speed:.3} mm/s (plan {feed} mm/s)");
        assert!(
            (speed - feed).abs() <= 0.02 * feed,
            "{timing:?}: cut at {speed:.3} mm/s against the plan's {feed}"
        );
    }
}
