//! The joint splice alone (`fusion::splice::Splicer`), on in-memory streams: prints figures
//! (BENCHMARKS.md), asserts nothing about time.
//!
//! `cargo bench --bench splice [-- MINUTES] [typical|realistic]` (default 60 min, both): both systems' 200 Hz IMU samples
//! and encoder samples of a bundled scenario's schedules, generated beforehand so only the
//! splice is timed, fed the way the replay's shell feeds it (`Poll::Need` → push). Two cases:
//! the paper's scenario (exact 21-bit encoders at 50 Hz) and the realistic one (2″ noise, cyclic
//! errors, hunting and creep at 200 Hz). One core; the best of three runs.

use std::path::Path;
use std::time::Instant;

use nalgebra::UnitQuaternion;
use rinspipe::fusion::splice::{Poll, Source, SpliceConfig, Splicer};
use rinspipe::fusion::JointConfig;
use rinspipe::sim::errors::Rng;
use rinspipe::sim::scenario::{encoder_reading, Scenario};
use rinspipe::sim::schedule::Schedule;

type Imu = (i64, [f64; 3], [f64; 3]);
type Enc = (i64, f64, u32);

struct Streams {
    imu: [Vec<Imu>; 2],
    enc: [Vec<Enc>; 2],
}

/// Both systems' samples over `seconds` of a scenario: IMU increments of a static base seen
/// through the turning table (their values only need to be plausible), B's stamps offset by
/// its phase and clock as in a log.
fn streams(s: &Scenario, seconds: f64) -> Streams {
    let mut rng = Rng::new(1);
    let imu_dt = (1e9 / s.imu_rate_hz).round() as i64;
    let enc_dt = (1e9 / s.turntable_rate_hz).round() as i64;
    let w_ie = 7.292115e-5;
    let (mut imu, mut enc) = ([Vec::new(), Vec::new()], [Vec::new(), Vec::new()]);
    for (k, name) in ["a", "b"].into_iter().enumerate() {
        let sp = &s.systems[name];
        let sched = Schedule::new(&sp.turntable).unwrap();
        let clock = sp.clock_offset_ns;
        let n = (seconds * 1e9) as i64 / imu_dt;
        imu[k] = (1..=n)
            .map(|i| {
                let t = i * imu_dt + sp.phase_ns;
                let (th, r, _) = sched.at(t as f64 * 1e-9);
                let dt = imu_dt as f64 * 1e-9;
                let (si, c) = th.sin_cos();
                // Earth rate at 30° N (north and up parts) in the table's frame, plus the table's.
                let wn = w_ie * 0.866 * dt;
                let dth = [si * wn, c * wn, (w_ie * 0.5 + r) * dt];
                (t + clock, dth, [0.0, 0.0, 9.79 * dt])
            })
            .collect();
        let m = (seconds * 1e9) as i64 / enc_dt;
        enc[k] = (0..=m)
            .map(|i| {
                let t = i * enc_dt + sp.phase_ns;
                let (th, _, moving) = sched.at(t as f64 * 1e-9);
                let status = if moving { 1 } else { 2 };
                (t + clock, encoder_reading(sp, th, &mut rng), status)
            })
            .collect();
    }
    Streams { imu, enc }
}

/// The splice as the joint replay configures it for this scenario (the clock model and the
/// encoder noise known).
fn config(s: &Scenario) -> SpliceConfig {
    let joint = JointConfig::default();
    let b = &s.systems["b"];
    let imu_dt = (1e9 / s.imu_rate_hz).round() as i64;
    SpliceConfig {
        rule: joint.rule,
        t0_ns: 0,
        grid_dt_ns: imu_dt,
        imu_dt_ns: [imu_dt; 2],
        gap_factor: joint.gap_factor,
        mounts: [UnitQuaternion::identity(); 2],
        // B's clock through a track of knots every 10 min (ingest's form since issue 29), all of
        // zero wander so the steps are those of the offset alone (the fingerprint unchanged).
        clock_b: rinspipe::fusion::splice::ClockModel {
            offset_ns: b.clock_offset_ns,
            drift_ppm: 0.0,
            ref_ns: 0,
            track: Some(std::sync::Arc::new(rinspipe::fusion::ClockKnots {
                t_ns: (0..=432).map(|k| k * 600_000_000_000).collect(),
                offset_ns: vec![0.0; 433],
                end_slopes: [0.0; 2],
            })),
        },
        encoder_delay_ns: [0, 0],
        // The encoder noise as ingest measures it during stops (the scenario's).
        turntable: ["a", "b"]
            .map(|k| joint.stationarity(Some(s.systems[k].encoder_noise_arcsec.to_radians() / 3600.0))),
        match_window_ns: (joint.match_window_s * 1e9).round() as i64,
        pairs: false,
    }
}

/// One pass of the splice over the streams: (steps, seconds, handovers, a fingerprint of every
/// step's bits (±0 alike): a change that should not alter the output shows here).
fn run(st: &Streams, cfg: &SpliceConfig) -> (u64, f64, usize, u64) {
    let mut sp = Splicer::new(cfg.clone());
    let (mut ii, mut ei) = ([0usize; 2], [0usize; 2]);
    let mut steps = 0u64;
    let mut print = 0xcbf2_9ce4_8422_2325u64;
    let start = Instant::now();
    loop {
        match sp.poll().unwrap() {
            Poll::Step(s) => {
                // FNV-1a over the bits (±0 alike), rotated so every bit mixes into all.
                for x in s.dth.iter().chain(&s.dv) {
                    print = (print ^ (x + 0.0).to_bits()).wrapping_mul(0x100_0000_01b3).rotate_left(29);
                }
                print = (print ^ (s.sys as u64) << 32 ^ s.flags as u64).wrapping_mul(0x100_0000_01b3).rotate_left(29);
                steps += 1;
            }
            Poll::Done => break,
            Poll::Need(Source::Imu(k)) => match st.imu[k].get(ii[k]) {
                Some(&(t, g, a)) => {
                    sp.push_imu(k, t, g, a).unwrap();
                    ii[k] += 1;
                }
                None => sp.end(Source::Imu(k)),
            },
            Poll::Need(Source::Encoder(k)) => match st.enc[k].get(ei[k]) {
                Some(&(t, a, status)) => {
                    sp.push_encoder(k, t, a, status, None);
                    ei[k] += 1;
                }
                None => sp.end(Source::Encoder(k)),
            },
        }
    }
    (steps, start.elapsed().as_secs_f64(), sp.handovers().len(), print)
}

fn main() {
    if std::env::args().any(|a| a == "--list") {
        return;
    }
    let minutes: f64 = std::env::args().skip(1).find_map(|a| a.parse().ok()).unwrap_or(60.0);
    // A word among the arguments picks the cases whose file contains it.
    let only = std::env::args().skip(1).find(|a| a.parse::<f64>().is_err() && !a.starts_with('-'));
    for (file, what) in [
        ("paper-typical-static.toml", "exact 21-bit encoders at 50 Hz"),
        ("paper-realistic-static.toml", "21-bit, 2″ noise, cyclic errors, hunting, creep at 200 Hz"),
    ] {
        if only.as_ref().is_some_and(|w| !file.contains(w.as_str())) {
            continue;
        }
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("sample-data").join(file);
        let s = rinspipe::pipeline::load(Some(&path), &[]).unwrap().scenario.unwrap();
        let st = streams(&s, minutes * 60.0);
        let cfg = config(&s);
        let runs: Vec<_> = (0..3).map(|_| run(&st, &cfg)).collect();
        let (steps, secs, handovers, print) = runs.iter().cloned().min_by(|a, b| a.1.total_cmp(&b.1)).unwrap();
        println!(
            "splice ({file}: {what}; {minutes} min, two 200 Hz IMUs): {steps} steps in {secs:.3} s = {:.2} M steps/s, {:.0} ns/step, {handovers} handovers, fingerprint {print:016x} (best of 3, one core)",
            steps as f64 / secs / 1e6,
            secs * 1e9 / steps as f64
        );
    }
}
