//! Ship motion (truth of the ship reference point): a moored/static base, or a straight course
//! at constant speed with sinusoidal roll, pitch, yaw and heave (domain.md §6.1).

use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::nav::attitude::q_of_euler;

/// Most components an irregular wave may have.
pub const MAX_COMPONENTS: usize = 16;

/// One axis of the sway: a sinusoid (amplitude, period, phase) or, with `components` > 1, an
/// irregular sea — the sum of that many sinusoids whose periods are drawn uniformly within
/// `period_s·(1 ± spread)` and whose phases are uniform, from the scenario's seed
/// ([`MotionSpec::realized`]), each of amplitude `amplitude/√components`, so the RMS stays the
/// sinusoid's `amplitude/√2`. A real hull rolls narrow-band around its natural period, not
/// with one period (Fossen, *Handbook of Marine Craft Hydrodynamics and Motion Control*, 2011,
/// §8.2: wave elevation as a sum of harmonics with random phases); a single period that divides
/// the joint scheme's slot locks every handover to one phase of the sway.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct Wave {
    pub amplitude: f64,
    pub period_s: f64,
    pub phase_deg: f64,
    #[serde(skip_serializing_if = "is_zero_u32")]
    pub components: u32,
    #[serde(skip_serializing_if = "is_zero_f64")]
    pub spread: f64,
    /// The realized components (amplitude, angular frequency rad/s, phase rad); none until
    /// [`MotionSpec::realized`] draws them.
    #[serde(skip)]
    parts: [(f64, f64, f64); MAX_COMPONENTS],
    #[serde(skip)]
    n_parts: usize,
}

fn is_zero_u32(x: &u32) -> bool {
    *x == 0
}

fn is_zero_f64(x: &f64) -> bool {
    *x == 0.0
}

impl Wave {
    /// A single sinusoid.
    pub fn sine(amplitude: f64, period_s: f64, phase_deg: f64) -> Self {
        Self { amplitude, period_s, phase_deg, ..Default::default() }
    }

    fn is_zero(&self) -> bool {
        self.amplitude == 0.0 || self.period_s <= 0.0
    }

    /// (value, rate) at `t`.
    #[inline]
    fn at(&self, t: f64) -> (f64, f64) {
        if self.is_zero() {
            return (0.0, 0.0);
        }
        if self.n_parts > 0 {
            return self.parts[..self.n_parts].iter().fold((0.0, 0.0), |(x, xd), &(a, w, ph)| {
                let (s, c) = (w * t + ph).sin_cos();
                (x + a * s, xd + a * w * c)
            });
        }
        let w = std::f64::consts::TAU / self.period_s;
        let (s, c) = (w * t + self.phase_deg.to_radians()).sin_cos();
        (self.amplitude * s, self.amplitude * w * c)
    }

    /// Checks `components` and `spread`; `name` is the key in the scenario.
    pub fn validate(&self, name: &str) -> Result<(), String> {
        let finite = [self.amplitude, self.period_s, self.phase_deg, self.spread].iter().all(|x| x.is_finite());
        if !finite {
            return Err(format!("motion.sway.{name}: amplitude, period_s, phase_deg and spread must be finite"));
        }
        if self.components as usize > MAX_COMPONENTS {
            return Err(format!("motion.sway.{name}.components: at most {MAX_COMPONENTS}"));
        }
        if !(0.0..0.9).contains(&self.spread) {
            return Err(format!("motion.sway.{name}.spread: in [0, 0.9) (a fraction of period_s)"));
        }
        Ok(())
    }

    /// The components drawn from `rng` (a sinusoid stays one).
    fn realize(&mut self, rng: &mut crate::sim::errors::Rng) {
        let n = self.components as usize;
        if n <= 1 || self.is_zero() {
            self.n_parts = 0;
            return;
        }
        let a = self.amplitude / (n as f64).sqrt();
        for part in self.parts.iter_mut().take(n) {
            let period = self.period_s * (1.0 + self.spread * (2.0 * rng.uniform() - 1.0));
            let phase = std::f64::consts::TAU * rng.uniform() + self.phase_deg.to_radians();
            *part = (a, std::f64::consts::TAU / period, phase);
        }
        self.n_parts = n;
    }
}

/// Sway of the hull: roll, pitch, yaw amplitudes in degrees, heave in metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct Sway {
    pub roll: Wave,
    pub pitch: Wave,
    pub yaw: Wave,
    pub heave: Wave,
}

/// A leg of the voyage: from its start the ship turns (and changes speed) to its course over
/// |Δψ| / `turn_rate_dps` seconds with a cosine ramp (continuous rate), then holds it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct Leg {
    pub start_s: f64,
    pub speed_kn: f64,
    pub heading_deg: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MotionSpec {
    /// Speed over ground, knots (1 kn = 1852/3600 m/s); 0 for a moored or static base.
    pub speed_kn: f64,
    /// Course and mean heading, degrees clockwise from north.
    pub heading_deg: f64,
    pub sway: Sway,
    /// Later legs (sorted by start); the first leg is `speed_kn`/`heading_deg` from t = 0.
    pub legs: Vec<Leg>,
    /// Turn rate at leg changes, °/s.
    pub turn_rate_dps: f64,
}

impl Default for MotionSpec {
    fn default() -> Self {
        Self { speed_kn: 0.0, heading_deg: 0.0, sway: Sway::default(), legs: Vec::new(), turn_rate_dps: 1.0 }
    }
}

/// International nautical mile, m.
pub const NMILE_M: f64 = 1852.0;

impl MotionSpec {
    /// Course (rad) and speed (m/s) at `t` s.
    pub fn course(&self, t: f64) -> (f64, f64) {
        let (mut psi, mut kn) = (self.heading_deg, self.speed_kn);
        for leg in &self.legs {
            if t < leg.start_s {
                break;
            }
            let d = (leg.heading_deg - psi + 540.0).rem_euclid(360.0) - 180.0;
            let dur = if self.turn_rate_dps > 0.0 { (d.abs() / self.turn_rate_dps).max(1.0) } else { 1.0 };
            let s = ((t - leg.start_s) / dur).min(1.0);
            let w = 0.5 * (1.0 - (std::f64::consts::PI * s).cos());
            psi += d * w;
            kn += (leg.speed_kn - kn) * w;
        }
        (psi.to_radians(), kn * NMILE_M / 3600.0)
    }

    /// The motion of one seed: each irregular axis's components drawn from `seed` (the same
    /// seed gives the same sea; a sinusoid does not depend on it).
    pub fn realized(&self, seed: u64) -> Self {
        let mut m = self.clone();
        let mut rng = crate::sim::errors::Rng::new(seed ^ 0x5ea5_0000_0000_0001);
        let s = &mut m.sway;
        for w in [&mut s.roll, &mut s.pitch, &mut s.yaw, &mut s.heave] {
            w.realize(&mut rng);
        }
        m
    }

    pub fn validate(&self) -> Result<(), String> {
        let s = &self.sway;
        for (w, name) in [(&s.roll, "roll"), (&s.pitch, "pitch"), (&s.yaw, "yaw"), (&s.heave, "heave")] {
            w.validate(name)?;
        }
        Ok(())
    }

    /// Constant attitude and velocity: no sway and no later legs (a static or moored base, or
    /// a straight course at constant speed). Generators then evaluate the motion once.
    pub fn is_steady(&self) -> bool {
        let s = &self.sway;
        self.legs.is_empty() && [s.roll, s.pitch, s.yaw, s.heave].iter().all(Wave::is_zero)
    }

    /// Attitude (`nav_from_body`) and ENU velocity of the ship reference point at `t` s.
    pub fn at(&self, t: f64) -> (UnitQuaternion<f64>, Vector3<f64>) {
        self.at_lever(t, &Vector3::zeros())
    }

    /// ENU velocity of the ship reference point at `t` s (course and heave only: what the
    /// reference point's position needs at every step, without the attitude).
    pub fn velocity(&self, t: f64) -> Vector3<f64> {
        self.course_and_velocity(t).1
    }

    /// Course (rad) and reference-point velocity at `t` s.
    fn course_and_velocity(&self, t: f64) -> (f64, Vector3<f64>) {
        let (_, hv) = self.sway.heave.at(t);
        let (psi, v) = self.course(t);
        (psi, Vector3::new(v * psi.sin(), v * psi.cos(), hv))
    }

    /// The ship's attitude at `t` s and the velocity of a point at `lever_b` (body frame, m)
    /// from the reference point: v + C_nb (ω_nb × r), with ω_nb from the Euler-angle rates
    /// (ZYX, in FRD, swapped to RFU). Each wave is evaluated once for both.
    pub fn at_lever(&self, t: f64, lever_b: &Vector3<f64>) -> (UnitQuaternion<f64>, Vector3<f64>) {
        let (r, rd) = self.sway.roll.at(t);
        let (p, pd) = self.sway.pitch.at(t);
        let (y, yd) = self.sway.yaw.at(t);
        let (psi, v) = self.course_and_velocity(t);
        let q = q_of_euler(r.to_radians(), p.to_radians(), psi + y.to_radians());
        if lever_b.norm_squared() == 0.0 {
            return (q, v);
        }
        // Course rate: only legs turn the course (a cheap central difference of the ramp).
        let h = 1e-3;
        let cd = if self.legs.is_empty() { 0.0 } else { (self.course(t + h).0 - self.course(t - h).0) / (2.0 * h) };
        let (phi, theta) = (r.to_radians(), p.to_radians());
        let (phid, thetad, psid) = (rd.to_radians(), pd.to_radians(), yd.to_radians() + cd);
        let (sf, cf) = phi.sin_cos();
        let (st, ct) = theta.sin_cos();
        let w_frd = Vector3::new(phid - psid * st, thetad * cf + psid * ct * sf, -thetad * sf + psid * ct * cf);
        let w_rfu = Vector3::new(w_frd.y, w_frd.x, -w_frd.z);
        (q, v + q * w_rfu.cross(lever_b))
    }

    /// Velocity of a point at `lever_b` (body frame, m) at `t` s (see `at_lever`).
    pub fn velocity_of(&self, t: f64, lever_b: &Vector3<f64>) -> Vector3<f64> {
        self.at_lever(t, lever_b).1
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lever_arm_velocity_is_the_derivative_of_the_rotated_lever() {
        let w = |a: f64, p: f64| Wave::sine(a, p, 30.0);
        let m = MotionSpec {
            speed_kn: 10.0,
            heading_deg: 45.0,
            sway: Sway { roll: w(5.0, 10.0), pitch: w(3.0, 8.0), yaw: w(2.0, 12.0), heave: w(0.5, 8.0) },
            legs: vec![Leg { start_s: 10.0, speed_kn: 12.0, heading_deg: 90.0 }],
            turn_rate_dps: 2.0,
        };
        let r = Vector3::new(2.0, -3.0, 0.5);
        for t in [1.0, 7.3, 12.0, 30.0] {
            let h = 1e-4;
            let (qa, _) = m.at(t - h);
            let (qb, va) = m.at(t + h);
            let _ = va;
            let fd = m.at(t).1 + (qb * r - qa * r) / (2.0 * h);
            assert!((m.velocity_of(t, &r) - fd).norm() < 1e-7, "t {t}: {} vs {fd}", m.velocity_of(t, &r));
        }
    }

    #[test]
    fn an_irregular_sea_keeps_the_rms_and_its_rate_is_the_derivative() {
        let roll = Wave { amplitude: 5.0, period_s: 10.0, components: 8, spread: 0.2, ..Default::default() };
        let m = MotionSpec { sway: Sway { roll, ..Default::default() }, ..Default::default() };
        let (a, b) = (m.realized(1), m.realized(2));
        assert_eq!(a, m.realized(1), "the same seed gives the same sea");
        assert_ne!(a, b, "another seed another sea");
        let r = a.sway.roll;
        // Periods within the spread, amplitudes a/√n.
        for &(amp, w, _) in &r.parts[..r.n_parts] {
            let p = std::f64::consts::TAU / w;
            assert!((8.0..=12.0).contains(&p), "period {p}");
            assert!((amp - 5.0 / 8f64.sqrt()).abs() < 1e-12);
        }
        // RMS over 10 h near the sinusoid's a/√2 (the components' beats average out).
        let n = 360_000;
        let ms = (0..n).map(|i| r.at(i as f64 * 0.1).0.powi(2)).sum::<f64>() / n as f64;
        assert!((ms.sqrt() / (5.0 / 2f64.sqrt()) - 1.0).abs() < 0.05, "rms {}", ms.sqrt());
        for t in [0.3, 17.0, 1234.5] {
            let h = 1e-5;
            let fd = (r.at(t + h).0 - r.at(t - h).0) / (2.0 * h);
            assert!((r.at(t).1 - fd).abs() < 1e-6, "t {t}: {} vs {fd}", r.at(t).1);
        }
        // Not periodic with the joint scheme's 60 s slot (a sinusoid of 10 s is).
        let lag = |w: &Wave| {
            (0..6000).map(|i| (w.at(i as f64 * 0.1).0 - w.at(i as f64 * 0.1 + 120.0).0).abs()).fold(0.0, f64::max)
        };
        assert!(lag(&Wave::sine(5.0, 10.0, 0.0)) < 1e-9);
        assert!(lag(&r) > 1.0, "{}", lag(&r));
    }

    #[test]
    fn sway_components_and_spread_are_checked() {
        let mut m = MotionSpec::default();
        assert!(m.validate().is_ok());
        m.sway.pitch = Wave { amplitude: 3.0, period_s: 8.0, components: 17, ..Default::default() };
        assert!(m.validate().unwrap_err().contains("motion.sway.pitch.components"));
        m.sway.pitch = Wave { amplitude: 3.0, period_s: 8.0, components: 4, spread: 0.95, ..Default::default() };
        assert!(m.validate().unwrap_err().contains("motion.sway.pitch.spread"));
        m.sway.pitch.spread = f64::NAN;
        assert!(m.validate().is_err());
    }

    #[test]
    fn only_a_motion_without_sway_and_legs_is_steady() {
        let mut m = MotionSpec { speed_kn: 12.0, heading_deg: 30.0, ..Default::default() };
        assert!(m.is_steady());
        assert_eq!(m.at(0.0), m.at(3.7e4));
        m.sway.heave = Wave::sine(0.5, 8.0, 0.0);
        assert!(!m.is_steady());
        m.sway.heave.amplitude = 0.0;
        m.legs.push(Leg { start_s: 10.0, speed_kn: 12.0, heading_deg: 90.0 });
        assert!(!m.is_steady());
    }

    #[test]
    fn legs_turn_smoothly_to_their_course_and_speed() {
        let m = MotionSpec {
            speed_kn: 10.0,
            heading_deg: 350.0,
            legs: vec![Leg { start_s: 100.0, speed_kn: 14.0, heading_deg: 20.0 }],
            turn_rate_dps: 1.0,
            ..Default::default()
        };
        let deg = |t: f64| m.course(t).0.to_degrees().rem_euclid(360.0);
        assert!((deg(50.0) - 350.0).abs() < 1e-9);
        // The short way round: 30° over 30 s, half way after 15 s.
        assert!((deg(115.0) - 5.0).abs() < 1e-9, "{}", deg(115.0));
        assert!((deg(200.0) - 20.0).abs() < 1e-9);
        assert!((m.course(200.0).1 - 14.0 * NMILE_M / 3600.0).abs() < 1e-12);
        // Continuous heading rate: no step at the start of the turn.
        let r0 = (deg(100.01) - deg(100.0)) / 0.01;
        assert!(r0.abs() < 0.01, "{r0} °/s");
    }
}
