//! Self-alignment of an IMU from its own increments (issue 14's numerical core; no I/O): a
//! coarse alignment by the inertial-frame method that holds while the turntable turns and the
//! moored ship sways, then a fine alignment by a 12-state Kalman filter with zero-velocity
//! measurements (domain.md §4.1–4.1a).
//!
//! Both work in the IMU frame p, not the ship body: the gyros and accelerometers are fixed in p,
//! so their biases are constants there, and the table's rotation about z is what makes the
//! horizontal ones observable (domain.md §4.1a). The ship's attitude follows from `nav_from_imu`
//! and the encoder angle where a replay needs it.

use nalgebra::{Matrix3, SMatrix, SVector, UnitQuaternion, Vector3};

use super::attitude::rv2q;
use super::earth::EarthModel;

/// Where the IMU stands during the alignment: latitude (rad) and height (m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Site {
    pub lat: f64,
    pub h: f64,
}

/// Coarse alignment by the inertial-frame method (Qin Yongyuan, *Inertial Navigation*, 2006,
/// §8.2; PSINS `aligni0.m`): the specific force integrated in the IMU's own frame frozen at the
/// start (b0, through the gyros) against gravity's integral in the Earth frame frozen at the start
/// (i0, analytic: gravity turns with the Earth). Sway and the table's turning average out of the
/// integrals; the Earth's turning in the window is what fixes the heading. Solved as Wahba's
/// problem over one pair of integrals a second (SVD), not from two instants only.
#[derive(Debug, Clone)]
pub struct InertialCoarse {
    w_ie: f64,
    lat: f64,
    /// b0 ← p(t): the IMU's attitude against its own start, inertially.
    q_b0p: UnitQuaternion<f64>,
    /// ∫ f dt in b0.
    v_b0: Vector3<f64>,
    t: f64,
    /// Wahba's attitude profile matrix Σ v_i0 · v_b0ᵀ.
    b: Matrix3<f64>,
    next_pair_s: f64,
    pairs: usize,
}

/// Seconds between the integral pairs of the coarse alignment.
const COARSE_PAIR_S: f64 = 1.0;

impl InertialCoarse {
    pub fn new(earth: &EarthModel, site: &Site) -> Self {
        Self {
            w_ie: earth.omega_ie_radps,
            lat: site.lat,
            q_b0p: UnitQuaternion::identity(),
            v_b0: Vector3::zeros(),
            t: 0.0,
            b: Matrix3::zeros(),
            next_pair_s: COARSE_PAIR_S,
            pairs: 0,
        }
    }

    /// One IMU sample: increments in p over `dt` s.
    pub fn push(&mut self, dtheta: &Vector3<f64>, dv: &Vector3<f64>, dt: f64) {
        // Velocity increment with the rotation compensation, in b0 at the interval start.
        self.v_b0 += self.q_b0p * (dv + 0.5 * dtheta.cross(dv));
        self.q_b0p *= rv2q(dtheta);
        self.t += dt;
        if self.t >= self.next_pair_s {
            self.b += self.gravity_integral(self.t) * self.v_b0.transpose();
            self.pairs += 1;
            self.next_pair_s += COARSE_PAIR_S;
        }
    }

    /// ∫₀ᵗ f dt of a point fixed on the Earth, in i0 (x in the start meridian's equator plane,
    /// z the polar axis): f = g·up turns with the Earth at ω_ie.
    fn gravity_integral(&self, t: f64) -> Vector3<f64> {
        let (w, (s, c)) = (self.w_ie, self.lat.sin_cos());
        let (swt, cwt) = (w * t).sin_cos();
        // The common factor g is left out: Wahba's solution does not depend on it.
        Vector3::new(c * swt / w, c * (1.0 - cwt) / w, s * t)
    }

    /// Seconds fed so far.
    pub fn elapsed_s(&self) -> f64 {
        self.t
    }

    /// `nav_from_imu` (ENU) at the first sample (b0): what the window says of its start, the
    /// gyros carrying every later specific force back to it. None as for [`Self::solve`].
    pub fn solve_at_start(&self) -> Option<UnitQuaternion<f64>> {
        let n_from_b0 = self.n_from_e() * self.i0_from_b0()?;
        Some(UnitQuaternion::from_matrix(&n_from_b0))
    }

    /// `nav_from_imu` (ENU) at the last sample; None before 60 s, or where the sums are not
    /// finite or do not fix two directions.
    pub fn solve(&self) -> Option<UnitQuaternion<f64>> {
        let (swt, cwt) = (self.w_ie * self.t).sin_cos();
        let e_from_i0 = Matrix3::new(cwt, swt, 0.0, -swt, cwt, 0.0, 0.0, 0.0, 1.0);
        let n_from_b0 = self.n_from_e() * e_from_i0 * self.i0_from_b0()?;
        Some(UnitQuaternion::from_matrix(&n_from_b0) * self.q_b0p)
    }

    /// ENU rows in the start meridian's Earth frame (longitude 0 by the choice of i0).
    fn n_from_e(&self) -> Matrix3<f64> {
        let (s, c) = self.lat.sin_cos();
        Matrix3::new(0.0, 1.0, 0.0, -s, 0.0, c, c, 0.0, s)
    }

    /// Wahba's solution: the rotation that best takes the b0 integrals onto the i0 ones.
    fn i0_from_b0(&self) -> Option<Matrix3<f64>> {
        if self.pairs < 60 || !self.b.iter().all(|x| x.is_finite()) {
            return None;
        }
        let svd = self.b.svd(true, true);
        // Two independent directions are needed (gravity, and how the Earth's turning moved it):
        // the integrals depart from gravity's first direction by ≈ ω_ie·t/2, so σ₂/σ₁ ≈ (ω_ie·t/2)²,
        // ≥ 5·10⁻⁶ after 60 s off the poles; all-zero or non-rotating data leave ~10⁻¹⁶.
        let mut sv: Vec<f64> = svd.singular_values.iter().copied().collect();
        sv.sort_by(|a, b| b.total_cmp(a));
        if !(sv[0] > 0.0 && sv[1] > 1e-9 * sv[0]) {
            return None;
        }
        let (u, v_t) = (svd.u?, svd.v_t?);
        let d = (u * v_t).determinant().signum();
        Some(u * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * v_t)
    }
}

/// Fine alignment settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FineConfig {
    /// Covariance propagation interval, s (increments accumulated between).
    pub propagate_s: f64,
    /// Zero-velocity measurement interval, s, and its 1σ, m/s (the mooring's sway and surge);
    /// no zero-velocity updates when `zero_velocity` is false (a ship under way, aligned on
    /// position fixes through [`FineAlign::fix`]).
    pub zupt_s: f64,
    pub zupt_sigma_mps: f64,
    pub zero_velocity: bool,
    /// Angle and velocity random walk of the sensors, rad/√s and m/s/√s.
    pub arw: f64,
    pub vrw: f64,
    /// Initial 1σ: level and heading (rad), velocity (m/s), position (m), gyro bias (rad/s),
    /// accel bias (m/s²).
    pub sigma0: [f64; 6],
}

/// Number of error states: φ, δv, δp (ENU, m), ε, ∇.
pub const STATES: usize = 15;

/// The states' names, in order (roll/pitch/heading errors, velocity and position in ENU, gyro
/// and accelerometer bias axes of p).
pub const STATE_NAMES: [&str; STATES] = [
    "tilt_e", "tilt_n", "heading", "v_e", "v_n", "v_u", "p_e", "p_n", "p_u", "gyro_x", "gyro_y", "gyro_z", "accel_x",
    "accel_y", "accel_z",
];

/// The prior σ of each state from the five-plus-one of [`FineConfig::sigma0`].
fn prior(sigma0: &[f64; 6]) -> [f64; STATES] {
    let [lev, head, vel, pos, gb, ab] = *sigma0;
    [lev, lev, head, vel, vel, vel, pos, pos, pos, gb, gb, gb, ab, ab, ab]
}

/// One state's estimate, the filter's 1σ of it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FineState {
    pub t_s: f64,
    pub nav_from_imu: UnitQuaternion<f64>,
    pub v_n: Vector3<f64>,
    /// Position of the IMU: latitude, longitude (rad), height (m).
    pub lat: f64,
    pub lon: f64,
    pub h: f64,
    /// Gyro bias (rad/s) and accelerometer bias (m/s²) in p.
    pub gyro_bias: Vector3<f64>,
    pub accel_bias: Vector3<f64>,
    /// 1σ of φ (rad, ENU), δv (m/s), δp (m, ENU), ε (rad/s), ∇ (m/s²).
    pub sigma: [f64; STATES],
}

/// A position fix of the IMU for [`FineAlign::fix`]: latitude, longitude (rad), height (m) and
/// the 1σ of its horizontal and vertical noise (m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PositionFix {
    pub lat: f64,
    pub lon: f64,
    pub h: f64,
    pub sigma_h_m: f64,
    pub sigma_v_m: f64,
}

/// Where the fine filter starts: the IMU's position and velocity (ENU).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FineStart {
    pub lat: f64,
    pub lon: f64,
    pub h: f64,
    pub v_n: Vector3<f64>,
}

type V15 = SVector<f64, STATES>;
type M15 = SMatrix<f64, STATES, STATES>;
type H3 = SMatrix<f64, 3, STATES>;

/// 15-state fine alignment (Groves 2013 §14.3 and §12.2; Titterton & Weston ch. 10 and 12; PSINS
/// `alignvn.m` and `kfft15.m` for the ENU φ-angle error model): attitude error φ (computed =
/// (I − [φ×])·true), velocity error δv, position error δp (ENU, m), gyro bias ε and accelerometer
/// bias ∇ in p. The nominal is a full ENU mechanization at the sample rate (transport rate,
/// gravity at the position), so the same filter aligns a moored ship (zero-velocity updates) and
/// one under way (position fixes: in-motion alignment); the covariance is propagated at
/// `propagate_s` on the accumulated increments with Φ = I + FT + (FT)²/2. Each update is fed back
/// (closed loop) and the error states reset. The next step, an aided replay over a whole log
/// with an RTS smoother, is this filter with its Φ, P and innovations stored.
#[derive(Debug, Clone)]
pub struct FineAlign {
    cfg: FineConfig,
    earth: EarthModel,
    /// Earth quantities at the last propagation (they change slowly).
    at: super::earth::EarthAt,
    q_np: UnitQuaternion<f64>,
    v_n: Vector3<f64>,
    lat: f64,
    lon: f64,
    h: f64,
    gyro_bias: Vector3<f64>,
    accel_bias: Vector3<f64>,
    p: M15,
    t: f64,
    /// Since the last propagation: Σ C^n_p·dt, Σ C^n_p·dv (s, m/s), seconds.
    c_dt: Matrix3<f64>,
    f_dt: Vector3<f64>,
    acc_s: f64,
    since_zupt_s: f64,
}

impl FineAlign {
    pub fn new(cfg: FineConfig, earth: &EarthModel, start: &FineStart, nav_from_imu: UnitQuaternion<f64>) -> Self {
        let d = prior(&cfg.sigma0);
        let v = start.v_n;
        Self {
            cfg,
            earth: *earth,
            at: earth.at(start.lat, start.h, &[v.x, v.y, v.z]),
            q_np: nav_from_imu,
            v_n: v,
            lat: start.lat,
            lon: start.lon,
            h: start.h,
            gyro_bias: Vector3::zeros(),
            accel_bias: Vector3::zeros(),
            p: M15::from_diagonal(&V15::from_iterator(d.iter().map(|x| x * x))),
            t: 0.0,
            c_dt: Matrix3::zeros(),
            f_dt: Vector3::zeros(),
            acc_s: 0.0,
            since_zupt_s: 0.0,
        }
    }

    /// One IMU sample: increments in p over `dt` s.
    pub fn push(&mut self, dtheta: &Vector3<f64>, dv: &Vector3<f64>, dt: f64) {
        let dth = dtheta - self.gyro_bias * dt;
        let dvc = dv - self.accel_bias * dt;
        let e = &self.at;
        let (w_ie, w_en) = (Vector3::from(e.omega_ie_n), Vector3::from(e.omega_en_n));
        let c = *self.q_np.to_rotation_matrix().matrix();
        let dv_n = c * (dvc + 0.5 * dth.cross(&dvc));
        let v_old = self.v_n;
        let g_n = Vector3::new(0.0, 0.0, -e.g);
        self.v_n += dv_n + (g_n - (2.0 * w_ie + w_en).cross(&self.v_n)) * dt;
        let v_mid = 0.5 * (v_old + self.v_n);
        self.lat += v_mid.y * e.inv_rm_h * dt;
        self.lon += v_mid.x * e.inv_rn_h * e.inv_cos_lat * dt;
        self.h += v_mid.z * dt;
        // The navigation frame turns with the Earth and the transport rate; p by the gyros' angle.
        self.q_np = rv2q(&(-(w_ie + w_en) * dt)) * self.q_np * rv2q(&dth);
        self.c_dt += c * dt;
        self.f_dt += dv_n;
        self.acc_s += dt;
        self.t += dt;
        self.since_zupt_s += dt;
        if self.acc_s >= self.cfg.propagate_s {
            self.propagate();
        }
        if self.cfg.zero_velocity && self.since_zupt_s >= self.cfg.zupt_s {
            self.propagate();
            let r = self.cfg.zupt_sigma_mps * self.cfg.zupt_sigma_mps;
            let z = self.v_n;
            self.update(3, &z, &[r; 3]);
            self.since_zupt_s = 0.0;
        }
    }

    /// A position fix of the IMU at the last sample's time (the caller moves the fix there and
    /// from the reference point to the IMU): z = position − fix in ENU metres.
    pub fn fix(&mut self, f: &PositionFix) {
        self.propagate();
        let e = &self.at;
        let z = Vector3::new(wrap_pi(self.lon - f.lon) * e.rn_h * e.cos_lat, (self.lat - f.lat) * e.rm_h, self.h - f.h);
        let (sh, sv) = (f.sigma_h_m * f.sigma_h_m, f.sigma_v_m * f.sigma_v_m);
        self.update(6, &z, &[sh, sh, sv]);
    }

    /// The error model's F (ENU φ-angle model, PSINS `kfft15.m` with δp in metres) over the
    /// accumulated interval, with the mean C^n_p and specific force.
    fn f_matrix(&self, c: &Matrix3<f64>, f: &Vector3<f64>) -> M15 {
        let e = &self.at;
        let (w_ie, w_en) = (Vector3::from(e.omega_ie_n), Vector3::from(e.omega_en_n));
        let (v, tan) = (self.v_n, e.sin_lat * e.inv_cos_lat);
        let w = self.earth.omega_ie_radps;
        // δω_en from δv, and δω_ie + δω_en from δp_N = (R_M + h)·δL.
        let m_av = Matrix3::new(0.0, -e.inv_rm_h, 0.0, e.inv_rn_h, 0.0, 0.0, tan * e.inv_rn_h, 0.0, 0.0);
        let sec2 = e.inv_cos_lat * e.inv_cos_lat;
        let mut m1 = Matrix3::zeros();
        m1[(1, 1)] = -w * e.sin_lat * e.inv_rm_h;
        m1[(2, 1)] = w * e.cos_lat * e.inv_rm_h;
        let mut m2 = Matrix3::zeros();
        m2[(2, 1)] = v.x * sec2 * e.inv_rn_h * e.inv_rm_h;
        let vx = v.cross_matrix();
        let mut fm = M15::zeros();
        fm.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-(w_ie + w_en).cross_matrix()));
        fm.fixed_view_mut::<3, 3>(0, 3).copy_from(&m_av);
        fm.fixed_view_mut::<3, 3>(0, 6).copy_from(&(m1 + m2));
        fm.fixed_view_mut::<3, 3>(0, 9).copy_from(&(-c));
        fm.fixed_view_mut::<3, 3>(3, 0).copy_from(&f.cross_matrix());
        fm.fixed_view_mut::<3, 3>(3, 3).copy_from(&(vx * m_av - (2.0 * w_ie + w_en).cross_matrix()));
        fm.fixed_view_mut::<3, 3>(3, 6).copy_from(&(vx * (2.0 * m1 + m2)));
        // Gravity falls off with height: δg_U = 2g/R·δh (the vertical channel's instability).
        fm[(5, 8)] += 2.0 * e.g * (e.inv_rm_h * e.inv_rn_h).sqrt();
        fm.fixed_view_mut::<3, 3>(3, 12).copy_from(c);
        fm.fixed_view_mut::<3, 3>(6, 3).copy_from(&Matrix3::identity());
        fm
    }

    fn propagate(&mut self) {
        let t = self.acc_s;
        if t <= 0.0 {
            return;
        }
        let c = self.c_dt / t;
        let f = self.f_dt / t;
        let ft = self.f_matrix(&c, &f) * t;
        let phi = M15::identity() + ft + 0.5 * ft * ft;
        let mut q = M15::zeros();
        for i in 0..3 {
            q[(i, i)] = self.cfg.arw * self.cfg.arw * t;
            q[(3 + i, 3 + i)] = self.cfg.vrw * self.cfg.vrw * t;
        }
        self.p = phi * self.p * phi.transpose() + q;
        self.c_dt = Matrix3::zeros();
        self.f_dt = Vector3::zeros();
        self.acc_s = 0.0;
        let v = self.v_n;
        self.at = self.earth.at(self.lat, self.h, &[v.x, v.y, v.z]);
    }

    /// A measurement of the three states from `first` (z = their value, R diagonal); Joseph
    /// form; the estimate fed back and the states reset.
    fn update(&mut self, first: usize, z: &Vector3<f64>, r: &[f64; 3]) {
        let mut h = H3::zeros();
        h.fixed_view_mut::<3, 3>(0, first).copy_from(&Matrix3::identity());
        let rm = Matrix3::from_diagonal(&Vector3::from(*r));
        let s = h * self.p * h.transpose() + rm;
        let Some(s_inv) = s.try_inverse() else { return };
        let k = self.p * h.transpose() * s_inv;
        let x: V15 = k * z;
        let ikh = M15::identity() - k * h;
        self.p = ikh * self.p * ikh.transpose() + k * rm * k.transpose();
        let part = |i: usize| Vector3::new(x[i], x[i + 1], x[i + 2]);
        self.q_np = rv2q(&part(0)) * self.q_np;
        self.v_n -= part(3);
        let dp = part(6);
        let e = &self.at;
        self.lon -= dp.x * e.inv_rn_h * e.inv_cos_lat;
        self.lat -= dp.y * e.inv_rm_h;
        self.h -= dp.z;
        self.gyro_bias += part(9);
        self.accel_bias += part(12);
    }

    pub fn state(&self) -> FineState {
        FineState {
            t_s: self.t,
            nav_from_imu: self.q_np,
            v_n: self.v_n,
            lat: self.lat,
            lon: self.lon,
            h: self.h,
            gyro_bias: self.gyro_bias,
            accel_bias: self.accel_bias,
            // NaN stays NaN (a diverged filter must not read as certain).
            sigma: std::array::from_fn(|i| {
                let v = self.p[(i, i)];
                if v.is_nan() {
                    f64::NAN
                } else {
                    v.max(0.0).sqrt()
                }
            }),
        }
    }
}

/// Coarse then fine over one window: `coarse_s` of the inertial-frame method, the fine filter
/// from its result to `window_s`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AlignSettings {
    pub coarse_s: f64,
    pub window_s: f64,
    pub fine: FineConfig,
}

/// What an alignment window gave: the coarse attitude it started the filter from and the
/// filter's final state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AlignResult {
    pub coarse_nav_from_imu: UnitQuaternion<f64>,
    /// The coarse alignment's `nav_from_imu` at the window's first sample.
    pub coarse_nav_from_imu_at_start: UnitQuaternion<f64>,
    pub fine: FineState,
    pub sigma0: [f64; 6],
    pub lat: f64,
    pub omega_ie: f64,
    /// Seconds from the window's start after which each state's σ stayed within
    /// [`CONVERGED_WITHIN`] of its final value (None: it never did before the end).
    pub convergence_s: [Option<f64>; STATES],
}

/// A state has converged from the time its σ stays within this factor of its final value.
pub const CONVERGED_WITHIN: f64 = 1.1;

impl AlignResult {
    /// The gyrocompass limit of the estimated horizontal gyro bias, rad: the heading error it
    /// would leave uncompensated on a base that does not rotate, |ε_h| / (Ω_ie cos L).
    pub fn gyrocompass_limit_rad(&self) -> f64 {
        let b = self.fine.gyro_bias;
        (b.x * b.x + b.y * b.y).sqrt() / (self.omega_ie * self.lat.cos())
    }

    /// The states the window made observable: σ at least halved from its prior.
    pub fn converged(&self) -> Vec<&'static str> {
        let p = prior(&self.sigma0);
        (0..STATES).filter(|&i| self.fine.sigma[i] <= 0.5 * p[i]).map(|i| STATE_NAMES[i]).collect()
    }
}

/// Most marks a state's convergence record keeps.
const MAX_MARKS: usize = 2048;

/// Tracks, for each state, the last time its σ was outside [`CONVERGED_WITHIN`] of a final value
/// not yet known until the window ends, from a record of σ. Kept as (time, σ) once a second where σ moved by ≥ 1 % since the last mark (a σ
/// falling from 10⁴× its final value needs ~900 marks; at most [`MAX_MARKS`]).
#[derive(Debug, Clone, Default)]
pub struct Convergence {
    marks: Vec<Vec<(f64, f64)>>,
    next_s: f64,
}

impl Convergence {
    fn record(&mut self, s: &FineState, coarse_s: f64) {
        if s.t_s < self.next_s {
            return;
        }
        self.next_s = s.t_s + 1.0;
        if self.marks.is_empty() {
            self.marks = vec![Vec::new(); STATES];
        }
        for (i, m) in self.marks.iter_mut().enumerate() {
            let sig = s.sigma[i];
            if m.last().is_none_or(|&(_, last)| sig < 0.99 * last || sig > 1.01 * last) {
                m.push((coarse_s + s.t_s, sig));
                // A σ that rises and falls for weeks: every other mark dropped (coarser times).
                if m.len() > MAX_MARKS {
                    let last = m.pop();
                    let mut k = 0;
                    m.retain(|_| {
                        k += 1;
                        k % 2 == 1
                    });
                    m.extend(last);
                }
            }
        }
    }

    /// Per state: the first recorded time after which σ stays ≤ factor·final.
    fn times(&self, fin: &[f64; STATES]) -> [Option<f64>; STATES] {
        std::array::from_fn(|i| {
            let m = self.marks.get(i)?;
            let lim = CONVERGED_WITHIN * fin[i];
            match m.iter().rposition(|&(_, s)| s > lim) {
                Some(k) => m.get(k + 1).map(|x| x.0),
                None => m.first().map(|x| x.0),
            }
        })
    }
}

/// The first and the last fix of the coarse phase: (seconds into the window, fix).
type FixSpan = ((f64, PositionFix), (f64, PositionFix));

/// One alignment window, coarse then fine, fed sample by sample (and fix by fix under way).
#[derive(Debug, Clone)]
pub enum Alignment {
    Coarse {
        c: Box<InertialCoarse>,
        settings: AlignSettings,
        earth: EarthModel,
        /// Where the fine filter will start (its velocity from the fixes under way).
        start: FineStart,
        /// Under way: the first and the last fix seen so far.
        fixes: Option<Box<FixSpan>>,
    },
    Fine {
        f: Box<FineAlign>,
        /// The coarse result at the coarse phase's end and at the window's start.
        coarse: (UnitQuaternion<f64>, UnitQuaternion<f64>),
        settings: AlignSettings,
        lat: f64,
        earth: EarthModel,
        conv: Convergence,
    },
}

impl Alignment {
    /// A window starting at `start` (moored: the known site with zero velocity; under way: the
    /// first fix, whose velocity the fixes of the coarse phase give).
    pub fn new(settings: AlignSettings, earth: &EarthModel, start: &FineStart) -> Self {
        let site = Site { lat: start.lat, h: start.h };
        Alignment::Coarse {
            c: Box::new(InertialCoarse::new(earth, &site)),
            settings,
            earth: *earth,
            start: *start,
            fixes: None,
        }
    }

    /// The filter's state (None while the coarse alignment accumulates).
    pub fn snapshot(&self) -> Option<FineState> {
        match self {
            Alignment::Coarse { .. } => None,
            Alignment::Fine { f, .. } => Some(f.state()),
        }
    }

    /// Seconds of the window fed so far.
    pub fn elapsed_s(&self) -> f64 {
        match self {
            Alignment::Coarse { c, .. } => c.elapsed_s(),
            Alignment::Fine { f, settings, .. } => settings.coarse_s + f.state().t_s,
        }
    }

    /// A position fix of the IMU at the last sample's time: kept for the start velocity during
    /// the coarse phase, a measurement in the fine one.
    pub fn fix(&mut self, fix: &PositionFix) {
        match self {
            Alignment::Coarse { c, fixes, .. } => {
                let now = (c.elapsed_s(), *fix);
                *fixes = Some(Box::new(match fixes.take() {
                    None => (now, now),
                    Some(span) => (span.0, now),
                }));
            }
            Alignment::Fine { f, .. } => f.fix(fix),
        }
    }

    /// One sample; the result once the window is complete. Err when the coarse alignment has no
    /// solution (no specific force or no rotation seen) or the filter diverged.
    pub fn push(&mut self, dtheta: &Vector3<f64>, dv: &Vector3<f64>, dt: f64) -> Result<Option<AlignResult>, String> {
        match self {
            Alignment::Coarse { c, settings, earth, start, fixes } => {
                c.push(dtheta, dv, dt);
                if c.elapsed_s() >= settings.coarse_s {
                    let q = c.solve().ok_or_else(|| {
                        format!(
                            "coarse alignment over {:.0} s has no solution (no gravity or no rotation seen)",
                            c.elapsed_s()
                        )
                    })?;
                    let q0 = c.solve_at_start().unwrap_or(q);
                    let start = fine_start(start, fixes.as_deref(), c.elapsed_s(), earth);
                    let f = Box::new(FineAlign::new(settings.fine, earth, &start, q));
                    let lat = start.lat;
                    *self = Alignment::Fine {
                        f,
                        coarse: (q, q0),
                        settings: *settings,
                        lat,
                        earth: *earth,
                        conv: Convergence::default(),
                    };
                }
                Ok(None)
            }
            Alignment::Fine { f, settings, conv, .. } => {
                f.push(dtheta, dv, dt);
                let st = f.state();
                let finite = st.nav_from_imu.coords.iter().chain(st.sigma.iter()).all(|x| x.is_finite());
                if !finite {
                    return Err(format!(
                        "the fine alignment diverged {:.0} s into its window",
                        settings.coarse_s + st.t_s
                    ));
                }
                conv.record(&st, settings.coarse_s);
                let done = st.t_s + settings.coarse_s >= settings.window_s;
                Ok(if done { self.result() } else { None })
            }
        }
    }

    /// The result as it stands (None during the coarse phase): what [`Self::push`] returns at the
    /// window's end, or earlier where a caller ends the window at a given time.
    pub fn result(&self) -> Option<AlignResult> {
        let Alignment::Fine { f, coarse, settings, lat, earth, conv } = self else { return None };
        let st = f.state();
        Some(AlignResult {
            coarse_nav_from_imu: coarse.0,
            coarse_nav_from_imu_at_start: coarse.1,
            fine: st,
            sigma0: settings.fine.sigma0,
            lat: *lat,
            omega_ie: earth.omega_ie_radps,
            convergence_s: conv.times(&st.sigma),
        })
    }
}

/// A longitude difference wrapped to (−π, π] (a window across the antimeridian).
pub fn wrap_pi(d: f64) -> f64 {
    let r = (d + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
    if r == -std::f64::consts::PI {
        std::f64::consts::PI
    } else {
        r
    }
}

/// The fine filter's start: moored, the site at rest; under way, the last fix of the coarse
/// phase carried to now with the velocity of the first to the last fix (ENU, m/s).
fn fine_start(start: &FineStart, fixes: Option<&FixSpan>, now_s: f64, earth: &EarthModel) -> FineStart {
    let Some(((t0, a), (t1, b))) = fixes else { return *start };
    let e = earth.at(b.lat, b.h, &[0.0; 3]);
    let dt = t1 - t0;
    let v = if dt > 0.0 {
        Vector3::new(wrap_pi(b.lon - a.lon) * e.rn_h * e.cos_lat / dt, (b.lat - a.lat) * e.rm_h / dt, (b.h - a.h) / dt)
    } else {
        start.v_n
    };
    let ahead = now_s - t1;
    FineStart {
        lat: b.lat + v.y * ahead * e.inv_rm_h,
        lon: b.lon + v.x * ahead * e.inv_rn_h * e.inv_cos_lat,
        h: b.h + v.z * ahead,
        v_n: v,
    }
}

/// The part of two self-alignments' level errors that turns with each table.
///
/// A gyro triad whose x and y axes sense some of the table's rotation about z (misalignment)
/// mechanizes each turn about a slightly tilted axis; the filter's level then carries an error
/// fixed in the IMU frame, ε, that a table turning about z cannot tell from tilt plus
/// accelerometer bias (on the paper's 10″ misalignments, ε ≈ 10″ per axis). The single replay
/// navigates the same turns and stays consistent with it; the joint splice navigates on still IMUs
/// at the tables' positions in turn, where it averages out — so its start wants each system's
/// level without ε. The ship's sway (hundreds of arcsec at sea) is in both systems' attitudes
/// alike, so the fit takes their difference over pairs of attitudes at one instant: the up axes'
/// east/north tilts obey u_A − u_B = Δc + R(ψ_A)·ε_A − R(ψ_B)·ε_B, Δc the (constant) difference of
/// the ship tilts they see (B's mounting), ψ each IMU's yaw. The joint schedule keeps the two
/// tables at different positions, which separates ε_A from ε_B.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LevelFit {
    /// ε of A and of B (IMU frame, x and y), rad.
    pub imu_fixed: [[f64; 2]; 2],
    /// Their 1σ from the residual's scatter, rad.
    pub sigma_imu_fixed: [[f64; 2]; 2],
    /// Δc = c_A − c_B, east and north, rad.
    pub tilt_difference_en: [f64; 2],
    pub rms_residual: f64,
    pub pairs: u64,
}

/// The east/north tilt of `nav_from_imu`'s up axis, and the IMU's yaw (counter-clockwise from
/// east, of its x axis), rad.
fn tilt_and_yaw(q: &UnitQuaternion<f64>) -> ([f64; 2], f64) {
    let (u, x) = (q * Vector3::z(), q * Vector3::x());
    ([u.x, u.y], x.y.atan2(x.x))
}

/// R(ψ)·ε for a yaw ψ.
fn turned(psi: f64, e: [f64; 2]) -> [f64; 2] {
    let (s, c) = psi.sin_cos();
    [c * e[0] - s * e[1], s * e[0] + c * e[1]]
}

/// The largest 1σ of ε a fit may have to be used: taking out a less certain one would add about
/// as much as the error it removes (the paper's grade: ε ≈ 10″ per axis, σ ≈ 0.01–0.2″).
pub const MAX_LEVEL_FIT_SIGMA_RAD: f64 = 3.0 * std::f64::consts::PI / 648_000.0;

/// Fits [`LevelFit`] over pairs of A's and B's `nav_from_imu` at one instant; none with fewer
/// than 60 pairs, when the tables' positions do not separate the unknowns (the normal matrix
/// near singular: a table at one position, or both turning in step), or when ε is known no
/// better than [`MAX_LEVEL_FIT_SIGMA_RAD`].
pub fn level_modulation(pairs: &[(UnitQuaternion<f64>, UnitQuaternion<f64>)]) -> Option<LevelFit> {
    type V6 = SVector<f64, 6>;
    if pairs.len() < 60 {
        return None;
    }
    // Rows for the east and north difference: [1, 0, R(ψ_A) columns, −R(ψ_B) columns].
    let rows = |(qa, qb): &(UnitQuaternion<f64>, UnitQuaternion<f64>)| {
        let ((ua, pa), (ub, pb)) = (tilt_and_yaw(qa), tilt_and_yaw(qb));
        let ((sa, ca), (sb, cb)) = (pa.sin_cos(), pb.sin_cos());
        [
            (V6::from([1.0, 0.0, ca, -sa, -cb, sb]), ua[0] - ub[0]),
            (V6::from([0.0, 1.0, sa, ca, -sb, -cb]), ua[1] - ub[1]),
        ]
    };
    let (mut ata, mut atb) = (SMatrix::<f64, 6, 6>::zeros(), V6::zeros());
    for (r, y) in pairs.iter().flat_map(rows) {
        ata += r * r.transpose();
        atb += r * y;
    }
    let n = pairs.len() as f64;
    // Per pair the eigenvalues lie in [0, 3]; both tables at positions spread round the circle
    // independently of each other give about 1 and more; 0.1 asks for a real spread.
    if ata.symmetric_eigenvalues().min() / n < 0.1 {
        return None;
    }
    let inv = ata.try_inverse()?;
    let x = inv * atb;
    let ss: f64 = pairs.iter().flat_map(rows).map(|(r, y)| (y - r.dot(&x)).powi(2)).sum();
    let var = ss / (2.0 * n - 6.0);
    let sigma = |i: usize| (var * inv[(i, i)]).sqrt();
    let fit = LevelFit {
        imu_fixed: [[x[2], x[3]], [x[4], x[5]]],
        sigma_imu_fixed: [[sigma(2), sigma(3)], [sigma(4), sigma(5)]],
        tilt_difference_en: [x[0], x[1]],
        rms_residual: (ss / (2.0 * n)).sqrt(),
        pairs: pairs.len() as u64,
    };
    let worst = fit.sigma_imu_fixed.iter().flatten().fold(0.0f64, |m, &x| m.max(x));
    (worst <= MAX_LEVEL_FIT_SIGMA_RAD).then_some(fit)
}

impl LevelFit {
    /// System `k`'s (0: A, 1: B) `nav_from_imu` with the IMU-fixed part of its level error
    /// removed: a nav-frame rotation that moves its up axis by −R(ψ)·ε.
    pub fn without_modulation(&self, k: usize, nav_from_imu: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
        let (_, psi) = tilt_and_yaw(nav_from_imu);
        let d = turned(psi, self.imu_fixed[k]);
        // A small rotation φ moves the up axis by φ × z = (φ_y, −φ_x): φ = (d_N, −d_E) undoes d.
        rv2q(&Vector3::new(d[1], -d[0], 0.0)) * nav_from_imu
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nav::attitude::q2rv;
    use crate::sim::errors::{ImuErrorModel, ImuErrors, TriadErrors};
    use crate::sim::motion::{MotionSpec, Sway, Wave};
    use crate::sim::schedule::{Preset, Schedule, ScheduleSpec};
    use crate::sim::truth::{ImuTruth, TruthStart};

    const DEG_PER_H: f64 = std::f64::consts::PI / 180.0 / 3600.0;
    const AS: f64 = std::f64::consts::PI / 648_000.0;

    /// A moored ship swaying 0.5° in roll and pitch at latitude 30°, its IMU on a turntable
    /// (four-position, 90 s stops) with the paper's sensor errors (domain.md §6.4); yields the
    /// measured and the true `nav_from_imu` at the end.
    struct Mooring {
        truth: ImuTruth,
        errors: ImuErrorModel,
        rate_hz: f64,
        k: i64,
        start: TruthStart,
    }

    /// The IMU of `motion` at 30°N 114°E on a four-position turntable with the paper's biases
    /// and random walks (domain.md §6.4).
    fn ship(motion: MotionSpec, seed: u64, rate_hz: f64) -> (Mooring, ImuErrors) {
        let start = TruthStart {
            earth: EarthModel::default(),
            lat: 30f64.to_radians(),
            lon: 114f64.to_radians(),
            h: 0.0,
            t0_ns: 0,
        };
        let schedule =
            Schedule::new(&ScheduleSpec { preset: Preset::FourPosition, ..ScheduleSpec::default() }).unwrap();
        let truth = ImuTruth::new(&start, motion, Vector3::zeros(), UnitQuaternion::identity(), Some(schedule));
        let e = ImuErrors {
            gyro: TriadErrors { bias: [0.003, -0.0024, 0.002], random_walk: 0.0005, ..Default::default() },
            accel: TriadErrors { bias: [20.0, -20.0, 20.0], random_walk: 5.0, ..Default::default() },
        };
        (Mooring { truth, errors: ImuErrorModel::new(&e, seed), rate_hz, k: 0, start }, e)
    }

    fn mooring(seed: u64, rate_hz: f64, heading_deg: f64) -> (Mooring, ImuErrors) {
        let motion = MotionSpec {
            heading_deg,
            sway: Sway { roll: Wave::sine(0.5, 10.0, 0.0), pitch: Wave::sine(0.5, 8.0, 40.0), ..Sway::default() },
            ..MotionSpec::default()
        };
        ship(motion, seed, rate_hz)
    }

    impl Mooring {
        fn next(&mut self) -> (Vector3<f64>, Vector3<f64>, f64) {
            self.k += 1;
            let dt = 1.0 / self.rate_hz;
            let (th, dv) = self.truth.next((self.k as f64 * dt * 1e9).round() as i64, self.start.t0_ns).unwrap();
            let (th, dv, _, _) = self.errors.apply(th, dv, dt);
            (Vector3::from(th), Vector3::from(dv), dt)
        }
    }

    /// Attitude error (computed against true) as a rotation vector in ENU, arcsec.
    fn att_err_as(q: &UnitQuaternion<f64>, truth: &UnitQuaternion<f64>) -> Vector3<f64> {
        q2rv(&(q * truth.inverse())) / AS
    }

    #[test]
    fn coarse_alignment_without_gravity_or_with_nan_has_no_solution() {
        let site = Site { lat: 0.5, h: 0.0 };
        // No data; gravity but no rotation at all (not even the Earth's); NaN; infinite.
        for (th, dv) in [(0.0, 0.0), (0.0, 0.05), (f64::NAN, 0.05), (0.0, f64::INFINITY)] {
            let mut c = InertialCoarse::new(&EarthModel::default(), &site);
            while c.elapsed_s() < 120.0 {
                c.push(&Vector3::new(th, 0.0, 0.0), &Vector3::new(0.0, 0.0, dv), 0.01);
            }
            assert!(c.solve().is_none(), "{th} {dv}");
        }
    }

    #[test]
    fn coarse_alignment_holds_under_sway_with_the_table_turning() {
        let (mut m, _) = mooring(3, 100.0, 37.0);
        let site = Site { lat: m.start.lat, h: 0.0 };
        let mut c = InertialCoarse::new(&EarthModel::default(), &site);
        while c.elapsed_s() < 300.0 {
            let (th, dv, dt) = m.next();
            c.push(&th, &dv, dt);
        }
        let e = att_err_as(&c.solve().unwrap(), &m.truth.pva().q_nb);
        eprintln!("coarse after 300 s: level {:.1}″ {:.1}″, heading {:.0}″", e.x, e.y, e.z);
        // The same solution carried back to the window's first instant.
        let e0 = att_err_as(&c.solve_at_start().unwrap(), &m.truth.attitude(0.0));
        eprintln!("… at its start: level {:.1}″ {:.1}″, heading {:.0}″", e0.x, e0.y, e0.z);
        assert!((e0 - e).norm() < 5.0, "start {e0:?} against end {e:?}");
        // Level from gravity (≈ accelerometer bias / g ≈ 4″ plus the sway left in the integral);
        // heading from 300 s of Earth rotation: a degree or so.
        assert!(e.x.abs() < 60.0 && e.y.abs() < 60.0 && e.z.abs() < 2.0 * 3600.0, "{e:?}");
    }

    fn fine_config() -> FineConfig {
        let g = 9.79;
        FineConfig {
            propagate_s: 0.1,
            zupt_s: 1.0,
            zupt_sigma_mps: 0.005,
            zero_velocity: true,
            arw: 0.0005 * DEG_PER_H * 60.0,
            vrw: 5e-6 * g,
            sigma0: [60.0 * AS, 1f64.to_radians(), 0.1, 10.0, 0.01 * DEG_PER_H, 100e-6 * g],
        }
    }

    /// Issue 14's mooring case: 2 h, coarse over the first 300 s, fine after it; heading within
    /// 3σ of the filter and below the gyrocompass limit, level within 2″, the horizontal gyro
    /// biases within 3σ. Their σ after 2 h is ARW-limited: 0.00073 °/h with 5 mm/s zero-velocity
    /// updates at 1 Hz, 0.0005 with 1 mm/s at 10 Hz (seeds 5–7: errors 0.2–2.1σ) — the issue's
    /// 0.0005 °/h is that edge, not a margin (noted).
    #[test]
    fn fine_alignment_at_the_mooring_meets_the_gyrocompass_limit() {
        let (mut m, e) = mooring(5, 100.0, 37.0);
        let site = Site { lat: m.start.lat, h: 0.0 };
        let earth = EarthModel::default();
        let mut c = InertialCoarse::new(&earth, &site);
        while c.elapsed_s() < 300.0 {
            let (th, dv, dt) = m.next();
            c.push(&th, &dv, dt);
        }
        let at = FineStart { lat: site.lat, lon: m.start.lon, h: 0.0, v_n: Vector3::zeros() };
        let mut f = FineAlign::new(fine_config(), &earth, &at, c.solve().unwrap());
        while f.state().t_s < 6900.0 {
            let (th, dv, dt) = m.next();
            f.push(&th, &dv, dt);
        }
        let s = f.state();
        let err = att_err_as(&s.nav_from_imu, &m.truth.pva().q_nb);
        let sig = [s.sigma[0] / AS, s.sigma[1] / AS, s.sigma[2] / AS];
        let gb = Vector3::from(e.gyro.bias) * DEG_PER_H;
        let db = (s.gyro_bias - gb) / DEG_PER_H;
        let horizontal = (gb.x * gb.x + gb.y * gb.y).sqrt();
        let limit = horizontal / (earth.omega_ie_radps * site.lat.cos()) / AS;
        eprintln!(
            "fine after 2 h: level {:.2}″ {:.2}″ (σ {:.2} {:.2}), heading {:.1}″ (σ {:.1}; gyrocompass limit of the \
             horizontal bias {limit:.0}″); gyro bias error {:.5} {:.5} {:.5} °/h (σ {:.5} {:.5} {:.5})",
            err.x,
            err.y,
            sig[0],
            sig[1],
            err.z,
            sig[2],
            db.x,
            db.y,
            db.z,
            s.sigma[9] / DEG_PER_H,
            s.sigma[10] / DEG_PER_H,
            s.sigma[11] / DEG_PER_H
        );
        assert!(err.x.abs() < 2.0 && err.y.abs() < 2.0, "level {err:?}");
        assert!(err.z.abs() < 3.0 * sig[2] && err.z.abs() < limit, "heading {}″, σ {}″, limit {limit}″", err.z, sig[2]);
        let sb = [s.sigma[9] / DEG_PER_H, s.sigma[10] / DEG_PER_H];
        assert!(
            db.x.abs() < 3.0 * sb[0] && db.y.abs() < 3.0 * sb[1],
            "horizontal gyro bias error {db:?} °/h, σ {sb:?}"
        );
        assert!(sb[0] < 0.001 && sb[1] < 0.001, "the rotation makes the horizontal biases observable: σ {sb:?} °/h");
        // The accelerometer biases within 3σ (horizontal σ ≈ 0.2 µg: the table's turning
        // separates them from the tilt).
        let ug = 9.79e-6;
        for k in 0..3 {
            let (est, sig) = (s.accel_bias[k] / ug, s.sigma[12 + k] / ug);
            assert!(
                (est - e.accel.bias[k]).abs() < 3.0 * sig,
                "accel bias {k}: {est} µg, σ {sig}, true {}",
                e.accel.bias[k]
            );
        }
    }

    /// Issue 14's in-motion case: 2 h at 10 kn on 045° with sway (roll 5°, pitch 3°, yaw 2°), the
    /// IMU on its turntable, 1 Hz position fixes with 3 m noise, no zero-velocity updates: the
    /// heading achieved is within 3σ of the filter, the level within 3σ, the position within
    /// the fixes' noise.
    #[test]
    fn fine_alignment_under_way_on_position_fixes() {
        let motion = MotionSpec {
            speed_kn: 10.0,
            heading_deg: 45.0,
            sway: Sway {
                roll: Wave::sine(5.0, 10.0, 0.0),
                pitch: Wave::sine(3.0, 8.0, 40.0),
                yaw: Wave::sine(2.0, 12.0, 70.0),
                ..Sway::default()
            },
            ..MotionSpec::default()
        };
        let (mut m, _) = ship(motion, 11, 100.0);
        let earth = EarthModel::default();
        let mut rng = crate::sim::errors::Rng::new(99);
        let mut fix_of = |p: &crate::nav::mech::Pva| {
            let a = earth.at(p.lat, p.h, &[0.0; 3]);
            PositionFix {
                lat: p.lat + 3.0 * rng.gauss() * a.inv_rm_h,
                lon: p.lon + 3.0 * rng.gauss() * a.inv_rn_h * a.inv_cos_lat,
                h: p.h + 3.0 * rng.gauss(),
                sigma_h_m: 3.0,
                sigma_v_m: 3.0,
            }
        };
        let cfg = FineConfig { zero_velocity: false, ..fine_config() };
        let settings = AlignSettings { coarse_s: 300.0, window_s: 7200.0, fine: cfg };
        let p0 = m.truth.pva();
        let mut a =
            Alignment::new(settings, &earth, &FineStart { lat: p0.lat, lon: p0.lon, h: p0.h, v_n: Vector3::zeros() });
        a.fix(&fix_of(p0));
        let r = loop {
            let (th, dv, dt) = m.next();
            if let Some(r) = a.push(&th, &dv, dt).unwrap() {
                break r;
            }
            if m.k % 100 == 0 {
                a.fix(&fix_of(m.truth.pva()));
            }
        };
        let s = r.fine;
        let p = m.truth.pva();
        let err = att_err_as(&s.nav_from_imu, &p.q_nb);
        let sig = [s.sigma[0] / AS, s.sigma[1] / AS, s.sigma[2] / AS];
        let at = earth.at(p.lat, p.h, &[0.0; 3]);
        let dpos = ((s.lat - p.lat) * at.rm_h).hypot((s.lon - p.lon) * at.rn_h * at.cos_lat);
        let dv = (s.v_n - p.v_n).norm();
        eprintln!(
            "under way after 2 h: level {:.1}″ {:.1}″ (σ {:.1} {:.1}), heading {:.1}″ (σ {:.1}), position {dpos:.2} m, \
             velocity {dv:.3} m/s; converged {:?}, heading converged after {:?} s",
            err.x,
            err.y,
            sig[0],
            sig[1],
            err.z,
            sig[2],
            r.converged(),
            r.convergence_s[2]
        );
        for i in 0..3 {
            assert!(err[i].abs() < 3.0 * sig[i], "axis {i}: {}″ against σ {}″", err[i], sig[i]);
        }
        assert!(sig[2] < 600.0, "the heading is observable under way: σ {}″", sig[2]);
        assert!(dpos < 3.0 && dv < 0.05, "position {dpos} m, velocity {dv} m/s");
        assert!(r.convergence_s[2].is_some_and(|t| t > 300.0 && t <= 7200.0), "{:?}", r.convergence_s);
    }

    /// Pairs of attitudes of two IMUs on one swaying ship (a 0.5° sine roll, which the fit must
    /// not see), each at yaw ψ_k(t) with its up axis off by c_k + R(ψ_k)·ε_k (plus 0.2″ of noise).
    fn modulated(
        c: [[f64; 2]; 2],
        eps: [[f64; 2]; 2],
        yaws_deg: [&[f64]; 2],
        n: usize,
    ) -> Vec<(UnitQuaternion<f64>, UnitQuaternion<f64>)> {
        noisy(c, eps, yaws_deg, n, 0.2)
    }

    /// [`modulated`] with `noise_arcsec` of noise on each tilt.
    fn noisy(
        c: [[f64; 2]; 2],
        eps: [[f64; 2]; 2],
        yaws_deg: [&[f64]; 2],
        n: usize,
        noise_arcsec: f64,
    ) -> Vec<(UnitQuaternion<f64>, UnitQuaternion<f64>)> {
        let mut rng = crate::sim::errors::Rng::new(3);
        (0..n)
            .map(|i| {
                let sway = Vector3::new((0.5f64).to_radians() * (i as f64 * 0.7).sin(), 0.0, 0.0);
                let mut one = |k: usize| {
                    let y = yaws_deg[k];
                    let psi = y[(i * 7 + 3 * k) * y.len() / n % y.len()].to_radians();
                    let d = turned(psi, eps[k]);
                    let t = [
                        c[k][0] + d[0] + noise_arcsec * AS * rng.gauss(),
                        c[k][1] + d[1] + noise_arcsec * AS * rng.gauss(),
                    ];
                    rv2q(&Vector3::new(-t[1], t[0], 0.0))
                        * rv2q(&sway)
                        * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), psi)
                };
                (one(0), one(1))
            })
            .collect()
    }

    const FOUR: &[f64] = &[0.0, 90.0, 180.0, 270.0, 180.0, 90.0];

    #[test]
    fn level_modulation_separates_each_imu_fixed_error_under_sway() {
        let c = [[0.0, 0.0], [-0.3 * AS, 13.0 * AS]];
        let eps = [[10.0 * AS, -10.0 * AS], [10.0 * AS, 10.0 * AS]];
        let p = modulated(c, eps, [FOUR, &[90.0, 180.0, 270.0, 0.0, 270.0]], 3600);
        let f = level_modulation(&p).expect("the tables at positions apart separate it");
        for k in 0..2 {
            for (got, want) in f.imu_fixed[k].iter().zip(eps[k]) {
                assert!((got - want).abs() < 0.1 * AS, "ε {k}: {:?}", f.imu_fixed[k].map(|x| x / AS));
            }
            assert!((f.tilt_difference_en[k] - (c[0][k] - c[1][k])).abs() < 0.1 * AS);
        }
        assert!(f.rms_residual / AS < 0.5, "the sway is not in the residual: {}″", f.rms_residual / AS);
        // The corrected up axis of A's last attitude is off by A's c plus the sway alone.
        let (qa, _) = p.last().unwrap();
        let fixed = f.without_modulation(0, qa);
        let (u, u0) = (fixed * Vector3::z(), qa * Vector3::z());
        let (_, psi) = tilt_and_yaw(qa);
        let d = turned(psi, eps[0]);
        assert!(((u0.x - u.x) - d[0]).abs() < 0.2 * AS && ((u0.y - u.y) - d[1]).abs() < 0.2 * AS);
        // The yaw is left as it was.
        let (x, x0) = (fixed * Vector3::x(), qa * Vector3::x());
        assert!((x.y.atan2(x.x) - x0.y.atan2(x0.x)).abs() < 1e-6);
    }

    #[test]
    fn level_modulation_needs_the_tables_at_positions_apart() {
        let e = [[10.0 * AS; 2]; 2];
        let fit = |ya: &[f64], yb: &[f64], n| level_modulation(&modulated([[0.0; 2]; 2], e, [ya, yb], n));
        assert!(fit(&[45.0], FOUR, 3600).is_none(), "A at one position");
        assert!(fit(&[0.0, 2.0], FOUR, 3600).is_none(), "A's positions 2° apart");
        assert!(fit(FOUR, FOUR, 59).is_none(), "too few pairs");
        assert!(fit(FOUR, FOUR, 3600).is_none(), "both tables turning in step");
        let other: &[f64] = &[90.0, 180.0, 270.0, 0.0];
        let f = fit(FOUR, other, 600).expect("separable");
        assert!(
            f.sigma_imu_fixed.iter().flatten().all(|&s| s > 0.005 * AS && s < 0.05 * AS),
            "{:?}",
            f.sigma_imu_fixed
        );
        // 60″ of noise over 100 pairs: ε known to ~6″ only, not used.
        assert!(level_modulation(&noisy([[0.0; 2]; 2], e, [FOUR, other], 100, 60.0)).is_none(), "too noisy");
    }
}
