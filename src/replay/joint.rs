//! The joint stationary-only replay: the threading and I/O shell of `fusion::splice::Splicer`
//! (which holds every rule of the splice), and the estimator of B's mounting and clock that
//! needs both systems.

use std::path::Path;

use arrow_array::{Array, Float64Array};
use nalgebra::{UnitQuaternion, Vector3};
use serde::Serialize;

use super::pass::{Cursor, EncoderBatch, ImuBatch, ModeInputs, Pass, TABLES};
use super::{
    base_mount, dataset_inputs, dataset_manifest, lever_arm, resolve_initial, InitialSource, NavRow, NavSink,
    OutputClock, ReplayConfig, ReplayError, NAV_FLAG_AVERAGED, NAV_FLAG_A_MISSING, NAV_FLAG_B_MISSING,
    NAV_FLAG_FALLBACK, NAV_FLAG_NEW_SEGMENT,
};
use crate::dataset::manifest::IngestManifest;
use crate::dataset::provenance::Provenance;
use crate::dataset::{TableOutput, TableWriter};
use crate::fusion::splice::{Poll, Source, SpliceError};
use crate::fusion::{
    BodyStep, BothMissing, ClockModel, EstimateUse, JointConfig, LeverArm, LeverArmMode, SpliceConfig, SpliceStep,
    Splicer,
};
use crate::log::System;
use crate::nav::attitude::q_of_euler;
use crate::nav::mech::{Mechanizer, Pva};
use crate::qc::flags;
use crate::schema::tables::{HANDOVERS_TABLE, NAV_TABLE};

type Inc = ([f64; 3], [f64; 3]);

/// Subscribes a joint replay (or estimate) to both systems' IMU and turntable tables.
pub(super) fn subscribe(pass: &mut Pass) -> ModeInputs {
    pass.subscribe([true, true], [true, true])
}

/// The next IMU sample of a cursor, read in place: (t_ns, dθ, dv, qc_flags).
#[inline]
fn pop_imu(c: &mut Cursor<ImuBatch>) -> Result<Option<(i64, Inc, u32)>, ReplayError> {
    let Some((b, i)) = c.current()? else { return Ok(None) };
    let v = |x: &[Float64Array; 3]| [x[0].values()[i], x[1].values()[i], x[2].values()[i]];
    let s = (b.t_ns.values()[i], (v(&b.dtheta), v(&b.dv)), b.flags.values()[i]);
    c.advance();
    Ok(Some(s))
}

/// An encoder sample: (t_ns, angle, status, commanded angle).
type EncoderSample = (i64, f64, u32, Option<f64>);

/// The next encoder sample of a cursor.
#[inline]
fn pop_encoder(c: &mut Cursor<EncoderBatch>) -> Result<Option<EncoderSample>, ReplayError> {
    let Some((b, i)) = c.current()? else { return Ok(None) };
    let cmd = (b.commanded_rad.is_valid(i)).then(|| b.commanded_rad.values()[i]).filter(|x| x.is_finite());
    let s = (b.t_ns.values()[i], b.angle_rad.values()[i], b.status.values()[i], cmd);
    c.advance();
    Ok(Some(s))
}

/// IMU samples fed per request of the splice (`Poll::Need`: they may run ahead).
const IMU_RUN: usize = 64;

/// The splice's I/O shell: feeds a [`Splicer`] from the four tables as it asks.
struct Feed {
    imu: [Cursor<ImuBatch>; 2],
    enc: [Cursor<EncoderBatch>; 2],
    splicer: Splicer,
    /// Gyro and accelerometer biases to remove per system (the self-alignment's, when applied),
    /// the previous sample time of each, and the longest interval a bias is removed over.
    bias: [Option<(Vector3<f64>, Vector3<f64>)>; 2],
    prev_t: [Option<i64>; 2],
    max_dt_s: f64,
    dataset: std::path::PathBuf,
    /// Neither system having data is a [`Item::Gap`] (`BothMissing::NewSegment`), else an error.
    new_segments: bool,
}

/// What the feed hands out.
enum Item {
    Step(SpliceStep),
    /// Neither system had data for the interval ending at `t_ns`; data resumes at `next_ns`.
    /// The splice waits for `Splicer::restart_at`.
    Gap {
        t_ns: i64,
        next_ns: i64,
    },
}

impl Feed {
    fn new(
        dataset: &Path,
        inputs: &mut ModeInputs,
        splice: SpliceConfig,
        new_segments: bool,
    ) -> Result<Self, ReplayError> {
        let path = |k: usize| dataset.join(TABLES[k]);
        let missing = || ReplayError::Config("joint replay: tables not subscribed".into());
        let [ia, ib] = [inputs.imu[0].take(), inputs.imu[1].take()];
        let [ea, eb] = [inputs.encoder[0].take(), inputs.encoder[1].take()];
        Ok(Self {
            imu: [Cursor::new(ia.ok_or_else(missing)?, &path(0)), Cursor::new(ib.ok_or_else(missing)?, &path(1))],
            enc: [Cursor::new(ea.ok_or_else(missing)?, &path(2)), Cursor::new(eb.ok_or_else(missing)?, &path(3))],
            splicer: Splicer::new(splice),
            bias: [None; 2],
            prev_t: [None; 2],
            max_dt_s: 0.1,
            dataset: dataset.to_path_buf(),
            new_segments,
        })
    }

    fn next(&mut self) -> Result<Option<Item>, ReplayError> {
        loop {
            let poll = match self.splicer.poll() {
                Ok(p) => p,
                Err(SpliceError::BothMissing { t_ns, next_ns: Some(next_ns) }) if self.new_segments => {
                    return Ok(Some(Item::Gap { t_ns, next_ns }))
                }
                Err(e) => return Err(self.error(e)),
            };
            match poll {
                Poll::Step(s) => return Ok(Some(Item::Step(s))),
                Poll::Done => return Ok(None),
                Poll::Need(Source::Imu(k)) => {
                    for _ in 0..IMU_RUN {
                        match pop_imu(&mut self.imu[k])? {
                            Some((t, (g, a), f)) if f & flags::DUPLICATE == 0 => {
                                let (g, a) = self.unbiased(k, t, g, a);
                                self.splicer.push_imu(k, t, g, a).map_err(|e| self.error(e))?
                            }
                            Some(_) => {}
                            None => {
                                self.splicer.end(Source::Imu(k));
                                break;
                            }
                        }
                    }
                }
                Poll::Need(Source::Encoder(k)) => match pop_encoder(&mut self.enc[k])? {
                    Some((t, a, st, cmd)) => self.splicer.push_encoder(k, t, a, st, cmd),
                    None => self.splicer.end(Source::Encoder(k)),
                },
            }
        }
    }

    /// A sample's increments less the bias to remove (`align::unbias`); without one, as read.
    #[inline]
    fn unbiased(&mut self, k: usize, t: i64, g: [f64; 3], a: [f64; 3]) -> Inc {
        let Some(b) = &self.bias[k] else { return (g, a) };
        let dt = self.prev_t[k].map_or(0.0, |p| (t - p) as f64 * 1e-9);
        self.prev_t[k] = Some(t);
        super::align::unbias(g, a, b, dt, self.max_dt_s)
    }

    /// A splice error as an input error naming the tables.
    fn error(&self, e: SpliceError) -> ReplayError {
        let table = match &e {
            SpliceError::Order { sys: 'b', .. } | SpliceError::NonFinite { sys: 'b', .. } => TABLES[1],
            SpliceError::Order { .. } | SpliceError::NonFinite { .. } => TABLES[0],
            SpliceError::BothMissing { .. } => "imu_a.parquet + imu_b.parquet",
        };
        ReplayError::Input { path: self.dataset.join(table).display().to_string(), what: e.to_string() }
    }
}

/// B's clock model and where it came from: as configured (an offset at the replay's initial
/// time `t0`, and a drift), else ingest's track, else none (no B, or the offset unobservable:
/// B's stamps are taken as they are, never a guess).
fn clock_model(joint: &JointConfig, meta: &IngestManifest, t0: i64) -> (ClockModel, &'static str) {
    match (joint.clock_offset_b_ns, meta.clock_track()) {
        (Some(o), _) => (
            ClockModel { offset_ns: o, drift_ppm: joint.clock_drift_b_ppm.unwrap_or(0.0), ref_ns: t0, track: None },
            "config",
        ),
        (None, Some(tr)) if !tr.knots.is_empty() => {
            let k = &tr.knots;
            let knots = crate::fusion::ClockKnots {
                t_ns: k.iter().map(|x| x.t_ns).collect(),
                offset_ns: k.iter().map(|x| x.offset_ns).collect(),
                end_slopes: [k[0].frequency_ppm * 1e-6, k[k.len() - 1].frequency_ppm * 1e-6],
            };
            let track = ClockModel { ref_ns: t0, track: Some(std::sync::Arc::new(knots)), ..Default::default() };
            match joint.clock_drift_b_ppm {
                // A configured drift replaces the track's frequency: a line from the track's
                // offset at the replay's start.
                Some(d) => (
                    ClockModel { offset_ns: track.offset_at(t0), drift_ppm: d, ref_ns: t0, track: None },
                    "ingest estimate (track's offset at the start) with the configured drift",
                ),
                None => (track, "ingest estimate (track)"),
            }
        }
        _ => (ClockModel { ref_ns: t0, ..Default::default() }, "none (unobservable or no estimate in ingest.json)"),
    }
}

/// Each system's encoder delay: ingest's IMU–encoder latency where `joint.latency = "apply"`
/// and the estimate is beyond 3σ of zero, else 0.
pub(crate) fn encoder_delay(joint: &JointConfig, meta: &IngestManifest) -> [i64; 2] {
    System::ALL.map(|k| match (joint.latency, meta.imu_encoder_latency.get(&k)) {
        (crate::fusion::LatencyUse::Apply, Some(l))
            if l.latency_ns.is_finite() && l.latency_ns.abs() > 3.0 * l.sigma_ns && l.latency_ns.abs() < 1e8 =>
        {
            l.latency_ns.round() as i64
        }
        _ => 0,
    })
}

/// Encoder noise of each turntable: as configured, else as ingest measured it during stops.
fn encoder_noise(joint: &JointConfig, meta: &IngestManifest) -> [Option<f64>; 2] {
    let arcsec = std::f64::consts::PI / 648_000.0;
    match joint.encoder_noise_arcsec {
        Some(n) => n.map(|x| Some(x * arcsec)),
        None => System::ALL.map(|k| meta.encoder_noise.get(&k).map(|n| n.noise_arcsec * arcsec)),
    }
}

/// The splice's configuration from the joint section and the dataset.
fn splice_config(
    joint: &JointConfig,
    meta: &IngestManifest,
    t0: i64,
    mounts: [UnitQuaternion<f64>; 2],
    clock_b: ClockModel,
    pairs: bool,
) -> Result<SpliceConfig, ReplayError> {
    joint.validate().map_err(ReplayError::Config)?;
    let dt = |k: System| {
        super::system_metadata(meta, k)
            .imu_rate_hz
            .filter(|r| *r > 0.0 && *r <= 1e6)
            .map(|r| (1e9 / r).round() as i64)
            .ok_or_else(|| {
                ReplayError::Config(format!(
                    "joint replay: the log metadata has no imu_rate_hz.{k} in (0, 1 MHz] (the nominal IMU rate sets the grid and the gap test)"
                ))
            })
    };
    let imu_dt_ns = [dt(System::A)?, dt(System::B)?];
    let noise = encoder_noise(joint, meta);
    let encoder_delay_ns = encoder_delay(joint, meta);
    Ok(SpliceConfig {
        rule: joint.rule,
        t0_ns: t0,
        grid_dt_ns: imu_dt_ns[0],
        imu_dt_ns,
        gap_factor: joint.gap_factor,
        mounts,
        clock_b,
        encoder_delay_ns,
        turntable: [joint.stationarity(noise[0]), joint.stationarity(noise[1])],
        match_window_ns: (joint.match_window_s * 1e9).round() as i64,
        pairs,
    })
}

/// Released body-frame steps per batch handed to the mechanization thread, and batches queued.
const STEP_BATCH: usize = 4096;
const STEP_BATCHES_IN_FLIGHT: usize = 4;

/// A released step's tag that is no step: a new segment starts at its `t_ns`, its initial
/// state waiting in `StepOut::segments` (outside the nav flag bits).
const SEGMENT_START: u32 = 1 << 31;

/// The mechanization thread's state between batches.
struct StepOut {
    /// Flags of the steps since the last row.
    since: u32,
    /// Steps integrated in the segments before the current one.
    steps_before: u64,
    segments: std::sync::mpsc::Receiver<Pva>,
    mech: crate::nav::mech::MechConfig,
}

/// Mechanizes the released steps; at output epochs writes a row naming the system of the last
/// step and the flags of every step since the previous row. A segment start re-initialises the
/// mechanization (its row, or the next one, flagged).
fn step_out(
    m: &mut Mechanizer,
    ready: &mut Vec<BodyStep<u32>>,
    sink: &mut NavSink,
    at_epoch: &mut impl FnMut(i64) -> bool,
    o: &mut StepOut,
) -> Result<(), ReplayError> {
    const NAMES: [&str; 3] = ["a", "b", "a+b"];
    for s in ready.drain(..) {
        // The system named in the row: none at a segment's first instant.
        let system = if s.tag == SEGMENT_START {
            let pva =
                o.segments.recv().map_err(|_| ReplayError::Config("internal: a segment without its state".into()))?;
            o.steps_before += m.steps;
            *m = Mechanizer::new(o.mech, pva);
            // Flags of the old segment's steps after its last row end with it.
            o.since = NAV_FLAG_NEW_SEGMENT;
            None
        } else {
            m.step(s.t_ns, s.dth, s.dv)?;
            o.since |= s.tag;
            Some(NAMES[s.sys.min(2)])
        };
        if at_epoch(s.t_ns) {
            let mut row = NavRow::of(&m.pva);
            if let Some(name) = system {
                row.system = name;
            }
            row.flags = std::mem::take(&mut o.since);
            sink.push(row)?;
        }
    }
    Ok(())
}

/// The initial state of the navigation from `q` at `t_ns`.
fn pva_of(q: &super::InitialState, t_ns: i64) -> Pva {
    Pva {
        t_ns,
        lat: q.lat_deg.to_radians(),
        lon: q.lon_deg.to_radians(),
        h: q.height_m,
        v_n: Vector3::from(q.v_enu_mps),
        q_nb: q_of_euler(q.roll_deg.to_radians(), q.pitch_deg.to_radians(), q.heading_deg.to_radians()),
    }
}

/// New segments start from a fix: `both_missing = "new-segment"` needs the initial state from
/// the reference or truth table.
fn check_segments(cfg: &ReplayConfig, joint: &JointConfig) -> Result<(), ReplayError> {
    match (joint.both_missing, cfg.initial.source) {
        (BothMissing::NewSegment, InitialSource::Reference | InitialSource::Truth) | (BothMissing::Stop, _) => Ok(()),
        _ => Err(ReplayError::Config(
            "joint.both_missing = \"new-segment\" initialises each segment from a fix: it needs replay.initial.source = \"reference\" or \"truth\"".into(),
        )),
    }
}

/// A new segment's initial state: the first fix of the initial-state table at or after the
/// instant data resumes (`gap_ns`: the end of the interval neither system covered).
fn segment_start(
    dataset: &Path,
    cfg: &ReplayConfig,
    gap_ns: i64,
    next_ns: i64,
) -> Result<super::InitialState, ReplayError> {
    let at = super::InitialState { t_ns: Some(next_ns), ..cfg.initial.clone() };
    resolve_initial(dataset, &at).map_err(|e| match e {
        ReplayError::Input { path, what } => ReplayError::Input {
            path,
            what: format!(
                "new segment after neither system had data at t_ns {gap_ns} (data resumes at {next_ns}): {what}"
            ),
        },
        other => other,
    })
}

/// Lever arms of A and B as configured.
fn lever_arms(joint: &JointConfig, meta: &IngestManifest) -> [[f64; 3]; 2] {
    match joint.lever_arm {
        LeverArmMode::Off => [[0.0; 3]; 2],
        LeverArmMode::Compensate => {
            joint.lever_arm_m.unwrap_or([lever_arm(meta, System::A), lever_arm(meta, System::B)])
        }
    }
}

/// Intervals each side of an epoch in the lever-arm rate estimate.
fn lever_half(joint: &JointConfig, meta: &IngestManifest) -> usize {
    let dt = meta.log_metadata.of(System::A).imu_rate_hz.map(|r| 1.0 / r).unwrap_or(0.005);
    ((joint.lever_arm_window_s / dt).round() as usize).max(1)
}

fn initial_time(cfg: &ReplayConfig, dataset: &Path) -> Result<(super::InitialState, i64), ReplayError> {
    match cfg.initial.source {
        // Not its explicit attitude fields in silence.
        InitialSource::CoarseAlignment => {
            return Err(ReplayError::Config(
                "replay.initial.source = \"coarse-alignment\": the joint replay aligns with source = \"align\" (the coarse method assumes a base that does not sway)".into(),
            ))
        }
        // Resolved by `align::align_joint` before the plan; a check before it uses the window's
        // start in its place.
        InitialSource::Align => {
            super::align::check(cfg)?;
            let t0 = cfg.initial.t_ns.unwrap_or(0);
            return Ok((super::InitialState { source: InitialSource::Explicit, t_ns: Some(t0), ..cfg.initial.clone() }, t0));
        }
        _ => {}
    }
    let init = resolve_initial(dataset, &cfg.initial)?;
    let t0 = init.t_ns.ok_or_else(|| {
        ReplayError::Config("joint replay needs replay.initial.t_ns or source = \"reference\" / \"truth\"".into())
    })?;
    Ok((init, t0))
}

/// Per-sample noise used to weight the mounting estimate's rate and specific-force
/// equations (typical navigation grade at 200 Hz: ARW 0.0005 °/√h, VRW 5 µg/√Hz); only their
/// ratio matters, the residuals set the σ.
pub const MOUNT_RATE_NOISE_RADPS: f64 = 2e-6;
pub const MOUNT_FORCE_NOISE_MPS2: f64 = 7e-4;

/// B's relative mounting and residual clock offset and drift, estimated from the intervals in
/// which both systems are stationary: B's body-frame rate and specific force (lever-arm
/// compensated, on the common grid with the clock model in use) against A's, least squares on
///   v_B − v_A = [v_A×] φ + v̇_A (τ₀ + τ₁ h)
/// (φ: small rotation, body frame, B's true mounting = exp([φ×]) × the log's; τ: B's samples
/// are the motion τ later than their stamps say, h: hours since the first used interval).
/// Rates need ship motion: on a static base only the tilt (through gravity) and the heading
/// (through the horizontal Earth rate, weakly) are observable, and the clock not at all — the
/// estimate then says so and leaves the clock model as it was. The turntable positions average
/// each IMU's own bias and installation errors out of the tilt. What cannot be separated from a
/// mounting rotation: the part of the two triads' installation errors that is itself a rotation
/// about the turntable axis (it survives the rotation averaging).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct AlignmentEstimate {
    /// φ, body frame (right, forward, up), arcsec.
    pub phi_arcsec: [f64; 3],
    /// 1σ from the residuals, arcsec.
    pub sigma_arcsec: [f64; 3],
    /// The clock model the pass used (config or ingest's).
    pub clock_used: ClockModel,
    /// Whether the ship's motion made the clock observable (RMS angular acceleration in the
    /// used intervals ≥ `MIN_CLOCK_MOTION_RADPS2` and common to both IMUs), and that
    /// acceleration, rad/s².
    pub clock_observable: bool,
    pub ship_angular_accel_rms_radps2: f64,
    /// Correlation of A's and B's angular accelerations (≥ `MIN_CLOCK_MOTION_CORRELATION`).
    pub angular_accel_correlation: f64,
    /// The prior on φ (the mounting calibration's accuracy), arcsec per axis.
    pub mounting_prior_arcsec: f64,
    /// The refined offset (at `clock.ref_ns`) and drift; the used ones when not observable.
    pub clock: ClockModel,
    pub clock_offset_b_ns: i64,
    pub clock_sigma_ns: Option<f64>,
    pub clock_drift_ppm: f64,
    pub clock_drift_sigma_ppm: Option<f64>,
    pub intervals_used: u64,
    pub seconds_both_stationary: f64,
    /// The log's mounting of B (rotation vector, arcsec), which φ corrects.
    pub log_mounting_arcsec: [f64; 3],
}

const ARCSEC: f64 = std::f64::consts::PI / (180.0 * 3600.0);

type Pair = (BodyStep<bool>, BodyStep<bool>);

/// (φ, σ_φ, clock (τ₀, τ₁, σ₀, σ₁) when observable), radians and seconds.
type Solution = ([f64; 3], [f64; 3], Option<[f64; 4]>);

/// Normal equations of the alignment estimate; rows are added at the middle of three
/// consecutive both-stationary intervals (the rate derivative is their central difference).
#[derive(Default)]
struct AlignmentLs {
    n: nalgebra::Matrix5<f64>,
    rhs: nalgebra::Vector5<f64>,
    sdd: f64,
    eqs: u64,
    used: u64,
    secs: f64,
    t_first: Option<i64>,
    /// Σ|v̇_A|², Σ|v̇_B|², Σ v̇_A·v̇_B of the rate rows: the angular accelerations both IMUs see.
    vdot2: f64,
    vdot2_b: f64,
    vdot_ab: f64,
    last: std::collections::VecDeque<Pair>,
}

impl AlignmentLs {
    fn add(&mut self, p: Pair) {
        if !(p.0.tag && p.1.tag) || p.0.dt_s <= 0.0 {
            self.last.clear();
            return;
        }
        self.last.push_back(p);
        if self.last.len() < 3 {
            return;
        }
        let (prev, mid, next) = (self.last[0], self.last[1], self.last[2]);
        self.last.pop_front();
        let span = (next.0.t_ns - prev.0.t_ns) as f64 * 1e-9;
        let t_first = *self.t_first.get_or_insert(mid.0.t_ns);
        let hours = (mid.0.t_ns - t_first) as f64 / 3.6e12;
        let (wr, wf) = (MOUNT_RATE_NOISE_RADPS.powi(-2), MOUNT_FORCE_NOISE_MPS2.powi(-2));
        let v = |s: &BodyStep<bool>, rate: bool| Vector3::from(if rate { s.dth } else { s.dv }) / s.dt_s;
        for (rate, w) in [(true, wr), (false, wf)] {
            let va = v(&mid.0, rate);
            let d = v(&mid.1, rate) - va;
            let vdot = (v(&next.0, rate) - v(&prev.0, rate)) / span;
            let mut h = nalgebra::SMatrix::<f64, 3, 5>::zeros();
            h.fixed_view_mut::<3, 3>(0, 0).copy_from(&va.cross_matrix());
            h.set_column(3, &vdot);
            h.set_column(4, &(vdot * hours));
            if rate {
                let vdot_b = (v(&next.1, rate) - v(&prev.1, rate)) / span;
                self.vdot2 += vdot.norm_squared();
                self.vdot2_b += vdot_b.norm_squared();
                self.vdot_ab += vdot.dot(&vdot_b);
            }
            self.n += w * h.transpose() * h;
            self.rhs += w * h.transpose() * d;
            self.sdd += w * d.norm_squared();
            self.eqs += 3;
        }
        self.used += 1;
        self.secs += mid.0.dt_s;
    }

    /// RMS angular acceleration A sees in the used intervals, rad/s².
    fn motion_rms(&self) -> f64 {
        (self.vdot2 / self.used.max(1) as f64).sqrt()
    }

    /// Correlation of the angular accelerations the two IMUs see: near 1 when the ship's motion
    /// dominates, near 0 when each IMU's own noise and table hunting do (a static base).
    fn motion_correlation(&self) -> f64 {
        let d = (self.vdot2 * self.vdot2_b).sqrt();
        if d > 0.0 {
            self.vdot_ab / d
        } else {
            0.0
        }
    }

    /// (φ, σ_φ, clock (τ₀, τ₁, σ₀, σ₁) when observable). φ is the posterior mean with the
    /// calibration's prior (zero mean, `prior_rad` per axis): where the log carries no
    /// information on an axis (heading on a static base) the recorded mounting stands instead
    /// of a number with a huge σ. The clock needs ship motion (RMS angular acceleration ≥
    /// `MIN_CLOCK_MOTION_RADPS2`; a static base gives only noise there).
    fn solve(&self, prior_rad: f64) -> Option<Solution> {
        let dn = nalgebra::DMatrix::from_iterator(5, 5, self.n.iter().copied());
        let dr = nalgebra::DVector::from_iterator(5, self.rhs.iter().copied());
        let clock =
            self.motion_rms() >= MIN_CLOCK_MOTION_RADPS2 && self.motion_correlation() >= MIN_CLOCK_MOTION_CORRELATION;
        let k = if clock { 5 } else { 3 };
        let (n, r) = (dn.view((0, 0), (k, k)).into_owned(), dr.rows(0, k).into_owned());
        // The residual scale from the unconstrained fit (or the constrained one where singular).
        let prior = |scale: f64| {
            let mut m = n.clone();
            for i in 0..3 {
                m[(i, i)] += scale / (prior_rad * prior_rad);
            }
            m
        };
        let x0 = prior(1e-12).try_inverse().map(|i| &i * &r)?;
        let rss = (self.sdd - 2.0 * x0.dot(&r) + (x0.transpose() * &n * &x0)[0]).max(0.0);
        let s2 = (rss / self.eqs.saturating_sub(k as u64).max(1) as f64).max(f64::MIN_POSITIVE);
        // Information in units of the residual variance; the prior in radians.
        let inv = prior(s2).try_inverse()?;
        let x = &inv * &r;
        let sd = |i: usize| (inv[(i, i)] * s2).sqrt();
        let phi = ([x[0], x[1], x[2]], [sd(0), sd(1), sd(2)]);
        Some((phi.0, phi.1, clock.then(|| [x[3], x[4], sd(3), sd(4)])))
    }
}

/// Angular acceleration (RMS over the both-stationary intervals) below which B's clock offset
/// counts as not observable, rad/s²: on a static base gyro noise differences to ~3e-4 rad/s² at
/// 200 Hz and tables hunting ±2″ at 3 Hz add ~4e-3 (measured: 6e-3 in total); sway of 3–5° at
/// 8–10 s gives ~0.03.
pub const MIN_CLOCK_MOTION_RADPS2: f64 = 0.015;
/// … and below which correlation of A's and B's angular accelerations: on the realistic static
/// scenario over 72 h the RMS alone reached 0.024 rad/s² (noise and hunting, uncorrelated
/// between the systems) and a −107 µs "estimate" with σ 1.3 µs was applied.
pub const MIN_CLOCK_MOTION_CORRELATION: f64 = 0.9;

/// Releases what the two lever-arm compensators still hold and adds the pairs to the fit.
fn flush_pairs(
    la: &mut [LeverArm<bool>; 2],
    ra: &mut Vec<BodyStep<bool>>,
    rb: &mut Vec<BodyStep<bool>>,
    ls: &mut AlignmentLs,
) {
    la[0].flush(ra);
    la[1].flush(rb);
    ra.drain(..).zip(rb.drain(..)).for_each(|p| ls.add(p));
}

/// Estimates B's mounting and clock offset relative to A (one pass over both systems), on the
/// increments as the joint replay will splice them: less each system's estimated biases
/// (`bias`, from a self-alignment; none: as logged), so the mounting it finds is the one that
/// makes B's corrected sensors agree with A's.
pub fn estimate_alignment(
    dataset: &Path,
    cfg: &ReplayConfig,
    joint: &JointConfig,
    bias: [Option<(Vector3<f64>, Vector3<f64>)>; 2],
) -> Result<AlignmentEstimate, ReplayError> {
    let meta = dataset_manifest(dataset)?;
    let (_, t0) = initial_time(cfg, dataset)?;
    let mounts = [base_mount(&meta, System::A), base_mount(&meta, System::B)];
    let arms = lever_arms(joint, &meta);
    let half = lever_half(joint, &meta);
    let mut la = [LeverArm::new(&[arms[0]], half), LeverArm::new(&[arms[1]], half)];
    let (clock, _) = clock_model(joint, &meta, t0);
    let mut pass = Pass::new(dataset, cfg.verify_inputs);
    let mut inputs = subscribe(&mut pass);
    pass.start()?;
    let splice = splice_config(joint, &meta, t0, mounts, clock.clone(), true)?;
    let mut feed = Feed::new(dataset, &mut inputs, splice, joint.both_missing == BothMissing::NewSegment)?;
    feed.bias = bias;
    feed.max_dt_s = cfg.max_dt_s;
    let mut ls = AlignmentLs::default();
    let (mut ra, mut rb) = (Vec::new(), Vec::new());
    while let Some(item) = feed.next()? {
        let s = match item {
            Item::Step(s) => s,
            Item::Gap { next_ns, .. } => {
                // Nothing is paired across the gap: the rate windows end at it.
                flush_pairs(&mut la, &mut ra, &mut rb, &mut ls);
                la = [LeverArm::new(&[arms[0]], half), LeverArm::new(&[arms[1]], half)];
                ls.last.clear();
                feed.splicer.restart_at(next_ns);
                continue;
            }
        };
        let Some(pair) = feed.splicer.pair() else { continue };
        let both = s.still[0] && s.still[1];
        for (k, (th, dv)) in pair.into_iter().enumerate() {
            let out = if k == 0 { &mut ra } else { &mut rb };
            la[k].push(BodyStep { t_ns: s.t_ns, dt_s: s.dt_s, dth: th, dv, sys: 0, tag: both }, out);
        }
        ra.drain(..).zip(rb.drain(..)).for_each(|p| ls.add(p));
    }
    flush_pairs(&mut la, &mut ra, &mut rb, &mut ls);
    let (used, secs) = (ls.used, ls.secs);
    let (phi, sigma, clk) = ls.solve(joint.mounting_prior_arcsec * ARCSEC).filter(|_| used > 10).ok_or_else(|| {
        ReplayError::Config(format!(
            "mounting/clock estimate: {used} intervals with both systems stationary ({secs:.1} s): not enough to estimate"
        ))
    })?;
    let lm = mounts[1].scaled_axis();
    // offset(t) = used(t) − τ(t); τ₁ is s per hour.
    let t_first = ls.t_first.unwrap_or(t0);
    // The line part is refined; a track from ingest stays under it.
    let used_at_first = clock.offset_ns as f64 + clock.drift_ppm * 1e-6 * (t_first - clock.ref_ns) as f64;
    let refined = match clk {
        Some([tau0, tau1, _, _]) => ClockModel {
            offset_ns: (used_at_first - tau0 * 1e9).round() as i64,
            drift_ppm: clock.drift_ppm - tau1 / 3600.0 * 1e6,
            ref_ns: t_first,
            track: clock.track.clone(),
        },
        None => clock.clone(),
    };
    Ok(AlignmentEstimate {
        phi_arcsec: phi.map(|x| x / ARCSEC),
        sigma_arcsec: sigma.map(|x| x / ARCSEC),
        clock_used: clock,
        clock_observable: clk.is_some(),
        ship_angular_accel_rms_radps2: ls.motion_rms(),
        angular_accel_correlation: ls.motion_correlation(),
        mounting_prior_arcsec: joint.mounting_prior_arcsec,
        // The whole offset at the reference time, the track under the line included.
        clock_offset_b_ns: refined.offset_at(refined.ref_ns),
        clock_sigma_ns: clk.map(|c| c[2] * 1e9),
        clock_drift_ppm: refined.drift_ppm,
        clock: refined,
        clock_drift_sigma_ppm: clk.map(|c| c[3] / 3600.0 * 1e6),
        intervals_used: used,
        seconds_both_stationary: secs,
        log_mounting_arcsec: [lm.x / ARCSEC, lm.y / ARCSEC, lm.z / ARCSEC],
    })
}

/// What a joint replay did.
#[derive(Debug, Clone, Serialize)]
pub struct JointReport {
    pub samples_integrated: u64,
    pub from_a: u64,
    pub from_b: u64,
    pub fallback_epochs: u64,
    /// Epochs where both systems were averaged (`average` rule).
    pub averaged_epochs: u64,
    pub handovers: Vec<crate::fusion::Handover>,
    pub output: TableOutput,
    /// `<nav stem>.handovers.parquet`.
    pub handovers_output: TableOutput,
    /// B's clock offset used, ns (at `clock.ref_ns`), the whole model, and where it came from.
    pub clock_offset_b_ns: i64,
    pub clock: ClockModel,
    pub clock_offset_source: String,
    /// The mounting and clock estimate (`joint.estimate = "report"` or `"apply"`).
    pub alignment: Option<AlignmentEstimate>,
    /// `<nav stem>.estimates.json`, when estimated.
    pub estimates_output: Option<String>,
}

/// The mounting and clock estimate when `joint.estimate` asks for one (its own pass over both
/// systems, before the replay's).
fn estimate_if_configured(
    dataset: &Path,
    cfg: &ReplayConfig,
    joint: &JointConfig,
    aligned: Option<&super::align::JointAligned>,
) -> Result<Option<AlignmentEstimate>, ReplayError> {
    // Checked before the estimate's pass over the log, not after it.
    check_segments(cfg, joint)?;
    match joint.estimate {
        EstimateUse::None => Ok(None),
        EstimateUse::Report | EstimateUse::Apply => {
            let bias = aligned.map_or([None; 2], |j| j.biases(&cfg.align));
            estimate_alignment(dataset, cfg, joint, bias).map(Some)
        }
    }
}

/// Joint stationary-only replay: the splice of the stationary system's increments, in the
/// ship body frame, moved to the reference point, mechanized once.
pub fn run_joint(
    dataset: &Path,
    cfg: &ReplayConfig,
    joint: &JointConfig,
    out: &Path,
) -> Result<JointReport, ReplayError> {
    let (aligned, alignment) = prepare(dataset, cfg, joint)?;
    let mut pass = Pass::new(dataset, cfg.verify_inputs);
    let inputs = subscribe(&mut pass);
    pass.start()?;
    run_with(dataset, cfg, joint, out, inputs, alignment, aligned)
}

/// Both systems' alignment windows and the mounting/clock estimate, each when configured.
pub(super) type Prepared = (Option<Box<super::align::JointAligned>>, Option<AlignmentEstimate>);

/// What a joint replay does before its pass over the log: both systems' alignment windows (with
/// the align source), then the mounting and clock estimate (when configured) from the state the
/// alignment gives.
/// An applied estimate moves B's mounting, and with it the joint's start from B's alignment.
pub(super) fn prepare(dataset: &Path, cfg: &ReplayConfig, joint: &JointConfig) -> Result<Prepared, ReplayError> {
    let mut aligned = align_if_configured(dataset, cfg, joint)?;
    let estimate =
        estimate_if_configured(dataset, &aligned_config(cfg, aligned.as_deref()), joint, aligned.as_deref())?;
    if let (Some(j), Some(c)) = (aligned.as_deref_mut(), applied_b_correction(estimate.as_ref(), joint)) {
        j.apply_b_mounting(c, cfg, &dataset_manifest(dataset)?);
    }
    Ok((aligned, estimate))
}

/// B's mounting correction the splice applies (`joint.estimate = "apply"`): exp([φ×]), body
/// frame, times the logged mounting.
fn applied_b_correction(est: Option<&AlignmentEstimate>, joint: &JointConfig) -> Option<UnitQuaternion<f64>> {
    match (est, joint.estimate) {
        (Some(est), EstimateUse::Apply) => {
            let p = est.phi_arcsec.map(|x| x * ARCSEC);
            Some(UnitQuaternion::from_scaled_axis(Vector3::new(p[0], p[1], p[2])))
        }
        _ => None,
    }
}

/// Both systems' self-alignment when `replay.initial.source = "align"` (passes over the window
/// of each, before the replay's).
fn align_if_configured(
    dataset: &Path,
    cfg: &ReplayConfig,
    joint: &JointConfig,
) -> Result<Option<Box<super::align::JointAligned>>, ReplayError> {
    match cfg.initial.source {
        InitialSource::Align => {
            let meta = dataset_manifest(dataset)?;
            // The clock model the replay will use from its start, A's window end.
            let clock_at = |t0: i64| clock_model(joint, &meta, t0).0;
            super::align::align_joint(dataset, cfg, &clock_at).map(|j| Some(Box::new(j)))
        }
        _ => Ok(None),
    }
}

/// The configuration the joint replay runs with: the aligned initial state in place of the
/// align source.
fn aligned_config(cfg: &ReplayConfig, aligned: Option<&super::align::JointAligned>) -> ReplayConfig {
    match aligned {
        Some(j) => ReplayConfig { initial: j.init.clone(), ..cfg.clone() },
        None => cfg.clone(),
    }
}

/// The joint replay on the tables of `inputs`, with the estimate made beforehand (if any).
pub(super) fn run_with(
    dataset: &Path,
    cfg: &ReplayConfig,
    joint: &JointConfig,
    out: &Path,
    mut inputs: ModeInputs,
    alignment: Option<AlignmentEstimate>,
    aligned: Option<Box<super::align::JointAligned>>,
) -> Result<JointReport, ReplayError> {
    let cfg_given = cfg;
    let cfg = &aligned_config(cfg, aligned.as_deref());
    let JointPlan { meta, init, t0, mounts, clock, clock_source, arms, half, splice } =
        plan(dataset, cfg, joint, alignment.as_ref())?;
    let time_scale = meta.time_scale;
    let mean_arm = [0, 1, 2].map(|k| 0.5 * (arms[0][k] + arms[1][k]));
    let mut lever = LeverArm::new(&[arms[0], arms[1], mean_arm], half);
    let mech = cfg.mech();
    let new_segments = joint.both_missing == BothMissing::NewSegment;
    let encoder_delay_ns = splice.encoder_delay_ns;
    let mut feed = Feed::new(dataset, &mut inputs, splice, new_segments)?;
    if let Some(j) = &aligned {
        feed.bias = j.biases(&cfg.align);
        feed.max_dt_s = cfg.max_dt_s;
    }
    let mut epochs = OutputClock::new(&cfg.output);
    let mut sink = NavSink::create(out, time_scale, "a")?;
    let mut m = Mechanizer::new(mech, pva_of(&init, t0));
    if epochs.due(t0) {
        sink.push(NavRow::of(&m.pva))?;
    }
    let mut counts = StepCounts::default();
    // The mechanization and the nav rows run on a thread of their own, fed with batches of the
    // released body-frame steps: the splice (reading both systems, resampling, frames, lever
    // arms) is the other half of the work, so the two halves overlap.
    // Room for a batch plus what the lever-arm window releases at once.
    let (tx, rx) = crate::batches::batch_channel::<BodyStep<u32>>(STEP_BATCHES_IN_FLIGHT, 2 * STEP_BATCH);
    // Each new segment's initial state, in the order of their SEGMENT_START markers.
    let (seg_tx, seg_rx) = std::sync::mpsc::channel::<Pva>();
    let mut segments: Vec<(i64, i64)> = Vec::new();
    let (fused, mechanized) = std::thread::scope(|sc| {
        let mechanizer = std::thread::Builder::new().name("mechanize".into()).spawn_scoped(sc, move || {
            let mut out = StepOut { since: 0, steps_before: 0, segments: seg_rx, mech };
            let mut at_epoch = |t: i64| epochs.due(t);
            while let Some(mut batch) = rx.recv() {
                step_out(&mut m, &mut batch, &mut sink, &mut at_epoch, &mut out)?;
                rx.recycle(batch);
            }
            m.steps += out.steps_before;
            Ok::<_, ReplayError>((m, sink))
        });
        let fused = (|| -> Result<(), ReplayError> {
            let mut ready = tx.empty();
            while let Some(item) = feed.next()? {
                let s = match item {
                    Item::Step(s) => s,
                    Item::Gap { t_ns, next_ns } => {
                        // A new segment: the lever-arm windows end at the gap, the navigation
                        // starts again from the first fix after it.
                        let fix = segment_start(dataset, cfg, t_ns, next_ns)?;
                        let t = fix.t_ns.unwrap_or(next_ns);
                        lever.flush(&mut ready);
                        let _ = seg_tx.send(pva_of(&fix, t));
                        ready.push(BodyStep {
                            t_ns: t,
                            dt_s: 0.0,
                            dth: [0.0; 3],
                            dv: [0.0; 3],
                            sys: 0,
                            tag: SEGMENT_START,
                        });
                        lever = LeverArm::new(&[arms[0], arms[1], mean_arm], half);
                        feed.splicer.restart_at(t);
                        segments.push((t_ns, t));
                        continue;
                    }
                };
                counts.add(&s);
                lever.push(
                    BodyStep { t_ns: s.t_ns, dt_s: s.dt_s, dth: s.dth, dv: s.dv, sys: s.sys, tag: s.flags },
                    &mut ready,
                );
                if ready.len() >= STEP_BATCH && !tx.send(std::mem::replace(&mut ready, tx.empty())) {
                    // The mechanization stopped: its error is the one to report.
                    return Ok(());
                }
            }
            lever.flush(&mut ready);
            // A mechanization that has stopped reports its own error.
            tx.send(ready);
            Ok(())
        })();
        drop(tx);
        let mechanized = match mechanizer {
            Ok(h) => {
                h.join().unwrap_or_else(|_| Err(ReplayError::Internal("the mechanization thread panicked".into())))
            }
            Err(e) => Err(ReplayError::Internal(format!("starting the mechanization thread: {e}"))),
        };
        (fused, mechanized)
    });
    fused?;
    let (m, sink) = mechanized?;
    let handovers = feed.splicer.handovers().to_vec();
    let noise_used = feed.splicer.encoder_noise_rad().map(|x| x / ARCSEC);
    drop(feed);
    let joint_inputs = TABLES
        .iter()
        .map(|f| {
            let p = dataset.join(f);
            Ok(inputs.sha256(&p)?.provenance(&p))
        })
        .collect::<Result<Vec<_>, ReplayError>>()?;
    let gap_handovers = handovers.iter().filter(|h| h.gap).count();
    let prov = Provenance::new("replay").extend(serde_json::json!({
        "mode": super::Mode::Joint,
        "rule": joint.rule,
        "averaged_epochs": counts.averaged,
        "time_scale": time_scale.name(),
        "frames": {"navigation": "ENU", "attitude": "of the ship body (right-forward-up); aerospace ZYX Euler angles, heading clockwise from true north"},
        "inputs": joint_inputs,
        "dataset_inputs": dataset_inputs(&meta),
        "config": serde_json::to_value(cfg).unwrap_or_default(),
        "joint": serde_json::to_value(joint).unwrap_or_default(),
        "lever_arms_m": {"a": arms[0], "b": arms[1], "window_intervals_each_side": half},
        "estimate": {"use": joint.estimate, "alignment": alignment, "mounting_b_applied_rad": mounts[1].scaled_axis().as_slice()},
        "clock_offset_b_ns": {"value": clock.offset_ns, "drift_ppm": clock.drift_ppm, "ref_ns": clock.ref_ns, "source": clock_source, "track": clock.track.as_deref(), "offset_at_ref_ns": clock.offset_at(clock.ref_ns)},
        "encoder_delay_ns": {"a": encoder_delay_ns[0], "b": encoder_delay_ns[1], "source": "ingest's IMU–encoder latency where beyond 3σ (joint.latency)"},
        "encoder_noise_arcsec": {"a": noise_used[0], "b": noise_used[1], "source": if joint.encoder_noise_arcsec.is_some() { "config" } else { "ingest's measurement, else learned from still windows" }},
        "samples_from_a": counts.from[0],
        "samples_from_b": counts.from[1],
        "handovers": handovers.len(),
        "handovers_at_gaps": gap_handovers,
        "handovers_matched": handovers.iter().filter(|h| h.matched_rad != [0.0; 3]).count(),
        "fallback_epochs": counts.fallbacks,
        "epochs_a_missing": counts.missing[0],
        "epochs_b_missing": counts.missing[1],
        "segments": segments.iter().map(|&(gap, start)| serde_json::json!({"gap_at_ns": gap, "start_ns": start})).collect::<Vec<_>>(),
    }));
    let output = sink.finish(prov.clone().table("nav", &NAV_TABLE).text())?;
    let handovers_output = write_handovers(out, &handovers, prov)?;
    let estimates_output = write_estimates(out, alignment.as_ref(), &meta, joint)?;
    if let Some(j) = &aligned {
        super::align::write_joint(out, j, alignment.as_ref(), cfg_given, &meta)?;
    }
    Ok(JointReport {
        estimates_output,
        samples_integrated: m.steps,
        from_a: counts.from[0],
        from_b: counts.from[1],
        fallback_epochs: counts.fallbacks,
        averaged_epochs: counts.averaged,
        handovers,
        output,
        handovers_output,
        clock_offset_b_ns: clock.offset_at(clock.ref_ns),
        clock,
        clock_offset_source: clock_source.to_string(),
        alignment,
    })
}

/// What a joint replay resolves before it reads anything: the dataset's manifest, the initial
/// state, B's mounting and clock (with an applied estimate), the lever arms and the splice.
struct JointPlan {
    meta: IngestManifest,
    init: super::InitialState,
    t0: i64,
    mounts: [UnitQuaternion<f64>; 2],
    clock: ClockModel,
    clock_source: &'static str,
    arms: [[f64; 3]; 2],
    half: usize,
    splice: SpliceConfig,
}

fn plan(
    dataset: &Path,
    cfg: &ReplayConfig,
    joint: &JointConfig,
    alignment: Option<&AlignmentEstimate>,
) -> Result<JointPlan, ReplayError> {
    let meta = dataset_manifest(dataset)?;
    let (init, t0) = initial_time(cfg, dataset)?;
    let mut mounts = [base_mount(&meta, System::A), base_mount(&meta, System::B)];
    let (mut clock, mut clock_source) = clock_model(joint, &meta, t0);
    if let (Some(est), Some(c)) = (alignment, applied_b_correction(alignment, joint)) {
        mounts[1] = c * mounts[1];
        if est.clock_observable {
            clock = est.clock.clone();
            clock_source = "estimated from the both-stationary intervals";
        }
    }
    let arms = lever_arms(joint, &meta);
    let half = lever_half(joint, &meta);
    let splice = splice_config(joint, &meta, t0, mounts, clock.clone(), false)?;
    check_segments(cfg, joint)?;
    Ok(JointPlan { meta, init, t0, mounts, clock, clock_source, arms, half, splice })
}

/// Everything a joint replay checks before it reads the data (the manifest, the initial state,
/// the splice's configuration, the segment rule), for a plan that checks every mode first.
pub(super) fn check_plan(dataset: &Path, cfg: &ReplayConfig, joint: &JointConfig) -> Result<(), ReplayError> {
    plan(dataset, cfg, joint, None).map(|_| ())
}

/// `<nav stem>.handovers.parquet` beside the nav table `out`.
fn write_handovers(
    out: &Path,
    handovers: &[crate::fusion::Handover],
    prov: Provenance,
) -> Result<TableOutput, ReplayError> {
    let stem = out.file_stem().and_then(|s| s.to_str()).unwrap_or("nav");
    let ho_path = out.with_file_name(format!("{stem}.handovers.parquet"));
    let mut w = TableWriter::create(&ho_path, &HANDOVERS_TABLE, "handovers")?;
    {
        use crate::dataset::columns::{batch, f64s, f64s_or_null, i64s, strs, u32s};
        let h = handovers;
        let matched = |k: usize| f64s(h.iter().map(|x| x.matched_rad[k] / ARCSEC));
        let cols = vec![
            ("t_ns", i64s(h.iter().map(|x| x.t_ns))),
            ("from_system", strs(h.iter().map(|x| x.from))),
            ("to_system", strs(h.iter().map(|x| x.to))),
            ("angle_from_rad", f64s_or_null(h.iter().map(|x| x.angle_from_rad))),
            ("angle_to_rad", f64s_or_null(h.iter().map(|x| x.angle_to_rad))),
            ("fallback", u32s(h.iter().map(|x| x.fallback as u32))),
            ("gap", u32s(h.iter().map(|x| x.gap as u32))),
            ("matched_z_arcsec", matched(2)),
            ("matched_x_arcsec", matched(0)),
            ("matched_y_arcsec", matched(1)),
        ];
        w.write(batch(&HANDOVERS_TABLE, cols).map_err(ReplayError::Internal)?)?;
    }
    Ok(w.finish(prov.table("handovers", &HANDOVERS_TABLE).text())?)
}

/// `<nav stem>.estimates.json`: the estimates with what they were computed from and whether
/// they were applied (None without an estimate pass).
fn write_estimates(
    out: &Path,
    alignment: Option<&AlignmentEstimate>,
    meta: &IngestManifest,
    joint: &JointConfig,
) -> Result<Option<String>, ReplayError> {
    let stem = out.file_stem().and_then(|s| s.to_str()).unwrap_or("nav");
    Ok(match alignment {
        Some(a) => {
            let p = out.with_file_name(format!("{stem}.estimates.json"));
            let v = Provenance::new("replay").with("table", "estimates").extend(serde_json::json!({
                "dataset_inputs": dataset_inputs(meta),
                "applied": joint.estimate == EstimateUse::Apply,
                "frames": {"phi": "small rotation of B's base, ship body frame (right, forward, up): true mounting = exp([phi x]) * log mounting"},
                "units": {"phi_arcsec": "arcsec", "sigma_arcsec": "arcsec", "clock_offset_b_ns": "ns (B's clock minus A's, at clock.ref_ns)", "clock_sigma_ns": "ns", "clock_drift_ppm": "ppm"},
                "observable": {
                    "mounting": "tilt through gravity always; heading through ship rates, on a static base only weakly through the horizontal Earth rate (see sigma_arcsec)",
                    "clock": if a.clock_observable { "yes: from the ship motion" } else { "no: no ship motion in the both-stationary intervals; the clock model in use is kept" },
                },
                "alignment": a,
            }));
            crate::dataset::atomic::write_atomic(
                &p,
                serde_json::to_string_pretty(&v.value()).unwrap_or_default().as_bytes(),
            )
            .map_err(|e| ReplayError::Input { path: p.display().to_string(), what: e.to_string() })?;
            Some(p.display().to_string())
        }
        None => None,
    })
}

/// What the splice's steps were made of.
#[derive(Default)]
struct StepCounts {
    from: [u64; 2],
    fallbacks: u64,
    averaged: u64,
    missing: [u64; 2],
}

impl StepCounts {
    fn add(&mut self, s: &SpliceStep) {
        if s.sys < 2 {
            self.from[s.sys] += 1;
        }
        self.fallbacks += (s.flags & NAV_FLAG_FALLBACK != 0) as u64;
        self.averaged += (s.flags & NAV_FLAG_AVERAGED != 0) as u64;
        self.missing[0] += (s.flags & NAV_FLAG_A_MISSING != 0) as u64;
        self.missing[1] += (s.flags & NAV_FLAG_B_MISSING != 0) as u64;
    }
}
