//! The replay's self-alignment (`replay.initial.source = "align"`, issue 14): the
//! `[replay.align]` settings, one system's window fed from its IMU stream (and the reference
//! fixes under way), the joint mode's alignment of both systems with their cross-check, and the
//! `nav_<mode>.align.{json,parquet}` outputs. The filter itself is `nav::align` (no I/O).

use std::path::{Path, PathBuf};

use arrow_array::{Array, Float64Array, Int64Array, RecordBatch};
use nalgebra::{UnitQuaternion, Vector3};
use parquet::arrow::arrow_reader::{ParquetRecordBatchReader, ParquetRecordBatchReaderBuilder};
use serde::{Deserialize, Serialize};

use super::pass::{self, next_batch, Pass};
use super::{
    base_mount, dataset_inputs, dataset_manifest, lever_arm, InitialSource, InitialState, ReplayConfig, ReplayError,
    TurntableTrack, TurntableUse,
};
use crate::dataset::layout::Dataset;
use crate::dataset::manifest::IngestManifest;
use crate::dataset::provenance::Provenance;
use crate::log::System;
use crate::nav::align::{
    level_modulation, wrap_pi, AlignResult, AlignSettings, Alignment, FineStart, FineState, LevelFit, PositionFix,
};
use crate::nav::attitude::{euler_of_q, q2rv, rv2q};
use crate::nav::earth::EarthModel;
use crate::qc::flags;

/// rad/s per °/h and rad per arcsec, for the alignment's settings and outputs.
const DEG_PER_H: f64 = std::f64::consts::PI / 180.0 / 3600.0;
const AS: f64 = crate::log::text::RAD_PER_ARCSEC;

/// What the ship does during the alignment window.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum AlignBase {
    /// At the mooring: zero-velocity updates at the position of `replay.initial`.
    #[default]
    Moored,
    /// Under way: position updates from the reference fixes (in-motion alignment); the window
    /// starts at the first fix at or after `replay.initial.t_ns`.
    Sailing,
}

/// `[replay.align]`: the self-alignment window of `replay.initial.source = "align"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AlignConfig {
    pub base: AlignBase,
    /// Window length, s, from the first sample at or after `replay.initial.t_ns` (2 h: what a
    /// RINS aligns for at the mooring, domain.md §4.1).
    pub window_s: f64,
    /// Its first part used by the coarse alignment, s (≥ 60).
    pub coarse_s: f64,
    /// Zero-velocity measurement interval (s) and 1σ (m/s: what sway and surge move the IMU by),
    /// moored.
    pub zupt_period_s: f64,
    pub zupt_sigma_mps: f64,
    /// 1σ of the reference fixes, horizontal and vertical (m), under way; none: each fix's
    /// `horizontal_std_m` / `vertical_std_m` (a fix without them is an error naming it).
    pub fix_sigma_m: Option<[f64; 2]>,
    /// Sensor noise the filter assumes: the paper-typical levels by default (domain.md §6.4).
    pub gyro_arw_deg_per_sqrt_h: f64,
    pub accel_vrw_ug_per_sqrt_hz: f64,
    /// Remove the estimated gyro and accelerometer biases from the increments after the window…
    pub apply_biases: bool,
    /// … the z gyro's too. Off by default: the table turns about z, so the z gyro's bias is not
    /// modulated and a 2 h window sees it only through the heading's slow drift (σ ≈ 0.003 °/h
    /// with the paper's sensors), worse than a calibrated z gyro; 0.003 °/h of azimuth bias is
    /// 5.6 n mile in 72 h at 30°N (domain.md §6.4). The estimate is reported either way.
    pub apply_z_gyro_bias: bool,
    /// The joint mode's initial attitude from the two alignments (default: their mean).
    pub joint_start: JointStart,
}

impl Default for AlignConfig {
    fn default() -> Self {
        Self {
            base: AlignBase::Moored,
            window_s: 7200.0,
            coarse_s: 300.0,
            zupt_period_s: 1.0,
            zupt_sigma_mps: 0.005,
            fix_sigma_m: None,
            gyro_arw_deg_per_sqrt_h: 0.0005,
            accel_vrw_ug_per_sqrt_hz: 5.0,
            apply_biases: true,
            apply_z_gyro_bias: false,
            joint_start: JointStart::Mean,
        }
    }
}

impl AlignConfig {
    pub(super) fn validate(&self) -> Result<(), ReplayError> {
        let bad = |k: &str, v: f64, what: &str| ReplayError::Config(format!("replay.align.{k} = {v}: {what}"));
        let mut checks = vec![
            ("window_s", self.window_s),
            ("zupt_period_s", self.zupt_period_s),
            ("zupt_sigma_mps", self.zupt_sigma_mps),
            ("gyro_arw_deg_per_sqrt_h", self.gyro_arw_deg_per_sqrt_h),
            ("accel_vrw_ug_per_sqrt_hz", self.accel_vrw_ug_per_sqrt_hz),
        ];
        if let Some([h, v]) = self.fix_sigma_m {
            checks.extend([("fix_sigma_m[0]", h), ("fix_sigma_m[1]", v)]);
        }
        for (k, v) in checks {
            if !(v > 0.0 && v.is_finite()) {
                return Err(bad(k, v, "must be a positive number"));
            }
        }
        if !(self.coarse_s >= 60.0 && self.coarse_s < self.window_s) {
            return Err(bad("coarse_s", self.coarse_s, "must be at least 60 s and shorter than window_s"));
        }
        // Bounds that keep the filter's squares finite and its innovation invertible.
        let mut bounds = vec![
            ("zupt_sigma_mps", self.zupt_sigma_mps, 1e-5, 10.0),
            ("gyro_arw_deg_per_sqrt_h", self.gyro_arw_deg_per_sqrt_h, 1e-6, 10.0),
            ("accel_vrw_ug_per_sqrt_hz", self.accel_vrw_ug_per_sqrt_hz, 1e-3, 1e5),
            ("window_s", self.window_s, 60.0, 30.0 * 86_400.0),
        ];
        if let Some([h, v]) = self.fix_sigma_m {
            bounds.extend([("fix_sigma_m[0]", h, 0.01, 1e4), ("fix_sigma_m[1]", v, 0.01, 1e4)]);
        }
        for (k, v, lo, hi) in bounds {
            if !(lo..=hi).contains(&v) {
                return Err(bad(k, v, &format!("must lie within {lo} … {hi}")));
            }
        }
        Ok(())
    }

    /// The filter's settings (`g`: gravity at the site, m/s²); initial σ: level 1′ and heading 3°
    /// after the coarse alignment, 0.1 m/s, 10 m, 0.01 °/h, 100 µg (a coarse result's usual
    /// spread, the paper's sensor grade).
    pub fn settings(&self, g: f64) -> AlignSettings {
        AlignSettings {
            coarse_s: self.coarse_s,
            window_s: self.window_s,
            fine: crate::nav::align::FineConfig {
                propagate_s: 0.1,
                zupt_s: self.zupt_period_s,
                zupt_sigma_mps: self.zupt_sigma_mps,
                zero_velocity: self.base == AlignBase::Moored,
                // °/√h → rad/√s; µg/√Hz → m/s/√s.
                arw: self.gyro_arw_deg_per_sqrt_h * DEG_PER_H * 60.0,
                vrw: self.accel_vrw_ug_per_sqrt_hz * 1e-6 * g,
                sigma0: [(1.0f64 / 60.0).to_radians(), 3f64.to_radians(), 0.1, 10.0, 0.01 * DEG_PER_H, 100e-6 * g],
            },
        }
    }
}

/// The biases to remove after the window (gyro rad/s, accel m/s², IMU frame), per
/// `apply_biases` and `apply_z_gyro_bias`.
pub(super) fn applied_biases(cfg: &AlignConfig, f: &FineState) -> Option<(Vector3<f64>, Vector3<f64>)> {
    if !cfg.apply_biases {
        return None;
    }
    let mut g = f.gyro_bias;
    if !cfg.apply_z_gyro_bias {
        g.z = 0.0;
    }
    Some((g, f.accel_bias))
}

/// Gyro and accelerometer bias (rad/s, m/s²) removed from one sample's increments over its
/// interval `dt_s`, at most `max_dt_s`: a sample after a dropout covers its own interval, not
/// the gap. The one rule of the single and the joint replay.
#[inline]
pub(super) fn unbias(
    dth: [f64; 3],
    dv: [f64; 3],
    bias: &(Vector3<f64>, Vector3<f64>),
    dt_s: f64,
    max_dt_s: f64,
) -> ([f64; 3], [f64; 3]) {
    let dt = dt_s.min(max_dt_s);
    let (eg, ea) = bias;
    ([0, 1, 2].map(|k| dth[k] - eg[k] * dt), [0, 1, 2].map(|k| dv[k] - ea[k] * dt))
}

/// The checks of an align source that need no data: the settings and, moored, the site.
pub(super) fn check(cfg: &ReplayConfig) -> Result<(), ReplayError> {
    cfg.align.validate()?;
    if cfg.align.base == AlignBase::Sailing {
        return Ok(());
    }
    let i = &cfg.initial;
    // The inertial-frame method needs the Earth's turning to move gravity: not at a pole.
    if i.lat_deg.is_nan() || i.lat_deg.abs() > 85.0 || !i.lon_deg.is_finite() || !i.height_m.is_finite() {
        return Err(ReplayError::Config(format!(
            "replay.initial: lat_deg = {} (|lat| ≤ 85° to align), lon_deg = {}, height_m = {}",
            i.lat_deg, i.lon_deg, i.height_m
        )));
    }
    Ok(())
}

/// A reference fix: time, position (rad, m) and its 1σ (m).
#[derive(Debug, Clone, Copy)]
struct Fix {
    t_ns: i64,
    lat: f64,
    lon: f64,
    h: f64,
    sigma: [f64; 2],
}

/// The reference fixes in time order, streamed from the reference table (memory: one batch).
struct FixStream {
    path: String,
    rd: ParquetRecordBatchReader,
    batch: Option<RecordBatch>,
    row: usize,
    sigma: Option<[f64; 2]>,
    /// The fix `peek` returned, until `take`.
    peeked: Option<Fix>,
    last_t: Option<i64>,
}

impl FixStream {
    fn open(dataset: &Path, sigma: Option<[f64; 2]>) -> Result<Self, ReplayError> {
        let path = Dataset::at(dataset).table(crate::log::Stream::Reference);
        let p = path.display().to_string();
        let bad = |what: String| ReplayError::Input { path: p.clone(), what };
        let f = std::fs::File::open(&path)
            .map_err(|e| bad(format!("{e} (replay.align.base = \"sailing\" aligns on the reference fixes)")))?;
        let rd = ParquetRecordBatchReaderBuilder::try_new(f)
            .and_then(|b| b.with_batch_size(4096).build())
            .map_err(|e| bad(e.to_string()))?;
        Ok(Self { path: p, rd, batch: None, row: 0, sigma, peeked: None, last_t: None })
    }

    /// The next fix with finite position, without taking it.
    fn peek(&mut self) -> Result<Option<Fix>, ReplayError> {
        if self.peeked.is_none() {
            self.peeked = self.read_next()?;
        }
        Ok(self.peeked)
    }

    /// Takes the fix `peek` returned.
    fn take(&mut self) {
        if let Some(f) = self.peeked.take() {
            self.last_t = Some(f.t_ns);
        }
    }

    /// Reads the next fix with finite position.
    fn read_next(&mut self) -> Result<Option<Fix>, ReplayError> {
        loop {
            if let Some(b) = &self.batch {
                if self.row < b.num_rows() {
                    let path = PathBuf::from(&self.path);
                    let col = |n: &str| pass::column::<Float64Array>(b, &path, n, "float64");
                    let t = pass::column::<Int64Array>(b, &path, "t_ns", "int64")?;
                    let (lat, lon, h) = (col("lat_deg")?, col("lon_deg")?, col("height_m")?);
                    let (sh, sv) = (col("horizontal_std_m")?, col("vertical_std_m")?);
                    let i = self.row;
                    let (la, lo, hh) = (lat.value(i), lon.value(i), h.value(i));
                    if !(la.is_finite() && lo.is_finite() && hh.is_finite()) {
                        self.row += 1;
                        continue;
                    }
                    let t_ns = t.value(i);
                    let std =
                        |a: &Float64Array| (!a.is_null(i)).then(|| a.value(i)).filter(|s| *s > 0.0 && s.is_finite());
                    let sigma = match (self.sigma, std(&sh), std(&sv)) {
                        (Some(s), _, _) => s,
                        (None, Some(h), Some(v)) => [h, v],
                        _ => {
                            return Err(ReplayError::Input {
                                path: self.path.clone(),
                                what: format!(
                                    "the fix at t_ns {t_ns} has no horizontal_std_m / vertical_std_m: set replay.align.fix_sigma_m"
                                ),
                            })
                        }
                    };
                    if self.last_t.is_some_and(|l| t_ns <= l) {
                        return Err(ReplayError::Input {
                            path: self.path.clone(),
                            what: format!("fix times do not increase at t_ns {t_ns}"),
                        });
                    }
                    self.row += 1;
                    return Ok(Some(Fix { t_ns, lat: la.to_radians(), lon: lo.to_radians(), h: hh, sigma }));
                }
            }
            match self.rd.next() {
                Some(b) => {
                    self.batch =
                        Some(b.map_err(|e| ReplayError::Input { path: self.path.clone(), what: e.to_string() })?);
                    self.row = 0;
                }
                None => return Ok(None),
            }
        }
    }
}

/// What a finished window gave.
pub(super) struct AlignOutcome {
    pub result: AlignResult,
    pub start_ns: i64,
    pub end_ns: i64,
    /// Roll, pitch, heading of the ship body at the window's end (the IMU's without a turntable), rad.
    pub euler: (f64, f64, f64),
    /// Once a second over the window: the sample time and the filter's state (None: coarse).
    pub history: Vec<(i64, Option<FineState>)>,
    /// The gyro's rate (rad/s, IMU frame) at each history entry's sample.
    pub history_rate: Vec<Vector3<f64>>,
    /// The gyro's rate at the last sample, rad/s in p (for the back-step of the joint's
    /// cross-check and the lever arm's velocity).
    pub last_rate: Vector3<f64>,
    pub system: System,
}

/// One system's alignment window, fed the IMU stream sample by sample.
pub(super) struct WindowAlign {
    table: String,
    settings: AlignSettings,
    earth: EarthModel,
    base: AlignBase,
    /// The moored site.
    site: FineStart,
    /// The window's first sample (its increments lie before the window); configured or the
    /// first sample (moored), the first sample at or after the first fix (under way).
    t_from: Option<i64>,
    max_dt_ns: i64,
    /// End at the first sample at or after this time instead of after `window_s` (the joint's
    /// second system, ending with the first).
    pub end_at: Option<i64>,
    /// The window's first sample and its alignment, once it has started.
    aligner: Option<(i64, Alignment)>,
    history: Vec<(i64, Option<FineState>)>,
    history_rate: Vec<Vector3<f64>>,
    fixes: Option<FixStream>,
    lever_b: Vector3<f64>,
    last_rate: Vector3<f64>,
    system: System,
}

impl WindowAlign {
    pub fn new(dataset: &Path, cfg: &ReplayConfig, meta: &IngestManifest, system: System) -> Result<Self, ReplayError> {
        let mech = cfg.mech();
        let i = &cfg.initial;
        let (lat, h) = (i.lat_deg.to_radians(), i.height_m);
        let g = mech.earth.at(lat, h, &[0.0; 3]).g;
        let fixes = match cfg.align.base {
            AlignBase::Moored => None,
            AlignBase::Sailing => Some(FixStream::open(dataset, cfg.align.fix_sigma_m)?),
        };
        Ok(Self {
            table: Dataset::at(dataset).imu(system).display().to_string(),
            settings: cfg.align.settings(g),
            earth: mech.earth,
            base: cfg.align.base,
            site: FineStart { lat, lon: i.lon_deg.to_radians(), h, v_n: Vector3::zeros() },
            t_from: i.t_ns,
            max_dt_ns: mech.max_dt_ns,
            end_at: None,
            aligner: None,
            history: Vec::new(),
            history_rate: Vec::new(),
            fixes,
            lever_b: Vector3::from(lever_arm(meta, system)),
            last_rate: Vector3::zeros(),
            system,
        })
    }

    /// Seconds of the window fed so far.
    pub fn elapsed_s(&self) -> f64 {
        self.aligner.as_ref().map_or(0.0, |(_, a)| a.elapsed_s())
    }

    /// Starts the window at sample `t` unless `t` comes before it.
    fn start_at(&mut self, t: i64) -> Result<(), ReplayError> {
        let from = *self.t_from.get_or_insert(t);
        if t < from {
            return Ok(());
        }
        let mut at = self.site;
        if let Some(fs) = self.fixes.as_mut() {
            // Under way the window starts at the first fix at or after `from`.
            let first = loop {
                match fs.peek()? {
                    Some(f) if f.t_ns < from => fs.take(),
                    Some(f) => break f,
                    None => {
                        return Err(ReplayError::Input {
                            path: fs.path.clone(),
                            what: format!("no reference fix at or after t_ns {from} to align on"),
                        })
                    }
                }
            };
            if t < first.t_ns {
                return Ok(());
            }
            if first.lat.to_degrees().abs() > 85.0 {
                return Err(ReplayError::Input {
                    path: fs.path.clone(),
                    what: format!(
                        "the fix at t_ns {} is at latitude {:.2}° (|lat| ≤ 85° to align)",
                        first.t_ns,
                        first.lat.to_degrees()
                    ),
                });
            }
            at = FineStart { lat: first.lat, lon: first.lon, h: first.h, v_n: Vector3::zeros() };
        }
        self.aligner = Some((t, Alignment::new(self.settings, &self.earth, &at)));
        Ok(())
    }

    /// One IMU sample (compensated increments over `dt` s ending at `t`); the outcome once the
    /// window is complete. A gap or an unusable sample inside the window is an error naming it.
    pub fn push(
        &mut self,
        t: i64,
        flag: u32,
        dth: &[f64; 3],
        dv: &[f64; 3],
        dt: f64,
        track: &mut Option<&mut TurntableTrack>,
    ) -> Result<Option<AlignOutcome>, ReplayError> {
        let Some(start) = self.aligner.as_ref().map(|w| w.0) else {
            self.start_at(t)?;
            return Ok(None);
        };
        let input = |what: String| ReplayError::Input { path: self.table.clone(), what };
        // An unusable sample (non-finite, flagged by ingest) would poison the filter.
        let finite = dth.iter().chain(dv).all(|x| x.is_finite());
        if flag & flags::UNUSABLE != 0 || !finite {
            return Err(input(format!("an unusable sample at t_ns {t} inside the alignment window that began at {start}: start the window after it (replay.initial.t_ns)")));
        }
        // A sample covering a gap would feed the filter seconds of gravity with milliseconds of
        // increments.
        if dt * 1e9 > self.max_dt_ns as f64 {
            return Err(input(format!(
                "a {dt:.3} s gap before t_ns {t}, inside the alignment window that began at {start}: start the window after it (replay.initial.t_ns)"
            )));
        }
        let Some((_, a)) = self.aligner.as_mut() else { return Ok(None) };
        let (th, dvv) = (Vector3::from(*dth), Vector3::from(*dv));
        let mut done = a.push(&th, &dvv, dt).map_err(|what| ReplayError::Input { path: self.table.clone(), what })?;
        if dt > 0.0 {
            self.last_rate = th / dt;
        }
        if let Some(fs) = self.fixes.as_mut() {
            while let Some(f) = fs.peek()? {
                if f.t_ns > t {
                    break;
                }
                fs.take();
                a.fix(&imu_fix(&f, t, a.snapshot().as_ref(), &self.lever_b, track, &self.earth)?);
            }
        }
        if let Some(end) = self.end_at {
            done = (t >= end).then(|| a.result()).flatten();
        }
        if self.history.last().is_none_or(|l| t - l.0 >= 1_000_000_000) {
            self.history.push((t, a.snapshot()));
            self.history_rate.push(self.last_rate);
        }
        let Some(result) = done else { return Ok(None) };
        let nav_from_imu = result.fine.nav_from_imu;
        let q_ship = match track.as_deref_mut() {
            Some(tr) => nav_from_imu * tr.imu_from_body(t)?,
            None => nav_from_imu,
        };
        let (r, p, y) = euler_of_q(&q_ship);
        Ok(Some(AlignOutcome {
            result,
            start_ns: start,
            end_ns: t,
            euler: (r, p, y),
            history: std::mem::take(&mut self.history),
            history_rate: std::mem::take(&mut self.history_rate),
            last_rate: self.last_rate,
            system: self.system,
        }))
    }

    /// The error for a log that ended inside the window.
    pub fn unfinished(&self) -> ReplayError {
        match (&self.aligner, &self.fixes) {
            (None, Some(fs)) => ReplayError::Input {
                path: fs.path.clone(),
                what: "the IMU table ends before the first reference fix of the alignment window".into(),
            },
            _ => ReplayError::Input {
                path: self.table.clone(),
                what: format!(
                    "the log ends {:.0} s into the {} s alignment window (replay.align.window_s)",
                    self.elapsed_s(),
                    self.settings.window_s
                ),
            },
        }
    }

    /// Whether the window aligns on fixes (the navigation then starts from the filter's position
    /// and velocity; moored from the site at rest).
    pub fn under_way(&self) -> bool {
        self.base == AlignBase::Sailing
    }
}

/// A fix of the ship reference point taken to the IMU at sample time `t`: the lever arm through
/// the filter's attitude and the encoder (not known in the coarse phase, where the fixes only
/// give the start velocity), and the motion since the fix through the filter's velocity.
fn imu_fix(
    f: &Fix,
    t: i64,
    s: Option<&FineState>,
    lever_b: &Vector3<f64>,
    track: &mut Option<&mut TurntableTrack>,
    earth: &EarthModel,
) -> Result<PositionFix, ReplayError> {
    let mut d = Vector3::zeros();
    if let Some(s) = s {
        let q_nb = match track.as_deref_mut() {
            Some(tr) => s.nav_from_imu * tr.imu_from_body(t)?,
            None => s.nav_from_imu,
        };
        d = q_nb * lever_b + s.v_n * ((t - f.t_ns) as f64 * 1e-9);
    }
    let e = earth.at(f.lat, f.h, &[0.0; 3]);
    Ok(PositionFix {
        lat: f.lat + d.y * e.inv_rm_h,
        lon: f.lon + d.x * e.inv_rn_h * e.inv_cos_lat,
        h: f.h + d.z,
        sigma_h_m: f.sigma[0],
        sigma_v_m: f.sigma[1],
    })
}

/// One system's window for the joint mode, with what its encoder said near the end.
struct SystemWindow {
    o: AlignOutcome,
    /// (t, encoder angle) at the samples of the window's last [`TURN_SPAN_NS`] and the mounting.
    angles: std::collections::VecDeque<(i64, f64)>,
    mount: UnitQuaternion<f64>,
}

/// The span over which a table counts as turning or still at the window's end.
const TURN_SPAN_NS: i64 = 2_000_000_000;

impl SystemWindow {
    /// Encoder angle at `t` within the kept span, linearly interpolated.
    fn angle_at(&self, t: i64) -> Option<f64> {
        let k = self.angles.iter().position(|&(ti, _)| ti >= t)?;
        let (t1, a1) = self.angles[k];
        if t1 == t || k == 0 {
            return (t1 == t).then_some(a1);
        }
        let (t0, a0) = self.angles[k - 1];
        Some(a0 + (a1 - a0) * (t - t0) as f64 / (t1 - t0) as f64)
    }

    /// The ship's attitude at `t` (≤ the window's end, within one sample interval): the filter's
    /// `nav_from_imu` stepped back on its last gyro rate, through the encoder and the mounting.
    /// With `level`, the level error that turns with the table taken out first.
    fn ship_at(&self, t: i64, path: &Path, level: Option<&LevelFit>) -> Result<UnitQuaternion<f64>, ReplayError> {
        let back = (self.o.end_ns - t) as f64 * 1e-9;
        let mut q_np = self.o.result.fine.nav_from_imu * rv2q(&(-self.o.last_rate * back));
        if let Some(f) = level {
            q_np = f.without_modulation(self.o.system.index(), &q_np);
        }
        let th = self.angle_at(t).ok_or_else(|| ReplayError::Input {
            path: path.display().to_string(),
            what: format!("no encoder angle at t_ns {t}, the alignment window's end"),
        })?;
        Ok(q_np * (self.mount * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), th)).inverse())
    }

    /// How far the table turned over the kept span before the window's end, rad.
    fn turn(&self) -> f64 {
        match (self.angles.front(), self.angles.back()) {
            (Some(a), Some(b)) => (b.1 - a.1).abs(),
            _ => 0.0,
        }
    }
}

/// Aligns one system on its own window (a pass of its own over the window's part of the IMU
/// and turntable tables; the pass stops there): the joint mode's per-system alignment.
/// `end_at`: end at the first sample at or after it instead of after `window_s`.
fn align_system(
    dataset: &Path,
    cfg: &ReplayConfig,
    meta: &IngestManifest,
    system: System,
    end_at: Option<i64>,
    t_from: Option<i64>,
) -> Result<SystemWindow, ReplayError> {
    let k = system.index();
    let mut p = Pass::new(dataset, false);
    let mut inputs = p.subscribe([k == 0, k == 1], [k == 0, k == 1]);
    p.start()?;
    let imu = Dataset::at(dataset).imu(system);
    let tt = Dataset::at(dataset).turntable(system);
    let rx = inputs.imu[k].take().ok_or_else(|| ReplayError::Internal("alignment pass: IMU not subscribed".into()))?;
    let erx = inputs.encoder[k]
        .take()
        .ok_or_else(|| ReplayError::Internal("alignment pass: turntable not subscribed".into()))?;
    let mount = base_mount(meta, system);
    let mut track = TurntableTrack::new(&tt, erx, mount);
    let mut w = WindowAlign::new(dataset, cfg, meta, system)?;
    w.end_at = end_at;
    if t_from.is_some() {
        w.t_from = t_from;
    }
    let table = imu.display().to_string();
    let mut prev: Option<i64> = None;
    let mut angles = std::collections::VecDeque::new();
    while let Some(b) = next_batch(&rx, &table)? {
        let (tv, fl) = (b.t_ns.values(), b.flags.values());
        let (g, a) = (&b.dtheta, &b.dv);
        for i in 0..tv.len() {
            let t = tv[i];
            if fl[i] & flags::DUPLICATE != 0 {
                continue;
            }
            let dt = prev.map_or(0.0, |p| (t - p) as f64 * 1e-9);
            prev = Some(t);
            let dth = [g[0].value(i), g[1].value(i), g[2].value(i)];
            let dv = [a[0].value(i), a[1].value(i), a[2].value(i)];
            let done = w.push(t, fl[i], &dth, &dv, dt, &mut Some(&mut track))?;
            // An encoder gap inside the window costs its angles there, not the alignment (the
            // end's are checked where they are used).
            if let (true, Ok(th)) = (w.elapsed_s() > 0.0, track.angle_at(t)) {
                angles.push_back((t, th));
                while angles.front().is_some_and(|&(t0, _)| t - t0 > TURN_SPAN_NS) {
                    angles.pop_front();
                }
            }
            if let Some(o) = done {
                return Ok(SystemWindow { o, angles, mount });
            }
        }
        if let Some(&last) = tv.last() {
            track.advance_to(last)?;
        }
    }
    Err(w.unfinished())
}

/// The joint mode's alignment: each system aligned on its own data over the same window, the
/// joint navigation started from the one whose turntable is stationary at the window's end.
pub(super) struct JointAligned {
    pub a: AlignOutcome,
    pub b: AlignOutcome,
    /// The system whose table was still at the window's end.
    pub stationary: System,
    /// How the navigation's initial attitude was taken from the two ([`JointStart`]).
    pub start: JointStart,
    /// The initial state it gives (explicit, at A's window end; position and velocity of the
    /// ship reference point).
    pub init: InitialState,
    /// B's ship attitude against A's at A's window end (B's at the same instant of its clock):
    /// B ← A as a rotation vector in the body frame, arcsec, and the heading difference A − B
    /// (arcsec, clockwise from north).
    pub b_from_a_arcsec: [f64; 3],
    pub heading_a_minus_b_arcsec: f64,
    pub heading_difference_sigma_arcsec: f64,
    /// How far each system's table turned in the 2 s before the window's end, arcsec.
    pub table_turn_arcsec: [f64; 2],
    /// Each system's ship attitude at the start through the logged mountings (`nav_from_body`).
    ship: [UnitQuaternion<f64>; 2],
    /// B's mounting as the splice applies it against the logged one (identity, or the estimate).
    b_correction: UnitQuaternion<f64>,
    /// Each system's level error fixed in the IMU frame, taken out of `ship` (none: not
    /// separable — a table at one position, or the two turning in step).
    pub level: Option<LevelFit>,
    /// Added to each system's accelerometer bias estimate for the joint ([`accel_bias_shift`]).
    accel_shift: [Vector3<f64>; 2],
}

/// How the joint navigation takes its initial attitude from the two systems' alignments.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum JointStart {
    /// Halfway between both systems' ship attitudes (through the mountings the splice applies).
    /// The splice navigates on A's and on B's sensors by turns, each about half the time, so its
    /// level is the mean of the two accelerometer triads' and its gyrocompass heading the mean of
    /// the two residual east-gyro biases' (domain.md §4, §7): a start from one system alone
    /// leaves half their difference as a Schuler excitation (a 20″ level difference: ~0.3 n mile).
    #[default]
    Mean,
    /// The system whose table is still at the window's end.
    Stationary,
}

/// A's and B's filter attitudes at one instant over the second half of the window (the filters
/// settled): each of A's once-a-second states with B's nearest to it on B's clock (`on_b`),
/// within [`PAIR_WITHIN_NS`], stepped to that instant on B's gyro rate there (B samples off A's
/// grid by its phase and clock: under 5° sway the ship rolls 3°/s, 10″ per millisecond).
fn paired_attitudes(
    a: &AlignOutcome,
    b: &AlignOutcome,
    on_b: &dyn Fn(i64) -> i64,
) -> Vec<(UnitQuaternion<f64>, UnitQuaternion<f64>)> {
    let half = a.start_ns + (a.end_ns - a.start_ns) / 2;
    let bs: Vec<(i64, UnitQuaternion<f64>, Vector3<f64>)> = b
        .history
        .iter()
        .zip(&b.history_rate)
        .filter_map(|((t, s), w)| s.as_ref().map(|s| (*t, s.nav_from_imu, *w)))
        .collect();
    let mut j = 0;
    let mut out = Vec::new();
    for (t, s) in a.history.iter().filter(|(t, _)| *t >= half) {
        let (Some(s), tb) = (s, on_b(*t)) else { continue };
        while j + 1 < bs.len() && (bs[j + 1].0 - tb).abs() <= (bs[j].0 - tb).abs() {
            j += 1;
        }
        match bs.get(j) {
            Some((t1, q, w)) if (t1 - tb).abs() <= PAIR_WITHIN_NS => {
                out.push((s.nav_from_imu, q * rv2q(&(w * ((tb - t1) as f64 * 1e-9)))))
            }
            _ => {}
        }
    }
    out
}

/// The largest time between A's attitude and B's paired with it (B's history entries fall on
/// its own samples, up to a sample interval plus its phase away).
const PAIR_WITHIN_NS: i64 = 50_000_000;

/// Per system, what the accelerometer bias estimate holds of the level error ε (m/s², IMU
/// frame): the filter balanced its tilted attitude q with b̂ = f − q⁻¹·g_up, so the bias that
/// agrees with the attitude without ε, q′, is b̂ + q⁻¹·g_up − q′⁻¹·g_up (constant in the IMU
/// frame: ε·g, 68 µg for ε = 14″). With it the still IMUs' increments agree with the joint's
/// start at every table position, not only on the average over them; and the mounting estimate,
/// made on those increments, does not take R(θ_A)·ε_A − R(θ_B)·ε_B at the few positions its
/// both-still intervals may see for B's mounting (18″ off in a 100 s test, with a σ of 0.3″).
fn accel_bias_shift(o: &AlignOutcome, level: Option<&LevelFit>, earth: &EarthModel) -> Vector3<f64> {
    let Some(fit) = level else { return Vector3::zeros() };
    let f = &o.result.fine;
    let g_up = Vector3::new(0.0, 0.0, earth.at(f.lat, f.h, &[0.0; 3]).g);
    let q1 = fit.without_modulation(o.system.index(), &f.nav_from_imu);
    f.nav_from_imu.inverse() * g_up - q1.inverse() * g_up
}

/// Aligns both systems for the joint mode (a pass over each one's window; B's ends with A's)
/// and the initial state the joint navigation starts from (through the logged mountings; see
/// [`JointAligned::apply_b_mounting`] when the splice applies an estimate).
/// `clock_at(t0)`: B's clock against A's as the joint replay starting at `t0` uses it. B's
/// window starts and ends at A's start and end on B's clock (under 5°/10 s sway the ship rolls
/// 3°/s: 5″ per half millisecond).
pub(super) fn align_joint(
    dataset: &Path,
    cfg: &ReplayConfig,
    clock_at: &dyn Fn(i64) -> crate::fusion::ClockModel,
) -> Result<JointAligned, ReplayError> {
    let meta = dataset_manifest(dataset)?;
    let a = align_system(dataset, cfg, &meta, System::A, None, None)?;
    let t = a.o.end_ns;
    let clock = clock_at(t);
    // A's time on B's clock.
    let on_b = |t: i64| clock.from_common(t);
    let t_b = on_b(t);
    let b = align_system(dataset, cfg, &meta, System::B, Some(t_b), Some(on_b(a.o.start_ns)))?;
    let d = Dataset::at(dataset);
    let level = level_modulation(&paired_attitudes(&a.o, &b.o, &on_b));
    let (qa, qb) = (
        a.ship_at(t, &d.turntable(System::A), level.as_ref())?,
        b.ship_at(t_b, &d.turntable(System::B), level.as_ref())?,
    );
    let turn = [a.turn() / AS, b.turn() / AS];
    let rot = q2rv(&(qa.inverse() * qb)) / AS;
    let (ha, hb) = (euler_of_q(&qa).2, euler_of_q(&qb).2);
    let dh = wrap_pi(ha - hb);
    let sig = a.o.result.fine.sigma[2].hypot(b.o.result.fine.sigma[2]) / AS;
    let accel_shift = [&a.o, &b.o].map(|o| accel_bias_shift(o, level.as_ref(), &cfg.mech().earth));
    let mut j = JointAligned {
        a: a.o,
        b: b.o,
        stationary: if turn[0] <= turn[1] { System::A } else { System::B },
        start: cfg.align.joint_start,
        init: cfg.initial.clone(),
        b_from_a_arcsec: [rot.x, rot.y, rot.z],
        heading_a_minus_b_arcsec: dh / AS,
        heading_difference_sigma_arcsec: sig,
        table_turn_arcsec: turn,
        ship: [qa, qb],
        b_correction: UnitQuaternion::identity(),
        accel_shift,
        level,
    };
    j.init = j.initial_state(cfg, &meta);
    Ok(j)
}

impl JointAligned {
    /// Each system's biases to remove from its increments after the window (`apply_biases`).
    /// The accelerometer's, with the level error turning with the table taken out, is the bias
    /// that makes the increments agree with the joint's start ([`accel_bias_shift`]).
    pub(super) fn biases(&self, cfg: &AlignConfig) -> [Option<(Vector3<f64>, Vector3<f64>)>; 2] {
        [(&self.a, self.accel_shift[0]), (&self.b, self.accel_shift[1])]
            .map(|(o, d)| applied_biases(cfg, &o.result.fine).map(|(g, a)| (g, a + d)))
    }

    /// Starts again with B's mounting as the splice applies it: `correction` × the logged one
    /// (the mounting estimate's exp([φ×]) in the body frame).
    pub(super) fn apply_b_mounting(
        &mut self,
        correction: UnitQuaternion<f64>,
        cfg: &ReplayConfig,
        meta: &IngestManifest,
    ) {
        self.b_correction = correction;
        self.init = self.initial_state(cfg, meta);
    }

    /// Each system's ship attitude through the mounting the splice applies to it: with B's
    /// base `c × m`, B's `nav_from_body` is the logged one's × c⁻¹.
    fn ship_applied(&self, k: System) -> UnitQuaternion<f64> {
        match k {
            System::A => self.ship[0],
            System::B => self.ship[1] * self.b_correction.inverse(),
        }
    }

    fn outcome(&self, k: System) -> &AlignOutcome {
        if k == System::A {
            &self.a
        } else {
            &self.b
        }
    }

    /// The ship reference point's position and velocity from system `k`'s alignment: moored the
    /// site at rest; under way the IMU's less the lever arm, and its velocity less ω × l.
    fn reference_point(&self, k: System, cfg: &ReplayConfig, meta: &IngestManifest) -> ([f64; 3], Vector3<f64>) {
        if cfg.align.base != AlignBase::Sailing {
            let i = &cfg.initial;
            return ([i.lat_deg.to_radians(), i.lon_deg.to_radians(), i.height_m], Vector3::zeros());
        }
        let (o, q_nb) = (self.outcome(k), self.ship_applied(k));
        let f = &o.result.fine;
        let l = Vector3::from(lever_arm(meta, k));
        let e = cfg.mech().earth.at(f.lat, f.h, &[0.0; 3]);
        let dn = q_nb * l;
        // The ship's rate in the body frame, from the system whose table is still (the other's
        // gyros also hold its table's turn).
        let (os, qs) = (self.outcome(self.stationary), self.ship_applied(self.stationary));
        let w_b = qs.inverse() * (os.result.fine.nav_from_imu * os.last_rate);
        let v = f.v_n - q_nb * w_b.cross(&l);
        ([f.lat - dn.y * e.inv_rm_h, f.lon - dn.x * e.inv_rn_h * e.inv_cos_lat, f.h - dn.z], v)
    }

    /// The joint navigation's initial state by the `start` rule.
    fn initial_state(&self, cfg: &ReplayConfig, meta: &IngestManifest) -> InitialState {
        let (q_nb, p, v) = match self.start {
            JointStart::Stationary => {
                let (p, v) = self.reference_point(self.stationary, cfg, meta);
                (self.ship_applied(self.stationary), p, v)
            }
            JointStart::Mean => {
                let (qa, qb) = (self.ship_applied(System::A), self.ship_applied(System::B));
                let half = rv2q(&(q2rv(&(qa.inverse() * qb)) * 0.5));
                let ((pa, va), (pb, vb)) =
                    (self.reference_point(System::A, cfg, meta), self.reference_point(System::B, cfg, meta));
                // B's longitude taken next to A's before the mean (a window across the antimeridian).
                let pb = [pb[0], pa[1] + wrap_pi(pb[1] - pa[1]), pb[2]];
                let mut p = [0, 1, 2].map(|i| 0.5 * (pa[i] + pb[i]));
                p[1] = wrap_pi(p[1]);
                (qa * half, p, 0.5 * (va + vb))
            }
        };
        let (r, pitch, y) = euler_of_q(&q_nb);
        InitialState {
            source: InitialSource::Explicit,
            t_ns: Some(self.a.end_ns),
            lat_deg: p[0].to_degrees(),
            lon_deg: p[1].to_degrees(),
            height_m: p[2],
            v_enu_mps: [v.x, v.y, v.z],
            roll_deg: r.to_degrees(),
            pitch_deg: pitch.to_degrees(),
            heading_deg: y.to_degrees(),
            align_window_s: cfg.initial.align_window_s,
        }
    }
}

/// One system's alignment as `nav_<mode>.align.json` gives it.
fn outcome_json(a: &AlignOutcome, cfg: &ReplayConfig, g: f64) -> serde_json::Value {
    let r = &a.result;
    let f = &r.fine;
    let per = |v: &Vector3<f64>, k: f64| [v.x / k, v.y / k, v.z / k];
    let sig = |i: usize, k: f64| [f.sigma[i] / k, f.sigma[i + 1] / k, f.sigma[i + 2] / k];
    let (cr, cp, ch) = euler_of_q(&r.coarse_nav_from_imu);
    let (sr, sp, sh) = euler_of_q(&r.coarse_nav_from_imu_at_start);
    let conv: serde_json::Map<String, serde_json::Value> =
        crate::nav::align::STATE_NAMES.iter().zip(r.convergence_s).map(|(n, t)| (n.to_string(), t.into())).collect();
    serde_json::json!({
        "system": a.system.letter(),
        "window": {"start_ns": a.start_ns, "end_ns": a.end_ns, "coarse_s": cfg.align.coarse_s},
        "attitude_at_end": {
            "of": if cfg.turntable == TurntableUse::Auto { "the ship body where the dataset has the turntable, else the IMU" } else { "the IMU" },
            "roll_deg": a.euler.0.to_degrees(), "pitch_deg": a.euler.1.to_degrees(),
            "heading_deg": a.euler.2.to_degrees().rem_euclid(360.0),
            "sigma_arcsec": {"tilt_east": f.sigma[0] / AS, "tilt_north": f.sigma[1] / AS, "heading": f.sigma[2] / AS},
        },
        "imu_position_at_end": {"lat_deg": f.lat.to_degrees(), "lon_deg": f.lon.to_degrees(), "height_m": f.h, "sigma_m": sig(6, 1.0)},
        "imu_velocity_at_end_enu_mps": per(&f.v_n, 1.0),
        "velocity_sigma_mps": sig(3, 1.0),
        "coarse_imu_attitude_deg": {"roll": cr.to_degrees(), "pitch": cp.to_degrees(), "heading": ch.to_degrees().rem_euclid(360.0)},
        "coarse_imu_attitude_at_start_deg": {"t_ns": a.start_ns, "roll": sr.to_degrees(), "pitch": sp.to_degrees(), "heading": sh.to_degrees().rem_euclid(360.0)},
        "gyro_bias_deg_per_h": per(&f.gyro_bias, DEG_PER_H),
        "gyro_bias_sigma_deg_per_h": sig(9, DEG_PER_H),
        "accel_bias_ug": per(&f.accel_bias, 1e-6 * g),
        "accel_bias_sigma_ug": sig(12, 1e-6 * g),
        "bias_frame": "the IMU (turntable) frame, in which they are constants",
        "gyrocompass_limit_arcsec": r.gyrocompass_limit_rad() / AS,
        "gyrocompass_limit": "|estimated horizontal gyro bias| / (Earth rate · cos latitude): the heading error a base that does not rotate would leave",
        "converged": r.converged(),
        "converged_means": "the state's σ at least halved from its prior over the window",
        "convergence_s": conv,
        "convergence_means": format!("seconds from the window's start after which the state's σ stayed within {}× its final value (null: not before the end)", crate::nav::align::CONVERGED_WITHIN),
    })
}

/// The alignment's common provenance fields.
fn align_provenance(cfg: &ReplayConfig, meta: &IngestManifest) -> Provenance {
    let base = match cfg.align.base {
        AlignBase::Moored => "moored: zero-velocity updates at a known position",
        AlignBase::Sailing => "sailing: position updates from the reference fixes (in-motion alignment)",
    };
    Provenance::new("replay").with("table", "align").extend(serde_json::json!({
        "dataset_inputs": dataset_inputs(meta),
        "config": cfg.align,
        "base": base,
        "site": {"lat_deg": cfg.initial.lat_deg, "lon_deg": cfg.initial.lon_deg, "height_m": cfg.initial.height_m},
        "biases_applied": cfg.align.apply_biases,
        "z_gyro_bias_applied": cfg.align.apply_biases && cfg.align.apply_z_gyro_bias,
    }))
}

fn gravity(cfg: &ReplayConfig) -> f64 {
    cfg.mech().earth.at(cfg.initial.lat_deg.to_radians(), cfg.initial.height_m, &[0.0; 3]).g
}

fn json_path(out: &Path) -> PathBuf {
    let stem = out.file_stem().and_then(|s| s.to_str()).unwrap_or("nav");
    out.with_file_name(format!("{stem}.align.json"))
}

fn write_json(p: &Path, v: &serde_json::Value) -> Result<(), ReplayError> {
    crate::dataset::atomic::write_atomic(p, serde_json::to_string_pretty(v).unwrap_or_default().as_bytes())
        .map_err(|e| ReplayError::Input { path: p.display().to_string(), what: e.to_string() })
}

/// `nav_<mode>.align.json` and `.align.parquet` of a single mode: what the alignment window
/// gave — the attitude at its end with the filter's σ, the biases with theirs, which states the
/// window made observable and when, and the gyrocompass limit that a base without rotation
/// would have left.
pub(super) fn write_single(
    out: &Path,
    a: &AlignOutcome,
    cfg: &ReplayConfig,
    meta: &IngestManifest,
) -> Result<(), ReplayError> {
    let g = gravity(cfg);
    let v = align_provenance(cfg, meta).extend(outcome_json(a, cfg, g));
    write_json(&json_path(out), &v.value())?;
    write_history(
        out,
        &[a],
        g,
        Provenance::new("replay")
            .extend(serde_json::json!({"time_scale": meta.time_scale.name(), "config": cfg.align})),
    )
}

/// The joint mode's `nav_joint.align.json` (both systems, which one started the navigation,
/// their cross-check and, with an estimate, B's mounting against it) and `.align.parquet`.
pub(super) fn write_joint(
    out: &Path,
    j: &JointAligned,
    mounting_estimate: Option<&super::AlignmentEstimate>,
    cfg: &ReplayConfig,
    meta: &IngestManifest,
) -> Result<(), ReplayError> {
    let g = gravity(cfg);
    let est = mounting_estimate.map(|e| {
        let d = j.b_from_a_arcsec;
        serde_json::json!({
            "mounting_estimate_arcsec": e.phi_arcsec,
            "mounting_estimate_sigma_arcsec": e.sigma_arcsec,
            "b_from_a_less_estimate_arcsec": [d[0] - e.phi_arcsec[0], d[1] - e.phi_arcsec[1], d[2] - e.phi_arcsec[2]],
        })
    });
    let starts_from = match j.start {
        JointStart::Mean => "mean",
        JointStart::Stationary => j.stationary.letter(),
    };
    let c = q2rv(&j.b_correction) / AS;
    let v = align_provenance(cfg, meta).extend(serde_json::json!({
        "systems": {"a": outcome_json(&j.a, cfg, g), "b": outcome_json(&j.b, cfg, g)},
        "navigation_starts_from": starts_from,
        "navigation_starts_from_means": "a or b: that system's ship attitude; mean: halfway between both (replay.align.joint_start), each through the mounting the splice applies",
        "stationary_at_start": j.stationary.letter(),
        "accel_bias_shift_ug": accel_shift_json(j, g, cfg.align.apply_biases),
        "level_turning_with_the_table": level_json(j.level.as_ref()),
        "b_mounting_applied_against_logged_arcsec": [c.x, c.y, c.z],
        "initial_state": j.init,
        "table_turn_in_last_2_s_arcsec": {"a": j.table_turn_arcsec[0], "b": j.table_turn_arcsec[1]},
        "cross_check": {
            "at_ns": j.a.end_ns,
            "heading_a_minus_b_arcsec": j.heading_a_minus_b_arcsec,
            "heading_difference_sigma_arcsec": j.heading_difference_sigma_arcsec,
            "b_from_a_body_rotation_arcsec": j.b_from_a_arcsec,
            "means": "the ship attitude each system's alignment gives (through its encoder and the logged mounting, the level error turning with the table taken out), B's against A's: alignment errors plus B's mounting error the log's calibration left",
            "with_the_mounting_estimate": est,
        },
    }));
    write_json(&json_path(out), &v.value())?;
    write_history(
        out,
        &[&j.a, &j.b],
        g,
        Provenance::new("replay")
            .extend(serde_json::json!({"time_scale": meta.time_scale.name(), "config": cfg.align})),
    )
}

/// [`JointAligned::accel_shift`] in µg for `nav_joint.align.json`.
fn accel_shift_json(j: &JointAligned, g: f64, applied: bool) -> serde_json::Value {
    let ug = |v: &Vector3<f64>| [v.x, v.y, v.z].map(|x| x / (g * 1e-6));
    serde_json::json!({
        "a": ug(&j.accel_shift[0]),
        "b": ug(&j.accel_shift[1]),
        "applied": applied,
        "means": "added to each system's estimated accelerometer bias for the joint, when the biases are applied (apply_biases): the part of it that balanced the level error turning with the table (level_turning_with_the_table)",
    })
}

/// A [`LevelFit`] in arcsec for `nav_joint.align.json`.
fn level_json(f: Option<&LevelFit>) -> serde_json::Value {
    let means = "each alignment's level error fixed in its IMU frame, eps (fitted over the window's second half on A's and B's attitudes at one instant, whose difference holds no sway: u_A - u_B = dc + R(yaw_A) eps_A - R(yaw_B) eps_B; nav::align::level_modulation), taken out of each system's ship attitude at the start: the splice navigates on still IMUs at the tables' positions in turn, where it averages out; null: not separable (a table at one position, or both turning in step) or known no better than 3 arcsec";
    f.map_or(serde_json::json!({"fit": null, "means": means}), |f| {
        serde_json::json!({
            "imu_fixed_eps_arcsec": {"a": f.imu_fixed[0].map(|x| x / AS), "b": f.imu_fixed[1].map(|x| x / AS)},
            "ship_tilt_a_minus_b_east_north_arcsec": f.tilt_difference_en.map(|x| x / AS),
            "imu_fixed_eps_sigma_arcsec": {"a": f.sigma_imu_fixed[0].map(|x| x / AS), "b": f.sigma_imu_fixed[1].map(|x| x / AS)},
            "rms_residual_arcsec": f.rms_residual / AS,
            "pairs": f.pairs,
            "means": means,
        })
    })
}

/// `nav_<mode>.align.parquet`: each window once a second (`schema::tables::ALIGN_TABLE`).
fn write_history(out: &Path, runs: &[&AlignOutcome], g: f64, prov: Provenance) -> Result<(), ReplayError> {
    use crate::dataset::columns::{batch, f64s_or_null, i64s, strs};
    use crate::schema::tables::ALIGN_TABLE;
    let stem = out.file_stem().and_then(|s| s.to_str()).unwrap_or("nav");
    let path = out.with_file_name(format!("{stem}.align.parquet"));
    let mut w = crate::dataset::TableWriter::create(&path, &ALIGN_TABLE, "align")?;
    for a in runs {
        let h = &a.history;
        let of = |f: &dyn Fn(&FineState) -> f64| f64s_or_null(h.iter().map(|(_, s)| s.as_ref().map_or(f64::NAN, f)));
        let euler = |k: usize| {
            of(&move |s| {
                let (r, p, y) = euler_of_q(&s.nav_from_imu);
                [r, p, y.rem_euclid(std::f64::consts::TAU)][k].to_degrees()
            })
        };
        let cols = vec![
            ("system", strs(h.iter().map(|_| a.system.letter()))),
            ("t_ns", i64s(h.iter().map(|x| x.0))),
            ("phase", strs(h.iter().map(|x| if x.1.is_some() { "fine" } else { "coarse" }))),
            ("roll_deg", euler(0)),
            ("pitch_deg", euler(1)),
            ("heading_deg", euler(2)),
            ("sigma_tilt_east_arcsec", of(&|s| s.sigma[0] / AS)),
            ("sigma_tilt_north_arcsec", of(&|s| s.sigma[1] / AS)),
            ("sigma_heading_arcsec", of(&|s| s.sigma[2] / AS)),
            ("gyro_bias_x_deg_per_h", of(&|s| s.gyro_bias.x / DEG_PER_H)),
            ("gyro_bias_y_deg_per_h", of(&|s| s.gyro_bias.y / DEG_PER_H)),
            ("gyro_bias_z_deg_per_h", of(&|s| s.gyro_bias.z / DEG_PER_H)),
            ("sigma_gyro_bias_x_deg_per_h", of(&|s| s.sigma[9] / DEG_PER_H)),
            ("sigma_gyro_bias_y_deg_per_h", of(&|s| s.sigma[10] / DEG_PER_H)),
            ("sigma_gyro_bias_z_deg_per_h", of(&|s| s.sigma[11] / DEG_PER_H)),
            ("accel_bias_x_ug", of(&|s| s.accel_bias.x / (1e-6 * g))),
            ("accel_bias_y_ug", of(&|s| s.accel_bias.y / (1e-6 * g))),
            ("accel_bias_z_ug", of(&|s| s.accel_bias.z / (1e-6 * g))),
            ("v_east_mps", of(&|s| s.v_n.x)),
            ("v_north_mps", of(&|s| s.v_n.y)),
            ("v_up_mps", of(&|s| s.v_n.z)),
            ("sigma_position_east_m", of(&|s| s.sigma[6])),
            ("sigma_position_north_m", of(&|s| s.sigma[7])),
        ];
        w.write(batch(&ALIGN_TABLE, cols).map_err(ReplayError::Internal)?)?;
    }
    w.finish(prov.table("align", &ALIGN_TABLE).text())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_z_gyro_bias_is_applied_only_when_asked() {
        let f = FineState {
            t_s: 0.0,
            nav_from_imu: UnitQuaternion::identity(),
            v_n: Vector3::zeros(),
            lat: 0.5,
            lon: 2.0,
            h: 0.0,
            gyro_bias: Vector3::new(1.0, 2.0, 3.0),
            accel_bias: Vector3::new(4.0, 5.0, 6.0),
            sigma: [0.0; crate::nav::align::STATES],
        };
        let c = AlignConfig::default();
        assert_eq!(applied_biases(&c, &f), Some((Vector3::new(1.0, 2.0, 0.0), f.accel_bias)));
        let z = AlignConfig { apply_z_gyro_bias: true, ..Default::default() };
        assert_eq!(applied_biases(&z, &f), Some((f.gyro_bias, f.accel_bias)));
        assert_eq!(applied_biases(&AlignConfig { apply_biases: false, ..z }, &f), None);
    }
}
