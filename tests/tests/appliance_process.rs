//! `kerf-appliance run` as a process: it refuses a key file others can read, serves the kerf link
//! on its configured TCP address, boots latched, keeps its event log and its authentication
//! counter across a `kill -9`, refuses after the restart a command replayed from before it, and
//! serves the link on a serial port. (Cuts through the processes: `cut_faults.rs`, `demo.rs`.)

use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use kerf_appliance::event_log::{Entry, EventLog, Source};
use kerf_protocol::link::LinkKey;
use kerf_protocol::link::codes::ErrorCode;
use kerf_protocol::link::frame::{ApplianceFrame, FrameReader, decode_body, encode_host};
use kerf_protocol::link::message::{ApplianceMessage, ApplianceState, HostMessage};
use kerf_tests::binary;
use kerf_tests::cell::Running;
use kerf_tests::raw_link::{RawLink, hello};

const KEY_HEX: &str = "5a5a5a5a5a5a5a5a5a5a5a5a5a5a5a5a5a5a5a5a5a5a5a5a5a5a5a5a5a5a5a5a";

/// A configuration in `dir` with the key file at `mode`: the link on a free loopback port, the
/// FRI client on another, the cart at a port nobody serves.
fn configure(dir: &Path, mode: u32) -> PathBuf {
    let key = dir.join("link.key");
    std::fs::write(&key, format!("{KEY_HEX}\n")).unwrap();
    std::fs::set_permissions(&key, std::fs::Permissions::from_mode(mode)).unwrap();
    let config = dir.join("appliance.toml");
    std::fs::write(
        &config,
        "[link]\ntcp = \"127.0.0.1:0\"\nkey_file = \"link.key\"\n\
             [fri]\nversion = \"2.7\"\nbind = \"127.0.0.1:0\"\ncontroller = \"127.0.0.1:9\"\n\
             [cart]\naddress = \"127.0.0.1:9\"\n[log]\ndir = \"log\"\n",
    )
    .unwrap();
    config
}

/// Starts the appliance; the child and the link address it prints.
fn start(config: &Path) -> (Running, String) {
    let mut child = Command::new(binary("kerf-appliance"))
        .arg("run")
        .arg("--config")
        .arg(config)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let address = line
        .trim()
        .strip_prefix("kerf link on tcp://")
        .unwrap_or_else(|| panic!("unexpected first line {line:?}"))
        .to_string();
    (Running(child), address)
}

#[test]
fn saf_key_1_the_appliance_refuses_to_start_with_a_key_file_others_can_read() {
    let dir = tempfile::tempdir().unwrap();
    let config = configure(dir.path(), 0o644);
    let out = Command::new(binary("kerf-appliance"))
        .arg("run")
        .arg("--config")
        .arg(&config)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("chmod 600"), "{err}");
    assert!(!err.contains(KEY_HEX), "the key must never be printed");
}

#[test]
fn saf_auth_4_after_kill_9_the_appliance_comes_back_latched_with_its_log_and_refuses_a_replay() {
    let dir = tempfile::tempdir().unwrap();
    let config = configure(dir.path(), 0o600);
    let key = LinkKey::from_hex(KEY_HEX).unwrap();
    let (mut first, address) = start(&config);
    let mut host = RawLink::connect(&address);
    let hello_frame = host.frame(&hello(), None);
    match host.exchange(&hello_frame) {
        ApplianceMessage::Welcome(w) => assert_eq!(w.last_auth_counter, 0),
        other => panic!("expected a welcome, got {other:?}"),
    }
    // A signed reset: its counter is accepted (the reset itself is refused: no cart I/O).
    let reset = host.frame(&HostMessage::Reset, Some((&key, 1)));
    let reply = host.exchange(&reset);
    assert!(
        !matches!(
            reply,
            ApplianceMessage::Nack {
                code: ErrorCode::AuthReplay | ErrorCode::AuthInvalid | ErrorCode::AuthMissing,
                ..
            }
        ),
        "{reply:?}"
    );
    // Power loss, right after the reply.
    first.0.kill().unwrap();
    first.0.wait().unwrap();
    let log_dir = dir.path().join("log");
    let before = EventLog::read(&log_dir).unwrap();

    let (second, address) = start(&config);
    let mut host = RawLink::connect(&address);
    let hello_frame = host.frame(&hello(), None);
    match host.exchange(&hello_frame) {
        ApplianceMessage::Welcome(w) => assert_eq!(
            w.last_auth_counter,
            kerf_appliance::auth_counter::COUNTER_RESERVE,
            "the reservation the first boot made before it handled any command"
        ),
        other => panic!("expected a welcome, got {other:?}"),
    }
    // The reset from before the restart, byte for byte: refused as a replay.
    match host.exchange(&reset) {
        ApplianceMessage::Nack { code, .. } => assert_eq!(code, ErrorCode::AuthReplay),
        other => panic!("a replayed reset must be refused, got {other:?}"),
    }
    // Latched, as at every boot.
    let get = host.frame(&HostMessage::GetStatus, None);
    assert!(matches!(host.exchange(&get), ApplianceMessage::Ack { .. }));
    match host.next_answer() {
        ApplianceMessage::Status(s) => {
            assert_eq!(s.state, ApplianceState::Fault, "latched at boot")
        }
        other => panic!("expected the status, got {other:?}"),
    }
    // The refused replay is on record, with its code (the writer thread is a moment behind).
    let t0 = Instant::now();
    loop {
        let lines = EventLog::read(&log_dir).unwrap();
        if lines.iter().any(|l| {
            l.source == Source::Link
                && matches!(
                    l.event,
                    Entry::Refused {
                        code: ErrorCode::AuthReplay,
                        ..
                    }
                )
        }) {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(3), "{lines:#?}");
        std::thread::sleep(Duration::from_millis(20));
    }
    drop(second);
    // The log only grew, and holds both boots.
    let after = EventLog::read(&log_dir).unwrap();
    assert_eq!(&after[..before.len()], &before[..], "the log was rewritten");
    let boots = after.iter().filter(|l| l.event == Entry::Boot).count();
    assert_eq!(boots, 2, "{after:#?}");
}

/// The kerf link on a serial port: a pseudo-terminal stands in for the cable (the appliance opens
/// its slave side by path, the host talks on the master side).
#[test]
fn the_appliance_serves_the_link_on_a_serial_port() {
    let dir = tempfile::tempdir().unwrap();
    let (pty, slave) = kerf_cell::loopback::raw_pty().unwrap();
    let key = dir.path().join("link.key");
    std::fs::write(&key, format!("{KEY_HEX}\n")).unwrap();
    std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).unwrap();
    let config = dir.path().join("appliance.toml");
    std::fs::write(
        &config,
        format!(
            "[link]\nserial = \"{}\"\nbaud = 115200\nkey_file = \"link.key\"\n\
             [fri]\nversion = \"2.7\"\nbind = \"127.0.0.1:0\"\ncontroller = \"127.0.0.1:9\"\n\
             [cart]\naddress = \"127.0.0.1:9\"\n[log]\ndir = \"log\"\n",
            slave.display()
        ),
    )
    .unwrap();
    let mut appliance = Running(
        Command::new(binary("kerf-appliance"))
            .arg("run")
            .arg("--config")
            .arg(&config)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let mut line = String::new();
    BufReader::new(appliance.0.stderr.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    assert!(line.contains("serving the kerf link on"), "{line}");
    // The host's side: the master, read in a thread.
    let master = std::fs::File::from(pty.master);
    let mut writer = master.try_clone().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let mut reader = master;
        let mut buf = [0u8; 256];
        while let Ok(n) = reader.read(&mut buf) {
            if n == 0 || tx.send(buf[..n].to_vec()).is_err() {
                return;
            }
        }
    });
    let mut frame = vec![0u8; 2048];
    let n = encode_host(1, &hello(), None, &mut frame).unwrap();
    writer.write_all(&frame[..n]).unwrap();
    let mut reader: FrameReader = FrameReader::new();
    let deadline = Instant::now() + Duration::from_secs(5);
    let reply = 'wait: loop {
        let left = deadline.saturating_duration_since(Instant::now());
        let bytes = rx
            .recv_timeout(left)
            .expect("no reply on the serial link within 5 s");
        for b in bytes {
            if let Some(Ok(body)) = reader.push(b) {
                break 'wait decode_body::<ApplianceFrame>(body).unwrap().message;
            }
        }
    };
    // Configured with a serial link only, it listens on no TCP port at all.
    let listening = tcp_listeners(appliance.0.id());
    drop(appliance);
    assert!(matches!(reply, ApplianceMessage::Welcome(_)), "{reply:?}");
    assert!(listening.is_empty(), "listening on {listening:?}");
}

/// The TCP sockets process `pid` listens on, as `address:port` (from `/proc/<pid>/fd` and
/// `/proc/net/tcp{,6}`: the socket inodes the process holds, in the LISTEN state), each once:
/// the kernel writes those tables in chunks, so a row can be read twice while other sockets
/// open and close.
fn tcp_listeners(pid: u32) -> Vec<String> {
    let inodes: Vec<String> = std::fs::read_dir(format!("/proc/{pid}/fd"))
        .unwrap()
        .filter_map(|e| std::fs::read_link(e.ok()?.path()).ok())
        .filter_map(|target| {
            let t = target.to_string_lossy().into_owned();
            Some(t.strip_prefix("socket:[")?.strip_suffix(']')?.to_string())
        })
        .collect();
    let hex_ipv4 = |hex: &str| {
        let n = u32::from_str_radix(hex, 16).unwrap_or(0);
        std::net::Ipv4Addr::from(n.swap_bytes()).to_string()
    };
    let mut out = std::collections::BTreeSet::new();
    for table in ["tcp", "tcp6"] {
        let text = std::fs::read_to_string(format!("/proc/{pid}/net/{table}")).unwrap_or_default();
        for row in text.lines().skip(1) {
            let f: Vec<&str> = row.split_whitespace().collect();
            // sl local_address rem_address st tx:rx tr:when retrnsmt uid timeout inode
            if f.len() > 9 && f[3] == "0A" && inodes.iter().any(|i| i == f[9]) {
                let (addr, port) = f[1].split_once(':').unwrap_or((f[1], "0"));
                let port = u16::from_str_radix(port, 16).unwrap_or(0);
                let addr = if table == "tcp" {
                    hex_ipv4(addr)
                } else {
                    format!("[{addr}]")
                };
                out.insert(format!("{addr}:{port}"));
            }
        }
    }
    out.into_iter().collect()
}

/// Requirement `SAF-BIND-1`: the kerf link's TCP server listens only on the address its
/// configuration names (loopback here), and the process listens on nothing else.
#[test]
fn saf_bind_1_the_appliance_listens_only_where_its_configuration_says() {
    let dir = tempfile::tempdir().unwrap();
    let config = configure(dir.path(), 0o600);
    let (appliance, address) = start(&config);
    let listening = tcp_listeners(appliance.0.id());
    assert_eq!(listening, vec![address.clone()], "configured 127.0.0.1:0");
    assert!(address.starts_with("127.0.0.1:"), "{address}");
}
