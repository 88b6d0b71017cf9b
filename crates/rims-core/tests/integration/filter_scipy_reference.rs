//! Design and frequency response against scipy, read from the committed reference set
//! `tests/data/filter/butter_reference.json` (regenerate with `scripts/gen_filter_reference.py`).

use rims_core::filter::{butter_sos, FilterKind};
use serde_json::Value;

fn reference() -> Value {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/filter/butter_reference.json"
    );
    let text = std::fs::read_to_string(path).expect("reference set is committed");
    serde_json::from_str(&text).expect("reference set is JSON")
}

fn f(v: &Value) -> f64 {
    v.as_f64().expect("number")
}

fn case_name(c: &Value) -> String {
    format!(
        "{} order {} fs {} edges {:?}",
        c["btype"], c["order"], c["fs"], c["edges"]
    )
}

fn design(c: &Value) -> rims_core::filter::Sos {
    let kind: FilterKind = c["btype"].as_str().unwrap().parse().unwrap();
    let order = c["order"].as_u64().unwrap() as usize;
    let edges: Vec<f64> = c["edges"].as_array().unwrap().iter().map(f).collect();
    butter_sos(order, kind, &edges, f(&c["fs"])).unwrap()
}

#[test]
fn coefficients_agree_with_scipy_to_1e_12() {
    let doc = reference();
    let cases = doc["cases"].as_array().unwrap();
    assert!(cases.len() >= 100, "reference set too small");
    let mut kinds = std::collections::HashSet::new();
    let mut worst: f64 = 0.0;
    for c in cases {
        kinds.insert(c["btype"].as_str().unwrap().to_string());
        let ours = design(c);
        let theirs: Vec<Vec<f64>> = c["sos"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r.as_array().unwrap().iter().map(f).collect())
            .collect();
        assert_eq!(ours.sections.len(), theirs.len(), "{}", case_name(c));
        for (si, (a, b)) in ours.sections.iter().zip(&theirs).enumerate() {
            // Relative to the largest coefficient of the same polynomial (b or a), so that
            // coefficients which are zero in exact arithmetic compare sensibly.
            for half in [0..3, 3..6] {
                let scale = b[half.clone()]
                    .iter()
                    .fold(0.0_f64, |m, x| m.max(x.abs()))
                    .max(f64::MIN_POSITIVE);
                for j in half {
                    let err = (a[j] - b[j]).abs() / scale;
                    worst = worst.max(err);
                    assert!(
                        err <= 1e-12,
                        "{} section {si} coefficient {j}: ours {} scipy {} (rel {err:e})",
                        case_name(c),
                        a[j],
                        b[j]
                    );
                }
            }
        }
    }
    assert_eq!(kinds.len(), 4);
    println!("worst relative coefficient difference {worst:e}");
}

#[test]
fn response_agrees_with_scipy_sosfreqz() {
    let doc = reference();
    let mut worst_rel: f64 = 0.0;
    for c in doc["cases"].as_array().unwrap() {
        let fs = f(&c["fs"]);
        let sos = design(c);
        for r in c["response"].as_array().unwrap() {
            let hz = f(&r["hz"]);
            let (re, im) = (f(&r["re"]), f(&r["im"]));
            let mag = re.hypot(im);
            let ours = sos.response_at(fs, hz);
            let rel = ((ours.h.re - re).hypot(ours.h.im - im)) / mag;
            // Forward error bound of evaluating each polynomial: a last-bit change of
            // e^{-jω} or of a coefficient moves the result by eps·Σ|c|/|P(e^{-jω})|. Near
            // z = 1 (edges of 0.05 Hz at 2 kHz) that condition number reaches 1e8, so the
            // comparison allows 64 eps times it, and 1e-12 everywhere else.
            let kappa = condition(&sos, fs, hz);
            let tol = 1e-12 + 64.0 * f64::EPSILON * kappa;
            worst_rel = worst_rel.max(rel / tol * 1e-12);
            assert!(
                rel <= tol,
                "{} at {hz} Hz: ours {} scipy {re}{im:+}i (rel {rel:e})",
                case_name(c),
                ours.h
            );
            assert!(
                (ours.db - f(&r["db"])).abs() <= 8.7 * tol,
                "{} at {hz} Hz: {} dB vs {} dB",
                case_name(c),
                ours.db,
                r["db"]
            );
            let mut dphase = (ours.phase_deg - f(&r["phase_deg"])).rem_euclid(360.0);
            if dphase > 180.0 {
                dphase -= 360.0;
            }
            assert!(
                dphase.abs() <= 57.3 * tol,
                "{} at {hz} Hz: phase {} vs {}",
                case_name(c),
                ours.phase_deg,
                r["phase_deg"]
            );
        }
    }
    println!("worst response difference, scaled to a 1e-12 budget: {worst_rel:e}");
}

/// Σ over sections and polynomials of Σ|c| / |P(e^{-jω})|.
fn condition(sos: &rims_core::filter::Sos, fs: f64, hz: f64) -> f64 {
    let w = 2.0 * std::f64::consts::PI * hz / fs;
    let (c, s) = (w.cos(), -w.sin());
    let mut kappa = 0.0;
    for sec in &sos.sections {
        for p in [&sec[0..3], &sec[3..6]] {
            // P = p0 + p1 z + p2 z², z = c + is
            let re = p[0] + p[1] * c + p[2] * (c * c - s * s);
            let im = p[1] * s + p[2] * 2.0 * c * s;
            let sum: f64 = p.iter().map(|x| x.abs()).sum();
            kappa += sum / re.hypot(im);
        }
    }
    kappa
}
