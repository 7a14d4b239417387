//! The binary: exit codes, stdout/stderr, `inspect`, `--if-exists`.

use std::process::Command;

use crate::fixtures;

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_rinspipe"));
    c.env("NO_COLOR", "1").arg("--no-progress");
    c
}

fn run(args: &[&str]) -> (i32, String, String) {
    let o = bin().args(args).output().unwrap();
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stdout).into(),
        String::from_utf8_lossy(&o.stderr).into(),
    )
}

#[test]
fn exit_codes_follow_the_convention() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("ok");
    let good = fixtures::path("good.mcap");
    let (code, _, err) = run(&["ingest", good.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("nothing lost"), "{err}");
    assert!(out.join("ingest.json").exists());
    // The same output again: refused (usage), skipped, or overwritten.
    let (code, _, err) = run(&["ingest", good.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("--if-exists"), "{err}");
    let (code, _, _) = run(&["ingest", good.to_str().unwrap(), "--out", out.to_str().unwrap(), "--if-exists", "skip"]);
    assert_eq!(code, 0);
    // Data loss: 3, with the reason on stderr.
    let bad = fixtures::path("bad_chunk_crc.mcap");
    let (code, _, err) = run(&["ingest", bad.to_str().unwrap(), "--out", d.path().join("bad").to_str().unwrap()]);
    assert_eq!(code, 3, "{err}");
    assert!(err.contains("DATA LOSS") && err.contains("bad_chunk_crc"), "{err}");
    // Unreadable input: 1, naming the file.
    let empty = fixtures::path("empty.mcap");
    let (code, _, err) = run(&["ingest", empty.to_str().unwrap(), "--out", d.path().join("e").to_str().unwrap()]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("empty.mcap: empty file"), "{err}");
    // Usage and config errors: 2.
    let (code, _, _) = run(&["ingest", "--bogus"]);
    assert_eq!(code, 2);
    let cfg = d.path().join("bad.toml");
    std::fs::write(&cfg, "[ingest]\nreorder_windw = 5\n").unwrap();
    let (code, _, err) = run(&[
        "ingest",
        good.to_str().unwrap(),
        "--out",
        d.path().join("c").to_str().unwrap(),
        "--config",
        cfg.to_str().unwrap(),
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("reorder_windw"), "the unknown key is named: {err}");
}

#[test]
fn json_report_goes_to_stdout_only() {
    let d = tempfile::tempdir().unwrap();
    let good = fixtures::path("good.mcap");
    let (code, out, _) =
        run(&["ingest", good.to_str().unwrap(), "--out", d.path().join("j").to_str().unwrap(), "--format-out", "json"]);
    assert_eq!(code, 0);
    let v: serde_json::Value = serde_json::from_str(&out).expect("stdout is the JSON report");
    assert_eq!(v["exit_code"], 0);
}

#[test]
fn inspect_summarises_logs_and_datasets() {
    let good = fixtures::path("good.mcap");
    let (code, out, _) = run(&["inspect", good.to_str().unwrap(), "--format", "json"]);
    assert_eq!(code, 0);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let ch = v["channels"].as_array().unwrap();
    let imu = ch.iter().find(|c| c["topic"] == "/rins_a/imu").unwrap();
    assert_eq!(imu["messages"], 200);
    assert!((imu["mean_rate_hz"].as_f64().unwrap() - 200.0).abs() < 1e-6);
    assert_eq!(v["has_summary"], true);
    let (code, out, _) = run(&["inspect", fixtures::path("gaps.mcap").to_str().unwrap()]);
    assert_eq!(code, 0);
    assert!(out.contains("gaps 2 (5 missing)"), "{out}");
    let (code, out, _) = run(&["inspect", fixtures::path("truncated_mid_chunk.mcap").to_str().unwrap()]);
    assert_eq!(code, 0);
    assert!(out.contains("damaged: bytes") && out.contains("truncated_chunk"), "{out}");
    // A dataset.
    let d = tempfile::tempdir().unwrap();
    let ds = d.path().join("ds");
    run(&["ingest", good.to_str().unwrap(), "--out", ds.to_str().unwrap()]);
    let (code, out, _) = run(&["inspect", ds.to_str().unwrap(), "--format", "json"]);
    assert_eq!(code, 0);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["tables"].as_array().unwrap().len(), 7);
    let (code, out, _) = run(&["inspect", ds.to_str().unwrap()]);
    assert_eq!(code, 0);
    assert!(out.contains("imu_a.parquet") && out.contains("200 rows"), "{out}");
    assert!(v["tables"].as_array().unwrap().iter().all(|t| t["manifest"] == "ok"), "{}", v["tables"]);
    // A table the manifest does not vouch for (B's turntable table copied over A's IMU table):
    // shown, then exit 2.
    std::fs::copy(ds.join("turntable_b.parquet"), ds.join("imu_a.parquet")).unwrap();
    let (code, out, err) = run(&["inspect", ds.to_str().unwrap()]);
    assert_eq!(code, 2, "{err}");
    assert!(out.contains("manifest: ") && err.contains("imu_a.parquet"), "{out}\n{err}");
    // A manifest that does not parse is named with its key, and nothing is vouched for.
    let m = ds.join("ingest.json");
    let mut j: serde_json::Value = serde_json::from_slice(&std::fs::read(&m).unwrap()).unwrap();
    j["log_metadata"]["imu_rate_hz.a"] = "fast".into();
    std::fs::write(&m, j.to_string()).unwrap();
    let (code, out, _) = run(&["inspect", ds.to_str().unwrap()]);
    assert_eq!(code, 2);
    assert!(
        out.contains("manifest:    ") && out.contains("key `log_metadata`") && out.contains("imu_rate_hz.a"),
        "{out}"
    );
}

#[test]
fn ctrl_c_leaves_no_file_behind() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("long.mcap");
    let scenario = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("sample-data/paper-typical-static.toml");
    let mut child = bin()
        .args(["simulate", scenario.to_str().unwrap(), "--duration-s", "36000", "--out", out.to_str().unwrap()])
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // Wait until the temporary is being written, then interrupt.
    let t = std::time::Instant::now();
    while std::fs::read_dir(d.path()).unwrap().count() == 0 && t.elapsed().as_secs() < 30 {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 1, "the temporary exists while writing");
    std::thread::sleep(std::time::Duration::from_millis(200));
    // SAFETY: plain kill(2) of our own child.
    unsafe {
        libc::kill(child.id() as libc::pid_t, libc::SIGINT);
    }
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(130), "{status:?}");
    let left: Vec<_> = std::fs::read_dir(d.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert!(left.is_empty(), "left behind: {left:?}");
}

#[test]
fn log_file_keeps_json_lines_at_debug_level() {
    let d = tempfile::tempdir().unwrap();
    let log = d.path().join("run.jsonl");
    let out = d.path().join("run");
    let (code, _, err) = run(&["-q", "--log-file", log.to_str().unwrap(), "run", "--out", out.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    let text = std::fs::read_to_string(&log).unwrap();
    let lines: Vec<serde_json::Value> = text.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert!(!lines.is_empty(), "quiet on stderr, full detail in the file");
    assert!(lines.iter().all(|l| l["level"].is_string() && l["fields"]["message"].is_string()));
    assert!(lines.iter().any(|l| l["fields"]["message"].as_str().unwrap().contains("replay joint")));
    assert!(err.is_empty(), "-q: {err}");
}

/// Config values ingest computes with that would divide by zero or overflow (issue 13: a zero
/// or NaN `clock_window_s` panicked): refused before anything is read, exit 2, the key named —
/// from a config file, from the environment, and in a pipeline config before it simulates.
#[test]
fn degenerate_ingest_values_are_refused_naming_the_key() {
    let d = tempfile::tempdir().unwrap();
    let good = fixtures::path("good.mcap");
    let out = d.path().join("ds");
    let cfg = d.path().join("c.toml");
    for (toml, key) in [
        ("clock_window_s = 0.0", "ingest.clock_window_s"),
        ("clock_window_s = nan", "ingest.clock_window_s"),
        ("clock_max_lag_s = -1.0", "ingest.clock_max_lag_s"),
        ("segment_gap_samples = 0", "ingest.segment_gap_samples"),
        ("imu = { gravity_window_s = inf }", "ingest.imu.gravity_window_s"),
        ("turntable = { jump_rad = 0.0 }", "ingest.turntable.jump_rad"),
        ("start_ns = 10\nend_ns = 5", "ingest.start_ns"),
    ] {
        std::fs::write(&cfg, format!("[ingest]\n{toml}\n")).unwrap();
        let (code, _, err) =
            run(&["ingest", good.to_str().unwrap(), "--out", out.to_str().unwrap(), "--config", cfg.to_str().unwrap()]);
        assert_eq!(code, 2, "{toml}: {err}");
        assert!(err.contains(key), "{toml}: {err}");
        assert!(!out.exists(), "{toml}: nothing may be written");
    }
    let o = bin()
        .env("RINSPIPE_INGEST__CLOCK_WINDOW_S", "0")
        .args(["ingest", good.to_str().unwrap(), "--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("ingest.clock_window_s"), "{err}");
    // The pipeline checks its whole plan first: no log is simulated.
    let run_cfg = d.path().join("run.toml");
    let scenario = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("sample-data/dual-rins-sample.toml");
    std::fs::write(
        &run_cfg,
        format!("[run]\nscenario = {:?}\nout = {:?}\n[ingest]\nclock_window_s = 0.0\n", scenario, d.path().join("r")),
    )
    .unwrap();
    let (code, _, err) = run(&["run", run_cfg.to_str().unwrap()]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("ingest.clock_window_s") && !d.path().join("r").exists(), "{err}");
}

/// `dataset::unit`: a dataset is replaced whole, skipped only for the same job, written by one
/// process at a time, and never written over other files.
#[test]
fn a_dataset_is_one_unit_replaced_whole_skipped_only_for_the_same_job_and_locked() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("ds");
    let o = out.to_str().unwrap();
    let good = fixtures::path("good.mcap");
    let psins = crate::util::shared_data().join("psins-lasergyro/lasergyro.imu");
    let (code, _, err) = run(&["ingest", good.to_str().unwrap(), "--out", o]);
    assert_eq!(code, 0, "{err}");
    assert!(out.join("imu_b.parquet").exists() && out.join("turntable_b.parquet").exists());
    // skip with another input: refused, naming both.
    let (code, _, err) = run(&["ingest", psins.to_str().unwrap(), "--out", o, "--if-exists", "skip"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("other inputs") && err.contains("good.mcap") && err.contains("lasergyro.imu"), "{err}");
    // skip with the same input and other options: refused.
    let (code, _, err) =
        run(&["ingest", good.to_str().unwrap(), "--out", o, "--if-exists", "skip", "--reorder-window", "7"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("other options"), "{err}");
    // A second writer while one holds the dataset's lock: refused before anything is read.
    let lock = rinspipe::dataset::unit::WriteLock::acquire(&out).unwrap();
    let (code, _, err) = run(&["ingest", psins.to_str().unwrap(), "--out", o, "--if-exists", "overwrite"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("another process is writing"), "{err}");
    assert!(out.join("imu_b.parquet").exists(), "the dataset is untouched");
    drop(lock);
    // overwrite with a one-system log: the whole two-system dataset goes, no stale imu_b.
    let (code, _, err) = run(&["ingest", psins.to_str().unwrap(), "--out", o, "--if-exists", "overwrite"]);
    assert_eq!(code, 0, "{err}");
    let mut names: Vec<String> =
        std::fs::read_dir(&out).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    names.sort();
    assert_eq!(names, ["imu_a.parquet", "ingest.json", "qc_events.parquet", "rejected.parquet"], "{names:?}");
    let m: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("ingest.json")).unwrap()).unwrap();
    let paths: Vec<&str> = m["outputs"].as_array().unwrap().iter().map(|t| t["path"].as_str().unwrap()).collect();
    assert!(paths.iter().all(|p| p.starts_with(o)), "the manifest names the final paths: {paths:?}");
    // Nothing left beside it but the lock file; the same job is skipped.
    let beside: Vec<String> =
        std::fs::read_dir(d.path()).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    assert_eq!(beside.len(), 2, "{beside:?}");
    let (code, _, err) = run(&["ingest", psins.to_str().unwrap(), "--out", o, "--if-exists", "skip"]);
    assert_eq!(code, 0, "{err}");
    // A directory with other files is not a dataset to replace.
    let other = d.path().join("notes");
    std::fs::create_dir(&other).unwrap();
    std::fs::write(other.join("thesis.tex"), "").unwrap();
    let (code, _, err) = run(&["ingest", good.to_str().unwrap(), "--out", other.to_str().unwrap()]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("thesis.tex") && other.join("thesis.tex").exists(), "{err}");
}

/// Every mode's configuration is checked before any mode writes: a joint mode that cannot run
/// (no initial time) stops the invocation before single-a writes its table (it used to be
/// written, then exit 2).
#[test]
fn replay_checks_every_mode_before_writing_any() {
    let d = tempfile::tempdir().unwrap();
    let ds = d.path().join("ds");
    let (code, _, err) = run(&["ingest", fixtures::path("good.mcap").to_str().unwrap(), "--out", ds.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    let out = d.path().join("nav");
    let (code, _, err) =
        run(&["replay", ds.to_str().unwrap(), "--modes", "single-a,joint", "--out", out.to_str().unwrap()]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("joint replay needs replay.initial.t_ns") && err.contains("nothing was written"), "{err}");
    let written: Vec<_> = std::fs::read_dir(&out).map(|r| r.filter_map(|e| e.ok()).collect()).unwrap_or_default();
    assert!(written.is_empty(), "{written:?}");
    // The single mode alone runs.
    let (code, _, err) = run(&["replay", ds.to_str().unwrap(), "--modes", "single-a", "--out", out.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    assert!(out.join("nav_single-a.parquet").exists());
}
