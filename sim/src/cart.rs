//! The cutting cart's I/O and spindle drive, served over Modbus TCP as a remote I/O coupler and a
//! VFD on one unit, with every fault injectable.
//!
//! Register map (the appliance's driver reads the same table, `appliance/src/cart_io.rs`):
//!
//! | table | address | meaning |
//! |---|---|---|
//! | discrete input | 0 | e-stop chain closed |
//! | discrete input | 1 | guard closed |
//! | discrete input | 2 | implant fixture clamped |
//! | discrete input | 3 | tool present |
//! | coil | 0 | spindle run (VFD enable) |
//! | holding register | 0 | spindle speed set-point, rpm / 10 |
//! | input register | 0 | spindle actual speed, rpm / 10 |
//! | input register | 1 | VFD status: bit 0 ready (no fault), bit 1 at speed, bit 2 overload/stall, bit 3 drive fault |
//!
//! The spindle follows its set-point with a first-order lag (time constant 150 ms by default) up
//! to the drive's capacity; a stall caps it at a fraction of the set-point; a drive fault stops
//! it. A coupler that has gone silent answers nothing (the client times out). Like a VFD set to
//! stop on communication loss, the drive clears its run command when no request has reached the
//! unit for [`Cart::comm_timeout_s`] (500 ms by default): a master that dies with the spindle
//! running (a `kill -9`, a power loss of the appliance) leaves it coasting down, not spinning; the
//! master must write the run coil again.

use std::future;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use tokio::net::TcpListener;
use tokio_modbus::prelude::{ExceptionCode, Request, Response};
use tokio_modbus::server::Service;
use tokio_modbus::server::tcp::{Server, accept_tcp_connection};

/// Discrete inputs.
pub const DI_ESTOP: u16 = 0;
/// Guard closed.
pub const DI_GUARD: u16 = 1;
/// Fixture clamped.
pub const DI_CLAMP: u16 = 2;
/// Tool present.
pub const DI_TOOL: u16 = 3;
/// Number of discrete inputs.
pub const DISCRETE_INPUTS: u16 = 4;
/// Spindle run coil.
pub const COIL_RUN: u16 = 0;
/// Speed set-point holding register (rpm / 10).
pub const HR_SPEED: u16 = 0;
/// Actual speed input register (rpm / 10).
pub const IR_SPEED: u16 = 0;
/// VFD status input register.
pub const IR_STATUS: u16 = 1;
/// Status bit: ready (no fault).
pub const STATUS_READY: u16 = 1 << 0;
/// Status bit: at speed.
pub const STATUS_AT_SPEED: u16 = 1 << 1;
/// Status bit: overload or stall.
pub const STATUS_STALL: u16 = 1 << 2;
/// Status bit: drive fault.
pub const STATUS_FAULT: u16 = 1 << 3;

/// The cart's state; tests and the command line change it to inject faults.
#[derive(Debug, Clone, PartialEq)]
pub struct Cart {
    /// E-stop chain, guard, clamp, tool (true: closed / healthy).
    pub inputs: [bool; 4],
    /// Spindle run command from the client.
    pub run: bool,
    /// Speed set-point, rpm.
    pub setpoint_rpm: u32,
    /// Actual speed, rpm.
    pub speed_rpm: f64,
    /// Spindle time constant, s.
    pub tau_s: f64,
    /// The drive reaches at most this fraction of the set-point (1: healthy; a stall or a weak
    /// drive below the at-speed band).
    pub capacity: f64,
    /// The drive reports a fault (and stops).
    pub drive_fault: bool,
    /// The coupler answers (false: the I/O link is lost).
    pub online: bool,
    /// At-speed band, fraction of the set-point.
    pub tolerance: f64,
    /// Requests may pause this long, s, before the drive drops its run command.
    pub comm_timeout_s: f64,
    last: Option<Instant>,
    /// When the unit last received a request.
    heard: Option<Instant>,
}

impl Default for Cart {
    fn default() -> Self {
        Self {
            inputs: [true; 4],
            run: false,
            setpoint_rpm: 0,
            speed_rpm: 0.0,
            tau_s: 0.15,
            capacity: 1.0,
            drive_fault: false,
            online: true,
            tolerance: 0.05,
            comm_timeout_s: 0.5,
            last: None,
            heard: None,
        }
    }
}

impl Cart {
    /// Advances the spindle to `now`; a run command whose master went silent for longer than
    /// the communication timeout ends when the timeout expired.
    pub fn advance(&mut self, now: Instant) {
        let tripped = self
            .heard
            .map(|t| t + std::time::Duration::from_secs_f64(self.comm_timeout_s.max(0.0)))
            .filter(|&trip| self.run && trip < now);
        if let Some(trip) = tripped {
            self.follow(trip.max(self.last.unwrap_or(trip)));
            self.run = false;
        }
        self.follow(now);
    }

    /// A request reached the unit at `now`.
    pub fn heard(&mut self, now: Instant) {
        self.advance(now);
        self.heard = Some(now);
    }

    /// The spindle's first-order lag toward its target, up to `now`.
    fn follow(&mut self, now: Instant) {
        let dt = self
            .last
            .map_or(0.0, |t| now.saturating_duration_since(t).as_secs_f64());
        self.last = Some(now);
        let target = if self.run && !self.drive_fault {
            f64::from(self.setpoint_rpm) * self.capacity
        } else {
            0.0
        };
        self.speed_rpm += (target - self.speed_rpm) * (dt / self.tau_s).min(1.0);
    }

    /// The VFD status word.
    pub fn status(&self) -> u16 {
        let set = f64::from(self.setpoint_rpm);
        let mut s = 0;
        if !self.drive_fault {
            s |= STATUS_READY;
        } else {
            s |= STATUS_FAULT;
        }
        let in_band = set > 0.0 && (self.speed_rpm - set).abs() <= self.tolerance * set;
        if self.run && in_band {
            s |= STATUS_AT_SPEED;
        }
        if self.run && self.capacity < 1.0 - self.tolerance {
            s |= STATUS_STALL;
        }
        s
    }
}

/// The Modbus service over a shared cart.
#[derive(Debug, Clone)]
pub struct CartService {
    cart: Arc<Mutex<Cart>>,
}

impl CartService {
    /// A service over `cart`.
    pub fn new(cart: Arc<Mutex<Cart>>) -> Self {
        Self { cart }
    }

    fn answer(&self, request: Request<'static>) -> Result<Option<Response>, ExceptionCode> {
        let mut cart = self
            .cart
            .lock()
            .map_err(|_| ExceptionCode::ServerDeviceFailure)?;
        cart.heard(Instant::now());
        if !cart.online {
            return Ok(None);
        }
        let range = |addr: u16, count: u16, size: u16| {
            (u32::from(addr) + u32::from(count) <= u32::from(size))
                .then_some(())
                .ok_or(ExceptionCode::IllegalDataAddress)
        };
        Ok(Some(match request {
            Request::ReadDiscreteInputs(addr, count) => {
                range(addr, count, DISCRETE_INPUTS)?;
                Response::ReadDiscreteInputs(
                    cart.inputs[addr as usize..(addr + count) as usize].to_vec(),
                )
            }
            Request::ReadCoils(addr, count) => {
                range(addr, count, 1)?;
                Response::ReadCoils(vec![cart.run])
            }
            Request::WriteSingleCoil(addr, value) => {
                range(addr, 1, 1)?;
                cart.run = value;
                Response::WriteSingleCoil(addr, value)
            }
            Request::ReadHoldingRegisters(addr, count) => {
                range(addr, count, 1)?;
                Response::ReadHoldingRegisters(vec![(cart.setpoint_rpm / 10) as u16])
            }
            Request::WriteSingleRegister(addr, value) => {
                range(addr, 1, 1)?;
                cart.setpoint_rpm = u32::from(value) * 10;
                Response::WriteSingleRegister(addr, value)
            }
            Request::ReadInputRegisters(addr, count) => {
                range(addr, count, 2)?;
                let words = [
                    (cart.speed_rpm.max(0.0) / 10.0).round() as u16,
                    cart.status(),
                ];
                Response::ReadInputRegisters(words[addr as usize..(addr + count) as usize].to_vec())
            }
            _ => return Err(ExceptionCode::IllegalFunction),
        }))
    }
}

impl Service for CartService {
    type Request = Request<'static>;
    type Response = Option<Response>;
    type Exception = ExceptionCode;
    type Future = future::Ready<Result<Self::Response, Self::Exception>>;

    fn call(&self, request: Self::Request) -> Self::Future {
        future::ready(self.answer(request))
    }
}

/// Serves `cart` on `listener` until the task is dropped.
pub async fn serve(listener: TcpListener, cart: Arc<Mutex<Cart>>) -> std::io::Result<()> {
    let server = Server::new(listener);
    let on_connected = |stream, address: SocketAddr| {
        let service = CartService::new(cart.clone());
        async move { accept_tcp_connection(stream, address, move |_| Ok(Some(service.clone()))) }
    };
    server.serve(&on_connected, |_| {}).await
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn a_running_drive_whose_master_goes_silent_stops_at_the_communication_timeout() {
        let t0 = Instant::now();
        let mut cart = Cart {
            run: true,
            setpoint_rpm: 10_000,
            ..Cart::default()
        };
        // A master exchanging every 10 ms for 1 s: the spindle reaches its speed and runs.
        for ms in (0..=1_000).step_by(10) {
            cart.heard(t0 + Duration::from_millis(ms));
        }
        assert!(cart.run && cart.speed_rpm > 9_900.0, "{cart:?}");
        // Silent for 400 ms: inside the timeout, still running.
        cart.advance(t0 + Duration::from_millis(1_400));
        assert!(cart.run);
        // Silent for 2 s: the run command ended at 1.5 s and the spindle coasted down since.
        cart.advance(t0 + Duration::from_millis(3_000));
        assert!(!cart.run);
        assert!(cart.speed_rpm < 1.0, "{}", cart.speed_rpm);
        // A master that comes back must command the run again.
        cart.heard(t0 + Duration::from_millis(3_010));
        assert!(!cart.run);
    }
}
