//! What the analyze command gathers while the records stream past, besides feeding the
//! navigation pipeline: message counts, the IMU rate, gaps in the IMU streams, and the
//! platforms' commanded and step-derived rates (figure 6), all in fixed-size memory.

use super::series::Decimator;
use super::{RecordingSummary, TimeSeries};
use rims_core::frames::TAU;
use rims_core::sample::{ImuId, PlatformSample};
use rims_core::setup::Setup;
use rims_record::Record;

/// Buckets per decimated figure curve.
pub const PLOT_BUCKETS: usize = 3000;
/// Intervals used to estimate the IMU rate.
const RATE_INTERVALS: usize = 2048;
/// Gaps listed one by one before only counting.
const MAX_LISTED_GAPS: usize = 10;

/// A gap in one IMU stream.
#[derive(Clone, Debug, PartialEq)]
pub struct Gap {
    /// Which IMU.
    pub imu: ImuId,
    /// Time of the last sample before the gap, seconds since the start.
    pub at_s: f64,
    /// Length of the gap, s.
    pub length_s: f64,
    /// Samples missing at the nominal rate.
    pub missing: u64,
}

struct ImuTrack {
    last_t_ns: Option<u64>,
    intervals: Vec<u64>,
    nominal_dt_ns: Option<u64>,
    gaps: Vec<Gap>,
    gap_count: u64,
    missing: u64,
}

impl ImuTrack {
    fn new() -> Self {
        Self {
            last_t_ns: None,
            intervals: Vec::with_capacity(RATE_INTERVALS),
            nominal_dt_ns: None,
            gaps: Vec::new(),
            gap_count: 0,
            missing: 0,
        }
    }

    fn push(&mut self, imu: ImuId, t_ns: u64, start_ns: u64) {
        if let Some(last) = self.last_t_ns {
            let dt = t_ns.saturating_sub(last);
            if self.nominal_dt_ns.is_none() && dt > 0 {
                self.intervals.push(dt);
                if self.intervals.len() == RATE_INTERVALS {
                    let mut v = self.intervals.clone();
                    v.sort_unstable();
                    self.nominal_dt_ns = Some(v[v.len() / 2]);
                }
            }
            let threshold = self
                .nominal_dt_ns
                .map_or(250_000_000, |d| (5 * d).max(2_000_000));
            if dt > threshold {
                let nominal = self.nominal_dt_ns.unwrap_or(dt).max(1);
                let missing = (dt / nominal).saturating_sub(1);
                self.gap_count += 1;
                self.missing += missing;
                if self.gaps.len() < MAX_LISTED_GAPS {
                    self.gaps.push(Gap {
                        imu,
                        at_s: last.saturating_sub(start_ns) as f64 * 1e-9,
                        length_s: dt as f64 * 1e-9,
                        missing,
                    });
                }
            }
        }
        self.last_t_ns = Some(t_ns);
    }

    fn dt_ns(&self) -> Option<u64> {
        self.nominal_dt_ns.or_else(|| {
            if self.intervals.len() >= 16 {
                let mut v = self.intervals.clone();
                v.sort_unstable();
                Some(v[v.len() / 2])
            } else {
                None
            }
        })
    }
}

/// Streaming collector; feed it every record with [`Collector::record`].
pub struct Collector {
    steps_per_rev: u32,
    /// Counts, times.
    pub summary: RecordingSummary,
    start_ns: Option<u64>,
    imu: [ImuTrack; 2],
    last_platform: Option<PlatformSample>,
    platforms: Decimator,
}

/// Names of the curves of figure 6 that come from `/platforms`.
pub const PLATFORM_CURVES: [&str; 2] = ["commanded", "from the step counts"];

impl Collector {
    /// A collector for a rig.
    pub fn new(setup: &Setup) -> Self {
        Self {
            steps_per_rev: setup.platforms.steps_per_revolution.max(1),
            summary: RecordingSummary::default(),
            start_ns: None,
            imu: [ImuTrack::new(), ImuTrack::new()],
            last_platform: None,
            platforms: Decimator::new(&PLATFORM_CURVES, PLOT_BUCKETS, 0.01),
        }
    }

    /// Time of the first message, ns.
    pub fn start_ns(&self) -> u64 {
        self.start_ns.unwrap_or(0)
    }

    /// Observe one record.
    pub fn record(&mut self, r: &Record) {
        let log = r.log_time().0;
        let start = *self.start_ns.get_or_insert(log);
        if self.summary.start_ns == 0 || log < self.summary.start_ns {
            self.summary.start_ns = log;
        }
        self.summary.end_ns = self.summary.end_ns.max(log);
        match r {
            Record::Imu { imu, sample, .. } => {
                self.summary.imu_messages[imu.index()] += 1;
                self.imu[imu.index()].push(*imu, sample.t.0, start);
            }
            Record::Encoder { .. } => self.summary.encoder_messages += 1,
            Record::Platforms { sample, .. } => {
                self.summary.platform_messages += 1;
                if let Some(prev) = self.last_platform {
                    let dt = sample.t.seconds_since(prev.t);
                    if dt > 0.0 {
                        let d = (sample.steps[0] - prev.steps[0]) as f64;
                        let step_hz = d.abs() / self.steps_per_rev as f64 / dt;
                        let commanded_hz = sample.commanded_rate_rad_s[0].abs() / TAU;
                        let rel = sample.t.0.saturating_sub(start) as f64 * 1e-9;
                        self.platforms.push(rel, &[commanded_hz, step_hz]);
                    }
                }
                self.last_platform = Some(*sample);
            }
            Record::ControlPoint { .. } => self.summary.control_point_marks += 1,
            Record::Other { .. } => self.summary.other_messages += 1,
        }
    }

    /// The IMU1 rate, Hz (NaN when too few samples).
    pub fn imu_rate_hz(&self) -> f64 {
        self.imu[0].dt_ns().map_or(f64::NAN, |d| 1e9 / d as f64)
    }

    /// Gap warnings for both IMUs.
    pub fn gap_warnings(&self) -> Vec<String> {
        let mut out = Vec::new();
        for track in &self.imu {
            for g in &track.gaps {
                out.push(format!(
                    "gap of {:.3} s in /{}/data_raw after t = {:.3} s (about {} samples missing); \
                     the pipeline holds the stream at its last value across it",
                    g.length_s,
                    g.imu.name(),
                    g.at_s,
                    g.missing
                ));
            }
            if track.gap_count as usize > track.gaps.len() {
                let name = track.gaps.first().map_or("imu", |g| g.imu.name());
                out.push(format!(
                    "{} gaps in /{name}/data_raw in all (about {} samples missing)",
                    track.gap_count, track.missing
                ));
            }
        }
        out
    }

    /// Commanded and step-derived rotation frequency, Hz (figure 6).
    pub fn platform_rates(&self) -> Option<TimeSeries> {
        (self.platforms.samples() > 0).then(|| self.platforms.finish())
    }
}
