//! `rims-cli filter`: design a Butterworth filter the way `scipy.signal.butter(...,
//! output='sos')` does and print its sections and frequency response.
//!
//! ```text
//! rims-cli filter --type bandstop --order 4 --fs 100 --band 0.8 1.25 [--at HZ...] [--json]
//! ```
//!
//! Text output: one row per section (`b0 b1 b2 a0 a1 a2`, scipy's layout), then magnitude
//! (dB) and phase (degrees) at a few frequencies. `--json` prints
//! `{"sos": [[b0,b1,b2,a0,a1,a2], ...], "response": [{"hz": f, "db": m, "phase_deg": p}, ...]}`
//! (`db` is `null` exactly on a zero of the filter, where it is −∞). Bad values exit with
//! code 2 and one line on stderr.

use crate::exit::{fail, Failure};
use rims_core::filter::{butter_sos, design, FilterKind, ResponsePoint};
use std::f64::consts::PI;

/// Arguments of `rims-cli filter`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Filter type: lowpass, highpass, bandpass or bandstop.
    #[arg(long = "type", value_name = "TYPE")]
    pub kind: String,
    /// Prototype order 1..=8 (bandpass and bandstop have total order 2·ORDER).
    #[arg(long, value_name = "N", allow_negative_numbers = true)]
    pub order: i64,
    /// Sample rate in Hz.
    #[arg(long, value_name = "HZ", allow_negative_numbers = true)]
    pub fs: f64,
    /// Band edge(s) in Hz: one for lowpass/highpass, LOW HIGH for bandpass/bandstop.
    #[arg(long, value_name = "HZ", num_args = 1..=2, required = true, allow_negative_numbers = true)]
    pub band: Vec<f64>,
    /// Frequencies (Hz) at which to print the response [default: a few around the band].
    #[arg(long, value_name = "HZ", num_args = 1.., allow_negative_numbers = true)]
    pub at: Vec<f64>,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

/// Run the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let kind: FilterKind = args
        .kind
        .parse()
        .map_err(|e: rims_core::filter::FilterError| fail(Failure::Usage, e.to_string()))?;
    let order = usize::try_from(args.order).unwrap_or(0);
    if args.order < 0 || order == 0 || order > design::MAX_ORDER {
        return Err(fail(
            Failure::Usage,
            format!(
                "--order must be between 1 and {}, got {}",
                design::MAX_ORDER,
                args.order
            ),
        ));
    }
    design::validate(order, kind, &args.band, args.fs)
        .map_err(|e| fail(Failure::Usage, e.to_string()))?;
    let nyquist = args.fs / 2.0;
    for &f in &args.at {
        if !(f.is_finite() && (0.0..=nyquist).contains(&f)) {
            return Err(fail(
                Failure::Usage,
                format!("--at {f}: frequencies must lie between 0 and the Nyquist frequency {nyquist} Hz"),
            ));
        }
    }
    let sos = butter_sos(order, kind, &args.band, args.fs)
        .map_err(|e| fail(Failure::Usage, e.to_string()))?;
    let at = if args.at.is_empty() {
        default_frequencies(kind, &args.band, args.fs)
    } else {
        args.at.clone()
    };
    let response = sos.response(args.fs, &at);
    if args.json {
        print_json(&sos.sections, &response)
    } else {
        print_text(&args, kind, order, &sos.sections, &response);
        Ok(())
    }
}

/// The edges, the (prewarped) band centre, and points below and above the band.
fn default_frequencies(kind: FilterKind, band: &[f64], fs: f64) -> Vec<f64> {
    let nyquist = fs / 2.0;
    let mut f = vec![0.0];
    f.extend_from_slice(band);
    f.push(band[0] / 2.0);
    f.push(band[band.len() - 1] * 2.0);
    if band.len() == 2 {
        let w = |x: f64| (PI * x / fs).tan();
        f.push(fs / PI * (w(band[0]) * w(band[1])).sqrt().atan());
    }
    if kind != FilterKind::Lowpass || band[0] * 4.0 < nyquist {
        f.push(nyquist * 0.9);
    }
    f.retain(|x| *x <= nyquist);
    f.sort_by(f64::total_cmp);
    f.dedup_by(|a, b| (*a - *b).abs() <= 1e-12 * b.abs().max(1.0));
    f
}

/// `--json` document; field order as documented (`sos` first).
#[derive(serde::Serialize)]
struct JsonOut<'a> {
    sos: &'a [[f64; 6]],
    response: Vec<JsonPoint>,
}

#[derive(serde::Serialize)]
struct JsonPoint {
    hz: f64,
    /// `None` (null) exactly on a zero, where the magnitude is −∞ dB.
    db: Option<f64>,
    phase_deg: f64,
}

fn print_json(sections: &[[f64; 6]], response: &[ResponsePoint]) -> anyhow::Result<()> {
    let doc = JsonOut {
        sos: sections,
        response: response
            .iter()
            .map(|r| JsonPoint {
                hz: r.hz,
                db: r.db.is_finite().then_some(r.db),
                phase_deg: r.phase_deg,
            })
            .collect(),
    };
    let text =
        serde_json::to_string_pretty(&doc).map_err(|e| fail(Failure::Internal, e.to_string()))?;
    println!("{text}");
    Ok(())
}

fn print_text(
    args: &Args,
    kind: FilterKind,
    order: usize,
    sections: &[[f64; 6]],
    response: &[ResponsePoint],
) {
    let total = if kind.edge_count() == 2 {
        2 * order
    } else {
        order
    };
    let band = args
        .band
        .iter()
        .map(|b| format!("{b}"))
        .collect::<Vec<_>>()
        .join(" … ");
    println!(
        "Butterworth {} order {order} (total order {total}), fs {} Hz, edge(s) {band} Hz: {} second-order section(s), scipy layout",
        kind.name(),
        args.fs,
        sections.len()
    );
    println!(
        "{:>3} {:>24} {:>24} {:>24} {:>4} {:>24} {:>24}",
        "#", "b0", "b1", "b2", "a0", "a1", "a2"
    );
    for (i, s) in sections.iter().enumerate() {
        println!(
            "{i:>3} {:>24.16e} {:>24.16e} {:>24.16e} {:>4} {:>24.16e} {:>24.16e}",
            s[0], s[1], s[2], s[3], s[4], s[5]
        );
    }
    println!();
    println!("{:>14} {:>12} {:>12}", "Hz", "dB", "phase_deg");
    for r in response {
        println!("{:>14.6} {:>12.4} {:>12.4}", r.hz, r.db, r.phase_deg);
    }
}
