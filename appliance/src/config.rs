//! The process's configuration file (TOML): the links' addresses, the FRI version, the key file,
//! where the event log lives, and the cell's limits over their defaults.
//!
//! ```toml
//! [link]
//! tcp = "127.0.0.1:7878"        # the kerf link on TCP (loopback unless configured)
//! # bind_all_interfaces = true  # needed to serve on 0.0.0.0 or [::]: every network the cart is on
//! serial = "/dev/ttyUSB0"       # and/or on a serial port
//! baud = 115200
//! key_file = "link.key"         # 64 hex digits, mode 0600 or stricter
//!
//! [fri]
//! version = "2.7"               # or "1.15", as the controller's FRI
//! bind = "127.0.0.1:30200"      # the port the controller sends to
//! controller = "172.31.1.147:30200" # the controller's address and FRI port: nothing else is heard
//! realtime_priority = 80        # memory locked, the FRI loop at SCHED_FIFO 80 (1-99); omitted: neither
//! realtime_required = true      # refuse to start without it (the default); false: run, and log it
//!
//! [cart]
//! address = "127.0.0.1:5020"    # the I/O coupler and spindle drive (Modbus TCP)
//!
//! [log]
//! dir = "/var/lib/kerf"         # events.log (append-only) and auth_counter
//!
//! [limits]                      # any of these; the rest keep their defaults
//! envelope_min_mm = [300.0, -400.0, -100.0]
//! envelope_max_mm = [900.0, 400.0, 600.0]
//! cutter_radius_mm = 1.0
//! tool_id = 1                   # the mounted tool, as plans name it
//! tool_tip_mm = [104.0, 0.0, 110.0] # its tip in the flange frame (kerf calibrate tcp)
//! tool_axis = [0.866, 0.0, 0.5] # its cutter's direction there, from spindle to tip (with tool_tip_mm)
//! # tool_length_mm = 150.0      # instead of both: a tool on the flange's axis
//! fixture_mm = [620.0, 0.0, 150.0] # the implant on its fixture, Base frame: the ready posture is over it
//! # ready_deg = [-46.7, 68.0, 68.3, -71.4, 0.4, 71.7, -93.3] # or the ready posture itself
//! tool_tip_tolerance_mm = 0.5   # a plan's tool tip may lie this far from it
//! max_turn_deg_s = 30.0         # fastest the tool axis turns along the path
//! ```
//!
//! Relative paths are read from the configuration file's directory. Unknown keys are errors (a
//! misspelt limit must not silently keep its default).

extern crate std;

use std::format;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::string::String;

use kerf_protocol::fri::FriVersion;
use nalgebra::Point3;
use serde::Deserialize;

use crate::core::kinematics::{JOINTS, POSITION_LIMIT_DEG};
use crate::core::limits::{FIXTURE_MM, Limits, mount};
#[cfg(test)]
use crate::core::ready_posture::READY_HEIGHT_MM;
use crate::core::ready_posture::ready_posture;

/// The kerf link's endpoints and key.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkConfig {
    /// TCP address to serve the link on.
    pub tcp: Option<SocketAddr>,
    /// Serial port to serve the link on.
    pub serial: Option<PathBuf>,
    /// Serial baud rate.
    #[serde(default = "default_baud")]
    pub baud: u32,
    /// Whether `tcp` may be an unspecified address (`0.0.0.0` or `[::]`): every network the cart is
    /// on, which needs saying explicitly.
    #[serde(default)]
    pub bind_all_interfaces: bool,
    /// The link key file.
    pub key_file: PathBuf,
}

fn default_baud() -> u32 {
    115_200
}

/// The FRI client.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FriConfig {
    /// `"1.15"` or `"2.7"`.
    pub version: String,
    /// The address the controller sends to.
    pub bind: SocketAddr,
    /// The controller's address and FRI port: monitoring messages from anywhere else are dropped.
    pub controller: SocketAddr,
    /// The FRI loop's real-time (SCHED_FIFO) priority, 1 to 99, with the process's memory locked
    /// (`crate::realtime`); `None` leaves both to the OS's defaults.
    pub realtime_priority: Option<u8>,
    /// Whether the process refuses to start when the OS does not grant them (otherwise
    /// it runs at normal priority and the event log says so).
    #[serde(default = "default_realtime_required")]
    pub realtime_required: bool,
}

fn default_realtime_required() -> bool {
    true
}

/// The cart's I/O coupler.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CartConfig {
    /// Its Modbus TCP address.
    pub address: SocketAddr,
}

/// Where the event log and the authentication counter live.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LogConfig {
    /// The directory.
    pub dir: PathBuf,
}

/// Overrides of [`Limits`]' defaults.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LimitsConfig {
    /// Work envelope, minimum corner, base frame, mm.
    pub envelope_min_mm: Option<[f64; 3]>,
    /// Work envelope, maximum corner, base frame, mm.
    pub envelope_max_mm: Option<[f64; 3]>,
    /// Largest tool-axis tilt from the base's +z, degrees.
    pub max_tilt_deg: Option<f64>,
    /// Largest cut depth, mm.
    pub max_depth_mm: Option<f64>,
    /// Allowed cutting feed, mm/s (range).
    pub feed_mm_s: Option<[f64; 2]>,
    /// Allowed spindle speed, rpm (range).
    pub spindle_rpm: Option<[u32; 2]>,
    /// The mounted cutter's radius, mm.
    pub cutter_radius_mm: Option<f64>,
    /// Flange to cutter tip along the flange's z axis, mm (a tool on the flange's axis).
    pub tool_length_mm: Option<f64>,
    /// The cutter tip in the flange frame, mm (the pivot calibration's, `kerf calibrate tcp`);
    /// instead of `tool_length_mm`, with `tool_axis`.
    pub tool_tip_mm: Option<[f64; 3]>,
    /// The cutter's direction in the flange frame, from the spindle toward the tip (the mount's
    /// drawing); with `tool_tip_mm`.
    pub tool_axis: Option<[f64; 3]>,
    /// Where the fixture holds the implant, Base frame, mm: the ready posture holds the tip 50 mm
    /// above it with the tool axis vertical.
    pub fixture_mm: Option<[f64; 3]>,
    /// The ready posture itself, degrees, instead of the one searched for the tool and fixture.
    pub ready_deg: Option<[f64; JOINTS]>,
    /// The mounted tool's identifier, as plans name it.
    pub tool_id: Option<u32>,
    /// How far a plan's tool tip may lie from the configured one, mm.
    pub tool_tip_tolerance_mm: Option<f64>,
    /// The loop's nominal cycle, ms (the motion's step is the controller's).
    pub cycle_ms: Option<u32>,
    /// Accepted range of the controller's `sendPeriod x receiveMultiplier`, ms.
    pub command_step_ms: Option<[u32; 2]>,
    /// Host heartbeat timeout, ms.
    pub host_heartbeat_timeout_ms: Option<u32>,
    /// Cart I/O timeout, ms.
    pub io_timeout_ms: Option<u32>,
    /// FRI monitoring timeout, ms.
    pub robot_timeout_ms: Option<u32>,
    /// Plan points validated per control cycle.
    pub validation_points_per_cycle: Option<u32>,
    /// Fastest the tool axis turns along the path, degrees/s.
    pub max_turn_deg_s: Option<f64>,
}

/// The whole file.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// The kerf link.
    pub link: LinkConfig,
    /// The FRI client.
    pub fri: FriConfig,
    /// The cart's I/O.
    pub cart: CartConfig,
    /// The event log.
    pub log: LogConfig,
    /// Limit overrides.
    #[serde(default)]
    pub limits: LimitsConfig,
}

impl Config {
    /// Reads and checks the file at `path`; relative paths in it become relative to its directory.
    pub fn read(path: &Path) -> Result<Config, String> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| format!("cannot read configuration {}: {e}", path.display()))?;
        let mut config: Config =
            toml::from_str(&text).map_err(|e| format!("configuration {}: {e}", path.display()))?;
        let base = path.parent().unwrap_or(Path::new("."));
        for p in [&mut config.link.key_file, &mut config.log.dir] {
            if p.is_relative() {
                *p = base.join(&*p);
            }
        }
        if let Some(s) = config.link.serial.as_mut().filter(|s| s.is_relative()) {
            *s = base.join(&*s);
        }
        if let Some(tcp) = config.link.tcp
            && tcp.ip().is_unspecified()
            && !config.link.bind_all_interfaces
        {
            return Err(format!(
                "configuration {}: [link] tcp = \"{tcp}\" serves the kerf link on every network the cart is on; name one address (the planning laptop's network), or set bind_all_interfaces = true to mean it",
                path.display()
            ));
        }
        if config.link.tcp.is_none() && config.link.serial.is_none() {
            return Err(format!(
                "configuration {}: [link] names neither `tcp` nor `serial`: the host could not reach the appliance",
                path.display()
            ));
        }
        config.fri_version()?;
        if config
            .fri
            .realtime_priority
            .is_some_and(|p| !(1..=99).contains(&p))
        {
            return Err(format!(
                "configuration {}: [fri] realtime_priority must be 1 to 99 (SCHED_FIFO)",
                path.display()
            ));
        }
        config.limits()?;
        Ok(config)
    }

    /// The configured FRI version.
    pub fn fri_version(&self) -> Result<FriVersion, String> {
        match self.fri.version.as_str() {
            "1.15" | "1" => Ok(FriVersion::V1),
            "2.7" | "2" => Ok(FriVersion::V2),
            other => Err(format!(
                "[fri] version {other:?}: \"1.15\" or \"2.7\", as the robot controller's FRI"
            )),
        }
    }

    /// The limits: the defaults with the file's overrides, checked for sense.
    pub fn limits(&self) -> Result<Limits, String> {
        let mut l = Limits::default();
        let o = &self.limits;
        // Each override that is present replaces its default.
        macro_rules! take {
            ($($field:ident),*) => {
                $(if let Some(v) = o.$field {
                    l.$field = v;
                })*
            };
        }
        take!(
            envelope_min_mm,
            envelope_max_mm,
            max_tilt_deg,
            max_depth_mm,
            feed_mm_s,
            spindle_rpm,
            cutter_radius_mm,
            cycle_ms,
            command_step_ms,
            host_heartbeat_timeout_ms,
            io_timeout_ms,
            robot_timeout_ms,
            validation_points_per_cycle,
            tool_id,
            tool_tip_tolerance_mm,
            max_turn_deg_s
        );
        let bad = |what: &str| Err(format!("[limits] {what}"));
        let tool = match (o.tool_length_mm, o.tool_tip_mm, o.tool_axis) {
            (Some(_), Some(_), _) => return bad("give tool_length_mm or tool_tip_mm, not both"),
            (Some(_), None, Some(_)) => {
                return bad(
                    "tool_axis goes with tool_tip_mm; tool_length_mm is on the flange's axis",
                );
            }
            (None, Some(_), None) | (None, None, Some(_)) => {
                return bad(
                    "give tool_tip_mm and tool_axis together: where the cutter tip is in the flange frame and which way the cutter points",
                );
            }
            (Some(z), None, None) => Some(([0.0, 0.0, z], [0.0, 0.0, 1.0])),
            (None, Some(tip), Some(axis)) => Some((tip, axis)),
            (None, None, None) => None,
        };
        if let Some((tip, axis)) = tool {
            if !tip.iter().chain(&axis).all(|v| v.is_finite()) || tip[2] <= 0.0 {
                return bad(
                    "the tool tip and axis must be finite, the tip beyond the flange (z > 0)",
                );
            }
            l.flange_to_tcp = mount(tip, axis)
                .ok_or_else(|| String::from("[limits] tool_axis must not be zero"))?;
        }
        l.ready = match (o.ready_deg, o.fixture_mm) {
            (Some(_), Some(_)) => return bad("give fixture_mm or ready_deg, not both"),
            (Some(deg), None) => deg.map(f64::to_radians),
            (None, fixture) if tool.is_some() || fixture.is_some() => {
                let at = fixture.unwrap_or(FIXTURE_MM);
                if !at.iter().all(|v| v.is_finite()) {
                    return bad("fixture_mm must be finite");
                }
                ready_posture(&l.flange_to_tcp, &Point3::from(at))
                    .ok_or_else(|| {
                        format!(
                            "[limits] no posture holds the tool's tip above fixture_mm {at:?} with its axis vertical: check the fixture's position and the tool"
                        )
                    })?
                    .0
            }
            (None, _) => l.ready,
        };
        let margin = |k: usize| (POSITION_LIMIT_DEG[k] - l.joint_margin_deg).to_radians();
        if !(0..JOINTS).all(|k| l.ready[k].abs() < margin(k)) {
            return bad(
                "the ready posture (ready_deg, or the one found over fixture_mm) must keep joint_margin_deg from every joint's limit",
            );
        }
        if !(l.tool_tip_tolerance_mm > 0.0 && l.tool_tip_tolerance_mm <= 2.0) {
            return bad("tool_tip_tolerance_mm must be above 0 and at most 2 mm");
        }
        if (0..3).any(|k| {
            l.envelope_min_mm[k].partial_cmp(&l.envelope_max_mm[k])
                != Some(core::cmp::Ordering::Less)
        }) {
            return bad("envelope_min_mm must lie below envelope_max_mm on every axis");
        }
        if !(l.feed_mm_s[0] > 0.0 && l.feed_mm_s[0] <= l.feed_mm_s[1]) {
            return bad("feed_mm_s must be a positive range [low, high]");
        }
        if !(l.spindle_rpm[0] > 0 && l.spindle_rpm[0] <= l.spindle_rpm[1]) {
            return bad("spindle_rpm must be a positive range [low, high]");
        }
        if !(l.cutter_radius_mm > 0.0 && l.max_depth_mm > 0.0 && l.max_tilt_deg > 0.0) {
            return bad("cutter_radius_mm, max_depth_mm and max_tilt_deg must be positive");
        }
        if !(l.max_turn_deg_s > 0.0 && l.max_turn_deg_s <= 180.0) {
            return bad("max_turn_deg_s must be above 0 and at most 180 degrees/s");
        }
        if l.validation_points_per_cycle == 0 {
            return bad("validation_points_per_cycle must be at least 1");
        }
        if !(1..=10).contains(&l.cycle_ms) {
            return bad("cycle_ms must be 1 to 10 (FRI)");
        }
        let [low, high] = l.command_step_ms;
        if !(1 <= low && low <= high && high <= 10) {
            return bad(
                "command_step_ms must be a range [low, high] within 1 to 10 ms (FRI commanding needs sendPeriod x receiveMultiplier <= 10 ms)",
            );
        }
        Ok(l)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `text` as `appliance.toml` in a temporary folder (removed when the handle drops).
    fn write(text: &str) -> (tempfile::TempDir, PathBuf) {
        let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
        let path = dir.path().join("appliance.toml");
        std::fs::write(&path, text).unwrap_or_else(|e| panic!("{e}"));
        (dir, path)
    }

    const GOOD: &str = "[link]\ntcp = \"127.0.0.1:7878\"\nkey_file = \"link.key\"\n[fri]\nversion = \"1.15\"\nbind = \"127.0.0.1:30200\"\ncontroller = \"127.0.0.1:30201\"\n[cart]\naddress = \"127.0.0.1:5020\"\n[log]\ndir = \"log\"\n[limits]\ncutter_radius_mm = 1.5\n";

    #[test]
    fn a_configuration_reads_with_its_overrides_and_paths_beside_it() {
        let (dir, path) = write(GOOD);
        let c = Config::read(&path).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(c.link.key_file, dir.path().join("link.key"));
        assert_eq!(c.log.dir, dir.path().join("log"));
        assert_eq!(c.fri_version(), Ok(FriVersion::V1));
        let l = c.limits().unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(l.cutter_radius_mm, 1.5);
        assert_eq!(l.max_depth_mm, Limits::default().max_depth_mm);
        let (_dir, path) = write(&GOOD.replace("cutter_radius_mm = 1.5", "max_turn_deg_s = 20.0"));
        let l = Config::read(&path).and_then(|c| c.limits());
        assert_eq!(l.map(|l| l.max_turn_deg_s), Ok(20.0));
    }

    #[test]
    fn a_configured_tool_or_fixture_gets_its_own_ready_posture_with_the_tip_over_the_fixture() {
        for (limits, fixture) in [
            ("tool_length_mm = 150.0", FIXTURE_MM),
            (
                "tool_tip_mm = [90.0, 0.0, 120.0]\ntool_axis = [0.707, 0.0, 0.707]\nfixture_mm = [600.0, -40.0, 180.0]",
                [600.0, -40.0, 180.0],
            ),
        ] {
            let (_dir, path) = write(&GOOD.replace("cutter_radius_mm = 1.5", limits));
            let l = Config::read(&path)
                .and_then(|c| c.limits())
                .unwrap_or_else(|e| panic!("{e}"));
            let t = l.arm().tcp(&l.ready);
            let above = Point3::from(fixture) + nalgebra::Vector3::z() * READY_HEIGHT_MM;
            assert!((t.position - above).norm() < 1e-6, "{:?}", t.position);
            assert!(t.axis.z > 1.0 - 1e-9, "{:?}", t.axis);
        }
    }

    #[test]
    fn a_misspelt_key_a_bad_limit_or_no_link_is_refused_with_the_reason() {
        for (text, says) in [
            (
                GOOD.replace("cutter_radius_mm", "cuter_radius_mm"),
                "cuter_radius_mm",
            ),
            (GOOD.replace("1.5", "-1.0"), "must be positive"),
            (
                GOOD.replace("cutter_radius_mm = 1.5", "max_turn_deg_s = 0.0"),
                "max_turn_deg_s must be above 0",
            ),
            (
                GOOD.replace("tcp = \"127.0.0.1:7878\"\n", ""),
                "neither `tcp` nor `serial`",
            ),
            (
                GOOD.replace("cutter_radius_mm = 1.5", "tool_tip_mm = [0.0, 0.0, 150.0]"),
                "give tool_tip_mm and tool_axis together",
            ),
            (
                GOOD.replace(
                    "cutter_radius_mm = 1.5",
                    "ready_deg = [0.0, 0.0, 0.0, 0.0, 0.0, 118.0, 0.0]",
                ),
                "must keep joint_margin_deg from every joint's limit",
            ),
            (
                GOOD.replace(
                    "cutter_radius_mm = 1.5",
                    "fixture_mm = [1500.0, 0.0, 100.0]",
                ),
                "no posture holds the tool's tip above fixture_mm",
            ),
            (GOOD.replace("\"1.15\"", "\"3\""), "\"1.15\" or \"2.7\""),
            (
                GOOD.replace("[cart]", "realtime_priority = 0\n[cart]"),
                "realtime_priority must be 1 to 99",
            ),
            (
                GOOD.replace("127.0.0.1:7878", "0.0.0.0:7878"),
                "bind_all_interfaces = true",
            ),
            (
                GOOD.replace("controller = \"127.0.0.1:30201\"\n", ""),
                "missing field `controller`",
            ),
        ] {
            let (_dir, path) = write(&text);
            let e = Config::read(&path).expect_err("refused");
            assert!(e.contains(says), "{e}");
        }
    }
}
