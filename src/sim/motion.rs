//! Ship motion (truth of the ship reference point): a moored/static base, or a straight course
//! at constant speed with sinusoidal roll, pitch, yaw and heave (domain.md §6.1).

use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::nav::attitude::q_of_euler;

/// One sinusoidal component: amplitude, period, phase.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct Wave {
    pub amplitude: f64,
    pub period_s: f64,
    pub phase_deg: f64,
}

impl Wave {
    /// (value, rate) at `t`.
    #[inline]
    fn at(&self, t: f64) -> (f64, f64) {
        if self.amplitude == 0.0 || self.period_s <= 0.0 {
            return (0.0, 0.0);
        }
        let w = std::f64::consts::TAU / self.period_s;
        let (s, c) = (w * t + self.phase_deg.to_radians()).sin_cos();
        (self.amplitude * s, self.amplitude * w * c)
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

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MotionSpec {
    /// Speed over ground, knots (1 kn = 1852/3600 m/s); 0 for a moored or static base.
    pub speed_kn: f64,
    /// Course and mean heading, degrees clockwise from north.
    pub heading_deg: f64,
    pub sway: Sway,
}

impl Default for MotionSpec {
    fn default() -> Self {
        Self { speed_kn: 0.0, heading_deg: 0.0, sway: Sway::default() }
    }
}

/// International nautical mile, m.
pub const NMILE_M: f64 = 1852.0;

impl MotionSpec {
    /// Attitude (`nav_from_body`) and ENU velocity of the ship reference point at `t` s.
    pub fn at(&self, t: f64) -> (UnitQuaternion<f64>, Vector3<f64>) {
        let (r, _) = self.sway.roll.at(t);
        let (p, _) = self.sway.pitch.at(t);
        let (y, _) = self.sway.yaw.at(t);
        let (_, hv) = self.sway.heave.at(t);
        let psi = self.heading_deg.to_radians();
        let q = q_of_euler(r.to_radians(), p.to_radians(), psi + y.to_radians());
        let v = self.speed_kn * NMILE_M / 3600.0;
        (q, Vector3::new(v * psi.sin(), v * psi.cos(), hv))
    }

    /// Velocity of a point at `lever_b` (body frame, m) from the reference point: v + d(C_nb r)/dt,
    /// the derivative by a central difference (error ~1e-12 m/s for ship motion).
    pub fn velocity_of(&self, t: f64, lever_b: &Vector3<f64>) -> Vector3<f64> {
        let (_, v) = self.at(t);
        if lever_b.norm_squared() == 0.0 {
            return v;
        }
        let h = 1e-3;
        let (qa, _) = self.at(t - h);
        let (qb, _) = self.at(t + h);
        v + (qb * lever_b - qa * lever_b) / (2.0 * h)
    }
}
