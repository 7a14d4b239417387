//! Sensor compensation before mechanization: per-axis bias, symmetric and sign-dependent scale
//! factor, installation / non-orthogonality matrix (row = sensor axis, column = input axis).
//!
//! Error model (domain.md §6.4): meas = (I + δK(sgn) + δA)·true + bias·T, with
//! δK(sgn)_ii = k_s,i + k_a,i·sgn(true_i). Compensation inverts it: true = M(sgn)⁻¹(meas − bias·T),
//! the sign taken from the bias-corrected measurement; the 8 inverses (one per sign pattern)
//! are computed once.

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct SensorCalibration {
    /// Constant bias: rad/s for gyros, m/s² for accelerometers.
    pub bias: [f64; 3],
    /// Symmetric scale-factor error (dimensionless, e.g. 10e-6 for 10 ppm).
    pub scale: [f64; 3],
    /// Sign-dependent (asymmetric) scale-factor error.
    pub scale_asym: [f64; 3],
    /// Off-diagonal installation / non-orthogonality terms δA (rad); the diagonal is ignored.
    pub misalignment: [[f64; 3]; 3],
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct ImuCalibration {
    pub gyro: SensorCalibration,
    pub accel: SensorCalibration,
}

/// Applies one sensor triad's compensation.
#[derive(Debug, Clone)]
struct Triad {
    bias: Vector3<f64>,
    inv: [Matrix3<f64>; 8],
    identity: bool,
}

impl Triad {
    fn new(c: &SensorCalibration) -> Self {
        let identity = *c == SensorCalibration::default();
        let mut inv = [Matrix3::identity(); 8];
        for (pattern, m_inv) in inv.iter_mut().enumerate() {
            let mut m = Matrix3::identity();
            for i in 0..3 {
                for j in 0..3 {
                    if i != j {
                        m[(i, j)] += c.misalignment[i][j];
                    }
                }
                let sgn = if pattern & (1 << i) != 0 { -1.0 } else { 1.0 };
                m[(i, i)] += c.scale[i] + c.scale_asym[i] * sgn;
            }
            *m_inv = m.try_inverse().unwrap_or_else(Matrix3::identity);
        }
        Self { bias: Vector3::from(c.bias), inv, identity }
    }

    #[inline]
    fn apply(&self, x: [f64; 3], dt: f64) -> [f64; 3] {
        if self.identity {
            return x;
        }
        let v = Vector3::from(x) - self.bias * dt;
        let pattern = (v.x < 0.0) as usize | ((v.y < 0.0) as usize) << 1 | ((v.z < 0.0) as usize) << 2;
        let r = self.inv[pattern] * v;
        [r.x, r.y, r.z]
    }
}

/// Compensation of one IMU.
#[derive(Debug, Clone)]
pub struct Compensator {
    gyro: Triad,
    accel: Triad,
}

impl Compensator {
    pub fn new(c: &ImuCalibration) -> Self {
        Self { gyro: Triad::new(&c.gyro), accel: Triad::new(&c.accel) }
    }

    /// Compensated (dθ, dv) of a sample covering `dt` seconds.
    #[inline]
    pub fn apply(&self, dtheta: [f64; 3], dv: [f64; 3], dt: f64) -> ([f64; 3], [f64; 3]) {
        (self.gyro.apply(dtheta, dt), self.accel.apply(dv, dt))
    }

    /// The error model itself (true → measured), for simulation and tests.
    pub fn corrupt(c: &SensorCalibration, x: [f64; 3], dt: f64) -> [f64; 3] {
        let t = Vector3::from(x);
        let mut m = Matrix3::identity();
        for i in 0..3 {
            for j in 0..3 {
                if i != j {
                    m[(i, j)] += c.misalignment[i][j];
                }
            }
            m[(i, i)] += c.scale[i] + c.scale_asym[i] * t[i].signum();
        }
        let r = m * t + Vector3::from(c.bias) * dt;
        [r.x, r.y, r.z]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn cal() -> SensorCalibration {
        SensorCalibration {
            bias: [1e-6, -2e-6, 3e-6],
            scale: [10e-6, -10e-6, 10e-6],
            scale_asym: [0.2e-6, 0.2e-6, 0.5e-6],
            misalignment: [[0.0, 4.8e-5, -4.8e-5], [-4.8e-5, 0.0, 4.8e-5], [4.8e-5, -4.8e-5, 0.0]],
        }
    }

    proptest! {
        #[test]
        fn compensation_inverts_the_error_model(x in -0.05f64..0.05, y in -0.05f64..0.05, z in -0.05f64..0.05) {
            let c = cal();
            let comp = Compensator::new(&ImuCalibration { gyro: c, accel: c });
            let meas = Compensator::corrupt(&c, [x, y, z], 0.005);
            let (back, _) = comp.apply(meas, [0.0; 3], 0.005);
            // Exact except where the sign of a component near zero flips under the bias or the
            // misalignment (up to 2 × 4.8e-5 of the other components: then the asymmetric
            // scale factor of the other sign applies).
            let norm = (x * x + y * y + z * z).sqrt();
            for i in 0..3 {
                let t = [x, y, z][i];
                if t.abs() > 1e-6 + 1e-4 * norm {
                    prop_assert!((back[i] - t).abs() < 1e-15 + 1e-12 * t.abs(), "{i}: {} vs {t}", back[i]);
                }
            }
        }
    }

    #[test]
    fn no_calibration_is_the_identity() {
        let comp = Compensator::new(&ImuCalibration::default());
        assert_eq!(comp.apply([1.0, -2.0, 3.0], [4.0, 5.0, -6.0], 0.01), ([1.0, -2.0, 3.0], [4.0, 5.0, -6.0]));
    }
}
