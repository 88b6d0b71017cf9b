//! `rims-cli export --rosbag2 DIR`: a rosbag2 bag directory around a recording. A RIMS
//! recording already is what `rosbag2_storage_mcap` stores (profile `ros2`, `ros2msg` schemas,
//! CDR, `offered_qos_profiles` on every channel, summary and message indexes); the bag adds
//! `metadata.yaml` (rosbag2's bag description, version 5) beside it. The recording itself is
//! hard-linked into the directory, else symlinked, else copied.

use crate::exit::{fail, Failure, WithFailure};
use rims_record::schema::{OFFERED_QOS_PROFILES, QOS_METADATA_KEY};
use rims_record::{ReadOptions, RecordingReader};
use std::fmt::Write as _;
use std::path::Path;

/// How the recording got into the bag directory.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Placed {
    /// A hard link (same file system).
    HardLink,
    /// A symbolic link to the recording's absolute path.
    Symlink,
    /// A copy.
    Copy,
}

/// One topic of the bag.
struct Topic {
    name: String,
    type_name: String,
    qos: String,
    count: u64,
}

/// A YAML double-quoted scalar (JSON's string syntax is valid YAML).
fn quoted(s: &str) -> String {
    serde_json::Value::from(s).to_string()
}

/// `metadata.yaml` of a one-file bag.
fn metadata_yaml(file: &str, start_ns: u64, end_ns: u64, total: u64, topics: &[Topic]) -> String {
    let duration = end_ns.saturating_sub(start_ns);
    let mut y = String::new();
    let _ = writeln!(y, "rosbag2_bagfile_information:");
    let _ = writeln!(y, "  version: 5");
    let _ = writeln!(y, "  storage_identifier: mcap");
    let _ = writeln!(y, "  duration:\n    nanoseconds: {duration}");
    let _ = writeln!(
        y,
        "  starting_time:\n    nanoseconds_since_epoch: {start_ns}"
    );
    let _ = writeln!(y, "  message_count: {total}");
    let _ = writeln!(y, "  topics_with_message_count:");
    for t in topics {
        let _ = writeln!(y, "    - topic_metadata:");
        let _ = writeln!(y, "        name: {}", quoted(&t.name));
        let _ = writeln!(y, "        type: {}", quoted(&t.type_name));
        let _ = writeln!(y, "        serialization_format: cdr");
        let _ = writeln!(y, "        offered_qos_profiles: {}", quoted(&t.qos));
        let _ = writeln!(y, "      message_count: {}", t.count);
    }
    let _ = writeln!(y, "  compression_format: \"\"");
    let _ = writeln!(y, "  compression_mode: \"\"");
    let _ = writeln!(y, "  relative_file_paths:\n    - {}", quoted(file));
    let _ = writeln!(y, "  files:");
    let _ = writeln!(y, "    - path: {}", quoted(file));
    let _ = writeln!(
        y,
        "      starting_time:\n        nanoseconds_since_epoch: {start_ns}"
    );
    let _ = writeln!(y, "      duration:\n        nanoseconds: {duration}");
    let _ = writeln!(y, "      message_count: {total}");
    y
}

/// Put `src` into `dst`: hard link, else symlink, else copy.
fn place(src: &Path, dst: &Path) -> std::io::Result<Placed> {
    if std::fs::hard_link(src, dst).is_ok() {
        return Ok(Placed::HardLink);
    }
    #[cfg(unix)]
    if let Ok(abs) = src.canonicalize() {
        if std::os::unix::fs::symlink(&abs, dst).is_ok() {
            return Ok(Placed::Symlink);
        }
    }
    std::fs::copy(src, dst).map(|_| Placed::Copy)
}

/// Write the bag directory `dir` for `recording`.
pub fn export(recording: &Path, dir: &Path) -> anyhow::Result<()> {
    let reader =
        RecordingReader::open_with(recording, ReadOptions::lenient()).failure(Failure::Input)?;
    let Some(summary) = reader.summary() else {
        return Err(fail(
            Failure::Input,
            format!(
                "{}: has no summary (not finished), and rosbag2 needs the index; run `rims-cli \
                 recover {} -o fixed.mcap` and export fixed.mcap",
                recording.display(),
                recording.display()
            ),
        ));
    };
    let mut topics = Vec::new();
    let mut without_qos = Vec::new();
    for c in reader.channels() {
        let qos = match c.metadata.get(QOS_METADATA_KEY) {
            Some(q) => q.clone(),
            None => {
                without_qos.push(c.topic.clone());
                OFFERED_QOS_PROFILES.to_string()
            }
        };
        let count = summary
            .per_topic
            .iter()
            .find(|(t, _)| *t == c.topic)
            .map_or(0, |(_, n)| *n);
        topics.push(Topic {
            name: c.topic.clone(),
            type_name: c.schema_name.clone(),
            qos,
            count,
        });
    }
    if dir.exists() {
        let empty = std::fs::read_dir(dir)
            .map(|mut d| d.next().is_none())
            .unwrap_or(false);
        if !empty {
            return Err(fail(
                Failure::Usage,
                format!(
                    "{}: exists and is not an empty directory (a bag needs a directory of its own)",
                    dir.display()
                ),
            ));
        }
    } else {
        std::fs::create_dir_all(dir)
            .map_err(|e| fail(Failure::Internal, format!("create {}: {e}", dir.display())))?;
    }
    let name = recording
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "recording.mcap".into());
    let placed = place(recording, &dir.join(&name)).map_err(|e| {
        fail(
            Failure::Internal,
            format!("put {} into {}: {e}", recording.display(), dir.display()),
        )
    })?;
    let yaml = metadata_yaml(
        &name,
        summary.message_start_time.0,
        summary.message_end_time.0,
        summary.message_count,
        &topics,
    );
    crate::commands::analyze::write_output(&dir.join("metadata.yaml"), yaml.as_bytes())?;
    for w in reader.warnings() {
        eprintln!("rims-cli: warning: {w}");
    }
    if !without_qos.is_empty() {
        eprintln!(
            "rims-cli: warning: {} carry no offered_qos_profiles in the recording (written \
             before RIMS recorded them); metadata.yaml gives them the RIMS profile",
            without_qos.join(", ")
        );
    }
    eprintln!(
        "rims-cli: bag {} ({} messages on {} topics; {} {})",
        dir.display(),
        summary.message_count,
        topics.len(),
        name,
        match placed {
            Placed::HardLink => "hard-linked",
            Placed::Symlink => "symlinked",
            Placed::Copy => "copied (no link possible)",
        }
    );
    Ok(())
}
