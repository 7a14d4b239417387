//! `replay`: an ingested dataset's IMU table → compensation → mechanization → nav table.
//! Streams the input in Parquet batches; memory does not grow with log length.

use std::path::{Path, PathBuf};

use arrow_array::{Array, Float64Array, Int64Array};
use nalgebra::{UnitQuaternion, Vector3};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use serde::{Deserialize, Serialize};

use crate::dataset::layout::Dataset;
use crate::dataset::manifest::{IngestManifest, ManifestError};
use crate::dataset::provenance::Provenance;
use crate::dataset::{DatasetError, TableOutput, TableWriter};
use crate::log::metadata::SystemMetadata;
use crate::log::System;
use crate::nav::attitude::{coarse_align, euler_of_q, q_of_euler};
use crate::nav::compensate::{Compensator, ImuCalibration};
use crate::nav::earth::{EarthModel, GravityModel};
use crate::nav::mech::{Coning, MechConfig, MechError, Mechanizer, Pva, Vertical};
use crate::qc::flags;
use crate::schema::tables::NAV_TABLE;
use crate::time::TimeScale;

mod align;
mod joint;
mod mode;
mod pass;
pub use align::{AlignBase, AlignConfig};
use align::{AlignOutcome, WindowAlign};
pub use joint::{estimate_alignment, run_joint, AlignmentEstimate, JointReport};
pub use mode::Mode;
use pass::{next_batch, BatchRx, ModeInputs, Pass};
pub use pass::{EncoderBatch, ImuBatch, ImuReader};

#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error("{path}: {what}")]
    Input { path: String, what: String },
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error("{0}")]
    Mech(#[from] MechError),
    #[error("{0}")]
    Config(String),
    /// A thread that panicked or could not start, a broken invariant: exit 1, not a usage error.
    #[error("internal error: {0}")]
    Internal(String),
}

/// Where the initial state comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum InitialSource {
    /// Position, velocity, attitude and time given below.
    #[default]
    Explicit,
    /// Analytic coarse alignment on a static base over `align_window_s` from `t_ns` (position
    /// given below, velocity zero).
    CoarseAlignment,
    /// The first fix of the dataset's reference table at or after `t_ns` with attitude (its
    /// velocity when logged, else zero); the IMU must have a sample at that fix's time.
    Reference,
    /// The same from the simulated truth table (`truth.parquet`): a simulation's exact start.
    Truth,
    /// Self-alignment at the mooring over `[replay.align]`'s window from `t_ns` (position given
    /// below, the ship moored): coarse by the inertial-frame method, fine by a Kalman filter
    /// with zero-velocity updates (`nav::align`); the navigation starts at the window's end and
    /// `nav_<mode>.align.json` says what the window gave.
    Align,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InitialState {
    pub source: InitialSource,
    /// Time of the initial state: a sample time of the IMU table (that sample only seeds the
    /// previous-sample coning term), or none for the first sample.
    pub t_ns: Option<i64>,
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub height_m: f64,
    pub v_enu_mps: [f64; 3],
    pub roll_deg: f64,
    pub pitch_deg: f64,
    /// Clockwise from true north.
    pub heading_deg: f64,
    pub align_window_s: f64,
}

impl Default for InitialState {
    fn default() -> Self {
        Self {
            source: InitialSource::Explicit,
            t_ns: None,
            lat_deg: 0.0,
            lon_deg: 0.0,
            height_m: 0.0,
            v_enu_mps: [0.0; 3],
            roll_deg: 0.0,
            pitch_deg: 0.0,
            heading_deg: 0.0,
            align_window_s: 300.0,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OutputEpochs {
    /// Output period, s (0: every sample).
    pub period_s: f64,
    /// Outputs at t_ns ≡ phase (mod period).
    pub phase_s: f64,
}

impl Default for OutputEpochs {
    fn default() -> Self {
        Self { period_s: 1.0, phase_s: 0.0 }
    }
}

/// Decides which samples are output: the first sample at or after each epoch of the grid
/// `phase + k·period`. A system whose samples never fall on the grid (another sample phase, a
/// clock offset) still gets one row per period, stamped with its own sample time.
struct OutputClock {
    period: i64,
    phase: i64,
    next: Option<i64>,
}

impl OutputClock {
    fn new(o: &OutputEpochs) -> Self {
        Self { period: (o.period_s * 1e9).round() as i64, phase: (o.phase_s * 1e9).round() as i64, next: None }
    }

    /// The grid epoch at or after `t`.
    fn ceil(&self, t: i64) -> i64 {
        let r = (t - self.phase).rem_euclid(self.period);
        if r == 0 {
            t
        } else {
            t + (self.period - r)
        }
    }

    /// Call once per sample, in time order.
    fn due(&mut self, t: i64) -> bool {
        if self.period <= 0 {
            return true;
        }
        let next = match self.next {
            Some(n) => n,
            None => {
                // The first sample fixes the grid epoch to wait for (a later sample must not
                // move it on: off-grid samples would never be due).
                let n = self.ceil(t);
                self.next = Some(n);
                n
            }
        };
        if t >= next {
            self.next = Some(self.ceil(t + 1));
            true
        } else {
            false
        }
    }
}

/// The `[replay]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReplayConfig {
    /// System whose IMU table is replayed ("a" or "b").
    pub system: System,
    pub gravity: GravityModel,
    /// Earth model overrides (ellipsoid and rate follow the gravity model's program when absent).
    pub earth: Option<EarthModel>,
    pub coning: Coning,
    pub vertical: Vertical,
    /// Largest sample interval accepted, s; a longer gap stops the replay with an error …
    pub max_dt_s: f64,
    /// … unless it is at most this long (s; 0: never): a single-system replay then bridges it
    /// by holding the last sample's rate and specific force (the IMU's data there is lost;
    /// the rows after it are flagged). The joint replay hands such a gap to the other system.
    pub bridge_gaps_s: f64,
    pub initial: InitialState,
    pub align: AlignConfig,
    pub output: OutputEpochs,
    pub calibration: ImuCalibration,
    /// `auto`: when the dataset has this system's turntable table, the output attitude (and an
    /// initial attitude given as input) is the ship's: C_nb = C_np · R_z(θ)ᵀ · C_bt ᵀ with the
    /// encoder angle θ interpolated at the epoch and the base mounting from the log metadata.
    /// `off`: the attitude of the mechanized IMU frame.
    pub turntable: TurntableUse,
    /// Hash every input table in full and compare with ingest.json's sha256 (else its sha256 is
    /// taken after checking the file's size and row count; the provenance says which).
    pub verify_inputs: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum TurntableUse {
    #[default]
    Auto,
    Off,
}

impl Default for ReplayConfig {
    fn default() -> Self {
        Self {
            system: System::A,
            gravity: GravityModel::Wgs84,
            earth: None,
            coning: Coning::OnePlusPrevious,
            vertical: Vertical::Free,
            max_dt_s: 0.1,
            bridge_gaps_s: 0.0,
            initial: InitialState::default(),
            align: AlignConfig::default(),
            output: OutputEpochs::default(),
            calibration: ImuCalibration::default(),
            turntable: TurntableUse::Auto,
            verify_inputs: false,
        }
    }
}

impl ReplayConfig {
    pub fn mech(&self) -> MechConfig {
        MechConfig {
            earth: self.earth.unwrap_or_else(|| EarthModel::named(self.gravity)),
            coning: self.coning,
            vertical: self.vertical,
            max_dt_ns: (self.max_dt_s * 1e9).round() as i64,
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct ReplayReport {
    pub input: String,
    pub samples_read: u64,
    pub samples_integrated: u64,
    pub duplicates_skipped: u64,
    pub first_t_ns: Option<i64>,
    pub last_t_ns: Option<i64>,
    pub output: TableOutput,
}

/// A navigation output row.
#[derive(Debug, Clone, Copy)]
pub struct NavRow {
    pub t_ns: i64,
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub h_m: f64,
    pub v_enu: [f64; 3],
    pub roll_deg: f64,
    pub pitch_deg: f64,
    pub heading_deg: f64,
    /// System whose increments led to this epoch ("a", "b", "a+b" when averaged); empty: the
    /// sink's default (the replayed system of a single mode).
    pub system: &'static str,
    /// `NAV_FLAG_*` bits.
    pub flags: u32,
}

/// Nav row flags (the `nav_flags` column).
/// Samples were missing before this row and bridged by holding the last rates (single mode).
pub const NAV_FLAG_BRIDGED: u32 = 32;
/// The first row of a new segment (joint, `both_missing = "new-segment"`): re-initialised from
/// a fix after neither system had data; nothing is carried across.
pub const NAV_FLAG_NEW_SEGMENT: u32 = 64;

pub use crate::fusion::splice::{
    FLAG_AVERAGED as NAV_FLAG_AVERAGED, FLAG_A_MISSING as NAV_FLAG_A_MISSING, FLAG_B_MISSING as NAV_FLAG_B_MISSING,
    FLAG_FALLBACK as NAV_FLAG_FALLBACK, FLAG_MATCHED as NAV_FLAG_MATCHED,
};

impl NavRow {
    pub fn of(p: &Pva) -> Self {
        Self::with_attitude(p, &p.q_nb)
    }

    /// The row with another attitude (the ship's, from the IMU's and the turntable angle).
    pub fn with_attitude(p: &Pva, q_nb: &UnitQuaternion<f64>) -> Self {
        let (r, pi, h) = euler_of_q(q_nb);
        NavRow {
            t_ns: p.t_ns,
            lat_deg: p.lat.to_degrees(),
            lon_deg: p.lon.to_degrees(),
            h_m: p.h,
            v_enu: [p.v_n.x, p.v_n.y, p.v_n.z],
            roll_deg: r.to_degrees(),
            pitch_deg: pi.to_degrees(),
            heading_deg: h.to_degrees(),
            system: "",
            flags: 0,
        }
    }
}

/// The encoder angle of one system, interpolated at increasing times, streamed from its
/// turntable table; with the base mounting it relates the IMU frame to the ship body.
pub struct TurntableTrack {
    path: PathBuf,
    rx: BatchRx<EncoderBatch>,
    /// The table's end was read (its marker comes once).
    done: bool,
    t: Vec<i64>,
    a: Vec<f64>,
    i: usize,
    /// body ← turntable base.
    mount: UnitQuaternion<f64>,
}

impl TurntableTrack {
    /// The track of the turntable table `path`, read from its queue `rx`.
    pub fn new(path: &Path, rx: BatchRx<EncoderBatch>, mount: UnitQuaternion<f64>) -> Self {
        Self { path: path.to_path_buf(), rx, done: false, t: Vec::new(), a: Vec::new(), i: 0, mount }
    }

    fn refill(&mut self) -> Result<bool, ReplayError> {
        if self.done {
            return Ok(false);
        }
        let Some(b) = next_batch(&self.rx, &self.path.display().to_string())? else {
            self.done = true;
            return Ok(false);
        };
        let (t, a) = (&b.t_ns, &b.angle_rad);
        // Keep the last sample for interpolation across the batch boundary.
        let keep = self.t.len().saturating_sub(1).min(self.i);
        self.t.drain(..keep);
        self.a.drain(..keep);
        self.i -= keep;
        self.t.extend_from_slice(t.values());
        self.a.extend_from_slice(a.values());
        Ok(true)
    }

    /// Reads the encoder samples up to `t`, keeping what interpolation at `t` and later needs.
    /// The single-system replay calls it after every IMU batch, so the track keeps pace with the
    /// IMU stream even when output epochs are far apart: the shared pass's bounded queues rely
    /// on every reader following the log time on all its tables.
    pub fn advance_to(&mut self, t: i64) -> Result<(), ReplayError> {
        loop {
            while self.i + 1 < self.t.len() && self.t[self.i + 1] <= t {
                self.i += 1;
            }
            if self.i + 1 < self.t.len() || !self.refill()? {
                return Ok(());
            }
        }
    }

    /// Encoder angle at `t` (rad), linearly interpolated; `t` must not decrease between calls.
    pub fn angle_at(&mut self, t: i64) -> Result<f64, ReplayError> {
        self.advance_to(t)?;
        let n = self.t.len();
        // Just outside the encoder's span (its first sample after the first IMU sample, say)
        // the nearest angle is held, up to `HOLD_NS`; further is an error.
        const HOLD_NS: i64 = 100_000_000;
        if n > 0 && t < self.t[0] && self.t[0] - t <= HOLD_NS {
            return Ok(self.a[0]);
        }
        if n > 0 && self.i + 1 >= n && t > self.t[n - 1] && t - self.t[n - 1] <= HOLD_NS {
            return Ok(self.a[n - 1]);
        }
        if n == 0 || t < self.t[0] || (self.i + 1 >= n && t > self.t[n - 1]) {
            return Err(ReplayError::Input {
                path: self.path.display().to_string(),
                what: format!("no encoder samples within 0.1 s of t_ns {t}"),
            });
        }
        let i = self.i;
        if i + 1 >= n || self.t[i] == t {
            return Ok(self.a[i]);
        }
        let w = (t - self.t[i]) as f64 / (self.t[i + 1] - self.t[i]) as f64;
        Ok(self.a[i] + w * (self.a[i + 1] - self.a[i]))
    }

    /// Encoder rate at `t` (rad/s): the slope of the encoder segment there (or the last one).
    pub fn rate_at(&mut self, t: i64) -> Result<f64, ReplayError> {
        self.advance_to(t)?;
        let (n, i) = (self.t.len(), self.i);
        let (j, k) = if i + 1 < n {
            (i, i + 1)
        } else if i >= 1 && i < n {
            (i - 1, i)
        } else {
            return Ok(0.0);
        };
        let dt = (self.t[k] - self.t[j]) as f64 * 1e-9;
        Ok(if dt > 0.0 { (self.a[k] - self.a[j]) / dt } else { 0.0 })
    }

    /// `imu ← body` at `t`: (C_bt · R_z(θ))ᵀ.
    pub fn imu_from_body(&mut self, t: i64) -> Result<UnitQuaternion<f64>, ReplayError> {
        let th = self.angle_at(t)?;
        Ok((self.mount * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), th)).inverse())
    }
}

/// Builds nav-table batches and writes them.
pub struct NavSink {
    rows: Vec<NavRow>,
    writer: TableWriter,
    time_scale: TimeScale,
    system: &'static str,
}

impl NavSink {
    /// `system`: the `active_system` of rows that do not name one.
    pub fn create(path: &Path, time_scale: TimeScale, system: &'static str) -> Result<Self, ReplayError> {
        Ok(Self { rows: Vec::new(), writer: TableWriter::create(path, &NAV_TABLE, "nav")?, time_scale, system })
    }

    pub fn push(&mut self, r: NavRow) -> Result<(), ReplayError> {
        self.rows.push(r);
        if self.rows.len() >= 1 << 16 {
            self.flush()?;
        }
        Ok(())
    }

    fn flush(&mut self) -> Result<(), ReplayError> {
        let rows = std::mem::take(&mut self.rows);
        use crate::dataset::columns::{batch, f64s, i64s, strs, u32s, utc_us};
        let f = |g: fn(&NavRow) -> f64| f64s(rows.iter().map(g));
        let cols = vec![
            ("t_ns", i64s(rows.iter().map(|r| r.t_ns))),
            ("time_utc", utc_us(rows.iter().map(|r| self.time_scale.to_utc_us(r.t_ns)))),
            ("lat_deg", f(|r| r.lat_deg)),
            ("lon_deg", f(|r| r.lon_deg)),
            ("height_m", f(|r| r.h_m)),
            ("v_east_mps", f(|r| r.v_enu[0])),
            ("v_north_mps", f(|r| r.v_enu[1])),
            ("v_up_mps", f(|r| r.v_enu[2])),
            ("roll_deg", f(|r| r.roll_deg)),
            ("pitch_deg", f(|r| r.pitch_deg)),
            ("heading_deg", f(|r| r.heading_deg)),
            ("active_system", strs(rows.iter().map(|r| if r.system.is_empty() { self.system } else { r.system }))),
            ("nav_flags", u32s(rows.iter().map(|r| r.flags))),
        ];
        let b = batch(&NAV_TABLE, cols).map_err(ReplayError::Internal)?;
        self.writer.write(b)?;
        Ok(())
    }

    pub fn finish(mut self, provenance: String) -> Result<TableOutput, ReplayError> {
        self.flush()?;
        Ok(self.writer.finish(provenance)?)
    }
}

/// The logs a dataset was ingested from (path, sha256), as nav provenance records them: the
/// report matches nav tables to datasets by these hashes.
fn dataset_inputs(meta: &IngestManifest) -> serde_json::Value {
    meta.inputs.iter().map(|i| serde_json::json!({"path": i.path, "sha256": i.sha256})).collect::<Vec<_>>().into()
}

/// The manifest of a dataset (`ingest.json`); one that is missing or does not parse is the
/// user's to resolve (exit 2, naming the file and the key).
fn dataset_manifest(dir: &Path) -> Result<IngestManifest, ReplayError> {
    IngestManifest::read(dir).map_err(|e| match e {
        ManifestError::Io { path, source } => ReplayError::Input { path, what: source.to_string() },
        e => ReplayError::Config(e.to_string()),
    })
}

/// The checks of a single mode's configuration that need no data.
fn check_single(cfg: &ReplayConfig) -> Result<(), ReplayError> {
    if cfg.output.period_s.is_nan() || cfg.output.period_s < 0.0 || cfg.max_dt_s.is_nan() || cfg.max_dt_s <= 0.0 {
        return Err(ReplayError::Config("replay.output.period_s must be ≥ 0 and replay.max_dt_s > 0".into()));
    }
    if !(cfg.bridge_gaps_s >= 0.0 && cfg.bridge_gaps_s.is_finite()) {
        return Err(ReplayError::Config(format!("replay.bridge_gaps_s = {}: must be ≥ 0", cfg.bridge_gaps_s)));
    }
    if cfg.initial.source == InitialSource::Align {
        align::check(cfg)?;
    }
    Ok(())
}

/// Subscribes a single-system replay to its tables: the IMU, and the turntable when the
/// attitude output uses it.
fn subscribe_single(pass: &mut Pass, dataset: &Path, cfg: &ReplayConfig) -> Result<ModeInputs, ReplayError> {
    let k = cfg.system.index();
    let tt = cfg.turntable == TurntableUse::Auto && Dataset::at(dataset).turntable(cfg.system).exists();
    let mut imu = [false; 2];
    let mut enc = [false; 2];
    imu[k] = true;
    enc[k] = tt;
    Ok(pass.subscribe(imu, enc))
}

/// Runs a single-system replay of `dataset` into `out`.
pub fn run(dataset: &Path, cfg: &ReplayConfig, out: &Path) -> Result<ReplayReport, ReplayError> {
    let mut pass = Pass::new(dataset, cfg.verify_inputs);
    let inputs = subscribe_single(&mut pass, dataset, cfg)?;
    pass.start()?;
    run_single(dataset, cfg, out, inputs)
}

/// A single-system replay reading its tables from `inputs` (Parquet decoding and hashing run
/// on the pass's threads, overlapping the mechanization; BENCHMARKS.md has the figures).
fn run_single(
    dataset: &Path,
    cfg: &ReplayConfig,
    out: &Path,
    mut inputs: ModeInputs,
) -> Result<ReplayReport, ReplayError> {
    let sys = cfg.system.letter();
    check_single(cfg)?;
    let k = cfg.system.index();
    let input = Dataset::at(dataset).imu(cfg.system);
    let meta = dataset_manifest(dataset)?;
    let time_scale = meta.time_scale;
    let init = &resolve_initial(dataset, &cfg.initial)?;
    let tt_path = Dataset::at(dataset).turntable(cfg.system);
    let mut track = inputs.encoder[k].take().map(|rx| TurntableTrack::new(&tt_path, rx, base_mount(&meta, cfg.system)));
    let ship_attitude = track.is_some();
    let rx = inputs.imu[k].take().ok_or_else(|| ReplayError::Config(format!("{}: not subscribed", input.display())))?;
    let sink = NavSink::create(out, time_scale, sys)?;
    let window = match init.source {
        InitialSource::Align => Some(WindowAlign::new(dataset, cfg, &meta, cfg.system)?),
        _ => None,
    };
    let (m, sink, mut stats) = integrate(&input, init, cfg, &rx, sink, track.as_mut(), window)?;
    drop(rx);
    if let Some(a) = stats.align.take() {
        align::write_single(out, &a, cfg, &meta)?;
    }
    let mut read = vec![(input.clone(), inputs.sha256(&input)?)];
    if ship_attitude {
        read.push((tt_path.clone(), inputs.sha256(&tt_path)?));
    }
    finish(&input, &read, cfg, time_scale, &meta, m, sink, stats, ship_attitude)
}

/// A sample's angular rate (rad/s), specific force (m/s²) and interval (s).
type Rates = ([f64; 3], [f64; 3], f64);

/// The table angle at `t` from the encoder track, `otherwise` without one.
fn table_angle(track: &mut Option<&mut TurntableTrack>, t: i64, otherwise: f64) -> Result<f64, ReplayError> {
    match track.as_deref_mut() {
        Some(tr) => tr.angle_at(t),
        None => Ok(otherwise),
    }
}

/// The ship's z rate (the IMU's minus the table's) over the last second or so before `t_last`,
/// rad/s; None without a mark that old.
fn ship_z_rate(
    marks: &std::collections::VecDeque<(i64, f64, f64)>,
    t_last: i64,
    sum_z: f64,
    track: &mut Option<&mut TurntableTrack>,
) -> Result<Option<f64>, ReplayError> {
    let Some(&(t0, z0, th0)) = marks.iter().find(|m| t_last - m.0 >= 750_000_000) else { return Ok(None) };
    let th = table_angle(track, t_last, th0)?;
    Ok(Some(((sum_z - z0) - (th - th0)) / ((t_last - t0) as f64 * 1e-9)))
}

/// Bridges a gap before the sample at `t`: steps of the last interval's length (the sample at
/// `t` covers its own interval) with the ship's last rate and specific force held (its z rate
/// over the last second, `ship_z`: one encoder interval's slope carries the encoder's noise,
/// 0.16 °/s for 2″ at 200 Hz); where the turntable is known, the table's own turn during the gap
/// comes from its encoder (the IMU turns with it: holding the IMU's rate through a move would
/// integrate degrees of error). Output rows at the epochs inside the gap are flagged.
#[allow(clippy::too_many_arguments)]
fn bridge(
    m: &mut Mechanizer,
    t: i64,
    rates: Option<Rates>,
    ship_z: Option<f64>,
    at_epoch: &mut impl FnMut(i64) -> bool,
    row: &impl Fn(&Pva, &mut Option<&mut TurntableTrack>) -> Result<NavRow, ReplayError>,
    track: &mut Option<&mut TurntableTrack>,
    sink: &mut NavSink,
) -> Result<(), ReplayError> {
    let Some((w, f, dt)) = rates else {
        return Err(ReplayError::Config(format!("a gap before t_ns {t} before any sample to bridge it with")));
    };
    let rz = |a: f64, v: [f64; 3]| {
        let (c, s) = (a.cos(), a.sin());
        [c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]]
    };
    let t_last = m.pva.t_ns;
    // The held rates in the turntable base frame, the table's own rate taken out.
    let (th_last, rate_last) = match track.as_deref_mut() {
        Some(tr) => (tr.angle_at(t_last)?, tr.rate_at(t_last)?),
        None => (0.0, 0.0),
    };
    let wz = ship_z.unwrap_or(w[2] - rate_last);
    let (wb, fb) = (rz(th_last, [w[0], w[1], wz]), rz(th_last, f));
    let dt_ns = ((dt * 1e9).round() as i64).max(1);
    let end = t - dt_ns;
    let mut th0 = th_last;
    while m.pva.t_ns < end {
        let next = (m.pva.t_ns + dt_ns).min(end);
        let h = (next - m.pva.t_ns) as f64 * 1e-9;
        let th1 = table_angle(track, next, th0)?;
        let mid = 0.5 * (th0 + th1);
        let (g, a) = (rz(-mid, wb), rz(-mid, fb));
        m.step(next, [g[0] * h, g[1] * h, g[2] * h + th1 - th0], a.map(|x| x * h))?;
        th0 = th1;
        if at_epoch(next) {
            let mut r = row(&m.pva, track)?;
            r.flags |= NAV_FLAG_BRIDGED;
            sink.push(r)?;
        }
    }
    Ok(())
}

/// Counters of one replay pass.
struct PassStats {
    read: u64,
    dups: u64,
    /// Gaps bridged by holding the last rates (`replay.bridge_gaps_s`).
    bridged: u64,
    first_t: Option<i64>,
    last_t: Option<i64>,
    /// What the alignment window gave (`source = "align"`).
    align: Option<AlignOutcome>,
}

fn integrate(
    input: &Path,
    init: &InitialState,
    cfg: &ReplayConfig,
    rx: &BatchRx<ImuBatch>,
    mut sink: NavSink,
    mut track: Option<&mut TurntableTrack>,
    mut window: Option<WindowAlign>,
) -> Result<(Mechanizer, NavSink, PassStats), ReplayError> {
    // The output row: the IMU attitude, or the ship's when the turntable angle is known.
    let row = |p: &Pva, track: &mut Option<&mut TurntableTrack>| -> Result<NavRow, ReplayError> {
        Ok(match track.as_deref_mut() {
            Some(tr) => NavRow::with_attitude(p, &(p.q_nb * tr.imu_from_body(p.t_ns)?)),
            None => NavRow::of(p),
        })
    };
    let mech = cfg.mech();
    let comp = Compensator::new(&cfg.calibration);
    let mut epochs = OutputClock::new(&cfg.output);
    let mut at_epoch = |t: i64| epochs.due(t);
    let (lat0, lon0) = (init.lat_deg.to_radians(), init.lon_deg.to_radians());
    let mut m: Option<Mechanizer> = None;
    let mut prev_t: Option<i64> = None;
    let (mut read, mut dups) = (0u64, 0u64);
    let (mut first_t, mut last_t) = (None, None);
    // Coarse alignment accumulators.
    let (mut sum_f, mut sum_w, mut sum_t) = (Vector3::zeros(), Vector3::zeros(), 0.0f64);
    // The self-alignment's outcome (`source = "align"`) and the biases it estimated.
    let mut aligned: Option<AlignOutcome> = None;
    let mut bias: Option<(Vector3<f64>, Vector3<f64>)> = None;
    let mut align_start = init.t_ns;
    let table = input.display().to_string();
    let bridge_ns = (cfg.bridge_gaps_s * 1e9).round() as i64;
    // The last sample's rate and specific force (per second) and interval, for bridging.
    let mut last_rates: Option<Rates> = None;
    // (t, Σdθ_z, encoder angle) every 0.25 s over the last 1.5 s: the ship's z rate for a bridge,
    // from a baseline long enough that the encoder's noise does not matter.
    let mut z_marks: std::collections::VecDeque<(i64, f64, f64)> = Default::default();
    let mut sum_z = 0.0f64;
    let (mut bridged, mut bridged_total) = (0u32, 0u64);
    while let Some(b) = next_batch(rx, &table)? {
        let (tv, fl) = (b.t_ns.values(), b.flags.values());
        let (gx, gy, gz) = (b.dtheta[0].values(), b.dtheta[1].values(), b.dtheta[2].values());
        let (ax, ay, az) = (b.dv[0].values(), b.dv[1].values(), b.dv[2].values());
        for i in 0..tv.len() {
            let t = tv[i];
            read += 1;
            if fl[i] & flags::DUPLICATE != 0 {
                dups += 1;
                continue;
            }
            let dt = match prev_t {
                Some(p) => (t - p) as f64 * 1e-9,
                None => 0.0,
            };
            prev_t = Some(t);
            first_t.get_or_insert(t);
            last_t = Some(t);
            let (mut dth, mut dv) = comp.apply([gx[i], gy[i], gz[i]], [ax[i], ay[i], az[i]], dt);
            if let Some(b) = &bias {
                (dth, dv) = align::unbias(dth, dv, b, dt, cfg.max_dt_s);
            }
            match m.as_mut() {
                Some(m) => {
                    let gap = t - m.pva.t_ns;
                    if gap > mech.max_dt_ns && gap <= bridge_ns {
                        let ship_z = ship_z_rate(&z_marks, m.pva.t_ns, sum_z, &mut track)?;
                        bridge(m, t, last_rates, ship_z, &mut at_epoch, &row, &mut track, &mut sink)?;
                        bridged = NAV_FLAG_BRIDGED;
                        bridged_total += 1;
                    }
                    m.step(t, dth, dv)?;
                    if dt > 0.0 {
                        last_rates = Some(([0, 1, 2].map(|k| dth[k] / dt), [0, 1, 2].map(|k| dv[k] / dt), dt));
                    }
                    sum_z += dth[2];
                    if z_marks.back().is_none_or(|b: &(i64, f64, f64)| t - b.0 >= 250_000_000) {
                        let th = table_angle(&mut track, t, 0.0)?;
                        z_marks.push_back((t, sum_z, th));
                        while z_marks.len() > 6 {
                            z_marks.pop_front();
                        }
                    }
                    if at_epoch(t) {
                        let mut r = row(&m.pva, &mut track)?;
                        r.flags |= std::mem::take(&mut bridged);
                        sink.push(r)?;
                    }
                }
                None => match init.source {
                    InitialSource::Explicit | InitialSource::Reference | InitialSource::Truth => {
                        let t0 = init.t_ns.unwrap_or(t);
                        if t < t0 {
                            continue;
                        }
                        // The state may also be given one interval before the table's first sample
                        // (that sample's interval then starts at t0); anything else would split
                        // a sample's interval.
                        let first_sample_follows = read - dups == 1 && t - t0 <= mech.max_dt_ns;
                        if t > t0 && !first_sample_follows {
                            return Err(ReplayError::Config(format!(
                                "replay.initial.t_ns = {t0} is not a sample time of {} (next sample at {t})",
                                input.display()
                            )));
                        }
                        // The given attitude is the ship's when the turntable angle is known.
                        let q_given = q_of_euler(
                            init.roll_deg.to_radians(),
                            init.pitch_deg.to_radians(),
                            init.heading_deg.to_radians(),
                        );
                        let q_np = match track.as_deref_mut() {
                            Some(tr) => q_given * tr.imu_from_body(t0)?.inverse(),
                            None => q_given,
                        };
                        let pva = Pva {
                            t_ns: t0,
                            lat: lat0,
                            lon: lon0,
                            h: init.height_m,
                            v_n: Vector3::from(init.v_enu_mps),
                            q_nb: q_np,
                        };
                        let mut mm = Mechanizer::new(mech, pva);
                        if at_epoch(t0) {
                            sink.push(row(&mm.pva, &mut track)?)?;
                        }
                        if t > t0 {
                            mm.step(t, dth, dv)?;
                            if at_epoch(t) {
                                sink.push(row(&mm.pva, &mut track)?)?;
                            }
                        } else if dt > 0.0 {
                            mm.seed(dth, dv, dt);
                        }
                        m = Some(mm);
                    }
                    InitialSource::CoarseAlignment => {
                        let start = *align_start.get_or_insert(t);
                        if t <= start {
                            continue;
                        }
                        sum_f += Vector3::from(dv);
                        sum_w += Vector3::from(dth);
                        sum_t += dt;
                        if sum_t >= init.align_window_s {
                            let q = coarse_align(&(sum_f / sum_t), &(sum_w / sum_t), lat0).ok_or_else(|| {
                                ReplayError::Config(
                                    "coarse alignment failed: specific force and rate are parallel or zero".into(),
                                )
                            })?;
                            let pva =
                                Pva { t_ns: t, lat: lat0, lon: lon0, h: init.height_m, v_n: Vector3::zeros(), q_nb: q };
                            let mut mm = Mechanizer::new(mech, pva);
                            mm.seed(dth, dv, dt);
                            if at_epoch(t) {
                                sink.push(row(&mm.pva, &mut track)?)?;
                            }
                            m = Some(mm);
                        }
                    }
                    InitialSource::Align => {
                        let Some(w) = window.as_mut() else {
                            return Err(ReplayError::Internal("the alignment window was not set up".into()));
                        };
                        if let Some(o) = w.push(t, fl[i], &dth, &dv, dt, &mut track)? {
                            let f = &o.result.fine;
                            // Moored: the site at rest; under way: where the filter left the IMU.
                            let (lat, lon, h, v_n) = if w.under_way() {
                                (f.lat, f.lon, f.h, f.v_n)
                            } else {
                                (lat0, lon0, init.height_m, Vector3::zeros())
                            };
                            let pva = Pva { t_ns: t, lat, lon, h, v_n, q_nb: f.nav_from_imu };
                            let mut mm = Mechanizer::new(mech, pva);
                            mm.seed(dth, dv, dt);
                            if at_epoch(t) {
                                sink.push(row(&mm.pva, &mut track)?)?;
                            }
                            bias = align::applied_biases(&cfg.align, f);
                            aligned = Some(o);
                            m = Some(mm);
                        }
                    }
                },
            }
        }
        // The encoder track in step with the IMU stream (see `TurntableTrack::advance_to`).
        if let (Some(tr), Some(&last)) = (track.as_deref_mut(), tv.last()) {
            tr.advance_to(last)?;
        }
    }
    let Some(m) = m else {
        if let Some(w) = &window {
            return Err(w.unfinished());
        }
        return Err(ReplayError::Config(format!("{}: no sample at or after the initial time", input.display())));
    };
    Ok((m, sink, PassStats { read, dups, bridged: bridged_total, first_t, last_t, align: aligned }))
}

#[allow(clippy::too_many_arguments)]
fn finish(
    input: &Path,
    read: &[(PathBuf, pass::InputDigest)],
    cfg: &ReplayConfig,
    time_scale: TimeScale,
    meta: &IngestManifest,
    m: Mechanizer,
    sink: NavSink,
    st: PassStats,
    ship_attitude: bool,
) -> Result<ReplayReport, ReplayError> {
    let prov = Provenance::new("replay").table("nav", &NAV_TABLE).extend(serde_json::json!({
        "mode": Mode::single(cfg.system),
        "time_scale": time_scale.name(),
        "frames": {
            "navigation": "ENU",
            "attitude": if ship_attitude {
                "of the ship body (right-forward-up): the mechanized IMU frame composed with the turntable encoder angle and the base mounting; aerospace ZYX Euler angles, heading clockwise from true north"
            } else {
                "of the mechanized IMU frame (right-forward-up) w.r.t. local level; aerospace ZYX Euler angles, heading clockwise from true north"
            },
        },
        "inputs": read.iter().map(|(p, d)| d.provenance(p)).collect::<Vec<_>>(),
        "dataset_inputs": dataset_inputs(meta),
        "config": serde_json::to_value(cfg).unwrap_or_default(),
        "samples_integrated": m.steps,
        "duplicates_skipped": st.dups,
        "gaps_bridged": st.bridged,
    }));
    let output = sink.finish(prov.text())?;
    Ok(ReplayReport {
        input: input.display().to_string(),
        samples_read: st.read,
        samples_integrated: m.steps,
        duplicates_skipped: st.dups,
        first_t_ns: st.first_t,
        last_t_ns: st.last_t,
        output,
    })
}

/// The initial state as configured, with `source = "reference"` resolved from the dataset.
fn resolve_initial(dataset: &Path, init: &InitialState) -> Result<InitialState, ReplayError> {
    match init.source {
        InitialSource::Reference => reference_initial(dataset, init, crate::log::Stream::Reference),
        InitialSource::Truth => reference_initial(dataset, init, crate::log::Stream::Truth),
        _ => Ok(init.clone()),
    }
}

/// One system's log metadata.
fn system_metadata(meta: &IngestManifest, sys: System) -> &SystemMetadata {
    meta.log_metadata.of(sys)
}

/// Lever arm of a system from the ship reference point (body frame, m) from the log metadata
/// (`lever_arm_m.<sys>`); zero when the log does not say.
fn lever_arm(meta: &IngestManifest, sys: System) -> [f64; 3] {
    system_metadata(meta, sys).lever_arm_m.unwrap_or([0.0; 3])
}

/// body ← base mounting of a system from the log metadata (`mounting_rad.<sys>`, a small
/// rotation vector); identity when the log does not say.
fn base_mount(meta: &IngestManifest, sys: System) -> UnitQuaternion<f64> {
    UnitQuaternion::from_scaled_axis(Vector3::from(system_metadata(meta, sys).mounting_rad.unwrap_or([0.0; 3])))
}

/// The initial state from the first usable reference fix at or after `init.t_ns`.
fn reference_initial(
    dataset: &Path,
    init: &InitialState,
    stream: crate::log::Stream,
) -> Result<InitialState, ReplayError> {
    let path = Dataset::at(dataset).table(stream);
    let table = stream.table_name();
    let bad = |what: String| ReplayError::Input { path: path.display().to_string(), what };
    let f = std::fs::File::open(&path)
        .map_err(|e| bad(format!("{e} (replay.initial.source = \"{table}\" needs the {table} table)")))?;
    let rd = ParquetRecordBatchReaderBuilder::try_new(f)
        .map_err(|e| bad(e.to_string()))?
        .build()
        .map_err(|e| bad(e.to_string()))?;
    for b in rd {
        let b = b.map_err(|e| bad(e.to_string()))?;
        let col = |n: &str| pass::column::<Float64Array>(&b, &path, n, "float64");
        let t = pass::column::<Int64Array>(&b, &path, "t_ns", "int64")?;
        let (lat, lon, h) = (col("lat_deg")?, col("lon_deg")?, col("height_m")?);
        let (ve, vn, vu) = (col("v_east_mps")?, col("v_north_mps")?, col("v_up_mps")?);
        let (r, p, y) = (col("roll_deg")?, col("pitch_deg")?, col("heading_deg")?);
        for i in 0..b.num_rows() {
            if init.t_ns.is_some_and(|t0| t.value(i) < t0) || r.is_null(i) || p.is_null(i) || y.is_null(i) {
                continue;
            }
            let v = |a: &Float64Array| if a.is_null(i) { 0.0 } else { a.value(i) };
            return Ok(InitialState {
                source: InitialSource::Reference,
                t_ns: Some(t.value(i)),
                lat_deg: lat.value(i),
                lon_deg: lon.value(i),
                height_m: h.value(i),
                v_enu_mps: [v(&ve), v(&vn), v(&vu)],
                roll_deg: r.value(i),
                pitch_deg: p.value(i),
                heading_deg: y.value(i),
                align_window_s: init.align_window_s,
            });
        }
    }
    Err(bad(format!("no fix with attitude at or after t_ns {:?}", init.t_ns)))
}

/// What one mode of [`run_modes`] did.
#[derive(Debug, Clone, Serialize)]
#[serde(untagged)]
pub enum ModeReport {
    Single(ReplayReport),
    Joint(Box<JointReport>),
}

impl ModeReport {
    /// The tables written (nav, and the handovers of a joint replay).
    pub fn outputs(&self) -> Vec<TableOutput> {
        match self {
            ModeReport::Single(r) => vec![r.output.clone()],
            ModeReport::Joint(j) => vec![j.output.clone(), j.handovers_output.clone()],
        }
    }
}

/// Runs several modes (`single-a`, `single-b`, `joint`) of one dataset into their nav tables
/// in one pass over the input: each table is decoded (and hashed) once for all modes, and the
/// modes run concurrently on threads of their own, so the invocation takes about as long as
/// its slowest mode. A joint mode with `estimate` first makes its estimation pass. Returns the
/// reports in input order with the wall time of each.
pub fn run_modes(
    dataset: &Path,
    cfg: &ReplayConfig,
    joint: &crate::fusion::JointConfig,
    modes: &[(Mode, PathBuf)],
) -> Vec<(Result<ModeReport, ReplayError>, f64)> {
    run_modes_in(Pass::new(dataset, cfg.verify_inputs), dataset, cfg, joint, modes)
}

/// [`run_modes`] as the last reading of a direct run's IMU spools, which its caller removes
/// next: their blocks are freed behind the pass ([`Pass::freeing_spools`]).
pub fn run_modes_last(
    dataset: &Path,
    cfg: &ReplayConfig,
    joint: &crate::fusion::JointConfig,
    modes: &[(Mode, PathBuf)],
) -> Vec<(Result<ModeReport, ReplayError>, f64)> {
    run_modes_in(Pass::new(dataset, cfg.verify_inputs).freeing_spools(), dataset, cfg, joint, modes)
}

/// [`run_modes`] on a given (not yet started) pass.
fn run_modes_in(
    mut pass: Pass,
    dataset: &Path,
    cfg: &ReplayConfig,
    joint: &crate::fusion::JointConfig,
    modes: &[(Mode, PathBuf)],
) -> Vec<(Result<ModeReport, ReplayError>, f64)> {
    enum Planned {
        Single(Box<ReplayConfig>, ModeInputs),
        Joint(ModeInputs, Option<Box<AlignmentEstimate>>, Option<Box<align::JointAligned>>),
    }
    let t_start = std::time::Instant::now();
    // Every mode's configuration is checked before any mode reads or writes anything: one bad
    // mode stops the invocation with nothing written (each mode names its error or the one
    // that stopped it).
    let checks: Vec<Result<(), ReplayError>> = modes
        .iter()
        .map(|(mode, _)| match mode.system() {
            None => joint::check_plan(dataset, cfg, joint),
            Some(system) => check_single(cfg)
                .and_then(|_| resolve_initial(dataset, &ReplayConfig { system, ..cfg.clone() }.initial).map(|_| ())),
        })
        .collect();
    if let Some(first) = checks.iter().zip(modes).find_map(|(c, (m, _))| c.as_ref().err().map(|e| (*m, e.to_string())))
    {
        let setup_s = t_start.elapsed().as_secs_f64();
        return checks
            .into_iter()
            .map(|c| {
                let e = c.err().unwrap_or_else(|| {
                    ReplayError::Config(format!(
                        "not run: mode {} cannot run ({}); nothing was written",
                        first.0, first.1
                    ))
                });
                (Err(e), setup_s)
            })
            .collect();
    }
    let planned: Vec<Result<Planned, ReplayError>> = modes
        .iter()
        .map(|(mode, _)| match mode.system() {
            None => {
                let (aligned, est) = joint::prepare(dataset, cfg, joint)?;
                Ok(Planned::Joint(joint::subscribe(&mut pass), est.map(Box::new), aligned))
            }
            Some(system) => {
                let c = ReplayConfig { system, ..cfg.clone() };
                let inputs = subscribe_single(&mut pass, dataset, &c)?;
                Ok(Planned::Single(Box::new(c), inputs))
            }
        })
        .collect();
    let setup_s = t_start.elapsed().as_secs_f64();
    if let Err(e) = pass.start() {
        let msg = e.to_string();
        return modes.iter().map(|_| (Err(ReplayError::Config(msg.clone())), setup_s)).collect();
    }
    std::thread::scope(|sc| {
        let handles: Vec<_> = planned
            .into_iter()
            .zip(modes)
            .map(|(p, (_, out))| {
                sc.spawn(move || {
                    let t = std::time::Instant::now();
                    let r = p.and_then(|p| match p {
                        Planned::Single(c, inputs) => run_single(dataset, &c, out, inputs).map(ModeReport::Single),
                        Planned::Joint(inputs, est, aligned) => {
                            joint::run_with(dataset, cfg, joint, out, inputs, est.map(|e| *e), aligned)
                                .map(|j| ModeReport::Joint(Box::new(j)))
                        }
                    });
                    (r, setup_s + t.elapsed().as_secs_f64())
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().unwrap_or_else(|_| (Err(ReplayError::Internal("a replay thread panicked".into())), 0.0)))
            .collect()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The bundled sample log, ingested.
    fn sample_dataset() -> (tempfile::TempDir, PathBuf) {
        let d = tempfile::tempdir().unwrap();
        let log = Path::new(env!("CARGO_MANIFEST_DIR")).join("sample-data/dual-rins-sample.mcap");
        let ds = d.path().join("ds");
        let r = crate::ingest::run(&[log], &ds, &crate::ingest::IngestOptions::default(), &mut |_, _, _| {}).unwrap();
        assert_eq!(r.exit_code, 0);
        (d, ds)
    }

    #[test]
    fn output_epochs_are_the_first_samples_at_or_after_each_grid_epoch() {
        // Samples 2.2 ms off a 60 s grid, starting off the grid.
        let mut c = OutputClock::new(&OutputEpochs { period_s: 60.0, phase_s: 0.0 });
        let due: Vec<i64> =
            (0..40_000).map(|k| 18_000_000_000 + 2_200_000 + k * 5_000_000).filter(|&t| c.due(t)).collect();
        assert_eq!(due, [60_002_200_000, 120_002_200_000, 180_002_200_000]);
        let mut every = OutputClock::new(&OutputEpochs { period_s: 0.0, phase_s: 0.0 });
        assert!((0..5).all(|k| every.due(k)));
    }

    #[test]
    fn the_shared_pass_keeps_going_with_small_batches_and_sparse_outputs() {
        // 1.28 s batches and one output a minute: a single mode reads its turntable only at output
        // epochs unless the track keeps pace with the IMU stream, and the queues (3 batches)
        // would then fill and stop every mode. The outputs must not depend on the batch length.
        let (d, ds) = sample_dataset();
        let cfg = ReplayConfig {
            initial: InitialState { source: InitialSource::Reference, ..Default::default() },
            vertical: Vertical::Hold { height_m: 0.0 },
            output: OutputEpochs { period_s: 60.0, phase_s: 0.0 },
            ..Default::default()
        };
        let joint = crate::fusion::JointConfig::default();
        let modes = |dir: &str| -> Vec<(Mode, PathBuf)> {
            let out = d.path().join(dir);
            std::fs::create_dir_all(&out).unwrap();
            [Mode::SingleA, Mode::Joint, Mode::SingleB].iter().map(|m| (*m, out.join(m.nav_file()))).collect()
        };
        let (small, big) = (modes("small"), modes("big"));
        let (tx, rx) = std::sync::mpsc::channel();
        let (ds2, cfg2, small2) = (ds.clone(), cfg.clone(), small.clone());
        std::thread::spawn(move || {
            let r = run_modes_in(Pass::new(&ds2, false).with_imu_batch_rows(256), &ds2, &cfg2, &joint, &small2);
            let _ = tx.send(r.into_iter().map(|(r, _)| r.map(|_| ()).map_err(|e| e.to_string())).collect::<Vec<_>>());
        });
        let results = rx.recv_timeout(std::time::Duration::from_secs(120)).expect("the shared pass stalled");
        assert!(results.iter().all(|r| r.is_ok()), "{results:?}");
        for (r, _) in run_modes(&ds, &cfg, &joint, &big) {
            r.unwrap();
        }
        for ((m, a), (_, b)) in small.iter().zip(&big) {
            let read = |p: &Path| {
                let f = std::fs::File::open(p).unwrap();
                let rd = ParquetRecordBatchReaderBuilder::try_new(f).unwrap().build().unwrap();
                rd.map(|b| b.unwrap()).collect::<Vec<_>>()
            };
            let (x, y) = (read(a), read(b));
            assert_eq!(
                x.iter().map(|b| b.num_rows()).sum::<usize>(),
                2,
                "{m}: the 60 s grid (of the GPS clock) falls twice in the 2 min log"
            );
            for col in ["t_ns", "lat_deg", "lon_deg", "heading_deg", "nav_flags"] {
                let c = |v: &[arrow_array::RecordBatch]| {
                    v.iter().map(|b| b.column_by_name(col).unwrap().to_data()).collect::<Vec<_>>()
                };
                assert_eq!(c(&x), c(&y), "{m} {col}");
            }
        }
    }
}
