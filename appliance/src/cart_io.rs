//! The cart's I/O and spindle drive over Modbus TCP (a remote I/O coupler and a VFD on one unit;
//! the register map is published in `sim/src/cart.rs`, which serves it).
//!
//! Each cycle [`CartIo::exchange`] writes the speed set-point and the run coil, then reads the four
//! discrete inputs and the VFD's two input registers. The outputs are written every cycle, not only
//! when they change: another master on the bus that switches the drive is overruled within a cycle
//! (and the core latches what the drive did meanwhile). A failed exchange is an error and the caller
//! keeps the last inputs, whose age then trips the core's I/O timeout.
//!
//! [`CartLink`] runs the exchange on a thread of its own at the FRI cycle, as a fieldbus master
//! does: the control loop publishes its outputs and reads the latest inputs without waiting for
//! a Modbus round trip (which on a loaded machine can take longer than the cycle), and without a
//! lock: the process image is a few atomic words (the inputs behind a sequence counter that the
//! reader checks, a seqlock), so the real-time loop never waits for the cart's thread. The
//! spindle command reaches the drive within one cycle plus one exchange. A loop that stops
//! publishing for ten exchanges (stuck) gets the spindle written off by the cart's thread.

extern crate std;

use std::io;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering, fence};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use tokio_modbus::client::sync::{self, Reader, Writer};

use crate::core::interface::{IoInputs, Outputs};

/// Discrete inputs: e-stop chain, guard, clamp, tool (in that order from address 0).
const DISCRETE_INPUTS: u16 = 4;
/// Input registers: actual speed (rpm / 10), VFD status.
const INPUT_REGISTERS: u16 = 2;
/// VFD status: ready (no fault).
const STATUS_READY: u16 = 1 << 0;
/// VFD status: drive fault.
const STATUS_FAULT: u16 = 1 << 3;

/// Why an exchange failed.
#[derive(Debug)]
pub enum CartIoError {
    /// The connection failed or timed out.
    Link(std::string::String),
    /// The coupler answered with a Modbus exception.
    Exception(std::string::String),
}

impl core::fmt::Display for CartIoError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            CartIoError::Link(e) => write!(f, "cart I/O link: {e}"),
            CartIoError::Exception(e) => write!(f, "cart I/O coupler refused: {e}"),
        }
    }
}

impl std::error::Error for CartIoError {}

/// The Modbus client.
pub struct CartIo {
    context: sync::Context,
}

impl core::fmt::Debug for CartIo {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("CartIo").finish_non_exhaustive()
    }
}

fn link<T>(r: tokio_modbus::Result<T>) -> Result<T, CartIoError> {
    use std::string::ToString;
    match r {
        Ok(Ok(v)) => Ok(v),
        Ok(Err(e)) => Err(CartIoError::Exception(e.to_string())),
        Err(e) => Err(CartIoError::Link(e.to_string())),
    }
}

impl CartIo {
    /// Connects to the coupler at `address`; every transaction times out after `timeout`.
    pub fn connect(address: SocketAddr, timeout: Duration) -> io::Result<Self> {
        let mut context = sync::tcp::connect_with_timeout(address, Some(timeout))?;
        context.set_timeout(timeout);
        Ok(Self { context })
    }

    /// Writes the spindle outputs, then reads the inputs, at `now_ms`.
    pub fn exchange(&mut self, outputs: &Outputs, now_ms: u64) -> Result<IoInputs, CartIoError> {
        let speed = u16::try_from(outputs.spindle_rpm / 10).unwrap_or(u16::MAX);
        // Speed first, then run: the drive never runs at a stale set-point.
        link(self.context.write_single_register(0, speed))?;
        link(self.context.write_single_coil(0, outputs.spindle_enable))?;
        let inputs = link(self.context.read_discrete_inputs(0, DISCRETE_INPUTS))?;
        let registers = link(self.context.read_input_registers(0, INPUT_REGISTERS))?;
        let (Some(&speed), Some(&status)) = (registers.first(), registers.get(1)) else {
            return Err(CartIoError::Exception("short register read".into()));
        };
        let at = |i: usize| inputs.get(i).copied().unwrap_or(false);
        Ok(IoInputs {
            estop_closed: at(0),
            guard_closed: at(1),
            clamped: at(2),
            tool_present: at(3),
            spindle_drive_ok: status & STATUS_READY != 0 && status & STATUS_FAULT == 0,
            spindle_rpm: u32::from(speed) * 10,
            received_ms: Some(now_ms),
        })
    }
}

/// Exchanges without a new publication from the loop after which the cart's thread writes the
/// spindle off (the loop is stuck: nothing else would stop the drive).
const WATCHDOG_EXCHANGES: u32 = 10;

/// How long a Modbus transaction may take before the exchange counts as failed.
const CART_TIMEOUT: Duration = Duration::from_millis(40);
/// How long after a failed connection attempt the next one is made (a connection that dropped
/// is tried again at once: waiting would age the inputs past the core's I/O timeout).
const CART_RETRY: Duration = Duration::from_millis(200);

/// The process image shared by the loop and the cart's thread, in atomic words only.
#[derive(Debug, Default)]
struct Image {
    /// The outputs: the spindle enable in bit 32, the speed set-point (rpm) below.
    outputs: AtomicU64,
    /// How many times the loop published its outputs (the cart thread's watchdog).
    published: AtomicU64,
    /// Even when the inputs are whole, odd while the cart's thread writes them.
    sequence: AtomicU64,
    /// The inputs' signals and speed ([`pack_inputs`]).
    inputs: AtomicU64,
    /// When the inputs were read, ms.
    received_ms: AtomicU64,
}

const ENABLE_BIT: u64 = 1 << 32;
/// The inputs word: one bit per signal, bit 5 when any inputs were read, the speed above.
const SIGNALS: u32 = 6;

fn pack_outputs(outputs: &Outputs) -> u64 {
    u64::from(outputs.spindle_rpm)
        | if outputs.spindle_enable {
            ENABLE_BIT
        } else {
            0
        }
}

fn pack_inputs(io: &IoInputs) -> u64 {
    let bits = [
        io.estop_closed,
        io.guard_closed,
        io.clamped,
        io.tool_present,
        io.spindle_drive_ok,
        true,
    ];
    let signals = bits
        .iter()
        .enumerate()
        .fold(0u64, |acc, (k, on)| acc | (u64::from(*on) << k));
    signals | (u64::from(io.spindle_rpm) << SIGNALS)
}

fn unpack_inputs(word: u64, received_ms: u64) -> Option<IoInputs> {
    let bit = |k: u32| word & (1 << k) != 0;
    bit(5).then(|| IoInputs {
        estop_closed: bit(0),
        guard_closed: bit(1),
        clamped: bit(2),
        tool_present: bit(3),
        spindle_drive_ok: bit(4),
        spindle_rpm: u32::try_from(word >> SIGNALS).unwrap_or(u32::MAX),
        received_ms: Some(received_ms),
    })
}

impl Image {
    fn outputs(&self) -> Outputs {
        let word = self.outputs.load(Ordering::Acquire);
        Outputs {
            spindle_enable: word & ENABLE_BIT != 0,
            spindle_rpm: (word & 0xffff_ffff) as u32,
            joints: None,
            answer: false,
            state: kerf_protocol::link::message::ApplianceState::Fault,
        }
    }

    /// The cart's thread publishes what it read.
    fn publish(&self, io: &IoInputs) {
        let s = self.sequence.fetch_add(1, Ordering::Relaxed);
        fence(Ordering::Release);
        self.inputs.store(pack_inputs(io), Ordering::Relaxed);
        self.received_ms
            .store(io.received_ms.unwrap_or(0), Ordering::Relaxed);
        self.sequence.store(s.wrapping_add(2), Ordering::Release);
    }

    /// The inputs last published, if a whole set could be read in a few tries (never waits).
    fn read(&self) -> Option<IoInputs> {
        for _ in 0..4 {
            let before = self.sequence.load(Ordering::Acquire);
            if before % 2 == 1 {
                continue;
            }
            let word = self.inputs.load(Ordering::Relaxed);
            let received_ms = self.received_ms.load(Ordering::Relaxed);
            fence(Ordering::Acquire);
            if self.sequence.load(Ordering::Relaxed) == before {
                return unpack_inputs(word, received_ms);
            }
        }
        None
    }
}

/// The cart exchanged each cycle on its own thread; stopped when dropped.
pub struct CartLink {
    image: Arc<Image>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl CartLink {
    /// Starts exchanging with the coupler at `address` every `cycle`, with `received_ms` on the
    /// clock that started at `clock`, beginning with `outputs`; connects and reconnects by itself.
    pub fn spawn(
        address: SocketAddr,
        cycle: Duration,
        clock: Instant,
        outputs: Outputs,
    ) -> io::Result<CartLink> {
        let image = Arc::new(Image::default());
        image
            .outputs
            .store(pack_outputs(&outputs), Ordering::Release);
        let stop = Arc::new(AtomicBool::new(false));
        let (shared, stopping) = (Arc::clone(&image), Arc::clone(&stop));
        let thread = std::thread::Builder::new()
            .name("cart-io".into())
            .spawn(move || {
                let mut cart: Option<CartIo> = None;
                let mut tried: Option<Instant> = None;
                let mut tick = Instant::now();
                let (mut seen, mut unchanged) = (u64::MAX, 0u32);
                while !stopping.load(Ordering::Relaxed) {
                    if cart.is_none() && tried.is_none_or(|t| t.elapsed() >= CART_RETRY) {
                        tried = Some(Instant::now());
                        cart = CartIo::connect(address, CART_TIMEOUT).ok();
                    }
                    let published = shared.published.load(Ordering::Acquire);
                    unchanged = if published == seen { unchanged + 1 } else { 0 };
                    seen = published;
                    if let Some(c) = cart.as_mut() {
                        let mut outputs = shared.outputs();
                        if unchanged >= WATCHDOG_EXCHANGES {
                            // The loop stopped publishing: the spindle stops.
                            outputs.spindle_enable = false;
                            outputs.spindle_rpm = 0;
                        }
                        match c.exchange(&outputs, clock.elapsed().as_millis() as u64) {
                            Ok(io) => shared.publish(&io),
                            Err(_) => {
                                // Reconnect in this cycle's slot, not after the retry delay.
                                cart = None;
                                tried = None;
                            }
                        }
                    }
                    tick += cycle;
                    match tick.checked_duration_since(Instant::now()) {
                        Some(wait) => std::thread::sleep(wait),
                        // Late: the next exchange is a cycle from now, not a burst.
                        None => tick = Instant::now(),
                    }
                }
            })?;
        Ok(CartLink {
            image,
            stop,
            thread: Some(thread),
        })
    }

    /// Publishes this cycle's outputs; the inputs last read (`None`: none yet, or being written
    /// just now: the caller keeps the last ones). Never waits.
    pub fn exchange(&self, outputs: &Outputs) -> Option<IoInputs> {
        self.image
            .outputs
            .store(pack_outputs(outputs), Ordering::Release);
        self.image.published.fetch_add(1, Ordering::Release);
        self.image.read()
    }
}

impl Drop for CartLink {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            t.join().ok();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_process_image_carries_every_input_and_output_through_its_atomic_words() {
        let image = Image::default();
        assert_eq!(image.read(), None, "nothing read yet");
        let io = IoInputs {
            estop_closed: true,
            guard_closed: false,
            clamped: true,
            tool_present: false,
            spindle_drive_ok: true,
            spindle_rpm: 29_990,
            received_ms: Some(123_456_789),
        };
        image.publish(&io);
        assert_eq!(image.read(), Some(io));
        let outputs = Outputs {
            spindle_enable: true,
            spindle_rpm: 30_000,
            joints: None,
            answer: false,
            state: kerf_protocol::link::message::ApplianceState::Fault,
        };
        image
            .outputs
            .store(pack_outputs(&outputs), Ordering::Release);
        let back = image.outputs();
        assert_eq!((back.spindle_enable, back.spindle_rpm), (true, 30_000));
    }
}
