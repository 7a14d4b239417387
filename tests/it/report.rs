//! `run`, `report`, `study` and `config show` through the binary: the README's main job on the
//! bundled sample, report tables against the spec, plots, run.json, re-runs, bad inputs, the
//! ensemble of a small study, and the report files in pyarrow, polars and DuckDB.

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::tables::check_against_spec;
use crate::util::*;

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_rinspipe"));
    c.env("NO_COLOR", "1").arg("--no-progress");
    c
}

fn run_env(args: &[&str], env: &[(&str, &str)]) -> (i32, String, String) {
    let mut c = bin();
    for (k, v) in env {
        c.env(k, v);
    }
    let o = c.args(args).output().unwrap();
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stdout).into(),
        String::from_utf8_lossy(&o.stderr).into(),
    )
}

fn run(args: &[&str]) -> (i32, String, String) {
    run_env(args, &[])
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// `rinspipe run` with no config (the bundled sample) into `out`.
fn sample_run(out: &Path) {
    let (code, stdout, err) = run(&["run", "--out", s(out)]);
    assert_eq!(code, 0, "{err}");
    for m in ["single-a", "single-b", "joint"] {
        assert!(stdout.contains(&format!("| {m} |")), "{stdout}");
    }
}

fn sha(p: &Path) -> String {
    rinspipe::dataset::file_sha256(p).unwrap().1
}

#[test]
fn run_on_the_bundled_sample_writes_tables_plots_and_run_json_last() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("run");
    sample_run(&out);
    let rj: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("run.json")).unwrap()).unwrap();
    assert_eq!(rj["exit_code"], 0);
    let stages: Vec<&str> = rj["stages"].as_array().unwrap().iter().map(|s| s["stage"].as_str().unwrap()).collect();
    assert_eq!(stages, ["ingest", "replay single-a", "replay single-b", "replay joint", "report"]);
    assert_eq!(rj["summary"].as_array().unwrap().len(), 3);
    // run.json is the newest file of the run.
    let newest = |dir: &Path| -> std::time::SystemTime {
        let mut t = std::time::UNIX_EPOCH;
        let mut stack = vec![dir.to_path_buf()];
        while let Some(p) = stack.pop() {
            for e in std::fs::read_dir(&p).unwrap() {
                let e = e.unwrap();
                if e.file_type().unwrap().is_dir() {
                    stack.push(e.path());
                } else if e.file_name() != "run.json" {
                    t = t.max(e.metadata().unwrap().modified().unwrap());
                }
            }
        }
        t
    };
    assert!(std::fs::metadata(out.join("run.json")).unwrap().modified().unwrap() >= newest(&out));

    let rep = out.join("report");
    for t in ["timeseries", "summary", "windows"] {
        let prov = check_against_spec(&rep.join(format!("{t}.parquet")), "report");
        assert_eq!(prov["table"], t);
    }
    for n in ["nav_single-a", "nav_single-b", "nav_joint"] {
        let prov = check_against_spec(&out.join(format!("{n}.parquet")), "replay");
        assert_eq!(prov["dataset_inputs"][0]["sha256"].as_str().unwrap().len(), 64, "{n}");
    }
    // The summary agrees with the time series it summarises.
    let ts = read_table(&rep.join("timeseries.parquet"));
    let sm = read_table(&rep.join("summary.parquet"));
    let (modes, radial) = (col_str(&ts, "mode"), col_f64(&ts, "radial_err_nmi"));
    let (smodes, smax) = (col_str(&sm, "mode"), col_f64(&sm, "max_radial_nmi"));
    assert_eq!(smodes, ["single-a", "single-b", "joint"]);
    for (m, mx) in smodes.iter().zip(&smax) {
        let rows: Vec<f64> = modes.iter().zip(&radial).filter(|(a, _)| *a == m).map(|(_, r)| *r).collect();
        // 2 min at 1 Hz, both ends; B samples 2.2 ms after A's grid, so its last epoch has no sample.
        assert_eq!(rows.len(), if m == "single-b" { 120 } else { 121 }, "{m}");
        assert_eq!(rows.iter().cloned().fold(0.0, f64::max), *mx, "{m}");
        // A 2-minute run with typical sensor errors: metres, not zero and not miles.
        assert!(*mx > 1e-4 && *mx < 0.05, "{m}: {mx}");
    }
    let imp = col_f64(&sm, "improvement_ratio");
    assert_eq!(imp[0], 1.0);
    // Plots.
    for p in ["radial_error", "north_east_error", "heading_error", "turntable_schedules"] {
        let png = std::fs::read(rep.join("plots").join(format!("{p}.png"))).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n", "{p}");
        assert!(png.len() > 20_000, "{p}: {} bytes", png.len());
        let svg = std::fs::read_to_string(rep.join("plots").join(format!("{p}.svg"))).unwrap();
        assert!(svg.contains("<svg") && svg.contains("joint"), "{p}");
    }
    // `replay --modes` gives the same navigation as the run's replays.
    let modes_out = d.path().join("modes");
    let cfg = Path::new(env!("CARGO_MANIFEST_DIR")).join("sample-data/sample-run.toml");
    let (code, _, err) = run(&[
        "replay",
        s(&out.join("dataset")),
        "--config",
        s(&cfg),
        "--modes",
        "single-b,joint",
        "--out",
        s(&modes_out),
    ]);
    assert_eq!(code, 0, "{err}");
    for m in ["single-b", "joint"] {
        let (a, b) = (
            read_table(&out.join(format!("nav_{m}.parquet"))),
            read_table(&modes_out.join(format!("nav_{m}.parquet"))),
        );
        for c in ["lat_deg", "lon_deg", "heading_deg"] {
            assert_eq!(col_f64(&a, c), col_f64(&b, c), "{m} {c}");
        }
        assert_eq!(col_str(&a, "active_system"), col_str(&b, "active_system"));
    }
    assert!(modes_out.join("nav_joint.handovers.parquet").exists());
    let md = std::fs::read_to_string(rep.join("report.md")).unwrap();
    assert!(md.contains("| joint |") && md.contains("plots/radial_error.png"), "{md}");

    // Re-runs: error by default, skip with the same fingerprint, overwrite gives identical bytes.
    let (code, _, err) = run(&["run", "--out", s(&out)]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("--if-exists"), "{err}");
    let (code, _, err) = run(&["run", "--out", s(&out), "--if-exists", "skip"]);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("skipped"), "{err}");
    let (code, _, err) = run(&["run", "--out", s(&out), "--if-exists", "skip", "--modes", "joint"]);
    assert_eq!(code, 2, "another config is not skipped: {err}");
    let files: Vec<PathBuf> = [
        "report/timeseries.parquet",
        "report/summary.parquet",
        "report/windows.parquet",
        "report/report.md",
        "report/plots/radial_error.svg",
        "report/plots/radial_error.png",
        "nav_joint.parquet",
        "nav_single-b.parquet",
        "dataset/imu_b.parquet",
    ]
    .iter()
    .map(|f| out.join(f))
    .collect();
    let before: Vec<String> = files.iter().map(|f| sha(f)).collect();
    let (code, _, err) = run(&["run", "--out", s(&out), "--if-exists", "overwrite"]);
    assert_eq!(code, 0, "{err}");
    let after: Vec<String> = files.iter().map(|f| sha(f)).collect();
    assert_eq!(before, after, "identical inputs and config give byte-identical outputs");
}

#[test]
fn dry_run_validates_and_writes_nothing() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("never");
    let (code, stdout, err) = run(&["run", "--out", s(&out), "--dry-run"]);
    assert_eq!(code, 0, "{err}");
    let plan: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(plan["navs"].as_array().unwrap().len(), 3);
    assert!(!out.exists());
    let cfg = d.path().join("bad.toml");
    std::fs::write(&cfg, "[run]\nlogs = [\"missing.mcap\"]\n").unwrap();
    let (code, _, err) = run(&["run", s(&cfg), "--out", s(&out), "--dry-run"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("missing.mcap"), "{err}");
    assert!(!out.exists());
}

#[test]
fn report_refuses_inputs_that_do_not_belong_together() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("run");
    sample_run(&out);
    let nav = out.join("nav_single-a.parquet");
    // A nav table of another dataset.
    let other = d.path().join("other");
    let good = crate::fixtures::path("good.mcap");
    assert_eq!(run(&["ingest", s(&good), "--out", s(&other)]).0, 0);
    let (code, _, err) = run(&["report", s(&nav), "--reference", s(&other), "--out", s(&d.path().join("r1"))]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("another dataset"), "{err}");
    // A reference with no overlap in time: the same log, ingested as two disjoint time ranges.
    let t0 = col_i64(&read_table(&out.join("dataset/truth.parquet")), "t_ns")[0];
    let (first, last) = (d.path().join("first"), d.path().join("last"));
    let log = Path::new(env!("CARGO_MANIFEST_DIR")).join("sample-data/dual-rins-sample.mcap");
    let end = (t0 + 30_000_000_000).to_string();
    let start = (t0 + 60_000_000_000).to_string();
    assert_eq!(run(&["ingest", s(&log), "--out", s(&first), "--end-ns", &end]).0, 0);
    assert_eq!(run(&["ingest", s(&log), "--out", s(&last), "--start-ns", &start]).0, 0);
    let cfg = Path::new(env!("CARGO_MANIFEST_DIR")).join("sample-data/sample-run.toml");
    let nav_first = d.path().join("nav_first.parquet");
    let (code, _, err) = run(&["replay", s(&first), "--config", s(&cfg), "--out", s(&nav_first)]);
    assert_eq!(code, 0, "{err}");
    let (code, _, err) = run(&["report", s(&nav_first), "--reference", s(&last), "--out", s(&d.path().join("r2"))]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("no overlap in time"), "{err}");
    // The matching pair works.
    let (code, stdout, err) =
        run(&["report", s(&nav_first), "--reference", s(&first), "--out", s(&d.path().join("r3"))]);
    assert_eq!(code, 0, "{err}");
    assert!(stdout.contains("| single-a |"), "{stdout}");
    // A config with an unknown key.
    let bad = d.path().join("bad.toml");
    std::fs::write(&bad, "[report]\nwindow = 3\n").unwrap();
    let (code, _, err) = run(&[
        "report",
        s(&nav),
        "--reference",
        s(&out.join("dataset")),
        "--out",
        s(&d.path().join("r4")),
        "--config",
        s(&bad),
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("report.window") && err.contains("unknown field"), "{err}");
    // A truth table the manifest does not vouch for (another ingest's copied in): refused,
    // naming it.
    std::fs::copy(last.join("truth.parquet"), first.join("truth.parquet")).unwrap();
    let (code, _, err) = run(&["report", s(&nav_first), "--reference", s(&first), "--out", s(&d.path().join("r5"))]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("truth.parquet") && err.contains("where ingest.json records"), "{err}");
    for r in ["r1", "r2", "r4", "r5"] {
        assert!(!d.path().join(r).join("summary.parquet").exists(), "{r}: nothing written on error");
    }
}

#[test]
fn config_show_prints_the_layered_config() {
    let d = tempfile::tempdir().unwrap();
    let cfg = d.path().join("c.toml");
    std::fs::write(&cfg, "[report]\nwindow_h = 6.0\n[replay.output]\nperiod_s = 60.0\n").unwrap();
    let (code, stdout, err) = run_env(&["config", "show", s(&cfg)], &[("RINSPIPE_REPLAY__OUTPUT__PERIOD_S", "10")]);
    assert_eq!(code, 0, "{err}");
    assert!(stdout.contains("window_h = 6.0"), "{stdout}");
    assert!(stdout.contains("period_s = 10.0"), "environment beats file: {stdout}");
    assert!(stdout.contains("environment: replay.output.period_s"), "{stdout}");
    let (code, _, err) = run_env(&["config", "show", s(&cfg)], &[("RINSPIPE_REPORT__NO_SUCH_KEY", "1")]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("no_such_key"), "{err}");
    // The shown config is itself a valid config.
    let shown = d.path().join("shown.toml");
    let (_, stdout, _) = run(&["config", "show"]);
    std::fs::write(&shown, stdout).unwrap();
    assert_eq!(run(&["config", "show", s(&shown)]).0, 0);
}

/// A short study: the sample scenario for 20 s, three seeds, two at a time.
fn small_study(dir: &Path) -> PathBuf {
    let scenario =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("sample-data/dual-rins-sample.toml"))
            .unwrap();
    let cfg = dir.join("study.toml");
    let text = scenario.replace("duration_s = 120.0", "duration_s = 20.0")
        + "\n[study]\nseeds = 3\njobs = 2\n[replay]\nvertical = { mode = \"hold\", height_m = 0.0 }\n[replay.initial]\nsource = \"truth\"\n[report]\nensemble_period_s = 5.0\n";
    std::fs::write(&cfg, text).unwrap();
    cfg
}

/// A seed-run that fails after ingest (here its replay: no reference fix at the asked start)
/// leaves no simulated log behind when it does not keep it: the log goes as soon as ingest is
/// done with it (a 72 h log is 10.5 GB; three seeds of a study once failed on a full disk after
/// the first one's was left).
#[test]
fn a_failed_seed_run_leaves_no_simulated_log_behind() {
    let d = tempfile::tempdir().unwrap();
    let cfg = small_study(d.path());
    let text = std::fs::read_to_string(&cfg).unwrap().replace(
        "[replay.initial]\nsource = \"truth\"",
        "[replay.initial]\nsource = \"reference\"\nt_ns = 9000000000000000000",
    );
    std::fs::write(&cfg, text).unwrap();
    let out = d.path().join("study");
    let (code, _, err) = run(&["study", s(&cfg), "--out", s(&out), "--seeds", "1"]);
    assert_ne!(code, 0, "the replay cannot start: {err}");
    let seed = out.join("seed=1");
    assert!(seed.join("dataset").join("ingest.json").exists(), "ingest ran: {err}");
    assert!(!seed.join("log.mcap").exists(), "the transient log is gone: {err}");
}

#[test]
fn study_runs_seeds_in_parallel_and_reports_the_ensemble() {
    let d = tempfile::tempdir().unwrap();
    let cfg = small_study(d.path());
    let out = d.path().join("study");
    let (code, plans, err) = run(&["study", s(&cfg), "--out", s(&out), "--dry-run"]);
    assert_eq!(code, 0, "{err}");
    let plans: serde_json::Value = serde_json::from_str(&plans).unwrap();
    assert_eq!(plans.as_array().unwrap().len(), 3);
    assert!(plans[2]["out"].as_str().unwrap().ends_with("seed=3"));
    assert!(!out.exists(), "a dry run writes nothing");
    // With progress on (stderr not a terminal): a line at each seed-run finished.
    let o = Command::new(env!("CARGO_BIN_EXE_rinspipe"))
        .env("NO_COLOR", "1")
        .args(["study", s(&cfg), "--out", s(&out)])
        .output()
        .unwrap();
    let (stdout, err) = (String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert_eq!(o.status.code(), Some(0), "{err}");
    assert!(stdout.contains("| joint | max_radial_nmi | 3 |"), "{stdout}");
    for k in 1..=3 {
        assert!(err.contains(&format!("study: {k}/3 seed-runs finished")), "{err}");
    }
    assert!(err.contains("study: 3/3 seed-runs finished, 0 running"), "{err}");
    let sj: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("study.json")).unwrap()).unwrap();
    assert_eq!(sj["seeds"].as_array().unwrap().len(), 3);
    // What each seed-run removed, as it recorded it (its run.json, its entry, the study's union).
    let removed = serde_json::json!([
        "dataset/imu_a.parquet",
        "dataset/imu_b.parquet",
        "dataset/turntable_a.parquet",
        "dataset/turntable_b.parquet",
        "log.mcap"
    ]);
    assert_eq!(sj["removed_after_each_seed"], removed, "{}", sj["removed_after_each_seed"]);
    for (k, e) in sj["seeds"].as_array().unwrap().iter().enumerate() {
        let rj: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join(format!("seed={}/run.json", k + 1))).unwrap()).unwrap();
        assert_eq!((&e["removed"], &rj["removed"]), (&removed, &removed));
    }
    for k in 1..=3 {
        let seed = out.join(format!("seed={k}"));
        assert!(seed.join("run.json").exists() && seed.join("nav_joint.parquet").exists());
        assert!(!seed.join("log.mcap").exists(), "study.keep_logs = false removes the logs");
    }
    let rep = out.join("report");
    for t in ["summary", "windows", "ensemble", "ensemble_timeseries", "timeseries"] {
        check_against_spec(&rep.join(format!("{t}.parquet")), "report");
    }
    // The ensemble statistics are those of the per-seed summaries.
    let sm = read_table(&rep.join("summary.parquet"));
    let (runs, modes, mx) = (col_str(&sm, "run"), col_str(&sm, "mode"), col_f64(&sm, "max_radial_nmi"));
    assert_eq!(runs.iter().filter(|r| *r == "seed=2").count(), 3);
    let en = read_table(&rep.join("ensemble.parquet"));
    let (em, metric, mean, std, n) =
        (col_str(&en, "mode"), col_str(&en, "metric"), col_f64(&en, "mean"), col_f64(&en, "std"), col_i64(&en, "runs"));
    for mode in ["single-a", "single-b", "joint"] {
        let v: Vec<f64> = modes.iter().zip(&mx).filter(|(m, _)| *m == mode).map(|(_, x)| *x).collect();
        let (m, sd) = rinspipe::stats::mean_std(&v).unwrap();
        let i = (0..em.len()).find(|&i| em[i] == mode && metric[i] == "max_radial_nmi").unwrap();
        assert_eq!(n[i], 3);
        assert!(
            (mean[i] - m).abs() < 1e-12 && (std[i] - sd).abs() < 1e-12,
            "{mode}: {} {} vs {m} {sd}",
            mean[i],
            std[i]
        );
    }
    // Different seeds, different errors.
    let a: Vec<f64> = modes.iter().zip(&mx).filter(|(m, _)| *m == "single-a").map(|(_, x)| *x).collect();
    assert!(a[0] != a[1] && a[1] != a[2], "{a:?}");
    let et = read_table(&rep.join("ensemble_timeseries.parquet"));
    assert_eq!(col_i64(&et, "runs").iter().max(), Some(&3));
    for p in ["ensemble_radial_error.png", "ensemble_cep50.svg"] {
        assert!(rep.join("plots").join(p).exists(), "{p}");
    }
    // Re-running with skip keeps every seed and rebuilds the ensemble from the existing tables.
    let (code, stdout2, err) = run(&["study", s(&cfg), "--out", s(&out), "--if-exists", "skip"]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(stdout, stdout2);
    // Skipped seed-runs report what the runs that made them removed; a run.json from before
    // the record, what its settings remove.
    let sj2: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("study.json")).unwrap()).unwrap();
    assert_eq!(sj2["removed_after_each_seed"], removed);
    let rj_path = out.join("seed=2/run.json");
    let mut rj: serde_json::Value = serde_json::from_slice(&std::fs::read(&rj_path).unwrap()).unwrap();
    rj.as_object_mut().unwrap().remove("removed");
    std::fs::write(&rj_path, serde_json::to_vec_pretty(&rj).unwrap()).unwrap();
    let (code, _, err) = run(&["study", s(&cfg), "--out", s(&out), "--if-exists", "skip"]);
    assert_eq!(code, 0, "{err}");
    let sj2: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("study.json")).unwrap()).unwrap();
    assert_eq!(sj2["seeds"][1]["removed"], removed, "{}", sj2["seeds"][1]);
    // The fingerprint is what determines the outputs: keys set to their defaults, the direct
    // path (same tables) and the jobs do not make the seed-runs another job…
    let same = d.path().join("same.toml");
    let text = std::fs::read_to_string(&cfg).unwrap().replace(
        "[study]\nseeds = 3\njobs = 2\n",
        "[study]\nseeds = 3\njobs = 1\nlog = \"direct\"\n[joint]\nestimate = \"none\"\n",
    );
    std::fs::write(&same, text).unwrap();
    let (code, stdout3, err) = run(&["study", s(&same), "--out", s(&out), "--if-exists", "skip"]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(stdout, stdout3);
    let sj: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("study.json")).unwrap()).unwrap();
    assert!(sj["seeds"].as_array().unwrap().iter().all(|x| x["skipped"] == true), "{sj}");
    // …a key that changes them does, and the refusal comes before any work: a fourth seed is
    // not run and the earlier study.json stays.
    let other = d.path().join("other.toml");
    let text = std::fs::read_to_string(&cfg)
        .unwrap()
        .replace("[study]\nseeds = 3\n", "[study]\nseeds = 4\n")
        .replace("[report]\n", "[report]\nschedule_window_s = 7.0\n");
    std::fs::write(&other, text).unwrap();
    let (code, _, err) = run(&["study", s(&other), "--out", s(&out), "--if-exists", "skip"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("seed=1") && err.contains("another config"), "{err}");
    assert!(!out.join("seed=4").exists(), "nothing ran: {err}");
    assert!(out.join("study.json").exists());
}

const PY_READ_REPORT: &str = r#"
import sys, json, pyarrow.parquet as pq, polars as pl, duckdb
d = sys.argv[1]
out = {}
t = pq.read_table(f"{d}/summary.parquet")
out["pyarrow_types"] = {f.name: str(f.type) for f in t.schema}
out["pyarrow_max"] = t.column("max_radial_nmi").to_pylist()
out["pyarrow_md"] = json.loads(t.schema.metadata[b"rinspipe"])["stage"]
s = pl.read_parquet(f"{d}/summary.parquet")
out["polars_types"] = {k: str(v) for k, v in s.schema.items()}
out["polars_max"] = s["max_radial_nmi"].to_list()
ts = pl.scan_parquet(f"{d}/timeseries.parquet").group_by("mode").agg(pl.col("radial_err_nmi").max()).sort("mode").collect()
out["polars_ts_max"] = dict(zip(ts["mode"].to_list(), ts["radial_err_nmi"].to_list()))
con = duckdb.connect()
q = con.execute(f"SELECT mode, max(radial_err_nmi), count(*), count(heading_err_arcmin) FROM read_parquet('{d}/timeseries.parquet') GROUP BY mode ORDER BY mode").fetchall()
out["duckdb"] = [[r[0], r[1], r[2], r[3]] for r in q]
w = con.execute(f"SELECT typeof(window_start_h), typeof(epochs), typeof(mode) FROM read_parquet('{d}/windows.parquet') LIMIT 1").fetchall()
out["duckdb_window_types"] = list(w[0])
print(json.dumps(out))
"#;

#[test]
fn report_tables_load_in_pyarrow_polars_and_duckdb() {
    if !python_with("pyarrow, polars, duckdb", "pyarrow polars duckdb") {
        return;
    }
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("run");
    sample_run(&out);
    let rep = out.join("report");
    let o = Command::new("python3").arg("-c").arg(PY_READ_REPORT).arg(s(&rep)).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let ours = col_f64(&read_table(&rep.join("summary.parquet")), "max_radial_nmi");
    let as_f = |x: &serde_json::Value| x.as_array().unwrap().iter().map(|y| y.as_f64().unwrap()).collect::<Vec<_>>();
    assert_eq!(as_f(&v["pyarrow_max"]), ours);
    assert_eq!(as_f(&v["polars_max"]), ours);
    assert_eq!(v["pyarrow_md"], "report");
    assert_eq!(v["pyarrow_types"]["mode"], "string");
    assert_eq!(v["pyarrow_types"]["epochs"], "int64");
    assert_eq!(v["pyarrow_types"]["radial_72h_nmi"], "double");
    assert_eq!(v["polars_types"]["max_radial_nmi"], "Float64");
    assert_eq!(v["polars_types"]["mode"], "String");
    assert_eq!(v["polars_types"]["epochs"], "Int64");
    let modes = ["joint", "single-a", "single-b"];
    for (row, m) in v["duckdb"].as_array().unwrap().iter().zip(modes) {
        assert_eq!(row[0], m);
        let n = if m == "single-b" { 120 } else { 121 };
        assert_eq!(row[2], n);
        assert_eq!(row[3], n, "heading errors present (truth has attitude)");
        let i = ["single-a", "single-b", "joint"].iter().position(|x| *x == m).unwrap();
        assert_eq!(row[1].as_f64().unwrap(), ours[i]);
        assert_eq!(v["polars_ts_max"][m].as_f64().unwrap(), ours[i]);
    }
    assert_eq!(v["duckdb_window_types"], serde_json::json!(["DOUBLE", "BIGINT", "VARCHAR"]));
}

const PY_SWEEP: &str = r#"
import sys, json, duckdb
d = sys.argv[1]
con = duckdb.connect()
q = con.execute(f"SELECT variant, seed, mode, max_radial_nmi FROM read_parquet('{d}/variant=*/seed=*/report/summary.parquet', hive_partitioning=true) ORDER BY variant, seed, mode").fetchall()
t = con.execute(f"SELECT typeof(variant), typeof(seed) FROM read_parquet('{d}/variant=*/seed=*/report/summary.parquet', hive_partitioning=true) LIMIT 1").fetchall()
print(json.dumps({"rows": [list(r) for r in q], "types": list(t[0])}))
"#;

/// The sweep config of the tests below: `seconds` of the sample scenario, two variants (B's
/// z-gyro bias and both systems' slot length, zipped) × two seeds.
fn sweep_config(dir: &Path, seconds: f64) -> PathBuf {
    let cfg = small_study(dir);
    let text = std::fs::read_to_string(&cfg).unwrap().replace("duration_s = 20.0", &format!("duration_s = {seconds}")).replace(
        "[study]\nseeds = 3\njobs = 2\n",
        "[study]\nseeds = 2\njobs = 2\nsweep_mode = \"zip\"\n[study.sweep]\n\"systems.b.errors.gyro.bias\" = [[-0.003, -0.0024, 0.0], [-0.003, -0.0024, 0.01]]\n\"systems.*.turntable.slot_s\" = [60, 120]\n",
    );
    let cfg = dir.join("sweep.toml");
    std::fs::write(&cfg, text).unwrap();
    cfg
}

/// A table's rows (all columns), for comparing two outputs' data regardless of their
/// provenance (which names the output directory).
fn table_data(p: &Path) -> Vec<arrow_array::RecordBatch> {
    read_table(p)
}

/// `--executor slurm` against the one-node Slurm that `.ci/slurm-up` starts (issue 16): the
/// 10-minute sweep study (2 variants × 2 seeds) through sbatch — the array, then the gather job
/// — gives the same ensemble and sensitivity tables as `--executor local`. SKIPPED where no
/// Slurm is up (RINSPIPE_REQUIRE_SLURM=1, which `.ci/run` sets, makes that a failure).
#[test]
fn a_study_through_slurm_equals_the_local_one() {
    let up = std::process::Command::new("sinfo")
        .args(["-h", "-o", "%T"])
        .output()
        .map(|o| o.status.success() && String::from_utf8_lossy(&o.stdout).contains("idle"))
        .unwrap_or(false);
    if !up {
        assert!(
            std::env::var_os("RINSPIPE_REQUIRE_SLURM").is_none(),
            "RINSPIPE_REQUIRE_SLURM is set but no Slurm node is idle"
        );
        eprintln!("SKIPPED: no Slurm here (sinfo shows no idle node; .ci/slurm-up starts one as root)");
        return;
    }
    let d = tempfile::tempdir().unwrap();
    let cfg = sweep_config(d.path(), 600.0);
    let (local, slurm) = (d.path().join("local"), d.path().join("slurm"));
    // The dry run prints both scripts and submits nothing.
    let (code, stdout, err) = run(&["study", s(&cfg), "--out", s(&slurm), "--executor", "slurm", "--dry-run"]);
    assert_eq!(code, 0, "{err}");
    assert!(
        stdout.contains("#SBATCH --array=0-3\n")
            && stdout.contains("--gather")
            && stdout.contains("--task \"$SLURM_ARRAY_TASK_ID\""),
        "{stdout}"
    );
    assert!(!slurm.exists());
    let (code, stdout, err) = run(&["study", s(&cfg), "--out", s(&slurm), "--executor", "slurm"]);
    assert_eq!(code, 0, "{err}");
    let sub: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let gather = sub["gather_job"].as_str().unwrap().to_string();
    let (code, _, err) = run(&["study", s(&cfg), "--out", s(&local)]);
    assert_eq!(code, 0, "{err}");
    // The gather job ends the study.
    let t0 = std::time::Instant::now();
    while !slurm.join("study.json").exists() {
        let q = std::process::Command::new("squeue").args(["-h", "-j", &gather]).output().unwrap();
        let pending = !String::from_utf8_lossy(&q.stdout).trim().is_empty();
        assert!(
            pending || slurm.join("study.json").exists(),
            "the gather job {gather} ended without study.json: {:?}",
            std::fs::read_dir(slurm.join("slurm")).map(|r| r.flatten().map(|e| e.path()).collect::<Vec<_>>())
        );
        assert!(t0.elapsed().as_secs() < 900, "the Slurm study did not finish in 15 min");
        std::thread::sleep(std::time::Duration::from_millis(500));
    }
    let sj: serde_json::Value = serde_json::from_slice(&std::fs::read(slurm.join("study.json")).unwrap()).unwrap();
    assert_eq!(sj["executor"], "slurm");
    assert_eq!(sj["failed"], serde_json::json!([]), "{sj}");
    assert_eq!(sj["seeds"].as_array().unwrap().len(), 4);
    for t in [
        "report/sensitivity.parquet",
        "variant=slot_s-60__bias-1/report/ensemble.parquet",
        "variant=slot_s-120__bias-2/report/ensemble.parquet",
        "variant=slot_s-120__bias-2/report/summary.parquet",
    ] {
        assert_eq!(table_data(&slurm.join(t)), table_data(&local.join(t)), "{t}");
    }
    // The tasks' logs are where study.json's failures would point.
    let logs = std::fs::read_dir(slurm.join("slurm"))
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with("task-"))
        .count();
    assert_eq!(logs, 4);
}

/// `[study.sweep]` (issue 16): two variants (B's gyro bias on z, a wildcard over both systems'
/// slot length, zipped) × two seeds of the 20 s sample: the Hive-partitioned layout, each
/// variant's ensemble, the sensitivity table and plot, study.json; DuckDB reads the per-seed
/// summaries over the partitions.
#[test]
fn a_sweep_runs_each_variant_and_reports_the_sensitivity() {
    let d = tempfile::tempdir().unwrap();
    let cfg = sweep_config(d.path(), 20.0);
    let out = d.path().join("sweep");
    let (code, plans, err) = run(&["study", s(&cfg), "--out", s(&out), "--dry-run"]);
    assert_eq!(code, 0, "{err}");
    let plans: serde_json::Value = serde_json::from_str(&plans).unwrap();
    let outs: Vec<&str> = plans.as_array().unwrap().iter().map(|p| p["out"].as_str().unwrap()).collect();
    assert_eq!(outs.len(), 4);
    assert!(
        outs[0].ends_with("variant=slot_s-60__bias-1/seed=1") && outs[3].ends_with("variant=slot_s-120__bias-2/seed=2"),
        "{outs:?}"
    );
    let (code, stdout, err) = run(&["study", s(&cfg), "--out", s(&out)]);
    assert_eq!(code, 0, "{err}");
    assert!(stdout.contains("| slot_s-120__bias-2 |") && stdout.contains("| joint |"), "{stdout}");
    for v in ["slot_s-60__bias-1", "slot_s-120__bias-2"] {
        let vd = out.join(format!("variant={v}"));
        assert!(vd.join("report/ensemble.parquet").exists() && vd.join("seed=2/nav_joint.parquet").exists());
        let run_json: serde_json::Value =
            serde_json::from_slice(&std::fs::read(vd.join("seed=1/run.json")).unwrap()).unwrap();
        let slot = &run_json["config"]["scenario"]["systems"]["a"]["turntable"]["slot_s"];
        assert_eq!(slot.as_f64().unwrap(), if v.contains("-60") { 60.0 } else { 120.0 });
    }
    let rep = out.join("report");
    check_against_spec(&rep.join("sensitivity.parquet"), "report");
    let st = read_table(&rep.join("sensitivity.parquet"));
    let (var, mode, metric, n) =
        (col_str(&st, "variant"), col_str(&st, "mode"), col_str(&st, "metric"), col_i64(&st, "runs"));
    let en2 = read_table(&out.join("variant=slot_s-120__bias-2/report/ensemble.parquet"));
    assert_eq!(var.iter().filter(|v| *v == "slot_s-120__bias-2").count(), rows(&en2), "the variant's ensemble rows");
    assert!(rows(&en2) >= 3 * 4, "three modes, the metrics a 20 s run has");
    let i = (0..var.len())
        .find(|&i| var[i] == "slot_s-60__bias-1" && mode[i] == "joint" && metric[i] == "max_radial_nmi")
        .unwrap();
    assert_eq!(n[i], 2);
    // The sensitivity row is the variant's own ensemble row.
    let en = read_table(&out.join("variant=slot_s-60__bias-1/report/ensemble.parquet"));
    let k = (0..rows(&en))
        .find(|&k| col_str(&en, "mode")[k] == "joint" && col_str(&en, "metric")[k] == "max_radial_nmi")
        .unwrap();
    assert_eq!(col_f64(&st, "mean")[i], col_f64(&en, "mean")[k]);
    assert!(rep.join("plots/sensitivity.png").exists() && rep.join("report.md").exists());
    let sj: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("study.json")).unwrap()).unwrap();
    assert_eq!(sj["variants"].as_array().unwrap().len(), 2);
    assert_eq!(sj["variants"][1]["values"]["systems.*.turntable.slot_s"], 120);
    assert_eq!(sj["seeds"].as_array().unwrap().len(), 4);
    // One seed per variant: the sensitivity table still has the variants' figures (σ none).
    let one = d.path().join("one");
    let (code, _, err) = run(&["study", s(&cfg), "--out", s(&one), "--seeds", "1"]);
    assert_eq!(code, 0, "{err}");
    let t1 = read_table(&one.join("report/sensitivity.parquet"));
    assert!(rows(&t1) >= 2 * 3 * 4 && col_i64(&t1, "runs").iter().all(|&n| n == 1), "{} rows", rows(&t1));
    // The gather step (the Slurm gather job) over seed-runs of which one did not finish: listed
    // with its task, the others reported, exit 1; a variant with no finished seed is listed too.
    std::fs::remove_file(out.join("variant=slot_s-60__bias-1/seed=2/run.json")).unwrap();
    let (code, _, err) = run(&["study", s(&cfg), "--out", s(&out), "--gather"]);
    assert_eq!(code, 1, "{err}");
    let sj: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("study.json")).unwrap()).unwrap();
    let failed = sj["failed"].as_array().unwrap();
    assert_eq!(failed.len(), 1, "{sj}");
    assert_eq!((failed[0]["task"].as_u64(), failed[0]["seed"].as_u64()), (Some(1), Some(2)));
    assert!(failed[0]["reason"].as_str().unwrap().contains("did not finish"), "{failed:?}");
    assert_eq!(sj["seeds"].as_array().unwrap().len(), 3);
    std::fs::remove_file(out.join("variant=slot_s-60__bias-1/seed=1/run.json")).unwrap();
    let (code, _, err) = run(&["study", s(&cfg), "--out", s(&out), "--gather"]);
    assert_eq!(code, 1, "{err}");
    let sj: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("study.json")).unwrap()).unwrap();
    assert_eq!(sj["variants"][0]["no_finished_seeds"], true, "{}", sj["variants"]);
    assert_eq!(sj["failed"].as_array().unwrap().len(), 2);
    // DuckDB over the partitions.
    if !python_with("duckdb", "duckdb") {
        return;
    }
    let o = std::process::Command::new("python3").arg("-c").arg(PY_SWEEP).arg(&out).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let rows_ = v["rows"].as_array().unwrap();
    assert_eq!(rows_.len(), 2 * 2 * 3, "variants × seeds × modes");
    assert_eq!(rows_[0][0], "slot_s-120__bias-2", "ordered as text");
    assert_eq!(rows_[0][1], 1);
    assert_eq!(v["types"], serde_json::json!(["VARCHAR", "BIGINT"]));
}

/// The provenance JSON of a rinspipe table (its `rinspipe` footer key).
fn provenance(p: &Path) -> serde_json::Value {
    use parquet::file::reader::{FileReader, SerializedFileReader};
    let r = SerializedFileReader::new(std::fs::File::open(p).unwrap()).unwrap();
    let kv = r.metadata().file_metadata().key_value_metadata().cloned().unwrap_or_default();
    let v = kv.iter().find(|k| k.key == "rinspipe").and_then(|k| k.value.clone()).expect("a rinspipe key");
    serde_json::from_str(&v).unwrap()
}

/// `run.log = "direct"` (issue 16): the simulator's messages handed to ingest in memory give the
/// tables the MCAP path gives, row for row — the sensor tables, the QC events, every nav table
/// (the joint with its mounting/clock estimate pass) and the report — on 5 minutes of the
/// realistic sailing scenario with what a real log has (an IMU dropout in each system, B's
/// duplicates, its clock offset and drift, encoder noise and hunting, sway). Only the record of
/// the input differs (a file there, the simulation here), and no log is written.
#[test]
fn the_direct_path_gives_the_tables_of_the_log_path() {
    let d = tempfile::tempdir().unwrap();
    let text =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("sample-data/paper-realistic-sailing.toml"))
            .unwrap();
    let mut lines: Vec<String> = Vec::new();
    let mut dropouts = 0;
    for l in text.lines() {
        if l.starts_with("duration_s") {
            lines.push("duration_s = 300.0".into());
        } else if l.starts_with("dropouts") {
            dropouts += 1;
            lines.push(if dropouts == 1 {
                "dropouts = [[100.0, 2.0]]".into()
            } else {
                "dropouts = [[150.3, 1.0]]\nduplicate_every = 7001".into()
            });
        } else {
            lines.push(l.into());
        }
    }
    assert_eq!(dropouts, 2, "the scenario's two systems have dropouts");
    let cfg = d.path().join("c.toml");
    std::fs::write(&cfg, lines.join("\n")).unwrap();
    let (via_log, direct) = (d.path().join("log"), d.path().join("direct"));
    let (code, _, err) = run(&["run", s(&cfg), "--out", s(&via_log)]);
    assert_eq!(code, 0, "{err}");
    let (code, _, err) = run_env(&["run", s(&cfg), "--out", s(&direct)], &[("RINSPIPE_RUN__LOG", "direct")]);
    assert_eq!(code, 0, "{err}");
    assert!(!direct.join("log.mcap").exists(), "the direct path writes no log");
    let m = ingest_json(&direct);
    assert_eq!(m["inputs"][0]["format"], "simulation");
    assert!(m["inputs"][0]["path"].as_str().unwrap().contains("(seed 1), in memory"), "{}", m["inputs"][0]);
    let ml = ingest_json(&via_log);
    for k in ["streams", "clock_offset_b_vs_a", "encoder_noise", "qc_event_totals", "log_metadata", "losses"] {
        assert_eq!(m[k], ml[k], "ingest.json {k}");
    }
    assert!(
        m["streams"][1]["series"]["duplicates"].as_u64().unwrap_or(0) > 0
            || m["qc_event_totals"].to_string().contains("duplicate"),
        "B's duplicates are in: {}",
        m["streams"][1]
    );
    let tables = assert_same_tables(&via_log, &direct);
    assert!(tables >= 15, "{tables} tables compared");
    assert_sensor_tables_equal_but_for_the_input(&via_log, &direct);
    let md = |p: &Path| std::fs::read_to_string(p.join("report/report.md")).unwrap().replace(s(p), "OUT");
    assert_eq!(md(&via_log), md(&direct));

    // Without the sensor tables the IMU rows reach the replays through a transient spool: the
    // same nav tables and report, no IMU or turntable table left, the spools gone, and a later
    // replay of the dataset refused with the reason.
    let spooled = d.path().join("spooled");
    let env = [("RINSPIPE_RUN__LOG", "direct"), ("RINSPIPE_RUN__KEEP_SENSOR_TABLES", "false")];
    let (code, _, err) = run_env(&["run", s(&cfg), "--out", s(&spooled)], &env);
    assert_eq!(code, 0, "{err}");
    for e in std::fs::read_dir(via_log.join("report")).unwrap().flatten() {
        if e.path().extension().is_some_and(|x| x == "parquet") {
            assert_eq!(table_data(&e.path()), table_data(&spooled.join("report").join(e.file_name())));
        }
    }
    for n in ["nav_single-a", "nav_single-b", "nav_joint", "nav_joint.handovers"] {
        let f = format!("{n}.parquet");
        assert_eq!(table_data(&via_log.join(&f)), table_data(&spooled.join(&f)), "{n}");
    }
    assert_eq!(md(&via_log), md(&spooled));
    let inputs = provenance(&spooled.join("nav_joint.parquet"))["inputs"].clone();
    assert!(
        inputs[0]["path"].as_str().unwrap().ends_with("imu_a.spool") && inputs[0]["sha256_check"] == "spool",
        "{inputs}"
    );
    let left: Vec<String> = std::fs::read_dir(spooled.join("dataset"))
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    assert!(left.iter().all(|f| !f.starts_with("imu_") && !f.starts_with("turntable_")), "{left:?}");
    let m = ingest_json(&spooled);
    assert_eq!(m["spooled"][1]["table"], "imu_b");
    assert_eq!(m["spooled"][1]["rows"], ml["streams"][1]["rows"]);
    let (code, _, err) =
        run(&["replay", s(&spooled.join("dataset")), "--modes", "single-a", "--out", s(&d.path().join("again"))]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("imu_a.spool") && err.contains("removed after its replays") && err.contains("keep_sensor_tables"),
        "{err}"
    );
}

/// A direct run stopped by SIGTERM while its replays read the IMU spools removes them (and a
/// run through the log its log) on the way out: 6–10 GB a 72 h seed, which a killed study once
/// left behind.
#[test]
fn a_terminated_direct_run_leaves_no_spool() {
    let d = tempfile::tempdir().unwrap();
    let cfg = small_study(d.path());
    let text = std::fs::read_to_string(&cfg).unwrap().replace("duration_s = 20.0", "duration_s = 1800.0");
    std::fs::write(&cfg, text).unwrap();
    let out = d.path().join("run");
    let mut child = bin()
        .args(["-q", "run", s(&cfg), "--out", s(&out)])
        .env("RINSPIPE_RUN__LOG", "direct")
        .env("RINSPIPE_RUN__KEEP_SENSOR_TABLES", "false")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let spool = out.join("dataset/imu_a.spool");
    let t0 = std::time::Instant::now();
    while !spool.exists() {
        if let Some(st) = child.try_wait().unwrap() {
            panic!("the run ended ({st}) before its replays were seen reading the spool");
        }
        assert!(t0.elapsed().as_secs() < 300, "no spool after 5 min");
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    // SAFETY: kill sends a signal to the child we started.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let st = child.wait().unwrap();
    assert_eq!(st.code(), Some(128 + libc::SIGTERM), "{st}");
    assert!(!spool.exists() && !out.join("dataset/imu_b.spool").exists(), "the spools are removed");
}

/// The small study's config as `edit` makes it, run through the log and on the direct path:
/// (through the log, direct).
fn run_both_routes(dir: &Path, edit: impl FnOnce(String) -> String) -> (PathBuf, PathBuf) {
    let cfg = small_study(dir);
    let text = edit(std::fs::read_to_string(&cfg).unwrap());
    std::fs::write(&cfg, text).unwrap();
    let (via_log, direct) = (dir.join("log"), dir.join("direct"));
    let (code, _, err) = run(&["run", s(&cfg), "--out", s(&via_log)]);
    assert_eq!(code, 0, "{err}");
    let (code, _, err) = run_env(&["run", s(&cfg), "--out", s(&direct)], &[("RINSPIPE_RUN__LOG", "direct")]);
    assert_eq!(code, 0, "{err}");
    (via_log, direct)
}

/// The `ingest.json` of a run's dataset.
fn ingest_json(run_dir: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(run_dir.join("dataset/ingest.json")).unwrap()).unwrap()
}

/// Runs `a` and `b` have the same Parquet tables (beside run.json, in the dataset and in the
/// report), each with the same data; returns how many were compared.
fn assert_same_tables(a: &Path, b: &Path) -> usize {
    let mut tables = 0;
    for sub in ["", "dataset", "report"] {
        let names = |r: &Path| {
            let mut v: Vec<_> = std::fs::read_dir(r.join(sub))
                .unwrap()
                .flatten()
                .map(|e| e.file_name())
                .filter(|n| n.to_string_lossy().ends_with(".parquet"))
                .collect();
            v.sort();
            v
        };
        assert_eq!(names(a), names(b), "the tables of {sub:?}");
        for e in std::fs::read_dir(a.join(sub)).unwrap().flatten() {
            let p = e.path();
            if p.extension().is_some_and(|x| x == "parquet") {
                assert_eq!(table_data(&p), table_data(&b.join(sub).join(e.file_name())), "{}", p.display());
                tables += 1;
            }
        }
    }
    tables
}

/// The sensor tables of two runs' datasets are the same bytes up to the Parquet footer (every
/// page, so the same encoding), and their provenance in the footer is the same but for the
/// record of the input (a log file there, the simulation here).
fn assert_sensor_tables_equal_but_for_the_input(a: &Path, b: &Path) {
    /// A Parquet file's bytes before its footer (`…footer, footer length u32, "PAR1"`).
    fn pages(p: &Path) -> Vec<u8> {
        let bytes = std::fs::read(p).unwrap();
        let n = bytes.len();
        assert!(n > 12 && &bytes[n - 4..] == b"PAR1", "{}", p.display());
        let footer = u32::from_le_bytes(bytes[n - 8..n - 4].try_into().unwrap()) as usize;
        bytes[..n - 8 - footer].to_vec()
    }
    for t in ["imu_a", "imu_b", "turntable_a", "turntable_b"] {
        let f = format!("dataset/{t}.parquet");
        assert!(pages(&a.join(&f)) == pages(&b.join(&f)), "{t}: the pages differ");
        let (mut pa, mut pb) = (provenance(&a.join(&f)), provenance(&b.join(&f)));
        assert_ne!(pa["inputs"], pb["inputs"]);
        pa["inputs"] = serde_json::Value::Null;
        pb["inputs"] = serde_json::Value::Null;
        assert_eq!(pa, pb, "{t}");
    }
}

/// The bundled sample scenario (`sample-data/dual-rins-sample.toml`, the first 20 s) on the
/// direct path with the sensor tables kept: the tables ingest of its simulated log writes, page
/// for page, and the same nav tables and report.
#[test]
fn the_direct_path_writes_the_sample_scenario_s_sensor_tables_as_ingest_of_its_log() {
    let d = tempfile::tempdir().unwrap();
    let (via_log, direct) = run_both_routes(d.path(), |t| t);
    assert!(assert_same_tables(&via_log, &direct) >= 15);
    assert_sensor_tables_equal_but_for_the_input(&via_log, &direct);
}

/// A scenario that logs no truth stream (as a sea trial has none), replayed from the reference
/// fixes: the direct path through its spool (sensor tables not kept) gives the same nav tables
/// and report as the log path, and neither dataset has a truth table.
#[test]
fn the_direct_path_runs_a_scenario_without_truth_from_the_reference_as_the_log_path_does() {
    let d = tempfile::tempdir().unwrap();
    let (via_log, direct) = run_both_routes(d.path(), |text| {
        assert!(text.contains("truth_rate_hz = 1.0") && text.contains("source = \"truth\""));
        text.replace("truth_rate_hz = 1.0", "truth_rate_hz = 0.0")
            .replace("source = \"truth\"", "source = \"reference\"")
            + "\n[run]\nkeep_sensor_tables = false\n"
    });
    for r in [&via_log, &direct] {
        assert!(!r.join("dataset/truth.parquet").exists(), "{}: no truth logged", r.display());
        assert!(!r.join("dataset/imu_a.spool").exists(), "{}: the spool is gone", r.display());
    }
    assert!(assert_same_tables(&via_log, &direct) >= 9);
    let md = std::fs::read_to_string(direct.join("report/report.md")).unwrap();
    assert!(md.contains("navigation minus reference"), "{md}");
}

/// `ingest.topics` on the direct path as through the log: the streams left out get no table and
/// are accounted as filtered, so a single-system run of system A gives the same dataset and nav
/// table either way; `ingest.format` (a log file's format) is refused there.
#[test]
fn the_direct_path_filters_topics_as_ingest_of_the_log_does() {
    let d = tempfile::tempdir().unwrap();
    let (via_log, direct) = run_both_routes(d.path(), |t| {
        t + "\n[run]\nmodes = [\"single-a\"]\n[ingest]\ntopics = [\"/rins_a/imu\", \"/rins_a/turntable\", \"/truth/nav\"]\n"
    });
    let cfg = d.path().join("study.toml");
    let names = |p: &Path| {
        let mut v: Vec<String> = std::fs::read_dir(p.join("dataset"))
            .unwrap()
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into())
            .collect();
        v.sort();
        v
    };
    assert_eq!(names(&via_log), names(&direct));
    assert!(!names(&direct).contains(&"imu_b.parquet".to_string()), "{:?}", names(&direct));
    let (ml, md) = (ingest_json(&via_log), ingest_json(&direct));
    for k in ["streams", "clock_offset_b_vs_a", "qc_event_totals"] {
        assert_eq!(ml[k], md[k], "{k}");
    }
    let acct = |m: &serde_json::Value| m["inputs"][0]["channels"]["/rins_b/imu"].clone();
    assert_eq!(acct(&md)["filtered"]["topic_not_selected"], acct(&ml)["filtered"]["topic_not_selected"]);
    assert!(acct(&md)["filtered"]["topic_not_selected"].as_u64().unwrap() > 0);
    assert_eq!(table_data(&via_log.join("nav_single-a.parquet")), table_data(&direct.join("nav_single-a.parquet")));
    let (code, _, err) = run_env(
        &["run", s(&cfg), "--out", s(&d.path().join("fmt"))],
        &[("RINSPIPE_RUN__LOG", "direct"), ("RINSPIPE_INGEST__FORMAT", "\"psins\"")],
    );
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("ingest.format"), "{err}");
}

/// `ingest.start_ns`/`end_ns` on the direct path as through the log: the messages outside the
/// range are accounted as filtered on every channel, the tables hold only the range, and the
/// replays (started from the truth at the range's first sample) and report are the same.
#[test]
fn the_direct_path_filters_a_time_range_as_ingest_of_the_log_does() {
    let d = tempfile::tempdir().unwrap();
    // The scenario starts at 1_767_225_618 s; keep its seconds 4 to 15 of 20.
    let (from, to) = (1_767_225_622_000_000_000i64, 1_767_225_633_000_000_000i64);
    let (via_log, direct) =
        run_both_routes(d.path(), |t| t + &format!("\n[ingest]\nstart_ns = {from}\nend_ns = {to}\n"));
    let (ml, md) = (ingest_json(&via_log), ingest_json(&direct));
    for k in ["streams", "clock_offset_b_vs_a", "encoder_noise", "qc_event_totals", "losses"] {
        assert_eq!(ml[k], md[k], "ingest.json {k}");
    }
    let (cl, cd) = (&ml["inputs"][0]["channels"], &md["inputs"][0]["channels"]);
    for topic in ["/rins_a/imu", "/rins_b/imu", "/rins_a/turntable", "/rins_b/turntable", "/truth/nav"] {
        let (fl, fd) = (&cl[topic]["filtered"], &cd[topic]["filtered"]);
        assert_eq!(fl, fd, "{topic}");
        assert!(fd.as_object().is_some_and(|o| o.values().any(|n| n.as_u64().unwrap_or(0) > 0)), "{topic}: {fd}");
    }
    let imu = read_table(&direct.join("dataset/imu_a.parquet"));
    let t = col_i64(&imu, "t_ns");
    assert!(t.iter().all(|&x| x >= from && x < to), "only the range");
    assert!(t[0] - from < 10_000_000 && to - t[t.len() - 1] < 10_000_000, "the whole range");
    assert!(assert_same_tables(&via_log, &direct) >= 10);
}
