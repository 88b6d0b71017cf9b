//! The `--trajectory` CSV: `method,t_ns,x_m,y_m,heading_rad`, one block per method in
//! [`super::METHOD_ORDER`], `t_ns` on the recording's clock.

use super::Analysis;
use std::io::{self, Write};

/// The header line.
pub const HEADER: &str = "method,t_ns,x_m,y_m,heading_rad";

/// Write the CSV. Numbers use Rust's shortest round-trip formatting, so the file is
/// byte-identical for identical input and parses back to the same `f64`s.
pub fn write<W: Write>(a: &Analysis, mut w: W) -> io::Result<()> {
    writeln!(w, "{HEADER}")?;
    for m in &a.methods {
        for p in &m.trajectory {
            writeln!(
                w,
                "{},{},{},{},{}",
                m.name, p.t_ns, p.x_m, p.y_m, p.heading_rad
            )?;
        }
    }
    w.flush()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::{MethodResult, TrajectoryPoint};

    #[test]
    fn blocks_per_method_and_round_trip() {
        let mut a = Analysis::default();
        for name in ["rims_pair", "fused"] {
            a.methods.push(MethodResult {
                name: name.into(),
                trajectory: vec![
                    TrajectoryPoint {
                        t_ns: 1_000,
                        x_m: 0.1,
                        y_m: -2.0 / 3.0,
                        heading_rad: 1e-17,
                    },
                    TrajectoryPoint {
                        t_ns: 2_000,
                        x_m: 1.5,
                        y_m: 0.0,
                        heading_rad: -3.0,
                    },
                ],
                ..Default::default()
            });
        }
        let mut buf = Vec::new();
        write(&a, &mut buf).unwrap();
        let text = String::from_utf8(buf).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], HEADER);
        assert_eq!(lines.len(), 5);
        assert!(lines[1].starts_with("rims_pair,1000,"));
        assert!(lines[4].starts_with("fused,2000,"));
        let y: f64 = lines[1].split(',').nth(3).unwrap().parse().unwrap();
        assert_eq!(y, -2.0 / 3.0);
    }
}
