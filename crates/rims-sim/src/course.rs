//! The trolley's path and motion: straights and arcs driven rest-to-rest with a raised-cosine
//! speed profile (continuous acceleration), stops at every control point (the straight/arc
//! junctions), an initial static period, and laps on closed courses.
//!
//! Positions are in the navigation frame (x east, y north), headings counter-clockwise from
//! east, see [`rims_core::frames`]. Everything is closed form in time, so a state can be
//! asked for at any instant without integrating.

use nalgebra::Vector2;
use rims_core::frames::wrap_pi;
use rims_core::setup::{ControlPoint, CourseSetup};

use crate::scenario::{CourseKind, CourseScenario};
use crate::SimError;

/// The trolley's kinematic state at one instant (reference point = trolley frame origin,
/// the middle of the baseline).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrolleyState {
    /// Position of the reference point, navigation frame (east, north), m.
    pub position_nav_m: Vector2<f64>,
    /// Heading ψ, rad, continuous (not wrapped; laps add ±2π).
    pub heading_rad: f64,
    /// Distance travelled along the path since the start, m.
    pub distance_m: f64,
    /// Forward speed, m/s.
    pub speed_m_s: f64,
    /// Tangential (forward) acceleration, m/s².
    pub accel_m_s2: f64,
    /// Yaw rate ψ̇, rad/s.
    pub yaw_rate_rad_s: f64,
    /// Yaw acceleration ψ̈, rad/s².
    pub yaw_accel_rad_s2: f64,
}

impl TrolleyState {
    /// The trolley at rest.
    pub fn at_rest(position_nav_m: Vector2<f64>, heading_rad: f64, distance_m: f64) -> Self {
        Self {
            position_nav_m,
            heading_rad,
            distance_m,
            speed_m_s: 0.0,
            accel_m_s2: 0.0,
            yaw_rate_rad_s: 0.0,
            yaw_accel_rad_s2: 0.0,
        }
    }

    /// Acceleration of the reference point in the (level) trolley-heading frame: forward
    /// `s̈`, left `v·ψ̇` (centripetal on arcs), m/s².
    pub fn accel_level_m_s2(&self) -> Vector2<f64> {
        Vector2::new(self.accel_m_s2, self.speed_m_s * self.yaw_rate_rad_s)
    }
}

/// A path piece of constant curvature.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Segment {
    /// Start point (east, north), m.
    pub start_m: Vector2<f64>,
    /// Heading at the start, rad.
    pub heading0_rad: f64,
    /// Length along the path, m.
    pub length_m: f64,
    /// Signed curvature, 1/m (0 on straights, +1/R turning left).
    pub curvature_per_m: f64,
}

impl Segment {
    /// Position and heading after `s` metres along the segment.
    pub fn pose_at(&self, s: f64) -> (Vector2<f64>, f64) {
        let k = self.curvature_per_m;
        let psi0 = self.heading0_rad;
        if k == 0.0 {
            let (sin, cos) = psi0.sin_cos();
            (self.start_m + s * Vector2::new(cos, sin), psi0)
        } else {
            let psi = psi0 + k * s;
            let (s0, c0) = psi0.sin_cos();
            let (s1, c1) = psi.sin_cos();
            // centre = start + (1/k)(−sin ψ0, cos ψ0); p = centre + (1/k)(sin ψ, −cos ψ)
            let p = self.start_m + Vector2::new(s1 - s0, c0 - c1) / k;
            (p, psi)
        }
    }

    /// End point and heading.
    pub fn end(&self) -> (Vector2<f64>, f64) {
        self.pose_at(self.length_m)
    }
}

/// Rest-to-rest speed profile over a distance: raised-cosine acceleration phase, cruise,
/// mirrored deceleration. Acceleration is continuous (zero at both ends of each ramp).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SpeedProfile {
    length_m: f64,
    peak_speed_m_s: f64,
    ramp_s: f64,
    cruise_s: f64,
}

impl SpeedProfile {
    /// Profile for `length_m` with speed limit `max_speed_m_s` and ramps of `ramp_s`.
    /// Short pieces never reach the limit: the peak becomes `length / ramp_s`.
    pub fn new(length_m: f64, max_speed_m_s: f64, ramp_s: f64) -> Self {
        let (peak, cruise) = if length_m >= max_speed_m_s * ramp_s {
            (
                max_speed_m_s,
                (length_m - max_speed_m_s * ramp_s) / max_speed_m_s,
            )
        } else {
            (length_m / ramp_s, 0.0)
        };
        Self {
            length_m,
            peak_speed_m_s: peak,
            ramp_s,
            cruise_s: cruise,
        }
    }

    /// Total duration, s.
    pub fn duration_s(&self) -> f64 {
        2.0 * self.ramp_s + self.cruise_s
    }

    /// `(distance, speed, acceleration)` at `tau` seconds after the start (clamped).
    pub fn at(&self, tau: f64) -> (f64, f64, f64) {
        let total = self.duration_s();
        let tau = tau.clamp(0.0, total);
        let ramp = |t: f64| {
            let vp = self.peak_speed_m_s;
            let w = std::f64::consts::PI / self.ramp_s;
            let (sin, cos) = (w * t).sin_cos();
            (
                vp * (0.5 * t - sin / (2.0 * w)),
                0.5 * vp * (1.0 - cos),
                0.5 * vp * w * sin,
            )
        };
        if tau <= self.ramp_s {
            ramp(tau)
        } else if tau <= self.ramp_s + self.cruise_s {
            let vp = self.peak_speed_m_s;
            (0.5 * vp * self.ramp_s + vp * (tau - self.ramp_s), vp, 0.0)
        } else {
            let (s, v, a) = ramp(total - tau);
            (self.length_m - s, v, -a)
        }
    }
}

#[derive(Clone, Copy, Debug)]
enum PhaseKind {
    /// Standing on stop `stop` (index into the stops).
    Stop { stop: usize },
    /// Driving segment `segment`.
    Move {
        segment: usize,
        profile: SpeedProfile,
    },
}

#[derive(Clone, Copy, Debug)]
struct Phase {
    t0_s: f64,
    /// Distance at the phase start (within a lap), m.
    s0_m: f64,
    kind: PhaseKind,
}

/// One stop of the trolley on a control point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stop {
    /// Control point id (1-based, in driving order).
    pub id: u32,
    /// Where, (east, north), m.
    pub position_m: Vector2<f64>,
    /// Heading there, rad (within the first lap).
    pub heading_rad: f64,
}

/// A whole course: segments, stops, timing and laps. Immutable, so it can be shared.
#[derive(Clone, Debug)]
pub struct Course {
    segments: Vec<Segment>,
    /// `stops[0]` is the start; `stops[i]` follows `segments[i - 1]`.
    stops: Vec<Stop>,
    phases: Vec<Phase>,
    initial_static_s: f64,
    stop_s: f64,
    mark_offset_s: f64,
    lap_s: f64,
    lap_length_m: f64,
    lap_turn_rad: f64,
    closed: bool,
}

impl Course {
    /// Build the course a scenario describes.
    pub fn from_scenario(c: &CourseScenario) -> Result<Course, SimError> {
        let o = Vector2::new(c.origin_m[0], c.origin_m[1]);
        let (points, closed) = match c.kind {
            CourseKind::Rectangle => (
                vec![
                    o,
                    o + Vector2::new(c.length_m, 0.0),
                    o + Vector2::new(c.length_m, c.width_m),
                    o + Vector2::new(0.0, c.width_m),
                ],
                true,
            ),
            CourseKind::Waypoints => (
                c.waypoints_m
                    .iter()
                    .map(|p| Vector2::new(p[0], p[1]))
                    .collect(),
                c.closed,
            ),
            CourseKind::Static => {
                let heading = c.static_heading_deg.to_radians();
                return Ok(Self::assemble(
                    Vec::new(),
                    vec![Stop {
                        id: 1,
                        position_m: o,
                        heading_rad: heading,
                    }],
                    c,
                    false,
                ));
            }
        };
        let segments = fillet_polyline(&points, closed, c.corner_radius_m)?;
        let mut stops = Vec::with_capacity(segments.len() + 1);
        stops.push(Stop {
            id: 1,
            position_m: segments[0].start_m,
            heading_rad: segments[0].heading0_rad,
        });
        for (i, seg) in segments.iter().enumerate() {
            let (p, psi) = seg.end();
            stops.push(Stop {
                id: i as u32 + 2,
                position_m: p,
                heading_rad: psi,
            });
        }
        Ok(Self::assemble(segments, stops, c, closed))
    }

    fn assemble(
        segments: Vec<Segment>,
        stops: Vec<Stop>,
        c: &CourseScenario,
        closed: bool,
    ) -> Self {
        let mut phases = Vec::with_capacity(2 * segments.len());
        let (mut t, mut s) = (0.0, 0.0);
        for (i, seg) in segments.iter().enumerate() {
            let profile = SpeedProfile::new(seg.length_m, c.max_speed_m_s, c.accel_time_s);
            phases.push(Phase {
                t0_s: t,
                s0_m: s,
                kind: PhaseKind::Move {
                    segment: i,
                    profile,
                },
            });
            t += profile.duration_s();
            s += seg.length_m;
            phases.push(Phase {
                t0_s: t,
                s0_m: s,
                kind: PhaseKind::Stop { stop: i + 1 },
            });
            t += c.stop_s;
        }
        let lap_turn_rad = segments
            .iter()
            .map(|g| g.curvature_per_m * g.length_m)
            .sum();
        Self {
            segments,
            stops,
            phases,
            initial_static_s: c.initial_static_s,
            stop_s: c.stop_s,
            mark_offset_s: c.mark_offset_s,
            lap_s: t,
            lap_length_m: s,
            lap_turn_rad,
            closed,
        }
    }

    /// The segments of one lap (or pass).
    pub fn segments(&self) -> &[Segment] {
        &self.segments
    }

    /// The stops of one lap: the start (id 1) and one after every segment.
    pub fn stops(&self) -> &[Stop] {
        &self.stops
    }

    /// Duration of one lap (moves and stops, without the initial static period), s.
    pub fn lap_s(&self) -> f64 {
        self.lap_s
    }

    /// Path length of one lap, m.
    pub fn lap_length_m(&self) -> f64 {
        self.lap_length_m
    }

    /// Initial static period, s.
    pub fn initial_static_s(&self) -> f64 {
        self.initial_static_s
    }

    /// Whether the course is driven in laps.
    pub fn is_closed(&self) -> bool {
        self.closed && !self.segments.is_empty()
    }

    /// End of one lap (or pass) after the initial static period, s.
    pub fn one_lap_end_s(&self) -> f64 {
        self.initial_static_s + self.lap_s
    }

    /// The course for the setup: initial heading and every stop as a control point.
    pub fn course_setup(&self) -> CourseSetup {
        CourseSetup {
            initial_heading_deg: wrap_pi(self.stops[0].heading_rad).to_degrees(),
            control_points: self
                .stops
                .iter()
                .map(|s| {
                    // a closed course ends where it starts: CP(last) == CP1 exactly
                    let p = if self.is_closed() && s.id as usize == self.stops.len() {
                        self.stops[0].position_m
                    } else {
                        s.position_m
                    };
                    // to the nanometre, so 1 m reads 1.0 and not 0.9999999999999999
                    let nm = |v: f64| (v * 1e9).round() / 1e9 + 0.0;
                    ControlPoint {
                        id: s.id,
                        x: nm(p.x),
                        y: nm(p.y),
                    }
                })
                .collect(),
        }
    }

    /// The `n`-th control-point mark (0-based) as `(t_s, id)`: the start mark during the last
    /// `stop_s` of the initial static period, then one per stop. `None` after the last one of
    /// an open course or a static course.
    pub fn mark(&self, n: u64) -> Option<(f64, u32)> {
        if n == 0 {
            let t = (self.initial_static_s - self.stop_s + self.mark_offset_s).max(0.0);
            return Some((t, self.stops[0].id));
        }
        let per_lap = self.segments.len() as u64;
        if per_lap == 0 {
            return None;
        }
        let (lap, j) = ((n - 1) / per_lap, ((n - 1) % per_lap) as usize);
        if lap > 0 && !self.is_closed() {
            return None;
        }
        let phase = &self.phases[2 * j + 1];
        let t = self.initial_static_s + lap as f64 * self.lap_s + phase.t0_s + self.mark_offset_s;
        Some((t, self.stops[j + 1].id))
    }

    /// The trolley's state at `t_s` seconds after the start of the clock.
    pub fn state_at(&self, t_s: f64) -> TrolleyState {
        let start = &self.stops[0];
        let tau = t_s - self.initial_static_s;
        if tau <= 0.0 || self.segments.is_empty() {
            return TrolleyState::at_rest(start.position_m, start.heading_rad, 0.0);
        }
        let (lap, u) = if self.is_closed() {
            let lap = (tau / self.lap_s).floor();
            (lap, tau - lap * self.lap_s)
        } else if tau >= self.lap_s {
            let end = self.stops.last().expect("a course has stops");
            return TrolleyState::at_rest(end.position_m, end.heading_rad, self.lap_length_m);
        } else {
            (0.0, tau)
        };
        let i = self.phases.partition_point(|p| p.t0_s <= u).max(1) - 1;
        let phase = &self.phases[i];
        let s_lap = lap * self.lap_length_m;
        let psi_lap = lap * self.lap_turn_rad;
        match phase.kind {
            PhaseKind::Stop { stop } => {
                let st = &self.stops[stop];
                TrolleyState::at_rest(st.position_m, st.heading_rad + psi_lap, s_lap + phase.s0_m)
            }
            PhaseKind::Move { segment, profile } => {
                let seg = &self.segments[segment];
                let (s, v, a) = profile.at(u - phase.t0_s);
                let (p, psi) = seg.pose_at(s);
                let k = seg.curvature_per_m;
                TrolleyState {
                    position_nav_m: p,
                    heading_rad: psi + psi_lap,
                    distance_m: s_lap + phase.s0_m + s,
                    speed_m_s: v,
                    accel_m_s2: a,
                    yaw_rate_rad_s: k * v,
                    yaw_accel_rad_s2: k * a,
                }
            }
        }
    }
}

/// Straights and arcs of a polyline with corners rounded to `radius_m`. A closed polygon
/// starts where the arc of corner 0 ends (so a rectangle starts on its first long side).
fn fillet_polyline(
    points: &[Vector2<f64>],
    closed: bool,
    radius_m: f64,
) -> Result<Vec<Segment>, SimError> {
    let n = points.len();
    let invalid = |reason: String| SimError::Invalid {
        key: "course.waypoints_m".into(),
        reason,
    };
    let dir = |a: Vector2<f64>, b: Vector2<f64>, i: usize| {
        let d = b - a;
        let len = d.norm();
        if len < 1e-9 {
            Err(invalid(format!("points {i} and {} coincide", (i + 1) % n)))
        } else {
            Ok(d / len)
        }
    };
    // Corner i: incoming and outgoing directions, turn angle, tangent distance.
    struct Corner {
        turn: f64,
        tangent: f64,
    }
    let mut corners = Vec::with_capacity(n);
    for i in 0..n {
        let interior = closed || (i > 0 && i + 1 < n);
        if !interior {
            corners.push(Corner {
                turn: 0.0,
                tangent: 0.0,
            });
            continue;
        }
        let prev = points[(i + n - 1) % n];
        let next = points[(i + 1) % n];
        let u_in = dir(prev, points[i], (i + n - 1) % n)?;
        let u_out = dir(points[i], next, i)?;
        let turn = wrap_pi(u_out.y.atan2(u_out.x) - u_in.y.atan2(u_in.x));
        if turn.abs() > 1e-12 && radius_m <= 0.0 {
            return Err(SimError::Invalid {
                key: "course.corner_radius_m".into(),
                reason: "must be positive: the trolley cannot turn on the spot".into(),
            });
        }
        if (turn.abs() - std::f64::consts::PI).abs() < 1e-9 {
            return Err(invalid(format!("the path reverses at point {i}")));
        }
        corners.push(Corner {
            turn,
            // r·tan(|Δ|/2), in the form that gives exactly r for a right angle
            tangent: radius_m * turn.abs().sin() / (1.0 + turn.abs().cos()),
        });
    }
    let mut segments = Vec::new();
    let edges: Vec<(usize, usize)> = if closed {
        (1..=n).map(|k| (k - 1, k % n)).collect()
    } else {
        (1..n).map(|k| (k - 1, k)).collect()
    };
    let mut last_heading: Option<f64> = None;
    for &(a, b) in &edges {
        let u = dir(points[a], points[b], a)?;
        // keep the heading continuous (unwrapped) from one side to the next
        let raw = u.y.atan2(u.x);
        let heading = last_heading.map_or(raw, |h| h + wrap_pi(raw - h));
        last_heading = Some(heading + corners[b].turn);
        let len = (points[b] - points[a]).norm() - corners[a].tangent - corners[b].tangent;
        if len < -1e-9 {
            return Err(SimError::Invalid {
                key: "course.corner_radius_m".into(),
                reason: format!(
                    "too large: the arcs at points {a} and {b} overlap on the side between them"
                ),
            });
        }
        let start = points[a] + corners[a].tangent * u;
        if len > 1e-9 {
            segments.push(Segment {
                start_m: start,
                heading0_rad: heading,
                length_m: len,
                curvature_per_m: 0.0,
            });
        }
        let c = &corners[b];
        if c.turn.abs() > 1e-12 && (closed || b + 1 < n) {
            segments.push(Segment {
                start_m: points[b] - c.tangent * u,
                heading0_rad: heading,
                length_m: radius_m * c.turn.abs(),
                curvature_per_m: c.turn.signum() / radius_m,
            });
        }
    }
    if segments.is_empty() {
        return Err(invalid("the course has no length".into()));
    }
    Ok(segments)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    fn paper() -> Course {
        Course::from_scenario(&CourseScenario::default()).unwrap()
    }

    #[test]
    fn paper_course_has_nine_control_points_at_the_junctions() {
        let c = paper();
        let expect = [
            (1.0, 0.0),
            (11.0, 0.0),
            (12.0, 1.0),
            (12.0, 5.0),
            (11.0, 6.0),
            (1.0, 6.0),
            (0.0, 5.0),
            (0.0, 1.0),
            (1.0, 0.0),
        ];
        assert_eq!(c.stops().len(), 9);
        for (stop, (x, y)) in c.stops().iter().zip(expect) {
            assert!(
                (stop.position_m - Vector2::new(x, y)).norm() < 1e-12,
                "{stop:?}"
            );
        }
        assert!((c.lap_length_m() - (28.0 + 2.0 * PI)).abs() < 1e-12);
        // CP9 == CP1, heading one full turn later.
        let (s1, s9) = (c.stops()[0], c.stops()[8]);
        assert!((s1.position_m - s9.position_m).norm() < 1e-12);
        assert!((s9.heading_rad - s1.heading_rad - 2.0 * PI).abs() < 1e-12);
    }

    #[test]
    fn speed_profile_is_smooth_and_reaches_the_end() {
        for len in [10.0, 4.0, PI / 2.0, 0.3] {
            let p = SpeedProfile::new(len, 0.4, 2.0);
            let (s, v, a) = p.at(p.duration_s());
            assert!((s - len).abs() < 1e-12 && v.abs() < 1e-12 && a.abs() < 1e-12);
            // numerical derivatives agree with the closed form; acceleration continuous
            let h = 1e-5;
            let mut t = 0.0;
            let mut max_v: f64 = 0.0;
            while t < p.duration_s() {
                let (s0, v0, a0) = p.at(t);
                let (s1, v1, a1) = p.at(t + h);
                if t + h < p.duration_s() {
                    assert!(((s1 - s0) / h - v0).abs() < 1e-4);
                    assert!(((v1 - v0) / h - a0).abs() < 1e-3);
                    assert!((a1 - a0).abs() < 1e-3, "acceleration jumps at {t}");
                }
                max_v = max_v.max(v0);
                t += 0.01;
            }
            assert!(max_v <= 0.4 + 1e-12);
        }
    }

    #[test]
    fn path_is_continuous_and_heading_follows_curvature() {
        let c = paper();
        let mut prev = c.state_at(0.0);
        let dt = 0.01;
        let mut t = dt;
        while t < c.one_lap_end_s() + 30.0 {
            let s = c.state_at(t);
            let moved = (s.position_nav_m - prev.position_nav_m).norm();
            assert!(moved <= 0.4 * dt + 1e-9, "jump at {t}: {moved}");
            assert!((s.distance_m - prev.distance_m - moved).abs() < 1e-5);
            let dpsi = s.heading_rad - prev.heading_rad;
            assert!((dpsi - 0.5 * (s.yaw_rate_rad_s + prev.yaw_rate_rad_s) * dt).abs() < 1e-5);
            prev = s;
            t += dt;
        }
    }

    #[test]
    fn marks_fall_in_stops_on_their_points() {
        let c = paper();
        for n in 0..20 {
            let (t, id) = c.mark(n).unwrap();
            let s = c.state_at(t);
            assert_eq!(s.speed_m_s, 0.0);
            let stop = c.stops()[(id - 1) as usize];
            assert!(
                (s.position_nav_m - stop.position_m).norm() < 1e-9,
                "mark {n}"
            );
            if n > 0 {
                assert!(t > c.mark(n - 1).unwrap().0);
            }
        }
        assert_eq!(c.mark(8).unwrap().1, 9);
        assert_eq!(c.mark(9).unwrap().1, 2);
    }

    #[test]
    fn open_waypoints_end_at_rest() {
        let sc = CourseScenario {
            kind: CourseKind::Waypoints,
            waypoints_m: vec![[0.0, 0.0], [5.0, 0.0], [5.0, 3.0]],
            closed: false,
            corner_radius_m: 0.5,
            ..CourseScenario::default()
        };
        let c = Course::from_scenario(&sc).unwrap();
        assert_eq!(c.stops().len(), 4);
        let end = c.state_at(c.one_lap_end_s() + 100.0);
        assert!((end.position_nav_m - Vector2::new(5.0, 3.0)).norm() < 1e-12);
        assert!((end.heading_rad - PI / 2.0).abs() < 1e-12);
        assert!(c.mark(4).is_none());
    }

    #[test]
    fn too_large_radius_is_rejected() {
        let sc = CourseScenario {
            kind: CourseKind::Waypoints,
            waypoints_m: vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]],
            corner_radius_m: 0.8,
            ..CourseScenario::default()
        };
        let err = Course::from_scenario(&sc).unwrap_err().to_string();
        assert!(err.contains("corner_radius_m"), "{err}");
    }
}
