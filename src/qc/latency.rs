//! IMU–encoder latency of one system from its turntable's moves (domain.md §5.6: a FOG's
//! digital filters delay the gyro output by ~0.5–2 ms against the encoder; at 6 °/s 1 ms is
//! 21.6″ of apparent table angle during a move).
//!
//! Over each move (and a margin either side) the gyro-integrated z angle G(t) at the IMU's
//! stamps is compared with the encoder angle E(t) interpolated there. A gyro that lags by L
//! reads G(t) = E(t − L) ≈ E(t) − L·Ė(t), so per move
//!
//! G − E = c₀ + c₁·(t − t_m) + k·(E − E_m) − L·Ė + noise,
//!
//! with the Earth's and the hull's slow yaw in c₀, c₁ and the z-gyro scale factor in k (the
//! `rotz2dkgz` idea of PSINS, domain.md §5.4). The nuisance terms are eliminated per move and
//! L is shared by all moves: least squares over the normal equations, σ from the residuals.
//! Ė is the encoder's central difference over ±[`RATE_HALF_SPAN_NS`], far less noisy than a
//! sample's difference at 1 kHz. A ship that yaws fast at sea puts its yaw into G − E; it is
//! uncorrelated with Ė over many moves but widens σ (the other IMU as a yaw reference is the
//! next step).

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

/// Encoder angle change over 50 ms above which the table moves (≈ 1 °/s; 5″ of noise and a
/// 16-bit quantum of 20″ stay far below 0.05°).
const MOVING_ANGLE_RAD: f64 = 0.05 * std::f64::consts::PI / 180.0;
const MOVING_SPAN_NS: i64 = 50_000_000;
/// Samples before and after a move that enter its fit (the still parts fix c₀, c₁).
const MARGIN_NS: i64 = 2_000_000_000;
/// Half-span of the encoder rate's central difference.
pub const RATE_HALF_SPAN_NS: i64 = 25_000_000;
/// A "move" longer than this (a continuously turning table) is not fitted: memory stays bounded.
const MAX_MOVE_NS: i64 = 120_000_000_000;
/// Moves needed before the latency is reported (the jackknife leaves one out of them).
pub const MIN_MOVES: u64 = 5;
/// An IMU interval longer than this inside a move (a gap, or a sample dropped as out of order)
/// loses an increment of the gyro's sum: that move is not fitted.
const MAX_IMU_GAP_NS: i64 = 50_000_000;

/// The latency estimate of one system.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LatencyEstimate {
    /// Gyro output's lag behind the encoder, ns (> 0: the gyro is late).
    pub latency_ns: f64,
    pub sigma_ns: f64,
    pub moves_used: u64,
    /// RMS residual of the fit, arcsec.
    pub rms_residual_arcsec: f64,
}

/// Encoder harmonics fitted with the latency (shared by all moves): an encoder's cyclic error
/// A·sin(nθ + φ) enters G − E as −A·sin(nθ + φ), and over a move it is correlated with the
/// rate (6″ of first harmonic biased L by ~0.5 ms on the harsh scenario before it was fitted).
const HARMONICS: [f64; 4] = [1.0, 2.0, 3.0, 4.0];
/// Parameters shared by the moves: L and a sine and a cosine per harmonic.
const GLOBAL: usize = 1 + 2 * HARMONICS.len();

/// One move's share of the normal equations after its nuisance terms are eliminated: for the
/// shared parameters θ, A θ = b, with yᵀy what is left of y's square.
#[derive(Debug, Clone)]
struct Reduced {
    a: nalgebra::DMatrix<f64>,
    b: nalgebra::DVector<f64>,
    yy: f64,
    n: f64,
}

#[derive(Debug, Default)]
pub struct LatencyEstimator {
    enc: VecDeque<(i64, f64)>,
    imu: VecDeque<(i64, f64)>,
    /// The gyro's integrated z angle at the last IMU sample.
    g: f64,
    /// The current move: first and last moving instants.
    moving: Option<(i64, i64)>,
    done: Vec<Reduced>,
    last_enc_t: Option<i64>,
    last_imu_t: Option<i64>,
    /// The current move lost gyro increments (a gap or a sample out of order).
    broken: bool,
}

impl LatencyEstimator {
    pub fn push_imu(&mut self, t_ns: i64, dtheta_z: f64) {
        if !dtheta_z.is_finite() || self.last_imu_t.is_some_and(|p| t_ns <= p) {
            // An increment left out of the sum: the move it falls in is not fitted.
            self.broken |= self.moving.is_some();
            return;
        }
        if self.last_imu_t.is_some_and(|p| t_ns - p > MAX_IMU_GAP_NS) {
            self.broken = true;
        }
        self.g += dtheta_z;
        self.imu.push_back((t_ns, self.g));
        self.last_imu_t = Some(t_ns);
        self.trim_still();
        self.try_close();
    }

    pub fn push_encoder(&mut self, t_ns: i64, angle_rad: f64) {
        if !angle_rad.is_finite() || self.last_enc_t.is_some_and(|p| t_ns <= p) {
            return;
        }
        self.enc.push_back((t_ns, angle_rad));
        self.last_enc_t = Some(t_ns);
        // Moving: the angle changed by more than the threshold over the last span.
        let i = self.enc.partition_point(|e| e.0 < t_ns - MOVING_SPAN_NS);
        if let Some(&(_, a0)) = self.enc.get(i) {
            if (angle_rad - a0).abs() > MOVING_ANGLE_RAD {
                let start = self.moving.map_or(self.enc[i].0, |m| m.0);
                self.moving = Some((start, t_ns));
                if t_ns - start > MAX_MOVE_NS {
                    // Too long to be a move of a stop-and-go schedule: start over from here.
                    self.moving = Some((t_ns, t_ns));
                }
            }
        }
        self.trim_still();
        self.try_close();
    }

    /// Away from any move, only the last margin's samples can still be needed; a move that one
    /// stream has outrun by far (the other stopped, or never started) is given up. Memory stays
    /// bounded by a move and its margins whatever the streams do.
    fn trim_still(&mut self) {
        let newest = self.last_enc_t.max(self.last_imu_t).unwrap_or(i64::MIN);
        if self.moving.is_some_and(|(s, _)| newest.saturating_sub(s) > MAX_MOVE_NS + 2 * MARGIN_NS) {
            self.moving = None;
            self.broken = false;
        }
        let keep_from = match self.moving {
            Some((s, _)) => s - MARGIN_NS - RATE_HALF_SPAN_NS,
            None => newest.saturating_sub(MARGIN_NS + 2 * RATE_HALF_SPAN_NS),
        };
        while self.enc.front().is_some_and(|e| e.0 < keep_from) {
            self.enc.pop_front();
        }
        while self.imu.front().is_some_and(|e| e.0 < keep_from) {
            self.imu.pop_front();
        }
    }

    /// A move whose margin both streams have passed is fitted and dropped.
    fn try_close(&mut self) {
        let Some((s, e)) = self.moving else { return };
        let end = e + MARGIN_NS;
        let passed = |t: Option<i64>| t.is_some_and(|t| t > end + RATE_HALF_SPAN_NS);
        // The move has ended when the encoder has been still for a span past its last motion.
        if !(passed(self.last_enc_t) && passed(self.last_imu_t)) {
            return;
        }
        if !self.broken {
            if let Some(r) = self.reduce(s - MARGIN_NS, end) {
                self.done.push(r);
            }
        }
        self.moving = None;
        self.broken = false;
        self.trim_still();
    }

    /// The encoder angle at `t` (linear between samples) and its rate (central difference).
    fn enc_at(&self, t: i64) -> Option<(f64, f64)> {
        let at = |t: i64| -> Option<f64> {
            let i = self.enc.partition_point(|e| e.0 <= t);
            let (a, b) = (self.enc.get(i.checked_sub(1)?)?, self.enc.get(i)?);
            Some(a.1 + (b.1 - a.1) * (t - a.0) as f64 / (b.0 - a.0) as f64)
        };
        let h = RATE_HALF_SPAN_NS;
        let rate = (at(t + h)? - at(t - h)?) / (2.0 * h as f64 * 1e-9);
        Some((at(t)?, rate))
    }

    /// One move's fit of y = G − E on [−Ė, harmonics of E] (shared) and [1, t, E] (its own),
    /// reduced to the shared parameters' share.
    fn reduce(&self, from: i64, to: i64) -> Option<Reduced> {
        use nalgebra::{DMatrix, DVector};
        let rows: Vec<(Vec<f64>, [f64; 3], f64)> = self
            .imu
            .iter()
            .filter(|s| s.0 >= from && s.0 <= to)
            .filter_map(|&(t, g)| {
                let (e, rate) = self.enc_at(t)?;
                let mut x = vec![-rate];
                for n in HARMONICS {
                    let (sn, cs) = (n * e).sin_cos();
                    x.extend([sn, cs]);
                }
                Some((x, [1.0, (t - from) as f64 * 1e-9, e], g - e))
            })
            .collect();
        if rows.len() < 100 {
            return None;
        }
        let n = rows.len();
        let x = DMatrix::from_fn(n, GLOBAL, |i, j| rows[i].0[j]);
        let nm = DMatrix::from_fn(n, 3, |i, j| rows[i].1[j]);
        let y = DVector::from_fn(n, |i, _| rows[i].2);
        let ntn = nm.transpose() * &nm;
        let inv = ntn.try_inverse()?;
        let xtn = x.transpose() * &nm;
        let nty = nm.transpose() * &y;
        let a = x.transpose() * &x - &xtn * &inv * xtn.transpose();
        let b = x.transpose() * &y - &xtn * &inv * &nty;
        let yy = y.dot(&y) - (nty.transpose() * &inv * &nty)[(0, 0)];
        Some(Reduced { a, b, yy, n: n as f64 })
    }

    /// The estimate over the moves seen (None: fewer than [`MIN_MOVES`]). Its σ is the larger of
    /// the residuals' and the jackknife's over moves: the hull's yaw at sea or at a quay (a
    /// rolling and pitching hull yaws in its own frame by roll rate × pitch) is not white within
    /// a move, so the residuals alone understate it; the spread of the leave-one-move-out
    /// estimates does not.
    pub fn finish(&self) -> Option<LatencyEstimate> {
        let m = self.done.len();
        if (m as u64) < MIN_MOVES {
            return None;
        }
        let mut a = nalgebra::DMatrix::<f64>::zeros(GLOBAL, GLOBAL);
        let mut b = nalgebra::DVector::<f64>::zeros(GLOBAL);
        let (mut yy, mut n) = (0.0, 0.0);
        for r in &self.done {
            a += &r.a;
            b += &r.b;
            yy += r.yy;
            n += r.n;
        }
        let inv = a.clone().try_inverse()?;
        let theta = &inv * &b;
        // Residual variance: each move spent 3 parameters on its own terms.
        let dof = n - 3.0 * m as f64 - GLOBAL as f64;
        let var = ((yy - theta.dot(&b)) / dof).max(0.0);
        let formal = (var * inv[(0, 0)]).sqrt();
        let loo: Vec<f64> =
            self.done.iter().filter_map(|r| (&a - &r.a).try_inverse().map(|i| (i * (&b - &r.b))[0])).collect();
        let jack = if loo.len() == m {
            let mean = loo.iter().sum::<f64>() / m as f64;
            ((m as f64 - 1.0) / m as f64 * loo.iter().map(|l| (l - mean).powi(2)).sum::<f64>()).sqrt()
        } else {
            f64::INFINITY
        };
        let sigma = formal.max(jack);
        (theta[0].is_finite() && sigma.is_finite()).then(|| LatencyEstimate {
            latency_ns: theta[0] * 1e9,
            sigma_ns: sigma * 1e9,
            moves_used: m as u64,
            rms_residual_arcsec: var.sqrt() * 206_264.806,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::errors::Rng;
    use crate::sim::schedule::{Preset, Schedule, ScheduleSpec};

    /// Twenty seeds of 20 min: a table on the joint schedule, hunting and creeping, read by a
    /// 16-bit encoder at 1 kHz with 5″ of noise and cyclic errors of 6″ and 1″ (1st, 2nd); its 200 Hz gyro lagging by 1.5 ms, with the
    /// Earth's rate, a 30 ppm scale factor and angle random walk. The estimate holds the truth
    /// within 3σ in every seed (the gyro's lag is drawn as the simulator draws it: the rate at
    /// t − L integrated over the sample).
    #[test]
    fn the_latency_is_recovered_within_3_sigma_over_20_seeds() {
        let lag = 1.5e-3;
        let q = std::f64::consts::TAU / 65_536.0;
        let mut z = Vec::new();
        for seed in 0..20u64 {
            let spec = ScheduleSpec {
                preset: Preset::Joint,
                slot_s: 60.0,
                hunting_arcsec: 5.0,
                hunting_hz: 10.0,
                creep_dps: 0.003,
                ..Default::default()
            };
            let sched = Schedule::seeded(&spec, seed).unwrap();
            let mut rng = Rng::new(seed);
            let mut est = LatencyEstimator::default();
            let earth = 7.292115e-5 * 0.5;
            let (imu_dt, enc_dt) = (5_000_000i64, 1_000_000i64);
            let (mut ti, mut te) = (imu_dt, 0i64);
            let end = 1200 * 1_000_000_000i64;
            while ti <= end || te <= end {
                if te <= ti {
                    let a = sched.at(te as f64 * 1e-9).0;
                    let cyclic = (6.0 * (a + 0.5).sin() + 1.0 * (2.0 * a + 1.3).sin()) / 206_264.806;
                    let read = a + cyclic + 5.0 / 206_264.806 * rng.gauss();
                    est.push_encoder(te, (read / q).round() * q);
                    te += enc_dt;
                } else {
                    // The gyro's increment over the sample: the table's angle change at t − L,
                    // the Earth's rate, a scale factor and noise.
                    let (t0, t1) = ((ti - imu_dt) as f64 * 1e-9 - lag, ti as f64 * 1e-9 - lag);
                    let d = sched.at(t1).0 - sched.at(t0).0;
                    let dz = d * (1.0 + 30e-6) + earth * 5e-3 + 1.45e-7 * 5e-3f64.sqrt() * rng.gauss();
                    est.push_imu(ti, dz);
                    ti += imu_dt;
                }
            }
            let e = est.finish().expect("moves enough");
            assert!(e.moves_used >= 8, "{e:?}");
            z.push((e.latency_ns - lag * 1e9) / e.sigma_ns);
            assert!(((e.latency_ns - lag * 1e9) / e.sigma_ns).abs() < 3.0, "seed {seed}: {e:?}");
        }
        let rms = (z.iter().map(|x| x * x).sum::<f64>() / z.len() as f64).sqrt();
        eprintln!("latency: RMS of error/σ over 20 seeds {rms:.2}");
        assert!(rms > 0.2, "σ not inflated past use: {rms}");
    }

    /// Memory stays bounded whatever the streams do: an IMU without an encoder, an encoder
    /// whose IMU stopped in the middle of a move.
    #[test]
    fn buffers_stay_bounded_when_a_stream_is_missing_or_stops() {
        let mut est = LatencyEstimator::default();
        for i in 0..1_000_000i64 {
            est.push_imu(i * 5_000_000, 1e-6);
        }
        assert!(est.imu.len() < 2_000, "IMU alone: {} samples held", est.imu.len());
        let mut est = LatencyEstimator::default();
        for i in 0..400_000i64 {
            // The table turns at 6 °/s from 10 s on; the IMU stops at 12 s.
            let t = i * 1_000_000;
            let a = if t > 10_000_000_000 { 0.1 * (t - 10_000_000_000) as f64 * 1e-9 } else { 0.0 };
            est.push_encoder(t, a);
            if t < 12_000_000_000 && i % 5 == 0 {
                est.push_imu(t, 0.0);
            }
        }
        assert!(est.enc.len() < 200_000, "encoder behind a stopped IMU: {} samples held", est.enc.len());
        assert!(est.finish().is_none());
    }

    #[test]
    fn a_still_table_gives_no_estimate() {
        let mut est = LatencyEstimator::default();
        for i in 0..200_000i64 {
            est.push_encoder(i * 1_000_000, 1.0);
            if i % 5 == 0 {
                est.push_imu(i * 1_000_000, 1e-9);
            }
        }
        assert!(est.finish().is_none());
    }
}
