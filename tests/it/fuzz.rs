//! Structure-aware fuzzing of the MCAP framing (issue 13): valid logs with bit flips,
//! truncations, splices, record-length and opcode mutations, ingested whole. Invariants: no
//! panic; every channel's accounting balances; an error only for a file that is not MCAP at
//! all; and exit 0 only when every message of the original log was decoded and no byte range
//! was damaged — anything lost is exit 3. The text readers (PSINS, KF-GINS) get the same
//! treatment line-wise: every data line of the damaged file is either a row or a rejection.
//! `RINSPIPE_FUZZ_CASES` sets the case count of each (default 192 in the suite; the long run in
//! BENCHMARKS.md used more).

use proptest::prelude::*;

use rinspipe::ingest::{IngestError, IngestOptions};
use rinspipe::log::mcap_read::McapReadError;

use crate::fixtures;
use crate::util::*;

/// Messages in each base log (fixtures::spec(): 200 + 200 IMU, 50 + 50 turntable, 2 fixes).
const MESSAGES: u64 = 502;

#[derive(Debug, Clone)]
enum Mutation {
    /// Flip bit `bit` of the byte at fraction `at` of the file.
    Flip { at: f64, bit: u8 },
    /// Keep the first fraction `at` of the file.
    Truncate { at: f64 },
    /// Copy `len` bytes from fraction `from` over fraction `to`.
    Splice { from: f64, to: f64, len: usize },
    /// Overwrite the length field of top-level record `rec` (modulo the count).
    Length { rec: usize, len: u64 },
    /// Overwrite the opcode of top-level record `rec`.
    Opcode { rec: usize, op: u8 },
}

fn mutation() -> impl Strategy<Value = Mutation> {
    let frac = 0.0..1.0f64;
    let lens = prop_oneof![Just(0u64), Just(1), 1u64..64, Just(1 << 20), Just(1 << 40), Just(u64::MAX)];
    prop_oneof![
        (frac.clone(), 0u8..8).prop_map(|(at, bit)| Mutation::Flip { at, bit }),
        frac.clone().prop_map(|at| Mutation::Truncate { at }),
        (frac.clone(), frac, 1usize..4096).prop_map(|(from, to, len)| Mutation::Splice { from, to, len }),
        (0usize..64, lens).prop_map(|(rec, len)| Mutation::Length { rec, len }),
        // Half of them MCAP's own opcodes: a record read as another known one is the hard case.
        (0usize..64, prop_oneof![1u8..=0x0F, any::<u8>()]).prop_map(|(rec, op)| Mutation::Opcode { rec, op }),
    ]
}

/// Offsets of the top-level records (after the magic, up to Data End).
fn records(b: &[u8]) -> Vec<usize> {
    let mut out = Vec::new();
    let mut at = 8usize;
    while at + 9 <= b.len() {
        out.push(at);
        let len = u64::from_le_bytes(b[at + 1..at + 9].try_into().unwrap());
        if b[at] == 0x0F || len > (b.len() - at) as u64 {
            break;
        }
        at += 9 + len as usize;
    }
    out
}

fn apply(b: &mut Vec<u8>, m: &Mutation) {
    let pos = |f: f64, n: usize| ((f * n as f64) as usize).min(n.saturating_sub(1));
    match *m {
        Mutation::Flip { at, bit } => {
            let i = pos(at, b.len());
            b[i] ^= 1 << bit;
        }
        Mutation::Truncate { at } => b.truncate(pos(at, b.len()).max(1)),
        Mutation::Splice { from, to, len } => {
            let (f, t) = (pos(from, b.len()), pos(to, b.len()));
            let n = len.min(b.len() - f).min(b.len() - t);
            let chunk = b[f..f + n].to_vec();
            b[t..t + n].copy_from_slice(&chunk);
        }
        Mutation::Length { rec, len } => {
            let r = records(b);
            if !r.is_empty() {
                let at = r[rec % r.len()];
                b[at + 1..at + 9].copy_from_slice(&len.to_le_bytes());
            }
        }
        Mutation::Opcode { rec, op } => {
            let r = records(b);
            if !r.is_empty() {
                let at = r[rec % r.len()];
                b[at] = op;
            }
        }
    }
}

fn cases() -> u32 {
    std::env::var("RINSPIPE_FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(192)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(), failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn damaged_logs_are_accounted_never_mixed_or_lost_silently(
        base in 0usize..3,
        muts in proptest::collection::vec(mutation(), 1..4),
    ) {
        let mut b = match base {
            0 => fixtures::good_bytes(),
            1 => fixtures::plain_bytes(),
            _ => std::fs::read(fixtures::path("no_summary.mcap")).unwrap(),
        };
        for m in &muts {
            apply(&mut b, m);
        }
        let d = tempfile::tempdir().unwrap();
        let log = d.path().join("fuzz.mcap");
        std::fs::write(&log, &b).unwrap();
        let (r, _out) = ingest_with(std::slice::from_ref(&log), &IngestOptions::default());
        match r {
            Err(IngestError::Mcap(McapReadError::NotMcap { .. } | McapReadError::Empty { .. })) => {}
            Err(e) => prop_assert!(false, "{muts:?}: unexpected error {e}"),
            Ok(r) => {
                let mut decoded = 0;
                for i in &r.inputs {
                    for (t, c) in &i.channels {
                        prop_assert!(c.balanced(), "{muts:?}: {t} does not balance: {c:?}");
                        decoded += c.decoded;
                    }
                }
                prop_assert_eq!(r.exit_code, if r.losses.is_empty() { 0 } else { 3 });
                if r.exit_code == 0 {
                    let damaged: usize = r.inputs.iter().map(|i| i.damaged_ranges.len()).sum();
                    prop_assert_eq!(damaged, 0, "{:?}", muts);
                    prop_assert!(decoded >= MESSAGES, "{muts:?}: exit 0 with {decoded} of {MESSAGES} messages decoded");
                }
            }
        }
    }
}

/// A damage of a text file: the MCAP mutations that do not need records, plus line-wise ones.
#[derive(Debug, Clone)]
enum TextMutation {
    Raw(Mutation),
    /// Insert `bytes` at fraction `at`.
    Insert {
        at: f64,
        bytes: Vec<u8>,
    },
    /// Remove `len` bytes at fraction `at`.
    Delete {
        at: f64,
        len: usize,
    },
    /// Repeat line `line` (modulo the count) in place.
    DuplicateLine {
        line: usize,
    },
}

fn text_mutation() -> impl Strategy<Value = TextMutation> {
    let frac = 0.0..1.0f64;
    // Bytes that matter to a line reader: separators, signs, digits, comment marks, invalid UTF-8.
    let byte = prop_oneof![
        Just(b'\n'),
        Just(b'\r'),
        Just(b' '),
        Just(b'-'),
        Just(b'.'),
        Just(b'e'),
        Just(b'%'),
        Just(b'#'),
        Just(0xffu8),
        Just(0xc2u8),
        Just(0xa0u8),
        b'0'..=b'9',
        any::<u8>()
    ];
    prop_oneof![
        mutation().prop_filter_map("needs MCAP records", |m| match m {
            Mutation::Length { .. } | Mutation::Opcode { .. } => None,
            m => Some(TextMutation::Raw(m)),
        }),
        (frac.clone(), proptest::collection::vec(byte, 1..24))
            .prop_map(|(at, bytes)| TextMutation::Insert { at, bytes }),
        (frac, 1usize..200).prop_map(|(at, len)| TextMutation::Delete { at, len }),
        (0usize..400).prop_map(|line| TextMutation::DuplicateLine { line }),
    ]
}

fn apply_text(b: &mut Vec<u8>, m: &TextMutation) {
    let pos = |f: f64, n: usize| ((f * n as f64) as usize).min(n);
    match m {
        TextMutation::Raw(m) => apply(b, m),
        TextMutation::Insert { at, bytes } => {
            let i = pos(*at, b.len());
            b.splice(i..i, bytes.iter().copied());
        }
        TextMutation::Delete { at, len } => {
            let i = pos(*at, b.len());
            let j = (i + len).min(b.len());
            b.drain(i..j);
        }
        TextMutation::DuplicateLine { line } => {
            let starts: Vec<usize> = std::iter::once(0)
                .chain(b.iter().enumerate().filter(|(_, &c)| c == b'\n').map(|(i, _)| i + 1))
                .filter(|&i| i < b.len())
                .collect();
            if let Some(&s) = starts.get(line % starts.len().max(1)) {
                let e = b[s..].iter().position(|&c| c == b'\n').map_or(b.len(), |k| s + k + 1);
                let copy = b[s..e].to_vec();
                b.splice(s..s, copy);
            }
        }
    }
}

/// The data lines of a text file as its format defines them, counted apart from the readers:
/// lines that are not blank (blank: UTF-8 and nothing but whitespace) and not comments; in
/// PSINS, `%` comments and then three header rows come first.
fn data_lines(b: &[u8], psins: bool) -> u64 {
    let (mut header, mut n) = (0, 0);
    for line in b.split_inclusive(|&c| c == b'\n') {
        if std::str::from_utf8(line).is_ok_and(|s| s.trim().is_empty()) {
            continue;
        }
        let first = line.iter().find(|c| !c.is_ascii_whitespace()).copied();
        if psins && header < 3 {
            if first != Some(b'%') {
                header += 1;
            }
            continue;
        }
        if !psins && matches!(first, Some(b'#' | b'%')) {
            continue;
        }
        n += 1;
    }
    n
}

/// The first `n` data lines of the real laser-gyro log, with its comments and header.
fn psins_bytes(n: usize) -> Vec<u8> {
    let text = std::fs::read_to_string(crate::util::shared_data().join("psins-lasergyro/lasergyro.imu")).unwrap();
    let mut out = String::new();
    let (mut header, mut data) = (0, 0);
    for line in text.lines() {
        let t = line.trim();
        if !t.is_empty() && !t.starts_with('%') {
            if header < 3 {
                header += 1;
            } else if data == n {
                break;
            } else {
                data += 1;
            }
        }
        out.push_str(line);
        out.push('\n');
    }
    out.into_bytes()
}

/// A KF-GINS text of `n` samples at 100 Hz, FRD, with a comment line.
fn kfgins_bytes(n: usize) -> Vec<u8> {
    let mut s = String::from("# t dthx dthy dthz dvx dvy dvz\n");
    for k in 1..=n {
        let t = 1000.0 + k as f64 * 0.01;
        s.push_str(&format!("{t:.2} 1.2e-7 -3.4e-7 7.3e-7 0.00012 -0.00034 -0.0980665\n"));
    }
    s.into_bytes()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(), failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn damaged_text_is_accounted_line_by_line(
        psins in any::<bool>(),
        muts in proptest::collection::vec(text_mutation(), 1..4),
    ) {
        let mut b = if psins { psins_bytes(300) } else { kfgins_bytes(300) };
        for m in &muts {
            apply_text(&mut b, m);
        }
        let d = tempfile::tempdir().unwrap();
        let log = d.path().join(if psins { "fuzz.imu" } else { "fuzz.txt" });
        std::fs::write(&log, &b).unwrap();
        let (r, out) = ingest_with(std::slice::from_ref(&log), &IngestOptions::default());
        match r {
            // Damage that makes the file another format, or takes its PSINS header.
            Err(IngestError::Text(_) | IngestError::Mcap(McapReadError::NotMcap { .. } | McapReadError::Empty { .. })) => {}
            Err(e) => prop_assert!(false, "{muts:?}: unexpected error {e}"),
            Ok(r) => {
                let lines = data_lines(&b, psins);
                let (mut seen, mut decoded) = (0, 0);
                for i in &r.inputs {
                    for (t, c) in &i.channels {
                        prop_assert!(c.balanced(), "{muts:?}: {t} does not balance: {c:?}");
                        seen += c.seen;
                        decoded += c.decoded;
                    }
                }
                prop_assert_eq!(seen, lines, "{:?}: every data line is seen once", muts);
                let table = |f: &str| {
                    let p = out.path().join(f);
                    if p.exists() { rows(&read_table(&p)) as u64 } else { 0 }
                };
                let (taken, rejected) = (table("imu_a.parquet"), table("rejected.parquet"));
                prop_assert_eq!(taken + rejected, lines, "{:?}: {} rows + {} rejected", muts, taken, rejected);
                prop_assert!(taken <= decoded, "{muts:?}");
                prop_assert_eq!(r.exit_code, if r.losses.is_empty() { 0 } else { 3 });
                if r.exit_code == 0 {
                    prop_assert_eq!(taken, lines, "{:?}: exit 0 with lines not taken", muts);
                }
            }
        }
    }
}
