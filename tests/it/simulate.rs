//! `simulate`: logs that ingest cleanly, deterministic per seed, the two-system geometry and
//! the requested defects visible to ingest QC, the clock offset recoverable.

use std::path::{Path, PathBuf};
use std::process::Command;

use rinspipe::ingest::IngestOptions;
use rinspipe::qc::flags;
use rinspipe::sim::scenario::{simulate, Scenario};

use crate::util::*;

fn sample_scenario() -> Scenario {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("sample-data/dual-rins-sample.toml");
    Scenario::from_toml(&std::fs::read_to_string(p).unwrap()).unwrap()
}

fn write(s: &Scenario, path: &Path) {
    let f = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let (w, _) = simulate(s, f).unwrap();
    drop(w);
}

#[test]
fn the_bundled_sample_log_is_what_its_scenario_generates() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("s.mcap");
    write(&sample_scenario(), &p);
    let committed = Path::new(env!("CARGO_MANIFEST_DIR")).join("sample-data/dual-rins-sample.mcap");
    assert!(
        std::fs::read(&p).unwrap() == std::fs::read(&committed).unwrap(),
        "regenerate sample-data/dual-rins-sample.mcap (README)"
    );
}

#[test]
fn same_seed_same_bytes_other_seed_other_noise() {
    let d = tempfile::tempdir().unwrap();
    let mut s = sample_scenario();
    s.duration_s = 5.0;
    let (a, b, c) = (d.path().join("a.mcap"), d.path().join("b.mcap"), d.path().join("c.mcap"));
    write(&s, &a);
    write(&s, &b);
    s.seed = 2;
    write(&s, &c);
    assert!(std::fs::read(&a).unwrap() == std::fs::read(&b).unwrap());
    assert!(std::fs::read(&a).unwrap() != std::fs::read(&c).unwrap());
}

#[test]
fn a_simulated_log_ingests_with_nothing_rejected_and_the_clock_offset_recovered() {
    let d = tempfile::tempdir().unwrap();
    let mut s = sample_scenario();
    // Four minutes: the three windows that must agree before the offset counts, and a fourth.
    s.duration_s = 240.0;
    s.systems.get_mut("b").unwrap().clock_offset_ns = 1_000_000;
    let p = d.path().join("s.mcap");
    write(&s, &p);
    let (r, out) = ingest_with(&[p], &IngestOptions::default());
    let r = r.unwrap();
    assert_eq!(r.exit_code, 0, "{:?}", r.losses);
    assert_eq!(r.rejected_total, 0);
    for s in &r.streams {
        assert!(s.flag_counts.is_empty(), "{}: {:?}", s.table, s.flag_counts);
    }
    let c = r.clock_offset_b_vs_a.unwrap();
    assert_eq!(c.status, rinspipe::qc::clock::ClockStatus::Observable, "{:?}", c.unobservable_reason);
    let med = c.median_offset_b_minus_a_ns.unwrap();
    eprintln!("clock offset of B: true 1000 µs, estimated {:.1} µs from {} windows", med as f64 * 1e-3, c.estimates);
    assert!((med - 1_000_000).abs() < 50_000, "{med} ns");
    for k in &c.track.as_ref().unwrap().knots {
        assert!((k.offset_ns - 1e6).abs() < (4.0 * k.sigma_ns).max(5_000.0), "{k:?}");
    }
    // The truth channel is there, at 1 Hz, and the ship made 10 kn on 045°.
    let t = read_table(&out.path().join("truth.parquet"));
    let (lat, lon) = (col_f64(&t, "lat_deg"), col_f64(&t, "lon_deg"));
    let n = lat.len() - 1;
    let dn = (lat[n] - lat[0]).to_radians() * 6_335_439.0 / (1.0 - 0.00669438 * 0.25f64).powf(1.5);
    let de =
        (lon[n] - lon[0]).to_radians() * 6_378_137.0 * 30f64.to_radians().cos() / (1.0 - 0.00669438 * 0.25f64).sqrt();
    let knots = dn.hypot(de) / s.duration_s * 3600.0 / 1852.0;
    assert!((knots - 10.0).abs() < 0.05, "{knots} kn");
}

#[test]
fn requested_dropouts_and_duplicates_show_up_in_ingest_qc() {
    let d = tempfile::tempdir().unwrap();
    let mut s = sample_scenario();
    s.duration_s = 20.0;
    let b = s.systems.get_mut("b").unwrap();
    b.dropouts = vec![[5.0, 0.1], [10.0, 0.025]];
    b.duplicate_every = 1000;
    let p = d.path().join("s.mcap");
    write(&s, &p);
    let (r, out) = ingest_with(&[p], &IngestOptions::default());
    let r = r.unwrap();
    let sb = r.streams.iter().find(|s| s.table == "imu_b").unwrap();
    assert_eq!(sb.series.missing_samples, 20 + 5, "0.1 s and 0.025 s at 200 Hz");
    assert_eq!(sb.series.sequence_gaps, 2);
    let tb = read_table(&out.path().join("imu_b.parquet"));
    assert_eq!(flagged(&tb, flags::DUPLICATE) as u64, sb.series.duplicates);
    assert_eq!(sb.series.duplicates, (4000 - 25) / 1000);
}

#[test]
fn the_simulate_verb_writes_the_scenario() {
    let d = tempfile::tempdir().unwrap();
    let scen: PathBuf = Path::new(env!("CARGO_MANIFEST_DIR")).join("sample-data/dual-rins-sample.toml");
    let out = d.path().join("x.mcap");
    let o = Command::new(env!("CARGO_BIN_EXE_rinspipe"))
        .args(["simulate", scen.to_str().unwrap(), "--out", out.to_str().unwrap(), "--duration-s", "3"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(out.exists());
    let bad = d.path().join("bad.toml");
    std::fs::write(&bad, "duration_s = 10\n[systems.c]\n").unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_rinspipe"))
        .args(["simulate", bad.to_str().unwrap(), "--out", d.path().join("y.mcap").to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("systems.c"), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn simulate_ingest_replay_reproduces_the_truth_with_the_turntable_turning() {
    use rinspipe::nav::mech::Vertical;
    use rinspipe::replay::{self, InitialSource, InitialState, OutputEpochs, ReplayConfig};
    use rinspipe::sim::errors::ImuErrors;
    // Perfect sensors and reference, sailing with sway and a turn, both turntables on the joint
    // schedule: the single-system replay of A (on the reference point) must give the truth, and
    // its ship attitude (IMU attitude composed with the interpolated encoder angle) the truth's.
    let d = tempfile::tempdir().unwrap();
    let mut s = sample_scenario();
    s.duration_s = 150.0;
    s.reference.horizontal_noise_m = 0.0;
    s.reference.vertical_noise_m = 0.0;
    s.motion.legs.push(rinspipe::sim::motion::Leg { start_s: 60.0, speed_kn: 12.0, heading_deg: 90.0 });
    for sys in s.systems.values_mut() {
        sys.errors = ImuErrors::default();
    }
    let p = d.path().join("s.mcap");
    write(&s, &p);
    let (r, ds) = ingest_with(&[p], &IngestOptions::default());
    assert_eq!(r.unwrap().exit_code, 0);
    let cfg = ReplayConfig {
        initial: InitialState { source: InitialSource::Reference, ..Default::default() },
        vertical: Vertical::Damp { height_m: 0.0, omega_n: 0.1, xi: 0.707 },
        output: OutputEpochs { period_s: 1.0, phase_s: 0.0 },
        ..Default::default()
    };
    let out = ds.path().join("nav_single_a.parquet");
    replay::run(ds.path(), &cfg, &out).unwrap();
    let nav = read_table(&out);
    let truth = read_table(&ds.path().join("truth.parquet"));
    assert_eq!(col_i64(&nav, "t_ns"), col_i64(&truth, "t_ns"));
    let (mut max_h, mut max_a) = (0.0f64, 0.0f64);
    let g = |b: &[arrow_array::RecordBatch], c: &str| col_f64(b, c);
    let (nl, nlo, tl, tlo) = (g(&nav, "lat_deg"), g(&nav, "lon_deg"), g(&truth, "lat_deg"), g(&truth, "lon_deg"));
    for i in 0..nl.len() {
        let dn = (nl[i] - tl[i]).to_radians() * 6.35e6;
        let de = (nlo[i] - tlo[i]).to_radians() * 6.38e6 * 0.866;
        max_h = max_h.max(dn.hypot(de));
        for c in ["roll_deg", "pitch_deg", "heading_deg"] {
            let d = (g(&nav, c)[i] - g(&truth, c)[i] + 540.0).rem_euclid(360.0) - 180.0;
            max_a = max_a.max(d.abs() * 3600.0);
        }
    }
    eprintln!("simulate → ingest → replay single-a, 150 s with turntable moves and a turn: max horizontal {max_h:.4} m, max ship-attitude error {max_a:.3}″");
    assert!(max_h < 0.5, "{max_h} m");
    // Encoder quantum 0.62″ and linear interpolation at 50 Hz during accelerations (≤ 0.6″).
    assert!(max_a < 2.0, "{max_a}″");
}
