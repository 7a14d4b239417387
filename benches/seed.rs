//! One seed of the static paper scenario through the whole pipeline (simulate → ingest → the
//! three replays → report) by both routes of the messages: through the MCAP log (`log =
//! "mcap"`, the sensor tables removed after the report as a study does) and in memory (`log =
//! "direct"`, the IMU rows through the transient spool). Alternating rounds, so the VM's drift
//! hits both alike; prints wall, CPU and peak RSS of each (via `/usr/bin/time`), the ratio, and
//! checks that both routes gave the same summary table. Asserts nothing about time.
//!
//! `cargo bench --bench seed` (1 h of scenario, two rounds); `RINSPIPE_BENCH_SEED_HOURS=72` for
//! the 72 h seed (about 3 min a round on the project's VM, ~16 GB of transient disk for
//! the log path), `RINSPIPE_BENCH_SEED_ROUNDS=N` for N rounds.

use std::path::{Path, PathBuf};
use std::process::Command;

/// (wall s, user + system CPU s, peak RSS MB) of one `rinspipe run`.
fn run(bin: &str, cfg: &Path, out: &Path, direct: bool) -> (f64, f64, f64) {
    let _ = std::fs::remove_dir_all(out);
    let times = out.with_extension("time");
    let mut c = Command::new("/usr/bin/time");
    c.arg("-f").arg("%e %U %S %M").arg("-o").arg(&times).arg(bin);
    c.args(["--quiet", "--no-progress", "run"]).arg(cfg).arg("--out").arg(out);
    c.env("RINSPIPE_RUN__KEEP_SENSOR_TABLES", "false").env("RINSPIPE_RUN__KEEP_LOG", "false");
    c.env("RINSPIPE_RUN__LOG", if direct { "direct" } else { "mcap" });
    let st = c.stdout(std::process::Stdio::null()).status().expect("/usr/bin/time runs");
    assert!(st.success(), "run failed: {st}");
    let t = std::fs::read_to_string(&times).unwrap();
    let v: Vec<f64> = t.split_whitespace().filter_map(|x| x.parse().ok()).collect();
    assert_eq!(v.len(), 4, "/usr/bin/time wrote {t:?}");
    (v[0], v[1] + v[2], v[3] / 1024.0)
}

fn summary(out: &Path) -> Vec<arrow_array::RecordBatch> {
    let f = std::fs::File::open(out.join("report/summary.parquet")).unwrap();
    let r = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(f).unwrap().build().unwrap();
    r.map(|b| b.unwrap()).collect()
}

fn main() {
    if std::env::args().any(|a| a == "--list") {
        return;
    }
    let bin = env!("CARGO_BIN_EXE_rinspipe");
    let hours: f64 = std::env::var("RINSPIPE_BENCH_SEED_HOURS").ok().and_then(|h| h.parse().ok()).unwrap_or(1.0);
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("bench-seed");
    std::fs::create_dir_all(&dir).unwrap();
    let scenario = Path::new(env!("CARGO_MANIFEST_DIR")).join("sample-data/paper-typical-static.toml");
    let cfg = dir.join("seed.toml");
    let text = format!(
        "duration_s = {}\n[run]\nscenario = {:?}\nmodes = [\"single-a\", \"single-b\", \"joint\"]\n[replay]\nvertical = {{ mode = \"hold\", height_m = 0.0 }}\n[replay.initial]\nsource = \"truth\"\n",
        hours * 3600.0,
        scenario.display().to_string()
    );
    std::fs::write(&cfg, text).unwrap();
    println!("one seed of paper-typical-static, {hours} h, three replays and the report:");
    let rounds: u32 = std::env::var("RINSPIPE_BENCH_SEED_ROUNDS").ok().and_then(|h| h.parse().ok()).unwrap_or(2);
    let mut best = [f64::MAX; 2];
    for round in 1..=rounds {
        for (k, direct) in [(0, false), (1, true)] {
            let out = dir.join(if direct { "direct" } else { "mcap" });
            let (wall, cpu, rss) = run(bin, &cfg, &out, direct);
            best[k] = best[k].min(wall);
            let route = if direct { "direct" } else { "mcap  " };
            println!("  round {round}, log = {route}: {wall:6.1} s wall, {cpu:6.1} s CPU, peak RSS {rss:5.0} MB");
        }
        assert_eq!(summary(&dir.join("mcap")), summary(&dir.join("direct")), "both routes give the same summary");
    }
    println!("best: mcap {:.1} s, direct {:.1} s: direct / mcap = {:.2}", best[0], best[1], best[1] / best[0]);
    for d in ["mcap", "direct"] {
        let _ = std::fs::remove_dir_all(dir.join(d));
    }
}
