//! Strapdown mechanization from increments (dθ, dv per sample, integer-ns time stamps).
//!
//! One update per sample, "single sample plus previous" coning and sculling (KF-GINS
//! `insmech.cpp`; PSINS `CIMU::Update` one-plus-previous mode), in the ENU frame:
//!
//! 1. Earth quantities (radii, ω_ie, ω_en, gravity) once per step at the midpoint, extrapolated
//!    from the previous step's acceleration (PSINS `insupdate.m`).
//! 2. Velocity: Δv_b = dv + ½ dθ×dv + c(dθ₋×dv + dv₋×dθ); v += (I − [ζ/2×]) C_nb Δv_b +
//!    (g − (2ω_ie + ω_en)×v_mid)·T, with ζ = ω_in·T.
//! 3. Position: trapezoidal velocity on latitude, longitude, height.
//! 4. Attitude: φ = dθ + c dθ₋×dθ; q_nb ← q(−ζ) ⊗ q_nb ⊗ q(φ); renormalised every step.
//!
//! The two-interval coefficient c is 1/12 for equal intervals and T₂²/(6T₁(T₁+T₂)) in general
//! (derived for a rate linear in time over the two intervals), so jittered time stamps are
//! handled. A gap above the configured limit is an error: its motion is missing and it is
//! never bridged silently.

use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use super::attitude::{q2rv, rv2q, SinCosNear};
use super::earth::{EarthAt, EarthModel};

/// Coning/sculling correction.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Coning {
    /// Single sample plus previous (c = 1/12 for uniform sampling).
    #[default]
    OnePlusPrevious,
    /// No coning or sculling correction (rotation correction ½dθ×dv kept): for comparison.
    None,
}

/// Vertical channel.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(tag = "mode", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Vertical {
    /// Pure inertial; diverges with a time constant of about 570 s.
    #[default]
    Free,
    /// Height and vertical velocity reset to the reference every step (PSINS `rsinsst.m`).
    Hold { height_m: f64 },
    /// Second-order damping loop against a reference height (PSINS `inspure.m` mode 'b',
    /// after Qin, Inertial Navigation, eq. 7.5.3): natural frequency `omega_n`, damping `xi`.
    Damp { height_m: f64, omega_n: f64, xi: f64 },
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MechConfig {
    pub earth: EarthModel,
    pub coning: Coning,
    pub vertical: Vertical,
    /// Largest sample interval accepted, ns; a longer one is a gap.
    pub max_dt_ns: i64,
}

impl Default for MechConfig {
    fn default() -> Self {
        Self {
            earth: EarthModel::default(),
            coning: Coning::default(),
            vertical: Vertical::default(),
            max_dt_ns: 100_000_000,
        }
    }
}

/// Position, velocity and attitude at a time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pva {
    pub t_ns: i64,
    /// Latitude, longitude (rad), height (m).
    pub lat: f64,
    pub lon: f64,
    pub h: f64,
    /// ENU velocity, m/s.
    pub v_n: Vector3<f64>,
    /// `nav_from_body`.
    pub q_nb: UnitQuaternion<f64>,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MechError {
    #[error("gap of {dt_ns} ns before t_ns {t_ns} (limit {limit_ns} ns): samples are missing; not bridged")]
    Gap { t_ns: i64, dt_ns: i64, limit_ns: i64 },
    #[error("time goes backwards at t_ns {t_ns} (previous {prev_ns})")]
    Backwards { t_ns: i64, prev_ns: i64 },
    #[error("non-finite increment at t_ns {t_ns}")]
    NonFinite { t_ns: i64 },
}

#[inline]
fn cross(a: &[f64; 3], b: &[f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

/// The integrator.
#[derive(Debug, Clone)]
pub struct Mechanizer {
    pub cfg: MechConfig,
    pub pva: Pva,
    prev: Option<([f64; 3], [f64; 3], f64)>,
    /// Last navigation-frame acceleration, for the midpoint extrapolation.
    acc_n: [f64; 3],
    /// 1/(meridian radius + h) at the last midpoint.
    inv_rm_h: f64,
    /// sin/cos of the midpoint latitude, which moves by nanoradians a step.
    sc_lat: SinCosNear,
    /// Steps taken.
    pub steps: u64,
}

impl Mechanizer {
    pub fn new(cfg: MechConfig, pva: Pva) -> Self {
        let inv_rm_h = cfg.earth.at(pva.lat, pva.h, &[0.0; 3]).inv_rm_h;
        Self { cfg, pva, prev: None, acc_n: [0.0; 3], inv_rm_h, sc_lat: SinCosNear::default(), steps: 0 }
    }

    /// Uses a sample only as the "previous" of the next one (the sample at the initial time:
    /// its interval ends where the initial state is given).
    pub fn seed(&mut self, dtheta: [f64; 3], dv: [f64; 3], dt_s: f64) {
        self.prev = Some((dtheta, dv, dt_s));
    }

    /// Sets the reference height of a held or damped vertical channel (an external height
    /// source: sea level with tide, a depth gauge, the reference channel).
    pub fn set_reference_height(&mut self, h: f64) {
        match &mut self.cfg.vertical {
            Vertical::Hold { height_m } | Vertical::Damp { height_m, .. } => *height_m = h,
            Vertical::Free => {}
        }
    }

    /// Integrates one sample whose interval is (pva.t_ns, t_ns].
    #[inline]
    pub fn step(&mut self, t_ns: i64, dtheta: [f64; 3], dv: [f64; 3]) -> Result<(), MechError> {
        let t = self.interval_s(t_ns)?;
        let mid = self.midpoint(t);
        self.commit(t_ns, t, mid, dtheta, dv)
    }

    /// The interval (s) from the state's time to `t_ns`, which must be later and within the
    /// configured gap limit.
    #[inline]
    fn interval_s(&self, t_ns: i64) -> Result<f64, MechError> {
        let dt_ns = t_ns - self.pva.t_ns;
        if dt_ns <= 0 {
            return Err(MechError::Backwards { t_ns, prev_ns: self.pva.t_ns });
        }
        if dt_ns > self.cfg.max_dt_ns {
            return Err(MechError::Gap { t_ns, dt_ns, limit_ns: self.cfg.max_dt_ns });
        }
        Ok(dt_ns as f64 * 1e-9)
    }

    /// The step to `t_ns` (`t` s later) with finite increments and the midpoint quantities `mid`.
    #[inline]
    fn commit(&mut self, t_ns: i64, t: f64, mid: Mid, dtheta: [f64; 3], dv: [f64; 3]) -> Result<(), MechError> {
        if !(dtheta.iter().chain(&dv).all(|x| x.is_finite())) {
            return Err(MechError::NonFinite { t_ns });
        }
        self.step_dt(t, mid, dtheta, dv);
        self.pva.t_ns = t_ns;
        Ok(())
    }

    /// Step quantities that do not depend on this sample's increments: the midpoint Earth
    /// quantities and the two-interval coefficient. Shared by `step` and `inverse_step`.
    #[inline]
    fn midpoint(&mut self, t: f64) -> Mid {
        let p = &self.pva;
        let v = [p.v_n.x, p.v_n.y, p.v_n.z];
        // Earth quantities at the midpoint, extrapolated with the last acceleration. The
        // meridian radius of the previous midpoint is close enough for the half-step
        // extrapolation (it changes by < 1e-9 relative per step).
        let v_mid = [v[0] + 0.5 * t * self.acc_n[0], v[1] + 0.5 * t * self.acc_n[1], v[2] + 0.5 * t * self.acc_n[2]];
        let lat_mid = p.lat + 0.5 * t * v_mid[1] * self.inv_rm_h;
        let h_mid = p.h + 0.5 * t * v_mid[2];
        let e: EarthAt = self.cfg.earth.at_sin_cos(self.sc_lat.get(lat_mid), h_mid, &v_mid);
        let w_in =
            [e.omega_ie_n[0] + e.omega_en_n[0], e.omega_ie_n[1] + e.omega_en_n[1], e.omega_ie_n[2] + e.omega_en_n[2]];
        let zeta = [w_in[0] * t, w_in[1] * t, w_in[2] * t];
        // Two-interval coefficient (1/12 for uniform sampling).
        let (pth, pdv, c) = match (self.prev, self.cfg.coning) {
            (Some((pth, pdv, t1)), Coning::OnePlusPrevious) if t1 == t => (pth, pdv, 1.0 / 12.0),
            (Some((pth, pdv, t1)), Coning::OnePlusPrevious) if t1 > 0.0 => (pth, pdv, t * t / (6.0 * t1 * (t1 + t))),
            _ => ([0.0; 3], [0.0; 3], 0.0),
        };
        let w2 = [
            2.0 * e.omega_ie_n[0] + e.omega_en_n[0],
            2.0 * e.omega_ie_n[1] + e.omega_en_n[1],
            2.0 * e.omega_ie_n[2] + e.omega_en_n[2],
        ];
        let cor = cross(&w2, &v_mid);
        // Gravity and Coriolis velocity change over the step.
        let dv_g = [-cor[0] * t, -cor[1] * t, (-e.g - cor[2]) * t];
        Mid { e, zeta, pth, pdv, c, dv_g }
    }

    /// The step over `t` s with this state's midpoint quantities `mid`.
    #[inline]
    fn step_dt(&mut self, t: f64, mid: Mid, dth: [f64; 3], dv: [f64; 3]) {
        let Mid { e, zeta, pth, pdv, c, dv_g } = mid;
        let p = &mut self.pva;
        let v = [p.v_n.x, p.v_n.y, p.v_n.z];

        // Velocity.
        let rot = cross(&dth, &dv);
        let s1 = cross(&pth, &dv);
        let s2 = cross(&pdv, &dth);
        let dvb = Vector3::new(
            dv[0] + 0.5 * rot[0] + c * (s1[0] + s2[0]),
            dv[1] + 0.5 * rot[1] + c * (s1[1] + s2[1]),
            dv[2] + 0.5 * rot[2] + c * (s1[2] + s2[2]),
        );
        let f_n = p.q_nb * dvb;
        let f_n = [f_n.x, f_n.y, f_n.z];
        let zf = cross(&zeta, &f_n);
        let dv_n = [f_n[0] - 0.5 * zf[0] + dv_g[0], f_n[1] - 0.5 * zf[1] + dv_g[1], f_n[2] - 0.5 * zf[2] + dv_g[2]];
        let v_new = [v[0] + dv_n[0], v[1] + dv_n[1], v[2] + dv_n[2]];
        self.inv_rm_h = e.inv_rm_h;
        let inv_t = 1.0 / t;
        self.acc_n = [dv_n[0] * inv_t, dv_n[1] * inv_t, dv_n[2] * inv_t];

        // Position (trapezoidal velocity, radii at the midpoint).
        let mut v_new = v_new;
        p.lat += 0.5 * t * (v[1] + v_new[1]) * e.inv_rm_h;
        p.lon += 0.5 * t * (v[0] + v_new[0]) * e.inv_rn_h * e.inv_cos_lat;
        match self.cfg.vertical {
            Vertical::Free => p.h += 0.5 * t * (v[2] + v_new[2]),
            Vertical::Hold { height_m } => {
                p.h = height_m;
                v_new[2] = 0.0;
            }
            Vertical::Damp { height_m, omega_n, xi } => {
                // K2 = ωn² + 2g/R, K1 = 2ξ√(K2 − 2g/R) (PSINS inspure 'b').
                let r = (e.rm_h * e.rn_h).sqrt();
                let k2 = omega_n * omega_n + 2.0 * e.g / r;
                let k1 = 2.0 * xi * (k2 - 2.0 * e.g / r).max(0.0).sqrt();
                let dh = p.h - height_m;
                v_new[2] -= k2 * dh * t;
                p.h += 0.5 * t * (v[2] + v_new[2]) - k1 * dh * t;
            }
        }
        p.v_n = Vector3::new(v_new[0], v_new[1], v_new[2]);

        // Attitude.
        let ct = cross(&pth, &dth);
        let phi = Vector3::new(dth[0] + c * ct[0], dth[1] + c * ct[1], dth[2] + c * ct[2]);
        let q_nn = rv2q(&Vector3::new(-zeta[0], -zeta[1], -zeta[2]));
        let q = q_nn * p.q_nb * rv2q(&phi);
        p.q_nb = UnitQuaternion::new_normalize(q.into_inner());

        self.prev = Some((dth, dv, t));
        self.steps += 1;
    }

    /// Inverse mechanization (in the manner of PSINS `avp2imu`): the increments that take the
    /// current state to attitude `q_target` and velocity `v_target` at `t_ns` under exactly this
    /// mechanization, then the step with them. Position follows from the velocities as the
    /// mechanization integrates it, so a replay of the increments reproduces the whole state to
    /// rounding. The vertical channel must be `Free`.
    pub fn inverse_step(
        &mut self,
        t_ns: i64,
        q_target: &UnitQuaternion<f64>,
        v_target: &Vector3<f64>,
    ) -> Result<([f64; 3], [f64; 3]), MechError> {
        let t = self.interval_s(t_ns)?;
        let mid = self.midpoint(t);
        let Mid { zeta, pth, pdv, c, dv_g, .. } = mid;
        let p = &self.pva;
        // Attitude: q_k = q(−ζ) q_{k−1} q(φ) ⇒ q(φ) = q_{k−1}⁻¹ q(ζ) q_k; φ = (I + c[pθ×]) dθ.
        let q_nn_inv = rv2q(&Vector3::new(zeta[0], zeta[1], zeta[2]));
        let phi = q2rv(&(p.q_nb.inverse() * q_nn_inv * q_target));
        let pth_v = Vector3::from(pth);
        let dth = solve_i_plus_skew(&(pth_v * c), &phi);
        // Velocity: v_k − v_{k−1} − Δv_g = (I − ½[ζ×]) C_nb Δv_b.
        let w = v_target - p.v_n - Vector3::from(dv_g);
        let f_n = solve_i_plus_skew(&(Vector3::from(zeta) * -0.5), &w);
        let dvb = p.q_nb.inverse() * f_n;
        // Δv_b = (I + [(½dθ + c·pθ)×]) dv + c·pdv × dθ.
        let rhs = dvb - Vector3::from(pdv).cross(&dth) * c;
        let dv = solve_i_plus_skew(&(dth * 0.5 + pth_v * c), &rhs);
        let (dth_a, dv_a) = ([dth.x, dth.y, dth.z], [dv.x, dv.y, dv.z]);
        // The forward step with the same midpoint quantities (`step` would compute them again).
        self.commit(t_ns, t, mid, dth_a, dv_a)?;
        Ok((dth_a, dv_a))
    }
}

/// x with (I + [a×]) x = b: x = (b − a×b + (a·b) a) / (1 + |a|²), exactly.
#[inline]
fn solve_i_plus_skew(a: &Vector3<f64>, b: &Vector3<f64>) -> Vector3<f64> {
    (b - a.cross(b) + a * a.dot(b)) / (1.0 + a.norm_squared())
}

/// See `Mechanizer::midpoint`.
#[derive(Clone, Copy)]
struct Mid {
    e: EarthAt,
    zeta: [f64; 3],
    pth: [f64; 3],
    pdv: [f64; 3],
    c: f64,
    dv_g: [f64; 3],
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nav::attitude::{euler_of_q, q_of_euler};
    use crate::nav::earth::WGS84_OMEGA_IE_RADPS;

    /// Exact increments of a body at rest on the Earth (constant body-frame rate and specific force).
    fn static_increments(q_nb: &UnitQuaternion<f64>, lat: f64, g: f64, t: f64) -> ([f64; 3], [f64; 3]) {
        let w_n = Vector3::new(0.0, WGS84_OMEGA_IE_RADPS * lat.cos(), WGS84_OMEGA_IE_RADPS * lat.sin());
        let w_b = q_nb.inverse() * w_n * t;
        let f_b = q_nb.inverse() * Vector3::new(0.0, 0.0, g) * t;
        ([w_b.x, w_b.y, w_b.z], [f_b.x, f_b.y, f_b.z])
    }

    fn static_run(hours: f64, rate_hz: f64, vertical: Vertical) -> (f64, f64) {
        let lat = 30f64.to_radians();
        let q0 = q_of_euler(0.01, -0.02, 0.7);
        let cfg = MechConfig { vertical, ..Default::default() };
        let g = cfg.earth.gravity.gravity(lat, 0.0);
        let pva = Pva { t_ns: 0, lat, lon: 2.0, h: 0.0, v_n: Vector3::zeros(), q_nb: q0 };
        let mut m = Mechanizer::new(cfg, pva);
        let dt_ns = (1e9 / rate_hz) as i64;
        let (dth, dv) = static_increments(&q0, lat, g, dt_ns as f64 * 1e-9);
        m.seed(dth, dv, dt_ns as f64 * 1e-9);
        let n = (hours * 3600.0 * rate_hz) as i64;
        for k in 1..=n {
            m.step(k * dt_ns, dth, dv).unwrap();
        }
        let e = cfg.earth.at(lat, 0.0, &[0.0; 3]);
        let horiz = ((m.pva.lat - lat) * e.rm_h).hypot((m.pva.lon - 2.0) * e.rn_h * lat.cos());
        let att = m.pva.q_nb.angle_to(&q0);
        (horiz, att.to_degrees() * 3600.0)
    }

    #[test]
    fn exact_static_increments_stay_put_for_an_hour() {
        let (horiz, att) = static_run(1.0, 200.0, Vertical::Hold { height_m: 0.0 });
        assert!(horiz < 0.1, "horizontal drift {horiz} m after 1 h");
        assert!(att < 0.05, "attitude error {att}″ after 1 h");
    }

    #[test]
    #[ignore = "72 h at 200 Hz (52 M steps): run with --ignored in release"]
    fn exact_static_increments_stay_put_for_72_hours() {
        let (horiz, att) = static_run(72.0, 200.0, Vertical::Hold { height_m: 0.0 });
        eprintln!("72 h static: horizontal {horiz:.3e} m, attitude {att:.3e}″");
        assert!(horiz < 5.0, "horizontal drift {horiz} m after 72 h");
        assert!(att < 1.0, "attitude error {att}″ after 72 h");
    }

    #[test]
    fn closed_form_solve_of_identity_plus_skew() {
        let a = Vector3::new(0.3, -0.2, 0.7);
        let b = Vector3::new(1.0, 2.0, -0.5);
        let x = solve_i_plus_skew(&a, &b);
        assert!((x + a.cross(&x) - b).norm() < 1e-14);
    }

    #[test]
    fn gaps_backwards_time_and_nan_are_errors() {
        let pva = Pva { t_ns: 0, lat: 0.5, lon: 0.0, h: 0.0, v_n: Vector3::zeros(), q_nb: UnitQuaternion::identity() };
        let mut m = Mechanizer::new(MechConfig { max_dt_ns: 15_000_000, ..Default::default() }, pva);
        assert!(m.step(10_000_000, [0.0; 3], [0.0, 0.0, 0.098]).is_ok());
        assert_eq!(
            m.step(30_000_000, [0.0; 3], [0.0; 3]),
            Err(MechError::Gap { t_ns: 30_000_000, dt_ns: 20_000_000, limit_ns: 15_000_000 })
        );
        assert!(matches!(m.step(5_000_000, [0.0; 3], [0.0; 3]), Err(MechError::Backwards { .. })));
        assert!(matches!(m.step(20_000_000, [f64::NAN, 0.0, 0.0], [0.0; 3]), Err(MechError::NonFinite { .. })));
    }

    #[test]
    fn euler_output_of_a_level_static_body() {
        let (r, p, h) = euler_of_q(&q_of_euler(0.0, 0.0, 0.5));
        assert!(r.abs() < 1e-15 && p.abs() < 1e-15 && (h - 0.5).abs() < 1e-15);
    }
}
