//! Record accounting and quality checks. The detectors are pure: they take rows in sensor-time
//! order and return flags and events; they never drop a row.

/// The `qc_flags` bits are part of the table schema; the detectors here set them.
pub use crate::schema::flags;
pub mod accounting;
pub mod clock;
pub mod encoder;
pub mod latency;
pub mod report;
pub mod series;
pub mod values;

use std::collections::BTreeMap;

use serde::Serialize;

/// Events listed per (stream, kind) before further ones are only counted.
pub const MAX_EVENTS_PER_KIND: u64 = 10_000;

/// One QC finding (a row of `qc_events.parquet`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct QcEvent {
    pub stream: String,
    pub kind: &'static str,
    pub t_ns: Option<i64>,
    pub t_end_ns: Option<i64>,
    pub count: i64,
    pub value: Option<f64>,
    pub value_unit: Option<&'static str>,
    pub detail: String,
}

impl QcEvent {
    /// The event with its kind-specific figure.
    pub fn with_value(mut self, value: f64, unit: &'static str) -> Self {
        self.value = Some(value);
        self.value_unit = Some(unit);
        self
    }
}

/// Collects events with a cap per kind; the totals stay exact.
#[derive(Debug, Default)]
pub struct EventLog {
    pub events: Vec<QcEvent>,
    /// (stream, kind) → (events, affected samples), including the ones not listed.
    pub totals: BTreeMap<(String, &'static str), (u64, i64)>,
}

impl EventLog {
    pub fn push(&mut self, e: QcEvent) {
        let t = self.totals.entry((e.stream.clone(), e.kind)).or_default();
        t.0 += 1;
        t.1 += e.count;
        if t.0 <= MAX_EVENTS_PER_KIND {
            self.events.push(e);
        }
    }

    /// Events not listed because of the cap, per (stream, kind).
    pub fn unlisted(&self) -> Vec<(String, &'static str, u64)> {
        self.totals
            .iter()
            .filter(|(_, (n, _))| *n > MAX_EVENTS_PER_KIND)
            .map(|((s, k), (n, _))| (s.clone(), *k, n - MAX_EVENTS_PER_KIND))
            .collect()
    }
}

/// A constructor shorthand used by the detectors.
pub fn event(stream: &str, kind: &'static str, t: i64, t_end: i64, count: i64, detail: String) -> QcEvent {
    QcEvent {
        stream: stream.to_string(),
        kind,
        t_ns: Some(t),
        t_end_ns: Some(t_end),
        count,
        value: None,
        value_unit: None,
        detail,
    }
}
