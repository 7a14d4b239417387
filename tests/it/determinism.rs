//! Identical inputs and config give byte-identical Parquet files; several files of one trial
//! merge in time order whatever order they are given in.

use rinspipe::ingest::IngestOptions;

use crate::fixtures;
use crate::util::*;

#[test]
fn reruns_are_byte_identical() {
    let input = [fixtures::path("good.mcap")];
    let (a, _da) = ingest_with(&input, &IngestOptions::default());
    let (b, _db) = ingest_with(&input, &IngestOptions::default());
    let (a, b) = (a.unwrap(), b.unwrap());
    assert_eq!(a.outputs.len(), b.outputs.len());
    for (x, y) in a.outputs.iter().zip(&b.outputs) {
        assert_eq!(x.table, y.table);
        assert_eq!(x.sha256, y.sha256, "{} differs between runs", x.table);
        assert_eq!(x.rows, y.rows);
    }
}

#[test]
fn split_logs_merge_in_time_order() {
    use rinspipe::log::mcap_write::{LogWriter, LogWriterOptions};
    use rinspipe::log::{Stream, System};
    use rinspipe::schema::messages::ImuIncrement;
    let dir = tempfile::tempdir().unwrap();
    // Two files of one trial, 100 samples each, given in reverse order.
    let mut paths = Vec::new();
    for part in 0..2u64 {
        let p = dir.path().join(format!("part{part}.mcap"));
        let mut w =
            LogWriter::new(std::io::BufWriter::new(std::fs::File::create(&p).unwrap()), &LogWriterOptions::default())
                .unwrap();
        for i in 0..100u64 {
            let k = part * 100 + i + 1;
            let m = ImuIncrement {
                t_ns: k as i64 * 5_000_000,
                seq: k,
                dtheta_rad: [1e-7 * k as f64, 0.0, 0.0],
                dv_mps: [0.0, 0.0, 0.049 + 1e-6 * k as f64],
                status: 0,
            };
            w.write(Stream::Imu(System::A), m.t_ns as u64, &m).unwrap();
        }
        w.finish().unwrap();
        paths.push(p);
    }
    paths.reverse();
    let (r, d) = ingest_with(&paths, &IngestOptions::default());
    let r = r.unwrap();
    assert_eq!(r.exit_code, 0, "{:?}", r.losses);
    let b = read_table(&d.path().join("imu_a.parquet"));
    assert_eq!(col_i64(&b, "seq"), (1..=200).collect::<Vec<i64>>());
    assert_eq!(flagged(&b, u32::MAX), 0, "no disorder, no gaps across the file boundary");
}

#[test]
fn late_records_beyond_the_window_are_rejected_not_dropped() {
    use rinspipe::log::mcap_write::{LogWriter, LogWriterOptions};
    use rinspipe::log::{Stream, System};
    use rinspipe::schema::messages::ImuIncrement;
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("late.mcap");
    let mut w =
        LogWriter::new(std::io::BufWriter::new(std::fs::File::create(&p).unwrap()), &LogWriterOptions::default())
            .unwrap();
    let mk = |k: u64| ImuIncrement {
        t_ns: k as i64 * 5_000_000,
        seq: k,
        dtheta_rad: [1e-7, 0.0, 0.0],
        dv_mps: [0.0, 0.0, 0.049],
        status: 0,
    };
    for k in 2..=100u64 {
        w.write(Stream::Imu(System::A), k * 5_000_000, &mk(k)).unwrap();
    }
    w.write(Stream::Imu(System::A), 101 * 5_000_000, &mk(1)).unwrap();
    w.finish().unwrap();
    let opts = IngestOptions { reorder_window: 8, ..Default::default() };
    let (r, d) = ingest_with(std::slice::from_ref(&p), &opts);
    let r = r.unwrap();
    assert_eq!(r.exit_code, 3);
    assert_eq!(r.rejected_total, 1);
    let rej = read_table(&d.path().join("rejected.parquet"));
    assert_eq!(col_str(&rej, "reason"), ["late_beyond_reorder_window"]);
    assert!(col_str(&rej, "detail")[0].contains("raise reorder_window"));
    // With a window large enough, the same log is repaired.
    let (r2, _d2) = ingest_with(&[p], &IngestOptions::default());
    assert_eq!(r2.unwrap().exit_code, 0);
}
