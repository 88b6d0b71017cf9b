//! Guided calibration (`rims-cli guided-calibration`): the steps the operator follows, how the
//! daemon judges that each is done, and the platform rates it commands.
//!
//! The sequence ([`plan`]): both IMUs taken off their platforms into their calibration cubes
//! and rested with each body axis up and down (six poses), three of those rests followed by
//! one whole turn about the vertical (Ferraris: the full gyro matrix), the IMUs back on their
//! platforms, then each configured platform rate held by the daemon (the z gyro scale against
//! the step counts), and a last rest with the platforms standing. It is what
//! [`rims_core::calib::calibrate`] needs from one recording.
//!
//! [`Guide`] is sans-IO: it is fed every IMU and platform sample (host time in each sample)
//! and says which step is current, how far it is ("hold: 12.5 s of 20 s"), whether the
//! operator should move or hold still, and the platform rate to command. A pose counts as
//! held while each IMU's 0.5 s windows are still (gyro mean and accelerometer spread under
//! the thresholds) with gravity within `pose_tolerance_deg` of the asked axis; any window
//! that is not resets that IMU's hold. A turn counts once each IMU has integrated ≥ 90 % of a
//! revolution about the asked axis, then it must be held like a pose. A platform step counts
//! while both platforms' step rates agree with the command (2 %). Nothing allocates per
//! sample.

use rims_core::sample::{ImuId, ImuSample, PlatformSample};
use serde::Deserialize;
use serde_json::{json, Value};
use std::f64::consts::TAU;

/// `[calibration]` in the daemon configuration: the guided calibration.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GuidedConfig {
    /// Still time asked for in each pose and after each turn, s.
    pub hold_s: f64,
    /// Time each platform rate is held once reached, s.
    pub platform_hold_s: f64,
    /// Platform rates of the platform steps (IMU1; IMU2 turns the other way), °/s.
    pub platform_rates_deg_s: Vec<f64>,
    /// Gravity within this angle of the asked axis counts as the pose, degrees.
    pub pose_tolerance_deg: f64,
    /// A window is still when the norm of its mean gyro rate is below this, rad/s.
    pub still_gyro_rad_s: f64,
    /// … and the norm of its per-axis accelerometer spread below this, m/s².
    pub still_accel_m_s2: f64,
    /// A step not done within this aborts the calibration, s.
    pub step_timeout_s: f64,
    /// Local gravity magnitude used by the fit, m/s².
    pub gravity_m_s2: f64,
}

impl Default for GuidedConfig {
    fn default() -> Self {
        Self {
            hold_s: 20.0,
            platform_hold_s: 20.0,
            platform_rates_deg_s: vec![180.0, -180.0, 360.0, -360.0],
            pose_tolerance_deg: 10.0,
            still_gyro_rad_s: 0.03,
            still_accel_m_s2: 0.15,
            step_timeout_s: 600.0,
            gravity_m_s2: rims_core::calib::STANDARD_GRAVITY,
        }
    }
}

impl GuidedConfig {
    /// Check the values: `(dotted key, reason)` of the first problem.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if !(positive(self.hold_s) && self.hold_s >= 2.0) {
            return Err(("calibration.hold_s", "must be at least 2 s".into()));
        }
        if !(positive(self.platform_hold_s) && self.platform_hold_s >= 2.0) {
            return Err(("calibration.platform_hold_s", "must be at least 2 s".into()));
        }
        if self.platform_rates_deg_s.len() < 2
            || self
                .platform_rates_deg_s
                .iter()
                .any(|r| !r.is_finite() || r.abs() < 1.0 || r.abs() > 1440.0)
        {
            return Err((
                "calibration.platform_rates_deg_s",
                "needs at least two rates, each 1..=1440 °/s in magnitude".into(),
            ));
        }
        if !(positive(self.pose_tolerance_deg) && self.pose_tolerance_deg < 45.0) {
            return Err((
                "calibration.pose_tolerance_deg",
                "must be in (0, 45)".into(),
            ));
        }
        if !positive(self.still_gyro_rad_s) {
            return Err(("calibration.still_gyro_rad_s", "must be positive".into()));
        }
        if !positive(self.still_accel_m_s2) {
            return Err(("calibration.still_accel_m_s2", "must be positive".into()));
        }
        if !(positive(self.step_timeout_s) && self.step_timeout_s > self.hold_s) {
            return Err((
                "calibration.step_timeout_s",
                "must be longer than hold_s".into(),
            ));
        }
        if !(self.gravity_m_s2.is_finite() && (9.0..10.5).contains(&self.gravity_m_s2)) {
            return Err(("calibration.gravity_m_s2", "must be within 9..10.5".into()));
        }
        Ok(())
    }
}

/// A body axis pointing up.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Axis {
    /// +x up.
    PlusX,
    /// −x up.
    MinusX,
    /// +y up.
    PlusY,
    /// −y up.
    MinusY,
    /// +z up (also the mounted pose).
    PlusZ,
    /// −z up.
    MinusZ,
}

impl Axis {
    /// `+x`, `-x`, … (the emulator's `pose` argument too).
    pub fn name(self) -> &'static str {
        match self {
            Axis::PlusX => "+x",
            Axis::MinusX => "-x",
            Axis::PlusY => "+y",
            Axis::MinusY => "-y",
            Axis::PlusZ => "+z",
            Axis::MinusZ => "-z",
        }
    }

    /// The unit vector, body frame.
    pub fn unit(self) -> [f64; 3] {
        match self {
            Axis::PlusX => [1.0, 0.0, 0.0],
            Axis::MinusX => [-1.0, 0.0, 0.0],
            Axis::PlusY => [0.0, 1.0, 0.0],
            Axis::MinusY => [0.0, -1.0, 0.0],
            Axis::PlusZ => [0.0, 0.0, 1.0],
            Axis::MinusZ => [0.0, 0.0, -1.0],
        }
    }
}

/// What a step asks for.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum StepKind {
    /// Both IMUs in their cubes with `Axis` up, still.
    Pose(Axis),
    /// One whole turn about the vertical with `Axis` up, then still.
    Turn(Axis),
    /// Both IMUs back on their platforms (+z up), still, platforms standing.
    Mounted,
    /// The daemon turns the platforms at this rate (IMU1, rad/s); hold it.
    Platform(f64),
}

impl StepKind {
    /// `pose`, `turn`, `mounted`, `platform`.
    pub fn name(self) -> &'static str {
        match self {
            StepKind::Pose(_) => "pose",
            StepKind::Turn(_) => "turn",
            StepKind::Mounted => "mounted",
            StepKind::Platform(_) => "platform",
        }
    }

    /// The operator's instruction.
    pub fn instruction(self) -> String {
        match self {
            StepKind::Pose(a) => format!(
                "both IMUs in their calibration cubes, {} axis up; keep still",
                a.name()
            ),
            StepKind::Turn(a) => format!(
                "with {} up, turn both cubes one whole revolution about the vertical, then keep still",
                a.name()
            ),
            StepKind::Mounted => {
                "both IMUs back on their platforms (+z up); keep still, the platforms stand".into()
            }
            StepKind::Platform(r) => format!(
                "the daemon turns the platforms at {:+.0} °/s; keep the trolley still",
                r.to_degrees()
            ),
        }
    }

    fn to_json(self) -> Value {
        let mut v = json!({"kind": self.name(), "instruction": self.instruction()});
        match self {
            StepKind::Pose(a) | StepKind::Turn(a) => v["axis"] = json!(a.name()),
            StepKind::Mounted => v["axis"] = json!("+z"),
            StepKind::Platform(r) => v["platform_rate_rad_s"] = json!(r),
        }
        v
    }
}

/// The steps of a guided calibration.
pub fn plan(cfg: &GuidedConfig) -> Vec<StepKind> {
    use Axis::*;
    let mut steps = vec![
        StepKind::Pose(PlusZ),
        StepKind::Turn(PlusZ),
        StepKind::Pose(PlusX),
        StepKind::Turn(PlusX),
        StepKind::Pose(MinusX),
        StepKind::Pose(PlusY),
        StepKind::Turn(PlusY),
        StepKind::Pose(MinusY),
        StepKind::Pose(MinusZ),
        StepKind::Mounted,
    ];
    steps.extend(
        cfg.platform_rates_deg_s
            .iter()
            .map(|r| StepKind::Platform(r.to_radians())),
    );
    steps.push(StepKind::Mounted);
    steps
}

/// Window of the stillness test, s.
const WINDOW_S: f64 = 0.5;
/// A turn counts after this fraction of a revolution.
const TURN_FRACTION: f64 = 0.9;
/// Platform step rates within this fraction of the command (plus 0.01 rad/s) count.
const RATE_TOLERANCE: f64 = 0.02;

/// One IMU's running window and hold.
#[derive(Clone, Copy, Debug, Default)]
struct ImuTrack {
    n: u32,
    t0_ns: u64,
    last_ns: u64,
    sum_g: [f64; 3],
    sum_a: [f64; 3],
    sum_a2: [f64; 3],
    /// Consecutive still-in-pose time, s.
    hold_s: f64,
    /// Integrated rate about the step's axis since the step began, rad.
    turned_rad: f64,
    /// The last window was still and in the pose.
    in_pose: bool,
    /// Angle between gravity and the asked axis in the last window, degrees.
    off_deg: f64,
}

/// One platform sample's worth of state for the platform steps.
#[derive(Clone, Copy, Debug, Default)]
struct PlatformTrack {
    last: Option<(u64, [i64; 2])>,
    rate_rad_s: [f64; 2],
    hold_s: f64,
}

/// Where the guide is.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Progress {
    /// Working on step `index`.
    Step(usize),
    /// Every step done.
    Done,
    /// A step took longer than `step_timeout_s`.
    TimedOut(usize),
}

/// The guided calibration's state machine (see the module docs).
pub struct Guide {
    cfg: GuidedConfig,
    steps: Vec<StepKind>,
    step_started_ns: Option<u64>,
    imu: [ImuTrack; 2],
    platform: PlatformTrack,
    steps_per_rev: f64,
    cos_tol: f64,
    progress: Progress,
    /// `(step, start ns, end ns)` of each completed step.
    done: Vec<(usize, u64, u64)>,
}

impl Guide {
    /// A guide for `cfg` on a rig with `steps_per_revolution`.
    pub fn new(cfg: &GuidedConfig, steps_per_revolution: u32) -> Self {
        let steps = plan(cfg);
        let n = steps.len();
        Self {
            cfg: cfg.clone(),
            steps,
            step_started_ns: None,
            imu: [ImuTrack::default(); 2],
            platform: PlatformTrack::default(),
            steps_per_rev: f64::from(steps_per_revolution.max(1)),
            cos_tol: cfg.pose_tolerance_deg.to_radians().cos(),
            progress: Progress::Step(0),
            done: Vec::with_capacity(n),
        }
    }

    /// The steps.
    pub fn steps(&self) -> &[StepKind] {
        &self.steps
    }

    /// Where it is.
    pub fn progress(&self) -> Progress {
        self.progress
    }

    /// The completed steps: `(index, start ns, end ns)`.
    pub fn completed(&self) -> &[(usize, u64, u64)] {
        &self.done
    }

    /// The platform rate (IMU1, rad/s) the daemon must command now: the platform steps'
    /// rates, zero otherwise (the IMUs are off the platforms).
    pub fn platform_rate_rad_s(&self) -> f64 {
        match self.progress {
            Progress::Step(i) => match self.steps[i] {
                StepKind::Platform(r) => r,
                _ => 0.0,
            },
            _ => 0.0,
        }
    }

    /// Feed one IMU sample.
    #[inline]
    pub fn imu(&mut self, imu: ImuId, s: &ImuSample) {
        let Progress::Step(i) = self.progress else {
            return;
        };
        let t = s.t.0;
        let started = *self.step_started_ns.get_or_insert(t);
        let kind = self.steps[i];
        let axis = match kind {
            StepKind::Pose(a) | StepKind::Turn(a) => a.unit(),
            StepKind::Mounted | StepKind::Platform(_) => Axis::PlusZ.unit(),
        };
        let g = s.gyro_body_rad_s;
        let a = s.accel_body_m_s2;
        let tr = &mut self.imu[imu.index()];
        if tr.last_ns != 0 && t > tr.last_ns {
            let dt = (t - tr.last_ns) as f64 * 1e-9;
            if dt < 0.5 {
                tr.turned_rad += (g.x * axis[0] + g.y * axis[1] + g.z * axis[2]) * dt;
            }
        }
        tr.last_ns = t;
        if tr.n == 0 {
            tr.t0_ns = t;
        }
        tr.n += 1;
        for k in 0..3 {
            tr.sum_g[k] += g[k];
            tr.sum_a[k] += a[k];
            tr.sum_a2[k] += a[k] * a[k];
        }
        let span_s = t.saturating_sub(tr.t0_ns) as f64 * 1e-9;
        if span_s < WINDOW_S || tr.n < 3 {
            return;
        }
        // the window is complete: judge it
        let n = f64::from(tr.n);
        let mg = tr.sum_g.map(|v| v / n);
        let ma = tr.sum_a.map(|v| v / n);
        let var: f64 = (0..3)
            .map(|k| (tr.sum_a2[k] / n - ma[k] * ma[k]).max(0.0))
            .sum();
        let gyro_norm = (mg[0] * mg[0] + mg[1] * mg[1] + mg[2] * mg[2]).sqrt();
        let a_norm = (ma[0] * ma[0] + ma[1] * ma[1] + ma[2] * ma[2]).sqrt();
        let cos = if a_norm > 0.0 {
            (ma[0] * axis[0] + ma[1] * axis[1] + ma[2] * axis[2]) / a_norm
        } else {
            -1.0
        };
        tr.off_deg = cos.clamp(-1.0, 1.0).acos().to_degrees();
        let still = gyro_norm < self.cfg.still_gyro_rad_s
            && var.sqrt() < self.cfg.still_accel_m_s2
            && (a_norm - self.cfg.gravity_m_s2).abs() < 0.5;
        let turned_enough = match kind {
            StepKind::Turn(_) => tr.turned_rad.abs() >= TURN_FRACTION * TAU,
            _ => true,
        };
        tr.in_pose = still && cos >= self.cos_tol;
        if tr.in_pose && turned_enough && !matches!(kind, StepKind::Platform(_)) {
            tr.hold_s += span_s;
        } else {
            tr.hold_s = 0.0;
        }
        tr.n = 0;
        tr.sum_g = [0.0; 3];
        tr.sum_a = [0.0; 3];
        tr.sum_a2 = [0.0; 3];
        self.check(i, started, t);
    }

    /// Feed one platform sample.
    #[inline]
    pub fn platforms(&mut self, p: &PlatformSample) {
        let Progress::Step(i) = self.progress else {
            return;
        };
        let t = p.t.0;
        let started = *self.step_started_ns.get_or_insert(t);
        let pt = &mut self.platform;
        let Some((t0, s0)) = pt.last else {
            pt.last = Some((t, p.steps));
            return;
        };
        let dt = t.saturating_sub(t0) as f64 * 1e-9;
        if dt < WINDOW_S {
            return;
        }
        let spr = self.steps_per_rev;
        pt.rate_rad_s = [0, 1].map(|k| (p.steps[k] - s0[k]) as f64 / spr * TAU / dt);
        pt.last = Some((t, p.steps));
        if let StepKind::Platform(r) = self.steps[i] {
            let tol = RATE_TOLERANCE * r.abs() + 0.01;
            let at_rate =
                (pt.rate_rad_s[0] - r).abs() <= tol && (pt.rate_rad_s[1] + r).abs() <= tol;
            if at_rate {
                pt.hold_s += dt;
            } else {
                pt.hold_s = 0.0;
            }
            self.check(i, started, t);
        }
    }

    /// Advance when step `i` is done, or time it out.
    fn check(&mut self, i: usize, started: u64, t: u64) {
        let done = match self.steps[i] {
            StepKind::Platform(_) => self.platform.hold_s >= self.cfg.platform_hold_s,
            _ => self.imu.iter().all(|tr| tr.hold_s >= self.cfg.hold_s),
        };
        if done {
            self.done.push((i, started, t));
            self.imu = self.imu.map(|tr| ImuTrack {
                last_ns: tr.last_ns,
                ..ImuTrack::default()
            });
            self.platform.hold_s = 0.0;
            self.step_started_ns = None;
            self.progress = if i + 1 < self.steps.len() {
                Progress::Step(i + 1)
            } else {
                Progress::Done
            };
        } else if t.saturating_sub(started) as f64 * 1e-9 > self.cfg.step_timeout_s {
            self.progress = Progress::TimedOut(i);
        }
    }

    /// The current step's state for `status` and the push stream: `step` (1-based), `of`,
    /// `kind`, `instruction`, `indication` (`"move"`: do what the instruction says; `"hold"`:
    /// keep still, counting; `"wait"`: the platforms are getting to rate), the hold so far
    /// and needed, per-IMU detail, and a one-line `message`.
    pub fn step_json(&self) -> Value {
        let i = match self.progress {
            Progress::Step(i) | Progress::TimedOut(i) => i,
            Progress::Done => return json!({"step": self.steps.len(), "of": self.steps.len()}),
        };
        let kind = self.steps[i];
        let (held, needed) = match kind {
            StepKind::Platform(_) => (self.platform.hold_s, self.cfg.platform_hold_s),
            _ => (
                self.imu
                    .iter()
                    .map(|t| t.hold_s)
                    .fold(f64::INFINITY, f64::min),
                self.cfg.hold_s,
            ),
        };
        let indication = match kind {
            StepKind::Platform(_) if held > 0.0 => "hold",
            StepKind::Platform(_) => "wait",
            _ if self.imu.iter().all(|t| t.hold_s > 0.0) => "hold",
            _ => "move",
        };
        let turned: Vec<f64> = self
            .imu
            .iter()
            .map(|t| t.turned_rad.abs().to_degrees())
            .collect();
        let what = match kind {
            StepKind::Pose(a) => format!("{} up", a.name()),
            StepKind::Turn(a) => format!("turn with {} up", a.name()),
            StepKind::Mounted => "on the platforms".into(),
            StepKind::Platform(r) => format!("platforms at {:+.0} °/s", r.to_degrees()),
        };
        let message = match (indication, kind) {
            ("hold", _) => format!("{what}: keep still — {held:.1} s of {needed:.0} s"),
            ("wait", _) => format!("{what}: getting to rate"),
            (_, StepKind::Turn(_)) if turned.iter().any(|d| *d < TURN_FRACTION * 360.0) => {
                format!(
                    "{what}: turned {:.0}° of 360°",
                    turned.iter().copied().fold(f64::INFINITY, f64::min)
                )
            }
            _ => format!("next: {}", kind.instruction()),
        };
        let mut v = kind.to_json();
        v["step"] = json!(i + 1);
        v["of"] = json!(self.steps.len());
        v["indication"] = json!(indication);
        v["held_s"] = json!(held);
        v["hold_needed_s"] = json!(needed);
        v["message"] = json!(message);
        v["imus"] = json!(self
            .imu
            .iter()
            .zip(&turned)
            .map(|(t, d)| json!({
                "in_pose": t.in_pose,
                "gravity_off_axis_deg": t.off_deg,
                "held_s": t.hold_s,
                "turned_deg": d,
            }))
            .collect::<Vec<_>>());
        if matches!(kind, StepKind::Platform(_)) {
            v["platform_step_rates_rad_s"] = json!(self.platform.rate_rad_s);
        }
        v
    }

    /// The plan as JSON (for `status`).
    pub fn plan_json(&self) -> Value {
        json!(self.steps.iter().map(|s| s.to_json()).collect::<Vec<_>>())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;
    use rims_core::time::TimestampNs;

    fn sample(t_s: f64, gyro: Vector3<f64>, accel: Vector3<f64>) -> ImuSample {
        ImuSample {
            t: TimestampNs((t_s * 1e9) as u64 + 1),
            gyro_body_rad_s: gyro,
            accel_body_m_s2: accel,
        }
    }

    #[test]
    fn a_pose_is_held_only_still_and_on_axis() {
        let cfg = GuidedConfig {
            hold_s: 2.0,
            ..GuidedConfig::default()
        };
        let mut g = Guide::new(&cfg, 3200);
        let up = Vector3::new(0.0, 0.0, 9.80665);
        let tilted = Vector3::new(0.0, 9.80665 * 0.5, 9.80665 * 0.866);
        // 1 s tilted by 30°: not the pose
        let mut t = 0.0;
        while t < 1.0 {
            for imu in [ImuId::Imu1, ImuId::Imu2] {
                g.imu(imu, &sample(t, Vector3::zeros(), tilted));
            }
            t += 0.01;
        }
        assert_eq!(g.step_json()["indication"], "move");
        // 2.5 s on axis: held, next step
        while t < 3.6 {
            for imu in [ImuId::Imu1, ImuId::Imu2] {
                g.imu(imu, &sample(t, Vector3::zeros(), up));
            }
            t += 0.01;
        }
        assert_eq!(g.progress(), Progress::Step(1), "{}", g.step_json());
        // a turn step: still on axis is not enough without the revolution
        while t < 7.0 {
            for imu in [ImuId::Imu1, ImuId::Imu2] {
                g.imu(imu, &sample(t, Vector3::zeros(), up));
            }
            t += 0.01;
        }
        assert_eq!(g.progress(), Progress::Step(1));
        assert!(g.step_json()["message"]
            .as_str()
            .unwrap()
            .contains("turned 0°"));
        // one revolution in 2 s, then still
        let t_turn = t;
        while t < t_turn + 2.0 {
            for imu in [ImuId::Imu1, ImuId::Imu2] {
                g.imu(imu, &sample(t, Vector3::new(0.0, 0.0, TAU / 2.0), up));
            }
            t += 0.01;
        }
        while t < t_turn + 4.6 {
            for imu in [ImuId::Imu1, ImuId::Imu2] {
                g.imu(imu, &sample(t, Vector3::zeros(), up));
            }
            t += 0.01;
        }
        assert_eq!(g.progress(), Progress::Step(2), "{}", g.step_json());
        assert_eq!(g.platform_rate_rad_s(), 0.0);
        assert_eq!(g.completed().len(), 2);
    }

    #[test]
    fn platform_steps_command_and_hold_their_rate() {
        let cfg = GuidedConfig {
            hold_s: 2.0,
            platform_hold_s: 2.0,
            ..GuidedConfig::default()
        };
        let mut g = Guide::new(&cfg, 3200);
        let first = g
            .steps()
            .iter()
            .position(|s| matches!(s, StepKind::Platform(_)))
            .unwrap();
        g.progress = Progress::Step(first);
        let r = g.platform_rate_rad_s();
        assert!((r - std::f64::consts::PI).abs() < 1e-12);
        let mut angle = 0.0;
        let mut t = 0.0;
        while t < 3.0 {
            angle += r * 0.01;
            let st = rims_sim::steps_from_angle(angle, 3200);
            g.platforms(&PlatformSample {
                t: TimestampNs((t * 1e9) as u64 + 1),
                commanded_rate_rad_s: [r, -r],
                steps: [st, -st],
            });
            t += 0.01;
        }
        assert_eq!(g.progress(), Progress::Step(first + 1), "{}", g.step_json());
        // a step that never completes times out
        let cfg = GuidedConfig {
            step_timeout_s: 30.0,
            ..GuidedConfig::default()
        };
        let mut g = Guide::new(&cfg, 3200);
        let mut t = 0.0;
        while t < 31.0 {
            g.imu(
                ImuId::Imu1,
                &sample(t, Vector3::zeros(), Vector3::new(9.8, 0.0, 0.0)),
            );
            t += 0.05;
        }
        assert_eq!(g.progress(), Progress::TimedOut(0));
        assert!(cfg.validate().is_ok());
        assert!(GuidedConfig {
            platform_rates_deg_s: vec![180.0],
            ..cfg
        }
        .validate()
        .is_err());
    }
}
