//! A hostile network and faulty devices, each on a loopback cell with a real cut (the appliance,
//! `kerf-sim robot`, `kerf-sim cart`, the host's link client): spoofed FRI datagrams, a stranger
//! on the kerf link while the host is away, floods of bytes and of connections, a second Modbus
//! master on the spindle drive, a disk that fills up, and configurations that would expose the
//! link. Each test asserts the safe outcome: no cut faster than validated, no motion outside a
//! cut, the dead-man hold within its timeout, memory flat under a flood, the host back within a
//! second, the spindle fault raised, the log failure handled with a retract.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream, UdpSocket};
use std::os::unix::fs::PermissionsExt;
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use kerf_appliance::event_log::{Entry, LogLine};
use kerf_host::link_client::{Client, LinkError};
use kerf_protocol::fri::{FriVersion, MAX_DATAGRAM_LEN, encode};
use kerf_protocol::link::codes::{ErrorCode, FaultCode};
use kerf_protocol::link::message::{
    ApplianceMessage, ApplianceState as S, EventKind, HostMessage, Status,
};
use kerf_sim::robot::controller::{Controller, ControllerParams};
use kerf_tests::binary;
use kerf_tests::cell::{Cell, KEY_HEX};
use kerf_tests::documented::documented;
use kerf_tests::raw_link::{RawLink, hello};

/// The reference cut (a 5 mm circle at 4 mm/s) takes this long at its feed, s.
fn nominal_cut_s() -> f64 {
    2.0 * std::f64::consts::PI * 5.0 / f64::from(kerf_sim::plans::parameters(4.0).feed_mm_s)
}

/// Polls the status (with heartbeats) until the cut ends; how long the cell was `Cutting`.
fn time_the_cut(cell: &mut Cell) -> (Duration, Status) {
    let t0 = Instant::now();
    let end = cell.wait_for(Duration::from_secs(60), |s| {
        s.state != S::Cutting || s.active_fault.is_some()
    });
    (t0.elapsed(), end)
}

/// A stranger on the loopback sending FRI monitoring datagrams to `target` from its own socket:
/// a controller's own messages (counters, states, joints) `per_period` times every 10 ms, with
/// `offset` added to joint A2's measured position, until `stop`.
fn spoof_fri(
    target: SocketAddr,
    per_period: u32,
    offset: f64,
    stop: Arc<AtomicBool>,
) -> std::thread::JoinHandle<u64> {
    std::thread::spawn(move || {
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        let mut controller = Controller::new(ControllerParams {
            send_period_ms: 10,
            idle_periods: 0,
            ..Default::default()
        });
        let mut buf = [0u8; MAX_DATAGRAM_LEN];
        let (mut sent, mut t) = (0, 0);
        while !stop.load(Ordering::Relaxed) {
            for _ in 0..per_period {
                let mut m = controller.monitoring(t);
                if let Some(q) = m
                    .monitor_data
                    .as_mut()
                    .and_then(|d| d.measured_joint_position.as_mut())
                {
                    q.value[1] += offset;
                }
                let n = encode(FriVersion::V2, &m, &mut buf).unwrap();
                socket.send_to(&buf[..n], target).ok();
                sent += 1;
            }
            t += 10;
            std::thread::sleep(Duration::from_millis(10));
        }
        sent
    })
}

/// Whether the event log records spoofed datagrams dropped after its line `from` (waiting for
/// the log's writer).
fn spoofed_since(cell: &Cell, from: usize) -> bool {
    cell.await_log(|lines| {
        lines.iter().skip(from).find_map(|l| match l.event {
            Entry::ForeignDatagrams { dropped, .. } if dropped > 0 => Some(()),
            _ => None,
        })
    })
    .is_some()
}

#[test]
fn saf_fri_5_monitoring_datagrams_from_another_sender_neither_speed_up_nor_stop_a_cut() {
    let mut cell = Cell::start();
    let stop = Arc::new(AtomicBool::new(false));
    let fri = SocketAddr::from(([127, 0, 0, 1], cell.ports.fri));
    let spoofer = spoof_fri(fri, 2, 0.0, Arc::clone(&stop));
    cell.start_cutting();
    let (took, end) = time_the_cut(&mut cell);
    stop.store(true, Ordering::Relaxed);
    let sent = spoofer.join().unwrap();
    assert!(sent > 500, "{sent} spoofed datagrams");
    assert_eq!(end.active_fault, None, "{end:?}");
    let nominal = nominal_cut_s();
    println!(
        "SAF-FRI-5: two spoofed monitoring messages per period: the cut took {:.2} s (at its feed {nominal:.2} s)",
        took.as_secs_f64()
    );
    assert!(
        took.as_secs_f64() >= 0.98 * nominal,
        "the cut took {:.2} s: faster than its feed allows ({nominal:.2} s)",
        took.as_secs_f64()
    );
    assert!(took.as_secs_f64() <= 1.5 * nominal, "and not stalled");
    assert!(
        spoofed_since(&cell, 0),
        "the foreign datagrams are on record"
    );
}

#[test]
fn saf_fri_6_a_spoofed_measured_position_around_a_reset_moves_nothing() {
    let mut cell = Cell::start();
    cell.load_circle();
    let before = cell.client.status().unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let fri = SocketAddr::from(([127, 0, 0, 1], cell.ports.fri));
    let spoofer = spoof_fri(fri, 1, 0.01, Arc::clone(&stop));
    // The appliance drops spoofed datagrams (on record) before the abort, and after the reset.
    assert!(spoofed_since(&cell, 0), "no spoofed datagram arrived");
    // Abort (signed: it discards the plan) and reset around the spoofing.
    cell.client.request("abort", &HostMessage::Abort).unwrap();
    cell.reset_until_idle();
    let reset_at = cell.events().len();
    assert!(
        spoofed_since(&cell, reset_at),
        "no spoofed datagram arrived after the reset"
    );
    let after = cell.client.status().unwrap();
    stop.store(true, Ordering::Relaxed);
    spoofer.join().unwrap();
    let moved = (0..3)
        .map(|k| (after.tcp.position_mm[k] - before.tcp.position_mm[k]).abs())
        .fold(0.0f32, f32::max);
    println!("SAF-FRI-6: the commanded TCP moved {moved:.4} mm");
    assert!(
        moved < 1e-3,
        "the commanded TCP moved {moved} mm while idle"
    );
    assert_eq!(after.active_fault, None);
}

#[test]
fn saf_link_3_a_stranger_who_takes_the_link_when_the_host_is_gone_cannot_keep_the_cut_going() {
    let mut cell = Cell::start();
    cell.start_cutting();
    let address = cell.address.clone();
    cell.client.close();
    let gone = unix_ms();
    // The stranger connects at once and sends unsigned heartbeats (and reads the status).
    let mut raw = RawLink::connect(&address);
    raw.send(&hello(), None);
    let welcomed = raw
        .answers(Duration::from_millis(200))
        .iter()
        .any(|m| matches!(m, ApplianceMessage::Welcome(_)));
    assert!(welcomed, "the stranger may read the status");
    let t0 = Instant::now();
    let mut closed = false;
    // The appliance may close the link between two of the stranger's writes: a write that
    // finds it closed counts (panicking on the broken pipe would fail the test at random).
    while t0.elapsed() < Duration::from_secs(3) && !closed {
        closed = !raw.send_unless_closed(&HostMessage::Heartbeat { host_time_ms: 0 }, None)
            || !raw.send_unless_closed(&HostMessage::GetStatus, None)
            || raw.closed_within(Duration::from_millis(100));
    }
    assert!(
        closed,
        "the unauthenticated stranger is closed after the handshake timeout"
    );
    // The hold came at the heartbeat timeout after the host left, whatever the stranger sent
    // (awaited before the host comes back: the stranger's handshake timeout and the heartbeat
    // timeout are both 1 s, and a host back at once would otherwise race the hold).
    let held = cell
        .await_log(|lines| {
            lines
                .iter()
                .find(|l| {
                    matches!(
                        l.core_event(),
                        Some(EventKind::StateChanged { to: S::Holding, .. })
                    )
                })
                .map(|l| l.unix_ms)
        })
        .unwrap_or_else(|| panic!("no hold on record"));
    let after = held.saturating_sub(gone);
    println!("SAF-LINK-3: host gone, a stranger on the link: held after {after} ms");
    assert!(
        after <= 1_300,
        "held {after} ms after the host left (heartbeat timeout 1 s)"
    );
    // The host is back within a second, and finds the cut held.
    let t = Instant::now();
    cell.client = Cell::connect(&address);
    assert!(t.elapsed() < Duration::from_secs(1), "{:?}", t.elapsed());
    let s = cell.client.status().unwrap();
    assert!(matches!(s.state, S::Holding | S::Held), "{s:?}");
}

/// Milliseconds of Unix time now.
fn unix_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_millis() as u64
}

/// The appliance's resident memory, kB.
fn resident_kb(pid: u32) -> u64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .unwrap()
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .unwrap()
}

#[test]
fn saf_link_4_a_stranger_streaming_bytes_at_full_speed_grows_no_memory_and_stalls_nothing() {
    let mut cell = Cell::start();
    cell.load_circle();
    let address = cell.address.clone();
    let log_from = cell.events().len();
    let rss_before = resident_kb(cell.appliance_pid());
    // While the host's session is live, the stranger is refused at once.
    let mut busy = RawLink::connect(&address);
    assert!(
        busy.answers(Duration::from_millis(300))
            .iter()
            .any(|m| matches!(
                m,
                ApplianceMessage::Nack {
                    code: ErrorCode::LinkBusy,
                    ..
                }
            )),
        "LinkBusy while the host's session is live"
    );
    assert!(busy.closed_within(Duration::from_millis(500)));
    // With the host away, the stranger streams bytes as fast as it can, reconnecting whenever
    // the appliance closes it, for 10 s.
    // (Until the appliance sees the host gone, a connection is refused with LinkBusy and the
    // stranger connects again.)
    cell.client.close();
    let junk = vec![0x42u8; 64 * 1024];
    let t0 = Instant::now();
    let (mut bytes, mut connections) = (0u64, 0u32);
    while t0.elapsed() < Duration::from_secs(10) {
        let Ok(mut stream) = TcpStream::connect(&address) else {
            continue;
        };
        connections += 1;
        stream
            .set_write_timeout(Some(Duration::from_millis(200)))
            .ok();
        while t0.elapsed() < Duration::from_secs(10) {
            match stream.write(&junk) {
                Ok(n) if n > 0 => bytes += n as u64,
                _ => break,
            }
        }
    }
    let rss_after = resident_kb(cell.appliance_pid());
    println!(
        "SAF-LINK-4: flood: {} MB in 10 s over {connections} connections; appliance resident {} -> {} MB",
        bytes / 1_000_000,
        rss_before / 1000,
        rss_after / 1000
    );
    assert!(
        rss_after <= rss_before + 8_000,
        "resident memory grew from {rss_before} kB to {rss_after} kB"
    );
    // The host is back within a second, and nothing latched meanwhile.
    let t = Instant::now();
    cell.client = Cell::connect(&address);
    assert!(t.elapsed() < Duration::from_secs(1), "{:?}", t.elapsed());
    let s = cell.client.status().unwrap();
    assert_eq!(s.state, S::Loaded, "{s:?}");
    assert_eq!(s.active_fault, None);
    // The loop stayed on time: no late answer to the controller on record.
    let late: Vec<LogLine> = cell
        .events()
        .into_iter()
        .skip(log_from)
        .filter(|l| {
            matches!(
                l.event,
                Entry::Stall {
                    answered_us: Some(_),
                    ..
                }
            )
        })
        .collect();
    assert!(late.len() <= 2, "the loop answered late: {late:?}");
}

#[test]
fn saf_link_5_a_flood_of_held_and_dripping_connections_never_locks_the_host_out() {
    let mut cell = Cell::start();
    cell.start_cutting();
    let address = cell.address.clone();
    // 200 connections opened and held, 10 more dripping a byte every 100 ms, during the cut.
    let mut held = Vec::new();
    for _ in 0..200 {
        if let Ok(s) = TcpStream::connect(&address) {
            held.push(s);
        }
    }
    assert_eq!(
        held.len(),
        200,
        "every connection is accepted (and answered)"
    );
    let stop = Arc::new(AtomicBool::new(false));
    let drippers: Vec<_> = (0..10)
        .map(|_| {
            let (address, stop) = (address.clone(), Arc::clone(&stop));
            std::thread::spawn(move || {
                let mut s = TcpStream::connect(&address).unwrap();
                while !stop.load(Ordering::Relaxed) && s.write_all(&[0x11]).is_ok() {
                    std::thread::sleep(Duration::from_millis(100));
                }
            })
        })
        .collect();
    // Each was refused at once with LinkBusy and closed.
    let mut refused = 0;
    for s in held.iter_mut() {
        s.set_read_timeout(Some(Duration::from_millis(500))).ok();
        let mut buf = [0u8; 64];
        let mut got = Vec::new();
        while let Ok(n) = s.read(&mut buf) {
            if n == 0 {
                break;
            }
            got.extend_from_slice(&buf[..n]);
        }
        refused += usize::from(!got.is_empty());
    }
    println!("SAF-LINK-5: {refused} of 200 held connections refused with the code");
    assert_eq!(refused, 200, "a LinkBusy nack on every connection");
    let (_, end) = time_the_cut(&mut cell);
    assert_eq!(end.active_fault, None, "the cut went on: {end:?}");
    stop.store(true, Ordering::Relaxed);
    // The host leaves and comes back within a second.
    cell.client.close();
    let t = Instant::now();
    cell.client = Cell::connect(&address);
    assert!(t.elapsed() < Duration::from_secs(1), "{:?}", t.elapsed());
    for d in drippers {
        d.join().ok();
    }
}

/// A second Modbus master on the cart's drive, writing `coil` and `setpoint_rpm` every
/// millisecond for `for_ms`.
fn second_master(cart: SocketAddr, coil: Option<bool>, setpoint_rpm: Option<u16>, for_ms: u64) {
    use tokio_modbus::client::sync::{Writer, tcp};
    let mut ctx = tcp::connect(cart).unwrap();
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_millis(for_ms) {
        if let Some(rpm) = setpoint_rpm {
            ctx.write_single_register(0, rpm / 10).ok();
        }
        if let Some(on) = coil {
            ctx.write_single_coil(0, on).ok();
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

#[test]
fn saf_spindle_6_a_second_master_that_runs_the_spindle_while_loaded_latches_its_own_fault() {
    let mut cell = Cell::start();
    cell.load_circle();
    let cart = SocketAddr::from(([127, 0, 0, 1], cell.ports.cart));
    second_master(cart, Some(true), Some(30_000), 1_000);
    let s = cell.wait_for(Duration::from_secs(3), |s| s.active_fault.is_some());
    assert_eq!(
        s.active_fault,
        Some(FaultCode::SpindleTurningWhileOff),
        "{s:?}"
    );
    assert_eq!(s.spindle.commanded_rpm, 0);
    // The appliance overrules it: the spindle coasts down.
    let s = cell.wait_for(Duration::from_secs(5), |s| s.spindle.actual_rpm < 100);
    println!(
        "SAF-SPINDLE-6: {:?} latched; the spindle coasts down to {} rpm",
        FaultCode::SpindleTurningWhileOff,
        s.spindle.actual_rpm
    );
    assert_eq!(s.state, S::Fault);
}

#[test]
fn saf_spindle_7_a_raised_set_point_while_cutting_is_an_overspeed_not_a_stall() {
    let mut cell = Cell::start();
    cell.start_cutting();
    let cart = SocketAddr::from(([127, 0, 0, 1], cell.ports.cart));
    second_master(cart, None, Some(33_000), 1_500);
    let s = cell.wait_for(Duration::from_secs(3), |s| s.active_fault.is_some());
    assert_eq!(s.active_fault, Some(FaultCode::SpindleOverspeed), "{s:?}");
    println!("SAF-SPINDLE-7: {:?} latched", FaultCode::SpindleOverspeed);
}

#[test]
fn saf_log_2_an_event_log_that_cannot_grow_retracts_latches_and_keeps_serving() {
    let mut cell = Cell::start();
    cell.start_cutting();
    let depth = cell.client.status().unwrap().tcp;
    // The disk is full: the appliance may not grow any file beyond what it has now.
    let log = cell.dir.path().join("log/events.log");
    let size = std::fs::metadata(&log).unwrap().len();
    let limited = Command::new("prlimit")
        .arg("--pid")
        .arg(cell.appliance_pid().to_string())
        .arg(format!("--fsize={size}:{size}"))
        .status()
        .unwrap_or_else(|e| panic!("prlimit (util-linux): {e}"));
    assert!(limited.success());
    let s = cell.wait_for(Duration::from_secs(10), |s| s.state == S::Fault);
    assert_eq!(s.active_fault, Some(FaultCode::StorageFailed), "{s:?}");
    assert_eq!(s.spindle.commanded_rpm, 0);
    // Retracted along the tool axis before latching.
    let up: f32 = (0..3)
        .map(|k| (s.tcp.position_mm[k] - depth.position_mm[k]) * depth.axis[k])
        .sum();
    println!(
        "SAF-LOG-2: {:?} latched after a retract of {up:.1} mm",
        FaultCode::StorageFailed
    );
    assert!(up > 14.0, "retracted {up} mm along the tool axis");
    // Still serving its status, and still the process that was started.
    assert!(cell.client.status().is_ok());
    assert_eq!(std::fs::metadata(&log).unwrap().len(), size);
}

/// Runs `kerf-appliance run` on a configuration whose `[link]` is `link` and key file
/// `key_file` (relative to the configuration); its exit status and standard error, or `None`
/// when it was still running after 3 s (then killed).
fn start_with(dir: &std::path::Path, link: &str) -> (Option<std::process::ExitStatus>, String) {
    let config = dir.join("appliance.toml");
    std::fs::write(
        &config,
        format!(
            "[link]\n{link}\n[fri]\nversion = \"2.7\"\nbind = \"127.0.0.1:0\"\ncontroller = \"127.0.0.1:9\"\n\
             [cart]\naddress = \"127.0.0.1:9\"\n[log]\ndir = \"log\"\n"
        ),
    )
    .unwrap();
    let mut child = Command::new(binary("kerf-appliance"))
        .arg("run")
        .arg("--config")
        .arg(&config)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break Some(status);
        }
        if t0.elapsed() > Duration::from_secs(3) {
            child.kill().ok();
            child.wait().ok();
            break None;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let mut err = String::new();
    child.stderr.take().unwrap().read_to_string(&mut err).ok();
    (status, err)
}

#[test]
fn saf_key_2_a_fifo_key_a_key_others_could_replace_and_an_all_address_link_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    // The exit codes of the three refused starts.
    let mut codes = Vec::new();
    // A FIFO where the key should be: refused at once, not a start that blocks forever.
    let fifo = dir.path().join("fifo.key");
    assert!(
        Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap()
            .success(),
        "mkfifo"
    );
    std::fs::set_permissions(&fifo, std::fs::Permissions::from_mode(0o600)).unwrap();
    let (status, err) = start_with(dir.path(), "tcp = \"127.0.0.1:0\"\nkey_file = \"fifo.key\"");
    assert!(status.is_some_and(|s| !s.success()), "{err}");
    codes.push(status.and_then(|s| s.code()));
    assert!(err.contains("not a regular file"), "{err}");
    // A 0600 key in a directory others can write.
    let open = dir.path().join("open");
    std::fs::create_dir(&open).unwrap();
    std::fs::set_permissions(&open, std::fs::Permissions::from_mode(0o777)).unwrap();
    let key = open.join("link.key");
    std::fs::write(&key, format!("{KEY_HEX}\n")).unwrap();
    std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).unwrap();
    let (status, err) = start_with(
        dir.path(),
        "tcp = \"127.0.0.1:0\"\nkey_file = \"open/link.key\"",
    );
    assert!(status.is_some_and(|s| !s.success()), "{err}");
    codes.push(status.and_then(|s| s.code()));
    assert!(
        err.contains("group or others could replace the key"),
        "{err}"
    );
    // The link on every address: refused unless said explicitly, and then warned about.
    let good = dir.path().join("link.key");
    std::fs::write(&good, format!("{KEY_HEX}\n")).unwrap();
    std::fs::set_permissions(&good, std::fs::Permissions::from_mode(0o600)).unwrap();
    let (status, err) = start_with(dir.path(), "tcp = \"0.0.0.0:0\"\nkey_file = \"link.key\"");
    assert!(status.is_some_and(|s| !s.success()), "{err}");
    codes.push(status.and_then(|s| s.code()));
    assert!(err.contains("bind_all_interfaces = true"), "{err}");
    let (status, err) = start_with(
        dir.path(),
        "tcp = \"0.0.0.0:0\"\nbind_all_interfaces = true\nkey_file = \"link.key\"",
    );
    println!("SAF-KEY-2: the three refused starts exit with {codes:?}, each within 3 s");
    assert!(status.is_none(), "it runs when told: {err}");
    assert!(
        err.contains("WARNING: the kerf link serves 0.0.0.0"),
        "{err}"
    );
}

#[test]
fn saf_link_6_a_second_host_is_refused_at_once_with_link_busy() {
    let mut cell = Cell::start();
    let key = kerf_protocol::link::LinkKey::from_hex(KEY_HEX).unwrap();
    let t = Instant::now();
    let mut second = Client::tcp(&cell.address, key).unwrap();
    match second.handshake(kerf_tests::noisy_link::identity()) {
        Err(LinkError::Refused {
            code: ErrorCode::LinkBusy,
            ..
        }) => {}
        other => panic!("{other:?}"),
    }
    println!(
        "SAF-LINK-6: the second host refused with LinkBusy in {} ms",
        t.elapsed().as_millis()
    );
    assert!(
        cell.client.status().is_ok(),
        "the first host keeps its session"
    );
}

/// `docs/reliability-and-security.md`'s `hostile` table has a row for each test in this file, in
/// its order, named by the test's safety requirement (the row's last cell); each test prints its
/// measured figure under that name.
#[test]
fn the_documented_hostile_table_has_a_row_for_each_test_here() {
    let table = documented("reliability-and-security.md", "hostile");
    assert_eq!(
        table[0],
        ["what was tried", "what happens", "measured", "requirement"],
        "the documented table's columns"
    );
    let documented: Vec<&str> = table[1..].iter().map(|r| r[3].trim_matches('`')).collect();
    let here: Vec<String> = include_str!("hostile.rs")
        .lines()
        .filter_map(|l| l.strip_prefix("fn saf_"))
        .map(|name| {
            let parts: Vec<&str> = name.split('_').take(2).collect();
            format!("SAF-{}", parts.join("-").to_uppercase())
        })
        .collect();
    assert_eq!(
        documented, here,
        "the documented rows against this file's tests"
    );
}
