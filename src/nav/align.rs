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

/// Earth rate in ENU at `lat`, rad/s, and the magnitude of gravity there, m/s².
fn earth_at(earth: &EarthModel, site: &Site) -> (Vector3<f64>, f64) {
    let e = earth.at(site.lat, site.h, &[0.0; 3]);
    (Vector3::from(e.omega_ie_n), e.g)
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
    /// Zero-velocity measurement interval, s, and its 1σ, m/s (the mooring's sway and surge).
    pub zupt_s: f64,
    pub zupt_sigma_mps: f64,
    /// Angle and velocity random walk of the sensors, rad/√s and m/s/√s.
    pub arw: f64,
    pub vrw: f64,
    /// Initial 1σ: level and heading (rad), velocity (m/s), gyro bias (rad/s), accel bias (m/s²).
    pub sigma0: [f64; 5],
}

/// One state's estimate, the filter's 1σ of it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FineState {
    pub t_s: f64,
    pub nav_from_imu: UnitQuaternion<f64>,
    pub v_n: Vector3<f64>,
    /// Gyro bias (rad/s) and accelerometer bias (m/s²) in p.
    pub gyro_bias: Vector3<f64>,
    pub accel_bias: Vector3<f64>,
    /// 1σ of φ (rad, ENU), δv (m/s), ε (rad/s), ∇ (m/s²).
    pub sigma: [f64; 12],
}

type V12 = SVector<f64, 12>;
type M12 = SMatrix<f64, 12, 12>;

/// 12-state fine alignment on a known site (Groves 2013 §14.3; Titterton & Weston ch. 10;
/// PSINS `alignvn.m`): attitude error φ (PSINS convention, computed = (I − [φ×])·true), velocity
/// error δv, gyro bias ε and accelerometer bias ∇ in p. The nominal attitude and velocity run
/// at the sample rate; the covariance at `propagate_s` on the accumulated increments with
/// Φ = I + FT + (FT)²/2; each zero-velocity update is fed back (closed loop) and the states reset.
#[derive(Debug, Clone)]
pub struct FineAlign {
    cfg: FineConfig,
    w_ie: Vector3<f64>,
    g_n: Vector3<f64>,
    q_np: UnitQuaternion<f64>,
    v_n: Vector3<f64>,
    gyro_bias: Vector3<f64>,
    accel_bias: Vector3<f64>,
    p: M12,
    t: f64,
    /// Since the last propagation: Σ C^n_p·dt, Σ C^n_p·dv (s, m/s), seconds.
    c_dt: Matrix3<f64>,
    f_dt: Vector3<f64>,
    acc_s: f64,
    since_zupt_s: f64,
}

impl FineAlign {
    pub fn new(cfg: FineConfig, earth: &EarthModel, site: &Site, nav_from_imu: UnitQuaternion<f64>) -> Self {
        let (w_ie, g) = earth_at(earth, site);
        let [lev, head, vel, gb, ab] = cfg.sigma0;
        let d = [lev, lev, head, vel, vel, vel, gb, gb, gb, ab, ab, ab];
        Self {
            cfg,
            w_ie,
            g_n: Vector3::new(0.0, 0.0, -g),
            q_np: nav_from_imu,
            v_n: Vector3::zeros(),
            gyro_bias: Vector3::zeros(),
            accel_bias: Vector3::zeros(),
            p: M12::from_diagonal(&V12::from_iterator(d.iter().map(|x| x * x))),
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
        let c = *self.q_np.to_rotation_matrix().matrix();
        let dv_n = c * (dvc + 0.5 * dth.cross(&dvc));
        self.v_n += dv_n + (self.g_n - 2.0 * self.w_ie.cross(&self.v_n)) * dt;
        // The navigation frame turns with the Earth; p turns by the gyros' angle.
        self.q_np = rv2q(&(-self.w_ie * dt)) * self.q_np * rv2q(&dth);
        self.c_dt += c * dt;
        self.f_dt += dv_n;
        self.acc_s += dt;
        self.t += dt;
        self.since_zupt_s += dt;
        if self.acc_s >= self.cfg.propagate_s {
            self.propagate();
        }
        if self.since_zupt_s >= self.cfg.zupt_s {
            self.propagate();
            self.zero_velocity_update();
            self.since_zupt_s = 0.0;
        }
    }

    fn propagate(&mut self) {
        let t = self.acc_s;
        if t <= 0.0 {
            return;
        }
        let c = self.c_dt / t;
        let f = self.f_dt / t;
        let mut fm = M12::zeros();
        let wx = self.w_ie.cross_matrix();
        fm.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-wx));
        fm.fixed_view_mut::<3, 3>(0, 6).copy_from(&(-c));
        fm.fixed_view_mut::<3, 3>(3, 0).copy_from(&f.cross_matrix());
        fm.fixed_view_mut::<3, 3>(3, 3).copy_from(&(-2.0 * wx));
        fm.fixed_view_mut::<3, 3>(3, 9).copy_from(&c);
        let ft = fm * t;
        let phi = M12::identity() + ft + 0.5 * ft * ft;
        let mut q = M12::zeros();
        for i in 0..3 {
            q[(i, i)] = self.cfg.arw * self.cfg.arw * t;
            q[(3 + i, 3 + i)] = self.cfg.vrw * self.cfg.vrw * t;
        }
        self.p = phi * self.p * phi.transpose() + q;
        self.c_dt = Matrix3::zeros();
        self.f_dt = Vector3::zeros();
        self.acc_s = 0.0;
    }

    /// z = v_n − 0, H = [0 I 0 0]; Joseph form; the estimate fed back and the states reset.
    fn zero_velocity_update(&mut self) {
        let r = self.cfg.zupt_sigma_mps * self.cfg.zupt_sigma_mps;
        let mut h = SMatrix::<f64, 3, 12>::zeros();
        h.fixed_view_mut::<3, 3>(0, 3).copy_from(&Matrix3::identity());
        let s = h * self.p * h.transpose() + Matrix3::from_diagonal_element(r);
        let Some(s_inv) = s.try_inverse() else { return };
        let k = self.p * h.transpose() * s_inv;
        let x: V12 = k * self.v_n;
        let ikh = M12::identity() - k * h;
        self.p = ikh * self.p * ikh.transpose() + k * (r * k.transpose());
        let phi = Vector3::new(x[0], x[1], x[2]);
        self.q_np = rv2q(&phi) * self.q_np;
        self.v_n -= Vector3::new(x[3], x[4], x[5]);
        self.gyro_bias += Vector3::new(x[6], x[7], x[8]);
        self.accel_bias += Vector3::new(x[9], x[10], x[11]);
    }

    pub fn state(&self) -> FineState {
        FineState {
            t_s: self.t,
            nav_from_imu: self.q_np,
            v_n: self.v_n,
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
    pub sigma0: [f64; 5],
    pub lat: f64,
    pub omega_ie: f64,
}

impl AlignResult {
    /// The gyrocompass limit of the estimated horizontal gyro bias, rad: the heading error it
    /// would leave uncompensated on a base that does not rotate, |ε_h| / (Ω_ie cos L).
    pub fn gyrocompass_limit_rad(&self) -> f64 {
        let b = self.fine.gyro_bias;
        (b.x * b.x + b.y * b.y).sqrt() / (self.omega_ie * self.lat.cos())
    }

    /// The states the window made observable: σ at least halved from its prior
    /// (names: roll/pitch/heading error, velocity, gyro and accelerometer bias axes of p).
    pub fn converged(&self) -> Vec<&'static str> {
        const NAMES: [&str; 12] = [
            "tilt_e", "tilt_n", "heading", "v_e", "v_n", "v_u", "gyro_x", "gyro_y", "gyro_z", "accel_x", "accel_y",
            "accel_z",
        ];
        let [lev, head, vel, gb, ab] = self.sigma0;
        let prior = [lev, lev, head, vel, vel, vel, gb, gb, gb, ab, ab, ab];
        (0..12).filter(|&i| self.fine.sigma[i] <= 0.5 * prior[i]).map(|i| NAMES[i]).collect()
    }
}

/// One alignment window, coarse then fine, fed sample by sample.
#[derive(Debug, Clone)]
pub enum Alignment {
    Coarse {
        c: InertialCoarse,
        settings: AlignSettings,
        earth: EarthModel,
        site: Site,
    },
    Fine {
        f: Box<FineAlign>,
        /// The coarse result at the coarse phase's end and at the window's start.
        coarse: (UnitQuaternion<f64>, UnitQuaternion<f64>),
        settings: AlignSettings,
        site: Site,
        earth: EarthModel,
    },
}

impl Alignment {
    pub fn new(settings: AlignSettings, earth: &EarthModel, site: &Site) -> Self {
        Alignment::Coarse { c: InertialCoarse::new(earth, site), settings, earth: *earth, site: *site }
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

    /// One sample; the result once the window is complete. Err when the coarse alignment has no
    /// solution (no specific force or no rotation seen).
    pub fn push(&mut self, dtheta: &Vector3<f64>, dv: &Vector3<f64>, dt: f64) -> Result<Option<AlignResult>, String> {
        match self {
            Alignment::Coarse { c, settings, earth, site } => {
                c.push(dtheta, dv, dt);
                if c.elapsed_s() >= settings.coarse_s {
                    let q = c.solve().ok_or_else(|| {
                        format!(
                            "coarse alignment over {:.0} s has no solution (no gravity or no rotation seen)",
                            c.elapsed_s()
                        )
                    })?;
                    let q0 = c.solve_at_start().unwrap_or(q);
                    let f = Box::new(FineAlign::new(settings.fine, earth, site, q));
                    *self = Alignment::Fine { f, coarse: (q, q0), settings: *settings, site: *site, earth: *earth };
                }
                Ok(None)
            }
            Alignment::Fine { f, coarse, settings, site, earth } => {
                f.push(dtheta, dv, dt);
                let st = f.state();
                let finite = st.nav_from_imu.coords.iter().chain(st.sigma.iter()).all(|x| x.is_finite());
                if !finite {
                    return Err(format!(
                        "the fine alignment diverged {:.0} s into its window",
                        settings.coarse_s + st.t_s
                    ));
                }
                Ok((st.t_s + settings.coarse_s >= settings.window_s).then_some(AlignResult {
                    coarse_nav_from_imu: coarse.0,
                    coarse_nav_from_imu_at_start: coarse.1,
                    fine: st,
                    sigma0: settings.fine.sigma0,
                    lat: site.lat,
                    omega_ie: earth.omega_ie_radps,
                }))
            }
        }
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

    fn mooring(seed: u64, rate_hz: f64, heading_deg: f64) -> (Mooring, ImuErrors) {
        let start = TruthStart {
            earth: EarthModel::default(),
            lat: 30f64.to_radians(),
            lon: 114f64.to_radians(),
            h: 0.0,
            t0_ns: 0,
        };
        let motion = MotionSpec {
            heading_deg,
            sway: Sway { roll: Wave::sine(0.5, 10.0, 0.0), pitch: Wave::sine(0.5, 8.0, 40.0), ..Sway::default() },
            ..MotionSpec::default()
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
            arw: 0.0005 * DEG_PER_H * 60.0,
            vrw: 5e-6 * g,
            sigma0: [60.0 * AS, 1f64.to_radians(), 0.1, 0.01 * DEG_PER_H, 100e-6 * g],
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
        let mut f = FineAlign::new(fine_config(), &earth, &site, c.solve().unwrap());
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
            s.sigma[6] / DEG_PER_H,
            s.sigma[7] / DEG_PER_H,
            s.sigma[8] / DEG_PER_H
        );
        assert!(err.x.abs() < 2.0 && err.y.abs() < 2.0, "level {err:?}");
        assert!(err.z.abs() < 3.0 * sig[2] && err.z.abs() < limit, "heading {}″, σ {}″, limit {limit}″", err.z, sig[2]);
        let sb = [s.sigma[6] / DEG_PER_H, s.sigma[7] / DEG_PER_H];
        assert!(
            db.x.abs() < 3.0 * sb[0] && db.y.abs() < 3.0 * sb[1],
            "horizontal gyro bias error {db:?} °/h, σ {sb:?}"
        );
        assert!(sb[0] < 0.001 && sb[1] < 0.001, "the rotation makes the horizontal biases observable: σ {sb:?} °/h");
    }
}
