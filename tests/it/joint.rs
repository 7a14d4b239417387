//! Joint stationary-only fusion (first version) on simulated logs: it reproduces the truth with
//! perfect sensors, and it removes the heading ratchet of an asymmetric z-gyro scale factor
//! that a single rotating RINS suffers (domain.md §2.2, the paper's mechanism).

use std::path::Path;

use rinspipe::fusion::JointConfig;
use rinspipe::ingest::IngestOptions;
use rinspipe::nav::mech::Vertical;
use rinspipe::replay::{self, InitialSource, InitialState, OutputEpochs, ReplayConfig};
use rinspipe::sim::errors::{ImuErrors, TriadErrors};
use rinspipe::sim::motion::MotionSpec;
use rinspipe::sim::scenario::{simulate, Scenario};

use crate::util::*;

fn scenario(seconds: f64) -> Scenario {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("sample-data/dual-rins-sample.toml");
    let mut s = Scenario::from_toml(&std::fs::read_to_string(p).unwrap()).unwrap();
    s.duration_s = seconds;
    s.reference.horizontal_noise_m = 0.0;
    s.reference.vertical_noise_m = 0.0;
    for sys in s.systems.values_mut() {
        sys.errors = ImuErrors::default();
        // Both IMUs at the reference point: lever-arm compensation is not in the first version.
        sys.lever_arm_m = [0.0; 3];
        sys.clock_offset_ns = 0;
    }
    s
}

fn run(s: &Scenario) -> (tempfile::TempDir, rinspipe::replay::JointReport) {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("s.mcap");
    let (w, _) = simulate(s, std::io::BufWriter::new(std::fs::File::create(&p).unwrap())).unwrap();
    drop(w);
    let out = d.path().join("ds");
    let r = rinspipe::ingest::run(&[p], &out, &IngestOptions::default(), &mut |_, _, _| {}).unwrap();
    assert_eq!(r.exit_code, 0);
    let cfg = cfg();
    replay::run(&out, &cfg, &out.join("nav_single_a.parquet")).unwrap();
    let rep = replay::run_joint(&out, &cfg, &JointConfig::default(), &out.join("nav_joint.parquet")).unwrap();
    (d, rep)
}

fn cfg() -> ReplayConfig {
    ReplayConfig {
        initial: InitialState { source: InitialSource::Reference, ..Default::default() },
        vertical: Vertical::Damp { height_m: 0.0, omega_n: 0.1, xi: 0.707 },
        output: OutputEpochs { period_s: 1.0, phase_s: 0.0 },
        ..Default::default()
    }
}

/// (max horizontal m, max attitude ″, final heading error ″) of a nav table against the truth.
fn errors(ds: &Path, nav: &str) -> (f64, f64, f64) {
    let n = read_table(&ds.join(nav));
    let t = read_table(&ds.join("truth.parquet"));
    let (mut h, mut a, mut last) = (0.0f64, 0.0f64, 0.0);
    let (nl, nlo, tl, tlo) =
        (col_f64(&n, "lat_deg"), col_f64(&n, "lon_deg"), col_f64(&t, "lat_deg"), col_f64(&t, "lon_deg"));
    for i in 0..nl.len() {
        let dn = (nl[i] - tl[i]).to_radians() * 6.35e6;
        let de = (nlo[i] - tlo[i]).to_radians() * 6.38e6 * 0.866;
        h = h.max(dn.hypot(de));
        for c in ["roll_deg", "pitch_deg", "heading_deg"] {
            let d = ((col_f64(&n, c)[i] - col_f64(&t, c)[i] + 540.0).rem_euclid(360.0) - 180.0) * 3600.0;
            a = a.max(d.abs());
            if c == "heading_deg" {
                last = d;
            }
        }
    }
    (h, a, last)
}

#[test]
fn joint_replay_of_perfect_sensors_follows_the_truth_across_handovers() {
    let (d, rep) = run(&scenario(300.0));
    let ds = d.path().join("ds");
    let (h, a, _) = errors(&ds, "nav_joint.parquet");
    // The average rule, on the same log: as exact, with both systems used in the overlaps.
    let avg = rinspipe::fusion::JointConfig { rule: rinspipe::fusion::Rule::Average, ..Default::default() };
    let r2 = replay::run_joint(&ds, &cfg(), &avg, &ds.join("nav_joint_avg.parquet")).unwrap();
    let (h2, a2, _) = errors(&ds, "nav_joint_avg.parquet");
    eprintln!("average rule: {} averaged epochs; max horizontal {h2:.3} m, max attitude {a2:.2}″", r2.averaged_epochs);
    assert!(r2.averaged_epochs > 20_000, "both stationary most of the time: {}", r2.averaged_epochs);
    assert!(h2 < 0.05 && a2 < 0.2, "{h2} m {a2}″");
    eprintln!(
        "joint, perfect sensors, 300 s sailing: {} handovers, {} / {} samples from A / B, {} fallback epochs; max horizontal {h:.3} m, max attitude {a:.2}″",
        rep.handovers.len(),
        rep.from_a,
        rep.from_b,
        rep.fallback_epochs
    );
    // Fallbacks only in the first guard time, when neither encoder history is known yet.
    assert!(
        rep.handovers.len() >= 4 && rep.from_b > 10_000 && rep.fallback_epochs <= 1000,
        "{:?}",
        rep.fallback_epochs
    );
    assert!(h < 0.05, "{h} m");
    assert!(a < 0.2, "{a}″");
    // The handovers table lists them all, alternating between the systems.
    let ho = read_table(&ds.join("nav_joint.handovers.parquet"));
    assert_eq!(rows(&ho), rep.handovers.len());
    let (from, to) = (col_str(&ho, "from_system"), col_str(&ho, "to_system"));
    assert!(from.iter().zip(&to).all(|(f, t)| f != t));
    assert!(to.windows(2).all(|w| w[0] != w[1]));
}

#[test]
fn joint_fusion_removes_the_asymmetric_scale_factor_heading_ratchet() {
    // Static base, z-gyro asymmetric scale factor 1 ppm on both IMUs, nothing else: a single
    // rotating RINS ratchets its heading by k_a·|Δθ| per move (eight-order: Σ|Δθ| = 6π per
    // 960 s cycle on the joint timing), the joint stream never uses a moving IMU.
    let mut s = scenario(1920.0);
    s.motion = MotionSpec::default();
    for sys in s.systems.values_mut() {
        sys.errors = ImuErrors {
            gyro: TriadErrors { scale_asym_ppm: [0.0, 0.0, 1.0], ..Default::default() },
            ..Default::default()
        };
    }
    let (d, _) = run(&s);
    let ds = d.path().join("ds");
    let (_, _, single) = errors(&ds, "nav_single_a.parquet");
    let (_, _, joint) = errors(&ds, "nav_joint.parquet");
    // Two full cycles of A: 2 × 6π rad turned × 1 ppm.
    let want = -(2.0 * 6.0 * std::f64::consts::PI * 1e-6).to_degrees() * 3600.0;
    eprintln!("asymmetric z SF 1 ppm, 32 min static: single-a heading error {single:.2}″ (theory {want:.2}″), joint {joint:.3}″");
    assert!((single / want - 1.0).abs() < 0.1, "single {single} vs {want}");
    assert!(joint.abs() < 0.05 * want.abs(), "joint {joint}");
}
