//! Bit-for-bit record of the navigation results: an FNV-1a hash over the IEEE bit patterns of
//! every estimate the live pipeline emits (all five methods, the fused filter on, the stop
//! flag) and of the offline pipeline's output (every trajectory point, ZUPT correction, stop
//! and metric), on two simulator scenarios. A change to the navigation code that is meant to
//! keep its results must keep these hashes; a change meant to alter them updates the expected
//! values here and says where and why in its commit message. The metrics are also checked
//! within 1e-9 relative, which must hold even when a cleaner formula changes the last bits.
//!
//! The hashes are those of the test profile (`opt-level = 1`); run in release, the same code
//! may round differently where the compiler contracts or reorders floating point, so a
//! mismatch under `--release` alone is reported, not failed.

use rims_core::nav::{LivePipeline, Method, NavConfig, NavOutput, Pipeline};
use rims_sim::{Scenario, SimEvent, Simulator};

struct Fnv(u64);

impl Fnv {
    fn new() -> Self {
        Fnv(0xcbf2_9ce4_8422_2325)
    }
    fn u64(&mut self, v: u64) {
        self.0 ^= v;
        self.0 = self.0.wrapping_mul(0x0100_0000_01b3);
    }
    fn f64(&mut self, v: f64) {
        self.u64(v.to_bits());
    }
    fn opt(&mut self, v: Option<f64>) {
        match v {
            Some(v) => self.f64(v),
            None => self.u64(0x6e6f_6e65), // "none"
        }
    }
}

fn events(scenario: &Scenario, seed: u64) -> (rims_core::setup::Setup, Vec<SimEvent>) {
    let sim = Simulator::new(scenario, seed).expect("scenario");
    let setup = sim.setup();
    let events = sim.filter(|e| !matches!(e, SimEvent::Truth(_))).collect();
    (setup, events)
}

/// Live pipeline, fused filter on: one hash per method ([`Method::ALL`] order) and one over
/// the stop flags, plus the number of estimates.
fn live_hash(setup: &rims_core::setup::Setup, events: &[SimEvent]) -> ([u64; 6], usize) {
    let cfg = NavConfig::live();
    assert!(cfg.live_fused, "the hash covers the live fused filter");
    let mut live = LivePipeline::new(setup, &cfg).expect("pipeline");
    let mut h: [Fnv; 6] = std::array::from_fn(|_| Fnv::new());
    let mut n = 0usize;
    for ev in events {
        match ev {
            SimEvent::Imu(id, s) => live.push_imu(*id, s),
            SimEvent::Encoder(s) => live.push_encoder(s),
            SimEvent::Platforms(s) => live.push_platforms(s),
            SimEvent::ControlPoint(s) => live.push_control_point(s),
            SimEvent::Truth(_) => {}
        }
        while let Some(e) = live.poll_ref() {
            n += 1;
            h[5].u64(e.t.0);
            h[5].u64(e.stationary as u64);
            for (h, p) in h.iter_mut().zip(&e.poses) {
                match p {
                    Some(p) => {
                        for v in [p.x_m, p.y_m, p.heading_rad, p.vx_m_s, p.vy_m_s] {
                            h.f64(v);
                        }
                    }
                    None => h.u64(0),
                }
            }
        }
    }
    (h.map(|h| h.0), n)
}

fn offline(setup: &rims_core::setup::Setup, events: &[SimEvent], cfg: &NavConfig) -> NavOutput {
    let mut nav = Pipeline::new(setup, cfg).expect("pipeline");
    for ev in events {
        match ev {
            SimEvent::Imu(id, s) => nav.push_imu(*id, s),
            SimEvent::Encoder(s) => nav.push_encoder(s),
            SimEvent::Platforms(s) => nav.push_platforms(s),
            SimEvent::ControlPoint(s) => nav.push_control_point(s),
            SimEvent::Truth(_) => {}
        }
    }
    nav.finish().expect("finish")
}

/// One hash per method over its trajectory, ZUPT corrections and metrics, and one over the
/// stops and the stage signals.
fn offline_hash(out: &NavOutput) -> [u64; 6] {
    let mut hashes = [0u64; 6];
    for m in Method::ALL {
        let r = out.method(m);
        let mut h = Fnv::new();
        h.u64(r.skipped.is_some() as u64);
        for p in &r.trajectory {
            h.u64(p.t.0);
            let q = p.pose;
            for v in [q.x_m, q.y_m, q.heading_rad, q.vx_m_s, q.vy_m_s] {
                h.f64(v);
            }
        }
        for z in &r.zupt_corrections {
            h.u64(z.t.0);
            h.f64(z.velocity_error_m_s[0]);
            h.f64(z.velocity_error_m_s[1]);
        }
        let k = &r.metrics;
        h.opt(k.mean_relative_position_difference);
        h.opt(k.max_error_m);
        h.opt(k.heading_drift_deg_s);
        for c in &k.control_points {
            h.opt(c.relative_position_difference);
        }
        hashes[m as usize] = h.0;
    }
    let mut h = Fnv::new();
    for (a, b) in &out.stops {
        h.u64(a.0);
        h.u64(b.0);
    }
    let s = &out.signals;
    for i in 0..s.t.len() {
        h.u64(s.t[i].0);
        h.f64(s.omega_rot_smoothed_rad_s[i]);
        h.f64(s.omega_motion_rad_s[i]);
        for a in s.accel_filtered_m_s2[i].iter().flatten() {
            h.f64(*a);
        }
        h.u64(s.stationary[i] as u64);
    }
    hashes[5] = h.0;
    hashes
}

/// Mean δ, heading drift and max error per method (the `nav_table` figures).
fn table(out: &NavOutput) -> [[f64; 3]; 5] {
    Method::ALL.map(|m| {
        let k = &out.method(m).metrics;
        [
            k.mean_relative_position_difference.unwrap_or(f64::NAN),
            k.heading_drift_deg_s.unwrap_or(f64::NAN),
            k.max_error_m.unwrap_or(f64::NAN),
        ]
    })
}

struct Expected {
    live: [u64; 6],
    live_epochs: usize,
    offline: [u64; 6],
    table: [[f64; 3]; 5],
}

fn check(name: &str, scenario: &Scenario, want: &Expected) {
    let (setup, events) = events(scenario, 1);
    let (live, n) = live_hash(&setup, &events);
    let out = offline(&setup, &events, &NavConfig::default());
    let off = offline_hash(&out);
    let tab = table(&out);
    let got = format!(
        "{name}: live: [{}], live_epochs: {n}, offline: [{}], table: {tab:?}",
        live.map(|h| format!("0x{h:016x}")).join(", "),
        off.map(|h| format!("0x{h:016x}")).join(", "),
    );
    println!("{got}");
    for (m, (g, w)) in Method::ALL.iter().zip(tab.iter().zip(&want.table)) {
        for (g, w) in g.iter().zip(w) {
            let rel = ((g - w) / w).abs();
            assert!(
                rel <= 1e-9 || (g.is_nan() && w.is_nan()),
                "{name} {}: metric {g:e} vs committed {w:e} (rel {rel:e})\n{got}",
                m.name()
            );
        }
    }
    let bits_match = live == want.live && n == want.live_epochs && off == want.offline;
    if cfg!(debug_assertions) {
        assert!(bits_match, "{name}: estimates changed bits\n{got}");
    } else if !bits_match {
        println!("{name}: hashes differ from the test profile's (release rounding)");
    }
}

#[test]
fn paper_scenario_estimates_keep_their_bits() {
    check(
        "paper",
        &Scenario::default(),
        &Expected {
            live: [
                0x3b5d3caf2c71aa45,
                0xfd9ed82a86b60b6f,
                0xd1bc3c94c1994df8,
                0x870b2cb39ff2bb03,
                0xf12ff84974f4ce1d,
                0x052d09379e438882,
            ],
            live_epochs: 17336,
            offline: [
                0x13396328271ca5b1,
                0x00e97bc1c2dfed24,
                0x84c0b64c654a3fd0,
                0x4eda4a6358de511a,
                0x8c70fec83e90c2f5,
                0xd7043af5a8d7f0c9,
            ],
            table: [
                [
                    0.0025011640930599466,
                    9.606864278349683e-05,
                    0.06169231478169179,
                ], // zupt
                [
                    0.0018236539673353652,
                    0.002055312963784724,
                    0.04401457831562852,
                ], // rims_single
                [
                    0.001451146783975961,
                    9.606864278349683e-05,
                    0.03666410688850293,
                ], // rims_pair
                [
                    0.0011080732968516997,
                    9.606864278349683e-05,
                    0.026751423799066473,
                ], // encoder
                [
                    0.0011616653831875642,
                    0.00010725678535347148,
                    0.02820480100860648,
                ], // fused
            ],
        },
    );
}

#[test]
fn rate_change_scenario_estimates_keep_their_bits() {
    let text = include_str!("../../scenarios/rate-change.toml");
    let scenario = Scenario::from_toml_str(text).expect("rate-change.toml");
    check(
        "rate-change",
        &scenario,
        &Expected {
            live: [
                0xfdeb36ce47e0e280,
                0xbca44d4be74cded0,
                0xdf31d117fec5401a,
                0x1dccaf3a75871696,
                0x2ab4783141c74734,
                0x80511ddeb8365f7d,
            ],
            live_epochs: 30965,
            offline: [
                0x0d4d887966c9f289,
                0x602f09ab2522d11f,
                0x21b8d1f6ce9bfebc,
                0x01d141efdae0b09f,
                0xb71afc3e20e8d352,
                0x5a4e1954ac9ab7bb,
            ],
            table: [
                [
                    0.00958753531405783,
                    0.0005469138436453815,
                    0.5214150153014838,
                ], // zupt
                [
                    0.003325935197539582,
                    0.0020321349216292687,
                    0.16361143384714047,
                ], // rims_single
                [
                    0.002028876974166785,
                    0.0005469138436453815,
                    0.10719912795629769,
                ], // rims_pair
                [
                    0.0006269669465467551,
                    0.0005469138436453815,
                    0.024670538474637488,
                ], // encoder
                [
                    0.0006995602125695791,
                    0.0005147677264764359,
                    0.027486737598407193,
                ], // fused
            ],
        },
    );
}
