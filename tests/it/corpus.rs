//! Every fixture in `tests/fixtures/` with its expected accounting or exact error. The guard
//! test fails when a fixture has no expectation here (or an expectation has no fixture).

use std::path::Path;

use rinspipe::dataset::manifest::IngestManifest;
use rinspipe::ingest::{IngestError, IngestOptions};
use rinspipe::log::mcap_read::McapReadError;
use rinspipe::qc::flags;

use crate::fixtures;
use crate::util::*;

type Check = fn();

/// Fixture file → its test.
const EXPECTATIONS: &[(&str, Check)] = &[
    ("good.mcap", good),
    ("truncated_mid_chunk.mcap", truncated_mid_chunk),
    ("unclosed_chunk.mcap", unclosed_chunk),
    ("bad_chunk_crc.mcap", bad_chunk_crc),
    ("no_summary.mcap", no_summary),
    ("trial_part2_channels_lost.mcap", trial_part2_channels_lost),
    ("out_of_order.mcap", out_of_order),
    ("duplicates.mcap", duplicates),
    ("gaps.mcap", gaps),
    ("unknown_schema_or_encoding.mcap", unknown_schema_or_encoding),
    ("short_message.mcap", short_message),
    ("nan_values.mcap", nan_values),
    ("empty.mcap", empty),
    ("cut_at_record_boundary.mcap", cut_at_record_boundary),
    ("concatenated_logs.mcap", concatenated_logs),
    ("trailing_bytes.mcap", trailing_bytes),
    ("damaged_chunk_opcode.mcap", damaged_chunk_opcode),
    ("chunk_as_summary_offset.mcap", chunk_as_summary_offset),
    ("chunk_as_data_end.mcap", chunk_as_data_end),
    ("chunk_as_attachment.mcap", chunk_as_attachment),
    ("concatenated_second_damaged.mcap", concatenated_second_damaged),
    ("summary_crc_mismatch.mcap", summary_crc_mismatch),
    ("attachment_only.mcap", attachment_only),
    ("crc0_bad_inner_length.mcap", crc0_bad_inner_length),
    ("decompression_bomb.mcap", decompression_bomb),
    ("channel_defined_later.mcap", channel_defined_later),
    ("not_an_mcap_file.mcap", not_an_mcap_file),
    ("extreme_sensor_times.mcap", extreme_sensor_times),
    ("psins_damaged_lines.imu", psins_damaged_lines),
    ("kfgins_damaged_lines.txt", kfgins_damaged_lines),
    ("psins_t0_1e10s.imu", psins_t0_1e10s),
    ("psins_interval_1e15ms.imu", psins_interval_1e15ms),
];

#[test]
fn guard_every_fixture_has_a_test() {
    let mut on_disk: Vec<String> = std::fs::read_dir(fixtures::dir())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
        .filter(|n| [".mcap", ".imu", ".txt"].iter().any(|e| n.ends_with(e)))
        .collect();
    on_disk.sort();
    let mut listed: Vec<String> = EXPECTATIONS.iter().map(|(n, _)| n.to_string()).collect();
    listed.sort();
    assert_eq!(on_disk, listed, "tests/fixtures and EXPECTATIONS in tests/it/corpus.rs must name the same files");
}

#[test]
fn committed_fixtures_match_their_generator() {
    // The damaged files are golden: they must still be what the generator describes.
    for (name, bytes) in fixtures::build() {
        let disk = std::fs::read(fixtures::path(name)).unwrap();
        assert!(disk == bytes, "{name} differs from fixtures::build(); regenerate deliberately (see fixtures.rs)");
    }
}

#[test]
fn all_fixtures_meet_their_expectations() {
    for (name, check) in EXPECTATIONS {
        eprintln!("fixture {name}");
        check();
    }
}

fn run(name: &str) -> (IngestManifest, tempfile::TempDir) {
    run_with(name, &IngestOptions::default())
}

fn run_with(name: &str, o: &IngestOptions) -> (IngestManifest, tempfile::TempDir) {
    let (r, d) = ingest_with(&[fixtures::path(name)], o);
    (r.unwrap_or_else(|e| panic!("{name}: {e}")), d)
}

fn table(d: &tempfile::TempDir, t: &str) -> Vec<arrow_array::RecordBatch> {
    read_table(&d.path().join(format!("{t}.parquet")))
}

fn channel<'a>(r: &'a IngestManifest, topic: &str) -> &'a rinspipe::qc::accounting::ChannelAccount {
    r.inputs[0].channels.get(topic).unwrap_or_else(|| panic!("no account for {topic}"))
}

/// Invariants every successful ingest keeps.
fn invariants(r: &IngestManifest, d: &tempfile::TempDir) {
    for i in &r.inputs {
        for (t, c) in &i.channels {
            assert!(c.balanced(), "{t}: seen {} ≠ decoded + rejected + filtered", c.seen);
        }
    }
    for s in &r.streams {
        let b = table(d, &s.table);
        assert_eq!(rows(&b) as u64, s.rows, "{}", s.table);
        let t = col_i64(&b, "t_ns");
        assert!(t.windows(2).all(|w| w[0] <= w[1]), "{} not sorted by t_ns", s.table);
    }
    let decoded: u64 = r.inputs.iter().flat_map(|i| i.channels.values()).map(|c| c.decoded).sum();
    let total_rows: u64 = r.streams.iter().map(|s| s.rows).sum();
    assert_eq!(decoded, total_rows, "every decoded record is a row");
    assert_eq!(rows(&table(d, "rejected")) as u64, r.rejected_total);
    assert_eq!(r.exit_code, if r.losses.is_empty() { 0 } else { 3 });
}

fn good() {
    let (r, d) = run("good.mcap");
    invariants(&r, &d);
    assert_eq!(r.exit_code, 0, "{:?}", r.losses);
    let scan = r.inputs[0].scan.as_ref().unwrap();
    assert!(scan.has_summary && scan.damaged.is_empty());
    assert_eq!(scan.compression.get("zstd").copied(), Some(scan.chunks));
    for (topic, n) in [
        ("/rins_a/imu", 200),
        ("/rins_b/imu", 200),
        ("/rins_a/turntable", 50),
        ("/rins_b/turntable", 50),
        ("/reference/position", 2),
    ] {
        let c = channel(&r, topic);
        assert_eq!((c.seen, c.decoded, c.summary_count), (n, n, Some(n)), "{topic}");
    }
    for s in &r.streams {
        assert!(s.flag_counts.is_empty(), "{}: {:?}", s.table, s.flag_counts);
        assert_eq!(s.series.missing_samples, 0);
    }
    assert_eq!(r.time_scale.name(), "gps");
    // time_utc is t_ns − 18 s on the GPS scale.
    let b = table(&d, "imu_a");
    let utc: Vec<i64> = b
        .iter()
        .flat_map(|b| {
            let a = b
                .column_by_name("time_utc")
                .unwrap()
                .as_any()
                .downcast_ref::<arrow_array::TimestampMicrosecondArray>()
                .unwrap()
                .clone();
            a.values().to_vec()
        })
        .collect();
    let t = col_i64(&b, "t_ns");
    assert_eq!(utc[0], (t[0] - 18_000_000_000) / 1000);
}

/// A cut file: `chunk` is the index of the cut chunk in `source` (the intact log).
fn damaged_common(
    name: &str,
    kind: &str,
    source: &[u8],
    chunk: usize,
    must_recover: bool,
) -> (IngestManifest, tempfile::TempDir) {
    let (r, d) = run(name);
    invariants(&r, &d);
    assert_eq!(r.exit_code, 3);
    let i = &r.inputs[0];
    assert_eq!(i.damaged_ranges.len(), 1, "{:?}", i.damaged_ranges);
    let dr = &i.damaged_ranges[0];
    assert_eq!(dr.kind, kind);
    let chunks = fixtures::chunk_offsets(source);
    assert_eq!(dr.start, chunks[chunk].0, "damage starts at chunk {}", chunk + 1);
    assert_eq!(dr.end, i.bytes, "damage runs to the end of the file");
    if must_recover {
        assert!(dr.messages_recovered > 0, "a partial uncompressed chunk still yields its complete messages");
    }
    // Everything before the cut chunk is intact.
    let before: u64 = i.channels.values().map(|c| c.decoded).sum::<u64>() - dr.messages_recovered;
    assert!(before > 0);
    assert!(dr.log_time_start.is_some() && dr.log_time_end.is_some());
    // Every recovered message is a row flagged unverified.
    let unverified: u64 = r.streams.iter().map(|s| *s.flag_counts.get("unverified").unwrap_or(&0)).sum();
    assert_eq!(unverified, dr.messages_recovered);
    // No summary survives a cut file: the scan was linear.
    assert!(!i.scan.as_ref().unwrap().has_summary);
    assert!(r.losses.iter().any(|l| l.contains(kind)), "{:?}", r.losses);
    (r, d)
}

/// Every byte of the file is accounted: a log that ends between two records (no Data End, no
/// footer) is damage of unknown extent after its last byte (exit 3), though every message in it
/// was read.
fn cut_at_record_boundary() {
    let (r, d) = run("cut_at_record_boundary.mcap");
    invariants(&r, &d);
    assert_eq!(r.exit_code, 3, "{:?}", r.losses);
    let i = &r.inputs[0];
    assert_eq!(i.damaged_ranges.len(), 1, "{:?}", i.damaged_ranges);
    let dr = &i.damaged_ranges[0];
    assert_eq!((dr.kind.as_str(), dr.start, dr.end), ("missing_data_end", i.bytes, i.bytes));
    assert!(dr.detail.contains("without a Data End record or footer"), "{}", dr.detail);
    let good = fixtures::good_bytes();
    let chunks = fixtures::chunk_offsets(&good);
    assert_eq!(i.bytes, chunks[2].0);
    let decoded: u64 = i.channels.values().map(|c| c.decoded).sum();
    assert!(decoded > 0 && i.channels.values().all(|c| c.rejected.is_empty()));
    assert!(r.losses.iter().any(|l| l.contains("missing_data_end")), "{:?}", r.losses);
}

/// Two logs concatenated into one file are read one after the other: every message of both
/// (the second copy's rows flagged as duplicates), nothing lost.
fn concatenated_logs() {
    let (r, d) = run("concatenated_logs.mcap");
    invariants(&r, &d);
    assert_eq!(r.exit_code, 0, "{:?}", r.losses);
    let scan = r.inputs[0].scan.as_ref().unwrap();
    assert_eq!(scan.logs, 2);
    assert!(scan.damaged.is_empty(), "{:?}", scan.damaged);
    for (topic, n) in [("/rins_a/imu", 400), ("/rins_b/turntable", 100), ("/reference/position", 4)] {
        let c = channel(&r, topic);
        assert_eq!((c.seen, c.decoded), (n, n), "{topic}");
    }
    let imu_a = r.streams.iter().find(|s| s.table == "imu_a").unwrap();
    assert_eq!(imu_a.series.duplicates, 200, "the second log repeats the first");
}

/// Bytes after a log's closing magic that are not a further log are a damaged range.
fn trailing_bytes() {
    let (r, d) = run("trailing_bytes.mcap");
    invariants(&r, &d);
    assert_eq!(r.exit_code, 3);
    let i = &r.inputs[0];
    let good = fixtures::good_bytes().len() as u64;
    assert_eq!(i.damaged_ranges.len(), 1, "{:?}", i.damaged_ranges);
    let dr = &i.damaged_ranges[0];
    assert_eq!((dr.kind.as_str(), dr.start, dr.end), ("trailing_bytes", good, good + 20));
    assert_eq!(channel(&r, "/rins_a/imu").decoded, 200, "the log itself is read whole");
}

/// A chunk whose opcode byte is damaged, in a log without summary: the record is not read and
/// is reported (with the messages the following message indexes say it held, where a log has
/// them).
fn damaged_chunk_opcode() {
    let (r, d) = run("damaged_chunk_opcode.mcap");
    invariants(&r, &d);
    assert_eq!(r.exit_code, 3, "{:?}", r.losses);
    let i = &r.inputs[0];
    assert_eq!(i.damaged_ranges.len(), 1, "{:?}", i.damaged_ranges);
    let dr = &i.damaged_ranges[0];
    let bytes = std::fs::read(fixtures::path("damaged_chunk_opcode.mcap")).unwrap();
    let chunks = fixtures::chunk_offsets_linear(&bytes);
    assert_eq!(dr.kind, "unknown_opcode");
    assert!(dr.detail.contains("opcode 0x46"), "{}", dr.detail);
    // The damaged record is no longer a chunk to the linear walk: it starts where the intact
    // file's second chunk did.
    let intact = fixtures::chunk_offsets_linear(&std::fs::read(fixtures::path("no_summary.mcap")).unwrap());
    assert_eq!((dr.start, dr.end), (intact[1].0, intact[1].0 + intact[1].1));
    assert_eq!(chunks.len() + 1, intact.len());
    // This writer wrote no message indexes without a summary: what the record held is
    // unknown, so the loss is the range itself (its messages are missing from the count).
    assert!(dr.messages_lost.is_empty());
    let decoded: u64 = i.channels.values().map(|c| c.decoded).sum();
    assert!(decoded > 0 && decoded < 200 + 200 + 50 + 50 + 2, "{decoded}");
    assert!(r.losses.iter().any(|l| l.contains("unknown_opcode")), "{:?}", r.losses);
}

/// The second file of a trial whose first chunk, holding every channel definition, is
/// damaged: alone its later messages have no channel (rejected, exit 3); ingested after the
/// trial's first file, they are decoded with that file's definitions, and the manifest says so.
fn trial_part2_channels_lost() {
    let part2 = fixtures::path("trial_part2_channels_lost.mcap");
    let (alone, _d) = ingest_with(std::slice::from_ref(&part2), &IngestOptions::default());
    let alone = alone.unwrap();
    assert_eq!(alone.exit_code, 3);
    let unknown: u64 =
        alone.inputs[0].channels.values().map(|c| c.rejected.get("unknown_channel").copied().unwrap_or(0)).sum();
    assert!(unknown > 100, "{:?}", alone.inputs[0].channels);

    let part1 = fixtures::path("no_summary.mcap");
    let (r, d) = ingest_with(&[part1, part2.clone()], &IngestOptions::default());
    let r = r.unwrap();
    invariants(&r, &d);
    // Still exit 3: the damaged chunk's own messages are lost.
    assert_eq!(r.exit_code, 3, "{:?}", r.losses);
    let i = r.inputs.iter().find(|i| i.path == part2.display().to_string()).unwrap();
    assert_eq!(i.damaged_ranges.len(), 1, "{:?}", i.damaged_ranges);
    for (t, c) in &i.channels {
        assert_eq!(c.rejected.get("unknown_channel"), None, "{t}: {c:?}");
    }
    let decoded: u64 = i.channels.values().map(|c| c.decoded).sum();
    assert_eq!(decoded, alone.inputs[0].channels.values().map(|c| c.decoded).sum::<u64>() + unknown);
    let scan = i.scan.as_ref().unwrap();
    assert!(!scan.channels_from_earlier_file.is_empty(), "{scan:?}");
    // And the manifest on disk names them.
    let m = IngestManifest::read(d.path()).unwrap();
    let on_disk = m.inputs.iter().find(|i| i.path == part2.display().to_string()).unwrap();
    assert_eq!(on_disk.scan.as_ref().unwrap().channels_from_earlier_file, scan.channels_from_earlier_file);
}

/// A chunk whose opcode byte became a summary record's (a summary offset), in a log without
/// summary: the record parses as one, but has no place in the data section — reported as
/// damage, not skipped as an index.
fn chunk_as_summary_offset() {
    chunk_as_other_record("chunk_as_summary_offset.mcap", "out_of_place_record", "summary offset record");
}

/// The same chunk's opcode byte made a Data End's: one of 4 bytes ends the data, this one is
/// damage, and the chunks after it are read.
fn chunk_as_data_end() {
    chunk_as_other_record("chunk_as_data_end.mcap", "bad_record", "data end record");
}

/// … an Attachment's: its fields do not frame its length.
fn chunk_as_attachment() {
    chunk_as_other_record("chunk_as_attachment.mcap", "bad_record", "attachment record");
}

/// Two logs in one file, the second's second chunk read as a summary offset: damage in the
/// second log as in a file of its own.
fn concatenated_second_damaged() {
    let (r, d) = run("concatenated_second_damaged.mcap");
    invariants(&r, &d);
    assert_eq!(r.exit_code, 3, "{:?}", r.losses);
    let i = &r.inputs[0];
    assert_eq!(i.scan.as_ref().unwrap().logs, 2);
    let kinds: Vec<&str> = i.damaged_ranges.iter().map(|d| d.kind.as_str()).collect();
    assert_eq!(kinds, ["out_of_place_record"], "{:?}", i.damaged_ranges);
    let first = fixtures::good_bytes().len() as u64;
    assert!(i.damaged_ranges[0].start > first, "{:?}", i.damaged_ranges[0]);
}

/// A summary whose bytes do not match the footer's CRC (its Statistics altered): not trusted —
/// its counts would have reported a message lost — the file read linearly, every message decoded.
fn summary_crc_mismatch() {
    let (r, d) = run("summary_crc_mismatch.mcap");
    invariants(&r, &d);
    let scan = r.inputs[0].scan.as_ref().unwrap();
    assert!(!scan.has_summary, "{:?}", scan.summary_problem);
    assert!(scan.summary_problem.as_deref().is_some_and(|p| p.contains("summary CRC")), "{:?}", scan.summary_problem);
    let decoded: u64 = r.inputs[0].channels.values().map(|c| c.decoded).sum();
    assert_eq!(decoded, 502);
    assert_eq!(r.exit_code, 0, "{:?}", r.losses);
}

/// A log of one real attachment: framed and accepted, nothing damaged, no message.
fn attachment_only() {
    let (r, d) = run("attachment_only.mcap");
    invariants(&r, &d);
    assert_eq!(r.exit_code, 0, "{:?}", r.losses);
    assert!(r.inputs[0].damaged_ranges.is_empty(), "{:?}", r.inputs[0].damaged_ranges);
}

/// The second chunk of `no_summary.mcap` read as another record: that chunk alone is a damaged
/// range of `kind`, every other chunk's messages are decoded.
fn chunk_as_other_record(name: &str, kind: &str, detail: &str) {
    let (r, d) = run(name);
    invariants(&r, &d);
    assert_eq!(r.exit_code, 3, "{:?}", r.losses);
    let i = &r.inputs[0];
    assert_eq!(i.damaged_ranges.len(), 1, "{:?}", i.damaged_ranges);
    let dr = &i.damaged_ranges[0];
    assert_eq!(dr.kind, kind);
    assert!(dr.detail.contains(detail), "{}", dr.detail);
    let intact = fixtures::chunk_offsets_linear(&std::fs::read(fixtures::path("no_summary.mcap")).unwrap());
    assert_eq!((dr.start, dr.end), (intact[1].0, intact[1].0 + intact[1].1));
    let decoded: u64 = i.channels.values().map(|c| c.decoded).sum();
    let (whole, _d) = ingest_with(&[fixtures::path("no_summary.mcap")], &IngestOptions::default());
    let whole: u64 = whole.unwrap().inputs[0].channels.values().map(|c| c.decoded).sum();
    assert!(decoded > whole / 2 && decoded < whole, "{decoded} of {whole}");
}

/// A chunk with CRC 0 (not checked) whose first record claims more bytes than the chunk has:
/// the chunk's records are damage, reported, never skipped silently.
fn crc0_bad_inner_length() {
    let (r, d) = run("crc0_bad_inner_length.mcap");
    invariants(&r, &d);
    assert_eq!(r.exit_code, 3, "{:?}", r.losses);
    let i = &r.inputs[0];
    assert_eq!(i.damaged_ranges.len(), 1, "{:?}", i.damaged_ranges);
    let dr = &i.damaged_ranges[0];
    let chunks = fixtures::chunk_offsets(&fixtures::plain_bytes());
    assert_eq!((dr.kind.as_str(), dr.start), ("bad_record_length", chunks[1].0));
    assert!(dr.detail.contains("claiming 1099511627776 bytes"), "{}", dr.detail);
    // The summary's counts show what the chunk held.
    let missing: u64 = i.channels.values().map(|c| c.summary_count.unwrap_or(0) - c.seen).sum();
    assert!(missing > 0);
}

/// A chunk that claims more decompressed bytes than a chunk may hold in memory is a damaged
/// range, refused before any allocation; its messages are counted from the message indexes.
fn decompression_bomb() {
    let (r, d) = run("decompression_bomb.mcap");
    invariants(&r, &d);
    assert_eq!(r.exit_code, 3);
    let i = &r.inputs[0];
    assert_eq!(i.damaged_ranges.len(), 1, "{:?}", i.damaged_ranges);
    let dr = &i.damaged_ranges[0];
    let chunks = fixtures::chunk_offsets(&fixtures::good_bytes());
    assert_eq!((dr.kind.as_str(), dr.start, dr.end), ("chunk_too_large", chunks[1].0, chunks[1].0 + chunks[1].1));
    assert!(dr.detail.contains("1073741824") && dr.detail.contains("memory"), "{}", dr.detail);
    let lost: u64 = dr.messages_lost.values().sum();
    let decoded: u64 = i.channels.values().map(|c| c.decoded).sum();
    assert_eq!(decoded + lost, 200 + 200 + 50 + 50 + 2, "every message accounted");
}

/// Messages that come before the Channel record defining their channel (no summary to learn
/// it from) are held until it arrives and decoded, not rejected as unknown.
fn channel_defined_later() {
    let (r, d) = run("channel_defined_later.mcap");
    invariants(&r, &d);
    assert_eq!(r.exit_code, 0, "{:?}", r.losses);
    for (topic, n) in
        [("/rins_a/imu", 200), ("/rins_b/imu", 200), ("/rins_a/turntable", 50), ("/reference/position", 2)]
    {
        let c = channel(&r, topic);
        assert_eq!((c.seen, c.decoded), (n, n), "{topic}: {:?}", c.rejected);
    }
    let imu_a = r.streams.iter().find(|s| s.table == "imu_a").unwrap();
    assert!(imu_a.reordered > 0, "the held messages arrive late and are put in place");
}

fn truncated_mid_chunk() {
    // zstd: a chunk this small is one zstd block, which is unreadable once cut.
    let (r, _) = damaged_common("truncated_mid_chunk.mcap", "truncated_chunk", &fixtures::good_bytes(), 2, false);
    assert!(r.inputs[0].damaged_ranges[0].detail.contains("cut off by the end of the file"));
}

fn unclosed_chunk() {
    let (r, _) = damaged_common("unclosed_chunk.mcap", "unclosed_chunk", &fixtures::plain_bytes(), 3, true);
    assert!(r.inputs[0].damaged_ranges[0].detail.contains("u64::MAX"));
}

fn bad_chunk_crc() {
    let (r, d) = run("bad_chunk_crc.mcap");
    invariants(&r, &d);
    assert_eq!(r.exit_code, 3);
    let i = &r.inputs[0];
    assert_eq!(i.damaged_ranges.len(), 1);
    let dr = &i.damaged_ranges[0];
    assert_eq!(dr.kind, "bad_chunk_crc");
    let bytes = std::fs::read(fixtures::path("bad_chunk_crc.mcap")).unwrap();
    let chunks = fixtures::chunk_offsets(&bytes);
    assert_eq!((dr.start, dr.end), (chunks[1].0, chunks[1].0 + chunks[1].1), "exactly the second chunk");
    assert!(dr.detail.contains("CRC"));
    // The message index after the bad chunk says what was in it; with the summary's counts
    // every message is accounted for: seen + lost = summary count, per channel.
    let lost: u64 = dr.messages_lost.values().sum();
    assert!(lost > 0);
    for (t, c) in &i.channels {
        assert_eq!(c.seen + c.lost_in_damaged_ranges, c.summary_count.unwrap(), "{t}");
    }
    assert_eq!(i.channels.values().map(|c| c.lost_in_damaged_ranges).sum::<u64>(), lost);
}

fn no_summary() {
    let (r, d) = run("no_summary.mcap");
    invariants(&r, &d);
    assert_eq!(r.exit_code, 0, "{:?}", r.losses);
    let scan = r.inputs[0].scan.as_ref().unwrap();
    assert!(!scan.has_summary);
    assert!(scan.compression.contains_key("lz4"));
    assert_eq!(channel(&r, "/rins_a/imu").decoded, 200);
    assert!(channel(&r, "/rins_a/imu").summary_count.is_none());
}

fn out_of_order() {
    let (r, d) = run("out_of_order.mcap");
    invariants(&r, &d);
    assert_eq!(r.exit_code, 0);
    let s = r.streams.iter().find(|s| s.table == "imu_a").unwrap();
    assert_eq!(s.reordered, 20);
    let b = table(&d, "imu_a");
    assert_eq!(flagged(&b, flags::REORDERED), 20);
    let t = col_i64(&b, "t_ns");
    assert!(t.windows(2).all(|w| w[0] < w[1]), "strictly increasing after repair");
    assert_eq!(s.series.missing_samples, 0);
    assert_eq!(s.max_reorder_displacement_ns, 5_000_000);
}

fn duplicates() {
    let (r, d) = run("duplicates.mcap");
    invariants(&r, &d);
    assert_eq!(r.exit_code, 0);
    let b = table(&d, "imu_a");
    assert_eq!(rows(&b), 203, "duplicates are kept and flagged, not removed");
    assert_eq!(flagged(&b, flags::DUPLICATE), 3);
    let seq = col_i64(&b, "seq");
    let f = col_u32(&b, "qc_flags");
    for (i, fl) in f.iter().enumerate() {
        if fl & flags::DUPLICATE != 0 {
            assert_eq!(seq[i], seq[i - 1], "a duplicate follows its original");
        }
    }
}

fn gaps() {
    let (r, d) = run("gaps.mcap");
    invariants(&r, &d);
    assert_eq!(r.exit_code, 0, "gaps are flagged, not losses of ingest");
    let s = r.streams.iter().find(|s| s.table == "imu_a").unwrap();
    assert_eq!((s.series.sequence_gaps, s.series.missing_samples, s.series.segments), (2, 5, 3));
    let b = table(&d, "imu_a");
    assert_eq!(rows(&b), 195);
    assert_eq!(flagged(&b, flags::GAP_BEFORE), 2);
    let ev = table(&d, "qc_events");
    let kinds = col_str(&ev, "kind");
    let counts = col_i64(&ev, "count");
    let gap_counts: Vec<i64> =
        kinds.iter().zip(&counts).filter(|(k, _)| *k == "sequence_gap").map(|(_, c)| *c).collect();
    assert_eq!(gap_counts, [4, 1]);
    // Δt histogram: 192 steps of 1×, one of 5×, one of 2×.
    assert_eq!(s.dt_histogram.counts, [0, 0, 192, 0, 1, 1, 0]);
}

fn unknown_schema_or_encoding() {
    let (r, d) = run("unknown_schema_or_encoding.mcap");
    invariants(&r, &d);
    assert_eq!(r.exit_code, 3);
    let rej = |t: &str| channel(&r, t).rejected.clone();
    assert_eq!(rej("/diagnostics").get("unknown_channel"), Some(&3));
    assert_eq!(rej("/rins_b/imu").get("unknown_schema"), Some(&3));
    assert_eq!(rej("/rins_b/turntable").get("unknown_encoding"), Some(&3));
    assert_eq!(channel(&r, "/rins_a/imu").decoded, 20);
    let b = table(&d, "rejected");
    assert_eq!(rows(&b), 9);
    let reasons = col_str(&b, "reason");
    assert_eq!(reasons.iter().filter(|r| *r == "unknown_schema").count(), 3);
    // Skipping foreign channels makes them intentional; the wrong schema stays a loss.
    let (r2, d2) = run_with(
        "unknown_schema_or_encoding.mcap",
        &IngestOptions { skip_unknown_channels: true, ..Default::default() },
    );
    invariants(&r2, &d2);
    assert_eq!(r2.inputs[0].channels["/diagnostics"].filtered.get("unknown_channel_skipped"), Some(&3));
    assert_eq!(r2.rejected_total, 6);
    assert_eq!(r2.exit_code, 3);
    // Selecting only our good topic: everything else is filtered and nothing is lost.
    let (r3, d3) = run_with(
        "unknown_schema_or_encoding.mcap",
        &IngestOptions { topics: vec!["/rins_a/imu".into()], ..Default::default() },
    );
    invariants(&r3, &d3);
    assert_eq!(r3.exit_code, 0, "{:?}", r3.losses);
    assert_eq!(r3.inputs[0].channels["/rins_b/imu"].filtered.get("topic_not_selected"), Some(&3));
}

fn short_message() {
    let (r, d) = run("short_message.mcap");
    invariants(&r, &d);
    assert_eq!(r.exit_code, 3);
    let c = channel(&r, "/rins_a/imu");
    assert_eq!((c.seen, c.decoded, c.rejected.get("short_message").copied()), (20, 19, Some(1)));
    let b = table(&d, "rejected");
    assert_eq!(col_str(&b, "reason"), ["short_message"]);
    assert_eq!(col_opt_i64(&b, "sequence"), [Some(11)]);
    assert!(col_str(&b, "detail")[0].contains("is 40 bytes"), "{:?}", col_str(&b, "detail"));
    // The offset names a chunk record in the file; the offset inside it is given too.
    let off = col_i64(&b, "byte_offset")[0] as usize;
    let bytes = std::fs::read(fixtures::path("short_message.mcap")).unwrap();
    assert_eq!(bytes[off], 0x06, "byte_offset points at a chunk record");
    assert!(col_opt_i64(&b, "offset_in_chunk")[0].is_some());
    assert_eq!(col_str(&b, "channel"), ["/rins_a/imu"]);
}

fn nan_values() {
    let (r, d) = run("nan_values.mcap");
    invariants(&r, &d);
    assert_eq!(r.exit_code, 0, "non-finite values are flagged, never dropped");
    let b = table(&d, "imu_a");
    assert_eq!(rows(&b), 20);
    assert_eq!(flagged(&b, flags::NON_FINITE), 3);
    assert!(col_f64(&b, "dtheta_x_rad")[5].is_nan());
    assert!(col_f64(&b, "dv_z_mps")[7].is_infinite());
    let ev = table(&d, "qc_events");
    assert_eq!(col_str(&ev, "kind").iter().filter(|k| *k == "non_finite").count(), 3);
}

fn expect_err(name: &str) -> IngestError {
    let (r, d) = ingest_with(&[fixtures::path(name)], &IngestOptions::default());
    let e = r.err().unwrap_or_else(|| panic!("{name} must fail"));
    // Nothing is written for an unreadable input.
    assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 0, "{name}: outputs written");
    e
}

fn empty() {
    let e = expect_err("empty.mcap");
    assert!(matches!(e, IngestError::Mcap(McapReadError::Empty { .. })), "{e}");
    assert!(e.to_string().ends_with("empty.mcap: empty file (0 bytes)"), "{e}");
}

fn not_an_mcap_file() {
    let e = expect_err("not_an_mcap_file.mcap");
    assert!(matches!(e, IngestError::Mcap(McapReadError::NotMcap { .. })), "{e}");
    let s = e.to_string();
    assert!(s.contains("not an MCAP file: byte 0 holds [74, 2c, 64, 74"), "{s}");
    let _ = Path::new(&s);
}

/// A channel id the file defines again with another topic (MCAP forbids it): each message is
/// accounted, decoded and written under the definition in force when it came, never under the
/// other topic's table.
#[test]
fn a_channel_id_redefined_with_another_topic_is_accounted_under_each_in_turn() {
    use rinspipe::log::mcap_write::{LogWriter, LogWriterOptions};
    use rinspipe::log::{Stream, System};
    use rinspipe::schema::messages::{ImuIncrement, TurntableAngle};
    let mut w = LogWriter::new(std::io::Cursor::new(Vec::new()), &LogWriterOptions::default()).unwrap();
    let t0 = 1_767_225_618_000_000_000i64;
    let id = w.declare(Stream::Imu(System::A)).unwrap();
    for i in 1..=10 {
        let m = ImuIncrement { t_ns: t0 + i * 5_000_000, seq: i as u64, ..Default::default() };
        w.write(Stream::Imu(System::A), m.t_ns as u64, &m).unwrap();
    }
    w.redefine_channel(id, Stream::Turntable(System::A)).unwrap();
    for i in 1..=4 {
        let m = TurntableAngle { t_ns: t0 + i * 20_000_000, seq: i as u64, ..Default::default() };
        let mut b = Vec::new();
        rinspipe::schema::messages::CdrMessage::encode(&m, &mut b);
        w.write_raw(id, m.t_ns as u64, &b).unwrap();
    }
    let bytes = w.finish().unwrap().into_inner();
    let d = tempfile::tempdir().unwrap();
    let log = d.path().join("redefined.mcap");
    std::fs::write(&log, bytes).unwrap();
    let (r, out) = ingest_with(&[log], &IngestOptions::default());
    let r = r.unwrap();
    let imu = channel(&r, "/rins_a/imu");
    assert_eq!((imu.seen, imu.decoded, imu.table.as_deref()), (10, 10, Some("imu_a")), "{imu:?}");
    let tt = channel(&r, "/rins_a/turntable");
    assert_eq!((tt.seen, tt.decoded, tt.table.as_deref()), (4, 4, Some("turntable_a")), "{tt:?}");
    assert_eq!(rows(&read_table(&out.path().join("imu_a.parquet"))), 10);
    assert_eq!(rows(&read_table(&out.path().join("turntable_a.parquet"))), 4);
}

/// A recorder that died while closing the file: cut inside the message index after the last
/// chunk. Every message is in the complete chunks; the file is hashed whole, and the missing
/// end of the file is reported.
#[test]
fn a_log_cut_in_its_closing_indexes_keeps_every_message_and_its_hash() {
    let bytes = fixtures::good_bytes();
    let (off, len) = *fixtures::chunk_offsets(&bytes).last().unwrap();
    let cut = (off + len) as usize + 12;
    let d = tempfile::tempdir().unwrap();
    let log = d.path().join("cut.mcap");
    std::fs::write(&log, &bytes[..cut]).unwrap();
    let (r, _out) = ingest_with(std::slice::from_ref(&log), &IngestOptions::default());
    let r = r.unwrap();
    for (topic, n) in [("/rins_a/imu", 200), ("/rins_b/imu", 200), ("/rins_a/turntable", 50)] {
        let c = channel(&r, topic);
        assert_eq!((c.seen, c.decoded), (n, n), "{topic}");
    }
    let (_, sha) = rinspipe::dataset::file_sha256(&log).unwrap();
    assert_eq!(r.inputs[0].sha256, sha);
    assert_eq!(r.exit_code, 3, "the cut tail is damage: {:?}", r.losses);
    assert!(r.losses.iter().any(|l| l.contains("truncated")), "{:?}", r.losses);
}

/// A footer whose summary offset points into the data section: not trusted (it would end the
/// data there); the file is scanned linearly and every message read.
#[test]
fn a_footer_pointing_into_the_data_is_not_trusted() {
    let mut bytes = fixtures::good_bytes();
    let (first_chunk, _) = fixtures::chunk_offsets(&bytes)[0];
    let n = bytes.len();
    let footer = n - 37;
    bytes[footer + 9..footer + 17].copy_from_slice(&first_chunk.to_le_bytes());
    bytes[footer + 25..footer + 29].copy_from_slice(&0u32.to_le_bytes());
    let d = tempfile::tempdir().unwrap();
    let log = d.path().join("footer.mcap");
    std::fs::write(&log, &bytes).unwrap();
    let (r, _out) = ingest_with(std::slice::from_ref(&log), &IngestOptions::default());
    let r = r.unwrap();
    for (topic, n) in [("/rins_a/imu", 200), ("/rins_b/imu", 200), ("/reference/position", 2)] {
        let c = channel(&r, topic);
        assert_eq!((c.seen, c.decoded), (n, n), "{topic}");
    }
    let scan = r.inputs[0].scan.as_ref().unwrap();
    assert!(!scan.has_summary, "{:?}", scan.summary_problem);
    assert!(scan.summary_problem.as_deref().is_some_and(|p| p.contains("no Data End")), "{:?}", scan.summary_problem);
}

/// The first chunk — where the writer put every Schema and Channel record — fails its CRC:
/// its messages are lost (a damaged range), but the later chunks' messages decode, their
/// channels known from the summary (they were all rejected as `unknown_channel`).
#[test]
fn a_damaged_first_chunk_loses_only_its_own_messages() {
    let mut bytes = fixtures::good_bytes();
    let (off, _) = fixtures::chunk_offsets(&bytes)[0];
    // op, length, start and end time, uncompressed size: then the uncompressed CRC.
    bytes[off as usize + 9 + 24] ^= 0xff;
    let d = tempfile::tempdir().unwrap();
    let log = d.path().join("first_chunk.mcap");
    std::fs::write(&log, &bytes).unwrap();
    let (r, _out) = ingest_with(std::slice::from_ref(&log), &IngestOptions::default());
    let r = r.unwrap();
    assert_eq!(r.exit_code, 3);
    let imu = channel(&r, "/rins_a/imu");
    assert!(imu.decoded > 100 && imu.rejected.is_empty(), "{imu:?}");
    assert!(
        r.inputs[0].channels.values().all(|c| !c.rejected.contains_key("unknown_channel")),
        "{:?}",
        r.inputs[0].channels
    );
}

/// Sensor times at the ends of the i64 range (a corrupt clock field): accounted and flagged,
/// never an arithmetic overflow (a panic in debug, wrapped values in release); `inspect` too.
fn extreme_sensor_times() {
    let (r, d) = run("extreme_sensor_times.mcap");
    invariants(&r, &d);
    assert_eq!(r.exit_code, 3);
    let c = channel(&r, "/rins_a/imu");
    assert!(c.balanced() && c.seen == 8, "{c:?}");
    assert_eq!(c.rejected.get("time_out_of_range"), Some(&4), "{c:?}");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_rinspipe"))
        .args(["inspect", fixtures::path("extreme_sensor_times.mcap").to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
}

/// Byte offset of each line of a text fixture (1-based line k at `starts[k - 1]`).
fn line_starts(name: &str) -> Vec<i64> {
    let b = std::fs::read(fixtures::path(name)).unwrap();
    std::iter::once(0).chain(b.iter().enumerate().filter(|(_, &c)| c == b'\n').map(|(i, _)| i as i64 + 1)).collect()
}

/// Text damage is per line: each damaged line rejected with its reason, line and byte offset,
/// the others ingested with the stamps their position gives them.
fn text_damage(name: &str, expect_rows: usize, expect: &[(&str, usize)]) -> Vec<i64> {
    let (r, d) = run(name);
    invariants(&r, &d);
    assert_eq!(r.exit_code, 3, "{:?}", r.losses);
    let rej = table(&d, "rejected");
    let got: Vec<(String, i64)> = col_str(&rej, "reason").into_iter().zip(col_i64(&rej, "byte_offset")).collect();
    let starts = line_starts(name);
    let want: Vec<(String, i64)> = expect.iter().map(|&(why, line)| (why.to_string(), starts[line - 1])).collect();
    assert_eq!(got, want);
    for (detail, &(_, line)) in col_str(&rej, "detail").iter().zip(expect) {
        assert!(detail.starts_with(&format!("line {line}:")), "{detail}");
    }
    let imu = table(&d, "imu_a");
    assert_eq!(rows(&imu), expect_rows);
    col_i64(&imu, "t_ns")
}

fn psins_damaged_lines() {
    let t = text_damage(
        "psins_damaged_lines.imu",
        8,
        &[("invalid_utf8", 7), ("parse_error", 10), ("parse_error", 12), ("unterminated_last_line", 16)],
    );
    // Sample k (1-based data line) at t0 + k·10 ms: the damaged lines leave holes.
    assert_eq!(t, [1, 2, 4, 5, 7, 9, 10, 11].map(|k| k * 10_000_000));
}

fn kfgins_damaged_lines() {
    let t = text_damage(
        "kfgins_damaged_lines.txt",
        1,
        &[
            ("parse_error", 3),
            ("parse_error", 4),
            ("invalid_utf8", 5),
            ("parse_error", 6),
            ("unterminated_last_line", 7),
        ],
    );
    assert_eq!(t, [1_000_010_000_000]);
}

/// A PSINS header whose numbers overflowed the sample-time arithmetic: refused, naming the
/// file, line and what is wrong; nothing written.
fn psins_header_refused(name: &str, what: &str) {
    let (r, d) = ingest_with(&[fixtures::path(name)], &IngestOptions::default());
    let e = r.err().unwrap_or_else(|| panic!("{name} was accepted"));
    let msg = e.to_string();
    assert!(matches!(e, IngestError::Text(rinspipe::log::text::TextError::Header { line: 3, .. })), "{msg}");
    assert!(msg.contains(name) && msg.contains(what), "{msg}");
    assert!(!d.path().join("ingest.json").exists());
}

fn psins_t0_1e10s() {
    psins_header_refused("psins_t0_1e10s.imu", "beyond ±100 years");
}

fn psins_interval_1e15ms() {
    psins_header_refused("psins_interval_1e15ms.imu", "over a day");
}

/// Log metadata is typed (`log::metadata`): a known key whose value does not parse is named in
/// the manifest's `metadata_conflicts` and left out of its `log_metadata` (the log keeps it),
/// foreign keys are kept verbatim, and the manifest written reads back strictly.
#[test]
fn log_metadata_that_does_not_parse_is_named_and_left_out() {
    use rinspipe::log::mcap_write::{LogWriter, LogWriterOptions};
    use rinspipe::log::{Stream, System};
    use rinspipe::schema::messages::ImuIncrement;
    let mut w = LogWriter::new(std::io::Cursor::new(Vec::new()), &LogWriterOptions::default()).unwrap();
    let meta: std::collections::BTreeMap<String, String> =
        [("imu_rate_hz.a", "fast"), ("origin_lat_deg", "95"), ("systems", "a"), ("vendor.firmware", "4.2")]
            .into_iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect();
    w.write_log_metadata(&meta).unwrap();
    let t0 = 1_767_225_618_000_000_000i64;
    for i in 0..10u64 {
        let m = ImuIncrement { t_ns: t0 + i as i64 * 5_000_000, seq: i, ..Default::default() };
        w.write(Stream::Imu(System::A), m.t_ns as u64, &m).unwrap();
    }
    let d = tempfile::tempdir().unwrap();
    let log = d.path().join("bad_metadata.mcap");
    std::fs::write(&log, w.finish().unwrap().into_inner()).unwrap();
    let (r, out) = ingest_with(std::slice::from_ref(&log), &IngestOptions::default());
    let r = r.unwrap();
    let notes = r.metadata_conflicts.join("\n");
    assert!(notes.contains("imu_rate_hz.a = \"fast\": not a number"), "{notes}");
    assert!(notes.contains("origin_lat_deg = \"95\""), "{notes}");
    assert_eq!(r.log_metadata.of(System::A).imu_rate_hz, None);
    assert_eq!(r.log_metadata.origin_lat_deg, None);
    assert_eq!(r.log_metadata.systems, Some(vec![System::A]));
    assert_eq!(r.log_metadata.other["vendor.firmware"], "4.2");
    let back = IngestManifest::read(out.path()).unwrap();
    assert_eq!(back.log_metadata, r.log_metadata);
    assert_eq!(back.metadata_conflicts, r.metadata_conflicts);
}
