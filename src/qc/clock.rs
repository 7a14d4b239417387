//! Clock offset of system B against system A from the common ship motion, and its track over
//! the log.
//!
//! Both IMUs sit on one rigid hull, so they see the same angular rate. The turntables turn each
//! IMU about body z, which leaves the magnitude of the horizontal rate |ω_xy| unchanged, so
//! |ω_xy|(t) of A and of B are the same signal up to noise and B's clock error. For selected
//! windows the offset τ maximising the correlation of s_A(t) with s_B(t + τ) is found on the
//! sample grid, then refined by a golden-section search with linear interpolation of s_B; its
//! σ follows from the peak's curvature and height. τ > 0 means B stamps an instant later than
//! A does (B's clock is ahead).
//!
//! A real oscillator's offset is no straight line (domain.md §5.6: frequency wander, a daily
//! temperature cycle, steps when a receiver re-locks), so the window estimates feed a
//! two-state (offset, frequency) Kalman filter with random-walk FM process noise, gated by χ²,
//! that detects steps as a run of rejections agreeing with each other, and a Rauch–Tung–Striebel
//! smoother (Rauch, Tung & Striebel 1965, AIAA J. 3(8)) gives the track a replay interpolates.
//! The offset is *unobservable* — no number at all — unless at least
//! [`MIN_CONSISTENT_WINDOWS`] window estimates agree on one track.

use serde::{Deserialize, Serialize};

/// Window length for one estimate, s.
pub const DEFAULT_WINDOW_S: f64 = 60.0;
/// Estimate on every n-th window (bounded cost on long logs) …
pub const DEFAULT_EVERY_NTH_WINDOW: u64 = 10;
/// … after the first this many, each estimated: a log of a few minutes still gets the
/// [`MIN_CONSISTENT_WINDOWS`] it needs to be observable.
pub const DENSE_START_WINDOWS: i64 = 10;
/// Largest offset searched, s.
pub const DEFAULT_MAX_LAG_S: f64 = 0.25;
/// Peak correlation below which the offset is not observable (e.g. a quiet static base).
pub const MIN_CORRELATION: f64 = 0.6;
/// Window estimates that must agree on one track (one segment between steps) before the
/// offset counts as observable: one window's peak can be a coincidence of noise, three on one
/// smooth clock are not (junk peaks scatter over the whole ±max-lag range).
pub const MIN_CONSISTENT_WINDOWS: usize = 3;
/// The tracking filter's random-walk FM: Allan deviation at 1 s. 1e-9 is a generous free-running
/// TCXO's (σ_y(1 h) = 6e-8; domain.md §5.6 puts a TCXO's σ_y at 1e-9–1e-10 at 1–100 s), so a
/// daily temperature cycle of ~1 ppm is followed, not gated out.
pub const DEFAULT_RWFM_ALLAN_1S: f64 = 1e-9;
/// σ added (in quadrature) to each window's noise-only σ, ns: the two IMUs' |ω_xy| differ beyond
/// their noise — each triad's misalignment times its own table's turn (10″ × 0.1 rad/s ≈ 5e-6
/// rad/s) and the hull's yaw, against a sway rate of ~0.05 rad/s — which moves a window's peak by
/// up to ~20 µs (measured on the bundled sample's sailing: 17, −3, 10, 20 µs with noise-only σ of
/// 2 µs). Without it one clean window's tiny σ would gate out the next.
pub const WINDOW_MODEL_SIGMA_NS: f64 = 20_000.0;
/// Prior σ of B's frequency against A's (fractional): a free-running TCXO is within ~10 ppm.
const FREQUENCY_PRIOR: f64 = 20e-6;
/// Innovation gate, σ (χ² with one degree of freedom: 3.5σ passes 99.95 % of good windows).
const GATE_SIGMA: f64 = 3.5;
/// Estimates kept in the report (the summary statistics use all of them).
const MAX_LISTED: usize = 1000;

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClockEstimate {
    pub window_start_ns: i64,
    pub offset_b_minus_a_ns: i64,
    /// 1σ of the window's estimate, ns: the correlation peak's (noise) and
    /// [`WINDOW_MODEL_SIGMA_NS`] in quadrature.
    pub sigma_ns: f64,
    pub correlation: f64,
    pub samples: usize,
    /// Taken into the track (false: gated out, or in a segment of too few windows).
    pub used: bool,
}

/// Whether B's clock could be estimated from the log.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ClockStatus {
    Observable,
    /// Not enough consistent windows: the summary gives no offset, and a replay none.
    #[default]
    Unobservable,
}

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClockSummary {
    pub method: String,
    pub status: ClockStatus,
    /// Why the offset is unobservable (None when observable).
    pub unobservable_reason: Option<String>,
    pub windows_tried: u64,
    /// Windows whose correlation peak was below [`MIN_CORRELATION`] or flat.
    pub windows_unobservable: u64,
    /// Window estimates made, and those the track did not take (gated, or in a segment of
    /// fewer than [`MIN_CONSISTENT_WINDOWS`]).
    pub estimates: u64,
    pub estimates_rejected: u64,
    /// Of the estimates the track took: median, median absolute deviation, extremes, ns.
    pub median_offset_b_minus_a_ns: Option<i64>,
    pub mad_ns: Option<i64>,
    pub min_offset_ns: Option<i64>,
    pub max_offset_ns: Option<i64>,
    /// The smoothed offset and frequency through the window estimates (None: unobservable).
    pub track: Option<ClockTrack>,
    pub listed: Vec<ClockEstimate>,
}

/// B's clock minus A's over the log: smoothed knots at the estimates' windows, linear between
/// them; beyond the ends the end knot's frequency carries on (the replay evaluates it as
/// `fusion::ClockKnots`, the one interpolation of it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClockTrack {
    pub knots: Vec<ClockKnot>,
    /// Steps detected between knots: the phase jumped between these two windows.
    pub steps: Vec<ClockStep>,
    /// The filter's random-walk FM (Allan deviation at 1 s).
    pub rwfm_allan_1s: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClockKnot {
    /// The window's middle, ns (B's clock and A's agree to the offset, far under a window).
    pub t_ns: i64,
    pub offset_ns: f64,
    pub sigma_ns: f64,
    /// B's frequency against A's, ppm.
    pub frequency_ppm: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClockStep {
    pub after_ns: i64,
    pub before_ns: i64,
    pub step_ns: f64,
}

/// One window's estimate as the tracker takes it: time, offset, σ (s).
#[derive(Debug, Clone, Copy)]
struct Obs {
    t_s: f64,
    x: f64,
    sigma: f64,
    /// Index into the estimator's list of estimates.
    i: usize,
}

/// A filter step kept for the smoother: predicted and updated state and covariance.
#[derive(Debug, Clone, Copy)]
struct Kept {
    obs: Obs,
    dt: f64,
    x_pred: [f64; 2],
    p_pred: [[f64; 2]; 2],
    x: [f64; 2],
    p: [[f64; 2]; 2],
}

type M2 = [[f64; 2]; 2];

fn mul(a: &M2, b: &M2) -> M2 {
    [
        [a[0][0] * b[0][0] + a[0][1] * b[1][0], a[0][0] * b[0][1] + a[0][1] * b[1][1]],
        [a[1][0] * b[0][0] + a[1][1] * b[1][0], a[1][0] * b[0][1] + a[1][1] * b[1][1]],
    ]
}

fn transpose(a: &M2) -> M2 {
    [[a[0][0], a[1][0]], [a[0][1], a[1][1]]]
}

fn inverse(a: &M2) -> Option<M2> {
    let det = a[0][0] * a[1][1] - a[0][1] * a[1][0];
    (det.abs() > 0.0 && det.is_finite()).then(|| [[a[1][1] / det, -a[0][1] / det], [-a[1][0] / det, a[0][0] / det]])
}

/// The two-state clock filter over one segment (between steps).
#[derive(Debug, Clone)]
struct Segment {
    kept: Vec<Kept>,
}

/// What the tracker ends with: the smoothed (observation, state, σ of the offset) of every
/// observation it kept, the steps, and the indices of those it rejected.
type Tracked = (Vec<(Obs, [f64; 2], f64)>, Vec<ClockStep>, Vec<usize>);

/// The tracker: filter forward with gating and step detection, then smooth each segment.
#[derive(Debug, Clone)]
struct Tracker {
    q: f64,
    segments: Vec<Segment>,
    /// Gated-out observations not yet explained (a step shows as a run of them that agree).
    pending: Vec<Obs>,
    steps: Vec<ClockStep>,
    rejected: Vec<usize>,
}

impl Tracker {
    fn new(rwfm_allan_1s: f64) -> Self {
        // σ_y²(τ) = qτ/3 for the frequency's Wiener part (Zucca & Tavella 2005, eq. 20).
        Self {
            q: 3.0 * rwfm_allan_1s * rwfm_allan_1s,
            segments: Vec::new(),
            pending: Vec::new(),
            steps: Vec::new(),
            rejected: Vec::new(),
        }
    }

    fn start(&mut self, o: Obs) {
        let p = [[o.sigma * o.sigma, 0.0], [0.0, FREQUENCY_PRIOR * FREQUENCY_PRIOR]];
        let k = Kept { obs: o, dt: 0.0, x_pred: [o.x, 0.0], p_pred: p, x: [o.x, 0.0], p };
        self.segments.push(Segment { kept: vec![k] });
    }

    /// Predicts the last kept state to `t_s`: (F, x, P).
    fn predict(&self, last: &Kept, t_s: f64) -> (f64, [f64; 2], M2) {
        let dt = t_s - last.obs.t_s;
        let f: M2 = [[1.0, dt], [0.0, 1.0]];
        let x = [last.x[0] + dt * last.x[1], last.x[1]];
        let fp = mul(&f, &last.p);
        let mut p = mul(&fp, &transpose(&f));
        let q = self.q;
        p[0][0] += q * dt * dt * dt / 3.0;
        p[0][1] += q * dt * dt / 2.0;
        p[1][0] += q * dt * dt / 2.0;
        p[1][1] += q * dt;
        (dt, x, p)
    }

    fn push(&mut self, o: Obs) {
        let Some(last) = self.segments.last().and_then(|s| s.kept.last()).copied() else {
            self.start(o);
            return;
        };
        let (dt, xp, pp) = self.predict(&last, o.t_s);
        let s = pp[0][0] + o.sigma * o.sigma;
        let nu = o.x - xp[0];
        if nu * nu > GATE_SIGMA * GATE_SIGMA * s {
            self.gated(o, &last);
            return;
        }
        // Observations gated out before this one, now that the track goes on: outliers.
        self.rejected.extend(self.pending.drain(..).map(|p| p.i));
        let k = [pp[0][0] / s, pp[1][0] / s];
        let x = [xp[0] + k[0] * nu, xp[1] + k[1] * nu];
        let p = [
            [(1.0 - k[0]) * pp[0][0], (1.0 - k[0]) * pp[0][1]],
            [pp[1][0] - k[1] * pp[0][0], pp[1][1] - k[1] * pp[0][1]],
        ];
        self.segments.last_mut().expect("a segment").kept.push(Kept { obs: o, dt, x_pred: xp, p_pred: pp, x, p });
    }

    /// An observation the track does not explain: an outlier, or with the one before it (both
    /// gated, agreeing with each other within their σ and the frequency's) a step. A segment of
    /// fewer than [`MIN_CONSISTENT_WINDOWS`] cannot lock the others out: a junk first window with
    /// one good one in its wide gate would give it a wrong frequency that no later pair agrees
    /// with; such a segment is dropped and the track starts again from this observation.
    fn gated(&mut self, o: Obs, last: &Kept) {
        let young = self.segments.last().is_some_and(|s| s.kept.len() < MIN_CONSISTENT_WINDOWS);
        if young {
            if let Some(seg) = self.segments.pop() {
                self.rejected.extend(seg.kept.iter().map(|k| k.obs.i));
            }
            self.rejected.extend(self.pending.drain(..).map(|p| p.i));
            self.start(o);
            return;
        }
        if let Some(prev) = self.pending.last().copied() {
            let dt = o.t_s - prev.t_s;
            let spread = (prev.sigma.powi(2) + o.sigma.powi(2) + (last.p[1][1] + self.q * dt) * dt * dt).sqrt();
            if (o.x - prev.x - last.x[1] * dt).abs() <= GATE_SIGMA * spread {
                let before = self.pending.drain(..).collect::<Vec<_>>();
                let first = before.len() - 1;
                self.rejected.extend(before[..first].iter().map(|p| p.i));
                let jump = before[first].x - (last.x[0] + last.x[1] * (before[first].t_s - last.obs.t_s));
                self.steps.push(ClockStep {
                    after_ns: (last.obs.t_s * 1e9).round() as i64,
                    before_ns: (before[first].t_s * 1e9).round() as i64,
                    step_ns: jump * 1e9,
                });
                // The new segment keeps the (mature) segment's frequency, with the random walk
                // since its last window: a re-lock steps the phase.
                let since = before[first].t_s - last.obs.t_s;
                self.start(before[first]);
                if let Some(seg) = self.segments.last_mut() {
                    seg.kept[0].x[1] = last.x[1];
                    seg.kept[0].p[1][1] = last.p[1][1] + self.q * since;
                }
                self.push(o);
                return;
            }
        }
        self.pending.push(o);
    }

    /// Smooths each segment of at least `min` observations; the rest are rejected.
    fn finish(mut self, min: usize) -> Tracked {
        self.rejected.extend(self.pending.drain(..).map(|p| p.i));
        let mut out = Vec::new();
        for seg in &self.segments {
            if seg.kept.len() < min {
                self.rejected.extend(seg.kept.iter().map(|k| k.obs.i));
                continue;
            }
            let n = seg.kept.len();
            let mut xs = seg.kept[n - 1].x;
            let mut ps = seg.kept[n - 1].p;
            let mut sm = vec![(seg.kept[n - 1].obs, xs, ps[0][0].max(0.0).sqrt())];
            for j in (0..n - 1).rev() {
                let (cur, next) = (&seg.kept[j], &seg.kept[j + 1]);
                let f: M2 = [[1.0, next.dt], [0.0, 1.0]];
                let Some(inv) = inverse(&next.p_pred) else {
                    // Nothing to smooth with: the filtered state from here back.
                    xs = cur.x;
                    ps = cur.p;
                    sm.push((cur.obs, xs, ps[0][0].max(0.0).sqrt()));
                    continue;
                };
                let c = mul(&mul(&cur.p, &transpose(&f)), &inv);
                let dx = [xs[0] - next.x_pred[0], xs[1] - next.x_pred[1]];
                xs = [cur.x[0] + c[0][0] * dx[0] + c[0][1] * dx[1], cur.x[1] + c[1][0] * dx[0] + c[1][1] * dx[1]];
                let dp = [
                    [ps[0][0] - next.p_pred[0][0], ps[0][1] - next.p_pred[0][1]],
                    [ps[1][0] - next.p_pred[1][0], ps[1][1] - next.p_pred[1][1]],
                ];
                let corr = mul(&mul(&c, &dp), &transpose(&c));
                ps = [
                    [cur.p[0][0] + corr[0][0], cur.p[0][1] + corr[0][1]],
                    [cur.p[1][0] + corr[1][0], cur.p[1][1] + corr[1][1]],
                ];
                sm.push((cur.obs, xs, ps[0][0].max(0.0).sqrt()));
            }
            sm.reverse();
            out.extend(sm);
        }
        // Steps between segments that were themselves dropped say nothing.
        let kept_t: Vec<i64> = out.iter().map(|o| (o.0.t_s * 1e9).round() as i64).collect();
        self.steps.retain(|s| kept_t.contains(&s.after_ns) && kept_t.contains(&s.before_ns));
        self.rejected.sort_unstable();
        (out, self.steps, self.rejected)
    }
}

#[derive(Default)]
struct Buf {
    idx: i64,
    s: Vec<(i64, f64)>,
}

pub struct ClockOffsetEstimator {
    window_ns: i64,
    every: u64,
    max_lag_ns: i64,
    rwfm_allan_1s: f64,
    cur: [Option<Buf>; 2],
    done: [Vec<Buf>; 2],
    /// Every estimate: (window middle, offset, σ), ns.
    all: Vec<(i64, f64, f64)>,
    first_idx: Option<i64>,
    scratch: Vec<(f64, f64, f64)>,
    pub summary: ClockSummary,
}

impl Default for ClockOffsetEstimator {
    fn default() -> Self {
        Self::new(DEFAULT_WINDOW_S, DEFAULT_EVERY_NTH_WINDOW, DEFAULT_MAX_LAG_S)
    }
}

impl ClockOffsetEstimator {
    pub fn new(window_s: f64, every: u64, max_lag_s: f64) -> Self {
        Self {
            window_ns: (window_s * 1e9) as i64,
            every: every.max(1),
            max_lag_ns: (max_lag_s * 1e9) as i64,
            rwfm_allan_1s: DEFAULT_RWFM_ALLAN_1S,
            cur: [None, None],
            done: [Vec::new(), Vec::new()],
            all: Vec::new(),
            first_idx: None,
            scratch: Vec::new(),
            summary: ClockSummary {
                method: "cross-correlation of |omega_xy| (A vs B), golden-section refined; two-state Kalman filter (random-walk FM) with step detection and RTS smoother".into(),
                ..Default::default()
            },
        }
    }

    /// The tracking filter's random-walk FM (Allan deviation at 1 s).
    pub fn with_rwfm(mut self, allan_1s: f64) -> Self {
        self.rwfm_allan_1s = allan_1s;
        self
    }

    /// Feeds one IMU sample of system `k` (0 = A, 1 = B) in time order; `dt_s` is its interval.
    pub fn push(&mut self, k: usize, t_ns: i64, dtheta: &[f64; 3], dt_s: f64) {
        if dt_s.is_nan() || dt_s <= 0.0 || !dtheta[0].is_finite() || !dtheta[1].is_finite() {
            return;
        }
        let idx = t_ns.div_euclid(self.window_ns);
        if self.cur[k].as_ref().is_some_and(|b| b.idx != idx) {
            if let Some(b) = self.cur[k].take() {
                self.done[k].push(b);
                self.try_pair();
            }
        }
        let first = *self.first_idx.get_or_insert(idx);
        if idx - first >= DENSE_START_WINDOWS && (idx - first).rem_euclid(self.every as i64) != 0 {
            return;
        }
        let b = self.cur[k].get_or_insert_with(|| Buf { idx, s: Vec::new() });
        b.s.push((t_ns, (dtheta[0] * dtheta[0] + dtheta[1] * dtheta[1]).sqrt() / dt_s));
    }

    fn try_pair(&mut self) {
        while let (Some(a), Some(b)) = (self.done[0].first(), self.done[1].first()) {
            if a.idx < b.idx {
                self.done[0].remove(0);
                continue;
            }
            if b.idx < a.idx {
                self.done[1].remove(0);
                continue;
            }
            let a = self.done[0].remove(0);
            let b = self.done[1].remove(0);
            self.estimate(&a, &b);
        }
        // Bound memory if one system is missing: keep a few windows only.
        for d in &mut self.done {
            while d.len() > 3 {
                d.remove(0);
            }
        }
    }

    fn estimate(&mut self, a: &Buf, b: &Buf) {
        if a.s.len() < 16 || b.s.len() < 16 {
            return;
        }
        self.summary.windows_tried += 1;
        let step = ((a.s[a.s.len() - 1].0 - a.s[0].0) / (a.s.len() as i64 - 1)).max(1);
        let n = self.max_lag_ns / step;
        let mut scratch = std::mem::take(&mut self.scratch);
        // The samples of A whose partner in B stays inside B's window at every lag searched
        // (the grid ±n steps, the refinement and the curvature one step further).
        let reach = (n + 3) * step;
        let a_range = (b.s[0].0 + reach, b.s[b.s.len() - 1].0 - reach);
        let noise_b = sample_noise_var(&b.s);
        let mut r = |tau: f64| correlation(&a.s, a_range, &b.s, noise_b, tau, &mut scratch);
        // Coarse search every 4th lag, then every lag around the best coarse one.
        let mut best = (f64::NEG_INFINITY, 0i64);
        let mut k = -n;
        while k <= n {
            let c = r((k * step) as f64);
            if c > best.0 {
                best = (c, k * step);
            }
            k += 4;
        }
        let centre = best.1 / step;
        for k in (centre - 3).max(-n)..=(centre + 3).min(n) {
            let c = r((k * step) as f64);
            if c > best.0 {
                best = (c, k * step);
            }
        }
        // Golden-section refinement in [τ − step, τ + step].
        let (mut lo, mut hi) = ((best.1 - step) as f64, (best.1 + step) as f64);
        let g = 0.618_033_988_75;
        let (mut x1, mut x2) = (hi - g * (hi - lo), lo + g * (hi - lo));
        let (mut f1, mut f2) = (r(x1), r(x2));
        // 25 steps shrink the bracket by 0.618^25 ≈ 6e-6 of a sample interval.
        for _ in 0..25 {
            if f1 > f2 {
                hi = x2;
                x2 = x1;
                f2 = f1;
                x1 = hi - g * (hi - lo);
                f1 = r(x1);
            } else {
                lo = x1;
                x1 = x2;
                f1 = f2;
                x2 = lo + g * (hi - lo);
                f2 = r(x2);
            }
        }
        let (tau, c) = if f1 > f2 { (x1, f1) } else { (x2, f2) };
        let (tau, c) = if c >= best.0 { (tau, c) } else { (best.1 as f64, best.0) };
        // σ of the delay from the peak (time-delay estimation, e.g. Quazi 1981, IEEE TASSP
        // 29(3)): var τ ≈ (1 − ρ²)/(N ρ κ), κ = −ρ''(τ) the peak's curvature, here from the
        // correlation one sample either side.
        let h = step as f64;
        let kappa = (2.0 * c - r(tau - h) - r(tau + h)) / (h * h);
        self.scratch = scratch;
        if c.is_nan() || c < MIN_CORRELATION || kappa.is_nan() || kappa <= 0.0 {
            self.summary.windows_unobservable += 1;
            return;
        }
        let noise_only = (1.0 - c * c).max(0.0) / (a.s.len() as f64 * c * kappa);
        let sigma_ns = (noise_only + WINDOW_MODEL_SIGMA_NS * WINDOW_MODEL_SIGMA_NS).sqrt();
        let off = tau.round() as i64;
        self.all.push((a.idx * self.window_ns + self.window_ns / 2, tau, sigma_ns));
        if self.summary.listed.len() < MAX_LISTED {
            self.summary.listed.push(ClockEstimate {
                window_start_ns: a.idx * self.window_ns,
                offset_b_minus_a_ns: off,
                sigma_ns,
                correlation: c,
                samples: a.s.len(),
                used: false,
            });
        }
    }

    /// Completes the last windows, the track and the summary statistics.
    pub fn finish(&mut self) {
        for k in 0..2 {
            if let Some(b) = self.cur[k].take() {
                self.done[k].push(b);
            }
        }
        self.try_pair();
        let s = &mut self.summary;
        s.estimates = self.all.len() as u64;
        let mut tr = Tracker::new(self.rwfm_allan_1s);
        for (i, &(t, x, sig)) in self.all.iter().enumerate() {
            tr.push(Obs { t_s: t as f64 * 1e-9, x: x * 1e-9, sigma: sig * 1e-9, i });
        }
        let (smoothed, steps, rejected) = tr.finish(MIN_CONSISTENT_WINDOWS);
        s.estimates_rejected = rejected.len() as u64;
        for o in &smoothed {
            if let Some(l) = s.listed.get_mut(o.0.i) {
                l.used = true;
            }
        }
        if smoothed.is_empty() {
            s.status = ClockStatus::Unobservable;
            s.unobservable_reason = Some(format!(
                "{} of {} windows had a correlation peak (≥ {MIN_CORRELATION}); fewer than {MIN_CONSISTENT_WINDOWS} of them agree on one clock",
                self.all.len(),
                s.windows_tried
            ));
            return;
        }
        s.status = ClockStatus::Observable;
        s.unobservable_reason = None;
        let mut v: Vec<i64> = smoothed.iter().map(|o| self.all[o.0.i].1.round() as i64).collect();
        v.sort_unstable();
        let med = v[v.len() / 2];
        let mut dev: Vec<i64> = v.iter().map(|x| (x - med).abs()).collect();
        dev.sort_unstable();
        s.median_offset_b_minus_a_ns = Some(med);
        s.mad_ns = Some(dev[dev.len() / 2]);
        s.min_offset_ns = v.first().copied();
        s.max_offset_ns = v.last().copied();
        s.track = Some(ClockTrack {
            knots: smoothed
                .iter()
                .map(|(o, x, sd)| ClockKnot {
                    t_ns: (o.t_s * 1e9).round() as i64,
                    offset_ns: x[0] * 1e9,
                    sigma_ns: sd * 1e9,
                    frequency_ppm: x[1] * 1e6,
                })
                .collect(),
            steps,
            rwfm_allan_1s: self.rwfm_allan_1s,
        });
    }
}

/// Pearson correlation of a(t) with b(t + tau), b linearly interpolated, over the samples of a
/// inside `a_range` (the caller keeps it inside b's span for every τ it asks, so one set of
/// samples counts at every lag: a sample entering or leaving at the edges would step the
/// correlation by ~1/N, far more than the peak's curvature over tens of µs).
///
/// Interpolating between two noisy samples averages their noise: a value at weight w has noise
/// variance (w² + (1−w)²)·σ², so the interpolated variance dips between samples and a
/// correlation normalised by it peaks there (by ±100 µs at 100 Hz with a tactical gyro's noise)
/// whatever the true lag. Each interpolated value's variance is therefore counted with the
/// noise it lost, 2w(1−w)·`noise_var_b` (B's sample noise, [`sample_noise_var`]).
///
/// Centred in two passes (the one-pass form's cancellation gave |c| > 1 on a near-constant
/// signal) and clamped to [−1, 1]; a signal constant to rounding carries no timing and gives 0.
/// `pairs` is scratch space.
fn correlation(
    a: &[(i64, f64)],
    a_range: (i64, i64),
    b: &[(i64, f64)],
    noise_var_b: f64,
    tau: f64,
    pairs: &mut Vec<(f64, f64, f64)>,
) -> f64 {
    let (b0, b1) = (b[0].0 as f64, b[b.len() - 1].0 as f64);
    pairs.clear();
    let mut j = 0usize;
    for &(t, x) in a {
        let tt = t as f64 + tau;
        if t < a_range.0 || t > a_range.1 || tt < b0 || tt > b1 {
            continue;
        }
        while j + 1 < b.len() && (b[j + 1].0 as f64) < tt {
            j += 1;
        }
        let (t0, y0) = b[j];
        let (t1, y1) = b[(j + 1).min(b.len() - 1)];
        let w = if t1 > t0 { ((tt - t0 as f64) / (t1 - t0) as f64).clamp(0.0, 1.0) } else { 0.0 };
        pairs.push((x, y0 + (y1 - y0) * w, w));
    }
    if pairs.len() < 8 {
        return f64::NEG_INFINITY;
    }
    let n = pairs.len() as f64;
    let (mx, my) = pairs.iter().fold((0.0, 0.0), |s, p| (s.0 + p.0, s.1 + p.1));
    let (mx, my) = (mx / n, my / n);
    let (mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0);
    for &(x, y, w) in pairs.iter() {
        let (dx, dy) = (x - mx, y - my);
        sxx += dx * dx;
        syy += dy * dy + 2.0 * w * (1.0 - w) * noise_var_b;
        sxy += dx * dy;
    }
    // Relative spread below 1e-12: rounding, not motion.
    if sxx <= 1e-24 * n * mx * mx || syy <= 1e-24 * n * my * my || sxx <= 0.0 || syy <= 0.0 {
        return 0.0;
    }
    (sxy / (sxx * syy).sqrt()).clamp(-1.0, 1.0)
}

/// White-noise variance of a window's samples from their second differences (6σ² for white
/// noise; a ship's motion sampled at tens of Hz adds little to them).
fn sample_noise_var(s: &[(i64, f64)]) -> f64 {
    if s.len() < 3 {
        return 0.0;
    }
    let d: Vec<f64> = s.windows(3).map(|w| w[2].1 - 2.0 * w[1].1 + w[0].1).collect();
    let m = d.iter().sum::<f64>() / d.len() as f64;
    d.iter().map(|x| (x - m).powi(2)).sum::<f64>() / d.len() as f64 / 6.0
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Window estimates of a clock 0.5 ms ahead drifting 1 ppm, every 10 min over 10 h, 3 µs
    /// scatter (σ given as 3 µs), two wild windows, and a −200 µs step at 5 h.
    fn points() -> Vec<Obs> {
        (0..60)
            .map(|k| {
                let t = k as f64 * 600.0;
                let wild = if k == 7 || k == 40 { 80e-6 } else { 0.0 };
                let step = if t >= 18_000.0 { -200e-6 } else { 0.0 };
                let x = 500e-6 + 1e-6 * t + [3e-6, -3e-6, 1e-6][k % 3] + wild + step;
                Obs { t_s: t, x, sigma: 3e-6, i: k }
            })
            .collect()
    }

    #[test]
    fn the_track_follows_offset_drift_and_a_step_past_bad_windows() {
        let mut tr = Tracker::new(1e-11);
        for o in points() {
            tr.push(o);
        }
        let (sm, steps, rejected) = tr.finish(MIN_CONSISTENT_WINDOWS);
        assert_eq!(rejected, vec![7, 40], "the wild windows, and nothing else");
        assert_eq!(steps.len(), 1, "{steps:?}");
        assert!((steps[0].step_ns + 200_000.0).abs() < 5_000.0, "{steps:?}");
        assert_eq!((steps[0].after_ns, steps[0].before_ns), (17_400_000_000_000, 18_000_000_000_000));
        for (o, x, sd) in &sm {
            let step = if o.t_s >= 18_000.0 { -200e-6 } else { 0.0 };
            let truth = 500e-6 + 1e-6 * o.t_s + step;
            assert!(
                (x[0] - truth).abs() < 4.0 * sd.max(1e-6),
                "t {} s: {:.2} µs off (σ {:.2} µs)",
                o.t_s,
                (x[0] - truth) * 1e6,
                sd * 1e6
            );
            assert!((x[1] - 1e-6).abs() < 0.05e-6, "frequency {} ppm", x[1] * 1e6);
        }
    }

    /// A junk first window and a good one inside its wide gate make a young segment with a
    /// wrong frequency; it must not lock the good windows after it out.
    #[test]
    fn a_junk_first_window_does_not_lock_out_the_track() {
        let mut tr = Tracker::new(1e-9);
        tr.push(Obs { t_s: 0.0, x: 0.0105, sigma: 2e-5, i: 0 });
        for k in 1..12 {
            let t = 600.0 * k as f64;
            tr.push(Obs { t_s: t, x: 0.001 + 1e-6 * t, sigma: 2e-5, i: k });
        }
        let (sm, _, rejected) = tr.finish(MIN_CONSISTENT_WINDOWS);
        assert!(rejected.contains(&0), "{rejected:?}");
        assert!(sm.len() >= 9, "{} of 11 good windows on the track ({rejected:?})", sm.len());
        for (o, x, _) in &sm {
            assert!((x[0] - (0.001 + 1e-6 * o.t_s)).abs() < 1e-4, "{o:?}: {x:?}");
        }
    }

    #[test]
    fn one_window_or_two_that_disagree_are_no_estimate() {
        let mut tr = Tracker::new(1e-9);
        tr.push(Obs { t_s: 0.0, x: 1e-3, sigma: 1e-6, i: 0 });
        let (sm, _, rejected) = tr.finish(MIN_CONSISTENT_WINDOWS);
        assert!(sm.is_empty());
        assert_eq!(rejected, vec![0]);
        // Junk peaks: far apart on the ±250 ms range, each with a small σ.
        let mut tr = Tracker::new(1e-9);
        for (i, x) in [-0.2, 0.13, -0.05, 0.21, 0.0].into_iter().enumerate() {
            tr.push(Obs { t_s: 600.0 * i as f64, x, sigma: 1e-5, i });
        }
        let (sm, _, rejected) = tr.finish(MIN_CONSISTENT_WINDOWS);
        assert!(sm.is_empty(), "{sm:?}");
        assert_eq!(rejected.len(), 5);
    }

    #[test]
    fn a_near_constant_signal_correlates_within_one_and_gives_no_offset() {
        // |ω_xy| of a still IMU on exact increments: the horizontal Earth rate, constant to
        // rounding; the one-pass variance made |c| > 1 of this.
        let w = 7.292115e-5 * 30f64.to_radians().cos();
        let a: Vec<(i64, f64)> = (0..12_000).map(|i| (i * 5_000_000, w * (1.0 + 1e-16 * (i % 3) as f64))).collect();
        let b: Vec<(i64, f64)> =
            (0..12_000).map(|i| (i * 5_000_000 + 1_700_000, w * (1.0 - 1e-16 * (i % 5) as f64))).collect();
        let mut scratch = Vec::new();
        for tau in [-2e8, -1e6, 0.0, 3e6, 2.4e8] {
            let c = correlation(&a, (i64::MIN, i64::MAX), &b, sample_noise_var(&b), tau, &mut scratch);
            assert!(c.abs() <= 1.0, "c = {c} at τ = {tau}");
            assert_eq!(c, 0.0, "rounding carries no timing");
        }
        let mut est = ClockOffsetEstimator::new(60.0, 1, 0.25);
        for i in 0..(600 * 200) {
            let t = i * 5_000_000i64;
            let d = [w * 0.005, 0.0, 0.0];
            est.push(0, t, &d, 0.005);
            est.push(1, t + 1_700_000, &d, 0.005);
        }
        est.finish();
        let s = &est.summary;
        assert_eq!(s.status, ClockStatus::Unobservable, "{s:?}");
        assert!(s.track.is_none() && s.median_offset_b_minus_a_ns.is_none());
        assert!(s.unobservable_reason.is_some());
    }

    /// Twenty seeds of 3 h at sea: B's clock 0.5 ms ahead, 1 ppm fast, wandering (random-walk
    /// FM, a temperature cycle) with a 300 µs step at 1.6 h — drawn by the simulator's clock
    /// model, which the tracker does not share (it knows neither the temperature cycle nor the
    /// step). Each smoothed knot must hold the truth within its 3σ (allowing the 0.27 % a
    /// Gaussian leaves beyond 3σ), and its σ must not be inflated past use.
    #[test]
    fn the_track_recovers_a_wandering_clock_within_its_sigma_over_20_seeds() {
        use crate::sim::clock::{ClockPath, ClockSpec};
        use crate::sim::errors::Rng;
        let spec = ClockSpec {
            rwfm_allan_1s: 1e-10,
            temperature_ppm: 0.3,
            temperature_period_s: 21_600.0,
            steps: vec![[5760.0, 300_000.0]],
        };
        let x_b = |c: &mut ClockPath, t: i64| 500_000.0 + 1e-6 * t as f64 + c.wander_ns(t);
        let (dt, seconds) = (10_000_000i64, 3 * 3600i64);
        let (mut z, mut beyond, mut steps_found) = (Vec::new(), 0usize, 0usize);
        for seed in 0..20u64 {
            let mut rng = Rng::new(seed);
            // Three sway components per axis with random phases, periods 6–12 s.
            let comp: Vec<(f64, f64, f64)> = (0..6)
                .map(|_| {
                    (
                        0.02 + 0.02 * rng.uniform(),
                        std::f64::consts::TAU / (6.0 + 6.0 * rng.uniform()),
                        std::f64::consts::TAU * rng.uniform(),
                    )
                })
                .collect();
            let rate = |t: f64| {
                let axis = |c: &[(f64, f64, f64)]| c.iter().map(|(a, w, p)| a * (w * t + p).sin()).sum::<f64>();
                [axis(&comp[..3]), axis(&comp[3..])]
            };
            let mut clock = ClockPath::new(&spec, seed);
            let mut est = ClockOffsetEstimator::new(60.0, 5, 0.25).with_rwfm(DEFAULT_RWFM_ALLAN_1S);
            let noise = 2e-5;
            for i in 1..(seconds * 100) {
                let t = i * dt;
                let w = rate(t as f64 * 1e-9);
                let d = |rng: &mut Rng, w: f64| (w + noise * rng.gauss()) * 0.01;
                est.push(0, t, &[d(&mut rng, w[0]), d(&mut rng, w[1]), 0.0], 0.01);
                let tb = t + x_b(&mut clock, t).round() as i64;
                est.push(1, tb, &[d(&mut rng, w[0]), d(&mut rng, w[1]), 0.0], 0.01);
            }
            est.finish();
            let s = &est.summary;
            assert_eq!(s.status, ClockStatus::Observable, "seed {seed}: {:?}", s.unobservable_reason);
            let tr = s.track.as_ref().unwrap();
            assert!(tr.knots.len() >= 30, "seed {seed}: {} knots of {} estimates", tr.knots.len(), s.estimates);
            // The step's size from one window against the prediction: within 4σ (~80 µs) of
            // 300 µs, and placed between the windows either side of 5760 s.
            steps_found += tr
                .steps
                .iter()
                .filter(|st| {
                    (st.step_ns - 300_000.0).abs() < 80_000.0
                        && st.after_ns < 5_760_000_000_000
                        && st.before_ns > 5_760_000_000_000
                })
                .count();
            let mut truth = ClockPath::new(&spec, seed);
            for k in &tr.knots {
                let e = (k.offset_ns - x_b(&mut truth, k.t_ns)) / k.sigma_ns;
                beyond += (e.abs() > 3.0) as usize;
                z.push(e);
            }
        }
        let rms = (z.iter().map(|e| e * e).sum::<f64>() / z.len() as f64).sqrt();
        eprintln!(
            "{} knots: RMS of error/σ {rms:.2}, {beyond} beyond 3σ, step found in {steps_found}/20 seeds",
            z.len()
        );
        assert!(beyond as f64 <= 0.01 * z.len() as f64, "{beyond} of {} knots beyond 3σ", z.len());
        assert!((0.3..=1.5).contains(&rms), "RMS of error/σ {rms}");
        assert_eq!(steps_found, 20, "the step is found in every seed");
    }

    /// Ship roll/pitch rates seen by two IMUs; B's clock runs `off` ns ahead.
    fn feed(est: &mut ClockOffsetEstimator, off_ns: i64, seconds: i64) {
        let dt = 5_000_000i64;
        let rate = |t: f64| {
            [
                0.05 * (2.0 * std::f64::consts::PI * t / 10.0).sin() + 0.01 * (t * 1.3).cos(),
                0.03 * (2.0 * std::f64::consts::PI * t / 8.0).cos(),
                0.0,
            ]
        };
        for i in 0..(seconds * 200) {
            let t = i * dt;
            let ts = t as f64 * 1e-9;
            let w = rate(ts);
            est.push(0, t, &[w[0] * 0.005, w[1] * 0.005, 0.0], 0.005);
            // B sees the same motion at the same true instant but stamps it t + off, with
            // another sample phase (1.7 ms).
            let tb = t + 1_700_000;
            let wb = rate(tb as f64 * 1e-9);
            est.push(1, tb + off_ns, &[wb[0] * 0.005, wb[1] * 0.005, 0.0], 0.005);
        }
        est.finish();
    }

    #[test]
    fn recovers_a_known_offset_to_microseconds() {
        let mut est = ClockOffsetEstimator::new(60.0, 1, 0.25);
        feed(&mut est, 1_000_000, 300);
        let s = &est.summary;
        assert!(s.estimates >= 3, "{s:?}");
        let med = s.median_offset_b_minus_a_ns.unwrap();
        assert!((med - 1_000_000).abs() < 20_000, "median {med} ns");
    }

    #[test]
    fn quiet_base_is_unobservable() {
        let mut est = ClockOffsetEstimator::new(60.0, 1, 0.25);
        // Independent sensor noise only: nothing common to correlate.
        let mut x = 0x1234_5678_9abc_def1u64;
        let mut noise = move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        for i in 0..(200 * 200) {
            let t = i * 5_000_000i64;
            est.push(0, t, &[1e-9 * noise(), 1e-9 * noise(), 0.0], 0.005);
            est.push(1, t, &[1e-9 * noise(), 1e-9 * noise(), 0.0], 0.005);
        }
        est.finish();
        assert_eq!(est.summary.estimates, 0);
    }
}
