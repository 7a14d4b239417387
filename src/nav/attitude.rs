//! Attitude: quaternion, DCM, rotation vector, Euler angles — with the conventions written down.
//!
//! - Navigation frame n: ENU (x east, y north, z up). Body frame b: RFU (x right, y forward,
//!   z up), as in PSINS and the RINS literature.
//! - `q_nb` / `nav_from_body` rotates body vectors into the navigation frame: v_n = C_nb · v_b.
//! - Output angles are the aerospace ones, independent of the internal frames: heading ψ
//!   clockwise from true north, pitch θ nose up, roll φ right wing down, defined by
//!   C^NED_FRD = Rz(ψ)·Ry(θ)·Rx(φ) (KF-GINS, pyins and most reference systems report these).
//!   C^ENU_RFU = P·C^NED_FRD·P with P the axis swap [[0,1,0],[1,0,0],[0,0,−1]].

use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

/// ENU↔NED and RFU↔FRD axis swap (its own inverse).
pub fn swap_p() -> Matrix3<f64> {
    Matrix3::new(0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, -1.0)
}

/// Quaternion of a rotation vector. Below |φ| = 0.01 rad (every per-sample angle up to 2 rad/s
/// at 200 Hz) a Taylor series to the 6th power is exact to ~1e-23 and avoids sin/cos.
#[inline]
pub fn rv2q(phi: &Vector3<f64>) -> UnitQuaternion<f64> {
    let n2 = phi.norm_squared();
    let (c, s) = if n2 < 1e-4 {
        let n4 = n2 * n2;
        (1.0 - n2 / 8.0 + n4 / 384.0 - n4 * n2 / 46_080.0, 0.5 - n2 / 48.0 + n4 / 3840.0 - n4 * n2 / 645_120.0)
    } else {
        let n = n2.sqrt();
        let (sn, cn) = (0.5 * n).sin_cos();
        (cn, sn / n)
    };
    UnitQuaternion::new_unchecked(Quaternion::new(c, s * phi.x, s * phi.y, s * phi.z))
}

/// sin and cos of an angle that moves little from one call to the next (a latitude at every
/// step of a mechanization, a turntable angle at every grid epoch): libm's `sin_cos` at an
/// anchor, then the angle-addition formulas with the difference d's series to d⁴ and d³. The
/// anchor moves where |d| would exceed 1e-3 rad (6 km of latitude); below that the series'
/// error, d⁵/120 ≤ 8.4e-18, is far under an ulp of the result, so what remains is the rounding
/// of four products (an ulp or two against libm's correctly rounded-ish values). Saves the
/// ~100-instruction `sin_cos` of every mechanization step (callgrind, BENCHMARKS.md).
#[derive(Debug, Clone, Copy)]
pub struct SinCosNear {
    anchor: f64,
    /// (sin, cos) of the anchor.
    sc: (f64, f64),
}

impl Default for SinCosNear {
    fn default() -> Self {
        Self { anchor: f64::NAN, sc: (0.0, 1.0) }
    }
}

impl SinCosNear {
    /// (sin x, cos x).
    #[inline]
    pub fn get(&mut self, x: f64) -> (f64, f64) {
        let d = x - self.anchor;
        if d.abs() > 1e-3 || d.is_nan() {
            self.anchor = x;
            self.sc = x.sin_cos();
            return self.sc;
        }
        let d2 = d * d;
        let (cd, sd) = (1.0 - d2 * (0.5 - d2 / 24.0), d * (1.0 - d2 / 6.0));
        let (s0, c0) = self.sc;
        (s0 * cd + c0 * sd, c0 * cd - s0 * sd)
    }
}

/// Rotation vector of a quaternion (inverse of `rv2q`; the rotation of angle ≤ π). Below
/// |φ| ≈ 2e-3 rad (per-sample rotations, which the simulator's inverse mechanization turns into
/// increments) the series 2·atan(x)/x / w · v, x = |v|/w, to x⁶ is exact to ~1e-25 and avoids
/// the arctangent and square root.
#[inline]
pub fn q2rv(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    let (w, v) = (q.scalar(), q.imag());
    let (w, v) = if w < 0.0 { (-w, -v) } else { (w, v) };
    let (s2, w2) = (v.norm_squared(), w * w);
    if s2 < 1e-6 * w2 {
        let x2 = s2 / w2;
        v * (2.0 * (1.0 - x2 * (1.0 / 3.0 - x2 * (0.2 - x2 / 7.0))) / w)
    } else {
        q.scaled_axis()
    }
}

/// `nav_from_body` DCM (ENU ← RFU) from roll, pitch, heading (rad; aerospace convention above).
pub fn nav_from_body_euler(roll: f64, pitch: f64, heading: f64) -> Matrix3<f64> {
    let c_ned_frd = (UnitQuaternion::from_axis_angle(&Vector3::z_axis(), heading)
        * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), pitch)
        * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), roll))
    .to_rotation_matrix()
    .into_inner();
    let p = swap_p();
    p * c_ned_frd * p
}

/// Roll, pitch, heading (rad; heading in [0, 2π)) of a `nav_from_body` DCM (ENU ← RFU).
pub fn euler_of_nav_from_body(c_nb: &Matrix3<f64>) -> (f64, f64, f64) {
    let p = swap_p();
    let c = p * c_nb * p; // NED ← FRD
    let pitch = (-c[(2, 0)]).clamp(-1.0, 1.0).asin();
    let roll = c[(2, 1)].atan2(c[(2, 2)]);
    let heading = c[(1, 0)].atan2(c[(0, 0)]).rem_euclid(std::f64::consts::TAU);
    (roll, pitch, heading)
}

/// `nav_from_body` quaternion of roll, pitch, heading: q_P ⊗ q(ZYX, NED←FRD) ⊗ q_P⁻¹, where
/// q_P is the 180° rotation about (1, 1, 0)/√2 that the axis swap P is.
pub fn q_of_euler(roll: f64, pitch: f64, heading: f64) -> UnitQuaternion<f64> {
    let q_ned = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), heading)
        * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), pitch)
        * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), roll);
    let h = std::f64::consts::FRAC_1_SQRT_2;
    let q_p = UnitQuaternion::new_unchecked(Quaternion::new(0.0, h, h, 0.0));
    q_p * q_ned * q_p.inverse()
}

pub fn euler_of_q(q: &UnitQuaternion<f64>) -> (f64, f64, f64) {
    euler_of_nav_from_body(&q.to_rotation_matrix().into_inner())
}

/// Analytic coarse alignment on a static base (double-vector / TRIAD): gravity and Earth rate
/// seen in the body frame (means over a window) against their known ENU directions.
pub fn coarse_align(f_b: &Vector3<f64>, w_b: &Vector3<f64>, lat: f64) -> Option<UnitQuaternion<f64>> {
    // In ENU, the specific force of a static body is +g up; Earth rate is [0, ω cosL, ω sinL].
    let f_n = Vector3::new(0.0, 0.0, 1.0);
    let w_n = Vector3::new(0.0, lat.cos(), lat.sin());
    let triad = |a: &Vector3<f64>, b: &Vector3<f64>| -> Option<Matrix3<f64>> {
        let v1 = a.try_normalize(1e-12)?;
        let v2 = a.cross(b).try_normalize(1e-12)?;
        let v3 = v2.cross(&v1);
        Some(Matrix3::from_columns(&[v1, v2, v3]))
    };
    let m_n = triad(&f_n, &w_n)?;
    let m_b = triad(f_b, w_b)?;
    Some(UnitQuaternion::from_matrix(&(m_n * m_b.transpose())))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn heading_is_clockwise_from_north() {
        // Heading 90°: the forward axis (body y) points east.
        let c = nav_from_body_euler(0.0, 0.0, 90f64.to_radians());
        let fwd = c * Vector3::new(0.0, 1.0, 0.0);
        assert!((fwd - Vector3::new(1.0, 0.0, 0.0)).norm() < 1e-15);
        // Pitch up: forward gains +up; roll right wing down: right axis gains −up.
        let c = nav_from_body_euler(0.1, 0.2, 0.0);
        assert!((c * Vector3::new(0.0, 1.0, 0.0)).z > 0.0);
        assert!((c * Vector3::new(1.0, 0.0, 0.0)).z < 0.0);
    }

    #[test]
    fn rv2q_matches_axis_angle_across_the_taylor_switch() {
        for n in [1e-9, 1e-5, 9.99e-5, 1.0001e-4, 1e-2, 0.5, 3.0] {
            let v = Vector3::new(0.3, -0.5, 0.8).normalize() * n;
            let q = rv2q(&v);
            let r = UnitQuaternion::from_scaled_axis(v);
            assert!(q.angle_to(&r) < 1e-15 * n.max(1.0) + 1e-17, "{n}");
            assert!((q.norm() - 1.0).abs() < 1e-15);
        }
    }

    #[test]
    fn q2rv_inverts_rv2q_across_the_series_switch() {
        for n in [0.0, 1e-12, 1e-6, 1.9e-3, 2.0e-3, 2.1e-3, 1e-2, 0.5, 3.0] {
            let v = Vector3::new(0.3, -0.5, 0.8).normalize() * n;
            let q = rv2q(&v);
            // Both signs of the same rotation give the same vector.
            for q in [q, UnitQuaternion::new_unchecked(-q.into_inner())] {
                let r = q2rv(&q);
                assert!((r - v).norm() < 1e-15 * n.max(1.0) + 1e-300, "{n}: {r:?} vs {v:?}");
                assert!((r - q.scaled_axis()).norm() < 1e-15 * n.max(1.0) + 1e-300, "{n}");
            }
        }
    }

    #[test]
    fn quaternion_and_dcm_of_euler_agree() {
        let q = q_of_euler(0.1, -0.2, 2.5);
        let c = nav_from_body_euler(0.1, -0.2, 2.5);
        assert!((q.to_rotation_matrix().into_inner() - c).norm() < 1e-14);
    }

    #[test]
    fn coarse_alignment_recovers_attitude() {
        let q = q_of_euler(0.01, -0.02, 1.3);
        let lat = 0.6f64;
        let c_bn = q.to_rotation_matrix().into_inner().transpose();
        let f_b = c_bn * Vector3::new(0.0, 0.0, 9.8);
        let w_b = c_bn * Vector3::new(0.0, 7.29e-5 * lat.cos(), 7.29e-5 * lat.sin());
        let a = coarse_align(&f_b, &w_b, lat).unwrap();
        assert!(a.angle_to(&q) < 1e-10);
    }

    proptest! {
        #[test]
        fn euler_round_trip(r in -3.1f64..3.1, p in -1.5f64..1.5, h in 0.0f64..6.2) {
            let (r2, p2, h2) = euler_of_q(&q_of_euler(r, p, h));
            prop_assert!((r2 - r).abs() < 1e-9 && (p2 - p).abs() < 1e-9);
            let dh = (h2 - h).rem_euclid(std::f64::consts::TAU);
            prop_assert!(dh.min(std::f64::consts::TAU - dh) < 1e-9);
        }

        /// Along a walk of small steps and jumps (a latitude stepping by nanoradians, a table
        /// turning by milliradians, a jump past the anchor's reach), every answer within 4.5e-16
        /// of libm's (four ulps of a value near 1), the anchor's own exactly.
        #[test]
        fn sin_cos_near_an_anchor_is_libm_s_to_the_last_bits(
            x0 in -3.2f64..3.2,
            steps in proptest::collection::vec((-2e-4f64..2e-4, 0u8..20), 1..400),
        ) {
            let mut near = SinCosNear::default();
            prop_assert_eq!(near.get(x0), x0.sin_cos());
            let mut x = x0;
            for (d, jump) in steps {
                x += if jump == 0 { 50.0 * d } else { d };
                let ((s, c), (s0, c0)) = (near.get(x), x.sin_cos());
                prop_assert!((s - s0).abs() <= 4.5e-16 && (c - c0).abs() <= 4.5e-16, "x {x}: ({s}, {c}) vs ({s0}, {c0})");
            }
        }

        #[test]
        fn rotation_vector_round_trip(x in -1.0f64..1.0, y in -1.0f64..1.0, z in -1.0f64..1.0) {
            let v = Vector3::new(x, y, z);
            prop_assert!((q2rv(&rv2q(&v)) - v).norm() < 1e-12);
        }
    }
}
