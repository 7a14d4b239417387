//! Error laws and the coning algorithm's known drift, on the mechanization alone.

use nalgebra::{UnitQuaternion, Vector3};

use super::attitude::q_of_euler;
use super::earth::{EarthModel, WGS84_OMEGA_IE_RADPS};
use super::mech::{Coning, MechConfig, Mechanizer, Pva, Vertical};

/// Static base at `lat`, level, heading 0; gyro increments carry `bias_b` (rad/s) and the
/// initial attitude is off by `tilt` (rad, about body x). Returns (t_s, east_m, north_m, v_east, v_north).
fn static_with_errors(
    lat: f64,
    rate_hz: f64,
    hours: f64,
    bias_b: Vector3<f64>,
    tilt: f64,
    every_s: f64,
) -> Vec<(f64, f64, f64, f64, f64)> {
    let q_true = UnitQuaternion::identity();
    let cfg = MechConfig { vertical: Vertical::Hold { height_m: 0.0 }, ..Default::default() };
    let g = cfg.earth.gravity.gravity(lat, 0.0);
    let t = 1.0 / rate_hz;
    let w_b = q_true.inverse() * Vector3::new(0.0, WGS84_OMEGA_IE_RADPS * lat.cos(), WGS84_OMEGA_IE_RADPS * lat.sin());
    let dth = (w_b + bias_b) * t;
    let dv = q_true.inverse() * Vector3::new(0.0, 0.0, g) * t;
    let q0 = q_of_euler(0.0, tilt, 0.0);
    let mut m = Mechanizer::new(cfg, Pva { t_ns: 0, lat, lon: 0.0, h: 0.0, v_n: Vector3::zeros(), q_nb: q0 });
    let (dth, dv) = ([dth.x, dth.y, dth.z], [dv.x, dv.y, dv.z]);
    m.seed(dth, dv, t);
    let dt_ns = (t * 1e9).round() as i64;
    let n = (hours * 3600.0 * rate_hz) as i64;
    let every = (every_s * rate_hz) as i64;
    let e = cfg.earth.at(lat, 0.0, &[0.0; 3]);
    let mut out = Vec::new();
    for k in 1..=n {
        m.step(k * dt_ns, dth, dv).unwrap();
        if k % every == 0 {
            let p = &m.pva;
            out.push((k as f64 * t, p.lon * e.rn_h * lat.cos(), (p.lat - lat) * e.rm_h, p.v_n.x, p.v_n.y));
        }
    }
    out
}

#[test]
fn z_gyro_bias_drives_east_error_at_r_cos_sin_epsilon() {
    // 0.001 °/h on the up gyro at 30°N: east error grows at R·cosL·sinL·ε ≈ 48 m/h (domain.md
    // §2.5, §6.8). Measured over one sidereal day, so the Earth-rate (24 h) term, which a least
    // squares line over a day would mistake for slope, returns to zero; the Schuler ripple is
    // averaged over the last Schuler period.
    let lat = 30f64.to_radians();
    let eps = 0.001f64.to_radians() / 3600.0;
    let sidereal = std::f64::consts::TAU / WGS84_OMEGA_IE_RADPS;
    let schuler = 5066.0;
    let s = static_with_errors(
        lat,
        50.0,
        (sidereal + schuler / 2.0) / 3600.0 + 0.01,
        Vector3::new(0.0, 0.0, eps),
        0.0,
        10.0,
    );
    let mean_east = |t0: f64, t1: f64| {
        let w: Vec<f64> = s.iter().filter(|x| x.0 >= t0 && x.0 < t1).map(|x| x.1).collect();
        w.iter().sum::<f64>() / w.len() as f64
    };
    // Mean over a Schuler period centred on one sidereal day (the error starts at zero).
    let e_day = mean_east(sidereal - schuler / 2.0, sidereal + schuler / 2.0);
    let slope = e_day / sidereal;
    let e = EarthModel::default().at(lat, 0.0, &[0.0; 3]);
    let want = e.rn_h * lat.cos() * lat.sin() * eps;
    eprintln!("east slope {:.2} m/h, R cosL sinL ε = {:.2} m/h", slope * 3600.0, want * 3600.0);
    assert!((slope / want - 1.0).abs() < 0.05, "slope {} vs {} m/h", slope * 3600.0, want * 3600.0);
}

#[test]
fn an_initial_tilt_oscillates_at_the_schuler_period() {
    // 10″ tilt: velocity oscillates with T = 2π√(R/g) ≈ 84.4 min (domain.md §4.2).
    let lat = 30f64.to_radians();
    let s = static_with_errors(lat, 50.0, 6.0, Vector3::zeros(), 10f64.to_radians() / 3600.0, 1.0);
    // Upward zero crossings of the north velocity (a tilt about body x, heading north).
    let v: Vec<(f64, f64)> = s.iter().map(|x| (x.0, x.4)).collect();
    let mut cross = Vec::new();
    for w in v.windows(2) {
        if w[0].1 < 0.0 && w[1].1 >= 0.0 {
            cross.push(w[0].0 + (w[1].0 - w[0].0) * (-w[0].1) / (w[1].1 - w[0].1));
        }
    }
    assert!(cross.len() >= 3, "{cross:?}");
    let period = (cross[cross.len() - 1] - cross[0]) / (cross.len() - 1) as f64;
    let e = EarthModel::default().at(lat, 0.0, &[0.0; 3]);
    let r = (e.rm_h * e.rn_h).sqrt();
    let want = std::f64::consts::TAU * (r / e.g).sqrt();
    eprintln!("Schuler period {:.3} min, 2π√(R/g) = {:.3} min", period / 60.0, want / 60.0);
    assert!((period / want - 1.0).abs() < 0.01, "{period} vs {want}");
}

/// Classical coning: C(t) = Rz(Ωt)·Rx(α)·Rz(−Ωt), body rate ω_b = Ω(Cᵀẑ − ẑ); increments are
/// its integrals over each interval by 8-point Gauss–Legendre quadrature.
fn coning_drift(alpha: f64, omega: f64, rate_hz: f64, seconds: f64, coning: Coning) -> f64 {
    let att = |t: f64| {
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), omega * t)
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), alpha)
            * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -omega * t)
    };
    let rate = |t: f64| (att(t).inverse() * Vector3::z() - Vector3::z()) * omega;
    const X: [f64; 4] =
        [0.183_434_642_495_649_8, 0.525_532_409_916_329, 0.796_666_477_413_626_7, 0.960_289_856_497_536_3];
    const W: [f64; 4] =
        [0.362_683_783_378_362, 0.313_706_645_877_887_3, 0.222_381_034_453_374_5, 0.101_228_536_290_376_3];
    let inc = |a: f64, b: f64| {
        let (c, h) = (0.5 * (a + b), 0.5 * (b - a));
        let mut s = Vector3::zeros();
        for i in 0..4 {
            s += (rate(c - h * X[i]) + rate(c + h * X[i])) * W[i];
        }
        s * h
    };
    // A non-rotating Earth isolates the attitude algorithm.
    let earth = EarthModel { omega_ie_radps: 0.0, ..EarthModel::default() };
    let cfg = MechConfig { earth, coning, vertical: Vertical::Hold { height_m: 0.0 }, max_dt_ns: 1_000_000_000 };
    let t = 1.0 / rate_hz;
    let mut m =
        Mechanizer::new(cfg, Pva { t_ns: 0, lat: 0.0, lon: 0.0, h: 0.0, v_n: Vector3::zeros(), q_nb: att(0.0) });
    let d0 = inc(-t, 0.0);
    m.seed([d0.x, d0.y, d0.z], [0.0; 3], t);
    let n = (seconds * rate_hz) as i64;
    let dt_ns = (t * 1e9).round() as i64;
    for k in 1..=n {
        let d = inc((k - 1) as f64 * t, k as f64 * t);
        // Specific force: none is needed for attitude (gravity error only moves velocity here).
        m.step(k * dt_ns, [d.x, d.y, d.z], [0.0; 3]).unwrap();
    }
    let err = att(n as f64 * t).inverse() * m.pva.q_nb;
    err.scaled_axis().norm() / (n as f64 * t)
}

#[test]
fn coning_correction_leaves_the_known_fourth_order_drift() {
    // One-plus-previous (c = 1/12) on classical coning: residual drift α²Ω(ΩT)⁴/60 about the
    // cone axis (series expansion of ½(λ − sin λ) − c·4sin²(λ/2)·sin λ, λ = ΩT); without the
    // correction the whole coning rate α²Ω(ΩT)²/12 is lost.
    let (alpha, omega) = (0.01f64, std::f64::consts::TAU * 2.0);
    for rate_hz in [100.0f64, 200.0] {
        let lam = omega / rate_hz;
        let with = coning_drift(alpha, omega, rate_hz, 20.0, Coning::OnePlusPrevious);
        let without = coning_drift(alpha, omega, rate_hz, 20.0, Coning::None);
        let want_with = alpha * alpha * omega * lam.powi(4) / 60.0;
        let want_without = alpha * alpha * omega * lam.powi(2) / 12.0;
        eprintln!(
            "{rate_hz} Hz: drift with correction {with:.3e} rad/s (theory {want_with:.3e}), without {without:.3e} (theory {want_without:.3e})"
        );
        assert!((with / want_with - 1.0).abs() < 0.05, "with: {with} vs {want_with}");
        assert!((without / want_without - 1.0).abs() < 0.05, "without: {without} vs {want_without}");
        assert!(without > 100.0 * with);
    }
}

#[test]
fn jittered_time_stamps_keep_the_coning_accuracy() {
    // Intervals alternating 4 ms / 6 ms (mean 5 ms): the general two-interval coefficient keeps
    // the residual near the uniform-sampling law; without it (c = 1/12) the error is larger.
    let (alpha, omega) = (0.01f64, std::f64::consts::TAU * 2.0);
    let att = |t: f64| {
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), omega * t)
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), alpha)
            * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -omega * t)
    };
    let rate = |t: f64| (att(t).inverse() * Vector3::z() - Vector3::z()) * omega;
    let inc = |a: f64, b: f64| {
        // 64-point midpoint rule: plenty for these smooth rates.
        let n = 64;
        let h = (b - a) / n as f64;
        (0..n).map(|i| rate(a + (i as f64 + 0.5) * h)).sum::<Vector3<f64>>() * h
    };
    let earth = EarthModel { omega_ie_radps: 0.0, ..EarthModel::default() };
    let cfg = MechConfig {
        earth,
        coning: Coning::OnePlusPrevious,
        vertical: Vertical::Hold { height_m: 0.0 },
        max_dt_ns: 1_000_000_000,
    };
    let mut m =
        Mechanizer::new(cfg, Pva { t_ns: 0, lat: 0.0, lon: 0.0, h: 0.0, v_n: Vector3::zeros(), q_nb: att(0.0) });
    let d0 = inc(-0.006, 0.0);
    m.seed([d0.x, d0.y, d0.z], [0.0; 3], 0.006);
    let mut t_ns = 0i64;
    for k in 0..4000 {
        let dt_ns = if k % 2 == 0 { 4_000_000 } else { 6_000_000 };
        let d = inc(t_ns as f64 * 1e-9, (t_ns + dt_ns) as f64 * 1e-9);
        t_ns += dt_ns;
        m.step(t_ns, [d.x, d.y, d.z], [0.0; 3]).unwrap();
    }
    let secs = t_ns as f64 * 1e-9;
    let drift = (att(secs).inverse() * m.pva.q_nb).scaled_axis().norm() / secs;
    let lam = omega * 0.005;
    let uniform = alpha * alpha * omega * lam.powi(4) / 60.0;
    let uncorrected = alpha * alpha * omega * lam.powi(2) / 12.0;
    eprintln!("jittered: drift {drift:.3e} rad/s; uniform law {uniform:.3e}; uncorrected {uncorrected:.3e}");
    assert!(drift < 5.0 * uniform, "{drift} vs {uniform}");
    assert!(drift < uncorrected / 50.0);
}

#[test]
fn compensation_removes_known_sensor_errors() {
    use super::compensate::{Compensator, ImuCalibration, SensorCalibration};
    // Exact static increments corrupted by bias, symmetric/asymmetric scale factor and
    // installation errors; compensating with the same parameters restores the clean result.
    let lat = 30f64.to_radians();
    let cal = ImuCalibration {
        gyro: SensorCalibration {
            bias: [0.01f64.to_radians() / 3600.0, -0.02f64.to_radians() / 3600.0, 0.005f64.to_radians() / 3600.0],
            scale: [10e-6, -10e-6, 10e-6],
            scale_asym: [1e-6, 1e-6, 1e-6],
            misalignment: [[0.0, 5e-5, -5e-5], [-5e-5, 0.0, 5e-5], [5e-5, -5e-5, 0.0]],
        },
        accel: SensorCalibration {
            bias: [2e-4, -2e-4, 2e-4],
            scale: [10e-6; 3],
            scale_asym: [0.0; 3],
            misalignment: [[0.0, 0.0, 0.0], [5e-5, 0.0, 0.0], [-5e-5, 5e-5, 0.0]],
        },
    };
    let cfg = MechConfig { vertical: Vertical::Hold { height_m: 0.0 }, ..Default::default() };
    let g = cfg.earth.gravity.gravity(lat, 0.0);
    let q0 = q_of_euler(0.01, 0.02, 0.5);
    let t = 0.01;
    let w = q0.inverse() * Vector3::new(0.0, WGS84_OMEGA_IE_RADPS * lat.cos(), WGS84_OMEGA_IE_RADPS * lat.sin()) * t;
    let f = q0.inverse() * Vector3::new(0.0, 0.0, g) * t;
    let (dth, dv) = ([w.x, w.y, w.z], [f.x, f.y, f.z]);
    let bad = (Compensator::corrupt(&cal.gyro, dth, t), Compensator::corrupt(&cal.accel, dv, t));
    let comp = Compensator::new(&cal);
    let run = |x: ([f64; 3], [f64; 3]), compensate: bool| {
        let mut m = Mechanizer::new(cfg, Pva { t_ns: 0, lat, lon: 0.0, h: 0.0, v_n: Vector3::zeros(), q_nb: q0 });
        let x = if compensate { comp.apply(x.0, x.1, t) } else { x };
        m.seed(x.0, x.1, t);
        for k in 1..=(3600 * 100) {
            m.step(k * 10_000_000, x.0, x.1).unwrap();
        }
        let e = cfg.earth.at(lat, 0.0, &[0.0; 3]);
        ((m.pva.lat - lat) * e.rm_h).hypot(m.pva.lon * e.rn_h * lat.cos())
    };
    let (clean, corrupted, compensated) = (run((dth, dv), false), run(bad, false), run(bad, true));
    eprintln!("1 h static: clean {clean:.2e} m, corrupted {corrupted:.1} m, compensated {compensated:.2e} m");
    assert!(corrupted > 100.0);
    assert!(compensated < 0.01, "{compensated}");
}
