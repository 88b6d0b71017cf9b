//! The live (causal) pipeline: samples in arrival order through time alignment
//! ([`crate::nav::time_align`]), stages 1–5 ([`crate::nav::frontend`]), the causal rotation
//! filter, and the navigators behind the stop detector ([`bank`]).
//!
//! `LivePipeline::drain_one` is one of the crate's two run-time dispatch points (the
//! other: the filter kernels): the per-epoch work runs as a copy compiled for AVX2 and FMA
//! where the CPU has them.

pub mod bank;

use crate::nav::config::{NavConfig, NavError};
use crate::nav::frontend::{settle_time_s, FrontEpoch, Frontend, NavInput};
use crate::nav::live::bank::{BankMode, LiveEstimate, NavBank, PendingSink};
use crate::nav::rotation_removal::RotationRemover;
use crate::nav::static_align::AlignmentProgress;
use crate::nav::time_align::{AlignStats, AlignedEpoch, TimeAligner};
use crate::nav::zupt::ZuptCorrection;
use crate::sample::{ControlPointMark, EncoderSample, ImuId, ImuSample, PlatformSample};
use crate::setup::Setup;
use crate::time::TimestampNs;

/// Stages 1–5 and the rotation filter of epoch `e`, written into `x`.
#[inline(always)]
fn front_and_filter(
    front: &mut Frontend,
    remover: &mut Option<RotationRemover>,
    e: &AlignedEpoch,
    x: &mut NavInput,
) {
    front.process_into(e, remover.as_mut(), &mut x.front);
    let f = &x.front;
    let mut fr = [
        f.accel_trolley_m_s2[0][0],
        f.accel_trolley_m_s2[0][1],
        f.accel_trolley_m_s2[1][0],
        f.accel_trolley_m_s2[1][1],
    ];
    let mut f_rot = 0.0;
    if let Some(r) = remover {
        // retuned to `f.omega_rot_smoothed_rad_s` in `front.process`
        r.filter(&mut fr);
        f_rot = r.f_rot_hz();
    }
    x.accel_filtered_m_s2 = [[fr[0], fr[1]], [fr[2], fr[3]]];
    x.f_rot_hz = f_rot;
}

/// Whether the AVX2 + FMA copy runs: the CPU has both and `RIMS_SIMD` allows it (x86-64 only).
fn has_x86_64_v3() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        crate::dsp::lanes::has_avx2_fma()
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

pub(crate) fn initial_pose(setup: &Setup, first_mark: Option<u32>) -> ([f64; 2], f64) {
    let Some(course) = &setup.course else {
        return ([0.0; 2], 0.0);
    };
    let psi0 = course.initial_heading_deg.to_radians();
    let cp = first_mark
        .and_then(|id| course.control_points.iter().find(|c| c.id == id))
        .or(course.control_points.first());
    (cp.map_or([0.0; 2], |c| [c.x, c.y]), psi0)
}

/// The live (causal) pipeline: push samples in arrival order, poll estimates. Nothing
/// allocates per sample after the first two IMU1 samples (which fix the sample rate).
pub struct LivePipeline {
    cfg: NavConfig,
    setup: Setup,
    aligner: TimeAligner,
    front: Frontend,
    remover: Option<RotationRemover>,
    bank: Option<NavBank>,
    first_t: Option<TimestampNs>,
    pending_first: Option<AlignedEpoch>,
    start_pose: Option<([f64; 2], f64)>,
    first_mark: Option<u32>,
    pub(crate) zupt_log: Option<[Vec<ZuptCorrection>; 3]>,
    /// Offline (zero-phase) reprocessing needs only stages 1–5 of the causal pass: when set,
    /// each epoch's front-end output goes here and the causal filter and navigators are
    /// skipped.
    pub(crate) front_log: Option<Vec<FrontEpoch>>,
    /// The CPU has AVX2 and FMA ([`LivePipeline::drain`]; read on x86-64 only).
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    x86_64_v3: bool,
}

impl LivePipeline {
    /// A live pipeline for this rig.
    pub fn new(setup: &Setup, cfg: &NavConfig) -> Result<Self, NavError> {
        if cfg.align_capacity < 4 {
            return Err(NavError::Config("align_capacity must be at least 4".into()));
        }
        Ok(Self {
            cfg: cfg.clone(),
            setup: setup.clone(),
            aligner: TimeAligner::new(cfg.align_capacity, (cfg.max_wait_ms * 1e6) as i64),
            front: Frontend::new(setup, cfg)?,
            remover: None,
            bank: None,
            first_t: None,
            pending_first: None,
            start_pose: None,
            first_mark: None,
            zupt_log: None,
            front_log: None,
            x86_64_v3: has_x86_64_v3(),
        })
    }

    /// Start from this position and heading instead of CP1 and `initial_heading_deg`.
    pub fn set_start_pose(&mut self, p_m: [f64; 2], heading_rad: f64) {
        self.start_pose = Some((p_m, heading_rad));
    }

    /// Push an IMU sample.
    #[inline]
    pub fn push_imu(&mut self, imu: ImuId, s: &ImuSample) {
        // between calls on the pipeline the aligner has nothing to release (every push and
        // `flush` drain it), so whether this push made an epoch ready is known from what
        // the push changed (`TimeAligner::push_imu_ready`); so for the other streams
        debug_assert!(!self.aligner.ready(false));
        let ready = self.aligner.push_imu_ready(imu, s);
        debug_assert_eq!(ready, self.aligner.ready(false));
        // most pushes release nothing: skip the drain then
        if ready {
            self.drain_ready();
        }
    }

    /// Push an encoder sample.
    #[inline]
    pub fn push_encoder(&mut self, s: &EncoderSample) {
        debug_assert!(!self.aligner.ready(false));
        let ready = self.aligner.push_encoder_ready(s);
        debug_assert_eq!(ready, self.aligner.ready(false));
        if ready {
            self.drain_ready();
        }
    }

    /// Push a platform sample.
    #[inline]
    pub fn push_platforms(&mut self, s: &PlatformSample) {
        debug_assert!(!self.aligner.ready(false));
        let ready = self.aligner.push_platforms_ready(s);
        debug_assert_eq!(ready, self.aligner.ready(false));
        if ready {
            self.drain_ready();
        }
    }

    /// A control-point mark (the first one fixes the start position when it comes before
    /// the first estimate).
    pub fn push_control_point(&mut self, s: &ControlPointMark) {
        if self.first_mark.is_none() {
            self.first_mark = Some(s.id);
        }
    }

    /// The next estimate, if any.
    #[inline]
    pub fn poll(&mut self) -> Option<LiveEstimate> {
        self.bank.as_mut()?.take_ref().copied()
    }

    /// The next estimate, if any, borrowed from the pipeline's queue instead of copied out
    /// (the same sequence as [`LivePipeline::poll`]; valid until the next call on the
    /// pipeline).
    #[inline]
    pub fn poll_ref(&mut self) -> Option<&LiveEstimate> {
        self.bank.as_mut()?.take_ref()
    }

    /// End of input: release everything still buffered.
    pub fn flush(&mut self) {
        self.drain(true);
        if let Some(b) = &mut self.bank {
            b.flush_with(&mut PendingSink {
                log: &mut self.zupt_log,
            });
        }
    }

    /// How far static alignment has got: what the operator view shows before the trolley
    /// moves ("stand still" until [`AlignmentProgress::ok_to_move`]). It is the pair's
    /// navigator's (`rims_pair`; IMU1's `rims_single` without IMU2), by the criterion that
    /// alignment applies (see [`AlignmentProgress`]); before the sample rate is known (the
    /// first two IMU1 samples), nothing counted and not aligned.
    pub fn alignment(&self) -> AlignmentProgress {
        let (settle_s, periods) = (self.cfg.settle_s, self.cfg.settle_periods);
        self.bank
            .as_ref()
            .and_then(|b| b.alignment(settle_s, periods))
            .unwrap_or(AlignmentProgress {
                stationary: false,
                static_s: 0.0,
                rate_steady_s: 0.0,
                required_s: settle_time_s(f64::NAN, settle_s, periods),
                aligned: false,
                ok_to_move: false,
            })
    }

    /// Time-alignment counters.
    pub fn align_stats(&self) -> AlignStats {
        self.aligner.stats()
    }

    fn fs_hz(&self, second: TimestampNs) -> f64 {
        self.cfg.imu_rate_hz.unwrap_or_else(|| {
            let dt = self.first_t.map_or(0.01, |f| second.seconds_since(f));
            if dt > 0.0 {
                1.0 / dt
            } else {
                100.0
            }
        })
    }

    /// Release and process every epoch the aligner can release: the per-epoch work.
    ///
    /// One epoch at a time ([`LivePipeline::drain_one`]): a drain after a push usually
    /// releases one, and a loop inside would set up its invariants (addresses kept in
    /// registers or spilled) on every call.
    #[inline(always)]
    fn drain(&mut self, flush: bool) {
        while self.aligner.ready(flush) {
            self.drain_one();
        }
    }

    /// [`LivePipeline::drain`] after a push that made an epoch ready.
    #[inline(always)]
    fn drain_ready(&mut self) {
        loop {
            self.drain_one();
            if !self.aligner.ready(false) {
                break;
            }
        }
    }

    /// Release and process one epoch, which the aligner has ready.
    ///
    /// On x86-64 CPUs with AVX2 and FMA it runs as a copy compiled for them
    /// ([`LivePipeline::drain_x86_64_v3`]; checked once, in [`LivePipeline::new`]): the
    /// same source, so the same operations and the same bits (Rust never fuses a multiply
    /// and an add on its own), in about a tenth fewer instructions (three-operand VEX
    /// encodings). Elsewhere the portable build runs. Inlined into the callers: a test
    /// and a call.
    #[inline(always)]
    fn drain_one(&mut self) {
        #[cfg(target_arch = "x86_64")]
        if self.x86_64_v3 {
            // SAFETY: the CPU has AVX2 and FMA (`x86_64_v3` is set only then)
            #[allow(unsafe_code)]
            unsafe {
                self.drain_x86_64_v3()
            };
            return;
        }
        self.drain_other()
    }

    /// [`LivePipeline::drain_one`] compiled for AVX2 and FMA.
    ///
    /// # Safety
    /// Only on a CPU with both.
    #[cfg(target_arch = "x86_64")]
    #[allow(unsafe_code)]
    #[target_feature(enable = "avx2,fma")]
    #[inline(never)]
    unsafe fn drain_x86_64_v3(&mut self) {
        self.drain_portable()
    }

    /// [`LivePipeline::drain_one`] on other CPUs (the portable build, out of line).
    #[inline(never)]
    fn drain_other(&mut self) {
        self.drain_portable()
    }

    /// Release and process one epoch, which the aligner has ready.
    #[inline(always)]
    fn drain_portable(&mut self) {
        let Some(e) = self.aligner.pop_ready() else {
            return;
        };
        if self.bank.is_none() {
            if self.pending_first.is_none() {
                self.first_t = Some(e.t);
                self.pending_first = Some(e);
                return;
            }
            // (not `&e`: the epoch stays in registers)
            self.start(e.t, e.imu2_present);
            // the first epoch, here rather than in `start`, so that it runs in this copy
            // (the AVX2 + FMA one where it runs) like every other
            if let Some(first) = self.pending_first.take() {
                self.process(&first);
            }
        }
        self.process(&e);
    }

    /// The second epoch, at `t`, fixes the sample rate: set up the navigators and the
    /// rotation filter (the caller then processes the first epoch, waiting in
    /// `pending_first`). Once, out of line (so that the drain's frame stays small).
    #[cold]
    #[inline(never)]
    fn start(&mut self, t: TimestampNs, imu2_present: bool) {
        let fs = self.fs_hz(t);
        let (p0, psi0) = self
            .start_pose
            .unwrap_or_else(|| initial_pose(&self.setup, self.first_mark));
        let mut bank = NavBank::new(
            &self.setup,
            &self.cfg,
            p0,
            psi0,
            imu2_present,
            BankMode::Live,
        );
        // completed estimates wait in the bank until polled
        bank.init(1.0 / fs, self.cfg.align_capacity);
        self.bank = Some(bank);
        self.remover = RotationRemover::new(&self.cfg.filter, fs).ok();
    }

    #[inline(always)]
    fn process(&mut self, e: &AlignedEpoch) {
        if let Some(log) = &mut self.front_log {
            log.push(self.front.process(e, None));
            return;
        }
        let Some(b) = &mut self.bank else {
            return;
        };
        // stages 1–5 and the rotation filter write the navigators' input in place
        front_and_filter(&mut self.front, &mut self.remover, e, b.input_slot());
        b.commit(&mut PendingSink {
            log: &mut self.zupt_log,
        });
    }
}
