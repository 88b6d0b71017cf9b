//! Bounded-memory reduction of long signals for plotting.
//!
//! A one-hour recording at 1 kHz has 3.6 M samples per channel; a figure needs a few thousand.
//! [`Decimator`] averages samples into time buckets whose width doubles whenever the bucket
//! count would exceed its capacity, so memory stays fixed however long the stream is and the
//! result does not depend on knowing the duration in advance.

use super::TimeSeries;

/// Streaming bucket-averaging decimator for `K` curves sharing one time axis.
#[derive(Clone, Debug)]
pub struct Decimator {
    names: Vec<String>,
    capacity: usize,
    width_s: f64,
    /// Per bucket: index, sample count, sum of t, sums of each curve.
    buckets: Vec<Bucket>,
}

#[derive(Clone, Debug)]
struct Bucket {
    index: u64,
    count: u64,
    sum_t: f64,
    sums: Vec<f64>,
}

impl Decimator {
    /// A decimator for the named curves keeping at most `capacity` buckets, starting with
    /// buckets `initial_width_s` wide.
    pub fn new(names: &[&str], capacity: usize, initial_width_s: f64) -> Self {
        Self {
            names: names.iter().map(|s| s.to_string()).collect(),
            capacity: capacity.max(4),
            width_s: initial_width_s.max(1e-6),
            buckets: Vec::new(),
        }
    }

    /// Add one sample at `t_s` seconds (non-decreasing) with one value per curve.
    /// Non-finite values are skipped for that sample.
    pub fn push(&mut self, t_s: f64, values: &[f64]) {
        debug_assert_eq!(values.len(), self.names.len());
        if !t_s.is_finite() || values.iter().any(|v| !v.is_finite()) {
            return;
        }
        let index = (t_s / self.width_s).floor().max(0.0) as u64;
        match self.buckets.last_mut() {
            Some(b) if b.index == index => {
                b.count += 1;
                b.sum_t += t_s;
                for (s, v) in b.sums.iter_mut().zip(values) {
                    *s += v;
                }
                return;
            }
            _ => {}
        }
        self.buckets.push(Bucket {
            index,
            count: 1,
            sum_t: t_s,
            sums: values.to_vec(),
        });
        if self.buckets.len() > self.capacity {
            self.coarsen();
        }
    }

    /// Halve the resolution: merge buckets pairwise by their index at double width.
    fn coarsen(&mut self) {
        self.width_s *= 2.0;
        let mut merged: Vec<Bucket> = Vec::with_capacity(self.buckets.len() / 2 + 1);
        for b in self.buckets.drain(..) {
            let index = b.index / 2;
            match merged.last_mut() {
                Some(m) if m.index == index => {
                    m.count += b.count;
                    m.sum_t += b.sum_t;
                    for (s, v) in m.sums.iter_mut().zip(&b.sums) {
                        *s += v;
                    }
                }
                _ => merged.push(Bucket { index, ..b }),
            }
        }
        self.buckets = merged;
    }

    /// Number of samples taken so far.
    pub fn samples(&self) -> u64 {
        self.buckets.iter().map(|b| b.count).sum()
    }

    /// The bucket means as a [`TimeSeries`].
    pub fn finish(&self) -> TimeSeries {
        let t_s = self
            .buckets
            .iter()
            .map(|b| b.sum_t / b.count as f64)
            .collect();
        let curves = self
            .names
            .iter()
            .enumerate()
            .map(|(k, name)| {
                (
                    name.clone(),
                    self.buckets
                        .iter()
                        .map(|b| b.sums[k] / b.count as f64)
                        .collect(),
                )
            })
            .collect();
        TimeSeries { t_s, curves }
    }
}

/// Keep at most `max_points` of `points` by even striding, always keeping the last one.
pub fn thin<T: Copy>(points: &[T], max_points: usize) -> Vec<T> {
    if points.len() <= max_points || max_points < 2 {
        return points.to_vec();
    }
    let step = points.len().div_ceil(max_points - 1);
    let mut out: Vec<T> = points.iter().step_by(step).copied().collect();
    if !(points.len() - 1).is_multiple_of(step) {
        out.push(points[points.len() - 1]);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decimator_stays_bounded_and_preserves_means() {
        let mut d = Decimator::new(&["a", "b"], 100, 0.001);
        for i in 0..100_000u32 {
            let t = i as f64 * 0.001;
            d.push(t, &[2.0, t]);
        }
        let s = d.finish();
        assert!(s.t_s.len() <= 100, "{}", s.t_s.len());
        assert!(s.t_s.len() >= 50, "{}", s.t_s.len());
        assert_eq!(d.samples(), 100_000);
        assert!(s.curves[0].1.iter().all(|v| (v - 2.0).abs() < 1e-12));
        // The mean of t within a bucket is the bucket's mean time.
        for (t, b) in s.t_s.iter().zip(&s.curves[1].1) {
            assert!((t - b).abs() < 1e-9);
        }
        assert!(s.t_s.windows(2).all(|w| w[0] < w[1]));
    }

    #[test]
    fn decimator_skips_non_finite() {
        let mut d = Decimator::new(&["a"], 10, 1.0);
        d.push(0.5, &[f64::NAN]);
        d.push(0.6, &[1.0]);
        assert_eq!(d.samples(), 1);
    }

    #[test]
    fn thin_keeps_ends() {
        let v: Vec<u32> = (0..1000).collect();
        let t = thin(&v, 100);
        assert!(t.len() <= 101);
        assert_eq!(t[0], 0);
        assert_eq!(*t.last().unwrap(), 999);
        assert_eq!(thin(&v[..5], 100), v[..5].to_vec());
    }
}
