//! The daemon's configuration file (`/etc/rims/rims.toml`; example in `packaging/rims.toml`).
//!
//! Parsing is strict: unknown keys, missing keys, wrong types and unusable values are errors
//! that name the dotted key and, where it can be found in the text, its line.

use rims_core::setup::Setup;
use serde::Deserialize;
use std::fmt;
use std::path::{Path, PathBuf};

/// Default location of the configuration file.
pub const DEFAULT_CONFIG_PATH: &str = "/etc/rims/rims.toml";

/// Wire protocol spoken on one serial port.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Protocol {
    /// WitMotion standard protocol (11-byte frames, WT901 family); IMU ports only.
    Witmotion,
    /// The project's own IMU frame (COBS, CRC-16, sequence counter, device µs clock).
    Rims,
    /// The project's MCU protocol (telemetry and commands); the MCU port only.
    Mcu,
}

impl Protocol {
    /// The name as written in the configuration.
    pub fn name(self) -> &'static str {
        match self {
            Protocol::Witmotion => "witmotion",
            Protocol::Rims => "rims",
            Protocol::Mcu => "mcu",
        }
    }
}

/// One serial port.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PortConfig {
    /// Device path (`/dev/serial/by-id/...`, `/dev/rims-imu1`, a pseudo-terminal).
    pub path: PathBuf,
    /// Baud rate.
    pub baud: u32,
    /// Protocol spoken on the port.
    pub protocol: Protocol,
    /// Nominal sample rate of the device, Hz (used to smooth receive-time stamps and to
    /// count lost samples on devices without a sequence counter).
    #[serde(default = "default_rate_hz")]
    pub rate_hz: f64,
}

fn default_rate_hz() -> f64 {
    1000.0
}

/// The three ports of the rig.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PortsConfig {
    /// IMU1 (turning at `+ω_r`).
    pub imu1: PortConfig,
    /// IMU2 (turning at `−ω_r`).
    pub imu2: PortConfig,
    /// The stepper/encoder microcontroller.
    pub mcu: PortConfig,
}

/// Platform rotation.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RotationConfig {
    /// Platform rate `ω_r`, degrees per second (IMU1 turns at `+rate`, IMU2 at `−rate`).
    pub rate_deg_s: f64,
    /// Ramp time from standstill to `rate` (and back down on stop), seconds (default 2).
    #[serde(default = "default_ramp_s")]
    pub ramp_s: f64,
    /// Home both platforms before starting (default true).
    #[serde(default = "default_true")]
    pub home: bool,
    /// Longest wait for the MCU to report both platforms homed, seconds.
    #[serde(default = "default_home_timeout_s")]
    pub home_timeout_s: f64,
    /// Heartbeat period, milliseconds (the MCU stops the motors after 500 ms without one).
    #[serde(default = "default_heartbeat_ms")]
    pub heartbeat_ms: u64,
    /// Relative deviation of the measured from the commanded rate that counts as a stall or
    /// missed steps (default 0.05 = 5 %).
    #[serde(default = "default_tolerance")]
    pub rate_tolerance: f64,
    /// How long the deviation must last before it is flagged, seconds.
    #[serde(default = "default_stall_after_s")]
    pub stall_after_s: f64,
    /// Ramp the platforms down while no file is open (`rims-cli run stop`, or before the
    /// first `run start` with `recording.autostart = false`) and up again on `run start`.
    /// Default false: they keep turning between runs, keeping their thermal state.
    #[serde(default)]
    pub stop_with_recording: bool,
}

fn default_ramp_s() -> f64 {
    2.0
}
fn default_true() -> bool {
    true
}
fn default_home_timeout_s() -> f64 {
    10.0
}
fn default_heartbeat_ms() -> u64 {
    100
}
fn default_tolerance() -> f64 {
    0.05
}
fn default_stall_after_s() -> f64 {
    1.0
}

/// Recording files.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordingConfig {
    /// Folder for the recordings (created if missing; default `/var/lib/rims`, the unit's
    /// `StateDirectory=`).
    #[serde(default = "default_output_dir")]
    pub output_dir: PathBuf,
    /// Flush and fsync period, seconds (at most 1).
    #[serde(default = "default_flush_s")]
    pub flush_interval_s: f64,
    /// Start a new file after this many minutes (optional).
    #[serde(default)]
    pub split_minutes: Option<f64>,
    /// Start a new file after this many megabytes (optional).
    #[serde(default)]
    pub split_megabytes: Option<f64>,
    /// Fault injection for tests: the output behaves like a full disk (ENOSPC) once this
    /// many bytes have been written to a file. Never set it on a real rig.
    #[serde(default)]
    pub fault_disk_full_after_bytes: Option<u64>,
    /// Start recording when the daemon starts (default true); otherwise the first file opens
    /// on `rims-cli run start` (or the page's Start).
    #[serde(default = "default_true")]
    pub autostart: bool,
}

fn default_flush_s() -> f64 {
    1.0
}
fn default_output_dir() -> PathBuf {
    PathBuf::from(DEFAULT_OUTPUT_DIR)
}

/// Default recording folder (`recording.output_dir`).
pub const DEFAULT_OUTPUT_DIR: &str = "/var/lib/rims";

impl Default for RecordingConfig {
    fn default() -> Self {
        Self {
            output_dir: default_output_dir(),
            flush_interval_s: default_flush_s(),
            split_minutes: None,
            split_megabytes: None,
            fault_disk_full_after_bytes: None,
            autostart: true,
        }
    }
}

/// Health thresholds.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HealthConfig {
    /// A stream without samples for longer than this is reported silent (degraded), seconds.
    #[serde(default = "default_silent_s")]
    pub silent_after_s: f64,
    /// Period of the `/status` record, seconds.
    #[serde(default = "default_status_s")]
    pub status_interval_s: f64,
}

impl Default for HealthConfig {
    fn default() -> Self {
        Self {
            silent_after_s: default_silent_s(),
            status_interval_s: default_status_s(),
        }
    }
}

fn default_silent_s() -> f64 {
    1.0
}
fn default_status_s() -> f64 {
    1.0
}

/// The whole daemon configuration.
#[derive(Clone, Debug, PartialEq)]
pub struct Config {
    /// Serial ports.
    pub ports: PortsConfig,
    /// Platform rotation.
    pub rotation: RotationConfig,
    /// Recording files.
    pub recording: RecordingConfig,
    /// Health thresholds.
    pub health: HealthConfig,
    /// The rig description embedded in every recording (`rims.setup`): the `[setup.*]`
    /// tables of [`rims_core::setup::Setup`], or the file named by `setup_file`.
    pub setup: Setup,
    /// Where the setup came from, when it is a separate file (relative to the config file).
    pub setup_file: Option<PathBuf>,
    /// The control socket (`[control]`).
    pub control: crate::control::ControlConfig,
    /// Live navigation (`[live]`).
    pub live: crate::live::LiveConfig,
    /// The operator bridge (`[bridge]`, read by `rims-bridge`; the daemon only checks it).
    pub bridge: BridgeConfig,
    /// The guided calibration (`[calibration]`).
    pub calibration: crate::guided::GuidedConfig,
}

/// `[bridge]`: what `rims-bridge` serves (the daemon itself never listens on a network).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BridgeConfig {
    /// Address of the operator page and its WebSocket (default `127.0.0.1:8765`; set
    /// `0.0.0.0:8765` to reach it over the trolley's Wi-Fi).
    pub listen: String,
    /// Address of the Foxglove WebSocket protocol server (default `127.0.0.1:8766`).
    pub foxglove_listen: String,
    /// File holding the control token (created by `rims-bridge` on first start when
    /// missing, mode 0640).
    pub token_file: PathBuf,
    /// Page and Foxglove clients served at once (each); more are refused.
    pub max_clients: usize,
}

impl Default for BridgeConfig {
    fn default() -> Self {
        Self {
            listen: "127.0.0.1:8765".into(),
            foxglove_listen: "127.0.0.1:8766".into(),
            token_file: PathBuf::from("/etc/rims/bridge.token"),
            max_clients: 32,
        }
    }
}

impl BridgeConfig {
    /// Check the values: `(dotted key, reason)` of the first problem.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        for (key, addr) in [
            ("bridge.listen", &self.listen),
            ("bridge.foxglove_listen", &self.foxglove_listen),
        ] {
            if addr.parse::<std::net::SocketAddr>().is_err() {
                return Err((
                    key,
                    format!("{addr:?} is not an address like 127.0.0.1:8765"),
                ));
            }
        }
        // port 0 (any free port, for tests) may be given to both
        if self.listen == self.foxglove_listen && !self.listen.ends_with(":0") {
            return Err((
                "bridge.foxglove_listen",
                "must differ from bridge.listen".into(),
            ));
        }
        if self.token_file.as_os_str().is_empty() {
            return Err(("bridge.token_file", "must not be empty".into()));
        }
        if self.max_clients == 0 {
            return Err(("bridge.max_clients", "must be at least 1".into()));
        }
        Ok(())
    }
}

/// The file as written.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawConfig {
    ports: PortsConfig,
    rotation: RotationConfig,
    #[serde(default)]
    recording: RecordingConfig,
    #[serde(default)]
    health: HealthConfig,
    #[serde(default)]
    setup: Option<Setup>,
    #[serde(default)]
    setup_file: Option<PathBuf>,
    #[serde(default)]
    control: crate::control::ControlConfig,
    #[serde(default)]
    live: crate::live::LiveConfig,
    #[serde(default)]
    bridge: BridgeConfig,
    #[serde(default)]
    calibration: crate::guided::GuidedConfig,
}

/// A configuration error: the key, its line when known, and what is wrong.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfigError {
    /// File the error is in.
    pub file: String,
    /// Dotted key (`ports.imu1.baud`) or table (`rotation`), empty for syntax errors.
    pub key: String,
    /// One-based line, when known.
    pub line: Option<usize>,
    /// What is wrong.
    pub reason: String,
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.file)?;
        if let Some(line) = self.line {
            write!(f, ":{line}")?;
        }
        if is_table(&self.key) {
            write!(f, ": table `[{}]`", self.key)?;
        } else if !self.key.is_empty() {
            write!(f, ": key `{}`", self.key)?;
        }
        write!(f, ": {}", self.reason)
    }
}

impl std::error::Error for ConfigError {}

impl Config {
    /// Read and validate a configuration file.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError {
            file: file.clone(),
            key: String::new(),
            line: None,
            reason: format!("cannot read: {e}"),
        })?;
        Self::parse_in(&text, &file, path.parent())
    }

    /// Parse and validate configuration text; `file` names it in errors. A `setup_file` is
    /// taken relative to the current directory.
    pub fn parse(text: &str, file: &str) -> Result<Config, ConfigError> {
        Self::parse_in(text, file, None)
    }

    fn parse_in(text: &str, file: &str, base: Option<&Path>) -> Result<Config, ConfigError> {
        let err = |key: String, line: Option<usize>, reason: String| ConfigError {
            file: file.to_string(),
            key,
            line,
            reason,
        };
        let de = toml::Deserializer::parse(text).map_err(|e| {
            err(
                String::new(),
                span_line(text, e.span()),
                e.message().trim().into(),
            )
        })?;
        let mut unknown: Option<String> = None;
        let mut on_ignored = |path: serde_ignored::Path<'_>| {
            if unknown.is_none() {
                unknown = Some(path.to_string().replace(".?", ""));
            }
        };
        let mut track = serde_path_to_error::Track::new();
        let parsed = RawConfig::deserialize(serde_path_to_error::Deserializer::new(
            serde_ignored::Deserializer::new(de, &mut on_ignored),
            &mut track,
        ));
        let config = match parsed {
            Ok(c) => c,
            Err(e) => {
                let message = e.message().trim().to_string();
                let at = dotted(&track.path());
                return Err(match missing_field(&message) {
                    // Missing keys and tables: named by their full path; the line is the
                    // table that lacks it (none for a missing top-level table).
                    Some(field) => {
                        let key = if at.is_empty() {
                            field
                        } else {
                            format!("{at}.{field}")
                        };
                        let what = if is_table(&key) { "table" } else { "key" };
                        err(key, locate_key(text, &at), format!("missing {what}"))
                    }
                    None => {
                        let line = span_line(text, e.span()).or_else(|| locate_key(text, &at));
                        err(at, line, message)
                    }
                });
            }
        };
        if let Some(key) = unknown {
            let line = locate_key(text, &key);
            return Err(err(key, line, "unknown key".into()));
        }
        let raw = config;
        let setup = match (raw.setup, &raw.setup_file) {
            (Some(setup), None) => setup,
            (None, Some(f)) => {
                let path = match base {
                    Some(b) if f.is_relative() => b.join(f),
                    _ => f.clone(),
                };
                let line = locate_key(text, "setup_file");
                let setup_text = std::fs::read_to_string(&path).map_err(|e| {
                    err(
                        "setup_file".into(),
                        line,
                        format!("cannot read {}: {e}", path.display()),
                    )
                })?;
                let parsed = Setup::from_toml_str(&setup_text).map_err(|e| {
                    err(
                        "setup_file".into(),
                        line,
                        format!("{}: {e}", path.display()),
                    )
                })?;
                parsed.setup
            }
            (Some(_), Some(_)) => {
                return Err(err(
                    "setup_file".into(),
                    locate_key(text, "setup_file"),
                    "give either [setup] tables or setup_file, not both".into(),
                ))
            }
            (None, None) => {
                return Err(err(
                    "setup".into(),
                    None,
                    "missing: give the [setup.*] tables or setup_file".into(),
                ))
            }
        };
        let config = Config {
            ports: raw.ports,
            rotation: raw.rotation,
            recording: raw.recording,
            health: raw.health,
            setup,
            setup_file: raw.setup_file,
            control: raw.control,
            live: raw.live,
            bridge: raw.bridge,
            calibration: raw.calibration,
        };
        if let Err((key, reason)) = config.validate() {
            let line = locate_key(text, &key);
            return Err(err(key, line, reason));
        }
        Ok(config)
    }

    /// Value checks beyond types: `(dotted key, reason)` of the first problem.
    fn validate(&self) -> Result<(), (String, String)> {
        let bad = |k: &str, r: &str| Err((k.to_string(), r.to_string()));
        for (name, port, mcu) in [
            ("imu1", &self.ports.imu1, false),
            ("imu2", &self.ports.imu2, false),
            ("mcu", &self.ports.mcu, true),
        ] {
            if port.path.as_os_str().is_empty() {
                return bad(&format!("ports.{name}.path"), "must not be empty");
            }
            if port.baud == 0 || port.baud > 12_000_000 {
                return bad(&format!("ports.{name}.baud"), "must be 1..=12000000");
            }
            match (mcu, port.protocol) {
                (true, Protocol::Mcu) | (false, Protocol::Witmotion | Protocol::Rims) => {}
                (true, _) => return bad("ports.mcu.protocol", "the MCU port speaks `mcu`"),
                (false, _) => {
                    return bad(
                        &format!("ports.{name}.protocol"),
                        "an IMU port speaks `witmotion` or `rims`",
                    )
                }
            }
            if !(port.rate_hz.is_finite() && port.rate_hz > 0.0 && port.rate_hz <= 10_000.0) {
                return bad(&format!("ports.{name}.rate_hz"), "must be in (0, 10000]");
            }
        }
        let r = &self.rotation;
        if !(r.rate_deg_s.is_finite() && r.rate_deg_s > 0.0 && r.rate_deg_s <= 3600.0) {
            return bad("rotation.rate_deg_s", "must be in (0, 3600]");
        }
        if !(r.ramp_s.is_finite() && (0.0..=600.0).contains(&r.ramp_s)) {
            return bad("rotation.ramp_s", "must be in [0, 600]");
        }
        if !(r.home_timeout_s.is_finite() && r.home_timeout_s > 0.0) {
            return bad("rotation.home_timeout_s", "must be positive");
        }
        if !(10..=400).contains(&r.heartbeat_ms) {
            return bad(
                "rotation.heartbeat_ms",
                "must be 10..=400 (the MCU stops after 500 ms)",
            );
        }
        if !(r.rate_tolerance.is_finite() && r.rate_tolerance > 0.0 && r.rate_tolerance < 1.0) {
            return bad("rotation.rate_tolerance", "must be in (0, 1)");
        }
        if !(r.stall_after_s.is_finite() && r.stall_after_s > 0.0) {
            return bad("rotation.stall_after_s", "must be positive");
        }
        let rec = &self.recording;
        if rec.output_dir.as_os_str().is_empty() {
            return bad("recording.output_dir", "must not be empty");
        }
        if !(rec.flush_interval_s.is_finite()
            && rec.flush_interval_s > 0.0
            && rec.flush_interval_s <= 1.0)
        {
            return bad("recording.flush_interval_s", "must be in (0, 1]");
        }
        if let Some(m) = rec.split_minutes {
            if !(m.is_finite() && m > 0.0) {
                return bad("recording.split_minutes", "must be positive");
            }
        }
        if let Some(m) = rec.split_megabytes {
            if !(m.is_finite() && m > 0.0) {
                return bad("recording.split_megabytes", "must be positive");
            }
        }
        if let Err((k, r)) = self
            .control
            .validate()
            .and(self.live.validate())
            .and(self.bridge.validate())
            .and(self.calibration.validate())
        {
            return bad(k, &r);
        }
        let h = &self.health;
        if !(h.silent_after_s.is_finite() && h.silent_after_s > 0.0) {
            return bad("health.silent_after_s", "must be positive");
        }
        if !(h.status_interval_s.is_finite() && h.status_interval_s > 0.0) {
            return bad("health.status_interval_s", "must be positive");
        }
        if let Err(e) = self.setup.validate() {
            return match e {
                rims_core::setup::SetupError::Invalid { key, reason } => {
                    Err((format!("setup.{key}"), reason))
                }
                other => Err(("setup".into(), other.to_string())),
            };
        }
        Ok(())
    }

    /// Platform rate in rad/s.
    pub fn rate_rad_s(&self) -> f64 {
        self.rotation.rate_deg_s.to_radians()
    }
}

fn missing_field(message: &str) -> Option<String> {
    let start = message.find("missing field `")? + "missing field `".len();
    let end = message[start..].find('`')? + start;
    Some(message[start..end].to_string())
}

fn span_line(text: &str, span: Option<std::ops::Range<usize>>) -> Option<usize> {
    let span = span?;
    let before = &text[..span.start.min(text.len())];
    Some(before.matches('\n').count() + 1)
}

/// A serde path as the configuration's dotted key (`ports.imu1.baud`, `setup.course.control_points[1].x`).
fn dotted(path: &serde_path_to_error::Path) -> String {
    use serde_path_to_error::Segment;
    let mut out = String::new();
    for seg in path.iter() {
        match seg {
            Segment::Map { key } => {
                if !out.is_empty() {
                    out.push('.');
                }
                out.push_str(key);
            }
            Segment::Seq { index } => out.push_str(&format!("[{index}]")),
            Segment::Enum { .. } | Segment::Unknown => {}
        }
    }
    out
}

/// The tables of the file (so a missing one is named `[table]`, not as a key).
const TABLES: &[&str] = &[
    "ports",
    "ports.imu1",
    "ports.imu2",
    "ports.mcu",
    "rotation",
    "recording",
    "health",
    "control",
    "live",
    "setup",
    "setup.trolley",
    "setup.platforms",
    "setup.imu1",
    "setup.imu2",
    "setup.course",
];

fn is_table(key: &str) -> bool {
    TABLES.contains(&key)
}

/// Best-effort line of a dotted key: the `key =` line inside the table that holds it, else
/// the table header itself.
pub fn locate_key(text: &str, dotted: &str) -> Option<usize> {
    if dotted.is_empty() {
        return None;
    }
    let (table, leaf) = match dotted.rsplit_once('.') {
        Some((t, l)) => (t, l),
        None => ("", dotted),
    };
    let mut current = String::new();
    let mut header_line = None;
    for (i, raw) in text.lines().enumerate() {
        let line = raw.trim();
        if let Some(h) = line.strip_prefix('[') {
            let h = h.trim_start_matches('[');
            let name = h.split(']').next().unwrap_or("").trim();
            current = name.replace(' ', "");
            if current == dotted {
                return Some(i + 1);
            }
            if current == table {
                header_line = Some(i + 1);
            }
            continue;
        }
        let Some((k, _)) = line.split_once('=') else {
            continue;
        };
        let k = k.trim().trim_matches('"');
        let full = if current.is_empty() {
            k.to_string()
        } else {
            format!("{current}.{k}")
        };
        if full == dotted || (current == table && k == leaf) {
            return Some(i + 1);
        }
    }
    header_line
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The example shipped in `packaging/rims.toml` must always be valid.
    pub(crate) const EXAMPLE: &str = include_str!("../../../packaging/rims.toml");

    #[test]
    fn packaged_example_is_valid() {
        let c = Config::parse(EXAMPLE, "rims.toml").unwrap();
        assert_eq!(c.ports.imu1.protocol, Protocol::Witmotion);
        assert_eq!(c.ports.mcu.protocol, Protocol::Mcu);
        assert!(c.rate_rad_s() > 0.0);
    }

    #[test]
    fn wrong_type_names_key_and_line() {
        let text = EXAMPLE.replacen("baud = 921600", "baud = \"fast\"", 1);
        let e = Config::parse(&text, "x.toml").unwrap_err();
        assert_eq!(e.key, "ports.imu1.baud", "{e}");
        let want = text.lines().position(|l| l.contains("\"fast\"")).unwrap() + 1;
        assert_eq!(e.line, Some(want), "{e}");
    }

    #[test]
    fn unknown_key_is_an_error_with_line() {
        let text = EXAMPLE.replacen("ramp_s =", "rmap_s = 1.0\nramp_s =", 1);
        let e = Config::parse(&text, "x.toml").unwrap_err();
        assert_eq!(e.key, "rotation.rmap_s", "{e}");
        let want = text.lines().position(|l| l.starts_with("rmap_s")).unwrap() + 1;
        assert_eq!(e.line, Some(want));
        assert!(e.to_string().contains("unknown"), "{e}");
        let text = EXAMPLE.replacen("[setup.platforms]", "[setup.platforms]\nmystery = 1", 1);
        let e = Config::parse(&text, "x.toml").unwrap_err();
        assert_eq!(e.key, "setup.platforms.mystery", "{e}");
        assert!(e.line.is_some(), "{e}");
    }

    #[test]
    fn bad_values_are_named() {
        let text = EXAMPLE.replacen("protocol = \"mcu\"", "protocol = \"rims\"", 1);
        let e = Config::parse(&text, "x.toml").unwrap_err();
        assert_eq!(e.key, "ports.mcu.protocol", "{e}");
        assert!(e.line.is_some());
        let text = EXAMPLE.replacen("steps_per_revolution = 3200", "steps_per_revolution = 0", 1);
        let e = Config::parse(&text, "x.toml").unwrap_err();
        assert_eq!(e.key, "setup.platforms.steps_per_revolution", "{e}");
        assert!(e.line.is_some());
    }

    /// Drop every line for which `drop` says so.
    fn without(text: &str, drop: impl Fn(&str) -> bool) -> String {
        text.lines()
            .filter(|l| !drop(l))
            .map(|l| format!("{l}\n"))
            .collect()
    }

    /// Drop the table `[name]` (header and keys, up to the next header).
    fn without_table(text: &str, name: &str) -> String {
        let mut out = String::new();
        let mut skipping = false;
        for l in text.lines() {
            if l.starts_with('[') {
                skipping = l == format!("[{name}]");
            }
            if !skipping {
                out.push_str(l);
                out.push('\n');
            }
        }
        out
    }

    #[test]
    fn missing_key_is_named_by_its_path() {
        let text = without(EXAMPLE, |l| l.starts_with("rate_deg_s"));
        let e = Config::parse(&text, "x.toml").unwrap_err();
        assert_eq!(e.key, "rotation.rate_deg_s", "{e}");
        let want = text.lines().position(|l| l == "[rotation]").unwrap() + 1;
        assert_eq!(e.line, Some(want), "{e}");
        assert!(e.reason.contains("missing"), "{e}");
        let text = without(EXAMPLE, |l| l.starts_with("protocol = \"mcu\""));
        let e = Config::parse(&text, "x.toml").unwrap_err();
        assert_eq!(e.key, "ports.mcu.protocol", "{e}");
        let text = EXAMPLE.replacen("steps_per_revolution = 3200", "", 1);
        let e = Config::parse(&text, "x.toml").unwrap_err();
        assert_eq!(e.key, "setup.platforms.steps_per_revolution", "{e}");
    }

    /// A missing table is named as the table, whatever comes first in the file.
    #[test]
    fn missing_table_is_named_by_its_path() {
        let dir = tempfile::tempdir().unwrap();
        let start = EXAMPLE.find("[setup.trolley]").unwrap();
        std::fs::write(
            dir.path().join("setup.toml"),
            EXAMPLE[start..].replace("[setup.", "["),
        )
        .unwrap();
        let head = format!("setup_file = \"setup.toml\"\n{}", &EXAMPLE[..start]);
        for (table, text) in [
            ("rotation", without_table(EXAMPLE, "rotation")),
            ("rotation", without_table(&head, "rotation")),
            ("ports.imu2", without_table(EXAMPLE, "ports.imu2")),
            ("ports", {
                let t = without_table(EXAMPLE, "ports.imu1");
                let t = without_table(&t, "ports.imu2");
                without_table(&t, "ports.mcu")
            }),
        ] {
            let path = dir.path().join("rims.toml");
            std::fs::write(&path, &text).unwrap();
            let e = Config::load(&path).unwrap_err();
            assert_eq!(e.key, table, "{e}");
            assert!(e.reason.contains("missing table"), "{e}");
            assert!(e.to_string().contains(&format!("table `[{table}]`")), "{e}");
        }
    }

    /// Keys with a sensible default may be left out: the smallest configuration names the
    /// ports, the rate and the rig.
    #[test]
    fn defaults_fill_the_rest() {
        let full = Config::parse(EXAMPLE, "rims.toml").unwrap();
        let start = EXAMPLE.find("[setup.trolley]").unwrap();
        let ports_end = EXAMPLE.find("[rotation]").unwrap();
        let minimal = format!(
            "{}[rotation]\nrate_deg_s = 180.0\n{}",
            without(&EXAMPLE[..ports_end], |l| l.starts_with("rate_hz")),
            &EXAMPLE[start..]
        );
        let c = Config::parse(&minimal, "min.toml").unwrap();
        assert_eq!(c.ports, full.ports);
        assert_eq!(c.rotation, full.rotation);
        assert_eq!(c.recording, full.recording);
        assert_eq!(c.health, full.health);
        assert_eq!(c.control, full.control);
        assert_eq!(c.live, full.live);
        assert_eq!(c.recording.output_dir, PathBuf::from(DEFAULT_OUTPUT_DIR));
    }

    #[test]
    fn setup_from_a_separate_file() {
        let dir = tempfile::tempdir().unwrap();
        let start = EXAMPLE.find("[setup.trolley]").unwrap();
        let setup_text = EXAMPLE[start..].replace("[setup.", "[");
        std::fs::write(dir.path().join("setup.toml"), setup_text).unwrap();
        let text = format!("setup_file = \"setup.toml\"\n{}", &EXAMPLE[..start]);
        let path = dir.path().join("rims.toml");
        std::fs::write(&path, &text).unwrap();
        let c = Config::load(&path).unwrap();
        assert_eq!(c.setup.platforms.steps_per_revolution, 3200);
        let both = format!("setup_file = \"setup.toml\"\n{EXAMPLE}");
        std::fs::write(&path, both).unwrap();
        let e = Config::load(&path).unwrap_err();
        assert_eq!(e.key, "setup_file", "{e}");
        std::fs::write(&path, &EXAMPLE[..start]).unwrap();
        let e = Config::load(&path).unwrap_err();
        assert!(e.to_string().contains("setup"), "{e}");
    }

    #[test]
    fn syntax_error_has_line() {
        let text = EXAMPLE.replacen("ramp_s =", "ramp_s = =", 1);
        let e = Config::parse(&text, "x.toml").unwrap_err();
        let want = text.lines().position(|l| l.contains("= =")).unwrap() + 1;
        assert_eq!(e.line, Some(want), "{e}");
    }
}
