//! `ingest`: logs (MCAP, PSINS `.imu`, KF-GINS text) → Parquet tables, with an exact account of
//! every record and the QC findings. Library side; the verb in `cli::ingest` is a thin wrapper.

pub mod memory;
pub mod streams;

use std::collections::BTreeMap;
use std::fs::File;
use std::io::Read;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

use arrow_array::RecordBatch;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::dataset::layout::Dataset;
use crate::dataset::manifest::{IngestManifest, ManifestError, QcTotal, Timings, MANIFEST_VERSION};
use crate::dataset::provenance::Provenance;
use crate::dataset::{self, unit, DatasetError, TableWriter};
use crate::log::mcap_read::{self, ChannelInfo, McapReadError, RawMessage, Visitor};
use crate::log::metadata::LogMetadata;
use crate::log::text::{self, PsinsHeader, TextError, TextEvent};
use crate::log::{Stream, System};
use crate::qc::accounting::{ChannelAccount, FileAccount};
use crate::qc::clock::ClockSummary;
use crate::qc::clock::{self, ClockOffsetEstimator};
use crate::qc::report::StreamReport;
use crate::qc::values::{ImuLimits, TurntableLimits};
use crate::qc::{flags, EventLog, QcEvent};
use crate::schema::messages::{self, CdrMessage, DecodeError, ImuIncrement, NavState, TurntableAngle};
use crate::schema::tables::{TableDef, QC_EVENTS_TABLE, REJECTED_TABLE, TABLE_SCHEMA_VERSION};
use crate::time::TimeScale;
use streams::{Ctx, Row, Setup, StreamState};

/// Rows a stream may be displaced by and still be put in order (per stream). Memory is about
/// 2 × this × 90 bytes per stream (≈ 12 MB at the default); at 200 Hz it covers 5.5 minutes.
pub const DEFAULT_REORDER_WINDOW: usize = 1 << 16;
/// Missing samples that split a stream into separate segments in the summary.
pub const DEFAULT_SEGMENT_GAP_SAMPLES: u64 = 1;

#[derive(Debug, thiserror::Error)]
pub enum IngestError {
    #[error(transparent)]
    Mcap(#[from] McapReadError),
    #[error(transparent)]
    Text(#[from] TextError),
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error("{path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("{0}")]
    Usage(String),
    /// A thread that panicked, a broken invariant: exit 1, not a usage error.
    #[error("internal error: {0}")]
    Internal(String),
}

/// Writing the manifest: I/O is I/O; a manifest that does not serialise is a bug.
impl From<ManifestError> for IngestError {
    fn from(e: ManifestError) -> Self {
        match e {
            ManifestError::Io { path, source } => IngestError::Io { path, source },
            other => IngestError::Internal(other.to_string()),
        }
    }
}

/// A locked or foreign output directory is the user's to resolve (exit 2); I/O is I/O.
impl From<unit::UnitError> for IngestError {
    fn from(e: unit::UnitError) -> Self {
        match e {
            unit::UnitError::Io { path, source } => IngestError::Io { path, source },
            e => IngestError::Usage(e.to_string()),
        }
    }
}

/// Input formats ingest reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum InputFormat {
    Mcap,
    Psins,
    KfGins,
}

impl InputFormat {
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "mcap" => Some(Self::Mcap),
            "psins" => Some(Self::Psins),
            "kf-gins" | "kfgins" => Some(Self::KfGins),
            _ => None,
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            Self::Mcap => "mcap",
            Self::Psins => "psins",
            Self::KfGins => "kf-gins",
        }
    }
}

/// Ingest settings: the `[ingest]` section of the config, overridden by flags.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IngestOptions {
    /// Rows per stream that may arrive out of order and still be put in place.
    pub reorder_window: usize,
    /// Only these topics (others are filtered, intentionally). Empty: all.
    pub topics: Vec<String>,
    /// Keep rows with sensor time ≥ this (ns); earlier ones are filtered.
    pub start_ns: Option<i64>,
    /// Keep rows with sensor time < this (ns).
    pub end_ns: Option<i64>,
    /// Channels that are not ours are filtered instead of rejected.
    pub skip_unknown_channels: bool,
    /// Override the log's declared time scale.
    pub time_scale: Option<TimeScale>,
    /// Format of every input (detected per file when absent).
    pub format: Option<InputFormat>,
    /// System that text inputs (single IMU) belong to: "a" or "b".
    pub text_system: System,
    /// Latitude (deg) and height (m) for the static gravity check, overriding the log's.
    pub gravity_lat_deg: Option<f64>,
    pub gravity_height_m: Option<f64>,
    pub segment_gap_samples: u64,
    pub imu: ImuLimits,
    pub turntable: TurntableLimits,
    pub clock_window_s: f64,
    pub clock_every_nth_window: u64,
    pub clock_max_lag_s: f64,
    /// The clock track's random-walk FM, Allan deviation at 1 s (the oscillator class B's clock
    /// is expected to be no worse than; `qc::clock`).
    pub clock_rwfm_allan_1s: f64,
}

impl Default for IngestOptions {
    fn default() -> Self {
        Self {
            reorder_window: DEFAULT_REORDER_WINDOW,
            topics: Vec::new(),
            start_ns: None,
            end_ns: None,
            skip_unknown_channels: false,
            time_scale: None,
            format: None,
            text_system: System::A,
            gravity_lat_deg: None,
            gravity_height_m: None,
            segment_gap_samples: DEFAULT_SEGMENT_GAP_SAMPLES,
            imu: ImuLimits::default(),
            turntable: TurntableLimits::default(),
            clock_window_s: clock::DEFAULT_WINDOW_S,
            clock_every_nth_window: clock::DEFAULT_EVERY_NTH_WINDOW,
            clock_max_lag_s: clock::DEFAULT_MAX_LAG_S,
            clock_rwfm_allan_1s: clock::DEFAULT_RWFM_ALLAN_1S,
        }
    }
}

impl IngestOptions {
    /// Every value ingest computes with, checked before anything is read: a zero, negative or
    /// non-finite window, limit or tolerance would divide by zero or overflow the time
    /// arithmetic (issue 13). The error names the key as the config spells it.
    pub fn validate(&self) -> Result<(), String> {
        let positive = |key: &str, x: f64, max: f64| {
            if x.is_finite() && x > 0.0 && x <= max {
                Ok(())
            } else {
                Err(format!("ingest.{key} must be a finite number in (0, {max}], not {x}"))
            }
        };
        let at_least_one = |key: &str, n: u64| {
            if n >= 1 {
                Ok(())
            } else {
                Err(format!("ingest.{key} must be at least 1"))
            }
        };
        at_least_one("reorder_window", self.reorder_window as u64)?;
        at_least_one("segment_gap_samples", self.segment_gap_samples)?;
        at_least_one("clock_every_nth_window", self.clock_every_nth_window)?;
        at_least_one("imu.stuck_axis_run", self.imu.stuck_axis_run)?;
        at_least_one("imu.stuck_record_run", self.imu.stuck_record_run)?;
        // Windows and lags in seconds become nanoseconds: at most about 30 years.
        const MAX_S: f64 = 1e9;
        // The clock estimate's windows must hold samples: at least a microsecond.
        if !(1e-6..=MAX_S).contains(&self.clock_window_s) {
            return Err(format!("ingest.clock_window_s must be in [1e-6, {MAX_S}] s, not {}", self.clock_window_s));
        }
        if !(self.clock_max_lag_s.is_finite() && (0.0..=MAX_S).contains(&self.clock_max_lag_s)) {
            return Err(format!(
                "ingest.clock_max_lag_s must be finite and in [0, {MAX_S}], not {}",
                self.clock_max_lag_s
            ));
        }
        positive("clock_rwfm_allan_1s", self.clock_rwfm_allan_1s, 1e-3)?;
        positive("imu.gyro_limit_radps", self.imu.gyro_limit_radps, f64::MAX)?;
        positive("imu.accel_limit_mps2", self.imu.accel_limit_mps2, f64::MAX)?;
        positive("imu.gravity_window_s", self.imu.gravity_window_s, MAX_S)?;
        positive("imu.gravity_tolerance_mps2", self.imu.gravity_tolerance_mps2, f64::MAX)?;
        positive("turntable.rate_limit_radps", self.turntable.rate_limit_radps, f64::MAX)?;
        positive("turntable.jump_rad", self.turntable.jump_rad, f64::MAX)?;
        if let Some(lat) = self.gravity_lat_deg.filter(|l| !(l.is_finite() && l.abs() <= 90.0)) {
            return Err(format!("ingest.gravity_lat_deg must be within ±90°, not {lat}"));
        }
        if let Some(h) = self.gravity_height_m.filter(|h| !(h.is_finite() && h.abs() <= 1e5)) {
            return Err(format!("ingest.gravity_height_m must be finite and within ±100 km, not {h}"));
        }
        if let (Some(a), Some(b)) = (self.start_ns, self.end_ns) {
            if a >= b {
                return Err(format!("ingest.start_ns ({a}) must be before ingest.end_ns ({b})"));
            }
        }
        Ok(())
    }
}

/// A rejected record (a row of `rejected.parquet`).
#[derive(Debug, Clone, Serialize)]
pub struct Rejected {
    pub source: String,
    pub byte_offset: u64,
    pub offset_in_chunk: Option<u64>,
    pub channel: Option<String>,
    pub log_time_ns: Option<i64>,
    pub sequence: Option<i64>,
    pub reason: String,
    pub detail: String,
}

/// Progress callback: (done, total, count) — bytes of the logs and rows written, or on the
/// direct path seconds of the scenario and messages handed to ingest. `Send`: the direct path
/// calls it from ingest's thread.
pub type Progress<'a> = &'a mut (dyn FnMut(u64, u64, u64) + Send);

/// The six stream states.
struct States {
    imu: [StreamState<ImuIncrement>; 2],
    tt: [StreamState<TurntableAngle>; 2],
    reference: StreamState<NavState>,
    truth: StreamState<NavState>,
    /// Streams that appeared in any input (they get a table even with 0 rows).
    present: std::collections::BTreeSet<Stream>,
}

struct Ingest<'o> {
    opts: &'o IngestOptions,
    out_dir: PathBuf,
    st: States,
    events: EventLog,
    clock: ClockOffsetEstimator,
    encoder_noise: [crate::qc::encoder::EncoderNoiseEstimator; 2],
    latency: [crate::qc::latency::LatencyEstimator; 2],
    time_scale: TimeScale,
    time_scale_fixed: bool,
    rejected: Vec<Rejected>,
    rejected_writer: Option<TableWriter>,
    rejected_total: u64,
    log_metadata: BTreeMap<String, String>,
    metadata_conflicts: Vec<String>,
    psins: Option<PsinsHeader>,
    gravity_at: Result<(f64, f64, String), String>,
    rows: u64,
}

impl<'o> Ingest<'o> {
    /// Applies what the log metadata declares (first declaration wins; conflicts are reported).
    fn absorb_metadata(&mut self, source: &str, map: &BTreeMap<String, String>) {
        for (k, v) in map {
            match self.log_metadata.get(k) {
                Some(old) if old != v => {
                    self.metadata_conflicts.push(format!("{source}: {k} = {v:?}, earlier input said {old:?} (kept)"))
                }
                Some(_) => {}
                None => {
                    self.log_metadata.insert(k.clone(), v.clone());
                }
            }
        }
        // Keys that do not parse are reported once, when the manifest is written.
        let (md, _) = LogMetadata::from_map_lenient(&self.log_metadata);
        if !self.time_scale_fixed {
            if let Some(ts) = md.time_scale {
                self.time_scale = ts;
            }
        }
        // Rates of at most 1 GHz: a nominal interval of at least 1 ns.
        let dt = |hz: Option<f64>| hz.filter(|r| *r <= 1e9).map(|hz| (1e9 / hz).round() as i64);
        for s in System::ALL {
            if let Some(d) = dt(md.of(s).imu_rate_hz) {
                self.st.imu[s.index()].declared_dt_ns = Some(d);
            }
            if let Some(d) = dt(md.of(s).turntable_rate_hz) {
                self.st.tt[s.index()].declared_dt_ns = Some(d);
            }
        }
        if let Some(d) = dt(md.reference_rate_hz) {
            self.st.reference.declared_dt_ns = Some(d);
        }
        if self.gravity_at.is_err() && self.opts.gravity_lat_deg.is_none() {
            if let Some(lat) = md.origin_lat_deg {
                let h = md.origin_height_m.unwrap_or(0.0);
                self.gravity_at = Ok((lat, h, "log metadata origin_lat_deg / origin_height_m".into()));
            }
        }
    }

    fn reject(&mut self, r: Rejected) -> Result<(), IngestError> {
        self.rejected_total += 1;
        self.rejected.push(r);
        if self.rejected.len() >= streams::BATCH_ROWS {
            self.flush_rejected()?;
        }
        Ok(())
    }

    fn flush_rejected(&mut self) -> Result<(), IngestError> {
        if self.rejected_writer.is_none() {
            self.rejected_writer =
                Some(TableWriter::create(&Dataset::at(&self.out_dir).rejected(), &REJECTED_TABLE, "rejected")?);
        }
        let rows = std::mem::take(&mut self.rejected);
        let b = rejected_batch(&rows)?;
        if let Some(w) = self.rejected_writer.as_mut() {
            w.write(b)?;
        }
        Ok(())
    }

    /// Routes a decoded row to its stream; returns `Err(reason, detail)` when it is late.
    fn push_row(
        &mut self,
        s: Stream,
        m: AnyMsg,
        log_time_ns: Option<i64>,
        fl: u32,
    ) -> Result<Option<String>, IngestError> {
        let setup = Setup {
            imu: &self.opts.imu,
            turntable: &self.opts.turntable,
            gravity_at: &self.gravity_at,
            segment_gap_samples: self.opts.segment_gap_samples,
        };
        let mut ctx = Ctx { events: &mut self.events, clock: &mut self.clock, time_scale: self.time_scale };
        let od = &self.out_dir;
        let late = match (s, m) {
            (Stream::Imu(sy), AnyMsg::Imu(m)) => {
                self.latency[sy.index()].push_imu(m.t_ns, m.dtheta_rad[2]);
                self.st.imu[sy.index()].push(Row { m, log_time_ns, flags: fl }, od, &setup, &mut ctx)?
            }
            (Stream::Turntable(sy), AnyMsg::Turntable(m)) => {
                self.encoder_noise[sy.index()].push(m.t_ns, m.angle_rad);
                self.latency[sy.index()].push_encoder(m.t_ns, m.angle_rad);
                self.st.tt[sy.index()].push(Row { m, log_time_ns, flags: fl }, od, &setup, &mut ctx)?
            }
            (Stream::Reference, AnyMsg::Nav(m)) => {
                self.st.reference.push(Row { m, log_time_ns, flags: fl }, od, &setup, &mut ctx)?
            }
            (Stream::Truth, AnyMsg::Nav(m)) => {
                self.st.truth.push(Row { m, log_time_ns, flags: fl }, od, &setup, &mut ctx)?
            }
            _ => unreachable!("stream and message kind are matched by the decoder"),
        };
        self.rows += 1;
        Ok(late.err().map(|l| {
            format!(
                "sensor time {} ns arrived after {} ns was already written (more than {} rows out of order); raise reorder_window",
                m.t_ns(),
                l.last_written_t_ns,
                self.opts.reorder_window
            )
        }))
    }

    fn in_time_range(&self, t: i64) -> bool {
        self.opts.start_ns.is_none_or(|s| t >= s) && self.opts.end_ns.is_none_or(|e| t < e)
    }
}

/// A decoded message of any of our streams.
#[derive(Clone, Copy)]
pub(crate) enum AnyMsg {
    Imu(ImuIncrement),
    Turntable(TurntableAngle),
    Nav(NavState),
}

impl AnyMsg {
    pub(crate) fn t_ns(&self) -> i64 {
        match self {
            AnyMsg::Imu(m) => m.t_ns,
            AnyMsg::Turntable(m) => m.t_ns,
            AnyMsg::Nav(m) => m.t_ns,
        }
    }
    pub(crate) fn seq(&self) -> u64 {
        match self {
            AnyMsg::Imu(m) => m.seq,
            AnyMsg::Turntable(m) => m.seq,
            AnyMsg::Nav(m) => m.seq,
        }
    }
    pub(crate) fn decode(s: Stream, data: &[u8]) -> Result<AnyMsg, DecodeError> {
        Ok(match s {
            Stream::Imu(_) => AnyMsg::Imu(ImuIncrement::decode(data)?),
            Stream::Turntable(_) => AnyMsg::Turntable(TurntableAngle::decode(data)?),
            Stream::Reference | Stream::Truth => AnyMsg::Nav(NavState::decode(data)?),
        })
    }
}

/// What became of one message: into its stream, filtered on purpose, or rejected (a loss).
pub(crate) enum Outcome {
    Filtered(&'static str),
    Decoded,
    Rejected(&'static str, String),
}

impl Outcome {
    /// Counts the message in its channel's account (seen = decoded + rejected + filtered).
    fn count(&self, a: &mut ChannelAccount) {
        a.seen += 1;
        match self {
            Outcome::Decoded => a.decoded += 1,
            Outcome::Filtered(why) => *a.filtered.entry((*why).into()).or_default() += 1,
            Outcome::Rejected(why, _) => *a.rejected.entry((*why).into()).or_default() += 1,
        }
    }
}

impl Ingest<'_> {
    /// A decoded message of stream `s`, from a log or handed over in memory: rejected when its
    /// sensor time is implausible or it comes later than the reorder window allows, filtered
    /// outside the configured time range, else into its stream.
    fn admit(&mut self, s: Stream, m: AnyMsg, log_time_ns: Option<i64>, fl: u32) -> Result<Outcome, IngestError> {
        Ok(if !plausible_time(m.t_ns()) {
            Outcome::Rejected(
                "time_out_of_range",
                format!("{}: sensor time {} ns is beyond ±{} years", s.topic(), m.t_ns(), TIME_LIMIT_YEARS),
            )
        } else if !self.in_time_range(m.t_ns()) {
            Outcome::Filtered("outside_time_range")
        } else {
            match self.push_row(s, m, log_time_ns, fl)? {
                None => Outcome::Decoded,
                Some(detail) => Outcome::Rejected("late_beyond_reorder_window", detail),
            }
        })
    }
}

fn decode_reason(e: &DecodeError) -> &'static str {
    match e {
        DecodeError::Short { .. } => "short_message",
        DecodeError::Long { .. } => "long_message",
        DecodeError::Encapsulation(_) => "bad_encapsulation",
        DecodeError::Sequence(_) => "bad_sequence",
    }
}

/// How one channel is handled, decided once when it is declared.
#[derive(Clone)]
enum Route {
    Stream(Stream),
    Filter(&'static str),
    Reject(&'static str, String),
}

struct McapVisitor<'a, 'o> {
    ing: &'a mut Ingest<'o>,
    acct: &'a mut FileAccount,
    routes: BTreeMap<u16, Route>,
    id_topic: BTreeMap<u16, String>,
    by_id: BTreeMap<u16, ChannelAccount>,
    /// Accounts of channel ids the file defined again with another topic: their messages so
    /// far stay under the old topic, the later ones go to the new definition's account.
    redefined: Vec<ChannelAccount>,
    progress: &'a mut dyn FnMut(u64, u64, u64),
    bytes_before: u64,
    bytes_total: u64,
    error: Option<IngestError>,
}

impl McapVisitor<'_, '_> {
    fn route(&self, ch: &ChannelInfo) -> Route {
        let opts = self.ing.opts;
        if !opts.topics.is_empty() && !opts.topics.iter().any(|t| t == &ch.topic) {
            return Route::Filter("topic_not_selected");
        }
        let Some(s) = Stream::from_topic(&ch.topic) else {
            return if opts.skip_unknown_channels {
                Route::Filter("unknown_channel_skipped")
            } else {
                Route::Reject(
                    "unknown_channel",
                    format!(
                        "topic {:?} (schema {:?}) is not a rinspipe channel; pass --skip-unknown-channels to filter it",
                        ch.topic, ch.schema_name
                    ),
                )
            };
        };
        let k = s.kind();
        if ch.schema_name != k.schema_name || ch.schema_encoding != messages::SCHEMA_ENCODING {
            return Route::Reject(
                "unknown_schema",
                format!(
                    "topic {} has schema {:?} ({:?}), expected {:?} ({:?})",
                    ch.topic,
                    ch.schema_name,
                    ch.schema_encoding,
                    k.schema_name,
                    messages::SCHEMA_ENCODING
                ),
            );
        }
        if ch.message_encoding != messages::MESSAGE_ENCODING {
            return Route::Reject(
                "unknown_encoding",
                format!(
                    "topic {} has message encoding {:?}, expected {:?}",
                    ch.topic,
                    ch.message_encoding,
                    messages::MESSAGE_ENCODING
                ),
            );
        }
        Route::Stream(s)
    }

    /// The account of channel `id` (accounts are per channel id during the scan, merged by
    /// topic afterwards; a hot path, so no allocation once the account exists).
    fn account(&mut self, ch: Option<&ChannelInfo>, id: u16) -> &mut ChannelAccount {
        self.by_id.entry(id).or_insert_with(|| {
            let mut e = ChannelAccount {
                topic: ch.map(|c| c.topic.clone()).unwrap_or_else(|| format!("<undeclared channel id {id}>")),
                ..Default::default()
            };
            if let Some(c) = ch {
                e.schema_name = c.schema_name.clone();
                e.schema_encoding = c.schema_encoding.clone();
                e.message_encoding = c.message_encoding.clone();
            }
            e
        })
    }

    fn handle(&mut self, ch: Option<&ChannelInfo>, msg: RawMessage<'_>) -> Result<(), IngestError> {
        let stream = match ch.and_then(|c| self.routes.get(&c.id)) {
            Some(Route::Stream(s)) => Ok(*s),
            Some(Route::Filter(why)) => Err(Outcome::Filtered(why)),
            Some(Route::Reject(why, detail)) => Err(Outcome::Rejected(why, detail.clone())),
            None => Err(match ch {
                Some(c) => match self.route(c) {
                    Route::Stream(_) | Route::Filter(_) => unreachable!("routes are set when a channel is declared"),
                    Route::Reject(why, detail) => Outcome::Rejected(why, detail),
                },
                None => Outcome::Rejected(
                    "unknown_channel",
                    format!("message names channel id {} that the file never declares", msg.channel_id),
                ),
            }),
        };
        let log_time = i64::try_from(msg.log_time).ok();
        let outcome = match stream {
            Err(o) => o,
            Ok(s) => match AnyMsg::decode(s, msg.data) {
                Err(e) => Outcome::Rejected(decode_reason(&e), format!("{}: {e}", s.topic())),
                Ok(m) => self.ing.admit(s, m, log_time, if msg.loc.unverified { flags::UNVERIFIED } else { 0 })?,
            },
        };
        let a = self.account(ch, msg.channel_id);
        outcome.count(a);
        if msg.loc.unverified {
            a.recovered_unverified += 1;
        }
        if let Outcome::Rejected(why, detail) = outcome {
            let r = Rejected {
                source: self.acct.path.clone(),
                byte_offset: msg.loc.byte_offset,
                offset_in_chunk: msg.loc.offset_in_chunk,
                channel: ch.map(|c| c.topic.clone()),
                log_time_ns: log_time,
                sequence: Some(msg.sequence as i64),
                reason: why.to_string(),
                detail,
            };
            self.ing.reject(r)?;
        }
        Ok(())
    }
}

impl Visitor for McapVisitor<'_, '_> {
    fn channel(&mut self, ch: &ChannelInfo) {
        if self.by_id.get(&ch.id).is_some_and(|a| a.topic != ch.topic) {
            if let Some(old) = self.by_id.remove(&ch.id) {
                tracing::warn!(
                    "{}: channel id {} redefined from {} to {}: its messages are accounted under each in turn",
                    self.acct.path,
                    ch.id,
                    old.topic,
                    ch.topic
                );
                self.redefined.push(old);
            }
        }
        let r = self.route(ch);
        if let Route::Stream(s) = r {
            self.ing.st.present.insert(s);
        }
        let table = match &r {
            Route::Stream(s) => Some(s.table_name().to_string()),
            _ => None,
        };
        self.routes.insert(ch.id, r);
        self.id_topic.insert(ch.id, ch.topic.clone());
        let a = self.account(Some(ch), ch.id);
        if table.is_some() {
            a.table = table;
        }
    }
    fn metadata(&mut self, name: &str, map: &BTreeMap<String, String>) {
        if name == messages::LOG_METADATA_NAME {
            let src = self.acct.path.clone();
            self.ing.absorb_metadata(&src, map);
        } else {
            for (k, v) in map {
                self.ing.log_metadata.entry(format!("{name}.{k}")).or_insert_with(|| v.clone());
            }
        }
    }
    fn message(&mut self, ch: Option<&ChannelInfo>, msg: RawMessage<'_>) -> ControlFlow<()> {
        match self.handle(ch, msg) {
            Ok(()) => ControlFlow::Continue(()),
            Err(e) => {
                self.error = Some(e);
                ControlFlow::Break(())
            }
        }
    }
    fn progress(&mut self, bytes: u64) {
        (self.progress)(self.bytes_before + bytes, self.bytes_total, self.ing.rows);
    }
}

/// Detects the format of an input from its first bytes.
pub fn detect_format(path: &Path) -> Result<InputFormat, IngestError> {
    let p = path.display().to_string();
    let mut f = File::open(path).map_err(|source| IngestError::Io { path: p.clone(), source })?;
    let mut head = [0u8; 8];
    let n = f.read(&mut head).map_err(|source| IngestError::Io { path: p.clone(), source })?;
    if n == 0 {
        return Err(McapReadError::Empty { path: p }.into());
    }
    let name = path.extension().and_then(|e| e.to_str()).unwrap_or("");
    // A `.mcap` name or the magic's first byte: it is meant to be MCAP (the scan says if it is not).
    if head[..n] == mcap_read::MAGIC[..n] || head[0] == 0x89 || name.eq_ignore_ascii_case("mcap") {
        return Ok(InputFormat::Mcap);
    }
    if head[0] == b'%' || name.eq_ignore_ascii_case("imu") {
        return Ok(InputFormat::Psins);
    }
    let text = head[..n].iter().all(|b| b.is_ascii_graphic() || b.is_ascii_whitespace());
    if text {
        return Ok(InputFormat::KfGins);
    }
    Err(McapReadError::NotMcap { path: p, found: head[..n].to_vec() }.into())
}

/// Time of the first message, to put several files of one trial in order.
fn first_log_time(path: &Path) -> Option<u64> {
    struct First(Option<u64>);
    impl Visitor for First {
        fn message(&mut self, _c: Option<&ChannelInfo>, m: RawMessage<'_>) -> ControlFlow<()> {
            self.0 = Some(m.log_time);
            ControlFlow::Break(())
        }
    }
    let mut v = First(None);
    mcap_read::scan(path, &mut v).ok()?;
    v.0
}

fn sha256_file(path: &Path) -> std::io::Result<String> {
    dataset::file_sha256(path).map(|(_, h)| h)
}

/// Runs ingest of `inputs` into the dataset directory `out_dir`, as one unit
/// (`dataset::unit`): a second writer of the directory is refused, the tables are written
/// into a staging directory beside it, and the complete dataset replaces whatever dataset the
/// directory held (a directory holding other files is refused before anything is read).
pub fn run(
    inputs: &[PathBuf],
    out_dir: &Path,
    opts: &IngestOptions,
    progress: Progress<'_>,
) -> Result<IngestManifest, IngestError> {
    if inputs.is_empty() {
        return Err(IngestError::Usage("no input logs given".into()));
    }
    opts.validate().map_err(IngestError::Usage)?;
    let lock = unit::WriteLock::acquire(out_dir)?;
    unit::check_replaceable(out_dir)?;
    let staging = unit::Staging::create(out_dir, &lock)?;
    let report = run_staged(inputs, out_dir, staging.path(), opts, progress)?;
    staging.commit()?;
    Ok(report)
}

/// The options as `ingest.json` records them: the JSON value (`config`), its text and the
/// text's sha256 (`config_sha256`, what `--if-exists skip` compares).
fn options_record(opts: &IngestOptions) -> (serde_json::Value, String, String) {
    let config = serde_json::to_value(opts).unwrap_or_default();
    let text = serde_json::to_string(&config).unwrap_or_default();
    let sha = dataset::hex(&Sha256::digest(text.as_bytes()));
    (config, text, sha)
}

/// What `--if-exists skip` compares: the dataset in `out_dir` came from these inputs (the same
/// files by canonical path, of the same size) with the same options. `Ok(())` means skip.
pub fn check_same_job(inputs: &[PathBuf], out_dir: &Path, opts: &IngestOptions) -> Result<(), IngestError> {
    let old = IngestManifest::read(out_dir).map_err(|e| match e {
        ManifestError::Io { path, source } => IngestError::Io { path, source },
        e => IngestError::Usage(format!("{e}: not skipped")),
    })?;
    let canon = |p: &Path| p.canonicalize().unwrap_or_else(|_| p.to_path_buf());
    let mut want: Vec<(PathBuf, Option<u64>)> =
        inputs.iter().map(|p| (canon(p), std::fs::metadata(p).ok().map(|m| m.len()))).collect();
    let mut have: Vec<(PathBuf, Option<u64>)> =
        old.inputs.iter().map(|i| (canon(Path::new(&i.path)), Some(i.bytes))).collect();
    want.sort();
    have.sort();
    let differs = |what: String| {
        Err(IngestError::Usage(format!(
            "{} holds a dataset of {what}: not skipped (pass --if-exists overwrite or another --out)",
            out_dir.display()
        )))
    };
    if want != have {
        let list = |v: &[(PathBuf, Option<u64>)]| {
            v.iter()
                .map(|(p, n)| format!("{} ({} bytes)", p.display(), n.map_or("?".into(), |n| n.to_string())))
                .collect::<Vec<_>>()
                .join(", ")
        };
        return differs(format!("other inputs: {} instead of {}", list(&have), list(&want)));
    }
    if old.config_sha256 != options_record(opts).2 {
        return differs("the same inputs ingested with other options".into());
    }
    Ok(())
}

/// The ingest itself, writing into `stage` what will be `out_dir` (the paths recorded):
/// plan (validate and order the inputs) → read → drain the streams → settle the hashes →
/// write the tables and the manifest.
fn run_staged(
    inputs: &[PathBuf],
    out_dir: &Path,
    stage: &Path,
    opts: &IngestOptions,
    progress: Progress<'_>,
) -> Result<IngestManifest, IngestError> {
    let started = std::time::Instant::now();
    let files = plan_inputs(inputs, out_dir, opts)?;
    let hasher = hash_text_inputs(&files);
    let mut ing = Ingest::new(opts, stage);
    let mut accounts = read_inputs(&mut ing, &files, progress)?;
    let (reports, writers, clock_summary) = finish_streams(&mut ing)?;
    settle_hashes(&mut accounts, hasher)?;
    write_dataset(ing, accounts, reports, writers, clock_summary, out_dir, started)
}

/// An input: path, format, size.
type InputFile = (PathBuf, InputFormat, u64);
/// The hashing thread of the text inputs: each path with its sha256, or the error reading it.
type TextHashes = std::thread::JoinHandle<Vec<Result<(PathBuf, String), (PathBuf, std::io::Error)>>>;
/// The drained streams: each present stream's report and table writer, and the clock estimate.
type Drained = (Vec<StreamReport>, Vec<(Stream, streams::Sink)>, Option<ClockSummary>);

/// Validates the inputs before anything is written (an unreadable input is a failure, an input
/// inside the output directory a usage error) and puts several logs of one trial in order.
fn plan_inputs(inputs: &[PathBuf], out_dir: &Path, opts: &IngestOptions) -> Result<Vec<InputFile>, IngestError> {
    let mut files: Vec<(PathBuf, InputFormat, u64)> = Vec::new();
    for p in inputs {
        let fmt = match opts.format {
            Some(f) => f,
            None => detect_format(p)?,
        };
        let size =
            std::fs::metadata(p).map_err(|source| IngestError::Io { path: p.display().to_string(), source })?.len();
        if size == 0 {
            return Err(McapReadError::Empty { path: p.display().to_string() }.into());
        }
        if let Ok(canon_out) = out_dir.canonicalize() {
            if p.canonicalize().ok().and_then(|c| c.parent().map(|d| d == canon_out)).unwrap_or(false) {
                return Err(IngestError::Usage(format!(
                    "input {} lies in the output directory {}",
                    p.display(),
                    out_dir.display()
                )));
            }
        }
        files.push((p.clone(), fmt, size));
    }
    // Several logs of one trial: in order of their first message (peeked once per file; a
    // single input needs no peek).
    if files.len() > 1 {
        files.sort_by_cached_key(|(p, f, _)| {
            (if *f == InputFormat::Mcap { first_log_time(p) } else { None }, p.clone())
        });
    }

    Ok(files)
}

/// The sha256 of the text inputs, on a thread of their own (MCAP inputs are hashed by the scan).
fn hash_text_inputs(files: &[InputFile]) -> TextHashes {
    let to_hash: Vec<PathBuf> = files.iter().filter(|f| f.1 != InputFormat::Mcap).map(|f| f.0.clone()).collect();
    std::thread::spawn(move || {
        dataset::yield_to_critical_path();
        to_hash.into_iter().map(|p| sha256_file(&p).map(|h| (p.clone(), h)).map_err(|e| (p, e))).collect::<Vec<_>>()
    })
}

impl<'o> Ingest<'o> {
    /// The empty state of an ingest writing into `stage`.
    fn new(opts: &'o IngestOptions, stage: &Path) -> Self {
        let forced_ts = opts.time_scale;
        let w = opts.reorder_window;
        Ingest {
            opts,
            out_dir: stage.to_path_buf(),
            st: States {
                imu: [StreamState::new(Stream::Imu(System::A), w), StreamState::new(Stream::Imu(System::B), w)],
                tt: [
                    StreamState::new(Stream::Turntable(System::A), w),
                    StreamState::new(Stream::Turntable(System::B), w),
                ],
                reference: StreamState::new(Stream::Reference, w),
                truth: StreamState::new(Stream::Truth, w),
                present: Default::default(),
            },
            events: EventLog::default(),
            clock: ClockOffsetEstimator::new(opts.clock_window_s, opts.clock_every_nth_window, opts.clock_max_lag_s)
                .with_rwfm(opts.clock_rwfm_allan_1s),
            encoder_noise: Default::default(),
            latency: Default::default(),
            time_scale: forced_ts.unwrap_or(TimeScale::Unknown),
            time_scale_fixed: forced_ts.is_some(),
            rejected: Vec::new(),
            rejected_writer: None,
            rejected_total: 0,
            log_metadata: BTreeMap::new(),
            metadata_conflicts: Vec::new(),
            psins: None,
            gravity_at: match opts.gravity_lat_deg {
                Some(lat) => Ok((lat, opts.gravity_height_m.unwrap_or(0.0), "configuration (gravity_lat_deg)".into())),
                None => Err("skipped: no latitude (set gravity_lat_deg or log metadata origin_lat_deg)".into()),
            },
            rows: 0,
        }
    }
}

/// Reads every input in order into the stream states, accounting each file.
fn read_inputs(
    ing: &mut Ingest<'_>,
    files: &[InputFile],
    progress: Progress<'_>,
) -> Result<Vec<FileAccount>, IngestError> {
    let bytes_total: u64 = files.iter().map(|f| f.2).sum();
    let text_system = ing.opts.text_system;
    let mut accounts = Vec::new();
    let mut bytes_before = 0u64;
    // The channels the trial's files defined so far (they are read in log-time order).
    let mut trial = mcap_read::Channels::new();
    for (path, fmt, size) in files {
        let mut acct = FileAccount {
            path: path.display().to_string(),
            format: fmt.name().into(),
            bytes: *size,
            ..Default::default()
        };
        match fmt {
            InputFormat::Mcap => {
                let mut v = McapVisitor {
                    ing: &mut *ing,
                    acct: &mut acct,
                    routes: BTreeMap::new(),
                    id_topic: BTreeMap::new(),
                    by_id: BTreeMap::new(),
                    redefined: Vec::new(),
                    progress: &mut *progress,
                    bytes_before,
                    bytes_total,
                    error: None,
                };
                let scan = mcap_read::scan_in_trial(path, &mut v, &mut trial)?;
                for id in &scan.channels_from_earlier_file {
                    tracing::warn!(
                        "{}: channel {id} is not defined in this file; its messages were decoded with the definition of an earlier file of the trial",
                        path.display()
                    );
                }
                if let Some(e) = v.error.take() {
                    return Err(e);
                }
                let id_topic = std::mem::take(&mut v.id_topic);
                let by_id = std::mem::take(&mut v.by_id);
                let redefined = std::mem::take(&mut v.redefined);
                drop(v);
                merge_by_topic(&mut acct, by_id.into_values().chain(redefined));
                settle_mcap(&mut acct, scan, &id_topic);
            }
            InputFormat::Psins | InputFormat::KfGins => {
                ingest_text(ing, &mut acct, path, *fmt, text_system)?;
                (progress)(bytes_before + size, bytes_total, ing.rows);
            }
        }
        bytes_before += size;
        accounts.push(acct);
    }

    Ok(accounts)
}

/// The streams drained and their checks closed: each present stream's report and its table
/// writer, and the clock estimate when both IMUs were present.
fn finish_streams(ing: &mut Ingest<'_>) -> Result<Drained, IngestError> {
    let opts = ing.opts;
    let gravity_at = ing.gravity_at.clone();
    let setup = Setup {
        imu: &opts.imu,
        turntable: &opts.turntable,
        gravity_at: &gravity_at,
        segment_gap_samples: opts.segment_gap_samples,
    };
    let mut reports = Vec::new();
    let mut writers: Vec<(Stream, streams::Sink)> = Vec::new();
    {
        let mut ctx = Ctx { events: &mut ing.events, clock: &mut ing.clock, time_scale: ing.time_scale };
        let od = ing.out_dir.clone();
        macro_rules! fin {
            ($s:expr) => {{
                let st = $s;
                if ing.st.present.contains(&st.stream) {
                    reports.push(st.finish(&od, &setup, &mut ctx)?);
                    writers.push((st.stream, st.take_writer(&od)?));
                }
            }};
        }
        for i in 0..2 {
            fin!(&mut ing.st.imu[i]);
        }
        for i in 0..2 {
            fin!(&mut ing.st.tt[i]);
        }
        fin!(&mut ing.st.reference);
        fin!(&mut ing.st.truth);
    }
    ing.clock.finish();
    let clock_summary = (ing.st.present.contains(&Stream::Imu(System::A))
        && ing.st.present.contains(&Stream::Imu(System::B)))
    .then(|| ing.clock.summary.clone());
    if let Some(c) = &clock_summary {
        if let Some(med) = c.median_offset_b_minus_a_ns {
            let mut e = crate::qc::event(
                "log",
                "clock_offset",
                0,
                0,
                c.estimates as i64,
                format!(
                    "clock of B minus A: median {:.1} µs over {} windows (MAD {:.1} µs)",
                    med as f64 * 1e-3,
                    c.estimates,
                    c.mad_ns.unwrap_or(0) as f64 * 1e-3
                ),
            );
            e.t_ns = c.listed.first().map(|x| x.window_start_ns);
            e.t_end_ns = c.listed.last().map(|x| x.window_start_ns);
            e.value = Some(med as f64 * 1e-9);
            e.value_unit = Some("s");
            ing.events.push(e);
        }
    }

    Ok((reports, writers, clock_summary))
}

/// Each input's sha256 into its account (MCAP from its scan, rehashed whole where the scan
/// could not hash it; text from the hashing thread), then the accounts settled.
fn settle_hashes(accounts: &mut [FileAccount], hasher: TextHashes) -> Result<(), IngestError> {
    let hashes = hasher.join().map_err(|_| IngestError::Internal("the input hashing thread panicked".into()))?;
    let mut text_hash: BTreeMap<String, String> = BTreeMap::new();
    for h in hashes {
        match h {
            Ok((p, h)) => {
                text_hash.insert(p.display().to_string(), h);
            }
            Err((p, source)) => return Err(IngestError::Io { path: p.display().to_string(), source }),
        }
    }
    for acct in accounts.iter_mut() {
        let h = match acct.scan.as_ref() {
            // A scan that could not read the file in order (it resynchronised over damage, or
            // stopped in a cut tail) did not hash it: the file is hashed again, whole.
            Some(scan) => match scan.sha256.clone() {
                Some(h) => Some(h),
                None => Some(
                    sha256_file(Path::new(&acct.path))
                        .map_err(|source| IngestError::Io { path: acct.path.clone(), source })?,
                ),
            },
            None => text_hash.get(&acct.path).cloned(),
        };
        acct.sha256 = h.ok_or_else(|| IngestError::Internal(format!("{}: no sha256 computed", acct.path)))?;
    }
    for a in accounts.iter_mut() {
        a.settle();
    }
    Ok(())
}

/// Writes the small tables, finishes every table with its provenance and writes the manifest
/// last (the paths recorded as they will be once `stage` is renamed to `out_dir`).
#[allow(clippy::too_many_arguments)]
fn write_dataset(
    mut ing: Ingest<'_>,
    accounts: Vec<FileAccount>,
    reports: Vec<StreamReport>,
    writers: Vec<(Stream, streams::Sink)>,
    clock_summary: Option<ClockSummary>,
    out_dir: &Path,
    started: std::time::Instant,
) -> Result<IngestManifest, IngestError> {
    let opts = ing.opts;
    let mut losses: Vec<String> = accounts.iter().flat_map(|a| a.losses.clone()).collect();
    if ing.rejected_total > 0 && losses.is_empty() {
        losses.push(format!("{} records rejected", ing.rejected_total));
    }

    let (config, config_text, config_sha256) = options_record(opts);
    let (log_metadata, unparsed) = LogMetadata::from_map_lenient(&ing.log_metadata);
    ing.metadata_conflicts.extend(unparsed.iter().map(|e| format!("{e} (left out of log_metadata)")));
    let inputs_json: Vec<serde_json::Value> = accounts
        .iter()
        .map(|a| serde_json::json!({"path": a.path, "bytes": a.bytes, "sha256": a.sha256, "format": a.format}))
        .collect();
    let base = Provenance::new("ingest").with("time_scale", ing.time_scale).extend(serde_json::json!({
        "frames": {
            "imu": "IMU frame p: x right, y forward, z up (turntable axis)",
            "navigation": "ENU (east, north, up)",
            "turntable_angle": "angle of the IMU frame about body z, counter-clockwise seen from above",
            "heading": "clockwise from true north"
        },
        "qc_flag_legend": flags::LEGEND.iter().map(|(b, n, m)| serde_json::json!({"bit": b, "name": n, "meaning": m})).collect::<Vec<_>>(),
        "inputs": inputs_json,
        "config": {"sha256": config_sha256, "json": config_text},
        "log_metadata": log_metadata,
    }));
    let provenance =
        |table: &str, def: &TableDef, qc: serde_json::Value| base.clone().table(table, def).with("qc", qc).text();

    let mut outputs = Vec::new();
    let mut spooled = Vec::new();
    for ((stream, w), rep) in writers.into_iter().zip(&reports) {
        let mut extra = serde_json::to_value(rep).unwrap_or_default();
        extra["system"] = stream.system().map(|s| s.letter()).into();
        extra["topic"] = stream.topic().into();
        match w {
            streams::Sink::Table(w) => {
                outputs.push(w.finish(provenance(stream.table_name(), &stream.table(), extra))?)
            }
            streams::Sink::Spool(w) => {
                spooled.push(w.finish().map_err(|source| IngestError::Io { path: "spool".into(), source })?)
            }
        }
    }
    // QC events.
    let ev_writer = TableWriter::create(&Dataset::at(&ing.out_dir).qc_events(), &QC_EVENTS_TABLE, "qc_events")?;
    let mut ev_writer = ev_writer;
    for chunk in ing.events.events.chunks(streams::BATCH_ROWS) {
        ev_writer.write(events_batch(chunk)?)?;
    }
    let totals: Vec<QcTotal> = ing
        .events
        .totals
        .iter()
        .map(|((s, k), (n, c))| QcTotal {
            stream: s.clone(),
            kind: k.to_string(),
            events: *n,
            samples: *c,
            listed: (*n).min(crate::qc::MAX_EVENTS_PER_KIND),
        })
        .collect();
    outputs.push(ev_writer.finish(provenance(
        "qc_events",
        &QC_EVENTS_TABLE,
        serde_json::to_value(&totals).unwrap_or_default(),
    ))?);
    // Rejected records (always written, so scripts can rely on the file).
    if !ing.rejected.is_empty() || ing.rejected_writer.is_none() {
        ing.flush_rejected()?;
    }
    if let Some(w) = ing.rejected_writer.take() {
        outputs.push(w.finish(provenance(
            "rejected",
            &REJECTED_TABLE,
            serde_json::json!({"rows": ing.rejected_total}),
        ))?);
    }

    let wall = started.elapsed().as_secs_f64();
    let messages: u64 = accounts.iter().flat_map(|a| a.channels.values()).map(|c| c.seen).sum();
    let exit_code = if losses.is_empty() { 0 } else { 3 };
    let exit_reason = if losses.is_empty() {
        "all records accounted for; nothing lost".to_string()
    } else {
        format!("finished, but {} unintended loss(es): see `losses`", losses.len())
    };
    let report = IngestManifest {
        ingest_report_version: MANIFEST_VERSION,
        producer: format!("rinspipe {}", env!("CARGO_PKG_VERSION")),
        table_schema_version: TABLE_SCHEMA_VERSION,
        exit_code,
        exit_reason,
        losses,
        time_scale: ing.time_scale,
        inputs: accounts,
        streams: reports,
        clock_offset_b_vs_a: clock_summary,
        encoder_noise: System::ALL
            .iter()
            .zip(&ing.encoder_noise)
            .filter_map(|(k, e)| e.finish().map(|n| (*k, n)))
            .collect(),
        imu_encoder_latency: System::ALL
            .iter()
            .zip(&ing.latency)
            .filter_map(|(k, e)| e.finish().map(|n| (*k, n)))
            .collect(),
        log_metadata,
        metadata_conflicts: ing.metadata_conflicts.clone(),
        psins_header: ing.psins.clone(),
        qc_event_totals: totals,
        rejected_total: ing.rejected_total,
        outputs,
        spooled,
        config,
        config_sha256,
        timings: Timings {
            wall_s: wall,
            messages,
            messages_per_s: if wall > 0.0 { messages as f64 / wall } else { 0.0 },
        },
    };
    // The tables' paths as they will be once the staging directory is in place.
    let mut report = report;
    for o in &mut report.outputs {
        if let Some(name) = Path::new(&o.path).file_name() {
            o.path = out_dir.join(name).display().to_string();
        }
    }
    for o in &mut report.spooled {
        if let Some(name) = Path::new(&o.path).file_name() {
            o.path = out_dir.join(name).display().to_string();
        }
    }
    // The run summary is written last.
    report.write(&ing.out_dir)?;
    Ok(report)
}

/// Sensor times beyond ±2^62 ns (±146 years from the epoch) are a corrupt clock field, not a
/// time: rejected, so every difference of two accepted times fits in an i64.
const TIME_LIMIT_NS: i64 = 1 << 62;
const TIME_LIMIT_YEARS: u32 = 146;

fn plausible_time(t_ns: i64) -> bool {
    (-TIME_LIMIT_NS..=TIME_LIMIT_NS).contains(&t_ns)
}

/// Channel accounts per id → per topic (a topic declared twice in one file is one account).
fn merge_by_topic(acct: &mut FileAccount, accounts: impl Iterator<Item = ChannelAccount>) {
    for c in accounts {
        match acct.channels.get_mut(&c.topic) {
            None => {
                acct.channels.insert(c.topic.clone(), c);
            }
            Some(e) => {
                e.seen += c.seen;
                e.decoded += c.decoded;
                e.recovered_unverified += c.recovered_unverified;
                for (k, n) in c.rejected {
                    *e.rejected.entry(k).or_default() += n;
                }
                for (k, n) in c.filtered {
                    *e.filtered.entry(k).or_default() += n;
                }
            }
        }
    }
}

/// Folds the scan's findings into the file account.
fn settle_mcap(acct: &mut FileAccount, scan: mcap_read::FileScan, id_topic: &BTreeMap<u16, String>) {
    let topic = |id: u16| id_topic.get(&id).cloned().unwrap_or_else(|| format!("<undeclared channel id {id}>"));
    for d in &scan.damaged {
        for (id, n) in &d.messages_lost {
            acct.channels
                .entry(topic(*id))
                .or_insert_with(|| ChannelAccount { topic: topic(*id), ..Default::default() })
                .lost_in_damaged_ranges += n;
        }
    }
    if let Some(counts) = &scan.summary_message_counts {
        for (id, n) in counts {
            acct.channels
                .entry(topic(*id))
                .or_insert_with(|| ChannelAccount { topic: topic(*id), ..Default::default() })
                .summary_count = Some(*n);
        }
    }
    acct.damaged_ranges = scan.damaged.clone();
    acct.scan = Some(scan);
}

fn ingest_text(
    ing: &mut Ingest<'_>,
    acct: &mut FileAccount,
    path: &Path,
    fmt: InputFormat,
    sys: System,
) -> Result<(), IngestError> {
    let stream = Stream::Imu(sys);
    ing.st.present.insert(stream);
    let topic = format!("{} ({} text)", stream.topic(), fmt.name());
    let source = acct.path.clone();
    let mut ch = ChannelAccount {
        topic: topic.clone(),
        table: Some(stream.table_name().into()),
        message_encoding: fmt.name().into(),
        ..Default::default()
    };
    let mut err: Option<IngestError> = None;
    let mut on = |e: TextEvent, ing: &mut Ingest<'_>| {
        if err.is_some() {
            return;
        }
        ch.seen += 1;
        // (reason, byte offset, sequence, detail) of a row that is not taken.
        let rejected: Option<(String, u64, i64, String)> = match e {
            TextEvent::Sample(m) if !plausible_time(m.t_ns) => Some((
                "time_out_of_range".into(),
                0,
                m.seq as i64,
                format!("sensor time {} ns is beyond ±{TIME_LIMIT_YEARS} years", m.t_ns),
            )),
            TextEvent::Sample(m) if !ing.in_time_range(m.t_ns) => {
                *ch.filtered.entry("outside_time_range".into()).or_default() += 1;
                None
            }
            TextEvent::Sample(m) => match ing.push_row(stream, AnyMsg::Imu(m), None, 0) {
                Ok(None) => {
                    ch.decoded += 1;
                    None
                }
                Ok(Some(detail)) => Some(("late_beyond_reorder_window".into(), 0, m.seq as i64, detail)),
                Err(e) => {
                    err = Some(e);
                    None
                }
            },
            TextEvent::Reject(r) => {
                Some((r.reason.into(), r.byte_offset, r.line as i64, format!("line {}: {}", r.line, r.detail)))
            }
        };
        if let Some((reason, byte_offset, sequence, detail)) = rejected {
            *ch.rejected.entry(reason.clone()).or_default() += 1;
            let r = Rejected {
                source: source.clone(),
                byte_offset,
                offset_in_chunk: None,
                channel: Some(topic.clone()),
                log_time_ns: None,
                sequence: Some(sequence),
                reason,
                detail,
            };
            if let Err(e) = ing.reject(r) {
                err = Some(e);
            }
        }
    };
    match fmt {
        InputFormat::Psins => {
            // The header must be known before the first sample: read it first, then stream.
            let hdr = text::read_psins(path, |_| {})?;
            let idx = sys.index();
            ing.st.imu[idx].declared_dt_ns = Some(hdr.ts_ns);
            if !ing.time_scale_fixed {
                ing.time_scale = TimeScale::Relative;
            }
            if ing.opts.gravity_lat_deg.is_none() {
                ing.gravity_at = Ok((hdr.lat0_deg, hdr.h0_m, "PSINS header lat0 / h0".into()));
            }
            let mut md = BTreeMap::new();
            md.insert("time_scale".to_string(), "relative".to_string());
            md.insert(format!("imu_rate_hz.{}", sys.letter()), format!("{}", 1000.0 / hdr.ts_ms));
            md.insert("origin_lat_deg".into(), hdr.lat0_deg.to_string());
            md.insert("origin_lon_deg".into(), hdr.lon0_deg.to_string());
            md.insert("origin_height_m".into(), hdr.h0_m.to_string());
            md.insert("systems".into(), sys.letter().into());
            ing.absorb_metadata(&source, &md);
            ing.psins = Some(hdr);
            text::read_psins(path, |e| on(e, ing))?;
        }
        _ => {
            text::read_kfgins(path, |e| on(e, ing))?;
        }
    }
    if let Some(e) = err {
        return Err(e);
    }
    acct.channels.insert(topic, ch);
    Ok(())
}

fn events_batch(ev: &[QcEvent]) -> Result<RecordBatch, IngestError> {
    use crate::dataset::columns::*;
    let cols = vec![
        ("stream", strs(ev.iter().map(|e| e.stream.as_str()))),
        ("kind", strs(ev.iter().map(|e| e.kind))),
        ("t_ns", opt_i64s(ev.iter().map(|e| e.t_ns))),
        ("t_end_ns", opt_i64s(ev.iter().map(|e| e.t_end_ns))),
        ("count", i64s(ev.iter().map(|e| e.count))),
        ("value", opt_f64s(ev.iter().map(|e| e.value))),
        ("value_unit", opt_strs(ev.iter().map(|e| e.value_unit))),
        ("detail", strs(ev.iter().map(|e| e.detail.as_str()))),
    ];
    batch(&QC_EVENTS_TABLE, cols).map_err(IngestError::Internal)
}

fn rejected_batch(r: &[Rejected]) -> Result<RecordBatch, IngestError> {
    use crate::dataset::columns::*;
    let cols = vec![
        ("source", strs(r.iter().map(|x| x.source.as_str()))),
        ("byte_offset", i64s(r.iter().map(|x| x.byte_offset as i64))),
        ("offset_in_chunk", opt_i64s(r.iter().map(|x| x.offset_in_chunk.map(|o| o as i64)))),
        ("channel", opt_strs(r.iter().map(|x| x.channel.as_deref()))),
        ("log_time_ns", opt_i64s(r.iter().map(|x| x.log_time_ns))),
        ("sequence", opt_i64s(r.iter().map(|x| x.sequence))),
        ("reason", strs(r.iter().map(|x| x.reason.as_str()))),
        ("detail", strs(r.iter().map(|x| x.detail.as_str()))),
    ];
    batch(&REJECTED_TABLE, cols).map_err(IngestError::Internal)
}
