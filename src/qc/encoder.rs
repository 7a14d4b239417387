//! Encoder noise of a turntable, measured during its stops: the median absolute second
//! difference of equally spaced samples, `σ = median|Δ²θ| / (0.6745·√6)` (white noise of σ
//! per sample gives second differences of σ√6; the median ignores the few samples where the
//! table accelerates, and hunting at a few hertz hardly shows in second differences at
//! 50–1000 Hz). A quantized encoder on a still table reads one value: σ is then 0 and the
//! replay's stationarity test keeps its nominal thresholds. Bounded memory: a log histogram.

use serde::{Deserialize, Serialize};

/// Histogram bins per decade and the decades covered (1e-4″ … 1e4″).
const PER_DECADE: usize = 40;
const DECADES: usize = 8;
const LOW_ARCSEC: f64 = 1e-4;
/// Rates above this count as moving (no second difference is taken), rad/s (0.05 °/s).
const STOP_RATE_RADPS: f64 = 0.05 * std::f64::consts::PI / 180.0;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EncoderNoise {
    /// 1σ per sample, arcsec.
    pub noise_arcsec: f64,
    pub second_differences: u64,
    pub method: String,
}

/// The estimator of one turntable.
#[derive(Debug, Clone)]
pub struct EncoderNoiseEstimator {
    prev: [Option<(i64, f64)>; 2],
    zeros: u64,
    bins: Vec<u64>,
    n: u64,
}

impl Default for EncoderNoiseEstimator {
    fn default() -> Self {
        Self { prev: [None, None], zeros: 0, bins: vec![0; PER_DECADE * DECADES + 1], n: 0 }
    }
}

impl EncoderNoiseEstimator {
    /// Feeds a sample (time order; anything else restarts the differences).
    pub fn push(&mut self, t_ns: i64, angle_rad: f64) {
        if !angle_rad.is_finite() {
            self.prev = [None, None];
            return;
        }
        if let [Some((t1, a1)), Some((t2, a2))] = self.prev {
            // Stamps are untrusted (a damaged log's): no arithmetic that can overflow.
            let (d1, d2) = (t2.saturating_sub(t1), t_ns.saturating_sub(t2));
            let even = d1 > 0 && d2 > 0 && d2.abs_diff(d1).checked_mul(10).is_some_and(|x| x <= d1 as u64);
            let still = even && ((angle_rad - a1) / (t_ns.saturating_sub(t1) as f64 * 1e-9)).abs() < STOP_RATE_RADPS;
            if still {
                self.add(((angle_rad - 2.0 * a2 + a1).abs()).to_degrees() * 3600.0);
            }
        }
        if self.prev[1].is_some_and(|p| t_ns <= p.0) {
            self.prev = [None, None];
        }
        self.prev = [self.prev[1], Some((t_ns, angle_rad))];
    }

    fn add(&mut self, d_arcsec: f64) {
        self.n += 1;
        if d_arcsec < LOW_ARCSEC {
            self.zeros += 1;
            return;
        }
        let k = ((d_arcsec / LOW_ARCSEC).log10() * PER_DECADE as f64) as usize;
        let last = self.bins.len() - 1;
        self.bins[k.min(last)] += 1;
    }

    /// The estimate, once at least 100 second differences were seen.
    pub fn finish(&self) -> Option<EncoderNoise> {
        if self.n < 100 {
            return None;
        }
        let half = self.n.div_ceil(2);
        let median = if self.zeros >= half {
            0.0
        } else {
            let mut c = self.zeros;
            let mut v = 0.0;
            for (k, &b) in self.bins.iter().enumerate() {
                if c + b >= half {
                    // Within the bin, by the fraction of its count (log-linear).
                    let f = (half - c) as f64 / b as f64;
                    v = LOW_ARCSEC * 10f64.powf((k as f64 + f) / PER_DECADE as f64);
                    break;
                }
                c += b;
            }
            v
        };
        Some(EncoderNoise {
            noise_arcsec: median / (0.674_489_75 * 6f64.sqrt()),
            second_differences: self.n,
            method: "median |second difference| / (0.6745·√6) of samples while the table stood (|rate| < 0.05 °/s)"
                .into(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stamps_at_the_ends_of_the_range_do_not_overflow() {
        // The long fuzz run's case: a damaged stamp between ordinary ones.
        let mut e = EncoderNoiseEstimator::default();
        for t in [0, 1, i64::MAX, 0, 5_000_000, i64::MAX - 10, i64::MAX - 5, i64::MIN, 10_000_000, i64::MAX] {
            e.push(t, 0.1);
        }
        assert!(e.finish().is_none());
    }
    use crate::sim::errors::Rng;

    #[test]
    fn measures_white_noise_through_moves_and_hunting() {
        for (sigma, hz) in [(0.5, 50.0), (2.0, 200.0), (10.0, 10.0)] {
            let mut e = EncoderNoiseEstimator::default();
            let mut rng = Rng::new(1);
            let dt = 1.0 / hz;
            let n = (600.0 * hz) as i64;
            for k in 0..n {
                let t = k as f64 * dt;
                // Moves of 90° at 6 °/s for 17 s of every 60 s, hunting ±2″ at 3 Hz.
                let tc = t % 60.0;
                let (m, _, _) =
                    crate::sim::schedule::trapezoid(90f64.to_radians(), 6f64.to_radians(), 3f64.to_radians(), tc);
                let a = (t / 60.0).floor() * 90f64.to_radians()
                    + m
                    + (2.0 * (std::f64::consts::TAU * 3.0 * t).sin() + sigma * rng.gauss()) / 206_264.806;
                e.push((t * 1e9) as i64, a);
            }
            let got = e.finish().unwrap().noise_arcsec;
            assert!((got / sigma - 1.0).abs() < 0.15, "{sigma}″ at {hz} Hz: measured {got}″");
        }
        // A still table read by a quantizer: one value, σ = 0.
        let mut e = EncoderNoiseEstimator::default();
        for k in 0..1000 {
            e.push(k * 20_000_000, 1.234);
        }
        assert_eq!(e.finish().unwrap().noise_arcsec, 0.0);
        assert!(EncoderNoiseEstimator::default().finish().is_none());
    }
}
