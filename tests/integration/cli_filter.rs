//! Process-level tests of `rims-cli filter`: the example in text and JSON, and every
//! bad-input case (one clear line on stderr, exit code 2, never a panic).

use crate::common;

use common::{run_cli, text};
use std::process::Output;

fn filter(args: &[&str]) -> Output {
    run_cli(&[&["filter"], args].concat())
}

/// scipy.signal.butter(4, [0.8, 1.25], 'bandstop', fs=100, output='sos')
const SCIPY_BANDSTOP_4: [[f64; 6]; 4] = [
    [
        0.9637304503495051,
        -1.923657243512347,
        0.9637304503495051,
        1.0,
        -1.9673483489940056,
        0.9719875148577964,
    ],
    [
        1.0,
        -1.9960531939347939,
        1.0,
        1.0,
        -1.9731734381521164,
        0.9764450917460726,
    ],
    [
        1.0,
        -1.9960531939347939,
        1.0,
        1.0,
        -1.981126198438189,
        0.9870587519491031,
    ],
    [
        1.0,
        -1.9960531939347939,
        1.0,
        1.0,
        -1.9888273903981237,
        0.9914244974462788,
    ],
];

fn assert_sos(rows: &[Vec<f64>]) {
    assert_eq!(rows.len(), 4);
    for (r, s) in rows.iter().zip(SCIPY_BANDSTOP_4) {
        for (a, b) in r.iter().zip(s) {
            assert!(
                (a - b).abs() <= 1e-12 * b.abs().max(1.0),
                "{a} vs scipy {b}"
            );
        }
    }
}

#[test]
fn text_output_has_scipy_sections_and_a_response_table() {
    let out = filter(&[
        "--type", "bandstop", "--order", "4", "--fs", "100", "--band", "0.8", "1.25",
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let stdout = text(&out.stdout);
    let rows: Vec<Vec<f64>> = stdout
        .lines()
        .filter(|l| {
            l.split_whitespace()
                .next()
                .is_some_and(|w| w.parse::<usize>().is_ok())
                && l.split_whitespace().count() == 7
        })
        .map(|l| {
            l.split_whitespace()
                .skip(1)
                .map(|w| w.parse().unwrap())
                .collect()
        })
        .collect();
    assert_sos(&rows);
    assert!(
        stdout.contains("dB") && stdout.contains("phase_deg"),
        "{stdout}"
    );
    // The 10 Hz default point is in the pass band, the edges are −3 dB.
    assert!(stdout.contains("-3.0103"), "{stdout}");
}

#[test]
fn json_output_with_chosen_frequencies() {
    let out = filter(&[
        "--type", "bandstop", "--order", "4", "--fs", "100", "--band", "0.8", "1.25", "--at",
        "0.8", "10", "--json",
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let doc: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    let rows: Vec<Vec<f64>> = doc["sos"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            r.as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect()
        })
        .collect();
    assert_sos(&rows);
    let resp = doc["response"].as_array().unwrap();
    assert_eq!(resp.len(), 2);
    assert_eq!(resp[0]["hz"].as_f64(), Some(0.8));
    assert!((resp[0]["db"].as_f64().unwrap() + 3.0103).abs() < 1e-3);
    assert!(resp[1]["db"].as_f64().unwrap().abs() < 1e-3);
    assert!(resp[1]["phase_deg"].as_f64().is_some());
}

#[test]
fn every_bad_input_gets_one_line_and_exit_code_2() {
    let cases: &[(&[&str], &str)] = &[
        (
            &[
                "--type", "lowpass", "--order", "4", "--fs", "100", "--band", "50",
            ],
            "Nyquist",
        ),
        (
            &[
                "--type", "lowpass", "--order", "4", "--fs", "100", "--band", "60",
            ],
            "Nyquist",
        ),
        (
            &[
                "--type", "bandstop", "--order", "4", "--fs", "100", "--band", "1", "50",
            ],
            "Nyquist",
        ),
        (
            &[
                "--type", "bandstop", "--order", "4", "--fs", "100", "--band", "2", "1",
            ],
            "below",
        ),
        (
            &[
                "--type", "bandpass", "--order", "4", "--fs", "100", "--band", "1", "1",
            ],
            "below",
        ),
        (
            &[
                "--type", "bandstop", "--order", "0", "--fs", "100", "--band", "1", "2",
            ],
            "order",
        ),
        (
            &[
                "--type", "bandstop", "--order", "9", "--fs", "100", "--band", "1", "2",
            ],
            "order",
        ),
        (
            &[
                "--type", "bandstop", "--order", "-2", "--fs", "100", "--band", "1", "2",
            ],
            "order",
        ),
        (
            &[
                "--type", "bandstop", "--order", "4", "--fs", "0", "--band", "1", "2",
            ],
            "sample rate",
        ),
        (
            &[
                "--type", "bandstop", "--order", "4", "--fs", "-100", "--band", "1", "2",
            ],
            "sample rate",
        ),
        (
            &[
                "--type", "bandstop", "--order", "4", "--fs", "nan", "--band", "1", "2",
            ],
            "sample rate",
        ),
        (
            &[
                "--type", "lowpass", "--order", "4", "--fs", "100", "--band", "1", "2",
            ],
            "1 band edge",
        ),
        (
            &[
                "--type", "highpass", "--order", "4", "--fs", "100", "--band", "1", "2",
            ],
            "1 band edge",
        ),
        (
            &[
                "--type", "bandstop", "--order", "4", "--fs", "100", "--band", "1",
            ],
            "2 band edge",
        ),
        (
            &[
                "--type", "lowpass", "--order", "4", "--fs", "100", "--band", "0",
            ],
            "between 0",
        ),
        (
            &[
                "--type", "lowpass", "--order", "4", "--fs", "100", "--band", "-1",
            ],
            "between 0",
        ),
        (
            &[
                "--type", "comb", "--order", "4", "--fs", "100", "--band", "1",
            ],
            "unknown filter type",
        ),
        (
            &[
                "--type", "lowpass", "--order", "4", "--fs", "100", "--band", "1", "--at", "51",
            ],
            "--at",
        ),
        (
            &[
                "--type", "lowpass", "--order", "4", "--fs", "100", "--band", "1", "--at", "-1",
            ],
            "--at",
        ),
    ];
    for (args, needle) in cases {
        let out = filter(args);
        let stderr = text(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(
            out.stdout.is_empty(),
            "{args:?}: printed {}",
            text(&out.stdout)
        );
        let lines: Vec<&str> = stderr.lines().collect();
        assert_eq!(lines.len(), 1, "{args:?}: {stderr}");
        assert!(
            lines[0].starts_with("rims-cli: error: ") && lines[0].contains(needle),
            "{args:?}: {stderr}"
        );
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
    }
}
