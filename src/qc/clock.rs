//! Clock offset of system B against system A from the common ship motion.
//!
//! Both IMUs sit on one rigid hull, so they see the same angular rate. The turntables turn each
//! IMU about body z, which leaves the magnitude of the horizontal rate |ω_xy| unchanged, so
//! |ω_xy|(t) of A and of B are the same signal up to noise and B's clock error. For selected
//! windows the offset τ maximising the correlation of s_A(t) with s_B(t + τ) is found on the
//! sample grid, then refined by a golden-section search with linear interpolation of s_B.
//! τ > 0 means B stamps an instant later than A does (B's clock is ahead).

use serde::{Deserialize, Serialize};

/// Window length for one estimate, s.
pub const DEFAULT_WINDOW_S: f64 = 60.0;
/// Estimate on every n-th window (bounded cost on long logs).
pub const DEFAULT_EVERY_NTH_WINDOW: u64 = 10;
/// Largest offset searched, s.
pub const DEFAULT_MAX_LAG_S: f64 = 0.25;
/// Peak correlation below which the offset is not observable (e.g. a quiet static base).
pub const MIN_CORRELATION: f64 = 0.6;
/// Estimates kept in the report (the summary statistics use all of them).
const MAX_LISTED: usize = 1000;

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClockEstimate {
    pub window_start_ns: i64,
    pub offset_b_minus_a_ns: i64,
    pub correlation: f64,
    pub samples: usize,
}

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClockSummary {
    pub method: String,
    pub windows_tried: u64,
    pub windows_unobservable: u64,
    pub estimates: u64,
    pub median_offset_b_minus_a_ns: Option<i64>,
    /// Median absolute deviation of the estimates, ns.
    pub mad_ns: Option<i64>,
    pub min_offset_ns: Option<i64>,
    pub max_offset_ns: Option<i64>,
    /// Offset and drift: a line through the window estimates (outliers beyond 3 MADs dropped),
    /// once they span at least an hour.
    pub fit: Option<ClockFit>,
    pub listed: Vec<ClockEstimate>,
}

/// B's clock minus A's as `offset_ns + drift_ppm·1e-6·(t − ref_ns)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClockFit {
    pub ref_ns: i64,
    pub offset_ns: i64,
    pub drift_ppm: f64,
    /// RMS residual of the estimates about the line, ns.
    pub rms_ns: f64,
    pub estimates_used: u64,
}

/// The least-squares line through (t, offset) points: (mean t, offset at it, slope).
fn line(p: &[(i64, i64)]) -> Option<(f64, f64, f64)> {
    let n = p.len() as f64;
    if p.len() < 3 {
        return None;
    }
    let tm = p.iter().map(|x| x.0 as f64).sum::<f64>() / n;
    let om = p.iter().map(|x| x.1 as f64).sum::<f64>() / n;
    let sxx: f64 = p.iter().map(|x| (x.0 as f64 - tm).powi(2)).sum();
    let sxy: f64 = p.iter().map(|x| (x.0 as f64 - tm) * (x.1 as f64 - om)).sum();
    (sxx > 0.0).then(|| (tm, om, sxy / sxx))
}

/// Offset and drift from window estimates (t, offset), robust to a few bad windows.
pub fn fit_drift(points: &[(i64, i64)]) -> Option<ClockFit> {
    let (t0, t1) = (points.first()?.0, points.last()?.0);
    if t1 - t0 < 3_600_000_000_000 {
        return None;
    }
    let (tm, om, b) = line(points)?;
    let res: Vec<f64> = points.iter().map(|p| p.1 as f64 - om - b * (p.0 as f64 - tm)).collect();
    let mut dev: Vec<f64> = res.iter().map(|r| r.abs()).collect();
    dev.sort_by(f64::total_cmp);
    let mad = dev[dev.len() / 2].max(1.0);
    let kept: Vec<(i64, i64)> =
        points.iter().zip(&res).filter(|(_, r)| r.abs() <= 3.0 * 1.4826 * mad).map(|(p, _)| *p).collect();
    let (tm, om, b) = line(&kept)?;
    let rms = (kept.iter().map(|p| (p.1 as f64 - om - b * (p.0 as f64 - tm)).powi(2)).sum::<f64>() / kept.len() as f64)
        .sqrt();
    Some(ClockFit {
        ref_ns: tm.round() as i64,
        offset_ns: om.round() as i64,
        drift_ppm: b * 1e6,
        rms_ns: rms,
        estimates_used: kept.len() as u64,
    })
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
    cur: [Option<Buf>; 2],
    done: [Vec<Buf>; 2],
    all: Vec<i64>,
    /// (window middle, offset) of every estimate, for the drift fit.
    all_t: Vec<(i64, i64)>,
    first_idx: Option<i64>,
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
            cur: [None, None],
            done: [Vec::new(), Vec::new()],
            all: Vec::new(),
            all_t: Vec::new(),
            first_idx: None,
            summary: ClockSummary {
                method: "cross-correlation of |omega_xy| (A vs B), golden-section refined".into(),
                ..Default::default()
            },
        }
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
        if (idx - first).rem_euclid(self.every as i64) != 0 {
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
        let r = |tau: f64| correlation(&a.s, &b.s, tau);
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
        if c.is_nan() || c < MIN_CORRELATION {
            self.summary.windows_unobservable += 1;
            return;
        }
        let off = tau.round() as i64;
        self.all.push(off);
        self.all_t.push((a.idx * self.window_ns + self.window_ns / 2, off));
        if self.summary.listed.len() < MAX_LISTED {
            self.summary.listed.push(ClockEstimate {
                window_start_ns: a.idx * self.window_ns,
                offset_b_minus_a_ns: off,
                correlation: c,
                samples: a.s.len(),
            });
        }
    }

    /// Completes the last windows and the summary statistics.
    pub fn finish(&mut self) {
        for k in 0..2 {
            if let Some(b) = self.cur[k].take() {
                self.done[k].push(b);
            }
        }
        self.try_pair();
        let s = &mut self.summary;
        s.estimates = self.all.len() as u64;
        if self.all.is_empty() {
            return;
        }
        let mut v = self.all.clone();
        v.sort_unstable();
        let med = v[v.len() / 2];
        let mut dev: Vec<i64> = v.iter().map(|x| (x - med).abs()).collect();
        dev.sort_unstable();
        s.median_offset_b_minus_a_ns = Some(med);
        s.mad_ns = Some(dev[dev.len() / 2]);
        s.min_offset_ns = v.first().copied();
        s.max_offset_ns = v.last().copied();
        s.fit = fit_drift(&self.all_t);
    }
}

/// Pearson correlation of a(t) with b(t + tau), b linearly interpolated; only the overlap counts.
fn correlation(a: &[(i64, f64)], b: &[(i64, f64)], tau: f64) -> f64 {
    let (b0, b1) = (b[0].0 as f64, b[b.len() - 1].0 as f64);
    let (mut n, mut sx, mut sy, mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    let mut j = 0usize;
    for &(t, x) in a {
        let tt = t as f64 + tau;
        if tt < b0 || tt > b1 {
            continue;
        }
        while j + 1 < b.len() && (b[j + 1].0 as f64) < tt {
            j += 1;
        }
        let (t0, y0) = b[j];
        let (t1, y1) = b[(j + 1).min(b.len() - 1)];
        let y = if t1 > t0 { y0 + (y1 - y0) * (tt - t0 as f64) / (t1 - t0) as f64 } else { y0 };
        n += 1.0;
        sx += x;
        sy += y;
        sxx += x * x;
        syy += y * y;
        sxy += x * y;
    }
    if n < 8.0 {
        return f64::NEG_INFINITY;
    }
    let cov = sxy / n - sx / n * sy / n;
    let vx = sxx / n - (sx / n).powi(2);
    let vy = syy / n - (sy / n).powi(2);
    // A (numerically) constant signal carries no timing information.
    let (mx, my) = (sx / n, sy / n);
    if vx <= 1e-20 * mx * mx || vy <= 1e-20 * my * my || vx <= 0.0 || vy <= 0.0 {
        return 0.0;
    }
    cov / (vx * vy).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn drift_fit_recovers_offset_and_drift_past_bad_windows() {
        // 0.5 ms + 1 ppm over 10 h, every 10 min, ±3 µs scatter, two wild windows.
        let pts: Vec<(i64, i64)> = (0..60)
            .map(|k| {
                let t = k * 600_000_000_000i64;
                let wild = if k == 7 || k == 40 { 80_000 } else { 0 };
                (t, 500_000 + t / 1_000_000 + [3000, -3000, 1000][k as usize % 3] + wild)
            })
            .collect();
        let f = fit_drift(&pts).unwrap();
        assert!((f.drift_ppm - 1.0).abs() < 0.01, "{f:?}");
        let at0 = f.offset_ns as f64 + f.drift_ppm * 1e-6 * (0 - f.ref_ns) as f64;
        assert!((at0 - 500_000.0).abs() < 2000.0, "{f:?}");
        assert_eq!(f.estimates_used, 58);
        assert!(fit_drift(&pts[..5]).is_none(), "under an hour: no drift");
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
