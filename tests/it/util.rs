//! Helpers shared by the integration tests.

use std::path::{Path, PathBuf};

use arrow_array::{Array, Float64Array, Int64Array, RecordBatch, UInt32Array};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use rinspipe::dataset::manifest::IngestManifest;
use rinspipe::ingest::{self, IngestError, IngestOptions};

pub fn shared_data() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data")
}

pub fn ingest_with(
    inputs: &[PathBuf],
    opts: &IngestOptions,
) -> (Result<IngestManifest, IngestError>, tempfile::TempDir) {
    let out = tempfile::tempdir().unwrap();
    let r = ingest::run(inputs, out.path(), opts, &mut |_, _, _| {});
    (r, out)
}

pub fn read_table(path: &Path) -> Vec<RecordBatch> {
    let f = std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    ParquetRecordBatchReaderBuilder::try_new(f).unwrap().build().unwrap().map(|b| b.unwrap()).collect()
}

pub fn col_f64(b: &[RecordBatch], name: &str) -> Vec<f64> {
    b.iter()
        .flat_map(|b| {
            b.column_by_name(name).unwrap().as_any().downcast_ref::<Float64Array>().unwrap().values().to_vec()
        })
        .collect()
}

pub fn col_i64(b: &[RecordBatch], name: &str) -> Vec<i64> {
    b.iter()
        .flat_map(|b| b.column_by_name(name).unwrap().as_any().downcast_ref::<Int64Array>().unwrap().values().to_vec())
        .collect()
}

pub fn col_opt_i64(b: &[RecordBatch], name: &str) -> Vec<Option<i64>> {
    b.iter()
        .flat_map(|b| {
            let a = b.column_by_name(name).unwrap().as_any().downcast_ref::<Int64Array>().unwrap().clone();
            (0..a.len()).map(move |i| a.is_valid(i).then(|| a.value(i))).collect::<Vec<_>>()
        })
        .collect()
}

pub fn col_str(b: &[RecordBatch], name: &str) -> Vec<String> {
    use arrow_array::StringArray;
    b.iter()
        .flat_map(|b| {
            let a = b.column_by_name(name).unwrap().as_any().downcast_ref::<StringArray>().unwrap().clone();
            (0..a.len()).map(move |i| a.value(i).to_string()).collect::<Vec<_>>()
        })
        .collect()
}

pub fn col_u32(b: &[RecordBatch], name: &str) -> Vec<u32> {
    b.iter()
        .flat_map(|b| b.column_by_name(name).unwrap().as_any().downcast_ref::<UInt32Array>().unwrap().values().to_vec())
        .collect()
}

pub fn rows(b: &[RecordBatch]) -> usize {
    b.iter().map(|b| b.num_rows()).sum()
}

/// Rows with `flag` set in `qc_flags`.
pub fn flagged(b: &[RecordBatch], flag: u32) -> usize {
    col_u32(b, "qc_flags").iter().filter(|f| *f & flag != 0).count()
}

/// True when python3 can import `modules` (comma-separated); otherwise prints SKIPPED with the
/// pip command for `packages`, or fails when RINSPIPE_REQUIRE_PYTHON is set (`.ci/run` sets it
/// after installing them).
pub fn python_with(modules: &str, packages: &str) -> bool {
    let ok = std::process::Command::new("python3")
        .args(["-c", &format!("import {modules}")])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    if !ok {
        assert!(
            std::env::var_os("RINSPIPE_REQUIRE_PYTHON").is_none(),
            "RINSPIPE_REQUIRE_PYTHON is set but python3 cannot import {modules}"
        );
        eprintln!("SKIPPED: python3 cannot import {modules} (pip install {packages})");
    }
    ok
}
