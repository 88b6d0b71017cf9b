//! The calibration report of `rims-cli calibrate --report CAL.html`: for each IMU, the
//! static intervals on the time axis, the accelerometer fit residual per pose, the turn
//! integrals against their whole-turn references, and the platform regression, as inline
//! SVG figures in one self-contained HTML page (the analysis report's style and plotting).

use super::html::{esc, CSS};
use super::plot::{render_svg, Annotation, Figure, Panel, Series, Style, PALETTE};
use anyhow::Result;
use rims_core::calib::CalibrationReport;
use rims_core::sample::{ImuId, ImuSample};
use std::fmt::Write as _;

/// At most this many points per time-series curve (decimated by taking every k-th sample).
const MAX_POINTS: usize = 2000;

fn series(name: &str, color: usize, style: Style, points: Vec<(f64, f64)>) -> Series {
    Series {
        name: name.into(),
        color: PALETTE[color % PALETTE.len()],
        style,
        points,
    }
}

/// The figures of one IMU.
pub fn figures(imu: ImuId, samples: &[ImuSample], r: &CalibrationReport) -> Vec<Figure> {
    let name = imu.name();
    let mut figs = Vec::new();
    let t0 = samples
        .first()
        .map_or(rims_core::time::TimestampNs(0), |s| s.t);
    let step = samples.len().div_ceil(MAX_POINTS).max(1);
    // 1. Static intervals on the time axis, over the accelerometer and gyro norms.
    let mut acc = Panel::new(
        "Specific force and static intervals",
        "time since the first sample (s)",
        "|raw accel| (m/s²)",
    );
    let mut gyr = Panel::new(
        "Rate and static intervals",
        "time since the first sample (s)",
        "|raw gyro| (rad/s)",
    );
    let pts = |f: &dyn Fn(&ImuSample) -> f64| -> Vec<(f64, f64)> {
        samples
            .iter()
            .step_by(step)
            .map(|s| (s.t.seconds_since(t0), f(s)))
            .collect()
    };
    acc.series.push(series(
        "|a|",
        0,
        Style::Line,
        pts(&|s| s.accel_body_m_s2.norm()),
    ));
    gyr.series.push(series(
        "|ω|",
        1,
        Style::Line,
        pts(&|s| s.gyro_body_rad_s.norm()),
    ));
    for p in [&mut acc, &mut gyr] {
        p.spans = r
            .detection
            .intervals
            .iter()
            .map(|iv| (iv.t_start_s, iv.t_start_s + iv.duration_s))
            .collect();
        p.span_label = "static intervals".into();
    }
    figs.push(Figure {
        id: format!("{name}-static"),
        title: format!("{name}: static intervals"),
        caption: format!(
            "{} static intervals (shaded), detected with window spread thresholds {:.4} m/s² and \
             {:.5} rad/s at {:.1} Hz.",
            r.detection.intervals.len(),
            r.detection.accel_threshold_m_s2,
            r.detection.gyro_threshold_rad_s,
            r.detection.sample_rate_hz
        ),
        panels: vec![acc, gyr],
        stacked: true,
    });
    // 2. Accelerometer fit residual per pose.
    if let Some(a) = &r.accel {
        let mut p = Panel::new(
            "Accelerometer fit residual per static interval",
            "static interval",
            "|calibrated mean| − g (mm/s²)",
        );
        p.series.push(series(
            "residual",
            2,
            Style::LinePoints,
            a.intervals_used
                .iter()
                .zip(&a.residuals_m_s2)
                .map(|(&k, &res)| (k as f64, res * 1e3))
                .collect(),
        ));
        figs.push(Figure {
            id: format!("{name}-accel"),
            title: format!("{name}: accelerometer fit residuals"),
            caption: format!(
                "{:?} fit over {} intervals in {} orientations: RMS residual {:.2e} m/s², reduced \
                 χ² {:.2}.",
                a.method,
                a.intervals_used.len(),
                a.orientations,
                a.rms_residual_m_s2,
                a.reduced_chi2
            ),
            panels: vec![p],
            stacked: false,
        });
    }
    // 3. Turn integrals.
    if !r.rotations.rotations.is_empty() {
        let mut p = Panel::new(
            "Turn integrals about the vertical",
            "turn start (s)",
            "integrated rate along the axis − reference (°)",
        );
        let mut used = Vec::new();
        let mut rejected = Vec::new();
        for t in &r.rotations.rotations {
            let along: f64 = (0..3).map(|i| t.integrated_rad[i] * t.axis[i]).sum();
            let pt = (t.t_start_s, (along - t.reference_angle_rad).to_degrees());
            if t.rejected.is_none() {
                used.push(pt);
                p.annotations.push(Annotation {
                    at: pt,
                    text: format!("{:+.0}°", t.reference_angle_rad.to_degrees()),
                });
            } else {
                rejected.push(pt);
            }
        }
        p.series
            .push(series("used (raw)", 0, Style::LinePoints, used));
        if !rejected.is_empty() {
            p.series.push(series(
                "rejected (not a whole turn about the vertical)",
                3,
                Style::LinePoints,
                rejected,
            ));
        }
        p.annotation_label = "reference angle".into();
        let mut caption = "Integrated bias-corrected raw rate along the turn axis minus the \
                           nearest whole number of turns, before calibration."
            .to_string();
        if !r.rotations.residuals_rad.is_empty() {
            let worst = r
                .rotations
                .residuals_rad
                .iter()
                .fold(0.0f64, |m, v| m.max(v.abs()));
            let _ = write!(
                caption,
                " After calibration the largest turn error is {:.3}°.",
                worst.to_degrees()
            );
        }
        figs.push(Figure {
            id: format!("{name}-turns"),
            title: format!("{name}: turn integrals"),
            caption,
            panels: vec![p],
            stacked: false,
        });
    }
    // 4. Platform regression.
    if let Some(pf) = &r.platform {
        let mut fit = Panel::new(
            "Platform regression (z axis)",
            "platform angle from the step counts (rad)",
            "∫ω_z − bias·T (rad)",
        );
        let mut res = Panel::new(
            "Regression residual per stretch",
            "commanded rate (rad/s)",
            "residual (mrad)",
        );
        let used: Vec<_> = pf.stretches.iter().filter(|s| s.used).collect();
        fit.series.push(series(
            "stretches",
            0,
            Style::LinePoints,
            used.iter()
                .map(|s| {
                    (
                        s.angle_rad,
                        s.integrated_rad[2] - pf.bias_rad_s[2] * s.duration_s,
                    )
                })
                .collect(),
        ));
        let (lo, hi) = used.iter().fold((0.0f64, 0.0f64), |(lo, hi), s| {
            (lo.min(s.angle_rad), hi.max(s.angle_rad))
        });
        fit.series.push(series(
            &format!("fit: z scale {:.6}", pf.z_column[2]),
            1,
            Style::Dashed,
            vec![(lo, pf.z_column[2] * lo), (hi, pf.z_column[2] * hi)],
        ));
        for (i, axis) in ["x", "y", "z"].iter().enumerate() {
            res.series.push(series(
                axis,
                i,
                Style::LinePoints,
                used.iter()
                    .map(|s| (s.rate_rad_s, s.residual_rad[i] * 1e3))
                    .collect(),
            ));
        }
        figs.push(Figure {
            id: format!("{name}-platform"),
            title: format!("{name}: platform regression"),
            caption: format!(
                "{} constant-rate stretches of platform {}; z column [{:+.6}, {:+.6}, {:+.6}] ± \
                 [{:.1e}, {:.1e}, {:.1e}], reduced χ² [{:.2}, {:.2}, {:.2}].",
                used.len(),
                pf.platform + 1,
                pf.z_column[0],
                pf.z_column[1],
                pf.z_column[2],
                pf.z_column_std[0],
                pf.z_column_std[1],
                pf.z_column_std[2],
                pf.reduced_chi2[0],
                pf.reduced_chi2[1],
                pf.reduced_chi2[2]
            ),
            panels: vec![fit, res],
            stacked: false,
        });
    }
    figs
}

/// Render the report for the IMUs calibrated from `recording`.
pub fn render(
    recording: &str,
    imus: &[(ImuId, &[ImuSample], &CalibrationReport)],
) -> Result<String> {
    let mut h = String::with_capacity(1 << 18);
    h.push_str("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\"/>\n");
    h.push_str("<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\"/>\n");
    let _ = writeln!(h, "<title>RIMS calibration — {}</title>", esc(recording));
    let _ = writeln!(h, "<style>{CSS}</style>\n</head>\n<body>");
    let _ = writeln!(
        h,
        "<header>\n<h1>RIMS calibration</h1>\n<p class=\"meta\">Recording: {}</p>\n</header>",
        esc(recording)
    );
    let mut k = 0;
    for (imu, samples, r) in imus {
        let _ = writeln!(
            h,
            "<section id=\"{}\">\n<h2>{}</h2>",
            imu.name(),
            imu.name()
        );
        h.push_str(
            "<table>\n<thead><tr><th class=\"name\">parameter</th><th>value</th><th>1σ</th>\
             <th class=\"name\">unit</th><th class=\"name\">how</th></tr></thead>\n<tbody>\n",
        );
        for p in &r.parameters {
            let _ = writeln!(
                h,
                "<tr><td class=\"name\">{}</td><td>{:+.7e}</td><td>{:.2e}</td>\
                 <td class=\"name\">{}</td><td class=\"name\">{}</td></tr>",
                esc(&p.name),
                p.value,
                p.std,
                esc(p.unit),
                esc(&p.how)
            );
        }
        h.push_str("</tbody>\n</table>\n");
        let notes: Vec<&String> = r
            .warnings
            .iter()
            .chain(r.accel_note.iter())
            .chain(r.platform_note.iter())
            .collect();
        if !notes.is_empty() {
            h.push_str("<ul class=\"warnings\">\n");
            for n in notes {
                let _ = writeln!(h, "<li>{}</li>", esc(n));
            }
            h.push_str("</ul>\n");
        }
        for fig in figures(*imu, samples, r) {
            k += 1;
            let points: usize = fig.panels.iter().map(|p| p.data_points()).sum();
            let _ = writeln!(
                h,
                "<figure id=\"{}\" data-figure=\"{k}\" data-points=\"{points}\">\n<h2>{}</h2>",
                fig.id,
                esc(&fig.title)
            );
            h.push_str(&render_svg(&fig)?);
            let _ = writeln!(
                h,
                "\n<figcaption>{}</figcaption>\n</figure>",
                esc(&fig.caption)
            );
        }
        h.push_str("</section>\n");
    }
    let _ = writeln!(
        h,
        "<footer><p class=\"meta\">Generated by rims-cli {} calibrate.</p></footer>\n</body>\n</html>",
        env!("CARGO_PKG_VERSION")
    );
    Ok(h)
}
