//! Errors of the recording writer and reader.

use std::path::PathBuf;

/// Everything that can go wrong writing or reading a recording. Each variant names the problem
/// (and the file, topic or key) so the message alone tells the user what to fix.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// An I/O operation failed.
    #[error("{context}: {source}")]
    Io {
        /// What was being done (`open run.mcap`, `fsync run.mcap`, …).
        context: String,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// The file is not an MCAP file at all.
    #[error("{path}: not an MCAP recording ({reason})")]
    NotMcap {
        /// The file.
        path: PathBuf,
        /// What was found instead.
        reason: String,
    },
    /// The MCAP structure is damaged where it cannot be skipped (e.g. before any message).
    #[error("{path}: damaged MCAP: {source}")]
    Mcap {
        /// The file (empty when writing to a caller's stream).
        path: PathBuf,
        /// The mcap crate's error.
        #[source]
        source: mcap::McapError,
    },
    /// A standard topic carries the wrong schema or encoding.
    #[error("channel {topic}: wrong schema: expected {expected}, found {found}")]
    WrongSchema {
        /// The topic.
        topic: String,
        /// What the format prescribes (`sensor_msgs/msg/Imu` as `ros2msg`, messages as `cdr`).
        expected: String,
        /// What the file has.
        found: String,
    },
    /// A channel the analysis needs is not in the recording.
    #[error("missing required channel {topic} (channels present: {present})")]
    MissingChannel {
        /// The missing topic.
        topic: String,
        /// The topics that are present, comma-separated.
        present: String,
    },
    /// The recording has no `rims.setup` metadata.
    #[error("recording has no rig description (metadata `rims.setup` with key `setup.toml`)")]
    MissingSetup,
    /// The embedded setup is not valid.
    #[error("recording's rig description (rims.setup/setup.toml) is invalid: {0}")]
    BadSetup(#[from] rims_core::setup::SetupError),
    /// A message body could not be decoded with its schema.
    #[error("channel {topic}: message at log time {log_time_ns} ns cannot be decoded: {source}")]
    Decode {
        /// The topic.
        topic: String,
        /// The message's log time.
        log_time_ns: u64,
        /// What was wrong.
        #[source]
        source: crate::cdr::CdrError,
    },
    /// The recording cannot be read through its chunk index
    /// ([`crate::ChunkedReader`]): no summary, no chunk index, or an index that does not match
    /// the file.
    #[error(
        "{path}: cannot be read chunk by chunk: {reason}; `rims-cli recover` rewrites it \
         with a complete index"
    )]
    NoChunkIndex {
        /// The file.
        path: PathBuf,
        /// What is missing or wrong.
        reason: String,
    },
    /// The caller's request is not valid (e.g. a second channel with the same topic and a
    /// different schema).
    #[error("{0}")]
    InvalidRequest(String),
}

impl RecordError {
    /// Wrap an I/O error with what was being done.
    pub fn io(context: impl Into<String>, source: std::io::Error) -> Self {
        RecordError::Io {
            context: context.into(),
            source,
        }
    }

    /// Whether this error is about the rig description (missing or invalid setup) rather than
    /// the recording's data.
    pub fn is_setup_error(&self) -> bool {
        matches!(self, RecordError::MissingSetup | RecordError::BadSetup(_))
    }
}
