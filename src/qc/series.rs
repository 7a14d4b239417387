//! Time-series checks shared by every stream: sequence and time gaps, time jumps, duplicates,
//! and the Δt histogram.

use serde::{Deserialize, Serialize};

use super::{event, flags, EventLog};

/// Δt histogram bin edges, as multiples of the nominal sample interval.
pub const DT_BIN_EDGES: [f64; 6] = [0.5, 0.9, 1.1, 1.5, 2.5, 10.0];
pub const DT_BIN_LABELS: [&str; 7] = ["<0.5", "0.5-0.9", "0.9-1.1", "1.1-1.5", "1.5-2.5", "2.5-10", ">=10"];

/// A time step further than this from the sequence-implied step is a time jump, in units of
/// the nominal interval.
pub const TIME_JUMP_TOLERANCE: f64 = 0.5;

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DtHistogram {
    pub nominal_dt_ns: i64,
    pub labels: Vec<String>,
    pub counts: [u64; 7],
    pub min_dt_ns: Option<i64>,
    pub max_dt_ns: Option<i64>,
    pub mean_dt_ns: Option<f64>,
    #[serde(skip)]
    sum: i128,
    #[serde(skip)]
    n: u64,
}

impl DtHistogram {
    fn add(&mut self, dt: i64) {
        let r = dt as f64 / self.nominal_dt_ns as f64;
        let bin = DT_BIN_EDGES.iter().position(|e| r < *e).unwrap_or(6);
        self.counts[bin] += 1;
        self.min_dt_ns = Some(self.min_dt_ns.map_or(dt, |m| m.min(dt)));
        self.max_dt_ns = Some(self.max_dt_ns.map_or(dt, |m| m.max(dt)));
        self.sum += dt as i128;
        self.n += 1;
    }

    /// Fills in the mean (kept out of the per-row path).
    pub fn finalize(&mut self) {
        self.mean_dt_ns = (self.n > 0).then(|| self.sum as f64 / self.n as f64);
    }
}

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SeriesCounts {
    pub rows: u64,
    pub first_t_ns: Option<i64>,
    pub last_t_ns: Option<i64>,
    pub sequence_gaps: u64,
    pub time_gaps: u64,
    pub missing_samples: u64,
    pub time_jumps: u64,
    pub sequence_resets: u64,
    pub duplicates: u64,
    pub time_not_increasing: u64,
    /// Contiguous runs split by gaps of at least `segment_gap_samples` missing samples.
    pub segments: u64,
}

/// Checks one stream's rows in sensor-time order.
#[derive(Debug)]
pub struct SeriesQc {
    stream: String,
    segment_gap_samples: u64,
    prev: Option<(i64, u64)>,
    pub hist: DtHistogram,
    pub counts: SeriesCounts,
}

impl SeriesQc {
    pub fn new(stream: &str, nominal_dt_ns: i64, segment_gap_samples: u64) -> Self {
        Self {
            stream: stream.to_string(),
            segment_gap_samples: segment_gap_samples.max(1),
            prev: None,
            hist: DtHistogram {
                nominal_dt_ns: nominal_dt_ns.max(1),
                labels: DT_BIN_LABELS.iter().map(|l| l.to_string()).collect(),
                ..Default::default()
            },
            counts: SeriesCounts::default(),
        }
    }

    pub fn nominal_dt_ns(&self) -> i64 {
        self.hist.nominal_dt_ns
    }

    /// Flags for the row at `t` with sequence `seq`; `same_payload` says whether its values equal
    /// the previous row's. Rows must come in non-decreasing `t`.
    pub fn check(&mut self, t: i64, seq: u64, same_payload: bool, ev: &mut EventLog) -> u32 {
        self.counts.rows += 1;
        self.counts.last_t_ns = Some(t);
        let Some((pt, ps)) = self.prev else {
            self.counts.first_t_ns = Some(t);
            self.counts.segments = 1;
            self.prev = Some((t, seq));
            return 0;
        };
        let dt = t - pt;
        // Sequence numbers are ≤ i64::MAX (checked at decode), so the difference fits in i64.
        let dseq = seq as i64 - ps as i64;
        let s = &self.stream;
        if dt <= 0 {
            if dseq == 0 && same_payload {
                self.counts.duplicates += 1;
                ev.push(event(s, "duplicate", t, t, 1, format!("t_ns {t} seq {seq} repeated with identical values")));
                return flags::DUPLICATE;
            }
            self.counts.time_not_increasing += 1;
            self.prev = Some((t, seq));
            ev.push(event(s, "time_not_increasing", t, t, 1, format!("t_ns {t} repeated with seq {ps} → {seq}")));
            return flags::TIME_NOT_INCREASING;
        }
        self.prev = Some((t, seq));
        self.hist.add(dt);
        let nominal = self.hist.nominal_dt_ns as f64;
        let mut f = 0;
        let mut missing = 0u64;
        if dseq > 1 {
            missing = (dseq - 1) as u64;
            self.counts.sequence_gaps += 1;
            f |= flags::GAP_BEFORE;
            ev.push(
                event(
                    s,
                    "sequence_gap",
                    pt,
                    t,
                    missing as i64,
                    format!("seq {ps} → {seq}: {missing} samples missing over {:.6} s", dt as f64 * 1e-9),
                )
                .with_value(dt as f64 * 1e-9, "s"),
            );
        } else if dseq <= 0 {
            self.counts.sequence_resets += 1;
            ev.push(event(s, "sequence_reset", pt, t, 1, format!("seq {ps} → {seq} while time advanced {dt} ns")));
        }
        // Time step implied by the sequence counter (one step when the counter does not help).
        let steps = if dseq >= 1 { dseq as f64 } else { 1.0 };
        let err = dt as f64 - steps * nominal;
        if err.abs() > TIME_JUMP_TOLERANCE * nominal {
            // Counter says contiguous (or is unusable) but time skipped: a gap when the counter
            // is unusable, else a clock jump.
            let m = ((dt as f64 / nominal).round() as u64).saturating_sub(1);
            if dseq < 1 && err > 0.0 {
                if m > 0 {
                    missing = missing.max(m);
                    self.counts.time_gaps += 1;
                    f |= flags::GAP_BEFORE;
                    let detail = format!("Δt {dt} ns ≈ {m} missing samples (sequence counter unusable)");
                    ev.push(event(s, "time_gap", pt, t, m as i64, detail).with_value(dt as f64 * 1e-9, "s"));
                }
            } else {
                self.counts.time_jumps += 1;
                f |= flags::TIME_JUMP;
                let detail = format!("Δt {dt} ns for {dseq} sequence step(s) (nominal {} ns each)", nominal as i64);
                ev.push(event(s, "time_jump", pt, t, 1, detail).with_value(err * 1e-9, "s"));
            }
        }
        self.counts.missing_samples += missing;
        if missing >= self.segment_gap_samples {
            self.counts.segments += 1;
        }
        f
    }
}

/// Median of the positive steps of sorted times: the nominal interval when no rate is declared.
pub fn median_dt_ns(times: impl Iterator<Item = i64>) -> Option<i64> {
    let mut prev = None;
    let mut d: Vec<i64> = Vec::new();
    for t in times {
        if let Some(p) = prev {
            if t > p {
                d.push(t - p);
            }
        }
        prev = Some(t);
    }
    if d.is_empty() {
        return None;
    }
    let mid = d.len() / 2;
    Some(*d.select_nth_unstable(mid).1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaps_jumps_and_duplicates_are_told_apart() {
        let mut ev = EventLog::default();
        let mut q = SeriesQc::new("imu_a", 5_000_000, 1);
        let rows = [
            (0, 1, false),
            (5_000_000, 2, false),
            (5_000_000, 2, true),   // duplicate
            (20_000_000, 5, false), // 2 missing by sequence
            (35_000_000, 6, false), // time jump: one step, 15 ms
            (40_000_000, 7, false),
            (40_000_000, 8, false), // same time, other seq
        ];
        let f: Vec<u32> = rows.iter().map(|&(t, s, same)| q.check(t, s, same, &mut ev)).collect();
        assert_eq!(f, [0, 0, flags::DUPLICATE, flags::GAP_BEFORE, flags::TIME_JUMP, 0, flags::TIME_NOT_INCREASING]);
        assert_eq!(q.counts.missing_samples, 2);
        assert_eq!(q.counts.duplicates, 1);
        assert_eq!(q.counts.segments, 2);
        assert_eq!(q.hist.counts.iter().sum::<u64>(), 4);
        assert_eq!(q.hist.counts[2], 2); // two 1.0× steps
    }

    #[test]
    fn median_ignores_repeats() {
        assert_eq!(median_dt_ns([0, 10, 20, 20, 30, 100].into_iter()), Some(10));
        assert_eq!(median_dt_ns([5].into_iter()), None);
    }
}
