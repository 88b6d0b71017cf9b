//! Stage 6 — alignment: the initial static period and the zero angular-rate updates (ZARU)
//! at every stop.
//!
//! * **Gyro**: at rest the heading-rate channel (`ω_motion` of the pair, or `ω_z,1 − θ̇_1` of
//!   IMU1) reads only its error. It is modelled as `b + c·ω_rot`: a bias plus a sensitivity
//!   to the platform rate (for the pair `(s₁ − s₂)/2`, half the difference of the two z-gyro
//!   scale residuals, which does not cancel when the rate changes). `c` is one value for the
//!   run, fitted on every stationary sample of every stop at whatever rate (the spin-up of
//!   the initial static period, and every stop during which the rate changes), by pooling the
//!   stops' within-stop regressions with a prior `c ~ N(0, σ_c²)` ([`RateSensitivity`]);
//!   `b` is measured at every stop as the stop's mean of `y − c·ω_rot`. A stop at a rate the
//!   pipeline judges unsteady still measures `b` (only the level needs a steady rate).
//! * **Levelling**: at rest the trolley-frame horizontal specific force is the gravity leaked
//!   by the tilt of the platform axes (`g·sin(tilt)`; body-frame biases and lever-arm terms
//!   oscillate at `f_rot` and average out). Its mean is the level correction
//!   ([`Leveling`]).
//! * Between stops the bias follows a random walk with a random-walk drift rate (warm-up):
//!   [`BiasTracker`] is the two-state Kalman filter over the stop measurements, with an RTS
//!   smoother for reprocessing.

/// Least-squares fit `y = b + c·x` from streamed pairs (shifted sums for conditioning).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RateRegression {
    n: f64,
    x0: f64,
    y0: f64,
    sx: f64,
    sy: f64,
    sxx: f64,
    sxy: f64,
    syy: f64,
}

/// Result of a [`RateRegression`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RateFit {
    /// Intercept `b` (error at `x = 0`).
    pub bias: f64,
    /// Slope `c` (0 when `x` did not vary enough to fit it).
    pub slope: f64,
    /// Number of samples.
    pub count: f64,
    /// Standard deviation of the residuals (per sample).
    pub residual_std: f64,
}

impl RateRegression {
    /// Add one pair.
    #[inline]
    pub fn add(&mut self, x: f64, y: f64) {
        if self.n == 0.0 {
            self.x0 = x;
            self.y0 = y;
        }
        let (dx, dy) = (x - self.x0, y - self.y0);
        self.n += 1.0;
        self.sx += dx;
        self.sy += dy;
        self.sxx += dx * dx;
        self.sxy += dx * dy;
        self.syy += dy * dy;
    }

    /// Number of pairs added.
    pub fn count(&self) -> f64 {
        self.n
    }

    /// Fit; the slope is only fitted when the standard deviation of `x` exceeds `min_x_std`.
    pub fn fit(&self, min_x_std: f64) -> Option<RateFit> {
        if self.n < 2.0 {
            return None;
        }
        let n = self.n;
        let mx = self.sx / n;
        let my = self.sy / n;
        let vxx = (self.sxx / n - mx * mx).max(0.0);
        let vxy = self.sxy / n - mx * my;
        let vyy = (self.syy / n - my * my).max(0.0);
        let slope = if vxx.sqrt() > min_x_std {
            vxy / vxx
        } else {
            0.0
        };
        let resid = (vyy - 2.0 * slope * vxy + slope * slope * vxx).max(0.0);
        // y = b + c x  with x, y shifted by x0, y0
        let bias = (my + self.y0) - slope * (mx + self.x0);
        Some(RateFit {
            bias,
            slope,
            count: n,
            residual_std: resid.sqrt(),
        })
    }

    /// Centred second moments of the pairs added: `(n, Σ(x − x̄)², Σ(x − x̄)(y − ȳ),
    /// Σ(y − ȳ)²)`.
    pub fn centred(&self) -> (f64, f64, f64, f64) {
        if self.n < 1.0 {
            return (0.0, 0.0, 0.0, 0.0);
        }
        let n = self.n;
        let mx = self.sx / n;
        let my = self.sy / n;
        (
            n,
            (self.sxx - n * mx * mx).max(0.0),
            self.sxy - n * mx * my,
            (self.syy - n * my * my).max(0.0),
        )
    }

    /// Mean of `y − slope·x` and its per-sample standard deviation, for a known slope.
    pub fn mean_with_slope(&self, slope: f64) -> Option<(f64, f64)> {
        if self.n < 1.0 {
            return None;
        }
        let n = self.n;
        let mx = self.sx / n;
        let my = self.sy / n;
        let vxx = (self.sxx / n - mx * mx).max(0.0);
        let vxy = self.sxy / n - mx * my;
        let vyy = (self.syy / n - my * my).max(0.0);
        let resid = (vyy - 2.0 * slope * vxy + slope * slope * vxx).max(0.0);
        Some(((my + self.y0) - slope * (mx + self.x0), resid.sqrt()))
    }
}

/// Mean of the trolley-frame horizontal specific force at rest (gravity leakage).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Leveling {
    n: f64,
    sum: [f64; 2],
    sum_sq: [f64; 2],
}

impl Leveling {
    /// Add one trolley-frame horizontal specific-force sample at rest, m/s².
    #[inline]
    pub fn add(&mut self, f_trolley_xy_m_s2: [f64; 2]) {
        self.n += 1.0;
        for (i, &f) in f_trolley_xy_m_s2.iter().enumerate() {
            self.sum[i] += f;
            self.sum_sq[i] += f * f;
        }
    }

    /// Number of samples.
    pub fn count(&self) -> f64 {
        self.n
    }

    /// The mean leakage (m/s²) and the per-sample standard deviation per axis.
    pub fn mean(&self) -> Option<([f64; 2], [f64; 2])> {
        if self.n < 1.0 {
            return None;
        }
        let m = [self.sum[0] / self.n, self.sum[1] / self.n];
        let s = [
            (self.sum_sq[0] / self.n - m[0] * m[0]).max(0.0).sqrt(),
            (self.sum_sq[1] / self.n - m[1] * m[1]).max(0.0).sqrt(),
        ];
        Some((m, s))
    }
}

/// Tilt of the platform axes from the leakage and the vertical specific force: the angles
/// whose tangents are `f_x/f_z` and `f_y/f_z` (trolley frame), rad.
pub fn tilt_from_leakage(leak_xy_m_s2: [f64; 2], f_z_m_s2: f64) -> [f64; 2] {
    [
        leak_xy_m_s2[0].atan2(f_z_m_s2),
        leak_xy_m_s2[1].atan2(f_z_m_s2),
    ]
}

/// Process noise of a [`BiasTracker`].
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BiasModel {
    /// Random walk of the bias, units/√s.
    pub random_walk: f64,
    /// Random walk of the bias drift rate, units/s/√s (0: no drift state).
    pub rate_random_walk: f64,
}

#[derive(Clone, Copy, Debug, PartialEq)]
struct Knot {
    t_s: f64,
    x_pred: [f64; 2],
    p_pred: [[f64; 2]; 2],
    x: [f64; 2],
    p: [[f64; 2]; 2],
}

/// Two-state Kalman filter `[bias, drift rate]` over stop measurements, with optional history
/// for an RTS smoother. Without history it never allocates.
#[derive(Clone, Debug)]
pub struct BiasTracker {
    model: BiasModel,
    state: Option<Knot>,
    history: Option<Vec<Knot>>,
}

fn mat_mul(a: [[f64; 2]; 2], b: [[f64; 2]; 2]) -> [[f64; 2]; 2] {
    [
        [
            a[0][0] * b[0][0] + a[0][1] * b[1][0],
            a[0][0] * b[0][1] + a[0][1] * b[1][1],
        ],
        [
            a[1][0] * b[0][0] + a[1][1] * b[1][0],
            a[1][0] * b[0][1] + a[1][1] * b[1][1],
        ],
    ]
}

fn transpose(a: [[f64; 2]; 2]) -> [[f64; 2]; 2] {
    [[a[0][0], a[1][0]], [a[0][1], a[1][1]]]
}

fn inverse(a: [[f64; 2]; 2]) -> [[f64; 2]; 2] {
    let det = a[0][0] * a[1][1] - a[0][1] * a[1][0];
    if det.abs() < 1e-300 {
        return [[0.0; 2]; 2];
    }
    [
        [a[1][1] / det, -a[0][1] / det],
        [-a[1][0] / det, a[0][0] / det],
    ]
}

impl BiasTracker {
    /// A tracker; `keep_history` stores every measurement epoch for [`BiasTracker::smooth`].
    pub fn new(model: BiasModel, keep_history: bool) -> Self {
        Self {
            model,
            state: None,
            history: keep_history.then(Vec::new),
        }
    }

    /// Whether any measurement arrived.
    pub fn is_initialised(&self) -> bool {
        self.state.is_some()
    }

    fn predict(&self, k: &Knot, t_s: f64) -> ([f64; 2], [[f64; 2]; 2]) {
        let dt = (t_s - k.t_s).max(0.0);
        let f = [[1.0, dt], [0.0, 1.0]];
        let x = [k.x[0] + dt * k.x[1], k.x[1]];
        let qb = self.model.random_walk * self.model.random_walk;
        let qr = self.model.rate_random_walk * self.model.rate_random_walk;
        let q = [
            [qb * dt + qr * dt * dt * dt / 3.0, qr * dt * dt / 2.0],
            [qr * dt * dt / 2.0, qr * dt],
        ];
        let fp = mat_mul(mat_mul(f, k.p), transpose(f));
        let p = [
            [fp[0][0] + q[0][0], fp[0][1] + q[0][1]],
            [fp[1][0] + q[1][0], fp[1][1] + q[1][1]],
        ];
        (x, p)
    }

    /// Measurement `z` (variance `r`) of the bias at `t_s`. The first one initialises the
    /// bias; `initial_rate_sigma` is the prior on the drift rate.
    pub fn update(&mut self, t_s: f64, z: f64, r: f64, initial_rate_sigma: f64) {
        let (x_pred, p_pred) = match &self.state {
            None => {
                let p = [[r, 0.0], [0.0, initial_rate_sigma * initial_rate_sigma]];
                let k = Knot {
                    t_s,
                    x_pred: [z, 0.0],
                    p_pred: [[1e30, 0.0], [0.0, p[1][1]]],
                    x: [z, 0.0],
                    p,
                };
                self.state = Some(k);
                if let Some(h) = &mut self.history {
                    h.push(k);
                }
                return;
            }
            Some(k) => self.predict(k, t_s),
        };
        let s = p_pred[0][0] + r;
        let g = [p_pred[0][0] / s, p_pred[1][0] / s];
        let y = z - x_pred[0];
        let x = [x_pred[0] + g[0] * y, x_pred[1] + g[1] * y];
        let p = [
            [(1.0 - g[0]) * p_pred[0][0], (1.0 - g[0]) * p_pred[0][1]],
            [
                p_pred[1][0] - g[1] * p_pred[0][0],
                p_pred[1][1] - g[1] * p_pred[0][1],
            ],
        ];
        let k = Knot {
            t_s,
            x_pred,
            p_pred,
            x,
            p,
        };
        self.state = Some(k);
        if let Some(h) = &mut self.history {
            h.push(k);
        }
    }

    /// Causal bias estimate at `t_s` (extrapolated with the drift rate), or `None` before the
    /// first measurement.
    #[inline]
    pub fn bias_at(&self, t_s: f64) -> Option<f64> {
        self.state
            .as_ref()
            .map(|k| k.x[0] + (t_s - k.t_s).max(0.0) * k.x[1])
    }

    /// The causal estimate as a line, `(t_s, bias, drift rate)` of the last measurement
    /// (`None` before the first): [`BiasTracker::bias_at`] is `bias + (t − t_s).max(0)·rate`.
    #[inline]
    pub(crate) fn line(&self) -> Option<(f64, f64, f64)> {
        self.state.as_ref().map(|k| (k.t_s, k.x[0], k.x[1]))
    }

    /// RTS-smoothed bias at every measurement epoch: `(t_s, bias, drift rate)`.
    pub fn smooth(&self) -> Vec<(f64, f64, f64)> {
        let Some(h) = &self.history else {
            return Vec::new();
        };
        if h.is_empty() {
            return Vec::new();
        }
        let n = h.len();
        let mut xs: Vec<[f64; 2]> = h.iter().map(|k| k.x).collect();
        for i in (0..n - 1).rev() {
            let dt = h[i + 1].t_s - h[i].t_s;
            let f = [[1.0, dt], [0.0, 1.0]];
            let c = mat_mul(mat_mul(h[i].p, transpose(f)), inverse(h[i + 1].p_pred));
            let d = [
                xs[i + 1][0] - h[i + 1].x_pred[0],
                xs[i + 1][1] - h[i + 1].x_pred[1],
            ];
            xs[i] = [
                h[i].x[0] + c[0][0] * d[0] + c[0][1] * d[1],
                h[i].x[1] + c[1][0] * d[0] + c[1][1] * d[1],
            ];
        }
        h.iter().zip(xs).map(|(k, x)| (k.t_s, x[0], x[1])).collect()
    }
}

/// A bias track from smoothed knots: linear between knots, constant outside.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct BiasTrack {
    knots: Vec<(f64, f64)>,
}

impl BiasTrack {
    /// A track through `(t_s, value)` knots (sorted by time).
    pub fn new(knots: Vec<(f64, f64)>) -> Self {
        Self { knots }
    }

    /// A constant track.
    pub fn constant(v: f64) -> Self {
        Self {
            knots: vec![(0.0, v)],
        }
    }

    /// Value at `t_s`, using the hint `idx` (last segment) for O(1) sequential access.
    pub fn at(&self, t_s: f64, idx: &mut usize) -> f64 {
        let k = &self.knots;
        if k.is_empty() {
            return 0.0;
        }
        if t_s <= k[0].0 {
            return k[0].1;
        }
        while *idx + 1 < k.len() && k[*idx + 1].0 <= t_s {
            *idx += 1;
        }
        if *idx + 1 >= k.len() {
            return k[k.len() - 1].1;
        }
        let (t0, v0) = k[*idx];
        let (t1, v1) = k[*idx + 1];
        v0 + (v1 - v0) * (t_s - t0) / (t1 - t0)
    }
}

/// Prior standard deviation of the rate sensitivity `c` of the turn-rate error (rad/s per
/// rad/s): a calibrated z gyro's scale residual is well below 1e-3, and so is the pair's
/// `(s₁ − s₂)/2`; the prior only matters when the stops' rates hardly vary.
pub const RATE_SENSITIVITY_SIGMA: f64 = 1e-3;

/// The rate sensitivity `c` of the turn-rate error `b + c·ω_rot`, pooled over stops: each
/// stop has its own `b`, all share `c`, so `c` is the ratio of the summed within-stop
/// co-moments `Σ(x − x̄)(y − ȳ)` to the summed `Σ(x − x̄)²` plus the prior's weight
/// `σ²/σ_c²` (`σ²` the per-sample variance of `y` about the stops' fits). Stops at one
/// steady rate add almost nothing; the spin-up and stops at changing rates fix it.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RateSensitivity {
    sxx: f64,
    sxy: f64,
    /// Summed squared residuals about each stop's own least-squares line, and their count.
    rss: f64,
    dof: f64,
}

impl RateSensitivity {
    /// Add one stop's pairs `(ω_rot, turn rate)`.
    pub fn add(&mut self, reg: &RateRegression) {
        let (n, sxx, sxy, syy) = reg.centred();
        if n < 3.0 {
            return;
        }
        self.sxx += sxx;
        self.sxy += sxy;
        let own = if sxx > 0.0 { sxy * sxy / sxx } else { 0.0 };
        self.rss += (syy - own).max(0.0);
        self.dof += n - 2.0;
    }

    /// The pooled `c` (0 before any stop, and while the stops show neither a spread of
    /// rates nor of turn rates: noise-free constant signals leave `c` unobservable, and
    /// 0/0 would make every later turn-rate error, and so the stop detector, NaN).
    pub fn slope(&self) -> f64 {
        if self.dof <= 0.0 {
            return 0.0;
        }
        let var = self.rss / self.dof;
        let den = self.sxx + var / (RATE_SENSITIVITY_SIGMA * RATE_SENSITIVITY_SIGMA);
        if den > 0.0 {
            self.sxy / den
        } else {
            0.0
        }
    }
}

/// Gyro + level error model of one inertial method.
#[derive(Clone, Debug)]
pub(crate) struct ErrorState {
    pub(crate) slope: f64,
    /// The stops' evidence on `slope`.
    pub(crate) sensitivity: RateSensitivity,
    /// A slope known in advance (offline: pooled over the whole run first), used instead of
    /// the running `sensitivity`.
    pub(crate) fixed_slope: Option<f64>,
    /// Whether `slope` is pooled over every stationary sample ([`RateSensitivity`]): the
    /// pair's `(s₁ − s₂)/2`, which the spin-up and every stop at a changing rate show. A
    /// single IMU's turn rate `ω_z,1 − θ̇_1` is a difference of a gyro and a step count, whose
    /// timing offsets leave an error of `θ̈·Δt` while the platform accelerates: its model is
    /// fitted on settled samples only.
    pub(crate) pooled: bool,
    pub(crate) gyro: BiasTracker,
    pub(crate) level: [BiasTracker; 2],
}

impl ErrorState {
    /// A model without measurements; `pooled`: see [`ErrorState::pooled`].
    pub(crate) fn new(gyro: BiasTracker, level: [BiasTracker; 2], pooled: bool) -> Self {
        Self {
            slope: 0.0,
            sensitivity: RateSensitivity::default(),
            fixed_slope: None,
            pooled,
            gyro,
            level,
        }
    }
}

pub(crate) struct StopAcc {
    /// Every stationary sample `(ω_rot, turn rate)`.
    pub(crate) reg: RateRegression,
    /// The settled ones only.
    pub(crate) reg_settled: RateRegression,
    /// Sum of the times of the settled gyro samples.
    pub(crate) settled_t_sum: f64,
    pub(crate) level: Leveling,
    /// Sum of the times of the gyro samples (every stationary one).
    pub(crate) gyro_t_sum: f64,
    /// Sum of the times of the level samples (the last settled stretch).
    pub(crate) t_sum: f64,
    pub(crate) n: f64,
}

impl StopAcc {
    /// Add one stationary sample. The gyro regression takes every stationary sample, at
    /// whatever rate (a changing rate is what fixes the rate sensitivity; the error model
    /// holds at any rate); the level only the last contiguous settled stretch, since a
    /// body-frame bias is constant in the trolley frame while the platform stands and
    /// averages out only once it turns steadily.
    /// `settled`: whether the platform rate has settled at this sample
    /// ([`crate::nav::frontend::settled`]); `omega_rot_rad_s` the smoothed platform rate, `rate`
    /// the method's turn rate, `accel` its trolley-frame acceleration.
    pub(crate) fn add(
        &mut self,
        settled: bool,
        omega_rot_rad_s: f64,
        t_s: f64,
        rate: f64,
        accel: [f64; 2],
    ) {
        self.reg.add(omega_rot_rad_s, rate);
        self.gyro_t_sum += t_s;
        if settled {
            self.reg_settled.add(omega_rot_rad_s, rate);
            self.settled_t_sum += t_s;
        }
        self.add_level_settled(settled, t_s, accel);
    }

    /// [`StopAcc::add`] for the level only (a navigator whose turn rate is
    /// another's).
    #[inline]
    pub(crate) fn add_level_settled(&mut self, settled: bool, t_s: f64, accel: [f64; 2]) {
        if settled {
            self.level.add(accel);
            self.t_sum += t_s;
            self.n += 1.0;
        } else {
            self.level = Leveling::default();
            self.t_sum = 0.0;
            self.n = 0.0;
        }
    }

    pub(crate) fn new() -> Self {
        Self {
            reg: RateRegression::default(),
            reg_settled: RateRegression::default(),
            settled_t_sum: 0.0,
            level: Leveling::default(),
            gyro_t_sum: 0.0,
            t_sum: 0.0,
            n: 0.0,
        }
    }
}

/// How far a navigator's static alignment has got, for the operator ("stand still until
/// `ok_to_move`"), from the criterion the alignment itself applies: at a stop, a sample
/// counts for the gyro-error fit and the levelling when the platform rate has been steady
/// for `required_s` = max(`settle_s`, `settle_periods` rotation periods)
/// ([`crate::nav::frontend::settle_time_s`]); when the stop ends, its counted samples update
/// the error model, and the first such stop is the initial alignment. A stop without a
/// counted sample leaves the model as it was.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AlignmentProgress {
    /// Whether the trolley is standing (the stop detector's verdict at the newest
    /// navigated epoch).
    pub stationary: bool,
    /// Seconds of samples this stop has counted so far (0 while moving).
    pub static_s: f64,
    /// How long the platform rate has been steady, s (newest epoch).
    pub rate_steady_s: f64,
    /// How long it must be steady before samples count, s: max(`settle_s`,
    /// `settle_periods / f_rot`) at the current smoothed platform rate.
    pub required_s: f64,
    /// The initial alignment is done (a stop with counted samples has ended).
    pub aligned: bool,
    /// Moving now leaves the navigator aligned: it is already, or the trolley stands and
    /// the current stop has counted samples (their update happens when the stop ends).
    pub ok_to_move: bool,
}

const RATE_SIGMA0: f64 = 1e-5;

pub(crate) fn stop_update(err: &mut ErrorState, acc: &StopAcc, first: bool, zaru: bool) {
    if err.pooled {
        gyro_update_pooled(err, acc, first, zaru);
    } else {
        gyro_update_settled(err, acc, first, zaru);
    }
    if acc.n < 1.0 {
        return;
    }
    let t = acc.t_sum / acc.n;
    if let Some((m, s)) = acc.level.mean() {
        for i in 0..2 {
            // samples after the rotation filter are correlated: inflate
            let r = (4.0 * s[i] * s[i] / acc.level.count()).max(1e-12);
            err.level[i].update(t, m[i], r, 0.0);
        }
    }
}

/// [`stop_update`] of a pooled model ([`ErrorState::pooled`]): the initial alignment (at the
/// first stop with stationary samples), then ZARU at every stop where enabled: the stop's
/// samples join the evidence on `c`, and `b` is measured with the updated `c` on the stop's
/// settled samples (on all of them when none is settled).
fn gyro_update_pooled(err: &mut ErrorState, acc: &StopAcc, first: bool, zaru: bool) {
    let ng = acc.reg.count();
    if ng >= 1.0 && (first || !err.gyro.is_initialised() || zaru) {
        err.sensitivity.add(&acc.reg);
        err.slope = err.fixed_slope.unwrap_or_else(|| err.sensitivity.slope());
        // `b` where the rate is steady (there `b + c·ω_rot` holds whatever the error of
        // `c`), at a stop without such samples from all of them
        let settled = acc.reg_settled.count();
        let (reg, n, t) = if settled >= 1.0 {
            (&acc.reg_settled, settled, acc.settled_t_sum / settled)
        } else {
            (&acc.reg, ng, acc.gyro_t_sum / ng)
        };
        if let Some((m, s)) = reg.mean_with_slope(err.slope) {
            let r = (s * s / n).max(1e-16);
            err.gyro.update(t, m, r, RATE_SIGMA0);
        }
    }
}

/// [`stop_update`] of a model on settled samples: the initial alignment at the first stop
/// with settled samples (`b` and, when the settled rates vary by more than 0.5 rad/s, `c` by
/// least squares), then, where ZARU applies, `b` re-measured at each stop with that `c`.
fn gyro_update_settled(err: &mut ErrorState, acc: &StopAcc, first: bool, zaru: bool) {
    let reg = &acc.reg_settled;
    let ng = reg.count();
    if ng < 1.0 {
        return;
    }
    let t = acc.settled_t_sum / ng;
    if first || !err.gyro.is_initialised() {
        if let Some(fit) = reg.fit(0.5) {
            err.slope = fit.slope;
            let r = (fit.residual_std.powi(2) / fit.count).max(1e-16);
            err.gyro.update(t, fit.bias, r, RATE_SIGMA0);
            return;
        }
    } else if !zaru {
        return;
    }
    if let Some((m, s)) = reg.mean_with_slope(err.slope) {
        let r = (s * s / ng).max(1e-16);
        err.gyro.update(t, m, r, RATE_SIGMA0);
    }
}

/// A navigator's error model ([`ErrorState`]) as lines in time, refreshed at each stop
/// update: what every epoch evaluates, without the trackers' `Option`s. A tracker without a
/// measurement is the zero line (`t_s`, bias and rate 0): `0 + (t − 0).max(0)·0` is the same
/// `+0` as the tracker's `unwrap_or(0.0)` for every finite `t`.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct ErrorLines {
    /// Gyro bias line `(t_s, bias, drift rate)`.
    gyro: (f64, f64, f64),
    /// Rate sensitivity of the gyro error.
    slope: f64,
    /// Level lines per axis `(t_s, bias, drift rate)`.
    level: [(f64, f64, f64); 2],
    /// Both level drift rates are zero (the default level model): the level is `level_c`
    /// at every time.
    level_const: bool,
    /// The constant level per axis (its bias).
    level_c: [f64; 2],
}

impl ErrorLines {
    /// The lines of an error model without measurements: zero everywhere.
    pub(crate) fn zero() -> Self {
        Self {
            level_const: true,
            ..Self::default()
        }
    }

    pub(crate) fn of(err: &ErrorState) -> Self {
        let line = |b: &BiasTracker| b.line().unwrap_or((0.0, 0.0, 0.0));
        let level = [line(&err.level[0]), line(&err.level[1])];
        Self {
            gyro: line(&err.gyro),
            slope: err.slope,
            level,
            level_const: level[0].2 == 0.0 && level[1].2 == 0.0,
            level_c: [level[0].1, level[1].1],
        }
    }

    /// [`BiasTracker::bias_at`] of the gyro (0 before the first measurement) plus the rate
    /// sensitivity at `omega_rot`.
    #[inline]
    pub(crate) fn gyro_error(&self, t_s: f64, omega_rot: f64) -> f64 {
        let (t, b, r) = self.gyro;
        (b + (t_s - t).max(0.0) * r) + self.slope * omega_rot
    }

    /// [`BiasTracker::bias_at`] of both level trackers (0 before the first measurement).
    #[inline]
    pub(crate) fn level(&self, t_s: f64) -> [f64; 2] {
        if self.level_const {
            return self.level_c;
        }
        let at = |(t, b, r): (f64, f64, f64)| b + (t_s - t).max(0.0) * r;
        [at(self.level[0]), at(self.level[1])]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Alignment recovers a known bias, rate sensitivity and tilt exactly from noise-free data.
    #[test]
    fn recovers_known_bias_rate_coefficient_and_tilt() {
        let (b, c) = (8.7e-4, 7.0e-5);
        let mut r = RateRegression::default();
        for k in 0..4000 {
            // spin-up from 0 to 2π rad/s, then steady
            let w = (k as f64 / 1000.0).min(1.0) * std::f64::consts::TAU;
            r.add(w, b + c * w);
        }
        let fit = r.fit(0.1).unwrap();
        assert!((fit.bias - b).abs() < 1e-15, "{}", fit.bias);
        assert!((fit.slope - c).abs() < 1e-15, "{}", fit.slope);
        assert!(fit.residual_std < 1e-9, "{}", fit.residual_std);

        // tilt: roll 0.03°, pitch −0.02° → leaked horizontal specific force
        let g = 9.81;
        let (roll, pitch) = (0.03f64.to_radians(), (-0.02f64).to_radians());
        let f = nalgebra::Rotation3::from_euler_angles(roll, pitch, 0.0).inverse()
            * nalgebra::Vector3::new(0.0, 0.0, g);
        let mut lv = Leveling::default();
        for _ in 0..100 {
            lv.add([f.x, f.y]);
        }
        let (m, _) = lv.mean().unwrap();
        assert!((m[0] - f.x).abs() < 1e-15 && (m[1] - f.y).abs() < 1e-15);
        let tilt = tilt_from_leakage(m, f.z);
        // small-angle: leakage about x (roll) appears on y, about y (pitch) on x
        assert!((tilt[1] - roll).abs() < 1e-9, "{}", tilt[1]);
        assert!((tilt[0] + pitch).abs() < 1e-9, "{}", tilt[0]);
    }

    /// Noise-free stops at one constant rate show no spread at all: `c` is unobservable and
    /// stays 0 (not 0/0), with a spin-up it is found exactly.
    #[test]
    fn pooled_rate_sensitivity_of_constant_signals_is_zero_not_nan() {
        let mut flat = RateRegression::default();
        for _ in 0..2000 {
            flat.add(std::f64::consts::TAU, 0.0);
        }
        let mut sens = RateSensitivity::default();
        sens.add(&flat);
        assert_eq!(sens.slope(), 0.0);
        let c = 3.0e-5;
        let mut spin = RateRegression::default();
        for k in 0..2000 {
            let w = (k as f64 / 500.0).min(1.0) * std::f64::consts::TAU;
            spin.add(w, 1e-4 + c * w);
        }
        sens.add(&spin);
        assert!((sens.slope() - c).abs() < 1e-12, "{}", sens.slope());
    }

    #[test]
    fn tracker_follows_a_linear_drift_and_smooths() {
        let model = BiasModel {
            random_walk: 1e-6,
            rate_random_walk: 1e-7,
        };
        let mut tr = BiasTracker::new(model, true);
        for k in 0..20 {
            let t = k as f64 * 30.0;
            tr.update(t, 1e-3 + 2e-6 * t, 1e-12, 1e-4);
        }
        let est = tr.bias_at(600.0).unwrap();
        assert!((est - (1e-3 + 2e-6 * 600.0)).abs() < 1e-7, "{est}");
        let s = tr.smooth();
        assert_eq!(s.len(), 20);
        for (t, b, _) in s {
            assert!((b - (1e-3 + 2e-6 * t)).abs() < 1e-7);
        }
        let track = BiasTrack::new(vec![(0.0, 1.0), (10.0, 2.0)]);
        let mut i = 0;
        assert_eq!(track.at(5.0, &mut i), 1.5);
        assert_eq!(track.at(20.0, &mut i), 2.0);
    }
}
