//! Turntable schedules: a table of moves (signed angle, trapezoidal rate profile) with dwells,
//! repeated; presets for the classic single-axis schemes and the joint slot alternation
//! (domain.md §1.3, §2.3).

use serde::{Deserialize, Serialize};

/// The classic rotation schemes (sequences of moves, degrees).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Preset {
    /// The turntable never moves.
    #[default]
    None,
    /// Constant rate in one direction (reversing every `reverse_every_s` when set).
    Continuous,
    /// 0° / 180°: +180, −180.
    TwoPosition,
    /// 0°, 180°, 90°, 270° with reversal: +180, −90, +180, −270 (mean angle 135°).
    FourPosition,
    /// Four positions in eight orders: +180 +90 −180 −90 −180 −90 +180 +90 (net 0, mean 0).
    EightOrder,
    /// The eight-order sequence with each move at the start of alternate slots of `slot_s`
    /// (system A even slots, B odd: `slot_offset`), so at every instant one system is stopped.
    Joint,
    /// The move table `moves` (signed angle, dwell after it), repeated.
    Custom,
}

/// One row of a custom move table.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct MoveSpec {
    pub angle_deg: f64,
    pub dwell_s: f64,
}

impl Preset {
    pub fn moves_deg(self) -> &'static [f64] {
        match self {
            Preset::None | Preset::Continuous | Preset::Custom => &[],
            Preset::TwoPosition => &[180.0, -180.0],
            Preset::FourPosition => &[180.0, -90.0, 180.0, -270.0],
            Preset::EightOrder | Preset::Joint => &[180.0, 90.0, -180.0, -90.0, -180.0, -90.0, 180.0, 90.0],
        }
    }
}

/// Schedule parameters (a `[systems.X.turntable]` section of a scenario).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScheduleSpec {
    pub preset: Preset,
    /// Move rate, °/s (PSINS 1-axis demo: 180° in 30 s; domain.md §1.3: 6°/s).
    pub rate_dps: f64,
    /// Angular acceleration of the trapezoid, °/s².
    pub acc_dps2: f64,
    /// Stop after each move, s (rotation–stop presets other than `joint`).
    pub dwell_s: f64,
    /// Slot length, s (`joint`).
    pub slot_s: f64,
    /// First slot in which this system moves (`joint`: 0 for A, 1 for B).
    pub slot_offset: u32,
    /// The sequence of moves `joint` spreads over its slots: `eight-order` (the paper's),
    /// `four-position` or `two-position`.
    #[serde(skip_serializing_if = "is_eight_order")]
    pub sequence: Preset,
    /// Reversal period of `continuous`, s (0: never).
    pub reverse_every_s: f64,
    /// Encoder angle of the IMU at t = 0, °.
    pub start_deg: f64,
    /// The move table of `custom`.
    pub moves: Vec<MoveSpec>,
    /// Servo hunting: the table's true angle oscillates by this amplitude, arcsec (0: none) …
    #[serde(skip_serializing_if = "crate::sim::scenario::is_zero")]
    pub hunting_arcsec: f64,
    /// … at this frequency, Hz …
    #[serde(skip_serializing_if = "is_default_hunting_hz")]
    pub hunting_hz: f64,
    /// … as a narrow-band limit cycle: the sum of [`HUNTING_COMPONENTS`] sinusoids with
    /// frequencies spread by this fraction (1σ) about `hunting_hz` and phases drawn per seed and
    /// system, scaled to the RMS of a sinusoid of `hunting_arcsec`. A servo's limit cycle
    /// follows friction and load, so its phase wanders (coherence time ~1/(spread·f): 1 s at
    /// 10 Hz and 0.1) and two tables' hunting is never in step; a single sinusoid of true time
    /// would make both tables hunt in phase for days, and at a slot length of whole periods
    /// hunt alike at every handover.
    #[serde(skip_serializing_if = "is_default_hunting_spread")]
    pub hunting_spread: f64,
    /// Servo creep while stopped: the table drifts off its stop at this rate, °/s; the next move
    /// starts from where it crept to and ends on its commanded stop.
    #[serde(skip_serializing_if = "crate::sim::scenario::is_zero")]
    pub creep_dps: f64,
}

impl Default for ScheduleSpec {
    fn default() -> Self {
        Self {
            preset: Preset::None,
            rate_dps: 6.0,
            acc_dps2: 3.0,
            dwell_s: 90.0,
            slot_s: 60.0,
            slot_offset: 0,
            sequence: Preset::EightOrder,
            reverse_every_s: 0.0,
            start_deg: 0.0,
            moves: Vec::new(),
            hunting_arcsec: 0.0,
            hunting_hz: 3.0,
            hunting_spread: DEFAULT_HUNTING_SPREAD,
            creep_dps: 0.0,
        }
    }
}

fn is_eight_order(p: &Preset) -> bool {
    *p == Preset::EightOrder
}

/// Sinusoids of the hunting process.
pub const HUNTING_COMPONENTS: usize = 6;
/// Default fractional frequency spread of the hunting (1σ).
pub const DEFAULT_HUNTING_SPREAD: f64 = 0.1;

fn is_default_hunting_spread(x: &f64) -> bool {
    *x == DEFAULT_HUNTING_SPREAD
}

fn is_default_hunting_hz(x: &f64) -> bool {
    *x == 3.0
}

/// Position and rate of a trapezoidal move of `angle` (rad) at `rate` (rad/s), `acc` (rad/s²),
/// `t` s after its start: (angle so far, rate, duration).
pub fn trapezoid(angle: f64, rate: f64, acc: f64, t: f64) -> (f64, f64, f64) {
    let a = angle.abs();
    let s = angle.signum();
    let t_acc = rate / acc;
    let (t_acc, v_max, t_total) = if acc * t_acc * t_acc >= a {
        let ta = (a / acc).sqrt();
        (ta, acc * ta, 2.0 * ta)
    } else {
        (t_acc, rate, 2.0 * t_acc + (a - acc * t_acc * t_acc) / rate)
    };
    let t = t.clamp(0.0, t_total);
    let (p, v) = if t < t_acc {
        (0.5 * acc * t * t, acc * t)
    } else if t < t_total - t_acc {
        (0.5 * acc * t_acc * t_acc + v_max * (t - t_acc), v_max)
    } else {
        let r = t_total - t;
        (a - 0.5 * acc * r * r, acc * r)
    };
    (s * p, s * v, t_total)
}

/// A schedule ready to evaluate: move start times within one cycle.
#[derive(Debug, Clone)]
pub struct Schedule {
    spec: ScheduleSpec,
    moves: Vec<Move>,
    cycle_s: f64,
    /// The hunting's sinusoids: (amplitude rad, angular frequency rad/s, phase rad).
    hunting: Vec<(f64, f64, f64)>,
}

/// One move of a cycle with what evaluating it needs precomputed (the simulator evaluates the
/// schedule at every IMU sample).
#[derive(Debug, Clone, Copy)]
struct Move {
    start_s: f64,
    angle: f64,
    duration_s: f64,
    /// Table angle after the move (the cycle's start angle plus this and the earlier moves).
    after: f64,
}

impl Schedule {
    /// The schedule with its hunting drawn from seed 0 (see [`Self::seeded`]).
    pub fn new(spec: &ScheduleSpec) -> Result<Self, String> {
        Self::seeded(spec, 0)
    }

    /// The schedule of a system whose servo's hunting is drawn from `seed` (one per system and
    /// scenario seed: two tables never hunt in step).
    pub fn seeded(spec: &ScheduleSpec, seed: u64) -> Result<Self, String> {
        if !(spec.hunting_spread.is_finite() && (0.0..=0.5).contains(&spec.hunting_spread)) {
            return Err(format!("turntable hunting_spread must be in [0, 0.5], not {}", spec.hunting_spread));
        }
        if spec.hunting_arcsec != 0.0 && !(spec.hunting_hz.is_finite() && spec.hunting_hz > 0.0) {
            return Err(format!("turntable hunting_hz must be positive, not {}", spec.hunting_hz));
        }
        let (rate, acc) = (spec.rate_dps.to_radians(), spec.acc_dps2.to_radians());
        if spec.preset != Preset::None && (rate.is_nan() || acc.is_nan() || rate <= 0.0 || acc <= 0.0) {
            return Err(format!(
                "turntable rate_dps and acc_dps2 must be positive (got {} and {})",
                spec.rate_dps, spec.acc_dps2
            ));
        }
        let mut moves = Vec::new();
        let mut t = 0.0;
        let cycle_s = match spec.preset {
            Preset::None | Preset::Continuous => 0.0,
            Preset::Joint => {
                if spec.slot_s <= 0.0 {
                    return Err("joint schedule needs slot_s > 0".into());
                }
                let seq = match spec.sequence {
                    Preset::EightOrder | Preset::FourPosition | Preset::TwoPosition => spec.sequence.moves_deg(),
                    other => {
                        return Err(format!(
                            "joint schedule: sequence {other:?} (eight-order, four-position or two-position)"
                        ))
                    }
                };
                for (i, a) in seq.iter().enumerate() {
                    let start = (spec.slot_offset as f64 + 2.0 * i as f64) * spec.slot_s;
                    let (_, _, d) = trapezoid(a.to_radians(), rate, acc, 0.0);
                    if d > spec.slot_s {
                        return Err(format!("a {a}° move takes {d:.1} s, longer than the {} s slot", spec.slot_s));
                    }
                    moves.push((start, a.to_radians()));
                }
                2.0 * seq.len() as f64 * spec.slot_s
            }
            Preset::Custom => {
                if spec.moves.is_empty() {
                    return Err("custom schedule needs a `moves` table".into());
                }
                for m in &spec.moves {
                    moves.push((t, m.angle_deg.to_radians()));
                    t += trapezoid(m.angle_deg.to_radians(), rate, acc, 0.0).2 + m.dwell_s.max(0.0);
                }
                t
            }
            _ => {
                for a in spec.preset.moves_deg() {
                    moves.push((t, a.to_radians()));
                    t += trapezoid(a.to_radians(), rate, acc, 0.0).2 + spec.dwell_s;
                }
                t
            }
        };
        let mut angle = spec.start_deg.to_radians();
        let moves = moves
            .into_iter()
            .map(|(start_s, a): (f64, f64)| {
                angle += a;
                Move { start_s, angle: a, duration_s: trapezoid(a, rate, acc, 0.0).2, after: angle }
            })
            .collect();
        let hunting = if spec.hunting_arcsec != 0.0 {
            let mut rng = super::errors::Rng::new(seed ^ 0x4b17_0000_0000_0001);
            // No spread: one sinusoid (six of one frequency would be one of random amplitude).
            let m = if spec.hunting_spread > 0.0 { HUNTING_COMPONENTS } else { 1 };
            let amp = spec.hunting_arcsec.to_radians() / 3600.0 / (m as f64).sqrt();
            (0..m)
                .map(|_| {
                    let f = spec.hunting_hz * (1.0 + spec.hunting_spread * rng.gauss().clamp(-3.0, 3.0));
                    (amp, std::f64::consts::TAU * f, std::f64::consts::TAU * rng.uniform())
                })
                .collect()
        } else {
            Vec::new()
        };
        Ok(Self { spec: spec.clone(), moves, cycle_s, hunting })
    }

    /// The table's true (angle rad, rate rad/s, moving) at `t` s: the commanded profile with the
    /// servo's hunting and creep.
    pub fn at(&self, t: f64) -> (f64, f64, bool) {
        let (mut a, mut r, moving, creep) = self.commanded_at(t);
        a += creep.0;
        r += creep.1;
        for &(amp, w, phase) in &self.hunting {
            let (s, c) = (w * t + phase).sin_cos();
            a += amp * s;
            r += amp * w * c;
        }
        (a, r, moving)
    }

    /// The commanded profile (angle, rate, moving) and the creep's (angle, rate) at `t`.
    fn commanded_at(&self, t: f64) -> (f64, f64, bool, (f64, f64)) {
        let creep = self.spec.creep_dps.to_radians();
        if creep == 0.0 || self.moves.is_empty() || self.cycle_s <= 0.0 {
            let (a, r, m) = self.nominal_at(t);
            return (a, r, m, (0.0, 0.0));
        }
        let k = (t / self.cycle_s).floor();
        let tc = t - k * self.cycle_s;
        // The end of the move before the one at or after tc (in this cycle or the last one).
        let i = self.moves.iter().rposition(|m| m.start_s <= tc);
        let prev_end = |j: Option<usize>| match j {
            Some(j) => self.moves[j].start_s + self.moves[j].duration_s,
            None if k > 0.0 => self.moves.last().map_or(0.0, |m| m.start_s + m.duration_s) - self.cycle_s,
            None => 0.0,
        };
        let (a, r, moving) = self.nominal_at(t);
        let c = match i {
            Some(j) if tc - self.moves[j].start_s < self.moves[j].duration_s => {
                // Moving: the crept offset at the move's start fades with the move's progress.
                let m = &self.moves[j];
                let held = (m.start_s - prev_end(j.checked_sub(1))).max(0.0) * creep;
                let f = 1.0 - (tc - m.start_s) / m.duration_s;
                (held * f, -held / m.duration_s)
            }
            _ => ((tc - prev_end(i)).max(0.0) * creep, creep),
        };
        (a, r, moving, c)
    }

    /// (angle rad, rate rad/s, moving) of the commanded profile at `t` s.
    fn nominal_at(&self, t: f64) -> (f64, f64, bool) {
        let (rate, acc) = (self.spec.rate_dps.to_radians(), self.spec.acc_dps2.to_radians());
        let a0 = self.spec.start_deg.to_radians();
        match self.spec.preset {
            Preset::None => (a0, 0.0, false),
            Preset::Continuous => {
                let p = self.spec.reverse_every_s;
                if p > 0.0 {
                    // Triangle wave: forward for p, back for p.
                    let ph = t.rem_euclid(2.0 * p);
                    if ph < p {
                        (a0 + rate * ph, rate, true)
                    } else {
                        (a0 + rate * (2.0 * p - ph), -rate, true)
                    }
                } else {
                    (a0 + rate * t, rate, true)
                }
            }
            _ => {
                let k = (t / self.cycle_s).floor();
                let tc = t - k * self.cycle_s;
                let mut angle = a0;
                for m in &self.moves {
                    if tc < m.start_s {
                        break;
                    }
                    if tc - m.start_s < m.duration_s {
                        let (p, v, _) = trapezoid(m.angle, rate, acc, tc - m.start_s);
                        return (angle + p, v, true);
                    }
                    angle = m.after;
                }
                (angle, 0.0, false)
            }
        }
    }

    pub fn cycle_s(&self) -> f64 {
        self.cycle_s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The hunting is drawn as documented: the RMS of a sinusoid of the given amplitude, its
    /// rate the angle's derivative, and two systems' (two seeds') hunting out of step — their
    /// correlation over an hour near 0, where one sinusoid of true time made it exactly 1.
    #[test]
    fn two_tables_hunt_with_the_documented_rms_and_out_of_step() {
        let spec = ScheduleSpec { hunting_arcsec: 5.0, hunting_hz: 10.0, ..Default::default() };
        let (a, b) = (Schedule::seeded(&spec, 11).unwrap(), Schedule::seeded(&spec, 12).unwrap());
        let amp = 5.0f64.to_radians() / 3600.0;
        let n = 3_600_000;
        let (mut saa, mut sbb, mut sab) = (0.0, 0.0, 0.0);
        for i in 0..n {
            let t = i as f64 * 1e-3;
            let (x, y) = (a.at(t).0, b.at(t).0);
            saa += x * x;
            sbb += y * y;
            sab += x * y;
        }
        for (s, name) in [(saa, "A"), (sbb, "B")] {
            let rms = (s / n as f64).sqrt();
            assert!((rms / (amp / 2f64.sqrt()) - 1.0).abs() < 0.35, "{name}: RMS {:.2}″", rms * 206_264.8);
        }
        let c = sab / (saa * sbb).sqrt();
        assert!(c.abs() < 0.1, "correlation of the two tables' hunting {c}");
        // The rate is the angle's derivative.
        let (t, h) = (1234.5678, 1e-6);
        let d = (a.at(t + h).0 - a.at(t - h).0) / (2.0 * h);
        assert!((d - a.at(t).1).abs() < 1e-6 * amp * 62.8 + 1e-9, "{d} vs {}", a.at(t).1);
        assert!(Schedule::seeded(&ScheduleSpec { hunting_spread: f64::NAN, ..spec.clone() }, 1).is_err());
        assert!(Schedule::seeded(&ScheduleSpec { hunting_hz: 0.0, ..spec }, 1).is_err());
    }

    #[test]
    fn trapezoid_durations() {
        let (p, v, d) = trapezoid(std::f64::consts::PI, 6f64.to_radians(), 3f64.to_radians(), 100.0);
        assert!((p - std::f64::consts::PI).abs() < 1e-12 && v.abs() < 1e-12);
        assert!((d - 32.0).abs() < 1e-9, "180° at 6°/s, 3°/s² takes 32 s, got {d}");
        assert!(
            (trapezoid(std::f64::consts::FRAC_PI_2, 6f64.to_radians(), 3f64.to_radians(), 0.0).2 - 17.0).abs() < 1e-9
        );
    }

    #[test]
    fn joint_schedules_always_leave_one_system_stopped_and_close_their_cycle() {
        let a = Schedule::new(&ScheduleSpec { preset: Preset::Joint, ..Default::default() }).unwrap();
        let b = Schedule::new(&ScheduleSpec { preset: Preset::Joint, slot_offset: 1, ..Default::default() }).unwrap();
        let mut t = 0.0;
        while t < 3000.0 {
            assert!(!(a.at(t).2 && b.at(t).2), "both moving at {t}");
            t += 0.25;
        }
        assert_eq!(a.cycle_s(), 960.0);
        assert!(a.at(959.0).0.abs() < 1e-12 && !a.at(959.0).2, "back at 0 after the cycle's eight moves");
        // Each stop position is held for the same total time (modulation of constant biases):
        // Σ dwell·e^{jθ} ≈ 0 over a cycle.
        let (mut c, mut s) = (0.0, 0.0);
        let n = 96_000;
        for i in 0..n {
            let (th, _, _) = a.at(i as f64 * 0.01);
            c += th.cos();
            s += th.sin();
        }
        assert!((c / n as f64).abs() < 0.01 && (s / n as f64).abs() < 0.01, "{c} {s}");
    }

    #[test]
    fn joint_schedules_take_the_other_sequences_in_the_same_slots() {
        for (seq, n, stops) in
            [(Preset::FourPosition, 4, vec![180, 90, 270, 0]), (Preset::TwoPosition, 2, vec![180, 0])]
        {
            let spec = |o| ScheduleSpec { preset: Preset::Joint, sequence: seq, slot_offset: o, ..Default::default() };
            let (a, b) = (Schedule::new(&spec(0)).unwrap(), Schedule::new(&spec(1)).unwrap());
            assert_eq!(a.cycle_s(), 2.0 * n as f64 * 60.0);
            let (mut got, mut was, mut t) = (Vec::new(), false, 0.0);
            while t < a.cycle_s() {
                assert!(!(a.at(t).2 && b.at(t).2), "{seq:?}: both moving at {t}");
                let (th, _, m) = a.at(t);
                if was && !m {
                    got.push(th.to_degrees().round().rem_euclid(360.0) as i64);
                }
                was = m;
                t += 0.05;
            }
            assert_eq!(got, stops, "{seq:?}");
        }
        let bad = ScheduleSpec { preset: Preset::Joint, sequence: Preset::Continuous, ..Default::default() };
        assert!(Schedule::new(&bad).unwrap_err().contains("sequence"));
    }

    #[test]
    fn rotation_stop_presets_visit_their_positions() {
        let s =
            Schedule::new(&ScheduleSpec { preset: Preset::FourPosition, dwell_s: 10.0, ..Default::default() }).unwrap();
        let mut stops = Vec::new();
        let mut t = 0.0;
        let mut was_moving = false;
        while t < s.cycle_s() {
            let (a, _, m) = s.at(t);
            if was_moving && !m {
                stops.push(a.to_degrees().round() as i64);
            }
            was_moving = m;
            t += 0.05;
        }
        assert_eq!(stops, [180, 90, 270, 0]);
        let c =
            Schedule::new(&ScheduleSpec { preset: Preset::Continuous, reverse_every_s: 60.0, ..Default::default() })
                .unwrap();
        assert!((c.at(30.0).0.to_degrees() - 180.0).abs() < 1e-9 && (c.at(90.0).0.to_degrees() - 180.0).abs() < 1e-9);
        assert!(Schedule::new(&ScheduleSpec { preset: Preset::Joint, slot_s: 20.0, ..Default::default() }).is_err());
        // A custom table: +90 (17 s), dwell 3 s, −90, dwell 3 s → cycle 40 s.
        let m = |a: f64| MoveSpec { angle_deg: a, dwell_s: 3.0 };
        let c = Schedule::new(&ScheduleSpec {
            preset: Preset::Custom,
            moves: vec![m(90.0), m(-90.0)],
            ..Default::default()
        })
        .unwrap();
        assert!((c.cycle_s() - 40.0).abs() < 1e-9);
        assert!((c.at(18.0).0.to_degrees() - 90.0).abs() < 1e-9 && !c.at(18.0).2);
        assert!(c.at(41.0).2 && c.at(39.5).0.abs() < 1e-12);
    }
}
