//! Every written table against the machine-readable spec `schemas/tables.json`.

use std::path::Path;

use rinspipe::ingest::IngestOptions;

use crate::fixtures;
use crate::util::*;

fn spec() -> serde_json::Value {
    serde_json::from_str(
        &std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("schemas/tables.json")).unwrap(),
    )
    .unwrap()
}

fn spec_table<'a>(spec: &'a serde_json::Value, file_stem: &str) -> &'a serde_json::Value {
    let name = file_stem.replace("_a", "_{system}").replace("_b", "_{system}");
    spec["tables"]
        .as_array()
        .unwrap()
        .iter()
        .find(|t| t["name"] == name.as_str())
        .unwrap_or_else(|| panic!("{file_stem} not in tables.json"))
}

fn arrow_type_name(t: &arrow_schema::DataType) -> &'static str {
    use arrow_schema::{DataType::*, TimeUnit};
    match t {
        Int64 => "int64",
        UInt32 => "u_int32",
        Float64 => "float64",
        Utf8 => "utf8",
        Timestamp(TimeUnit::Microsecond, Some(tz)) if tz.as_ref() == "UTC" => "timestamp_us_utc",
        other => panic!("type {other} is not one of ours"),
    }
}

/// Checks one written table against `schemas/tables.json`: columns, types, nullability, units,
/// declared sorting, ZSTD, and provenance of `stage`.
pub fn check_against_spec(path: &Path, stage: &str) -> serde_json::Value {
    let spec = spec();
    let stem = path.file_stem().unwrap().to_string_lossy().to_string();
    let stem = if stem.starts_with("nav_") { "nav_{mode}".to_string() } else { stem };
    let t = spec_table(&spec, &stem);
    let f = std::fs::File::open(path).unwrap();
    let builder = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(f).unwrap();
    let schema = builder.schema().clone();
    let cols = t["columns"].as_array().unwrap();
    assert_eq!(schema.fields().len(), cols.len(), "{stem}");
    for (field, c) in schema.fields().iter().zip(cols) {
        assert_eq!(field.name(), c["name"].as_str().unwrap(), "{stem}");
        assert_eq!(arrow_type_name(field.data_type()), c["type"].as_str().unwrap(), "{stem}.{}", field.name());
        assert_eq!(field.is_nullable(), c["nullable"].as_bool().unwrap(), "{stem}.{}", field.name());
        let unit = c["unit"].as_str().unwrap();
        assert_eq!(
            field.metadata().get("unit").map(String::as_str).unwrap_or(""),
            unit,
            "{stem}.{} unit",
            field.name()
        );
    }
    // Sorting columns declared as the spec says, ZSTD, provenance present.
    let md = builder.metadata();
    let sorted: Vec<String> =
        t["sorted_by"].as_array().unwrap().iter().map(|v| v.as_str().unwrap().to_string()).collect();
    for rg in md.row_groups() {
        let sc = rg.sorting_columns().cloned().unwrap_or_default();
        let names: Vec<String> = sc.iter().map(|s| schema.field(s.column_idx as usize).name().clone()).collect();
        assert_eq!(names, sorted, "{stem}");
        for c in rg.columns() {
            assert!(matches!(c.compression(), parquet::basic::Compression::ZSTD(_)), "{stem}");
        }
    }
    let prov = rinspipe::dataset::read_provenance(path).unwrap().expect("provenance");
    assert_eq!(prov["stage"], stage, "{stem}");
    prov
}

#[test]
fn written_tables_match_the_committed_spec() {
    let (r, d) = ingest_with(&[fixtures::path("good.mcap")], &IngestOptions::default());
    let r = r.unwrap();
    let mut seen = 0;
    for o in &r.outputs {
        let path = Path::new(&o.path);
        let stem = path.file_stem().unwrap().to_string_lossy().to_string();
        let prov = check_against_spec(path, "ingest");
        assert_eq!(prov["table"], stem.as_str());
        assert_eq!(prov["inputs"][0]["sha256"].as_str().unwrap().len(), 64);
        assert!(prov["qc_flag_legend"].as_array().unwrap().len() >= 13);
        seen += 1;
    }
    assert_eq!(seen, 7, "imu ×2, turntable ×2, reference, qc_events, rejected");
    drop(d);
}
