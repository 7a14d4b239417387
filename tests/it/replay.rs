//! `replay` beyond the golden log: initial state from the reference table, coarse alignment,
//! vertical damping, gaps, config errors.

use std::path::{Path, PathBuf};

use rinspipe::ingest::IngestOptions;
use rinspipe::nav::mech::Vertical;
use rinspipe::replay::{self, InitialSource, InitialState, OutputEpochs, ReplayConfig, ReplayError};

use crate::fixtures;
use crate::util::*;

fn ingest(input: PathBuf) -> tempfile::TempDir {
    let (r, d) = ingest_with(&[input], &IngestOptions::default());
    r.unwrap();
    d
}

fn lasergyro() -> tempfile::TempDir {
    ingest(shared_data().join("psins-lasergyro/lasergyro.imu"))
}

fn lasergyro_cfg() -> ReplayConfig {
    let text = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("sample-data/psins-lasergyro.toml"))
        .unwrap();
    #[derive(serde::Deserialize)]
    struct F {
        replay: ReplayConfig,
    }
    toml::from_str::<F>(&text).unwrap().replay
}

#[test]
fn initial_state_from_the_reference_table() {
    let d = ingest(fixtures::path("good.mcap"));
    let cfg = ReplayConfig {
        initial: InitialState { source: InitialSource::Reference, ..Default::default() },
        vertical: Vertical::Hold { height_m: 0.0 },
        output: OutputEpochs { period_s: 0.5, phase_s: 0.0 },
        ..Default::default()
    };
    let out = d.path().join("nav_single_a.parquet");
    let r = replay::run(d.path(), &cfg, &out).unwrap();
    let refs = read_table(&d.path().join("reference.parquet"));
    let nav = read_table(&out);
    let t = col_i64(&nav, "t_ns");
    assert_eq!(t[0], col_i64(&refs, "t_ns")[0], "starts at the first reference fix");
    assert!(
        (col_f64(&nav, "heading_deg")[0] - col_f64(&refs, "heading_deg")[0]).abs() < 1e-9,
        "to rounding of the Euler round trip"
    );
    assert!((col_f64(&nav, "lat_deg")[0] - col_f64(&refs, "lat_deg")[0]).abs() < 1e-12);
    assert!(t.windows(2).all(|w| w[1] - w[0] == 500_000_000));
    assert_eq!(r.samples_integrated, 200, "the first fix precedes the first sample by one interval");
    let prov = rinspipe::dataset::read_provenance(&out).unwrap().unwrap();
    assert_eq!(prov["stage"], "replay");
    assert_eq!(prov["mode"], "single-a");
    assert_eq!(prov["inputs"][0]["sha256"].as_str().unwrap().len(), 64);
}

#[test]
fn coarse_alignment_on_the_laser_gyro_log_finds_its_gyrocompass_heading() {
    // README of the data: gyrocompass heading 88.59° over the whole record, 83.2° over the
    // first 300 s (pulled off by the vehicle's disturbance).
    let d = lasergyro();
    for (window, want, tol) in [(1800.0, 88.59, 0.3), (300.0, 83.2, 1.0)] {
        let mut cfg = lasergyro_cfg();
        cfg.initial = InitialState {
            source: InitialSource::CoarseAlignment,
            align_window_s: window,
            t_ns: Some(10_000_000),
            ..cfg.initial
        };
        cfg.output = OutputEpochs { period_s: 0.0, phase_s: 0.0 };
        let out = d.path().join(format!("align{window}.parquet"));
        replay::run(d.path(), &cfg, &out).unwrap();
        let nav = read_table(&out);
        let h = col_f64(&nav, "heading_deg")[0];
        let (r, p) = (col_f64(&nav, "roll_deg")[0], col_f64(&nav, "pitch_deg")[0]);
        eprintln!("coarse alignment over {window} s: heading {h:.3}°, roll {r:.3}°, pitch {p:.3}°");
        assert!((h - want).abs() < tol, "{window} s: heading {h}");
        assert!((0.2..0.4).contains(&r) && (0.85..1.0).contains(&p), "roll {r} pitch {p}");
    }
}

#[test]
fn vertical_damping_holds_height_where_the_free_channel_diverges() {
    let d = lasergyro();
    let mut free = lasergyro_cfg();
    free.output = OutputEpochs { period_s: 10.0, phase_s: 0.0 };
    let mut damp = free.clone();
    damp.vertical = Vertical::Damp { height_m: 380.0, omega_n: 0.1, xi: 0.707 };
    replay::run(d.path(), &free, &d.path().join("free.parquet")).unwrap();
    replay::run(d.path(), &damp, &d.path().join("damp.parquet")).unwrap();
    let hf = *col_f64(&read_table(&d.path().join("free.parquet")), "height_m").last().unwrap();
    let hd = col_f64(&read_table(&d.path().join("damp.parquet")), "height_m");
    eprintln!("height after 1847 s: free {hf:.1} m, damped {:.2} m", hd.last().unwrap());
    assert!(hf < 0.0, "the free channel diverges (the reference programs: about −590 m)");
    assert!(
        hd.iter().all(|h| (h - 380.0).abs() < 2.0),
        "damped: {:?}",
        hd.iter().map(|h| h - 380.0).fold(0.0f64, |a, b| a.max(b.abs()))
    );
}

#[test]
fn a_gap_stops_the_replay_with_its_time() {
    let d = ingest(fixtures::path("gaps.mcap"));
    let cfg = ReplayConfig { max_dt_s: 0.0075, ..Default::default() };
    let e = replay::run(d.path(), &cfg, &d.path().join("nav.parquet")).unwrap_err();
    assert!(matches!(e, ReplayError::Mech(rinspipe::nav::mech::MechError::Gap { dt_ns: 25_000_000, .. })), "{e}");
    assert!(e.to_string().contains("not bridged"), "{e}");
    assert!(!d.path().join("nav.parquet").exists(), "no partial output under the final name");
}

#[test]
fn cli_replay_rejects_unknown_keys_and_bad_initial_times() {
    let d = ingest(fixtures::path("good.mcap"));
    let bin = env!("CARGO_BIN_EXE_rinspipe");
    let cfg = d.path().join("bad.toml");
    std::fs::write(&cfg, "[replay]\nsystem = \"a\"\ngravty = \"wgs84\"\n").unwrap();
    let o = std::process::Command::new(bin)
        .args(["replay", d.path().to_str().unwrap(), "--out"])
        .arg(d.path().join("x.parquet"))
        .arg("--config")
        .arg(&cfg)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("gravty"));
    std::fs::write(&cfg, "[replay.initial]\nt_ns = 7\n").unwrap();
    let o = std::process::Command::new(bin)
        .args(["replay", d.path().to_str().unwrap(), "--out"])
        .arg(d.path().join("y.parquet"))
        .arg("--config")
        .arg(&cfg)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stderr).contains("not a sample time"));
}

#[test]
fn a_single_system_replay_bridges_a_dropout_only_when_asked() {
    // Perfect sensors on a static base, A's IMU silent for 2 s at 40 s (its table stands).
    let (ds, cfg) = dropout_log(90.0, 50.0, 0.0, [40.0, 2.0]);
    let e = replay::run(ds.path(), &cfg, &ds.path().join("nav.parquet")).unwrap_err();
    assert!(e.to_string().contains("not bridged"), "{e}");
    let cfg = ReplayConfig { bridge_gaps_s: 5.0, ..cfg };
    replay::run(ds.path(), &cfg, &ds.path().join("nav.parquet")).unwrap();
    let (n, t) = (read_table(&ds.path().join("nav.parquet")), read_table(&ds.path().join("truth.parquet")));
    let flags = col_u32(&n, "nav_flags");
    let bridged: Vec<usize> = (0..flags.len()).filter(|&i| flags[i] & replay::NAV_FLAG_BRIDGED != 0).collect();
    // Samples in [40 s, 42 s) are missing: the rows at 40 and 41 s are bridged, 42 s follows it.
    assert_eq!(bridged, vec![40, 41, 42], "the rows inside and right after the gap are flagged");
    // Holding the last rates on a still base loses almost nothing.
    let (nl, tl) = (col_f64(&n, "lat_deg"), col_f64(&t, "lat_deg"));
    let worst = nl.iter().zip(&tl).map(|(a, b)| ((a - b).to_radians() * 6.4e6).abs()).fold(0.0, f64::max);
    assert!(worst < 0.01, "{worst} m");
    let prov = rinspipe::dataset::read_provenance(&ds.path().join("nav.parquet")).unwrap().unwrap();
    assert_eq!(prov["gaps_bridged"], 1);
}

#[test]
fn a_dropout_while_the_table_turns_is_bridged_with_the_encoder() {
    // As above, but A's IMU is silent over 29.5 … 31.5 s, as its table decelerates from 6 °/s to
    // its stop at 32 s: the table's turn comes from the encoder, the ship's rate is held. Also
    // with a 200 Hz encoder of 2″ noise, whose one-interval slope would be 0.16 °/s off.
    for (rate, noise, bound) in [(50.0, 0.0, 5.0), (200.0, 2.0, 12.0)] {
        let (worst, pos) = bridged_through_a_move(rate, noise);
        eprintln!("dropout through a table stop, {rate} Hz encoder, {noise}″: heading error ≤ {worst:.2}″, position ≤ {pos:.3} m");
        // What stays: the ship's z rate held and, with noise, the output heading's own encoder
        // noise at each epoch (angle type: 2″ RMS).
        assert!(worst < bound && pos < 0.05, "{worst}″ {pos} m");
    }
}

/// The sample scenario on a static base with perfect IMUs, encoders at `rate` Hz with `noise`″,
/// A's IMU silent over `dropout` ([start, length] s); the dataset and a replay config from the truth.
fn dropout_log(seconds: f64, rate: f64, noise: f64, dropout: [f64; 2]) -> (tempfile::TempDir, ReplayConfig) {
    use rinspipe::sim::scenario::{simulate, Scenario};
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("sample-data/dual-rins-sample.toml");
    let mut s = Scenario::from_toml(&std::fs::read_to_string(p).unwrap()).unwrap();
    s.duration_s = seconds;
    s.turntable_rate_hz = rate;
    s.motion = Default::default();
    for sys in s.systems.values_mut() {
        sys.errors = Default::default();
        sys.lever_arm_m = [0.0; 3];
        sys.encoder_noise_arcsec = noise;
    }
    s.systems.get_mut("a").unwrap().dropouts = vec![dropout];
    let d = tempfile::tempdir().unwrap();
    let log = d.path().join("s.mcap");
    drop(simulate(&s, std::io::BufWriter::new(std::fs::File::create(&log).unwrap())).unwrap());
    let (r, ds) = ingest_with(&[log], &IngestOptions::default());
    r.unwrap();
    let cfg = ReplayConfig {
        initial: InitialState { source: InitialSource::Truth, ..Default::default() },
        vertical: Vertical::Hold { height_m: 0.0 },
        output: OutputEpochs { period_s: 1.0, phase_s: 0.0 },
        ..Default::default()
    };
    (ds, cfg)
}

fn bridged_through_a_move(rate: f64, noise: f64) -> (f64, f64) {
    let (ds, cfg) = dropout_log(60.0, rate, noise, [29.5, 2.0]);
    let cfg = ReplayConfig { bridge_gaps_s: 5.0, ..cfg };
    replay::run(ds.path(), &cfg, &ds.path().join("nav.parquet")).unwrap();
    let (n, t) = (read_table(&ds.path().join("nav.parquet")), read_table(&ds.path().join("truth.parquet")));
    assert_eq!(col_u32(&n, "nav_flags").iter().filter(|f| *f & replay::NAV_FLAG_BRIDGED != 0).count(), 3);
    let (nh, th) = (col_f64(&n, "heading_deg"), col_f64(&t, "heading_deg"));
    let worst =
        nh.iter().zip(&th).map(|(a, b)| ((a - b + 540.0).rem_euclid(360.0) - 180.0).abs() * 3600.0).fold(0.0, f64::max);
    let (nl, tl) = (col_f64(&n, "lat_deg"), col_f64(&t, "lat_deg"));
    let pos = nl.iter().zip(&tl).map(|(a, b)| ((a - b).to_radians() * 6.4e6).abs()).fold(0.0, f64::max);
    (worst, pos)
}

#[test]
fn the_manifest_vouches_for_the_inputs_and_a_changed_table_is_refused() {
    let d = ingest(fixtures::path("good.mcap"));
    let imu = d.path().join("imu_a.parquet");
    let (_, sha) = rinspipe::dataset::file_sha256(&imu).unwrap();
    let run = |verify: bool, name: &str| {
        let cfg = ReplayConfig { verify_inputs: verify, ..Default::default() };
        let out = d.path().join(name);
        replay::run(d.path(), &cfg, &out).map(|_| rinspipe::dataset::read_provenance(&out).unwrap().unwrap())
    };
    for (verify, check) in [(false, "manifest"), (true, "verified")] {
        let prov = run(verify, &format!("nav_{check}.parquet")).unwrap();
        assert_eq!(prov["inputs"][0]["sha256"], sha.as_str(), "the manifest's sha256 is the file's");
        assert_eq!(prov["inputs"][0]["sha256_check"], check);
        // The turntable table the ship attitude was composed with is an input too.
        assert!(prov["inputs"][1]["path"].as_str().unwrap().ends_with("turntable_a.parquet"), "{}", prov["inputs"]);
        assert_eq!(prov["inputs"][1]["sha256_check"], check);
    }
    // One byte of the footer's provenance changed (same size and rows, still valid Parquet):
    // taken on the manifest's word by default (the documented limit), refused with verify_inputs.
    let original = std::fs::read(&imu).unwrap();
    let mut bytes = original.clone();
    let at = bytes.windows(21).position(|w| w == b"\"producer\":\"rinspipe\"").unwrap();
    bytes[at + 19] = b'X';
    std::fs::write(&imu, &bytes).unwrap();
    assert_eq!(run(false, "nav_flipped.parquet").unwrap()["inputs"][0]["sha256_check"], "manifest");
    let e = run(true, "nav_flipped2.parquet").unwrap_err();
    assert!(matches!(e, ReplayError::Config(_)), "{e}");
    let msg = e.to_string();
    assert!(msg.contains("imu_a.parquet") && msg.contains("sha256 ") && msg.contains("changed after ingest"), "{msg}");
    // Another log's IMU table in its place (other size and rows): refused before anything is
    // read, with or without verify_inputs; nothing under the final name.
    let other = ingest(fixtures::path("gaps.mcap"));
    std::fs::copy(other.path().join("imu_a.parquet"), &imu).unwrap();
    for verify in [false, true] {
        let e = run(verify, "nav_changed.parquet").unwrap_err();
        let msg = e.to_string();
        // A dataset that does not match its manifest is the user's to mend: exit 2.
        assert!(matches!(e, ReplayError::Config(_)), "{msg}");
        assert!(msg.contains("imu_a.parquet") && msg.contains("bytes where ingest.json records"), "{msg}");
        assert!(!d.path().join("nav_changed.parquet").exists());
    }
    // A table the manifest does not list (left by an earlier ingest into the same directory).
    std::fs::write(&imu, &original).unwrap();
    let manifest = d.path().join("ingest.json");
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(&manifest).unwrap()).unwrap();
    let listed = v["outputs"].clone();
    v["outputs"].as_array_mut().unwrap().retain(|t| t["table"] != "imu_a");
    std::fs::write(&manifest, v.to_string()).unwrap();
    let msg = run(false, "nav_stale.parquet").unwrap_err().to_string();
    assert!(msg.contains("imu_a.parquet") && msg.contains("not among the tables ingest.json lists"), "{msg}");
    v["outputs"] = listed;
    // A manifest entry that does not parse names the key; no manifest at all (a killed
    // ingest, tables copied together): refused as a configuration error (exit 2).
    // The manifest is read strictly (dataset::manifest): a value of the wrong type, a missing
    // key, a key this version does not know and a log metadata value that does not parse are
    // each refused naming the file and the key, never taken as a default.
    let good = v.clone();
    type Damage = fn(&mut serde_json::Value);
    let cases: [(&str, Damage); 4] = [
        ("`outputs[0].rows`", |v| v["outputs"][0]["rows"] = serde_json::json!("many")),
        ("missing field `time_scale`", |v| {
            v.as_object_mut().unwrap().remove("time_scale");
        }),
        ("unknown field `lever_arms`", |v| v["lever_arms"] = serde_json::json!([1, 2])),
        ("`log_metadata`: log metadata imu_rate_hz.a = \"fast\"", |v| {
            v["log_metadata"]["imu_rate_hz.a"] = "fast".into()
        }),
    ];
    for (i, (want, damage)) in cases.into_iter().enumerate() {
        let mut bad = good.clone();
        damage(&mut bad);
        std::fs::write(&manifest, bad.to_string()).unwrap();
        let out = format!("nav_bad_manifest_{i}.parquet");
        let e = run(false, &out).unwrap_err();
        let msg = e.to_string();
        assert!(matches!(e, ReplayError::Config(_)), "{msg}");
        assert!(msg.contains("ingest.json") && msg.contains(want), "{want}: {msg}");
        assert!(!d.path().join(&out).exists());
    }
    std::fs::remove_file(&manifest).unwrap();
    let e = run(false, "nav_no_manifest.parquet").unwrap_err();
    assert!(matches!(e, ReplayError::Config(_)) && e.to_string().contains("no manifest"), "{e}");
    assert!(!d.path().join("nav_no_manifest.parquet").exists());
}

/// The paper's static scenario moored (0.5° roll and pitch sway) or its sailing one (10 kn,
/// sway 5°/3°/2°, 1 Hz fixes with 3 m noise), `seconds` long at 100 Hz with the paper-typical
/// sensor errors but the installation misalignments, both turntables on their schedule;
/// ingested.
fn alignment_log(seconds: f64, sailing: bool) -> (tempfile::TempDir, rinspipe::sim::scenario::Scenario) {
    // The triads' installation misalignment (10″ in the paper's grade) tilts the sensor frame
    // against the turntable's by that much; left out here (see
    // `joint_self_alignment_with_the_triads_misaligned_and_b_mounted_off_its_calibration`).
    alignment_log_with(seconds, sailing, |s| {
        for sys in s.systems.values_mut() {
            sys.errors.gyro.misalignment_arcsec = [[0.0; 3]; 3];
            sys.errors.accel.misalignment_arcsec = [[0.0; 3]; 3];
        }
    })
}

/// [`alignment_log`] with the scenario changed by `edit` instead of the misalignments removed.
fn alignment_log_with(
    seconds: f64,
    sailing: bool,
    edit: impl FnOnce(&mut rinspipe::sim::scenario::Scenario),
) -> (tempfile::TempDir, rinspipe::sim::scenario::Scenario) {
    use rinspipe::sim::motion::Wave;
    use rinspipe::sim::scenario::{simulate, Scenario};
    let name = if sailing { "paper-typical-sailing.toml" } else { "paper-typical-static.toml" };
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("sample-data").join(name);
    let mut s: Scenario = rinspipe::pipeline::load(Some(&p), &[]).unwrap().scenario.unwrap();
    s.duration_s = seconds;
    s.imu_rate_hz = 100.0;
    // The truth at the IMU rate: B's samples fall between A's (phase and clock offset).
    s.truth_rate_hz = 100.0;
    if sailing {
        s.reference.horizontal_noise_m = 3.0;
        s.reference.vertical_noise_m = 3.0;
    } else {
        s.motion.sway.roll = Wave::sine(0.5, 10.0, 0.0);
        s.motion.sway.pitch = Wave::sine(0.5, 8.0, 40.0);
    }
    edit(&mut s);
    let d = tempfile::tempdir().unwrap();
    let log = d.path().join("s.mcap");
    drop(simulate(&s, std::io::BufWriter::new(std::fs::File::create(&log).unwrap())).unwrap());
    let (r, ds) = ingest_with(&[log], &IngestOptions::default());
    r.unwrap();
    (ds, s)
}

/// Attitude error (roll, pitch, heading; arcsec) of a nav table's first row against the truth
/// (100 Hz) interpolated at its true time (the row's stamp less the system's clock offset).
fn first_row_error(nav: &Path, truth: &Path, clock_offset_ns: i64) -> [f64; 3] {
    let (n, t) = (read_table(nav), read_table(truth));
    let t0 = col_i64(&n, "t_ns")[0] - clock_offset_ns;
    let tt = col_i64(&t, "t_ns");
    let k = tt.iter().position(|&x| x >= t0).expect("a truth row after the first nav epoch");
    assert!(k > 0 || tt[0] == t0);
    let w = if tt[k] == t0 { 0.0 } else { (tt[k] - t0) as f64 / (tt[k] - tt[k - 1]) as f64 };
    ["roll_deg", "pitch_deg", "heading_deg"].map(|c| {
        let v = col_f64(&t, c);
        let wrap = |d: f64| (d + 180.0).rem_euclid(360.0) - 180.0;
        let at = if w == 0.0 { v[k] } else { v[k] - w * wrap(v[k] - v[k - 1]) };
        wrap(col_f64(&n, c)[0] - at) * 3600.0
    })
}

fn read_json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

/// A replay self-aligned at the scenario's site (`align`), output once a second, height held.
fn aligned_config(s: &rinspipe::sim::scenario::Scenario, align: replay::AlignConfig) -> ReplayConfig {
    ReplayConfig {
        initial: InitialState {
            source: InitialSource::Align,
            lat_deg: s.lat_deg,
            lon_deg: s.lon_deg,
            height_m: s.height_m,
            ..Default::default()
        },
        align,
        vertical: Vertical::Hold { height_m: s.height_m },
        output: OutputEpochs { period_s: 1.0, phase_s: 0.0 },
        ..Default::default()
    }
}

/// Self-alignment (`replay.initial.source = "align"`, issue 14) of both single modes and the
/// joint one in one invocation: each ship attitude at the window's end against the truth,
/// within 3σ of the filter's heading (and, moored, under the gyrocompass limit the output
/// states); level within 2″ moored; the joint's per-system alignments equal to the single
/// modes' and their cross-check within its σ.
fn align_three_modes(seconds: f64, window_s: f64, sailing: bool) {
    let (ds, s) = alignment_log(seconds, sailing);
    let base = if sailing { replay::AlignBase::Sailing } else { replay::AlignBase::Moored };
    let cfg = aligned_config(&s, replay::AlignConfig { base, window_s, ..Default::default() });
    let modes: Vec<_> = [replay::Mode::SingleA, replay::Mode::SingleB, replay::Mode::Joint]
        .iter()
        .map(|m| (*m, ds.path().join(m.nav_file())))
        .collect();
    // Moored, B's mounting is also estimated from the both-still intervals and set beside the
    // alignments' cross-check.
    let joint = rinspipe::fusion::JointConfig {
        estimate: if sailing { rinspipe::fusion::EstimateUse::None } else { rinspipe::fusion::EstimateUse::Report },
        ..Default::default()
    };
    for (r, _) in replay::run_modes(ds.path(), &cfg, &joint, &modes) {
        r.unwrap();
    }
    let truth = ds.path().join("truth.parquet");
    let mut single = Vec::new();
    for sys in ["a", "b"] {
        let out = ds.path().join(format!("nav_single-{sys}.parquet"));
        let [er, ep, eh] = first_row_error(&out, &truth, s.systems[sys].clock_offset_ns);
        let j = read_json(&ds.path().join(format!("nav_single-{sys}.align.json")));
        let sig = &j["attitude_at_end"]["sigma_arcsec"];
        let (sr, sp, sh) =
            (sig["tilt_east"].as_f64().unwrap(), sig["tilt_north"].as_f64().unwrap(), sig["heading"].as_f64().unwrap());
        let limit = j["gyrocompass_limit_arcsec"].as_f64().unwrap();
        let converged: Vec<&str> = j["converged"].as_array().unwrap().iter().map(|v| v.as_str().unwrap()).collect();
        let v3 = |k: &str| -> Vec<String> {
            j[k].as_array().unwrap().iter().map(|x| format!("{:.5}", x.as_f64().unwrap())).collect()
        };
        eprintln!(
            "{}: single-{sys} aligned over {window_s} s: roll {er:.2}″ pitch {ep:.2}″ heading {eh:.1}″ (σ {sr:.2} {sp:.2} {sh:.1}″, \
             gyrocompass limit {limit:.0}″); gyro bias {:?} °/h (σ {:?}); converged {converged:?}; heading converged after {} s",
            if sailing { "sailing" } else { "moored" },
            v3("gyro_bias_deg_per_h"),
            v3("gyro_bias_sigma_deg_per_h"),
            j["convergence_s"]["heading"]
        );
        assert!(eh.abs() < 3.0 * sh, "heading {eh}″, σ {sh}″");
        assert!(converged.contains(&"heading"), "{converged:?}");
        let conv = j["convergence_s"]["heading"].as_f64().expect("a convergence time");
        assert!(conv > 300.0 && conv <= window_s, "{conv}");
        if sailing {
            // Level against the filter's σ (sway and 3 m fixes); the heading's σ is the result.
            assert!(er.abs() < 3.0 * sr.max(1.0) && ep.abs() < 3.0 * sp.max(1.0), "level {er}″ {ep}″");
        } else {
            assert!(er.abs() < 2.0 && ep.abs() < 2.0, "level {er}″ {ep}″");
            assert!(eh.abs() < limit, "heading {eh}″, limit {limit}″");
            assert!(converged.contains(&"gyro_x") && converged.contains(&"gyro_y"), "{converged:?}");
            // The horizontal gyro biases against the simulated ones, within 3σ (the window's σ
            // is the sensors' random walk over it: ~0.0007 °/h after 2 h at 0.0005 °/√h).
            let truth_b = s.systems[sys].errors.gyro.bias;
            let (est, sg) = (&j["gyro_bias_deg_per_h"], &j["gyro_bias_sigma_deg_per_h"]);
            for k in 0..2 {
                let e = est[k].as_f64().unwrap() - truth_b[k];
                eprintln!("single-{sys} gyro bias {k}: error {e:.5} °/h");
                assert!(e.abs() < 3.0 * sg[k].as_f64().unwrap(), "gyro bias {k}: error {e} °/h");
            }
        }
        // The window once a second: coarse for its first 300 s, then the filter converging.
        let hist = read_table(&ds.path().join(format!("nav_single-{sys}.align.parquet")));
        assert!((rows(&hist) as f64 - window_s).abs() <= 2.0, "{} rows", rows(&hist));
        assert!(col_str(&hist, "system").iter().all(|x| x == sys));
        let phase = col_str(&hist, "phase");
        assert_eq!(phase.iter().filter(|p| *p == "coarse").count(), 300);
        let sh_hist = col_f64(&hist, "sigma_heading_arcsec");
        assert!(
            (sh_hist[sh_hist.len() - 1] - sh).abs() < 0.01 * sh && sh_hist[300] > 3.0 * sh,
            "{:?}",
            &sh_hist[300..302]
        );
        single.push(j);
    }
    // The joint mode: each system aligned on its own data — A's window the single mode's
    // exactly — the navigation started halfway between the two (the default
    // `replay.align.joint_start`), the still table named, their cross-check.
    let j = read_json(&ds.path().join("nav_joint.align.json"));
    let ja = &j["systems"]["a"];
    assert_eq!(ja["attitude_at_end"], single[0]["attitude_at_end"]);
    assert_eq!(ja["gyro_bias_deg_per_h"], single[0]["gyro_bias_deg_per_h"]);
    assert_eq!(j["navigation_starts_from"], "mean");
    let still = j["stationary_at_start"].as_str().unwrap();
    let turn = &j["table_turn_in_last_2_s_arcsec"];
    assert!(turn[still].as_f64().unwrap() < 60.0, "the still table: {turn}");
    let cc = &j["cross_check"];
    let (dh, sdh) =
        (cc["heading_a_minus_b_arcsec"].as_f64().unwrap(), cc["heading_difference_sigma_arcsec"].as_f64().unwrap());
    let [er, ep, eh] = first_row_error(&ds.path().join("nav_joint.parquet"), &truth, 0);
    // The mean of two independent alignments: σ = ½·√(σa² + σb²).
    let sigma_h = |k: &str| j["systems"][k]["attitude_at_end"]["sigma_arcsec"]["heading"].as_f64().unwrap();
    let sh = 0.5 * sigma_h("a").hypot(sigma_h("b"));
    eprintln!(
        "joint: starts from the mean (tables turned {turn}″ in the last 2 s); A − B heading {dh:.1}″ (σ {sdh:.1}″); \
         first row roll {er:.2}″ pitch {ep:.2}″ heading {eh:.1}″ (σ {sh:.1}″)"
    );
    assert!(dh.abs() < 3.0 * sdh, "the two alignments disagree: {dh}″ against σ {sdh}″");
    let est = &cc["with_the_mounting_estimate"];
    if sailing {
        assert!(est.is_null());
    } else {
        // No mounting error in this scenario: the estimate near zero, the alignments' difference
        // less the estimate as their own difference.
        let phi = est["mounting_estimate_arcsec"].as_array().unwrap();
        let rest = est["b_from_a_less_estimate_arcsec"].as_array().unwrap();
        eprintln!("B's mounting estimate {phi:?}″; B ← A less it {rest:?}″");
        assert!(phi[2].as_f64().unwrap().abs() < 10.0 && rest[2].as_f64().unwrap().is_finite(), "{est}");
    }
    assert!(er.abs() < 2.0 && ep.abs() < 2.0, "joint level {er}″ {ep}″");
    assert!(eh.abs() < 3.0 * sh + 2.0, "joint heading {eh}″, σ {sh}″");
    let hist = read_table(&ds.path().join("nav_joint.align.parquet"));
    let sys = col_str(&hist, "system");
    assert!(sys.iter().any(|x| x == "a") && sys.iter().any(|x| x == "b"));
    // The report shows each mode's alignment σ beside its errors.
    let run = rinspipe::report::RunInput {
        label: "r".into(),
        dataset: ds.path().to_path_buf(),
        navs: modes.iter().map(|(_, p)| p.clone()).collect(),
    };
    let opts = rinspipe::report::ReportOptions {
        reference_table: rinspipe::report::ReferenceTable::Truth,
        plots: false,
        ..Default::default()
    };
    let rep = ds.path().join("report");
    let r = rinspipe::report::report(&[run], &opts, &rep, &serde_json::json!({})).unwrap();
    let joint = r.runs[0].modes.iter().find(|m| m.mode == "joint").unwrap();
    let a = joint.alignment.expect("the joint's alignment");
    assert_eq!(a.system, None, "the mean of both");
    assert!((a.sigma_heading_arcsec - sh).abs() < 1e-9);
    let md = std::fs::read_to_string(rep.join("report.md")).unwrap();
    assert!(md.contains("Self-alignment") && md.contains("| joint | ") && md.contains("σ heading"), "{md}");
}

/// Issue 14's mooring case: a 2 h window.
#[test]
fn self_alignment_at_the_mooring_over_two_hours() {
    align_three_modes(7300.0, 7200.0, false);
}

/// The joint self-alignment on inputs closer to a real log's: the paper's triad misalignments
/// left in (10″ per axis: the gyros' x and y sense some of each table turn, so each filter's
/// level carries an error of that size fixed in the IMU frame, turning with the table), mooring
/// sway, and B mounted 12″/−6″ (about body x/y) off its recorded calibration. Before the
/// level's turning part was taken out, the alignments' B ← A difference held it (±20″ by the
/// tables' positions at the window's end) and the joint started 23″ off in pitch, drifting
/// 0.49 n mile in 30 min on such a log (README). Now: the turning part found in both systems
/// through the sway, B ← A and B's mounting estimate equal to B's unrecorded mounting in tilt,
/// and the joint's first epoch
/// halfway between the two ship attitudes (the splice, without a mounting estimate, navigates on
/// A's level and B's by turns): its level error half B's mounting.
#[test]
fn joint_self_alignment_with_the_triads_misaligned_and_b_mounted_off_its_calibration() {
    let phi = [12.0, -6.0, 0.0];
    let (ds, s) = alignment_log_with(7300.0, false, |s| {
        s.systems.get_mut("b").unwrap().unrecorded_mounting_arcsec = phi;
    });
    let cfg = aligned_config(&s, Default::default());
    let nav = ds.path().join("nav_joint.parquet");
    // The mounting estimate reported, not applied (the splice keeps the logged mounting).
    let joint = rinspipe::fusion::JointConfig { estimate: rinspipe::fusion::EstimateUse::Report, ..Default::default() };
    replay::run_joint(ds.path(), &cfg, &joint, &nav).unwrap();
    let j = read_json(&ds.path().join("nav_joint.align.json"));
    let f = &j["level_turning_with_the_table"];
    eprintln!("level turning with the table: {f}");
    for k in ["a", "b"] {
        let eps = f["imu_fixed_eps_arcsec"][k].as_array().unwrap_or_else(|| panic!("{k}: {f}"));
        let e = eps[0].as_f64().unwrap().hypot(eps[1].as_f64().unwrap());
        assert!((5.0..30.0).contains(&e), "{k}: |ε| {e}″");
    }
    // The sway (0.5°, thousands of arcsec) is not in the fit: A's and B's attitudes see it alike.
    assert!(f["rms_residual_arcsec"].as_f64().unwrap() < 5.0, "{f}");
    let rot = &j["cross_check"]["b_from_a_body_rotation_arcsec"];
    eprintln!("B ← A {rot}″ against B's unrecorded mounting {phi:?}″");
    for k in 0..2 {
        assert!((rot[k].as_f64().unwrap() - phi[k]).abs() < 2.0, "tilt axis {k}: {rot}");
    }
    // The estimate sees only the 100 s after the window (25 s with both tables still, at one pair
    // of positions): on increments less biases that still held ε·g it found B's mounting 18″ off
    // about y (σ 0.3″); with ε's part taken out of the accelerometer biases, within 1.5″.
    let est = &j["cross_check"]["with_the_mounting_estimate"]["mounting_estimate_arcsec"];
    eprintln!("B's mounting estimate {est}″");
    for k in 0..2 {
        assert!((est[k].as_f64().unwrap() - phi[k]).abs() < 1.5, "estimate axis {k}: {est}");
    }
    // Heading 0: a rotation about body x (right) is pitch, about y (forward) roll.
    let [er, ep, eh] = first_row_error(&nav, &ds.path().join("truth.parquet"), 0);
    eprintln!("joint first epoch: roll {er:.2}″ pitch {ep:.2}″ heading {eh:.1}″");
    assert!((ep - phi[0] / 2.0).abs() < 2.0 && (er - phi[1] / 2.0).abs() < 2.0, "joint level {er}″ {ep}″");
}

/// Issue 14's in-motion case: 2 h at 10 kn with sway, 1 Hz fixes of 3 m noise.
#[test]
fn self_alignment_under_way_on_position_fixes_over_two_hours() {
    align_three_modes(7300.0, 7200.0, true);
}

#[test]
fn the_joint_replay_refuses_the_static_coarse_alignment() {
    let d = ingest(fixtures::path("good.mcap"));
    let cfg = ReplayConfig {
        initial: InitialState { source: InitialSource::CoarseAlignment, t_ns: Some(0), ..Default::default() },
        ..Default::default()
    };
    let e = replay::run_joint(d.path(), &cfg, &Default::default(), &d.path().join("j.parquet")).unwrap_err();
    assert!(matches!(e, ReplayError::Config(_)) && e.to_string().contains("source = \"align\""), "{e}");
}

/// The real laser-gyro log, self-aligned over its first 600 s (issue 14): the inertial-frame
/// method and the filter give a heading of 90.6° — the file header's (PSINS yaw −90.6°,
/// counter-clockwise) — within the filter's σ, where the analytic static method gives 83.2° over
/// 300 s and 88.59° over the record (README of the data): the vehicle's slow roll and pitch drift
/// (0.22 → 0.36°, 0.88 → 0.99° over the record, ≈ 0.2–0.3 °/h about horizontal axes) enters
/// the mean gyro vector like a horizontal gyro bias of that size, ≈ 1° of heading per 0.2 °/h at
/// 34°N, and the inertial-frame method follows it with the gyros instead.
#[test]
fn self_alignment_on_the_laser_gyro_log_finds_the_headers_heading() {
    let d = lasergyro();
    let mut cfg = lasergyro_cfg();
    cfg.initial = InitialState { source: InitialSource::Align, ..cfg.initial };
    cfg.align = replay::AlignConfig {
        window_s: 600.0,
        // A laser gyro of this grade (PSINS demo): ~0.005 °/√h, 20 µg/√Hz; a parked vehicle's
        // disturbance of about a centimetre a second.
        gyro_arw_deg_per_sqrt_h: 0.005,
        accel_vrw_ug_per_sqrt_hz: 20.0,
        zupt_sigma_mps: 0.01,
        ..Default::default()
    };
    cfg.vertical = Vertical::Hold { height_m: cfg.initial.height_m };
    let out = d.path().join("nav_single-a.parquet");
    replay::run(d.path(), &cfg, &out).unwrap();
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.path().join("nav_single-a.align.json")).unwrap()).unwrap();
    let a = &j["attitude_at_end"];
    let (h, sh) = (a["heading_deg"].as_f64().unwrap(), a["sigma_arcsec"]["heading"].as_f64().unwrap() / 3600.0);
    let coarse = j["coarse_imu_attitude_deg"]["heading"].as_f64().unwrap();
    eprintln!(
        "laser gyro, 600 s: heading {h:.3}° (σ {sh:.3}°; coarse {coarse:.3}°), roll {:.3}°, pitch {:.3}°",
        a["roll_deg"], a["pitch_deg"]
    );
    assert!((h - 90.6).abs() < 3.0 * sh && (coarse - 90.6).abs() < 0.2, "heading {h}° (σ {sh}°), coarse {coarse}°");
    assert!((h - 88.59).abs() > 10.0 * sh, "the analytic method's heading is off by its base's drift");
    // The data README's initial roll/pitch (0.223019°, 0.922868°) are the accelerometers'
    // levelling over the first 60 s, reproduced here; on this disturbed vehicle the levelling
    // moves by hundreds of arcsec with the span it averages (0.292°/0.856° over 600 s), so it is
    // no 5″ reference for a 600 s alignment (issue 14's laser-gyro item, noted).
    let imu = read_table(&d.path().join("imu_a.parquet"));
    let dv = ["dv_x_mps", "dv_y_mps", "dv_z_mps"].map(|c| col_f64(&imu, c));
    let level = |n: usize| {
        let f = [0, 1, 2].map(|k| dv[k][..n].iter().sum::<f64>() / n as f64);
        ((-f[0]).atan2(f[2]).to_degrees(), f[1].atan2(f[0].hypot(f[2])).to_degrees())
    };
    let (r60, p60) = level(6000);
    assert!((r60 - 0.223019).abs() < 1e-5 && (p60 - 0.922868).abs() < 1e-5, "{r60} {p60}");
    let (r600, p600) = level(60_000);
    assert!(((r600 - r60) * 3600.0).abs() > 200.0 && ((p600 - p60) * 3600.0).abs() > 200.0, "{r600} {p600}");
    let start = &j["coarse_imu_attitude_at_start_deg"];
    eprintln!(
        "levelling over 60 s {r60:.4}°/{p60:.4}°, over 600 s {r600:.4}°/{p600:.4}°; the window's start attitude {:.4}°/{:.4}°",
        start["roll"], start["pitch"]
    );
}

/// A dropout inside the alignment window stops the replay naming it (the filter would take
/// seconds of gravity with milliseconds of increments); a log shorter than the window says so.
#[test]
fn a_gap_or_the_logs_end_inside_the_alignment_window_is_named() {
    let (ds, cfg) = dropout_log(500.0, 50.0, 0.0, [350.0, 2.0]);
    let t = read_table(&ds.path().join("truth.parquet"));
    let (lat, lon) = (col_f64(&t, "lat_deg")[0], col_f64(&t, "lon_deg")[0]);
    let align = |window_s: f64| ReplayConfig {
        initial: InitialState { source: InitialSource::Align, lat_deg: lat, lon_deg: lon, ..Default::default() },
        align: replay::AlignConfig { window_s, coarse_s: 300.0, ..Default::default() },
        ..cfg.clone()
    };
    let out = ds.path().join("nav.parquet");
    let e = replay::run(ds.path(), &align(400.0), &out).unwrap_err().to_string();
    assert!(e.contains("gap before t_ns") && e.contains("inside the alignment window"), "{e}");
    // No dropout within this log (it is after its end).
    let (ds, _) = dropout_log(500.0, 50.0, 0.0, [600.0, 1.0]);
    let out = ds.path().join("nav.parquet");
    let e = replay::run(ds.path(), &align(900.0), &out).unwrap_err().to_string();
    assert!(e.contains("s into the 900 s alignment window"), "{e}");
}
