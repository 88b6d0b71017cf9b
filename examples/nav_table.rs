//! Prints the navigation target table (issue 4) on the simulator's scenarios:
//! 5 seeds × all methods on the default paper scenario, the `ideal` noise floor and each
//! method's ratio to it, a ±35 % rotation-rate change with the retuned filter and with a
//! filter fixed at the nominal rate, and a rotation-rate sweep 0.25–4 Hz.
//!
//! ```text
//! cargo run --release --example nav_table            # everything
//! cargo run --release --example nav_table -- quick   # default scenario only
//! ```

use rims_core::nav::{FilterTracking, Method, NavConfig, NavOutput, Pipeline};
use rims_sim::scenario::RateChange;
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

#[derive(Clone, Copy, Default)]
struct Row {
    delta: [f64; 5],
    drift: [f64; 5],
    max_err: [f64; 5],
}

fn mean_over_seeds(scenario: &Scenario, seeds: &[u64], cfg: &NavConfig) -> Row {
    let mut row = Row::default();
    for &seed in seeds {
        let out = run(scenario, seed, cfg);
        for m in Method::ALL {
            let r = &out.method(m).metrics;
            row.delta[m as usize] += r.mean_relative_position_difference.unwrap_or(f64::NAN);
            row.drift[m as usize] += r.heading_drift_deg_s.unwrap_or(f64::NAN);
            row.max_err[m as usize] += r.max_error_m.unwrap_or(f64::NAN);
        }
    }
    let n = seeds.len() as f64;
    for i in 0..5 {
        row.delta[i] /= n;
        row.drift[i] /= n;
        row.max_err[i] /= n;
    }
    row
}

fn print_row(label: &str, r: &Row) {
    for m in Method::ALL {
        let i = m as usize;
        println!(
            "| {label:<22} | {:<11} | {:>8.5} | {:>9.6} | {:>7.4} |",
            m.name(),
            r.delta[i],
            r.drift[i],
            r.max_err[i]
        );
    }
}

fn rate_change(base: &Scenario) -> Scenario {
    let mut s = base.clone();
    let f = s.platforms.f_rot_hz;
    // ±35 % during the run: up at 70 s, down at 130 s, back at 190 s (2 s raised-cosine ramps)
    s.platforms.rate_changes = vec![
        RateChange {
            t_s: 70.0,
            f_rot_hz: 1.35 * f,
            ramp_s: 2.0,
        },
        RateChange {
            t_s: 130.0,
            f_rot_hz: 0.65 * f,
            ramp_s: 2.0,
        },
        RateChange {
            t_s: 190.0,
            f_rot_hz: f,
            ramp_s: 2.0,
        },
    ];
    s
}

fn main() {
    let quick = std::env::args().any(|a| a == "quick");
    let seeds = [1u64, 2, 3, 4, 5];
    let cfg = NavConfig::default();
    let paper = Scenario::default();
    println!("## Default paper scenario, mean over seeds {seeds:?}\n");
    println!("| scenario               | method      | mean δ   | drift °/s | max err m |");
    println!("|---|---|---|---|---|");
    let base = mean_over_seeds(&paper, &seeds, &cfg);
    print_row("paper", &base);
    let p = Method::RimsPair as usize;
    let s = Method::RimsSingle as usize;
    println!(
        "\nrims_pair drift {:.6} °/s (target ≤ 0.0015), rims_single / rims_pair = {:.2} (target ≥ 4)",
        base.drift[p],
        base.drift[s] / base.drift[p]
    );
    if quick {
        return;
    }
    let mut ideal = paper.clone();
    ideal.ideal = true;
    let floor = mean_over_seeds(&ideal, &seeds, &cfg);
    println!("\n## Ideal scenario (noise only) and ratios paper / ideal\n");
    println!("| method      | ideal δ  | ideal drift | δ ratio | drift ratio |");
    println!("|---|---|---|---|---|");
    for m in Method::ALL {
        let i = m as usize;
        println!(
            "| {:<11} | {:>8.5} | {:>11.6} | {:>7.2} | {:>11.2} |",
            m.name(),
            floor.delta[i],
            floor.drift[i],
            base.delta[i] / floor.delta[i],
            base.drift[i] / floor.drift[i]
        );
    }
    let changing = rate_change(&paper);
    let retuned = mean_over_seeds(&changing, &seeds, &cfg);
    let mut fixed_cfg = cfg.clone();
    fixed_cfg.filter.tracking = FilterTracking::Fixed(paper.platforms.f_rot_hz);
    let fixed = mean_over_seeds(&changing, &seeds, &fixed_cfg);
    println!("\n## Rotation rate changing ±35 % (retuned vs fixed at nominal)\n");
    println!("| scenario               | method      | mean δ   | drift °/s | max err m |");
    println!("|---|---|---|---|---|");
    print_row("±35 %, retuned", &retuned);
    print_row("±35 %, fixed nominal", &fixed);
    println!(
        "\nrims_pair δ: constant {:.5}, ±35 % retuned {:.5} ({:+.1} %), fixed {:.5} ({:+.1} %)",
        base.delta[p],
        retuned.delta[p],
        100.0 * (retuned.delta[p] / base.delta[p] - 1.0),
        fixed.delta[p],
        100.0 * (fixed.delta[p] / base.delta[p] - 1.0)
    );
    println!("\n## Rotation-rate sweep (rims_pair and rims_single)\n");
    println!("| f_rot Hz | pair δ   | pair drift | single δ | single drift | zupt δ   |");
    println!("|---|---|---|---|---|---|");
    for f in [0.25, 0.5, 1.0, 2.0, 4.0] {
        let mut sc = paper.clone();
        sc.platforms.f_rot_hz = f;
        // ω_r = 2π·4 Hz is 1440 °/s: use the ±2000 °/s range (BMI088/ICM-42688 offer it)
        sc.errors.gyro.full_scale_deg_s = 2000.0;
        let r = mean_over_seeds(&sc, &seeds, &cfg);
        println!(
            "| {f:>8.2} | {:>8.5} | {:>10.6} | {:>8.5} | {:>12.6} | {:>8.5} |",
            r.delta[p],
            r.drift[p],
            r.delta[s],
            r.drift[s],
            r.delta[Method::Zupt as usize]
        );
    }
}
