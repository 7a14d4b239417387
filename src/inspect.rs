//! `inspect`: a cheap summary of a log or a dataset, like `mcap info`.

use std::collections::BTreeMap;
use std::ops::ControlFlow;
use std::path::Path;

use serde::Serialize;

use crate::ingest::{detect_format, IngestError, InputFormat};
use crate::log::mcap_read::{self, ChannelInfo, DamagedRange, RawMessage, Visitor};
use crate::log::Stream;

#[derive(Debug, Clone, Default, Serialize)]
pub struct ChannelSummary {
    pub topic: String,
    pub schema: String,
    pub message_encoding: String,
    pub messages: u64,
    pub first_log_time_ns: Option<u64>,
    pub last_log_time_ns: Option<u64>,
    /// Sensor-time figures, for our channels.
    pub first_t_ns: Option<i64>,
    pub last_t_ns: Option<i64>,
    pub min_rate_hz: Option<f64>,
    pub max_rate_hz: Option<f64>,
    pub mean_rate_hz: Option<f64>,
    pub sequence_gaps: u64,
    pub missing_samples: u64,
    pub out_of_order: u64,
    pub undecodable: u64,
    #[serde(skip)]
    prev: Option<(i64, u64)>,
    #[serde(skip)]
    min_dt: Option<i64>,
    #[serde(skip)]
    max_dt: Option<i64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct LogSummary {
    pub path: String,
    pub bytes: u64,
    pub profile: Option<String>,
    pub library: Option<String>,
    pub has_summary: bool,
    pub chunks: u64,
    pub compression: BTreeMap<String, u64>,
    pub channels: Vec<ChannelSummary>,
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    pub damaged: Vec<DamagedRange>,
}

#[derive(Default)]
struct Collect {
    ch: BTreeMap<u16, ChannelSummary>,
    md: BTreeMap<String, BTreeMap<String, String>>,
}

fn sensor_time(topic: &str, data: &[u8]) -> Option<(i64, u64)> {
    let m = crate::ingest::AnyMsg::decode(Stream::from_topic(topic)?, data).ok()?;
    Some((m.t_ns(), m.seq()))
}

impl Visitor for Collect {
    fn channel(&mut self, c: &ChannelInfo) {
        let e = self.ch.entry(c.id).or_default();
        e.topic = c.topic.clone();
        e.schema = c.schema_name.clone();
        e.message_encoding = c.message_encoding.clone();
    }
    fn metadata(&mut self, name: &str, map: &BTreeMap<String, String>) {
        self.md.insert(name.to_string(), map.clone());
    }
    fn message(&mut self, _c: Option<&ChannelInfo>, m: RawMessage<'_>) -> ControlFlow<()> {
        let e = self.ch.entry(m.channel_id).or_default();
        e.messages += 1;
        e.first_log_time_ns.get_or_insert(m.log_time);
        e.last_log_time_ns = Some(m.log_time);
        match sensor_time(&e.topic, m.data) {
            Some((t, seq)) => {
                e.first_t_ns = Some(e.first_t_ns.map_or(t, |x| x.min(t)));
                e.last_t_ns = Some(e.last_t_ns.map_or(t, |x| x.max(t)));
                if let Some((pt, ps)) = e.prev {
                    // Saturating: a corrupt time field near the ends of the range is counted,
                    // not an overflow.
                    let dt = t.saturating_sub(pt);
                    if dt < 0 {
                        e.out_of_order += 1;
                    } else if dt > 0 {
                        e.min_dt = Some(e.min_dt.map_or(dt, |x| x.min(dt)));
                        e.max_dt = Some(e.max_dt.map_or(dt, |x| x.max(dt)));
                    }
                    if seq > ps.saturating_add(1) {
                        e.sequence_gaps += 1;
                        e.missing_samples = e.missing_samples.saturating_add(seq - ps - 1);
                    }
                }
                e.prev = Some((t, seq));
            }
            None if Stream::from_topic(&e.topic).is_some() => e.undecodable += 1,
            None => {}
        }
        ControlFlow::Continue(())
    }
}

/// Summarises one MCAP log (a full scan: fast, and exact on damaged files).
pub fn inspect_log(path: &Path) -> Result<LogSummary, IngestError> {
    if detect_format(path)? != InputFormat::Mcap {
        return Err(IngestError::Usage(format!(
            "{}: inspect reads MCAP logs and ingested datasets; ingest text formats first",
            path.display()
        )));
    }
    let mut c = Collect::default();
    let scan = mcap_read::scan(path, &mut c)?;
    let channels =
        c.ch.into_values()
            .map(|mut e| {
                e.max_rate_hz = e.min_dt.map(|d| 1e9 / d as f64);
                e.min_rate_hz = e.max_dt.map(|d| 1e9 / d as f64);
                if let (Some(a), Some(b)) = (e.first_t_ns, e.last_t_ns) {
                    if b > a && e.messages > 1 {
                        // In i128: a span of corrupt times may exceed i64.
                        e.mean_rate_hz = Some((e.messages - 1) as f64 * 1e9 / (b as i128 - a as i128) as f64);
                    }
                }
                e
            })
            .collect();
    Ok(LogSummary {
        path: path.display().to_string(),
        bytes: scan.file_size,
        profile: scan.profile.clone(),
        library: scan.library.clone(),
        has_summary: scan.has_summary,
        chunks: scan.chunks,
        compression: scan.compression.clone(),
        channels,
        metadata: c.md,
        damaged: scan.damaged.clone(),
    })
}

/// Summarises an ingested dataset directory from its `ingest.json` and Parquet footers, with
/// each table checked against the manifest (`manifest`: "ok" or why not).
pub fn inspect_dataset(dir: &Path) -> Result<serde_json::Value, IngestError> {
    use parquet::file::reader::{FileReader, SerializedFileReader};
    let io = |source| IngestError::Io { path: dir.display().to_string(), source };
    let mut tables = Vec::new();
    let mut entries: Vec<_> = std::fs::read_dir(dir).map_err(io)?.filter_map(|e| e.ok()).map(|e| e.path()).collect();
    entries.sort();
    let manifest = crate::dataset::manifest::IngestManifest::read(dir);
    for p in entries.iter().filter(|p| p.extension().is_some_and(|e| e == "parquet")) {
        let f = std::fs::File::open(p).map_err(|source| IngestError::Io { path: p.display().to_string(), source })?;
        let r = SerializedFileReader::new(f)
            .map_err(|e| IngestError::Usage(format!("{}: not a readable Parquet file: {e}", p.display())))?;
        let md = r.metadata();
        tables.push(serde_json::json!({
            "file": p.file_name().map(|n| n.to_string_lossy().to_string()),
            "rows": md.file_metadata().num_rows(),
            "row_groups": md.num_row_groups(),
            "columns": md.file_metadata().schema_descr().num_columns(),
            "bytes": std::fs::metadata(p).map(|m| m.len()).unwrap_or(0),
            // "ok", or why the dataset's manifest does not vouch for the file.
            "manifest": match manifest.as_ref().map_err(|e| e.to_string()).and_then(|m| crate::dataset::check_listed(m, p)) {
                Ok(()) => "ok".to_string(),
                Err(why) => why,
            },
        }));
    }
    let report = manifest.as_ref().ok();
    let summary: Vec<serde_json::Value> = report
        .map(|r| {
            r.streams
                .iter()
                .map(|s| {
                    serde_json::json!({
                        "table": s.table, "rows": s.rows, "first_t_ns": s.series.first_t_ns, "last_t_ns": s.series.last_t_ns,
                        "nominal_dt_ns": s.nominal_dt_ns, "missing_samples": s.series.missing_samples, "flag_counts": s.flag_counts,
                    })
                })
                .collect()
        })
        .unwrap_or_default();
    Ok(serde_json::json!({
        "dataset": dir.display().to_string(),
        // Why the manifest cannot be used, when it cannot.
        "manifest_error": manifest.as_ref().err().map(|e| e.to_string()),
        "exit_code": report.map(|r| r.exit_code),
        "losses": report.map(|r| &r.losses),
        "time_scale": report.map(|r| r.time_scale),
        "streams": summary,
        "clock_offset_b_vs_a": report.map(|r| &r.clock_offset_b_vs_a),
        "tables": tables,
    }))
}
