//! The kerf link's service (`appliance/src/link_service.rs`) on its own: the real service on a
//! thread, over a real TCP link, its event log and authentication counter in a temporary
//! directory, against a real client; the test plays the FRI loop on the other end of the two
//! queues. What the loop receives is exactly what passed the link's checks, in order, nothing
//! lost when its queue is full; what it hands back reaches the right connection.

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TryRecvError, sync_channel};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use kerf_appliance::auth_counter::{CounterFile, CounterKeeper};
use kerf_appliance::core::limits::Limits;
use kerf_appliance::core::session::{Authenticator, Command, Request, capabilities};
use kerf_appliance::event_log::{EventLog, LogWriter};
use kerf_appliance::link::Link;
use kerf_appliance::link_service::{FromLoop, HANDSHAKE_TIMEOUT_MS, LinkService, ToLoop};
use kerf_protocol::link::LinkKey;
use kerf_protocol::link::codes::ErrorCode;
use kerf_protocol::link::message::{ApplianceMessage, HostMessage, PlanRef, PlanVerdict};
use kerf_tests::noisy_link::identity;
use kerf_tests::raw_link::{RawLink, hello};

fn key() -> LinkKey {
    LinkKey::from_hex(&"5a".repeat(32)).unwrap_or_else(|e| panic!("{e:?}"))
}

/// The service on a thread; the test holds the loop's ends of its queues.
struct Served {
    address: SocketAddr,
    commands: Receiver<ToLoop>,
    replies: SyncSender<FromLoop>,
    counter: Arc<CounterKeeper>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    _dir: tempfile::TempDir,
}

impl Drop for Served {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

/// Starts the service with a command queue of `queue` to the loop.
fn serve(queue: usize) -> Served {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let limits = Limits::default();
    let log = EventLog::open(dir.path())
        .and_then(LogWriter::spawn)
        .unwrap_or_else(|e| panic!("the event log: {e}"));
    let counter = CounterFile::open(dir.path())
        .and_then(CounterKeeper::start)
        .unwrap_or_else(|e| panic!("the counter: {e}"));
    let (link, address) = Link::tcp("127.0.0.1:0".parse().unwrap_or_else(|e| panic!("{e}")))
        .unwrap_or_else(|e| panic!("{e}"));
    let auth = Authenticator::new(key(), counter.floor(), identity());
    let counter = Arc::new(counter);
    let service = LinkService::new(
        vec![link],
        auth,
        capabilities(&limits),
        u64::from(limits.host_heartbeat_timeout_ms),
        Arc::new(log),
        Arc::clone(&counter),
    );
    let (to_loop, commands) = sync_channel(queue);
    let (replies, from_loop) = sync_channel(8);
    let stop = Arc::new(AtomicBool::new(false));
    let thread = std::thread::spawn({
        let stop = Arc::clone(&stop);
        move || service.run(&stop, Instant::now(), to_loop, from_loop)
    });
    Served {
        address,
        commands,
        replies,
        counter,
        stop,
        thread: Some(thread),
        _dir: dir,
    }
}

/// A connection whose handshake was answered with a `Welcome`.
fn connect(served: &Served) -> RawLink {
    let mut link = RawLink::connect(&served.address.to_string());
    link.send(&hello(), None);
    match link.next_answer() {
        ApplianceMessage::Welcome(_) => link,
        other => panic!("the handshake was answered with {other:?}"),
    }
}

/// The next command the loop receives, within 3 s.
fn next_command(served: &Served) -> (usize, u32, Command) {
    match served.commands.recv_timeout(Duration::from_secs(3)) {
        Ok(ToLoop::Command {
            link,
            generation,
            command,
        }) => (link, generation, command),
        Ok(ToLoop::CounterNotSaved) => panic!("the counter was not saved"),
        Err(RecvTimeoutError::Timeout) => panic!("no command reached the loop within 3 s"),
        Err(RecvTimeoutError::Disconnected) => panic!("the service ended"),
    }
}

/// Nothing is queued for the loop (checked once the frame before was answered: the service
/// checks frames in order, and hands a command over before it reads the next frame).
fn nothing_queued(served: &Served) -> bool {
    matches!(served.commands.try_recv(), Err(TryRecvError::Empty))
}

#[test]
fn the_loop_receives_only_commands_that_passed_the_handshake_signature_and_replay_checks() {
    let served = serve(16);
    let key = key();
    let mut link = RawLink::connect(&served.address.to_string());
    link.send(&HostMessage::Reset, Some((&key, 1)));
    // Refused before its frame is read as a command (the nack of an unread frame is seq 0).
    assert_eq!(link.refusal(0), Some(ErrorCode::NoHandshake));
    assert!(nothing_queued(&served), "a command before the handshake");

    link.send(&hello(), None);
    assert!(matches!(link.next_answer(), ApplianceMessage::Welcome(_)));
    let (seq, _) = link.send(&HostMessage::Reset, None);
    assert_eq!(link.refusal(seq), Some(ErrorCode::AuthMissing));
    assert!(nothing_queued(&served), "an unsigned reset");
    let other_key = LinkKey::from_hex(&"11".repeat(32)).unwrap_or_else(|e| panic!("{e:?}"));
    let (seq, _) = link.send(&HostMessage::Reset, Some((&other_key, 2)));
    assert!(
        link.refusal(seq).is_some(),
        "a reset signed with another key"
    );
    assert!(nothing_queued(&served), "a reset signed with another key");

    let (seq, bytes) = link.send(&HostMessage::Reset, Some((&key, 5)));
    let (_, _, command) = next_command(&served);
    assert_eq!(command.seq, seq);
    assert_eq!(command.request, Request::Message(HostMessage::Reset));
    assert!(
        command.from_host,
        "a signed frame is the host's sign of life"
    );
    link.write(&bytes);
    assert!(link.refusal(seq).is_some(), "the replayed frame is refused");
    assert!(nothing_queued(&served), "a replayed reset");
}

#[test]
fn a_signed_command_reaches_the_loop_only_once_its_counter_is_on_disk() {
    let served = serve(16);
    let key = key();
    let mut link = connect(&served);
    for counter in [3, 40, 41] {
        link.send(&HostMessage::Hold, Some((&key, counter)));
        next_command(&served);
        assert!(
            served.counter.durable() >= counter,
            "counter {counter} handed over with {} durable",
            served.counter.durable()
        );
    }
}

#[test]
fn a_full_loop_queue_holds_the_reading_and_loses_nothing() {
    let served = serve(1);
    let key = key();
    let mut link = connect(&served);
    // Twelve signed commands in one write (the handshake was frame 1).
    let bytes: Vec<u8> = (1..=12)
        .flat_map(|counter| link.frame(&HostMessage::Hold, Some((&key, counter))))
        .collect();
    link.write(&bytes);
    // The loop is late: the queue of one fills and the service holds what it read.
    std::thread::sleep(Duration::from_millis(200));
    let seqs: Vec<u32> = (0..12).map(|_| next_command(&served).2.seq).collect();
    assert_eq!(
        seqs,
        (2..=13).collect::<Vec<u32>>(),
        "every command, in order"
    );
    assert!(nothing_queued(&served));
}

#[test]
fn replies_reach_the_connection_the_command_came_on_and_a_verdict_the_session_owner() {
    let served = serve(16);
    let key = key();
    let mut link = connect(&served);
    let (seq, _) = link.send(&HostMessage::Hold, Some((&key, 1)));
    let (index, generation, command) = next_command(&served);
    assert_eq!(command.seq, seq);
    let mut replies = kerf_appliance::core::session::Replies::new();
    let _ = replies.push(ApplianceMessage::Ack { seq });
    served
        .replies
        .send(FromLoop::Replies {
            link: index,
            generation,
            replies,
        })
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(link.next_answer(), ApplianceMessage::Ack { seq });
    let verdict = PlanVerdict {
        plan: PlanRef {
            plan_id: 4,
            digest: [9; 32],
        },
        check_only: false,
        rejection: None,
        needs: None,
    };
    served
        .replies
        .send(FromLoop::Unsolicited(ApplianceMessage::Verdict(
            verdict.clone(),
        )))
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(link.next_answer(), ApplianceMessage::Verdict(verdict));
    // A reply for a connection that was replaced goes nowhere.
    let mut stale = kerf_appliance::core::session::Replies::new();
    let _ = stale.push(ApplianceMessage::Ack { seq: 999 });
    served
        .replies
        .send(FromLoop::Replies {
            link: index,
            generation: generation.wrapping_add(1),
            replies: stale,
        })
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(
        link.answers(Duration::from_millis(300)).is_empty(),
        "another connection's reply"
    );
}

#[test]
fn a_connection_that_does_not_authenticate_in_time_is_closed_with_its_reason() {
    let served = serve(16);
    let mut link = RawLink::connect(&served.address.to_string());
    let opened = Instant::now();
    assert!(link.closed_within(Duration::from_millis(HANDSHAKE_TIMEOUT_MS + 2_000)));
    assert!(opened.elapsed() >= Duration::from_millis(HANDSHAKE_TIMEOUT_MS));
    let answers = link.answers(Duration::ZERO);
    assert!(
        answers.contains(&ApplianceMessage::Nack {
            seq: 0,
            code: ErrorCode::HandshakeTimeout,
            detail: 0
        }),
        "closed with {answers:?}"
    );
}

#[test]
fn a_new_connection_while_the_host_is_live_is_refused_link_busy() {
    let served = serve(16);
    let key = key();
    let mut host = connect(&served);
    host.send(&HostMessage::Hold, Some((&key, 1)));
    next_command(&served);
    // A frame the service answers itself: once answered, the round that took the signed command
    // has ended and published the live session to the acceptor.
    let (seq, _) = host.send(&HostMessage::Reset, None);
    assert_eq!(host.refusal(seq), Some(ErrorCode::AuthMissing));
    let mut stranger = RawLink::connect(&served.address.to_string());
    assert!(stranger.closed_within(Duration::from_secs(3)));
    assert!(
        stranger
            .answers(Duration::ZERO)
            .contains(&ApplianceMessage::Nack {
                seq: 0,
                code: ErrorCode::LinkBusy,
                detail: 0
            }),
        "refused LinkBusy"
    );
    // The host's session goes on.
    let (seq, _) = host.send(&HostMessage::Hold, Some((&key, 2)));
    assert_eq!(next_command(&served).2.seq, seq);
}
