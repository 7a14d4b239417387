//! Scenarios (`rinspipe simulate SCENARIO.toml`) and the log generator: two IMUs with exact
//! increments from the truth, their error models, turntables, the two-system geometry (lever
//! arms, mounting of B, clock offset and drift, sample phase, dropouts, duplicates), 1 Hz
//! reference fixes and the truth channel, written as an MCAP log in exactly the schemas
//! `ingest` reads. The same scenario and seed give a byte-identical log.

use std::collections::BTreeMap;
use std::io::{Seek, Write};

use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use super::clock::{ClockPath, ClockSpec};
use super::errors::{ImuErrorModel, ImuErrors, Rng};
use super::motion::MotionSpec;
use super::schedule::{Schedule, ScheduleSpec};
use super::truth::{ImuTruth, PointTruth, TruthStart};
use crate::batches::{batch_channel, BatchReceiver, BatchSender};
use crate::log::mcap_write::{LogCompression, LogWriter, LogWriterOptions};
use crate::log::metadata::{LogMetadata, SystemMetadata};
use crate::log::{Stream, System};
use crate::nav::attitude::euler_of_q;
use crate::nav::earth::{EarthModel, GravityModel};
use crate::nav::mech::MechError;
use crate::schema::messages::{imu_status, nav_status, turntable_status, ImuIncrement, NavState, TurntableAngle};
use crate::time::TimeScale;

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("scenario: {0}")]
    Scenario(String),
    #[error("writing the log: {0}")]
    Mcap(#[from] mcap::McapError),
    #[error("mechanization: {0}")]
    Mech(#[from] crate::nav::mech::MechError),
    #[error("the log writer stopped")]
    WriterStopped,
    /// A thread that panicked: exit 1, not a scenario (usage) error.
    #[error("internal error: {0}")]
    Internal(String),
}

/// One system of the scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SystemSpec {
    pub turntable: ScheduleSpec,
    pub errors: ImuErrors,
    /// IMU position from the ship reference point, body frame (right, forward, up), m.
    pub lever_arm_m: [f64; 3],
    /// Small rotation of this system's base relative to the ship body, arcsec (about x, y, z).
    pub mounting_arcsec: [f64; 3],
    /// A further small rotation of the base (arcsec, about body x, y, z) that is *not* written
    /// to the log metadata: the unknown misalignment that `replay` estimates.
    pub unrecorded_mounting_arcsec: [f64; 3],
    /// Sensor clock minus true time at the start, ns, and its drift, ppm.
    pub clock_offset_ns: i64,
    pub clock_drift_ppm: f64,
    /// The clock's wander beyond offset and drift: random-walk FM, a temperature cycle, steps
    /// (`sim::clock`).
    #[serde(skip_serializing_if = "ClockSpec::is_off")]
    pub clock: ClockSpec,
    /// Sample epochs are offset from the true-time grid by this, ns (0 ≤ phase < interval).
    pub phase_ns: i64,
    /// IMU stamps from a host clock: each IMU message's `t_ns` is the sensor clock's reading
    /// plus a transport delay |N(0, σ)| (serial/USB framing, OS scheduling; domain.md §5.6),
    /// σ in ns; `seq` stays the sensor's exact counter. Its mean, σ·√(2/π), reaches a replay
    /// as IMU–encoder latency.
    #[serde(skip_serializing_if = "is_zero")]
    pub stamp_jitter_ns: f64,
    /// The IMU's output lags its encoder's by this, ns (the gyros' digital filters and
    /// sample-and-hold; 0.5–2 ms, domain.md §5.6): a sample stamped t integrates the motion up
    /// to true t − latency.
    #[serde(skip_serializing_if = "is_zero_i64")]
    pub imu_latency_ns: i64,
    /// Encoder quantum (rad; default 21 bits per turn) and white noise (arcsec).
    pub encoder_quantum_rad: f64,
    pub encoder_noise_arcsec: f64,
    /// Encoder zero offset, arcsec: reading = true angle + offset (indistinguishable from a
    /// mounting rotation about the table axis).
    #[serde(skip_serializing_if = "is_zero")]
    pub encoder_offset_arcsec: f64,
    /// Encoder cyclic (harmonic) errors `[n, amplitude arcsec, phase °]`: reading += A·sin(nθ + φ).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub encoder_cyclic: Vec<[f64; 3]>,
    /// Whether the turntable messages carry the status bits and the measured rate (a real
    /// controller may log the angle only).
    #[serde(skip_serializing_if = "is_true")]
    pub turntable_status_logged: bool,
    /// A further lever-arm offset (m, body frame) that is *not* written to the log metadata:
    /// the recorded lever arm is known only to calibration accuracy.
    #[serde(skip_serializing_if = "is_zero3")]
    pub unrecorded_lever_arm_m: [f64; 3],
    /// Per-seed Gaussian draws (1σ per axis) added to `unrecorded_mounting_arcsec` and
    /// `unrecorded_lever_arm_m`: the calibration error as a random quantity of the ensemble.
    #[serde(skip_serializing_if = "is_zero")]
    pub unrecorded_mounting_sigma_arcsec: f64,
    #[serde(skip_serializing_if = "is_zero")]
    pub unrecorded_lever_arm_sigma_m: f64,
    /// IMU samples in these windows `[start_s, length_s]` are not written (dropouts).
    pub dropouts: Vec<[f64; 2]>,
    /// Every n-th IMU message is written twice (0: never).
    pub duplicate_every: u64,
}

// Fields added after logs were first written are left out of the scenario TOML in the log
// metadata while they hold their defaults, so an older scenario still gives the same bytes.
pub(crate) fn is_zero(x: &f64) -> bool {
    *x == 0.0
}
fn is_zero_i64(x: &i64) -> bool {
    *x == 0
}
fn is_zero3(x: &[f64; 3]) -> bool {
    x.iter().all(|v| *v == 0.0)
}
fn is_true(x: &bool) -> bool {
    *x
}

impl Default for SystemSpec {
    fn default() -> Self {
        Self {
            turntable: ScheduleSpec::default(),
            errors: ImuErrors::default(),
            lever_arm_m: [0.0; 3],
            mounting_arcsec: [0.0; 3],
            unrecorded_mounting_arcsec: [0.0; 3],
            clock_offset_ns: 0,
            clock_drift_ppm: 0.0,
            clock: ClockSpec::default(),
            phase_ns: 0,
            stamp_jitter_ns: 0.0,
            imu_latency_ns: 0,
            encoder_quantum_rad: std::f64::consts::TAU / (1u64 << 21) as f64,
            encoder_noise_arcsec: 0.0,
            encoder_offset_arcsec: 0.0,
            encoder_cyclic: Vec::new(),
            turntable_status_logged: true,
            unrecorded_lever_arm_m: [0.0; 3],
            unrecorded_mounting_sigma_arcsec: 0.0,
            unrecorded_lever_arm_sigma_m: 0.0,
            dropouts: Vec::new(),
            duplicate_every: 0,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReferenceSpec {
    /// 1σ white noise of the reference fixes: horizontal and vertical position (m).
    pub horizontal_noise_m: f64,
    pub vertical_noise_m: f64,
}

impl Default for ReferenceSpec {
    fn default() -> Self {
        Self { horizontal_noise_m: 0.0, vertical_noise_m: 0.0 }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Scenario {
    pub name: String,
    pub duration_s: f64,
    pub seed: u64,
    pub imu_rate_hz: f64,
    pub turntable_rate_hz: f64,
    pub reference_rate_hz: f64,
    pub truth_rate_hz: f64,
    /// Start, ns since 1970 on the GPS time scale.
    pub t0_ns: i64,
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub height_m: f64,
    /// Gravity formula of the truth (a replay with the same formula sees exact increments).
    pub gravity: GravityModel,
    pub motion: MotionSpec,
    pub reference: ReferenceSpec,
    /// "zstd", "lz4" or "none".
    pub compression: String,
    /// Codec level: zstd −7 (fastest) … 19, lz4 0 … 12. The default, zstd −5, helps keep a
    /// 72 h log under 30 s on two cores (BENCHMARKS.md: per hour of log −5 writes 147 MB in
    /// 0.18 s of compression, −3 139 MB in 0.22 s, −1 124 MB in 0.32 s; noisy sensor floats
    /// hardly compress at any level).
    pub compression_level: i32,
    pub systems: BTreeMap<String, SystemSpec>,
}

impl Default for Scenario {
    fn default() -> Self {
        Self {
            name: "unnamed".into(),
            duration_s: 60.0,
            seed: 1,
            imu_rate_hz: 200.0,
            turntable_rate_hz: 50.0,
            reference_rate_hz: 1.0,
            truth_rate_hz: 1.0,
            // 2026-01-01T00:00:18 GPS = 2026-01-01T00:00:00 UTC.
            t0_ns: 1_767_225_618_000_000_000,
            lat_deg: 30.0,
            lon_deg: 114.0,
            height_m: 0.0,
            gravity: GravityModel::Wgs84,
            motion: MotionSpec::default(),
            reference: ReferenceSpec::default(),
            compression: "zstd".into(),
            compression_level: -5,
            systems: BTreeMap::new(),
        }
    }
}

impl Scenario {
    pub fn from_toml(text: &str) -> Result<Self, SimError> {
        let s: Scenario = toml::from_str(text).map_err(|e| SimError::Scenario(e.to_string()))?;
        s.validate()?;
        Ok(s)
    }

    pub fn validate(&self) -> Result<(), SimError> {
        let bad = |m: String| Err(SimError::Scenario(m));
        let positive = |x: f64| x > 0.0 && x.is_finite();
        if !positive(self.duration_s) || !positive(self.imu_rate_hz) || !positive(self.turntable_rate_hz) {
            return bad("duration_s, imu_rate_hz and turntable_rate_hz must be positive".into());
        }
        if self.reference_rate_hz.is_nan()
            || self.reference_rate_hz < 0.0
            || self.truth_rate_hz.is_nan()
            || self.truth_rate_hz < 0.0
        {
            return bad("reference_rate_hz and truth_rate_hz must be ≥ 0".into());
        }
        if self.systems.is_empty() {
            return bad("no [systems.a] / [systems.b] section".into());
        }
        for (k, s) in &self.systems {
            if System::parse(k).is_none() {
                return bad(format!("systems.{k}: systems are \"a\" and \"b\""));
            }
            let dt = (1e9 / self.imu_rate_hz) as i64;
            if s.phase_ns < 0 || s.phase_ns >= dt {
                return bad(format!("systems.{k}.phase_ns must be in [0, {dt})"));
            }
            Schedule::new(&s.turntable).map_err(|e| SimError::Scenario(format!("systems.{k}.turntable: {e}")))?;
            // Up to a tenth of the interval: two delays then never differ by a whole interval
            // (10σ), so the stamps stay in order.
            if !(s.stamp_jitter_ns.is_finite() && (0.0..=0.1 * dt as f64).contains(&s.stamp_jitter_ns)) {
                return bad(format!(
                    "systems.{k}.stamp_jitter_ns must be in [0, {}] (a tenth of the IMU interval), not {}",
                    dt / 10,
                    s.stamp_jitter_ns
                ));
            }
            if !(0..=100_000_000).contains(&s.imu_latency_ns) {
                return bad(format!("systems.{k}.imu_latency_ns must be in [0, 1e8], not {}", s.imu_latency_ns));
            }
            s.clock.validate().map_err(|e| SimError::Scenario(format!("systems.{k}.{e}")))?;
            if !s.clock_drift_ppm.is_finite() || s.clock_drift_ppm.abs() > 1000.0 {
                return bad(format!("systems.{k}.clock_drift_ppm must be within ±1000, not {}", s.clock_drift_ppm));
            }
        }
        self.motion.validate().map_err(SimError::Scenario)?;
        let l = self.compression_level;
        match self.compression.as_str() {
            "zstd" if !(-7..=19).contains(&l) => bad(format!("compression_level {l}: zstd levels are −7 … 19")),
            "lz4" if !(0..=12).contains(&l) => bad(format!("compression_level {l}: lz4 levels are 0 … 12")),
            "zstd" | "lz4" | "none" => Ok(()),
            c => bad(format!("compression {c:?}: zstd, lz4 or none")),
        }
    }
}

/// The log metadata of a scenario: what a real logger would record (the calibrated mounting
/// and lever arms, never the truth's further offsets).
pub fn log_metadata(s: &Scenario) -> LogMetadata {
    let mut m = LogMetadata {
        systems: Some(s.systems.keys().filter_map(|k| System::parse(k)).collect()),
        time_scale: Some(TimeScale::Gps),
        reference_rate_hz: Some(s.reference_rate_hz),
        turntable_axis: Some("z".into()),
        origin_lat_deg: Some(s.lat_deg),
        origin_lon_deg: Some(s.lon_deg),
        origin_height_m: Some(s.height_m),
        ..Default::default()
    };
    for (k, sp) in &s.systems {
        let Some(sys) = System::parse(k) else { continue };
        *m.of_mut(sys) = SystemMetadata {
            imu_rate_hz: Some(s.imu_rate_hz),
            turntable_rate_hz: Some(s.turntable_rate_hz),
            lever_arm_m: Some(sp.lever_arm_m),
            mounting_rad: Some(sp.mounting_arcsec.map(|x| x.to_radians() / 3600.0)),
        };
    }
    let trial = [
        ("generator", concat!("rinspipe simulate ", env!("CARGO_PKG_VERSION")).to_string()),
        ("scenario", s.name.clone()),
        ("seed", s.seed.to_string()),
        ("scenario_toml", toml::to_string(s).unwrap_or_default()),
    ];
    m.trial = trial.into_iter().map(|(k, v)| (k.to_string(), v)).collect();
    m
}

/// A system's true base mounting (body ← base) and lever arm: the recorded values plus the
/// unrecorded calibration errors, fixed and drawn for this seed.
fn true_geometry(sp: &SystemSpec, seed: u64) -> (UnitQuaternion<f64>, Vector3<f64>) {
    let mut rng = Rng::new(seed ^ 0xca1b_0000_0000_0001);
    let mut draw = |sigma: f64| [0; 3].map(|_| if sigma > 0.0 { sigma * rng.gauss() } else { 0.0 });
    let (dm, dl) = (draw(sp.unrecorded_mounting_sigma_arcsec), draw(sp.unrecorded_lever_arm_sigma_m));
    let m = sp.mounting_arcsec.map(|x| x.to_radians() / 3600.0);
    let u = [0, 1, 2].map(|k| (sp.unrecorded_mounting_arcsec[k] + dm[k]).to_radians() / 3600.0);
    let mount = UnitQuaternion::from_scaled_axis(Vector3::new(u[0], u[1], u[2]))
        * UnitQuaternion::from_scaled_axis(Vector3::new(m[0], m[1], m[2]));
    let lever = Vector3::from([0, 1, 2].map(|k| sp.lever_arm_m[k] + sp.unrecorded_lever_arm_m[k] + dl[k]));
    (mount, lever)
}

/// An encoder reading of the true table angle: zero offset, cyclic errors, white noise, then
/// the quantizer.
pub fn encoder_reading(sp: &SystemSpec, angle: f64, rng: &mut Rng) -> f64 {
    let mut e = sp.encoder_offset_arcsec;
    for &[n, amp, phase_deg] in &sp.encoder_cyclic {
        e += amp * (n * angle + phase_deg.to_radians()).sin();
    }
    let read = if e != 0.0 { angle + e.to_radians() / 3600.0 } else { angle };
    let noisy = read + sp.encoder_noise_arcsec.to_radians() / 3600.0 * rng.gauss();
    let q = sp.encoder_quantum_rad;
    if q > 0.0 {
        (noisy / q).round() * q
    } else {
        noisy
    }
}

/// An IMU sample's exact increments (dθ, dv).
type Increments = ([f64; 3], [f64; 3]);

/// Samples per batch of exact increments, and batches computed ahead.
const TRUTH_BATCH: usize = 4096;
const TRUTH_BATCHES_AHEAD: usize = 2;

/// One IMU's exact increments, computed ahead on a thread of its own: the inverse
/// mechanization is most of the generator's work and each IMU's depends only on its own
/// state, so the two systems' run beside each other (and beside the error models, the event
/// merge and the writer). The increments are the same whatever the timing; an error of the
/// mechanization comes in its place in the stream, and the thread stops there.
struct TruthFeed {
    rx: BatchReceiver<Result<Increments, MechError>>,
    batch: Vec<Result<Increments, MechError>>,
    i: usize,
}

impl TruthFeed {
    /// Starts the thread for samples at `phase_ns + k·dt_ns` (k = 1, 2, …) up to `end_ns`,
    /// true time relative to `t0_ns`.
    fn start<'scope>(
        sc: &'scope std::thread::Scope<'scope, '_>,
        name: String,
        mut truth: ImuTruth,
        (phase_ns, dt_ns, end_ns, t0_ns): (i64, i64, i64, i64),
    ) -> Result<Self, SimError> {
        let (tx, rx) = batch_channel(TRUTH_BATCHES_AHEAD, TRUTH_BATCH);
        std::thread::Builder::new()
            .name(name)
            .spawn_scoped(sc, move || {
                let mut k = 1i64;
                loop {
                    let mut b = tx.empty();
                    let mut failed = false;
                    while b.len() < TRUTH_BATCH && !failed && phase_ns + k * dt_ns <= end_ns {
                        let x = truth.next(t0_ns + phase_ns + k * dt_ns, t0_ns);
                        failed = x.is_err();
                        b.push(x);
                        k += 1;
                    }
                    let last = b.len() < TRUTH_BATCH || failed;
                    // A generator that has stopped takes no more.
                    if !tx.send(b) || last {
                        break;
                    }
                }
                tracing::debug!(cpu_s = crate::cpu::thread_cpu_s(), "simulator truth thread done");
            })
            .map_err(|e| SimError::Scenario(format!("starting a truth thread: {e}")))?;
        Ok(Self { rx, batch: Vec::new(), i: 0 })
    }

    /// The next sample's increments.
    #[inline]
    fn next(&mut self) -> Result<Increments, SimError> {
        if self.i == self.batch.len() {
            self.rx.recycle(std::mem::take(&mut self.batch));
            self.batch = match self.rx.recv() {
                Some(b) if !b.is_empty() => b,
                _ => return Err(SimError::Scenario("a truth thread ended before the scenario".into())),
            };
            self.i = 0;
        }
        self.i += 1;
        Ok(self.batch[self.i - 1].clone()?)
    }
}

struct SysGen {
    sys: System,
    spec: SystemSpec,
    truth: TruthFeed,
    schedule: Schedule,
    errors: ImuErrorModel,
    rng: Rng,
    /// The clock's wander (None: offset and drift only).
    clock: Option<ClockPath>,
    /// The host's stamping delays (drawn only where `stamp_jitter_ns` > 0).
    stamp_rng: Rng,
    next_k: i64,
    next_tt: i64,
    dt_ns: i64,
    tt_dt_ns: i64,
    /// IMU samples written, dropped (dropout windows), written twice.
    written: u64,
    dropped: u64,
    duplicated: u64,
}

impl SysGen {
    /// The system's clock reading at true time `t_true_rel_ns` from the start (calls in
    /// non-decreasing time: the IMU's and the encoder's samples as the generator merges them).
    fn stamp(&mut self, t_true_rel_ns: i64, t0: i64) -> i64 {
        let wander = self.clock.as_mut().map_or(0, |c| c.wander_ns(t_true_rel_ns).round() as i64);
        t0 + t_true_rel_ns
            + self.spec.clock_offset_ns
            + (t_true_rel_ns as f64 * self.spec.clock_drift_ppm * 1e-6).round() as i64
            + wander
    }
}

/// The seed of a scenario's `i`-th system (in the scenario's order of systems).
fn system_seed(s: &Scenario, i: usize) -> u64 {
    s.seed.wrapping_mul(1_000_003).wrapping_add(i as u64 * 7919 + 1)
}

/// Counts of what a simulation wrote.
#[derive(Debug, Clone, Default, Serialize)]
pub struct SimReport {
    pub messages: u64,
    pub imu_samples: BTreeMap<String, u64>,
    pub dropped: BTreeMap<String, u64>,
    pub duplicated: BTreeMap<String, u64>,
}

/// One message of the log, as the generator emits it (in log order) for its consumer: the log
/// writer, or ingest's message path (`study.log = "direct"`). The `u64` is the log time, ns.
pub enum Msg {
    Imu(System, u64, ImuIncrement),
    Table(System, u64, TurntableAngle),
    /// Boxed: the fixes are rare, and unboxed their size would be every IMU message's.
    Nav(Stream, u64, Box<NavState>),
}

/// Messages per batch handed to the writer thread, and batches in flight.
const MSG_BATCH: usize = 8192;
const BATCHES_IN_FLIGHT: usize = 16;

/// The generator's end of the writer thread: messages in log order, in batches (handed back
/// for reuse by the writer).
struct Emitter {
    batch: Vec<Msg>,
    tx: BatchSender<Msg>,
}

impl Emitter {
    #[inline]
    fn push(&mut self, m: Msg) -> Result<(), SimError> {
        self.batch.push(m);
        if self.batch.len() >= MSG_BATCH {
            self.send()?;
        }
        Ok(())
    }

    fn send(&mut self) -> Result<(), SimError> {
        let b = std::mem::replace(&mut self.batch, self.tx.empty());
        // A writer that has stopped has its own error, which the caller reports.
        if self.tx.send(b) {
            Ok(())
        } else {
            Err(SimError::WriterStopped)
        }
    }
}

/// The writer thread: CDR encoding, MCAP records and chunk compression, beside the generator.
fn write_all<W: Write + Seek>(mut lw: LogWriter<W>, rx: BatchReceiver<Msg>) -> Result<W, SimError> {
    while let Some(batch) = rx.recv() {
        for m in &batch {
            match m {
                Msg::Imu(sys, log_time, m) => lw.write(Stream::Imu(*sys), *log_time, m)?,
                Msg::Table(sys, log_time, m) => lw.write(Stream::Turntable(*sys), *log_time, m)?,
                Msg::Nav(stream, log_time, m) => lw.write(*stream, *log_time, m.as_ref())?,
            }
        }
        rx.recycle(batch);
    }
    let w = lw.finish()?;
    tracing::debug!(cpu_s = crate::cpu::thread_cpu_s(), "simulator writer thread done");
    Ok(w)
}

/// Writes the scenario's log; returns what was written. The generator runs on the calling
/// thread and hands its messages, in log order, to a writer thread (so the log is the same
/// bytes whatever the timing).
pub fn simulate<W: Write + Seek + Send>(s: &Scenario, w: W) -> Result<(W, SimReport), SimError> {
    s.validate()?;
    let compression = match s.compression.as_str() {
        "lz4" => LogCompression::Lz4,
        "none" => LogCompression::None,
        _ => LogCompression::Zstd,
    };
    // Each 4 MiB chunk is compressed in one call on a compression thread of its own while the
    // writer thread assembles the next.
    let level = if compression == LogCompression::None { 0 } else { s.compression_level };
    let opts = LogWriterOptions { compression, level, chunk_size: 4 << 20, summary: true, background: true };
    let mut lw = LogWriter::new(w, &opts)?;
    lw.write_metadata(&log_metadata(s))?;
    for st in streams(s)? {
        lw.declare(st)?;
    }
    simulate_into(s, "write-log", move |rx| write_all(lw, rx))
}

/// The streams of a scenario's log, in the order the log declares them.
pub fn streams(s: &Scenario) -> Result<Vec<Stream>, SimError> {
    let mut v = Vec::new();
    for k in s.systems.keys() {
        let sys = System::parse(k).ok_or_else(|| SimError::Scenario(format!("system {k}")))?;
        v.extend([Stream::Imu(sys), Stream::Turntable(sys)]);
    }
    if s.reference_rate_hz > 0.0 {
        v.push(Stream::Reference);
    }
    if s.truth_rate_hz > 0.0 {
        v.push(Stream::Truth);
    }
    Ok(v)
}

/// Runs the generator on the calling thread and hands its messages, in log order and in
/// batches, to `consume` on a thread of its own (named `name`); returns what `consume`
/// returned and what was generated. The messages are the same whatever the timing, so a
/// consumer sees what the log writer would have written.
pub fn simulate_into<T: Send, E: From<SimError> + Send>(
    s: &Scenario,
    name: &str,
    consume: impl FnOnce(BatchReceiver<Msg>) -> Result<T, E> + Send,
) -> Result<(T, SimReport), E> {
    s.validate()?;
    let (tx, rx) = batch_channel(BATCHES_IN_FLIGHT, MSG_BATCH);
    std::thread::scope(|sc| {
        let consumer = std::thread::Builder::new()
            .name(name.into())
            .spawn_scoped(sc, move || consume(rx))
            .map_err(|e| SimError::Scenario(format!("starting the {name} thread: {e}")))?;
        let mut em = Emitter { batch: tx.empty(), tx };
        let generated = generate(s, &mut em, sc).and_then(|r| em.send().map(|_| r));
        tracing::debug!(cpu_s = crate::cpu::thread_cpu_s(), "simulator generator done");
        drop(em);
        let consumed = consumer.join().map_err(|_| SimError::Internal(format!("the {name} thread panicked")))?;
        match (generated, consumed) {
            // The consumer's own error explains a generator stopped by it.
            (Err(SimError::WriterStopped), Err(e)) | (Ok(_), Err(e)) => Err(e),
            (Err(e), _) => Err(e.into()),
            (Ok(r), Ok(w)) => Ok((w, r)),
        }
    })
}

/// The generator: every message of the scenario, in log order, to `em` (each IMU's exact
/// increments from a truth thread started in `sc`).
fn generate<'scope>(
    s: &Scenario,
    em: &mut Emitter,
    sc: &'scope std::thread::Scope<'scope, '_>,
) -> Result<SimReport, SimError> {
    let earth = EarthModel::named(s.gravity);
    let (lat, lon) = (s.lat_deg.to_radians(), s.lon_deg.to_radians());
    let t0 = s.t0_ns;
    let end = (s.duration_s * 1e9).round() as i64;
    let dt_ns = (1e9 / s.imu_rate_hz).round() as i64;
    let tt_dt_ns = (1e9 / s.turntable_rate_hz).round() as i64;
    let start = TruthStart { earth, lat, lon, h: s.height_m, t0_ns: t0 };
    // One sea for the seed, the same for both systems and the reference.
    let motion = s.motion.realized(s.seed);
    let mut gens = Vec::new();
    for (i, (k, sp)) in s.systems.iter().enumerate() {
        let sys = System::parse(k).ok_or_else(|| SimError::Scenario(format!("system {k}")))?;
        let seed = system_seed(s, i);
        let sched = Schedule::seeded(&sp.turntable, seed).map_err(SimError::Scenario)?;
        let (mount, lever) = true_geometry(sp, seed);
        let truth = ImuTruth::new(&start, motion.clone(), lever, mount, Some(sched.clone()));
        let truth = TruthFeed::start(sc, format!("truth-{k}"), truth, (sp.phase_ns, dt_ns, end, t0))?;
        gens.push(SysGen {
            sys,
            spec: sp.clone(),
            truth,
            schedule: sched,
            errors: ImuErrorModel::new(&sp.errors, seed),
            rng: Rng::new(seed ^ 0x5bd1_e995),
            clock: (!sp.clock.is_off()).then(|| ClockPath::new(&sp.clock, seed)),
            stamp_rng: Rng::new(seed ^ 0x0057_a3b0_0000_0001),
            next_k: 1,
            next_tt: 0,
            dt_ns,
            tt_dt_ns,
            written: 0,
            dropped: 0,
            duplicated: 0,
        });
    }
    let mut reference = PointTruth::new(&start, motion.clone());
    let ref_dt = if s.reference_rate_hz > 0.0 { (1e9 / s.reference_rate_hz).round() as i64 } else { i64::MAX };
    let truth_dt = if s.truth_rate_hz > 0.0 { (1e9 / s.truth_rate_hz).round() as i64 } else { i64::MAX };
    if ref_dt != i64::MAX && ref_dt % dt_ns != 0 || truth_dt != i64::MAX && truth_dt % dt_ns != 0 {
        return Err(SimError::Scenario(
            "reference and truth intervals must be whole multiples of the IMU interval".into(),
        ));
    }
    let mut ref_rng = Rng::new(s.seed ^ 0x9e37_79b9);
    let mut report = SimReport::default();
    let write_nav = |em: &mut Emitter,
                     t_rel: i64,
                     p: &crate::nav::mech::Pva,
                     stream: Stream,
                     seq: u64,
                     rng: Option<&mut Rng>|
     -> Result<(), SimError> {
        let (roll, pitch, heading) = euler_of_q(&p.q_nb);
        let (mut lat_deg, mut lon_deg, mut h) = (p.lat.to_degrees(), p.lon.to_degrees(), p.h);
        let (hs, vs, quality) = match rng {
            Some(rng) => {
                let (hn, vn) = (s.reference.horizontal_noise_m, s.reference.vertical_noise_m);
                let e = earth.at(p.lat, p.h, &[0.0; 3]);
                lat_deg += (hn * rng.gauss() * e.inv_rm_h).to_degrees();
                lon_deg += (hn * rng.gauss() * e.inv_rn_h * e.inv_cos_lat).to_degrees();
                h += vn * rng.gauss();
                (hn, vn, 2)
            }
            None => (0.0, 0.0, 8),
        };
        let m = NavState {
            t_ns: t0 + t_rel,
            seq,
            lat_deg,
            lon_deg,
            height_m: h,
            v_enu_mps: [p.v_n.x, p.v_n.y, p.v_n.z],
            roll_deg: roll.to_degrees(),
            pitch_deg: pitch.to_degrees(),
            heading_deg: heading.to_degrees(),
            horizontal_std_m: hs,
            vertical_std_m: vs,
            quality,
            status: nav_status::VELOCITY_VALID | nav_status::ATTITUDE_VALID | nav_status::STD_VALID,
        };
        em.push(Msg::Nav(stream, (t0 + t_rel) as u64 + 20_000_000, Box::new(m)))
    };
    // Fixes at t0, then the reference point's own truth steps at the IMU rate so its fixes
    // at every multiple of their interval are exact.
    let p0 = reference.pva();
    if ref_dt != i64::MAX {
        write_nav(em, 0, &p0, Stream::Reference, 0, Some(&mut ref_rng))?;
        report.messages += 1;
    }
    if truth_dt != i64::MAX {
        write_nav(em, 0, &p0, Stream::Truth, 0, None)?;
        report.messages += 1;
    }
    let mut ref_k = 0i64;
    loop {
        // The next event on the true time line: IMU samples, encoder samples, reference steps.
        let mut best: Option<(i64, usize, u8)> = None;
        for (i, g) in gens.iter().enumerate() {
            let ti = g.spec.phase_ns + g.next_k * g.dt_ns;
            let tt = g.spec.phase_ns + g.next_tt * g.tt_dt_ns;
            for (t, kind) in [(ti, 0u8), (tt, 1u8)] {
                if t <= end && best.is_none_or(|b| t < b.0) {
                    best = Some((t, i, kind));
                }
            }
        }
        let ref_next = (ref_k + 1) * dt_ns;
        let (t_next, who) = match best {
            Some((t, i, kind)) if t < ref_next || ref_next > end => (t, Some((i, kind))),
            _ if ref_next <= end => (ref_next, None),
            _ => break,
        };
        match who {
            None => {
                ref_k += 1;
                reference.next(t0 + ref_next, t0)?;
                if ref_next % ref_dt == 0 {
                    let p = reference.pva();
                    write_nav(em, ref_next, &p, Stream::Reference, (ref_next / ref_dt) as u64, Some(&mut ref_rng))?;
                    report.messages += 1;
                }
                if ref_next % truth_dt == 0 {
                    let p = reference.pva();
                    write_nav(em, ref_next, &p, Stream::Truth, (ref_next / truth_dt) as u64, None)?;
                    report.messages += 1;
                }
            }
            Some((i, 0)) => {
                let g = &mut gens[i];
                g.next_k += 1;
                let (dth, dv) = g.truth.next()?;
                let dt = g.dt_ns as f64 * 1e-9;
                let (mth, mdv, gs, as_) = g.errors.apply(dth, dv, dt);
                let t_s = t_next as f64 * 1e-9;
                if g.spec.dropouts.iter().any(|w| t_s >= w[0] && t_s < w[0] + w[1]) {
                    g.dropped += 1;
                    continue;
                }
                let status =
                    if gs { imu_status::GYRO_SATURATED } else { 0 } | if as_ { imu_status::ACCEL_SATURATED } else { 0 };
                let mut t_ns = g.stamp(t_next, t0) + g.spec.imu_latency_ns;
                if g.spec.stamp_jitter_ns > 0.0 {
                    t_ns += (g.spec.stamp_jitter_ns * g.stamp_rng.gauss()).abs().round() as i64;
                }
                let m = ImuIncrement { t_ns, seq: (g.next_k - 1) as u64, dtheta_rad: mth, dv_mps: mdv, status };
                let log_time = (t0 + t_next) as u64 + 300_000;
                em.push(Msg::Imu(g.sys, log_time, m))?;
                g.written += 1;
                report.messages += 1;

                if g.spec.duplicate_every > 0 && g.written % g.spec.duplicate_every == 0 {
                    em.push(Msg::Imu(g.sys, log_time, m))?;
                    report.messages += 1;
                    g.duplicated += 1;
                }
            }
            Some((i, _)) => {
                let g = &mut gens[i];
                g.next_tt += 1;
                let (a, r, moving) = g.schedule.at(t_next as f64 * 1e-9);
                let angle = encoder_reading(&g.spec, a, &mut g.rng);
                let (status, rate) = if g.spec.turntable_status_logged {
                    let st = if moving { turntable_status::MOVING } else { turntable_status::STOPPED };
                    (turntable_status::RATE_VALID | st, r)
                } else {
                    (0, f64::NAN)
                };
                let m = TurntableAngle {
                    t_ns: g.stamp(t_next, t0),
                    seq: g.next_tt as u64,
                    angle_rad: angle,
                    rate_radps: rate,
                    commanded_angle_rad: f64::NAN,
                    status,
                };
                em.push(Msg::Table(g.sys, (t0 + t_next) as u64 + 300_000, m))?;
                report.messages += 1;
            }
        }
    }
    for g in &gens {
        let letter = g.sys.letter().to_string();
        report.imu_samples.insert(letter.clone(), g.written);
        if g.dropped > 0 {
            report.dropped.insert(letter.clone(), g.dropped);
        }
        if g.duplicated > 0 {
            report.duplicated.insert(letter, g.duplicated);
        }
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::schedule::Preset;

    /// The feed hands out exactly the increments its ImuTruth computes, in order, across many
    /// batches (recycled ones included), and ends where the scenario ends.
    #[test]
    fn a_truth_feed_delivers_every_sample_in_order_across_recycled_batches() {
        let motion = crate::sim::truth::tests::sailing();
        let start = TruthStart { earth: EarthModel::default(), lat: 0.5, lon: 2.0, h: 0.0, t0_ns: 1_000_000_000 };
        let sched =
            || Schedule::new(&ScheduleSpec { preset: Preset::Joint, slot_s: 40.0, ..Default::default() }).unwrap();
        let truth = || {
            ImuTruth::new(
                &start,
                motion.clone(),
                Vector3::new(1.0, 2.0, 0.5),
                UnitQuaternion::identity(),
                Some(sched()),
            )
        };
        let (phase, dt) = (1_700_000i64, 5_000_000i64);
        let n = 10 * TRUTH_BATCH + TRUTH_BATCH / 2;
        let end = phase + n as i64 * dt;
        let mut direct = truth();
        std::thread::scope(|sc| {
            let mut feed = TruthFeed::start(sc, "truth-test".into(), truth(), (phase, dt, end, start.t0_ns)).unwrap();
            for k in 1..=n as i64 {
                let want = direct.next(start.t0_ns + phase + k * dt, start.t0_ns).unwrap();
                assert_eq!(feed.next().unwrap(), want, "sample {k}");
            }
            assert!(matches!(feed.next(), Err(SimError::Scenario(_))), "no sample after the end");
        });
    }

    /// (seq, t_ns, dθ) of every IMU message of `sys` the generator emits.
    fn imu_messages(s: &Scenario, sys: System) -> Vec<(u64, i64, [f64; 3])> {
        let (v, _) = simulate_into(s, "collect", |rx| -> Result<_, SimError> {
            let mut v = Vec::new();
            while let Some(b) = rx.recv() {
                for m in &b {
                    if let Msg::Imu(k, _, m) = m {
                        if *k == sys {
                            v.push((m.seq, m.t_ns, m.dtheta_rad));
                        }
                    }
                }
                rx.recycle(b);
            }
            Ok(v)
        })
        .unwrap();
        v
    }

    fn short(jitter_ns: f64, latency_ns: i64) -> Scenario {
        let mut s = Scenario { duration_s: 60.0, ..Default::default() };
        let sp = SystemSpec {
            turntable: ScheduleSpec { preset: Preset::Joint, slot_s: 40.0, hunting_arcsec: 3.0, ..Default::default() },
            clock_offset_ns: 300_000,
            clock_drift_ppm: 2.0,
            stamp_jitter_ns: jitter_ns,
            imu_latency_ns: latency_ns,
            ..Default::default()
        };
        s.systems.insert("b".into(), sp);
        s
    }

    /// Host stamps: each IMU stamp is the sensor clock's plus a half-normal delay of the given σ
    /// (mean σ√(2/π), SD σ√(1 − 2/π)), `seq` unchanged and the increments the same draws; the
    /// latency shifts every stamp by exactly itself.
    #[test]
    fn host_stamps_and_latency_are_drawn_as_documented() {
        let exact = imu_messages(&short(0.0, 0), System::B);
        let jittered = imu_messages(&short(200_000.0, 0), System::B);
        let late = imu_messages(&short(0.0, 1_000_000), System::B);
        assert_eq!(exact.len(), 12_000);
        let d: Vec<f64> = exact
            .iter()
            .zip(&jittered)
            .map(|(e, j)| {
                assert_eq!((e.0, e.2), (j.0, j.2), "seq and increments untouched");
                (j.1 - e.1) as f64
            })
            .collect();
        assert!(d.iter().all(|x| *x >= 0.0), "a transport delay is never negative");
        let n = d.len() as f64;
        let mean = d.iter().sum::<f64>() / n;
        let sd = (d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt();
        let (m0, s0) =
            (200_000.0 * (2.0 / std::f64::consts::PI).sqrt(), 200_000.0 * (1.0 - 2.0 / std::f64::consts::PI).sqrt());
        assert!(
            (mean / m0 - 1.0).abs() < 0.03 && (sd / s0 - 1.0).abs() < 0.03,
            "mean {mean} (want {m0}), SD {sd} (want {s0})"
        );
        for (e, l) in exact.iter().zip(&late) {
            assert_eq!((e.0, e.2, l.1 - e.1), (l.0, l.2, 1_000_000));
        }
    }

    /// The two harsh scenarios load as configs, name each issue-29 source at its documented
    /// level, and generate.
    #[test]
    fn the_harsh_scenarios_carry_their_documented_sources() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("sample-data");
        for f in ["paper-harsh-static.toml", "paper-harsh-sailing.toml"] {
            let r = crate::pipeline::load(Some(&dir.join(f)), &[]).unwrap();
            assert!(r.unused_scenario_keys.is_empty(), "{f}: {:?}", r.unused_scenario_keys);
            let mut s = r.scenario.unwrap();
            let b = &s.systems["b"];
            assert_eq!((b.clock_drift_ppm, b.clock.rwfm_allan_1s, b.clock.steps.len()), (1.0, 1e-10, 1), "{f}");
            assert_eq!(
                (b.stamp_jitter_ns, b.imu_latency_ns, b.turntable.hunting_hz),
                (200_000.0, 1_500_000, 10.0),
                "{f}"
            );
            assert_eq!(b.encoder_quantum_rad, std::f64::consts::TAU / 65_536.0, "{f}: 16 bits");
            assert!(b.errors.gyro.markov_sigma > 0.0 && s.turntable_rate_hz == 1000.0, "{f}");
            if f.contains("static") {
                assert!(
                    s.motion.speed_kn == 0.0
                        && s.motion.sway.roll.amplitude > 0.0
                        && s.motion.sway.heave.amplitude > 0.0
                );
            }
            s.duration_s = 2.0;
            assert!(!imu_messages(&s, System::B).is_empty());
        }
    }
}
