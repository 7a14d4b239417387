//! A first-order dual-RINS log generator: a moored ship swaying at sea, both turntables on the
//! joint slot schedule (domain.md §1.3), 1 Hz reference positions, log metadata. It feeds the
//! bundled sample log, the ingest test fixtures and the ingest benchmark.
//!
//! Increments are rate × dt at the interval midpoint and the specific force is gravity projected
//! into the IMU frame (wave accelerations ignored): physically plausible, but not exact enough
//! for navigation accuracy tests. The full simulator (exact increments by inverse mechanization,
//! the complete error model) supersedes it for those.

use std::f64::consts::PI;
use std::io::{Seek, Write};

use crate::log::mcap_write::{LogWriter, LogWriterOptions};
use crate::log::metadata::LogMetadata;
use crate::log::{Stream, System};
use crate::nav::earth;
use crate::schema::messages::{nav_status, turntable_status, ImuIncrement, NavState, TurntableAngle};
use crate::time::TimeScale;

#[derive(Debug, Clone)]
pub struct DemoSpec {
    pub duration_s: f64,
    pub imu_rate_hz: f64,
    pub turntable_rate_hz: f64,
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub heading_deg: f64,
    /// Roll, pitch, yaw sway amplitudes (deg) and periods (s).
    pub sway_amp_deg: [f64; 3],
    pub sway_period_s: [f64; 3],
    /// Joint schedule slot length, s; turntable rate (deg/s) and acceleration (deg/s²).
    pub slot_s: f64,
    pub table_rate_dps: f64,
    pub table_acc_dps2: f64,
    /// System B's clock minus system A's, ns (B stamps events this much later).
    pub clock_offset_b_ns: i64,
    /// Sample phase of B relative to A, ns.
    pub phase_b_ns: i64,
    /// Gyro noise per sample (rad) and accelerometer noise per sample (m/s).
    pub gyro_noise_rad: f64,
    pub accel_noise_mps: f64,
    /// Start time, ns since 1970 on the GPS scale.
    pub t0_ns: i64,
    pub seed: u64,
    pub systems: Vec<System>,
}

impl Default for DemoSpec {
    fn default() -> Self {
        Self {
            duration_s: 180.0,
            imu_rate_hz: 200.0,
            turntable_rate_hz: 50.0,
            lat_deg: 30.0,
            lon_deg: 114.0,
            heading_deg: 45.0,
            sway_amp_deg: [5.0, 3.0, 2.0],
            sway_period_s: [10.0, 8.0, 12.0],
            slot_s: 60.0,
            table_rate_dps: 6.0,
            table_acc_dps2: 3.0,
            clock_offset_b_ns: 500_000,
            phase_b_ns: 1_700_000,
            gyro_noise_rad: 1e-8,
            accel_noise_mps: 2e-6,
            // 2026-01-01T00:00:18 GPS = 2026-01-01T00:00:00 UTC.
            t0_ns: 1_767_225_618_000_000_000,
            seed: 1,
            systems: vec![System::A, System::B],
        }
    }
}

/// Turntable angle and rate of system `k` (0 = A, 1 = B) on the joint schedule at time `t` (s).
pub fn joint_schedule(spec: &DemoSpec, k: usize, t: f64) -> (f64, f64, bool) {
    schedule(spec, k).at(t)
}

/// System k's (0 = A, 1 = B) joint schedule of the demo.
fn schedule(spec: &DemoSpec, k: usize) -> super::schedule::Schedule {
    let s = super::schedule::ScheduleSpec {
        preset: super::schedule::Preset::Joint,
        rate_dps: spec.table_rate_dps,
        acc_dps2: spec.table_acc_dps2,
        slot_s: spec.slot_s,
        slot_offset: k as u32,
        ..Default::default()
    };
    // The demo's slots always fit its moves (180° at 6°/s take 32 s of a 60 s slot).
    super::schedule::Schedule::new(&s).expect("demo joint schedule")
}

struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f64 {
        // xorshift64*, then Box–Muller-free approximation: sum of 4 uniforms, variance 1.
        let mut s = 0.0;
        for _ in 0..4 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            let u = (self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64;
            s += u - 0.5;
        }
        s * 3f64.sqrt()
    }
}

/// Ship attitude (roll, pitch, heading; rad) and body rate (RFU, rad/s) at `t`.
fn ship(spec: &DemoSpec, t: f64) -> ([f64; 3], [f64; 3]) {
    let w: Vec<f64> = spec.sway_period_s.iter().map(|p| 2.0 * PI / p).collect();
    let a: Vec<f64> = spec.sway_amp_deg.iter().map(|d| d.to_radians()).collect();
    let roll = a[0] * (w[0] * t).sin();
    let pitch = a[1] * (w[1] * t).sin();
    let yaw = a[2] * (w[2] * t).sin();
    let rates = [a[1] * w[1] * (w[1] * t).cos(), a[0] * w[0] * (w[0] * t).cos(), -a[2] * w[2] * (w[2] * t).cos()];
    ([roll, pitch, spec.heading_deg.to_radians() + yaw], rates)
}

/// IMU-frame increments of system k over (t - dt, t].
fn increment(spec: &DemoSpec, sched: &super::schedule::Schedule, t: f64, dt: f64) -> ([f64; 3], [f64; 3]) {
    let tm = t - 0.5 * dt;
    let ([roll, pitch, heading], wb) = ship(spec, tm);
    let (theta, theta_dot, _) = sched.at(tm);
    let lat = spec.lat_deg.to_radians();
    let g = earth::normal_gravity_somigliana(lat, 0.0);
    // nav (ENU) → body (RFU), small-angle roll/pitch, heading clockwise from north.
    let (s, c) = (heading.sin(), heading.cos());
    let wie = earth::WGS84_OMEGA_IE_RADPS;
    let w_n = [0.0, wie * lat.cos(), wie * lat.sin()];
    // ENU → level body frame, ψ clockwise from north: forward = (sinψ, cosψ, 0),
    // right = (cosψ, −sinψ, 0).
    let lvl = |v: [f64; 3]| [c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]];
    let e = lvl(w_n);
    let f_n = [0.0, 0.0, g];
    let fl = lvl(f_n);
    // Tilt by roll (about y) and pitch (about x), first order.
    let tilt = |v: [f64; 3]| [v[0] - roll * v[2], v[1] + pitch * v[2], v[2] + roll * v[0] - pitch * v[1]];
    let wb_total = {
        let ee = tilt(e);
        [wb[0] + ee[0], wb[1] + ee[1], wb[2] + ee[2]]
    };
    let fb = tilt(fl);
    // body → IMU: rotate by −θ about z.
    let (st, ct) = theta.sin_cos();
    let to_p = |v: [f64; 3]| [ct * v[0] + st * v[1], -st * v[0] + ct * v[1], v[2]];
    let wp = to_p(wb_total);
    let fp = to_p(fb);
    ([wp[0] * dt, wp[1] * dt, (wp[2] + theta_dot) * dt], [fp[0] * dt, fp[1] * dt, fp[2] * dt])
}

/// The log metadata the demo writes.
pub fn metadata(spec: &DemoSpec) -> LogMetadata {
    let mut m = LogMetadata {
        systems: Some(spec.systems.clone()),
        time_scale: Some(TimeScale::Gps),
        reference_rate_hz: Some(1.0),
        turntable_axis: Some("z".into()),
        origin_lat_deg: Some(spec.lat_deg),
        origin_lon_deg: Some(spec.lon_deg),
        origin_height_m: Some(0.0),
        ..Default::default()
    };
    for s in &spec.systems {
        m.of_mut(*s).imu_rate_hz = Some(spec.imu_rate_hz);
        m.of_mut(*s).turntable_rate_hz = Some(spec.turntable_rate_hz);
    }
    // Written whether or not the log carries that system (the bundled sample's bytes).
    m.of_mut(System::A).lever_arm_m = Some([0.0; 3]);
    m.of_mut(System::B).lever_arm_m = Some([2.0, -3.0, 0.5]);
    m.of_mut(System::B).mounting_rad = Some([0.0; 3]);
    let trial = [
        ("generator", "rinspipe demo generator (first-order increments; moored ship with sway)".to_string()),
        ("schedule", format!("joint, slot {} s, 8-order, {} deg/s", spec.slot_s, spec.table_rate_dps)),
    ];
    m.trial = trial.into_iter().map(|(k, v)| (k.to_string(), v)).collect();
    m
}

/// One log event in time order.
enum Ev {
    Imu(usize, i64),
    Table(usize, i64),
    Reference(i64),
}

/// Writes a demo log; returns the number of messages written.
pub fn write_demo<W: Write + Seek>(w: W, spec: &DemoSpec, opts: &LogWriterOptions) -> mcap::McapResult<(W, u64)> {
    let mut lw = LogWriter::new(w, opts)?;
    let scheds = [schedule(spec, 0), schedule(spec, 1)];
    lw.write_metadata(&metadata(spec))?;
    for s in &spec.systems {
        lw.declare(Stream::Imu(*s))?;
        lw.declare(Stream::Turntable(*s))?;
    }
    lw.declare(Stream::Reference)?;
    let imu_dt = (1e9 / spec.imu_rate_hz).round() as i64;
    let tt_dt = (1e9 / spec.turntable_rate_hz).round() as i64;
    let n_imu = (spec.duration_s * spec.imu_rate_hz) as i64;
    let n_tt = (spec.duration_s * spec.turntable_rate_hz) as i64;
    let n_ref = spec.duration_s as i64;
    let mut rng = Rng(spec.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1);
    let mut count = 0u64;
    // Merge the streams in log-time order with one cursor each.
    let mut cur: Vec<(i64, Ev)> = Vec::new();
    for (k, s) in spec.systems.iter().enumerate() {
        let phase = if *s == System::B { spec.phase_b_ns } else { 0 };
        cur.push((phase + imu_dt, Ev::Imu(k, 1)));
        cur.push((phase + tt_dt, Ev::Table(k, 1)));
    }
    cur.push((0, Ev::Reference(0)));
    while let Some(i) = (0..cur.len()).min_by_key(|&i| cur[i].0) {
        let (t_rel, ev) = cur.swap_remove(i);
        let t_s = t_rel as f64 * 1e-9;
        match ev {
            Ev::Imu(k, n) => {
                if n > n_imu {
                    continue;
                }
                let sys = spec.systems[k];
                let (mut dth, mut dv) =
                    increment(spec, &scheds[if sys == System::B { 1 } else { 0 }], t_s, imu_dt as f64 * 1e-9);
                for x in &mut dth {
                    *x += spec.gyro_noise_rad * rng.next();
                }
                for x in &mut dv {
                    *x += spec.accel_noise_mps * rng.next();
                }
                let stamp = spec.t0_ns + t_rel + if sys == System::B { spec.clock_offset_b_ns } else { 0 };
                let m = ImuIncrement { t_ns: stamp, seq: n as u64, dtheta_rad: dth, dv_mps: dv, status: 0 };
                lw.write(Stream::Imu(sys), (spec.t0_ns + t_rel) as u64 + 300_000, &m)?;
                count += 1;
                cur.push((t_rel + imu_dt, Ev::Imu(k, n + 1)));
            }
            Ev::Table(k, n) => {
                if n > n_tt {
                    continue;
                }
                let sys = spec.systems[k];
                let (a, r, moving) = scheds[if sys == System::B { 1 } else { 0 }].at(t_s);
                let stamp = spec.t0_ns + t_rel + if sys == System::B { spec.clock_offset_b_ns } else { 0 };
                let status = turntable_status::RATE_VALID
                    | if moving { turntable_status::MOVING } else { turntable_status::STOPPED };
                // 21-bit encoder quantisation.
                let q = 2.0 * PI / (1u64 << 21) as f64;
                let m = TurntableAngle {
                    t_ns: stamp,
                    seq: n as u64,
                    angle_rad: (a / q).round() * q,
                    rate_radps: r,
                    commanded_angle_rad: f64::NAN,
                    status,
                };
                lw.write(Stream::Turntable(sys), (spec.t0_ns + t_rel) as u64 + 300_000, &m)?;
                count += 1;
                cur.push((t_rel + tt_dt, Ev::Table(k, n + 1)));
            }
            Ev::Reference(n) => {
                if n > n_ref {
                    continue;
                }
                let ([roll, pitch, heading], _) = ship(spec, t_s);
                let m = NavState {
                    t_ns: spec.t0_ns + t_rel,
                    seq: n as u64,
                    lat_deg: spec.lat_deg,
                    lon_deg: spec.lon_deg,
                    height_m: 0.0,
                    v_enu_mps: [0.0; 3],
                    roll_deg: roll.to_degrees(),
                    pitch_deg: pitch.to_degrees(),
                    heading_deg: heading.to_degrees().rem_euclid(360.0),
                    horizontal_std_m: 2.0,
                    vertical_std_m: 4.0,
                    quality: 2,
                    status: nav_status::VELOCITY_VALID | nav_status::ATTITUDE_VALID | nav_status::STD_VALID,
                };
                lw.write(Stream::Reference, (spec.t0_ns + t_rel) as u64 + 50_000_000, &m)?;
                count += 1;
                cur.push((t_rel + 1_000_000_000, Ev::Reference(n + 1)));
            }
        }
    }
    Ok((lw.finish()?, count))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn joint_schedule_always_has_one_system_stopped() {
        let spec = DemoSpec::default();
        let mut t = 0.0;
        while t < 2000.0 {
            let (_, _, ma) = joint_schedule(&spec, 0, t);
            let (_, _, mb) = joint_schedule(&spec, 1, t);
            assert!(!(ma && mb), "both moving at {t}");
            t += 0.25;
        }
        // After its 8 moves (the last starts in slot 14) system A is back at 0 …
        let (a, _, moving) = joint_schedule(&spec, 0, 15.0 * 60.0 + 1.0);
        assert!(a.abs() < 1e-9 && !moving);
        // … and B, one slot later, stops at 90° after its 7th move.
        let (b, _, _) = joint_schedule(&spec, 1, 14.0 * 60.0 + 1.0);
        assert!((b.to_degrees() + 90.0).abs() < 1e-9, "{}", b.to_degrees());
    }
}
