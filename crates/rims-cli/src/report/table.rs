//! The terminal table (like the paper's Fig. 7): per method mean δ, largest control-point
//! error, heading drift and distance errors between control points, then the errors at each
//! control point.

use super::Analysis;
use std::fmt::Write as _;

fn cell(v: Option<f64>, digits: usize) -> String {
    match v {
        Some(x) if x.is_finite() => fixed(x, digits),
        _ => "-".into(),
    }
}

/// `x` with `digits` decimals, without the sign of a value that rounds to zero ("-0.000").
pub fn fixed(x: f64, digits: usize) -> String {
    let s = format!("{x:.digits$}");
    match s.strip_prefix('-') {
        Some(rest) if rest.chars().all(|c| c == '0' || c == '.') => rest.to_string(),
        _ => s,
    }
}

/// Render the table as plain text (no colour, no terminal control codes).
pub fn render(a: &Analysis) -> String {
    let mut out = String::new();
    let r = &a.recording;
    let _ = writeln!(
        out,
        "{} · {:.1} s · {} + {} IMU samples at {:.0} Hz · {} control-point marks · {}",
        r.files.join(" + "),
        r.duration_s(),
        r.imu_messages[0],
        r.imu_messages[1],
        r.imu_rate_hz,
        r.control_point_marks,
        r.processing
    );
    let _ = writeln!(out);
    let _ = writeln!(
        out,
        "{:<12} {:>14} {:>12} {:>20} {:>22}",
        "method", "mean δ (mm/m)", "max Δp (m)", "heading drift (°/s)", "mean |Δd| / max (m)"
    );
    let _ = writeln!(out, "{}", "-".repeat(84));
    for m in &a.methods {
        let dist: Vec<f64> = m
            .control_points
            .iter()
            .filter_map(|p| p.distance_error_m.map(f64::abs))
            .collect();
        let dist_cell = if dist.is_empty() {
            "-".to_string()
        } else {
            let mean = dist.iter().sum::<f64>() / dist.len() as f64;
            let max = dist.iter().cloned().fold(0.0, f64::max);
            format!("{mean:.3} / {max:.3}")
        };
        let _ = writeln!(
            out,
            "{:<12} {:>14} {:>12} {:>20} {:>22}",
            m.name,
            cell(m.mean_relative_position_difference.map(|d| d * 1e3), 2),
            cell(m.max_position_error_m, 3),
            cell(m.heading_drift_deg_per_s, 5),
            dist_cell
        );
    }
    for s in &a.skipped {
        let _ = writeln!(out, "{:<12} skipped: {}", s.name, s.reason);
    }

    let with_cps: Vec<_> = a
        .methods
        .iter()
        .filter(|m| !m.control_points.is_empty())
        .collect();
    if let Some(first) = with_cps.first() {
        let _ = writeln!(out);
        let _ = writeln!(
            out,
            "Per control point: position error Δp (m) [δ mm/m] ; distance error from the previous point Δd (m)"
        );
        let mut header = format!("{:>4} {:>10}", "CP", "d_TT (m)");
        for m in &with_cps {
            let _ = write!(header, " {:>24}", m.name);
        }
        let _ = writeln!(out, "{header}");
        let _ = writeln!(out, "{}", "-".repeat(header.chars().count()));
        for (i, p) in first.control_points.iter().enumerate() {
            let mut row = format!("{:>4} {:>10.2}", p.id, p.travelled_m);
            for m in &with_cps {
                let c = match m.control_points.get(i) {
                    Some(q) => format!(
                        "{} [{}] ; {}",
                        fixed(q.error_m, 3),
                        cell(q.relative_position_difference.map(|d| d * 1e3), 1),
                        cell(q.distance_error_m, 3)
                    ),
                    None => "-".into(),
                };
                let _ = write!(row, " {c:>24}");
            }
            let _ = writeln!(out, "{row}");
        }
    }

    let notes: Vec<String> = a
        .methods
        .iter()
        .flat_map(|m| m.notes.iter().map(move |n| format!("{}: {n}", m.name)))
        .collect();
    if !a.warnings.is_empty() || !notes.is_empty() {
        let _ = writeln!(out);
        for w in a.warnings.iter().chain(&notes) {
            let _ = writeln!(out, "warning: {w}");
        }
    }
    out
}

#[cfg(test)]
mod tests {
    #[test]
    fn negative_zero_loses_its_sign() {
        assert_eq!(super::fixed(-0.0001, 3), "0.000");
        assert_eq!(super::fixed(-0.0016, 3), "-0.002");
        assert_eq!(super::fixed(2.5, 1), "2.5");
    }

    #[test]
    fn table_lists_methods_skips_and_control_points() {
        let a = crate::report::html::tests::sample_analysis();
        let t = super::render(&a);
        assert!(t.contains("rims_pair"), "{t}");
        assert!(
            t.contains("encoder      skipped: no encoder messages"),
            "{t}"
        );
        assert!(t.contains("Per control point"), "{t}");
        assert!(t.contains("warning: a <warning> & more"), "{t}");
        let json = crate::report::json::render(&a);
        let v: serde_json::Value = serde_json::from_str(&json).unwrap();
        assert_eq!(v["methods"][1]["name"], "rims_pair");
        assert_eq!(
            v["methods"][0]["control_points"][0]["relative_position_difference"],
            serde_json::Value::Null
        );
        assert_eq!(v["skipped_methods"][0]["name"], "encoder");
    }
}
