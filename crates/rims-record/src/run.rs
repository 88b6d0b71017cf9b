//! The run record: which run a file belongs to, its part index in a split run, the operator's
//! notes and the host clock's state (`rims.run` metadata, `docs/recording-format.md`), and
//! the `/note` channel that carries each note at the moment it was taken.

use crate::cdr::{CdrError, Decoder, Encoder};
use rims_core::time::TimestampNs;
use std::collections::BTreeMap;

/// Name of the MCAP metadata record describing the run.
pub const RUN_METADATA_NAME: &str = "rims.run";
/// Version of the `rims.run` keys.
pub const RUN_RECORD_VERSION: u32 = 1;
/// Topic of the operator's notes.
pub const TOPIC_NOTE: &str = "/note";
/// ROS 2 name of the note message.
pub const NOTE_SCHEMA_NAME: &str = "rims_msgs/msg/Note";
/// ROS 2 `.msg` text of the note message.
pub const NOTE_SCHEMA: &str = "\
# A note the operator took during the run.
builtin_interfaces/Time stamp
string text
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
";

/// One operator note.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Note {
    /// When it was taken (host clock, UNIX ns).
    pub t: TimestampNs,
    /// Its text.
    pub text: String,
}

/// The content of a `rims.run` record.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RunRecord {
    /// Identifier of the run, shared by all its parts (the first part's file stem).
    pub run_id: String,
    /// Index of this file within the run (0, 1, … after each split).
    pub part: u32,
    /// Host time the run started, UNIX ns.
    pub run_started_ns: u64,
    /// Host clock state as the daemon judged it at start (`synchronized`, `unsynchronized`,
    /// `before_build`, `unknown`).
    pub clock: String,
    /// Notes taken since the run started, oldest first.
    pub notes: Vec<Note>,
    /// `false` in the record written when the part opens, `true` in the one written when it
    /// closes cleanly (a reader takes the last `rims.run` record of a file).
    pub complete: bool,
}

/// A `rims.run` record that cannot be read.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[error("rims.run: {0}")]
pub struct RunRecordError(pub String);

impl RunRecord {
    /// The record as MCAP metadata (string keys and values; `notes` is a JSON array of
    /// `{"t_ns": …, "text": …}`).
    pub fn to_metadata(&self) -> BTreeMap<String, String> {
        let notes: Vec<serde_json::Value> = self
            .notes
            .iter()
            .map(|n| serde_json::json!({"t_ns": n.t.0, "text": n.text}))
            .collect();
        BTreeMap::from([
            ("version".to_string(), RUN_RECORD_VERSION.to_string()),
            ("run_id".to_string(), self.run_id.clone()),
            ("part".to_string(), self.part.to_string()),
            (
                "run_started_ns".to_string(),
                self.run_started_ns.to_string(),
            ),
            ("clock".to_string(), self.clock.clone()),
            (
                "notes".to_string(),
                serde_json::Value::Array(notes).to_string(),
            ),
            ("complete".to_string(), self.complete.to_string()),
        ])
    }

    /// Read a record back.
    pub fn from_metadata(m: &BTreeMap<String, String>) -> Result<RunRecord, RunRecordError> {
        let get = |k: &str| {
            m.get(k)
                .ok_or_else(|| RunRecordError(format!("missing key `{k}`")))
        };
        let num = |k: &str| -> Result<u64, RunRecordError> {
            get(k)?
                .parse()
                .map_err(|_| RunRecordError(format!("`{k}` is not a number")))
        };
        let notes: serde_json::Value = serde_json::from_str(get("notes")?)
            .map_err(|e| RunRecordError(format!("`notes` is not JSON: {e}")))?;
        let notes =
            notes
                .as_array()
                .ok_or_else(|| RunRecordError("`notes` is not an array".into()))?
                .iter()
                .map(|n| {
                    Ok(Note {
                        t: TimestampNs(n["t_ns"].as_u64().ok_or_else(|| {
                            RunRecordError("a note lacks an integer `t_ns`".into())
                        })?),
                        text: n["text"]
                            .as_str()
                            .ok_or_else(|| RunRecordError("a note lacks a string `text`".into()))?
                            .to_string(),
                    })
                })
                .collect::<Result<Vec<_>, _>>()?;
        Ok(RunRecord {
            run_id: get("run_id")?.clone(),
            part: u32::try_from(num("part")?)
                .map_err(|_| RunRecordError("`part` out of range".into()))?,
            run_started_ns: num("run_started_ns")?,
            clock: get("clock")?.clone(),
            notes,
            complete: match get("complete")?.as_str() {
                "true" => true,
                "false" => false,
                other => return Err(RunRecordError(format!("`complete` is {other:?}"))),
            },
        })
    }
}

/// Encode `rims_msgs/msg/Note`.
pub fn encode_note(buf: &mut Vec<u8>, n: &Note) {
    let mut e = Encoder::new(buf);
    e.time(n.t);
    e.string(&n.text);
}

/// Decode `rims_msgs/msg/Note`.
pub fn decode_note(data: &[u8]) -> Result<Note, CdrError> {
    let mut d = Decoder::new(data)?;
    let t = d.time()?;
    Ok(Note {
        t,
        text: d.string()?.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_record_round_trips() {
        let r = RunRecord {
            run_id: "rims-20261219-203000".into(),
            part: 2,
            run_started_ns: 1_797_000_000_000_000_000,
            clock: "synchronized".into(),
            notes: vec![Note {
                t: TimestampNs(1_797_000_001_000_000_000),
                text: "CP3 \"wet\" ✓".into(),
            }],
            complete: true,
        };
        assert_eq!(RunRecord::from_metadata(&r.to_metadata()).unwrap(), r);
        let mut m = r.to_metadata();
        m.remove("part");
        assert!(RunRecord::from_metadata(&m)
            .unwrap_err()
            .0
            .contains("`part`"));
    }

    #[test]
    fn notes_round_trip() {
        let n = Note {
            t: TimestampNs(1_797_000_001_123_456_789),
            text: "rail joint at CP4".into(),
        };
        let mut buf = Vec::new();
        encode_note(&mut buf, &n);
        assert_eq!(decode_note(&buf).unwrap(), n);
    }
}
