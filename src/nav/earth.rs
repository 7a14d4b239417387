//! WGS-84 Earth model. Constants from NGA TR8350.2 (3rd ed., amendment 2, 2000), tables 3.1–3.4.

/// Semi-major axis a, m (TR8350.2 table 3.1).
pub const WGS84_A_M: f64 = 6_378_137.0;
/// Flattening f = 1/298.257223563 (TR8350.2 table 3.1).
pub const WGS84_F: f64 = 1.0 / 298.257_223_563;
/// First eccentricity squared e² = f(2 − f) (TR8350.2 table 3.3: 6.69437999014e-3).
pub const WGS84_E2: f64 = WGS84_F * (2.0 - WGS84_F);
/// Earth rotation rate ω, rad/s (TR8350.2 table 3.1).
pub const WGS84_OMEGA_IE_RADPS: f64 = 7.292_115e-5;
/// Normal gravity at the equator γe, m/s² (TR8350.2 table 3.4).
pub const WGS84_GAMMA_E_MPS2: f64 = 9.780_325_335_9;
/// Somigliana constant k = (b·γp)/(a·γe) − 1 (TR8350.2 table 3.4).
pub const WGS84_SOMIGLIANA_K: f64 = 0.001_931_852_652_41;
/// GM, m³/s² (TR8350.2 table 3.1, including the atmosphere).
pub const WGS84_GM_M3PS2: f64 = 3.986_004_418e14;
/// m = ω²a²b/GM (TR8350.2 table 3.4).
pub const WGS84_M: f64 = 0.002_449_786_003_08;

/// Normal gravity on and above the ellipsoid: Somigliana's closed form (TR8350.2 eq. 4-1)
/// with the second-order height expansion (TR8350.2 eq. 4-3). `lat` in rad, `h` in m.
pub fn normal_gravity_somigliana(lat: f64, h: f64) -> f64 {
    let s2 = lat.sin().powi(2);
    let g0 = WGS84_GAMMA_E_MPS2 * (1.0 + WGS84_SOMIGLIANA_K * s2) / (1.0 - WGS84_E2 * s2).sqrt();
    let a = WGS84_A_M;
    g0 * (1.0 - 2.0 / a * (1.0 + WGS84_F + WGS84_M - 2.0 * WGS84_F * s2) * h + 3.0 / (a * a) * h * h)
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn somigliana_matches_tr8350_values() {
        // TR8350.2 table 3.4: γ at the equator 9.7803253359, at the pole 9.8321849378 m/s².
        assert!((normal_gravity_somigliana(0.0, 0.0) - 9.780_325_335_9).abs() < 1e-10);
        assert!((normal_gravity_somigliana(std::f64::consts::FRAC_PI_2, 0.0) - 9.832_184_937_8).abs() < 1e-9);
        // Free-air gradient ≈ 3.086e-6 s⁻² at mid latitude.
        let d = normal_gravity_somigliana(0.6, 0.0) - normal_gravity_somigliana(0.6, 100.0);
        assert!((d / 100.0 - 3.086e-6).abs() < 0.01e-6);
        assert!((WGS84_E2 - 6.694_379_990_14e-3).abs() < 1e-14);
    }
}
