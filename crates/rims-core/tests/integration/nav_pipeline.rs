//! End-to-end checks of the navigation pipeline on an exact synthetic rig (see
//! `nav_synth`): ideal sensors give the true trajectory, and missing streams degrade
//! gracefully with a reason.

use crate::nav_synth;

use nav_synth::Ev;
use rims_core::nav::{Method, NavConfig, NavOutput, Pipeline};

fn run(events: &[Ev], with_course: bool, ramp_s: f64, cfg: &NavConfig) -> NavOutput {
    let setup = nav_synth::setup(with_course, ramp_s);
    let mut nav = Pipeline::new(&setup, cfg).unwrap();
    for e in events {
        match e {
            Ev::Imu(id, s) => nav.push_imu(*id, s),
            Ev::Enc(s) => nav.push_encoder(s),
            Ev::Plat(s) => nav.push_platforms(s),
            Ev::Mark(s) => nav.push_control_point(s),
        }
    }
    nav.finish().unwrap()
}

#[test]
fn ideal_straight_drive_is_recovered_by_every_method() {
    // 4 s ramps: little of the trolley's own motion falls in the band stop about f_rot
    let ev = nav_synth::events(50.0, 4.0, true, true, true);
    for causal in [false, true] {
        let cfg = NavConfig {
            causal,
            ..NavConfig::default()
        };
        let out = run(&ev, true, 4.0, &cfg);
        assert_eq!(out.stops.len(), 2, "{:?}", out.stops);
        let psi = 30f64.to_radians();
        let d = nav_synth::distance(4.0);
        let end = [2.0 + d * psi.cos(), 3.0 + d * psi.sin()];
        for m in Method::ALL {
            let r = out.method(m);
            assert!(r.skipped.is_none(), "{}: {:?}", m.name(), r.skipped);
            let last = r.trajectory.last().unwrap().pose;
            let err = ((last.x_m - end[0]).powi(2) + (last.y_m - end[1]).powi(2)).sqrt();
            assert!(
                err < 0.01,
                "{} causal={causal}: end error {err} m ({last:?})",
                m.name()
            );
            assert!((last.heading_rad - psi).abs() < 1e-4, "{}", m.name());
            let cp = &r.metrics.control_points;
            assert_eq!(cp.len(), 2);
            assert!(
                cp[1].relative_position_difference.unwrap() < 0.0025,
                "{}: {cp:?}",
                m.name()
            );
        }
    }
}

#[test]
fn missing_streams_degrade_with_reasons() {
    // no encoder: `encoder` skipped, `fused` still runs
    let out = run(
        &nav_synth::events(50.0, 2.0, false, true, true),
        true,
        2.0,
        &NavConfig::default(),
    );
    let enc = out.method(Method::Encoder);
    assert!(
        enc.skipped.as_deref().unwrap().contains("encoder"),
        "{:?}",
        enc.skipped
    );
    assert!(out.method(Method::Fused).skipped.is_none());
    let pm = &out.method(Method::RimsPair).metrics;
    assert!(
        pm.mean_relative_position_difference.is_some(),
        "{:?} {:?} {:?}",
        pm.notes,
        pm.control_points,
        out.stops
    );

    // no platform samples: angles from integrated ω_rot, `rims_single` skipped
    let out = run(
        &nav_synth::events(50.0, 2.0, true, false, true),
        true,
        2.0,
        &NavConfig::default(),
    );
    assert!(out.method(Method::RimsSingle).skipped.is_some());
    assert!(out.warnings.iter().any(|w| w.contains("platform")));
    let last = out.method(Method::RimsPair).trajectory.last().unwrap().pose;
    let psi = 30f64.to_radians();
    assert!(
        ((last.x_m - 2.0 - nav_synth::distance(2.0) * psi.cos()).powi(2)
            + (last.y_m - 3.0 - nav_synth::distance(2.0) * psi.sin()).powi(2))
        .sqrt()
            < 0.02
    );

    // no course: trajectories only, metrics say why
    let out = run(
        &nav_synth::events(50.0, 2.0, true, true, false),
        false,
        2.0,
        &NavConfig::default(),
    );
    let pair = out.method(Method::RimsPair);
    assert!(!pair.trajectory.is_empty());
    assert!(pair.metrics.mean_relative_position_difference.is_none());
    assert!(
        pair.metrics
            .notes
            .iter()
            .any(|n| n.contains("control points")),
        "{:?}",
        pair.metrics.notes
    );
}

/// The live pipeline's static-alignment progress on the synthetic run (rest 20 s with the
/// platforms turning at 1 rev/s from the start, a drive, rest): nothing counts until the
/// rate has been steady for max(2 s, 3 periods) = 3 s, then the standing seconds count and
/// moving is fine; once the trolley drives, the initial alignment is done.
#[test]
fn live_alignment_progress_follows_the_alignment_criterion() {
    use rims_core::nav::LivePipeline;
    let setup = nav_synth::setup(true, 4.0);
    let cfg = NavConfig::live();
    let mut live = LivePipeline::new(&setup, &cfg).unwrap();
    let before = live.alignment();
    assert!(!before.ok_to_move && !before.aligned && before.static_s == 0.0);
    let mut seen = Vec::new();
    for e in nav_synth::events(50.0, 4.0, true, true, true) {
        let t = match &e {
            Ev::Imu(id, s) => {
                live.push_imu(*id, s);
                s.t
            }
            Ev::Enc(s) => {
                live.push_encoder(s);
                s.t
            }
            Ev::Plat(s) => {
                live.push_platforms(s);
                s.t
            }
            Ev::Mark(s) => {
                live.push_control_point(s);
                s.t
            }
        };
        while live.poll_ref().is_some() {}
        let ts = t.seconds_since(rims_core::time::TimestampNs(nav_synth::T0_NS));
        for probe in [1.0, 10.0, 19.0, 30.0] {
            let new = seen.last().is_none_or(|l: &(f64, _)| l.0 != probe);
            if new && (ts - probe).abs() < 1e-9 && matches!(e, Ev::Imu(..)) {
                seen.push((probe, live.alignment()));
            }
        }
    }
    assert_eq!(seen.len(), 4, "{seen:?}");
    for (t, a) in &seen {
        assert!((a.required_s - 3.0).abs() < 1e-9, "{t}: {a:?}");
    }
    let (_, a1) = seen[0];
    assert!(
        a1.stationary && !a1.ok_to_move && !a1.aligned && a1.static_s == 0.0,
        "{a1:?}"
    );
    assert!(a1.rate_steady_s < 3.0, "{a1:?}");
    // the navigators run behind the newest epoch by the stop detector's delay line
    // (measured 0.36 s on this run)
    for (t, a) in &seen[1..3] {
        assert!(a.stationary && a.ok_to_move && !a.aligned, "{t}: {a:?}");
        let want = t - 3.0 - 0.36;
        assert!(
            (a.static_s - want).abs() < 0.015,
            "{t}: {a:?} (want ≈ {want} s)"
        );
    }
    let (_, a4) = seen[3];
    assert!(
        !a4.stationary && a4.aligned && a4.ok_to_move && a4.static_s == 0.0,
        "{a4:?}"
    );
}
