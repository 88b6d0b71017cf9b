//! Stage 10 — error-state Kalman filter (forward, live) and Rauch–Tung–Striebel smoother
//! (reprocessing) fusing the pair, stops and the encoder.
//!
//! Nominal state (planar, trolley origin): position `p` and velocity `v` (east/north),
//! heading `ψ`, the pair's turn-rate error `b_g + c·ω_rot` (bias and sensitivity to the
//! platform rate), trolley-frame accelerometer biases `b_a` (level/leakage), the encoder
//! scale error `k` (`d_encoder = (1 + k)·d_forward`) and a clone `p_c` of the position at
//! the start of the current measurement block. Errors are `δ = true − estimate`, with
//! `nav_from_trolley = Rz(ψ)` ([`crate::frames`]):
//!
//! ```text
//! δṗ = δv
//! δv̇ = J·Rz(ψ)·(a − b_a)·δψ − Rz(ψ)·δb_a + noise          J = [[0, −1], [1, 0]]
//! δψ̇ = −δb_g − ω_rot·δc + noise          (0 at a stop: the heading is held)
//! δḃ_g, δḃ_a = random walks;  δċ = δk̇ = δṗ_c = 0
//! ```
//!
//! Propagation runs every IMU epoch; measurements are applied at block boundaries
//! (`block_s`, default 0.1 s): at stops ZUPT (`v = 0`) and ZARU (the block's mean turn rate
//! is `b_g + c·ω_rot`) over blocks whose platform rate has settled, and over every block of
//! a later stop that has no settled block (a rate that keeps changing); at a stop with
//! settled blocks (the initial static period, a rate step during a stop) the unsettled ones
//! are differenced instead, and the change of the turn rate measures `c` alone (times the
//! change of `ω_rot`: the rate transients are no evidence on `b_g`); the encoder's distance
//! over the block against the block's forward displacement `u(ψ)ᵀ(p − p_c)`, and the
//! non-holonomic constraint (no sideways displacement `u⊥(ψ)ᵀ(p − p_c)`), every
//! displacement projected on the heading at the middle of its epoch. The clone makes both
//! exact for the whole block: a mean speed taken as the velocity at the block's end would
//! leave about half of every block's velocity error in the position. After the updates the
//! clone is reset to the position (`δp_c ← δp`, the first factor of the next block's
//! transition). Each update is injected into the nominal state and the error reset.
//!
//! The accelerations are the rotation filter's output, whose error is not the sensors'
//! white noise alone: the band stop also removes part of the trolley's own starts and stops
//! (most at slow rotation). That error is in the process noise
//! ([`KalmanConfig::rotation_filter_accel_noise_m_s2_sqrt_hz`], added to the sensors'
//! density), so the filter does not hold the inertial distance above the encoder's. For reprocessing the forward pass keeps, per block,
//! the prior and posterior covariances and the block transition; the RTS pass then smooths
//! the block states, and each epoch gets the smoothed correction interpolated between its
//! two block boundaries. All matrices are fixed-size (stack), so the forward filter never
//! allocates (the history for the smoother is reserved by the caller).

use crate::dsp::smooth::OnePole;
use crate::frames::{rotate_xy, wrap_pi};
use crate::nav::fusion::origin_accel_from_point;
use crate::nav::fusion::TURN_RATE_SMOOTHING_S;
use crate::nav::mechanize::{heading_trapezoid, velocity_position_trapezoid};
use nalgebra::{SMatrix, SVector, Vector2};
use serde::{Deserialize, Serialize};

/// Number of error states.
pub const N: usize = 12;
type Mat = SMatrix<f64, N, N>;
type Vecn = SVector<f64, N>;

const IP: usize = 0;
const IV: usize = 2;
const IPSI: usize = 4;
const IBG: usize = 5;
const IC: usize = 6;
const IBA: usize = 7;
const IK: usize = 9;
const IPC: usize = 10;

/// Noise and timing of the fused filter.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct KalmanConfig {
    /// Measurement block length, s.
    pub block_s: f64,
    /// White noise of the pair's horizontal acceleration, m/s²/√Hz (`None`: from the setup's
    /// noise keys, else measured over the initial static period, else 1e-3).
    pub accel_noise_m_s2_sqrt_hz: Option<f64>,
    /// Error of the rotation filter's output on the trolley's own accelerations, as a white
    /// density added (root sum square) to the sensors', m/s²/√Hz. On a recording of the
    /// independent simulator at 0.25 Hz rotation (default noise, seed 1) the filter held
    /// the inertial distance too firmly without it (`fused` δ 0.0021 against the encoder's
    /// 0.0003); 0.0004 with 0.01.
    pub rotation_filter_accel_noise_m_s2_sqrt_hz: f64,
    /// White noise of the pair's turn rate, rad/s/√Hz (`None`: from the setup's noise keys,
    /// else measured over the initial static period, else 1e-4).
    pub gyro_noise_rad_s_sqrt_hz: Option<f64>,
    /// Random walk of the turn-rate bias, rad/s/√s.
    pub gyro_bias_random_walk: f64,
    /// Random walk of the trolley-frame accelerometer biases, m/s²/√s.
    pub accel_bias_random_walk: f64,
    /// Initial uncertainty of the turn-rate bias, rad/s.
    pub gyro_bias_sigma0: f64,
    /// Initial uncertainty of the rate sensitivity `c`.
    pub rate_coeff_sigma0: f64,
    /// Initial uncertainty of the accelerometer biases, m/s².
    pub accel_bias_sigma0: f64,
    /// Initial uncertainty of the encoder scale error (a calibrated encoder: 0.1 %).
    pub encoder_scale_sigma0: f64,
    /// ZUPT velocity noise, m/s.
    pub zupt_sigma_m_s: f64,
    /// Encoder speed noise, m/s (its distance over a block: this times the block's length).
    pub encoder_sigma_m_s: f64,
    /// Non-holonomic constraint noise, m/s (0 disables the constraint; the sideways
    /// displacement over a block: this times the block's length).
    pub nhc_sigma_m_s: f64,
    /// The constraint applies only while the turn rate is below this, rad/s. The default
    /// applies it in turns too: the trolley origin moves along its heading (the encoder
    /// method's assumption as well).
    pub nhc_max_turn_rate_rad_s: f64,
}

impl Default for KalmanConfig {
    fn default() -> Self {
        Self {
            block_s: 0.1,
            accel_noise_m_s2_sqrt_hz: None,
            rotation_filter_accel_noise_m_s2_sqrt_hz: 0.01,
            gyro_noise_rad_s_sqrt_hz: None,
            gyro_bias_random_walk: 5e-6,
            accel_bias_random_walk: 2e-5,
            gyro_bias_sigma0: 0.02,
            rate_coeff_sigma0: 1e-3,
            accel_bias_sigma0: 0.05,
            encoder_scale_sigma0: 1e-3,
            zupt_sigma_m_s: 0.002,
            encoder_sigma_m_s: 0.003,
            nhc_sigma_m_s: 0.005,
            nhc_max_turn_rate_rad_s: 10.0,
        }
    }
}

/// The nominal state.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct FusedState {
    /// Position east/north, m.
    pub p_m: [f64; 2],
    /// Velocity east/north, m/s.
    pub v_m_s: [f64; 2],
    /// Heading, rad (unwrapped).
    pub heading_rad: f64,
    /// Turn-rate bias, rad/s.
    pub gyro_bias_rad_s: f64,
    /// Turn-rate sensitivity to the platform rate (dimensionless).
    pub rate_coeff: f64,
    /// Trolley-frame accelerometer biases, m/s².
    pub accel_bias_m_s2: [f64; 2],
    /// Encoder scale error.
    pub encoder_scale: f64,
    /// Position at the start of the current measurement block (the clone), m.
    pub p_block_start_m: [f64; 2],
}

impl FusedState {
    fn to_vec(self) -> Vecn {
        Vecn::from_column_slice(&[
            self.p_m[0],
            self.p_m[1],
            self.v_m_s[0],
            self.v_m_s[1],
            self.heading_rad,
            self.gyro_bias_rad_s,
            self.rate_coeff,
            self.accel_bias_m_s2[0],
            self.accel_bias_m_s2[1],
            self.encoder_scale,
            self.p_block_start_m[0],
            self.p_block_start_m[1],
        ])
    }

    fn inject(&mut self, d: &Vecn) {
        self.p_m[0] += d[IP];
        self.p_m[1] += d[IP + 1];
        self.v_m_s[0] += d[IV];
        self.v_m_s[1] += d[IV + 1];
        self.heading_rad += d[IPSI];
        self.gyro_bias_rad_s += d[IBG];
        self.rate_coeff += d[IC];
        self.accel_bias_m_s2[0] += d[IBA];
        self.accel_bias_m_s2[1] += d[IBA + 1];
        self.encoder_scale += d[IK];
        self.p_block_start_m[0] += d[IPC];
        self.p_block_start_m[1] += d[IPC + 1];
    }

    /// `a ⊖ b` in error coordinates (heading wrapped).
    fn minus(&self, b: &FusedState) -> Vecn {
        let mut d = self.to_vec() - b.to_vec();
        d[IPSI] = wrap_pi(d[IPSI]);
        d
    }
}

/// Inputs of one epoch.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FusedInput {
    /// Seconds since the previous epoch.
    pub dt_s: f64,
    /// The pair's turn rate `ω_motion`, rad/s (before error removal).
    pub omega_motion_rad_s: f64,
    /// Smoothed platform rate `ω_rot`, rad/s.
    pub omega_rot_rad_s: f64,
    /// The pair's trolley-frame horizontal acceleration (rotation removed), m/s².
    pub accel_trolley_m_s2: [f64; 2],
    /// Encoder distance so far, m (`None` without an encoder, and while it is held at its
    /// last value: no encoder update is made over a block with such an epoch).
    pub encoder_m: Option<f64>,
    /// Whether the stop detector says the trolley stands.
    pub stationary: bool,
    /// Whether the platform rate has settled. While it has not (spin-up), the filtered
    /// accelerations carry transients and a standing platform's bias is not averaged out:
    /// when the rate settles (this turning true) the accelerometer-bias states are reset to
    /// their prior once, forgetting what they learnt from the transient. A rate that keeps
    /// changing (never "settled") does not reset them: the retuned filter tracks it. At a
    /// stop with settled blocks ZARU uses only those; the others measure the rate
    /// sensitivity alone (see the module docs).
    pub rate_settled: bool,
}

#[derive(Clone, Copy, Debug)]
struct BlockAcc {
    n: usize,
    t_s: f64,
    all_still: bool,
    all_settled: bool,
    sum_w: f64,
    sum_wrot: f64,
    /// Forward and sideways displacement over the block, each epoch's projected on the
    /// heading at the middle of the epoch, m.
    fwd_m: f64,
    side_m: f64,
    enc_start: Option<f64>,
    /// Whether an epoch of the block had no (fresh) encoder distance.
    enc_gap: bool,
}

impl BlockAcc {
    fn new(enc: Option<f64>) -> Self {
        Self {
            n: 0,
            t_s: 0.0,
            all_still: true,
            all_settled: true,
            sum_w: 0.0,
            sum_wrot: 0.0,
            fwd_m: 0.0,
            side_m: 0.0,
            enc_start: enc,
            enc_gap: false,
        }
    }
}

/// The non-identity entries of the per-epoch transition `Φ = I + F·dt`. Multiplying by it
/// touches only the rows (columns) `IP..IPSI`; the terms are added in ascending column
/// order, as in the dense product, so the result is the same as `Φ·M` / `M·Φᵀ`.
#[derive(Clone, Copy, Debug)]
struct Transition {
    dt: f64,
    v_psi: [f64; 2],
    v_ba: [[f64; 2]; 2],
    psi_bg: f64,
    psi_c: f64,
}

impl Transition {
    /// `m ← Φ·m`.
    #[inline]
    fn left_mul(&self, m: &mut Mat) {
        for j in 0..N {
            let c = m.column(j);
            let (p0, p1, v0, v1, psi) = (c[IP], c[IP + 1], c[IV], c[IV + 1], c[IPSI]);
            let (bg, rc, ba0, ba1) = (c[IBG], c[IC], c[IBA], c[IBA + 1]);
            let mut c = m.column_mut(j);
            c[IP] = p0 + self.dt * v0;
            c[IP + 1] = p1 + self.dt * v1;
            c[IV] = v0 + self.v_psi[0] * psi + self.v_ba[0][0] * ba0 + self.v_ba[0][1] * ba1;
            c[IV + 1] = v1 + self.v_psi[1] * psi + self.v_ba[1][0] * ba0 + self.v_ba[1][1] * ba1;
            c[IPSI] = psi + self.psi_bg * bg + self.psi_c * rc;
        }
    }

    /// `m ← m·Φᵀ`.
    #[inline]
    fn right_mul_transpose(&self, m: &mut Mat) {
        for i in 0..N {
            let (p0, p1, v0, v1, psi) = (
                m[(i, IP)],
                m[(i, IP + 1)],
                m[(i, IV)],
                m[(i, IV + 1)],
                m[(i, IPSI)],
            );
            let (bg, rc, ba0, ba1) = (m[(i, IBG)], m[(i, IC)], m[(i, IBA)], m[(i, IBA + 1)]);
            m[(i, IP)] = p0 + v0 * self.dt;
            m[(i, IP + 1)] = p1 + v1 * self.dt;
            m[(i, IV)] = v0 + psi * self.v_psi[0] + ba0 * self.v_ba[0][0] + ba1 * self.v_ba[0][1];
            m[(i, IV + 1)] =
                v1 + psi * self.v_psi[1] + ba0 * self.v_ba[1][0] + ba1 * self.v_ba[1][1];
            m[(i, IPSI)] = psi + bg * self.psi_bg + rc * self.psi_c;
        }
    }
}

/// One block of the forward pass, kept for the smoother.
#[derive(Clone, Copy, Debug)]
pub struct BlockRecord {
    /// Epoch index of the boundary that ends the block.
    pub end_epoch: usize,
    /// Nominal state at the boundary before the update.
    pub prior: FusedState,
    /// Covariance before the update.
    pub p_prior: Mat,
    /// Nominal state after the update.
    pub post: FusedState,
    /// Covariance after the update.
    pub p_post: Mat,
    /// Transition of the error state over the block that ends here.
    pub phi: Mat,
}

/// White-noise densities measured over the initial static period (settled samples of the
/// first stop), for sensors whose density neither the configuration nor the setup gives.
#[derive(Clone, Copy, Debug, Default)]
struct StaticNoise {
    accel: bool,
    gyro: bool,
    done: bool,
    n: f64,
    dt_sum: f64,
    mean_w: f64,
    m2_w: f64,
    mean_a: [f64; 2],
    m2_a: [f64; 2],
}

impl StaticNoise {
    /// Fewest samples for an estimate (else the resolved defaults stay).
    const MIN_SAMPLES: f64 = 100.0;

    fn add(&mut self, dt: f64, w: f64, a: [f64; 2]) {
        // Welford
        self.n += 1.0;
        self.dt_sum += dt;
        let d = w - self.mean_w;
        self.mean_w += d / self.n;
        self.m2_w += d * (w - self.mean_w);
        for ((x, mean), m2) in a.iter().zip(&mut self.mean_a).zip(&mut self.m2_a) {
            let d = x - *mean;
            *mean += d / self.n;
            *m2 += d * (x - *mean);
        }
    }

    /// `(accel², gyro²)` densities: the samples' variance times their mean interval.
    fn densities_sq(&self) -> Option<(f64, f64)> {
        (self.n >= Self::MIN_SAMPLES).then(|| {
            let dt = self.dt_sum / self.n;
            let va = 0.5 * (self.m2_a[0] + self.m2_a[1]) / (self.n - 1.0);
            let vw = self.m2_w / (self.n - 1.0);
            (va * dt, vw * dt)
        })
    }
}

/// The forward error-state filter.
#[derive(Clone, Debug)]
pub struct FusedFilter {
    cfg: KalmanConfig,
    accel_q: f64,
    gyro_q: f64,
    static_noise: StaticNoise,
    block_n: usize,
    /// The nominal state.
    pub state: FusedState,
    p: Mat,
    phi: Mat,
    acc: BlockAcc,
    epoch: usize,
    prev_rate: Option<f64>,
    prev_a_nav: Option<[f64; 2]>,
    last_enc: Option<f64>,
    /// `rate_settled` of the previous epoch (the reset happens on its rising edge).
    rate_was_settled: bool,
    /// A block with motion has ended: the initial static period is over.
    moved: bool,
    /// The current stop has had a block with a settled rate.
    stop_settled: bool,
    /// The previous block's mean turn rate, mean platform rate and length (s), when it stood
    /// in the current stop (the rate-sensitivity measurement differences consecutive blocks).
    prev_still: Option<(f64, f64, f64)>,
    /// Trolley-frame position of the point whose acceleration the input is (the baseline's
    /// midpoint), m; its turning terms are removed to navigate the trolley origin.
    point_m: [f64; 2],
    /// Smoothed corrected turn rate for those terms, and its previous value.
    turn_smooth: OnePole,
    prev_turn: Option<f64>,
    history: Option<Vec<BlockRecord>>,
}

impl FusedFilter {
    /// A filter starting at rest at `p_m`, `heading_rad`, for epochs `dt_s` apart, with
    /// the sensors' white-noise densities `accel_noise`, `gyro_noise` (already resolved; the
    /// rotation filter's error is added to the first). With
    /// `history_blocks > 0` the per-block records for the smoother are kept (capacity
    /// reserved up front).
    pub fn new(
        cfg: KalmanConfig,
        p_m: [f64; 2],
        heading_rad: f64,
        dt_s: f64,
        accel_noise: f64,
        gyro_noise: f64,
        history_blocks: usize,
    ) -> Self {
        let mut p = Mat::zeros();
        p[(IP, IP)] = 1e-8;
        p[(IP + 1, IP + 1)] = 1e-8;
        p[(IV, IV)] = 1e-6;
        p[(IV + 1, IV + 1)] = 1e-6;
        p[(IPSI, IPSI)] = 1e-8;
        p[(IBG, IBG)] = cfg.gyro_bias_sigma0.powi(2);
        p[(IC, IC)] = cfg.rate_coeff_sigma0.powi(2);
        p[(IBA, IBA)] = cfg.accel_bias_sigma0.powi(2);
        p[(IBA + 1, IBA + 1)] = cfg.accel_bias_sigma0.powi(2);
        p[(IK, IK)] = cfg.encoder_scale_sigma0.powi(2);
        // the clone starts equal to the position
        for i in 0..2 {
            p[(IPC + i, IPC + i)] = p[(IP + i, IP + i)];
            p[(IPC + i, IP + i)] = p[(IP + i, IP + i)];
            p[(IP + i, IPC + i)] = p[(IP + i, IP + i)];
        }
        let block_n = ((cfg.block_s / dt_s.max(1e-6)).round() as usize).max(1);
        Self {
            cfg,
            accel_q: accel_noise * accel_noise
                + cfg.rotation_filter_accel_noise_m_s2_sqrt_hz.powi(2),
            gyro_q: gyro_noise * gyro_noise,
            static_noise: StaticNoise {
                done: true,
                ..StaticNoise::default()
            },
            block_n,
            state: FusedState {
                p_m,
                p_block_start_m: p_m,
                heading_rad,
                ..FusedState::default()
            },
            p,
            phi: Mat::identity(),
            acc: BlockAcc::new(None),
            epoch: 0,
            prev_rate: None,
            prev_a_nav: None,
            last_enc: None,
            rate_was_settled: false,
            moved: false,
            stop_settled: false,
            prev_still: None,
            point_m: [0.0; 2],
            turn_smooth: OnePole::new(TURN_RATE_SMOOTHING_S),
            prev_turn: None,
            history: (history_blocks > 0).then(|| Vec::with_capacity(history_blocks)),
        }
    }

    /// The input acceleration is that of the trolley-frame point `point_m` (the baseline's
    /// midpoint, [`crate::nav::fusion::pair_mean`]), not of the trolley origin: each epoch
    /// its turning terms are removed with [`origin_accel_from_point`] (the turn rate
    /// smoothed as for the other methods), so the filter navigates the origin, like them.
    pub fn with_point(mut self, point_m: [f64; 2]) -> Self {
        self.point_m = point_m;
        self
    }

    /// Measure the acceleration (`accel`) and turn-rate (`gyro`) white-noise densities over
    /// the initial static period instead of taking the ones given to [`FusedFilter::new`]
    /// (for sensors the setup gives none): the variance of the pair's turn rate and of its
    /// filtered acceleration over the settled samples of the first stop, times the sample
    /// interval, applied from the first moving epoch on (at least 100 samples; the given
    /// densities stay otherwise).
    pub fn with_noise_from_static(mut self, accel: bool, gyro: bool) -> Self {
        self.static_noise.accel = accel;
        self.static_noise.gyro = gyro;
        self.static_noise.done = !(accel || gyro);
        self
    }

    /// The turn rate with the estimated error removed.
    #[inline]
    pub fn corrected_rate(&self, omega_motion: f64, omega_rot: f64) -> f64 {
        omega_motion - self.state.gyro_bias_rad_s - self.state.rate_coeff * omega_rot
    }

    /// One epoch: propagate, and at a block boundary apply the measurements.
    pub fn step(&mut self, u: &FusedInput) {
        if self.epoch == 0 {
            self.acc = BlockAcc::new(u.encoder_m);
            self.last_enc = u.encoder_m;
        }
        let dt = u.dt_s;
        if !self.static_noise.done {
            self.measure_static_noise(u);
        }
        let s = &mut self.state;
        // nominal propagation (trapezoid on rate and acceleration); at a stop the trolley does
        // not turn: the heading is held (the measured rate informs only ZARU), and no gyro
        // noise enters it
        let hold = u.stationary;
        let rate = if hold {
            0.0
        } else {
            u.omega_motion_rad_s - s.gyro_bias_rad_s - s.rate_coeff * u.omega_rot_rad_s
        };
        let prev_rate = self.prev_rate.unwrap_or(rate);
        // the step from 0 is the heading change (the same bits as the step from the heading)
        let dpsi = heading_trapezoid(0.0, prev_rate, rate, dt);
        s.heading_rad += dpsi;
        self.prev_rate = Some(rate);
        let mut a_t = [
            u.accel_trolley_m_s2[0] - s.accel_bias_m_s2[0],
            u.accel_trolley_m_s2[1] - s.accel_bias_m_s2[1],
        ];
        if self.point_m != [0.0, 0.0] {
            let rs = self.turn_smooth.update(rate, dt);
            let prev = self.prev_turn.unwrap_or(rs);
            let wd = if dt > 0.0 { (rs - prev) / dt } else { 0.0 };
            self.prev_turn = Some(rs);
            a_t = origin_accel_from_point(a_t, self.point_m, rs, wd);
        }
        // one sin/cos of the propagated heading serves the rotation to the navigation frame,
        // the transition and the block statistics (same values as three separate calls)
        let (sn, cs) = crate::dsp::trig::sin_cos(s.heading_rad);
        let a_n = {
            let v = rotate_xy(Vector2::new(a_t[0], a_t[1]), cs, sn);
            [v.x, v.y]
        };
        let prev_a = self.prev_a_nav.unwrap_or(a_n);
        // likewise the displacement over the epoch
        let (v1, dp) = velocity_position_trapezoid(s.v_m_s, [0.0; 2], prev_a, a_n, dt);
        s.v_m_s = v1;
        s.p_m[0] += dp[0];
        s.p_m[1] += dp[1];
        self.prev_a_nav = Some(a_n);
        // error-state transition Φ = I + F·dt, sparse: only rows IP.., IV.., IPSI carry
        // off-diagonal terms
        let e = Transition {
            dt,
            // J·R·a_t = (−a_n.y, a_n.x)
            v_psi: [-a_n[1] * dt, a_n[0] * dt],
            v_ba: [[-cs * dt, sn * dt], [-sn * dt, -cs * dt]],
            psi_bg: if hold { 0.0 } else { -dt },
            psi_c: if hold { 0.0 } else { -u.omega_rot_rad_s * dt },
        };
        e.left_mul(&mut self.p);
        e.right_mul_transpose(&mut self.p);
        self.p[(IV, IV)] += self.accel_q * dt;
        self.p[(IV + 1, IV + 1)] += self.accel_q * dt;
        if !hold {
            self.p[(IPSI, IPSI)] += self.gyro_q * dt;
        }
        self.p[(IBG, IBG)] += self.cfg.gyro_bias_random_walk.powi(2) * dt;
        self.p[(IBA, IBA)] += self.cfg.accel_bias_random_walk.powi(2) * dt;
        self.p[(IBA + 1, IBA + 1)] += self.cfg.accel_bias_random_walk.powi(2) * dt;
        if self.history.is_some() {
            e.left_mul(&mut self.phi);
        }
        // Reset once, when a rate transient ends. Resetting on every unsettled epoch would
        // zero the bias's cross-covariances each epoch, so under a continuously changing
        // rate no stop could inform the bias again and it would leak into the velocity and
        // heading (independent simulator, ±35 % over 45 s: 20 mm/m).
        let reset = u.rate_settled && !self.rate_was_settled;
        self.rate_was_settled = u.rate_settled;
        if reset {
            for i in [IBA, IBA + 1] {
                for j in 0..N {
                    self.p[(i, j)] = 0.0;
                    self.p[(j, i)] = 0.0;
                }
                self.p[(i, i)] = self.cfg.accel_bias_sigma0.powi(2);
            }
        }
        // block statistics: the epoch's displacement in the trolley frame at the end of the
        // epoch, turned back by half the epoch's heading change to the middle of the epoch
        let d_t = rotate_xy(Vector2::new(dp[0], dp[1]), cs, -sn);
        let half = 0.5 * dpsi;
        let a = &mut self.acc;
        a.n += 1;
        a.t_s += dt;
        a.all_still &= u.stationary;
        a.all_settled &= u.rate_settled;
        a.enc_gap |= u.encoder_m.is_none();
        a.sum_w += u.omega_motion_rad_s;
        a.sum_wrot += u.omega_rot_rad_s;
        a.fwd_m += d_t.x - half * d_t.y;
        a.side_m += d_t.y + half * d_t.x;
        self.epoch += 1;
        if a.n >= self.block_n {
            self.boundary(u.encoder_m);
        }
    }

    /// [`FusedFilter::with_noise_from_static`]: accumulate while standing, apply at the
    /// first moving epoch.
    fn measure_static_noise(&mut self, u: &FusedInput) {
        let sn = &mut self.static_noise;
        if u.stationary {
            if u.rate_settled {
                sn.add(u.dt_s, u.omega_motion_rad_s, u.accel_trolley_m_s2);
            }
            return;
        }
        sn.done = true;
        if let Some((qa, qg)) = sn.densities_sq() {
            if sn.accel {
                self.accel_q = qa + self.cfg.rotation_filter_accel_noise_m_s2_sqrt_hz.powi(2);
            }
            if sn.gyro {
                self.gyro_q = qg;
            }
        }
    }

    fn update(&mut self, h: &SVector<f64, N>, y: f64, r: f64) {
        let ph = self.p * h;
        let s = h.dot(&ph) + r;
        if s <= 0.0 || !s.is_finite() {
            return;
        }
        let k = ph / s;
        let dx = k * y;
        self.state.inject(&dx);
        // Joseph form (I − k·hᵀ)·P·(I − k·hᵀ)ᵀ + r·k·kᵀ, expanded for a scalar measurement
        // and a symmetric P: P − k·(Ph)ᵀ − (Ph)·kᵀ + s·k·kᵀ — the same matrix in O(N²)
        // instead of two N³ products (the block boundary re-symmetrises P)
        for j in 0..N {
            let (kj, phj) = (k[j], ph[j]);
            let skj = s * kj;
            let mut col = self.p.column_mut(j);
            for i in 0..N {
                col[i] += (k[i] * skj - k[i] * phj) - ph[i] * kj;
            }
        }
    }

    fn boundary(&mut self, encoder_m: Option<f64>) {
        let acc = self.acc;
        let prior = self.state;
        let p_prior = self.p;
        let n = acc.n as f64;
        let t = acc.t_s.max(1e-9);
        let (sn, cs) = crate::dsp::trig::sin_cos(self.state.heading_rad);
        if acc.all_still {
            // ZUPT
            for i in 0..2 {
                let mut h = Vecn::zeros();
                h[IV + i] = 1.0;
                let y = -self.state.v_m_s[i];
                self.update(&h, y, self.cfg.zupt_sigma_m_s.powi(2));
            }
        }
        if acc.all_still {
            let (w, wrot) = (acc.sum_w / n, acc.sum_wrot / n);
            self.stop_settled |= acc.all_settled;
            if acc.all_settled || (self.moved && !self.stop_settled) {
                // ZARU: mean turn rate at rest = b_g + c·ω_rot, at a settled rate and, at a
                // stop after the initial static period without a settled block so far, at
                // whatever rate (a rate that keeps changing never settles, and its stops are
                // the only evidence on b_g and c)
                let mut h = Vecn::zeros();
                h[IBG] = 1.0;
                h[IC] = wrot;
                let y = w - self.state.gyro_bias_rad_s - self.state.rate_coeff * wrot;
                self.update(&h, y, self.gyro_q / t);
            } else if let Some((w0, wrot0, t0)) = self.prev_still {
                // a rate change (the spin-up, a rate step) during a stop that has or will
                // have settled blocks: its transients (timing offsets times the platform's
                // angular acceleration) are no evidence on b_g, but the change of the turn
                // rate between consecutive blocks is c times the change of ω_rot (b_g and a
                // slowly varying transient cancel)
                let dw = wrot - wrot0;
                let mut h = Vecn::zeros();
                h[IC] = dw;
                let y = (w - w0) - self.state.rate_coeff * dw;
                self.update(&h, y, self.gyro_q / t + self.gyro_q / t0);
            }
            self.prev_still = Some((w, wrot, t));
        } else {
            self.moved = true;
            self.stop_settled = false;
            self.prev_still = None;
        }
        // no encoder update over a block with a gap in the encoder (a held distance is not a
        // standstill)
        if let (Some(e0), Some(e1), false) = (acc.enc_start, encoder_m, acc.enc_gap) {
            // the encoder's distance over the block = (1 + k)·u(ψ)ᵀ(p − p_c)
            let k = self.state.encoder_scale;
            let (fwd, side) = (acc.fwd_m, acc.side_m);
            let mut h = Vecn::zeros();
            h[IP] = (1.0 + k) * cs;
            h[IP + 1] = (1.0 + k) * sn;
            h[IPC] = -(1.0 + k) * cs;
            h[IPC + 1] = -(1.0 + k) * sn;
            h[IPSI] = (1.0 + k) * side;
            h[IK] = fwd;
            let y = (e1 - e0) - (1.0 + k) * fwd;
            self.update(&h, y, (self.cfg.encoder_sigma_m_s * t).powi(2));
        }
        let turn =
            (acc.sum_w / n - self.state.gyro_bias_rad_s - self.state.rate_coeff * acc.sum_wrot / n)
                .abs();
        if self.cfg.nhc_sigma_m_s > 0.0 && !acc.all_still && turn < self.cfg.nhc_max_turn_rate_rad_s
        {
            // no sideways displacement over the block: u⊥(ψ)ᵀ(p − p_c) = 0
            let (sn, cs) = crate::dsp::trig::sin_cos(self.state.heading_rad);
            let mut h = Vecn::zeros();
            h[IP] = -sn;
            h[IP + 1] = cs;
            h[IPC] = sn;
            h[IPC + 1] = -cs;
            h[IPSI] = -acc.fwd_m;
            self.update(&h, -acc.side_m, (self.cfg.nhc_sigma_m_s * t).powi(2));
        }
        // keep the covariance symmetric
        self.p = 0.5 * (self.p + self.p.transpose());
        if let Some(hist) = &mut self.history {
            hist.push(BlockRecord {
                end_epoch: self.epoch - 1,
                prior,
                p_prior,
                post: self.state,
                p_post: self.p,
                phi: self.phi,
            });
        }
        // the clone is reset to the position for the next block: δp_c ← δp in the
        // covariance (rows, then columns), and as the first factor of the next block's
        // transition
        self.state.p_block_start_m = self.state.p_m;
        for i in 0..2 {
            for j in 0..N {
                self.p[(IPC + i, j)] = self.p[(IP + i, j)];
            }
        }
        for i in 0..2 {
            for j in 0..N {
                self.p[(j, IPC + i)] = self.p[(j, IP + i)];
            }
        }
        self.phi = Mat::identity();
        if self.history.is_some() {
            for i in 0..2 {
                self.phi[(IPC + i, IPC + i)] = 0.0;
                self.phi[(IPC + i, IP + i)] = 1.0;
            }
        }
        // the next nominal acceleration starts from the updated state
        self.prev_a_nav = None;
        self.prev_rate = None;
        self.last_enc = encoder_m;
        self.acc = BlockAcc::new(encoder_m);
    }

    /// The forward pass's block records (reprocessing).
    pub fn history(&self) -> &[BlockRecord] {
        self.history.as_deref().unwrap_or(&[])
    }
}

/// RTS smoothing of the block records: the smoothed state at each block boundary.
pub fn rts_smooth(history: &[BlockRecord]) -> Vec<FusedState> {
    let n = history.len();
    if n == 0 {
        return Vec::new();
    }
    let mut xs: Vec<FusedState> = history.iter().map(|b| b.post).collect();
    for k in (0..n - 1).rev() {
        let next = &history[k + 1];
        let Some(p_inv) = next.p_prior.try_inverse() else {
            continue;
        };
        let c = history[k].p_post * next.phi.transpose() * p_inv;
        let d = xs[k + 1].minus(&next.prior);
        let dx = c * d;
        let mut s = history[k].post;
        s.inject(&dx);
        xs[k] = s;
    }
    xs
}

/// Smoothed corrections per epoch: for epoch `j` in the block ending at boundary `k`, the
/// correction interpolates between the correction at the previous boundary (smoothed − post)
/// and at boundary `k` (smoothed − prior). Returns `(Δp, Δv, Δψ)` per epoch.
pub fn epoch_corrections(
    history: &[BlockRecord],
    smoothed: &[FusedState],
    n_epochs: usize,
) -> Vec<([f64; 2], [f64; 2], f64)> {
    let mut out = vec![([0.0; 2], [0.0; 2], 0.0); n_epochs];
    for_each_epoch_correction(history, smoothed, n_epochs, |j, c| out[j] = c);
    out
}

/// [`epoch_corrections`] without the per-epoch vector: calls `f(epoch, (Δp, Δv, Δψ))` for
/// every epoch `0..n_epochs` in order.
pub fn for_each_epoch_correction(
    history: &[BlockRecord],
    smoothed: &[FusedState],
    n_epochs: usize,
    mut f: impl FnMut(usize, ([f64; 2], [f64; 2], f64)),
) {
    if n_epochs == 0 {
        return;
    }
    let mut start = 0usize;
    let mut c_prev = Vecn::zeros();
    for (k, b) in history.iter().enumerate() {
        let c_end = smoothed[k].minus(&b.prior);
        let len = (b.end_epoch + 1).saturating_sub(start).max(1);
        let end = b.end_epoch.min(n_epochs - 1);
        for j in start..=end {
            let w = (j + 1 - start) as f64 / len as f64;
            let c = c_prev * (1.0 - w) + c_end * w;
            f(j, ([c[IP], c[IP + 1]], [c[IV], c[IV + 1]], c[IPSI]));
        }
        c_prev = smoothed[k].minus(&b.post);
        start = b.end_epoch + 1;
    }
    for j in start..n_epochs {
        f(
            j,
            (
                [c_prev[IP], c_prev[IP + 1]],
                [c_prev[IV], c_prev[IV + 1]],
                c_prev[IPSI],
            ),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nav::fusion::turning_accel_trolley;

    /// Standing still with a gyro bias and a platform-rate sensitivity during a spin-up:
    /// ZARU recovers both, ZUPT the accelerometer leakage.
    #[test]
    fn stationary_filter_recovers_biases() {
        let dt = 0.01;
        let mut f = FusedFilter::new(KalmanConfig::default(), [0.0; 2], 0.3, dt, 1e-3, 1e-4, 0);
        let (b, c, la) = (8e-4, 5e-5, [0.004, -0.002]);
        for k in 0..4000 {
            let wrot = (k as f64 / 1000.0).min(1.0) * std::f64::consts::TAU;
            f.step(&FusedInput {
                dt_s: dt,
                omega_motion_rad_s: b + c * wrot,
                omega_rot_rad_s: wrot,
                accel_trolley_m_s2: la,
                encoder_m: None,
                stationary: true,
                rate_settled: true,
            });
        }
        let s = f.state;
        assert!((s.gyro_bias_rad_s - b).abs() < 1e-6, "{s:?}");
        assert!((s.rate_coeff - c).abs() < 1e-6, "{s:?}");
        assert!((s.accel_bias_m_s2[0] - la[0]).abs() < 1e-4, "{s:?}");
        assert!((s.accel_bias_m_s2[1] - la[1]).abs() < 1e-4, "{s:?}");
        assert!(s.p_m[0].abs() < 1e-3 && s.v_m_s[0].abs() < 1e-3);
    }

    /// A platform rate that keeps changing (never "settled", as under a continuous ±35 %
    /// modulation) must not keep the accelerometer biases uninformed: the stops still
    /// estimate them, and a rising edge of `rate_settled` resets them once, to their prior.
    #[test]
    fn unsettled_rate_still_estimates_accel_bias_and_settling_resets_once() {
        let dt = 0.01;
        let cfg = KalmanConfig::default();
        let mut f = FusedFilter::new(cfg, [0.0; 2], 0.3, dt, 1e-3, 1e-4, 0);
        let la = [0.004, -0.002];
        let step = |f: &mut FusedFilter, settled: bool| {
            f.step(&FusedInput {
                dt_s: dt,
                omega_motion_rad_s: 0.0,
                omega_rot_rad_s: std::f64::consts::TAU,
                accel_trolley_m_s2: la,
                encoder_m: None,
                stationary: true,
                rate_settled: settled,
            })
        };
        for _ in 0..3000 {
            step(&mut f, false);
        }
        let s = f.state;
        assert!((s.accel_bias_m_s2[0] - la[0]).abs() < 2e-4, "{s:?}");
        assert!((s.accel_bias_m_s2[1] - la[1]).abs() < 2e-4, "{s:?}");
        assert!(f.p[(IBA, IBA)] < 0.01 * cfg.accel_bias_sigma0.powi(2));
        // the rate settles: one reset to the prior, then the stops inform the bias again
        step(&mut f, true);
        let after_reset = f.p[(IBA, IBA)];
        assert!(
            after_reset > 0.5 * cfg.accel_bias_sigma0.powi(2),
            "{after_reset}"
        );
        for _ in 0..1000 {
            step(&mut f, true);
        }
        assert!(f.p[(IBA, IBA)] < 0.01 * after_reset);
    }

    /// The turn-rate error model `b_g + c·ω_rot` at stops: a spin-up transient in the initial
    /// static period (the turn rate off by up to 3e-4 rad/s while the rate ramps) does not reach
    /// `b_g` (the ramp's blocks are differenced: `c` only); a later stop at a rate that keeps
    /// changing (never settled) measures `b_g` and `c` (ZARU on every block), and a rate ramp
    /// during a stop that has settled blocks again leaves `b_g` alone.
    #[test]
    fn zaru_measures_the_bias_where_the_rate_settles_or_never_does() {
        let dt = 0.01;
        let (b, c) = (2e-4, 3e-4);
        let mut f = FusedFilter::new(KalmanConfig::default(), [0.0; 2], 0.3, dt, 1e-3, 1e-4, 0);
        let step = |f: &mut FusedFilter, w_rot: f64, extra: f64, still: bool, settled| {
            f.step(&FusedInput {
                dt_s: dt,
                omega_motion_rad_s: b + c * w_rot + extra,
                omega_rot_rad_s: w_rot,
                accel_trolley_m_s2: [0.0; 2],
                encoder_m: None,
                stationary: still,
                rate_settled: settled,
            })
        };
        let tau = std::f64::consts::TAU;
        // spin-up over 3 s with a transient, then 20 s settled
        let bump = |k: usize| 3e-4 * (std::f64::consts::PI * k as f64 / 300.0).sin();
        for k in 0..300 {
            step(&mut f, tau * k as f64 / 300.0, bump(k), true, false);
        }
        for _ in 0..2000 {
            step(&mut f, tau, 0.0, true, true);
        }
        let s = f.state;
        assert!(
            (s.gyro_bias_rad_s + s.rate_coeff * tau - (b + c * tau)).abs() < 2e-6,
            "{s:?}"
        );
        // move for 1 s, then a stop at a swinging rate (never settled): b_g and c from it
        for _ in 0..100 {
            step(&mut f, tau, 0.0, false, true);
        }
        for k in 0..1000 {
            let w = tau * (1.0 + 0.3 * (k as f64 * dt * 0.5).sin());
            step(&mut f, w, 0.0, true, false);
        }
        let s = f.state;
        assert!((s.gyro_bias_rad_s - b).abs() < 5e-6, "{s:?}");
        assert!((s.rate_coeff - c).abs() < 1e-6, "{s:?}");
        // move again; a stop that settles, then a ramp with a transient: b_g stays
        for _ in 0..100 {
            step(&mut f, tau, 0.0, false, true);
        }
        for _ in 0..300 {
            step(&mut f, tau, 0.0, true, true);
        }
        for k in 0..300 {
            step(
                &mut f,
                tau * (1.0 + 0.3 * k as f64 / 300.0),
                bump(k),
                true,
                false,
            );
        }
        let s2 = f.state;
        assert!((s2.gyro_bias_rad_s - b).abs() < 5e-6, "{s2:?}");
    }

    /// The trolley turns on the spot about its origin; the input is the acceleration of the
    /// baseline's midpoint 0.15 m ahead, i.e. only its centripetal term `−ψ̇²·P`. With the
    /// point the filter removes it and the origin stays put (without, and without the
    /// non-holonomic constraint that would hide it, it wanders off by almost a metre in
    /// 10 s).
    #[test]
    fn midpoint_turning_terms_are_removed() {
        let dt = 0.01;
        let point = [0.15, 0.0];
        let w = 0.5;
        let cfg = KalmanConfig {
            nhc_sigma_m_s: 0.0,
            ..KalmanConfig::default()
        };
        let run = |point: [f64; 2]| {
            let mut f = FusedFilter::new(cfg, [0.0; 2], 0.3, dt, 1e-3, 1e-4, 0).with_point(point);
            for _ in 0..1000 {
                f.step(&FusedInput {
                    dt_s: dt,
                    omega_motion_rad_s: w,
                    omega_rot_rad_s: std::f64::consts::TAU,
                    accel_trolley_m_s2: turning_accel_trolley([0.15, 0.0], w, 0.0),
                    encoder_m: None,
                    stationary: false,
                    rate_settled: true,
                });
            }
            f.state.p_m[0].hypot(f.state.p_m[1])
        };
        let with = run(point);
        assert!(with < 1e-6, "{with}");
        let without = run([0.0; 2]);
        assert!(without > 0.5, "{without}");
    }

    /// Driving straight with an encoder that reads 1 % long (an uncalibrated one, prior
    /// 2 %) and exact accelerations (no rotation-filter error): the filter with ZUPT at both
    /// ends and RTS smoothing estimates the scale error.
    #[test]
    fn encoder_scale_is_estimated_and_smoothed() {
        let dt = 0.01;
        let n = 6000;
        let mut f = FusedFilter::new(
            KalmanConfig {
                encoder_scale_sigma0: 0.02,
                rotation_filter_accel_noise_m_s2_sqrt_hz: 0.0,
                ..KalmanConfig::default()
            },
            [0.0; 2],
            0.0,
            dt,
            1e-3,
            1e-4,
            n / 10 + 2,
        );
        let mut x = 0.0;
        let mut v: f64 = 0.0;
        for k in 0..n {
            let t = k as f64 * dt;
            // still 0–10 s, accelerate/cruise/brake 10–50 s, still 50–60 s
            let a = if (10.0..12.0).contains(&t) {
                0.15
            } else if (48.0..50.0).contains(&t) {
                -0.15
            } else {
                0.0
            };
            let v_prev = v;
            v += a * dt;
            x += 0.5 * (v_prev + v) * dt;
            f.step(&FusedInput {
                dt_s: dt,
                omega_motion_rad_s: 0.0,
                omega_rot_rad_s: std::f64::consts::TAU,
                accel_trolley_m_s2: [a, 0.0],
                encoder_m: Some(1.01 * x),
                stationary: !(10.0..50.0).contains(&t),
                rate_settled: true,
            });
        }
        let sm = rts_smooth(f.history());
        let last = sm.last().unwrap();
        assert!(
            (f.state.p_m[0] - x).abs() < 0.05,
            "{} vs {x}",
            f.state.p_m[0]
        );
        assert!((last.encoder_scale - 0.01).abs() < 2e-3, "{last:?}");
        let corr = epoch_corrections(f.history(), &sm, n);
        assert_eq!(corr.len(), n);
    }

    /// A circle of radius 1.5 m at 0.5 m/s with exact inputs (rate, centripetal
    /// acceleration, encoder distance): the constrained displacements are projected on the
    /// heading at the middle of each epoch, so the constraint adds no sideways drift: the
    /// radius holds over a whole turn (on the heading at the end of the epoch the
    /// constraint pushes it sideways: the radius then spans 7 mm over one turn).
    #[test]
    fn turning_at_constant_rate_follows_the_circle() {
        let dt = 0.01;
        let (r, v) = (1.5, 0.5);
        let w = v / r;
        let mut f = FusedFilter::new(KalmanConfig::default(), [0.0; 2], 0.0, dt, 1e-3, 1e-4, 0);
        let n = 4000;
        // one full turn at the end: its centroid is the circle's centre
        let turn_n = (std::f64::consts::TAU / w / dt).round() as usize;
        let mut last = Vec::with_capacity(turn_n);
        for k in 0..n {
            let t = (k + 1) as f64 * dt;
            let moving = k > 0;
            f.step(&FusedInput {
                dt_s: dt,
                omega_motion_rad_s: if moving { w } else { 0.0 },
                omega_rot_rad_s: std::f64::consts::TAU,
                accel_trolley_m_s2: if moving { [0.0, v * w] } else { [0.0; 2] },
                encoder_m: Some(v * t),
                stationary: false,
                rate_settled: true,
            });
            if k == 0 {
                f.state.v_m_s = [v, 0.0];
            }
            if k >= n - turn_n {
                last.push(f.state.p_m);
            }
        }
        let m = last.len() as f64;
        let c = [
            last.iter().map(|p| p[0]).sum::<f64>() / m,
            last.iter().map(|p| p[1]).sum::<f64>() / m,
        ];
        let (lo, hi) = last
            .iter()
            .map(|p| (p[0] - c[0]).hypot(p[1] - c[1]))
            .fold((f64::MAX, f64::MIN), |(lo, hi), x| (lo.min(x), hi.max(x)));
        assert!(hi - lo < 5e-4, "radius {lo}..{hi} m over the last turn");
        assert!((0.5 * (lo + hi) - r).abs() < 2e-3, "radius {lo}..{hi} m");
    }

    /// Standing with a noisy gyro: the heading is held (the trolley does not turn at a
    /// stop), whatever the rate samples say; ZARU takes them for the bias.
    #[test]
    fn heading_is_held_at_a_stop() {
        let dt = 0.01;
        let mut f = FusedFilter::new(KalmanConfig::default(), [0.0; 2], 0.3, dt, 1e-3, 1e-3, 0);
        for k in 0..2000 {
            // a bias and an alternating ±1e-2 rad/s "noise"
            let noise = if k % 2 == 0 { 1e-2 } else { -1e-2 };
            f.step(&FusedInput {
                dt_s: dt,
                omega_motion_rad_s: 2e-3 + noise,
                omega_rot_rad_s: std::f64::consts::TAU,
                accel_trolley_m_s2: [0.0; 2],
                encoder_m: None,
                stationary: true,
                rate_settled: true,
            });
        }
        let s = f.state;
        assert!((s.heading_rad - 0.3).abs() < 1e-12, "{s:?}");
        let rate = s.gyro_bias_rad_s + s.rate_coeff * std::f64::consts::TAU;
        assert!((rate - 2e-3).abs() < 1e-5, "{s:?}");
    }
}
