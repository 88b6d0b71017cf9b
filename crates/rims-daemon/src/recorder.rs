//! Recording files: `rims-YYYYMMDD-HHMMSS.mcap` (UTC) in the output folder, written through
//! `rims-record`, flushed and `fsync`ed at least every `recording.flush_interval_s`, split
//! into a new file by duration or size when configured.

use crate::config::RecordingConfig;
use rims_record::{RecordError, RecordingWriter, WriterOptions};
use std::fs::File;
use std::io::{self, BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// The output file under the recording writer. Counts bytes (for split-by-size) and, for
/// fault-injection tests only, can behave like a full disk after a byte budget.
pub struct OutFile {
    file: File,
    pos: u64,
    end: u64,
    disk_full_after: Option<u64>,
}

impl OutFile {
    fn new(file: File, disk_full_after: Option<u64>) -> Self {
        Self {
            file,
            pos: 0,
            end: 0,
            disk_full_after,
        }
    }
}

impl Write for OutFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let mut buf = buf;
        if let Some(limit) = self.disk_full_after {
            let room = limit.saturating_sub(self.pos);
            if room == 0 {
                return Err(io::Error::from(rustix::io::Errno::NOSPC));
            }
            if (buf.len() as u64) > room {
                buf = &buf[..room as usize];
            }
        }
        let n = self.file.write(buf)?;
        self.pos += n as u64;
        self.end = self.end.max(self.pos);
        Ok(n)
    }

    fn flush(&mut self) -> io::Result<()> {
        self.file.flush()
    }
}

impl Seek for OutFile {
    fn seek(&mut self, pos: SeekFrom) -> io::Result<u64> {
        self.pos = self.file.seek(pos)?;
        Ok(self.pos)
    }
}

/// One open recording file.
pub struct Recording {
    writer: Option<RecordingWriter<BufWriter<OutFile>>>,
    sync: File,
    path: PathBuf,
    opened: Instant,
    last_fsync: Instant,
    bytes_at_flush: u64,
}

/// `rims-YYYYMMDD-HHMMSS.mcap` for a UNIX time in seconds (UTC).
pub fn file_name(unix_s: u64) -> String {
    let days = (unix_s / 86_400) as i64;
    let secs = unix_s % 86_400;
    // Civil from days (H. Hinnant).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let y = yoe + era * 400;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = if m <= 2 { y + 1 } else { y };
    format!(
        "rims-{y:04}{m:02}{d:02}-{:02}{:02}{:02}.mcap",
        secs / 3600,
        (secs / 60) % 60,
        secs % 60
    )
}

impl Recording {
    /// Create a new file in `cfg.output_dir` named after the current UTC time (with `-N`
    /// appended should that name exist already).
    pub fn create(cfg: &RecordingConfig, setup_toml: &str) -> Result<Recording, RecordError> {
        std::fs::create_dir_all(&cfg.output_dir)
            .map_err(|e| RecordError::io(format!("create {}", cfg.output_dir.display()), e))?;
        let unix_s = crate::hostclock::now().0 / 1_000_000_000;
        let base = file_name(unix_s);
        let mut path = cfg.output_dir.join(&base);
        let mut n = 1;
        let file = loop {
            match File::options().write(true).create_new(true).open(&path) {
                Ok(f) => break f,
                Err(e) if e.kind() == io::ErrorKind::AlreadyExists && n < 1000 => {
                    path = cfg
                        .output_dir
                        .join(format!("{}-{n}.mcap", base.trim_end_matches(".mcap")));
                    n += 1;
                }
                Err(e) => return Err(RecordError::io(format!("create {}", path.display()), e)),
            }
        };
        let sync = file
            .try_clone()
            .map_err(|e| RecordError::io(format!("open {}", path.display()), e))?;
        let options = WriterOptions {
            flush_interval: Duration::from_secs_f64(cfg.flush_interval_s),
            flush_on_wall_clock: true,
            ..WriterOptions::default()
        };
        let out = BufWriter::with_capacity(
            256 * 1024,
            OutFile::new(file, cfg.fault_disk_full_after_bytes),
        );
        let writer = RecordingWriter::new(out, setup_toml, options)?;
        tracing::info!("recording to {}", path.display());
        Ok(Recording {
            writer: Some(writer),
            sync,
            path,
            opened: Instant::now(),
            last_fsync: Instant::now(),
            bytes_at_flush: 0,
        })
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The writer.
    #[inline]
    pub fn writer(&mut self) -> Result<&mut RecordingWriter<BufWriter<OutFile>>, RecordError> {
        self.writer
            .as_mut()
            .ok_or_else(|| RecordError::InvalidRequest("recording already closed".into()))
    }

    /// Bytes on disk as of the last flush.
    pub fn bytes(&self) -> u64 {
        self.bytes_at_flush
    }

    /// How long this file has been open.
    pub fn age(&self) -> Duration {
        self.opened.elapsed()
    }

    /// Flush and `fsync` when `interval` has passed since the last time.
    pub fn maybe_sync(&mut self, interval: Duration) -> Result<(), RecordError> {
        if self.last_fsync.elapsed() >= interval {
            self.sync_now()?;
        }
        Ok(())
    }

    /// Flush and `fsync` now.
    pub fn sync_now(&mut self) -> Result<(), RecordError> {
        self.last_fsync = Instant::now();
        self.writer()?.sync()?;
        self.sync
            .sync_data()
            .map_err(|e| RecordError::io(format!("fsync {}", self.path.display()), e))?;
        self.bytes_at_flush = self.sync.metadata().map(|m| m.len()).unwrap_or(0);
        Ok(())
    }

    /// Write the summary and index, flush and `fsync`; returns the path and its size.
    pub fn finish(mut self) -> Result<(PathBuf, u64), RecordError> {
        let writer = self
            .writer
            .take()
            .ok_or_else(|| RecordError::InvalidRequest("recording already closed".into()))?;
        let mut out = writer.into_inner()?;
        out.flush()
            .map_err(|e| RecordError::io(format!("flush {}", self.path.display()), e))?;
        self.sync
            .sync_all()
            .map_err(|e| RecordError::io(format!("fsync {}", self.path.display()), e))?;
        let size = self.sync.metadata().map(|m| m.len()).unwrap_or(0);
        tracing::info!("closed {} ({size} bytes)", self.path.display());
        Ok((self.path.clone(), size))
    }

    /// Flush what can still be flushed after a write error (best effort), so that what was
    /// written stays readable by the tolerant reader.
    pub fn abandon(mut self) -> PathBuf {
        if let Some(w) = self.writer.as_mut() {
            let _ = w.sync();
        }
        let _ = self.sync.sync_all();
        // Dropping the writer without finishing leaves the file as flushed.
        if let Some(w) = self.writer.take() {
            std::mem::forget(w);
        }
        self.path.clone()
    }

    /// Whether the split policy asks for a new file.
    pub fn should_split(&self, cfg: &RecordingConfig) -> bool {
        if let Some(min) = cfg.split_minutes {
            if self.age().as_secs_f64() >= min * 60.0 {
                return true;
            }
        }
        if let Some(mb) = cfg.split_megabytes {
            if self.bytes_at_flush as f64 >= mb * 1e6 {
                return true;
            }
        }
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_follow_utc_calendar() {
        assert_eq!(file_name(0), "rims-19700101-000000.mcap");
        // 2026-12-14 01:39:10 UTC
        assert_eq!(file_name(1_797_212_350), "rims-20261214-013910.mcap");
        // Leap day 2024-02-29 23:59:59
        assert_eq!(file_name(1_709_251_199), "rims-20240229-235959.mcap");
    }

    #[test]
    fn out_file_reports_enospc_after_budget() {
        let dir = tempfile::tempdir().unwrap();
        let f = File::create(dir.path().join("x")).unwrap();
        let mut o = OutFile::new(f, Some(10));
        assert_eq!(o.write(&[0; 8]).unwrap(), 8);
        assert_eq!(o.write(&[0; 8]).unwrap(), 2);
        let e = o.write(&[0; 8]).unwrap_err();
        assert_eq!(
            e.raw_os_error(),
            Some(rustix::io::Errno::NOSPC.raw_os_error())
        );
    }
}
