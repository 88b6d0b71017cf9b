//! Recovery of a damaged recording: everything that can still be read is rewritten into a
//! complete, indexed MCAP file (summary, message indexes, statistics, chunk and metadata
//! indexes), with every metadata record (`rims.setup`, `rims.run`) and every channel's
//! metadata, and a report of what was kept and what was lost.
//!
//! What is read: every message of the complete chunks ([`crate::RecordingReader`] skips a
//! damaged chunk and stops at a cut-off or garbage tail), then, when the file ends inside a
//! chunk that was still being written (a power cut), the complete messages at the start of
//! that chunk: its compressed stream is decoded as far as it goes and the messages before the
//! cut are kept (each standard message must decode with its schema, or salvage stops there).
//! Messages keep their channel, sequence number, log time and publish time, in file order.
//!
//! ```
//! use rims_core::sample::{ImuId, ImuSample};
//! use rims_core::time::TimestampNs;
//! use rims_record::{recover, RecordingWriter, WriterOptions};
//!
//! let dir = tempfile::tempdir().unwrap();
//! let path = dir.path().join("run.mcap");
//! let mut w = RecordingWriter::create(&path, "[trolley]\n", WriterOptions::default())?;
//! for i in 0..1000u64 {
//!     let t = TimestampNs(1_765_000_000_000_000_000 + i * 10_000_000);
//!     let s = ImuSample { t, gyro_body_rad_s: [0.0; 3].into(), accel_body_m_s2: [0.0, 0.0, 9.81].into() };
//!     w.write_imu(ImuId::Imu1, &s, t)?;
//! }
//! w.finish()?;
//! let bytes = std::fs::read(&path).unwrap();
//! std::fs::write(&path, &bytes[..bytes.len() - 100]).unwrap(); // cut into the summary
//! let fixed = dir.path().join("fixed.mcap");
//! let report = recover::recover(&path, &fixed)?;
//! assert_eq!(report.messages, 1000);
//! # Ok::<(), rims_record::RecordError>(())
//! ```

use crate::error::RecordError;
use crate::reader::{
    decode_record, read_up_to, scan_tail, ChannelInfo, ChannelKind, ReadOptions, RecordingReader,
    SkippedChunk,
};
use crate::schema::PROFILE;
use mcap::records::{op, MessageHeader, Metadata};
use rims_core::time::TimestampNs;
use std::collections::HashMap;
use std::fs::File;
use std::io::{BufWriter, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

/// Largest cut-off chunk whose start is salvaged (compressed bytes read from the tail).
const MAX_TAIL_CHUNK_BYTES: u64 = 256 << 20;
/// Largest decompressed content taken from a cut-off chunk.
const MAX_TAIL_CONTENT_BYTES: u64 = 1 << 30;

/// What was recovered on one channel.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RecoveredChannel {
    /// The topic.
    pub topic: String,
    /// Messages written to the output.
    pub messages: u64,
    /// Earliest log time among them.
    pub first_log_time: Option<TimestampNs>,
    /// Latest log time among them.
    pub last_log_time: Option<TimestampNs>,
    /// Messages the input's summary counts on this channel (only when the input still has
    /// its summary): `expected - messages` were lost.
    pub expected: Option<u64>,
}

/// What [`recover`] did.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RecoveryReport {
    /// Size of the input file.
    pub input_bytes: u64,
    /// Whether the input still had its summary section.
    pub input_had_summary: bool,
    /// Messages written to the output.
    pub messages: u64,
    /// Per channel, in the input's channel order.
    pub channels: Vec<RecoveredChannel>,
    /// Metadata records copied (`rims.setup`, `rims.run`, …).
    pub metadata_records: usize,
    /// Whether a `rims.setup` record was among them.
    pub has_setup: bool,
    /// Messages salvaged from the start of a cut-off chunk at the end of the file.
    pub salvaged_from_cut_chunk: u64,
    /// Bytes at the end of the input that could not be read as complete records (the cut-off
    /// chunk, a garbage tail), 0 when the input ends cleanly.
    pub unreadable_tail_bytes: u64,
    /// What those bytes are (`a chunk that was still being written`, …).
    pub unreadable_tail: String,
    /// Chunks skipped because they were damaged, with their time ranges.
    pub skipped_chunks: Vec<SkippedChunk>,
    /// The reader's warnings.
    pub warnings: Vec<String>,
}

impl RecoveryReport {
    /// Messages known to be lost (from the input's summary), when it had one.
    pub fn known_lost(&self) -> Option<u64> {
        self.channels
            .iter()
            .map(|c| c.expected.map(|e| e.saturating_sub(c.messages)))
            .sum()
    }

    /// Earliest and latest log time recovered.
    pub fn log_time_span(&self) -> Option<(TimestampNs, TimestampNs)> {
        let first = self
            .channels
            .iter()
            .filter_map(|c| c.first_log_time)
            .min()?;
        let last = self.channels.iter().filter_map(|c| c.last_log_time).max()?;
        Some((first, last))
    }
}

/// A channel of the input, as the output needs it.
struct InChannel {
    info: ChannelInfo,
    schema: Option<(String, String, String)>,
}

fn in_channel(c: &ChannelInfo) -> InChannel {
    InChannel {
        info: c.clone(),
        schema: (!c.schema_name.is_empty() || !c.schema_text.is_empty()).then(|| {
            (
                c.schema_name.clone(),
                c.schema_encoding.clone(),
                c.schema_text.clone(),
            )
        }),
    }
}

/// The output file and the mapping of input ids to output ids.
struct Output {
    mcap: mcap::Writer<BufWriter<File>>,
    path: PathBuf,
    schemas: HashMap<(String, String, String), u16>,
    /// Input channel id → (output channel id, index into the report's channels).
    channels: HashMap<u16, (u16, usize)>,
    metadata_written: usize,
    report: RecoveryReport,
}

impl Output {
    fn err(&self, source: mcap::McapError) -> RecordError {
        RecordError::Mcap {
            path: self.path.clone(),
            source,
        }
    }

    fn channel(&mut self, c: &InChannel) -> Result<(u16, usize), RecordError> {
        if let Some(ids) = self.channels.get(&c.info.id) {
            return Ok(*ids);
        }
        let schema_id = match &c.schema {
            None => 0,
            Some(s) => match self.schemas.get(s) {
                Some(id) => *id,
                None => {
                    let id = self
                        .mcap
                        .add_schema(&s.0, &s.1, s.2.as_bytes())
                        .map_err(|e| self.err(e))?;
                    self.schemas.insert(s.clone(), id);
                    id
                }
            },
        };
        let id = self
            .mcap
            .add_channel(
                schema_id,
                &c.info.topic,
                &c.info.message_encoding,
                &c.info.metadata,
            )
            .map_err(|e| self.err(e))?;
        let index = match self
            .report
            .channels
            .iter()
            .position(|r| r.topic == c.info.topic)
        {
            Some(i) => i,
            None => {
                self.report.channels.push(RecoveredChannel {
                    topic: c.info.topic.clone(),
                    messages: 0,
                    first_log_time: None,
                    last_log_time: None,
                    expected: None,
                });
                self.report.channels.len() - 1
            }
        };
        self.channels.insert(c.info.id, (id, index));
        Ok((id, index))
    }

    fn metadata(&mut self, records: &[Metadata]) -> Result<(), RecordError> {
        for m in &records[self.metadata_written.min(records.len())..] {
            self.mcap.write_metadata(m).map_err(|e| self.err(e))?;
            self.report.metadata_records += 1;
            self.report.has_setup |= m.name == crate::schema::SETUP_METADATA_NAME;
        }
        self.metadata_written = records.len();
        Ok(())
    }

    fn message(
        &mut self,
        c: &InChannel,
        header: MessageHeader,
        data: &[u8],
    ) -> Result<(), RecordError> {
        let (id, index) = self.channel(c)?;
        let header = MessageHeader {
            channel_id: id,
            ..header
        };
        self.mcap
            .write_to_known_channel(&header, data)
            .map_err(|e| self.err(e))?;
        self.report.messages += 1;
        let r = &mut self.report.channels[index];
        r.messages += 1;
        let t = TimestampNs(header.log_time);
        r.first_log_time = Some(r.first_log_time.map_or(t, |f| f.min(t)));
        r.last_log_time = Some(r.last_log_time.map_or(t, |l| l.max(t)));
        Ok(())
    }
}

/// Rewrite what is readable of `input` into a complete, indexed recording at `output`
/// (written through a temporary file beside it, so a failure leaves no partial output).
/// Errors: the input is not MCAP at all ([`RecordError::NotMcap`]), a channel with a wrong
/// schema, or the output cannot be written.
pub fn recover(input: &Path, output: &Path) -> Result<RecoveryReport, RecordError> {
    let same = match (input.canonicalize(), output.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    };
    if same {
        return Err(RecordError::InvalidRequest(format!(
            "{}: the output must not be the input",
            output.display()
        )));
    }
    let mut reader = RecordingReader::open_with(input, ReadOptions::lenient())?;
    let input_bytes = std::fs::metadata(input)
        .map_err(|e| RecordError::io(format!("stat {}", input.display()), e))?
        .len();
    let dir = output
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = output
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "recovered.mcap".into());
    let tmp = dir.join(format!(".{name}.tmp{}", std::process::id()));
    let result = write_recovered(&mut reader, input, input_bytes, &tmp).and_then(|report| {
        std::fs::rename(&tmp, output)
            .map_err(|e| RecordError::io(format!("rename to {}", output.display()), e))?;
        Ok(report)
    });
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

fn write_recovered(
    reader: &mut RecordingReader,
    input: &Path,
    input_bytes: u64,
    tmp: &Path,
) -> Result<RecoveryReport, RecordError> {
    let file =
        File::create(tmp).map_err(|e| RecordError::io(format!("create {}", tmp.display()), e))?;
    let sync = file
        .try_clone()
        .map_err(|e| RecordError::io(format!("open {}", tmp.display()), e))?;
    let profile = reader.profile().unwrap_or(PROFILE).to_string();
    let mcap = mcap::WriteOptions::new()
        .profile(profile)
        .library(concat!(
            "rims-record ",
            env!("CARGO_PKG_VERSION"),
            " recover"
        ))
        .compression(Some(mcap::Compression::Zstd))
        .chunk_size(Some(1024 * 1024))
        .compression_threads(0)
        .create(BufWriter::with_capacity(256 * 1024, file))
        .map_err(|e| RecordError::Mcap {
            path: tmp.to_path_buf(),
            source: e,
        })?;
    let mut out = Output {
        mcap,
        path: tmp.to_path_buf(),
        schemas: HashMap::new(),
        channels: HashMap::new(),
        metadata_written: 0,
        report: RecoveryReport {
            input_bytes,
            input_had_summary: reader.summary().is_some(),
            messages: 0,
            channels: Vec::new(),
            metadata_records: 0,
            has_setup: false,
            salvaged_from_cut_chunk: 0,
            unreadable_tail_bytes: 0,
            unreadable_tail: String::new(),
            skipped_chunks: Vec::new(),
            warnings: Vec::new(),
        },
    };
    // Input channels by id, with their schemas (filled as the reader meets them).
    let mut known: HashMap<u16, InChannel> = HashMap::new();
    let mut schemas_of: HashMap<u16, (String, String, String)> = HashMap::new();
    // The setup and the channels known before the first message go first, as in the input
    // (so no chunk holds channel records alone).
    out.metadata(reader.metadata_records())?;
    for c in reader.channels() {
        let entry = known.entry(c.id).or_insert_with(|| in_channel(c));
        out.channel(entry)?;
    }
    loop {
        let next = reader.next_raw();
        let m = match next {
            None => break,
            Some(Err(RecordError::Decode { .. })) => continue,
            Some(Err(e)) => return Err(e),
            Some(Ok(m)) => m,
        };
        let header = MessageHeader {
            channel_id: m.channel.id,
            sequence: m.sequence,
            log_time: m.log_time.0,
            publish_time: m.publish_time.0,
        };
        let id = m.channel.id;
        let channel = known.entry(id).or_insert_with(|| in_channel(m.channel));
        let data = m.data;
        // `data` borrows the reader; metadata must be written before the message.
        let data = data.to_vec();
        out.metadata(reader.metadata_records())?;
        out.message(channel, header, &data)?;
    }
    out.metadata(reader.metadata_records())?;
    // Channels that carry no message are copied too.
    for c in reader.channels() {
        let entry = known.entry(c.id).or_insert_with(|| in_channel(c));
        out.channel(entry)?;
    }
    // The start of a chunk cut off by the end of the file.
    if let Some(tail) = scan_tail(input, input_bytes) {
        out.report.unreadable_tail_bytes = tail.lost_bytes;
        out.report.unreadable_tail = tail.what.clone();
        if tail.lost_bytes > 0 && tail.opcode == op::CHUNK {
            let content = cut_chunk_content(input, tail.offset, tail.lost_bytes);
            let mut pos = 0usize;
            while pos + 9 <= content.len() {
                let opcode = content[pos];
                let len = u64::from_le_bytes(content[pos + 1..pos + 9].try_into().expect("8"));
                let Some(body) = usize::try_from(len)
                    .ok()
                    .and_then(|len| content.get(pos + 9..pos + 9 + len))
                else {
                    break; // the record the cut went through
                };
                pos += 9 + body.len();
                match opcode {
                    op::SCHEMA => match mcap::parse_record(op::SCHEMA, body) {
                        Ok(mcap::records::Record::Schema { header, data }) => {
                            schemas_of.insert(
                                header.id,
                                (
                                    header.name,
                                    header.encoding,
                                    String::from_utf8_lossy(&data).into_owned(),
                                ),
                            );
                        }
                        _ => break,
                    },
                    op::CHANNEL => match mcap::parse_record(op::CHANNEL, body) {
                        Ok(mcap::records::Record::Channel(c)) => {
                            if known.contains_key(&c.id) {
                                continue;
                            }
                            let schema = schemas_of
                                .get(&c.schema_id)
                                .cloned()
                                .or_else(|| reader.schema(c.schema_id).cloned());
                            let (name, encoding) = schema
                                .as_ref()
                                .map(|s| (s.0.clone(), s.1.clone()))
                                .unwrap_or_default();
                            known.insert(
                                c.id,
                                InChannel {
                                    info: ChannelInfo {
                                        id: c.id,
                                        kind: ChannelKind::of_topic(&c.topic),
                                        topic: c.topic,
                                        schema_name: name,
                                        schema_encoding: encoding,
                                        schema_text: schema
                                            .as_ref()
                                            .map(|s| s.2.clone())
                                            .unwrap_or_default(),
                                        message_encoding: c.message_encoding,
                                        metadata: c.metadata,
                                    },
                                    schema,
                                },
                            );
                        }
                        _ => break,
                    },
                    op::MESSAGE => {
                        if body.len() < 22 {
                            break;
                        }
                        let header = MessageHeader {
                            channel_id: u16::from_le_bytes([body[0], body[1]]),
                            sequence: u32::from_le_bytes(body[2..6].try_into().expect("4")),
                            log_time: u64::from_le_bytes(body[6..14].try_into().expect("8")),
                            publish_time: u64::from_le_bytes(body[14..22].try_into().expect("8")),
                        };
                        let Some(c) = known.get(&header.channel_id) else {
                            break;
                        };
                        let data = &body[22..];
                        if c.info.kind != ChannelKind::Other
                            && decode_record(&c.info, TimestampNs(header.log_time), data).is_err()
                        {
                            break;
                        }
                        out.message(c, header, data)?;
                        out.report.salvaged_from_cut_chunk += 1;
                    }
                    _ => {}
                }
            }
        }
    }
    if let Some(summary) = reader.summary() {
        // The statistics may leave out channels without messages.
        for c in &mut out.report.channels {
            let n = summary.per_topic.iter().find(|(t, _)| *t == c.topic);
            c.expected = Some(n.map_or(0, |(_, n)| *n));
        }
    }
    out.report.skipped_chunks = reader.skipped_chunks().to_vec();
    out.report.warnings = reader.warnings();
    let Output {
        mut mcap,
        report,
        path,
        ..
    } = out;
    mcap.finish().map_err(|e| RecordError::Mcap {
        path: path.clone(),
        source: e,
    })?;
    let mut w = mcap.into_inner();
    w.flush()
        .map_err(|e| RecordError::io(format!("flush {}", path.display()), e))?;
    sync.sync_all()
        .map_err(|e| RecordError::io(format!("fsync {}", path.display()), e))?;
    Ok(report)
}

/// The decompressed content of the chunk record that starts at `offset` and is cut off by the
/// end of the file, as far as its compressed stream goes (empty when nothing is usable).
fn cut_chunk_content(path: &Path, offset: u64, available: u64) -> Vec<u8> {
    if available > MAX_TAIL_CHUNK_BYTES {
        return Vec::new();
    }
    let Ok(mut f) = File::open(path) else {
        return Vec::new();
    };
    let mut record = vec![0u8; available as usize];
    if f.seek(SeekFrom::Start(offset)).is_err()
        || read_up_to(&mut f, &mut record).ok() != Some(record.len())
    {
        return Vec::new();
    }
    // opcode, length, then the chunk header: start, end, uncompressed size, CRC, compression
    // (u32 length + bytes), records length; then the records.
    let Some(name_len) = record
        .get(37..41)
        .map(|b| u32::from_le_bytes(b.try_into().expect("4")) as usize)
    else {
        return Vec::new();
    };
    let Some(name) = record.get(41..41 + name_len) else {
        return Vec::new();
    };
    let Some(data) = record.get(41 + name_len + 8..) else {
        return Vec::new();
    };
    let mut content = Vec::new();
    // A truncated stream ends in an error; what was decoded before it is kept.
    let _ = match name {
        b"" => {
            content.extend_from_slice(data);
            Ok(0)
        }
        b"zstd" => match zstd::stream::read::Decoder::new(data) {
            Ok(d) => d.take(MAX_TAIL_CONTENT_BYTES).read_to_end(&mut content),
            Err(e) => Err(e),
        },
        b"lz4" => match lz4::Decoder::new(data) {
            Ok(d) => d.take(MAX_TAIL_CONTENT_BYTES).read_to_end(&mut content),
            Err(e) => Err(e),
        },
        _ => Ok(0),
    };
    content
}
