//! The simulated cell as separate processes on loopback, for tests that run a real cut: `kerf-sim
//! cart` and `kerf-sim robot` (both taking faults on their standard input), `kerf-appliance run`
//! with its kerf link on TCP or on a serial cable (a pseudo-terminal), and the host's link client.

use std::io::{BufRead, BufReader, Write};
use std::os::unix::fs::PermissionsExt;
use std::process::{ChildStdin, Command, Stdio};
use std::time::{Duration, Instant};

use kerf_appliance::event_log::{Entry, EventLog, LogLine};
use kerf_cell::loopback::CellPorts;
pub use kerf_cell::loopback::Running;
use kerf_host::link_client::Client;
use kerf_host::operate::{arm, reset_to_idle};
use kerf_protocol::link::LinkKey;
use kerf_protocol::link::message::{ApplianceState, HostMessage, Status};
use kerf_protocol::link::toolpath::QuantizedPoint;

use crate::binary;
use crate::noisy_link::{SerialCable, client_on, identity};
use kerf_sim::line::LineNoise;

/// The last `n` lines of an event log, one per line as the file holds them.
pub fn log_tail(lines: &[LogLine], n: usize) -> String {
    lines[lines.len().saturating_sub(n)..]
        .iter()
        .map(LogLine::to_string)
        .collect::<Vec<_>>()
        .join("\n")
}

/// The link key every test cell uses.
pub const KEY_HEX: &str = "5a5a5a5a5a5a5a5a5a5a5a5a5a5a5a5a5a5a5a5a5a5a5a5a5a5a5a5a5a5a5a5a";

/// The running cell.
pub struct Cell {
    /// Where the configuration, key and event log live.
    pub dir: tempfile::TempDir,
    /// The kerf link's TCP address, or the serial cable's path.
    pub address: String,
    /// The serial cable, when the link is on one.
    pub serial: Option<SerialCable>,
    /// The host's client, handshake done.
    pub client: Client,
    /// The cell's loopback ports (the appliance's FRI port, the controller's, the cart's).
    pub ports: CellPorts,
    cart: Running,
    robot: Running,
    appliance: Running,
}

fn stdin_of(child: &mut Running) -> &mut ChildStdin {
    child
        .0
        .stdin
        .as_mut()
        .unwrap_or_else(|| panic!("the child's standard input is not piped"))
}

impl Cell {
    /// Starts the cart, the appliance (10 ms FRI cycle, 100 ms robot timeout) and the robot, the
    /// simulators serving for 300 s, and connects the host.
    pub fn start() -> Cell {
        Cell::start_for(300)
    }

    /// [`Cell::start`] with the simulators serving for `seconds`.
    pub fn start_for(seconds: u32) -> Cell {
        Cell::start_with(seconds, None)
    }

    /// [`Cell::start_for`] with the kerf link on a serial cable (a pseudo-terminal at 115200 baud)
    /// instead of TCP.
    pub fn start_on_serial(seconds: u32) -> Cell {
        let cable = SerialCable::open().unwrap_or_else(|e| panic!("pseudo-terminal: {e}"));
        Cell::start_with(seconds, Some(cable))
    }

    /// The cell with the simulators serving for `seconds`, the link on `serial` or else on TCP.
    fn start_with(seconds: u32, serial: Option<SerialCable>) -> Cell {
        let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
        let ports = CellPorts::free().unwrap_or_else(|e| panic!("no free port: {e}"));
        let key = dir.path().join("link.key");
        std::fs::write(&key, format!("{KEY_HEX}\n")).unwrap_or_else(|e| panic!("{e}"));
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600))
            .unwrap_or_else(|e| panic!("{e}"));
        let config = dir.path().join("appliance.toml");
        let link = serial
            .as_ref()
            .map_or("tcp = \"127.0.0.1:0\"\n".to_string(), |c| {
                format!("serial = \"{}\"\nbaud = 115200\n", c.path.display())
            });
        std::fs::write(&config, ports.appliance_config(&link, "log"))
            .unwrap_or_else(|e| panic!("{e}"));
        let spawn = |command: &mut Command| {
            Running(
                command
                    .stdin(Stdio::piped())
                    .stdout(Stdio::null())
                    .spawn()
                    .unwrap_or_else(|e| panic!("{command:?}: {e}")),
            )
        };
        let cart = spawn(
            Command::new(binary("kerf-sim"))
                .args(ports.cart_args(seconds))
                .arg("--faults-from-stdin"),
        );
        let (appliance, address) = Cell::spawn_appliance(&config, serial.as_ref());
        let robot = spawn(Command::new(binary("kerf-sim")).args(ports.robot_args(seconds)));
        let client = Cell::connect_over(&address, serial.as_ref());
        Cell {
            dir,
            address,
            serial,
            client,
            ports,
            cart,
            robot,
            appliance,
        }
    }

    /// Starts `kerf-appliance run` on `config`; the process and its kerf link's TCP address (or
    /// the serial cable's path, once the appliance says it serves the link there).
    fn spawn_appliance(
        config: &std::path::Path,
        serial: Option<&SerialCable>,
    ) -> (Running, String) {
        let mut appliance = Running(
            Command::new(binary("kerf-appliance"))
                .arg("run")
                .arg("--config")
                .arg(config)
                .stdout(Stdio::piped())
                .stderr(if serial.is_some() {
                    Stdio::piped()
                } else {
                    Stdio::null()
                })
                .spawn()
                .unwrap_or_else(|e| panic!("kerf-appliance: {e}")),
        );
        let first_line = |out: &mut dyn std::io::Read| {
            let mut line = String::new();
            BufReader::new(out).read_line(&mut line).ok();
            line
        };
        if let Some(cable) = serial {
            let mut err = appliance
                .0
                .stderr
                .take()
                .unwrap_or_else(|| panic!("no stderr"));
            let line = first_line(&mut err);
            assert!(
                line.contains("serving the kerf link on"),
                "unexpected first line {line:?}"
            );
            // Whatever else it says is read and dropped, so that it never blocks on a full pipe.
            std::thread::spawn(move || std::io::copy(&mut err, &mut std::io::sink()));
            return (appliance, cable.path.display().to_string());
        }
        let line = appliance
            .0
            .stdout
            .take()
            .map(|mut out| first_line(&mut out))
            .unwrap_or_default();
        let address = line
            .trim()
            .strip_prefix("kerf link on tcp://")
            .unwrap_or_else(|| panic!("unexpected first line {line:?}"))
            .to_string();
        (appliance, address)
    }

    /// A new host connection to the appliance at `address` (TCP), or over `serial` when given,
    /// handshake done.
    fn connect_over(address: &str, serial: Option<&SerialCable>) -> Client {
        match serial {
            Some(cable) => {
                let clean = LineNoise::default();
                let (host_end, _) = cable
                    .connect(clean, clean, 0)
                    .unwrap_or_else(|e| panic!("serial cable: {e}"));
                let key = LinkKey::from_hex(KEY_HEX).unwrap_or_else(|e| panic!("{e:?}"));
                client_on(&host_end, key).unwrap_or_else(|e| panic!("{e}"))
            }
            None => Cell::connect(address),
        }
    }

    /// A new host connection to the appliance at `address`, handshake done.
    pub fn connect(address: &str) -> Client {
        let key = LinkKey::from_hex(KEY_HEX).unwrap_or_else(|e| panic!("{e:?}"));
        let mut client = Client::tcp(address, key).unwrap_or_else(|e| panic!("{e}"));
        client
            .handshake(identity())
            .unwrap_or_else(|e| panic!("{e}"));
        client
    }

    /// Names a fault to the cart (see `kerf-sim cart --faults-from-stdin`).
    pub fn cart_fault(&mut self, name: &str) {
        writeln!(stdin_of(&mut self.cart), "{name}").unwrap_or_else(|e| panic!("{e}"));
    }

    /// Names a fault to the robot controller (see `kerf-sim robot --until-stdin-closes`).
    pub fn robot_fault(&mut self, name: &str) {
        writeln!(stdin_of(&mut self.robot), "{name}").unwrap_or_else(|e| panic!("{e}"));
    }

    /// Sends heartbeats and polls the status every 50 ms until `done` holds for it; the status, or
    /// a panic naming the last one after `within`.
    pub fn wait_for(&mut self, within: Duration, done: impl Fn(&Status) -> bool) -> Status {
        let t0 = Instant::now();
        loop {
            self.client
                .request("the heartbeat", &HostMessage::Heartbeat { host_time_ms: 0 })
                .unwrap_or_else(|e| panic!("{e}"));
            let s = self.client.status().unwrap_or_else(|e| panic!("{e}"));
            if done(&s) {
                return s;
            }
            if t0.elapsed() >= within {
                self.fail(format!("waited {within:?}; last status {s:?}"));
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Resets until idle (or done with a plan before) and loads `points` as plan `plan_id` (the
    /// appliance then is `Loaded`).
    pub fn load(&mut self, plan_id: u32, points: &[QuantizedPoint]) {
        self.reset_until_idle();
        let parameters = kerf_sim::plans::parameters(4.0);
        let verdict =
            match self
                .client
                .send_plan(plan_id, &parameters, points, false, &mut |_, _| {})
            {
                Ok(v) => v,
                Err(e) => self.fail(e),
            };
        if verdict.rejection.is_some() {
            self.fail(format!("{verdict:?}"));
        }
    }

    /// Sends heartbeats and resets until the appliance is idle (or done with a plan before): the
    /// simulators connected, every cause cleared (at most 20 s).
    pub fn reset_until_idle(&mut self) {
        if let Err(e) = reset_to_idle(&mut self.client, Duration::from_secs(20)) {
            self.fail(e);
        }
    }

    /// Resets until idle and loads a 5 mm circle at the fixture as plan 1.
    pub fn load_circle(&mut self) {
        self.load(1, &kerf_sim::plans::circle(5.0, 0.0, None));
    }

    /// Arms the loaded plan `plan_id` once the controller's FRI application commands (the
    /// appliance then is `Armed`).
    pub fn arm_loaded(&mut self, plan_id: u32) {
        if let Err(e) = arm(&mut self.client, plan_id, Duration::from_secs(30)) {
            self.fail(e);
        }
    }

    /// Loads the 5 mm circle as plan 1 and arms it.
    pub fn arm(&mut self) {
        self.load_circle();
        self.arm_loaded(1);
    }

    /// Arms the 5 mm circle (see [`Cell::arm`]), starts it, and waits until the cutter is
    /// cutting; the plan's id.
    pub fn start_cutting(&mut self) -> u32 {
        self.arm();
        if let Err(e) = self
            .client
            .request("start", &HostMessage::Start { plan_id: 1 })
        {
            self.fail(e);
        }
        self.wait_for(Duration::from_secs(60), |s| {
            s.state == ApplianceState::Cutting || s.active_fault.is_some()
        });
        1
    }

    /// Panics with `what` and the event log's last lines (what latched, and when).
    pub fn fail(&self, what: impl std::fmt::Display) -> ! {
        let events = self.events();
        panic!(
            "{what}\nthe event log's last lines:\n{}",
            log_tail(&events, 20)
        )
    }

    /// The event log's lines so far, as data (a line the schema does not describe fails the test).
    pub fn events(&self) -> Vec<LogLine> {
        EventLog::read(&self.dir.path().join("log"))
            .unwrap_or_else(|e| panic!("the appliance's event log: {e}"))
    }

    /// Waits up to 3 s for `found` to find something in the event log, which the appliance writes
    /// on a thread of its own (a line can reach the disk after the status that reported it).
    pub fn await_log<T>(&self, found: impl Fn(&[LogLine]) -> Option<T>) -> Option<T> {
        let t0 = std::time::Instant::now();
        loop {
            let seen = found(&self.events());
            if seen.is_some() || t0.elapsed() > Duration::from_secs(3) {
                return seen;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// The first stall of the machine the event log recorded after line `from` (an
    /// [`Entry::Stall`]): the appliance's FRI loop answering late, or the controller's messages
    /// pausing. On this virtual machine the loop
    /// sometimes loses tens of milliseconds in the kernel with nothing of its own in flight,
    /// which the controller rightly counts as missed replies.
    pub fn stall_since(&self, from: usize) -> Option<LogLine> {
        self.events()
            .into_iter()
            .skip(from)
            .find(|l| matches!(l.event, Entry::Stall { .. }))
    }

    /// Closes the host's link (or unplugs the serial cable), waits `silent`, and connects again.
    pub fn reconnect_after(&mut self, silent: Duration) {
        self.client.close();
        if let Some(cable) = &self.serial {
            cable.disconnect();
        }
        std::thread::sleep(silent);
        self.client = Cell::connect_over(&self.address, self.serial.as_ref());
    }

    /// Kills the appliance process (SIGKILL: a power loss).
    pub fn kill_appliance(&mut self) {
        self.appliance.0.kill().ok();
        self.appliance.0.wait().ok();
    }

    /// Starts the appliance again on the same configuration, event log and counter, and connects
    /// the host to it.
    pub fn restart_appliance(&mut self) {
        let config = self.dir.path().join("appliance.toml");
        let (appliance, address) = Cell::spawn_appliance(&config, self.serial.as_ref());
        self.appliance = appliance;
        self.address = address;
        self.client = Cell::connect_over(&self.address, self.serial.as_ref());
    }

    /// The appliance's process id (for its memory and open files in `/proc`).
    pub fn appliance_pid(&self) -> u32 {
        self.appliance.0.id()
    }
}
