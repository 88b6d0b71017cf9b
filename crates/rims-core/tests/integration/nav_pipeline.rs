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
