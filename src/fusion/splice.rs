//! The splice of the joint scheme as one pure component (sans-I/O, in the manner of the mcap
//! crate's reader): fed both systems' increments and encoder samples in time order, it yields
//! ship-body-frame steps on a common grid with their provenance. Every rule lives here:
//!
//! - **Grid**: epochs `t0 + n·grid_dt` on A's clock; each system's increments over a grid
//!   interval are the time-weighted parts of the samples that cover it (constant rate within a
//!   sample — the same as interpolating cumulative sums, without their loss of precision over
//!   days). A sample interval longer than `gap_factor` nominal intervals covers only its last
//!   nominal interval: the rest is a **gap**, never interpolated across.
//! - **B's clock**: offset plus linear drift (`ClockModel`), removed from B's stamps.
//! - **Stationarity** per turntable (`stationarity::Turntable`).
//! - **Body frame**: `Δθᵇ = M R_z(θ_mid) Δθᵖ − Δθ_enc M ẑ`, `Δvᵇ = M R_z(θ_mid) Δvᵖ`, θ at the
//!   interval's ends from the encoder (domain.md §5.4): a table that turns inside an interval
//!   (fallback, creep, hunting) never enters the ship attitude.
//! - **Choice**: the active system while it is still and has data; else the other if it is
//!   still and has data (a gap in the active system hands over at the gap's start); else the
//!   usable one still for longer (fallback, flagged); neither usable is an error naming the time.
//!   `average`: the mean of both while both are still.
//! - **Handover matching**: at a change of source the cumulative body-frame angle difference of
//!   the two systems over the preceding both-still window is fitted with a line; its residual at
//!   the handover is the part of the two systems' difference that changes fast — encoder noise
//!   and hunting misread at that instant, a residual clock offset times the ship rate — and is
//!   removed, so these do not random-walk the heading from handover to handover (with 1–2″ per
//!   handover, 4320 handovers in 72 h would be minutes of arc).

use std::collections::VecDeque;

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use super::stationarity::{StationarityConfig, Turntable};
use super::Rule;
use crate::nav::attitude::SinCosNear;

/// Step flags (the nav table's `flags` bits).
pub const FLAG_FALLBACK: u32 = 1;
pub const FLAG_AVERAGED: u32 = 2;
pub const FLAG_B_MISSING: u32 = 4;
pub const FLAG_A_MISSING: u32 = 8;
/// A change of source whose angle difference was matched.
pub const FLAG_MATCHED: u32 = 16;

/// B's clock minus A's: `offset_ns + drift_ppm·1e-6·(t − ref_ns)` (t on B's clock), plus a
/// tracked wander where one was estimated (`track`: knots linear between, the end slopes
/// beyond).
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize)]
pub struct ClockModel {
    pub offset_ns: i64,
    pub drift_ppm: f64,
    pub ref_ns: i64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub track: Option<std::sync::Arc<ClockKnots>>,
}

/// A piecewise-linear offset, ns, over B's clock: knots in time order.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct ClockKnots {
    pub t_ns: Vec<i64>,
    pub offset_ns: Vec<f64>,
    /// Slope before the first knot and after the last (fractional).
    pub end_slopes: [f64; 2],
}

impl ClockKnots {
    /// The offset at `t`, starting the knot search at `*hint` (stamps come in time order, so
    /// the search is a step or two).
    #[inline]
    fn at(&self, t: i64, hint: &mut usize) -> f64 {
        let k = &self.t_ns;
        let n = k.len();
        if n == 0 {
            return 0.0;
        }
        let mut i = (*hint).min(n);
        // i = the number of knots at or before t.
        if i > 0 && k[i - 1] > t || i < n && k[i] <= t {
            i = k.partition_point(|&x| x <= t);
        }
        *hint = i;
        if i == 0 {
            self.offset_ns[0] + self.end_slopes[0] * (t - k[0]) as f64
        } else if i == n {
            self.offset_ns[n - 1] + self.end_slopes[1] * (t - k[n - 1]) as f64
        } else {
            let (a, b) = (i - 1, i);
            self.offset_ns[a] + (self.offset_ns[b] - self.offset_ns[a]) * (t - k[a]) as f64 / (k[b] - k[a]) as f64
        }
    }
}

impl ClockModel {
    /// B's stamp on A's clock.
    pub fn to_common(&self, t_b: i64) -> i64 {
        self.to_common_from(t_b, &mut 0)
    }

    /// [`Self::to_common`] with a knot hint kept by a caller reading stamps in order.
    #[inline]
    pub fn to_common_from(&self, t_b: i64, hint: &mut usize) -> i64 {
        let mut drift = (t_b.saturating_sub(self.ref_ns)) as f64 * self.drift_ppm * 1e-6;
        if let Some(k) = &self.track {
            drift += k.at(t_b, hint);
        }
        t_b.saturating_sub(self.offset_ns).saturating_sub(round_i64(drift))
    }

    /// B's offset at `t_b`, ns (what [`Self::to_common`] takes off).
    pub fn offset_at(&self, t_b: i64) -> i64 {
        t_b - self.to_common(t_b)
    }

    /// A's time `t` on B's clock: [`Self::to_common`] inverted by fixed-point steps (the offset
    /// changes by ppm of itself between them: two steps leave under a nanosecond).
    pub fn from_common(&self, t: i64) -> i64 {
        let mut tb = t.saturating_add(self.offset_at(t));
        for _ in 0..2 {
            tb = t.saturating_add(self.offset_at(tb));
        }
        tb
    }
}

/// `x.round() as i64` without the libm call `f64::round` is on baseline x86-64 (no SSE4.1):
/// B's every stamp goes through it. Halves round away from zero, as `f64::round`.
#[inline]
fn round_i64(x: f64) -> i64 {
    // Below 2^52 the truncation and the fraction are exact; above it x is an integer.
    if x.abs() < 4_503_599_627_370_496.0 {
        let i = x as i64;
        let f = x - i as f64;
        i + (f >= 0.5) as i64 - (f <= -0.5) as i64
    } else {
        x as i64
    }
}

/// Everything the splice needs to know beforehand.
#[derive(Debug, Clone)]
pub struct SpliceConfig {
    pub rule: Rule,
    /// The first grid epoch (the initial state's time), A's clock.
    pub t0_ns: i64,
    pub grid_dt_ns: i64,
    /// Nominal sample interval of each system, ns.
    pub imu_dt_ns: [i64; 2],
    /// A sample interval longer than this many nominal intervals contains a gap.
    pub gap_factor: f64,
    /// body ← turntable base of each system.
    pub mounts: [UnitQuaternion<f64>; 2],
    pub clock_b: ClockModel,
    /// Added to each system's encoder stamps (its gyro's lag behind the encoder, ns): the
    /// encoder's angle at true t is what the gyro's samples stamped t + lag integrate up to.
    pub encoder_delay_ns: [i64; 2],
    pub turntable: [StationarityConfig; 2],
    /// Fit window of the handover matching, ns (0: no matching).
    pub match_window_ns: i64,
    /// Also hand out both systems' body-frame increments where both have data.
    pub pairs: bool,
}

type Inc = ([f64; 3], [f64; 3]);

/// One body-frame interval of the splice.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpliceStep {
    pub t_ns: i64,
    pub dt_s: f64,
    pub dth: [f64; 3],
    pub dv: [f64; 3],
    /// 0 = A, 1 = B, 2 = the mean of both.
    pub sys: usize,
    pub flags: u32,
    pub still: [bool; 2],
}

/// A change of the active system.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Handover {
    pub t_ns: i64,
    pub from: &'static str,
    pub to: &'static str,
    pub angle_from_rad: f64,
    pub angle_to_rad: f64,
    /// Neither system was still: the usable one still for longer was taken.
    pub fallback: bool,
    /// The system left had no data (a gap or its end).
    pub gap: bool,
    /// Body-frame angle removed by the matching, rad (0 when there was no both-still window).
    pub matched_rad: [f64; 3],
}

/// An input the splice waits for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    Imu(usize),
    Encoder(usize),
}

#[derive(Debug, Clone, PartialEq)]
pub enum Poll {
    Step(SpliceStep),
    /// Feed the next sample of this source, or say it has ended. IMU samples may be fed
    /// further ahead (they are only queued, and a run of them per request saves a poll per
    /// sample); encoder samples only as asked: the stationarity test's look-ahead is how far
    /// the encoder has been read.
    Need(Source),
    Done,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SpliceError {
    /// `next_ns`: where either system's data resumes after the interval (None: it does not in
    /// what has been read).
    #[error(
        "neither system has usable data for the interval ending at t_ns {t_ns} (data resumes at t_ns {next_ns:?})"
    )]
    BothMissing { t_ns: i64, next_ns: Option<i64> },
    #[error("system {sys}: IMU sample at t_ns {t_ns} is earlier than the one before ({prev_ns})")]
    Order { sys: char, t_ns: i64, prev_ns: i64 },
    #[error("system {sys}: non-finite increment at t_ns {t_ns}")]
    NonFinite { sys: char, t_ns: i64 },
}

const NAMES: [&str; 2] = ["a", "b"];

/// The index of the first element whose key is after `t` in a time-ordered deque: a short
/// scan from the front (where the splice's queries fall, the deques being trimmed to the
/// current interval), else a binary search.
#[inline]
pub(super) fn first_after<T>(d: &VecDeque<T>, t: i64, key: impl Fn(&T) -> i64) -> usize {
    let near = d.len().min(8);
    (0..near).find(|&j| key(&d[j]) > t).unwrap_or_else(|| d.partition_point(|x| key(x) <= t))
}

/// One system's IMU samples covering `(start, t]`.
#[derive(Debug, Clone)]
struct ImuStream {
    dt_ns: i64,
    gap_ns: i64,
    samples: VecDeque<(i64, i64, [f64; 3], [f64; 3])>,
    last_t: Option<i64>,
    ended: bool,
}

impl ImuStream {
    fn new(dt_ns: i64, gap_factor: f64) -> Self {
        let gap_ns = (dt_ns as f64 * gap_factor).round() as i64;
        Self { dt_ns, gap_ns, samples: VecDeque::new(), last_t: None, ended: false }
    }

    /// A sample; `t0`: the splice's first instant. The stream's first sample, when it follows
    /// t0 by no more than the gap threshold, covers (t0, t]: an IMU started with the recording
    /// integrates from there (the simulator's logs do; replays start at the log's start).
    fn push(&mut self, t: i64, dth: [f64; 3], dv: [f64; 3], t0: i64) {
        let start = match self.last_t {
            Some(p) if t - p <= self.gap_ns => p,
            None if t > t0 && t - t0 <= self.gap_ns => t0,
            _ => t - self.dt_ns,
        };
        self.samples.push_back((start, t, dth, dv));
        self.last_t = Some(t);
    }

    /// Increments over (a, b], or None where any of it is not covered.
    fn between(&self, a: i64, b: i64) -> Option<Inc> {
        let i = first_after(&self.samples, a, |s| s.1);
        let s = self.samples.get(i)?;
        if s.0 == a && s.1 == b {
            return Some((s.2, s.3));
        }
        let (mut th, mut v) = ([0.0; 3], [0.0; 3]);
        let mut covered = a;
        for s in self.samples.range(i..) {
            if s.0 > covered {
                return None;
            }
            let (lo, hi) = (covered.max(s.0), b.min(s.1));
            let w = (hi - lo) as f64 / (s.1 - s.0) as f64;
            for k in 0..3 {
                th[k] += w * s.2[k];
                v[k] += w * s.3[k];
            }
            covered = hi;
            if covered >= b {
                return Some((th, v));
            }
        }
        None
    }

    fn trim(&mut self, a: i64) {
        while self.samples.front().is_some_and(|s| s.1 <= a) {
            self.samples.pop_front();
        }
    }

    /// The next instant with data from `t` on (`t` itself when a sample ends there: a stream
    /// read only up to `t` may resume right after it).
    fn next_data(&self, t: i64) -> Option<i64> {
        self.samples.iter().find(|s| s.1 >= t).map(|s| s.0.max(t))
    }
}

/// body ← IMU rotation at a turntable angle, with sin/cos of small changes by series.
#[derive(Debug, Clone)]
struct Frame {
    mount: Matrix3<f64>,
    /// The mount is the identity (A's usually): its product is skipped.
    unmounted: bool,
    axis: Vector3<f64>,
    near: SinCosNear,
    cs_mid: (f64, f64),
    /// The last angle asked and its (cos, sin): a still table's angle repeats from interval
    /// to interval.
    last: (f64, (f64, f64)),
}

impl Frame {
    fn new(mount: &UnitQuaternion<f64>) -> Self {
        let m = *mount.to_rotation_matrix().matrix();
        Self {
            mount: m,
            unmounted: m == Matrix3::identity(),
            axis: m * Vector3::z(),
            near: SinCosNear::default(),
            cs_mid: (1.0, 0.0),
            last: (f64::NAN, (1.0, 0.0)),
        }
    }

    /// (cos θ, sin θ): the last answer again for the same θ (the series depends only on θ
    /// and the anchor, which only a different θ moves).
    #[inline]
    fn cos_sin(&mut self, theta: f64) -> (f64, f64) {
        if theta == self.last.0 {
            return self.last.1;
        }
        let (s, c) = self.near.get(theta);
        self.last = (theta, (c, s));
        (c, s)
    }

    /// Body-frame increments of an IMU whose table is at θ_a and θ_b at the interval's ends.
    fn apply(&mut self, th_a: f64, th_b: f64, inc: &Inc) -> Inc {
        let g = self.angle(th_a, th_b, &inc.0);
        let v = self.mounted(self.rz(&inc.1));
        (g, [v.x, v.y, v.z])
    }

    #[inline]
    fn mounted(&self, x: Vector3<f64>) -> Vector3<f64> {
        if self.unmounted {
            x
        } else {
            self.mount * x
        }
    }

    /// The angle increment alone (what the handover matcher needs of the other system).
    #[inline]
    fn angle(&mut self, th_a: f64, th_b: f64, dth: &[f64; 3]) -> [f64; 3] {
        self.cs_mid = self.cos_sin(0.5 * (th_a + th_b));
        let g = self.mounted(self.rz(dth)) - (th_b - th_a) * self.axis;
        [g.x, g.y, g.z]
    }

    /// R_z at the mid-interval angle of the last `angle` call.
    #[inline]
    fn rz(&self, x: &[f64; 3]) -> Vector3<f64> {
        let (c, s) = self.cs_mid;
        Vector3::new(c * x[0] - s * x[1], s * x[0] + c * x[1], x[2])
    }
}

/// A matching point: time, cumulative A − B angle, sway deviation.
type MatchPoint = (i64, [f64; 3], [f64; 3]);

/// The cumulative body-frame angle difference A − B over the current both-still run, with
/// the ship's sway deviation at each point (see [`Sway`]).
#[derive(Debug, Clone, Default)]
struct Matcher {
    pts: VecDeque<MatchPoint>,
    cum: [f64; 3],
}

/// Smallest sway deviation (RMS over the matching window, rad) worth a regressor: 20″, far
/// above what a static base's residual Earth rate and noise leave, far below a swaying ship's.
const SWAY_REGRESSOR_MIN_RAD: f64 = 1e-4;

impl Matcher {
    fn push(&mut self, t: i64, a: &[f64; 3], b: &[f64; 3], sway: [f64; 3], window_ns: i64) {
        for k in 0..3 {
            self.cum[k] += a[k] - b[k];
        }
        self.pts.push_back((t, self.cum, sway));
        while self.pts.front().is_some_and(|p| p.0 < t - window_ns) {
            self.pts.pop_front();
        }
    }

    fn clear(&mut self) {
        self.pts.clear();
        self.cum = [0.0; 3];
    }

    /// The fast part of the difference at the last point, per axis, once the run spans ≥ 1 s:
    /// its departure from the slow line (bias and mounting differences integrating), the line
    /// fitted together with the sway deviation as regressors where the ship sways. The two
    /// systems' relative misalignment times the sway angle oscillates with the sway; a line
    /// fitted alone over a window of one or two sway periods takes part of that oscillation
    /// in, differently at every handover, and what it leaves random-walks the attitude.
    fn residual(&self) -> Option<[f64; 3]> {
        let (first, last) = (self.pts.front()?, self.pts.back()?);
        if last.0 - first.0 < 1_000_000_000 || self.pts.len() < 10 {
            return None;
        }
        let n = self.pts.len() as f64;
        let x = |p: &MatchPoint| (p.0 - last.0) as f64 * 1e-9;
        // The regressors: 1, t, and each sway axis that moves enough over the window.
        let mean = |f: &dyn Fn(&MatchPoint) -> f64| self.pts.iter().map(f).sum::<f64>() / n;
        let sm = [0, 1, 2].map(|j| mean(&|p| p.2[j]));
        let axes: Vec<usize> =
            (0..3).filter(|&j| (mean(&|p| (p.2[j] - sm[j]).powi(2))).sqrt() > SWAY_REGRESSOR_MIN_RAD).collect();
        let line = fit_lines(self.series(), last.0);
        if axes.is_empty() {
            // A base that does not sway: the line alone.
            return Some(Self::line_residual(last, line));
        }
        let m = 2 + axes.len();
        let row = |p: &MatchPoint| {
            let mut r = [0.0; 5];
            r[0] = 1.0;
            r[1] = x(p);
            // Not centred: the deviation is from the long trend already, and the part of the
            // difference at the handover is C·s(t_h), not C·(s(t_h) − window mean).
            for (i, &j) in axes.iter().enumerate() {
                r[2 + i] = p.2[j];
            }
            r
        };
        let mut ata = nalgebra::DMatrix::<f64>::zeros(m, m);
        let mut aty = nalgebra::DMatrix::<f64>::zeros(m, 3);
        for p in &self.pts {
            let r = row(p);
            for i in 0..m {
                for j in 0..m {
                    ata[(i, j)] += r[i] * r[j];
                }
                for k in 0..3 {
                    aty[(i, k)] += r[i] * p.1[k];
                }
            }
        }
        // A prior on the coefficients (the relative misalignment, `MISALIGNMENT_PRIOR_RAD`)
        // against what the line alone leaves per point: where noise dominates the window (an
        // encoder's, or a sway too slow to tell from the line) the fit stays the line's.
        let spread = self.line_spread(last, line);
        let mut r = [0.0; 3];
        for k in 0..3 {
            let mut a = ata.clone();
            let ridge = spread[k] / (MISALIGNMENT_PRIOR_RAD * MISALIGNMENT_PRIOR_RAD);
            for i in 2..m {
                a[(i, i)] += ridge;
            }
            let coef = a.cholesky()?.solve(&aty.column(k));
            // The slow line at the last point (t = 0): the intercept.
            r[k] = last.1[k] - coef[0];
        }
        Some(r)
    }
}

/// Prior of the two systems' relative misalignment in the matching (1σ per element, rad):
/// 20″, two IMUs' misalignments of ~10″ each (domain.md §6.4) and what the mounting estimate
/// leaves.
const MISALIGNMENT_PRIOR_RAD: f64 = 1e-4;

/// Least-squares lines of three series against time: (x̄, ȳ per series, slope per series),
/// x in seconds from `t_ref`. One fit for the matcher's window and the sway trend.
fn fit_lines<'a, I>(pts: I, t_ref: i64) -> (f64, [f64; 3], [f64; 3])
where
    I: Iterator<Item = (i64, &'a [f64; 3])> + Clone,
{
    let n = pts.clone().count() as f64;
    let x = |t: i64| (t - t_ref) as f64 * 1e-9;
    let xm = pts.clone().map(|(t, _)| x(t)).sum::<f64>() / n;
    let sxx: f64 = pts.clone().map(|(t, _)| (x(t) - xm).powi(2)).sum();
    let ym = [0, 1, 2].map(|k| pts.clone().map(|(_, y)| y[k]).sum::<f64>() / n);
    let slope = [0, 1, 2].map(|k| pts.clone().map(|(t, y)| (x(t) - xm) * (y[k] - ym[k])).sum::<f64>() / sxx);
    (xm, ym, slope)
}

impl Matcher {
    /// The cumulative differences as (time, value) pairs.
    fn series(&self) -> impl Iterator<Item = (i64, &[f64; 3])> + Clone {
        self.pts.iter().map(|p| (p.0, &p.1))
    }

    /// Mean squared departure of the points from the line `fit_lines` fitted alone, per axis.
    fn line_spread(&self, last: &MatchPoint, (xm, ym, slope): (f64, [f64; 3], [f64; 3])) -> [f64; 3] {
        let n = self.pts.len() as f64;
        let x = |p: &MatchPoint| (p.0 - last.0) as f64 * 1e-9;
        [0, 1, 2].map(|k| self.pts.iter().map(|p| (p.1[k] - ym[k] - slope[k] * (x(p) - xm)).powi(2)).sum::<f64>() / n)
    }

    /// The last point's departure from a line `fit_lines` fitted with x = 0 there.
    fn line_residual(last: &MatchPoint, (xm, ym, slope): (f64, [f64; 3], [f64; 3])) -> [f64; 3] {
        // The line at the last point (x = 0).
        [0, 1, 2].map(|k| last.1[k] - (ym[k] - slope[k] * xm))
    }
}

/// The ship's sway deviation: the spliced body-frame angle accumulated since the start, less
/// its trailing 5-minute trend line (Earth rate and turns are slow; roll, pitch and yaw of the
/// hull, with periods of seconds, remain), sampled once a second for the trend.
#[derive(Debug, Clone, Default)]
struct Sway {
    phi: [f64; 3],
    trend: VecDeque<(i64, [f64; 3])>,
    line: Option<(i64, [f64; 3], [f64; 3])>,
}

const SWAY_TREND_NS: i64 = 300_000_000_000;
const SWAY_SAMPLE_NS: i64 = 1_000_000_000;

impl Sway {
    fn add(&mut self, t: i64, dth: &[f64; 3]) {
        for (p, d) in self.phi.iter_mut().zip(dth) {
            *p += d;
        }
        if self.trend.back().is_none_or(|b| t - b.0 >= SWAY_SAMPLE_NS) {
            self.trend.push_back((t, self.phi));
            while self.trend.front().is_some_and(|f| f.0 < t - SWAY_TREND_NS) {
                self.trend.pop_front();
            }
            self.line = self.fit();
        }
    }

    /// The trend line (t_ref, value at t_ref, slope per s) of the trailing samples.
    fn fit(&self) -> Option<(i64, [f64; 3], [f64; 3])> {
        let last = self.trend.back()?;
        if self.trend.len() < 3 {
            return None;
        }
        let (xm, ym, slope) = fit_lines(self.trend.iter().map(|p| (p.0, &p.1)), last.0);
        Some((last.0, [0, 1, 2].map(|k| ym[k] - slope[k] * xm), slope))
    }

    /// The deviation at `t` (zero before a trend exists).
    fn deviation(&self, t: i64) -> [f64; 3] {
        match self.line {
            Some((t0, at, slope)) => {
                let dt = (t - t0) as f64 * 1e-9;
                [0, 1, 2].map(|k| self.phi[k] - (at[k] + slope[k] * dt))
            }
            None => [0.0; 3],
        }
    }

    fn clear(&mut self) {
        *self = Self::default();
    }
}

/// The splice (see the module doc). Drive it with [`Splicer::poll`]: it says which input it
/// needs next, or hands out the next step.
pub struct Splicer {
    cfg: SpliceConfig,
    imu: [ImuStream; 2],
    tt: [Turntable; 2],
    frames: [Frame; 2],
    n: i64,
    active: usize,
    /// Weight of A in the previous step (1, ½ or 0): a change is a change of source.
    w_a: f64,
    matcher: Matcher,
    sway: Sway,
    handovers: Vec<Handover>,
    /// Each encoder's angle at the last grid epoch: the next interval starts from exactly it,
    /// so the table angles removed over a run of intervals telescope whatever the encoder
    /// samples that arrived in between.
    last_angle: [Option<(i64, f64)>; 2],
    /// Per system, for the current stop: angles from the window fit (decided once when the
    /// system becomes still, so a run of intervals never mixes the two estimates).
    fitted: [bool; 2],
    was_still: [bool; 2],
    /// The last step's body-frame increments of both systems (`SpliceConfig::pairs`).
    pair: Option<[Inc; 2]>,
    /// B's clock track's knot hints for the IMU's and the encoder's stamps.
    clock_hint: [usize; 2],
}

impl Splicer {
    pub fn new(cfg: SpliceConfig) -> Self {
        let g = cfg.gap_factor;
        Self {
            imu: [ImuStream::new(cfg.imu_dt_ns[0], g), ImuStream::new(cfg.imu_dt_ns[1], g)],
            tt: [Turntable::new(cfg.turntable[0]), Turntable::new(cfg.turntable[1])],
            frames: [Frame::new(&cfg.mounts[0]), Frame::new(&cfg.mounts[1])],
            n: 0,
            active: 0,
            w_a: 1.0,
            matcher: Matcher::default(),
            sway: Sway::default(),
            handovers: Vec::new(),
            last_angle: [None, None],
            fitted: [false, false],
            was_still: [false, false],
            pair: None,
            clock_hint: [0, 0],
            cfg,
        }
    }

    /// An IMU sample of system `sys` on its own clock.
    pub fn push_imu(&mut self, sys: usize, t_ns: i64, dth: [f64; 3], dv: [f64; 3]) -> Result<(), SpliceError> {
        let t = if sys == 1 { self.cfg.clock_b.to_common_from(t_ns, &mut self.clock_hint[0]) } else { t_ns };
        let letter = if sys == 0 { 'a' } else { 'b' };
        if !dth.iter().chain(&dv).all(|x| x.is_finite()) {
            return Err(SpliceError::NonFinite { sys: letter, t_ns });
        }
        match self.imu[sys].last_t {
            Some(p) if t == p => Ok(()),
            Some(p) if t < p => Err(SpliceError::Order { sys: letter, t_ns, prev_ns: p }),
            _ => {
                self.imu[sys].push(t, dth, dv, self.cfg.t0_ns);
                // Nothing ending before the current interval is used again: memory stays
                // bounded also when the replay starts hours into the log.
                self.imu[sys].trim(self.interval_start());
                Ok(())
            }
        }
    }

    /// An encoder sample of system `sys` on its own clock, with its logged status bits and
    /// commanded angle (0 and None where not logged).
    pub fn push_encoder(&mut self, sys: usize, t_ns: i64, angle_rad: f64, status: u32, commanded: Option<f64>) {
        let t = t_ns.saturating_add(self.cfg.encoder_delay_ns[sys]);
        let t = if sys == 1 { self.cfg.clock_b.to_common_from(t, &mut self.clock_hint[1]) } else { t };
        self.tt[sys].push(t, angle_rad, status, commanded);
        self.tt[sys].trim(self.interval_start());
    }

    /// The start of the next interval the splice hands out.
    fn interval_start(&self) -> i64 {
        self.cfg.t0_ns + self.n * self.cfg.grid_dt_ns
    }

    pub fn end(&mut self, s: Source) {
        match s {
            Source::Imu(k) => self.imu[k].ended = true,
            Source::Encoder(k) => self.tt[k].end(),
        }
    }

    /// Starts a new segment at `t0_ns` (A's clock) after neither system had data: the grid,
    /// the choice of system, the matching and the table angles start afresh there, as at the
    /// log's start; the samples before it are dropped (the shell re-initialises the navigation).
    pub fn restart_at(&mut self, t0_ns: i64) {
        self.cfg.t0_ns = t0_ns;
        self.n = 0;
        self.active = 0;
        self.w_a = 1.0;
        self.matcher.clear();
        self.sway.clear();
        self.last_angle = [None, None];
        self.fitted = [false; 2];
        self.was_still = [false; 2];
        self.pair = None;
        for k in 0..2 {
            self.imu[k].trim(t0_ns);
            self.tt[k].trim(t0_ns);
        }
    }

    /// Both systems' body-frame increments of the last step, where both had data
    /// (`SpliceConfig::pairs`; kept out of the step, which the hot path copies).
    pub fn pair(&self) -> Option<[Inc; 2]> {
        self.pair
    }

    pub fn handovers(&self) -> &[Handover] {
        &self.handovers
    }

    /// The encoder noise each turntable's stationarity test uses, rad.
    pub fn encoder_noise_rad(&self) -> [f64; 2] {
        [self.tt[0].noise_rad(), self.tt[1].noise_rad()]
    }

    /// The next step, or the input it needs first.
    #[inline]
    pub fn poll(&mut self) -> Result<Poll, SpliceError> {
        match self.need() {
            Some(s) => Ok(Poll::Need(s)),
            None => self.advance(),
        }
    }

    /// The input the next interval waits for (the path taken once per input sample: kept small).
    #[inline]
    fn need(&self) -> Option<Source> {
        let g = self.interval_start() + self.cfg.grid_dt_ns;
        // Of the inputs the interval waits for, the one furthest behind first: a shared pass
        // feeds every reader from bounded queues, so each reader must follow the log time on all
        // its tables — a replay starting hours into the log would otherwise read one table
        // hours ahead of the others and stall the pass.
        let mut first: Option<(i64, Source)> = None;
        let mut consider = |last: Option<i64>, s: Source| {
            let key = last.unwrap_or(i64::MIN);
            if first.is_none_or(|(b, _)| key < b) {
                first = Some((key, s));
            }
        };
        for k in 0..2 {
            if !self.imu[k].ended && self.imu[k].last_t.is_none_or(|l| l < g) {
                consider(self.imu[k].last_t, Source::Imu(k));
            }
        }
        for k in 0..2 {
            let lead = self.cfg.turntable[k].lead_ns();
            // At the start, until a first full window is judged, read as far as that takes: the
            // first choice of system then knows which table moves.
            let short = self.tt[k].last_t().is_none_or(|l| l < g + lead);
            if !self.tt[k].ended() && (short || (self.n == 0 && !self.tt[k].judged())) {
                consider(self.tt[k].last_t(), Source::Encoder(k));
            }
        }
        first.map(|f| f.1)
    }

    /// The next interval, all inputs for it being there.
    #[inline(never)]
    fn advance(&mut self) -> Result<Poll, SpliceError> {
        let a = self.interval_start();
        let g = a + self.cfg.grid_dt_ns;
        // Each system's increments and encoder reading over the interval, once per epoch.
        let mut inc: [Option<(Inc, f64, f64)>; 2] = [None, None];
        let mut still = [false; 2];
        let mut ends = [None; 2];
        for k in 0..2 {
            let raw = self.imu[k].between(a, g);
            let s = raw.is_some() && self.tt[k].covers(g) && self.tt[k].stationary(g);
            self.fitted[k] = match (s, self.was_still[k]) {
                (true, false) => self.tt[k].noise_dominated(),
                (true, true) => self.fitted[k],
                (false, _) => false,
            };
            self.was_still[k] = s;
            // The reading interpolated only where the fit does not stand in for it.
            let fit = if self.fitted[k] { self.tt[k].fitted_at(g) } else { None };
            ends[k] = fit.or_else(|| self.tt[k].angle_at(g));
            inc[k] = self.usable(k, a, raw, ends[k]);
            still[k] = s && inc[k].is_some();
        }
        if inc[0].is_none() && inc[1].is_none() {
            // Both streams ended and neither reaches the end of this interval: the log's end
            // (a last sample that covers part of it is not a gap).
            let last = self.imu.iter().filter_map(|s| s.last_t).max();
            if self.imu.iter().all(|s| s.ended) && last.is_none_or(|l| l < g) {
                return Ok(Poll::Done);
            }
            let next = [self.imu[0].next_data(g), self.imu[1].next_data(g)].into_iter().flatten().min();
            return Err(SpliceError::BothMissing { t_ns: g, next_ns: next });
        }
        let step = self.step(a, g, &inc, still);
        self.last_angle = [0, 1].map(|k| ends[k].map(|x| (g, x)));
        self.n += 1;
        for k in 0..2 {
            self.imu[k].trim(g);
            self.tt[k].trim(g);
        }
        Ok(Poll::Step(step))
    }

    /// A system's IMU increments `raw` and encoder angles over (a, g], when it has all three
    /// (the angle at `a` as the last interval ended, `end` at g).
    fn usable(&self, k: usize, a: i64, raw: Option<Inc>, end: Option<f64>) -> Option<(Inc, f64, f64)> {
        let inc = raw?;
        let start = match self.last_angle[k] {
            Some((t, x)) if t == a => x,
            _ => self.angle(k, a)?,
        };
        Some((inc, start, end?))
    }

    /// The table angle of system `k` at `t`: the window fit where the table stands and its
    /// encoder's error is mostly white noise (averaged over the window instead of entering each
    /// interval), else the interpolated reading (which follows hunting and moves).
    fn angle(&self, k: usize, t: i64) -> Option<f64> {
        self.fitted[k].then(|| self.tt[k].fitted_at(t)).flatten().or_else(|| self.tt[k].angle_at(t))
    }

    fn step(&mut self, a: i64, g: i64, inc: &[Option<(Inc, f64, f64)>; 2], still: [bool; 2]) -> SpliceStep {
        let mut flags = 0;
        for (k, f) in [FLAG_A_MISSING, FLAG_B_MISSING].into_iter().enumerate() {
            if inc[k].is_none() {
                flags |= f;
            }
        }
        let prev = self.active;
        let (next, fallback) = if still[prev] {
            (prev, false)
        } else if still[1 - prev] {
            (1 - prev, false)
        } else if inc[prev].is_some() && inc[1 - prev].is_some() {
            // A table not moving now first, then the one still for longer.
            let key = |k: usize| (!self.tt[k].moving(), self.tt[k].still_for(g));
            (if key(prev) >= key(1 - prev) { prev } else { 1 - prev }, true)
        } else {
            (if inc[prev].is_some() { prev } else { 1 - prev }, true)
        };
        if fallback {
            flags |= FLAG_FALLBACK;
        }
        let averaged = self.cfg.rule == Rule::Average && still[0] && still[1];
        // Both systems in full where both are used; the other one's angles only where the
        // matcher alone needs them (both still).
        let full_both = self.cfg.pairs || averaged;
        let mut body: [Option<Inc>; 2] = [None, None];
        for k in 0..2 {
            if let Some((x, tha, thb)) = &inc[k] {
                if k == next || full_both {
                    body[k] = Some(self.frames[k].apply(*tha, *thb, x));
                } else if still[0] && still[1] {
                    body[k] = Some((self.frames[k].angle(*tha, *thb, &x.0), [f64::NAN; 3]));
                }
            }
        }
        let (sys, w_a) = if averaged {
            flags |= FLAG_AVERAGED;
            (2, 0.5)
        } else {
            (next, if next == 0 { 1.0 } else { 0.0 })
        };
        let (mut dth, dv) = match (sys, &body) {
            (2, [Some(x), Some(y)]) => {
                ([0, 1, 2].map(|i| 0.5 * (x.0[i] + y.0[i])), [0, 1, 2].map(|i| 0.5 * (x.1[i] + y.1[i])))
            }
            (k, b) => b[k.min(1)].unwrap_or(([0.0; 3], [0.0; 3])),
        };
        // A change of source (or the first step): remove the fast part of the two systems'
        // difference; without a both-still window before it, replace each encoder's reading at
        // the change by its window fit (where the table is still), so its noise at that one
        // instant does not stay in the heading.
        let mut matched = [0.0; 3];
        let first = self.n == 0;
        if (w_a != self.w_a || first) && self.cfg.match_window_ns > 0 {
            let d = w_a - if first { w_a } else { self.w_a };
            match self.matcher.residual().filter(|_| !first) {
                Some(r) => {
                    for i in 0..3 {
                        matched[i] = d * r[i];
                    }
                }
                None => {
                    // Weight change of each system: into the new source, out of the old one.
                    let dw = if first { [w_a, 1.0 - w_a] } else { [d, -d] };
                    for (k, dwk) in dw.into_iter().enumerate() {
                        let raw = inc[k].as_ref().map(|x| x.1);
                        let use_fit = dwk != 0.0 && self.tt[k].noise_dominated();
                        // The trailing fit ends at `a`; before it exists (the log's start), the
                        // newest window's.
                        let fit = self.tt[k].fitted_at(a).or_else(|| self.tt[k].forward_fitted_at(a));
                        if let (Some(raw), Some(fit), true) = (raw, fit, use_fit) {
                            let axis = self.frames[k].axis;
                            for i in 0..3 {
                                matched[i] += dwk * (fit - raw) * axis[i];
                            }
                        }
                    }
                }
            }
            if matched != [0.0; 3] {
                for i in 0..3 {
                    dth[i] += matched[i];
                }
                flags |= FLAG_MATCHED;
            }
        }
        self.w_a = w_a;
        if next != prev {
            let angle = |k: usize| inc[k].as_ref().map_or(f64::NAN, |x| x.1);
            self.handovers.push(Handover {
                t_ns: a,
                from: NAMES[prev],
                to: NAMES[next],
                angle_from_rad: angle(prev),
                angle_to_rad: angle(next),
                fallback,
                gap: inc[prev].is_none(),
                matched_rad: matched,
            });
            self.active = next;
        }
        if self.cfg.match_window_ns > 0 {
            self.sway.add(g, &dth);
        }
        match (&body, still[0] && still[1]) {
            ([Some(x), Some(y)], true) if self.cfg.match_window_ns > 0 => {
                self.matcher.push(g, &x.0, &y.0, self.sway.deviation(g), self.cfg.match_window_ns)
            }
            _ => self.matcher.clear(),
        }
        self.pair = match (self.cfg.pairs, body) {
            (true, [Some(x), Some(y)]) => Some([x, y]),
            _ => None,
        };
        SpliceStep { t_ns: g, dt_s: (g - a) as f64 * 1e-9, dth, dv, sys, flags, still }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_matcher_removes_the_relative_misalignment_times_the_sway_not_a_window_dependent_part() {
        // Two systems whose body-frame rates differ by a bias (slow) and a relative
        // misalignment C times the sway rate (fast): the cumulative difference is
        // b·t + C·s(t). At each handover the fast part is C·s(t_h).
        let sway = |t: f64| {
            [
                0.08 * (std::f64::consts::TAU * t / 10.0 + 0.3).sin() + 0.03 * (std::f64::consts::TAU * t / 7.3).sin(),
                0.05 * (std::f64::consts::TAU * t / 8.1 + 1.0).sin(),
                0.0,
            ]
        };
        let c = [[0.0, 1e-4, 0.0], [-1e-4, 0.0, 0.0], [5e-5, 5e-5, 0.0]];
        let bias = [2e-9, -1e-9, 3e-9];
        let diff = |t: f64| {
            let s = sway(t);
            [0, 1, 2].map(|k| bias[k] * t + c[k][0] * s[0] + c[k][1] * s[1] + c[k][2] * s[2])
        };
        let (mut worst_new, mut worst_line, mut scale) = (0.0f64, 0.0f64, 0.0f64);
        for h in 0..20 {
            // Handovers at irregular sway phases, a 10 s both-still window before each.
            let t_h = 100.0 + 61.7 * h as f64;
            let mut m = Matcher::default();
            let n = 2000;
            let mut prev = diff(t_h - 10.0);
            for i in 1..=n {
                let t = t_h - 10.0 + 10.0 * i as f64 / n as f64;
                let d = diff(t);
                let inc = [0, 1, 2].map(|k| d[k] - prev[k]);
                prev = d;
                m.push((t * 1e9) as i64, &inc, &[0.0; 3], sway(t), 10_000_000_000);
            }
            let r = m.residual().unwrap();
            let last = m.pts.back().unwrap();
            let line = Matcher::line_residual(last, fit_lines(m.series(), last.0));
            let s = sway(t_h);
            for k in 0..3 {
                let want = c[k][0] * s[0] + c[k][1] * s[1];
                worst_new = worst_new.max((r[k] - want).abs());
                worst_line = worst_line.max((line[k] - want).abs());
                scale = scale.max(want.abs());
            }
        }
        eprintln!("fast part up to {scale:.2e} rad: error with the sway regressors {worst_new:.2e}, line alone {worst_line:.2e}");
        assert!(worst_new < 3e-2 * scale, "{worst_new:e} vs {scale:e}");
        assert!(worst_line > 0.1 * scale, "the line alone takes part of the sway in: {worst_line:e}");
    }

    #[test]
    fn round_i64_is_f64_round() {
        let mut rng = crate::sim::errors::Rng::new(3);
        let edge = [
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.5,
            -1.5,
            2.5,
            0.49999999999999994,
            -0.49999999999999994,
            4503599627370495.5,
            -4503599627370495.5,
            4503599627370496.0,
            9.3e18,
            -9.3e18,
            1e300,
            f64::NAN,
            f64::INFINITY,
            -f64::INFINITY,
        ];
        let random = (0..100_000).map(|k| rng.gauss() * 10f64.powi(k % 17));
        for x in edge.into_iter().chain(random) {
            assert_eq!(round_i64(x), x.round() as i64, "{x:e}");
        }
    }
    use crate::sim::errors::Rng;

    const AS: f64 = std::f64::consts::PI / 648_000.0;
    const DT: i64 = 5_000_000;

    /// The default joint configuration's splice at 200 Hz.
    fn cfg() -> SpliceConfig {
        let st = crate::fusion::JointConfig::default().stationarity(None);
        SpliceConfig {
            rule: Rule::Alternate,
            t0_ns: 0,
            grid_dt_ns: DT,
            imu_dt_ns: [DT, DT],
            gap_factor: 1.5,
            mounts: [UnitQuaternion::identity(); 2],
            clock_b: ClockModel::default(),
            encoder_delay_ns: [0, 0],
            turntable: [st; 2],
            match_window_ns: 10_000_000_000,
            pairs: false,
        }
    }

    /// A synthetic two-system world: ship yaw rate w(t) about body z and a specific force; each
    /// IMU on a table whose angle is `table(k, t)`; exact increments of each IMU (its samples at
    /// `phase + j·DT` on its own clock), encoders at 50 Hz with the given noise.
    #[derive(Clone)]
    struct World {
        ship_rate: fn(f64) -> f64,
        table: fn(usize, f64) -> f64,
        enc_noise_as: f64,
        drop: [Vec<(f64, f64)>; 2],
        phase_b_ns: i64,
        clock_b: ClockModel,
        end_s: f64,
        /// IMU samples fed per `Poll::Need` (the shell may feed them ahead).
        imu_run: usize,
    }

    /// The ship's yaw over (t1, t2] by Simpson's rule, and each IMU's z increment: ship yaw plus
    /// table turn (the IMU turns with both); the horizontal increments of a constant body-frame
    /// rate (1e-5, 2e-5) rad/s rotated into the turning IMU frame (second order).
    fn imu_inc(w: &World, k: usize, t1: f64, t2: f64) -> Inc {
        let yaw = |t1: f64, t2: f64| {
            (t2 - t1) / 6.0 * ((w.ship_rate)(t1) + 4.0 * (w.ship_rate)(0.5 * (t1 + t2)) + (w.ship_rate)(t2))
        };
        let th = |t: f64| (w.table)(k, t);
        let mid = th(0.5 * (t1 + t2));
        let (c, s) = (mid.cos(), mid.sin());
        let (bx, by) = (1e-5 * (t2 - t1), 2e-5 * (t2 - t1));
        let (fx, fy, fz) = (0.01 * (t2 - t1), -0.02 * (t2 - t1), 9.8 * (t2 - t1));
        // IMU ← body is R_z(−θ).
        ([c * bx + s * by, -s * bx + c * by, yaw(t1, t2) + th(t2) - th(t1)], [c * fx + s * fy, -s * fx + c * fy, fz])
    }

    /// Runs the splice over the world; returns the steps and the handovers.
    fn run(w: &World, cfg: SpliceConfig) -> Result<(Vec<SpliceStep>, Vec<Handover>), SpliceError> {
        run_restarting(w, cfg, &mut None)
    }

    /// `run`, restarting the splice where data resumes after both systems' data ended (the
    /// restart instants into `restarts`) instead of failing, when `restarts` is Some.
    fn run_restarting(
        w: &World,
        cfg: SpliceConfig,
        restarts: &mut Option<Vec<i64>>,
    ) -> Result<(Vec<SpliceStep>, Vec<Handover>), SpliceError> {
        let mut sp = Splicer::new(cfg);
        let mut rng = Rng::new(3);
        let mut next_imu = [1i64, 1];
        let mut next_enc = [0i64, 0];
        let end = (w.end_s * 1e9) as i64;
        let mut out = Vec::new();
        loop {
            let poll = match (sp.poll(), restarts.as_mut()) {
                (Err(SpliceError::BothMissing { next_ns: Some(t), .. }), Some(r)) => {
                    r.push(t);
                    sp.restart_at(t);
                    continue;
                }
                (p, _) => p?,
            };
            match poll {
                Poll::Step(s) => out.push(s),
                Poll::Done => break,
                Poll::Need(Source::Imu(k)) => {
                    let phase = if k == 1 { w.phase_b_ns } else { 0 };
                    let mut fed = 0;
                    while fed < w.imu_run {
                        let t_true = phase + next_imu[k] * DT;
                        next_imu[k] += 1;
                        if t_true > end {
                            sp.end(Source::Imu(k));
                            break;
                        }
                        let ts = t_true as f64 * 1e-9;
                        if w.drop[k].iter().any(|&(s, l)| ts > s && ts <= s + l) {
                            continue;
                        }
                        let inc = imu_inc(w, k, ts - DT as f64 * 1e-9, ts);
                        // B stamps on its own clock: true + offset + drift.
                        let stamp = if k == 1 {
                            t_true + w.clock_b.offset_ns + (t_true as f64 * w.clock_b.drift_ppm * 1e-6).round() as i64
                        } else {
                            t_true
                        };
                        sp.push_imu(k, stamp, inc.0, inc.1)?;
                        fed += 1;
                    }
                }
                Poll::Need(Source::Encoder(k)) => {
                    let t_true = next_enc[k] * 20_000_000;
                    next_enc[k] += 1;
                    if t_true > end + 2_000_000_000 {
                        sp.end(Source::Encoder(k));
                        continue;
                    }
                    let a = (w.table)(k, t_true as f64 * 1e-9) + w.enc_noise_as * AS * rng.gauss();
                    let stamp = if k == 1 {
                        t_true + w.clock_b.offset_ns + (t_true as f64 * w.clock_b.drift_ppm * 1e-6).round() as i64
                    } else {
                        t_true
                    };
                    sp.push_encoder(k, stamp, a, 0, None);
                }
            }
        }
        Ok((out, sp.handovers().to_vec()))
    }

    /// The joint slot timing in miniature: A turns 90° in 0 … 17 s of every 60 s slot pair,
    /// B in 30 … 47 s; both hunt ±2″ at 3 Hz and creep at 0.002 °/s.
    fn table(k: usize, t: f64) -> f64 {
        let start = if k == 0 { 0.0 } else { 30.0 };
        let cycle = ((t - start) / 60.0).floor();
        let tc = t - start - cycle * 60.0;
        let (m, _, _) = crate::sim::schedule::trapezoid(90f64.to_radians(), 6f64.to_radians(), 3f64.to_radians(), tc);
        let stops = cycle.max(0.0) * 90f64.to_radians() + if t < start { 0.0 } else { m };
        stops + 0.002f64.to_radians() * t + 2.0 * AS * (std::f64::consts::TAU * 3.0 * t + k as f64).sin()
    }

    fn world(noise: f64) -> World {
        World {
            ship_rate: |t| 2e-3 * (0.3 * t).sin(),
            table,
            enc_noise_as: noise,
            drop: [vec![], vec![]],
            phase_b_ns: 1_700_000,
            clock_b: ClockModel { offset_ns: 500_000, drift_ppm: 0.0, ref_ns: 0, track: None },
            end_s: 300.0,
            imu_run: 1,
        }
    }

    /// The spliced yaw against the ship's after the first minute, arcsec, relative to its
    /// mean error over 19 … 20 s: the largest |mean| over 1 s blocks (an encoder's own noise at an instant
    /// averages out; what handovers leave behind does not). The reference at 20 s leaves out
    /// the start-up, when neither guard time has passed and the moving table's encoder
    /// interpolation error at the first handover (up to ½·3 °/s²·(10 ms)² ≈ 0.5″ at 50 Hz) stays.
    fn yaw_error(steps: &[SpliceStep]) -> f64 {
        let (mut yaw, mut worst, mut block, mut n, mut at20) = (0.0, 0.0f64, 0.0, 0, 0.0);
        for s in steps {
            yaw += s.dth[2];
            let t = s.t_ns as f64 * 1e-9;
            let truth = -2e-3 / 0.3 * ((0.3 * t).cos() - 1.0);
            if s.t_ns > 19_000_000_000 && s.t_ns <= 20_000_000_000 {
                at20 += (yaw - truth) / 200.0;
            }
            let truth = truth + at20;
            if t > 60.0 {
                block += yaw - truth;
                n += 1;
                if n == 200 {
                    if std::env::var_os("SPLICE_DEBUG").is_some() && (block / n as f64).abs() / AS > worst {
                        eprintln!("t {t:.2}: {:.3}″", block / n as f64 / AS);
                    }
                    worst = worst.max((block / n as f64).abs() / AS);
                    (block, n) = (0.0, 0);
                }
            }
        }
        worst
    }

    fn cfg_b(w: &World) -> SpliceConfig {
        SpliceConfig { clock_b: w.clock_b.clone(), ..cfg() }
    }

    #[test]
    fn exact_encoders_splice_to_the_ship_motion_with_scheduled_handovers() {
        let w = world(0.0);
        let (steps, ho) = run(&w, cfg_b(&w)).unwrap();
        assert_eq!(steps.len(), 60_000);
        // Two handovers a minute after the first guard time, none a fallback.
        // Nine handovers after the first guard time (the log's end aside), none a fallback.
        let late: Vec<_> = ho.iter().filter(|h| h.t_ns > 25_000_000_000 && h.t_ns < 299_000_000_000).collect();
        assert!(late.len() == 9 && late.iter().all(|h| !h.fallback), "{ho:?}");
        let e = yaw_error(&steps);
        eprintln!("exact encoders: yaw error {e}″");
        assert!(e < 0.05, "yaw error {e}″");
        // Horizontal rate and specific force come out in the body frame.
        let s = steps[30_000];
        assert!((s.dth[0] / s.dt_s - 1e-5).abs() < 1e-9 && (s.dv[1] / s.dt_s + 0.02).abs() < 1e-7, "{s:?}");
    }

    #[test]
    fn imu_samples_fed_ahead_change_nothing() {
        // Noise, gaps in each system and in both at once, a new segment after the latter.
        let mut w = world(3.0);
        w.drop = [vec![(100.0, 2.0), (200.0, 60.0)], vec![(130.0, 0.1), (230.0, 10.0)]];
        let cfg = || SpliceConfig { clock_b: w.clock_b.clone(), ..cfg() };
        let (mut r1, mut r64) = (Some(Vec::new()), Some(Vec::new()));
        let one = run_restarting(&w, cfg(), &mut r1).unwrap();
        let ahead = run_restarting(&World { imu_run: 64, ..w.clone() }, cfg(), &mut r64).unwrap();
        assert_eq!(r1.as_ref().map(Vec::len), Some(1));
        assert_eq!((one.0.len(), one.1.len(), &r1), (ahead.0.len(), ahead.1.len(), &r64));
        assert!(one.0 == ahead.0, "steps differ");
        assert!(format!("{:?}", one.1) == format!("{:?}", ahead.1), "handovers differ");
    }

    #[test]
    fn noisy_encoders_neither_storm_nor_random_walk_the_heading() {
        let w = world(5.0);
        let (steps, ho) = run(&w, cfg_b(&w)).unwrap();
        let late: Vec<_> = ho.iter().filter(|h| h.t_ns > 25_000_000_000 && h.t_ns < 299_000_000_000).collect();
        assert!(late.len() == 9 && late.iter().all(|h| !h.fallback), "{ho:?}");
        let matched = yaw_error(&steps);
        // Without the matching too: a still table's angle is its stop fit, so a handover carries
        // the change of that fit's error over the active run (≲ 0.1″ here), not the encoders'
        // noise at two instants (with one-window fits: 7.4″ unmatched, 3.5″ matched).
        let (raw, _) = run(&w, SpliceConfig { match_window_ns: 0, ..cfg_b(&w) }).unwrap();
        let unmatched = yaw_error(&raw);
        eprintln!("5″ encoder noise, hunting, creep: yaw error {matched:.2}″ matched, {unmatched:.2}″ unmatched");
        assert!(matched < 3.3 && unmatched < 4.0, "{matched}″ matched, {unmatched}″ unmatched");
        assert!(late.iter().all(|h| h.matched_rad[2] != 0.0));
    }

    #[test]
    fn the_table_turning_inside_an_interval_never_enters_the_ship_attitude() {
        // Neither system ever still (both turn continuously, slowly): every step is a fallback,
        // and the table's own turn is removed, to second order in the interval.
        let mut w = world(0.0);
        w.table = |k, t| 0.3 * t + k as f64;
        w.end_s = 60.0;
        let (steps, _) = run(&w, cfg_b(&w)).unwrap();
        assert!(steps.iter().all(|s| s.flags & FLAG_FALLBACK != 0));
        let (mut yaw, mut worst) = (0.0, 0.0f64);
        for s in &steps {
            yaw += s.dth[2];
            let t = s.t_ns as f64 * 1e-9;
            worst = worst.max((yaw + 2e-3 / 0.3 * ((0.3 * t).cos() - 1.0)).abs());
        }
        assert!(worst / AS < 0.01, "table turn leaked: {}″", worst / AS);
        // The horizontal increments are the body's: second order in the interval.
        for s in &steps[100..] {
            assert!((s.dth[0] / s.dt_s - 1e-5).abs() < 1e-10 && (s.dth[1] / s.dt_s - 2e-5).abs() < 1e-10, "{s:?}");
        }
    }

    #[test]
    fn gaps_hand_over_at_their_start_and_are_never_interpolated() {
        for (len, sys) in [(0.1, 0usize), (2.0, 0), (60.0, 0), (0.1, 1), (2.0, 1), (60.0, 1)] {
            for start in [100.0, 119.99, 148.0] {
                let mut w = world(0.0);
                w.drop[sys] = vec![(start, len)];
                let (steps, ho) = run(&w, cfg_b(&w)).unwrap();
                assert_eq!(steps.len(), 60_000, "{len} s gap in {sys} at {start} s");
                let in_gap = |t: i64| {
                    let t = t as f64 * 1e-9;
                    t > start - 0.006 && t < start + len + 0.006
                };
                let missing = if sys == 0 { FLAG_A_MISSING } else { FLAG_B_MISSING };
                for s in &steps {
                    // (B's first sample starts 1.7 ms after t0; the log ends.)
                    let edge = s.t_ns < 10_000_000 || s.t_ns > 299_990_000_000;
                    if s.flags & missing != 0 && !edge {
                        assert!(in_gap(s.t_ns), "{s:?}");
                        assert_ne!(s.sys, sys, "the missing system is never used");
                    }
                }
                // A gap of seconds may force fallbacks onto a moving table: a handover from it keeps the
                // 50 Hz encoder's interpolation error where the rate profile has a kink (bounded, ≲ 0.3″).
                let e = yaw_error(&steps);
                assert!(
                    e < if len >= 2.0 { 0.6 } else { 0.05 },
                    "{len} s gap in {sys} at {start} s: yaw error {e}″ ({} handovers)",
                    ho.len()
                );
            }
        }
        // Both missing: an error naming the time.
        let mut w = world(0.0);
        w.drop = [vec![(100.0, 2.0)], vec![(101.0, 2.0)]];
        match run(&w, cfg_b(&w)) {
            Err(SpliceError::BothMissing { t_ns, next_ns }) => {
                assert!((t_ns - 101_000_000_000).abs() <= 10_000_000, "{t_ns}");
                assert!(next_ns.is_some());
            }
            other => panic!("{:?}", other.map(|x| x.0.len())),
        }
    }

    #[test]
    fn a_new_segment_starts_where_data_resumes_and_carries_nothing_across() {
        let mut w = world(0.0);
        w.drop = [vec![(100.0, 2.0)], vec![(101.0, 2.0)]];
        let mut restarts = Some(Vec::new());
        let (steps, _) = run_restarting(&w, cfg_b(&w), &mut restarts).unwrap();
        let r = restarts.unwrap();
        assert_eq!(r.len(), 1, "{r:?}");
        // A resumes at 102 s (its first sample after the gap ends 102.005 s).
        assert!((r[0] - 102_000_000_000).abs() <= 5_000_000, "{r:?}");
        let after: Vec<_> = steps.iter().filter(|s| s.t_ns > r[0]).collect();
        assert_eq!(after[0].t_ns, r[0] + DT, "the new grid starts at the restart");
        assert!(steps.iter().all(|s| s.t_ns <= 101_010_000_000 || s.t_ns > r[0]), "nothing inside the gap");
        // The ship's yaw over the new segment (exact encoders): to the truth's change.
        let truth = |t: f64| -2e-3 / 0.3 * ((0.3 * t).cos() - 1.0);
        let yaw: f64 = after.iter().map(|s| s.dth[2]).sum();
        let t_end = after.last().unwrap().t_ns as f64 * 1e-9;
        let e = (yaw - (truth(t_end) - truth(r[0] as f64 * 1e-9))) / AS;
        assert!(e.abs() < 0.5, "{e}″ over {} steps", after.len());
    }

    #[test]
    fn the_logs_end_is_not_a_gap() {
        // A ends on the grid, B's last sample covers part of the next interval only.
        for end in [300.0, 300.0021, 299.9989] {
            let w = World { end_s: end, ..world(0.0) };
            let (steps, _) = run(&w, cfg_b(&w)).unwrap();
            assert!(steps.len() >= 59_999, "{end}: {}", steps.len());
        }
    }

    #[test]
    fn b_clock_offset_and_drift_are_removed() {
        let mut w = world(0.0);
        w.clock_b = ClockModel { offset_ns: 2_000_000, drift_ppm: 5.0, ref_ns: 0, track: None };
        let (steps, _) = run(&w, cfg_b(&w)).unwrap();
        let e = yaw_error(&steps);
        assert!(e < 0.05, "{e}″");
        assert_eq!(
            ClockModel { offset_ns: 1000, drift_ppm: 1.0, ref_ns: 0, track: None }.to_common(1_000_000_000 + 1000),
            1_000_000_000 - 1000
        );
    }

    #[test]
    fn the_average_rule_means_both_while_both_are_still() {
        let w = world(0.0);
        let (steps, _) = run(&w, SpliceConfig { rule: Rule::Average, ..cfg_b(&w) }).unwrap();
        let n = steps.iter().filter(|s| s.sys == 2).count();
        // Both still 16 s of every 30 s slot (60 − 2 × (17 s move + 5 s guard) per minute).
        assert!(n > 13_000, "{n}");
        let e = yaw_error(&steps);
        assert!(e < 0.05, "{e}″");
    }
}
