//! Parquet tables: writing on a background thread (so decode and encode overlap on two cores),
//! atomic files, provenance metadata; reading back for later stages.
//!
//! Defaults follow ../shared/docs/conventions.md: ZSTD (level [`ZSTD_LEVEL`]) set explicitly,
//! row groups of [`ROW_GROUP_ROWS`], page statistics, `sorting_columns` declared, one `rinspipe`
//! key-value entry holding versioned JSON provenance and no wall-clock time, so identical inputs
//! give byte-identical files.

pub mod atomic;
pub mod columns;
pub mod direct;
pub mod layout;
pub mod manifest;
pub mod provenance;
pub mod spool;
pub mod unit;

use std::fs::File;
use std::io::{BufWriter, Read};
use std::path::{Path, PathBuf};
use std::sync::mpsc::{sync_channel, SyncSender};
use std::thread::JoinHandle;

use arrow_array::RecordBatch;
use arrow_schema::{Schema, SchemaRef};
use parquet::arrow::arrow_writer::ArrowWriterOptions;
use parquet::arrow::{encode_arrow_schema, ArrowWriter, ARROW_SCHEMA_META_KEY};
use parquet::basic::{Compression, Encoding, ZstdLevel};
use parquet::file::metadata::{KeyValue, SortingColumn};
use parquet::file::properties::{EnabledStatistics, WriterProperties};
use parquet::schema::types::ColumnPath;
use serde::Serialize;
use sha2::{Digest, Sha256};

use crate::schema::tables::{ColType, TableDef};
use atomic::AtomicFile;

/// Rows per row group: the low end of the 256k–1M range readers handle well, because a writer
/// holds its open row group in memory (measured: 2^20 made peak RSS grow past 300 MB).
pub const ROW_GROUP_ROWS: usize = 1 << 18;
/// ZSTD level 1: measured on the 10 M-message ingest benchmark, level 3 cost ~0.8 s more CPU
/// (≈ 12 % of the whole ingest) for files 2 % smaller (IMU noise floats barely compress).
pub const ZSTD_LEVEL: i32 = 1;
/// Key of the provenance entry in the Parquet key-value metadata.
pub const PROVENANCE_KEY: &str = "rinspipe";
/// Batches in flight between the decoder and a table's writer thread.
const CHANNEL_DEPTH: usize = 4;

#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("{path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("{path}: parquet: {source}")]
    Parquet { path: String, source: parquet::errors::ParquetError },
    #[error("{path}: writer thread ended unexpectedly")]
    WriterGone { path: String },
}

/// A written table file (also what ingest.json's `outputs` lists: the dataset's manifest).
#[derive(Debug, Clone, Serialize, serde::Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TableOutput {
    pub table: String,
    pub path: String,
    pub rows: u64,
    pub bytes: u64,
    pub sha256: String,
}

pub fn writer_properties(def: &TableDef) -> WriterProperties {
    let sorting: Vec<SortingColumn> = def
        .sorted_by
        .iter()
        .filter_map(|c| def.column_index(c))
        .map(|i| SortingColumn { column_idx: i as i32, descending: false, nulls_first: false })
        .collect();
    let mut b = WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::try_new(ZSTD_LEVEL).unwrap_or_default()))
        .set_max_row_group_row_count(Some(ROW_GROUP_ROWS))
        .set_statistics_enabled(EnabledStatistics::Page)
        .set_sorting_columns(if sorting.is_empty() { None } else { Some(sorting) })
        .set_created_by(concat!("rinspipe ", env!("CARGO_PKG_VERSION")).to_string())
        // Measured: dictionary encoding of sensor floats never pays (every value differs) and was
        // ~15 % of ingest time; keep it for the string columns only.
        .set_dictionary_enabled(false);
    for c in def.columns {
        let path = ColumnPath::from(c.name);
        b = match c.ty {
            // Time stamps, counters, flags: DELTA_BINARY_PACKED stores a regular series in a few
            // bits per row (read by pyarrow, DuckDB, polars, Spark).
            ColType::Int64 | ColType::UInt32 | ColType::TimestampUsUtc => {
                b.set_column_encoding(path, Encoding::DELTA_BINARY_PACKED)
            }
            ColType::Utf8 => b.set_column_dictionary_enabled(path, true),
            ColType::Float64 => b,
        };
    }
    b.build()
}

enum Msg {
    Batch(RecordBatch),
    Finish(String),
}

/// A table being written by its own thread. Dropping it without `finish` removes the
/// temporary file, so no partial file ever appears under the final name.
pub struct TableWriter {
    tx: Option<SyncSender<Msg>>,
    handle: Option<JoinHandle<Result<TableOutput, DatasetError>>>,
    path: PathBuf,
    schema: SchemaRef,
}

impl TableWriter {
    pub fn create(path: &Path, def: &TableDef, table: &str) -> Result<Self, DatasetError> {
        let schema = def.arrow_schema();
        let file =
            AtomicFile::create(path).map_err(|source| DatasetError::Io { path: path.display().to_string(), source })?;
        let props = writer_properties(def);
        let (tx, rx) = sync_channel::<Msg>(CHANNEL_DEPTH);
        let p = path.to_path_buf();
        let sch = schema.clone();
        let table = table.to_string();
        let handle = std::thread::Builder::new()
            .name(format!("write-{table}"))
            .spawn(move || -> Result<TableOutput, DatasetError> {
                yield_to_critical_path();
                let ps = p.display().to_string();
                let pq = |source| DatasetError::Parquet { path: ps.clone(), source };
                let mut file = file;
                // The Arrow schema (field units/frames, and the provenance as schema metadata, which
                // is what pyarrow and polars show) is embedded at the end, once provenance is known.
                let opts = ArrowWriterOptions::new().with_properties(props).with_skip_arrow_metadata(true);
                let sink = BufWriter::with_capacity(1 << 20, file.file_mut());
                let mut w = ArrowWriter::try_new_with_options(sink, sch.clone(), opts).map_err(pq)?;
                let mut rows = 0u64;
                let mut provenance = None;
                for m in rx {
                    match m {
                        Msg::Batch(b) => {
                            rows += b.num_rows() as u64;
                            w.write(&b).map_err(pq)?;
                        }
                        Msg::Finish(json) => {
                            provenance = Some(json);
                            break;
                        }
                    }
                }
                // Channel closed without Finish: the producer failed; the temp file is dropped.
                let Some(json) = provenance else {
                    return Err(DatasetError::WriterGone { path: ps });
                };
                let mut md = sch.metadata().clone();
                md.insert(PROVENANCE_KEY.to_string(), json.clone());
                let with_md = Schema::new_with_metadata(sch.fields().clone(), md);
                w.append_key_value_metadata(KeyValue::new(PROVENANCE_KEY.to_string(), json));
                w.append_key_value_metadata(KeyValue::new(
                    ARROW_SCHEMA_META_KEY.to_string(),
                    encode_arrow_schema(&with_md),
                ));
                let inner = w.into_inner().map_err(pq)?;
                inner.into_inner().map_err(|e| DatasetError::Io { path: ps.clone(), source: e.into_error() })?;
                let io = |source| DatasetError::Io { path: ps.clone(), source };
                file.commit().map_err(io)?;
                let (bytes, sha256) = file_sha256(&p).map_err(io)?;
                Ok(TableOutput { table, path: ps.clone(), rows, bytes, sha256 })
            })
            .map_err(|source| DatasetError::Io { path: path.display().to_string(), source })?;
        Ok(Self { tx: Some(tx), handle: Some(handle), path: path.to_path_buf(), schema })
    }

    pub fn schema(&self) -> &SchemaRef {
        &self.schema
    }

    pub fn write(&mut self, batch: RecordBatch) -> Result<(), DatasetError> {
        let gone = || DatasetError::WriterGone { path: self.path.display().to_string() };
        let tx = self.tx.as_ref().ok_or_else(gone)?;
        if tx.send(Msg::Batch(batch)).is_err() {
            // The thread stopped: surface its error.
            return Err(self.join_err());
        }
        Ok(())
    }

    fn join_err(&mut self) -> DatasetError {
        self.tx = None;
        match self.handle.take().map(|h| h.join()) {
            Some(Ok(Err(e))) => e,
            _ => DatasetError::WriterGone { path: self.path.display().to_string() },
        }
    }

    /// Writes the footer with `provenance_json`, commits the file under its final name.
    pub fn finish(mut self, provenance_json: String) -> Result<TableOutput, DatasetError> {
        let gone = DatasetError::WriterGone { path: self.path.display().to_string() };
        let tx = self.tx.take().ok_or(gone)?;
        let _ = tx.send(Msg::Finish(provenance_json));
        drop(tx);
        match self.handle.take().map(|h| h.join()) {
            Some(Ok(r)) => r,
            _ => Err(DatasetError::WriterGone { path: self.path.display().to_string() }),
        }
    }
}

impl Drop for TableWriter {
    fn drop(&mut self) {
        // Closing the channel without Finish makes the thread discard its temporary file.
        self.tx = None;
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

/// Lowers the calling thread's scheduling priority (nice +10, Linux per-thread).
///
/// The decoder thread is the critical path of ingest; the writer and hashing threads have less
/// work in total. At equal priority the scheduler splits the two cores evenly between all
/// runnable threads and the decoder gets about half a core (measured: 1.5 of 2 cores busy);
/// niced helpers let the decoder keep a core to itself.
pub fn yield_to_critical_path() {
    #[cfg(target_os = "linux")]
    // SAFETY: gettid and setpriority take no pointers; failure only leaves the priority as is.
    unsafe {
        let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
        libc::setpriority(libc::PRIO_PROCESS, tid, 10);
    }
}

/// Size and sha256 (hex) of a file.
pub fn file_sha256(path: &Path) -> std::io::Result<(u64, String)> {
    let mut f = File::open(path)?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    let mut n = 0u64;
    loop {
        let k = f.read(&mut buf)?;
        if k == 0 {
            break;
        }
        n += k as u64;
        h.update(&buf[..k]);
    }
    Ok((n, hex(&h.finalize())))
}

pub fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

/// The manifest's entry for table file `name` (None where it does not list it).
pub fn manifest_entry<'m>(manifest: &'m [TableOutput], name: &str) -> Option<&'m TableOutput> {
    manifest.iter().find(|t| Path::new(&t.path).file_name().is_some_and(|f| f == name))
}

pub const CHANGED: &str = "the file changed after ingest (ingest it again)";

/// The cheap check of a table against its manifest entry: size, then the row count in its
/// footer (run before anything is decoded).
pub fn check_size_rows(p: &Path, m: &TableOutput) -> Result<(), String> {
    let bytes = std::fs::metadata(p).map_err(|e| e.to_string())?.len();
    if bytes != m.bytes {
        return Err(format!("{bytes} bytes where ingest.json records {}: {CHANGED}", m.bytes));
    }
    let rows = parquet_rows(p).map_err(|e| e.to_string())?;
    if rows != m.rows {
        return Err(format!("{rows} rows where ingest.json records {}: {CHANGED}", m.rows));
    }
    Ok(())
}

/// Checks table `p` of dataset `dir` against the dataset's manifest (listed, size, rows).
pub fn check_table(dir: &Path, p: &Path) -> Result<(), String> {
    check_listed(&manifest::IngestManifest::read(dir).map_err(|e| e.to_string())?, p)
}

/// Checks table `p` against a manifest already read, so a caller checking every table reads
/// `ingest.json` once.
pub fn check_listed(manifest: &manifest::IngestManifest, p: &Path) -> Result<(), String> {
    let name = p.file_name().and_then(|n| n.to_str()).unwrap_or_default();
    let m = manifest.table(name).ok_or(
        "not among the tables ingest.json lists: not written by the ingest that made this dataset (a stale file?)",
    )?;
    check_size_rows(p, m)
}

/// Rows of a Parquet file, from its footer.
pub fn parquet_rows(path: &Path) -> Result<u64, DatasetError> {
    use parquet::file::reader::{FileReader, SerializedFileReader};
    let ps = path.display().to_string();
    let f = File::open(path).map_err(|source| DatasetError::Io { path: ps.clone(), source })?;
    let r = SerializedFileReader::new(f).map_err(|source| DatasetError::Parquet { path: ps, source })?;
    Ok(r.metadata().file_metadata().num_rows().max(0) as u64)
}

/// Reads the `rinspipe` provenance JSON of a Parquet file.
pub fn read_provenance(path: &Path) -> Result<Option<serde_json::Value>, DatasetError> {
    use parquet::file::reader::{FileReader, SerializedFileReader};
    let ps = path.display().to_string();
    let f = File::open(path).map_err(|source| DatasetError::Io { path: ps.clone(), source })?;
    let r = SerializedFileReader::new(f).map_err(|source| DatasetError::Parquet { path: ps.clone(), source })?;
    let kv = r.metadata().file_metadata().key_value_metadata();
    Ok(kv
        .and_then(|kv| kv.iter().find(|e| e.key == PROVENANCE_KEY))
        .and_then(|e| e.value.as_deref())
        .and_then(|v| serde_json::from_str(v).ok()))
}
