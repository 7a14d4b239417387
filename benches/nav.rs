//! Navigation benchmarks: prints figures (BENCHMARKS.md), asserts nothing about time.
//!
//! `cargo bench --bench nav`:
//! - kernel: `Mechanizer::step` on in-memory increments (a swaying static base), one core;
//! - replay end to end: `rinspipe replay` on an ingested 200 Hz IMU table (Parquet in → nav
//!   Parquet out at 1 Hz), as a child process, with its peak RSS.

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use nalgebra::Vector3;
use rinspipe::nav::attitude::q_of_euler;
use rinspipe::nav::mech::{MechConfig, Mechanizer, Pva, Vertical};

fn kernel(n: usize) -> f64 {
    // Increments of a gently swaying IMU, precomputed so only the kernel is timed.
    let t = 0.005;
    let inc: Vec<([f64; 3], [f64; 3])> = (0..n)
        .map(|k| {
            let s = (k as f64 * 0.0063).sin();
            ([1e-4 * s, 2e-4 * s, 3e-7], [1e-3 * s, 2e-3, 9.79 * t])
        })
        .collect();
    let cfg = MechConfig { vertical: Vertical::Hold { height_m: 0.0 }, ..Default::default() };
    let pva = Pva { t_ns: 0, lat: 0.5, lon: 2.0, h: 0.0, v_n: Vector3::zeros(), q_nb: q_of_euler(0.0, 0.0, 0.3) };
    let mut m = Mechanizer::new(cfg, pva);
    let dt_ns = 5_000_000i64;
    let start = Instant::now();
    for (k, (dth, dv)) in inc.iter().enumerate() {
        m.step((k as i64 + 1) * dt_ns, *dth, *dv).unwrap();
    }
    let s = start.elapsed().as_secs_f64();
    std::hint::black_box(&m.pva);
    n as f64 / s
}

/// Runs a command, polling its VmHWM (peak RSS since exec; `getrusage` would also count the
/// forked copy of this process before exec). Returns (wall s, peak RSS kB).
fn run_measured(c: &mut Command) -> (f64, u64) {
    let start = Instant::now();
    let mut child = c.spawn().unwrap();
    let status_path = format!("/proc/{}/status", child.id());
    let mut hwm = 0u64;
    loop {
        if let Ok(s) = std::fs::read_to_string(&status_path) {
            if let Some(l) = s.lines().find(|l| l.starts_with("VmHWM:")) {
                hwm = hwm.max(l.split_whitespace().nth(1).and_then(|x| x.parse().ok()).unwrap_or(0));
            }
        }
        if let Some(st) = child.try_wait().unwrap() {
            assert!(st.success(), "{c:?}: {st}");
            return (start.elapsed().as_secs_f64(), hwm);
        }
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
}

/// The simulator on a bundled scenario stretched to `seconds`: (IMU samples/s with MCAP
/// writing to a file, IMU samples/s of one IMU's exact-increment generator and error model
/// alone).
fn simulate(scenario: &str, seconds: f64) -> (f64, f64) {
    use rinspipe::sim::scenario::{simulate, Scenario};
    // The pipeline loader separates a scenario from the pipeline sections a file may carry.
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("sample-data").join(scenario);
    let mut s: Scenario = rinspipe::pipeline::load(Some(&path), &[]).unwrap().scenario.unwrap();
    s.duration_s = seconds;
    // Into a file as the verb writes it (past the page cache): writing into memory would count
    // the allocator's page faults on this VM, not the simulator.
    let dir = tempfile::tempdir().unwrap();
    let mut f = std::fs::File::create(dir.path().join("sim.mcap")).unwrap();
    let start = Instant::now();
    let (_, rep) = simulate(&s, rinspipe::dataset::direct::DirectWriter::new(&mut f).unwrap()).unwrap();
    let full = start.elapsed().as_secs_f64();
    let n: u64 = rep.imu_samples.values().sum();
    // Generator only: one system's truth → exact increments → error model.
    use nalgebra::UnitQuaternion;
    use rinspipe::nav::earth::EarthModel;
    use rinspipe::sim::errors::ImuErrorModel;
    use rinspipe::sim::schedule::Schedule;
    use rinspipe::sim::truth::{ImuTruth, TruthStart};
    let sys = &s.systems["a"];
    let start = TruthStart { earth: EarthModel::default(), lat: 0.5, lon: 2.0, h: 0.0, t0_ns: 0 };
    let mut g = ImuTruth::new(
        &start,
        s.motion.clone(),
        Vector3::zeros(),
        UnitQuaternion::identity(),
        Some(Schedule::new(&sys.turntable).unwrap()),
    );
    let mut e = ImuErrorModel::new(&sys.errors, 1);
    let k = (seconds * 200.0) as i64;
    let start = Instant::now();
    for i in 1..=k {
        let (a, b) = g.next(i * 5_000_000, 0).unwrap();
        std::hint::black_box(e.apply(a, b, 0.005));
    }
    let gen = start.elapsed().as_secs_f64();
    (n as f64 / full, k as f64 / gen)
}

fn main() {
    if std::env::args().any(|a| a == "--list") {
        return;
    }
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    for (scenario, what, seconds) in [
        ("dual-rins-sample.toml", "sample scenario, sailing with sway, 10 min", 600.0),
        ("paper-typical-static.toml", "paper scenario, static, 1 h", 3600.0),
    ] {
        // Best of three: the VM's speed varies between runs.
        let (with_mcap, generator) =
            (0..3).map(|_| simulate(scenario, seconds)).fold((0.0f64, 0.0f64), |(a, b), (x, y)| (a.max(x), b.max(y)));
        println!(
            "simulate ({what}, two systems): {:.2} M IMU samples/s including MCAP writing to a file = {:.2} M per core on {cores} cores (truth threads, generator, writer, compression); one IMU's exact increments + error model alone {:.2} M samples/s (one core)",
            with_mcap / 1e6,
            with_mcap / 1e6 / cores as f64,
            generator / 1e6
        );
    }
    let n = 20_000_000;
    let mut best = 0.0f64;
    for _ in 0..3 {
        best = best.max(kernel(n));
    }
    println!("mechanization kernel: {:.1} M samples/s (best of 3 × {n} steps, one core)", best / 1e6);

    // Replay end to end on the ingest benchmark's 10 M-message log (generated by `cargo bench
    // --bench ingest`), ingested once.
    let bin = env!("CARGO_BIN_EXE_rinspipe");
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/bench-data");
    let log = dir.join("demo-10000000.mcap");
    if !log.exists() {
        println!("replay: skipped ({} missing: run `cargo bench --bench ingest` first)", log.display());
        return;
    }
    let ds = dir.join("ds-10000000");
    if !ds.join("ingest.json").exists() {
        let st = Command::new(bin)
            .args(["-q", "--no-progress", "ingest"])
            .arg(&log)
            .arg("--out")
            .arg(&ds)
            .arg("--if-exists")
            .arg("overwrite")
            .status()
            .unwrap();
        assert!(st.success());
    }
    let rep: serde_json::Value = serde_json::from_slice(&std::fs::read(ds.join("ingest.json")).unwrap()).unwrap();
    let imu = rep["streams"].as_array().unwrap().iter().find(|s| s["table"] == "imu_a").unwrap();
    let (rows, t0) = (imu["rows"].as_u64().unwrap(), imu["series"]["first_t_ns"].as_i64().unwrap());
    let cfg = dir.join("replay-bench.toml");
    std::fs::write(
        &cfg,
        format!("[replay]\nsystem = \"a\"\nvertical = {{ mode = \"hold\", height_m = 0.0 }}\n[replay.initial]\nt_ns = {t0}\nlat_deg = 30.0\nlon_deg = 114.0\nheading_deg = 45.0\n[replay.output]\nperiod_s = 1.0\n"),
    )
    .unwrap();
    let out = dir.join("nav-bench.parquet");
    let mut walls = Vec::new();
    let mut rss = 0;
    for _ in 0..3 {
        let (w, r) = run_measured(
            Command::new(bin)
                .args(["-q", "--no-progress", "replay"])
                .arg(&ds)
                .arg("--config")
                .arg(&cfg)
                .arg("--out")
                .arg(&out)
                .args(["--if-exists", "overwrite"]),
        );
        walls.push(w);
        rss = rss.max(r);
    }
    walls.sort_by(f64::total_cmp);
    println!(
        "replay end to end: {rows} samples (imu_a of the 10 M-message log, {:.1} h at 200 Hz): best {:.2} s = {:.1} M samples/s, median {:.2} s = {:.1} M samples/s, peak RSS {:.0} MB",
        rows as f64 / 200.0 / 3600.0,
        walls[0],
        rows as f64 / walls[0] / 1e6,
        walls[1],
        rows as f64 / walls[1] / 1e6,
        rss as f64 / 1024.0
    );
}
