//! Is a turntable standing still? Decided from its encoder the way real encoders allow: a
//! least-squares fit of angle and rate over a sliding window (not the difference of two
//! samples, which noise of a few arcseconds at 50–1000 Hz turns into rates far above any
//! threshold), hysteresis between a "moving" and a lower "still" rate, thresholds raised to a
//! multiple of the fitted rate's own noise (from the encoder noise measured during stops, or
//! learned from the fit residuals), and the logged status and commanded angle where present
//! (domain.md §5.4–5.5).
//!
//! A window's verdict belongs to its centre time, so a replay that has fed samples up to
//! `t + lookahead + window/2` knows the state up to `t + lookahead`: the samples just before a
//! move starts are never used.

use std::collections::VecDeque;

/// How a turntable's stationarity is decided.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StationarityConfig {
    /// Length of the fit window, ns.
    pub window_ns: i64,
    /// A moving table is still again below this fitted rate, rad/s.
    pub still_radps: f64,
    /// A still table is moving above this fitted rate, rad/s.
    pub moving_radps: f64,
    /// Both thresholds are at least this many σ of the fitted rate.
    pub noise_factor: f64,
    /// Encoder noise, rad (1σ per sample); `None`: learned from the residuals of still windows.
    pub noise_rad: Option<f64>,
    /// Still this long after the last motion before the data is used, ns.
    pub guard_ns: i64,
    /// No motion may be seen this far after an instant for it to count as still, ns.
    pub lookahead_ns: i64,
    /// Encoder samples further apart are a gap: the table's state there is unknown, ns.
    pub max_gap_ns: i64,
    /// A logged commanded angle further than this from the measured one means "not settled", rad.
    pub commanded_tol_rad: f64,
    /// Use the logged status (moving bit) and commanded angle.
    pub use_status: bool,
}

/// The logged status's "moving" bit (`schema::messages::turntable_status::MOVING`).
const STATUS_MOVING: u32 = 1;

impl StationarityConfig {
    /// How far beyond an instant the encoder must be known to decide it, ns.
    pub fn lead_ns(&self) -> i64 {
        self.lookahead_ns + self.window_ns / 2 + 1
    }
}

/// Running least-squares sums of (τ, angle) over the window, τ and angle relative to a base
/// that is moved forward (and the sums rebuilt) every window length, so the sums stay small.
#[derive(Debug, Clone, Default)]
struct Fit {
    pts: VecDeque<(i64, f64)>,
    base_t: i64,
    base_a: f64,
    n: f64,
    st: f64,
    stt: f64,
    sa: f64,
    sta: f64,
    saa: f64,
    /// The line (base_a + ȳ, slope, x̄) of the current sums, computed at the first query after
    /// a change: the splice asks at every grid epoch (200 Hz), the sums change at the encoder's
    /// rate, and the divisions are most of the query's cost.
    line: std::cell::Cell<Option<(f64, f64, f64)>>,
}

impl Fit {
    fn terms(&self, t: i64, a: f64) -> (f64, f64) {
        ((t - self.base_t) as f64 * 1e-9, a - self.base_a)
    }

    fn add(&mut self, t: i64, a: f64, sign: f64) {
        self.line.set(None);
        let (x, y) = self.terms(t, a);
        self.n += sign;
        self.st += sign * x;
        self.stt += sign * x * x;
        self.sa += sign * y;
        self.sta += sign * x * y;
        self.saa += sign * y * y;
    }

    fn clear(&mut self) {
        *self = Fit::default();
    }

    fn push(&mut self, t: i64, a: f64, window_ns: i64) {
        if self.pts.is_empty() {
            self.base_t = t;
            self.base_a = a;
        }
        self.pts.push_back((t, a));
        self.add(t, a, 1.0);
        while self.pts.front().is_some_and(|p| p.0 <= t - window_ns) {
            let (ot, oa) = self.pts.pop_front().unwrap_or((t, a));
            self.add(ot, oa, -1.0);
        }
        if t - self.base_t > 2 * window_ns {
            // Rebase on the oldest point and rebuild the sums.
            let (bt, ba) = self.pts[0];
            let pts = std::mem::take(&mut self.pts);
            *self = Fit { base_t: bt, base_a: ba, ..Default::default() };
            for &(pt, pa) in &pts {
                self.add(pt, pa, 1.0);
            }
            self.pts = pts;
        }
    }

    /// The fitted line at `t`.
    fn line_at(&self, t: i64) -> Option<f64> {
        if self.n < 3.0 {
            return None;
        }
        let (c, beta, xm) = match self.line.get() {
            Some(l) => l,
            None => {
                let sxx = self.stt - self.st * self.st / self.n;
                let beta = (self.sta - self.st * self.sa / self.n) / sxx;
                let (xm, ym) = (self.st / self.n, self.sa / self.n);
                // NaN (no line) where the window has no spread in time.
                let l = if sxx > 0.0 { (self.base_a + ym, beta, xm) } else { (f64::NAN, 0.0, 0.0) };
                self.line.set(Some(l));
                l
            }
        };
        let x = (t - self.base_t) as f64 * 1e-9;
        (!c.is_nan()).then_some(c + beta * (x - xm))
    }

    /// (rate rad/s, Σ(τ−τ̄)² s², residual variance rad²) of the window.
    fn rate(&self) -> Option<(f64, f64, f64)> {
        if self.n < 3.0 {
            return None;
        }
        let sxx = self.stt - self.st * self.st / self.n;
        if sxx <= 0.0 {
            return None;
        }
        let sxy = self.sta - self.st * self.sa / self.n;
        let syy = self.saa - self.sa * self.sa / self.n;
        let beta = sxy / sxx;
        let ssr = (syy - beta * sxy).max(0.0);
        Some((beta, sxx, ssr / (self.n - 2.0)))
    }
}

/// One turntable's encoder: stationarity and the angle at any instant it covers.
#[derive(Debug, Clone)]
pub struct Turntable {
    cfg: StationarityConfig,
    /// Samples kept for interpolation (oldest first).
    pts: VecDeque<(i64, f64)>,
    fit: Fit,
    moving: bool,
    /// Latest instant known to be moving (or unknown: the start, a gap, a flagged sample).
    last_motion_ns: Option<i64>,
    /// Learned encoder noise variance (rad²) and the windows behind it.
    noise_var: f64,
    noise_n: f64,
    ended: bool,
    /// A full window has been judged since the start or the last gap.
    judged: bool,
    /// White-noise variance from second differences of still samples (hunting hardly shows
    /// there), rad², and the samples behind it: tells noise from hunting in the fit residual.
    d2_var: f64,
    d2_n: f64,
    /// The angle fit: a window that trails the newest sample by half a window, so it ends at
    /// the instants the splice is deciding (samples wait in `pending` until then).
    afit: Fit,
    pending: VecDeque<(i64, f64)>,
    /// The stop fit: the same line over every sample of the current stop from a guard time
    /// after its last motion (at most `STOP_FIT_MAX_NS`), ending where `afit` ends. Its angle
    /// is the one a still table's increments are de-rotated with once it spans a window: each
    /// active run adds the change of the angle's error between its ends to the heading, and a
    /// stop-long fit's error is an order of magnitude below a one-window fit's.
    sfit: Fit,
    /// Whether `fitted_at` prefers the stop fit (always, but for the test that compares).
    use_sfit: bool,
}

/// Longest stop fit, ns: two minutes, several slots of any schedule in domain.md §3; keeps a
/// table that stays still for hours to a bounded window.
const STOP_FIT_MAX_NS: i64 = 120_000_000_000;

impl Turntable {
    pub fn new(cfg: StationarityConfig) -> Self {
        Self {
            cfg,
            pts: VecDeque::new(),
            fit: Fit::default(),
            moving: true,
            last_motion_ns: None,
            noise_var: 0.0,
            noise_n: 0.0,
            ended: false,
            judged: false,
            d2_var: 0.0,
            d2_n: 0.0,
            afit: Fit::default(),
            pending: VecDeque::new(),
            sfit: Fit::default(),
            use_sfit: true,
        }
    }

    /// The last sample's time.
    pub fn last_t(&self) -> Option<i64> {
        self.pts.back().map(|p| p.0)
    }

    pub fn end(&mut self) {
        self.ended = true;
    }

    pub fn ended(&self) -> bool {
        self.ended
    }

    /// The encoder noise in use, rad (configured, else learned; 0 before anything is learned).
    pub fn noise_rad(&self) -> f64 {
        self.cfg.noise_rad.unwrap_or(self.noise_var.sqrt())
    }

    fn mark_motion(&mut self, t: i64) {
        self.last_motion_ns = Some(self.last_motion_ns.map_or(t, |m| m.max(t)));
    }

    /// Feeds a sample (time order; an equal or earlier time is ignored) with its logged status
    /// bits and commanded angle (0 and None where not logged).
    pub fn push(&mut self, t_ns: i64, angle: f64, status: u32, commanded: Option<f64>) {
        let off = |c: f64| {
            let d = (c - angle).rem_euclid(std::f64::consts::TAU);
            d.min(std::f64::consts::TAU - d) > self.cfg.commanded_tol_rad
        };
        let flagged = self.cfg.use_status && (status & STATUS_MOVING != 0 || commanded.is_some_and(off));
        self.push_flagged(t_ns, angle, flagged);
    }

    /// Feeds a sample; `flagged`: the log says the table moves or is not settled there.
    pub fn push_flagged(&mut self, t_ns: i64, angle: f64, flagged: bool) {
        let prev = self.last_t();
        if prev.is_some_and(|p| t_ns <= p) || !angle.is_finite() {
            return;
        }
        match prev {
            None => self.mark_motion(t_ns),
            // A gap: nothing is known in between; start afresh after it.
            Some(p) if t_ns - p > self.cfg.max_gap_ns => {
                self.fit.clear();
                self.afit.clear();
                self.sfit.clear();
                self.pending.clear();
                self.moving = true;
                self.judged = false;
                self.mark_motion(t_ns);
            }
            _ => {}
        }
        if flagged {
            self.mark_motion(t_ns);
        }
        if let (Some(&(t1, a1)), Some(&(t2, a2))) =
            (self.pts.len().checked_sub(2).map(|i| &self.pts[i]), self.pts.back())
        {
            let (d1, d2) = (t2 - t1, t_ns - t2);
            let slow = ((angle - a1) / ((t_ns - t1) as f64 * 1e-9)).abs() < self.cfg.moving_radps;
            if d1 > 0 && (d2 - d1).abs() * 10 <= d1 && d2 <= self.cfg.max_gap_ns && slow {
                let dd = angle - 2.0 * a2 + a1;
                self.d2_n = (self.d2_n + 1.0).min(200.0);
                self.d2_var += (dd * dd / 6.0 - self.d2_var) / self.d2_n;
            }
        }
        self.pts.push_back((t_ns, angle));
        self.fit.push(t_ns, angle, self.cfg.window_ns);
        self.pending.push_back((t_ns, angle));
        while self.pending.front().is_some_and(|p| p.0 <= t_ns - self.cfg.window_ns / 2) {
            let (pt, pa) = self.pending.pop_front().unwrap_or((t_ns, angle));
            self.afit.push(pt, pa, self.cfg.window_ns);
            if self.last_motion_ns.is_some_and(|m| pt - m >= self.cfg.guard_ns) {
                self.sfit.push(pt, pa, STOP_FIT_MAX_NS);
            } else {
                self.sfit.clear();
            }
        }
        let Some(first) = self.fit.pts.front().map(|p| p.0) else { return };
        // Only a window at least 90 % full is judged.
        if (t_ns - first) * 10 < self.cfg.window_ns * 9 {
            self.mark_motion(t_ns - self.cfg.window_ns / 2);
            return;
        }
        let Some((beta, sxx, var)) = self.fit.rate() else { return };
        self.judged = true;
        let sigma_beta = (self.noise_rad().powi(2) / sxx).sqrt();
        let k = self.cfg.noise_factor;
        let (still, moving) =
            (self.cfg.still_radps.max(k * sigma_beta), self.cfg.moving_radps.max(2.0 * k * sigma_beta));
        if self.moving && beta.abs() < still {
            self.moving = false;
        } else if !self.moving && beta.abs() > moving {
            self.moving = true;
        }
        let centre = t_ns - self.cfg.window_ns / 2;
        if self.moving {
            self.mark_motion(centre);
        } else if self.cfg.noise_rad.is_none() {
            // Learn the noise from still windows (running mean, then a ~100-window memory).
            self.noise_n = (self.noise_n + 1.0).min(100.0);
            self.noise_var += (var - self.noise_var) / self.noise_n;
        }
    }

    /// Still for the guard time at `t_ns` and through the look-ahead after it. Needs samples up
    /// to `t_ns + lead_ns()` (or the encoder's end).
    pub fn stationary(&self, t_ns: i64) -> bool {
        let known = self.ended || self.last_t().is_some_and(|l| l >= t_ns + self.cfg.lead_ns() - 1);
        known && self.last_motion_ns.is_some_and(|m| t_ns - m >= self.cfg.guard_ns)
    }

    /// Whether a full window has been judged (since the start or the last gap).
    pub fn judged(&self) -> bool {
        self.judged
    }

    /// The table's current state (hysteresis) at the newest window.
    pub fn moving(&self) -> bool {
        self.moving
    }

    /// Time since the last motion at `t_ns`, ns (the fallback rule); 0 while moving.
    pub fn still_for(&self, t_ns: i64) -> i64 {
        self.last_motion_ns.map(|m| (t_ns - m).max(0)).unwrap_or(0)
    }

    /// Where `t_ns` falls among the samples: a held or exact sample's angle, the index of the
    /// bracketing pair's first sample, or nothing (outside the samples or inside a gap).
    fn locate(&self, t_ns: i64) -> Option<Result<f64, usize>> {
        let n = self.pts.len();
        let hold = self.cfg.max_gap_ns / 2;
        if n == 0 {
            return None;
        }
        // Just outside the samples (the replay's first instant, the log's end) the nearest holds.
        if t_ns < self.pts[0].0 {
            return (self.pts[0].0 - t_ns <= hold).then_some(Ok(self.pts[0].1));
        }
        if t_ns > self.pts[n - 1].0 {
            return (t_ns - self.pts[n - 1].0 <= hold).then_some(Ok(self.pts[n - 1].1));
        }
        let i = super::splice::first_after(&self.pts, t_ns, |p| p.0) - 1;
        if self.pts[i].0 == t_ns || i + 1 == n {
            return Some(Ok(self.pts[i].1));
        }
        (self.pts[i + 1].0 - self.pts[i].0 <= self.cfg.max_gap_ns).then_some(Err(i))
    }

    /// Whether [`Turntable::angle_at`] has an angle at `t_ns` (without interpolating it).
    pub fn covers(&self, t_ns: i64) -> bool {
        self.locate(t_ns).is_some()
    }

    /// Encoder angle at `t_ns`, interpolated; `None` outside the samples or inside a gap.
    pub fn angle_at(&self, t_ns: i64) -> Option<f64> {
        let i = match self.locate(t_ns)? {
            Ok(angle) => return Some(angle),
            Err(i) => i,
        };
        let n = self.pts.len();
        let (a, b) = (self.pts[i], self.pts[i + 1]);
        // Quadratic through the bracketing pair and the nearer neighbour: exact on a table
        // accelerating at a constant rate, where the linear interpolation is off by up to
        // ½·θ̈·(Δt/2)² (0.5″ at 3 °/s² and 50 Hz) — which a handover from a moving table keeps.
        let third = if 2 * t_ns < a.0 + b.0 { i.checked_sub(1) } else { Some(i + 2).filter(|&j| j < n) };
        let Some(c) =
            third.map(|j| self.pts[j]).filter(|c| (c.0 - a.0).abs().max((c.0 - b.0).abs()) <= self.cfg.max_gap_ns)
        else {
            return Some(a.1 + (t_ns - a.0) as f64 / (b.0 - a.0) as f64 * (b.1 - a.1));
        };
        let (x, xa, xb, xc) = (t_ns as f64, a.0 as f64, b.0 as f64, c.0 as f64);
        let l = |x0: f64, x1: f64, x2: f64| (x - x1) * (x - x2) / ((x0 - x1) * (x0 - x2));
        Some(a.1 * l(xa, xb, xc) + b.1 * l(xb, xa, xc) + c.1 * l(xc, xa, xb))
    }

    /// The angle at `t_ns` from a straight-line fit ending half a window before the newest
    /// sample (the instants the splice decides, when it has fed samples a lead ahead): over the
    /// stop so far once that spans a window (the stop fit), else over the last window. The
    /// encoder noise is averaged, hunting not followed, creep followed as a rate. None before a
    /// full window.
    pub fn fitted_at(&self, t_ns: i64) -> Option<f64> {
        let full = |f: &Fit| {
            let (first, last) = (f.pts.front()?.0, f.pts.back()?.0);
            ((last - first) * 10 >= self.cfg.window_ns * 9).then(|| f.line_at(t_ns)).flatten()
        };
        if self.use_sfit {
            if let Some(a) = full(&self.sfit) {
                return Some(a);
            }
        }
        full(&self.afit)
    }

    /// Whether the still table's reading is mostly white noise, so the fit is the better angle:
    /// the fit's residual variance below twice the second-difference noise (hunting and other
    /// real motion show in the residual, hardly in second differences).
    pub fn noise_dominated(&self) -> bool {
        self.d2_n >= 20.0 && !self.moving && self.fit.rate().is_some_and(|(_, _, resid)| resid < 2.0 * self.d2_var)
    }

    /// The angle at `t_ns` from the newest window's fit (ahead of the instants the splice
    /// decides): the best estimate at the log's first instant, before a trailing window exists.
    pub fn forward_fitted_at(&self, t_ns: i64) -> Option<f64> {
        self.judged.then(|| self.fit.line_at(t_ns)).flatten()
    }

    /// Drops interpolation samples no longer needed for instants at or after `t_ns` (two at or
    /// before it stay: the quadratic interpolation there needs the one before).
    pub fn trim(&mut self, t_ns: i64) {
        while self.pts.len() > 3 && self.pts[2].0 <= t_ns {
            self.pts.pop_front();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::errors::Rng;

    const AS: f64 = std::f64::consts::PI / 648_000.0;

    /// The default joint configuration's test (1 s window, 0.02/0.05 °/s, 5 s guard).
    fn cfg() -> StationarityConfig {
        let c = crate::fusion::JointConfig::default().stationarity(None);
        assert_eq!(
            (c.window_ns, c.guard_ns, c.lookahead_ns, c.max_gap_ns),
            (1_000_000_000, 5_000_000_000, 50_000_000, 500_000_000)
        );
        c
    }

    /// The angle a still table is de-rotated with: over a 40 s stop of a noisy encoder (5″ at
    /// 200 Hz) the stop fit's error at the stop's end is an order below a one-window fit's
    /// (≈ 0.1″ against ≈ 0.7″ expected), and a move starts it afresh.
    #[test]
    fn a_still_tables_angle_is_fitted_over_its_whole_stop() {
        let mut rng = Rng::new(11);
        let (mut stop, mut window) = (0.0, 0.0);
        let stops = 20;
        for n in 0..stops {
            let mut tt = Turntable::new(cfg());
            let mut one = Turntable { use_sfit: false, ..Turntable::new(cfg()) };
            let base = n as f64 * 0.3;
            // 10 s turning at 1 °/s, then 40 s still at `stand`.
            let stand = base + 10f64.to_radians();
            let angle = |t: f64| if t < 10.0 { base + t.to_radians() } else { stand };
            let dt = 5_000_000i64;
            for k in 0..=10_000i64 {
                let a = angle(k as f64 * 5e-3) + 5.0 * AS * rng.gauss();
                tt.push_flagged(k * dt, a, false);
                one.push_flagged(k * dt, a, false);
            }
            // The instant the splice decides with samples a lead ahead.
            let t = 50_000_000_000 - cfg().lead_ns();
            stop += ((tt.fitted_at(t).unwrap() - stand) / AS).powi(2);
            window += ((one.fitted_at(t).unwrap() - stand) / AS).powi(2);
            // A move ends the stop fit: its samples do not reach into the next stop.
            for k in 10_001..10_400i64 {
                let t_s = k as f64 * 5e-3;
                tt.push_flagged(k * dt, stand + (t_s - 50.0).to_radians(), false);
            }
            assert!(tt.sfit.n < 3.0, "the stop fit outlived the move ({} samples)", tt.sfit.n);
        }
        let (stop, window) = ((stop / stops as f64).sqrt(), (window / stops as f64).sqrt());
        eprintln!("angle error at a stop's end: {stop:.3}″ stop fit, {window:.3}″ one window");
        assert!(stop < 0.2 && window > 3.0 * stop, "{stop}″ stop fit, {window}″ one window");
    }

    /// A table that stands for 60 s, turns 90° (6 °/s, 3 °/s²) and stands again, seen by an
    /// encoder with noise, hunting and creep; returns the instants judged still (of a 10 ms grid)
    /// and whether each lay in the true stops (with the guard).
    fn judge(rate_hz: f64, noise_as: f64, bits: u32, hunt_as: f64, hunt_hz: f64, creep_dps: f64) -> (usize, usize) {
        let mut tt = Turntable::new(cfg());
        let mut rng = Rng::new(7);
        let q = std::f64::consts::TAU / (1u64 << bits) as f64;
        let dt = (1e9 / rate_hz) as i64;
        let angle = |t: f64| {
            let (m, _, _) =
                crate::sim::schedule::trapezoid(90f64.to_radians(), 6f64.to_radians(), 3f64.to_radians(), t - 60.0);
            let creep = creep_dps.to_radians() * if t < 60.0 { t } else { (t - 77.0).max(0.0) };
            m + creep + hunt_as * AS * (std::f64::consts::TAU * hunt_hz * t).sin()
        };
        let (mut still, mut wrong) = (0, 0);
        let mut k = 0i64;
        let mut probe = 0i64;
        while probe < 150_000_000_000 {
            // Samples up to the look-ahead the decision needs (as the splice feeds them).
            while tt.last_t().is_none_or(|l| l < probe + cfg().lead_ns()) {
                let t = k as f64 * dt as f64 * 1e-9;
                let a = ((angle(t) + noise_as * AS * rng.gauss()) / q).round() * q;
                tt.push_flagged(k * dt, a, false);
                k += 1;
            }
            if tt.stationary(probe) {
                still += 1;
                let t = probe as f64 * 1e-9;
                // The true move is 60 s … 77 s; still only before it and from 77 + guard on.
                if (60.0..77.0 + 5.0).contains(&t) {
                    wrong += 1;
                }
            }
            tt.trim(probe);
            probe += 10_000_000;
        }
        (still, wrong)
    }

    #[test]
    fn real_encoders_do_not_fool_it() {
        // Ideal: still 5 … 60 s and 82 … 150 s ≈ 12 300 instants of the 10 ms grid.
        for (hz, noise, bits, hunt, hunt_hz, creep) in [
            (50.0, 0.0, 21, 0.0, 0.0, 0.0),
            (50.0, 10.0, 21, 0.0, 0.0, 0.0),
            (10.0, 10.0, 16, 5.0, 1.0, 0.005),
            (1000.0, 10.0, 24, 5.0, 10.0, 0.005),
            (200.0, 2.0, 21, 5.0, 3.0, 0.005),
            (10.0, 5.0, 24, 5.0, 10.0, 0.0),
        ] {
            let (still, wrong) = judge(hz, noise, bits, hunt, hunt_hz, creep);
            assert_eq!(wrong, 0, "{hz} Hz, {noise}″, {bits} bits, hunting {hunt}″ at {hunt_hz} Hz, creep {creep} °/s");
            assert!(still > 11_900, "{hz} Hz {noise}″ {bits} bits {hunt}″@{hunt_hz} creep {creep}: only {still} still");
        }
    }

    /// Feeds a still table at 50 Hz (sample k: `skip(k)` leaves it out, `status(k)`, `cmd(k)`)
    /// and returns the instants of a 100 ms grid up to 20 s judged still.
    fn still_instants(skip: fn(i64) -> bool, status: fn(i64) -> u32, cmd: fn(i64) -> Option<f64>) -> Vec<i64> {
        let mut tt = Turntable::new(cfg());
        let dt = 20_000_000;
        let mut k = 0;
        let mut out = Vec::new();
        for probe in (0..200).map(|i| i * 100_000_000) {
            // Up to and including the first sample at or past the look-ahead.
            while k == 0 || (k - 1) * dt < probe + cfg().lead_ns() {
                if !skip(k) {
                    tt.push(k * dt, 0.0, status(k), cmd(k));
                }
                k += 1;
            }
            if tt.stationary(probe) {
                out.push(probe / 100_000_000);
            }
        }
        out
    }

    #[test]
    fn a_flagged_sample_or_a_gap_restarts_the_guard() {
        let none = |_| None;
        // Still from the guard time on.
        assert_eq!(still_instants(|_| false, |_| 2, none), (54..200).collect::<Vec<_>>());
        // The moving bit at sample 600 (12 s): not still from 12 s minus the look-ahead and the
        // half window the decision waits for, to 12 s plus the guard.
        let s = still_instants(|_| false, |k| if k == 600 { STATUS_MOVING } else { 2 }, none);
        assert_eq!(s, (54..115).chain(170..200).collect::<Vec<_>>());
        // An encoder gap 10 … 11 s: unknown from where the decision would need it, and the
        // guard restarts after the window has refilled.
        let s = still_instants(|k| (500..550).contains(&k), |_| 0, none);
        assert_eq!(s, (54..95).chain(164..200).collect::<Vec<_>>());
        // A commanded angle 1 rad off at 14 s flags; one 2π off (the same position) does not.
        let s = still_instants(|_| false, |_| 0, |k| Some(if k == 700 { 1.0 } else { std::f64::consts::TAU }));
        assert_eq!(s, (54..135).chain(190..200).collect::<Vec<_>>());
        let mut tt = Turntable::new(cfg());
        for k in (0..1000).filter(|k| !(500..550).contains(k)) {
            tt.push_flagged(k * 20_000_000, 0.0, false);
        }
        assert_eq!(tt.angle_at(10_500_000_000), None, "inside the encoder gap");
    }
}
