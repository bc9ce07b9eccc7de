//! The appliance's FRI loop allocates nothing over a whole cut: the loop runs in this process
//! (`kerf_appliance::process::Appliance::run` on a thread of its own) against `kerf-sim robot` and
//! `kerf-sim cart`, commanded by the host's link client, and a counting allocator counts the
//! allocations of that thread from the start of the cut to `Done`. Everything that would grow
//! memory in the loop (the link's bytes, the event log's entries, the notes) goes through bounded,
//! preallocated queues by value.
#![allow(unsafe_code)] // `GlobalAlloc` is an unsafe trait: this counting allocator, which only
// forwards to the system's, is the workspace's one use of `unsafe`, and only in this test.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell as ThreadCell;
use std::io::{BufRead, BufReader};
use std::os::unix::fs::PermissionsExt;
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use kerf_appliance::config::Config;
use kerf_appliance::process::Appliance;
use kerf_cell::loopback::{CellPorts, Running};
use kerf_host::link_client::Client;
use kerf_host::operate::{arm, reset_to_idle};
use kerf_protocol::link::LinkKey;
use kerf_protocol::link::message::{ApplianceState, HostMessage, Status};
use kerf_tests::binary;
use kerf_tests::cell::KEY_HEX;
use kerf_tests::noisy_link::identity;

/// Allocations (and reallocations) made by threads that asked to be counted.
static COUNTED: AtomicU64 = AtomicU64::new(0);

thread_local! {
    static COUNT_THIS_THREAD: ThreadCell<bool> = const { ThreadCell::new(false) };
}

fn count() {
    if COUNT_THIS_THREAD.try_with(|c| c.get()).unwrap_or(false) {
        COUNTED.fetch_add(1, Ordering::Relaxed);
    }
}

struct Counting;

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.realloc(ptr, layout, new_size) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

fn wait_for(client: &mut Client, within: Duration, done: impl Fn(&Status) -> bool) -> Status {
    let t0 = Instant::now();
    loop {
        client
            .request("the heartbeat", &HostMessage::Heartbeat { host_time_ms: 0 })
            .unwrap();
        let s = client.status().unwrap();
        if done(&s) || t0.elapsed() > within {
            return s;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn the_fri_loop_allocates_nothing_over_a_whole_cut() {
    let dir = tempfile::tempdir().unwrap();
    let ports = CellPorts::free().unwrap();
    let key = dir.path().join("link.key");
    std::fs::write(&key, format!("{KEY_HEX}\n")).unwrap();
    std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).unwrap();
    let config_path = dir.path().join("appliance.toml");
    // Without real time: this test process is not the appliance's.
    let text = ports
        .appliance_config("tcp = \"127.0.0.1:0\"\n", "log")
        .replace("realtime_priority = 80\n", "");
    std::fs::write(&config_path, text).unwrap();
    let spawn = |args: Vec<String>| {
        Running(
            Command::new(binary("kerf-sim"))
                .args(args)
                .stdin(Stdio::piped())
                .stdout(Stdio::piped())
                .spawn()
                .unwrap(),
        )
    };
    let _cart = spawn(ports.cart_args(120));
    let appliance = Appliance::start(Config::read(&config_path).unwrap()).unwrap();
    let address = appliance.link_address().unwrap().to_string();
    let stop = Arc::new(AtomicBool::new(false));
    let looping = {
        let stop = Arc::clone(&stop);
        std::thread::spawn(move || {
            COUNT_THIS_THREAD.with(|c| c.set(true));
            appliance.run(&stop)
        })
    };
    let mut robot = spawn(ports.robot_args(120));
    // Wait for the controller to serve (its first line on standard output, if any, or a moment).
    if let Some(out) = robot.0.stdout.take() {
        std::thread::spawn(move || BufReader::new(out).lines().count());
    }
    let mut client = Client::tcp(&address, LinkKey::from_hex(KEY_HEX).unwrap()).unwrap();
    client.handshake(identity()).unwrap();
    reset_to_idle(&mut client, Duration::from_secs(20)).unwrap_or_else(|e| panic!("{e}"));
    let points = kerf_sim::plans::circle(5.0, 0.0, None);
    let verdict = client
        .send_plan(
            1,
            &kerf_sim::plans::parameters(4.0),
            &points,
            false,
            &mut |_, _| {},
        )
        .unwrap();
    assert!(verdict.rejection.is_none(), "{verdict:?}");
    arm(&mut client, 1, Duration::from_secs(30)).unwrap_or_else(|e| panic!("{e}"));
    let before = COUNTED.load(Ordering::Relaxed);
    // The count works: the loop thread's own start-up (its cart thread, its buffers) allocated.
    assert!(
        before > 0,
        "the counting allocator counted nothing on the loop's thread"
    );
    client
        .request("start", &HostMessage::Start { plan_id: 1 })
        .unwrap();
    let end = wait_for(&mut client, Duration::from_secs(60), |s| {
        s.state == ApplianceState::Done || s.active_fault.is_some()
    });
    let during = COUNTED.load(Ordering::Relaxed) - before;
    assert_eq!(end.state, ApplianceState::Done, "{end:?}");
    println!(
        "the FRI loop over a whole cut ({} points): {during} allocations",
        points.len()
    );
    assert_eq!(
        during, 0,
        "the FRI loop allocated {during} times during the cut"
    );
    stop.store(true, Ordering::Relaxed);
    looping.join().unwrap().unwrap();
}
