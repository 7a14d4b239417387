//! Value checks per stream kind: non-finite values, saturation, stuck axes, static specific
//! force against normal gravity (IMU); angle jumps and rate limits (turntable); ranges (positions).

use serde::{Deserialize, Serialize};

use super::{event, flags, EventLog};
use crate::nav::earth;
use crate::schema::messages::{imu_status, nav_status, ImuIncrement, NavState, TurntableAngle};

/// Default gyro saturation limit: 400 °/s, a common range of navigation-grade FOG/RLG IMUs.
pub const DEFAULT_GYRO_LIMIT_RADPS: f64 = 400.0 * std::f64::consts::PI / 180.0;
/// Default accelerometer saturation limit: 16 g (with g = 9.80665 m/s², the standard gravity of
/// the CGPM 1901 definition).
pub const DEFAULT_ACCEL_LIMIT_MPS2: f64 = 16.0 * 9.80665;
/// An axis repeating one value this many samples in a row is stuck. Quantised increments of a
/// quiet axis legitimately repeat for a while (the PSINS laser-gyro log's z accelerometer reads
/// 80 counts most of the time), so the limit is long; a whole record frozen is caught sooner.
pub const DEFAULT_STUCK_AXIS_RUN: u64 = 2000;
/// All six values repeating this many samples in a row: a frozen record.
pub const DEFAULT_STUCK_RECORD_RUN: u64 = 20;
/// Window over which the mean specific force is compared with normal gravity, s.
pub const DEFAULT_GRAVITY_WINDOW_S: f64 = 10.0;
/// A window is static when the sample-to-sample spread of |f| is below this, m/s².
pub const STATIC_SPREAD_MPS2: f64 = 0.5;
/// Tolerated |mean f| − γ on static windows, m/s² (≈ 1 mg: far above sensor bias, far below a
/// unit or scale mistake).
pub const DEFAULT_GRAVITY_TOLERANCE_MPS2: f64 = 0.01;
/// Default turntable rate limit: 20 °/s (marine single-axis RINS turn at 5–10 °/s; domain.md §2.3).
pub const DEFAULT_TURNTABLE_RATE_LIMIT_RADPS: f64 = 20.0 * std::f64::consts::PI / 180.0;
/// A single-sample turntable step above this (and above the rate limit) is an encoder jump.
pub const DEFAULT_TURNTABLE_JUMP_RAD: f64 = 1.0 * std::f64::consts::PI / 180.0;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ImuLimits {
    pub gyro_limit_radps: f64,
    pub accel_limit_mps2: f64,
    pub stuck_axis_run: u64,
    pub stuck_record_run: u64,
    pub gravity_window_s: f64,
    pub gravity_tolerance_mps2: f64,
}

impl Default for ImuLimits {
    fn default() -> Self {
        Self {
            gyro_limit_radps: DEFAULT_GYRO_LIMIT_RADPS,
            accel_limit_mps2: DEFAULT_ACCEL_LIMIT_MPS2,
            stuck_axis_run: DEFAULT_STUCK_AXIS_RUN,
            stuck_record_run: DEFAULT_STUCK_RECORD_RUN,
            gravity_window_s: DEFAULT_GRAVITY_WINDOW_S,
            gravity_tolerance_mps2: DEFAULT_GRAVITY_TOLERANCE_MPS2,
        }
    }
}

/// Outcome of the static-gravity check.
#[derive(Debug, Clone, Default, Serialize)]
pub struct GravityCheck {
    /// Where the latitude/height for normal gravity came from, or why the check was skipped.
    pub basis: String,
    pub normal_gravity_mps2: Option<f64>,
    pub windows: u64,
    pub static_windows: u64,
    pub mean_static_f_mps2: Option<f64>,
    pub mean_deviation_mps2: Option<f64>,
    pub max_abs_deviation_mps2: Option<f64>,
    pub windows_over_tolerance: u64,
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct ImuValueCounts {
    pub non_finite: u64,
    /// Samples at or beyond the limit per axis: gyro x, y, z, accel x, y, z.
    pub saturated_per_axis: [u64; 6],
    pub sensor_reported_saturation: u64,
    pub sensor_invalid: u64,
    pub stuck_samples_per_axis: [u64; 6],
    pub frozen_record_samples: u64,
    pub gravity: GravityCheck,
}

#[derive(Debug, Default, Clone, Copy)]
struct Window {
    start_t: i64,
    end_t: i64,
    n: u64,
    dv: [f64; 3],
    dt_s: f64,
    f_sum: f64,
    f_sq: f64,
}

/// IMU value checks for one stream.
pub struct ImuChecks {
    stream: String,
    lim: ImuLimits,
    dt_s: f64,
    gamma: Option<f64>,
    prev: Option<ImuIncrement>,
    run: [u64; 6],
    run_start: [i64; 6],
    frozen_run: u64,
    frozen_start: i64,
    last_t: i64,
    win: Window,
    over: Option<(i64, i64, u64, f64)>,
    dev_sum: f64,
    f_static_sum: f64,
    pub counts: ImuValueCounts,
}

impl ImuChecks {
    /// `gravity_at`: latitude (deg) and height (m) for normal gravity, with where they came from.
    pub fn new(
        stream: &str,
        lim: ImuLimits,
        nominal_dt_ns: i64,
        gravity_at: Result<(f64, f64, String), String>,
    ) -> Self {
        let (gamma, basis) = match gravity_at {
            Ok((lat, h, basis)) => (Some(earth::normal_gravity_somigliana(lat.to_radians(), h)), basis),
            Err(why) => (None, why),
        };
        let mut counts = ImuValueCounts::default();
        counts.gravity.basis = basis;
        counts.gravity.normal_gravity_mps2 = gamma;
        Self {
            stream: stream.to_string(),
            lim,
            dt_s: nominal_dt_ns as f64 * 1e-9,
            gamma,
            prev: None,
            run: [0; 6],
            run_start: [0; 6],
            frozen_run: 0,
            frozen_start: 0,
            last_t: 0,
            win: Window::default(),
            over: None,
            dev_sum: 0.0,
            f_static_sum: 0.0,
            counts,
        }
    }

    pub fn check(&mut self, m: &ImuIncrement, ev: &mut EventLog) -> u32 {
        let mut f = 0;
        let v = [m.dtheta_rad[0], m.dtheta_rad[1], m.dtheta_rad[2], m.dv_mps[0], m.dv_mps[1], m.dv_mps[2]];
        if m.status & imu_status::INVALID != 0 {
            self.counts.sensor_invalid += 1;
            f |= flags::SENSOR_INVALID;
        }
        if m.status & (imu_status::GYRO_SATURATED | imu_status::ACCEL_SATURATED) != 0 {
            self.counts.sensor_reported_saturation += 1;
            f |= flags::SATURATED;
        }
        if v.iter().any(|x| !x.is_finite()) {
            self.counts.non_finite += 1;
            f |= flags::NON_FINITE;
            ev.push(event(&self.stream, "non_finite", m.t_ns, m.t_ns, 1, format!("seq {}: {:?}", m.seq, v)));
        }
        for (i, x) in v.iter().enumerate() {
            let limit = if i < 3 { self.lim.gyro_limit_radps } else { self.lim.accel_limit_mps2 } * self.dt_s;
            if x.abs() >= limit && x.is_finite() {
                self.counts.saturated_per_axis[i] += 1;
                f |= flags::SATURATED;
                if self.counts.saturated_per_axis[i] == 1 {
                    ev.push(event(
                        &self.stream,
                        "saturation",
                        m.t_ns,
                        m.t_ns,
                        1,
                        format!("axis {} first at or beyond its limit ({x:e} per sample)", AXES[i]),
                    ));
                }
            }
        }
        // Stuck axes and frozen records.
        match &self.prev {
            Some(p) => {
                let pv = [p.dtheta_rad[0], p.dtheta_rad[1], p.dtheta_rad[2], p.dv_mps[0], p.dv_mps[1], p.dv_mps[2]];
                let mut all = true;
                for i in 0..6 {
                    if v[i].to_bits() == pv[i].to_bits() {
                        self.run[i] += 1;
                    } else {
                        self.end_axis_run(i, ev);
                        self.run[i] = 1;
                        self.run_start[i] = m.t_ns;
                        all = false;
                    }
                    if self.run[i] >= self.lim.stuck_axis_run {
                        self.counts.stuck_samples_per_axis[i] += 1;
                        f |= flags::STUCK;
                    }
                }
                if all {
                    self.frozen_run += 1;
                } else {
                    self.end_frozen_run(ev);
                    self.frozen_run = 1;
                    self.frozen_start = m.t_ns;
                }
                if self.frozen_run >= self.lim.stuck_record_run {
                    self.counts.frozen_record_samples += 1;
                    f |= flags::STUCK;
                }
            }
            None => {
                self.run = [1; 6];
                self.run_start = [m.t_ns; 6];
                self.frozen_run = 1;
                self.frozen_start = m.t_ns;
            }
        }
        self.last_t = m.t_ns;
        self.prev = Some(*m);
        if f & flags::NON_FINITE == 0 {
            self.gravity_sample(m, ev);
        }
        f
    }

    fn end_axis_run(&mut self, i: usize, ev: &mut EventLog) {
        if self.run[i] >= self.lim.stuck_axis_run {
            let (s, r) = (self.run_start[i], self.run[i]);
            ev.push(event(
                &self.stream,
                "stuck",
                s,
                self.last_t,
                r as i64,
                format!("axis {} repeated one value for {r} samples", AXES[i]),
            ));
        }
    }

    fn end_frozen_run(&mut self, ev: &mut EventLog) {
        if self.frozen_run >= self.lim.stuck_record_run {
            let r = self.frozen_run;
            ev.push(event(
                &self.stream,
                "stuck",
                self.frozen_start,
                self.last_t,
                r as i64,
                format!("all six values repeated for {r} samples (frozen record)"),
            ));
        }
    }

    fn gravity_sample(&mut self, m: &ImuIncrement, ev: &mut EventLog) {
        let w = &mut self.win;
        if w.n == 0 {
            w.start_t = m.t_ns;
        }
        w.end_t = m.t_ns;
        w.n += 1;
        for i in 0..3 {
            w.dv[i] += m.dv_mps[i];
        }
        w.dt_s += self.dt_s;
        let fm = (m.dv_mps[0].powi(2) + m.dv_mps[1].powi(2) + m.dv_mps[2].powi(2)).sqrt() / self.dt_s;
        w.f_sum += fm;
        w.f_sq += fm * fm;
        if (w.end_t - w.start_t) as f64 * 1e-9 >= self.lim.gravity_window_s {
            self.close_window(ev);
        }
    }

    fn close_window(&mut self, ev: &mut EventLog) {
        let w = std::mem::take(&mut self.win);
        if w.n < 2 {
            return;
        }
        let g = &mut self.counts.gravity;
        g.windows += 1;
        let n = w.n as f64;
        let spread = (w.f_sq / n - (w.f_sum / n).powi(2)).max(0.0).sqrt();
        if spread >= STATIC_SPREAD_MPS2 {
            self.flush_over(ev);
            return;
        }
        let Some(gamma) = self.gamma else { return };
        g.static_windows += 1;
        let fmean = (w.dv[0].powi(2) + w.dv[1].powi(2) + w.dv[2].powi(2)).sqrt() / w.dt_s;
        let dev = fmean - gamma;
        self.dev_sum += dev;
        self.f_static_sum += fmean;
        let k = g.static_windows as f64;
        g.mean_deviation_mps2 = Some(self.dev_sum / k);
        g.mean_static_f_mps2 = Some(self.f_static_sum / k);
        g.max_abs_deviation_mps2 = Some(g.max_abs_deviation_mps2.unwrap_or(0.0).max(dev.abs()));
        if dev.abs() > self.lim.gravity_tolerance_mps2 {
            g.windows_over_tolerance += 1;
            let o = self.over.get_or_insert((w.start_t, w.end_t, 0, 0.0));
            o.1 = w.end_t;
            o.2 += 1;
            if dev.abs() > o.3.abs() {
                o.3 = dev;
            }
        } else {
            self.flush_over(ev);
        }
    }

    fn flush_over(&mut self, ev: &mut EventLog) {
        if let Some((s, e, n, dev)) = self.over.take() {
            ev.push(event(&self.stream, "gravity_mismatch", s, e, n as i64, format!(
                "{n} static window(s): |mean specific force| differs from normal gravity {:.6} m/s² by up to {dev:+.5} m/s²",
                self.gamma.unwrap_or(f64::NAN)
            )).with_value(dev, "m/s^2"));
        }
    }

    /// Closes open runs and windows at the end of the stream.
    pub fn finish(&mut self, ev: &mut EventLog) {
        for i in 0..6 {
            self.end_axis_run(i, ev);
        }
        self.end_frozen_run(ev);
        if (self.win.end_t - self.win.start_t) as f64 * 1e-9 >= 0.5 * self.lim.gravity_window_s {
            self.close_window(ev);
        }
        self.flush_over(ev);
    }
}

const AXES: [&str; 6] = ["gyro x", "gyro y", "gyro z", "accel x", "accel y", "accel z"];

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TurntableLimits {
    pub rate_limit_radps: f64,
    pub jump_rad: f64,
}

impl Default for TurntableLimits {
    fn default() -> Self {
        Self { rate_limit_radps: DEFAULT_TURNTABLE_RATE_LIMIT_RADPS, jump_rad: DEFAULT_TURNTABLE_JUMP_RAD }
    }
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct TurntableCounts {
    pub non_finite: u64,
    pub jumps: u64,
    pub rate_limit: u64,
    pub min_angle_rad: Option<f64>,
    pub max_angle_rad: Option<f64>,
}

pub struct TurntableChecks {
    stream: String,
    lim: TurntableLimits,
    prev: Option<(i64, f64)>,
    pub counts: TurntableCounts,
}

impl TurntableChecks {
    pub fn new(stream: &str, lim: TurntableLimits) -> Self {
        Self { stream: stream.to_string(), lim, prev: None, counts: Default::default() }
    }

    pub fn check(&mut self, m: &TurntableAngle, ev: &mut EventLog) -> u32 {
        let valid_rate = m.status & crate::schema::messages::turntable_status::RATE_VALID != 0;
        if !m.angle_rad.is_finite() || (valid_rate && !m.rate_radps.is_finite()) {
            self.counts.non_finite += 1;
            ev.push(event(
                &self.stream,
                "non_finite",
                m.t_ns,
                m.t_ns,
                1,
                format!("seq {}: angle {} rate {}", m.seq, m.angle_rad, m.rate_radps),
            ));
            return flags::NON_FINITE;
        }
        let c = &mut self.counts;
        c.min_angle_rad = Some(c.min_angle_rad.map_or(m.angle_rad, |x| x.min(m.angle_rad)));
        c.max_angle_rad = Some(c.max_angle_rad.map_or(m.angle_rad, |x| x.max(m.angle_rad)));
        let mut f = 0;
        if let Some((pt, pa)) = self.prev {
            let dt = (m.t_ns - pt) as f64 * 1e-9;
            let da = m.angle_rad - pa;
            if dt > 0.0 {
                let rate = da / dt;
                if da.abs() > self.lim.jump_rad && rate.abs() > self.lim.rate_limit_radps {
                    c.jumps += 1;
                    f |= flags::TURNTABLE_JUMP;
                    ev.push(
                        event(
                            &self.stream,
                            "turntable_jump",
                            pt,
                            m.t_ns,
                            1,
                            format!("angle stepped {:.4}° in {:.4} s", da.to_degrees(), dt),
                        )
                        .with_value(da, "rad"),
                    );
                } else if rate.abs() > self.lim.rate_limit_radps {
                    c.rate_limit += 1;
                    f |= flags::TURNTABLE_RATE_LIMIT;
                }
            }
        }
        if f & flags::TURNTABLE_RATE_LIMIT == 0 && valid_rate && m.rate_radps.abs() > self.lim.rate_limit_radps {
            c.rate_limit += 1;
            f |= flags::TURNTABLE_RATE_LIMIT;
        }
        if f & flags::TURNTABLE_RATE_LIMIT != 0 && c.rate_limit == 1 {
            ev.push(event(
                &self.stream,
                "turntable_rate_limit",
                m.t_ns,
                m.t_ns,
                1,
                format!("rate first above {:.2}°/s", self.lim.rate_limit_radps.to_degrees()),
            ));
        }
        self.prev = Some((m.t_ns, m.angle_rad));
        f
    }
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct NavCounts {
    pub non_finite: u64,
    pub out_of_range: u64,
}

pub fn check_nav(stream: &str, m: &NavState, c: &mut NavCounts, ev: &mut EventLog) -> u32 {
    let mut vals = vec![m.lat_deg, m.lon_deg, m.height_m];
    if m.status & nav_status::VELOCITY_VALID != 0 {
        vals.extend_from_slice(&m.v_enu_mps);
    }
    let att = m.status & nav_status::ATTITUDE_VALID != 0;
    if att {
        vals.extend_from_slice(&[m.roll_deg, m.pitch_deg, m.heading_deg]);
    }
    if vals.iter().any(|x| !x.is_finite()) {
        c.non_finite += 1;
        ev.push(event(stream, "non_finite", m.t_ns, m.t_ns, 1, format!("seq {}: a value is NaN or infinite", m.seq)));
        return flags::NON_FINITE;
    }
    let bad_att =
        att && (m.roll_deg.abs() > 180.0 || m.pitch_deg.abs() > 90.0 || !(0.0..=360.0).contains(&m.heading_deg));
    if m.lat_deg.abs() > 90.0 || !(-180.0..=360.0).contains(&m.lon_deg) || bad_att {
        c.out_of_range += 1;
        ev.push(event(
            stream,
            "out_of_range",
            m.t_ns,
            m.t_ns,
            1,
            format!("seq {}: lat {} lon {} outside the valid range", m.seq, m.lat_deg, m.lon_deg),
        ));
        return flags::OUT_OF_RANGE;
    }
    0
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::schema::messages::turntable_status;

    const DT_NS: i64 = 5_000_000;

    fn imu(k: i64, dtheta: [f64; 3], dv: [f64; 3]) -> ImuIncrement {
        ImuIncrement { t_ns: k * DT_NS, seq: k as u64, dtheta_rad: dtheta, dv_mps: dv, status: 0 }
    }

    /// A quiet IMU at 30°N: gravity on z, small varying rates (no axis repeats).
    fn quiet(k: i64, g: f64) -> ImuIncrement {
        let e = 1e-9 * (k % 7) as f64;
        imu(k, [1e-7 + e, 2e-7 - e, 3e-7 + e], [1e-6 * (k % 3) as f64, 1e-6 * (k % 5) as f64, g * 0.005 + e])
    }

    fn checks(g_lat: Option<f64>) -> ImuChecks {
        let at = match g_lat {
            Some(l) => Ok((l, 0.0, "test".to_string())),
            None => Err("none".to_string()),
        };
        ImuChecks::new("imu_a", ImuLimits::default(), DT_NS, at)
    }

    #[test]
    fn saturation_is_counted_per_axis() {
        let mut c = checks(None);
        let mut ev = EventLog::default();
        // 400 °/s × 5 ms = 0.0349 rad per sample is the default gyro limit.
        let over = DEFAULT_GYRO_LIMIT_RADPS * 0.005 * 1.01;
        assert_eq!(c.check(&imu(1, [0.0, over, 0.0], [0.0, 0.0, 0.049]), &mut ev) & flags::SATURATED, flags::SATURATED);
        assert_eq!(c.check(&imu(2, [0.0, over * 0.5, 0.0], [0.0, 0.0, 0.049]), &mut ev) & flags::SATURATED, 0);
        let mut status = imu(3, [0.0; 3], [0.0; 3]);
        status.status = imu_status::ACCEL_SATURATED;
        assert_ne!(c.check(&status, &mut ev) & flags::SATURATED, 0);
        assert_eq!(c.counts.saturated_per_axis, [0, 1, 0, 0, 0, 0]);
        assert_eq!(c.counts.sensor_reported_saturation, 1);
    }

    #[test]
    fn a_stuck_axis_and_a_frozen_record_are_flagged() {
        let mut c = checks(None);
        let mut ev = EventLog::default();
        let n = DEFAULT_STUCK_AXIS_RUN as i64 + 10;
        let mut stuck = 0;
        for k in 0..n {
            let mut m = quiet(k, 9.79);
            m.dtheta_rad[2] = 4e-7; // z gyro frozen
            stuck += (c.check(&m, &mut ev) & flags::STUCK != 0) as i64;
        }
        assert_eq!(stuck, 11, "flagged from the run-limit-th repeat on");
        assert_eq!(c.counts.stuck_samples_per_axis[2], 11);
        let frozen = quiet(n, 9.79);
        let mut f = 0;
        for k in 0..(DEFAULT_STUCK_RECORD_RUN as i64 + 5) {
            let mut m = frozen;
            m.t_ns = (n + 1 + k) * DT_NS;
            m.seq = (n + 1 + k) as u64;
            f += (c.check(&m, &mut ev) & flags::STUCK != 0) as i64;
        }
        // 25 identical records: flagged from the 20th on.
        assert_eq!(f, 6, "a frozen record is caught at {DEFAULT_STUCK_RECORD_RUN} identical records in a row");
        c.finish(&mut ev);
        assert!(ev.events.iter().any(|e| e.kind == "stuck" && e.detail.contains("gyro z")));
        assert!(ev.events.iter().any(|e| e.kind == "stuck" && e.detail.contains("frozen")));
    }

    #[test]
    fn static_specific_force_is_compared_with_normal_gravity() {
        let g30 = earth::normal_gravity_somigliana(30f64.to_radians(), 0.0);
        let mut ok = checks(Some(30.0));
        let mut ev = EventLog::default();
        for k in 0..(200 * 200) {
            ok.check(&quiet(k, g30), &mut ev);
        }
        ok.finish(&mut ev);
        let g = &ok.counts.gravity;
        assert!(g.static_windows >= 19, "{g:?}");
        assert!(g.max_abs_deviation_mps2.unwrap() < 1e-4, "{g:?}");
        assert_eq!(g.windows_over_tolerance, 0);
        // A 0.2 % scale error (≈ 2 mg) is reported as one merged event.
        let mut bad = checks(Some(30.0));
        let mut ev = EventLog::default();
        for k in 0..(200 * 200) {
            bad.check(&quiet(k, g30 * 1.002), &mut ev);
        }
        bad.finish(&mut ev);
        assert!(bad.counts.gravity.windows_over_tolerance >= 19);
        let e: Vec<_> = ev.events.iter().filter(|e| e.kind == "gravity_mismatch").collect();
        assert_eq!(e.len(), 1);
        assert!((e[0].value.unwrap() - g30 * 0.002).abs() < 1e-4);
    }

    #[test]
    fn turntable_jumps_and_rate_limits() {
        let mut c = TurntableChecks::new("turntable_a", TurntableLimits::default());
        let mut ev = EventLog::default();
        let dt = 20_000_000i64;
        let mk = |k: i64, a: f64, rate: f64| TurntableAngle {
            t_ns: k * dt,
            seq: k as u64,
            angle_rad: a,
            rate_radps: rate,
            commanded_angle_rad: f64::NAN,
            status: turntable_status::RATE_VALID,
        };
        let six = 6f64.to_radians();
        let mut a = 0.0;
        let mut fl = Vec::new();
        for k in 0..10 {
            a += six * 0.02;
            fl.push(c.check(&mk(k, a, six), &mut ev));
        }
        assert!(fl.iter().all(|f| *f == 0), "6°/s is within limits");
        // A 5° encoder step in one sample.
        fl.push(c.check(&mk(10, a + 5f64.to_radians(), six), &mut ev));
        assert_eq!(fl[10], flags::TURNTABLE_JUMP);
        // A reported rate of 30°/s.
        let f = c.check(&mk(11, a + 5f64.to_radians() + six * 0.02, 30f64.to_radians()), &mut ev);
        assert_eq!(f, flags::TURNTABLE_RATE_LIMIT);
        let f = c.check(&mk(12, f64::NAN, 0.0), &mut ev);
        assert_eq!(f, flags::NON_FINITE);
        assert_eq!((c.counts.jumps, c.counts.rate_limit, c.counts.non_finite), (1, 1, 1));
    }

    #[test]
    fn positions_out_of_range_are_flagged() {
        let mut c = NavCounts::default();
        let mut ev = EventLog::default();
        let m = NavState { lat_deg: 91.0, lon_deg: 10.0, ..Default::default() };
        assert_eq!(check_nav("reference", &m, &mut c, &mut ev), flags::OUT_OF_RANGE);
        let m = NavState { lat_deg: 30.0, lon_deg: f64::NAN, ..Default::default() };
        assert_eq!(check_nav("reference", &m, &mut c, &mut ev), flags::NON_FINITE);
        let m = NavState { lat_deg: 30.0, lon_deg: 114.0, heading_deg: 400.0, ..Default::default() };
        assert_eq!(check_nav("reference", &m, &mut c, &mut ev), 0, "attitude not valid: not checked");
        let m = NavState { status: nav_status::ATTITUDE_VALID, ..m };
        assert_eq!(check_nav("reference", &m, &mut c, &mut ev), flags::OUT_OF_RANGE);
    }
}
