//! The authentication counter's reservation on disk, so that a replayed command stays refused
//! after a restart, kept ahead of the counters the link accepts by a thread of its own: the
//! control loop does not wait for the disk.
//!
//! `auth_counter` holds, as decimal text, a reservation: a counter at or above every counter the
//! appliance has accepted. It is replaced atomically (written beside, synced, renamed). At start,
//! before the control loop runs, the appliance reads the reservation `R` left by the last boot
//! (every counter up to `R` is refused from then on: a command from before the restart cannot
//! be replayed, and the host continues above `R`, which the handshake tells it) and makes
//! `R + COUNTER_RESERVE` durable. While the loop runs, [`CounterKeeper::cover`] checks each
//! signed command's counter against the durable reservation; once a counter passes its lower
//! half the keeper's thread extends it (to that counter plus [`COUNTER_RESERVE`]) while the loop
//! goes on. Only a counter beyond the durable reservation (a host that jumped ahead, or more than
//! half a reserve of commands during one write) makes the link's thread wait for the disk (never the FRI loop), because a
//! command must never be handled before its counter is on disk. So the disk is written once per
//! boot and once per half a reserve of signed commands, and a sync, which takes tens of
//! milliseconds on a loaded disk, never stalls the FRI cycle.

extern crate std;

use std::format;
use std::fs::File;
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::string::{String, ToString};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

/// Counters reserved ahead of the one that made a reservation necessary.
pub const COUNTER_RESERVE: u64 = 1024;

/// Longest wait for the disk in [`CounterKeeper::cover`]: a disk slower than this has failed.
pub const COVER_TIMEOUT: Duration = Duration::from_millis(500);

/// The keeper thread's stack (it formats one number and writes one file).
const STACK_BYTES: usize = 128 * 1024;

/// The reservation's file.
#[derive(Debug)]
pub struct CounterFile {
    path: PathBuf,
    saved: u64,
}

impl CounterFile {
    /// Reads the reservation in `dir` (0 when there is none yet); refuses a file that is not a
    /// counter rather than guess one.
    pub fn open(dir: &Path) -> io::Result<CounterFile> {
        std::fs::create_dir_all(dir)?;
        let path = dir.join("auth_counter");
        let saved = match std::fs::read_to_string(&path) {
            Ok(text) => text.trim().parse().map_err(|_| {
                io::Error::new(
                    io::ErrorKind::InvalidData,
                    format!(
                        "{}: not a counter; the appliance will not guess one (restore it or reset the link key)",
                        path.display()
                    ),
                )
            })?,
            Err(e) if e.kind() == io::ErrorKind::NotFound => 0,
            Err(e) => return Err(e),
        };
        Ok(CounterFile { path, saved })
    }

    /// The reservation saved.
    pub fn saved(&self) -> u64 {
        self.saved
    }

    /// Saves `reservation` (atomically: beside, synced, renamed) if it exceeds the saved one.
    pub fn save(&mut self, reservation: u64) -> io::Result<()> {
        if reservation <= self.saved {
            return Ok(());
        }
        let beside = self.path.with_extension("new");
        {
            let mut f = File::create(&beside)?;
            f.write_all(format!("{reservation}\n").as_bytes())?;
            f.sync_all()?;
        }
        std::fs::rename(&beside, &self.path)?;
        self.saved = reservation;
        Ok(())
    }
}

/// What the control loop and the keeper's thread share.
#[derive(Debug, Default)]
struct Shared {
    /// The reservation on disk.
    durable: AtomicU64,
    /// The reservation the loop asked for.
    wanted: AtomicU64,
    stop: AtomicBool,
    failure: Mutex<Option<String>>,
    failed: AtomicBool,
}

/// The reservation kept ahead of the accepted counters by a thread of its own; stopped when
/// dropped.
#[derive(Debug)]
pub struct CounterKeeper {
    shared: Arc<Shared>,
    floor: u64,
    thread: Option<JoinHandle<()>>,
}

impl CounterKeeper {
    /// Takes over `file`: makes its reservation plus [`COUNTER_RESERVE`] durable before
    /// returning (so the first commands after a start never wait), then starts the thread.
    pub fn start(mut file: CounterFile) -> io::Result<CounterKeeper> {
        let floor = file.saved();
        file.save(floor.saturating_add(COUNTER_RESERVE))?;
        let shared = Arc::new(Shared::default());
        shared.durable.store(file.saved(), Ordering::Release);
        shared.wanted.store(file.saved(), Ordering::Release);
        let keeper = Arc::clone(&shared);
        let thread = std::thread::Builder::new()
            .name("auth-counter".into())
            // Its stack is locked in memory with the rest of the process: keep it small.
            .stack_size(STACK_BYTES)
            .spawn(move || {
                while !keeper.stop.load(Ordering::Acquire) {
                    let wanted = keeper.wanted.load(Ordering::Acquire);
                    if wanted <= keeper.durable.load(Ordering::Acquire) {
                        std::thread::park_timeout(Duration::from_millis(100));
                        continue;
                    }
                    match file.save(wanted) {
                        Ok(()) => keeper.durable.store(wanted, Ordering::Release),
                        Err(e) => {
                            if let Ok(mut f) = keeper.failure.lock() {
                                f.get_or_insert(e.to_string());
                            }
                            keeper.failed.store(true, Ordering::Release);
                            return;
                        }
                    }
                }
            })?;
        Ok(CounterKeeper {
            shared,
            floor,
            thread: Some(thread),
        })
    }

    /// The reservation the last boot left: every counter up to it is refused.
    pub fn floor(&self) -> u64 {
        self.floor
    }

    /// The reservation on disk now.
    pub fn durable(&self) -> u64 {
        self.shared.durable.load(Ordering::Acquire)
    }

    /// Makes sure `counter` is covered by the reservation on disk before its command is handled:
    /// returns at once when it is (asking the thread to extend the reservation once `counter`
    /// passes its lower half), else waits for the thread to save it, at most [`COVER_TIMEOUT`].
    /// An error is the disk's.
    pub fn cover(&self, counter: u64) -> Result<(), String> {
        let durable = self.durable();
        if counter.saturating_add(COUNTER_RESERVE / 2) > durable {
            self.shared
                .wanted
                .fetch_max(counter.saturating_add(COUNTER_RESERVE), Ordering::AcqRel);
            if let Some(t) = &self.thread {
                t.thread().unpark();
            }
        }
        let waited = std::time::Instant::now();
        while counter > self.durable() {
            if let Some(e) = self.failure() {
                return Err(e);
            }
            if waited.elapsed() > COVER_TIMEOUT {
                return Err(format!(
                    "the disk did not save the counter within {} ms",
                    COVER_TIMEOUT.as_millis()
                ));
            }
            std::thread::sleep(Duration::from_micros(200));
        }
        Ok(())
    }

    /// Whether saving the reservation failed (one atomic load: the loop asks every cycle).
    pub fn failed(&self) -> bool {
        self.shared.failed.load(Ordering::Acquire)
    }

    /// The first disk error, once one happened.
    pub fn failure(&self) -> Option<String> {
        if !self.shared.failed.load(Ordering::Acquire) {
            return None;
        }
        self.shared.failure.lock().ok().and_then(|f| f.clone())
    }
}

impl Drop for CounterKeeper {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            t.thread().unpark();
            t.join().ok();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::vec::Vec;

    fn saved_in(dir: &Path) -> io::Result<u64> {
        CounterFile::open(dir).map(|f| f.saved())
    }

    fn started(dir: &Path) -> CounterKeeper {
        CounterKeeper::start(CounterFile::open(dir).unwrap_or_else(|e| panic!("{e}")))
            .unwrap_or_else(|e| panic!("{e}"))
    }

    fn dir(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("kerf-{name}-{}", std::process::id()));
        std::fs::remove_dir_all(&dir).ok();
        dir
    }

    #[test]
    fn a_start_reserves_ahead_of_the_last_boots_reservation_which_stays_the_floor() {
        let dir = dir("counter-start");
        let keeper = started(&dir);
        assert_eq!((keeper.floor(), keeper.durable()), (0, COUNTER_RESERVE));
        drop(keeper);
        assert_eq!(saved_in(&dir).ok(), Some(COUNTER_RESERVE));
        let keeper = started(&dir);
        assert_eq!(
            (keeper.floor(), keeper.durable()),
            (COUNTER_RESERVE, 2 * COUNTER_RESERVE)
        );
        drop(keeper);
        std::fs::write(dir.join("auth_counter"), "seven").unwrap_or_else(|e| panic!("{e}"));
        let e = CounterFile::open(&dir).expect_err("a corrupt counter");
        assert!(e.to_string().contains("not a counter"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn every_covered_counter_is_on_disk_and_the_reservation_moves_ahead_of_the_commands() {
        let dir = dir("counter-cover");
        let keeper = started(&dir);
        let mut seen = Vec::new();
        for counter in 1..=3 * COUNTER_RESERVE {
            keeper.cover(counter).unwrap_or_else(|e| panic!("{e}"));
            // Never a command handled with its counter beyond the disk's reservation.
            let on_disk = saved_in(&dir).unwrap_or_else(|e| panic!("{e}"));
            assert!(on_disk >= counter, "{counter} handled, {on_disk} on disk");
            seen.push(on_disk);
        }
        seen.dedup();
        // Extended in the background now and then (about once per half a reserve), not once
        // per command.
        let commands = 3 * COUNTER_RESERVE;
        assert!(
            seen.len() as u64 <= commands / (COUNTER_RESERVE / 4),
            "{} writes for {commands} commands",
            seen.len()
        );
        // A host that jumps far ahead waits for the disk, and is covered too.
        let jump = 100 * COUNTER_RESERVE;
        keeper.cover(jump).unwrap_or_else(|e| panic!("{e}"));
        assert!(saved_in(&dir).unwrap_or_else(|e| panic!("{e}")) >= jump);
        drop(keeper);
        std::fs::remove_dir_all(&dir).ok();
    }
}
