//! The RIMS recording format: MCAP files with the ROS 2 profile (`ros2msg` schemas, CDR
//! messages), so that ROS 2, Foxglove and Python's `mcap-ros2-support` read them as they are.
//!
//! The public contract (channels, schemas, byte layout, setup keys, clocks) is documented in
//! `docs/recording-format.md`. This crate is the one place that writes and reads it: the
//! daemon records with [`RecordingWriter`], the CLI reads with [`RecordingReader`].
//!
//! ```
//! use rims_core::sample::{ImuId, ImuSample};
//! use rims_core::time::TimestampNs;
//! use rims_record::{ReadOptions, Record, RecordingReader, RecordingWriter, WriterOptions};
//!
//! let dir = tempfile::tempdir().unwrap();
//! let path = dir.path().join("run.mcap");
//! let mut w = RecordingWriter::create(&path, "[trolley]\n", WriterOptions::default())?;
//! let t = TimestampNs(1_765_000_000_000_000_000);
//! let s = ImuSample {
//!     t,
//!     gyro_body_rad_s: [0.0, 0.0, 5.5].into(),
//!     accel_body_m_s2: [0.0, 0.0, 9.81].into(),
//! };
//! w.write_imu(ImuId::Imu1, &s, t)?;
//! w.finish()?;
//!
//! let mut r = RecordingReader::open_with(&path, ReadOptions::lenient())?;
//! assert_eq!(r.setup_toml(), Some("[trolley]\n"));
//! match r.next().unwrap()? {
//!     Record::Imu { imu, sample, .. } => assert_eq!((imu, sample), (ImuId::Imu1, s)),
//!     other => panic!("{other:?}"),
//! }
//! # Ok::<(), rims_record::RecordError>(())
//! ```

pub mod cdr;
pub mod chunks;
pub mod error;
pub mod msg;
pub mod reader;
pub mod recover;
pub mod run;
pub mod schema;
pub mod writer;

pub use chunks::{ChunkRecords, ChunkRef, ChunkedReader, Chunks};
pub use error::RecordError;
pub use reader::{ChannelInfo, ChannelKind, RawMessage, ReadOptions, Record, RecordingReader};
pub use writer::{Compression, RecordingWriter, SplitOptions, WriterOptions};

#[cfg(test)]
mod tests;
