//! Reading the input of `rims-cli analyze`: one run split over several recordings is joined
//! in time order, the rig description and control points are resolved, and every bad input
//! becomes a tagged error with a clear message (exit codes in [`crate::exit`]).

use crate::exit::{fail, Failure};
use anyhow::Result;
use rims_core::setup::{ControlPoint, CourseSetup, Setup};
use rims_record::{ReadOptions, Record, RecordError, RecordingReader};
use std::collections::BinaryHeap;
use std::path::{Path, PathBuf};

/// Map a reader error to the exit-code category and a message naming the file.
pub fn record_failure(path: &Path, e: RecordError) -> anyhow::Error {
    let failure = if e.is_setup_error() {
        Failure::Setup
    } else {
        Failure::Input
    };
    let text = e.to_string();
    let p = path.display().to_string();
    if text.contains(&p) {
        fail(failure, text)
    } else {
        fail(failure, format!("{p}: {text}"))
    }
}

/// One opened part of the run.
struct Part {
    path: PathBuf,
    reader: RecordingReader,
    next: Option<Record>,
    decode_errors: u64,
}

impl Part {
    /// Advance to the next decodable record; messages that fail to decode are counted and
    /// skipped, anything else ends the part with an error.
    fn advance(&mut self) -> Result<()> {
        loop {
            match self.reader.next() {
                None => {
                    self.next = None;
                    return Ok(());
                }
                Some(Ok(r)) => {
                    self.next = Some(r);
                    return Ok(());
                }
                Some(Err(RecordError::Decode { .. })) => {
                    self.decode_errors += 1;
                }
                Some(Err(e)) => return Err(record_failure(&self.path, e)),
            }
        }
    }
}

/// Several recordings read as one stream, merged by log time.
pub struct JoinedInput {
    parts: Vec<Part>,
    /// Min-heap over `(log_time, part index)` of each part's next record.
    heap: BinaryHeap<std::cmp::Reverse<(u64, usize)>>,
    /// Total bytes of the input files.
    pub total_bytes: u64,
    /// Total messages according to the files' summaries, when every file has one.
    pub total_messages: Option<u64>,
}

impl JoinedInput {
    /// Open every file (any order; they are joined by time). Errors name the file.
    pub fn open(paths: &[PathBuf]) -> Result<Self> {
        if paths.is_empty() {
            return Err(fail(Failure::Usage, "no recording given"));
        }
        let mut parts = Vec::with_capacity(paths.len());
        let mut total_bytes = 0;
        let mut total_messages = Some(0u64);
        for path in paths {
            if !path.exists() {
                return Err(fail(
                    Failure::Input,
                    format!("{}: no such file", path.display()),
                ));
            }
            let reader = RecordingReader::open_with(path, ReadOptions::lenient())
                .map_err(|e| record_failure(path, e))?;
            total_bytes += std::fs::metadata(path).map(|m| m.len()).unwrap_or(0);
            total_messages = match (total_messages, reader.summary()) {
                (Some(n), Some(s)) => Some(n + s.message_count),
                _ => None,
            };
            let mut part = Part {
                path: path.clone(),
                reader,
                next: None,
                decode_errors: 0,
            };
            part.advance()?;
            parts.push(part);
        }
        // Join order: by first message time, then by the order given.
        parts.sort_by_key(|p| p.next.as_ref().map_or(u64::MAX, |r| r.log_time().0));
        let mut heap = BinaryHeap::with_capacity(parts.len());
        for (i, p) in parts.iter().enumerate() {
            if let Some(r) = &p.next {
                heap.push(std::cmp::Reverse((r.log_time().0, i)));
            }
        }
        Ok(Self {
            parts,
            heap,
            total_bytes,
            total_messages,
        })
    }

    /// The files in join order.
    pub fn paths(&self) -> Vec<PathBuf> {
        self.parts.iter().map(|p| p.path.clone()).collect()
    }

    /// The embedded rig descriptions, in join order (`None` where a file has none).
    pub fn setup_texts(&self) -> Vec<(PathBuf, Option<String>)> {
        self.parts
            .iter()
            .map(|p| (p.path.clone(), p.reader.setup_toml().map(str::to_string)))
            .collect()
    }

    /// The next record in time order across all parts.
    pub fn next_record(&mut self) -> Result<Option<Record>> {
        let Some(std::cmp::Reverse((_, i))) = self.heap.pop() else {
            return Ok(None);
        };
        let part = &mut self.parts[i];
        let record = part.next.take();
        part.advance()?;
        if let Some(r) = &part.next {
            self.heap.push(std::cmp::Reverse((r.log_time().0, i)));
        }
        Ok(record)
    }

    /// Reader warnings (truncation, damaged chunks) and decode failures, per file.
    pub fn warnings(&self) -> Vec<String> {
        let mut out = Vec::new();
        for p in &self.parts {
            for w in p.reader.warnings() {
                let name = p.path.display().to_string();
                if w.contains(&name) {
                    out.push(w);
                } else {
                    out.push(format!("{name}: {w}"));
                }
            }
            if p.decode_errors > 0 {
                out.push(format!(
                    "{}: {} message(s) could not be decoded and were skipped",
                    p.path.display(),
                    p.decode_errors
                ));
            }
        }
        out
    }
}

/// The rig description to use and where it came from.
pub struct ResolvedSetup {
    /// The setup (control points already replaced when `--control-points` was given).
    pub setup: Setup,
    /// `recording` or the `--setup` path.
    pub source: String,
    /// `setup`, the `--control-points` path, or `none`.
    pub control_points_source: String,
    /// Warnings (unknown keys, parts that disagree).
    pub warnings: Vec<String>,
}

/// Resolve the setup: `--setup` overrides the recording's; `--control-points` overrides the
/// course's control points.
pub fn resolve_setup(
    setup_path: Option<&Path>,
    control_points_path: Option<&Path>,
    embedded: &[(PathBuf, Option<String>)],
) -> Result<ResolvedSetup> {
    let mut warnings = Vec::new();
    let (mut setup, source) = match setup_path {
        Some(path) => {
            let text = std::fs::read_to_string(path).map_err(|e| {
                fail(
                    Failure::Setup,
                    format!("{}: cannot read setup: {e}", path.display()),
                )
            })?;
            let parsed = Setup::from_toml_str(&text)
                .map_err(|e| fail(Failure::Setup, format!("{}: {e}", path.display())))?;
            warnings.extend(
                parsed
                    .warnings
                    .iter()
                    .map(|w| format!("{}: {w}", path.display())),
            );
            (parsed.setup, path.display().to_string())
        }
        None => {
            let Some((path, Some(text))) = embedded.iter().find(|(_, t)| t.is_some()) else {
                return Err(fail(
                    Failure::Setup,
                    "the recording has no rig description (rims.setup metadata); \
                     pass one with --setup setup.toml",
                ));
            };
            let parsed = Setup::from_toml_str(text).map_err(|e| {
                fail(
                    Failure::Setup,
                    format!(
                        "{}: the embedded rig description is invalid: {e}; \
                         pass a corrected one with --setup",
                        path.display()
                    ),
                )
            })?;
            warnings.extend(
                parsed
                    .warnings
                    .iter()
                    .map(|w| format!("{}: {w}", path.display())),
            );
            for (other, t) in embedded {
                if let Some(t) = t {
                    if t != text {
                        warnings.push(format!(
                            "{}: its rig description differs from {}'s; using the latter",
                            other.display(),
                            path.display()
                        ));
                    }
                }
            }
            (parsed.setup, "recording".to_string())
        }
    };
    let mut control_points_source = match &setup.course {
        Some(c) if !c.control_points.is_empty() => "setup".to_string(),
        _ => "none".to_string(),
    };
    if let Some(path) = control_points_path {
        let points = read_control_points(path)?;
        let course = setup.course.get_or_insert_with(|| {
            warnings.push(format!(
                "{}: the setup has no [course], so the initial heading is taken as 0° (east)",
                path.display()
            ));
            CourseSetup::default()
        });
        course.control_points = points;
        control_points_source = path.display().to_string();
    }
    Ok(ResolvedSetup {
        setup,
        source,
        control_points_source,
        warnings,
    })
}

/// Parse a control-point CSV: `id,x,y` per line (metres, x east, y north), an optional header
/// line, `#` comments and blank lines ignored.
pub fn read_control_points(path: &Path) -> Result<Vec<ControlPoint>> {
    let text = std::fs::read_to_string(path).map_err(|e| {
        fail(
            Failure::Setup,
            format!("{}: cannot read control points: {e}", path.display()),
        )
    })?;
    parse_control_points(&text)
        .map_err(|m| fail(Failure::Setup, format!("{}: {m}", path.display())))
}

/// Parse the text of a control-point CSV (see [`read_control_points`]).
pub fn parse_control_points(text: &str) -> Result<Vec<ControlPoint>, String> {
    let mut out: Vec<ControlPoint> = Vec::new();
    for (n, raw) in text.lines().enumerate() {
        let line = raw.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        if out.is_empty() && fields.first().is_some_and(|f| f.parse::<u32>().is_err()) {
            let header: Vec<String> = fields.iter().map(|f| f.to_ascii_lowercase()).collect();
            if header == ["id", "x", "y"] {
                continue;
            }
        }
        if fields.len() != 3 {
            return Err(format!(
                "line {}: expected 3 fields `id,x,y`, found {}",
                n + 1,
                fields.len()
            ));
        }
        let id: u32 = fields[0].parse().map_err(|_| {
            format!(
                "line {}: id `{}` is not a non-negative integer",
                n + 1,
                fields[0]
            )
        })?;
        let coord = |k: usize, name: &str| -> Result<f64, String> {
            fields[k]
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| format!("line {}: {name} `{}` is not a number", n + 1, fields[k]))
        };
        let (x, y) = (coord(1, "x")?, coord(2, "y")?);
        if out.iter().any(|c| c.id == id) {
            return Err(format!("line {}: control point {id} appears twice", n + 1));
        }
        out.push(ControlPoint { id, x, y });
    }
    if out.is_empty() {
        return Err("no control points (expected lines `id,x,y`)".into());
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn control_points_csv() {
        let cps = parse_control_points("id,x,y\n1,0,0\n# c\n\n2, 10.5 ,-3\n").unwrap();
        assert_eq!(cps.len(), 2);
        assert_eq!((cps[1].id, cps[1].x, cps[1].y), (2, 10.5, -3.0));
        assert!(parse_control_points("1,0\n")
            .unwrap_err()
            .contains("line 1"));
        assert!(parse_control_points("1,0,0\n1,2,2\n")
            .unwrap_err()
            .contains("twice"));
        assert!(parse_control_points("1,a,0\n")
            .unwrap_err()
            .contains("x `a`"));
        assert!(parse_control_points("").is_err());
    }
}
