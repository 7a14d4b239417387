//! Exact increments from truth: each IMU's attitude (ship attitude × mounting × turntable
//! angle) and velocity (ship velocity + lever-arm motion) at its sample epochs, turned into
//! the increments that our mechanization integrates back into exactly that truth (inverse
//! mechanization, in the manner of PSINS `avp2imu`). Position follows from the velocities.

use nalgebra::{UnitQuaternion, Vector3};

use super::motion::MotionSpec;
use super::schedule::Schedule;
use crate::nav::attitude::SinCosNear;
use crate::nav::earth::{EarthAt, EarthModel};
use crate::nav::mech::{MechConfig, MechError, Mechanizer, Pva, Vertical};

/// Where and when the truth starts: the ship reference point at true time 0 ↔ `t0_ns`.
#[derive(Debug, Clone, Copy)]
pub struct TruthStart {
    pub earth: EarthModel,
    /// Latitude, longitude (rad), height (m).
    pub lat: f64,
    pub lon: f64,
    pub h: f64,
    pub t0_ns: i64,
}

/// Generator of one IMU's exact increments.
pub struct ImuTruth {
    motion: MotionSpec,
    lever_b: Vector3<f64>,
    /// body ← turntable base (small mounting rotation).
    mount: UnitQuaternion<f64>,
    schedule: Option<Schedule>,
    /// The ship's attitude and velocity when the motion is steady (evaluated once).
    steady: Option<(UnitQuaternion<f64>, Vector3<f64>)>,
    /// The last turntable angle and `body_from_imu` there: the table stands still most of
    /// the time, and its rotation is then not computed again.
    table: std::cell::Cell<(f64, UnitQuaternion<f64>)>,
    /// True time of the generator's state, s.
    mech: Mechanizer,
}

impl ImuTruth {
    /// An IMU at `lever_b` (body frame, m) on a base mounted at `mount` (body ← base), turned
    /// by `schedule` about its z axis.
    pub fn new(
        start: &TruthStart,
        motion: MotionSpec,
        lever_b: Vector3<f64>,
        mount: UnitQuaternion<f64>,
        schedule: Option<Schedule>,
    ) -> Self {
        let TruthStart { earth, lat, lon, h, t0_ns } = *start;
        let v0 = motion.velocity_of(0.0, &lever_b);
        let steady = motion.is_steady().then(|| motion.at(0.0));
        let mut me = Self {
            motion,
            lever_b,
            mount,
            schedule,
            steady,
            table: std::cell::Cell::new((0.0, mount)),
            mech: Mechanizer::new(
                MechConfig { earth, vertical: Vertical::Free, max_dt_ns: i64::MAX, ..Default::default() },
                Pva { t_ns: t0_ns, lat, lon, h, v_n: Vector3::zeros(), q_nb: UnitQuaternion::identity() },
            ),
        };
        // The IMU's own position: the reference point plus the rotated lever arm.
        let (q, _) = me.motion.at(0.0);
        let d = q * lever_b;
        let e = earth.at(lat, h, &[0.0; 3]);
        let q0 = me.attitude(0.0);
        let p = &mut me.mech.pva;
        p.lat += d.y * e.inv_rm_h;
        p.lon += d.x * e.inv_rn_h * e.inv_cos_lat;
        p.h += d.z;
        p.v_n = v0;
        p.q_nb = q0;
        me
    }

    /// `nav_from_imu` at true time `t` s.
    pub fn attitude(&self, t: f64) -> UnitQuaternion<f64> {
        self.attitude_with(t, &self.motion.at(t).0)
    }

    /// `nav_from_imu` at `t` s given the ship's attitude `q` (`nav_from_body`) there.
    fn attitude_with(&self, t: f64, q: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
        let theta = self.schedule.as_ref().map(|s| s.at(t).0).unwrap_or(0.0);
        let (last, body_from_imu) = self.table.get();
        if theta == last {
            return q * body_from_imu;
        }
        let body_from_imu = self.mount * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), theta);
        self.table.set((theta, body_from_imu));
        q * body_from_imu
    }

    /// The state (truth) the generator is at.
    pub fn pva(&self) -> &Pva {
        &self.mech.pva
    }

    /// Exact increments over (previous epoch, `t_ns`] (`t_ns` on the true time line of `t0_ns`).
    pub fn next(&mut self, t_ns: i64, t0_ns: i64) -> Result<([f64; 3], [f64; 3]), MechError> {
        let t = (t_ns - t0_ns) as f64 * 1e-9;
        let (q, v) = match self.steady {
            // No body rate: the lever arm adds no velocity.
            Some((q_ship, v_ship)) => (self.attitude_with(t, &q_ship), v_ship),
            None => {
                let (q_ship, v) = self.motion.at_lever(t, &self.lever_b);
                (self.attitude_with(t, &q_ship), v)
            }
        };
        self.mech.inverse_step(t_ns, &q, &v)
    }
}

/// The truth of the ship reference point: attitude and velocity analytic, position integrated
/// from the velocity exactly as the mechanization integrates it (trapezoidal velocity, radii at
/// the midpoint extrapolated with the last acceleration), so it is the position an IMU at the
/// reference point navigates to with exact increments — without the inverse mechanization of
/// an IMU's attitude and increments, which the reference fixes do not need.
pub struct PointTruth {
    motion: MotionSpec,
    steady: bool,
    earth: EarthModel,
    pva: Pva,
    acc_n: Vector3<f64>,
    inv_rm_h: f64,
    /// True time of the state, s.
    t_s: f64,
    /// The last midpoint (lat, h, v) and its Earth quantities.
    earth_at: Option<([f64; 5], EarthAt)>,
    /// sin/cos of the midpoint latitude, as the mechanizer takes them.
    sc_lat: SinCosNear,
}

impl PointTruth {
    pub fn new(start: &TruthStart, motion: MotionSpec) -> Self {
        let TruthStart { earth, lat, lon, h, t0_ns } = *start;
        let (q_nb, v_n) = motion.at(0.0);
        let inv_rm_h = earth.at(lat, h, &[0.0; 3]).inv_rm_h;
        let steady = motion.is_steady();
        Self {
            motion,
            steady,
            earth,
            pva: Pva { t_ns: t0_ns, lat, lon, h, v_n, q_nb },
            acc_n: Vector3::zeros(),
            inv_rm_h,
            t_s: 0.0,
            earth_at: None,
            sc_lat: SinCosNear::default(),
        }
    }

    /// The state; its attitude is evaluated here (only the fixes need it, not every step).
    pub fn pva(&self) -> Pva {
        let q_nb = if self.steady { self.pva.q_nb } else { self.motion.at(self.t_s).0 };
        Pva { q_nb, ..self.pva }
    }

    /// The state at `t_ns` (after the previous one, on the true time line of `t0_ns`).
    pub fn next(&mut self, t_ns: i64, t0_ns: i64) -> Result<(), MechError> {
        let p = &mut self.pva;
        if t_ns <= p.t_ns {
            return Err(MechError::Backwards { t_ns, prev_ns: p.t_ns });
        }
        let dt = (t_ns - p.t_ns) as f64 * 1e-9;
        let t = (t_ns - t0_ns) as f64 * 1e-9;
        let v = if self.steady { p.v_n } else { self.motion.velocity(t) };
        let v_mid = p.v_n + self.acc_n * (0.5 * dt);
        let lat_mid = p.lat + 0.5 * dt * v_mid.y * self.inv_rm_h;
        let h_mid = p.h + 0.5 * dt * v_mid.z;
        // On a steady base the midpoint repeats exactly step after step: its Earth quantities
        // are kept rather than evaluated again (the same values either way).
        let key = [lat_mid, h_mid, v_mid.x, v_mid.y, v_mid.z];
        let e = match self.earth_at {
            Some((k, e)) if k == key => e,
            _ => {
                let e = self.earth.at_sin_cos(self.sc_lat.get(lat_mid), h_mid, &[v_mid.x, v_mid.y, v_mid.z]);
                self.earth_at = Some((key, e));
                e
            }
        };
        p.lat += 0.5 * dt * (p.v_n.y + v.y) * e.inv_rm_h;
        p.lon += 0.5 * dt * (p.v_n.x + v.x) * e.inv_rn_h * e.inv_cos_lat;
        p.h += 0.5 * dt * (p.v_n.z + v.z);
        self.acc_n = (v - p.v_n) / dt;
        self.inv_rm_h = e.inv_rm_h;
        p.v_n = v;
        p.t_ns = t_ns;
        self.t_s = t;
        Ok(())
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::sim::motion::{Sway, Wave};
    use crate::sim::schedule::{Preset, ScheduleSpec};

    /// 10 kn at 45° with roll, pitch, yaw and heave (shared by the simulator's tests).
    pub(crate) fn sailing() -> MotionSpec {
        let w = |a: f64, p: f64| Wave::sine(a, p, 0.0);
        MotionSpec {
            speed_kn: 10.0,
            heading_deg: 45.0,
            sway: Sway { roll: w(5.0, 10.0), pitch: w(3.0, 8.0), yaw: w(2.0, 12.0), heave: w(0.5, 8.0) },
            ..Default::default()
        }
    }

    /// Perfect sensors, sailing with sway, joint schedule: a replay reproduces the truth.
    fn perfect_replay(seconds: f64, lever: Vector3<f64>, slot_offset: u32, mut motion: MotionSpec) -> (f64, f64) {
        let earth = EarthModel::default();
        let (lat, lon) = (30f64.to_radians(), 114f64.to_radians());
        let sched = Schedule::new(&ScheduleSpec { preset: Preset::Joint, slot_offset, ..Default::default() }).unwrap();
        let t0 = 1_000_000_000i64;
        // A turn to 135° at 10 kn → 12 kn after two minutes.
        motion.legs.push(crate::sim::motion::Leg { start_s: 120.0, speed_kn: 12.0, heading_deg: 135.0 });
        motion.turn_rate_dps = 1.0;
        let start = TruthStart { earth, lat, lon, h: 0.0, t0_ns: t0 };
        let mut g = ImuTruth::new(&start, motion, lever, UnitQuaternion::identity(), Some(sched));
        let init = *g.pva();
        // The replay: the same mechanization from the true initial state, vertical channel damped
        // to the true height (an external height reference; a free channel amplifies rounding
        // by e^(t/570 s) and would overflow in 72 h).
        let cfg = MechConfig {
            earth,
            vertical: Vertical::Damp { height_m: 0.0, omega_n: 0.1, xi: 0.707 },
            max_dt_ns: 10_000_000,
            ..Default::default()
        };
        let mut m = Mechanizer::new(cfg, init);
        let dt = 5_000_000i64;
        let n = (seconds * 200.0) as i64;
        let (mut max_h, mut max_a) = (0.0f64, 0.0f64);
        for k in 1..=n {
            let t = t0 + k * dt;
            let h_prev = g.pva().h;
            let (dth, dv) = g.next(t, t0).unwrap();
            m.set_reference_height(0.5 * (h_prev + g.pva().h));
            m.step(t, dth, dv).unwrap();
            if k % 200 == 0 {
                let truth = g.pva();
                let e = earth.at(truth.lat, 0.0, &[0.0; 3]);
                let hor = ((m.pva.lat - truth.lat) * e.rm_h).hypot((m.pva.lon - truth.lon) * e.rn_h * e.cos_lat);
                // Against the analytic attitude, not only the generator's state.
                let att = m.pva.q_nb.angle_to(&g.attitude((t - t0) as f64 * 1e-9)).to_degrees() * 3600.0;
                max_h = max_h.max(hor);
                max_a = max_a.max(att);
            }
        }
        (max_h, max_a)
    }

    #[test]
    fn perfect_sensors_sailing_with_sway_replay_to_the_truth() {
        // An irregular sea: every axis the sum of 8 sinusoids (motion::Wave).
        let mut irregular = sailing();
        for w in
            [&mut irregular.sway.roll, &mut irregular.sway.pitch, &mut irregular.sway.yaw, &mut irregular.sway.heave]
        {
            (w.components, w.spread) = (8, 0.25);
        }
        let irregular = irregular.realized(7);
        for (lever, off, motion) in [
            (Vector3::zeros(), 0, sailing()),
            (Vector3::new(2.0, -3.0, 0.5), 1, sailing()),
            (Vector3::new(2.0, -3.0, 0.5), 1, irregular),
        ] {
            let (h, a) = perfect_replay(300.0, lever, off, motion);
            eprintln!("5 min sailing, lever {lever:?}: max horizontal {h:.2e} m, max attitude {a:.2e}″");
            assert!(h < 0.01 && a < 0.01, "{h} m {a}″");
        }
    }

    #[test]
    #[ignore = "72 h at 200 Hz (52 M samples): run with --ignored in release"]
    fn perfect_sensors_sailing_72_hours() {
        let (h, a) = perfect_replay(72.0 * 3600.0, Vector3::new(2.0, -3.0, 0.5), 1, sailing());
        eprintln!("72 h sailing: max horizontal {h:.3e} m, max attitude {a:.3e}″");
        assert!(h < 5.0 && a < 1.0, "{h} m {a}″");
    }

    #[test]
    fn the_reference_points_truth_is_an_imus_at_that_point() {
        // The position-only truth of the reference point against the inverse mechanization of
        // an IMU there (no lever arm, no turntable): the same trajectory to rounding.
        let earth = EarthModel::default();
        let start = TruthStart { earth, lat: 30f64.to_radians(), lon: 114f64.to_radians(), h: 0.0, t0_ns: 0 };
        let mut motion = sailing();
        motion.legs.push(crate::sim::motion::Leg { start_s: 60.0, speed_kn: 14.0, heading_deg: 100.0 });
        let mut imu = ImuTruth::new(&start, motion.clone(), Vector3::zeros(), UnitQuaternion::identity(), None);
        let mut point = PointTruth::new(&start, motion);
        let (mut max_pos, mut max_att) = (0.0f64, 0.0f64);
        for k in 1..=(600 * 200) {
            let t = k * 5_000_000;
            imu.next(t, 0).unwrap();
            point.next(t, 0).unwrap();
            let (a, b) = (imu.pva(), &point.pva());
            let e = earth.at(a.lat, 0.0, &[0.0; 3]);
            let d = ((a.lat - b.lat) * e.rm_h).hypot((a.lon - b.lon) * e.rn_h * e.cos_lat).max((a.h - b.h).abs());
            max_pos = max_pos.max(d);
            max_att = max_att.max(a.q_nb.angle_to(&b.q_nb));
            assert!((a.v_n - b.v_n).norm() < 1e-9, "{k}");
        }
        assert!(max_pos < 1e-6, "{max_pos} m");
        assert!(max_att < 1e-9, "{max_att} rad");
        assert!(point.next(600 * 200 * 5_000_000, 0).is_err(), "time must advance");
    }

    #[test]
    fn the_truth_ship_moves_at_its_speed_and_course() {
        let earth = EarthModel::default();
        let (lat, lon) = (30f64.to_radians(), 114f64.to_radians());
        let t0 = 0i64;
        let start = TruthStart { earth, lat, lon, h: 0.0, t0_ns: t0 };
        let mut g = ImuTruth::new(&start, sailing(), Vector3::zeros(), UnitQuaternion::identity(), None);
        for k in 1..=(3600 * 100) {
            g.next(k * 10_000_000, t0).unwrap();
        }
        let p = g.pva();
        let e = earth.at(lat, 0.0, &[0.0; 3]);
        let (dn, de) = ((p.lat - lat) * e.rm_h, (p.lon - lon) * e.rn_h * e.cos_lat);
        let dist = dn.hypot(de) / 1852.0;
        let course = de.atan2(dn).to_degrees();
        assert!((dist - 10.0).abs() < 0.01, "10 kn for an hour: {dist} n mile");
        assert!((course - 45.0).abs() < 0.05, "course {course}");
        assert!(p.h.abs() < 0.6, "heave only: {}", p.h);
    }
}
