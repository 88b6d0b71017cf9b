//! The tolerant streaming reader.
//!
//! It reads the file front to back, using the mcap crate's sans-IO
//! [`mcap::sans_io::LinearReader`] for record framing and decompressing each chunk whole into
//! a reused buffer, so at most one chunk is in memory. The summary section, when present, is
//! used only for an early check of the channels; a file without footer or summary (the
//! recorder lost power) is read the same way, and a file whose last chunk is cut off yields
//! every message of the complete chunks, then a warning ([`RecordingReader::warnings`]) says
//! how many bytes at the end could not be read.

use crate::error::RecordError;
use crate::msg;
use crate::schema::*;
use mcap::records::op;
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use rims_core::sample::{ControlPointMark, EncoderSample, ImuId, ImuSample, PlatformSample};
use rims_core::setup::{ParsedSetup, Setup};
use rims_core::time::TimestampNs;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";
/// Footer record (9 + 20 bytes) plus the end magic.
const FOOTER_AND_MAGIC_LEN: u64 = 9 + 20 + 8;
/// Largest summary section the reader will load for the early channel check.
const MAX_SUMMARY_BYTES: u64 = 64 << 20;
/// Largest non-chunk record accepted (guards against a corrupt length).
const MAX_RECORD_BYTES: usize = 256 << 20;
const READ_SIZE: usize = 256 << 10;

/// One decoded message, in file order.
#[derive(Clone, Debug, PartialEq)]
pub enum Record {
    /// A raw IMU measurement (`sample.t` is `header.stamp`).
    Imu {
        /// Which IMU (from the topic).
        imu: ImuId,
        /// The sample.
        sample: ImuSample,
        /// MCAP log time (when it was received).
        log_time: TimestampNs,
    },
    /// A wheel-encoder count.
    Encoder {
        /// The sample.
        sample: EncoderSample,
        /// MCAP log time.
        log_time: TimestampNs,
    },
    /// The platforms' state.
    Platforms {
        /// The sample.
        sample: PlatformSample,
        /// MCAP log time.
        log_time: TimestampNs,
    },
    /// A control-point mark.
    ControlPoint {
        /// The mark.
        sample: ControlPointMark,
        /// MCAP log time.
        log_time: TimestampNs,
    },
    /// A message on any other channel (use [`RecordingReader::next_raw`] for its bytes).
    Other {
        /// The topic.
        topic: String,
        /// MCAP log time.
        log_time: TimestampNs,
    },
}

impl Record {
    /// The MCAP log time of the message.
    pub fn log_time(&self) -> TimestampNs {
        match self {
            Record::Imu { log_time, .. }
            | Record::Encoder { log_time, .. }
            | Record::Platforms { log_time, .. }
            | Record::ControlPoint { log_time, .. }
            | Record::Other { log_time, .. } => *log_time,
        }
    }
}

/// What a channel carries, as far as this crate knows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ChannelKind {
    /// `/imu1/data_raw` or `/imu2/data_raw`.
    Imu(ImuId),
    /// `/encoder`.
    Encoder,
    /// `/platforms`.
    Platforms,
    /// `/control_point`.
    ControlPoint,
    /// `/nav/pose` or `/nav/rims_pair/pose` (`geometry_msgs/msg/PoseStamped`).
    NavPose,
    /// `/nav/rotation_rate` (`rims_msgs/msg/RotationRate`).
    RotationRate,
    /// Anything else.
    Other,
}

impl ChannelKind {
    /// What a topic carries.
    pub fn of_topic(topic: &str) -> ChannelKind {
        match topic {
            TOPIC_IMU1 => ChannelKind::Imu(ImuId::Imu1),
            TOPIC_IMU2 => ChannelKind::Imu(ImuId::Imu2),
            TOPIC_ENCODER => ChannelKind::Encoder,
            TOPIC_PLATFORMS => ChannelKind::Platforms,
            TOPIC_CONTROL_POINT => ChannelKind::ControlPoint,
            TOPIC_NAV_POSE | TOPIC_NAV_PAIR_POSE => ChannelKind::NavPose,
            TOPIC_NAV_ROTATION_RATE => ChannelKind::RotationRate,
            _ => ChannelKind::Other,
        }
    }
}

/// A channel of the recording.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ChannelInfo {
    /// MCAP channel id.
    pub id: u16,
    /// Topic name.
    pub topic: String,
    /// Schema name (`sensor_msgs/msg/Imu`), empty without schema.
    pub schema_name: String,
    /// Schema encoding (`ros2msg`).
    pub schema_encoding: String,
    /// Schema text.
    pub schema_text: String,
    /// Message encoding (`cdr`).
    pub message_encoding: String,
    /// The channel's metadata (`offered_qos_profiles` in RIMS recordings).
    pub metadata: BTreeMap<String, String>,
    /// What it carries.
    pub kind: ChannelKind,
}

/// A message as stored: its channel and CDR bytes (encapsulation header included).
#[derive(Debug)]
pub struct RawMessage<'a> {
    /// The channel.
    pub channel: &'a ChannelInfo,
    /// Position of the channel in [`RecordingReader::channels`].
    pub channel_index: usize,
    /// MCAP log time.
    pub log_time: TimestampNs,
    /// MCAP publish time.
    pub publish_time: TimestampNs,
    /// Per-channel sequence number as written.
    pub sequence: u32,
    /// The CDR message.
    pub data: &'a [u8],
}

impl RawMessage<'_> {
    /// Decode a standard message into a [`Record`]; `Other` for anything else.
    pub fn decode(&self) -> Result<Record, RecordError> {
        decode_record(self.channel, self.log_time, self.data)
    }
}

/// Reader settings.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ReadOptions {
    /// Topics that must be present ([`RecordError::MissingChannel`] otherwise). Defaults to
    /// [`REQUIRED_TOPICS`]; empty to inspect any MCAP file.
    pub required_topics: Vec<String>,
}

impl Default for ReadOptions {
    fn default() -> Self {
        Self {
            required_topics: REQUIRED_TOPICS.iter().map(|s| s.to_string()).collect(),
        }
    }
}

impl ReadOptions {
    /// No required channels (for inspection and export).
    pub fn lenient() -> Self {
        Self {
            required_topics: Vec::new(),
        }
    }
}

/// Counts and times from the file's summary section, when it has one.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SummaryStats {
    /// Messages in the file.
    pub message_count: u64,
    /// Earliest log time.
    pub message_start_time: TimestampNs,
    /// Latest log time.
    pub message_end_time: TimestampNs,
    /// Chunks in the file.
    pub chunk_count: u32,
    /// Messages per topic.
    pub per_topic: Vec<(String, u64)>,
}

enum Dispatch<T> {
    Out(T),
    Skip,
    Err(RecordError),
}

/// Largest uncompressed chunk accepted.
const MAX_CHUNK_BYTES: u64 = 1 << 30;

/// Decompress a chunk record's content into `buf` (reused), checking its CRC. Returns the
/// content length, or why the chunk cannot be used.
pub(crate) fn load_chunk(
    record: &[u8],
    buf: &mut Vec<u8>,
    zstd_ctx: &mut Option<zstd::bulk::Decompressor<'static>>,
) -> Result<usize, String> {
    let Ok(mcap::records::Record::Chunk { header, data }) = mcap::parse_record(op::CHUNK, record)
    else {
        return Err("malformed chunk header".into());
    };
    if header.uncompressed_size > MAX_CHUNK_BYTES {
        return Err(format!(
            "uncompressed size {} is implausible",
            header.uncompressed_size
        ));
    }
    let size = header.uncompressed_size as usize;
    // the buffer only grows (no zeroing per chunk): every byte up to `size` is written below
    if buf.len() < size {
        buf.resize(size, 0);
    }
    let buf = &mut buf[..size];
    match header.compression.as_str() {
        "" => {
            if data.len() != size {
                return Err("size mismatch".into());
            }
            buf.copy_from_slice(&data);
        }
        // the chunk's CRC-32 below covers the same bytes as the frame's xxHash checksums
        "lz4" => lz4_frame_into(&data, buf, header.uncompressed_crc != 0)?,
        "zstd" => {
            if zstd_ctx.is_none() {
                *zstd_ctx = Some(zstd::bulk::Decompressor::new().map_err(|e| e.to_string())?);
            }
            let ctx = zstd_ctx.as_mut().expect("just created");
            let n = ctx
                .decompress_to_buffer(&data[..], &mut buf[..])
                .map_err(|e| format!("zstd: {e}"))?;
            if n != size {
                return Err(format!("zstd: {n} bytes instead of {size}"));
            }
        }
        other => return Err(format!("unsupported compression `{other}`")),
    }
    if header.uncompressed_crc != 0 {
        let crc = crc32fast::hash(buf);
        if crc != header.uncompressed_crc {
            return Err(format!(
                "CRC mismatch (stored {:08x}, computed {crc:08x})",
                header.uncompressed_crc
            ));
        }
    }
    Ok(size)
}

/// The message time range in a chunk record's header (zeros when it cannot be read).
fn chunk_times(record: &[u8]) -> (u64, u64) {
    let word = |i: usize| {
        record
            .get(i..i + 8)
            .map_or(0, |b| u64::from_le_bytes(b.try_into().expect("8 bytes")))
    };
    (word(0), word(8))
}

/// Decompress one LZ4 frame whole into `dst`, which must be exactly its decompressed size:
/// one `LZ4F_decompress` call sequence straight into the chunk buffer (no intermediate
/// copies). With `skip_checksums` the frame's own xxHash checksums are not computed — the
/// caller verifies the chunk's CRC-32 over the same bytes instead.
#[allow(unsafe_code)]
fn lz4_frame_into(src: &[u8], dst: &mut [u8], skip_checksums: bool) -> Result<(), String> {
    use lz4::liblz4::{
        LZ4FDecompressOptions, LZ4FDecompressionContext, LZ4F_createDecompressionContext,
        LZ4F_decompress, LZ4F_freeDecompressionContext, LZ4F_getErrorName, LZ4F_isError,
        LZ4F_VERSION,
    };
    fn check(code: usize) -> Result<usize, String> {
        // SAFETY: LZ4F_isError/LZ4F_getErrorName take any code; the name is a static
        // NUL-terminated string owned by liblz4.
        unsafe {
            if LZ4F_isError(code) != 0 {
                let name = std::ffi::CStr::from_ptr(LZ4F_getErrorName(code));
                return Err(format!("lz4: {}", name.to_string_lossy()));
            }
        }
        Ok(code)
    }
    struct Ctx(LZ4FDecompressionContext);
    impl Drop for Ctx {
        fn drop(&mut self) {
            // SAFETY: the context was created by LZ4F_createDecompressionContext and is freed
            // once, here.
            unsafe {
                LZ4F_freeDecompressionContext(LZ4FDecompressionContext(self.0 .0));
            }
        }
    }
    let mut raw = LZ4FDecompressionContext(std::ptr::null_mut());
    // SAFETY: `raw` is a valid out-pointer for the new context.
    check(unsafe { LZ4F_createDecompressionContext(&mut raw, LZ4F_VERSION) })?;
    let ctx = Ctx(raw);
    let opts = LZ4FDecompressOptions {
        // the whole frame goes into one contiguous buffer: earlier output stays in place
        stable_dst: 1,
        // reserved[0] is `skipChecksums` in liblz4 ≥ 1.9.4 (lz4-sys bundles 1.10)
        reserved: [u32::from(skip_checksums), 0, 0],
    };
    let (mut read, mut written) = (0usize, 0usize);
    loop {
        let mut src_size = src.len() - read;
        let mut dst_size = dst.len() - written;
        // SAFETY: the pointers and sizes describe the unread part of `src` and the unwritten
        // part of `dst`; liblz4 reads/writes at most `src_size`/`dst_size` bytes and reports
        // how many it used.
        let hint = check(unsafe {
            LZ4F_decompress(
                LZ4FDecompressionContext(ctx.0 .0),
                dst.as_mut_ptr().add(written),
                &mut dst_size,
                src.as_ptr().add(read),
                &mut src_size,
                &opts,
            )
        })?;
        read += src_size;
        written += dst_size;
        if hint == 0 {
            break;
        }
        if src_size == 0 && dst_size == 0 {
            return Err(if read >= src.len() {
                "lz4: truncated frame".into()
            } else {
                "lz4: frame larger than the chunk's uncompressed size".into()
            });
        }
    }
    if written != dst.len() {
        return Err(format!("lz4: {written} bytes instead of {}", dst.len()));
    }
    Ok(())
}

struct Pending {
    channel_id: u16,
    log_time: u64,
    publish_time: u64,
    sequence: u32,
    data: Vec<u8>,
}

/// Streaming reader of a RIMS recording. Iterate it for decoded [`Record`]s in file order.
///
/// ```no_run
/// use rims_record::{RecordingReader, Record};
/// let mut reader = RecordingReader::open(std::path::Path::new("run.mcap"))?;
/// let setup = reader.setup()?; // the rig description embedded in the recording
/// for record in reader.by_ref() {
///     if let Record::Imu { imu, sample, .. } = record? {
///         let _ = (imu, sample.gyro_body_rad_s);
///     }
/// }
/// for w in reader.warnings() {
///     eprintln!("warning: {w}");
/// }
/// # Ok::<(), rims_record::RecordError>(())
/// ```
pub struct RecordingReader {
    path: PathBuf,
    file: File,
    file_len: u64,
    linear: LinearReader,
    schemas: Vec<Option<(String, String, String)>>,
    /// Indexed by channel id.
    by_id: Vec<Option<usize>>,
    channels: Vec<ChannelInfo>,
    setup_toml: Option<String>,
    run_metadata: Option<std::collections::BTreeMap<String, String>>,
    summary: Option<SummaryStats>,
    options: ReadOptions,
    warnings: Vec<String>,
    pending: Option<Pending>,
    raw_buf: Vec<u8>,
    chunk_buf: Vec<u8>,
    chunk_pos: usize,
    chunk_len: usize,
    chunks_read: u64,
    zstd: Option<zstd::bulk::Decompressor<'static>>,
    messages_read: u64,
    last_log_time: Option<u64>,
    first_log_time: Option<u64>,
    dispatched: u64,
    done: bool,
    final_check_done: bool,
    profile: Option<String>,
    metadata_records: Vec<mcap::records::Metadata>,
    in_summary: bool,
    skipped_chunks: Vec<SkippedChunk>,
    /// The summary's chunk index records, in file order (empty without a summary).
    chunk_index: Vec<mcap::records::ChunkIndex>,
}

/// What [`RecordingReader::into_parts`] hands over.
pub(crate) struct ReaderParts {
    pub(crate) path: PathBuf,
    pub(crate) file: File,
    pub(crate) file_len: u64,
    pub(crate) channels: Vec<ChannelInfo>,
    pub(crate) setup_toml: Option<String>,
    pub(crate) chunk_index: Vec<mcap::records::ChunkIndex>,
    pub(crate) summary: Option<SummaryStats>,
    pub(crate) warnings: Vec<String>,
}

/// A chunk the reader could not use (bad CRC, undecodable compression…), as far as its header
/// tells.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SkippedChunk {
    /// Earliest log time of its messages (0 when the header is unreadable).
    pub message_start_time: TimestampNs,
    /// Latest log time of its messages (0 when the header is unreadable).
    pub message_end_time: TimestampNs,
    /// Size of the chunk record in bytes.
    pub bytes: u64,
    /// Why it was skipped.
    pub reason: String,
}

impl RecordingReader {
    /// Open a recording, requiring the channels in [`REQUIRED_TOPICS`].
    pub fn open(path: &Path) -> Result<RecordingReader, RecordError> {
        Self::open_with(path, ReadOptions::default())
    }

    /// Open a recording with explicit [`ReadOptions`].
    pub fn open_with(path: &Path, options: ReadOptions) -> Result<RecordingReader, RecordError> {
        let mut file =
            File::open(path).map_err(|e| RecordError::io(format!("open {}", path.display()), e))?;
        let meta = file
            .metadata()
            .map_err(|e| RecordError::io(format!("stat {}", path.display()), e))?;
        if meta.is_dir() {
            return Err(RecordError::NotMcap {
                path: path.into(),
                reason: "it is a directory".into(),
            });
        }
        let file_len = meta.len();
        let mut head = [0u8; 8];
        let n = read_up_to(&mut file, &mut head)
            .map_err(|e| RecordError::io(format!("read {}", path.display()), e))?;
        if n < 8 || &head != MAGIC {
            let reason = if n == 0 {
                "the file is empty".to_string()
            } else {
                format!(
                    "it starts with {:02x?} instead of the MCAP magic 89 4d 43 41 50 30 0d 0a",
                    &head[..n]
                )
            };
            return Err(RecordError::NotMcap {
                path: path.into(),
                reason,
            });
        }
        let mut reader = RecordingReader {
            path: path.into(),
            file,
            file_len,
            linear: LinearReader::new_with_options(
                LinearReaderOptions::default()
                    .with_emit_chunks(true)
                    .with_record_length_limit(MAX_RECORD_BYTES),
            ),
            schemas: Vec::new(),
            by_id: Vec::new(),
            channels: Vec::new(),
            setup_toml: None,
            run_metadata: None,
            summary: None,
            options,
            warnings: Vec::new(),
            pending: None,
            raw_buf: Vec::new(),
            chunk_buf: Vec::new(),
            chunk_pos: 0,
            chunk_len: 0,
            chunks_read: 0,
            zstd: None,
            messages_read: 0,
            last_log_time: None,
            first_log_time: None,
            dispatched: 0,
            done: false,
            final_check_done: false,
            profile: None,
            metadata_records: Vec::new(),
            in_summary: false,
            skipped_chunks: Vec::new(),
            chunk_index: Vec::new(),
        };
        // The summary (if the recording was finished) tells the channels up front.
        reader.read_summary();
        reader
            .file
            .seek(SeekFrom::Start(0))
            .map_err(|e| RecordError::io(format!("seek {}", path.display()), e))?;
        // Read up to the first message: schemas, channels and the setup come before it.
        let first = reader.advance(|_, h, data| {
            Some(Pending {
                channel_id: h.channel_id,
                log_time: h.log_time,
                publish_time: h.publish_time,
                sequence: h.sequence,
                data: data.to_vec(),
            })
        });
        match first {
            Some(Ok(p)) => reader.pending = Some(p),
            Some(Err(e)) => return Err(e),
            None => {}
        }
        if reader.summary.is_some() || reader.done {
            reader.check_required()?;
            reader.final_check_done = reader.done;
        }
        Ok(reader)
    }

    /// The file being read.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The embedded `setup.toml` text, once seen (our writer puts it before the first message).
    pub fn setup_toml(&self) -> Option<&str> {
        self.setup_toml.as_deref()
    }

    /// The file's `rims.run` record as read so far (the last one wins: a cleanly closed part
    /// has `complete = true`); `None` when there was none (a file not written by the daemon).
    pub fn run_record(&self) -> Option<Result<crate::run::RunRecord, crate::run::RunRecordError>> {
        self.run_metadata
            .as_ref()
            .map(crate::run::RunRecord::from_metadata)
    }

    /// The embedded setup, parsed and validated.
    pub fn setup(&self) -> Result<ParsedSetup, RecordError> {
        let text = self.setup_toml().ok_or(RecordError::MissingSetup)?;
        Ok(Setup::from_toml_str(text)?)
    }

    /// The channels seen so far (all of them once the summary was read or iteration ended).
    pub fn channels(&self) -> &[ChannelInfo] {
        &self.channels
    }

    /// Counts from the summary section, if the file has one.
    pub fn summary(&self) -> Option<&SummaryStats> {
        self.summary.as_ref()
    }

    /// Problems that did not stop reading (truncated tail, damaged chunk, unknown keys…).
    pub fn warnings(&self) -> Vec<String> {
        self.warnings.clone()
    }

    /// Messages returned so far.
    pub fn messages_read(&self) -> u64 {
        self.messages_read
    }

    /// The MCAP profile named by the file's header, once read.
    pub fn profile(&self) -> Option<&str> {
        self.profile.as_deref()
    }

    /// Every metadata record met so far in the data section (`rims.setup`, `rims.run`, …), in
    /// file order.
    pub fn metadata_records(&self) -> &[mcap::records::Metadata] {
        &self.metadata_records
    }

    /// The schema with MCAP id `id` (name, encoding, text), once seen.
    pub(crate) fn schema(&self, id: u16) -> Option<&(String, String, String)> {
        self.schemas.get(id as usize).and_then(Option::as_ref)
    }

    /// Hand over what [`crate::chunks::ChunkedReader`] needs: the file, the channels, the
    /// setup text and the warnings so far.
    pub(crate) fn into_parts(self) -> ReaderParts {
        ReaderParts {
            path: self.path,
            file: self.file,
            file_len: self.file_len,
            channels: self.channels,
            setup_toml: self.setup_toml,
            chunk_index: self.chunk_index,
            summary: self.summary,
            warnings: self.warnings,
        }
    }

    /// Chunks skipped so far because they could not be used.
    pub fn skipped_chunks(&self) -> &[SkippedChunk] {
        &self.skipped_chunks
    }

    /// The next message as stored (channel and CDR bytes), in file order.
    pub fn next_raw(&mut self) -> Option<Result<RawMessage<'_>, RecordError>> {
        let mut buf = std::mem::take(&mut self.raw_buf);
        let got = if let Some(p) = self.pending.take() {
            buf.clear();
            buf.extend_from_slice(&p.data);
            Some(Ok((p.channel_id, p.log_time, p.publish_time, p.sequence)))
        } else {
            self.advance(|_, h, data| {
                buf.clear();
                buf.extend_from_slice(data);
                Some((h.channel_id, h.log_time, h.publish_time, h.sequence))
            })
        };
        self.raw_buf = buf;
        match got {
            None => self.final_check().map(Err),
            Some(Err(e)) => Some(Err(e)),
            Some(Ok((channel_id, log_time, publish_time, sequence))) => {
                self.messages_read += 1;
                let idx = self.by_id[channel_id as usize].expect("advance checks the channel");
                Some(Ok(RawMessage {
                    channel: &self.channels[idx],
                    channel_index: idx,
                    log_time: TimestampNs(log_time),
                    publish_time: TimestampNs(publish_time),
                    sequence,
                    data: &self.raw_buf,
                }))
            }
        }
    }

    fn final_check(&mut self) -> Option<RecordError> {
        if self.final_check_done {
            return None;
        }
        self.final_check_done = true;
        self.check_required().err()
    }

    fn check_required(&self) -> Result<(), RecordError> {
        for topic in &self.options.required_topics {
            if !self.channels.iter().any(|c| &c.topic == topic) {
                let present: Vec<&str> = self.channels.iter().map(|c| c.topic.as_str()).collect();
                return Err(RecordError::MissingChannel {
                    topic: topic.clone(),
                    present: if present.is_empty() {
                        "none".into()
                    } else {
                        present.join(", ")
                    },
                });
            }
        }
        Ok(())
    }

    /// Drive the linear reader to the next message and hand it to `f`. Chunks are
    /// decompressed whole into a reused buffer and their records parsed in place.
    fn advance<T>(
        &mut self,
        mut f: impl FnMut(&ChannelInfo, &mcap::records::MessageHeader, &[u8]) -> Option<T>,
    ) -> Option<Result<T, RecordError>> {
        loop {
            // Records inside the current chunk first.
            if self.chunk_pos < self.chunk_len {
                let rest = &self.chunk_buf[self.chunk_pos..self.chunk_len];
                let len = if rest.len() >= 9 {
                    u64::from_le_bytes(rest[1..9].try_into().unwrap())
                } else {
                    u64::MAX
                };
                if len > (rest.len() - rest.len().min(9)) as u64 {
                    self.warnings.push(format!(
                        "a chunk's content is malformed (record at byte {} of {}); rest of \
                         the chunk skipped",
                        self.chunk_pos, self.chunk_len
                    ));
                    self.chunk_pos = self.chunk_len;
                    continue;
                }
                let opcode = rest[0];
                let start = self.chunk_pos + 9;
                let end = start + len as usize;
                self.chunk_pos = end;
                match opcode {
                    op::MESSAGE => match self.dispatch(start, end, &mut f) {
                        Dispatch::Out(out) => return Some(Ok(out)),
                        Dispatch::Skip => {}
                        Dispatch::Err(e) => {
                            self.done = true;
                            return Some(Err(e));
                        }
                    },
                    op::SCHEMA | op::CHANNEL | op::METADATA => {
                        let parsed = mcap::parse_record(opcode, &self.chunk_buf[start..end])
                            .map(|r| r.into_owned());
                        match parsed {
                            Ok(r) => {
                                if let Err(e) = self.handle_record(r) {
                                    self.done = true;
                                    return Some(Err(e));
                                }
                            }
                            Err(e) => self
                                .warnings
                                .push(format!("a damaged record inside a chunk was skipped: {e}")),
                        }
                    }
                    _ => {}
                }
                continue;
            }
            if self.done {
                return None;
            }
            let event = match self.linear.next_event() {
                None => {
                    self.done = true;
                    return None;
                }
                Some(Err(e)) => {
                    self.done = true;
                    self.note_damage(e);
                    return None;
                }
                Some(Ok(ev)) => ev,
            };
            match event {
                LinearReadEvent::ReadRequest(need) => {
                    let want = need.clamp(READ_SIZE, 16 << 20);
                    let buf = self.linear.insert(want);
                    match read_up_to(&mut self.file, buf) {
                        Ok(n) => self.linear.notify_read(n),
                        Err(e) => {
                            self.done = true;
                            return Some(Err(RecordError::io(
                                format!("read {}", self.path.display()),
                                e,
                            )));
                        }
                    }
                }
                LinearReadEvent::Record { opcode, data } => match opcode {
                    op::CHUNK => {
                        let loaded = load_chunk(data, &mut self.chunk_buf, &mut self.zstd);
                        self.chunks_read += 1;
                        match loaded {
                            Ok(n) => {
                                self.chunk_len = n;
                                self.chunk_pos = 0;
                            }
                            Err(why) => {
                                self.warnings.push(format!(
                                    "chunk {} is damaged and was skipped: {why}",
                                    self.chunks_read
                                ));
                                let (start, end) = chunk_times(data);
                                self.skipped_chunks.push(SkippedChunk {
                                    message_start_time: TimestampNs(start),
                                    message_end_time: TimestampNs(end),
                                    bytes: data.len() as u64 + 9,
                                    reason: why,
                                });
                            }
                        }
                    }
                    op::MESSAGE => {
                        // A message outside any chunk (unchunked writers).
                        self.chunk_buf.clear();
                        self.chunk_buf.extend_from_slice(data);
                        let n = self.chunk_buf.len();
                        self.chunk_len = 0;
                        self.chunk_pos = 0;
                        match self.dispatch(0, n, &mut f) {
                            Dispatch::Out(out) => return Some(Ok(out)),
                            Dispatch::Skip => {}
                            Dispatch::Err(e) => {
                                self.done = true;
                                return Some(Err(e));
                            }
                        }
                    }
                    op::SCHEMA | op::CHANNEL | op::METADATA | op::HEADER => {
                        let record = match mcap::parse_record(opcode, data) {
                            Ok(r) => r.into_owned(),
                            Err(e) => {
                                self.done = true;
                                self.note_damage(e);
                                return None;
                            }
                        };
                        if let Err(e) = self.handle_record(record) {
                            self.done = true;
                            return Some(Err(e));
                        }
                    }
                    _ => {}
                },
            }
        }
    }

    /// Hand the message record in `chunk_buf[start..end]` to `f`.
    #[inline]
    fn dispatch<T>(
        &mut self,
        start: usize,
        end: usize,
        f: &mut impl FnMut(&ChannelInfo, &mcap::records::MessageHeader, &[u8]) -> Option<T>,
    ) -> Dispatch<T> {
        let data = &self.chunk_buf[start..end];
        if data.len() < 22 {
            return Dispatch::Skip;
        }
        let header = mcap::records::MessageHeader {
            channel_id: u16::from_le_bytes([data[0], data[1]]),
            sequence: u32::from_le_bytes([data[2], data[3], data[4], data[5]]),
            log_time: u64::from_le_bytes(data[6..14].try_into().unwrap()),
            publish_time: u64::from_le_bytes(data[14..22].try_into().unwrap()),
        };
        let Some(Some(idx)) = self.by_id.get(header.channel_id as usize) else {
            return Dispatch::Err(RecordError::Mcap {
                path: self.path.clone(),
                source: mcap::McapError::UnknownChannel(header.sequence, header.channel_id),
            });
        };
        self.last_log_time = Some(header.log_time);
        self.first_log_time.get_or_insert(header.log_time);
        self.dispatched += 1;
        match f(&self.channels[*idx], &header, &data[22..]) {
            Some(out) => Dispatch::Out(out),
            None => Dispatch::Skip,
        }
    }

    fn handle_record(&mut self, record: mcap::records::Record<'static>) -> Result<(), RecordError> {
        use mcap::records::Record as R;
        if let R::Header(h) = &record {
            self.profile.get_or_insert_with(|| h.profile.clone());
        }
        if let (R::Metadata(m), false) = (&record, self.in_summary) {
            self.metadata_records.push(m.clone());
        }
        match record {
            R::Header(h) if h.profile != PROFILE => {
                let w = format!(
                    "MCAP profile is `{}`, expected `{PROFILE}`; reading anyway",
                    h.profile
                );
                if !self.warnings.contains(&w) {
                    self.warnings.push(w);
                }
            }
            R::Schema { header, data } => {
                let id = header.id as usize;
                if self.schemas.len() <= id {
                    self.schemas.resize(id + 1, None);
                }
                self.schemas[id] = Some((
                    header.name,
                    header.encoding,
                    String::from_utf8_lossy(&data).into_owned(),
                ));
            }
            R::Channel(c) => self.add_channel(c)?,
            R::Metadata(m) if m.name == crate::run::RUN_METADATA_NAME => {
                // the last one of the file counts (written again when the part closes)
                self.run_metadata = Some(m.metadata);
            }
            R::Metadata(m) if m.name == SETUP_METADATA_NAME => {
                match m.metadata.get(SETUP_METADATA_KEY) {
                    Some(text) => self.setup_toml = Some(text.clone()),
                    None => self.warnings.push(format!(
                        "metadata `{SETUP_METADATA_NAME}` has no key `{SETUP_METADATA_KEY}`"
                    )),
                }
            }
            _ => {}
        }
        Ok(())
    }

    fn add_channel(&mut self, c: mcap::records::Channel) -> Result<(), RecordError> {
        let id = c.id as usize;
        if self.by_id.get(id).copied().flatten().is_some() {
            return Ok(()); // repeated in the summary
        }
        let (schema_name, schema_encoding, schema_text) = self
            .schemas
            .get(c.schema_id as usize)
            .cloned()
            .flatten()
            .unwrap_or_default();
        let kind = ChannelKind::of_topic(&c.topic);
        if let Some(expected) = schema_name_for_topic(&c.topic) {
            let ok = schema_name == expected
                && schema_encoding == SCHEMA_ENCODING
                && c.message_encoding == MESSAGE_ENCODING;
            if !ok {
                let found = if schema_name.is_empty() {
                    format!("no schema, messages as `{}`", c.message_encoding)
                } else {
                    format!(
                        "{schema_name} as `{schema_encoding}`, messages as `{}`",
                        c.message_encoding
                    )
                };
                return Err(RecordError::WrongSchema {
                    topic: c.topic,
                    expected: format!(
                        "{expected} as `{SCHEMA_ENCODING}`, messages as `{MESSAGE_ENCODING}`"
                    ),
                    found,
                });
            }
        }
        if self.by_id.len() <= id {
            self.by_id.resize(id + 1, None);
        }
        self.by_id[id] = Some(self.channels.len());
        self.channels.push(ChannelInfo {
            id: c.id,
            topic: c.topic,
            schema_name,
            schema_encoding,
            schema_text,
            message_encoding: c.message_encoding,
            metadata: c.metadata,
            kind,
        });
        Ok(())
    }

    /// Record why reading stopped early, with how much of the file was lost.
    fn note_damage(&mut self, err: mcap::McapError) {
        let upto = match self.last_log_time {
            Some(t) => format!(
                "{} messages were read, up to log time {:.3} s after the first message",
                self.dispatched,
                t.saturating_sub(self.first_log_time.unwrap_or(t)) as f64 * 1e-9
            ),
            None => "no messages could be read".to_string(),
        };
        let msg = match scan_tail(&self.path, self.file_len) {
            Some(tail) if tail.lost_bytes > 0 => format!(
                "recording is cut off (not finished, e.g. power loss): the last {} bytes of {} \
                 ({}) are incomplete and were skipped; {upto}",
                tail.lost_bytes, self.file_len, tail.what
            ),
            _ => format!("recording is damaged ({err}); reading stopped there; {upto}"),
        };
        self.warnings.push(msg);
    }

    /// Read the summary section via the footer, if the file has one (a few small reads).
    fn read_summary(&mut self) {
        if self.file_len < 8 + FOOTER_AND_MAGIC_LEN {
            return;
        }
        let mut tail = [0u8; FOOTER_AND_MAGIC_LEN as usize];
        if self
            .file
            .seek(SeekFrom::Start(self.file_len - FOOTER_AND_MAGIC_LEN))
            .is_err()
            || read_up_to(&mut self.file, &mut tail).ok() != Some(tail.len())
        {
            return;
        }
        if &tail[29..] != MAGIC || tail[0] != op::FOOTER {
            return;
        }
        let summary_start = u64::from_le_bytes(tail[9..17].try_into().unwrap());
        let footer_start = self.file_len - FOOTER_AND_MAGIC_LEN;
        if summary_start == 0
            || summary_start >= footer_start
            || footer_start - summary_start > MAX_SUMMARY_BYTES
        {
            return;
        }
        let mut section = vec![0u8; (footer_start - summary_start) as usize];
        if self.file.seek(SeekFrom::Start(summary_start)).is_err()
            || read_up_to(&mut self.file, &mut section).ok() != Some(section.len())
        {
            return;
        }
        let mut stats = None;
        let mut metadata_offset = None;
        let mut chunk_index = Vec::new();
        let mut pos = 0usize;
        let mut records = Vec::new();
        while pos + 9 <= section.len() {
            let opcode = section[pos];
            let len = u64::from_le_bytes(section[pos + 1..pos + 9].try_into().unwrap()) as usize;
            let Some(body) = section.get(pos + 9..pos + 9 + len) else {
                break;
            };
            pos += 9 + len;
            match mcap::parse_record(opcode, body) {
                Ok(mcap::records::Record::Statistics(s)) => stats = Some(s),
                Ok(mcap::records::Record::ChunkIndex(c)) => chunk_index.push(c),
                Ok(mcap::records::Record::MetadataIndex(m)) if m.name == SETUP_METADATA_NAME => {
                    metadata_offset = Some((m.offset, m.length))
                }
                Ok(
                    r @ (mcap::records::Record::Schema { .. } | mcap::records::Record::Channel(_)),
                ) => records.push(r.into_owned()),
                Ok(_) => {}
                Err(_) => return,
            }
        }
        chunk_index.sort_by_key(|c| c.chunk_start_offset);
        self.chunk_index = chunk_index;
        self.in_summary = true;
        // Schemas first (a channel names its schema by id).
        records.sort_by_key(|r| !matches!(r, mcap::records::Record::Schema { .. }));
        for r in records {
            // A wrong schema found here is reported again (as an error) by the stream.
            let _ = self.handle_record(r);
        }
        if let Some((offset, length)) = metadata_offset {
            if length < MAX_SUMMARY_BYTES && length > 9 {
                let mut rec = vec![0u8; length as usize];
                if self.file.seek(SeekFrom::Start(offset)).is_ok()
                    && read_up_to(&mut self.file, &mut rec).ok() == Some(rec.len())
                    && rec[0] == op::METADATA
                {
                    if let Ok(r) = mcap::parse_record(op::METADATA, &rec[9..]) {
                        let _ = self.handle_record(r.into_owned());
                    }
                }
            }
        }
        self.in_summary = false;
        if let Some(s) = stats {
            let per_topic = s
                .channel_message_counts
                .iter()
                .filter_map(|(id, n)| {
                    let idx = (*self.by_id.get(*id as usize)?)?;
                    Some((self.channels[idx].topic.clone(), *n))
                })
                .collect();
            self.summary = Some(SummaryStats {
                message_count: s.message_count,
                message_start_time: TimestampNs(s.message_start_time),
                message_end_time: TimestampNs(s.message_end_time),
                chunk_count: s.chunk_count,
                per_topic,
            });
        }
        // Channels stay known; the stream skips their repeated records.
    }
}

impl Iterator for RecordingReader {
    type Item = Result<Record, RecordError>;

    fn next(&mut self) -> Option<Self::Item> {
        let out = if let Some(p) = self.pending.take() {
            let idx = self.by_id[p.channel_id as usize].expect("checked when read");
            Some(decode_record(
                &self.channels[idx],
                TimestampNs(p.log_time),
                &p.data,
            ))
        } else {
            self.advance(|c, h, data| Some(decode_record(c, TimestampNs(h.log_time), data)))
                .map(|r| r.and_then(|x| x))
        };
        match out {
            Some(r) => {
                self.messages_read += 1;
                Some(r)
            }
            None => self.final_check().map(Err),
        }
    }
}

#[inline]
pub(crate) fn decode_record(
    channel: &ChannelInfo,
    log_time: TimestampNs,
    data: &[u8],
) -> Result<Record, RecordError> {
    let wrap = |source| RecordError::Decode {
        topic: channel.topic.clone(),
        log_time_ns: log_time.0,
        source,
    };
    Ok(match channel.kind {
        ChannelKind::Imu(imu) => Record::Imu {
            imu,
            sample: msg::decode_imu(data).map_err(wrap)?.0,
            log_time,
        },
        ChannelKind::Encoder => Record::Encoder {
            sample: msg::decode_encoder(data).map_err(wrap)?,
            log_time,
        },
        ChannelKind::Platforms => Record::Platforms {
            sample: msg::decode_platforms(data).map_err(wrap)?,
            log_time,
        },
        ChannelKind::ControlPoint => Record::ControlPoint {
            sample: msg::decode_control_point(data).map_err(wrap)?,
            log_time,
        },
        ChannelKind::NavPose | ChannelKind::RotationRate | ChannelKind::Other => Record::Other {
            topic: channel.topic.clone(),
            log_time,
        },
    })
}

/// Fill `buf` as far as the file allows; returns bytes read (less than `buf.len()` at EOF).
pub(crate) fn read_up_to(file: &mut File, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match file.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}

/// Where the last complete top-level record of a file ends.
pub(crate) struct Tail {
    /// Offset of the incomplete record (the file's length for a complete file).
    pub(crate) offset: u64,
    /// Its opcode (0 when not even that is there).
    pub(crate) opcode: u8,
    /// Bytes after it (0 for a complete file).
    pub(crate) lost_bytes: u64,
    /// What the incomplete rest is.
    pub(crate) what: String,
}

/// Walk the top-level records (headers only, seeking over bodies) to find where the last
/// complete one ends.
pub(crate) fn scan_tail(path: &Path, file_len: u64) -> Option<Tail> {
    let mut f = File::open(path).ok()?;
    let mut off = 8u64;
    let mut head = [0u8; 9];
    let complete = |offset| Tail {
        offset,
        opcode: 0,
        lost_bytes: 0,
        what: String::new(),
    };
    loop {
        if off == file_len {
            return Some(complete(off));
        }
        f.seek(SeekFrom::Start(off)).ok()?;
        let n = read_up_to(&mut f, &mut head).ok()?;
        if n < 9 {
            if n == 8 && file_len - off == 8 {
                return Some(complete(off)); // end magic
            }
            return Some(Tail {
                offset: off,
                opcode: if n > 0 { head[0] } else { 0 },
                lost_bytes: file_len - off,
                what: "a partial record header".into(),
            });
        }
        let len = u64::from_le_bytes(head[1..9].try_into().unwrap());
        let end = off.checked_add(9).and_then(|x| x.checked_add(len));
        match end {
            Some(end) if end <= file_len => off = end,
            _ => {
                let what = match head[0] {
                    op::CHUNK if len == u64::MAX => "a chunk that was still being written".into(),
                    op::CHUNK => "an incomplete chunk".into(),
                    op => format!("an incomplete record, opcode 0x{op:02x}"),
                };
                return Some(Tail {
                    offset: off,
                    opcode: head[0],
                    lost_bytes: file_len - off,
                    what,
                });
            }
        }
    }
}
