//! A system's clock as real oscillators have it (domain.md §5.6): the sensor clock's reading
//! minus true time is
//!
//! x(t) = x₀ + y₀·t + y_T·(1 − cos(2πt/P_T))·P_T/2π + ∫ y_rw dt + Σ steps,
//!
//! - a fixed offset x₀ and fractional frequency y₀ (the calibration's residual);
//! - a daily temperature cycle of the frequency, amplitude y_T (a TCXO's ±0.1–1 ppm over its
//!   temperature range, Vig, *Quartz Crystal Resonators and Oscillators*, tutorial, 2004, ch. 4),
//!   y_T·sin(2πt/P_T): the phase is its integral;
//! - random-walk frequency modulation: y_rw is a Wiener process whose Allan deviation is
//!   σ_y(τ) = σ₁·√τ (τ in s), i.e. diffusion q = 3σ₁² per second (Zucca & Tavella 2005, "The
//!   clock model and its relationship with the Allan and related variances", IEEE TUFFC 52(2),
//!   eq. 20: σ_y²(τ) = σ₂²τ/3 for the frequency's Wiener part);
//! - steps where a disciplining receiver re-locks (`[t_s, step_ns]`).
//!
//! The random walk is drawn on a 1 s grid (the frequency exactly as a Wiener process sampled
//! there; the phase with the Brownian bridge's own variance, q·Δ³/12, between grid points) and
//! the phase is interpolated linearly inside a second. The path depends only on the spec and
//! the seed, so a test can rebuild the truth from the scenario; no log field carries it.

use serde::{Deserialize, Serialize};

use super::errors::Rng;

/// The clock of one system (all zero: a perfect clock on true time).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct ClockSpec {
    /// Allan deviation of the random-walk FM at τ = 1 s (dimensionless, e.g. 1e-11: σ_y grows
    /// as √τ, ~6e-10 at 1 h). 0: none.
    pub rwfm_allan_1s: f64,
    /// Amplitude of the daily temperature cycle of the frequency, ppm, and its period, s
    /// (default one day).
    pub temperature_ppm: f64,
    pub temperature_period_s: f64,
    /// Phase steps `[t_s, step_ns]` (true time from the start).
    pub steps: Vec<[f64; 2]>,
}

impl ClockSpec {
    pub fn is_off(&self) -> bool {
        self.rwfm_allan_1s == 0.0 && self.temperature_ppm == 0.0 && self.steps.is_empty()
    }

    pub fn validate(&self) -> Result<(), String> {
        let ok = |x: f64| x.is_finite() && x >= 0.0;
        if !ok(self.rwfm_allan_1s) || self.rwfm_allan_1s > 1e-6 {
            return Err(format!("clock.rwfm_allan_1s must be in [0, 1e-6], not {}", self.rwfm_allan_1s));
        }
        if !ok(self.temperature_ppm) || self.temperature_ppm > 100.0 {
            return Err(format!("clock.temperature_ppm must be in [0, 100], not {}", self.temperature_ppm));
        }
        if self.temperature_ppm > 0.0 && !(self.temperature_period_s.is_finite() && self.temperature_period_s >= 1.0) {
            return Err(format!("clock.temperature_period_s must be ≥ 1 s, not {}", self.temperature_period_s));
        }
        for s in &self.steps {
            if !(s[0].is_finite() && s[0] >= 0.0 && s[1].is_finite() && s[1].abs() <= 1e9) {
                return Err(format!("clock.steps {s:?}: [t_s ≥ 0, |step_ns| ≤ 1e9]"));
            }
        }
        Ok(())
    }
}

/// The realized wander of one seed's clock (the temperature cycle, the random walk and the
/// steps; the offset x₀ and frequency y₀ are the system's `clock_offset_ns`/`clock_drift_ppm`),
/// read at non-decreasing true times (a stream of stamps).
#[derive(Debug, Clone)]
pub struct ClockPath {
    temp: f64,
    temp_w: f64,
    /// √q (per √s) of the frequency's random walk, 0 when off.
    sqrt_q: f64,
    rng: Rng,
    /// The grid second k, the random walk's frequency and phase (ns) at k and k + 1.
    k: i64,
    y: [f64; 2],
    x_ns: [f64; 2],
    steps: Vec<(i64, f64)>,
}

impl ClockPath {
    /// `spec`'s wander, drawn from `seed`.
    pub fn new(spec: &ClockSpec, seed: u64) -> Self {
        let period = if spec.temperature_period_s > 0.0 { spec.temperature_period_s } else { 86_400.0 };
        let mut steps: Vec<(i64, f64)> = spec.steps.iter().map(|s| ((s[0] * 1e9).round() as i64, s[1])).collect();
        steps.sort_by_key(|s| s.0);
        let mut p = Self {
            temp: spec.temperature_ppm * 1e-6,
            temp_w: std::f64::consts::TAU / period,
            sqrt_q: (3.0f64).sqrt() * spec.rwfm_allan_1s,
            rng: Rng::new(seed ^ 0xc10c_0000_7a11_0001),
            k: -1,
            y: [0.0; 2],
            x_ns: [0.0; 2],
            steps,
        };
        p.advance();
        p
    }

    /// The next grid second of the random walk.
    fn advance(&mut self) {
        self.k += 1;
        let (y0, x0) = (self.y[1], self.x_ns[1]);
        if self.k == 0 || self.sqrt_q == 0.0 {
            self.y = [y0, y0];
            self.x_ns = [x0, x0];
            return;
        }
        // Over Δ = 1 s: y₁ = y₀ + √q·N₁; the phase gains the mean of the path, (y₀ + y₁)/2, plus
        // the bridge's deviation (variance qΔ³/12, independent of N₁).
        let y1 = y0 + self.sqrt_q * self.rng.gauss();
        let bridge = self.sqrt_q * (1.0f64 / 12.0).sqrt() * self.rng.gauss();
        self.y = [y0, y1];
        self.x_ns = [x0, x0 + (0.5 * (y0 + y1) + bridge) * 1e9];
    }

    /// The wander of the clock's reading minus true time, ns, at true time `t_ns` from the
    /// start (calls with non-decreasing `t_ns`; an earlier one reads the current second's line).
    pub fn wander_ns(&mut self, t_ns: i64) -> f64 {
        if self.sqrt_q > 0.0 {
            while t_ns >= (self.k + 1) * 1_000_000_000 {
                self.advance();
            }
        }
        let t = t_ns as f64 * 1e-9;
        let frac = if self.sqrt_q > 0.0 { (t - self.k as f64).clamp(0.0, 1.0) } else { 0.0 };
        let rw = self.x_ns[0] + frac * (self.x_ns[1] - self.x_ns[0]);
        let temp = if self.temp != 0.0 { self.temp * (1.0 - (self.temp_w * t).cos()) / self.temp_w * 1e9 } else { 0.0 };
        let steps: f64 = self.steps.iter().take_while(|s| s.0 <= t_ns).map(|s| s.1).sum();
        temp + rw + steps
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Overlapping Allan deviation of phase samples `x` (s) spaced `tau0` s, at τ = m·τ0.
    fn adev(x: &[f64], m: usize, tau0: f64) -> f64 {
        let tau = m as f64 * tau0;
        let n = x.len() - 2 * m;
        let s: f64 = (0..n).map(|i| (x[i + 2 * m] - 2.0 * x[i + m] + x[i]).powi(2)).sum();
        (s / (2.0 * tau * tau * n as f64)).sqrt()
    }

    #[test]
    fn the_random_walk_fm_has_the_allan_deviation_it_is_given() {
        let spec = ClockSpec { rwfm_allan_1s: 1e-10, ..Default::default() };
        // Ten paths of 20 000 s, the Allan deviation at 10, 100 and 1000 s.
        for (m, tol) in [(10usize, 0.05), (100, 0.1), (1000, 0.3)] {
            let mut sum = 0.0;
            for seed in 0..10 {
                let mut c = ClockPath::new(&spec, seed);
                let x: Vec<f64> = (0..20_000i64).map(|s| c.wander_ns(s * 1_000_000_000) * 1e-9).collect();
                sum += adev(&x, m, 1.0).powi(2);
            }
            let got = (sum / 10.0).sqrt();
            let want = 1e-10 * (m as f64).sqrt();
            assert!((got / want - 1.0).abs() < tol, "τ = {m} s: σ_y {got:e}, documented {want:e}");
        }
    }

    #[test]
    fn the_temperature_cycle_and_steps_add_as_documented() {
        let spec = ClockSpec {
            temperature_ppm: 0.5,
            temperature_period_s: 86_400.0,
            steps: vec![[3600.0, -20_000.0]],
            ..Default::default()
        };
        let mut c = ClockPath::new(&spec, 1);
        assert_eq!(c.wander_ns(0), 0.0);
        // Before the step at 1 h: the temperature term's integral.
        let t = 3599.0;
        let w = std::f64::consts::TAU / 86_400.0;
        let want = 0.5e-6 * (1.0 - (w * t).cos()) / w * 1e9;
        assert!((c.wander_ns(3_599_000_000_000) - want).abs() < 1e-3);
        let after = c.wander_ns(3_600_000_000_000);
        let want = 0.5e-6 * (1.0 - (w * 3600.0).cos()) / w * 1e9 - 20_000.0;
        assert!((after - want).abs() < 1e-3, "{after} vs {want}");
        assert!(ClockSpec { rwfm_allan_1s: f64::NAN, ..Default::default() }.validate().is_err());
        assert!(ClockSpec { steps: vec![[-1.0, 5.0]], ..Default::default() }.validate().is_err());
    }

    #[test]
    fn the_phase_is_continuous_between_grid_seconds() {
        let spec = ClockSpec { rwfm_allan_1s: 1e-9, ..Default::default() };
        let mut c = ClockPath::new(&spec, 3);
        let mut prev = c.wander_ns(0);
        for i in 1..20_000i64 {
            let x = c.wander_ns(i * 5_000_000);
            // 1e-9·√(100 s) of frequency at most moves the phase by well under 1 ns per 5 ms.
            assert!((x - prev).abs() < 1.0, "jump of {} ns at {i}", x - prev);
            prev = x;
        }
    }
}
