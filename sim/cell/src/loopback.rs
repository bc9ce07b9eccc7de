//! The simulated cell's processes on loopback, as `kerf demo` and the cross-process tests start
//! them: child processes killed when dropped, free loopback ports, a pseudo-terminal for the serial
//! link, and the command lines and appliance configuration for such a cell (FRI 2.7 at a 10 ms
//! cycle with a 100 ms robot timeout, both real-time loops at their priorities where the OS grants
//! them).

use std::io;
use std::path::PathBuf;
use std::process::Child;

use nix::pty::OpenptyResult;
use nix::sys::termios::{SetArg, cfmakeraw, tcgetattr, tcsetattr};

/// A child process, killed (and reaped) when dropped, whatever happened.
pub struct Running(pub Child);

impl Drop for Running {
    fn drop(&mut self) {
        self.0.kill().ok();
        self.0.wait().ok();
    }
}

/// A loopback port free at the time of asking (UDP or TCP).
pub fn free_port(udp: bool) -> io::Result<u16> {
    let address = if udp {
        std::net::UdpSocket::bind("127.0.0.1:0").and_then(|s| s.local_addr())
    } else {
        std::net::TcpListener::bind("127.0.0.1:0").and_then(|s| s.local_addr())
    };
    address.map(|a| a.port())
}

/// A pseudo-terminal pair standing in for a serial cable, its slave side in raw mode (bytes as
/// they are: no echo, no line editing, no newline translation), and the slave's path (the
/// appliance opens it as its serial port; the host talks on the master).
pub fn raw_pty() -> nix::Result<(OpenptyResult, PathBuf)> {
    let pty = nix::pty::openpty(None, None)?;
    let mut raw = tcgetattr(&pty.slave)?;
    cfmakeraw(&mut raw);
    tcsetattr(&pty.slave, SetArg::TCSANOW, &raw)?;
    let path = nix::unistd::ttyname(&pty.slave)?;
    Ok((pty, path))
}

/// The loopback ports of one cell.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CellPorts {
    /// Where the appliance's FRI client listens.
    pub fri: u16,
    /// Where the simulated controller sends from.
    pub robot: u16,
    /// The simulated cart's Modbus TCP server.
    pub cart: u16,
}

impl CellPorts {
    /// Three free ports.
    pub fn free() -> io::Result<CellPorts> {
        Ok(CellPorts {
            fri: free_port(true)?,
            robot: free_port(true)?,
            cart: free_port(false)?,
        })
    }

    /// The appliance's configuration file: `link` is its `[link]` transport line(s) (`tcp = ...`
    /// or `serial = ...`), the key file is `link.key` and the event log `log_dir`, both beside it.
    pub fn appliance_config(&self, link: &str, log_dir: &str) -> String {
        format!(
            "[link]\n{link}key_file = \"link.key\"\n\
             [fri]\nversion = \"2.7\"\nbind = \"127.0.0.1:{}\"\ncontroller = \"127.0.0.1:{}\"\n\
             realtime_priority = 80\nrealtime_required = false\n\
             [cart]\naddress = \"127.0.0.1:{}\"\n[log]\ndir = \"{log_dir}\"\n\
             [limits]\ncycle_ms = 10\nrobot_timeout_ms = 100\n",
            self.fri, self.robot, self.cart
        )
    }

    /// `kerf-sim cart`'s arguments, serving for `duration_s`.
    pub fn cart_args(&self, duration_s: u32) -> Vec<String> {
        [
            "cart",
            "--bind",
            &format!("127.0.0.1:{}", self.cart),
            "--duration-s",
            &duration_s.to_string(),
        ]
        .map(String::from)
        .to_vec()
    }

    /// `kerf-sim robot`'s arguments: the controller at a 10 ms period, in real time if granted,
    /// until its standard input closes (or `duration_s`), taking faults on it.
    pub fn robot_args(&self, duration_s: u32) -> Vec<String> {
        [
            "robot",
            "--bind",
            &format!("127.0.0.1:{}", self.robot),
            "--client",
            &format!("127.0.0.1:{}", self.fri),
            "--fri",
            "2.7",
            "--period-ms",
            "10",
            "--duration-s",
            &duration_s.to_string(),
            "--realtime-priority",
            "70",
            "--until-stdin-closes",
        ]
        .map(String::from)
        .to_vec()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_configuration_and_the_command_lines_name_the_same_ports() {
        let ports = CellPorts {
            fri: 30200,
            robot: 30201,
            cart: 5020,
        };
        let text = ports.appliance_config("tcp = \"127.0.0.1:0\"\n", "log");
        assert!(
            text.starts_with("[link]\ntcp = \"127.0.0.1:0\"\nkey_file"),
            "{text}"
        );
        assert!(text.contains("bind = \"127.0.0.1:30200\"\n"), "{text}");
        assert!(
            text.contains("controller = \"127.0.0.1:30201\"\n"),
            "{text}"
        );
        assert!(text.contains("address = \"127.0.0.1:5020\"\n"), "{text}");
        let robot = ports.robot_args(60);
        assert!(
            robot
                .windows(2)
                .any(|w| w == ["--client", "127.0.0.1:30200"])
        );
        assert!(robot.windows(2).any(|w| w == ["--bind", "127.0.0.1:30201"]));
        let cart = ports.cart_args(60);
        assert!(cart.windows(2).any(|w| w == ["--bind", "127.0.0.1:5020"]));
    }
}
