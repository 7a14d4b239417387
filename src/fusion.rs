//! Joint stationary-only fusion of two RINS: per-system stationarity from the
//! encoder, B's increments put on A's sample grid by interpolating its cumulative sums, the
//! stationary system's increments rotated into the ship body frame with its encoder angle and
//! base mounting, handovers at grid epochs with the coning/sculling history carried across
//! (the history is in the body frame), one mechanization of the spliced stream.
//!
//! The spliced body-frame increments are moved to the ship reference point by the lever-arm
//! compensator ([`LeverArm`]), with the ship rate estimated from the stationary gyros.

use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// Default stationarity threshold: 0.01 °/s (domain.md §5.5).
pub const DEFAULT_STATIONARY_RATE_DPS: f64 = 0.01;
/// Default guard time after a stop before its data is used, s (domain.md §5.5: 5–10 s).
pub const DEFAULT_GUARD_S: f64 = 5.0;

/// How the stationary systems' increments are combined.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Rule {
    /// One system at a time: the active one while it is stationary (domain.md §1.3 F1).
    #[default]
    Alternate,
    /// The equal-weight mean of both body-frame increments while both are stationary, else as
    /// `alternate` (F2: white noise down by up to √2 in the overlaps).
    Average,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct JointConfig {
    pub rule: Rule,
    pub stationary_rate_dps: f64,
    pub guard_s: f64,
    /// System B's clock minus A's, ns, removed from B's time stamps. None: the estimate ingest
    /// made from the common ship motion (`ingest.json`), or 0 when it has none.
    pub clock_offset_b_ns: Option<i64>,
    /// Look-ahead of the offline stationarity test, s: an IMU is used at t only if its encoder
    /// shows no motion up to t + look-ahead, so the samples between the start of a move and the
    /// first encoder sample that shows it are never used (measured: without it each handover
    /// leaked ½θ̈·(20 ms)² ≈ 1–2″ of turntable rotation into the heading).
    pub lookahead_s: f64,
    pub lever_arm: LeverArmMode,
    /// Lever arms of A and B from the ship reference point, body frame (right, forward, up), m;
    /// overrides the log's.
    pub lever_arm_m: Option<[[f64; 3]; 2]>,
    pub lever_arm_window_s: f64,
    pub estimate: EstimateUse,
}

impl Default for JointConfig {
    fn default() -> Self {
        Self {
            rule: Rule::Alternate,
            stationary_rate_dps: DEFAULT_STATIONARY_RATE_DPS,
            guard_s: DEFAULT_GUARD_S,
            clock_offset_b_ns: None,
            lookahead_s: DEFAULT_LOOKAHEAD_S,
            lever_arm: LeverArmMode::Compensate,
            lever_arm_m: None,
            lever_arm_window_s: DEFAULT_LEVER_ARM_WINDOW_S,
            estimate: EstimateUse::None,
        }
    }
}

/// Default half-width of the centred moving average that estimates the ship rate for the
/// lever-arm terms, s: removes gyro noise and quantization above ~10 Hz, no phase lag, and an
/// amplitude loss below 0.1 % for ship motion (periods ≥ 4 s).
pub const DEFAULT_LEVER_ARM_WINDOW_S: f64 = 0.05;

/// Lever-arm compensation of the joint splice.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum LeverArmMode {
    /// The lever arms of the log metadata (`lever_arm_m.a`, `.b`), or `lever_arm_m` when set.
    #[default]
    Compensate,
    /// No compensation: each IMU's increments are used as if it sat at the reference point.
    Off,
}

/// Estimating B's mounting and clock offset relative to A from the log (one extra pass over
/// both systems, `replay::estimate_alignment`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum EstimateUse {
    /// No estimate: the log's mounting, the configured or ingest's clock offset.
    #[default]
    None,
    /// Estimate and report, navigate with the log's mounting and the configured offset.
    Report,
    /// Estimate, report and navigate with the estimates.
    Apply,
}

/// Default look-ahead: two encoder intervals at 50 Hz plus margin, s.
pub const DEFAULT_LOOKAHEAD_S: f64 = 0.05;

/// Stationarity of one turntable from successive encoder samples.
#[derive(Debug, Clone)]
pub struct Stationarity {
    thr: f64,
    guard_ns: i64,
    prev: Option<(i64, f64)>,
    /// Time of the last sample that showed motion.
    last_motion_ns: Option<i64>,
}

impl Stationarity {
    pub fn new(cfg: &JointConfig) -> Self {
        Self {
            thr: cfg.stationary_rate_dps.to_radians(),
            guard_ns: (cfg.guard_s * 1e9) as i64,
            prev: None,
            last_motion_ns: None,
        }
    }

    /// Feeds an encoder sample (time order).
    pub fn push(&mut self, t_ns: i64, angle: f64) {
        if let Some((pt, pa)) = self.prev {
            let dt = (t_ns - pt) as f64 * 1e-9;
            if dt > 0.0 && ((angle - pa) / dt).abs() > self.thr {
                self.last_motion_ns = Some(t_ns);
            }
        } else {
            // Unknown history: treat the start as motion so the guard applies.
            self.last_motion_ns = Some(t_ns);
        }
        self.prev = Some((t_ns, angle));
    }

    /// Stationary for the guard time at `t_ns`, and no motion in the samples already fed
    /// beyond `t_ns` (the look-ahead).
    pub fn stationary(&self, t_ns: i64) -> bool {
        self.last_motion_ns.is_some_and(|m| t_ns - m >= self.guard_ns)
    }

    /// Time since the last motion, ns (for the fallback rule).
    pub fn still_for(&self, t_ns: i64) -> i64 {
        self.last_motion_ns.map(|m| t_ns - m).unwrap_or(0)
    }
}

/// Interpolation of cumulative increments: the increment of a stream over any interval.
#[derive(Debug, Clone, Default)]
pub struct Cumulative {
    /// (t_ns, Σdθ, Σdv) at sample times, oldest first; a short window is kept.
    pts: std::collections::VecDeque<(i64, [f64; 3], [f64; 3])>,
    sum: ([f64; 3], [f64; 3]),
    /// The last interval end evaluated: the next interval starts there (one interpolation per
    /// grid epoch instead of two, and the same bits: the bracketing samples are still kept).
    last_end: Option<(i64, Sums)>,
}

/// Cumulative (Σdθ, Σdv) at one time.
type Sums = ([f64; 3], [f64; 3]);

impl Cumulative {
    /// Adds a sample covering (previous t, t].
    pub fn push(&mut self, t_ns: i64, dth: [f64; 3], dv: [f64; 3]) {
        if self.pts.is_empty() {
            // The interval of the first sample starts one sample before it: its start is unknown,
            // so the first sample only anchors the sums.
            self.pts.push_back((t_ns, self.sum.0, self.sum.1));
            return;
        }
        for i in 0..3 {
            self.sum.0[i] += dth[i];
            self.sum.1[i] += dv[i];
        }
        self.pts.push_back((t_ns, self.sum.0, self.sum.1));
        while self.pts.len() > 64 {
            self.pts.pop_front();
        }
    }

    /// Declares that the next sample's interval starts at `t_ns` (the initial time, when the
    /// stream's first sample follows it by at most one interval).
    pub fn anchor(&mut self, t_ns: i64) {
        if self.pts.is_empty() {
            self.pts.push_back((t_ns, self.sum.0, self.sum.1));
        }
    }

    pub fn last_t(&self) -> Option<i64> {
        self.pts.back().map(|p| p.0)
    }

    fn at(&self, t: i64) -> Option<([f64; 3], [f64; 3])> {
        let n = self.pts.len();
        if n < 2 || t < self.pts[0].0 || t > self.pts[n - 1].0 {
            return None;
        }
        let i = self.pts.iter().rposition(|p| p.0 <= t)?;
        let a = self.pts[i];
        if a.0 == t || i + 1 == n {
            return Some((a.1, a.2));
        }
        let b = self.pts[i + 1];
        let w = (t - a.0) as f64 / (b.0 - a.0) as f64;
        let mut th = [0.0; 3];
        let mut v = [0.0; 3];
        for k in 0..3 {
            th[k] = a.1[k] + w * (b.1[k] - a.1[k]);
            v[k] = a.2[k] + w * (b.2[k] - a.2[k]);
        }
        Some((th, v))
    }

    /// Increments over (t1, t2], or `None` when the samples do not cover it yet.
    pub fn between(&mut self, t1: i64, t2: i64) -> Option<([f64; 3], [f64; 3])> {
        let a = match self.last_end {
            Some((t, v)) if t == t1 => v,
            _ => self.at(t1)?,
        };
        let b = self.at(t2)?;
        self.last_end = Some((t2, b));
        Some(([b.0[0] - a.0[0], b.0[1] - a.0[1], b.0[2] - a.0[2]], [b.1[0] - a.1[0], b.1[1] - a.1[1], b.1[2] - a.1[2]]))
    }
}

/// A handover between the systems.
#[derive(Debug, Clone, Serialize)]
pub struct Handover {
    pub t_ns: i64,
    pub from: &'static str,
    pub to: &'static str,
    pub angle_from_rad: f64,
    pub angle_to_rad: f64,
    /// Neither system was stationary: the one stopped most recently was taken.
    pub fallback: bool,
}

/// The alternate rule: keep the active system while it is stationary, else hand over to the
/// other if it is; if neither is, the one still for longer (flagged).
pub fn choose(active: usize, still: [bool; 2], still_for: [i64; 2]) -> (usize, bool) {
    if still[active] {
        (active, false)
    } else if still[1 - active] {
        (1 - active, false)
    } else {
        (if still_for[0] >= still_for[1] { 0 } else { 1 }, true)
    }
}

/// Body-frame increments of a system at encoder angle `theta` on base `mount` (body ← base),
/// the rotation kept while the encoder angle does not change (it changes only at encoder
/// samples, and not at all while the turntable stands).
pub struct BodyFrame {
    mount: UnitQuaternion<f64>,
    theta: f64,
    m: nalgebra::Matrix3<f64>,
}

impl BodyFrame {
    pub fn new(mount: UnitQuaternion<f64>) -> Self {
        Self { mount, theta: f64::NAN, m: nalgebra::Matrix3::identity() }
    }

    pub fn mount(&self) -> &UnitQuaternion<f64> {
        &self.mount
    }

    /// body ← IMU increments at encoder angle `theta`.
    pub fn apply(&mut self, theta: f64, dth: [f64; 3], dv: [f64; 3]) -> ([f64; 3], [f64; 3]) {
        if theta.to_bits() != self.theta.to_bits() {
            let q = self.mount * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), theta);
            self.m = *q.to_rotation_matrix().matrix();
            self.theta = theta;
        }
        let (a, b) = (self.m * Vector3::from(dth), self.m * Vector3::from(dv));
        ([a.x, a.y, a.z], [b.x, b.y, b.z])
    }
}

/// One body-frame interval of the splice on its way to the mechanization.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyStep<T> {
    pub t_ns: i64,
    pub dt_s: f64,
    pub dth: [f64; 3],
    pub dv: [f64; 3],
    /// System whose increments these are (index into the lever arms).
    pub sys: usize,
    pub tag: T,
}

/// Moves body-frame increments of an IMU at lever arm r (body frame, from the reference
/// point) to the reference point.
///
/// The IMU moves relative to the reference point with δv_n = C_nb (ω × r), so its velocity
/// increment over (t_{k−1}, t_k], expressed at the interval's mid-attitude, exceeds the
/// reference point's by (u_k − u_{k−1}) + θ_k × (u_k + u_{k−1})/2, u = ω × r (second order in
/// the interval; the second term is the centripetal ω×(ω×r)·dt, the first the tangential
/// ω̇×r·dt). The tangential part telescopes, so noise in the ω estimate never accumulates into
/// velocity. ω at each epoch is a centred moving average of the body-frame angle increments
/// (offline: `half` intervals of look-ahead), so steps leave the compensator `half` intervals
/// late; `flush` releases the rest at the end.
pub struct LeverArm<T> {
    r: Vec<Vector3<f64>>,
    half: usize,
    buf: std::collections::VecDeque<BodyStep<T>>,
    /// Index in `buf` of the next step to release.
    next: usize,
    /// ω at the end of the previous released step, rad/s.
    omega_prev: Option<Vector3<f64>>,
    /// Running sums of dθ and dt over buf[0 .. added): the rate window is O(1) per step
    /// (items leave the sum when they leave the buffer, which is exactly when they leave the
    /// window).
    sum_th: Vector3<f64>,
    sum_dt: f64,
    added: usize,
}

impl<T: Copy> LeverArm<T> {
    /// `lever_arms_m[sys]` for each `BodyStep::sys`; `half`: intervals each side of an epoch in
    /// the rate estimate (≥ 1).
    pub fn new(lever_arms_m: &[[f64; 3]], half: usize) -> Self {
        Self {
            r: lever_arms_m.iter().map(|r| Vector3::from(*r)).collect(),
            half: half.max(1),
            buf: Default::default(),
            next: 0,
            omega_prev: None,
            sum_th: Vector3::zeros(),
            sum_dt: 0.0,
            added: 0,
        }
    }

    /// ω at the end of `buf[i]`: mean rate over intervals i−half+1 ..= i+half present (the
    /// buffer holds exactly the intervals from i−half+1 on).
    fn omega_at(&mut self, i: usize) -> Vector3<f64> {
        let hi = (i + self.half).min(self.buf.len() - 1);
        while self.added <= hi {
            let s = &self.buf[self.added];
            self.sum_th += Vector3::from(s.dth);
            self.sum_dt += s.dt_s;
            self.added += 1;
        }
        if self.sum_dt > 0.0 {
            self.sum_th / self.sum_dt
        } else {
            Vector3::zeros()
        }
    }

    fn release(&mut self) -> BodyStep<T> {
        let i = self.next;
        let w = self.omega_at(i);
        // Before the first step: the rate over the first `half` intervals.
        let w_prev = self.omega_prev.unwrap_or_else(|| {
            let hi = (self.half - 1).min(self.buf.len() - 1);
            let (th, dt) = self
                .buf
                .range(0..=hi)
                .fold((Vector3::zeros(), 0.0), |(a, b), s| (a + Vector3::from(s.dth), b + s.dt_s));
            if dt > 0.0 {
                th / dt
            } else {
                Vector3::zeros()
            }
        });
        let mut s = self.buf[i];
        let r = self.r[s.sys];
        let (u1, u0) = (w.cross(&r), w_prev.cross(&r));
        let corr = (u1 - u0) + Vector3::from(s.dth).cross(&(0.5 * (u1 + u0)));
        for k in 0..3 {
            s.dv[k] -= corr[k];
        }
        self.omega_prev = Some(w);
        self.next += 1;
        if self.next >= self.half {
            if let Some(old) = self.buf.pop_front() {
                self.sum_th -= Vector3::from(old.dth);
                self.sum_dt -= old.dt_s;
                self.added -= 1;
            }
            self.next -= 1;
        }
        s
    }

    /// Adds a step; returns the steps that now have their look-ahead.
    pub fn push(&mut self, s: BodyStep<T>, out: &mut Vec<BodyStep<T>>) {
        self.buf.push_back(s);
        while self.next + self.half < self.buf.len() {
            out.push(self.release());
        }
    }

    /// Releases the remaining steps (rate windows truncated at the end).
    pub fn flush(&mut self, out: &mut Vec<BodyStep<T>>) {
        while self.next < self.buf.len() {
            out.push(self.release());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lever_arm_turns_the_imu_velocity_into_the_reference_points() {
        // A ship yawing sinusoidally about z (body frame), IMU at r = (2, −3, 0.5) m. Integrate
        // the IMU's body-frame specific-force increments in a frame-free way (planar, exact)
        // and compare the compensated sum with the reference point's (zero) velocity change.
        let r = Vector3::new(2.0, -3.0, 0.5);
        let (amp, w0) = (2f64.to_radians(), 2.0 * std::f64::consts::PI / 12.0);
        let psi = |t: f64| amp * (w0 * t).sin();
        let rate = |t: f64| amp * w0 * (w0 * t).cos();
        let dt = 0.005;
        let n = 12_000usize; // 60 s
                             // Nav-frame velocity of the IMU: C(ψ)(ω × r) with ω = (0, 0, ψ̇); the reference point is
                             // still. Body-frame increments: dv_body = C(ψ_mid)ᵀ Δv_n (exact for this planar case).
        let c = |a: f64| nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), a);
        let v_imu = |t: f64| c(psi(t)) * Vector3::new(0.0, 0.0, rate(t)).cross(&r);
        let mut la = LeverArm::new(&[[0.0; 3], [r.x, r.y, r.z]], 10);
        let mut out = Vec::new();
        for k in 1..=n {
            let (t0, t1) = ((k - 1) as f64 * dt, k as f64 * dt);
            let dv_n = v_imu(t1) - v_imu(t0);
            let dv_b = c(psi(0.5 * (t0 + t1))).inverse() * dv_n;
            let dth = [0.0, 0.0, psi(t1) - psi(t0)];
            la.push(
                BodyStep { t_ns: (t1 * 1e9) as i64, dt_s: dt, dth, dv: [dv_b.x, dv_b.y, dv_b.z], sys: 1, tag: () },
                &mut out,
            );
        }
        la.flush(&mut out);
        assert_eq!(out.len(), n);
        let (mut raw, mut comp) = (Vector3::zeros(), Vector3::zeros());
        let (mut raw_max, mut comp_max) = (0.0f64, 0.0f64);
        for (k, s) in out.iter().enumerate() {
            let tm = (k as f64 + 0.5) * dt;
            comp += c(psi(tm)) * Vector3::from(s.dv);
            comp_max = comp_max.max(comp.norm());
            raw += v_imu((k + 1) as f64 * dt) - v_imu(k as f64 * dt);
            raw_max = raw_max.max(raw.norm());
        }
        // Uncompensated, the IMU's velocity swings by |ω|·|r| ≈ 3.9 cm/s; compensated, the
        // reference point stays still to the rate estimate's accuracy.
        assert!(raw_max > 0.035, "{raw_max}");
        assert!(comp_max < 5e-5, "compensated velocity error {comp_max} m/s");
    }

    #[test]
    fn stationarity_needs_the_guard_time() {
        let mut s = Stationarity::new(&JointConfig::default());
        let dt = 20_000_000i64;
        // Moving for 1 s at 6°/s, then stopped.
        for k in 0..50 {
            s.push(k * dt, (k as f64 * 0.12).to_radians());
        }
        assert!(!s.stationary(50 * dt));
        for k in 50..400 {
            s.push(k * dt, 6f64.to_radians());
        }
        // The step to 6° at sample 50 is the last motion.
        assert!(!s.stationary(50 * dt + 4_990_000_000));
        assert!(s.stationary(50 * dt + 5_000_000_000));
    }

    #[test]
    fn cumulative_interpolation_resamples_a_constant_rate_exactly() {
        let mut c = Cumulative::default();
        // B at 1.7 ms phase, 5 ms samples, constant rate 1e-3 per sample.
        for k in 0..40 {
            c.push(1_700_000 + k * 5_000_000, [1e-3, 0.0, 0.0], [0.0, 0.0, 0.049]);
        }
        let (th, dv) = c.between(10_000_000, 15_000_000).unwrap();
        assert!((th[0] - 1e-3).abs() < 1e-15 && (dv[2] - 0.049).abs() < 1e-15);
        assert!(c.between(0, 5_000_000).is_none(), "before the first sample: not covered");
    }

    #[test]
    fn the_alternate_rule() {
        assert_eq!(choose(0, [true, true], [1, 2]), (0, false));
        assert_eq!(choose(0, [false, true], [0, 2]), (1, false));
        assert_eq!(choose(1, [false, false], [5, 2]), (0, true));
    }
}
