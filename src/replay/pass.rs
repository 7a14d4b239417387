//! The input side of a replay: one decoding pass over a dataset's tables, shared by every mode
//! of the invocation. Each table is decoded on a thread of its own and every batch goes to each
//! mode that reads the table (a batch's Arrow arrays are reference-counted, so a mode's copy is
//! a few pointer increments, not the data): three modes decode each IMU table once. The input
//! tables are hashed once, on one more thread, for the provenance of every mode.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender};

use arrow_array::{Array, Float64Array, Int64Array, UInt32Array};
use parquet::arrow::arrow_reader::{ParquetRecordBatchReader, ParquetRecordBatchReaderBuilder};
use parquet::arrow::ProjectionMask;

use super::ReplayError;
use crate::dataset::{self, manifest_entry as entry, CHANGED};
use crate::log::metadata::SystemMetadata;
use crate::log::System;

/// IMU table batch length, rows (at 200 Hz: 328 s).
pub const IMU_BATCH_ROWS: usize = 1 << 16;

/// Batches queued per mode ahead of its reader. A mode reads all its tables in time order and
/// every table is read in batches of about the same time span (encoder batches are scaled by the
/// encoder-to-IMU rate ratio), so a mode is never more than about a batch ahead on one table
/// and behind on another. A decoder blocked on a full queue therefore always waits for a mode
/// that is behind on every table and can still make progress: the queues bound memory (a few
/// batches per mode and table, whatever the log length) and cannot deadlock.
const QUEUE_BATCHES: usize = 3;

/// One batch of IMU columns (Arrow arrays: no copy out of the decoded pages).
#[derive(Clone)]
pub struct ImuBatch {
    pub t_ns: Int64Array,
    pub dtheta: [Float64Array; 3],
    pub dv: [Float64Array; 3],
    pub flags: UInt32Array,
}

/// One batch of a turntable table: encoder time and angle.
#[derive(Clone)]
pub struct EncoderBatch {
    pub t_ns: Int64Array,
    pub angle_rad: Float64Array,
    /// Logged status bits and commanded angle (null where not logged).
    pub status: UInt32Array,
    pub commanded_rad: Float64Array,
}

/// Rows of a batch.
pub trait Rows {
    fn rows(&self) -> usize;
}

impl Rows for ImuBatch {
    fn rows(&self) -> usize {
        self.t_ns.len()
    }
}

impl Rows for EncoderBatch {
    fn rows(&self) -> usize {
        self.t_ns.len()
    }
}

/// A mode's queue of one table's batches; `Ok(None)` marks the table's end, so a decoder that
/// vanished without it is an error, never a silently short table.
pub type BatchRx<B> = Receiver<Result<Option<B>, ReplayError>>;

/// The next batch of a queue, None at the table's end.
pub fn next_batch<B>(rx: &BatchRx<B>, table: &str) -> Result<Option<B>, ReplayError> {
    rx.recv().unwrap_or_else(|_| {
        Err(ReplayError::Input {
            path: table.to_string(),
            what: "its decoder ended before the end of the table".into(),
        })
    })
}

/// A batch reader of the named columns of a Parquet table.
pub fn open_columns(path: &Path, names: &[&str], batch_rows: usize) -> Result<ParquetRecordBatchReader, ReplayError> {
    let bad = |what: String| ReplayError::Input { path: path.display().to_string(), what };
    let f = std::fs::File::open(path).map_err(|e| bad(e.to_string()))?;
    let b =
        ParquetRecordBatchReaderBuilder::try_new(f).map_err(|e| bad(format!("not a readable Parquet file: {e}")))?;
    let schema = b.parquet_schema();
    let idx: Vec<usize> = names
        .iter()
        .map(|n| {
            (0..schema.num_columns())
                .find(|&i| schema.column(i).name() == *n)
                .ok_or_else(|| bad(format!("column {n} missing: not a rinspipe table of this kind")))
        })
        .collect::<Result<_, _>>()?;
    let mask = ProjectionMask::leaves(schema, idx);
    b.with_projection(mask).with_batch_size(batch_rows).build().map_err(|e| bad(e.to_string()))
}

/// A column of a batch as its Arrow type, or an error naming the table and column.
pub(super) fn column<A: Array + Clone + 'static>(
    b: &arrow_array::RecordBatch,
    path: &Path,
    name: &str,
    ty: &str,
) -> Result<A, ReplayError> {
    b.column_by_name(name).and_then(|c| c.as_any().downcast_ref::<A>().cloned()).ok_or_else(|| ReplayError::Input {
        path: path.display().to_string(),
        what: format!("column {name} missing or not {ty}"),
    })
}

/// IMU samples of a dataset table, in batches: (t_ns, dθ, dv, qc_flags).
pub struct ImuReader {
    path: PathBuf,
    inner: ParquetRecordBatchReader,
}

impl ImuReader {
    pub fn open(path: &Path) -> Result<Self, ReplayError> {
        Self::with_batch_rows(path, IMU_BATCH_ROWS)
    }

    pub fn with_batch_rows(path: &Path, rows: usize) -> Result<Self, ReplayError> {
        let names =
            ["t_ns", "dtheta_x_rad", "dtheta_y_rad", "dtheta_z_rad", "dv_x_mps", "dv_y_mps", "dv_z_mps", "qc_flags"];
        Ok(Self { path: path.to_path_buf(), inner: open_columns(path, &names, rows.max(1))? })
    }

    pub fn next_batch(&mut self) -> Result<Option<ImuBatch>, ReplayError> {
        let Some(b) = self.inner.next() else { return Ok(None) };
        let b = b.map_err(|e| ReplayError::Input { path: self.path.display().to_string(), what: e.to_string() })?;
        let p = &self.path;
        let f = |n: &str| column::<Float64Array>(&b, p, n, "float64");
        Ok(Some(ImuBatch {
            t_ns: column(&b, p, "t_ns", "int64")?,
            dtheta: [f("dtheta_x_rad")?, f("dtheta_y_rad")?, f("dtheta_z_rad")?],
            dv: [f("dv_x_mps")?, f("dv_y_mps")?, f("dv_z_mps")?],
            flags: column(&b, p, "qc_flags", "uint32")?,
        }))
    }
}

/// Encoder samples of a turntable table, in batches of `batch_rows`.
pub struct EncoderReader {
    path: PathBuf,
    inner: ParquetRecordBatchReader,
}

impl EncoderReader {
    pub fn open(path: &Path, batch_rows: usize) -> Result<Self, ReplayError> {
        let names = ["t_ns", "turntable_angle_rad", "status", "commanded_angle_rad"];
        Ok(Self { path: path.to_path_buf(), inner: open_columns(path, &names, batch_rows)? })
    }

    pub fn next_batch(&mut self) -> Result<Option<EncoderBatch>, ReplayError> {
        let Some(b) = self.inner.next() else { return Ok(None) };
        let b = b.map_err(|e| ReplayError::Input { path: self.path.display().to_string(), what: e.to_string() })?;
        Ok(Some(EncoderBatch {
            t_ns: column(&b, &self.path, "t_ns", "int64")?,
            angle_rad: column(&b, &self.path, "turntable_angle_rad", "float64")?,
            status: column(&b, &self.path, "status", "uint32")?,
            commanded_rad: column(&b, &self.path, "commanded_angle_rad", "float64")?,
        }))
    }
}

/// The subscribers of one table.
struct Fanout<B> {
    txs: Vec<SyncSender<Result<Option<B>, ReplayError>>>,
}

impl<B> Default for Fanout<B> {
    fn default() -> Self {
        Self { txs: Vec::new() }
    }
}

impl<B: Clone + Send + 'static> Fanout<B> {
    fn subscribe(&mut self) -> BatchRx<B> {
        let (tx, rx) = sync_channel(QUEUE_BATCHES);
        self.txs.push(tx);
        rx
    }

    /// Decodes `open()`'s batches on a thread of their own and sends each to every subscriber
    /// still listening (a mode that failed has dropped its queue). A failure to open or decode
    /// the table goes to every subscriber as its error.
    fn start<R: Send + 'static>(
        self,
        table: PathBuf,
        open: impl FnOnce() -> Result<R, ReplayError> + Send + 'static,
        next: impl Fn(&mut R) -> Result<Option<B>, ReplayError> + Send + 'static,
    ) -> Result<(), ReplayError> {
        let mut txs = self.txs;
        if txs.is_empty() {
            return Ok(());
        }
        let name = table.file_stem().and_then(|s| s.to_str()).unwrap_or("table").to_string();
        let table = table.display().to_string();
        let spawned = std::thread::Builder::new().name(format!("decode-{name}")).spawn(move || {
            let fail = |txs: &[SyncSender<_>], e: ReplayError| {
                let (path, what) = match e {
                    ReplayError::Input { path, what } => (path, what),
                    other => (table.clone(), other.to_string()),
                };
                for tx in txs {
                    let _ = tx.send(Err(ReplayError::Input { path: path.clone(), what: what.clone() }));
                }
            };
            let mut rd = match open() {
                Ok(r) => r,
                Err(e) => return fail(&txs, e),
            };
            loop {
                match next(&mut rd) {
                    Ok(Some(b)) => {
                        txs.retain(|tx| tx.send(Ok(Some(b.clone()))).is_ok());
                        if txs.is_empty() {
                            return;
                        }
                    }
                    Ok(None) => {
                        for tx in &txs {
                            let _ = tx.send(Ok(None));
                        }
                        return;
                    }
                    Err(e) => return fail(&txs, e),
                }
            }
        });
        spawned.map(|_| ()).map_err(|e| ReplayError::Internal(format!("starting a decoder thread: {e}")))
    }
}

/// How an input table's sha256 in the provenance was established.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum DigestCheck {
    /// The manifest's (ingest.json `outputs`), with the file's size and row count checked
    /// against it: hashing the 4.6 GB of a 72 h dataset's IMU tables again on every replay cost
    /// more CPU than the joint splice (BENCHMARKS.md). A change that keeps both is caught only
    /// by `verify_inputs`.
    Manifest,
    /// Computed from the file and equal to the manifest's (`verify_inputs`).
    Verified,
    /// None: the rows came from the transient spool of the direct path (`sha256` is empty);
    /// the dataset's `ingest.json` names their source (the simulation and its sha256).
    Spool,
}

/// An input table's sha256 and how it was established.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct InputDigest {
    pub sha256: String,
    pub check: DigestCheck,
    /// The file the rows were read from when it is not the table: the IMU spool.
    pub read_from: Option<PathBuf>,
}

impl InputDigest {
    /// The input as the provenance of a nav table lists it (`table`: the table's path).
    pub fn provenance(&self, table: &Path) -> serde_json::Value {
        let path = self.read_from.as_deref().unwrap_or(table);
        serde_json::json!({"path": path.display().to_string(), "sha256": self.sha256, "sha256_check": self.check})
    }
}

/// Each input table's digest, or why it could not be established (by file name).
pub type Hashes = BTreeMap<String, Result<InputDigest, DigestFailure>>;

/// Why a table's digest is not the manifest's: a dataset that does not match its manifest is
/// refused as a usage error (exit 2: ingest it again), an unreadable file is I/O (exit 1).
#[derive(Debug, Clone)]
pub enum DigestFailure {
    Mismatch(String),
    Io(String),
}

/// A dataset whose table does not match its manifest (exit 2, naming the table).
fn mismatch(p: &Path, what: &str) -> ReplayError {
    ReplayError::Config(format!("{}: {what}", p.display()))
}

/// The digest of the table at `p` (its size and rows already checked against its manifest
/// entry `m`): the manifest's, or with `verify` computed and then equal to the manifest's.
fn digest(p: &Path, m: Option<&dataset::TableOutput>, verify: bool) -> Result<InputDigest, DigestFailure> {
    let m = m.ok_or_else(|| DigestFailure::Mismatch("not among the tables ingest.json lists".into()))?;
    if !verify {
        return Ok(InputDigest { sha256: m.sha256.clone(), check: DigestCheck::Manifest, read_from: None });
    }
    let (_, sha256) = dataset::file_sha256(p).map_err(|e| DigestFailure::Io(e.to_string()))?;
    if m.sha256 != sha256 {
        return Err(DigestFailure::Mismatch(format!(
            "sha256 {sha256} where ingest.json records {}: {CHANGED}",
            m.sha256
        )));
    }
    Ok(InputDigest { sha256, check: DigestCheck::Verified, read_from: None })
}

/// What one mode reads: its queues (None for tables it does not read) and the input hashes.
pub struct ModeInputs {
    pub imu: [Option<BatchRx<ImuBatch>>; 2],
    pub encoder: [Option<BatchRx<EncoderBatch>>; 2],
    hashes: Receiver<Hashes>,
    got: std::cell::OnceCell<Option<Hashes>>,
}

impl ModeInputs {
    /// The digest of `table` (a file of the dataset), when the checking thread is done.
    pub fn sha256(&self, table: &Path) -> Result<InputDigest, ReplayError> {
        let name = table.file_name().and_then(|s| s.to_str()).unwrap_or_default();
        let bad = |what: String| ReplayError::Input { path: table.display().to_string(), what };
        let h = self.got.get_or_init(|| self.hashes.recv().ok());
        match h.as_ref().and_then(|h| h.get(name)) {
            Some(Ok(d)) => Ok(d.clone()),
            Some(Err(DigestFailure::Mismatch(e))) => Err(mismatch(table, e)),
            Some(Err(DigestFailure::Io(e))) => Err(bad(format!("checking the input: {e}"))),
            None if h.is_none() => Err(ReplayError::Internal("the input hashing thread ended early".into())),
            None => Err(bad("not hashed".into())),
        }
    }
}

/// Builder of a shared pass: modes subscribe to the tables they read, then `start` decodes each
/// subscribed table once.
pub struct Pass {
    dataset: PathBuf,
    imu: [Fanout<ImuBatch>; 2],
    encoder: [Fanout<EncoderBatch>; 2],
    hashes: Vec<SyncSender<Hashes>>,
    hash: [bool; 4],
    /// Hash the inputs in full even where the manifest has their sha256.
    verify: bool,
    imu_batch_rows: usize,
    /// The last pass over the spools: free their blocks behind the readers.
    free_spools: bool,
}

/// IMU, then turntable tables of systems a and b (the order of [`ModeInputs`]'s queues).
pub(super) const TABLES: [&str; 4] = crate::dataset::layout::SENSOR_FILES;

impl Pass {
    /// A pass over `dataset`; `verify`: hash every input in full (else the manifest's sha256
    /// after checking size and rows, see [`DigestCheck`]).
    pub fn new(dataset: &Path, verify: bool) -> Self {
        Self {
            dataset: dataset.to_path_buf(),
            imu: Default::default(),
            encoder: Default::default(),
            hashes: Vec::new(),
            hash: [false; 4],
            verify,
            imu_batch_rows: IMU_BATCH_ROWS,
            free_spools: false,
        }
    }

    /// The last pass over the dataset's IMU spools (the run that made them removes them
    /// next): their blocks are freed behind the readers ([`SpoolReader::freeing_behind`]).
    ///
    /// [`SpoolReader::freeing_behind`]: crate::dataset::spool::SpoolReader::freeing_behind
    pub fn freeing_spools(mut self) -> Self {
        self.free_spools = true;
        self
    }

    /// IMU batches of `rows` rows (encoder batches follow); small batches exercise the queues.
    #[cfg(test)]
    pub fn with_imu_batch_rows(mut self, rows: usize) -> Self {
        self.imu_batch_rows = rows.max(1);
        self
    }

    /// A mode reading the IMU tables `imu` and turntable tables `encoder` of systems [a, b].
    pub fn subscribe(&mut self, imu: [bool; 2], encoder: [bool; 2]) -> ModeInputs {
        let (htx, hrx) = sync_channel(1);
        self.hashes.push(htx);
        for k in 0..2 {
            self.hash[k] |= imu[k];
            self.hash[2 + k] |= encoder[k];
        }
        ModeInputs {
            imu: [0, 1].map(|k| imu[k].then(|| self.imu[k].subscribe())),
            encoder: [0, 1].map(|k| encoder[k].then(|| self.encoder[k].subscribe())),
            hashes: hrx,
            got: Default::default(),
        }
    }

    /// Starts the decoders and the hashing thread.
    pub fn start(self) -> Result<(), ReplayError> {
        let files: Vec<&str> = (0..4).filter(|&i| self.hash[i]).map(|i| TABLES[i]).collect();
        let dir = self.dataset.clone();
        // No manifest: not a dataset ingest finished (killed, or tables copied together).
        let meta = super::dataset_manifest(&dir)?;
        let manifest = meta.outputs.clone();
        // The cheap checks before anything is read: a stale or changed table stops every mode.
        for name in &files {
            let p = dir.join(name);
            // A missing file: its decoder says so.
            if p.exists() {
                dataset::check_listed(&meta, &p).map_err(|what| mismatch(&p, &what))?;
            }
        }
        let [ia, ib] = self.imu;
        let mut spooled = Vec::new();
        for (k, fan) in [ia, ib].into_iter().enumerate() {
            let p = self.dataset.join(TABLES[k]);
            // (A table no mode reads is not looked at.)
            let spool = if fan.txs.is_empty() { None } else { spool_of(&meta, &self.dataset, k)? };
            if let Some((sp, rows)) = spool {
                spooled.push((TABLES[k], sp.clone()));
                let free = self.free_spools;
                fan.start(p, move || open_spool(&sp, rows, free), SpoolImu::next_batch)?;
                continue;
            }
            let q = p.clone();
            let rows = self.imu_batch_rows;
            fan.start(p, move || ImuReader::with_batch_rows(&q, rows), ImuReader::next_batch)?;
        }
        let [ea, eb] = self.encoder;
        for (k, fan) in [ea, eb].into_iter().enumerate() {
            let p = self.dataset.join(TABLES[2 + k]);
            let q = p.clone();
            let rows = encoder_batch_rows(meta.log_metadata.of(System::ALL[k]), self.imu_batch_rows);
            fan.start(p, move || EncoderReader::open(&q, rows), EncoderReader::next_batch)?;
        }
        let (verify, txs) = (self.verify, self.hashes);
        std::thread::Builder::new()
            .name("hash-inputs".into())
            .spawn(move || {
                let h: Hashes = files
                    .iter()
                    .map(|&name| {
                        let d = if let Some((_, sp)) = spooled.iter().find(|(t, _)| *t == name) {
                            let read_from = Some(sp.clone());
                            Ok(InputDigest { sha256: String::new(), check: DigestCheck::Spool, read_from })
                        } else {
                            digest(&dir.join(name), entry(&manifest, name), verify)
                        };
                        (name.to_string(), d)
                    })
                    .collect();
                for tx in txs {
                    let _ = tx.send(h.clone());
                }
            })
            .map(|_| ())
            .map_err(|e| ReplayError::Internal(format!("starting the hashing thread: {e}")))
    }
}

/// The spool holding IMU table `k`'s rows, when ingest wrote them to one: checked to be there
/// with the size ingest recorded (the run that made the dataset removes it after its replays).
fn spool_of(
    meta: &crate::dataset::manifest::IngestManifest,
    dataset: &Path,
    k: usize,
) -> Result<Option<(PathBuf, u64)>, ReplayError> {
    let table = TABLES[k].trim_end_matches(".parquet");
    let Some(sp) = meta.spooled.iter().find(|s| s.table == table) else { return Ok(None) };
    let p = dataset.join(crate::dataset::spool::spool_name(table));
    let size = std::fs::metadata(&p).map(|m| m.len()).ok();
    if size != Some(sp.bytes) {
        return Err(ReplayError::Config(format!(
            "{}: this dataset's {table} rows went to a transient spool for the direct run that made it (log = \"direct\"), {}; run it again with keep_sensor_tables = true to keep the IMU tables",
            p.display(),
            match size {
                None => "removed after its replays".to_string(),
                Some(n) => format!("which holds {n} bytes where ingest.json records {}", sp.bytes),
            }
        )));
    }
    Ok(Some((p, sp.rows)))
}

/// IMU batches read from a spool (its path, for errors, and the rows ingest wrote to it).
struct SpoolImu(crate::dataset::spool::SpoolReader, String, u64);

fn open_spool(p: &Path, rows: u64, free: bool) -> Result<SpoolImu, ReplayError> {
    let path = p.display().to_string();
    crate::dataset::spool::SpoolReader::open(p)
        .map(|r| SpoolImu(if free { r.freeing_behind(p) } else { r }, path.clone(), rows))
        .map_err(|e| ReplayError::Input { path, what: e.to_string() })
}

impl SpoolImu {
    /// The next block as a batch (the reader's errors name the byte offset); at the end, the
    /// rows read must be the rows ingest wrote.
    fn next_batch(&mut self) -> Result<Option<ImuBatch>, ReplayError> {
        let bad = |what: String| ReplayError::Input { path: self.1.clone(), what };
        let b = self.0.next_block().map_err(|e| bad(e.to_string()))?;
        if b.is_none() && self.0.rows() != self.2 {
            return Err(bad(format!("{} rows where ingest.json records {}", self.0.rows(), self.2)));
        }
        Ok(b.map(|b| {
            let [a, b2, c, d, e, f] = b.increments;
            ImuBatch {
                t_ns: Int64Array::from(b.t_ns),
                dtheta: [Float64Array::from(a), Float64Array::from(b2), Float64Array::from(c)],
                dv: [Float64Array::from(d), Float64Array::from(e), Float64Array::from(f)],
                flags: UInt32Array::from(b.qc_flags),
            }
        }))
    }
}

/// Encoder batch length giving the time span of an IMU batch of `imu_rows` (rates from the log
/// metadata; a quarter of the IMU batch, the 50 Hz / 200 Hz of the RINS logs, when not stated).
fn encoder_batch_rows(meta: &SystemMetadata, imu_rows: usize) -> usize {
    match (meta.imu_rate_hz, meta.turntable_rate_hz) {
        (Some(i), Some(e)) if i > 0.0 && e > 0.0 => ((imu_rows as f64 * e / i).round() as usize).max(1),
        _ => (imu_rows / 4).max(1),
    }
}

/// Row-at-a-time reading of a queue of batches, in place (no copy of the samples).
pub struct Cursor<B> {
    rx: BatchRx<B>,
    table: String,
    batch: Option<B>,
    i: usize,
    done: bool,
}

impl<B: Rows> Cursor<B> {
    pub fn new(rx: BatchRx<B>, table: &Path) -> Self {
        Self { rx, table: table.display().to_string(), batch: None, i: 0, done: false }
    }

    /// The batch holding the current row and its index; None at the table's end.
    #[inline]
    pub fn current(&mut self) -> Result<Option<(&B, usize)>, ReplayError> {
        while !self.done && self.batch.as_ref().is_none_or(|b| self.i >= b.rows()) {
            match next_batch(&self.rx, &self.table)? {
                Some(b) => {
                    self.batch = Some(b);
                    self.i = 0;
                }
                None => {
                    self.batch = None;
                    self.done = true;
                }
            }
        }
        Ok(self.batch.as_ref().map(|b| (b, self.i)))
    }

    /// Moves past the current row.
    #[inline]
    pub fn advance(&mut self) {
        self.i += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicUsize, Ordering};
    use std::sync::Arc;

    /// A fan-out over `n` batches of `k` rows counting the decoder's calls.
    fn counted(n: usize, subscribers: usize) -> (Vec<BatchRx<EncoderBatch>>, Arc<AtomicUsize>) {
        let mut fan = Fanout::<EncoderBatch>::default();
        let rxs = (0..subscribers).map(|_| fan.subscribe()).collect();
        let calls = Arc::new(AtomicUsize::new(0));
        let c = calls.clone();
        fan.start(
            PathBuf::from("turntable_a.parquet"),
            || Ok(0usize),
            move |i: &mut usize| {
                c.fetch_add(1, Ordering::SeqCst);
                *i += 1;
                Ok((*i <= n).then(|| EncoderBatch {
                    t_ns: Int64Array::from_iter_values([*i as i64]),
                    angle_rad: Float64Array::from_iter_values([*i as f64]),
                    status: UInt32Array::from_iter_values([0]),
                    commanded_rad: Float64Array::from(vec![None::<f64>]),
                }))
            },
        )
        .unwrap();
        (rxs, calls)
    }

    #[test]
    fn every_subscriber_gets_every_batch_from_one_decode() {
        let (rxs, calls) = counted(20, 3);
        // Readers in lock step on their own threads, as the modes are.
        let got: Vec<Vec<i64>> = std::thread::scope(|sc| {
            let hs: Vec<_> = rxs
                .into_iter()
                .map(|rx| {
                    sc.spawn(move || {
                        let mut v = Vec::new();
                        while let Some(b) = next_batch(&rx, "t").unwrap() {
                            v.push(b.t_ns.value(0));
                        }
                        v
                    })
                })
                .collect();
            hs.into_iter().map(|h| h.join().unwrap()).collect()
        });
        let want: Vec<i64> = (1..=20).collect();
        assert!(got.iter().all(|g| *g == want), "{got:?}");
        // 20 batches and the end: decoded once for all three.
        assert_eq!(calls.load(Ordering::SeqCst), 21);
    }

    #[test]
    fn a_mode_that_stops_reading_does_not_block_the_others() {
        let (mut rxs, _) = counted(50, 2);
        drop(rxs.remove(0));
        let mut n = 0;
        while next_batch(&rxs[0], "t").unwrap().is_some() {
            n += 1;
        }
        assert_eq!(n, 50);
    }

    #[test]
    fn a_missing_table_is_each_subscribers_error_and_a_lost_decoder_is_not_an_end() {
        let mut fan = Fanout::<ImuBatch>::default();
        let (a, b) = (fan.subscribe(), fan.subscribe());
        let p = PathBuf::from("/nonexistent/imu_b.parquet");
        let q = p.clone();
        fan.start(p, move || ImuReader::open(&q), ImuReader::next_batch).unwrap();
        for rx in [a, b] {
            let e = next_batch(&rx, "imu_b").err().expect("an error").to_string();
            assert!(e.contains("/nonexistent/imu_b.parquet"), "{e}");
        }
        // A queue whose sender is gone without the end marker.
        let (tx, rx) = sync_channel::<Result<Option<ImuBatch>, ReplayError>>(1);
        drop(tx);
        let e = next_batch(&rx, "imu_a.parquet").err().expect("an error").to_string();
        assert!(e.contains("imu_a.parquet") && e.contains("ended before the end"), "{e}");
    }

    #[test]
    fn encoder_batches_span_the_imu_batches_time() {
        let meta =
            |imu, tt| SystemMetadata { imu_rate_hz: Some(imu), turntable_rate_hz: Some(tt), ..Default::default() };
        assert_eq!(encoder_batch_rows(&meta(200.0, 50.0), IMU_BATCH_ROWS), IMU_BATCH_ROWS / 4);
        assert_eq!(encoder_batch_rows(&meta(100.0, 100.0), IMU_BATCH_ROWS), IMU_BATCH_ROWS);
        assert_eq!(encoder_batch_rows(&SystemMetadata::default(), 400), 100);
    }
}
