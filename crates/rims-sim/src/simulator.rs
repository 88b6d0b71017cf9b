//! The simulator: a time-ordered, deterministic stream of [`SimEvent`]s.

use nalgebra::{Vector2, Vector3};
use rims_core::sample::{ControlPointMark, EncoderSample, ImuId, ImuSample, PlatformSample};
use rims_core::setup::{PlatformsSetup, Setup, TrolleySetup};
use rims_core::time::TimestampNs;

use crate::course::{Course, TrolleyState};
use crate::kinematics::{body_truth, Environment, SensorMount};
use crate::platform::{steps_from_angle, PlatformKinematics};
use crate::reorient::Reorientation;
use crate::scenario::Scenario;
use crate::sensor::ImuErrorModel;
use crate::SimError;

/// Ground truth at one instant (never written to a recording).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TruthSample {
    /// Time on the common clock.
    pub t: TimestampNs,
    /// Trolley reference point, east, m.
    pub x_m: f64,
    /// Trolley reference point, north, m.
    pub y_m: f64,
    /// Heading ψ, rad, counter-clockwise from east; continuous (laps add 2π), not wrapped.
    pub heading_rad: f64,
    /// Distance travelled along the path, m.
    pub distance_m: f64,
    /// Forward speed, m/s.
    pub speed_m_s: f64,
    /// Yaw rate ψ̇, rad/s.
    pub yaw_rate_rad_s: f64,
    /// True platform angles θ (without mounting yaw), rad, continuous.
    pub platform_angle_rad: [f64; 2],
}

/// One simulator output.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum SimEvent {
    /// A raw IMU sample (body frame, before calibration).
    Imu(ImuId, ImuSample),
    /// A cumulative encoder count.
    Encoder(EncoderSample),
    /// Platform commanded rates and step counts.
    Platforms(PlatformSample),
    /// The operator marks a control point.
    ControlPoint(ControlPointMark),
    /// Ground truth.
    Truth(TruthSample),
}

impl SimEvent {
    /// The event's time on the common clock.
    pub fn t(&self) -> TimestampNs {
        match self {
            SimEvent::Imu(_, s) => s.t,
            SimEvent::Encoder(s) => s.t,
            SimEvent::Platforms(s) => s.t,
            SimEvent::ControlPoint(s) => s.t,
            SimEvent::Truth(s) => s.t,
        }
    }
}

/// Sampling clock of one periodic stream: `t_k = offset + round(k · period)`, ns after the
/// start.
#[derive(Clone, Copy, Debug)]
struct StreamClock {
    k: u64,
    period_ns: f64,
    offset_ns: u64,
    next_ns: u64,
}

impl StreamClock {
    fn new(rate_hz: f64, offset_s: f64) -> Self {
        let offset_ns = (offset_s * 1e9).round() as u64;
        Self {
            k: 0,
            period_ns: 1e9 / rate_hz,
            offset_ns,
            next_ns: offset_ns,
        }
    }

    fn advance(&mut self) {
        self.k += 1;
        self.next_ns = self.offset_ns + (self.k as f64 * self.period_ns).round() as u64;
    }
}

const IMU1: usize = 0;
const IMU2: usize = 1;
const ENCODER: usize = 2;
const PLATFORMS: usize = 3;
const TRUTH: usize = 4;
const MARK: usize = 5;

/// The rig simulator. Build it with [`Simulator::new`], read the [`Setup`] the recording
/// carries with [`Simulator::setup`], and iterate the events (time order; ties in the order
/// IMU1, IMU2, encoder, platforms, control point, truth).
///
/// ```
/// use rims_sim::{Scenario, SimEvent, Simulator};
/// let mut scenario = Scenario::default();
/// scenario.duration_s = Some(1.0);
/// let sim = Simulator::new(&scenario, 42).unwrap();
/// let imu = sim.filter(|e| matches!(e, SimEvent::Imu(..))).count();
/// assert_eq!(imu, 200); // two IMUs at 100 Hz for 1 s
/// ```
#[derive(Clone, Debug)]
pub struct Simulator {
    scenario: Scenario,
    course: Course,
    platforms: [PlatformKinematics; 2],
    mounts: [SensorMount; 2],
    env: Environment,
    imus: [ImuErrorModel; 2],
    setup: Setup,
    start_ns: u64,
    end_ns: u64,
    clocks: [StreamClock; 5],
    next_mark: Option<(u64, u32)>,
    mark_index: u64,
    encoder_counts_per_metre_true: f64,
    initial_heading_rad: f64,
    last_t_s: f64,
    reorient: [Reorientation; 2],
}

impl Simulator {
    /// A simulator of `scenario` with random draws from `seed`.
    pub fn new(scenario: &Scenario, seed: u64) -> Result<Simulator, SimError> {
        scenario.validate()?;
        let course = Course::from_scenario(&scenario.course)?;
        let ideal = scenario.ideal;
        let p = &scenario.platforms;
        let platforms = if p.external_control {
            [PlatformKinematics::at_rest(), PlatformKinematics::at_rest()]
        } else {
            let changes = || p.rate_changes.iter().map(|c| (c.t_s, c.f_rot_hz, c.ramp_s));
            [
                PlatformKinematics::scheduled(
                    1.0,
                    p.spinup_start_s,
                    p.spinup_s,
                    p.f_rot_hz,
                    changes(),
                ),
                PlatformKinematics::scheduled(
                    -1.0,
                    p.spinup_start_s,
                    p.spinup_s,
                    p.f_rot_hz,
                    changes(),
                ),
            ]
        };
        let live = if ideal { 0.0 } else { 1.0 };
        let mount = |i: usize| {
            let pos = scenario.trolley.platform_positions_m[i];
            let imu = scenario.imu(i);
            SensorMount::new(
                Vector2::new(pos[0], pos[1]),
                Vector3::from(imu.lever_arm_m),
                live * imu.mounting_yaw_deg.to_radians(),
            )
        };
        let t = &scenario.trolley;
        let env = Environment::new(
            live * t.tilt_roll_deg.to_radians(),
            live * t.tilt_pitch_deg.to_radians(),
            scenario.gravity_m_s2,
            scenario
                .earth
                .enabled
                .then(|| scenario.earth.latitude_deg.to_radians()),
        );
        let rate = scenario.sampling.imu_rate_hz;
        let imus = [
            ImuErrorModel::from_scenario(&scenario.errors, scenario.imu(0), 0, ideal, rate, seed)?,
            ImuErrorModel::from_scenario(&scenario.errors, scenario.imu(1), 1, ideal, rate, seed)?,
        ];
        let setup = Setup {
            trolley: TrolleySetup {
                encoder_counts_per_metre: scenario.encoder.counts_per_metre,
                platform_positions_m: scenario.trolley.platform_positions_m,
            },
            platforms: PlatformsSetup {
                steps_per_revolution: p.steps_per_revolution,
            },
            imu1: imus[0].imu_setup(scenario.imu1.lever_arm_m),
            imu2: imus[1].imu_setup(scenario.imu2.lever_arm_m),
            course: Some(course.course_setup()),
        };
        setup.validate().map_err(|e| SimError::Invalid {
            key: "setup".into(),
            reason: e.to_string(),
        })?;
        let duration_s = scenario
            .duration_s
            .unwrap_or_else(|| course.one_lap_end_s());
        if duration_s.is_nan() || duration_s <= 0.0 {
            return Err(SimError::Invalid {
                key: "duration_s".into(),
                reason: "the run would be empty: give a positive duration".into(),
            });
        }
        let s = &scenario.sampling;
        let clocks = [
            StreamClock::new(s.imu_rate_hz, 0.0),
            StreamClock::new(s.imu_rate_hz, s.imu2_time_offset_s),
            StreamClock::new(s.encoder_rate_hz, 0.0),
            StreamClock::new(s.platforms_rate_hz, 0.0),
            StreamClock::new(s.truth_rate_hz, 0.0),
        ];
        let initial_heading_rad = course.stops()[0].heading_rad;
        let mut sim = Simulator {
            scenario: scenario.clone(),
            platforms,
            mounts: [mount(0), mount(1)],
            env,
            imus,
            setup,
            start_ns: s.start_epoch_s * 1_000_000_000,
            end_ns: (duration_s * 1e9).round() as u64,
            clocks,
            next_mark: None,
            mark_index: 0,
            encoder_counts_per_metre_true: scenario.encoder.counts_per_metre
                * (1.0 + live * scenario.encoder.scale_error),
            initial_heading_rad,
            last_t_s: 0.0,
            reorient: [Reorientation::mounted(); 2],
            course,
        };
        sim.next_mark = sim.mark_ns(0);
        Ok(sim)
    }

    /// The scenario this simulator runs.
    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// What the recording carries: the calibrated models (true + residual), lever arms,
    /// geometry, encoder scale (nominal) and the course with its control points.
    pub fn setup(&self) -> Setup {
        self.setup.clone()
    }

    /// The course.
    pub fn course(&self) -> &Course {
        &self.course
    }

    /// The true error model of IMU `index` (0 or 1), as it stands now.
    pub fn imu_error_model(&self, index: usize) -> &ImuErrorModel {
        &self.imus[index]
    }

    /// The platform motion of platform `index` (0 or 1).
    pub fn platform(&self, index: usize) -> &PlatformKinematics {
        &self.platforms[index]
    }

    /// Start of the common clock.
    pub fn start_time(&self) -> TimestampNs {
        TimestampNs(self.start_ns)
    }

    /// End of the run: no event is at or after it.
    pub fn end_time(&self) -> TimestampNs {
        TimestampNs(self.start_ns + self.end_ns)
    }

    /// Run length, s.
    pub fn duration_s(&self) -> f64 {
        self.end_ns as f64 * 1e-9
    }

    /// Time of the last event produced, s after the start.
    pub fn now_s(&self) -> f64 {
        self.last_t_s
    }

    /// External control (hardware emulator): from the current simulation time on, ramp
    /// platform 1 and 2 to `rates_rad_s` (signed, rad/s about each platform's +z) with the
    /// scenario's `platforms.max_accel_rad_s2`. Only when `platforms.external_control`.
    pub fn set_platform_rate_command(&mut self, rates_rad_s: [f64; 2]) -> Result<(), SimError> {
        if !self.scenario.platforms.external_control {
            return Err(SimError::NotExternal);
        }
        if rates_rad_s.iter().any(|r| !r.is_finite()) {
            return Err(SimError::Invalid {
                key: "platform rate command".into(),
                reason: "must be finite".into(),
            });
        }
        let a_max = self.scenario.platforms.max_accel_rad_s2;
        let t = self.last_t_s;
        for (k, &rate) in self.platforms.iter_mut().zip(&rates_rad_s) {
            let now = k.state_at(t).rate_rad_s;
            // raised cosine peaks at Δω·π/(2T)
            let ramp = (rate - now).abs() * std::f64::consts::PI / (2.0 * a_max);
            k.push_ramp(t, rate, ramp);
        }
        Ok(())
    }

    /// External control (hardware emulator): from the current simulation time on, turn IMU
    /// `index` (0 or 1) against its platform to `platform_from_sensor` over `duration_s`
    /// (the sensor taken into a calibration cube; identity puts it back on its mount). See
    /// [`Reorientation`]. Only when `platforms.external_control`.
    pub fn reorient_imu(
        &mut self,
        index: usize,
        platform_from_sensor: nalgebra::Rotation3<f64>,
        duration_s: f64,
    ) -> Result<(), SimError> {
        self.check_reorient(index, duration_s)?;
        let t = self.last_t_s;
        self.reorient[index] = self.reorient[index].then_to(t, platform_from_sensor, duration_s);
        Ok(())
    }

    /// External control: turn IMU `index` by `revolutions` whole turns about the platform
    /// axis (the vertical on a level trolley) over `duration_s`, ending where it started.
    pub fn turn_imu(
        &mut self,
        index: usize,
        revolutions: f64,
        duration_s: f64,
    ) -> Result<(), SimError> {
        self.check_reorient(index, duration_s)?;
        let t = self.last_t_s;
        let r = &self.reorient[index];
        let axis = r.at(t).0.inverse() * Vector3::z();
        self.reorient[index] = r.then_turn(
            t,
            nalgebra::Unit::new_normalize(axis),
            revolutions * std::f64::consts::TAU,
            duration_s,
        );
        Ok(())
    }

    /// IMU `index`'s attitude against its platform at the current simulation time.
    pub fn imu_attitude(&self, index: usize) -> nalgebra::Rotation3<f64> {
        self.reorient[index.min(1)].at(self.last_t_s).0
    }

    fn check_reorient(&self, index: usize, duration_s: f64) -> Result<(), SimError> {
        if !self.scenario.platforms.external_control {
            return Err(SimError::NotExternal);
        }
        if index > 1 || !duration_s.is_finite() || duration_s < 0.0 {
            return Err(SimError::Invalid {
                key: "IMU reorientation".into(),
                reason: "needs IMU index 0 or 1 and a finite, non-negative duration".into(),
            });
        }
        Ok(())
    }

    /// The trolley's true state at `t_s` seconds after the start.
    pub fn trolley_state(&self, t_s: f64) -> TrolleyState {
        self.course.state_at(t_s)
    }

    /// Ground truth at `rel_ns` after the start.
    pub fn truth_at(&self, rel_ns: u64) -> TruthSample {
        let t_s = rel_ns as f64 * 1e-9;
        let s = self.course.state_at(t_s);
        TruthSample {
            t: TimestampNs(self.start_ns + rel_ns),
            x_m: s.position_nav_m.x,
            y_m: s.position_nav_m.y,
            heading_rad: s.heading_rad,
            distance_m: s.distance_m,
            speed_m_s: s.speed_m_s,
            yaw_rate_rad_s: s.yaw_rate_rad_s,
            platform_angle_rad: [
                self.platforms[0].state_at(t_s).angle_rad,
                self.platforms[1].state_at(t_s).angle_rad,
            ],
        }
    }

    fn mark_ns(&self, n: u64) -> Option<(u64, u32)> {
        self.course
            .mark(n)
            .map(|(t, id)| ((t * 1e9).round() as u64, id))
    }

    #[inline]
    fn imu_sample(&mut self, i: usize, rel_ns: u64) -> ImuSample {
        let t_s = rel_ns as f64 * 1e-9;
        let trolley = self.course.state_at(t_s);
        let platform = self.platforms[i].state_at(t_s);
        let mut truth = body_truth(&trolley, &platform, &self.mounts[i], &self.env);
        if !self.reorient[i].is_mounted() {
            truth = self.reorient[i].apply(t_s, &truth);
        }
        let (gyro, accel) = self.imus[i].measure(t_s, &truth, platform.rate_rad_s);
        ImuSample {
            t: TimestampNs(self.start_ns + rel_ns),
            gyro_body_rad_s: gyro,
            accel_body_m_s2: accel,
        }
    }

    fn encoder_sample(&self, rel_ns: u64) -> EncoderSample {
        let s = self.course.state_at(rel_ns as f64 * 1e-9);
        // a wheel at lateral offset y runs s − y·Δψ
        let wheel_m = s.distance_m
            - self.scenario.encoder.wheel_y_m * (s.heading_rad - self.initial_heading_rad);
        EncoderSample {
            t: TimestampNs(self.start_ns + rel_ns),
            count: (wheel_m * self.encoder_counts_per_metre_true).floor() as i64,
        }
    }

    fn platform_sample(&self, rel_ns: u64) -> PlatformSample {
        let t_s = rel_ns as f64 * 1e-9;
        let n = self.scenario.platforms.steps_per_revolution;
        let [p1, p2] = &self.platforms;
        PlatformSample {
            t: TimestampNs(self.start_ns + rel_ns),
            commanded_rate_rad_s: [p1.commanded_rate_at(t_s), p2.commanded_rate_at(t_s)],
            steps: [
                steps_from_angle(p1.state_at(t_s).angle_rad, n),
                steps_from_angle(p2.state_at(t_s).angle_rad, n),
            ],
        }
    }
}

impl Iterator for Simulator {
    type Item = SimEvent;

    fn next(&mut self) -> Option<SimEvent> {
        let mut best = IMU1;
        let mut best_ns = self.clocks[IMU1].next_ns;
        for (i, c) in self.clocks.iter().enumerate().skip(1) {
            if c.next_ns < best_ns {
                best = i;
                best_ns = c.next_ns;
            }
        }
        if let Some((t, _)) = self.next_mark {
            // ties: a mark goes before truth, after everything else
            if t < best_ns || (t == best_ns && best == TRUTH) {
                best = MARK;
                best_ns = t;
            }
        }
        if best_ns >= self.end_ns {
            return None;
        }
        self.last_t_s = best_ns as f64 * 1e-9;
        let event = match best {
            IMU1 | IMU2 => {
                let id = if best == IMU1 {
                    ImuId::Imu1
                } else {
                    ImuId::Imu2
                };
                SimEvent::Imu(id, self.imu_sample(best, best_ns))
            }
            ENCODER => SimEvent::Encoder(self.encoder_sample(best_ns)),
            PLATFORMS => SimEvent::Platforms(self.platform_sample(best_ns)),
            MARK => {
                let (_, id) = self.next_mark.expect("chosen, so present");
                self.mark_index += 1;
                self.next_mark = self.mark_ns(self.mark_index);
                SimEvent::ControlPoint(ControlPointMark {
                    t: TimestampNs(self.start_ns + best_ns),
                    id,
                })
            }
            _ => SimEvent::Truth(self.truth_at(best_ns)),
        };
        if best < self.clocks.len() {
            self.clocks[best].advance();
        }
        Some(event)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::CourseKind;
    use rims_core::frames::{split_counter_rotation, TAU};

    fn short(duration_s: f64) -> Scenario {
        Scenario {
            duration_s: Some(duration_s),
            ..Scenario::default()
        }
    }

    /// Ideal sensors with no noise and no quantisation: raw = true model exactly.
    fn noiseless(mut s: Scenario) -> Scenario {
        s.ideal = true;
        s.errors.gyro.noise_density_deg_s_sqrt_hz = 0.0;
        s.errors.accel.noise_density_ug_sqrt_hz = 0.0;
        s.errors.gyro.lsb_deg_s = 0.0;
        s.errors.accel.lsb_mg = 0.0;
        s
    }

    #[test]
    fn deterministic_per_seed_and_time_ordered() {
        let a: Vec<SimEvent> = Simulator::new(&short(60.0), 5).unwrap().collect();
        let b: Vec<SimEvent> = Simulator::new(&short(60.0), 5).unwrap().collect();
        let c: Vec<SimEvent> = Simulator::new(&short(60.0), 6).unwrap().collect();
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert!(a.windows(2).all(|w| w[0].t() <= w[1].t()));
        let imu1 = a
            .iter()
            .filter(|e| matches!(e, SimEvent::Imu(ImuId::Imu1, _)))
            .count();
        assert_eq!(imu1, 6000);
        let first_imu2 = a
            .iter()
            .find_map(|e| match e {
                SimEvent::Imu(ImuId::Imu2, s) => Some(s.t),
                _ => None,
            })
            .unwrap();
        assert_eq!(
            first_imu2.ns_since(TimestampNs(1_767_225_600_000_000_000)),
            2_500_000
        );
    }

    #[test]
    fn static_level_ideal_imu_reads_plus_g() {
        let mut s = noiseless(short(3.0));
        s.course.kind = CourseKind::Static;
        s.imu1.lever_arm_m = [0.0; 3];
        let sim = Simulator::new(&s, 1).unwrap();
        let cal = sim.imu_error_model(0).accel.calibrated_model;
        let gcal = sim.imu_error_model(0).gyro.calibrated_model;
        for e in sim {
            if let SimEvent::Imu(ImuId::Imu1, m) = e {
                let f = cal.correct(&m.accel_body_m_s2);
                assert!((f - Vector3::new(0.0, 0.0, 9.81)).norm() < 1e-12, "{f}");
                assert!(gcal.correct(&m.gyro_body_rad_s).norm() < 1e-12);
            }
        }
    }

    #[test]
    fn whole_chain_matches_closed_form_on_the_course() {
        // ideal, noiseless: corrected gyro z = ψ̇ + θ̇ and the pair split recovers ψ̇ and ω_r;
        // at steady rotation and at rest the accelerometer reads −ω² r + g ẑ.
        let s = noiseless(short(120.0));
        let sim = Simulator::new(&s, 3).unwrap();
        let cal = [0, 1].map(|i| sim.imu_error_model(i).gyro.calibrated_model);
        let acal = sim.imu_error_model(0).accel.calibrated_model;
        let reference = sim.clone();
        let mut last = [0.0; 2];
        let mut checked = 0;
        for e in sim {
            if let SimEvent::Imu(id, m) = e {
                let i = id.index();
                let t_s = m.t.seconds_since(reference.start_time());
                let trolley = reference.trolley_state(t_s);
                let plat = reference.platform(i).state_at(t_s);
                let w = cal[i].correct(&m.gyro_body_rad_s);
                assert!((w.z - (trolley.yaw_rate_rad_s + plat.rate_rad_s)).abs() < 1e-12);
                last[i] = w.z;
                if id == ImuId::Imu1 && t_s > 20.0 && t_s < 40.0 {
                    let f = acal.correct(&m.accel_body_m_s2);
                    let r = Vector3::from(s.imu1.lever_arm_m);
                    let expect = -TAU * TAU * Vector3::new(r.x, r.y, 0.0) + Vector3::z() * 9.81;
                    assert!((f - expect).norm() < 1e-9, "{f} vs {expect}");
                    checked += 1;
                }
                if id == ImuId::Imu2 && t_s > 20.0 {
                    // IMU2 lags by 2.5 ms; at steady rate both see the same ψ̇ ≈ const
                    let (rot, _) = split_counter_rotation(last[0], last[1]);
                    assert!((rot - TAU).abs() < 1e-3 || t_s > 40.0);
                }
            }
        }
        assert!(checked > 1000);
    }

    #[test]
    fn one_lap_marks_all_nine_control_points_on_the_surveyed_points() {
        let sim = Simulator::new(&Scenario::default(), 2).unwrap();
        let setup = sim.setup();
        let course = setup.course.clone().unwrap();
        assert_eq!(course.control_points.len(), 9);
        assert_eq!(
            (course.control_points[0].x, course.control_points[0].y),
            (course.control_points[8].x, course.control_points[8].y)
        );
        let reference = sim.clone();
        let mut ids = Vec::new();
        let mut last_truth = None;
        let mut encoder_last = 0;
        for e in sim {
            match e {
                SimEvent::ControlPoint(m) => {
                    ids.push(m.id);
                    let truth = reference.truth_at(m.t.ns_since(reference.start_time()) as u64);
                    let cp = course.control_points.iter().find(|c| c.id == m.id).unwrap();
                    assert!((truth.x_m - cp.x).abs() < 1e-9 && (truth.y_m - cp.y).abs() < 1e-9);
                    assert_eq!(truth.speed_m_s, 0.0);
                }
                SimEvent::Truth(t) => last_truth = Some(t),
                SimEvent::Encoder(s) => encoder_last = s.count,
                _ => {}
            }
        }
        assert_eq!(ids, (1..=9).collect::<Vec<_>>());
        let end = last_truth.unwrap();
        assert!((end.x_m - 1.0).abs() < 1e-9 && end.y_m.abs() < 1e-9);
        assert!((end.heading_rad - TAU).abs() < 1e-9);
        // encoder: true counts per metre are 0.2 % more than the setup says
        let lap = 28.0 + std::f64::consts::PI * 2.0;
        let measured = encoder_last as f64 / setup.trolley.encoder_counts_per_metre;
        assert!((measured / lap - 1.002).abs() < 1e-5, "{measured}");
    }

    #[test]
    fn longer_runs_drive_more_laps() {
        let sim = Simulator::new(&Scenario::default(), 2).unwrap();
        let lap = sim.course().lap_s();
        let one = sim.duration_s();
        let sim = Simulator::new(&short(one + lap + 1.0), 2).unwrap();
        let ids: Vec<u32> = sim
            .filter_map(|e| match e {
                SimEvent::ControlPoint(m) => Some(m.id),
                _ => None,
            })
            .collect();
        assert_eq!(ids.len(), 17);
        assert_eq!(&ids[9..], &[2, 3, 4, 5, 6, 7, 8, 9]);
    }

    #[test]
    fn steps_follow_the_platform_angle() {
        let sim = Simulator::new(&short(30.0), 4).unwrap();
        let reference = sim.clone();
        for e in sim {
            if let SimEvent::Platforms(p) = e {
                let t_s = p.t.seconds_since(reference.start_time());
                for i in 0..2 {
                    let angle = reference.platform(i).state_at(t_s).angle_rad;
                    let from_steps = p.steps[i] as f64 * TAU / 3200.0;
                    assert!((angle - from_steps).abs() <= 0.5 * TAU / 3200.0 + 1e-12);
                }
                if t_s > 10.0 {
                    assert_eq!(p.commanded_rate_rad_s, [TAU, -TAU]);
                    assert!(p.steps[0] > 0 && p.steps[1] < 0);
                }
            }
        }
    }

    #[test]
    fn shipped_scenarios_behave_as_their_comments_say() {
        let rc =
            Scenario::from_toml_str(include_str!("../../../scenarios/rate-change.toml")).unwrap();
        let sim = Simulator::new(&rc, 1).unwrap();
        assert!(sim.duration_s() > sim.course().initial_static_s() + 2.0 * sim.course().lap_s());
        for c in &rc.platforms.rate_changes {
            assert!(
                sim.trolley_state(c.t_s).speed_m_s > 0.0,
                "change at {}",
                c.t_s
            );
            let after = sim.platform(1).state_at(c.t_s + c.ramp_s).rate_rad_s;
            assert!((after + TAU * c.f_rot_hz).abs() < 1e-12);
        }
        let wp =
            Scenario::from_toml_str(include_str!("../../../scenarios/waypoints.toml")).unwrap();
        let sim = Simulator::new(&wp, 1).unwrap();
        let marks = sim
            .filter(|e| matches!(e, SimEvent::ControlPoint(_)))
            .count();
        assert_eq!(marks, 6);
    }

    /// Independent check of the exact kinematics: place the sensor in the navigation frame
    /// from the truth alone (`p = P + Rz(ψ)·R_tilt·(c + Rz(θ')·r)`, orientation
    /// `Rz(ψ)·R_tilt·Rz(θ')`), differentiate numerically, and compare with what the
    /// noiseless ideal-calibrated IMUs report, with tilt and mounting yaw switched on.
    #[test]
    fn imu_readings_match_numerical_differentiation_of_the_pose() {
        use nalgebra::{Matrix3, Rotation3};
        let mut s = noiseless(short(400.0));
        s.ideal = false; // keep tilt and mounting yaw ...
        let e = &mut s.errors;
        for v in [
            &mut e.gyro.residual_bias_deg_s,
            &mut e.gyro.residual_scale,
            &mut e.gyro.residual_misalignment_rad,
            &mut e.gyro.bias_random_walk_deg_s_sqrt_s,
            &mut e.gyro.warmup_bias_deg_s,
            &mut e.gyro.scale_random_walk_sqrt_s,
            &mut e.gyro.rotation_scale_z,
            &mut e.accel.residual_bias_mg,
            &mut e.accel.residual_scale,
            &mut e.accel.residual_misalignment_rad,
            &mut e.accel.bias_random_walk_ug_sqrt_s,
            &mut e.accel.warmup_bias_mg,
            &mut e.accel.scale_random_walk_sqrt_s,
        ] {
            *v = 0.0; // ... but no sensor errors beyond the calibrated static model
        }
        s.trolley.tilt_roll_deg = 0.5;
        s.trolley.tilt_pitch_deg = -0.3;
        s.imu1.lever_arm_m = [0.03, -0.01, 0.005];
        s.platforms.rate_changes = vec![crate::scenario::RateChange {
            t_s: 70.0,
            f_rot_hz: 1.35,
            ramp_s: 3.0,
        }];
        let sim = Simulator::new(&s, 8).unwrap();
        let level_from_trolley: Matrix3<f64> =
            (Rotation3::from_axis_angle(&Vector3::x_axis(), 0.5f64.to_radians())
                * Rotation3::from_axis_angle(&Vector3::y_axis(), -0.3f64.to_radians()))
            .into_inner();
        let rz = |a: f64| Rotation3::from_axis_angle(&Vector3::z_axis(), a).into_inner();
        let mut checked = 0;
        for i in 0..2 {
            let imu = s.imu(i);
            let c = s.trolley.platform_positions_m[i];
            let c = Vector3::new(c[0], c[1], 0.0);
            let r = Vector3::from(imu.lever_arm_m);
            let yaw = imu.mounting_yaw_deg.to_radians();
            let pose = |t: f64| {
                let tr = sim.trolley_state(t);
                let th = sim.platform(i).state_at(t).angle_rad + yaw;
                let nav_from_trolley = rz(tr.heading_rad) * level_from_trolley;
                let p = Vector3::new(tr.position_nav_m.x, tr.position_nav_m.y, 0.0)
                    + nav_from_trolley * (c + rz(th) * r);
                (p, nav_from_trolley * rz(th))
            };
            let model = sim.imu_error_model(i);
            let (gcal, acal) = (model.gyro.calibrated_model, model.accel.calibrated_model);
            let mut run = sim.clone();
            // sample during the spin-up, the initial stop, the first straight, arcs and the
            // rate ramp (t = 70 … 73 s is on the first arc)
            for t in [
                7.3, 8.9, 41.1, 43.5, 55.0, 67.8, 70.5, 71.9, 72.4, 75.0, 98.7, 101.0,
            ] {
                let rel_ns = (t * 1e9) as u64;
                let m = run.imu_sample(i, rel_ns);
                let t = rel_ns as f64 * 1e-9;
                let h = 1e-4;
                let (p0, r0) = pose(t);
                let (pp, rp) = pose(t + h);
                let (pm, rm) = pose(t - h);
                let a_nav = (pp - 2.0 * p0 + pm) / (h * h);
                let f_body = r0.transpose() * (a_nav + Vector3::z() * 9.81);
                // body rate: rotation vector of the body's turn from t − h to t + h
                let w_body =
                    Rotation3::from_matrix_unchecked(rm.transpose() * rp).scaled_axis() / (2.0 * h);
                let f = acal.correct(&m.accel_body_m_s2);
                let g = gcal.correct(&m.gyro_body_rad_s);
                assert!(
                    (f - f_body).norm() < 2e-5,
                    "imu{} t={t}: {f} vs {f_body}",
                    i + 1
                );
                assert!(
                    (g - w_body).norm() < 1e-6,
                    "imu{} t={t}: {g} vs {w_body}",
                    i + 1
                );
                checked += 1;
            }
        }
        assert_eq!(checked, 24);
    }

    #[test]
    fn external_control_follows_commands() {
        let mut s = short(10.0);
        s.platforms.external_control = true;
        let mut sim = Simulator::new(&s, 1).unwrap();
        assert!(Simulator::new(&short(1.0), 1)
            .unwrap()
            .set_platform_rate_command([1.0, -1.0])
            .is_err());
        for _ in 0..200 {
            sim.next();
        }
        let t0 = sim.now_s();
        sim.set_platform_rate_command([TAU, -TAU]).unwrap();
        let mut last = None;
        for e in sim.by_ref() {
            if let SimEvent::Platforms(p) = e {
                last = Some(p);
            }
        }
        let p = last.unwrap();
        assert_eq!(p.commanded_rate_rad_s, [TAU, -TAU]);
        assert!((sim.platform(0).state_at(9.0).rate_rad_s - TAU).abs() < 1e-12);
        assert_eq!(sim.platform(0).state_at(t0 - 0.1).rate_rad_s, 0.0);
    }
}
