//! `rims-emulator`: the rig on pseudo-terminals. It opens one pseudo-terminal per device
//! (IMU1, IMU2, MCU), links their slave ends as `DIR/imu1`, `DIR/imu2`, `DIR/mcu`, and runs the
//! simulator in real time with the platforms under external control: the emulated MCU obeys
//! the daemon's commands (enable, home, rates, heartbeat watchdog), and the IMUs see that
//! rotation plus the scenario's trolley motion.
//!
//! Faults are switched with commands, given on the command line with a start time
//! (`--fault "3.5 unplug imu1 0.5"`) or sent at any time as lines to the control socket
//! `DIR/control.sock`:
//!
//! | command | effect |
//! |---|---|
//! | `unplug PORT SECONDS` | the device disappears (pty closed, link removed), then comes back |
//! | `garbage PORT BYTES` | that many random bytes are injected into the stream |
//! | `bitflip PORT PROBABILITY SECONDS` | each byte has one bit flipped with this probability |
//! | `jitter PORT MS` | random 0–MS ms delivery latency (order kept); `0` turns it off |
//! | `skew PORT PPM` | the device clock runs PPM parts per million fast |
//! | `silent PORT SECONDS` | the device sends nothing (the MCU still obeys commands) |
//! | `ignore-commands SECONDS` | the MCU ignores every command, heartbeats included |
//! | `stall PLATFORM FRACTION SECONDS` | platform `1`, `2` or `both` misses this fraction of its steps (`1`: it stalls, does not turn at all) while the MCU reports the steps as commanded |
//! | `press` | the operator presses the MCU's marker button |
//! | `pose IMUS AXIS SECONDS` | the IMU is turned (in a calibration cube standing on its platform) until body axis `AXIS` (`+x`, `-x`, `+y`, `-y`, `+z`, `-z`) points up; `mounted` puts it back on its mount |
//! | `turn IMUS REVOLUTIONS SECONDS` | the IMU turns that many whole revolutions about the vertical (signed) |
//!
//! `PORT` is `imu1`, `imu2`, `mcu` or `all`; `IMUS` is `1`, `2` or `both`. The guided
//! calibration (`rims-cli guided-calibration`) asks the operator for exactly these poses and
//! turns. The true error models the emulated IMUs carry are written to `DIR/truth.json`
//! (`{"imu1": {"gyro_matrix", "gyro_bias_rad_s", "accel_matrix", "accel_bias_m_s2"}, …}`). The emulator's state (motors, rates, counters,
//! the UNIX time of its start = simulation time 0) is written to `DIR/state.json` every
//! 100 ms for tests to read, and the simulated rig's setup to `DIR/setup.toml` (to embed in
//! the daemon's configuration).

use anyhow::{bail, Context};
use rand::{Rng, SeedableRng};
use rims_core::protocol::framing::{Message, RimsFramer};
use rims_core::protocol::mcu::{milli_steps_to_rate_rad_s, Action, Status, Telemetry};
use rims_core::protocol::rims_imu::ImuFrame;
use rims_core::protocol::witmotion::RawFrame;
use rims_core::sample::ImuSample;
use rims_core::time::TimestampNs;
use rims_sim::{Scenario, SimEvent, Simulator};
use serialport::{SerialPort, TTYPort};
use std::collections::VecDeque;
use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::net::UnixListener;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// IMU wire protocol of the emulated IMUs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ImuProtocol {
    /// The project's `rims` frames (sequence counter, device clock).
    Rims,
    /// WitMotion 11-byte frames (no counter, no clock).
    Witmotion,
}

/// Emulator settings.
#[derive(Clone, Debug)]
pub struct Options {
    /// Folder for the links, the control socket and the state file.
    pub dir: PathBuf,
    /// Scenario (trolley motion, sensor errors, rates); external platform control is forced.
    pub scenario: Scenario,
    /// Random seed.
    pub seed: u64,
    /// IMU protocol.
    pub imu_protocol: ImuProtocol,
    /// Scheduled faults: (seconds after start, command).
    pub faults: Vec<(f64, String)>,
    /// Stop after this many seconds (`None`: run until killed).
    pub duration_s: Option<f64>,
}

/// Which port a command addresses.
const PORT_NAMES: [&str; 3] = ["imu1", "imu2", "mcu"];

#[derive(Default)]
struct Faults {
    unplugged_until: Option<Instant>,
    silent_until: Option<Instant>,
    garbage: usize,
    bitflip_p: f64,
    bitflip_until: Option<Instant>,
    jitter_ms: f64,
    skew_ppm: f64,
}

struct EmuPort {
    name: &'static str,
    link: PathBuf,
    pty: Option<(TTYPort, TTYPort)>,
    faults: Faults,
    queue: VecDeque<(Instant, [u8; 64], u8)>,
    last_release: Option<Instant>,
    frames_sent: u64,
    frames_discarded: u64,
    seq: u32,
}

impl EmuPort {
    fn new(dir: &Path, name: &'static str) -> anyhow::Result<Self> {
        let mut p = Self {
            name,
            link: dir.join(name),
            pty: None,
            faults: Faults::default(),
            queue: VecDeque::new(),
            last_release: None,
            frames_sent: 0,
            frames_discarded: 0,
            seq: 0,
        };
        p.plug()?;
        Ok(p)
    }

    fn plug(&mut self) -> anyhow::Result<()> {
        let (mut master, slave) = TTYPort::pair().context("open a pseudo-terminal pair")?;
        master
            .set_timeout(Duration::from_millis(0))
            .context("pty timeout")?;
        let slave_path = slave.name().context("pseudo-terminal without a name")?;
        let tmp = self.link.with_extension("new");
        let _ = std::fs::remove_file(&tmp);
        std::os::unix::fs::symlink(&slave_path, &tmp)
            .with_context(|| format!("link {}", tmp.display()))?;
        std::fs::rename(&tmp, &self.link)
            .with_context(|| format!("link {}", self.link.display()))?;
        println!("{} {} -> {}", self.name, self.link.display(), slave_path);
        let _ = std::io::stdout().flush();
        self.pty = Some((master, slave));
        Ok(())
    }

    fn unplug(&mut self) {
        let _ = std::fs::remove_file(&self.link);
        self.pty = None;
        self.queue.clear();
    }

    fn master(&mut self) -> Option<&mut TTYPort> {
        self.pty.as_mut().map(|(m, _)| m)
    }

    /// Queue a frame generated at `at` (jitter applied, order kept).
    fn send(&mut self, at: Instant, bytes: &[u8], rng: &mut impl Rng) {
        let now = Instant::now();
        if self.pty.is_none()
            || self.faults.silent_until.is_some_and(|t| now < t)
            || bytes.len() > 64
        {
            self.frames_discarded += 1;
            return;
        }
        let jitter = if self.faults.jitter_ms > 0.0 {
            Duration::from_secs_f64(rng.random_range(0.0..self.faults.jitter_ms) * 1e-3)
        } else {
            Duration::ZERO
        };
        let mut release = at + jitter;
        if let Some(last) = self.last_release {
            release = release.max(last);
        }
        self.last_release = Some(release);
        let mut buf = [0u8; 64];
        buf[..bytes.len()].copy_from_slice(bytes);
        self.queue.push_back((release, buf, bytes.len() as u8));
    }

    /// Write everything due, with bit flips and garbage applied.
    fn flush(&mut self, now: Instant, rng: &mut impl Rng) {
        let flipping = self.faults.bitflip_until.is_some_and(|t| now < t);
        let p = self.faults.bitflip_p;
        let garbage = std::mem::take(&mut self.faults.garbage);
        let mut out: Vec<u8> = Vec::with_capacity(4096);
        for _ in 0..garbage {
            out.push(rng.random());
        }
        while let Some((release, _, _)) = self.queue.front() {
            if *release > now {
                break;
            }
            let (_, buf, n) = self.queue.pop_front().expect("front exists");
            let start = out.len();
            out.extend_from_slice(&buf[..n as usize]);
            if flipping {
                for b in &mut out[start..] {
                    if rng.random_bool(p.clamp(0.0, 1.0)) {
                        *b ^= 1 << rng.random_range(0..8);
                    }
                }
            }
            self.frames_sent += 1;
        }
        if out.is_empty() {
            return;
        }
        if let Some(m) = self.master() {
            // A full pty (nobody reading) drops data, as a real device would.
            let _ = m.write_all(&out);
        }
    }
}

struct McuModel {
    enabled: bool,
    homed: bool,
    homing_until: Option<Instant>,
    target_milli_steps: [i32; 2],
    watchdog_last: Option<Instant>,
    heartbeat_timeout: bool,
    ignore_until: Option<Instant>,
    marker_count: u16,
    last_command_seq: u32,
    commands: u64,
    encoder_count: i64,
    rx: RimsFramer,
    stall: [Stall; 2],
}

/// A platform that misses steps: the motor turns at `1 − fraction` of the commanded rate, but
/// the MCU counts (and reports) every commanded step, as a stepper driver without an encoder
/// does.
#[derive(Clone, Copy, Debug, Default)]
struct Stall {
    until: Option<Instant>,
    fraction: f64,
    /// Steps reported but not turned, accumulated (never given back: a missed step is lost).
    phantom_steps: f64,
}

impl Stall {
    fn active(&self, now: Instant) -> bool {
        self.until.is_some_and(|t| now < t)
    }
}

/// Run the emulator until `duration_s` or forever.
pub fn run(opts: Options) -> anyhow::Result<()> {
    std::fs::create_dir_all(&opts.dir).with_context(|| format!("create {}", opts.dir.display()))?;
    let mut scenario = opts.scenario.clone();
    scenario.platforms.external_control = true;
    if scenario.duration_s.is_none() {
        scenario.duration_s = Some(opts.duration_s.unwrap_or(30.0 * 24.0 * 3600.0) + 10.0);
    }
    let steps_per_rev = scenario.platforms.steps_per_revolution;
    let mut sim = Simulator::new(&scenario, opts.seed).context("simulator")?;
    let sim_start = sim.start_time();
    let setup_path = opts.dir.join("setup.toml");
    std::fs::write(&setup_path, sim.setup().to_toml_string())
        .with_context(|| format!("write {}", setup_path.display()))?;
    let truth_path = opts.dir.join("truth.json");
    std::fs::write(&truth_path, truth_json(&sim).to_string())
        .with_context(|| format!("write {}", truth_path.display()))?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(opts.seed ^ 0x5eed);

    let mut ports = [
        EmuPort::new(&opts.dir, "imu1")?,
        EmuPort::new(&opts.dir, "imu2")?,
        EmuPort::new(&opts.dir, "mcu")?,
    ];
    let sock_path = opts.dir.join("control.sock");
    let _ = std::fs::remove_file(&sock_path);
    let listener =
        UnixListener::bind(&sock_path).with_context(|| format!("bind {}", sock_path.display()))?;
    listener.set_nonblocking(true)?;
    let mut clients: Vec<BufReader<std::os::unix::net::UnixStream>> = Vec::new();
    println!("control {}", sock_path.display());
    let _ = std::io::stdout().flush();

    let mut schedule: Vec<(f64, String)> = opts.faults.clone();
    schedule.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut schedule: VecDeque<_> = schedule.into();
    for (_, cmd) in &schedule {
        parse_command(cmd).with_context(|| format!("--fault {cmd:?}"))?;
    }

    let mut mcu = McuModel {
        enabled: false,
        homed: false,
        homing_until: None,
        target_milli_steps: [0, 0],
        watchdog_last: None,
        heartbeat_timeout: false,
        ignore_until: None,
        marker_count: 0,
        last_command_seq: 0,
        commands: 0,
        encoder_count: 0,
        rx: RimsFramer::new(),
        stall: [Stall::default(); 2],
    };
    let mut last_platforms_ns: Option<u64> = None;
    let start = Instant::now();
    let start_unix_ns = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0);
    let mut pending: Option<SimEvent> = None;
    let mut last_state = Instant::now() - Duration::from_secs(1);
    let mut cmd_buf = [0u8; 1024];
    let mut applied_rates = [0.0f64; 2];
    loop {
        let now = Instant::now();
        let elapsed = now.duration_since(start);
        if opts.duration_s.is_some_and(|d| elapsed.as_secs_f64() >= d) {
            break;
        }
        // Scheduled and socket commands.
        while schedule
            .front()
            .is_some_and(|(t, _)| elapsed.as_secs_f64() >= *t)
        {
            let (_, cmd) = schedule.pop_front().expect("front exists");
            apply(&cmd, &mut ports, &mut mcu, &mut sim, now);
        }
        if let Ok((stream, _)) = listener.accept() {
            let _ = stream.set_nonblocking(true);
            clients.push(BufReader::new(stream));
        }
        clients.retain_mut(|c| {
            let mut line = String::new();
            loop {
                line.clear();
                match c.read_line(&mut line) {
                    Ok(0) => return false,
                    Ok(_) => {
                        let reply = match parse_command(line.trim()) {
                            Ok(_) => {
                                apply(line.trim(), &mut ports, &mut mcu, &mut sim, now);
                                "ok\n".to_string()
                            }
                            Err(e) => format!("error: {e}\n"),
                        };
                        let _ = c.get_mut().write_all(reply.as_bytes());
                    }
                    Err(_) => return true,
                }
            }
        });

        // Unplug/replug.
        for p in &mut ports {
            if let Some(t) = p.faults.unplugged_until {
                if now >= t {
                    p.faults.unplugged_until = None;
                    if let Err(e) = p.plug() {
                        eprintln!("rims-emulator: replug {}: {e:#}", p.name);
                    }
                }
            }
        }

        // MCU: commands in.
        if let Some(m) = ports[2].master() {
            loop {
                match m.read(&mut cmd_buf) {
                    Ok(n) if n > 0 => {
                        let ignoring = mcu.ignore_until.is_some_and(|t| now < t);
                        let mut cmds = Vec::new();
                        mcu.rx.feed(&cmd_buf[..n], |msg| {
                            if let Message::Command(c) = msg {
                                cmds.push(c)
                            }
                        });
                        if ignoring {
                            continue;
                        }
                        for c in cmds {
                            mcu.commands += 1;
                            mcu.last_command_seq = c.seq;
                            mcu.watchdog_last = Some(now);
                            match c.action {
                                Action::Enable => {
                                    mcu.enabled = true;
                                    mcu.heartbeat_timeout = false;
                                }
                                Action::Disable => {
                                    mcu.enabled = false;
                                    mcu.target_milli_steps = [0, 0];
                                }
                                Action::Home => {
                                    if mcu.enabled {
                                        mcu.homing_until = Some(now + Duration::from_millis(300));
                                    }
                                }
                                Action::SetRates { milli_steps_per_s } => {
                                    mcu.target_milli_steps = milli_steps_per_s;
                                }
                                Action::Heartbeat => {}
                            }
                        }
                    }
                    _ => break,
                }
            }
        }
        // MCU: homing and the heartbeat rule.
        if let Some(t) = mcu.homing_until {
            if now >= t {
                mcu.homing_until = None;
                mcu.homed = true;
            }
        }
        if mcu.enabled
            && mcu
                .watchdog_last
                .is_none_or(|t| now.duration_since(t) >= Duration::from_millis(500))
        {
            mcu.enabled = false;
            mcu.heartbeat_timeout = true;
            mcu.target_milli_steps = [0, 0];
        }
        let commanded = if mcu.enabled && mcu.homing_until.is_none() {
            [
                milli_steps_to_rate_rad_s(mcu.target_milli_steps[0], steps_per_rev),
                milli_steps_to_rate_rad_s(mcu.target_milli_steps[1], steps_per_rev),
            ]
        } else {
            [0.0, 0.0]
        };
        // A stalling platform turns slower than commanded (or not at all).
        let mut rates = commanded;
        for (r, st) in rates.iter_mut().zip(&mcu.stall) {
            if st.active(now) {
                *r *= 1.0 - st.fraction;
            }
        }
        if rates != applied_rates {
            applied_rates = rates;
            sim.set_platform_rate_command(rates)
                .context("platform command")?;
        }

        // Simulated events due by now.
        let due = TimestampNs(sim_start.0 + elapsed.as_nanos() as u64);
        loop {
            let ev = match pending.take() {
                Some(e) => e,
                None => match sim.next() {
                    Some(e) => e,
                    None => break,
                },
            };
            if ev.t() > due {
                pending = Some(ev);
                break;
            }
            let at = start + Duration::from_nanos(ev.t().ns_since(sim_start).max(0) as u64);
            let rel_ns = ev.t().ns_since(sim_start).max(0) as u64;
            match ev {
                SimEvent::Imu(id, s) => {
                    let p = &mut ports[id.index()];
                    let dev_us = device_us(rel_ns, p.faults.skew_ppm, id.index() as u64);
                    p.seq = p.seq.wrapping_add(1);
                    match opts.imu_protocol {
                        ImuProtocol::Rims => {
                            let f = ImuFrame::from_imu_sample(p.seq, dev_us, &s).encode();
                            p.send(at, f.as_bytes(), &mut rng);
                        }
                        ImuProtocol::Witmotion => {
                            let mut b = [0u8; 22];
                            witmotion_frames(&s, &mut b);
                            p.send(at, &b, &mut rng);
                        }
                    }
                }
                SimEvent::Encoder(e) => mcu.encoder_count = e.count,
                SimEvent::ControlPoint(_) => mcu.marker_count = mcu.marker_count.wrapping_add(1),
                SimEvent::Platforms(ps) => {
                    // Steps missed since the last telemetry are counted as if turned.
                    let dt_s =
                        last_platforms_ns.map_or(0.0, |l| rel_ns.saturating_sub(l) as f64 * 1e-9);
                    last_platforms_ns = Some(rel_ns);
                    let mut steps = ps.steps;
                    let mut reported_rates = ps.commanded_rate_rad_s;
                    for i in 0..2 {
                        let st = &mut mcu.stall[i];
                        if st.active(now) {
                            st.phantom_steps +=
                                st.fraction * commanded[i] * dt_s * f64::from(steps_per_rev)
                                    / std::f64::consts::TAU;
                            reported_rates[i] = commanded[i];
                        }
                        steps[i] += st.phantom_steps.round() as i64;
                    }
                    let p = &mut ports[2];
                    p.seq = p.seq.wrapping_add(1);
                    let status = Status(0)
                        .with(Status::MOTORS_ENABLED, mcu.enabled)
                        .with(Status::HOMED, mcu.homed)
                        .with(Status::HOMING, mcu.homing_until.is_some())
                        .with(Status::HEARTBEAT_TIMEOUT, mcu.heartbeat_timeout);
                    let t = Telemetry {
                        seq: p.seq,
                        t_device_us: device_us(rel_ns, p.faults.skew_ppm, 7),
                        encoder_count: mcu.encoder_count as i32,
                        steps: [steps[0] as i32, steps[1] as i32],
                        milli_steps_per_s: [
                            rims_core::protocol::mcu::rate_rad_s_to_milli_steps(
                                reported_rates[0],
                                steps_per_rev,
                            ),
                            rims_core::protocol::mcu::rate_rad_s_to_milli_steps(
                                reported_rates[1],
                                steps_per_rev,
                            ),
                        ],
                        status,
                        marker_count: mcu.marker_count,
                        last_command_seq: mcu.last_command_seq,
                    };
                    p.send(at, t.encode().as_bytes(), &mut rng);
                }
                SimEvent::Truth(_) => {}
            }
        }
        for p in &mut ports {
            p.flush(now, &mut rng);
        }
        if now.duration_since(last_state) >= Duration::from_millis(100) {
            last_state = now;
            write_state(
                &opts.dir,
                start_unix_ns,
                elapsed,
                &mcu,
                applied_rates,
                &ports,
            );
        }
        // Sleep until the next sample or delivery is due (at most 2 ms, to keep reading
        // commands and the control socket).
        let mut wake = Instant::now() + Duration::from_millis(2);
        if let Some(ev) = &pending {
            let rel = Duration::from_nanos(ev.t().ns_since(sim_start).max(0) as u64);
            wake = wake.min(start + rel);
        }
        for p in &ports {
            if let Some((release, _, _)) = p.queue.front() {
                wake = wake.min(*release);
            }
        }
        let now = Instant::now();
        if wake > now {
            std::thread::sleep(wake - now);
        }
    }
    write_state(
        &opts.dir,
        start_unix_ns,
        start.elapsed(),
        &mcu,
        applied_rates,
        &ports,
    );
    Ok(())
}

/// Device clock in µs for `rel_ns` after the start, with a skew and a per-device offset.
fn device_us(rel_ns: u64, skew_ppm: f64, device: u64) -> u32 {
    let us = rel_ns as f64 * 1e-3 * (1.0 + skew_ppm * 1e-6);
    (us as u64).wrapping_add(device * 1_234_567_891) as u32
}

/// A WitMotion acceleration and angular-rate frame pair for one sample.
fn witmotion_frames(s: &ImuSample, out: &mut [u8; 22]) {
    let g = rims_core::protocol::witmotion::STANDARD_GRAVITY_M_S2;
    let acc = |v: f64| {
        ((v / (16.0 * g)) * 32768.0)
            .round()
            .clamp(-32768.0, 32767.0) as i16
    };
    let rate = |v: f64| {
        ((v.to_degrees() / 2000.0) * 32768.0)
            .round()
            .clamp(-32768.0, 32767.0) as i16
    };
    let a = s.accel_body_m_s2;
    let w = s.gyro_body_rad_s;
    let fa = RawFrame::from_words(0x51, [acc(a.x), acc(a.y), acc(a.z), 2500]);
    let fw = RawFrame::from_words(0x52, [rate(w.x), rate(w.y), rate(w.z), 0]);
    out[..11].copy_from_slice(&fa.bytes);
    out[11..].copy_from_slice(&fw.bytes);
}

enum Cmd {
    Unplug(Vec<usize>, f64),
    Garbage(Vec<usize>, usize),
    Bitflip(Vec<usize>, f64, f64),
    Jitter(Vec<usize>, f64),
    Skew(Vec<usize>, f64),
    Silent(Vec<usize>, f64),
    IgnoreCommands(f64),
    Press,
    Stall(Vec<usize>, f64, f64),
    Pose(Vec<usize>, nalgebra::Rotation3<f64>, f64),
    Turn(Vec<usize>, f64, f64),
}

/// `platform_from_sensor` of the calibration pose with body axis `name` up (`mounted`: the
/// mount itself, which is also `+z`).
pub fn pose_attitude(name: &str) -> Option<nalgebra::Rotation3<f64>> {
    use nalgebra::{Rotation3, Vector3};
    use std::f64::consts::{FRAC_PI_2, PI};
    let x = Vector3::x_axis();
    let y = Vector3::y_axis();
    Some(match name {
        "+z" | "mounted" => Rotation3::identity(),
        "-z" => Rotation3::from_axis_angle(&x, PI),
        "+x" => Rotation3::from_axis_angle(&y, -FRAC_PI_2),
        "-x" => Rotation3::from_axis_angle(&y, FRAC_PI_2),
        "+y" => Rotation3::from_axis_angle(&x, FRAC_PI_2),
        "-y" => Rotation3::from_axis_angle(&x, -FRAC_PI_2),
        _ => return None,
    })
}

/// The emulated IMUs' true error models (`truth.json`).
fn truth_json(sim: &Simulator) -> serde_json::Value {
    use rims_core::setup::rows_from_matrix;
    let one = |i: usize| {
        let m = sim.imu_error_model(i);
        serde_json::json!({
            "gyro_matrix": rows_from_matrix(&m.gyro.true_model.matrix),
            "gyro_bias_rad_s": m.gyro.true_model.bias.as_slice(),
            "accel_matrix": rows_from_matrix(&m.accel.true_model.matrix),
            "accel_bias_m_s2": m.accel.true_model.bias.as_slice(),
        })
    };
    serde_json::json!({"imu1": one(0), "imu2": one(1)})
}

fn parse_command(line: &str) -> anyhow::Result<Cmd> {
    let w: Vec<&str> = line.split_whitespace().collect();
    let ports = |s: Option<&&str>| -> anyhow::Result<Vec<usize>> {
        match s.copied() {
            Some("all") => Ok(vec![0, 1, 2]),
            Some(name) => match PORT_NAMES.iter().position(|p| *p == name) {
                Some(i) => Ok(vec![i]),
                None => bail!("unknown port {name:?} (imu1, imu2, mcu, all)"),
            },
            None => bail!("missing port"),
        }
    };
    let num = |s: Option<&&str>, what: &str| -> anyhow::Result<f64> {
        let s = s.with_context(|| format!("missing {what}"))?;
        let v: f64 = s.parse().with_context(|| format!("bad {what} {s:?}"))?;
        if !v.is_finite() || v < 0.0 {
            bail!("{what} must be a non-negative number");
        }
        Ok(v)
    };
    Ok(match w.first().copied() {
        Some("unplug") => Cmd::Unplug(ports(w.get(1))?, num(w.get(2), "seconds")?),
        Some("garbage") => Cmd::Garbage(ports(w.get(1))?, num(w.get(2), "bytes")? as usize),
        Some("bitflip") => Cmd::Bitflip(
            ports(w.get(1))?,
            num(w.get(2), "probability")?.min(1.0),
            num(w.get(3), "seconds")?,
        ),
        Some("jitter") => Cmd::Jitter(ports(w.get(1))?, num(w.get(2), "milliseconds")?),
        Some("skew") => {
            let p = ports(w.get(1))?;
            let s = w.get(2).context("missing ppm")?;
            Cmd::Skew(p, s.parse().with_context(|| format!("bad ppm {s:?}"))?)
        }
        Some("silent") => Cmd::Silent(ports(w.get(1))?, num(w.get(2), "seconds")?),
        Some("ignore-commands") => Cmd::IgnoreCommands(num(w.get(1), "seconds")?),
        Some("press") => Cmd::Press,
        Some("stall") => {
            let platforms = match w.get(1).copied() {
                Some("1") => vec![0],
                Some("2") => vec![1],
                Some("both") => vec![0, 1],
                Some(other) => bail!("unknown platform {other:?} (1, 2, both)"),
                None => bail!("missing platform (1, 2, both)"),
            };
            let fraction = num(w.get(2), "fraction of steps missed")?;
            if fraction > 1.0 {
                bail!("fraction of steps missed must be at most 1");
            }
            Cmd::Stall(platforms, fraction, num(w.get(3), "seconds")?)
        }
        Some(cmd @ ("pose" | "turn")) => {
            let imus = match w.get(1).copied() {
                Some("1") => vec![0],
                Some("2") => vec![1],
                Some("both") => vec![0, 1],
                Some(other) => bail!("unknown IMU {other:?} (1, 2, both)"),
                None => bail!("missing IMU (1, 2, both)"),
            };
            if cmd == "pose" {
                let axis = w
                    .get(2)
                    .context("missing axis (+x, -x, +y, -y, +z, -z, mounted)")?;
                let r = pose_attitude(axis).with_context(|| {
                    format!("unknown axis {axis:?} (+x, -x, +y, -y, +z, -z, mounted)")
                })?;
                Cmd::Pose(imus, r, num(w.get(3), "seconds")?)
            } else {
                let s = w.get(2).context("missing revolutions")?;
                let revs: f64 = s
                    .parse()
                    .with_context(|| format!("bad revolutions {s:?}"))?;
                if !revs.is_finite() || revs.abs() > 100.0 {
                    bail!("revolutions must be a number within ±100");
                }
                Cmd::Turn(imus, revs, num(w.get(3), "seconds")?)
            }
        }
        Some(other) => bail!("unknown command {other:?}"),
        None => bail!("empty command"),
    })
}

fn apply(
    line: &str,
    ports: &mut [EmuPort; 3],
    mcu: &mut McuModel,
    sim: &mut Simulator,
    now: Instant,
) {
    let Ok(cmd) = parse_command(line) else {
        return;
    };
    eprintln!("rims-emulator: {line}");
    let until = |s: f64| Some(now + Duration::from_secs_f64(s));
    match cmd {
        Cmd::Unplug(ps, s) => {
            for i in ps {
                ports[i].unplug();
                ports[i].faults.unplugged_until = until(s);
            }
        }
        Cmd::Garbage(ps, n) => ps.into_iter().for_each(|i| ports[i].faults.garbage += n),
        Cmd::Bitflip(ps, p, s) => {
            for i in ps {
                ports[i].faults.bitflip_p = p;
                ports[i].faults.bitflip_until = until(s);
            }
        }
        Cmd::Jitter(ps, ms) => ps.into_iter().for_each(|i| ports[i].faults.jitter_ms = ms),
        Cmd::Skew(ps, ppm) => ps.into_iter().for_each(|i| ports[i].faults.skew_ppm = ppm),
        Cmd::Silent(ps, s) => ps
            .into_iter()
            .for_each(|i| ports[i].faults.silent_until = until(s)),
        Cmd::IgnoreCommands(s) => mcu.ignore_until = until(s),
        Cmd::Press => mcu.marker_count = mcu.marker_count.wrapping_add(1),
        Cmd::Stall(ps, fraction, s) => {
            for i in ps {
                mcu.stall[i].fraction = fraction;
                mcu.stall[i].until = until(s);
            }
        }
        Cmd::Pose(imus, r, s) => {
            for i in imus {
                if let Err(e) = sim.reorient_imu(i, r, s) {
                    eprintln!("rims-emulator: {line}: {e}");
                }
            }
        }
        Cmd::Turn(imus, revs, s) => {
            for i in imus {
                if let Err(e) = sim.turn_imu(i, revs, s) {
                    eprintln!("rims-emulator: {line}: {e}");
                }
            }
        }
    }
}

fn write_state(
    dir: &Path,
    start_unix_ns: u64,
    elapsed: Duration,
    mcu: &McuModel,
    rates: [f64; 2],
    ports: &[EmuPort; 3],
) {
    let v = serde_json::json!({
        "start_unix_ns": start_unix_ns,
        "t_s": elapsed.as_secs_f64(),
        "motors_enabled": mcu.enabled,
        "homed": mcu.homed,
        "heartbeat_timeout": mcu.heartbeat_timeout,
        "platform_rates_rad_s": rates,
        "commands": mcu.commands,
        "last_command_seq": mcu.last_command_seq,
        "marker_count": mcu.marker_count,
        "stalled": mcu.stall.map(|s| s.until.is_some_and(|t| Instant::now() < t)),
        "phantom_steps": mcu.stall.map(|s| s.phantom_steps.round() as i64),
        "frames_sent": ports.iter().map(|p| (p.name, p.frames_sent)).collect::<std::collections::BTreeMap<_, _>>(),
        "frames_discarded": ports.iter().map(|p| (p.name, p.frames_discarded)).collect::<std::collections::BTreeMap<_, _>>(),
        "connected": ports.iter().map(|p| (p.name, p.pty.is_some())).collect::<std::collections::BTreeMap<_, _>>(),
    });
    let tmp = dir.join("state.json.tmp");
    if std::fs::write(&tmp, v.to_string()).is_ok() {
        let _ = std::fs::rename(&tmp, dir.join("state.json"));
    }
}
