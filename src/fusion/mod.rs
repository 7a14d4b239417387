//! Joint stationary-only fusion of two RINS. The splice itself — grid, gaps, B's clock,
//! stationarity, body frame, the choice of system, handover matching — is one pure component,
//! [`splice::Splicer`] (with [`stationarity::Turntable`]); `replay::joint` is its threading and
//! I/O shell. The spliced body-frame increments are moved to the ship reference point by the
//! lever-arm compensator ([`LeverArm`]), with the ship rate estimated from the spliced gyros,
//! and mechanized once (the coning/sculling history is in the body frame, so it carries across
//! handovers).

pub mod splice;
pub mod stationarity;

pub use splice::{ClockKnots, ClockModel, Handover, SpliceConfig, SpliceStep, Splicer};
pub use stationarity::StationarityConfig;

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Default "still again" threshold of the fitted encoder rate, °/s. domain.md §5.5 suggests
/// 0.01 °/s for the rate itself; a fitted rate over 1 s also carries creep (up to 0.005 °/s on
/// real tables), what hunting of ±5″ at 1 Hz leaves in a 1 s fit (≈ 0.003 °/s) and the noise of
/// a 10 Hz encoder with 10″ RMS (σ ≈ 0.003 °/s), so the margin needs twice that.
pub const DEFAULT_STATIONARY_RATE_DPS: f64 = 0.02;
/// Default "moving" threshold (hysteresis above the still one), °/s: a move at 3 °/s² passes it
/// within a quarter second of its start, inside a 1 s window centred before the start.
pub const DEFAULT_MOVING_RATE_DPS: f64 = 0.05;
/// Default window of the encoder angle/rate fit, s (≥ 0.5 s, issue 12).
pub const DEFAULT_STATIONARITY_WINDOW_S: f64 = 1.0;
/// Default handover matching window, s: long enough that the fitted line's own error is far
/// below an encoder's noise (200 Hz × 10 s), short enough that the gyros' random walk over it
/// stays below 0.1″.
pub const DEFAULT_MATCH_WINDOW_S: f64 = 10.0;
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
    /// A moving turntable is still again below this fitted rate, °/s.
    pub stationary_rate_dps: f64,
    /// A still turntable moves above this fitted rate, °/s.
    pub moving_rate_dps: f64,
    /// Window of the encoder's angle/rate least-squares fit, s.
    pub stationarity_window_s: f64,
    /// The thresholds are at least this many σ of the fitted rate (from the encoder noise).
    pub noise_factor: f64,
    /// Encoder noise per sample, arcsec, per system; None: as ingest measured it during stops
    /// (`ingest.json`), else learned by the replay from its still windows.
    pub encoder_noise_arcsec: Option<[f64; 2]>,
    /// Use the logged turntable status (moving bit) and commanded angle where present.
    pub use_turntable_status: bool,
    /// Encoder samples further apart than this are a gap (the table's state unknown), s.
    pub encoder_max_gap_s: f64,
    /// An IMU sample interval longer than this many nominal intervals contains a gap.
    pub gap_factor: f64,
    /// Handover matching window (`fusion::splice`), s; 0 switches the matching off.
    pub match_window_s: f64,
    pub guard_s: f64,
    /// System B's clock minus A's, ns, removed from B's time stamps. None: the estimate ingest
    /// made from the common ship motion (`ingest.json`), or 0 when it has none.
    pub clock_offset_b_ns: Option<i64>,
    /// B's clock drift against A's, ppm (with `clock_offset_b_ns`, which then holds at the
    /// dataset's first sample). None: ingest's estimate, or 0.
    pub clock_drift_b_ppm: Option<f64>,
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
    /// Accuracy of B's recorded mounting (1σ per axis, arcsec): the prior of the mounting
    /// estimate, which keeps axes the log cannot observe at the recorded value.
    pub mounting_prior_arcsec: f64,
    /// Where neither system has data: stop with the time, or start a new segment.
    pub both_missing: BothMissing,
    /// Each gyro's lag behind its encoder as ingest estimated it from the moves
    /// (`qc::latency`): `apply` moves each system's encoder samples later by it where the
    /// estimate is significant (beyond 3σ), `off` takes the stamps as they are.
    pub latency: LatencyUse,
}

/// Whether the joint replay applies ingest's IMU–encoder latency.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum LatencyUse {
    #[default]
    Apply,
    Off,
}

/// What the joint replay does where neither system has data.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum BothMissing {
    /// Stop with an error naming the interval and where data resumes.
    #[default]
    Stop,
    /// Navigate on in a new segment, initialised from the first reference (or truth) fix after
    /// the data resumes (`replay.initial.source` names the table); nothing is carried across
    /// the gap, and the segment's first row is flagged (`NAV_FLAG_NEW_SEGMENT`).
    NewSegment,
}

impl Default for JointConfig {
    fn default() -> Self {
        Self {
            rule: Rule::Alternate,
            stationary_rate_dps: DEFAULT_STATIONARY_RATE_DPS,
            moving_rate_dps: DEFAULT_MOVING_RATE_DPS,
            stationarity_window_s: DEFAULT_STATIONARITY_WINDOW_S,
            noise_factor: 5.0,
            encoder_noise_arcsec: None,
            use_turntable_status: true,
            encoder_max_gap_s: 0.5,
            gap_factor: 1.5,
            match_window_s: DEFAULT_MATCH_WINDOW_S,
            guard_s: DEFAULT_GUARD_S,
            clock_offset_b_ns: None,
            clock_drift_b_ppm: None,
            lookahead_s: DEFAULT_LOOKAHEAD_S,
            lever_arm: LeverArmMode::Compensate,
            lever_arm_m: None,
            lever_arm_window_s: DEFAULT_LEVER_ARM_WINDOW_S,
            estimate: EstimateUse::None,
            mounting_prior_arcsec: 30.0,
            both_missing: BothMissing::Stop,
            latency: LatencyUse::Apply,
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

impl JointConfig {
    /// Checks the values a splice cannot work with, naming the key.
    pub fn validate(&self) -> Result<(), String> {
        let pos = |k: &str, x: f64| {
            if x > 0.0 && x.is_finite() {
                Ok(())
            } else {
                Err(format!("joint.{k} = {x}: must be > 0"))
            }
        };
        let nonneg = |k: &str, x: f64| {
            if x >= 0.0 && x.is_finite() {
                Ok(())
            } else {
                Err(format!("joint.{k} = {x}: must be ≥ 0"))
            }
        };
        pos("stationary_rate_dps", self.stationary_rate_dps)?;
        pos("moving_rate_dps", self.moving_rate_dps)?;
        if self.moving_rate_dps < self.stationary_rate_dps {
            return Err("joint.moving_rate_dps must be ≥ joint.stationary_rate_dps (hysteresis)".into());
        }
        pos("stationarity_window_s", self.stationarity_window_s)?;
        pos("encoder_max_gap_s", self.encoder_max_gap_s)?;
        nonneg("noise_factor", self.noise_factor)?;
        nonneg("guard_s", self.guard_s)?;
        nonneg("lookahead_s", self.lookahead_s)?;
        nonneg("match_window_s", self.match_window_s)?;
        nonneg("lever_arm_window_s", self.lever_arm_window_s)?;
        pos("mounting_prior_arcsec", self.mounting_prior_arcsec)?;
        if !(self.gap_factor >= 1.0 && self.gap_factor.is_finite()) {
            return Err(format!("joint.gap_factor = {}: must be ≥ 1", self.gap_factor));
        }
        if let Some(n) = self.encoder_noise_arcsec {
            for x in n {
                nonneg("encoder_noise_arcsec", x)?;
            }
        }
        if self.clock_drift_b_ppm.is_some_and(|d| !d.is_finite() || d.abs() > 1e3) {
            return Err("joint.clock_drift_b_ppm must be finite and within ±1000 ppm".into());
        }
        Ok(())
    }

    /// The stationarity test of one turntable; `noise_rad`: the encoder noise to scale by.
    pub fn stationarity(&self, noise_rad: Option<f64>) -> StationarityConfig {
        let ns = |s: f64| (s * 1e9).round() as i64;
        StationarityConfig {
            window_ns: ns(self.stationarity_window_s),
            still_radps: self.stationary_rate_dps.to_radians(),
            moving_radps: self.moving_rate_dps.to_radians(),
            noise_factor: self.noise_factor,
            noise_rad,
            guard_ns: ns(self.guard_s),
            lookahead_ns: ns(self.lookahead_s),
            max_gap_ns: ns(self.encoder_max_gap_s),
            commanded_tol_rad: 0.01f64.to_radians(),
            use_status: self.use_turntable_status,
        }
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
}
