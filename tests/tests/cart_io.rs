//! The appliance core with its Modbus TCP cart driver against the simulated cart (remote I/O and
//! spindle VFD, `kerf_sim::cart`), in real time on loopback: the spindle ramps through the VFD
//! before the motion starts, an e-stop on the cart stops everything, a silent coupler latches, and
//! a drive whose master falls silent stops on its communication timeout.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use kerf_appliance::cart_io::CartIo;
use kerf_appliance::core::interface::Inputs;
use kerf_appliance::core::limits::Limits;
use kerf_appliance::core::machine::Machine;
use kerf_appliance::core::store::Store;
use kerf_protocol::link::codes::FaultCode;
use kerf_protocol::link::message::{ApplianceState as S, HostMessage};
use kerf_sim::cart::{Cart, serve};
use kerf_tests::core_plan::stream_plan;

/// Serves a healthy cart on a loopback port in its own thread; the cart and its address.
fn cart() -> (Arc<Mutex<Cart>>, std::net::SocketAddr) {
    let cart = Arc::new(Mutex::new(Cart::default()));
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let address = listener.local_addr().unwrap();
    listener.set_nonblocking(true).unwrap();
    let shared = cart.clone();
    std::thread::spawn(move || {
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        runtime.block_on(async move {
            let listener = tokio::net::TcpListener::from_std(listener).unwrap();
            let _ = serve(listener, shared).await;
        });
    });
    (cart, address)
}

/// Runs the core against the cart, an ideal robot and a live host for up to `max`, cutting a
/// 5 mm circle; `inject` may change the cart once the cut is under way. Returns the machine and
/// the time from the injection to the state `until` (if reached).
fn cut(
    inject: impl Fn(&mut Cart),
    until: S,
    max: Duration,
) -> (Machine<Box<Store>>, Option<Duration>, Arc<Mutex<Cart>>) {
    let (cart, address) = cart();
    let mut io = CartIo::connect(address, Duration::from_millis(20)).unwrap();
    let mut m = Machine::new(Limits::default(), Box::new(Store::new()));
    let mut inputs = Inputs::healthy(0, Limits::default().ready);
    let mut out = m.poll(0, &inputs);
    let points = kerf_sim::plans::circle(5.0, 0.0, None);
    let parameters = kerf_sim::plans::parameters(4.0);
    let t0 = Instant::now();
    let (mut injected, mut reacted) = (None, None);
    let mut next_robot_ms = 0;
    // A few cycles more after the reaction, so the outputs reach the cart.
    let mut linger = 5;
    while t0.elapsed() < max && linger > 0 {
        if reacted.is_some() {
            linger -= 1;
        }
        let now = t0.elapsed().as_millis() as u64;
        if let Ok(i) = io.exchange(&out, now) {
            inputs.io = i;
        }
        // The robot: a new monitoring message every 5 ms (its send period), nothing between.
        let mut cycle = inputs;
        cycle.robot = None;
        if now >= next_robot_ms {
            next_robot_ms += 5;
            if let Some(r) = inputs.robot.as_mut() {
                r.received_ms = now;
                r.sequence += 1;
                if let Some(q) = out.joints {
                    r.measured = q;
                }
            }
            cycle.robot = inputs.robot;
        }
        out = m.poll(now, &cycle);
        if now % 100 < 6 {
            m.host_alive(now);
        }
        match m.state() {
            S::Fault if m.fault() == Some(FaultCode::PowerOn) && now > 50 => {
                m.handle(&HostMessage::Reset, now).unwrap();
                stream_plan(&mut m, 1, &parameters, &points, now);
            }
            // Validated a slice per cycle: arm and start once loaded.
            S::Loaded => {
                m.handle(&HostMessage::Arm { plan_id: 1 }, now).unwrap();
                m.handle(&HostMessage::Start { plan_id: 1 }, now).unwrap();
            }
            S::Cutting if injected.is_none() && now > 1_500 => {
                inject(&mut cart.lock().unwrap());
                injected = Some(Instant::now());
            }
            s if s == until && reacted.is_none() && (injected.is_some() || until == S::Done) => {
                reacted = Some(injected.map_or(Duration::ZERO, |t| t.elapsed()));
            }
            _ => {}
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    (m, reacted, cart)
}

#[test]
fn the_spindle_ramps_through_the_vfd_and_the_cut_completes() {
    let (m, reacted, cart) = cut(|_| {}, S::Done, Duration::from_secs(30));
    assert_eq!(m.state(), S::Done, "fault {:?}", m.fault());
    assert!(reacted.is_some());
    let c = cart.lock().unwrap();
    assert!(!c.run, "the spindle run coil is off after the cut");
}

#[test]
fn an_estop_on_the_cart_stops_the_cut_and_the_drive() {
    let (m, reacted, cart) = cut(|c| c.inputs[0] = false, S::EStop, Duration::from_secs(30));
    assert_eq!(m.fault(), Some(FaultCode::EStop));
    let dt = reacted.expect("reached EStop");
    println!("e-stop seen {} ms after the contact opened", dt.as_millis());
    assert!(dt < Duration::from_millis(100), "{dt:?}");
    assert!(
        !cart.lock().unwrap().run,
        "the drive's run coil was switched off"
    );
}

#[test]
fn a_silent_io_coupler_latches_io_link_lost() {
    let (m, reacted, _) = cut(|c| c.online = false, S::Fault, Duration::from_secs(30));
    assert_eq!(m.fault(), Some(FaultCode::IoLinkLost));
    let dt = reacted.expect("latched");
    println!("I/O link loss latched after {} ms", dt.as_millis());
    assert!(dt < Duration::from_millis(300), "{dt:?}");
}

/// What a master cutting at 10,000 rpm writes.
fn spinning() -> kerf_appliance::core::interface::Outputs {
    kerf_appliance::core::interface::Outputs {
        spindle_enable: true,
        spindle_rpm: 10_000,
        joints: None,
        answer: false,
        state: S::Cutting,
    }
}

/// `kerf-sim cart` as a process: it serves the I/O on the address it is given and injects its
/// faults at their times (here the e-stop and a drive fault at 3 s).
#[test]
fn a_drive_whose_master_falls_silent_stops_at_its_communication_timeout() {
    let (cart, address) = cart();
    let mut io = CartIo::connect(address, Duration::from_millis(200)).unwrap();
    let spinning = spinning();
    // A master exchanging every 10 ms: the spindle comes to speed.
    let t0 = Instant::now();
    let mut read = io.exchange(&spinning, 0).unwrap();
    while t0.elapsed() < Duration::from_secs(1) {
        std::thread::sleep(Duration::from_millis(10));
        read = io.exchange(&spinning, 0).unwrap();
    }
    assert!(read.spindle_rpm > 9_500, "{read:?}");
    // The master dies (a kill -9): nothing reaches the drive for 1.5 s (the drive's own clock,
    // moved on by 1.5 s: no request can come in between, the master is the test).
    let mut c = cart.lock().unwrap();
    c.advance(Instant::now() + Duration::from_millis(1_500));
    let (timeout_ms, rpm) = (c.comm_timeout_s * 1000.0, c.speed_rpm);
    println!("{} ms silent: run {}, {rpm:.0} rpm", 1_500, c.run);
    assert!(
        !c.run,
        "the drive dropped its run command after {timeout_ms} ms without a request"
    );
    assert!(rpm < 100.0, "the spindle coasted down: {rpm:.0} rpm");
}

#[test]
fn the_cart_command_serves_the_io_and_injects_its_faults_on_time() {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    // Built (if need be) before the clock starts.
    let sim = kerf_tests::binary("kerf-sim");
    let started = Instant::now();
    let mut child = std::process::Command::new(sim)
        .args(["cart", "--bind", &format!("127.0.0.1:{port}")])
        .args([
            "--duration-s",
            "6",
            "--estop-at-ms",
            "1500",
            "--drive-fault-at-ms",
            "1500",
        ])
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let address = format!("127.0.0.1:{port}").parse().unwrap();
    let mut io = loop {
        match CartIo::connect(address, Duration::from_millis(200)) {
            Ok(io) => break io,
            Err(_) if started.elapsed() < Duration::from_secs(5) => {
                std::thread::sleep(Duration::from_millis(20));
            }
            Err(e) => panic!("kerf-sim cart did not serve on {address}: {e}"),
        }
    };
    let idle = kerf_appliance::core::interface::Outputs {
        spindle_enable: false,
        spindle_rpm: 0,
        joints: None,
        answer: false,
        state: S::Idle,
    };
    let before = io.exchange(&idle, 0).unwrap();
    assert!(
        started.elapsed() < Duration::from_millis(2800),
        "the cart took too long to start for this test"
    );
    assert!(before.estop_closed && before.spindle_drive_ok, "{before:?}");
    // Exchanged every 20 ms until the faults show (by 3.2 s after the start, at the latest).
    let after = loop {
        let read = io.exchange(&idle, 0).unwrap();
        if !read.estop_closed || started.elapsed() > Duration::from_millis(3200) {
            break read;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let at = started.elapsed();
    assert!(
        at >= Duration::from_millis(1500),
        "the e-stop opened {at:?} after the start, before its time (1.5 s)"
    );
    assert!(!after.estop_closed && !after.spindle_drive_ok, "{after:?}");
    assert!(after.guard_closed && after.clamped && after.tool_present);
    child.kill().ok();
    child.wait().ok();
}

/// The cart's thread stops the spindle by itself when the loop stops publishing its outputs (a
/// stuck loop would otherwise leave the last command on the drive).
#[test]
fn a_loop_that_stops_publishing_gets_the_spindle_written_off_by_the_cart_thread() {
    use kerf_appliance::cart_io::CartLink;
    let (cart, address) = cart();
    let spinning = spinning();
    let link =
        CartLink::spawn(address, Duration::from_millis(10), Instant::now(), spinning).unwrap();
    // Published every cycle for a second: the spindle comes to speed.
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(1) {
        link.exchange(&spinning);
        std::thread::sleep(Duration::from_millis(10));
    }
    let speed = |cart: &Arc<Mutex<Cart>>| cart.lock().unwrap().speed_rpm;
    assert!(speed(&cart) > 9_000.0, "at speed: {}", speed(&cart));
    // The loop stops publishing: within ten exchanges (100 ms) plus the coast the drive stops.
    let t1 = Instant::now();
    while speed(&cart) > 100.0 && t1.elapsed() < Duration::from_secs(3) {
        std::thread::sleep(Duration::from_millis(20));
        cart.lock().unwrap().advance(Instant::now());
    }
    assert!(
        speed(&cart) <= 100.0,
        "still turning at {} rpm after {:?}",
        speed(&cart),
        t1.elapsed()
    );
    assert!(!cart.lock().unwrap().run, "the run coil written off");
}
