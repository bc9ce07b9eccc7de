//! The cart's I/O and spindle drive over Modbus TCP (a remote I/O coupler and a VFD on one unit;
//! the register map is published in `sim/src/cart.rs`, which serves it).
//!
//! Each cycle [`CartIo::exchange`] reads the four discrete inputs and the VFD's two input
//! registers, and writes the run coil and the speed set-point when they change. A failed exchange
//! is an error and the caller keeps the last inputs, whose age then trips the core's I/O timeout.

extern crate std;

use std::io;
use std::net::SocketAddr;
use std::time::Duration;

use tokio_modbus::client::sync::{self, Reader, Writer};

use crate::core::machine::{IoInputs, Outputs};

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
    written: Option<(bool, u16)>,
}

impl core::fmt::Debug for CartIo {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("CartIo")
            .field("written", &self.written)
            .finish()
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
        Ok(Self {
            context,
            written: None,
        })
    }

    /// Writes the spindle outputs (when changed), then reads the inputs, at `now_ms`.
    pub fn exchange(&mut self, outputs: &Outputs, now_ms: u64) -> Result<IoInputs, CartIoError> {
        let wanted = (
            outputs.spindle_enable,
            u16::try_from(outputs.spindle_rpm / 10).unwrap_or(u16::MAX),
        );
        if self.written != Some(wanted) {
            // Speed first, then run: the drive never runs at a stale set-point.
            link(self.context.write_single_register(0, wanted.1))?;
            link(self.context.write_single_coil(0, wanted.0))?;
            self.written = Some(wanted);
        }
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
