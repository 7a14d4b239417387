//! The dataset's manifest, `ingest.json`: what ingest read and wrote, and the one typed value
//! that every later stage reads (replay, report, inspect, `--if-exists skip`). Written last, so
//! a dataset without it is one that ingest did not complete. Read strictly: a missing key, a
//! key this version does not know, or a value of the wrong type is an error naming the file
//! and the key — never a default.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::TableOutput;
use crate::log::metadata::LogMetadata;
use crate::log::text::PsinsHeader;
use crate::log::System;
use crate::qc::accounting::FileAccount;
use crate::qc::clock::ClockSummary;
use crate::qc::encoder::EncoderNoise;
use crate::qc::report::StreamReport;
use crate::time::TimeScale;

/// File name of the manifest inside a dataset directory.
pub const MANIFEST_FILE: &str = "ingest.json";
/// Version of the manifest's layout (`ingest_report_version`); a reader refuses another one.
/// 2: the clock of B as a track with an observability status (was a line); the IMU–encoder
/// latency per system.
pub const MANIFEST_VERSION: u32 = 2;

/// Everything `ingest.json` says.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IngestManifest {
    pub ingest_report_version: u32,
    pub producer: String,
    pub table_schema_version: u32,
    pub exit_code: i32,
    pub exit_reason: String,
    /// Each unintended loss, in words; empty when nothing was lost.
    pub losses: Vec<String>,
    pub time_scale: TimeScale,
    pub inputs: Vec<FileAccount>,
    pub streams: Vec<StreamReport>,
    pub clock_offset_b_vs_a: Option<ClockSummary>,
    /// Encoder noise per turntable, measured while the tables stood.
    pub encoder_noise: BTreeMap<System, EncoderNoise>,
    /// Each gyro's lag behind its encoder, from the turntable's moves (`qc::latency`; a
    /// system with fewer than five moves has none). The joint replay applies it where it is
    /// beyond 3σ (`joint.latency`); the single modes need it only for the output attitude during
    /// moves and do not apply it.
    pub imu_encoder_latency: BTreeMap<System, crate::qc::latency::LatencyEstimate>,
    pub log_metadata: LogMetadata,
    /// Metadata declared differently by two inputs, or a known key whose value did not parse
    /// (left out of `log_metadata`).
    pub metadata_conflicts: Vec<String>,
    pub psins_header: Option<PsinsHeader>,
    pub qc_event_totals: Vec<QcTotal>,
    pub rejected_total: u64,
    /// The dataset's tables (rows, bytes, sha256).
    pub outputs: Vec<TableOutput>,
    /// IMU rows written to a transient spool instead of a table (the direct path without
    /// `keep_sensor_tables`: [`crate::dataset::spool`]); the files go once the run's replays
    /// are done, so a later replay of the dataset is refused with the reason.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub spooled: Vec<crate::dataset::spool::SpoolOutput>,
    /// The ingest options as recorded (their text's sha256 is `config_sha256`).
    pub config: serde_json::Value,
    pub config_sha256: String,
    pub timings: Timings,
}

/// QC events of one kind in one stream.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QcTotal {
    pub stream: String,
    pub kind: String,
    pub events: u64,
    pub samples: i64,
    pub listed: u64,
}

#[derive(Debug, Clone, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct Timings {
    pub wall_s: f64,
    pub messages: u64,
    pub messages_per_s: f64,
}

/// Why a dataset's manifest cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ManifestError {
    #[error("{path}: no manifest: not a dataset that ingest completed (ingest the log again)")]
    Missing { path: String },
    #[error("{path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("{path}: key `{key}`: {what}")]
    Key { path: String, key: String, what: String },
}

impl IngestManifest {
    /// The manifest of dataset `dir`.
    pub fn read(dir: &Path) -> Result<IngestManifest, ManifestError> {
        let path = dir.join(MANIFEST_FILE);
        let p = path.display().to_string();
        let bytes = match std::fs::read(&path) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Err(ManifestError::Missing { path: p }),
            Err(source) => return Err(ManifestError::Io { path: p, source }),
        };
        Self::parse(&bytes, &path)
    }

    /// Parses manifest bytes; `path` names them in errors.
    pub fn parse(bytes: &[u8], path: &Path) -> Result<IngestManifest, ManifestError> {
        let p = path.display().to_string();
        let de = &mut serde_json::Deserializer::from_slice(bytes);
        let m: IngestManifest = serde_path_to_error::deserialize(de).map_err(|e| {
            let key = e.path().to_string();
            let what = e.into_inner().to_string();
            ManifestError::Key { path: p.clone(), key: if key == "." { "(top level)".into() } else { key }, what }
        })?;
        if m.ingest_report_version != MANIFEST_VERSION {
            return Err(ManifestError::Key {
                path: p,
                key: "ingest_report_version".into(),
                what: format!(
                    "version {} where this rinspipe reads {MANIFEST_VERSION} (ingest the log again with this version)",
                    m.ingest_report_version
                ),
            });
        }
        Ok(m)
    }

    /// Writes the manifest into `dir` (atomically: it is the dataset's last file).
    pub fn write(&self, dir: &Path) -> Result<PathBuf, ManifestError> {
        let path = dir.join(MANIFEST_FILE);
        let json = serde_json::to_vec_pretty(self).map_err(|e| ManifestError::Key {
            path: path.display().to_string(),
            key: "(top level)".into(),
            what: e.to_string(),
        })?;
        super::atomic::write_atomic(&path, &json)
            .map_err(|source| ManifestError::Io { path: path.display().to_string(), source })?;
        Ok(path)
    }

    /// The entry for table file `name` (e.g. `imu_a.parquet`).
    pub fn table(&self, name: &str) -> Option<&TableOutput> {
        super::manifest_entry(&self.outputs, name)
    }

    /// The sha256 of every input log.
    pub fn input_hashes(&self) -> std::collections::BTreeSet<String> {
        self.inputs.iter().map(|i| i.sha256.clone()).collect()
    }

    /// Ingest's track of B's clock (None: no B, or the offset was unobservable).
    pub fn clock_track(&self) -> Option<&crate::qc::clock::ClockTrack> {
        self.clock_offset_b_vs_a.as_ref().and_then(|c| c.track.as_ref())
    }
}
