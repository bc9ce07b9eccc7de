//! The host's link client against the appliance's real session and core, in-process, over a
//! byte pipe that damages the line: one frame corrupted on its way (the appliance nacks it with
//! sequence 0 and the client sends its points again, in a chunk half the size) and one chunk's ack lost (the client sends the chunk
//! again after its timeout; the appliance, which has it, names the next index; the client goes
//! on). The plan still arrives whole: the appliance's digest check passes and it loads it.

use std::io::{Read, Write};
use std::os::unix::net::UnixStream;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use kerf_appliance::core::interface::Inputs;
use kerf_appliance::core::limits::Limits;
use kerf_appliance::core::machine::Machine;
use kerf_appliance::core::session::Session;
use kerf_appliance::core::store::Store;
use kerf_host::link_client::{Client, LinkError};
use kerf_protocol::link::LinkKey;
use kerf_protocol::link::codes::ErrorCode;
use kerf_protocol::link::frame::{FrameReader, MAX_FRAME_LEN, encode_appliance};
use kerf_protocol::link::message::{ApplianceState, HostMessage, Identity};

const KEY_HEX: &str = "0123456789abcdef0123456789abcdef0123456789abcdef0123456789abcdef";

fn identity() -> Identity {
    Identity {
        model: "test".try_into().unwrap(),
        serial: "0".try_into().unwrap(),
        version: "0".try_into().unwrap(),
    }
}

/// What the line does to host frames, by their number (1-based) as they arrive.
struct Damage {
    corrupt_frame: usize,
    drop_reply_to_frame: usize,
}

/// Serves the appliance's session and core on `stream` until `stop`, polling every millisecond.
fn serve(
    mut stream: UnixStream,
    damage: Damage,
    stop: Arc<AtomicBool>,
) -> Arc<Mutex<Machine<Box<Store>>>> {
    let machine = Arc::new(Mutex::new(Machine::new(
        Limits::default(),
        Box::new(Store::new()),
    )));
    let shared = Arc::clone(&machine);
    std::thread::spawn(move || {
        let key = LinkKey::from_hex(KEY_HEX).unwrap();
        let mut session = Session::new(key, 0, identity());
        let mut reader: FrameReader = FrameReader::new();
        let t0 = Instant::now();
        let (mut frames, mut seq) = (0usize, 0u32);
        let mut out = [0u8; MAX_FRAME_LEN + 1];
        stream
            .set_read_timeout(Some(Duration::from_millis(1)))
            .unwrap();
        let mut buf = [0u8; 4096];
        while !stop.load(Ordering::Relaxed) {
            let now = t0.elapsed().as_millis() as u64;
            let inputs = Inputs::healthy(now, Limits::default().ready);
            let mut m = shared.lock().unwrap();
            m.poll(now, &inputs);
            let mut send = |stream: &mut UnixStream, message| {
                seq += 1;
                let n = encode_appliance(seq, &message, &mut out).unwrap();
                stream.write_all(&out[..n]).unwrap();
            };
            if let Some(v) = session.unsolicited(&mut m) {
                send(&mut stream, v);
            }
            let n = match stream.read(&mut buf) {
                Ok(0) => return,
                Ok(n) => n,
                Err(_) => continue,
            };
            let mut bytes = buf[..n].to_vec();
            // Frame boundaries are the zero delimiters: count them to find the frame to damage.
            let mut start = 0;
            for i in 0..bytes.len() {
                if bytes[i] == 0 {
                    frames += 1;
                    if frames == damage.corrupt_frame && i > start + 2 {
                        bytes[start + 2] ^= 0x20;
                    }
                    start = i + 1;
                }
            }
            let mut counted = frames - bytes.iter().filter(|&&b| b == 0).count();
            for b in bytes {
                if b == 0 {
                    counted += 1;
                }
                if let Some(frame) = reader.push(b) {
                    let replies = session.receive(frame, &mut m, &inputs, now);
                    if counted == damage.drop_reply_to_frame {
                        continue;
                    }
                    for r in replies {
                        send(&mut stream, r);
                    }
                }
            }
        }
    });
    machine
}

#[test]
fn a_plan_crosses_a_damaged_line_whole_after_a_corrupted_frame_and_a_lost_ack() {
    let (host_end, appliance_end) = UnixStream::pair().unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    // Frames: 1 hello, 2 the session's signed heartbeat, 3 reset, 4 header, 5.. chunks: corrupt
    // the first chunk on the line, lose the ack of the second chunk's first delivery (frame 7: 5
    // damaged, 6 its resend, 7 the next).
    let machine = serve(
        appliance_end,
        Damage {
            corrupt_frame: 5,
            drop_reply_to_frame: 7,
        },
        Arc::clone(&stop),
    );
    let reader = host_end.try_clone().unwrap();
    let key = LinkKey::from_hex(KEY_HEX).unwrap();
    let mut client = Client::over(Box::new(reader), Box::new(host_end), key);
    client.handshake(identity()).unwrap();
    client.request("the reset", &HostMessage::Reset).unwrap();
    let points = kerf_sim::plans::circle(25.0, 0.1, Some(2_000));
    let parameters = kerf_sim::plans::parameters(4.0);
    let mut calls = 0;
    let verdict = client
        .send_plan(9, &parameters, &points, false, &mut |_, _| calls += 1)
        .unwrap_or_else(|e| panic!("{e}"));
    stop.store(true, Ordering::Relaxed);
    assert!(verdict.rejection.is_none(), "{verdict:?}");
    assert!(calls >= 3, "progress after every chunk: {calls}");
    assert_eq!(
        client.retransmissions, 2,
        "the corrupted frame and the chunk whose ack was lost"
    );
    let m = machine.lock().unwrap();
    assert_eq!(m.state(), ApplianceState::Loaded);
    assert_eq!(m.loaded().map(|l| l.plan.plan_id), Some(9));
}

#[test]
fn an_unanswered_link_is_a_timeout_and_a_closed_one_is_lost() {
    let (host_end, appliance_end) = UnixStream::pair().unwrap();
    let reader = host_end.try_clone().unwrap();
    let key = LinkKey::from_hex(KEY_HEX).unwrap();
    let mut client = Client::over(Box::new(reader), Box::new(host_end), key);
    let t0 = Instant::now();
    let e = client.handshake(identity()).unwrap_err();
    assert_eq!(e, LinkError::Timeout("the handshake"));
    assert!(
        t0.elapsed() >= Duration::from_millis(1_400),
        "three attempts"
    );
    drop(appliance_end);
    let e = client.status().unwrap_err();
    assert!(matches!(e, LinkError::Lost(_)), "{e:?}");
    // A refusal names the code.
    let refused = LinkError::Refused {
        what: "arm",
        code: ErrorCode::RobotNotCommanding,
        detail: 0,
    };
    assert!(
        refused.to_string().contains("85 RobotNotCommanding"),
        "{refused}"
    );
}

/// A stream that has ended: every read returns nothing at once, and counts itself.
struct Ended(Arc<std::sync::atomic::AtomicUsize>);

impl Read for Ended {
    fn read(&mut self, _: &mut [u8]) -> std::io::Result<usize> {
        self.0.fetch_add(1, Ordering::Relaxed);
        Ok(0)
    }
}

/// Regression (the link-noise test through the appliance process on TCP, killed by the kernel at
/// 24 GB): when the appliance closed the connection, the client's reader thread reported the end
/// and read again, got the end again at once, and queued an error per read for as long as the
/// client lived. The reader reports the end once and stops.
#[test]
fn the_reader_stops_at_the_end_of_the_stream_instead_of_queueing_an_error_per_read() {
    let reads = Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let (host_end, _appliance_end) = UnixStream::pair().unwrap();
    let key = LinkKey::from_hex(KEY_HEX).unwrap();
    let mut client = Client::over(Box::new(Ended(Arc::clone(&reads))), Box::new(host_end), key);
    std::thread::sleep(Duration::from_millis(200));
    assert_eq!(
        reads.load(Ordering::Relaxed),
        1,
        "the reader read past the end"
    );
    let e = client.status().unwrap_err();
    assert!(matches!(e, LinkError::Lost(_)), "{e:?}");
}
