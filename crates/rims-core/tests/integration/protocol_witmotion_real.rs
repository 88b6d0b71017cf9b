//! The WitMotion framer and decoder against real captures in `<repo>/../shared/real-data`
//! (see its SOURCES.md). These tests fail under `CI=true` when the data is missing and are
//! skipped with a note otherwise.

use rims_core::protocol::witmotion::{
    kind, RawFrame, WitFrame, WitmotionDecoder, WitmotionFramer, WitmotionScale,
    STANDARD_GRAVITY_M_S2,
};
use std::collections::BTreeMap;

const DATA_DIR: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../../shared/real-data/witmotion/"
);

fn real_data(name: &str) -> Option<Vec<u8>> {
    let path = format!("{DATA_DIR}{name}");
    match std::fs::read(&path) {
        Ok(d) => Some(d),
        Err(e) => {
            if std::env::var("CI").is_ok_and(|v| v == "true") {
                panic!("real data {path} missing under CI=true: {e}");
            }
            eprintln!("note: skipping, real data {path} not available ({e})");
            None
        }
    }
}

struct Decoded {
    frames: Vec<RawFrame>,
    framer: WitmotionFramer,
}

fn frames_of(bytes: &[u8]) -> Decoded {
    let mut framer = WitmotionFramer::new();
    let mut frames = Vec::new();
    framer.feed(bytes, |f| frames.push(f));
    Decoded { frames, framer }
}

fn type_counts(frames: &[RawFrame]) -> BTreeMap<u8, usize> {
    let mut m = BTreeMap::new();
    for f in frames {
        *m.entry(f.kind()).or_insert(0) += 1;
    }
    m
}

#[test]
fn wt901sd_sd_card_stream_all_frames_valid() {
    let Some(bytes) = real_data("wt901sd_auenkind_example_data.bin") else {
        return;
    };
    let d = frames_of(&bytes);
    let st = d.framer.stats();
    assert_eq!(st.frames, 8068);
    assert_eq!(
        (
            st.checksum_errors,
            st.skipped_bytes,
            st.unknown_types,
            st.resyncs
        ),
        (0, 0, 0, 0)
    );
    let counts = type_counts(&d.frames);
    assert_eq!(
        counts,
        BTreeMap::from([(0x51, 2017), (0x52, 2017), (0x53, 2017), (0x54, 2017)])
    );

    let mut dec = WitmotionDecoder::default();
    let mut samples = Vec::new();
    dec.feed(&bytes, |s| samples.push(s));
    assert_eq!(samples.len(), 2017);
    let ds = dec.stats();
    assert_eq!((ds.unpaired_accel, ds.unpaired_rate), (0, 0));
    let t_min = samples
        .iter()
        .map(|s| s.temperature_c)
        .fold(f64::MAX, f64::min);
    let t_max = samples
        .iter()
        .map(|s| s.temperature_c)
        .fold(f64::MIN, f64::max);
    let w_peak_deg_s = samples
        .iter()
        .flat_map(|s| s.gyro_body_rad_s)
        .map(|w| w.abs().to_degrees())
        .fold(0.0, f64::max);
    println!("wt901sd: T {t_min:.2}..{t_max:.2} °C, gyro peak {w_peak_deg_s:.1} °/s");
    // SOURCES.md: 25.3 to 28.5 °C (rounded); measured 25.24 to 28.54 °C.
    assert!((t_min - 25.24).abs() < 0.005 && (t_max - 28.54).abs() < 0.005);
    assert!((150.0..260.0).contains(&w_peak_deg_s));
    // Angles sweep through ±180°.
    let yaw_span = d
        .frames
        .iter()
        .filter_map(|f| match f.decode(&WitmotionScale::default()) {
            WitFrame::Angle { angle_rad, .. } => Some(angle_rad[2].to_degrees()),
            _ => None,
        })
        .fold((f64::MAX, f64::MIN), |(lo, hi), y| (lo.min(y), hi.max(y)));
    assert!(yaw_span.0 < -170.0 && yaw_span.1 > 170.0, "{yaw_span:?}");
}

#[test]
fn chunking_does_not_change_the_result() {
    let Some(bytes) = real_data("wt901sd_auenkind_example_data.bin") else {
        return;
    };
    let whole = frames_of(&bytes).frames;
    let mut framer = WitmotionFramer::new();
    let mut chunked = Vec::new();
    let mut pos = 0;
    let mut n = 1;
    while pos < bytes.len() {
        let end = (pos + n).min(bytes.len());
        framer.feed(&bytes[pos..end], |f| chunked.push(f));
        pos = end;
        n = n % 37 + 1;
    }
    assert_eq!(whole, chunked);
}

/// Expected values measured on the files (SOURCES.md quotes the first frames: host 40 starts
/// at 44.6 °C and warms to 49.6 °C over the 10 s; its |a| is 1.017 g, host 41's 0.965 g —
/// uncalibrated sensors).
struct Jy901Expect {
    frames: u64,
    samples: usize,
    median_a_g: f64,
    temp_range_c: (f64, f64),
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn check_jy901(name: &str, e: Jy901Expect) {
    let Some(bytes) = real_data(name) else {
        return;
    };
    let d = frames_of(&bytes);
    let st = d.framer.stats();
    assert_eq!(st.frames, e.frames);
    assert_eq!((st.checksum_errors, st.skipped_bytes), (0, 0));
    let counts = type_counts(&d.frames);
    assert_eq!(
        counts.keys().copied().collect::<Vec<_>>(),
        (0x50..=0x57).collect::<Vec<u8>>()
    );

    let mut dec = WitmotionDecoder::default();
    let mut samples = Vec::new();
    dec.feed(&bytes, |s| samples.push(s));
    assert_eq!(samples.len(), e.samples);
    // Every sample carries the time frame sent just before it; they step exactly 10 ms.
    let times: Vec<i64> = samples
        .iter()
        .map(|s| {
            s.device_time
                .and_then(|t| t.unix_ms())
                .expect("device time")
        })
        .collect();
    assert!(times.windows(2).all(|w| w[1] - w[0] == 10), "time steps");
    let a_g = median(
        samples
            .iter()
            .map(|s| {
                let a = s.accel_body_m_s2;
                (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt() / STANDARD_GRAVITY_M_S2
            })
            .collect(),
    );
    let t_min = samples
        .iter()
        .map(|s| s.temperature_c)
        .fold(f64::MAX, f64::min);
    let t_max = samples
        .iter()
        .map(|s| s.temperature_c)
        .fold(f64::MIN, f64::max);
    let w_med = median(
        samples
            .iter()
            .map(|s| {
                s.gyro_body_rad_s
                    .iter()
                    .map(|w| w.abs())
                    .fold(0.0, f64::max)
                    .to_degrees()
            })
            .collect(),
    );
    println!(
        "{name}: median |a| = {a_g:.4} g, T {t_min:.2}..{t_max:.2} °C, median max|w| = {w_med:.3} °/s"
    );
    assert!((a_g - e.median_a_g).abs() < 0.005, "{a_g}");
    assert!((t_min - e.temp_range_c.0).abs() < 0.005 && (t_max - e.temp_range_c.1).abs() < 0.005);
    assert!(w_med < 0.2, "static sensor, {w_med}");
}

#[test]
fn jy901_host_40_static_100hz() {
    check_jy901(
        "jy901_karim_20160101_021525_host_40.bin",
        Jy901Expect {
            frames: 8024,
            samples: 1003,
            median_a_g: 1.0169,
            temp_range_c: (44.61, 49.57),
        },
    );
}

#[test]
fn jy901_host_41_static_100hz() {
    check_jy901(
        "jy901_karim_20160101_021525_host_41.bin",
        Jy901Expect {
            frames: 8096,
            samples: 1012,
            median_a_g: 0.9655,
            temp_range_c: (30.99, 31.48),
        },
    );
}

/// The JY901 text log carries the original logger's own decoding of the time and angle frames
/// ("2015/1/1  00:00:20:220", "roll is: 193.452759 … temperature is: 44.610000"): an
/// independent reference for our decoding.
#[test]
fn jy901_decoding_matches_the_loggers_annotations() {
    let Some(text) = real_data("jy901_karim_udp_log_20160101_021525.txt") else {
        return;
    };
    let text = String::from_utf8_lossy(&text);
    let scale = WitmotionScale::default();
    let (mut n_time, mut n_angle) = (0, 0);
    for line in text.lines() {
        let (hex, note) = line.split_once('\t').unwrap_or((line, ""));
        let bytes: Vec<u8> = hex
            .split_whitespace()
            .filter_map(|t| u8::from_str_radix(t, 16).ok())
            .collect();
        if bytes.len() < 11 || bytes[0] != 0x55 || note.trim().is_empty() {
            continue;
        }
        let mut framer = WitmotionFramer::new();
        let mut got = None;
        framer.feed(&bytes[..11], |f| got = Some(f));
        let frame = got.expect("annotated frames are valid");
        match frame.decode(&scale) {
            WitFrame::Time(t) => {
                let expected = note.split_whitespace().collect::<Vec<_>>().join(" ");
                let ours = format!(
                    "{}/{}/{} {:02}:{:02}:{:02}:{:03}",
                    t.year, t.month, t.day, t.hour, t.minute, t.second, t.millisecond
                );
                assert_eq!(ours, expected, "{line}");
                n_time += 1;
            }
            WitFrame::Angle { angle_rad, version } => {
                let nums: Vec<f64> = note
                    .split_whitespace()
                    .filter_map(|t| t.parse().ok())
                    .collect();
                assert_eq!(nums.len(), 4, "{line}");
                for i in 0..3 {
                    // The logger prints angles wrapped to [0, 360).
                    let ours = angle_rad[i].to_degrees().rem_euclid(360.0);
                    assert!((ours - nums[i]).abs() < 1e-5, "{line}: {ours}");
                }
                // On the JY901 the fourth word of the angle frame is the temperature.
                assert!(
                    ((version as i16) as f64 / 100.0 - nums[3]).abs() < 1e-6,
                    "{line}"
                );
                n_angle += 1;
            }
            other => panic!("unexpected annotated frame {other:?} in {line}"),
        }
    }
    println!("cross-checked {n_time} time and {n_angle} angle frames");
    assert!(n_time > 2000 && n_angle > 2000);
}

#[test]
fn readme_frames_from_wtgahrs2_and_hwt905() {
    for (name, n, kinds) in [
        (
            "wtgahrs2_heyjdp_readme.bin",
            32u64,
            vec![0x51, 0x52, 0x53, 0x54, 0x56, 0x57, 0x58, 0x59, 0x5A],
        ),
        (
            "hwt905ttl_bsli_readme.bin",
            9,
            vec![0x50, 0x51, 0x52, 0x53, 0x54, 0x55, 0x56, 0x59, 0x5A],
        ),
    ] {
        let Some(bytes) = real_data(name) else {
            return;
        };
        let d = frames_of(&bytes);
        let st = d.framer.stats();
        assert_eq!(
            (st.frames, st.checksum_errors, st.skipped_bytes),
            (n, 0, 0),
            "{name}"
        );
        assert_eq!(
            type_counts(&d.frames).keys().copied().collect::<Vec<_>>(),
            kinds
        );
        // Plausibility: the devices were at rest, about 1 g.
        for f in &d.frames {
            if let WitFrame::Accel { accel_m_s2, .. } = f.decode(&WitmotionScale::default()) {
                let g =
                    accel_m_s2.iter().map(|a| a * a).sum::<f64>().sqrt() / STANDARD_GRAVITY_M_S2;
                assert!((0.9..1.15).contains(&g), "{name}: {g}");
            }
        }
    }
}

#[test]
fn corrupted_keti_dump_yields_only_the_valid_frames() {
    let Some(bytes) = real_data("wtgahrs_sehooh5_keti_readme_dump.bin") else {
        return;
    };
    let d = frames_of(&bytes);
    let st = d.framer.stats();
    println!("keti: {st:?}");
    assert_eq!(st.frames, 24);
    assert_eq!(d.frames.len(), 24);
    assert_eq!(st.checksum_errors, 14, "{st:?}");
    assert!(st.resyncs > 0);
    assert!(d
        .frames
        .iter()
        .all(|f| (kind::FIRST..=kind::LAST).contains(&f.kind())));
}

#[test]
fn ble_protocol_file_yields_no_samples() {
    let Some(bytes) = real_data("wt901blecl_ble_coverclock_20240206.bin") else {
        return;
    };
    let mut dec = WitmotionDecoder::default();
    let mut samples = 0;
    dec.feed(&bytes, |_| samples += 1);
    let st = dec.stats();
    println!("ble: {st:?}");
    assert_eq!(samples, 0);
    assert_eq!(st.framer.frames, 0);
    // The 0x55 0x61 / 0x55 0x71 headers are recognised as foreign.
    assert!(st.framer.unknown_types >= 26, "{st:?}");
}
