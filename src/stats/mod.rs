//! Error statistics of a navigation solution against a reference (truth or fixes): pure
//! functions on arrays, no I/O. The report stage feeds them columns and aggregates their output.

use crate::nav::earth::EarthModel;

/// The international nautical mile, m (BIPM, The International System of Units, 9th ed. 2019,
/// Table 8: 1 nautical mile = 1852 m).
pub const METRES_PER_NMI: f64 = 1852.0;
/// Arc seconds and minutes per radian.
pub const ARCSEC_PER_RAD: f64 = 180.0 * 3600.0 / std::f64::consts::PI;
pub const ARCMIN_PER_RAD: f64 = 180.0 * 60.0 / std::f64::consts::PI;
/// Default largest gap between two reference samples across which the reference is interpolated.
/// Truth comes at 1 Hz and fixes at 1 Hz or slower; a longer gap is an outage, not a sample.
pub const DEFAULT_MAX_REFERENCE_GAP_S: f64 = 10.0;
/// Horizons at which the radial error is reported (h): the paper's 72 h and its days.
pub const HORIZONS_H: [f64; 3] = [24.0, 48.0, 72.0];

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum StatsError {
    #[error("{what}: times not increasing at row {row} (t_ns {t_ns})")]
    NotSorted { what: &'static str, row: usize, t_ns: i64 },
    #[error("{what}: columns of different lengths")]
    Ragged { what: &'static str },
    #[error(
        "no overlap in time: navigation {nav_first_ns}..{nav_last_ns} ns, reference {ref_first_ns}..{ref_last_ns} ns"
    )]
    NoOverlap { nav_first_ns: i64, nav_last_ns: i64, ref_first_ns: i64, ref_last_ns: i64 },
    #[error("{what}: empty")]
    Empty { what: &'static str },
}

/// Position, velocity and attitude columns. Missing values (a reference without attitude or
/// velocity) are NaN; their errors are then NaN and the report writes them as null.
#[derive(Debug, Clone, Default)]
pub struct NavColumns {
    pub t_ns: Vec<i64>,
    pub lat_deg: Vec<f64>,
    pub lon_deg: Vec<f64>,
    pub height_m: Vec<f64>,
    pub v_enu_mps: [Vec<f64>; 3],
    pub roll_deg: Vec<f64>,
    pub pitch_deg: Vec<f64>,
    /// Clockwise from true north.
    pub heading_deg: Vec<f64>,
}

impl NavColumns {
    pub fn len(&self) -> usize {
        self.t_ns.len()
    }

    pub fn is_empty(&self) -> bool {
        self.t_ns.is_empty()
    }

    fn check(&self, what: &'static str) -> Result<(), StatsError> {
        let n = self.t_ns.len();
        let cols = [&self.lat_deg, &self.lon_deg, &self.height_m, &self.roll_deg, &self.pitch_deg, &self.heading_deg];
        if cols.iter().any(|c| c.len() != n) || self.v_enu_mps.iter().any(|c| c.len() != n) {
            return Err(StatsError::Ragged { what });
        }
        if n == 0 {
            return Err(StatsError::Empty { what });
        }
        if let Some(i) = self.t_ns.windows(2).position(|w| w[1] <= w[0]) {
            return Err(StatsError::NotSorted { what, row: i + 1, t_ns: self.t_ns[i + 1] });
        }
        Ok(())
    }
}

/// Navigation minus reference at the navigation epochs inside the reference's span.
#[derive(Debug, Clone, Default)]
pub struct ErrorSeries {
    pub t_ns: Vec<i64>,
    /// Time since the first navigation epoch, s.
    pub elapsed_s: Vec<f64>,
    pub north_m: Vec<f64>,
    pub east_m: Vec<f64>,
    pub up_m: Vec<f64>,
    /// Horizontal (radial) position error, n mile.
    pub radial_nmi: Vec<f64>,
    pub v_err_enu_mps: [Vec<f64>; 3],
    pub roll_err_arcsec: Vec<f64>,
    pub pitch_err_arcsec: Vec<f64>,
    /// Wrapped to (−180°, 180°], arc minutes.
    pub heading_err_arcmin: Vec<f64>,
    /// Navigation epochs with no reference (outside its span or in an outage).
    pub epochs_without_reference: u64,
}

/// Wraps an angle difference in degrees to (−180, 180].
pub fn wrap_deg(d: f64) -> f64 {
    let r = d.rem_euclid(360.0);
    if r > 180.0 {
        r - 360.0
    } else {
        r
    }
}

/// Errors of `nav` against `reference`, interpolating the reference linearly (headings through
/// the shortest arc) at each navigation epoch; `max_gap_s` bounds the reference gap bridged.
/// North/east errors use the meridian and prime-vertical radii of `earth` at the reference.
pub fn errors(
    nav: &NavColumns,
    reference: &NavColumns,
    earth: &EarthModel,
    max_gap_s: f64,
) -> Result<ErrorSeries, StatsError> {
    nav.check("navigation")?;
    reference.check("reference")?;
    let (n0, n1) = (nav.t_ns[0], *nav.t_ns.last().unwrap_or(&nav.t_ns[0]));
    let (r0, r1) = (reference.t_ns[0], *reference.t_ns.last().unwrap_or(&reference.t_ns[0]));
    if n1 < r0 || r1 < n0 {
        return Err(StatsError::NoOverlap { nav_first_ns: n0, nav_last_ns: n1, ref_first_ns: r0, ref_last_ns: r1 });
    }
    let max_gap_ns = (max_gap_s * 1e9) as i64;
    let mut out = ErrorSeries::default();
    let mut j = 0usize;
    for (i, &t) in nav.t_ns.iter().enumerate() {
        while j + 1 < reference.len() && reference.t_ns[j + 1] < t {
            j += 1;
        }
        // Bracket [j, k] with t_j ≤ t ≤ t_k.
        let (ja, kb, w) = if reference.t_ns[j] == t {
            (j, j, 0.0)
        } else if j + 1 < reference.len() && reference.t_ns[j] < t && reference.t_ns[j + 1] >= t {
            let (ta, tb) = (reference.t_ns[j], reference.t_ns[j + 1]);
            if tb - ta > max_gap_ns {
                out.epochs_without_reference += 1;
                continue;
            }
            (j, j + 1, (t - ta) as f64 / (tb - ta) as f64)
        } else if j + 1 < reference.len() && reference.t_ns[j + 1] == t {
            (j + 1, j + 1, 0.0)
        } else {
            out.epochs_without_reference += 1;
            continue;
        };
        let lerp = |c: &[f64]| c[ja] + w * (c[kb] - c[ja]);
        let lat_r = lerp(&reference.lat_deg);
        let lon_r = lerp(&reference.lon_deg);
        let h_r = lerp(&reference.height_m);
        let (s, c) = lat_r.to_radians().sin_cos();
        let (rm, rn) = earth.radii(s);
        let north = (nav.lat_deg[i] - lat_r).to_radians() * (rm + h_r);
        let east = wrap_deg(nav.lon_deg[i] - lon_r).to_radians() * (rn + h_r) * c;
        out.t_ns.push(t);
        out.elapsed_s.push((t - n0) as f64 * 1e-9);
        out.north_m.push(north);
        out.east_m.push(east);
        out.up_m.push(nav.height_m[i] - h_r);
        out.radial_nmi.push(north.hypot(east) / METRES_PER_NMI);
        for k in 0..3 {
            out.v_err_enu_mps[k].push(nav.v_enu_mps[k][i] - lerp(&reference.v_enu_mps[k]));
        }
        out.roll_err_arcsec.push(wrap_deg(nav.roll_deg[i] - lerp(&reference.roll_deg)) * 3600.0);
        out.pitch_err_arcsec.push((nav.pitch_deg[i] - lerp(&reference.pitch_deg)) * 3600.0);
        let (ha, hb) = (reference.heading_deg[ja], reference.heading_deg[kb]);
        let h_ref = ha + w * wrap_deg(hb - ha);
        out.heading_err_arcmin.push(wrap_deg(nav.heading_deg[i] - h_ref) * 60.0);
    }
    if out.t_ns.is_empty() {
        return Err(StatsError::NoOverlap { nav_first_ns: n0, nav_last_ns: n1, ref_first_ns: r0, ref_last_ns: r1 });
    }
    Ok(out)
}

/// The summary figures of one error series.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Summary {
    pub epochs: u64,
    pub duration_h: f64,
    pub max_radial_nmi: f64,
    /// Elapsed time of the maximum, h.
    pub t_max_radial_h: f64,
    /// Radial error at each of [`HORIZONS_H`] (at the last epoch at or before it), when the run
    /// reaches it within one output period.
    pub radial_at_nmi: [Option<f64>; 3],
    pub final_radial_nmi: f64,
    /// Least-squares slope of the radial error through the origin, n mile/h: the growth with
    /// the Schuler and Earth-rate oscillations averaged out.
    pub drift_rate_nmi_per_h: f64,
    pub lat_rmse_m: f64,
    pub lon_rmse_m: f64,
    /// Median of the radial error over the run (the run's CEP50), n mile.
    pub cep50_nmi: f64,
    pub heading_max_abs_arcmin: Option<f64>,
    pub heading_rms_arcmin: Option<f64>,
    pub roll_rms_arcsec: Option<f64>,
    pub pitch_rms_arcsec: Option<f64>,
}

fn rms(v: &[f64]) -> Option<f64> {
    let (s, n) = v.iter().filter(|x| x.is_finite()).fold((0.0, 0usize), |(s, n), x| (s + x * x, n + 1));
    (n > 0).then(|| (s / n as f64).sqrt())
}

/// Quantile `q` in [0, 1] with linear interpolation between order statistics (type 7 of
/// Hyndman & Fan 1996, the default of numpy, R and polars' "linear"); NaNs ignored.
pub fn quantile(v: &[f64], q: f64) -> Option<f64> {
    let mut s: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if s.is_empty() {
        return None;
    }
    s.sort_by(f64::total_cmp);
    let h = (s.len() - 1) as f64 * q.clamp(0.0, 1.0);
    let (lo, hi) = (h.floor() as usize, h.ceil() as usize);
    Some(s[lo] + (h - lo as f64) * (s[hi] - s[lo]))
}

/// Summary of an error series; `period_s` is the output period (tolerance of the horizons).
pub fn summarize(e: &ErrorSeries, period_s: f64) -> Option<Summary> {
    let n = e.t_ns.len();
    if n == 0 {
        return None;
    }
    let (imax, max) =
        e.radial_nmi.iter().copied().enumerate().fold((0, f64::MIN), |a, (i, r)| if r > a.1 { (i, r) } else { a });
    let duration_h = e.elapsed_s[n - 1] / 3600.0;
    let tol_h = period_s.max(1e-9) / 3600.0;
    let radial_at = HORIZONS_H.map(|h| {
        if duration_h + tol_h < h {
            return None;
        }
        let k = e.elapsed_s.partition_point(|&s| s <= h * 3600.0 + 1e-6);
        (k > 0).then(|| e.radial_nmi[k - 1])
    });
    let (sxy, sxx) = e
        .elapsed_s
        .iter()
        .zip(&e.radial_nmi)
        .fold((0.0, 0.0), |(a, b), (s, r)| (a + s / 3600.0 * r, b + (s / 3600.0).powi(2)));
    let finite = |v: &[f64]| v.iter().any(|x| x.is_finite());
    let heading_ok = finite(&e.heading_err_arcmin);
    Some(Summary {
        epochs: n as u64,
        duration_h,
        max_radial_nmi: max,
        t_max_radial_h: e.elapsed_s[imax] / 3600.0,
        radial_at_nmi: radial_at,
        final_radial_nmi: e.radial_nmi[n - 1],
        drift_rate_nmi_per_h: if sxx > 0.0 { sxy / sxx } else { 0.0 },
        lat_rmse_m: rms(&e.north_m).unwrap_or(0.0),
        lon_rmse_m: rms(&e.east_m).unwrap_or(0.0),
        cep50_nmi: quantile(&e.radial_nmi, 0.5).unwrap_or(0.0),
        heading_max_abs_arcmin: heading_ok
            .then(|| e.heading_err_arcmin.iter().filter(|x| x.is_finite()).fold(0.0f64, |a, x| a.max(x.abs()))),
        heading_rms_arcmin: rms(&e.heading_err_arcmin),
        roll_rms_arcsec: rms(&e.roll_err_arcsec),
        pitch_rms_arcsec: rms(&e.pitch_err_arcsec),
    })
}

/// Mean and sample standard deviation (n − 1); σ is 0 for one value.
pub fn mean_std(v: &[f64]) -> Option<(f64, f64)> {
    let s: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if s.is_empty() {
        return None;
    }
    let m = s.iter().sum::<f64>() / s.len() as f64;
    let var = if s.len() > 1 { s.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (s.len() - 1) as f64 } else { 0.0 };
    Some((m, var.sqrt()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn track(t_s: &[f64], lat: f64, dlat_per_s: f64, heading: f64) -> NavColumns {
        let n = t_s.len();
        NavColumns {
            t_ns: t_s.iter().map(|s| (s * 1e9) as i64).collect(),
            lat_deg: t_s.iter().map(|s| lat + dlat_per_s * s).collect(),
            lon_deg: vec![114.0; n],
            height_m: vec![0.0; n],
            v_enu_mps: [vec![0.0; n], vec![0.0; n], vec![0.0; n]],
            roll_deg: vec![0.0; n],
            pitch_deg: vec![0.0; n],
            heading_deg: vec![heading; n],
        }
    }

    #[test]
    fn one_nautical_mile_north_is_one_minute_of_latitude_near_45_deg() {
        // 1 n mile was defined as one minute of latitude; the meridian arc of 1′ is 1842.9 m at
        // the equator and 1861.6 m at the poles (WGS-84), 1852.2 m at 45°.
        let reference = track(&[0.0, 10.0], 45.0, 0.0, 0.0);
        let mut nav = reference.clone();
        nav.lat_deg = vec![45.0 + 1.0 / 60.0; 2];
        let e = errors(&nav, &reference, &EarthModel::default(), 10.0).unwrap();
        assert!((e.radial_nmi[0] - 1.0).abs() < 2e-4, "{}", e.radial_nmi[0]);
        assert!((e.north_m[0] - 1852.2).abs() < 0.5, "{}", e.north_m[0]);
        assert!(e.east_m[0].abs() < 1e-9);
    }

    #[test]
    fn reference_is_interpolated_and_headings_wrap() {
        let reference = track(&[0.0, 2.0, 4.0], 30.0, 1e-5, 359.0);
        let mut reference = reference;
        reference.heading_deg = vec![359.0, 1.0, 3.0];
        let nav = NavColumns { heading_deg: vec![0.0, 2.0], ..track(&[1.0, 3.0], 30.0, 1e-5, 0.0) };
        let e = errors(&nav, &reference, &EarthModel::default(), 10.0).unwrap();
        assert_eq!(e.t_ns.len(), 2);
        assert!(e.north_m.iter().all(|x| x.abs() < 1e-6), "{:?}", e.north_m);
        assert!(e.heading_err_arcmin.iter().all(|x| x.abs() < 1e-9), "{:?}", e.heading_err_arcmin);
    }

    #[test]
    fn epochs_outside_or_in_outages_are_counted_not_invented() {
        let reference = track(&[0.0, 1.0, 30.0, 31.0], 30.0, 0.0, 0.0);
        let nav = track(&[0.0, 0.5, 10.0, 30.5, 40.0], 30.0, 0.0, 0.0);
        let e = errors(&nav, &reference, &EarthModel::default(), 10.0).unwrap();
        assert_eq!(e.t_ns.len(), 3);
        assert_eq!(e.epochs_without_reference, 2);
        let far = track(&[100.0, 101.0], 30.0, 0.0, 0.0);
        assert!(matches!(errors(&far, &reference, &EarthModel::default(), 10.0), Err(StatsError::NoOverlap { .. })));
    }

    #[test]
    fn bad_columns_are_errors() {
        let mut r = track(&[0.0, 1.0], 30.0, 0.0, 0.0);
        let nav = r.clone();
        r.t_ns[1] = 0;
        assert_eq!(
            errors(&nav, &r, &EarthModel::default(), 10.0).unwrap_err(),
            StatsError::NotSorted { what: "reference", row: 1, t_ns: 0 }
        );
        r.lat_deg.pop();
        assert!(matches!(errors(&nav, &r, &EarthModel::default(), 10.0), Err(StatsError::Ragged { .. })));
    }

    #[test]
    fn summary_of_a_linear_drift() {
        // 0.01 n mile/h north for 72 h at 60 s epochs.
        let t: Vec<f64> = (0..=72 * 60).map(|k| k as f64 * 60.0).collect();
        let n = t.len();
        let r: Vec<f64> = t.iter().map(|s| 0.01 * s / 3600.0).collect();
        let e = ErrorSeries {
            t_ns: t.iter().map(|s| (s * 1e9) as i64).collect(),
            elapsed_s: t.clone(),
            north_m: r.iter().map(|x| x * METRES_PER_NMI).collect(),
            east_m: vec![0.0; n],
            up_m: vec![0.0; n],
            radial_nmi: r.clone(),
            v_err_enu_mps: [vec![0.0; n], vec![0.0; n], vec![0.0; n]],
            roll_err_arcsec: vec![f64::NAN; n],
            pitch_err_arcsec: vec![f64::NAN; n],
            heading_err_arcmin: vec![f64::NAN; n],
            epochs_without_reference: 0,
        };
        let s = summarize(&e, 60.0).unwrap();
        assert!((s.max_radial_nmi - 0.72).abs() < 1e-12);
        assert!((s.t_max_radial_h - 72.0).abs() < 1e-12);
        assert!((s.drift_rate_nmi_per_h - 0.01).abs() < 1e-12);
        assert!((s.radial_at_nmi[0].unwrap() - 0.24).abs() < 1e-12);
        assert!((s.radial_at_nmi[2].unwrap() - 0.72).abs() < 1e-12);
        assert!((s.cep50_nmi - 0.36).abs() < 1e-12);
        assert_eq!(s.heading_rms_arcmin, None);
        // A 1 h run reaches no horizon.
        let short = ErrorSeries {
            t_ns: e.t_ns[..61].to_vec(),
            elapsed_s: e.elapsed_s[..61].to_vec(),
            radial_nmi: e.radial_nmi[..61].to_vec(),
            north_m: e.north_m[..61].to_vec(),
            east_m: e.east_m[..61].to_vec(),
            heading_err_arcmin: vec![f64::NAN; 61],
            roll_err_arcsec: vec![f64::NAN; 61],
            pitch_err_arcsec: vec![f64::NAN; 61],
            ..e.clone()
        };
        assert_eq!(summarize(&short, 60.0).unwrap().radial_at_nmi, [None, None, None]);
    }

    #[test]
    fn quantiles_match_the_linear_definition() {
        let v = [3.0, 1.0, 2.0, 4.0, f64::NAN];
        assert_eq!(quantile(&v, 0.5), Some(2.5));
        assert_eq!(quantile(&v, 0.0), Some(1.0));
        assert_eq!(quantile(&v, 1.0), Some(4.0));
        assert!((quantile(&v, 0.95).unwrap() - 3.85).abs() < 1e-12);
        assert_eq!(quantile(&[], 0.5), None);
        let (m, s) = mean_std(&[1.0, 2.0, 3.0]).unwrap();
        assert_eq!((m, s), (2.0, 1.0));
    }
}
