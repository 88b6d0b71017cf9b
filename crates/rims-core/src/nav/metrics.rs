//! Metrics (issue definitions).
//!
//! * At each control-point mark: position error `Δp` against the surveyed coordinates and
//!   the relative position difference `δ = Δp / d_TT` (paper eq. 6), `d_TT` the length
//!   travelled since the start (encoder when present, else the `rims_pair` path). The mean
//!   `δ` is taken over CP2…CPn (every mark after the first).
//! * Distance error between consecutive control points: estimated minus surveyed chord.
//! * Heading drift (°/s): for each straight part (consecutive marks between which the
//!   estimated heading changes by less than 10°), the mean estimated heading while moving
//!   minus the direction between the two surveyed points; the drift is the absolute slope of
//!   the least-squares line through those errors against time since the start of motion.

use crate::frames::wrap_pi;
use crate::setup::ControlPoint;
use crate::time::TimestampNs;
use serde::Serialize;

/// One control point reached.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ControlPointMetric {
    /// Control point id.
    pub id: u32,
    /// Time of the mark.
    pub t: TimestampNs,
    /// Estimated position, east/north, m.
    pub estimated_m: [f64; 2],
    /// Surveyed position, m.
    pub surveyed_m: [f64; 2],
    /// `|Δp|`, m.
    pub error_m: f64,
    /// Travelled length since the start, m.
    pub travelled_m: f64,
    /// `δ = Δp / d_TT` (`None` at the start, where `d_TT = 0`).
    pub relative_position_difference: Option<f64>,
}

/// Distance error between two consecutive marks.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct DistanceError {
    /// From control point id.
    pub from_id: u32,
    /// To control point id.
    pub to_id: u32,
    /// Estimated chord, m.
    pub estimated_m: f64,
    /// Surveyed chord, m.
    pub surveyed_m: f64,
    /// Estimated minus surveyed, m.
    pub error_m: f64,
}

/// Heading error on one straight part.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct StraightHeadingError {
    /// From control point id.
    pub from_id: u32,
    /// To control point id.
    pub to_id: u32,
    /// Mean time of the moving samples since the start of motion, s.
    pub t_since_motion_s: f64,
    /// Mean estimated heading minus surveyed direction, degrees.
    pub error_deg: f64,
}

/// Every metric of one method.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct MethodMetrics {
    /// Per mark.
    pub control_points: Vec<ControlPointMetric>,
    /// Mean δ over CP2…CPn.
    pub mean_relative_position_difference: Option<f64>,
    /// Largest `|Δp|`, m.
    pub max_error_m: Option<f64>,
    /// Between consecutive marks.
    pub distance_errors: Vec<DistanceError>,
    /// Per straight part.
    pub heading_errors: Vec<StraightHeadingError>,
    /// Heading drift, °/s.
    pub heading_drift_deg_s: Option<f64>,
    /// Why some metric is missing.
    pub notes: Vec<String>,
}

/// A trajectory as the metrics need it (parallel slices, one entry per epoch).
#[derive(Clone, Copy, Debug)]
pub struct TrackView<'a> {
    /// Epoch times.
    pub t: &'a [TimestampNs],
    /// East, m.
    pub x_m: &'a [f64],
    /// North, m.
    pub y_m: &'a [f64],
    /// Heading, rad (unwrapped).
    pub heading_rad: &'a [f64],
    /// Whether the trolley moves (not a detected stop).
    pub moving: &'a [bool],
    /// Travelled length since the start, m.
    pub travelled_m: &'a [f64],
}

/// The epoch nearest `at` (ties go to the earlier epoch).
fn index_at(t: &[TimestampNs], at: TimestampNs) -> Option<usize> {
    if t.is_empty() {
        return None;
    }
    let i = t.partition_point(|&x| x < at);
    if i == 0 {
        return Some(0);
    }
    if i >= t.len() {
        return Some(t.len() - 1);
    }
    Some(if at.ns_since(t[i - 1]) <= t[i].ns_since(at) {
        i - 1
    } else {
        i
    })
}

/// Which epochs the metrics look at, fixed before any pose is seen: the epoch of each used
/// mark and the surveyed direction of each straight candidate. Shared by [`compute`] (whole
/// trajectory in memory) and the offline pipeline's streamed metrics (poses passing by), so
/// both apply one definition with the same arithmetic in the same order.
pub(crate) struct Plan {
    /// Why there are no metrics at all.
    early_note: Option<&'static str>,
    /// Notes about marks that were not used.
    notes: Vec<String>,
    /// `(epoch index, surveyed point, mark time)` per used mark, in time order.
    pub(crate) used: Vec<(usize, ControlPoint, TimestampNs)>,
    /// Surveyed direction from each used mark's point to the next one's, rad.
    dirs: Vec<f64>,
}

impl Plan {
    /// The plan for epochs at times `t`, marks `(time, id)` in time order, surveyed `cps`.
    pub(crate) fn new(
        t: &[TimestampNs],
        marks: &[(TimestampNs, u32)],
        cps: &[ControlPoint],
    ) -> Self {
        let mut plan = Plan {
            early_note: None,
            notes: Vec::new(),
            used: Vec::new(),
            dirs: Vec::new(),
        };
        if cps.is_empty() {
            plan.early_note =
                Some("no surveyed control points in the setup: metrics need a [course]");
            return plan;
        }
        if marks.is_empty() {
            plan.early_note = Some("no control-point marks in the recording");
            return plan;
        }
        for &(at, id) in marks {
            let Some(cp) = cps.iter().find(|c| c.id == id) else {
                plan.notes.push(format!(
                    "mark for control point {id}, which the setup does not survey"
                ));
                continue;
            };
            let Some(i) = index_at(t, at) else {
                continue;
            };
            plan.used.push((i, *cp, at));
        }
        plan.dirs = plan
            .used
            .windows(2)
            .map(|w| (w[1].1.y - w[0].1.y).atan2(w[1].1.x - w[0].1.x))
            .collect();
        plan
    }
}

/// One method's metric inputs, accumulated epoch by epoch in time order: the pose at each
/// used mark's epoch, and per pair of consecutive marks the sums of the heading error and
/// of the time over the moving epochs between them (both ends included).
pub(crate) struct MarkAcc {
    at: Vec<[f64; 3]>,
    sums: Vec<[f64; 3]>,
    next_mark: usize,
    first_window: usize,
}

impl MarkAcc {
    /// Nothing accumulated yet.
    pub(crate) fn new(plan: &Plan) -> Self {
        Self {
            at: vec![[0.0; 3]; plan.used.len()],
            sums: vec![[0.0; 3]; plan.dirs.len()],
            next_mark: 0,
            first_window: 0,
        }
    }

    /// Epoch `j` (in order) at time `t`: position `x_m`, `y_m`, heading `heading_rad`.
    #[allow(clippy::too_many_arguments)]
    #[inline]
    pub(crate) fn add(
        &mut self,
        plan: &Plan,
        j: usize,
        [x_m, y_m, heading_rad]: [f64; 3],
        moving: bool,
        t: TimestampNs,
        motion_start: TimestampNs,
    ) {
        let u = &plan.used;
        while self.next_mark < u.len() && u[self.next_mark].0 == j {
            self.at[self.next_mark] = [x_m, y_m, heading_rad];
            self.next_mark += 1;
        }
        if !moving {
            return;
        }
        let windows = plan.dirs.len();
        while self.first_window < windows && u[self.first_window + 1].0 < j {
            self.first_window += 1;
        }
        let mut w = self.first_window;
        while w < windows && u[w].0 <= j {
            let s = &mut self.sums[w];
            s[0] += heading_error_along(heading_rad, plan.dirs[w]);
            s[1] += t.seconds_since(motion_start);
            s[2] += 1.0;
            w += 1;
        }
    }
}

/// Heading error on a straight part whose surveyed chord points along `chord_rad`: the
/// estimated heading minus the chord's direction, or minus its opposite when the trolley
/// is pushed backwards along it (heading nearer the reverse of the chord), in (−π/2, π/2].
#[inline]
pub(crate) fn heading_error_along(heading_rad: f64, chord_rad: f64) -> f64 {
    let e = wrap_pi(heading_rad - chord_rad);
    if e.abs() > std::f64::consts::FRAC_PI_2 {
        wrap_pi(e - std::f64::consts::PI)
    } else {
        e
    }
}

/// The travelled length at each used mark's epoch, accumulated epoch by epoch.
pub(crate) struct TravelAcc {
    total: f64,
    /// Travelled length at each used mark, m.
    pub(crate) at: Vec<f64>,
    next_mark: usize,
}

impl TravelAcc {
    /// Nothing travelled yet.
    pub(crate) fn new(plan: &Plan) -> Self {
        Self {
            total: 0.0,
            at: vec![0.0; plan.used.len()],
            next_mark: 0,
        }
    }

    /// Epoch `j` (in order), `d` the increment from epoch `j − 1`.
    #[inline]
    pub(crate) fn step(&mut self, plan: &Plan, j: usize, d: f64) {
        if j > 0 {
            self.total += d;
        }
        while self.next_mark < plan.used.len() && plan.used[self.next_mark].0 == j {
            self.at[self.next_mark] = self.total;
            self.next_mark += 1;
        }
    }
}

/// The metrics of one method from its accumulated inputs; `travelled` is the travelled
/// length at each used mark ([`TravelAcc::at`]).
pub(crate) fn assemble(plan: &Plan, acc: &MarkAcc, travelled: &[f64]) -> MethodMetrics {
    let mut m = MethodMetrics::default();
    if let Some(note) = plan.early_note {
        m.notes.push(note.into());
        return m;
    }
    m.notes.extend(plan.notes.iter().cloned());
    for (k, &(_, cp, t)) in plan.used.iter().enumerate() {
        let est = [acc.at[k][0], acc.at[k][1]];
        let err = ((est[0] - cp.x).powi(2) + (est[1] - cp.y).powi(2)).sqrt();
        let d = travelled[k];
        m.control_points.push(ControlPointMetric {
            id: cp.id,
            t,
            estimated_m: est,
            surveyed_m: [cp.x, cp.y],
            error_m: err,
            travelled_m: d,
            relative_position_difference: (k > 0 && d > 1e-6).then(|| err / d),
        });
    }
    let deltas: Vec<f64> = m
        .control_points
        .iter()
        .filter_map(|c| c.relative_position_difference)
        .collect();
    if deltas.is_empty() {
        m.notes
            .push("no control point after the first: mean δ undefined".into());
    } else {
        m.mean_relative_position_difference =
            Some(deltas.iter().sum::<f64>() / deltas.len() as f64);
    }
    m.max_error_m = m
        .control_points
        .iter()
        .map(|c| c.error_m)
        .fold(None, |a: Option<f64>, e| Some(a.map_or(e, |a| a.max(e))));
    // distances and straights
    let mut pts = Vec::new();
    for w in 0..plan.dirs.len() {
        let (i0, c0, _) = plan.used[w];
        let (i1, c1, _) = plan.used[w + 1];
        let (a, b) = (acc.at[w], acc.at[w + 1]);
        let est = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
        let sur = ((c1.x - c0.x).powi(2) + (c1.y - c0.y).powi(2)).sqrt();
        m.distance_errors.push(DistanceError {
            from_id: c0.id,
            to_id: c1.id,
            estimated_m: est,
            surveyed_m: sur,
            error_m: est - sur,
        });
        if sur < 1e-6 || i1 <= i0 {
            continue;
        }
        let turn = (b[2] - a[2]).abs();
        if turn >= 10f64.to_radians() {
            continue;
        }
        let [sum_e, sum_t, n] = acc.sums[w];
        if n > 0.0 {
            let e = StraightHeadingError {
                from_id: c0.id,
                to_id: c1.id,
                t_since_motion_s: sum_t / n,
                error_deg: (sum_e / n).to_degrees(),
            };
            pts.push((e.t_since_motion_s, e.error_deg));
            m.heading_errors.push(e);
        }
    }
    if pts.len() >= 2 {
        let n = pts.len() as f64;
        let mt = pts.iter().map(|p| p.0).sum::<f64>() / n;
        let me = pts.iter().map(|p| p.1).sum::<f64>() / n;
        let stt: f64 = pts.iter().map(|p| (p.0 - mt).powi(2)).sum();
        let ste: f64 = pts.iter().map(|p| (p.0 - mt) * (p.1 - me)).sum();
        if stt > 0.0 {
            m.heading_drift_deg_s = Some((ste / stt).abs());
        }
    } else {
        m.notes
            .push("fewer than two straight parts between marks: heading drift undefined".into());
    }
    m
}

/// Compute all metrics of one trajectory. `marks` are `(time, id)` in time order;
/// `motion_start` the end of the initial static period.
pub fn compute(
    track: &TrackView<'_>,
    marks: &[(TimestampNs, u32)],
    control_points: &[ControlPoint],
    motion_start: TimestampNs,
) -> MethodMetrics {
    let plan = Plan::new(track.t, marks, control_points);
    let mut acc = MarkAcc::new(&plan);
    for (j, &t) in track.t.iter().enumerate() {
        let pose = [track.x_m[j], track.y_m[j], track.heading_rad[j]];
        acc.add(&plan, j, pose, track.moving[j], t, motion_start);
    }
    let travelled: Vec<f64> = plan.used.iter().map(|u| track.travelled_m[u.0]).collect();
    assemble(&plan, &acc, &travelled)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn heading_error_folds_a_part_driven_backwards() {
        let chord = 0.3;
        // forwards, 0.01 rad off
        assert!((heading_error_along(chord + 0.01, chord) - 0.01).abs() < 1e-15);
        // backwards (heading = chord + π), 0.01 rad off either way, across the ±π seam
        for e in [0.01, -0.01] {
            let h = chord + std::f64::consts::PI + e;
            assert!((heading_error_along(h, chord) - e).abs() < 1e-12, "{e}");
            assert!((heading_error_along(h - 8.0 * std::f64::consts::PI, chord) - e).abs() < 1e-12);
        }
    }

    #[test]
    fn closed_form_metrics_on_a_synthetic_square() {
        // Straight east 20 m, scale error 1 %, heading error growing at 0.01 °/s.
        let n = 2001;
        let t: Vec<TimestampNs> = (0..n)
            .map(|k| TimestampNs(k as u64 * 100_000_000))
            .collect();
        let (mut x, mut y, mut h, mut d) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for k in 0..n {
            let s = k as f64 * 0.01; // 0..20 m
            let ts = k as f64 * 0.1;
            x.push(s * 1.01);
            y.push(0.0);
            h.push((0.01 * ts).to_radians());
            d.push(s);
        }
        let moving = vec![true; n];
        let cps = [
            ControlPoint {
                id: 1,
                x: 0.0,
                y: 0.0,
            },
            ControlPoint {
                id: 2,
                x: 10.0,
                y: 0.0,
            },
            ControlPoint {
                id: 3,
                x: 20.0,
                y: 0.0,
            },
        ];
        let marks = [(t[0], 1), (t[1000], 2), (t[2000], 3)];
        let view = TrackView {
            t: &t,
            x_m: &x,
            y_m: &y,
            heading_rad: &h,
            moving: &moving,
            travelled_m: &d,
        };
        let m = compute(&view, &marks, &cps, t[0]);
        assert_eq!(m.control_points.len(), 3);
        assert!((m.control_points[1].error_m - 0.1).abs() < 1e-9);
        assert!((m.control_points[2].relative_position_difference.unwrap() - 0.01).abs() < 1e-9);
        assert!((m.mean_relative_position_difference.unwrap() - 0.01).abs() < 1e-9);
        assert!((m.distance_errors[1].error_m - 0.1).abs() < 1e-9);
        assert!((m.max_error_m.unwrap() - 0.2).abs() < 1e-9);
        assert_eq!(m.heading_errors.len(), 2);
        assert!((m.heading_errors[0].error_deg - 0.5).abs() < 1e-9);
        let drift = m.heading_drift_deg_s.unwrap();
        assert!((drift - 0.01).abs() < 1e-12, "{drift}");
    }
}
