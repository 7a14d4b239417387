//! IMU error model applied to exact increments, per sample, in the IMU frame (domain.md §6.4):
//! out = (I + δK(sgn) + δA)·in + (bias + Gauss–Markov)·T + white noise·√T, then quantization
//! (with the residual carried, as an integrating pulse output does) and saturation.

use serde::{Deserialize, Serialize};

use crate::nav::compensate::{Compensator, SensorCalibration};

/// Standard gravity g0 = 9.80665 m/s² (CGPM 1901), for µg and g units.
pub const G0_MPS2: f64 = 9.806_65;
const DEG: f64 = std::f64::consts::PI / 180.0;
const ARCSEC: f64 = DEG / 3600.0;

/// Errors of one sensor triad, in the units data sheets use.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct TriadErrors {
    /// Constant bias: °/h (gyros) or µg (accelerometers).
    pub bias: [f64; 3],
    /// White noise: angle random walk °/√h (gyros) or velocity random walk µg/√Hz (accelerometers).
    pub random_walk: f64,
    /// Symmetric scale-factor error, ppm.
    pub scale_ppm: [f64; 3],
    /// Sign-dependent scale-factor error, ppm.
    pub scale_asym_ppm: [f64; 3],
    /// Installation / non-orthogonality (row = sensor axis, column = input axis), arcsec.
    pub misalignment_arcsec: [[f64; 3]; 3],
    /// First-order Gauss–Markov bias: σ (°/h or µg) and correlation time (s); 0 = off.
    pub markov_sigma: f64,
    pub markov_tau_s: f64,
    /// Increment quantum: rad (gyros) or m/s (accelerometers); 0 = none.
    pub quantum: f64,
    /// Measurement range: °/s (gyros) or g (accelerometers); 0 = unlimited.
    pub range: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct ImuErrors {
    pub gyro: TriadErrors,
    pub accel: TriadErrors,
}

/// A seeded generator: xoshiro256** (Blackman & Vigna 2018), Gaussian deviates by the ziggurat.
#[derive(Debug, Clone)]
pub struct Rng {
    s: [u64; 4],
    /// The ziggurat's table, looked up once (not through its `OnceLock` at every draw).
    zig: &'static Ziggurat,
}

/// The 128-layer ziggurat for the standard normal (Marsaglia & Tsang 2000, "The Ziggurat Method
/// for Generating Random Variables", J. Stat. Softw. 5(8)): the base strip's edge `R` and the
/// common area `V` of every layer are the paper's values; the tables follow its set-up.
const ZIG_R: f64 = 3.442_619_855_899;
const ZIG_V: f64 = 9.912_563_035_262_17e-3;
/// Scale of the signed 53-bit integer a deviate is drawn from (the layer index takes other bits).
const ZIG_M: f64 = (1u64 << 52) as f64;

/// Layer `i`: right edge `w[i]·2^52`, `k[i]`: the integer bound under which a point of the
/// layer lies wholly under the curve, `f[i]`: the density at the edge.
#[derive(Debug)]
struct Ziggurat {
    k: [u64; 128],
    w: [f64; 128],
    f: [f64; 128],
}

fn ziggurat() -> &'static Ziggurat {
    static Z: std::sync::OnceLock<Ziggurat> = std::sync::OnceLock::new();
    Z.get_or_init(|| {
        let mut z = Ziggurat { k: [0; 128], w: [0.0; 128], f: [0.0; 128] };
        let density = |x: f64| (-0.5 * x * x).exp();
        let (mut x, mut x_above) = (ZIG_R, ZIG_R);
        // The base strip: the rectangle [0, q] of area V, with the tail beyond R folded in.
        let q = ZIG_V / density(x);
        z.k[0] = (x / q * ZIG_M) as u64;
        z.w[0] = q / ZIG_M;
        z.w[127] = x / ZIG_M;
        z.f[0] = 1.0;
        z.f[127] = density(x);
        for i in (1..127).rev() {
            x = (-2.0 * (ZIG_V / x + density(x)).ln()).sqrt();
            z.k[i + 1] = (x / x_above * ZIG_M) as u64;
            x_above = x;
            z.f[i] = density(x);
            z.w[i] = x / ZIG_M;
        }
        z
    })
}

impl Rng {
    pub fn new(seed: u64) -> Self {
        // splitmix64 to spread the seed over the state.
        let mut x = seed;
        let mut next = || {
            x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = x;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^ (z >> 31)
        };
        Self { s: [next(), next(), next(), next()], zig: ziggurat() }
    }

    pub fn next_u64(&mut self) -> u64 {
        let r = self.s[1].wrapping_mul(5).rotate_left(7).wrapping_mul(9);
        let t = self.s[1] << 17;
        self.s[2] ^= self.s[0];
        self.s[3] ^= self.s[1];
        self.s[1] ^= self.s[2];
        self.s[0] ^= self.s[3];
        self.s[2] ^= t;
        self.s[3] = self.s[3].rotate_left(45);
        r
    }

    /// Uniform in (0, 1).
    pub fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }

    /// A standard normal deviate by the ziggurat: one 64-bit draw, a table lookup and a
    /// multiplication in 98.8 % of the calls (the simulator draws six per IMU sample; the polar
    /// method's logarithm and square root were a tenth of the generator's time).
    #[inline]
    pub fn gauss(&mut self) -> f64 {
        let z = self.zig;
        let u = self.next_u64();
        let i = (u & 127) as usize;
        // Bits 11..63 as a signed integer, |j| ≤ 2^52, independent of the layer's bits.
        let j = (u as i64) >> 11;
        if j.unsigned_abs() < z.k[i] {
            return j as f64 * z.w[i];
        }
        self.gauss_beyond(u)
    }

    /// The rest of a draw `u` outside its layer's rectangle (1.2 % of the draws), then further
    /// draws until one is accepted: out of line, so the common path stays small and inlined.
    #[cold]
    #[inline(never)]
    fn gauss_beyond(&mut self, mut u: u64) -> f64 {
        let z = self.zig;
        loop {
            let i = (u & 127) as usize;
            let j = (u as i64) >> 11;
            let x = j as f64 * z.w[i];
            if j.unsigned_abs() < z.k[i] {
                return x;
            }
            if i == 0 {
                // The tail beyond R (Marsaglia 1964, as in the paper).
                loop {
                    let t = -self.uniform().ln() / ZIG_R;
                    let y = -self.uniform().ln();
                    if y + y >= t * t {
                        return if j > 0 { ZIG_R + t } else { -ZIG_R - t };
                    }
                }
            }
            if z.f[i] + self.uniform() * (z.f[i - 1] - z.f[i]) < (-0.5 * x * x).exp() {
                return x;
            }
            u = self.next_u64();
        }
    }
}

/// One triad's error state.
#[derive(Debug, Clone)]
struct Triad {
    cal: SensorCalibration,
    /// White-noise density in SI (rad/√s or m/s/√s).
    density: f64,
    markov_sigma: f64,
    markov_tau: f64,
    markov: [f64; 3],
    quantum: f64,
    residual: [f64; 3],
    range: f64,
    identity: bool,
    /// The interval of the last sample with its √dt and Gauss–Markov step (a, σ√(1−a²)): the
    /// interval is the same sample after sample.
    per_dt: (f64, f64, Option<(f64, f64)>),
}

impl Triad {
    fn new(e: &TriadErrors, gyro: bool) -> Self {
        let unit = if gyro { DEG / 3600.0 } else { 1e-6 * G0_MPS2 };
        let mut mis = [[0.0; 3]; 3];
        for (i, row) in e.misalignment_arcsec.iter().enumerate() {
            for (j, a) in row.iter().enumerate() {
                mis[i][j] = a * ARCSEC;
            }
        }
        let cal = SensorCalibration {
            bias: e.bias.map(|b| b * unit),
            scale: e.scale_ppm.map(|s| s * 1e-6),
            scale_asym: e.scale_asym_ppm.map(|s| s * 1e-6),
            misalignment: mis,
        };
        // ARW °/√h → rad/√s: × (π/180)/60. VRW µg/√Hz → m/s²/√Hz = m/s/√s.
        let density = if gyro { e.random_walk * DEG / 60.0 } else { e.random_walk * 1e-6 * G0_MPS2 };
        Self {
            identity: *e == TriadErrors::default(),
            cal,
            density,
            markov_sigma: e.markov_sigma * unit,
            markov_tau: e.markov_tau_s,
            markov: [0.0; 3],
            quantum: e.quantum,
            residual: [0.0; 3],
            range: if gyro { e.range * DEG } else { e.range * G0_MPS2 },
            per_dt: (f64::NAN, f64::NAN, None),
        }
    }

    // One index walks four per-axis arrays (output, Markov state, quantization residual).
    #[allow(clippy::needless_range_loop)]
    fn apply(&mut self, x: [f64; 3], dt: f64, rng: &mut Rng) -> ([f64; 3], bool) {
        if self.identity {
            return (x, false);
        }
        let mut y = Compensator::corrupt(&self.cal, x, dt);
        if dt != self.per_dt.0 {
            let gm = (self.markov_sigma > 0.0 && self.markov_tau > 0.0).then(|| {
                let a = (-dt / self.markov_tau).exp();
                (a, self.markov_sigma * (1.0 - a * a).sqrt())
            });
            self.per_dt = (dt, dt.sqrt(), gm);
        }
        let (_, sq, gm) = self.per_dt;
        let mut sat = false;
        for i in 0..3 {
            if self.density > 0.0 {
                y[i] += self.density * sq * rng.gauss();
            }
            if let Some((a, s)) = gm {
                self.markov[i] = a * self.markov[i] + s * rng.gauss();
                y[i] += self.markov[i] * dt;
            }
            if self.range > 0.0 {
                let lim = self.range * dt;
                if y[i].abs() > lim {
                    y[i] = lim.copysign(y[i]);
                    sat = true;
                }
            }
            if self.quantum > 0.0 {
                let total = y[i] + self.residual[i];
                let q = (total / self.quantum).round() * self.quantum;
                self.residual[i] = total - q;
                y[i] = q;
            }
        }
        (y, sat)
    }
}

/// The error model of one IMU.
#[derive(Debug, Clone)]
pub struct ImuErrorModel {
    gyro: Triad,
    accel: Triad,
    rng: Rng,
}

impl ImuErrorModel {
    pub fn new(e: &ImuErrors, seed: u64) -> Self {
        Self { gyro: Triad::new(&e.gyro, true), accel: Triad::new(&e.accel, false), rng: Rng::new(seed) }
    }

    /// Measured (dθ, dv) of exact increments over `dt` s; the flags say which triad saturated.
    pub fn apply(&mut self, dtheta: [f64; 3], dv: [f64; 3], dt: f64) -> ([f64; 3], [f64; 3], bool, bool) {
        let (g, gs) = self.gyro.apply(dtheta, dt, &mut self.rng);
        let (a, as_) = self.accel.apply(dv, dt, &mut self.rng);
        (g, a, gs, as_)
    }
}

/// Overlapping Allan deviation of a rate series sampled every `dt` at cluster size `m`.
pub fn allan_deviation(rate: &[f64], dt: f64, m: usize) -> f64 {
    // Integrated angle θ_k; σ²(τ) = Σ (θ_{k+2m} − 2θ_{k+m} + θ_k)² / (2 τ² (N − 2m)).
    let mut theta = Vec::with_capacity(rate.len() + 1);
    theta.push(0.0);
    for r in rate {
        theta.push(theta[theta.len() - 1] + r * dt);
    }
    let n = theta.len();
    let tau = m as f64 * dt;
    let mut s = 0.0;
    for k in 0..n - 2 * m {
        let d = theta[k + 2 * m] - 2.0 * theta[k + m] + theta[k];
        s += d * d;
    }
    (s / (2.0 * tau * tau * (n - 2 * m) as f64)).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaussian_deviates_have_the_normal_distribution() {
        let n = 4_000_000;
        let mut r = Rng::new(42);
        let xs: Vec<f64> = (0..n).map(|_| r.gauss()).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / (n - 1) as f64;
        let sd = (1.0 / n as f64).sqrt();
        assert!(mean.abs() < 5.0 * sd, "mean {mean}");
        assert!((var - 1.0).abs() < 5.0 * 2f64.sqrt() * sd, "variance {var}");
        // Φ(x) (Abramowitz & Stegun table 26.1) at points inside layers, near R (3.44) and in
        // the tail: the empirical CDF within five standard errors.
        for (x, phi) in [
            (-3.5, 2.326_290_8e-4),
            (-2.0, 0.022_750_132),
            (-0.5, 0.308_537_539),
            (0.0, 0.5),
            (1.0, 0.841_344_746),
            (2.5, 0.993_790_335),
            (3.0, 0.998_650_102),
            (3.5, 0.999_767_371),
            (4.0, 0.999_968_329),
        ] {
            let p = xs.iter().filter(|v| **v <= x).count() as f64 / n as f64;
            let se = (phi * (1.0 - phi) / n as f64).sqrt();
            assert!((p - phi).abs() < 5.0 * se, "P(X ≤ {x}) = {p}, Φ = {phi}");
        }
        // Symmetric, and the two tails are drawn.
        assert!(xs.iter().any(|x| *x > 4.5) && xs.iter().any(|x| *x < -4.5));
    }

    fn noise_only(e: &ImuErrors, seconds: f64, rate_hz: f64, seed: u64) -> (Vec<[f64; 3]>, Vec<[f64; 3]>) {
        let mut m = ImuErrorModel::new(e, seed);
        let dt = 1.0 / rate_hz;
        let n = (seconds * rate_hz) as usize;
        let (mut g, mut a) = (Vec::with_capacity(n), Vec::with_capacity(n));
        for _ in 0..n {
            let (x, y, _, _) = m.apply([0.0; 3], [0.0; 3], dt);
            g.push(x);
            a.push(y);
        }
        (g, a)
    }

    #[test]
    fn injected_errors_have_their_stated_statistics() {
        let e = ImuErrors {
            gyro: TriadErrors { bias: [0.003, -0.0024, 0.001], random_walk: 0.0005, ..Default::default() },
            accel: TriadErrors { bias: [20.0, -20.0, 20.0], random_walk: 5.0, ..Default::default() },
        };
        let (rate_hz, secs) = (200.0, 3600.0);
        let (g, a) = noise_only(&e, secs, rate_hz, 7);
        let dt = 1.0 / rate_hz;
        for i in 0..3 {
            // Bias: the mean rate, within 4σ of an hour's mean (σ = ARW/√T = 0.0005 °/h here).
            let mean = g.iter().map(|x| x[i]).sum::<f64>() / (secs * DEG / 3600.0);
            assert!((mean - e.gyro.bias[i]).abs() < 4.0 * 0.0005, "gyro bias {i}: {mean}");
            let mean_a = a.iter().map(|x| x[i]).sum::<f64>() / (secs * 1e-6 * G0_MPS2);
            assert!((mean_a - e.accel.bias[i]).abs() < 0.5, "accel bias {i}: {mean_a}");
            // White noise: Allan deviation at τ = 1 s equals the density (per √s) within 10 %.
            let rates: Vec<f64> = g.iter().map(|x| x[i] / dt).collect();
            let adev = allan_deviation(&rates, dt, rate_hz as usize);
            let arw = e.gyro.random_walk * DEG / 60.0;
            assert!((adev / arw - 1.0).abs() < 0.1, "gyro {i}: ADEV(1 s) {adev:e} vs ARW {arw:e} rad/√s");
            let acc: Vec<f64> = a.iter().map(|x| x[i] / dt).collect();
            let vrw = e.accel.random_walk * 1e-6 * G0_MPS2;
            let adev_a = allan_deviation(&acc, dt, rate_hz as usize);
            assert!((adev_a / vrw - 1.0).abs() < 0.1, "accel {i}: ADEV(1 s) {adev_a:e} vs VRW {vrw:e}");
        }
    }

    #[test]
    fn biases_are_exact_without_noise() {
        let e = ImuErrors {
            gyro: TriadErrors { bias: [0.003, -0.0024, 0.001], ..Default::default() },
            accel: TriadErrors { bias: [20.0, -20.0, 20.0], ..Default::default() },
        };
        let (g, a) = noise_only(&e, 10.0, 200.0, 1);
        for i in 0..3 {
            let mean = g.iter().map(|x| x[i]).sum::<f64>() / (10.0 * DEG / 3600.0);
            assert!((mean - e.gyro.bias[i]).abs() < 1e-12, "{mean}");
            let mean_a = a.iter().map(|x| x[i]).sum::<f64>() / (10.0 * 1e-6 * G0_MPS2);
            assert!((mean_a - e.accel.bias[i]).abs() < 1e-9, "{mean_a}");
        }
    }

    #[test]
    fn markov_bias_has_its_sigma_and_correlation_time() {
        let e = ImuErrors {
            gyro: TriadErrors { markov_sigma: 0.001, markov_tau_s: 50.0, ..Default::default() },
            ..Default::default()
        };
        let (g, _) = noise_only(&e, 20_000.0, 10.0, 3);
        let dt = 0.1;
        let r: Vec<f64> = g.iter().map(|x| x[0] / dt / (DEG / 3600.0)).collect();
        let n = r.len() as f64;
        let var = r.iter().map(|x| x * x).sum::<f64>() / n;
        assert!((var.sqrt() / 0.001 - 1.0).abs() < 0.1, "σ {}", var.sqrt());
        // Autocorrelation at lag τ is e^{-1}.
        let lag = 500;
        let c = r.iter().zip(&r[lag..]).map(|(a, b)| a * b).sum::<f64>() / (n - lag as f64) / var;
        assert!((c - (-1f64).exp()).abs() < 0.1, "ρ(τ) {c}");
    }

    #[test]
    fn scale_factors_act_on_a_known_rotation() {
        // A 180° turn about z in 1000 samples: symmetric SF scales it, the asymmetric part
        // adds k_a·|Δθ| whatever the direction.
        let e = ImuErrors {
            gyro: TriadErrors { scale_ppm: [0.0, 0.0, 10.0], scale_asym_ppm: [0.0, 0.0, 1.0], ..Default::default() },
            ..Default::default()
        };
        let mut m = ImuErrorModel::new(&e, 1);
        let step = std::f64::consts::PI / 1000.0;
        let (mut fwd, mut back) = (0.0, 0.0);
        for _ in 0..1000 {
            fwd += m.apply([0.0, 0.0, step], [0.0; 3], 0.005).0[2];
        }
        for _ in 0..1000 {
            back += m.apply([0.0, 0.0, -step], [0.0; 3], 0.005).0[2];
        }
        let pi = std::f64::consts::PI;
        assert!((fwd - pi * (1.0 + 11e-6)).abs() < 1e-12, "{fwd}");
        assert!((back + pi * (1.0 + 9e-6)).abs() < 1e-12, "{back}");
        assert!(((fwd + back) - 2.0 * pi * 1e-6).abs() < 1e-12, "net ratchet k_a·Σ|Δθ|");
    }

    #[test]
    fn quantization_keeps_the_sum_and_saturation_clamps() {
        let e =
            ImuErrors { gyro: TriadErrors { quantum: 1e-6, range: 10.0, ..Default::default() }, ..Default::default() };
        let mut m = ImuErrorModel::new(&e, 1);
        let mut sum = 0.0;
        for _ in 0..10_000 {
            let (g, _, sat, _) = m.apply([3.3e-7, 0.0, 0.0], [0.0; 3], 0.005);
            assert!(!sat);
            assert!((g[0] / 1e-6 - (g[0] / 1e-6).round()).abs() < 1e-9, "multiples of the quantum");
            sum += g[0];
        }
        assert!((sum - 3.3e-3).abs() <= 1e-6, "the residual is carried: {sum}");
        let (g, _, sat, _) = m.apply([1.0, 0.0, 0.0], [0.0; 3], 0.005);
        assert!(sat && (g[0] - 10f64.to_radians() * 0.005).abs() < 1e-6 + 1e-9);
    }

    #[test]
    fn same_seed_same_noise() {
        let e = ImuErrors { gyro: TriadErrors { random_walk: 0.001, ..Default::default() }, ..Default::default() };
        assert_eq!(noise_only(&e, 1.0, 200.0, 42).0, noise_only(&e, 1.0, 200.0, 42).0);
        assert_ne!(noise_only(&e, 1.0, 200.0, 42).0, noise_only(&e, 1.0, 200.0, 43).0);
    }
}
