//! The offline pipeline's causal mode: the live pipeline run twice over the recorded
//! samples (a first pass for the stop flags and ZUPT corrections, a second that streams
//! every estimate), so that the result is the live one bit for bit.

use crate::nav::config::Method;
use crate::nav::live::bank::LiveEstimate;
use crate::nav::live::LivePipeline;
use crate::nav::metrics::{MarkAcc, Plan, TravelAcc};
use crate::nav::zupt::ZuptCorrection;
use crate::sample::{ControlPointMark, EncoderSample, ImuId, ImuSample, PlatformSample};
use crate::setup::ControlPoint;
use crate::time::TimestampNs;

use super::store::{encoder_step, motion_start, stop_intervals, Ctx, Streamed, Tracker};
use super::{EpochSignals, Event, OutputSink, RunInfo, TrackSink};

/// Causal (or too short for the offline stages): what the live pipeline produced. `first`
/// holds what the sink and the metrics need before the first estimate (every epoch's time
/// and stop flag, and whether any epoch has an encoder distance); `replay` then hands the
/// estimates over in time order, each streamed straight to the sink.
pub(super) fn stream_causal<S: OutputSink>(
    marks: &[(TimestampNs, u32)],
    causal: bool,
    cps: &[ControlPoint],
    zlog: [Vec<ZuptCorrection>; 3],
    first: (Vec<TimestampNs>, Vec<bool>, bool),
    sink: &mut S,
    replay: impl FnOnce(&mut dyn FnMut(&LiveEstimate)),
) -> Streamed {
    let (t, flags, use_enc) = first;
    let n = t.len();
    let stops = stop_intervals(&t, &flags);
    let motion_start = motion_start(&t, &stops);
    let plan = Plan::new(&t, marks, cps);
    sink.begin(&RunInfo {
        t: &t,
        stops: &stops,
        causal,
    });
    let ctx = Ctx {
        plan: &plan,
        t: &t,
        flags: &flags,
        motion_start,
    };
    let mut zupts: [Vec<ZuptCorrection>; 5] = Default::default();
    zupts[..3].clone_from_slice(&zlog);
    let mut tracks: Vec<Tracker<'_, S::Track>> = Method::ALL
        .iter()
        .enumerate()
        .map(|(mi, &m)| {
            let pair = mi == Method::RimsPair.index();
            let mut tr = Tracker::new(sink.track(m), &ctx, pair && !use_enc);
            for c in &zupts[mi] {
                tr.sink.zupt(c);
            }
            tr
        })
        .collect();
    let mut tv = use_enc.then(|| TravelAcc::new(&plan));
    let mut k = 0usize;
    let mut prev_enc: Option<f64> = None;
    replay(&mut |e: &LiveEstimate| {
        debug_assert!(k < n && t[k] == e.t && flags[k] == e.stationary);
        sink.epoch(&EpochSignals::of(&e.input, e.stationary));
        for (tr, p) in tracks.iter_mut().zip(&e.poses) {
            if let Some(p) = p {
                tr.pose(e.t, p);
            }
        }
        if let Some(tv) = &mut tv {
            let d = if k > 0 {
                encoder_step(e.input.front.encoder_m, prev_enc)
            } else {
                0.0
            };
            tv.step(&plan, k, d);
        }
        prev_enc = e.input.front.encoder_m;
        k += 1;
    });
    debug_assert_eq!(k, n, "the replay gives the first pass's epochs");
    let mut counts = [0usize; 5];
    let mut accs: [MarkAcc; 5] = std::array::from_fn(|_| MarkAcc::new(&plan));
    let mut travelled = vec![0.0; plan.used.len()];
    let mut done = Vec::with_capacity(5);
    for (mi, mut tr) in tracks.drain(..).enumerate() {
        if mi == Method::RimsPair.index() && !use_enc && tr.count == n {
            if let Some(tv) = &tr.travel {
                travelled.clone_from(&tv.at);
            }
        }
        counts[mi] = tr.count;
        accs[mi] = std::mem::replace(&mut tr.acc, MarkAcc::new(&plan));
        done.push(tr.sink);
    }
    if let Some(tv) = tv {
        travelled = tv.at;
    }
    for (m, track) in Method::ALL.into_iter().zip(done) {
        sink.end_track(m, track);
    }
    Streamed {
        n,
        counts,
        accs,
        zupts,
        travelled,
        plan,
        stops,
        notes: Vec::new(),
    }
}

/// The samples of a causal run, as pushed (arrival order), column by column: a kind byte per
/// sample and one column per kind (an IMU sample is 56 bytes plus its kind byte).
#[derive(Default)]
pub(super) struct EventLog {
    /// 0 IMU1, 1 IMU2, 2 encoder, 3 platforms, 4 control-point mark.
    pub(super) kinds: Vec<u8>,
    pub(super) imu: Vec<ImuSample>,
    pub(super) encoder: Vec<EncoderSample>,
    pub(super) platforms: Vec<PlatformSample>,
    pub(super) marks: Vec<ControlPointMark>,
}

impl EventLog {
    pub(super) fn push(&mut self, e: Event) {
        let kind = match e {
            Event::Imu(id, s) => {
                self.imu.push(s);
                u8::from(id == ImuId::Imu2)
            }
            Event::Encoder(s) => {
                self.encoder.push(s);
                2
            }
            Event::Platforms(s) => {
                self.platforms.push(s);
                3
            }
            Event::ControlPoint(s) => {
                self.marks.push(s);
                4
            }
        };
        self.kinds.push(kind);
    }

    /// Push every sample into `live` in the original order, handing each estimate to `f`
    /// (polled after every push, as the first pass did, then flushed).
    pub(super) fn replay(self, live: &mut LivePipeline, f: &mut dyn FnMut(&LiveEstimate)) {
        let (mut imu, mut enc) = (self.imu.iter(), self.encoder.iter());
        let (mut plat, mut marks) = (self.platforms.iter(), self.marks.iter());
        for &kind in &self.kinds {
            match kind {
                0 | 1 => {
                    if let Some(s) = imu.next() {
                        let id = if kind == 0 { ImuId::Imu1 } else { ImuId::Imu2 };
                        live.push_imu(id, s);
                    }
                }
                2 => {
                    if let Some(s) = enc.next() {
                        live.push_encoder(s);
                    }
                }
                3 => {
                    if let Some(s) = plat.next() {
                        live.push_platforms(s);
                    }
                }
                _ => {
                    if let Some(s) = marks.next() {
                        live.push_control_point(s);
                    }
                }
            }
            while let Some(e) = live.poll() {
                f(&e);
            }
        }
        live.flush();
        while let Some(e) = live.poll() {
            f(&e);
        }
    }
}

/// What the first causal pass keeps over the whole run.
#[derive(Default)]
pub(super) struct CausalRun {
    /// Every epoch's time …
    pub(super) t: Vec<TimestampNs>,
    /// … and stop flag.
    pub(super) flags: Vec<bool>,
    /// Whether any epoch has an encoder distance.
    pub(super) use_enc: bool,
    /// The samples, to compute the estimates again at the end.
    pub(super) events: EventLog,
}
