//! Reading a finished recording chunk by chunk, forwards or backwards, through the chunk index
//! of its summary section.
//!
//! [`crate::RecordingReader`] reads a file front to back, one message at a time, and needs no
//! index (it reads files cut by a power loss). [`ChunkedReader`] instead seeks to each chunk
//! listed in the summary's chunk index and decodes it whole, so a run can be read in reverse
//! order — what a bounded-memory offline pass needs for its backward sweeps — with memory
//! bounded by one chunk: the chunk record as stored, its decompressed content (both reused)
//! and its decoded messages (about 1 MiB uncompressed per chunk with the default
//! [`crate::WriterOptions`], some 8 000 IMU messages).
//!
//! Order: chunks in file order (forwards) or its reverse (backwards), the messages of a chunk
//! in file order or reversed. [`ChunkedReader::chunks_forward`] yields exactly the messages of
//! [`crate::RecordingReader`] in the same order, [`ChunkedReader::chunks_backward`] the same
//! messages in exactly the reverse order. RIMS writers close chunks in log-time order, so
//! that is also (reverse) time order.
//!
//! ```no_run
//! use rims_record::{ChunkedReader, Record};
//! let mut reader = ChunkedReader::open(std::path::Path::new("run.mcap"))?;
//! let mut last_t = None;
//! for chunk in reader.chunks_backward() {
//!     for record in &chunk?.records {
//!         if let Record::Imu { sample, .. } = record {
//!             last_t.get_or_insert(sample.t); // the run's last IMU sample comes first
//!         }
//!     }
//! }
//! # Ok::<(), rims_record::RecordError>(())
//! ```

use crate::error::RecordError;
use crate::reader::{decode_record, load_chunk, read_up_to, SkippedChunk};
use crate::{ChannelInfo, ReadOptions, Record, RecordingReader};
use mcap::records::op;
use rims_core::setup::{ParsedSetup, Setup};
use rims_core::time::TimestampNs;
use std::fs::File;
use std::io::{Seek, SeekFrom};
use std::path::{Path, PathBuf};

/// Largest chunk record accepted (guards against a corrupt index).
const MAX_CHUNK_RECORD_BYTES: u64 = 1 << 30;

/// One chunk as the summary's chunk index describes it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ChunkRef {
    /// Offset of the chunk record from the start of the file.
    pub offset: u64,
    /// Length of the chunk record (opcode and length prefix included), bytes.
    pub length: u64,
    /// Earliest log time of its messages.
    pub message_start_time: TimestampNs,
    /// Latest log time of its messages.
    pub message_end_time: TimestampNs,
    /// Size of its content once decompressed, bytes.
    pub uncompressed_size: u64,
}

/// The decoded messages of one chunk.
#[derive(Clone, Debug, PartialEq)]
pub struct ChunkRecords {
    /// Position of the chunk in [`ChunkedReader::chunks`].
    pub chunk: usize,
    /// Its messages, in the order of the iteration (reversed by
    /// [`ChunkedReader::chunks_backward`]).
    pub records: Vec<Record>,
}

/// Reads a finished recording chunk by chunk through its chunk index; see the
/// [module documentation](self).
pub struct ChunkedReader {
    path: PathBuf,
    file: File,
    chunks: Vec<ChunkRef>,
    channels: Vec<ChannelInfo>,
    /// Indexed by channel id: position in `channels`.
    by_id: Vec<Option<usize>>,
    setup_toml: Option<String>,
    record_buf: Vec<u8>,
    chunk_buf: Vec<u8>,
    zstd: Option<zstd::bulk::Decompressor<'static>>,
    warnings: Vec<String>,
    skipped_chunks: Vec<SkippedChunk>,
    decode_errors: u64,
}

impl ChunkedReader {
    /// Open a finished recording, requiring the channels in [`crate::schema::REQUIRED_TOPICS`].
    pub fn open(path: &Path) -> Result<ChunkedReader, RecordError> {
        Self::open_with(path, ReadOptions::default())
    }

    /// Open a finished recording with explicit [`ReadOptions`]. A file without a summary
    /// section or chunk index (cut by a power loss, or written without chunks) is refused
    /// with [`RecordError::NoChunkIndex`].
    pub fn open_with(path: &Path, options: ReadOptions) -> Result<ChunkedReader, RecordError> {
        let reader = RecordingReader::open_with(path, options)?;
        let parts = reader.into_parts();
        let no_index = |reason: &str| RecordError::NoChunkIndex {
            path: parts.path.clone(),
            reason: reason.into(),
        };
        let Some(summary) = &parts.summary else {
            return Err(no_index(
                "it has no summary section (the recording was not finished)",
            ));
        };
        if parts.chunk_index.is_empty() && summary.message_count > 0 {
            return Err(no_index(&format!(
                "its summary lists {} messages but no chunk index",
                summary.message_count
            )));
        }
        let mut chunks = Vec::with_capacity(parts.chunk_index.len());
        for c in &parts.chunk_index {
            let end = c.chunk_start_offset.checked_add(c.chunk_length);
            if c.chunk_length < 9
                || c.chunk_length > MAX_CHUNK_RECORD_BYTES
                || end.is_none_or(|e| e > parts.file_len)
            {
                return Err(no_index(&format!(
                    "its chunk index names {} bytes at offset {}, outside the file's {} bytes",
                    c.chunk_length, c.chunk_start_offset, parts.file_len
                )));
            }
            chunks.push(ChunkRef {
                offset: c.chunk_start_offset,
                length: c.chunk_length,
                message_start_time: TimestampNs(c.message_start_time),
                message_end_time: TimestampNs(c.message_end_time),
                uncompressed_size: c.uncompressed_size,
            });
        }
        let mut by_id = Vec::new();
        for (i, c) in parts.channels.iter().enumerate() {
            let id = c.id as usize;
            if by_id.len() <= id {
                by_id.resize(id + 1, None);
            }
            by_id[id] = Some(i);
        }
        Ok(ChunkedReader {
            path: parts.path,
            file: parts.file,
            chunks,
            channels: parts.channels,
            by_id,
            setup_toml: parts.setup_toml,
            record_buf: Vec::new(),
            chunk_buf: Vec::new(),
            zstd: None,
            warnings: parts.warnings,
            skipped_chunks: Vec::new(),
            decode_errors: 0,
        })
    }

    /// The file being read.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The chunks, in file order.
    pub fn chunks(&self) -> &[ChunkRef] {
        &self.chunks
    }

    /// Every channel of the recording (from its summary).
    pub fn channels(&self) -> &[ChannelInfo] {
        &self.channels
    }

    /// The embedded `setup.toml` text.
    pub fn setup_toml(&self) -> Option<&str> {
        self.setup_toml.as_deref()
    }

    /// The embedded setup, parsed and validated.
    pub fn setup(&self) -> Result<ParsedSetup, RecordError> {
        let text = self.setup_toml().ok_or(RecordError::MissingSetup)?;
        Ok(Setup::from_toml_str(text)?)
    }

    /// Problems that did not stop reading (damaged chunks skipped, …).
    pub fn warnings(&self) -> &[String] {
        &self.warnings
    }

    /// Chunks skipped so far because they could not be used (bad CRC, …).
    pub fn skipped_chunks(&self) -> &[SkippedChunk] {
        &self.skipped_chunks
    }

    /// Messages skipped so far because their body could not be decoded.
    pub fn decode_errors(&self) -> u64 {
        self.decode_errors
    }

    /// Decode the messages of chunk `index` (in file order) into `out`, which is cleared
    /// first. A chunk that cannot be used (bad CRC, undecodable compression) leaves `out`
    /// empty and is noted in [`Self::warnings`] and [`Self::skipped_chunks`], as the forward
    /// reader does; a message that cannot be decoded is counted in [`Self::decode_errors`]
    /// and skipped. Errors: the file cannot be read, the index does not point at a chunk, or
    /// a message names a channel the summary does not list.
    pub fn read_chunk(&mut self, index: usize, out: &mut Vec<Record>) -> Result<(), RecordError> {
        out.clear();
        let Some(chunk) = self.chunks.get(index).cloned() else {
            return Err(RecordError::InvalidRequest(format!(
                "chunk {index} does not exist ({} chunks)",
                self.chunks.len()
            )));
        };
        let len = chunk.length as usize;
        if self.record_buf.len() < len {
            self.record_buf.resize(len, 0);
        }
        let io = |what: &str, e| RecordError::io(format!("{what} {}", self.path.display()), e);
        self.file
            .seek(SeekFrom::Start(chunk.offset))
            .map_err(|e| io("seek", e))?;
        let got =
            read_up_to(&mut self.file, &mut self.record_buf[..len]).map_err(|e| io("read", e))?;
        let record = &self.record_buf[..len];
        let stated = record
            .get(1..9)
            .map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")));
        if got != len || record[0] != op::CHUNK || stated != Some(chunk.length - 9) {
            return Err(RecordError::NoChunkIndex {
                path: self.path.clone(),
                reason: format!(
                    "its chunk index points at offset {}, where no chunk of {} bytes is",
                    chunk.offset, chunk.length
                ),
            });
        }
        let n = match load_chunk(&record[9..], &mut self.chunk_buf, &mut self.zstd) {
            Ok(n) => n,
            Err(why) => {
                self.warnings.push(format!(
                    "chunk {} is damaged and was skipped: {why}",
                    index + 1
                ));
                self.skipped_chunks.push(SkippedChunk {
                    message_start_time: chunk.message_start_time,
                    message_end_time: chunk.message_end_time,
                    bytes: chunk.length,
                    reason: why,
                });
                return Ok(());
            }
        };
        let content = &self.chunk_buf[..n];
        let mut pos = 0usize;
        while pos < n {
            let rest = &content[pos..];
            let body_len = rest
                .get(1..9)
                .map_or(u64::MAX, |b| u64::from_le_bytes(b.try_into().expect("8")));
            if body_len > (rest.len() - rest.len().min(9)) as u64 {
                self.warnings.push(format!(
                    "chunk {}'s content is malformed (record at byte {pos} of {n}); rest of \
                     the chunk skipped",
                    index + 1
                ));
                break;
            }
            let body = &rest[9..9 + body_len as usize];
            pos += 9 + body_len as usize;
            if rest[0] != op::MESSAGE || body.len() < 22 {
                continue; // schemas and channels: the summary has them all
            }
            let channel_id = u16::from_le_bytes([body[0], body[1]]);
            let log_time = u64::from_le_bytes(body[6..14].try_into().expect("8 bytes"));
            let Some(Some(ch)) = self.by_id.get(channel_id as usize) else {
                let sequence = u32::from_le_bytes(body[2..6].try_into().expect("4 bytes"));
                return Err(RecordError::Mcap {
                    path: self.path.clone(),
                    source: mcap::McapError::UnknownChannel(sequence, channel_id),
                });
            };
            match decode_record(&self.channels[*ch], TimestampNs(log_time), &body[22..]) {
                Ok(r) => out.push(r),
                Err(RecordError::Decode { .. }) => self.decode_errors += 1,
                Err(e) => return Err(e),
            }
        }
        Ok(())
    }

    /// Every chunk's messages, first chunk first, each in file order.
    pub fn chunks_forward(&mut self) -> Chunks<'_> {
        let end = self.chunks.len();
        Chunks {
            reader: self,
            next: 0,
            end,
            backward: false,
        }
    }

    /// Every chunk's messages, last chunk first, each reversed: the forward order exactly
    /// reversed.
    pub fn chunks_backward(&mut self) -> Chunks<'_> {
        let end = self.chunks.len();
        Chunks {
            reader: self,
            next: 0,
            end,
            backward: true,
        }
    }
}

/// The iterator of [`ChunkedReader::chunks_forward`] and [`ChunkedReader::chunks_backward`]:
/// one [`ChunkRecords`] per usable chunk (damaged ones are skipped with a warning); it ends
/// after the first error.
pub struct Chunks<'a> {
    reader: &'a mut ChunkedReader,
    /// Chunks visited so far.
    next: usize,
    end: usize,
    backward: bool,
}

impl Iterator for Chunks<'_> {
    type Item = Result<ChunkRecords, RecordError>;

    fn next(&mut self) -> Option<Self::Item> {
        while self.next < self.end {
            let chunk = if self.backward {
                self.end - 1 - self.next
            } else {
                self.next
            };
            self.next += 1;
            let skipped = self.reader.skipped_chunks.len();
            let mut records = Vec::new();
            if let Err(e) = self.reader.read_chunk(chunk, &mut records) {
                self.next = self.end;
                return Some(Err(e));
            }
            if self.reader.skipped_chunks.len() > skipped {
                continue;
            }
            if self.backward {
                records.reverse();
            }
            return Some(Ok(ChunkRecords { chunk, records }));
        }
        None
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        (0, Some(self.end - self.next))
    }
}
