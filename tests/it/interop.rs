//! Other tools: a log written by the Python `mcap` + `mcap-ros2-support` packages ingests
//! correctly; our Parquet loads in pyarrow and DuckDB with the declared types; Python reads our
//! MCAP. Runs when the packages are importable (`.ci/run` installs them and sets
//! RINSPIPE_REQUIRE_PYTHON=1, which turns a missing package into a failure).

use std::process::Command;

use rinspipe::ingest::IngestOptions;

use crate::fixtures;
use crate::util::*;

fn python_ready() -> bool {
    python_with("mcap, mcap_ros2, pyarrow, duckdb", "mcap mcap-ros2-support pyarrow duckdb")
}

fn python(script: &str, args: &[&str]) -> String {
    let o = Command::new("python3").arg("-c").arg(script).args(args).output().unwrap();
    assert!(
        o.status.success(),
        "python failed:\n{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into()
}

const PY_WRITE: &str = r#"
import sys, math
from mcap_ros2.writer import Writer
imu = open(sys.argv[2]).read()
tt = open(sys.argv[3]).read()
with open(sys.argv[1], "wb") as f:
    w = Writer(f)
    s_imu = w.register_msgdef("rinspipe_msgs/msg/ImuIncrement", imu)
    s_tt = w.register_msgdef("rinspipe_msgs/msg/TurntableAngle", tt)
    for k in range(1, 401):
        t = 1_700_000_000_000_000_000 + k * 5_000_000
        w.write_message("/rins_a/imu", s_imu, {"t_ns": t, "seq": k, "dtheta_rad": [1e-7 * k, -2e-7, 3e-7], "dv_mps": [0.001, 0.002, 0.049 + 1e-6 * k], "status": 0}, log_time=t, publish_time=t, sequence=k)
        if k % 4 == 0:
            w.write_message("/rins_a/turntable", s_tt, {"t_ns": t, "seq": k // 4, "angle_rad": 0.01 * k, "rate_radps": 0.1, "commanded_angle_rad": math.pi, "status": 4 | 8 | 1}, log_time=t, publish_time=t, sequence=k)
    w.finish()
"#;

#[test]
fn a_log_written_by_python_mcap_ingests_with_identical_values() {
    if !python_ready() {
        return;
    }
    let d = tempfile::tempdir().unwrap();
    let log = d.path().join("py.mcap");
    let msg =
        |n: &str| std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("schemas/msg").join(n).display().to_string();
    python(PY_WRITE, &[log.to_str().unwrap(), &msg("ImuIncrement.msg"), &msg("TurntableAngle.msg")]);
    let (r, out) = ingest_with(&[log], &IngestOptions::default());
    let r = r.unwrap();
    assert_eq!(r.exit_code, 0, "{:?}", r.losses);
    let b = read_table(&out.path().join("imu_a.parquet"));
    assert_eq!(rows(&b), 400);
    let dx = col_f64(&b, "dtheta_x_rad");
    let dvz = col_f64(&b, "dv_z_mps");
    for k in 1..=400usize {
        assert_eq!(dx[k - 1], 1e-7 * k as f64);
        assert_eq!(dvz[k - 1], 0.049 + 1e-6 * k as f64);
    }
    let t = read_table(&out.path().join("turntable_a.parquet"));
    assert_eq!(rows(&t), 100);
    assert_eq!(col_f64(&t, "commanded_angle_rad")[0], std::f64::consts::PI);
}

const PY_LOAD: &str = r#"
import sys, json, pyarrow.parquet as pq, duckdb
d = sys.argv[1]
out = {}
for t in ["imu_a", "turntable_b", "reference", "qc_events", "rejected"]:
    tab = pq.read_table(f"{d}/{t}.parquet")
    md = json.loads(tab.schema.metadata[b"rinspipe"])
    units = {f.name: (f.metadata or {}).get(b"unit", b"").decode() for f in tab.schema}
    out[t] = {"rows": tab.num_rows, "types": {f.name: str(f.type) for f in tab.schema}, "stage": md["stage"], "units": units}
con = duckdb.connect()
q = con.execute(f"select count(*), min(t_ns), max(t_ns), sum(dv_z_mps), typeof(any_value(time_utc)), typeof(any_value(qc_flags)) from read_parquet('{d}/imu_a.parquet')").fetchone()
out["duckdb"] = [q[0], q[1], q[2], q[3], q[4], q[5]]
out["sum_dv_z_pyarrow"] = pq.read_table(f"{d}/imu_a.parquet").column("dv_z_mps").to_pylist()
print(json.dumps(out))
"#;

#[test]
fn our_parquet_loads_in_pyarrow_and_duckdb_with_declared_types() {
    if !python_ready() {
        return;
    }
    let (r, d) = ingest_with(&[fixtures::path("good.mcap")], &IngestOptions::default());
    r.unwrap();
    let v: serde_json::Value = serde_json::from_str(&python(PY_LOAD, &[d.path().to_str().unwrap()])).unwrap();
    let imu = &v["imu_a"];
    assert_eq!(imu["rows"], 200);
    assert_eq!(imu["stage"], "ingest");
    assert_eq!(imu["types"]["t_ns"], "int64");
    assert_eq!(imu["types"]["time_utc"], "timestamp[us, tz=UTC]");
    assert_eq!(imu["types"]["dtheta_x_rad"], "double");
    assert_eq!(imu["types"]["qc_flags"], "uint32");
    assert_eq!(imu["units"]["dtheta_x_rad"], "rad");
    assert_eq!(imu["units"]["dv_z_mps"], "m/s");
    assert_eq!(v["turntable_b"]["types"]["turntable_rate_radps"], "double");
    assert_eq!(v["qc_events"]["types"]["kind"], "string");
    assert_eq!(v["rejected"]["rows"], 0);
    let dk = &v["duckdb"];
    let b = read_table(&d.path().join("imu_a.parquet"));
    let t = col_i64(&b, "t_ns");
    assert_eq!(dk[0], 200);
    assert_eq!(dk[1], t[0]);
    assert_eq!(dk[2], t[199]);
    assert_eq!(dk[4], "TIMESTAMP WITH TIME ZONE");
    assert_eq!(dk[5], "UINTEGER");
    let ours = col_f64(&b, "dv_z_mps");
    let py: Vec<f64> = v["sum_dv_z_pyarrow"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
    assert_eq!(py, ours, "values identical, bit for bit");
}

const PY_READ: &str = r#"
import sys, json
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
counts = {}
first = {}
with open(sys.argv[1], "rb") as f:
    r = make_reader(f, decoder_factories=[DecoderFactory()])
    for schema, channel, message, decoded in r.iter_decoded_messages():
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
        if channel.topic == "/rins_b/imu" and channel.topic not in first:
            first[channel.topic] = {"t_ns": decoded.t_ns, "seq": decoded.seq, "dtheta": list(decoded.dtheta_rad), "dv": list(decoded.dv_mps)}
print(json.dumps({"counts": counts, "first": first}))
"#;

#[test]
fn python_mcap_reads_our_logs() {
    if !python_ready() {
        return;
    }
    let v: serde_json::Value =
        serde_json::from_str(&python(PY_READ, &[fixtures::path("good.mcap").to_str().unwrap()])).unwrap();
    assert_eq!(v["counts"]["/rins_a/imu"], 200);
    assert_eq!(v["counts"]["/reference/position"], 2);
    let (r, d) = ingest_with(&[fixtures::path("good.mcap")], &IngestOptions::default());
    r.unwrap();
    let b = read_table(&d.path().join("imu_b.parquet"));
    assert_eq!(v["first"]["/rins_b/imu"]["t_ns"], col_i64(&b, "t_ns")[0]);
    assert_eq!(v["first"]["/rins_b/imu"]["dtheta"][1].as_f64().unwrap(), col_f64(&b, "dtheta_y_rad")[0]);
}

#[test]
fn python_mcap_reads_the_simulated_sample_log() {
    if !python_ready() {
        return;
    }
    let log = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("sample-data/dual-rins-sample.mcap");
    let v: serde_json::Value = serde_json::from_str(&python(PY_READ, &[log.to_str().unwrap()])).unwrap();
    let (r, d) = ingest_with(&[log], &IngestOptions::default());
    let r = r.unwrap();
    for (topic, c) in &r.inputs[0].channels {
        assert_eq!(v["counts"][topic].as_u64(), Some(c.seen), "{topic}");
    }
    let b = read_table(&d.path().join("imu_b.parquet"));
    assert_eq!(v["first"]["/rins_b/imu"]["t_ns"], col_i64(&b, "t_ns")[0]);
    assert_eq!(v["first"]["/rins_b/imu"]["dv"][2].as_f64().unwrap(), col_f64(&b, "dv_z_mps")[0]);
}
