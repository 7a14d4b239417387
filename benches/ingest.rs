//! Ingest benchmark: prints figures, asserts nothing about time (figures go to BENCHMARKS.md).
//!
//! `cargo bench --bench ingest` generates demo logs of 1 M and 10 M messages (zstd, 1 MiB
//! chunks; cached under target/bench-data), then runs `rinspipe ingest` on each as a child
//! process, on both cores and pinned to one core (taskset), reporting wall time, messages/s and
//! the child's peak RSS.

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use rinspipe::log::mcap_write::LogWriterOptions;
use rinspipe::sim::demo::{write_demo, DemoSpec};

/// Messages per second of demo log: 2 × 200 Hz IMU + 2 × 50 Hz turntable + 1 Hz reference.
const MSGS_PER_S: f64 = 501.0;

fn log(dir: &Path, messages: u64) -> PathBuf {
    let p = dir.join(format!("demo-{messages}.mcap"));
    if !p.exists() {
        let spec = DemoSpec { duration_s: (messages as f64 / MSGS_PER_S).round(), ..DemoSpec::default() };
        let t = Instant::now();
        let tmp = p.with_extension("tmp");
        let (_, n) =
            write_demo(BufWriter::new(File::create(&tmp).unwrap()), &spec, &LogWriterOptions::default()).unwrap();
        std::fs::rename(&tmp, &p).unwrap();
        let s = t.elapsed().as_secs_f64();
        println!("generate {n} messages: {s:.2} s ({:.2} M msg/s incl. MCAP writing)", n as f64 / s / 1e6);
    }
    p
}

fn max_rss_children_kb() -> i64 {
    // SAFETY: getrusage only writes the struct it is given.
    unsafe {
        let mut ru: libc::rusage = std::mem::zeroed();
        libc::getrusage(libc::RUSAGE_CHILDREN, &mut ru);
        ru.ru_maxrss
    }
}

fn run(bin: &str, input: &Path, out: &Path, pin_one_core: bool) -> (f64, u64, i64) {
    let _ = std::fs::remove_dir_all(out);
    let mut c = if pin_one_core {
        let mut c = Command::new("taskset");
        c.args(["-c", "0", bin]);
        c
    } else {
        Command::new(bin)
    };
    c.args(["--quiet", "--no-progress", "ingest"]).arg(input).arg("--out").arg(out);
    let t = Instant::now();
    let st = c.status().unwrap();
    let wall = t.elapsed().as_secs_f64();
    assert!(st.success(), "ingest failed: {st}");
    let rep: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("ingest.json")).unwrap()).unwrap();
    let msgs = rep["timings"]["messages"].as_u64().unwrap();
    (wall, msgs, max_rss_children_kb())
}

fn main() {
    if std::env::args().any(|a| a == "--list") {
        return; // `cargo test --benches` probes with --list
    }
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/bench-data");
    std::fs::create_dir_all(&dir).unwrap();
    let bin = env!("CARGO_BIN_EXE_rinspipe");
    let which: Vec<u64> = std::env::var("RINSPIPE_BENCH_MESSAGES")
        .ok()
        .map(|s| s.split(',').map(|x| x.parse().unwrap()).collect())
        .unwrap_or_else(|| vec![1_000_000, 10_000_000]);
    for n in which {
        let input = log(&dir, n);
        let bytes = std::fs::metadata(&input).unwrap().len();
        for pin in [false, true] {
            // RUSAGE_CHILDREN is a running maximum: measure each configuration in a fresh process.
            if std::env::var_os("RINSPIPE_BENCH_CHILD").is_none() {
                let st = Command::new(std::env::current_exe().unwrap())
                    .env("RINSPIPE_BENCH_CHILD", if pin { "1" } else { "2" })
                    .env("RINSPIPE_BENCH_MESSAGES", n.to_string())
                    .status()
                    .unwrap();
                assert!(st.success());
                continue;
            }
            let want_pin = std::env::var("RINSPIPE_BENCH_CHILD").unwrap() == "1";
            if pin != want_pin {
                continue;
            }
            // Three runs; the VM's speed varies by ±10 %, so report the best and the median.
            let mut walls = Vec::new();
            let (mut msgs, mut rss) = (0, 0);
            for _ in 0..3 {
                let (w, m, r) = run(bin, &input, &dir.join("out"), pin);
                walls.push(w);
                msgs = m;
                rss = r;
            }
            walls.sort_by(f64::total_cmp);
            let (best, median) = (walls[0], walls[1]);
            println!(
                "ingest {msgs} msgs ({:.0} MB zstd MCAP), {}: best {best:.2} s = {:.2} M msg/s ({:.0} MB/s), median {median:.2} s = {:.2} M msg/s, peak RSS {:.0} MB",
                bytes as f64 / 1e6,
                if pin { "1 core (taskset -c 0)" } else { "2 cores" },
                msgs as f64 / best / 1e6,
                bytes as f64 / best / 1e6,
                msgs as f64 / median / 1e6,
                rss as f64 / 1024.0
            );
        }
    }
}
