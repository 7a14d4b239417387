//! The fixture corpus: tiny MCAP logs in `tests/fixtures/`, good and damaged, each with its
//! expected accounting in `corpus.rs`. They are committed (golden bad files); this module
//! regenerates them: `RINSPIPE_UPDATE_FIXTURES=1 cargo nextest run fixtures::regenerate`.

use std::io::Cursor;
use std::path::{Path, PathBuf};

use rinspipe::log::mcap_write::{LogCompression, LogWriter, LogWriterOptions};
use rinspipe::log::{Stream, System};
use rinspipe::schema::messages::{CdrMessage, ImuIncrement};
use rinspipe::sim::demo::{metadata, write_demo, DemoSpec};

pub fn dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures")
}

pub fn path(name: &str) -> PathBuf {
    dir().join(name)
}

/// One second of the demo log: 200 + 200 IMU, 50 + 50 turntable, 2 reference messages.
pub fn spec() -> DemoSpec {
    DemoSpec { duration_s: 1.0, ..DemoSpec::default() }
}

fn small_chunks(compression: LogCompression, summary: bool) -> LogWriterOptions {
    LogWriterOptions { compression, chunk_size: 8 * 1024, summary, level: 0, background: false }
}

fn demo(opts: &LogWriterOptions) -> Vec<u8> {
    demo_of(&spec(), opts)
}

fn demo_of(spec: &DemoSpec, opts: &LogWriterOptions) -> Vec<u8> {
    write_demo(Cursor::new(Vec::new()), spec, opts).expect("demo log").0.into_inner()
}

/// IMU A messages of the demo, decoded again, for fixtures that rewrite the stream.
fn imu_a_messages() -> Vec<ImuIncrement> {
    use rinspipe::log::mcap_read::{scan, ChannelInfo, RawMessage, Visitor};
    struct V(Vec<ImuIncrement>);
    impl Visitor for V {
        fn message(&mut self, c: Option<&ChannelInfo>, m: RawMessage<'_>) -> std::ops::ControlFlow<()> {
            if c.is_some_and(|c| c.topic == "/rins_a/imu") {
                self.0.push(ImuIncrement::decode(m.data).unwrap());
            }
            std::ops::ControlFlow::Continue(())
        }
    }
    let tmp = tempfile::NamedTempFile::new().unwrap();
    std::fs::write(tmp.path(), demo(&LogWriterOptions::default())).unwrap();
    let mut v = V(Vec::new());
    scan(tmp.path(), &mut v).unwrap();
    v.0
}

/// Writes IMU A messages (in the given order) plus the metadata, nothing else.
fn imu_log(msgs: &[ImuIncrement], extra: impl FnOnce(&mut LogWriter<Cursor<Vec<u8>>>)) -> Vec<u8> {
    let mut w = LogWriter::new(Cursor::new(Vec::new()), &small_chunks(LogCompression::Zstd, true)).unwrap();
    w.write_metadata(&metadata(&spec())).unwrap();
    w.declare(Stream::Imu(System::A)).unwrap();
    for m in msgs {
        w.write(Stream::Imu(System::A), m.t_ns as u64, m).unwrap();
    }
    extra(&mut w);
    w.finish().unwrap().into_inner()
}

/// Offsets and lengths of the chunk records, found by walking the top-level records (a file
/// without a summary).
pub fn chunk_offsets_linear(bytes: &[u8]) -> Vec<(u64, u64)> {
    let mut out = Vec::new();
    let mut at = 8usize;
    while at + 9 <= bytes.len() {
        let op = bytes[at];
        let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
        if op == 0x06 {
            out.push((at as u64, (9 + len) as u64));
        }
        if op == 0x0F {
            break;
        }
        at += 9 + len;
    }
    out
}

/// Offsets of the chunk records of a file with a summary.
pub fn chunk_offsets(bytes: &[u8]) -> Vec<(u64, u64)> {
    let s = mcap::Summary::read(bytes).unwrap().expect("summary");
    let mut v: Vec<(u64, u64)> = s.chunk_indexes.iter().map(|c| (c.chunk_start_offset, c.chunk_length)).collect();
    v.sort();
    v
}

/// The good zstd log the damaged fixtures are cut from.
pub fn good_bytes() -> Vec<u8> {
    demo(&small_chunks(LogCompression::Zstd, true))
}

/// The same log with uncompressed chunks.
pub fn plain_bytes() -> Vec<u8> {
    demo(&small_chunks(LogCompression::None, true))
}

/// (file name, bytes) of every fixture.
pub fn build() -> Vec<(&'static str, Vec<u8>)> {
    let good = good_bytes();
    let chunks = chunk_offsets(&good);
    assert!(chunks.len() >= 4, "fixture needs several chunks");
    let mut out = vec![("good.mcap", good.clone())];

    // Cut in the middle of the third chunk.
    let (c3, l3) = chunks[2];
    out.push(("truncated_mid_chunk.mcap", good[..(c3 + l3 / 2) as usize].to_vec()));

    // A chunk that was never closed: the writer died with the length still u64::MAX. An
    // uncompressed chunk, so its complete messages can be recovered.
    let plain = plain_bytes();
    let pc = chunk_offsets(&plain);
    let (c4, l4) = pc[3];
    let mut unclosed = plain[..(c4 + l4 * 2 / 3) as usize].to_vec();
    unclosed[c4 as usize + 1..c4 as usize + 9].copy_from_slice(&u64::MAX.to_le_bytes());
    out.push(("unclosed_chunk.mcap", unclosed));

    // Uncompressed chunks, one payload byte flipped inside the second chunk.
    let mut bad_crc = plain.clone();
    let flip = (pc[1].0 + pc[1].1 / 2) as usize;
    bad_crc[flip] ^= 0x40;
    out.push(("bad_chunk_crc.mcap", bad_crc));

    out.push(("no_summary.mcap", demo(&small_chunks(LogCompression::Lz4, false))));
    // The next second of the same trial (the recorder's second file: same channel ids), no
    // summary, a payload byte of its first chunk — the one with every Schema and Channel
    // record — flipped: alone, nothing after that chunk has a channel.
    let next = DemoSpec { t0_ns: spec().t0_ns + 1_000_000_000, ..spec() };
    let mut part2 = demo_of(&next, &small_chunks(LogCompression::None, false));
    let c = chunk_offsets_linear(&part2);
    part2[(c[0].0 + c[0].1 / 2) as usize] ^= 0x40;
    out.push(("trial_part2_channels_lost.mcap", part2));

    let imu = imu_a_messages();
    // Swap neighbours: every 10th message arrives after the one that follows it.
    let mut ooo = imu.clone();
    for i in (0..ooo.len() - 1).step_by(10) {
        ooo.swap(i, i + 1);
    }
    out.push(("out_of_order.mcap", imu_log(&ooo, |_| {})));

    // Messages 50, 100, 150 written twice.
    let mut dup = Vec::new();
    for (i, m) in imu.iter().enumerate() {
        dup.push(*m);
        if i > 0 && i % 50 == 0 {
            dup.push(*m);
        }
    }
    out.push(("duplicates.mcap", imu_log(&dup, |_| {})));

    // Samples 60..63 (4) and 120 (1) missing.
    let gaps: Vec<ImuIncrement> =
        imu.iter().enumerate().filter(|(i, _)| !(60..64).contains(i) && *i != 120).map(|(_, m)| *m).collect();
    out.push(("gaps.mcap", imu_log(&gaps, |_| {})));

    // A foreign channel, our topic with a foreign schema, our topic with another encoding.
    out.push((
        "unknown_schema_or_encoding.mcap",
        imu_log(&imu[..20], |w| {
            let diag = w.add_raw_channel("/diagnostics", "diag", "jsonschema", b"{}", "json").unwrap();
            let other =
                w.add_raw_channel("/rins_b/imu", "sensor_msgs/msg/Imu", "ros2msg", b"# foreign", "cdr").unwrap();
            let json = w
                .add_raw_channel("/rins_b/turntable", "rinspipe_msgs/msg/TurntableAngle", "ros2msg", b"", "json")
                .unwrap();
            for i in 0..3u64 {
                w.write_raw(diag, 1_767_225_618_000_000_000 + i, b"{\"ok\":true}").unwrap();
                w.write_raw(other, 1_767_225_618_000_000_000 + i, &[0u8; 64]).unwrap();
                w.write_raw(json, 1_767_225_618_000_000_000 + i, b"{}").unwrap();
            }
        }),
    ));

    // Message 10 cut to 40 bytes.
    out.push((
        "short_message.mcap",
        imu_log(&[], |w| {
            let id = w.declare(Stream::Imu(System::A)).unwrap();
            for (i, m) in imu.iter().take(20).enumerate() {
                let mut b = Vec::new();
                m.encode(&mut b);
                if i == 10 {
                    b.truncate(40);
                }
                w.write_raw(id, m.t_ns as u64, &b).unwrap();
            }
        }),
    ));

    // NaN in dθx of samples 5 and 6, +∞ in dv_z of sample 7.
    let mut nan = imu[..20].to_vec();
    nan[5].dtheta_rad[0] = f64::NAN;
    nan[6].dtheta_rad[0] = f64::NAN;
    nan[7].dv_mps[2] = f64::INFINITY;
    out.push(("nan_values.mcap", imu_log(&nan, |_| {})));

    // Cut exactly where the third chunk begins: every record before it intact, no Data End,
    // no footer (a recorder that stopped between two writes).
    out.push(("cut_at_record_boundary.mcap", good[..chunks[2].0 as usize].to_vec()));
    // Two complete logs in one file (`cat a.mcap b.mcap`).
    out.push(("concatenated_logs.mcap", [good.clone(), good.clone()].concat()));
    // A complete log and 20 bytes that are not another log.
    out.push(("trailing_bytes.mcap", [good.clone(), b"not an mcap log tail".to_vec()].concat()));

    // No summary, and the second chunk's opcode byte damaged (0x06 → 0x46): without chunk
    // indexes only the framing can tell, and the message indexes after it count the loss.
    let ns = demo(&small_chunks(LogCompression::Lz4, false));
    let nsc = chunk_offsets_linear(&ns);
    // The second chunk with its opcode byte set to `op`.
    let second_as = |op: u8| {
        let mut b = ns.clone();
        b[nsc[1].0 as usize] = op;
        b
    };
    out.push(("damaged_chunk_opcode.mcap", second_as(0x46)));
    // The same chunk's opcode turned into another known one whose body parses from a chunk's
    // first bytes (0x06 → 0x0E, a summary offset; found by the long fuzz run) …
    out.push(("chunk_as_summary_offset.mcap", second_as(0x0E)));
    // … or a Data End's (0x06 → 0x0F): not the end of the data, the chunks after it are read …
    out.push(("chunk_as_data_end.mcap", second_as(0x0F)));
    // … or an Attachment's (0x06 → 0x09), which the scan does not read but frames.
    out.push(("chunk_as_attachment.mcap", second_as(0x09)));
    // The summary-offset case in the second of two concatenated logs: every log's data
    // section is checked, not only the first's.
    out.push(("concatenated_second_damaged.mcap", [good.clone(), second_as(0x0E)].concat()));
    // A real attachment (a calibration file, say) and nothing else: framed, not damage.
    let mut w = mcap::Writer::new(Cursor::new(Vec::new())).unwrap();
    w.attach(&mcap::Attachment {
        log_time: 1,
        create_time: 2,
        name: "calibration.json".into(),
        media_type: "application/json".into(),
        data: std::borrow::Cow::Borrowed(b"{\"mounting_b_arcsec\": [1.5, -2.0, 0.5]}"),
    })
    .unwrap();
    w.finish().unwrap();
    out.push(("attachment_only.mcap", w.into_inner().into_inner()));
    // No summary, the first two chunks swapped: the second chunk's messages come before the
    // first chunk's Channel records that define their channels.
    let (a, la) = (nsc[0].0 as usize, nsc[0].1 as usize);
    let (b, lb) = (nsc[1].0 as usize, nsc[1].1 as usize);
    assert_eq!(b, a + la, "adjacent chunks");
    let later = [&ns[..a], &ns[b..b + lb], &ns[a..a + la], &ns[b + lb..]].concat();
    out.push(("channel_defined_later.mcap", later));
    // An uncompressed chunk whose CRC field is 0 (not checked) with its first record's length
    // corrupted: the chunk passes, its records do not.
    let mut crc0 = plain.clone();
    let c = pc[1].0 as usize;
    crc0[c + 9 + 24..c + 9 + 28].copy_from_slice(&0u32.to_le_bytes());
    let records = c + 9 + 8 + 8 + 8 + 4 + 4 + 8;
    crc0[records + 1..records + 9].copy_from_slice(&(1u64 << 40).to_le_bytes());
    out.push(("crc0_bad_inner_length.mcap", crc0));

    // A chunk that claims to decompress to 1 GiB (a decompression bomb's header): refused
    // before anything is allocated.
    let mut bomb = good.clone();
    let c = chunks[1].0 as usize;
    bomb[c + 9 + 16..c + 9 + 24].copy_from_slice(&(1u64 << 30).to_le_bytes());
    out.push(("decompression_bomb.mcap", bomb));

    // Sensor times at the ends of the i64 range among ordinary ones (a corrupt clock field).
    let t0 = 1_767_225_618_000_000_000i64;
    let times = [t0, t0 + 5_000_000, i64::MIN + 3, t0 + 10_000_000, i64::MAX - 2, t0 + 15_000_000, i64::MIN, i64::MAX];
    let extreme: Vec<ImuIncrement> =
        times.iter().enumerate().map(|(i, &t)| ImuIncrement { t_ns: t, seq: i as u64, ..Default::default() }).collect();
    let mut w = LogWriter::new(Cursor::new(Vec::new()), &LogWriterOptions::default()).unwrap();
    for (i, m) in extreme.iter().enumerate() {
        w.write(Stream::Imu(System::A), (t0 + i as i64) as u64, m).unwrap();
    }
    out.push(("extreme_sensor_times.mcap", w.finish().unwrap().into_inner()));

    // The summary's Statistics record altered (its message count), the footer's summary CRC
    // left as written: the summary is not trusted, the file is read linearly.
    let mut stats = good.clone();
    let footer = stats.len() - 37;
    let mut at = u64::from_le_bytes(stats[footer + 9..footer + 17].try_into().unwrap()) as usize;
    while stats[at] != 0x0B {
        at += 9 + u64::from_le_bytes(stats[at + 1..at + 9].try_into().unwrap()) as usize;
    }
    // op, length, then message_count (u64): its low byte.
    stats[at + 9] ^= 0x01;
    out.push(("summary_crc_mismatch.mcap", stats));

    out.extend(text_fixtures());
    out.push(("empty.mcap", Vec::new()));
    out.push(("not_an_mcap_file.mcap", b"t,dtheta_x,dtheta_y\n0.005,1e-6,2e-6\n".to_vec()));
    out
}

/// The PSINS header of the real laser-gyro log (../shared/data/psins-lasergyro), with `t0_s`
/// and `ts_ms` in its second row.
fn psins_header(t0_s: &str, ts_ms: &str) -> String {
    format!(
        "% PSINS-format SIMU log file (a fixture: the laser-gyro log's header)\n\
         0.000000 0.000000 -90.600000 0.000000 0.000000 0.000000\n\
         34.24604800 108.90966400 380.000 {t0_s} {ts_ms} 9.780327\n\
         0.100000 0.100000 0.100000 125.000 125.000 125.000\n"
    )
}

/// Damaged text inputs (PSINS and KF-GINS) and PSINS headers whose numbers overflowed the
/// time arithmetic.
fn text_fixtures() -> Vec<(&'static str, Vec<u8>)> {
    let counts = |k: usize| format!("{} {} {} {} {} {}\n", k % 3, -1, 2, 0, 1, 80);
    // 12 data lines: line 7 (the 3rd data line) has an invalid UTF-8 byte, line 10 five
    // columns, line 12 a float where a count belongs; the last one is cut mid-number.
    let mut psins = psins_header("0.000000", "10.000000").into_bytes();
    for k in 0..12 {
        let mut line = counts(k).into_bytes();
        match k {
            2 => line[0] = 0xff,
            5 => line = b"2 -1 2 0 1\n".to_vec(),
            7 => line = b"1 -1 2.5 0 1 80\n".to_vec(),
            11 => line.truncate(line.len() - 2),
            _ => {}
        }
        psins.extend(line);
    }
    let kf = concat!(
        "# t dthx dthy dthz dvx dvy dvz (FRD)\n",
        "1000.01 1e-5 2e-5 3e-5 0.1 0.2 -0.098\n",
        "1000.02 1e-5 2e-5 3e-5 0.1 0.2\n",
        "1e3 1e-5 2e-5 3e-5 0.1 0.2 -0.098\n",
        "1000.04 1e-5 2e-5 3e-5 0.1 0.2 -0.098\n",
        "1000.05 1e-5 2e-5 x 0.1 0.2 -0.098\n",
        "1000.06 1e-5 2e-5 3e-5 0.1 0.2 -0.0",
    );
    let mut kf = kf.as_bytes().to_vec();
    let at = kf.windows(7).position(|w| w == b"1000.04").unwrap() + 3;
    kf[at] = 0xc3;
    vec![
        ("psins_damaged_lines.imu", psins),
        ("kfgins_damaged_lines.txt", kf),
        // A start time of 1e10 s and an interval of 1e15 ms: i64 overflow once, refused now.
        ("psins_t0_1e10s.imu", [psins_header("1e10", "10.0"), counts(0)].concat().into_bytes()),
        ("psins_interval_1e15ms.imu", [psins_header("0.0", "1e15"), counts(0)].concat().into_bytes()),
    ]
}

#[test]
#[ignore = "writes tests/fixtures; run with RINSPIPE_UPDATE_FIXTURES=1"]
fn regenerate() {
    assert!(std::env::var_os("RINSPIPE_UPDATE_FIXTURES").is_some(), "set RINSPIPE_UPDATE_FIXTURES=1");
    std::fs::create_dir_all(dir()).unwrap();
    for (name, bytes) in build() {
        std::fs::write(path(name), bytes).unwrap();
    }
}
