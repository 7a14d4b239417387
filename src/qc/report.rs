//! The figures ingest reports per stream (the manifest's `streams`).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::series::{DtHistogram, SeriesCounts};

/// Figures of one stream for the report.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StreamReport {
    pub table: String,
    pub topic: String,
    pub rows: u64,
    pub nominal_dt_ns: i64,
    pub nominal_dt_source: String,
    pub series: SeriesCounts,
    pub dt_histogram: DtHistogram,
    pub reordered: u64,
    pub max_reorder_displacement_ns: i64,
    pub late_rejected: u64,
    pub unverified: u64,
    /// Rows per flag name.
    pub flag_counts: BTreeMap<String, u64>,
    /// MCAP log (receive) time minus sensor time, over all rows that have a log time.
    pub log_minus_sensor_time: Option<LagStats>,
    pub values: serde_json::Value,
}

/// min / max / mean of log time − sensor time, ns.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LagStats {
    pub min_ns: i64,
    pub max_ns: i64,
    pub mean_ns: f64,
    #[serde(skip)]
    pub(crate) sum: i128,
    pub rows: u64,
}

impl LagStats {
    pub(crate) fn add(&mut self, d: i64) {
        if self.rows == 0 {
            (self.min_ns, self.max_ns) = (d, d);
        }
        self.min_ns = self.min_ns.min(d);
        self.max_ns = self.max_ns.max(d);
        self.sum += d as i128;
        self.rows += 1;
    }
}
