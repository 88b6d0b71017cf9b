//! Issue 4 targets: the real navigation pipeline on the simulator's default paper scenario,
//! mean over 5 seeds. The table with more scenarios: `cargo run --release --example nav_table`.

use rims_core::nav::{LivePipeline, Method, NavConfig, NavOutput, Pipeline};
use rims_sim::{Scenario, SimEvent, Simulator};

fn run(scenario: &Scenario, seed: u64, cfg: &NavConfig) -> NavOutput {
    let mut sim = Simulator::new(scenario, seed).expect("scenario");
    let setup = sim.setup();
    let mut nav = Pipeline::new(&setup, cfg).expect("pipeline");
    for ev in &mut sim {
        match ev {
            SimEvent::Imu(id, s) => nav.push_imu(id, &s),
            SimEvent::Encoder(s) => nav.push_encoder(&s),
            SimEvent::Platforms(s) => nav.push_platforms(&s),
            SimEvent::ControlPoint(s) => nav.push_control_point(&s),
            SimEvent::Truth(_) => {}
        }
    }
    nav.finish().expect("finish")
}

fn metric(out: &NavOutput, m: Method) -> (f64, f64) {
    let r = &out.method(m).metrics;
    (
        r.mean_relative_position_difference
            .unwrap_or_else(|| panic!("{}: no mean δ: {:?}", m.name(), r.notes)),
        r.heading_drift_deg_s
            .unwrap_or_else(|| panic!("{}: no drift: {:?}", m.name(), r.notes)),
    )
}

#[test]
fn default_paper_scenario_meets_the_targets_over_five_seeds() {
    let scenario = Scenario::default();
    let cfg = NavConfig::default();
    let mut delta = [0.0; 5];
    let mut drift = [0.0; 5];
    let seeds = [1u64, 2, 3, 4, 5];
    for &seed in &seeds {
        let out = run(&scenario, seed, &cfg);
        for m in Method::ALL {
            let (d, h) = metric(&out, m);
            delta[m as usize] += d / seeds.len() as f64;
            drift[m as usize] += h / seeds.len() as f64;
        }
    }
    let table: Vec<String> = Method::ALL
        .iter()
        .map(|m| {
            format!(
                "{:<11} δ {:.5}  drift {:.6} °/s",
                m.name(),
                delta[*m as usize],
                drift[*m as usize]
            )
        })
        .collect();
    let table = table.join("\n");
    println!("{table}");
    let (pair, single) = (Method::RimsPair as usize, Method::RimsSingle as usize);
    // the paper's results (issue 4 targets)
    assert!(drift[pair] <= 0.0015, "rims_pair drift\n{table}");
    assert!(
        drift[single] >= 4.0 * drift[pair],
        "pair not 4× better than single\n{table}"
    );
    assert!(delta[pair] <= 0.009, "rims_pair δ\n{table}");
    assert!(
        delta[Method::Encoder as usize] <= 0.005,
        "encoder δ\n{table}"
    );
    let fused = delta[Method::Fused as usize];
    for m in Method::ALL {
        assert!(
            fused <= delta[m as usize],
            "fused worse than {}\n{table}",
            m.name()
        );
    }
    // regression guards: every method within 1.3× of what the current code measures
    for (m, measured_delta, measured_drift) in MEASURED {
        let (d, h) = (delta[m as usize], drift[m as usize]);
        assert!(
            d <= GUARD * measured_delta,
            "{} δ {d:.5} > {GUARD} × measured {measured_delta}\n{table}",
            m.name()
        );
        assert!(
            h <= GUARD * measured_drift,
            "{} drift {h:.6} > {GUARD} × measured {measured_drift}\n{table}",
            m.name()
        );
    }
}

/// The regression guards' factor over [`MEASURED`].
const GUARD: f64 = 1.3;

/// Mean δ and heading drift (°/s) per method as the current code measures them here (the
/// table this test prints; README "Accuracy").
const MEASURED: [(Method, f64, f64); 5] = [
    (Method::Zupt, 0.00316, 0.00056),
    (Method::RimsSingle, 0.00458, 0.0035),
    (Method::RimsPair, 0.00243, 0.00056),
    (Method::Encoder, 0.00109, 0.00056),
    (Method::Fused, 0.00106, 0.000588),
];

/// Offline `causal` reproduces the live pipeline bit for bit, and the same input gives
/// bit-identical output twice.
#[test]
fn causal_offline_equals_live_and_runs_are_deterministic() {
    let scenario = Scenario {
        duration_s: Some(90.0),
        ..Scenario::default()
    };
    let cfg = NavConfig {
        causal: true,
        ..NavConfig::default()
    };
    let offline = run(&scenario, 7, &cfg);
    let mut sim = Simulator::new(&scenario, 7).unwrap();
    let setup = sim.setup();
    let mut live = LivePipeline::new(&setup, &cfg).unwrap();
    let mut estimates = Vec::new();
    for ev in &mut sim {
        match ev {
            SimEvent::Imu(id, s) => live.push_imu(id, &s),
            SimEvent::Encoder(s) => live.push_encoder(&s),
            SimEvent::Platforms(s) => live.push_platforms(&s),
            SimEvent::ControlPoint(s) => live.push_control_point(&s),
            SimEvent::Truth(_) => {}
        }
        while let Some(e) = live.poll() {
            estimates.push(e);
        }
    }
    live.flush();
    while let Some(e) = live.poll() {
        estimates.push(e);
    }
    for m in Method::ALL {
        let traj = &offline.method(m).trajectory;
        let from_live: Vec<_> = estimates
            .iter()
            .filter_map(|e| e.poses[m as usize].map(|p| (e.t, p)))
            .collect();
        assert_eq!(traj.len(), from_live.len(), "{}", m.name());
        for (a, b) in traj.iter().zip(&from_live) {
            assert_eq!(a.t, b.0);
            assert_eq!(a.pose.x_m.to_bits(), b.1.x_m.to_bits(), "{}", m.name());
            assert_eq!(a.pose.y_m.to_bits(), b.1.y_m.to_bits(), "{}", m.name());
            assert_eq!(
                a.pose.heading_rad.to_bits(),
                b.1.heading_rad.to_bits(),
                "{}",
                m.name()
            );
        }
    }
    // determinism of the default (reprocessing) path
    let a = run(&scenario, 7, &NavConfig::default());
    let b = run(&scenario, 7, &NavConfig::default());
    // (Debug text compares bit patterns, NaN included, without printing megabytes)
    assert!(format!("{a:?}") == format!("{b:?}"), "two runs differ");
}
