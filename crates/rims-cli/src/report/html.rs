//! The self-contained HTML report: summary tables, warnings and six figures as inline SVG
//! drawn with plotters (no scripts, no network, no external files). The document is also
//! well-formed XML, so it can be checked with any XML parser. See `docs/report.md`.

use super::plot::{method_color, render_svg, Annotation, Figure, Panel, Series, Style, PALETTE};
use super::series::thin;
use super::{Analysis, MethodResult};
use anyhow::Result;
use std::fmt::Write as _;

/// Points per curve in a figure (more would only make the file larger).
const MAX_POINTS: usize = 2500;

/// The figures of the report, in order (ids `fig-1` … `fig-6`).
pub fn figures(a: &Analysis) -> Vec<(Figure, Option<String>)> {
    vec![
        fig_trajectories(a),
        fig_control_point_errors(a),
        fig_heading_and_rates(a),
        fig_psd(a),
        fig_zupt(a),
        fig_rotation(a),
    ]
}

fn missing(a: &Analysis, fig: u8) -> Option<String> {
    let reasons: Vec<&str> = a
        .diagnostics
        .missing
        .iter()
        .filter(|(f, _)| *f == fig)
        .map(|(_, r)| r.as_str())
        .collect();
    (!reasons.is_empty()).then(|| reasons.join("; "))
}

fn line(
    name: &str,
    color: plotters::style::RGBColor,
    style: Style,
    pts: Vec<(f64, f64)>,
) -> Series {
    Series {
        name: name.into(),
        color,
        style,
        points: thin(&pts, MAX_POINTS),
    }
}

fn fig_trajectories(a: &Analysis) -> (Figure, Option<String>) {
    let mut p = Panel::new("Trajectories", "east x (m)", "north y (m)");
    p.equal_aspect = true;
    p.legend_room_x = 0.3;
    p.legend_room_y = 0.0;
    for m in &a.methods {
        let pts = m.trajectory.iter().map(|q| (q.x_m, q.y_m)).collect();
        p.series
            .push(line(&m.name, method_color(&m.name), Style::Line, pts));
    }
    p.annotation_label = "surveyed control points".into();
    p.annotations = a
        .control_points
        .iter()
        .map(|c| Annotation {
            at: (c.x, c.y),
            text: format!("CP{}", c.id),
        })
        .collect();
    let note = if a.methods.is_empty() {
        Some("no method produced a trajectory".to_string())
    } else {
        None
    };
    (
        Figure {
            id: "fig-1".into(),
            title: "Figure 1. Trajectories of all methods and the surveyed control points".into(),
            caption: "Estimated planar trajectory of each method in the local level frame \
                      (x east, y north), equal scale on both axes; circles mark the surveyed \
                      control points (paper Fig. 7)."
                .into(),
            panels: vec![p],
            stacked: false,
        },
        note,
    )
}

fn fig_control_point_errors(a: &Analysis) -> (Figure, Option<String>) {
    let mut err = Panel::new(
        "Position error at control points",
        "travelled distance d_TT (m)",
        "position error Δp (m)",
    );
    let mut rel = Panel::new(
        "Relative position difference δ = Δp / d_TT",
        "travelled distance d_TT (m)",
        "δ (m/m)",
    );
    for m in &a.methods {
        let c = method_color(&m.name);
        let e: Vec<(f64, f64)> = m
            .control_points
            .iter()
            .map(|p| (p.travelled_m, p.error_m))
            .collect();
        let d: Vec<(f64, f64)> = m
            .control_points
            .iter()
            .filter_map(|p| p.relative_position_difference.map(|d| (p.travelled_m, d)))
            .collect();
        if !e.is_empty() {
            err.series.push(line(&m.name, c, Style::LinePoints, e));
        }
        if !d.is_empty() {
            rel.series.push(line(&m.name, c, Style::LinePoints, d));
        }
    }
    let note = if err.series.is_empty() {
        Some(if a.control_points.is_empty() {
            "no surveyed control points: pass --control-points or add [course] to the setup"
                .to_string()
        } else {
            "no control-point marks in the recording".to_string()
        })
    } else {
        None
    };
    (
        Figure {
            id: "fig-2".into(),
            title: "Figure 2. Errors at the control points against travelled distance".into(),
            caption: "Left: position error Δp at each control-point mark; right: the relative \
                      position difference δ (paper eq. 6), per method."
                .into(),
            panels: vec![err, rel],
            stacked: false,
        },
        note,
    )
}

fn heading_series(m: &MethodResult) -> Vec<Series> {
    let c = method_color(&m.name);
    m.heading_errors
        .parts
        .iter()
        .enumerate()
        .map(|(i, part)| Series {
            name: if i == 0 {
                m.name.clone()
            } else {
                String::new()
            },
            color: c,
            style: Style::LinePoints,
            points: thin(part, MAX_POINTS),
        })
        .collect()
}

/// Least-squares line `y = a + b·x` through the points (at least two distinct x).
fn least_squares(pts: &[(f64, f64)]) -> Option<(f64, f64)> {
    let n = pts.len() as f64;
    if pts.len() < 2 {
        return None;
    }
    let (mx, my) = pts
        .iter()
        .fold((0.0, 0.0), |(x, y), p| (x + p.0 / n, y + p.1 / n));
    let sxx: f64 = pts.iter().map(|p| (p.0 - mx).powi(2)).sum();
    if sxx <= 0.0 {
        return None;
    }
    let sxy: f64 = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    let b = sxy / sxx;
    Some((my - b * mx, b))
}

fn fig_heading_and_rates(a: &Analysis) -> (Figure, Option<String>) {
    let mut head = Panel::new(
        "(a) Heading error on the straight parts: single vs pair",
        "time since the start of motion (s)",
        "heading error (°)",
    );
    for name in ["rims_single", "rims_pair"] {
        if let Some(m) = a.method(name) {
            head.series.extend(heading_series(m));
            let pts: Vec<(f64, f64)> = m.heading_errors.parts.iter().flatten().copied().collect();
            if let Some((a0, b)) = least_squares(&pts) {
                let (t0, t1) = pts
                    .iter()
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
                        (lo.min(p.0), hi.max(p.0))
                    });
                head.series.push(Series {
                    name: format!("{name}: drift {b:+.5} °/s"),
                    color: method_color(name),
                    style: Style::Dashed,
                    points: vec![(t0, a0 + b * t0), (t1, a0 + b * t1)],
                });
            }
        }
    }
    let mut measured = Panel::new(
        "(b) Measured z rates of both IMUs",
        "time since start (s)",
        "angular rate (°/s)",
    );
    let mut split = Panel::new(
        "(c) Separation into rotation and motion (eqs. 4, 5)",
        "time since start (s)",
        "angular rate (°/s)",
    );
    if let Some(r) = &a.diagnostics.rates {
        for (k, (name, values)) in r.curves.iter().enumerate() {
            let pts: Vec<(f64, f64)> = r.t_s.iter().copied().zip(values.iter().copied()).collect();
            let target = if k < 2 { &mut measured } else { &mut split };
            let color = PALETTE[k % PALETTE.len()];
            target.series.push(line(name, color, Style::Line, pts));
        }
    }
    let mut notes = Vec::new();
    if head.series.is_empty() {
        notes.push(
            "no heading errors: they need rims_single or rims_pair and surveyed straight parts"
                .to_string(),
        );
    }
    if let Some(m) = missing(a, 3) {
        notes.push(m);
    }
    (
        Figure {
            id: "fig-3".into(),
            title: "Figure 3. Heading error and the counter-rotating gyro pair".into(),
            caption: "(a) mean estimated minus surveyed heading on each straight part for one \
                      rotating IMU and for the pair, with the least-squares line whose slope is \
                      the heading drift; (b) calibrated z rates of IMU1 (+ω_r) and \
                      IMU2 (−ω_r); (c) ω_rot = (ω1 − ω2)/2 and ω_motion = ω1 − ω_rot \
                      (paper Fig. 6). Rates are averaged over plotting intervals."
                .into(),
            panels: vec![head, measured, split],
            stacked: true,
        },
        (!notes.is_empty()).then(|| notes.join("; ")),
    )
}

fn fig_psd(a: &Analysis) -> (Figure, Option<String>) {
    let mut resp = Panel::new(
        "Filter frequency response at the median rotation rate",
        "frequency (Hz)",
        "gain (dB)",
    );
    resp.x_log = true;
    let mut psd = Panel::new(
        "Power spectral density",
        "frequency (Hz)",
        "PSD ((m/s²)²/Hz)",
    );
    psd.x_log = true;
    psd.y_log = true;
    if let Some(d) = &a.diagnostics.psd {
        let r: Vec<(f64, f64)> = d
            .response_freq_hz
            .iter()
            .copied()
            .zip(d.response_db.iter().copied())
            .filter(|p| p.0 > 0.0)
            .collect();
        resp.series
            .push(line("filter response", PALETTE[0], Style::Line, r));
        let b: Vec<(f64, f64)> = d
            .freq_hz
            .iter()
            .copied()
            .zip(d.before.iter().copied())
            .filter(|p| p.0 > 0.0 && p.1 > 0.0)
            .collect();
        let f: Vec<(f64, f64)> = d
            .freq_hz
            .iter()
            .copied()
            .zip(d.after.iter().copied())
            .filter(|p| p.0 > 0.0 && p.1 > 0.0)
            .collect();
        let (lo, hi) = b
            .iter()
            .chain(&f)
            .fold((f64::INFINITY, 0.0f64), |(lo, hi), p| {
                (lo.min(p.1), hi.max(p.1))
            });
        psd.series
            .push(line("before the filter", PALETTE[1], Style::Line, b));
        psd.series
            .push(line("after the filter", PALETTE[0], Style::Line, f));
        let fr = d.f_rot_median_hz;
        if fr > 0.0 && lo.is_finite() {
            psd.series.push(Series {
                name: format!("f_rot = {fr:.3} Hz"),
                color: PALETTE[5],
                style: Style::Dashed,
                points: vec![(fr, lo), (fr, hi)],
            });
            let (glo, ghi) = resp
                .series
                .first()
                .map(|s| {
                    s.points
                        .iter()
                        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
                            (a.min(p.1), b.max(p.1))
                        })
                })
                .unwrap_or((-60.0, 0.0));
            if glo.is_finite() {
                resp.series.push(Series {
                    name: format!("f_rot = {fr:.3} Hz"),
                    color: PALETTE[5],
                    style: Style::Dashed,
                    points: vec![(fr, glo), (fr, ghi)],
                });
            }
        }
        psd.title = format!("PSD of {}", d.signal);
    }
    (
        Figure {
            id: "fig-4".into(),
            title: "Figure 4. Removal of the rotation component by the retuned filter".into(),
            caption: "Left: magnitude response of the rotation filter tuned to the median \
                      rotation frequency; right: Welch PSD of the trolley-frame acceleration \
                      before and after the filter (paper Fig. 5)."
                .into(),
            panels: vec![resp, psd],
            stacked: false,
        },
        missing(a, 4),
    )
}

fn fig_zupt(a: &Analysis) -> (Figure, Option<String>) {
    let mut p = Panel::new(
        "(a) Along-track velocity of the ZUPT method",
        "time since start (s)",
        "velocity (m/s)",
    );
    let mut err = Panel::new(
        "(b) Velocity error removed by the ZUPT correction",
        "time since start (s)",
        "velocity error (m/s)",
    );
    if let Some(z) = &a.diagnostics.zupt {
        for (k, (name, values)) in z.velocity.curves.iter().enumerate() {
            let pts: Vec<(f64, f64)> = z
                .velocity
                .t_s
                .iter()
                .copied()
                .zip(values.iter().copied())
                .collect();
            match k {
                0 => p.series.push(line(name, PALETTE[0], Style::Line, pts)),
                1 => p
                    .series
                    .push(line(name, method_color("zupt"), Style::Line, pts)),
                _ => err.series.push(line(name, PALETTE[3], Style::Line, pts)),
            }
        }
        for panel in [&mut p, &mut err] {
            panel.spans = z.stops.clone();
            panel.span_label = "detected stops (zero-velocity updates)".into();
        }
    }
    (
        Figure {
            id: "fig-5".into(),
            title: "Figure 5. Velocity with the ZUPT corrections".into(),
            caption: "(a) Along-track velocity integrated from the acceleration before and \
                      after the ZUPT correction; (b) the velocity error it removed, modelled as \
                      linear between two stops (shaded) (paper Fig. 3)."
                .into(),
            panels: vec![p, err],
            stacked: true,
        },
        missing(a, 5),
    )
}

fn fig_rotation(a: &Analysis) -> (Figure, Option<String>) {
    let mut p = Panel::new(
        "Rotation frequency and the filter's tuning",
        "time since start (s)",
        "rotation frequency f_rot (Hz)",
    );
    let mut k = 0;
    let styles = [Style::Line, Style::Dashed, Style::Line, Style::Dashed];
    let colors = [PALETTE[1], PALETTE[0], PALETTE[5], PALETTE[2]];
    for r in [&a.diagnostics.rotation, &a.diagnostics.platform_rates]
        .into_iter()
        .flatten()
    {
        for (name, values) in &r.curves {
            let pts: Vec<(f64, f64)> = r.t_s.iter().copied().zip(values.iter().copied()).collect();
            p.series.push(line(name, colors[k % 4], styles[k % 4], pts));
            k += 1;
        }
    }
    (
        Figure {
            id: "fig-6".into(),
            title: "Figure 6. Rotation rate over time and the filter's tracking of it".into(),
            caption: "Rotation frequency measured by the gyro pair, as commanded to the \
                      steppers, and the frequency the filter was tuned to at each instant."
                .into(),
            panels: vec![p],
            stacked: false,
        },
        missing(a, 6),
    )
}

/// Escape text for HTML/XML.
pub fn esc(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for ch in s.chars() {
        match ch {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

fn num(v: Option<f64>, digits: usize) -> String {
    match v {
        Some(x) if x.is_finite() => super::table::fixed(x, digits),
        _ => "—".into(),
    }
}

/// The reports' style sheet (also used by the calibration report).
pub(crate) const CSS: &str = r#"
:root { color-scheme: light; }
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; color: #111;
  background: #fff; margin: 0 auto; padding: 1.5rem 2rem; max-width: 1180px; line-height: 1.45; }
h1 { font-size: 1.7rem; margin: 0 0 .3rem; }
h2 { font-size: 1.25rem; margin: 2rem 0 .6rem; border-bottom: 1px solid #ccc; padding-bottom: .2rem; }
p.meta { color: #444; margin: .2rem 0; }
table { border-collapse: collapse; margin: .5rem 0 1rem; font-variant-numeric: tabular-nums; }
th, td { border: 1px solid #bbb; padding: .3rem .6rem; text-align: right; }
th { background: #f0f0f0; }
td.name, th.name { text-align: left; }
span.swatch { display: inline-block; width: .9em; height: .9em; margin-right: .4em;
  vertical-align: -.1em; border-radius: 2px; }
ul.warnings li { color: #7a4b00; }
figure { margin: 1.5rem 0; padding: 0; }
figure svg { width: 100%; height: auto; display: block; border: 1px solid #ddd; }
figcaption { color: #333; font-size: .95rem; margin-top: .4rem; }
p.missing { color: #7a4b00; font-style: italic; }
@media print {
  body { max-width: none; padding: 0; font-size: 10pt; }
  h2 { break-after: avoid; }
  figure, table { break-inside: avoid; page-break-inside: avoid; }
  figure svg { border: none; }
}
"#;

/// Render the whole report.
pub fn render(a: &Analysis) -> Result<String> {
    let mut h = String::with_capacity(1 << 20);
    let files = a.recording.files.join(", ");
    h.push_str("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\"/>\n");
    h.push_str("<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\"/>\n");
    let _ = writeln!(h, "<title>RIMS analysis — {}</title>", esc(&files));
    let _ = writeln!(h, "<style>{CSS}</style>\n</head>\n<body>");
    h.push_str("<header>\n<h1>RIMS analysis</h1>\n");
    let r = &a.recording;
    let _ = writeln!(h, "<p class=\"meta\">Recording: {}</p>", esc(&files));
    let _ = writeln!(
        h,
        "<p class=\"meta\">Duration {:.1} s · IMU1 {} / IMU2 {} samples ({:.1} Hz) · encoder {} · \
         platforms {} · control-point marks {} · processing: {} · setup: {} · control points: {}</p>",
        r.duration_s(),
        r.imu_messages[0],
        r.imu_messages[1],
        r.imu_rate_hz,
        r.encoder_messages,
        r.platform_messages,
        r.control_point_marks,
        esc(&r.processing),
        esc(&r.setup_source),
        esc(&r.control_points_source)
    );
    h.push_str("</header>\n");

    h.push_str("<section id=\"summary\">\n<h2>Comparison of the methods</h2>\n<table>\n");
    h.push_str(
        "<thead><tr><th class=\"name\">method</th><th>mean δ (m/m)</th><th>mean δ (mm/m)</th>\
         <th>max Δp (m)</th><th>heading drift (°/s)</th><th>max |distance error| (m)</th></tr></thead>\n<tbody>\n",
    );
    for m in &a.methods {
        let c = method_color(&m.name);
        let max_dist = m
            .control_points
            .iter()
            .filter_map(|p| p.distance_error_m.map(f64::abs))
            .fold(None, |acc: Option<f64>, v| {
                Some(acc.map_or(v, |a| a.max(v)))
            });
        let _ = writeln!(
            h,
            "<tr><td class=\"name\"><span class=\"swatch\" style=\"background:rgb({},{},{})\"></span>{}</td>\
             <td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
            c.0,
            c.1,
            c.2,
            esc(&m.name),
            num(m.mean_relative_position_difference, 4),
            num(m.mean_relative_position_difference.map(|d| d * 1000.0), 1),
            num(m.max_position_error_m, 3),
            num(m.heading_drift_deg_per_s, 5),
            num(max_dist, 3)
        );
    }
    for s in &a.skipped {
        let _ = writeln!(
            h,
            "<tr><td class=\"name\">{}</td><td colspan=\"5\" class=\"name\">skipped: {}</td></tr>",
            esc(&s.name),
            esc(&s.reason)
        );
    }
    h.push_str("</tbody>\n</table>\n</section>\n");

    let with_cps: Vec<&MethodResult> = a
        .methods
        .iter()
        .filter(|m| !m.control_points.is_empty())
        .collect();
    if let Some(first) = with_cps.first() {
        h.push_str(
            "<section id=\"control-points\">\n<h2>Errors at each control point</h2>\n\
             <p class=\"meta\">Per method: position error Δp (m), relative position difference \
             δ (mm/m) and the distance error from the previous control point Δd (m).</p>\n<table>\n",
        );
        h.push_str("<thead><tr><th rowspan=\"2\">CP</th><th rowspan=\"2\">d_TT (m)</th>");
        for m in &with_cps {
            let _ = write!(h, "<th colspan=\"3\">{}</th>", esc(&m.name));
        }
        h.push_str("</tr>\n<tr>");
        for _ in &with_cps {
            h.push_str("<th>Δp</th><th>δ</th><th>Δd</th>");
        }
        h.push_str("</tr></thead>\n<tbody>\n");
        for (i, p) in first.control_points.iter().enumerate() {
            let _ = write!(h, "<tr><td>{}</td><td>{:.2}</td>", p.id, p.travelled_m);
            for m in &with_cps {
                match m.control_points.get(i) {
                    Some(q) => {
                        let _ = write!(
                            h,
                            "<td>{:.3}</td><td>{}</td><td>{}</td>",
                            q.error_m,
                            num(q.relative_position_difference.map(|d| d * 1e3), 1),
                            num(q.distance_error_m, 3)
                        );
                    }
                    None => h.push_str("<td>—</td><td>—</td><td>—</td>"),
                }
            }
            h.push_str("</tr>\n");
        }
        h.push_str("</tbody>\n</table>\n</section>\n");
    }

    let notes: Vec<String> = a
        .methods
        .iter()
        .flat_map(|m| m.notes.iter().map(move |n| format!("{}: {n}", m.name)))
        .collect();
    if !a.warnings.is_empty() || !notes.is_empty() {
        h.push_str("<section id=\"warnings\">\n<h2>Warnings</h2>\n<ul class=\"warnings\">\n");
        for w in a.warnings.iter().chain(&notes) {
            let _ = writeln!(h, "<li>{}</li>", esc(w));
        }
        h.push_str("</ul>\n</section>\n");
    }

    h.push_str("<section id=\"figures\">\n");
    for (k, (fig, note)) in figures(a).iter().enumerate() {
        let points: usize = fig.panels.iter().map(|p| p.data_points()).sum();
        let _ = writeln!(
            h,
            "<figure id=\"{}\" data-figure=\"{}\" data-points=\"{}\">\n<h2>{}</h2>",
            fig.id,
            k + 1,
            points,
            esc(&fig.title)
        );
        if let Some(n) = note {
            let _ = writeln!(h, "<p class=\"missing\">{}</p>", esc(n));
        }
        h.push_str(&render_svg(fig)?);
        let _ = writeln!(
            h,
            "\n<figcaption>{}</figcaption>\n</figure>",
            esc(&fig.caption)
        );
    }
    h.push_str("</section>\n");
    let _ = writeln!(
        h,
        "<footer><p class=\"meta\">Generated by rims-cli {} analyze.</p></footer>\n</body>\n</html>",
        env!("CARGO_PKG_VERSION")
    );
    Ok(h)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::report::{
        ControlPointResult, Diagnostics, HeadingErrors, PsdData, RecordingSummary, TimeSeries,
        TrajectoryPoint, ZuptData,
    };
    use rims_core::setup::ControlPoint;

    /// A small but complete analysis for rendering tests.
    pub(crate) fn sample_analysis() -> Analysis {
        let cps = vec![
            ControlPoint {
                id: 1,
                x: 0.0,
                y: 0.0,
            },
            ControlPoint {
                id: 2,
                x: 10.0,
                y: 0.0,
            },
            ControlPoint {
                id: 3,
                x: 10.0,
                y: 5.0,
            },
        ];
        let mut methods = Vec::new();
        for (k, name) in ["zupt", "rims_pair", "fused"].iter().enumerate() {
            let s = 0.01 * (k as f64 + 1.0);
            let trajectory = (0..=200)
                .map(|i| {
                    let u = i as f64 / 100.0;
                    let (x, y) = if u <= 1.0 {
                        (10.0 * u, s * u)
                    } else {
                        (10.0 + s * (u - 1.0), 5.0 * (u - 1.0))
                    };
                    TrajectoryPoint {
                        t_ns: 1_000_000_000 + i * 100_000_000,
                        x_m: x,
                        y_m: y,
                        heading_rad: if u <= 1.0 { 0.0 } else { 1.57 },
                    }
                })
                .collect();
            let control_points = (0..3)
                .map(|i| ControlPointResult {
                    id: i + 1,
                    t_ns: 1_000_000_000 + i as u64 * 10_000_000_000,
                    estimated_x_m: 0.0,
                    estimated_y_m: 0.0,
                    error_m: s * i as f64,
                    travelled_m: [0.0, 10.0, 15.0][i as usize],
                    relative_position_difference: (i > 0)
                        .then(|| s * i as f64 / [1.0, 10.0, 15.0][i as usize]),
                    distance_error_m: (i > 0).then_some(s),
                })
                .collect();
            methods.push(MethodResult {
                name: name.to_string(),
                trajectory,
                control_points,
                mean_relative_position_difference: Some(s / 10.0),
                heading_drift_deg_per_s: Some(s / 100.0),
                max_position_error_m: Some(2.0 * s),
                heading_errors: HeadingErrors {
                    parts: vec![vec![(2.0, 0.01 * s), (12.0, 0.02 * s)]],
                },
                notes: vec![],
            });
        }
        let t: Vec<f64> = (0..500).map(|i| i as f64 * 0.04).collect();
        let curve = |f: &dyn Fn(f64) -> f64| t.iter().map(|&x| f(x)).collect::<Vec<f64>>();
        let freq: Vec<f64> = (0..200).map(|i| i as f64 * 0.25).collect();
        Analysis {
            recording: RecordingSummary {
                files: vec!["run.mcap".into()],
                start_ns: 1_000_000_000,
                end_ns: 21_000_000_000,
                imu_messages: [20_000, 20_000],
                imu_rate_hz: 1000.0,
                processing: "zero-phase+smoother".into(),
                setup_source: "recording".into(),
                control_points_source: "setup".into(),
                ..Default::default()
            },
            control_points: cps,
            methods,
            skipped: vec![crate::report::SkippedMethod {
                name: "encoder".into(),
                reason: "no encoder messages in the recording".into(),
            }],
            diagnostics: Diagnostics {
                rates: Some(TimeSeries {
                    t_s: t.clone(),
                    curves: vec![
                        ("w1".into(), curve(&|x| 180.0 + x.sin())),
                        ("w2".into(), curve(&|x| -180.0 + x.sin())),
                        ("rot".into(), curve(&|_| 180.0)),
                        ("motion".into(), curve(&|x| x.sin())),
                    ],
                }),
                psd: Some(PsdData {
                    signal: "x".into(),
                    freq_hz: freq.clone(),
                    before: freq
                        .iter()
                        .map(|f| 1e-4 + (-(f - 0.5f64).powi(2)).exp())
                        .collect(),
                    after: freq.iter().map(|_| 1e-4).collect(),
                    f_rot_median_hz: 0.5,
                    response_freq_hz: freq.clone(),
                    response_db: freq
                        .iter()
                        .map(|f| -40.0 * (-(f - 0.5f64).powi(2)).exp())
                        .collect(),
                }),
                zupt: Some(ZuptData {
                    velocity: TimeSeries {
                        t_s: t.clone(),
                        curves: vec![
                            ("uncorrected".into(), curve(&|x| 0.5 + 0.01 * x)),
                            ("corrected".into(), curve(&|_| 0.5)),
                        ],
                    },
                    stops: vec![(0.0, 2.0), (10.0, 11.0)],
                }),
                rotation: Some(TimeSeries {
                    t_s: t.clone(),
                    curves: vec![
                        ("measured".into(), curve(&|_| 0.5)),
                        ("commanded".into(), curve(&|_| 0.5)),
                    ],
                }),
                platform_rates: None,
                missing: vec![],
            },
            warnings: vec!["a <warning> & more".into()],
        }
    }

    #[test]
    fn every_figure_is_rendered_with_data() {
        let a = sample_analysis();
        let html = render(&a).unwrap();
        for k in 1..=6 {
            let tag = format!("<figure id=\"fig-{k}\" data-figure=\"{k}\" data-points=\"");
            let at = html
                .find(&tag)
                .unwrap_or_else(|| panic!("figure {k} missing"));
            let rest = &html[at + tag.len()..];
            let n: usize = rest[..rest.find('"').unwrap()].parse().unwrap();
            assert!(n > 0, "figure {k} has no data");
        }
        assert_eq!(html.matches("<svg").count(), 6);
        assert!(html.contains("a &lt;warning&gt; &amp; more"));
        assert!(html.contains("east x (m)"));
        assert!(
            !html.contains("http://")
                || html.matches("http://").count()
                    == html.matches("xmlns=\"http://www.w3.org/2000/svg\"").count()
        );
        // Deterministic.
        assert_eq!(html, render(&a).unwrap());
        if let Ok(path) = std::env::var("RIMS_REPORT_PREVIEW") {
            std::fs::write(path, &html).unwrap();
        }
    }

    #[test]
    fn missing_data_is_explained_not_fatal() {
        let a = Analysis::default();
        let html = render(&a).unwrap();
        assert_eq!(html.matches("<svg").count(), 6);
        assert!(html.contains("class=\"missing\""));
    }
}
