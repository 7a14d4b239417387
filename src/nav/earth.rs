//! WGS-84 Earth model. Constants from NGA TR8350.2 (3rd ed., amendment 2, 2000), tables 3.1–3.4.
//!
//! Navigation frame ENU. Latitude/longitude in rad, height in m (ellipsoidal).

use serde::{Deserialize, Serialize};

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
/// Earth rate used by PSINS and KF-GINS (7.2921151467e-5 rad/s, the GRS80 value; Moritz 1980,
/// "Geodetic Reference System 1980"), selectable so comparisons are made on equal terms.
pub const GRS80_OMEGA_IE_RADPS: f64 = 7.292_115_146_7e-5;
/// Normal gravity at the equator of GRS80, m/s² (Moritz 1980), used by PSINS and KF-GINS.
pub const GRS80_GAMMA_E_MPS2: f64 = 9.780_326_771_5;

/// PSINS flattening 1/298.257 (`glvf.m`).
pub const PSINS_F: f64 = 1.0 / 298.257;

/// Normal gravity formula, by name, so a replay can use the formula a public program uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum GravityModel {
    /// WGS-84 Somigliana closed form (TR8350.2 eq. 4-1) with the second-order height
    /// expansion (TR8350.2 eq. 4-3). The default.
    #[default]
    Wgs84,
    /// WGS-84 Somigliana × (1 − 2h/a): the linear height term of pyins (`pyins/earth.py`).
    SomiglianaLinear,
    /// Torge & Müller, Geodesy (4th ed.) eq. 4.78a/4.79 series, as in KF-GINS
    /// (`src/common/earth.h`, `Earth::gravity`): γ0 = 9.7803267715(1 + 0.0052790414 s² +
    /// 0.0000232718 s⁴ + 0.0000001262 s⁶ + 0.0000000007 s⁸), γ = γ0 − (3.0877e-6 −
    /// 4.3e-9 s²)h + 0.72e-12 h².
    KfGins,
    /// PSINS toolbox 2024 (`base/base1/earth.m` at WangShanpeng/PSINS c1706f1, domain.md
    /// §3.6): g_L = g0(1 + β sin²L − β1 sin²2L), m = aω²/g0, β = 5m/2 − f − 17mf/14,
    /// β1 = (5mf − f²)/8; g = g_L(1 − 2h_R − 5h_R²), h_R = h/(a(1 − f sin²L)); with PSINS's
    /// a = 6378137, f = 1/298.257, ω = 7.2921151467e-5, g0 = 9.7803267715.
    Psins,
    /// The older PSINS series (`earth.m`/`ethupdate.m` of 2014): g0(1 + 5.27094e-3 s² +
    /// 2.32718e-5 s⁴) − 3.086e-6 h, g0 = 9.7803267715.
    Psins2014,
}

impl GravityModel {
    /// Normal gravity magnitude at latitude `lat` (rad) and height `h` (m), m/s².
    #[inline]
    pub fn gravity(self, lat: f64, h: f64) -> f64 {
        let (s, c) = lat.sin_cos();
        self.gravity_sc(s, c, h)
    }

    /// The same from sin and cos of the latitude (the mechanization has them already).
    #[inline]
    pub fn gravity_sc(self, sin_lat: f64, cos_lat: f64, h: f64) -> f64 {
        let s2 = sin_lat * sin_lat;
        match self {
            GravityModel::Wgs84 => normal_gravity_s2(s2, h),
            GravityModel::SomiglianaLinear => somigliana0(s2) * (1.0 - 2.0 * h / WGS84_A_M),
            GravityModel::KfGins => {
                let s4 = s2 * s2;
                let g0 = GRS80_GAMMA_E_MPS2
                    * (1.0
                        + 0.005_279_041_4 * s2
                        + 0.000_023_271_8 * s4
                        + 0.000_000_126_2 * s4 * s2
                        + 0.000_000_000_7 * s4 * s4);
                g0 - (3.0877e-6 - 4.3e-9 * s2) * h + 0.72e-12 * h * h
            }
            GravityModel::Psins => {
                let (a, f, w, g0) = (WGS84_A_M, PSINS_F, GRS80_OMEGA_IE_RADPS, GRS80_GAMMA_E_MPS2);
                let m = a * w * w / g0;
                let beta = 2.5 * m - f - 17.0 / 14.0 * m * f;
                let beta1 = (5.0 * m * f - f * f) / 8.0;
                let s2l = (2.0 * sin_lat * cos_lat).powi(2);
                let gl = g0 * (1.0 + beta * s2 - beta1 * s2l);
                let hr = h / (a * (1.0 - f * s2));
                gl * (1.0 - 2.0 * hr - 5.0 * hr * hr)
            }
            GravityModel::Psins2014 => {
                GRS80_GAMMA_E_MPS2 * (1.0 + 5.27094e-3 * s2 + 2.32718e-5 * s2 * s2) - 3.086e-6 * h
            }
        }
    }
}

#[inline]
fn somigliana0(s2: f64) -> f64 {
    WGS84_GAMMA_E_MPS2 * (1.0 + WGS84_SOMIGLIANA_K * s2) / (1.0 - WGS84_E2 * s2).sqrt()
}

/// Normal gravity on and above the ellipsoid: Somigliana's closed form (TR8350.2 eq. 4-1)
/// with the second-order height expansion (TR8350.2 eq. 4-3). `lat` in rad, `h` in m.
pub fn normal_gravity_somigliana(lat: f64, h: f64) -> f64 {
    normal_gravity_s2(lat.sin().powi(2), h)
}

#[inline]
fn normal_gravity_s2(s2: f64, h: f64) -> f64 {
    let a = WGS84_A_M;
    somigliana0(s2) * (1.0 - 2.0 / a * (1.0 + WGS84_F + WGS84_M - 2.0 * WGS84_F * s2) * h + 3.0 / (a * a) * h * h)
}

/// The Earth model of a replay: ellipsoid, rotation rate, gravity formula.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EarthModel {
    pub a_m: f64,
    pub e2: f64,
    pub omega_ie_radps: f64,
    pub gravity: GravityModel,
}

impl Default for EarthModel {
    fn default() -> Self {
        Self { a_m: WGS84_A_M, e2: WGS84_E2, omega_ie_radps: WGS84_OMEGA_IE_RADPS, gravity: GravityModel::Wgs84 }
    }
}

/// Earth quantities at one position and velocity.
#[derive(Debug, Clone, Copy)]
pub struct EarthAt {
    /// Meridian radius + h, m.
    pub rm_h: f64,
    /// Transverse (prime-vertical) radius + h, m.
    pub rn_h: f64,
    pub sin_lat: f64,
    pub cos_lat: f64,
    /// Earth rate in ENU, rad/s.
    pub omega_ie_n: [f64; 3],
    /// Transport rate in ENU, rad/s.
    pub omega_en_n: [f64; 3],
    /// Gravity magnitude, m/s² (the vector is [0, 0, −g] in ENU).
    pub g: f64,
    /// 1/(R_M + h), 1/(R_N + h), 1/cos L: the mechanization multiplies instead of dividing.
    pub inv_rm_h: f64,
    pub inv_rn_h: f64,
    pub inv_cos_lat: f64,
}

impl EarthModel {
    /// Models of the public programs, for comparisons on equal terms.
    pub fn named(gravity: GravityModel) -> Self {
        match gravity {
            GravityModel::KfGins => Self { omega_ie_radps: GRS80_OMEGA_IE_RADPS, gravity, ..Self::default() },
            GravityModel::Psins | GravityModel::Psins2014 => {
                Self { omega_ie_radps: GRS80_OMEGA_IE_RADPS, e2: PSINS_F * (2.0 - PSINS_F), gravity, ..Self::default() }
            }
            _ => Self { gravity, ..Self::default() },
        }
    }

    /// (R_M, R_N) without height, m.
    #[inline]
    pub fn radii(&self, sin_lat: f64) -> (f64, f64) {
        let q = 1.0 - self.e2 * sin_lat * sin_lat;
        let sq = q.sqrt();
        (self.a_m * (1.0 - self.e2) / (q * sq), self.a_m / sq)
    }

    /// Radii, Earth and transport rates and gravity at `lat` (rad), `h` (m), `v_enu` (m/s).
    /// One sin/cos, one square root and four divisions: this runs once per sample.
    #[inline]
    pub fn at(&self, lat: f64, h: f64, v_enu: &[f64; 3]) -> EarthAt {
        self.at_sin_cos(lat.sin_cos(), h, v_enu)
    }

    /// [`EarthModel::at`] given (sin, cos) of the latitude (a mechanization's come from
    /// [`SinCosNear`](super::attitude::SinCosNear)).
    #[inline]
    pub fn at_sin_cos(&self, (sin_lat, cos_lat): (f64, f64), h: f64, v_enu: &[f64; 3]) -> EarthAt {
        let s2 = sin_lat * sin_lat;
        let isq = 1.0 / (1.0 - self.e2 * s2).sqrt();
        let rn = self.a_m * isq;
        let rm = self.a_m * (1.0 - self.e2) * isq * isq * isq;
        let (rm_h, rn_h) = (rm + h, rn + h);
        let (inv_rm_h, inv_rn_h, inv_cos_lat) = (1.0 / rm_h, 1.0 / rn_h, 1.0 / cos_lat);
        let w = self.omega_ie_radps;
        let ve_rn = v_enu[0] * inv_rn_h;
        let g = match self.gravity {
            // Somigliana's denominator is the same √(1 − e²sin²L) (when the ellipsoid is WGS-84).
            GravityModel::Wgs84 if self.e2 == WGS84_E2 => {
                let a = WGS84_A_M;
                WGS84_GAMMA_E_MPS2
                    * (1.0 + WGS84_SOMIGLIANA_K * s2)
                    * isq
                    * (1.0 - 2.0 / a * (1.0 + WGS84_F + WGS84_M - 2.0 * WGS84_F * s2) * h + 3.0 / (a * a) * h * h)
            }
            other => other.gravity_sc(sin_lat, cos_lat, h),
        };
        EarthAt {
            rm_h,
            rn_h,
            sin_lat,
            cos_lat,
            omega_ie_n: [0.0, w * cos_lat, w * sin_lat],
            omega_en_n: [-v_enu[1] * inv_rm_h, ve_rn, ve_rn * sin_lat * inv_cos_lat],
            g,
            inv_rm_h,
            inv_rn_h,
            inv_cos_lat,
        }
    }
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

    #[test]
    fn gravity_formulas_agree_to_a_few_micro_g() {
        // The KF-GINS and PSINS (2024) formulas differ from WGS-84 by 1.4–1.5e-6 m/s² at the
        // surface (their γe is GRS80's). The 2014 PSINS series uses 5.27094e-3 where GRS80 has 5.2790414e-3 for the
        // sin² term, so it differs by −sin²L · 7.9e-5 m/s² (−2.4e-5 at 34°, −7.9e-5 at the pole).
        for lat_deg in [0.0f64, 30.0, 34.25, 60.0, 89.0] {
            let lat = lat_deg.to_radians();
            let g = GravityModel::Wgs84.gravity(lat, 0.0);
            for m in [GravityModel::SomiglianaLinear, GravityModel::KfGins, GravityModel::Psins] {
                assert!((m.gravity(lat, 0.0) - g).abs() < 1.6e-6, "{m:?} at {lat_deg}°");
            }
            let psins = GravityModel::Psins2014.gravity(lat, 0.0) - g;
            assert!((psins - (1.4356e-6 - 8.1e-5 * lat.sin().powi(2))).abs() < 2e-6, "PSINS at {lat_deg}°: {psins}");
            for m in
                [GravityModel::SomiglianaLinear, GravityModel::KfGins, GravityModel::Psins, GravityModel::Psins2014]
            {
                let d = (m.gravity(lat, 0.0) - m.gravity(lat, 1000.0)) / 1000.0;
                assert!((d - 3.086e-6).abs() < 0.03e-6, "{m:?} free-air gradient {d}");
            }
        }
    }

    #[test]
    fn radii_and_rates() {
        let e = EarthModel::default();
        let (rm, rn) = e.radii(0.0);
        assert!((rn - WGS84_A_M).abs() < 1e-6);
        assert!((rm - WGS84_A_M * (1.0 - WGS84_E2)).abs() < 1e-6);
        let at = e.at(30f64.to_radians(), 0.0, &[10.0, 0.0, 0.0]);
        assert!((at.g - normal_gravity_somigliana(30f64.to_radians(), 0.0)).abs() < 1e-14);
        let at100 = e.at(30f64.to_radians(), 100.0, &[0.0; 3]);
        assert!((at100.g - normal_gravity_somigliana(30f64.to_radians(), 100.0)).abs() < 1e-14);
        assert!((at.omega_ie_n[2] - WGS84_OMEGA_IE_RADPS * 0.5).abs() < 1e-15);
        assert!((at.omega_en_n[1] - 10.0 / at.rn_h).abs() < 1e-18);
    }
}
