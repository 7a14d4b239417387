//! Structure-aware fuzzing of the MCAP framing (issue 13): valid logs with bit flips,
//! truncations, splices, record-length and opcode mutations, ingested whole. Invariants: no
//! panic; every channel's accounting balances; an error only for a file that is not MCAP at
//! all; and exit 0 only when every message of the original log was decoded and no byte range
//! was damaged — anything lost is exit 3. `RINSPIPE_FUZZ_CASES` sets the case count (default
//! 192 in the suite; the long run in BENCHMARKS.md used more).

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
        (0usize..64, any::<u8>()).prop_map(|(rec, op)| Mutation::Opcode { rec, op }),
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
