//! The joint stationary-only replay (see `fusion`) and the estimators that need both
//! systems: A's sample epochs are the grid; B is resampled onto it from cumulative sums.

use std::path::Path;
use std::sync::Arc;

use arrow_array::{ArrayRef, Float64Array, Int64Array, RecordBatch, UInt32Array};
use nalgebra::{UnitQuaternion, Vector3};
use serde::Serialize;

use super::pass::{Cursor, EncoderBatch, ImuBatch, ModeInputs, Pass, TABLES};
use super::{
    base_mount, dataset_inputs, dataset_meta, lever_arm, nav_units, resolve_initial, NavRow, NavSink, OutputClock,
    ReplayConfig, ReplayError, NAV_FLAG_AVERAGED, NAV_FLAG_B_MISSING, NAV_FLAG_FALLBACK,
};
use crate::dataset::{TableOutput, TableWriter};
use crate::fusion::{
    choose, BodyFrame, BodyStep, Cumulative, EstimateUse, Handover, JointConfig, LeverArm, LeverArmMode, Stationarity,
};
use crate::nav::attitude::q_of_euler;
use crate::nav::mech::{Mechanizer, Pva};
use crate::qc::flags;

type Inc = ([f64; 3], [f64; 3]);

/// One interval of A's grid with both systems' data.
struct GridEpoch {
    t: i64,
    tp: i64,
    a: Inc,
    /// B's increments over the same interval; None where B does not cover it.
    b: Option<Inc>,
    still: [bool; 2],
    still_for: [i64; 2],
    angle: [f64; 2],
}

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

/// The next encoder sample of a cursor without moving past it.
#[inline]
fn peek_encoder(c: &mut Cursor<EncoderBatch>) -> Result<Option<(i64, f64)>, ReplayError> {
    Ok(c.current()?.map(|(b, i)| (b.t_ns.values()[i], b.angle_rad.values()[i])))
}

/// Both systems' tables, read in step: encoders (with look-ahead) into the stationarity
/// tests, B's increments into the cumulative resampler, one [`GridEpoch`] per A interval.
struct Feed {
    imu_a: Cursor<ImuBatch>,
    imu_b: Cursor<ImuBatch>,
    enc: [Cursor<EncoderBatch>; 2],
    off: [i64; 2],
    still: [Stationarity; 2],
    angle: [f64; 2],
    ahead: [std::collections::VecDeque<(i64, f64)>; 2],
    look_ns: i64,
    cum_b: Cumulative,
    t0: i64,
    max_dt_ns: i64,
    prev_t: Option<i64>,
}

impl Feed {
    fn new(
        dataset: &Path,
        inputs: &mut ModeInputs,
        joint: &JointConfig,
        t0: i64,
        clock_offset_b_ns: i64,
        max_dt_ns: i64,
    ) -> Result<Self, ReplayError> {
        let path = |k: usize| dataset.join(TABLES[k]);
        let missing = || ReplayError::Config("joint replay: tables not subscribed".into());
        let [ia, ib] = [inputs.imu[0].take(), inputs.imu[1].take()];
        let [ea, eb] = [inputs.encoder[0].take(), inputs.encoder[1].take()];
        Ok(Self {
            imu_a: Cursor::new(ia.ok_or_else(missing)?, &path(0)),
            imu_b: Cursor::new(ib.ok_or_else(missing)?, &path(1)),
            enc: [Cursor::new(ea.ok_or_else(missing)?, &path(2)), Cursor::new(eb.ok_or_else(missing)?, &path(3))],
            off: [0, clock_offset_b_ns],
            still: [Stationarity::new(joint), Stationarity::new(joint)],
            angle: [f64::NAN; 2],
            ahead: Default::default(),
            look_ns: (joint.lookahead_s * 1e9).round() as i64,
            cum_b: Cumulative::default(),
            t0,
            max_dt_ns,
            prev_t: None,
        })
    }

    fn next(&mut self) -> Result<Option<GridEpoch>, ReplayError> {
        while let Some((t, (dth_a, dv_a), fl)) = pop_imu(&mut self.imu_a)? {
            if fl & flags::DUPLICATE != 0 {
                continue;
            }
            // Encoders up to t + look-ahead into the stationarity test (B's stamps moved onto
            // A's clock); the angle used is the last sample at or before t.
            for k in 0..2 {
                while let Some((te, a)) = peek_encoder(&mut self.enc[k])? {
                    let te = te - self.off[k];
                    if te > t + self.look_ns {
                        break;
                    }
                    self.still[k].push(te, a);
                    self.ahead[k].push_back((te, a));
                    self.enc[k].advance();
                }
                while self.ahead[k].front().is_some_and(|x| x.0 <= t) {
                    self.angle[k] = self.ahead[k].pop_front().map(|x| x.1).unwrap_or(self.angle[k]);
                }
            }
            // B's increments up to t.
            while self.cum_b.last_t().is_none_or(|lt| lt < t) {
                match pop_imu(&mut self.imu_b)? {
                    Some((tb, (g, a), f)) if f & flags::DUPLICATE == 0 => {
                        let tb = tb - self.off[1];
                        if self.cum_b.last_t().is_none() && tb > self.t0 && tb - self.t0 <= self.max_dt_ns {
                            // B's first sample follows the initial time: its interval starts there.
                            self.cum_b.anchor(self.t0);
                        }
                        self.cum_b.push(tb, g, a)
                    }
                    Some(_) => {}
                    None => break,
                }
            }
            // The interval of A's sample: (previous sample, t], starting at t0 for the first
            // sample after the initial time (as in the single-system replay).
            let tp = self.prev_t.replace(t).unwrap_or(self.t0);
            if t <= self.t0 {
                continue;
            }
            let tp = tp.max(self.t0);
            return Ok(Some(GridEpoch {
                t,
                tp,
                a: (dth_a, dv_a),
                b: self.cum_b.between(tp, t),
                still: [self.still[0].stationary(t), self.still[1].stationary(t)],
                still_for: [self.still[0].still_for(t), self.still[1].still_for(t)],
                angle: self.angle,
            }));
        }
        Ok(None)
    }
}

/// Released body-frame steps per batch handed to the mechanization thread, and batches queued.
const STEP_BATCH: usize = 4096;
const STEP_BATCHES_IN_FLIGHT: usize = 4;

/// Mechanizes the released steps; at output epochs writes a row naming the system of the last
/// step and the flags of every step since the previous row.
fn step_out(
    m: &mut Mechanizer,
    ready: &mut Vec<BodyStep<u32>>,
    sink: &mut NavSink,
    at_epoch: &mut impl FnMut(i64) -> bool,
    since: &mut u32,
) -> Result<(), ReplayError> {
    const NAMES: [&str; 3] = ["a", "b", "a+b"];
    for s in ready.drain(..) {
        m.step(s.t_ns, s.dth, s.dv)?;
        *since |= s.tag;
        if at_epoch(s.t_ns) {
            let mut row = NavRow::of(&m.pva);
            row.system = NAMES[s.sys.min(2)];
            row.flags = *since;
            sink.push(row)?;
            *since = 0;
        }
    }
    Ok(())
}

/// B's clock offset: as configured, else ingest's estimate from the common motion.
fn clock_offset(joint: &JointConfig, meta: &serde_json::Value) -> (i64, &'static str) {
    match (joint.clock_offset_b_ns, meta["clock_offset_b_vs_a"]["median_offset_b_minus_a_ns"].as_i64()) {
        (Some(c), _) => (c, "config"),
        (None, Some(e)) => (e, "ingest estimate"),
        (None, None) => (0, "none (no estimate in ingest.json)"),
    }
}

/// Lever arms of A and B as configured.
fn lever_arms(joint: &JointConfig, meta: &serde_json::Value) -> [[f64; 3]; 2] {
    match joint.lever_arm {
        LeverArmMode::Off => [[0.0; 3]; 2],
        LeverArmMode::Compensate => joint.lever_arm_m.unwrap_or([lever_arm(meta, "a"), lever_arm(meta, "b")]),
    }
}

/// Intervals each side of an epoch in the lever-arm rate estimate.
fn lever_half(joint: &JointConfig, meta: &serde_json::Value) -> usize {
    let dt = super::metadata_f64(meta, "imu_rate_hz", "a").map(|r| 1.0 / r).unwrap_or(0.005);
    ((joint.lever_arm_window_s / dt).round() as usize).max(1)
}

fn initial_time(cfg: &ReplayConfig, dataset: &Path) -> Result<(super::InitialState, i64), ReplayError> {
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

/// B's relative mounting and residual clock offset, estimated from the intervals in which
/// both systems are stationary: B's body-frame rate and specific force (lever-arm compensated,
/// on A's grid with the clock offset in use) against A's, least squares on
///   v_B − v_A = [v_A×] φ + v̇_A τ
/// (φ: small rotation, body frame, B's true mounting = exp([φ×]) × the log's; τ: B's samples
/// are the motion τ later than their stamps say, so the offset becomes offset − τ). Rates need
/// ship motion (a static base shows only the tilt, through gravity, and no τ); the turntable
/// positions average each IMU's own bias and installation errors out of the tilt. What cannot
/// be separated from a mounting rotation: the part of the two triads' installation errors that
/// is itself a rotation about the turntable axis (it survives the rotation averaging).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct AlignmentEstimate {
    /// φ, body frame (right, forward, up), arcsec.
    pub phi_arcsec: [f64; 3],
    /// 1σ from the residuals, arcsec.
    pub sigma_arcsec: [f64; 3],
    /// The clock offset the pass used (config or ingest's), and the refined one, ns.
    pub clock_offset_used_ns: i64,
    pub clock_offset_b_ns: i64,
    pub clock_sigma_ns: f64,
    pub intervals_used: u64,
    pub seconds_both_stationary: f64,
    /// The log's mounting of B (rotation vector, arcsec), which φ corrects.
    pub log_mounting_arcsec: [f64; 3],
}

const ARCSEC: f64 = std::f64::consts::PI / (180.0 * 3600.0);

type Pair = (BodyStep<bool>, BodyStep<bool>);

/// Normal equations of the alignment estimate; rows are added at the middle of three
/// consecutive both-stationary intervals (the rate derivative is their central difference).
#[derive(Default)]
struct AlignmentLs {
    n: nalgebra::Matrix4<f64>,
    rhs: nalgebra::Vector4<f64>,
    sdd: f64,
    eqs: u64,
    used: u64,
    secs: f64,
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
        let (wr, wf) = (MOUNT_RATE_NOISE_RADPS.powi(-2), MOUNT_FORCE_NOISE_MPS2.powi(-2));
        let v = |s: &BodyStep<bool>, rate: bool| Vector3::from(if rate { s.dth } else { s.dv }) / s.dt_s;
        for (rate, w) in [(true, wr), (false, wf)] {
            let va = v(&mid.0, rate);
            let d = v(&mid.1, rate) - va;
            let vdot = (v(&next.0, rate) - v(&prev.0, rate)) / span;
            let mut h = nalgebra::SMatrix::<f64, 3, 4>::zeros();
            h.fixed_view_mut::<3, 3>(0, 0).copy_from(&va.cross_matrix());
            h.set_column(3, &vdot);
            self.n += w * h.transpose() * h;
            self.rhs += w * h.transpose() * d;
            self.sdd += w * d.norm_squared();
            self.eqs += 3;
        }
        self.used += 1;
        self.secs += mid.0.dt_s;
    }
}

/// Estimates B's mounting and clock offset relative to A (one pass over both systems).
pub fn estimate_alignment(
    dataset: &Path,
    cfg: &ReplayConfig,
    joint: &JointConfig,
) -> Result<AlignmentEstimate, ReplayError> {
    let (_, meta) = dataset_meta(dataset);
    let (_, t0) = initial_time(cfg, dataset)?;
    let mounts = [base_mount(&meta, "a"), base_mount(&meta, "b")];
    let mut frames = mounts.map(BodyFrame::new);
    let arms = lever_arms(joint, &meta);
    let half = lever_half(joint, &meta);
    let mut la = [LeverArm::new(&[arms[0]], half), LeverArm::new(&[arms[1]], half)];
    let offset = clock_offset(joint, &meta).0;
    let mut pass = Pass::new(dataset);
    let mut inputs = subscribe(&mut pass);
    pass.start()?;
    let mut feed = Feed::new(dataset, &mut inputs, joint, t0, offset, cfg.mech().max_dt_ns)?;
    let mut ls = AlignmentLs::default();
    let (mut ra, mut rb) = (Vec::new(), Vec::new());
    while let Some(e) = feed.next()? {
        let Some(b) = e.b else { continue };
        let both = e.still[0] && e.still[1];
        let dt = (e.t - e.tp) as f64 * 1e-9;
        for (k, inc) in [(0usize, e.a), (1, b)] {
            let (th, dv) = frames[k].apply(e.angle[k], inc.0, inc.1);
            let out = if k == 0 { &mut ra } else { &mut rb };
            la[k].push(BodyStep { t_ns: e.t, dt_s: dt, dth: th, dv, sys: 0, tag: both }, out);
        }
        ra.drain(..).zip(rb.drain(..)).for_each(|p| ls.add(p));
    }
    la[0].flush(&mut ra);
    la[1].flush(&mut rb);
    ra.drain(..).zip(rb.drain(..)).for_each(|p| ls.add(p));
    let (used, secs) = (ls.used, ls.secs);
    let inv = ls.n.try_inverse().filter(|_| used > 10).ok_or_else(|| {
        ReplayError::Config(format!(
            "mounting/clock estimate: {used} intervals with both systems stationary ({secs:.1} s): not enough (or no ship motion) to estimate"
        ))
    })?;
    let x = inv * ls.rhs;
    let rss = (ls.sdd - 2.0 * x.dot(&ls.rhs) + (x.transpose() * ls.n * x)[0]).max(0.0);
    let s2 = rss / (ls.eqs.saturating_sub(4).max(1)) as f64;
    let sd = |i: usize| (inv[(i, i)] * s2).sqrt();
    let lm = mounts[1].scaled_axis();
    Ok(AlignmentEstimate {
        phi_arcsec: [x[0] / ARCSEC, x[1] / ARCSEC, x[2] / ARCSEC],
        sigma_arcsec: [sd(0) / ARCSEC, sd(1) / ARCSEC, sd(2) / ARCSEC],
        clock_offset_used_ns: offset,
        clock_offset_b_ns: offset - (x[3] * 1e9).round() as i64,
        clock_sigma_ns: sd(3) * 1e9,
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
    /// B's clock offset used, ns, and where it came from.
    pub clock_offset_b_ns: i64,
    pub clock_offset_source: String,
    /// The mounting and clock estimate (`joint.estimate = "report"` or `"apply"`).
    pub alignment: Option<AlignmentEstimate>,
    /// `<nav stem>.estimates.json`, when estimated.
    pub estimates_output: Option<String>,
}

/// The mounting and clock estimate when `joint.estimate` asks for one (its own pass over both
/// systems, before the replay's).
pub(super) fn estimate_if_configured(
    dataset: &Path,
    cfg: &ReplayConfig,
    joint: &JointConfig,
) -> Result<Option<AlignmentEstimate>, ReplayError> {
    match joint.estimate {
        EstimateUse::None => Ok(None),
        EstimateUse::Report | EstimateUse::Apply => estimate_alignment(dataset, cfg, joint).map(Some),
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
    let alignment = estimate_if_configured(dataset, cfg, joint)?;
    let mut pass = Pass::new(dataset);
    let inputs = subscribe(&mut pass);
    pass.start()?;
    run_with(dataset, cfg, joint, out, inputs, alignment)
}

/// The joint replay on the tables of `inputs`, with the estimate made beforehand (if any).
pub(super) fn run_with(
    dataset: &Path,
    cfg: &ReplayConfig,
    joint: &JointConfig,
    out: &Path,
    mut inputs: ModeInputs,
    alignment: Option<AlignmentEstimate>,
) -> Result<JointReport, ReplayError> {
    let (time_scale, meta) = dataset_meta(dataset);
    let (init, t0) = initial_time(cfg, dataset)?;
    let mut mounts = [base_mount(&meta, "a"), base_mount(&meta, "b")];
    let (mut clock_offset, mut clock_source) = clock_offset(joint, &meta);
    if let (Some(est), EstimateUse::Apply) = (&alignment, joint.estimate) {
        let p = est.phi_arcsec.map(|x| x * ARCSEC);
        mounts[1] = UnitQuaternion::from_scaled_axis(Vector3::new(p[0], p[1], p[2])) * mounts[1];
        clock_offset = est.clock_offset_b_ns;
        clock_source = "estimated from the both-stationary intervals";
    }
    let mut frames = mounts.map(BodyFrame::new);
    let arms = lever_arms(joint, &meta);
    let mean_arm = [0, 1, 2].map(|k| 0.5 * (arms[0][k] + arms[1][k]));
    let half = lever_half(joint, &meta);
    let mut lever = LeverArm::new(&[arms[0], arms[1], mean_arm], half);
    let mech = cfg.mech();
    let mut feed = Feed::new(dataset, &mut inputs, joint, t0, clock_offset, mech.max_dt_ns)?;
    let mut epochs = OutputClock::new(&cfg.output);
    let mut sink = NavSink::create(out, time_scale, "a")?;
    let q0 = q_of_euler(init.roll_deg.to_radians(), init.pitch_deg.to_radians(), init.heading_deg.to_radians());
    let pva = Pva {
        t_ns: t0,
        lat: init.lat_deg.to_radians(),
        lon: init.lon_deg.to_radians(),
        h: init.height_m,
        v_n: Vector3::from(init.v_enu_mps),
        q_nb: q0,
    };
    let mut m = Mechanizer::new(mech, pva);
    if epochs.due(t0) {
        sink.push(NavRow::of(&m.pva))?;
    }
    let mut active = 0usize;
    let (mut from, mut fallbacks, mut averaged) = ([0u64; 2], 0u64, 0u64);
    let mut handovers = Vec::new();
    let names = ["a", "b"];
    // The mechanization and the nav rows run on a thread of their own, fed with batches of the
    // released body-frame steps: the fusion (reading both systems, resampling, frames, lever
    // arms) is the other half of the work, so the two halves overlap.
    // Room for a batch plus what the lever-arm window releases at once.
    let (tx, rx) = crate::batches::batch_channel::<BodyStep<u32>>(STEP_BATCHES_IN_FLIGHT, 2 * STEP_BATCH);
    let (fused, mechanized) = std::thread::scope(|sc| {
        let mechanizer = std::thread::Builder::new().name("mechanize".into()).spawn_scoped(sc, move || {
            let mut since_output = 0u32;
            let mut at_epoch = |t: i64| epochs.due(t);
            while let Some(mut batch) = rx.recv() {
                step_out(&mut m, &mut batch, &mut sink, &mut at_epoch, &mut since_output)?;
                rx.recycle(batch);
            }
            Ok::<_, ReplayError>((m, sink))
        });
        let fused = (|| -> Result<(), ReplayError> {
            let mut ready = tx.empty();
            while let Some(e) = feed.next()? {
                let GridEpoch { t, tp, a: (dth_a, dv_a), b: inc_b, still: st, still_for, angle } = e;
                let mut row_flags = 0u32;
                let (next, fallback) = choose(active, st, still_for);
                if next != active {
                    handovers.push(Handover {
                        t_ns: t,
                        from: names[active],
                        to: names[next],
                        angle_from_rad: angle[active],
                        angle_to_rad: angle[next],
                        fallback,
                    });
                    active = next;
                }
                fallbacks += fallback as u64;
                let (dth, dv) = if active == 0 {
                    (dth_a, dv_a)
                } else {
                    match inc_b {
                        Some(x) => x,
                        None => {
                            // B does not cover this interval (its first sample, a gap): use A.
                            active = 0;
                            row_flags |= NAV_FLAG_B_MISSING;
                            (dth_a, dv_a)
                        }
                    }
                };
                from[active] += 1;
                if fallback {
                    row_flags |= NAV_FLAG_FALLBACK;
                }
                let (mut bth, mut bdv) = frames[active].apply(angle[active], dth, dv);
                let mut averaged_now = false;
                if joint.rule == crate::fusion::Rule::Average && st[0] && st[1] {
                    // Both stationary: the mean of the two body-frame increments.
                    let other = 1 - active;
                    let o = if other == 0 { Some((dth_a, dv_a)) } else { inc_b };
                    if let Some((oth, odv)) = o {
                        let (b2, v2) = frames[other].apply(angle[other], oth, odv);
                        for i in 0..3 {
                            bth[i] = 0.5 * (bth[i] + b2[i]);
                            bdv[i] = 0.5 * (bdv[i] + v2[i]);
                        }
                        averaged += 1;
                        averaged_now = true;
                        row_flags |= NAV_FLAG_AVERAGED;
                    }
                }
                let sys = if averaged_now { 2 } else { active };
                lever.push(
                    BodyStep { t_ns: t, dt_s: (t - tp) as f64 * 1e-9, dth: bth, dv: bdv, sys, tag: row_flags },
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
            Ok(h) => h.join().unwrap_or_else(|_| Err(ReplayError::Config("the mechanization thread panicked".into()))),
            Err(e) => Err(ReplayError::Config(format!("starting the mechanization thread: {e}"))),
        };
        (fused, mechanized)
    });
    fused?;
    let (m, sink) = mechanized?;
    drop(feed);
    let joint_inputs = TABLES
        .iter()
        .map(|f| {
            let p = dataset.join(f);
            Ok(serde_json::json!({"path": p.display().to_string(), "sha256": inputs.sha256(&p)?}))
        })
        .collect::<Result<Vec<_>, ReplayError>>()?;
    let prov = serde_json::json!({
        "schema_version": crate::schema::tables::TABLE_SCHEMA_VERSION,
        "producer": "rinspipe",
        "producer_version": env!("CARGO_PKG_VERSION"),
        "stage": "replay",
        "mode": "joint",
        "rule": joint.rule,
        "averaged_epochs": averaged,
        "table": "nav",
        "time_scale": time_scale.name(),
        "frames": {"navigation": "ENU", "attitude": "of the ship body (right-forward-up); aerospace ZYX Euler angles, heading clockwise from true north"},
        "units": nav_units(),
        "inputs": joint_inputs,
        "dataset_inputs": dataset_inputs(&meta),
        "config": serde_json::to_value(cfg).unwrap_or_default(),
        "joint": serde_json::to_value(joint).unwrap_or_default(),
        "lever_arms_m": {"a": arms[0], "b": arms[1], "window_intervals_each_side": half},
        "estimate": {"use": joint.estimate, "alignment": alignment, "mounting_b_applied_rad": mounts[1].scaled_axis().as_slice()},
        "clock_offset_b_ns": {"value": clock_offset, "source": clock_source},
        "samples_from_a": from[0],
        "samples_from_b": from[1],
        "handovers": handovers.len(),
        "fallback_epochs": fallbacks,
    });
    let prov_text = serde_json::to_string(&prov).unwrap_or_default();
    let output = sink.finish(prov_text.clone())?;
    // `<nav stem>.handovers.parquet` beside the nav table.
    let stem = out.file_stem().and_then(|s| s.to_str()).unwrap_or("nav");
    let ho_path = out.with_file_name(format!("{stem}.handovers.parquet"));
    let mut w = TableWriter::create(&ho_path, &crate::schema::tables::HANDOVERS_TABLE, "handovers")?;
    {
        use arrow_array::StringArray;
        let h = &handovers;
        let finite = |x: f64| x.is_finite().then_some(x);
        let cols: Vec<ArrayRef> = vec![
            Arc::new(Int64Array::from_iter_values(h.iter().map(|x| x.t_ns))),
            Arc::new(StringArray::from_iter_values(h.iter().map(|x| x.from))),
            Arc::new(StringArray::from_iter_values(h.iter().map(|x| x.to))),
            Arc::new(Float64Array::from_iter(h.iter().map(|x| finite(x.angle_from_rad)))),
            Arc::new(Float64Array::from_iter(h.iter().map(|x| finite(x.angle_to_rad)))),
            Arc::new(UInt32Array::from_iter_values(h.iter().map(|x| x.fallback as u32))),
        ];
        let b = RecordBatch::try_new(crate::schema::tables::HANDOVERS_TABLE.arrow_schema(), cols)
            .expect("handover columns match their schema");
        w.write(b)?;
    }
    let handovers_output = w.finish(prov_text.replace("\"table\":\"nav\"", "\"table\":\"handovers\""))?;
    // `<nav stem>.estimates.json`: the estimates with what they were computed from and whether
    // they were applied.
    let estimates_output = match &alignment {
        Some(a) => {
            let p = out.with_file_name(format!("{stem}.estimates.json"));
            let v = serde_json::json!({
                "producer": "rinspipe",
                "producer_version": env!("CARGO_PKG_VERSION"),
                "stage": "replay",
                "table": "estimates",
                "dataset_inputs": dataset_inputs(&meta),
                "applied": joint.estimate == EstimateUse::Apply,
                "frames": {"phi": "small rotation of B's base, ship body frame (right, forward, up): true mounting = exp([phi x]) * log mounting"},
                "units": {"phi_arcsec": "arcsec", "sigma_arcsec": "arcsec", "clock_offset_b_ns": "ns (B's clock minus A's)", "clock_sigma_ns": "ns"},
                "alignment": a,
            });
            crate::dataset::atomic::write_atomic(&p, serde_json::to_string_pretty(&v).unwrap_or_default().as_bytes())
                .map_err(|e| ReplayError::Input { path: p.display().to_string(), what: e.to_string() })?;
            Some(p.display().to_string())
        }
        None => None,
    };
    Ok(JointReport {
        estimates_output,
        samples_integrated: m.steps,
        from_a: from[0],
        from_b: from[1],
        fallback_epochs: fallbacks,
        averaged_epochs: averaged,
        handovers,
        output,
        handovers_output,
        clock_offset_b_ns: clock_offset,
        clock_offset_source: clock_source.to_string(),
        alignment,
    })
}
