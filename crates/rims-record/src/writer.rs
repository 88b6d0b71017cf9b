//! The recording writer: MCAP, profile `ros2`, chunked and compressed, flushed and `fsync`ed
//! at a fixed interval so a power cut loses at most that interval, optionally split into parts.

use crate::error::RecordError;
use crate::msg;
use crate::schema::{self, *};
use rims_core::sample::{ControlPointMark, EncoderSample, ImuId, ImuSample, PlatformSample};
use rims_core::time::TimestampNs;
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Chunk compression.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Compression {
    /// No compression.
    None,
    /// LZ4 frames.
    Lz4,
    /// Zstandard (the default: on IMU data it compresses as fast as LZ4, decodes about three
    /// times faster with the reader's bulk decoder, and gives smaller files).
    #[default]
    Zstd,
}

impl Compression {
    fn to_mcap(self) -> Option<mcap::Compression> {
        match self {
            Compression::None => None,
            Compression::Lz4 => Some(mcap::Compression::Lz4),
            Compression::Zstd => Some(mcap::Compression::Zstd),
        }
    }
}

/// When to start a new part file (only for [`RecordingWriter::create`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SplitOptions {
    /// Start a new part once this much log time has been written to the current one.
    pub max_duration: Option<Duration>,
    /// Start a new part once the current one has reached this many bytes.
    pub max_bytes: Option<u64>,
}

/// Writer settings.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct WriterOptions {
    /// Chunk compression.
    pub compression: Compression,
    /// Target uncompressed chunk size in bytes (a chunk is also closed at every flush).
    pub chunk_size_bytes: u64,
    /// Close the chunk, flush and `fsync` at least this often. Measured in log time, and also
    /// in wall-clock time when `flush_on_wall_clock` is set. A power cut loses at most about
    /// this much data.
    pub flush_interval: Duration,
    /// Also flush when `flush_interval` of wall-clock time has passed since the last flush
    /// (what a live recorder wants). Turn off for byte-identical files from deterministic
    /// input (the simulator), where only log time then decides.
    pub flush_on_wall_clock: bool,
    /// Split into part files `<stem>_000.mcap`, `<stem>_001.mcap`, … (each a complete
    /// recording with the setup and every channel). `None`: one file.
    pub split: Option<SplitOptions>,
}

impl Default for WriterOptions {
    fn default() -> Self {
        Self {
            compression: Compression::Zstd,
            chunk_size_bytes: 1024 * 1024,
            flush_interval: Duration::from_secs(1),
            flush_on_wall_clock: true,
            split: None,
        }
    }
}

/// Tracks the stream's end position for split-by-size, through the mcap writer.
struct Tracked<W> {
    inner: W,
    pos: u64,
    end: Arc<AtomicU64>,
}

impl<W: Write> Write for Tracked<W> {
    #[inline]
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.pos += n as u64;
        if self.pos > self.end.load(Ordering::Relaxed) {
            self.end.store(self.pos, Ordering::Relaxed);
        }
        Ok(n)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

impl<W: Seek> Seek for Tracked<W> {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        self.pos = self.inner.seek(pos)?;
        Ok(self.pos)
    }
}

type PartFactory<W> = Box<dyn FnMut(u32) -> Result<(W, Option<File>, PathBuf), RecordError> + Send>;

/// Index into the standard channel table.
#[derive(Clone, Copy)]
enum Std {
    Imu1 = 0,
    Imu2 = 1,
    Encoder = 2,
    Platforms = 3,
    ControlPoint = 4,
}

const STD_CHANNELS: [(&str, &str); 5] = [
    (TOPIC_IMU1, IMU_SCHEMA_NAME),
    (TOPIC_IMU2, IMU_SCHEMA_NAME),
    (TOPIC_ENCODER, ENCODER_SCHEMA_NAME),
    (TOPIC_PLATFORMS, PLATFORMS_SCHEMA_NAME),
    (TOPIC_CONTROL_POINT, CONTROL_POINT_SCHEMA_NAME),
];

/// Writes a RIMS recording. Create it, write samples in any order (readers align by
/// `header.stamp`), and call [`RecordingWriter::finish`]. If the process dies instead, what was
/// flushed (at most [`WriterOptions::flush_interval`] old) is readable by
/// [`crate::RecordingReader`].
///
/// ```
/// use rims_record::{RecordingWriter, WriterOptions};
/// use rims_core::{sample::{ImuId, ImuSample}, time::TimestampNs};
/// let dir = tempfile::tempdir().unwrap();
/// let path = dir.path().join("run.mcap");
/// let mut w = RecordingWriter::create(&path, "# setup.toml text\n", WriterOptions::default())?;
/// let t = TimestampNs(1_765_000_000_000_000_000);
/// let s = ImuSample { t, gyro_body_rad_s: [0.0, 0.0, 5.5].into(), accel_body_m_s2: [0.0, 0.0, 9.81].into() };
/// w.write_imu(ImuId::Imu1, &s, t)?;
/// w.finish()?;
/// # Ok::<(), rims_record::RecordError>(())
/// ```
pub struct RecordingWriter<W: Write + Seek> {
    mcap: Option<mcap::Writer<Tracked<W>>>,
    sync_file: Option<File>,
    path: PathBuf,
    paths: Vec<PathBuf>,
    end: Arc<AtomicU64>,
    setup_toml: String,
    options: WriterOptions,
    std_ids: [u16; 5],
    extra_ids: HashMap<String, (u16, String)>,
    extra_defs: Vec<(String, String, String)>,
    sequences: Vec<u32>,
    buf: Vec<u8>,
    last_flush_log: Option<u64>,
    last_flush_wall: Instant,
    part_start_log: Option<u64>,
    part_factory: Option<PartFactory<W>>,
    part_index: u32,
    /// Whether the schemas and channels are in the current part yet (they go in with its
    /// first message, see [`RecordingWriter::ensure_channels`]).
    channels_written: bool,
}

fn part_path(path: &Path, index: u32) -> PathBuf {
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "recording".into());
    path.with_file_name(format!("{stem}_{index:03}.mcap"))
}

fn open_file(path: &Path) -> Result<(BufWriter<File>, Option<File>, PathBuf), RecordError> {
    let file =
        File::create(path).map_err(|e| RecordError::io(format!("create {}", path.display()), e))?;
    let sync = file
        .try_clone()
        .map_err(|e| RecordError::io(format!("open {}", path.display()), e))?;
    Ok((
        BufWriter::with_capacity(256 * 1024, file),
        Some(sync),
        path.to_path_buf(),
    ))
}

impl RecordingWriter<BufWriter<File>> {
    /// Create a recording file at `path` (with [`WriterOptions::split`]: the part files
    /// `<stem>_000.mcap`, … next to it). Flushes `fsync` the file.
    pub fn create(
        path: &Path,
        setup_toml: &str,
        options: WriterOptions,
    ) -> Result<RecordingWriter<BufWriter<File>>, RecordError> {
        if options.split.is_some() {
            let base = path.to_path_buf();
            let mut factory: PartFactory<BufWriter<File>> =
                Box::new(move |i| open_file(&part_path(&base, i)));
            let (w, sync, p) = factory(0)?;
            let mut out = Self::build(w, sync, p, setup_toml, options)?;
            out.part_factory = Some(factory);
            Ok(out)
        } else {
            let (w, sync, p) = open_file(path)?;
            Self::build(w, sync, p, setup_toml, options)
        }
    }
}

impl<W: Write + Seek> RecordingWriter<W> {
    /// Write a recording into any seekable stream. [`RecordingWriter::sync`] then flushes the
    /// stream but cannot `fsync` it (use [`RecordingWriter::create`] for files). Splitting is
    /// not available here.
    pub fn new(w: W, setup_toml: &str, options: WriterOptions) -> Result<Self, RecordError> {
        Self::build(w, None, PathBuf::new(), setup_toml, options)
    }

    fn build(
        w: W,
        sync_file: Option<File>,
        path: PathBuf,
        setup_toml: &str,
        options: WriterOptions,
    ) -> Result<Self, RecordError> {
        let end = Arc::new(AtomicU64::new(0));
        let mut out = Self {
            mcap: None,
            sync_file,
            path: path.clone(),
            paths: vec![path],
            end,
            setup_toml: setup_toml.to_string(),
            options,
            std_ids: [0; 5],
            extra_ids: HashMap::new(),
            extra_defs: Vec::new(),
            sequences: Vec::new(),
            buf: Vec::with_capacity(512),
            last_flush_log: None,
            last_flush_wall: Instant::now(),
            part_start_log: None,
            part_factory: None,
            part_index: 0,
            channels_written: false,
        };
        out.start_part(w)?;
        Ok(out)
    }

    fn mcap_err(&self, source: mcap::McapError) -> RecordError {
        RecordError::Mcap {
            path: self.path.clone(),
            source,
        }
    }

    /// Open the mcap writer on `w` and write the setup; the channels follow with the first
    /// message ([`Self::ensure_channels`]).
    fn start_part(&mut self, w: W) -> Result<(), RecordError> {
        self.end.store(0, Ordering::Relaxed);
        let tracked = Tracked {
            inner: w,
            pos: 0,
            end: self.end.clone(),
        };
        let opts = mcap::WriteOptions::new()
            .profile(PROFILE)
            .library(concat!("rims-record ", env!("CARGO_PKG_VERSION")))
            .compression(self.options.compression.to_mcap())
            .chunk_size(Some(self.options.chunk_size_bytes.max(1024)))
            .compression_threads(0);
        let mut mcap = opts.create(tracked).map_err(|e| self.mcap_err(e))?;
        let mut meta = BTreeMap::new();
        meta.insert(SETUP_METADATA_KEY.to_string(), self.setup_toml.clone());
        mcap.write_metadata(&mcap::records::Metadata {
            name: SETUP_METADATA_NAME.to_string(),
            metadata: meta,
        })
        .map_err(|e| self.mcap_err(e))?;
        self.sequences.clear();
        self.channels_written = false;
        self.mcap = Some(mcap);
        Ok(())
    }

    /// Register every known schema and channel in the current part, once, right before its
    /// first message.
    ///
    /// The mcap crate writes a schema or channel record into the open chunk (opening one), and
    /// any metadata record or flush closes that chunk. Registered at the start of a part, the
    /// channels would make a chunk without messages whenever a metadata record (the daemon's
    /// `rims.run`) or a flush came before the first message; such a chunk's index has an empty
    /// `message_index_offsets`, which the MCAP specification reads as "no message index" and
    /// the mcap crate's `read_message_indexes` rejects (`BadIndex`). The Python `mcap` writer
    /// never writes a chunk without messages either. Registering them with the first message
    /// puts them in the same chunk as that message. A part that never gets a message
    /// registers them in [`Self::finish`] instead (its one chunk then has no message).
    #[inline]
    fn ensure_channels(&mut self) -> Result<(), RecordError> {
        if self.channels_written {
            return Ok(());
        }
        self.write_channels()
    }

    #[cold]
    fn write_channels(&mut self) -> Result<(), RecordError> {
        let Some(mut mcap) = self.mcap.take() else {
            return Err(RecordError::InvalidRequest(
                "recording writer already failed".into(),
            ));
        };
        let meta = schema::channel_metadata();
        let register = |mcap: &mut mcap::Writer<Tracked<W>>,
                        topic: &str,
                        name: &str,
                        text: &str|
         -> Result<u16, mcap::McapError> {
            let schema = mcap.add_schema(name, SCHEMA_ENCODING, text.as_bytes())?;
            mcap.add_channel(schema, topic, MESSAGE_ENCODING, &meta)
        };
        let mut registered = || -> Result<(), mcap::McapError> {
            for (i, (topic, name)) in STD_CHANNELS.iter().enumerate() {
                let text = schema::schema_text(name).expect("standard schemas are known");
                self.std_ids[i] = register(&mut mcap, topic, name, text)?;
            }
            for (topic, name, text) in &self.extra_defs {
                let id = register(&mut mcap, topic, name, text)?;
                if let Some(entry) = self.extra_ids.get_mut(topic) {
                    entry.0 = id;
                }
            }
            Ok(())
        };
        let result = registered();
        self.mcap = Some(mcap);
        result.map_err(|e| self.mcap_err(e))?;
        self.channels_written = true;
        Ok(())
    }

    #[inline]
    fn write_on(&mut self, channel_id: u16, log_time: TimestampNs) -> Result<(), RecordError> {
        let idx = channel_id as usize;
        if self.sequences.len() <= idx {
            self.sequences.resize(idx + 1, 0);
        }
        let seq = self.sequences[idx];
        self.sequences[idx] = seq.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: seq,
            log_time: log_time.0,
            publish_time: log_time.0,
        };
        let Some(mcap) = self.mcap.as_mut() else {
            return Err(RecordError::InvalidRequest(
                "recording writer already failed".into(),
            ));
        };
        if let Err(e) = mcap.write_to_known_channel(&header, &self.buf) {
            return Err(self.mcap_err(e));
        }
        self.after_write(log_time)
    }

    #[inline]
    fn after_write(&mut self, log_time: TimestampNs) -> Result<(), RecordError> {
        let t = log_time.0;
        let interval_ns = self.options.flush_interval.as_nanos() as u64;
        let last = *self.last_flush_log.get_or_insert(t);
        let part_start = *self.part_start_log.get_or_insert(t);
        let mut due = t.saturating_sub(last) >= interval_ns;
        if !due && self.options.flush_on_wall_clock {
            due = self.last_flush_wall.elapsed() >= self.options.flush_interval;
        }
        if due {
            self.sync()?;
            self.last_flush_log = Some(t);
        }
        if let (Some(split), true) = (self.options.split, self.part_factory.is_some()) {
            let by_time = split
                .max_duration
                .is_some_and(|d| t.saturating_sub(part_start) >= d.as_nanos() as u64);
            let by_size = split
                .max_bytes
                .is_some_and(|b| self.end.load(Ordering::Relaxed) >= b);
            if by_time || by_size {
                self.next_part()?;
            }
        }
        Ok(())
    }

    fn close_current(&mut self) -> Result<(), RecordError> {
        if self.mcap.is_none() {
            return Ok(());
        }
        // A part without any message still lists every channel.
        self.ensure_channels()?;
        let Some(mut mcap) = self.mcap.take() else {
            return Ok(());
        };
        mcap.finish().map_err(|e| self.mcap_err(e))?;
        let mut w = mcap.into_inner().inner;
        w.flush()
            .map_err(|e| RecordError::io(format!("flush {}", self.path.display()), e))?;
        if let Some(f) = self.sync_file.take() {
            f.sync_all()
                .map_err(|e| RecordError::io(format!("fsync {}", self.path.display()), e))?;
        }
        Ok(())
    }

    fn next_part(&mut self) -> Result<(), RecordError> {
        self.close_current()?;
        self.part_index += 1;
        let factory = self
            .part_factory
            .as_mut()
            .expect("next_part is only called with a part factory");
        let (w, sync, path) = factory(self.part_index)?;
        self.sync_file = sync;
        self.path = path.clone();
        self.paths.push(path);
        self.part_start_log = None;
        self.start_part(w)
    }

    /// Write one raw IMU sample to `/imu1/data_raw` or `/imu2/data_raw`.
    #[inline]
    pub fn write_imu(
        &mut self,
        imu: ImuId,
        s: &ImuSample,
        log_time: TimestampNs,
    ) -> Result<(), RecordError> {
        msg::encode_imu(&mut self.buf, imu, s);
        let which = match imu {
            ImuId::Imu1 => Std::Imu1,
            ImuId::Imu2 => Std::Imu2,
        };
        self.ensure_channels()?;
        self.write_on(self.std_ids[which as usize], log_time)
    }

    /// Write one encoder sample to `/encoder`.
    pub fn write_encoder(
        &mut self,
        s: &EncoderSample,
        log_time: TimestampNs,
    ) -> Result<(), RecordError> {
        msg::encode_encoder(&mut self.buf, s);
        self.ensure_channels()?;
        self.write_on(self.std_ids[Std::Encoder as usize], log_time)
    }

    /// Write one platform state to `/platforms`.
    pub fn write_platforms(
        &mut self,
        s: &PlatformSample,
        log_time: TimestampNs,
    ) -> Result<(), RecordError> {
        msg::encode_platforms(&mut self.buf, s);
        self.ensure_channels()?;
        self.write_on(self.std_ids[Std::Platforms as usize], log_time)
    }

    /// Write one control-point mark to `/control_point`.
    pub fn write_control_point(
        &mut self,
        s: &ControlPointMark,
        log_time: TimestampNs,
    ) -> Result<(), RecordError> {
        msg::encode_control_point(&mut self.buf, s);
        self.ensure_channels()?;
        self.write_on(self.std_ids[Std::ControlPoint as usize], log_time)
    }

    /// Write an already CDR-encoded message (encapsulation header included) to `topic`. The
    /// channel is created on first use; a later call with another schema for the same topic is
    /// refused. Standard topics accept only their own schema.
    pub fn write_message(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema_text: &str,
        cdr: &[u8],
        log_time: TimestampNs,
    ) -> Result<(), RecordError> {
        self.ensure_channels()?;
        if let Some(i) = STD_CHANNELS.iter().position(|(t, _)| *t == topic) {
            if STD_CHANNELS[i].1 != schema_name {
                return Err(RecordError::InvalidRequest(format!(
                    "topic {topic} carries {}, not {schema_name}",
                    STD_CHANNELS[i].1
                )));
            }
            self.buf.clear();
            self.buf.extend_from_slice(cdr);
            return self.write_on(self.std_ids[i], log_time);
        }
        let id = match self.extra_ids.get(topic) {
            Some((id, name)) if name == schema_name => *id,
            Some((_, name)) => {
                return Err(RecordError::InvalidRequest(format!(
                    "topic {topic} already carries {name}, not {schema_name}"
                )))
            }
            None => {
                let Some(mcap) = self.mcap.as_mut() else {
                    return Err(RecordError::InvalidRequest(
                        "recording writer already failed".into(),
                    ));
                };
                let registered = mcap
                    .add_schema(schema_name, SCHEMA_ENCODING, schema_text.as_bytes())
                    .and_then(|s| {
                        mcap.add_channel(s, topic, MESSAGE_ENCODING, &schema::channel_metadata())
                    });
                let id = registered.map_err(|e| self.mcap_err(e))?;
                self.extra_ids
                    .insert(topic.to_string(), (id, schema_name.to_string()));
                self.extra_defs.push((
                    topic.to_string(),
                    schema_name.to_string(),
                    schema_text.to_string(),
                ));
                id
            }
        };
        self.buf.clear();
        self.buf.extend_from_slice(cdr);
        self.write_on(id, log_time)
    }

    /// Write a metadata record (e.g. [`crate::run::RUN_METADATA_NAME`]) into the current
    /// file; it is indexed in the summary like `rims.setup`.
    pub fn write_metadata(
        &mut self,
        name: &str,
        metadata: BTreeMap<String, String>,
    ) -> Result<(), RecordError> {
        let Some(mcap) = self.mcap.as_mut() else {
            return Err(RecordError::InvalidRequest(
                "recording writer already failed".into(),
            ));
        };
        let written = mcap.write_metadata(&mcap::records::Metadata {
            name: name.to_string(),
            metadata,
        });
        written.map_err(|e| self.mcap_err(e))
    }

    /// Close the current chunk, flush and `fsync` now (also done automatically per
    /// [`WriterOptions::flush_interval`]).
    pub fn sync(&mut self) -> Result<(), RecordError> {
        if let Some(mcap) = self.mcap.as_mut() {
            if let Err(e) = mcap.flush() {
                return Err(self.mcap_err(e));
            }
        }
        if let Some(f) = &self.sync_file {
            f.sync_data()
                .map_err(|e| RecordError::io(format!("fsync {}", self.path.display()), e))?;
        }
        self.last_flush_wall = Instant::now();
        Ok(())
    }

    /// The files written so far (one unless splitting; empty path for [`RecordingWriter::new`]).
    pub fn paths(&self) -> &[PathBuf] {
        &self.paths
    }

    /// Write the summary and index, flush and `fsync`.
    pub fn finish(mut self) -> Result<(), RecordError> {
        self.close_current()
    }

    /// Finish and hand back the stream (for [`RecordingWriter::new`] on in-memory buffers).
    pub fn into_inner(mut self) -> Result<W, RecordError> {
        if self.mcap.is_some() {
            self.ensure_channels()?;
        }
        let Some(mut mcap) = self.mcap.take() else {
            return Err(RecordError::InvalidRequest(
                "recording writer already failed".into(),
            ));
        };
        mcap.finish().map_err(|e| self.mcap_err(e))?;
        let mut w = mcap.into_inner().inner;
        w.flush()
            .map_err(|e| RecordError::io("flush recording", e))?;
        Ok(w)
    }
}
