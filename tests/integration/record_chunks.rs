//! Reading recordings chunk by chunk through the chunk index ([`rims_record::ChunkedReader`]),
//! forwards and backwards, against the tolerant forward reader; and every chunk's message
//! index readable by the mcap crate's own indexed reader (no chunk without messages).
//! The daemon's recordings are checked by `daemon_e2e` with [`check_chunked`].

use rims_record::{ChunkedReader, ReadOptions, Record, RecordingReader};
use std::path::Path;

/// Every message of `path` through the forward reader, in file order.
fn forward_records(path: &Path) -> Vec<Record> {
    let reader = RecordingReader::open_with(path, ReadOptions::lenient()).unwrap();
    reader.map(|r| r.unwrap()).collect()
}

/// The chunked reader's forward pass is the forward reader's stream, its backward pass the
/// same stream exactly reversed; the mcap crate reads every chunk's message index, and the
/// messages it indexes per chunk are the chunk's messages. Returns the number of chunks.
pub fn check_chunked(path: &Path) -> usize {
    let expected = forward_records(path);
    assert!(!expected.is_empty(), "{}: no messages", path.display());
    let mut reader = ChunkedReader::open_with(path, ReadOptions::lenient()).unwrap();
    let n_chunks = reader.chunks().len();
    assert!(n_chunks >= 2, "{}: {n_chunks} chunk(s)", path.display());

    let mut forward = Vec::with_capacity(expected.len());
    let mut visited = Vec::new();
    for chunk in reader.chunks_forward() {
        let chunk = chunk.unwrap();
        visited.push(chunk.chunk);
        forward.extend(chunk.records);
    }
    assert_eq!(visited, (0..n_chunks).collect::<Vec<_>>());
    assert!(forward == expected, "{}: forward differs", path.display());

    let mut backward = Vec::with_capacity(expected.len());
    let mut largest = 0;
    visited.clear();
    for chunk in reader.chunks_backward() {
        let chunk = chunk.unwrap();
        visited.push(chunk.chunk);
        largest = largest.max(chunk.records.len());
        backward.extend(chunk.records);
    }
    assert_eq!(visited, (0..n_chunks).rev().collect::<Vec<_>>());
    backward.reverse();
    assert!(backward == expected, "{}: backward differs", path.display());
    // memory bounded by one chunk: no chunk holds more than a small part of the run
    assert!(
        largest * 2 < expected.len(),
        "{largest} of {}",
        expected.len()
    );
    assert!(reader.warnings().is_empty(), "{:?}", reader.warnings());
    assert_eq!(reader.decode_errors(), 0);

    // The mcap crate's indexed reading: every chunk has a message index (a chunk without
    // messages has none, and `read_message_indexes` refuses it with BadIndex).
    let bytes = std::fs::read(path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
    assert_eq!(summary.chunk_indexes.len(), n_chunks);
    let mut indexed = 0usize;
    for (i, index) in summary.chunk_indexes.iter().enumerate() {
        let per_channel = summary
            .read_message_indexes(&bytes, index)
            .unwrap_or_else(|e| panic!("{}: chunk {i}: {e}", path.display()));
        let in_chunk: usize = per_channel.values().map(Vec::len).sum();
        assert!(in_chunk > 0, "{}: chunk {i} has no message", path.display());
        let mut records = Vec::new();
        reader.read_chunk(i, &mut records).unwrap();
        assert_eq!(in_chunk, records.len(), "{}: chunk {i}", path.display());
        indexed += in_chunk;
    }
    assert_eq!(indexed, expected.len());
    n_chunks
}

#[test]
fn simulator_recording_reads_the_same_backwards_through_the_chunk_index() {
    // The committed simulator recording (one lap of the paper's experiment, zstd chunks).
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/trolley/trolley-ci.mcap");
    assert!(check_chunked(&path) >= 2);

    // A fresh one with the simulator's default LZ4 chunks of 1 MiB, at 400 Hz.
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run.mcap");
    let o = out.to_str().unwrap();
    let args = [
        "simulate",
        "--duration",
        "60",
        "--rate",
        "400",
        "--quiet",
        "-o",
        o,
    ];
    let run = crate::common::run_cli(&args);
    assert!(run.status.success(), "{}", crate::common::text(&run.stderr));
    let chunks = check_chunked(&out);
    assert!(chunks >= 8, "{chunks} chunks");
}

#[test]
fn an_unfinished_recording_is_refused_with_a_pointer_to_recover() {
    let dir = tempfile::tempdir().unwrap();
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/trolley/trolley-ci.mcap");
    let bytes = std::fs::read(src).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let err = ChunkedReader::open(&cut)
        .err()
        .expect("refused")
        .to_string();
    assert!(
        err.contains("cut.mcap")
            && err.contains("no summary section")
            && err.contains("rims-cli recover"),
        "{err}"
    );
}
