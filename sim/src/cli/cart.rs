//! `kerf-sim cart`: the cart's I/O and spindle drive on Modbus TCP, with faults at set times or
//! when a line on standard input names one (`--faults-from-stdin`: `estop`, `guard`, `clamp`,
//! `tool`, `stall`, `drive-fault`, `silent`), so a test can inject a fault in a given state.

use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use kerf_sim::cart::{Cart, DI_CLAMP, DI_ESTOP, DI_GUARD, DI_TOOL, serve};

/// When each fault starts, ms after the start (none: never).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, clap::Args)]
pub struct CartFaults {
    /// Open the e-stop chain at this time, ms.
    #[arg(long)]
    pub estop_at_ms: Option<u64>,
    /// Open the guard at this time, ms.
    #[arg(long)]
    pub guard_open_at_ms: Option<u64>,
    /// Release the implant fixture's clamp at this time, ms.
    #[arg(long)]
    pub clamp_released_at_ms: Option<u64>,
    /// Drop the tool-present signal at this time, ms.
    #[arg(long)]
    pub tool_missing_at_ms: Option<u64>,
    /// Stall the spindle (half its speed under load) at this time, ms.
    #[arg(long)]
    pub stall_at_ms: Option<u64>,
    /// Fault the spindle drive at this time, ms.
    #[arg(long)]
    pub drive_fault_at_ms: Option<u64>,
    /// Silence the I/O coupler at this time, ms.
    #[arg(long)]
    pub silent_at_ms: Option<u64>,
}

/// The names `--faults-from-stdin` takes, in the order of [`CartFaults`]' fields.
pub const FAULT_NAMES: [&str; 7] = [
    "estop",
    "guard",
    "clamp",
    "tool",
    "stall",
    "drive-fault",
    "silent",
];

impl CartFaults {
    /// Starts the fault called `name` at `elapsed_ms` (unless it is due earlier already).
    pub fn trigger(&mut self, name: &str, elapsed_ms: u64) -> Result<(), String> {
        let at = match name {
            "estop" => &mut self.estop_at_ms,
            "guard" => &mut self.guard_open_at_ms,
            "clamp" => &mut self.clamp_released_at_ms,
            "tool" => &mut self.tool_missing_at_ms,
            "stall" => &mut self.stall_at_ms,
            "drive-fault" => &mut self.drive_fault_at_ms,
            "silent" => &mut self.silent_at_ms,
            other => {
                return Err(format!(
                    "unknown fault {other:?}; one of {}",
                    FAULT_NAMES.join(", ")
                ));
            }
        };
        *at = Some(at.map_or(elapsed_ms, |t| t.min(elapsed_ms)));
        Ok(())
    }

    /// Applies the faults due by `elapsed_ms` to `cart` (each once, from its time on).
    fn apply(&self, elapsed_ms: u64, cart: &mut Cart) {
        let due = |t: Option<u64>| t.is_some_and(|t| elapsed_ms >= t);
        for (at, input) in [
            (self.estop_at_ms, DI_ESTOP),
            (self.guard_open_at_ms, DI_GUARD),
            (self.clamp_released_at_ms, DI_CLAMP),
            (self.tool_missing_at_ms, DI_TOOL),
        ] {
            if due(at) {
                cart.inputs[usize::from(input)] = false;
            }
        }
        if due(self.stall_at_ms) {
            cart.capacity = 0.5;
        }
        if due(self.drive_fault_at_ms) {
            cart.drive_fault = true;
        }
        if due(self.silent_at_ms) {
            cart.online = false;
        }
    }
}

/// Serves a healthy cart on `bind` for `duration`, injecting `faults` at their times, and with
/// `from_stdin` each fault a line on standard input names, when it is read.
pub fn run(
    bind: SocketAddr,
    faults: CartFaults,
    from_stdin: bool,
    duration: Duration,
) -> Result<(), String> {
    let start = Instant::now();
    let faults = Arc::new(Mutex::new(faults));
    if from_stdin {
        let faults = Arc::clone(&faults);
        std::thread::spawn(move || {
            use std::io::BufRead;
            for line in std::io::stdin().lock().lines().map_while(Result::ok) {
                let elapsed = start.elapsed().as_millis() as u64;
                let triggered = faults
                    .lock()
                    .map_err(|e| e.to_string())
                    .and_then(|mut f| f.trigger(line.trim(), elapsed));
                match triggered {
                    Ok(()) => println!("fault {} at {elapsed} ms", line.trim()),
                    Err(e) => eprintln!("kerf-sim cart: {e}"),
                }
            }
        });
    }
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| format!("cannot start the I/O runtime: {e}"))?;
    runtime.block_on(async move {
        let listener = tokio::net::TcpListener::bind(bind)
            .await
            .map_err(|e| format!("cannot serve Modbus TCP on {bind}: {e}"))?;
        println!(
            "cart I/O on Modbus TCP at {bind} for {:.0} s",
            duration.as_secs_f64()
        );
        let cart = Arc::new(Mutex::new(Cart::default()));
        let server = tokio::spawn(serve(listener, cart.clone()));
        while start.elapsed() < duration {
            let due = faults.lock().map(|f| *f);
            if let (Ok(mut c), Ok(f)) = (cart.lock(), due) {
                f.apply(start.elapsed().as_millis() as u64, &mut c);
            }
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
        server.abort();
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_fault_starts_at_its_time() {
        let faults = CartFaults {
            estop_at_ms: Some(10),
            stall_at_ms: Some(20),
            silent_at_ms: Some(30),
            ..Default::default()
        };
        let mut cart = Cart::default();
        faults.apply(9, &mut cart);
        assert_eq!(cart, Cart::default());
        faults.apply(10, &mut cart);
        assert!(!cart.inputs[usize::from(DI_ESTOP)] && cart.inputs[usize::from(DI_GUARD)]);
        faults.apply(25, &mut cart);
        assert_eq!(cart.capacity, 0.5);
        assert!(cart.online);
        faults.apply(30, &mut cart);
        assert!(!cart.online && !cart.drive_fault);
    }

    #[test]
    fn a_fault_named_on_standard_input_starts_when_read() {
        let mut faults = CartFaults::default();
        for name in FAULT_NAMES {
            faults.trigger(name, 40).unwrap_or_else(|e| panic!("{e}"));
        }
        let mut cart = Cart::default();
        faults.apply(39, &mut cart);
        assert_eq!(cart, Cart::default());
        faults.apply(40, &mut cart);
        assert!(cart.inputs.iter().take(4).all(|i| !i));
        assert!(cart.drive_fault && !cart.online && cart.capacity == 0.5);
        assert!(faults.trigger("smoke", 50).is_err());
    }
}
