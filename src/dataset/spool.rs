//! The IMU spool: a transient file of the columns a replay reads from an IMU table (`t_ns`,
//! `dtheta_*_rad`, `dv_*_mps`, `qc_flags`), raw little-endian, for the direct path
//! (`study.log = "direct"` without `keep_sensor_tables`).
//!
//! Why it exists: the joint replay needs ingest's whole-log estimates (B's clock fit, the
//! encoder noise) before its first sample, so it cannot run beside ingest; something must hold
//! the rows in between. A 72 h seed's IMU tables cost ~30 s of CPU to encode as zstd Parquet
//! and ~7 s to decode — most of the seed — where this file is written and read at the disk's
//! speed with `O_DIRECT` (60 bytes per sample, 6.2 GB for 72 h, removed after the replays).
//! The values are the table's bits, so a replay of the spool equals a replay of the table.
//!
//! Layout: blocks of up to [`BLOCK_ROWS`] rows, each a 16-byte header (`RSPL`, version, rows,
//! CRC-32 of the block's columns) and then the columns one after another: `t_ns` i64, the six
//! increments f64 (`dtheta_{x,y,z}_rad`, then `dv_{x,y,z}_mps`), `qc_flags` u32 (padded to 8
//! bytes). A file that ends inside a block, has a
//! bad header or a block whose bytes changed after they were written (the CRC; the file is read
//! back seconds to minutes after it was written, past the page cache) is an error naming the
//! file and the byte offset.

use std::fs::File;
use std::io::{self, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::mpsc::{sync_channel, SyncSender};
use std::thread::JoinHandle;

use arrow_buffer::ToByteSlice;

#[cfg(not(target_endian = "little"))]
compile_error!("the IMU spool is written in native byte order, which must be little-endian");

use super::direct::{DirectReader, DirectWriter};

const MAGIC: &[u8; 4] = b"RSPL";
/// 2: the header's last word holds the CRC-32 of the block's columns (1 had 0 there).
const VERSION: u32 = 2;
const HEADER: usize = 16;
/// Rows per block (the replay's IMU batch length).
pub const BLOCK_ROWS: usize = 1 << 16;
/// Blocks queued for the writer thread.
const IN_FLIGHT: usize = 4;

/// The spool file of an IMU table (`imu_a` → `imu_a.spool`).
pub fn spool_name(table: &str) -> String {
    format!("{table}.spool")
}

/// One block of rows, decoded.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SpoolBlock {
    pub t_ns: Vec<i64>,
    pub increments: [Vec<f64>; 6],
    pub qc_flags: Vec<u32>,
}

fn bytes_of_block(rows: usize) -> usize {
    HEADER + rows * (8 + 6 * 8) + (rows * 4).next_multiple_of(8)
}

impl SpoolBlock {
    /// An empty block with room for `rows` rows.
    pub fn with_capacity(rows: usize) -> Self {
        Self {
            t_ns: Vec::with_capacity(rows),
            increments: std::array::from_fn(|_| Vec::with_capacity(rows)),
            qc_flags: Vec::with_capacity(rows),
        }
    }

    /// Appends one row: its time, the three angle then the three velocity increments, its flags.
    #[inline]
    pub fn push(&mut self, t_ns: i64, dtheta_rad: &[f64; 3], dv_mps: &[f64; 3], qc_flags: u32) {
        self.t_ns.push(t_ns);
        for i in 0..3 {
            self.increments[i].push(dtheta_rad[i]);
            self.increments[3 + i].push(dv_mps[i]);
        }
        self.qc_flags.push(qc_flags);
    }

    pub fn len(&self) -> usize {
        self.t_ns.len()
    }

    pub fn is_empty(&self) -> bool {
        self.t_ns.is_empty()
    }

    /// Empties the block, keeping its room.
    pub fn clear(&mut self) {
        self.t_ns.clear();
        self.increments.iter_mut().for_each(Vec::clear);
        self.qc_flags.clear();
    }
}

/// Encodes rows (columns of equal length) as blocks of at most [`BLOCK_ROWS`] appended to `out`.
fn encode(b: &SpoolBlock, out: &mut Vec<u8>) -> Result<(), String> {
    let n = b.len();
    if b.increments.iter().any(|c| c.len() != n) || b.qc_flags.len() != n {
        return Err(format!("columns of unequal length (t_ns has {n} rows)"));
    }
    for from in (0..n).step_by(BLOCK_ROWS) {
        let rows = (n - from).min(BLOCK_ROWS);
        out.reserve(bytes_of_block(rows));
        let header_at = out.len();
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&VERSION.to_le_bytes());
        out.extend_from_slice(&(rows as u32).to_le_bytes());
        out.extend_from_slice(&0u32.to_le_bytes());
        // The native bytes are little-endian on every target we build for (the compile_error above).
        out.extend_from_slice(b.t_ns[from..from + rows].to_byte_slice());
        for c in &b.increments {
            out.extend_from_slice(c[from..from + rows].to_byte_slice());
        }
        out.extend_from_slice(b.qc_flags[from..from + rows].to_byte_slice());
        if rows % 2 == 1 {
            out.extend_from_slice(&[0; 4]);
        }
        let crc = crc32fast::hash(&out[header_at + HEADER..]);
        out[header_at + 12..header_at + HEADER].copy_from_slice(&crc.to_le_bytes());
    }
    Ok(())
}

/// What a finished spool holds.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpoolOutput {
    /// The table whose rows it holds (`imu_a`).
    pub table: String,
    pub path: String,
    pub rows: u64,
    pub bytes: u64,
}

/// Writes a spool on a thread of its own (`O_DIRECT` where the file system allows it).
pub struct SpoolWriter {
    table: String,
    path: PathBuf,
    tx: Option<SyncSender<Vec<u8>>>,
    handle: Option<JoinHandle<io::Result<u64>>>,
    rows: u64,
}

impl SpoolWriter {
    /// Creates the file, registered for removal on SIGINT/SIGTERM (a 72 h spool is 3 GB).
    pub fn create(path: &Path, table: &str) -> io::Result<Self> {
        let mut file = File::create(path)?;
        super::atomic::register_temporary(path);
        let shown = path.display().to_string();
        let (tx, rx) = sync_channel::<Vec<u8>>(IN_FLIGHT);
        let handle = std::thread::Builder::new().name(format!("spool-{table}")).spawn(move || {
            let named = |e: io::Error| io::Error::new(e.kind(), format!("{shown}: {e}"));
            let mut w = DirectWriter::new(&mut file).map_err(named)?;
            let mut bytes = 0u64;
            for b in rx {
                w.write_all(&b).map_err(named)?;
                bytes += b.len() as u64;
            }
            // No fsync: the file lives only as long as the run that reads it.
            w.flush().map_err(named)?;
            Ok(bytes)
        })?;
        Ok(Self { table: table.into(), path: path.into(), tx: Some(tx), handle: Some(handle), rows: 0 })
    }

    /// Appends rows.
    pub fn write(&mut self, b: &SpoolBlock) -> io::Result<()> {
        let mut buf = Vec::new();
        encode(b, &mut buf).map_err(|e| io::Error::other(format!("{}: {e}", self.path.display())))?;
        self.rows += b.len() as u64;
        let sent = self.tx.as_ref().is_some_and(|tx| tx.send(buf).is_ok());
        if sent {
            Ok(())
        } else {
            // The thread stopped: its error says why.
            let stopped = io::Error::other(format!("{}: the spool writer stopped", self.path.display()));
            Err(self.join().err().unwrap_or(stopped))
        }
    }

    fn join(&mut self) -> io::Result<u64> {
        self.tx = None;
        match self.handle.take() {
            Some(h) => h
                .join()
                .map_err(|_| io::Error::other(format!("{}: the spool writer thread panicked", self.path.display())))?,
            None => Err(io::Error::other(format!("{}: the spool writer already stopped", self.path.display()))),
        }
    }

    /// Closes the file.
    pub fn finish(mut self) -> io::Result<SpoolOutput> {
        let bytes = self.join()?;
        Ok(SpoolOutput { table: self.table.clone(), path: self.path.display().to_string(), rows: self.rows, bytes })
    }
}

impl Drop for SpoolWriter {
    fn drop(&mut self) {
        if self.handle.is_some() {
            let _ = self.join();
        }
    }
}

/// Reads a spool's blocks in order.
pub struct SpoolReader {
    path: String,
    r: DirectReader,
    at: u64,
    rows: u64,
    buf: Vec<u8>,
}

impl SpoolReader {
    pub fn open(path: &Path) -> io::Result<Self> {
        let r = DirectReader::new(File::open(path)?);
        Ok(Self { path: path.display().to_string(), r, at: 0, rows: 0, buf: Vec::new() })
    }

    /// The spool's last read: its blocks are given back to the file system behind the reader
    /// ([`DirectReader::free_behind`]), so the removal that follows is quick.
    pub fn freeing_behind(mut self, path: &Path) -> Self {
        self.r.free_behind(path);
        self
    }

    /// Rows read so far.
    pub fn rows(&self) -> u64 {
        self.rows
    }

    fn bad(&self, what: String) -> io::Error {
        io::Error::new(io::ErrorKind::InvalidData, format!("{}: byte {}: {what}", self.path, self.at))
    }

    /// The next block, None at the end of the file.
    pub fn next_block(&mut self) -> io::Result<Option<SpoolBlock>> {
        let mut h = [0u8; HEADER];
        let mut got = 0;
        while got < HEADER {
            match self.r.read(&mut h[got..])? {
                0 if got == 0 => return Ok(None),
                0 => return Err(self.bad(format!("the file ends inside a block header ({got} of {HEADER} bytes)"))),
                n => got += n,
            }
        }
        let word = |i: usize| u32::from_le_bytes([h[i], h[i + 1], h[i + 2], h[i + 3]]);
        if h.iter().all(|&b| b == 0) {
            // What a hole reads as: a run frees its spools behind their last reading.
            return Err(self.bad(
                "a block header of zeros: this part of the spool was freed (its run's replays read it last) or never written"
                    .into(),
            ));
        }
        if &h[..4] != MAGIC || word(4) != VERSION {
            return Err(self.bad(format!("not a block of a rinspipe IMU spool (version {VERSION})")));
        }
        let rows = word(8) as usize;
        if rows == 0 || rows > BLOCK_ROWS {
            return Err(self.bad(format!("a block of {rows} rows (1 … {BLOCK_ROWS})")));
        }
        let len = bytes_of_block(rows) - HEADER;
        self.buf.resize(len, 0);
        if let Err(e) = self.r.read_exact(&mut self.buf) {
            return Err(self.bad(format!("the file ends inside a block of {rows} rows ({e})")));
        }
        let (stored, computed) = (word(12), crc32fast::hash(&self.buf));
        if stored != computed {
            return Err(self.bad(format!(
                "the block of {rows} rows fails its CRC-32 (stored {stored:08x}, computed {computed:08x}): \
                 its bytes changed after they were written"
            )));
        }
        self.at += (HEADER + len) as u64;
        self.rows += rows as u64;
        let b = &self.buf;
        let f64s = |k: usize| -> Vec<f64> {
            let from = rows * 8 * (1 + k);
            b[from..from + rows * 8]
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8])))
                .collect()
        };
        let t_ns = b[..rows * 8].chunks_exact(8).map(|c| i64::from_le_bytes(c.try_into().unwrap_or([0; 8]))).collect();
        let increments = [0, 1, 2, 3, 4, 5].map(f64s);
        let from = rows * 8 * 7;
        let qc_flags = b[from..from + rows * 4]
            .chunks_exact(4)
            .map(|c| u32::from_le_bytes(c.try_into().unwrap_or([0; 4])))
            .collect();
        Ok(Some(SpoolBlock { t_ns, increments, qc_flags }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn batch(n: usize, k: i64) -> SpoolBlock {
        let mut b = SpoolBlock::with_capacity(n);
        for i in 0..n {
            let v = |j: usize| (i as f64 + j as f64 * 0.1).sin() * 1e-5;
            b.push(k * 1_000_000 + i as i64 * 5, &[v(0), v(1), v(2)], &[v(3), v(4), v(5)], i as u32 % 7);
        }
        b
    }

    #[test]
    fn a_spool_reads_back_the_bits_it_was_given_in_blocks() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("imu_a.spool");
        let mut w = SpoolWriter::create(&p, "imu_a").unwrap();
        // Odd sizes: the padding of the flags, a batch longer than a block.
        let sizes = [1usize, 3, BLOCK_ROWS + 5, 1000];
        for (k, n) in sizes.iter().enumerate() {
            w.write(&batch(*n, k as i64)).unwrap();
        }
        let out = w.finish().unwrap();
        assert_eq!(out.rows, sizes.iter().sum::<usize>() as u64);
        assert_eq!(out.bytes, std::fs::metadata(&p).unwrap().len());
        let mut r = SpoolReader::open(&p).unwrap();
        let mut got = Vec::new();
        while let Some(b) = r.next_block().unwrap() {
            got.push(b);
        }
        assert_eq!(got.len(), 5, "the long batch is two blocks");
        let want: Vec<(i64, [u64; 6], u32)> = sizes
            .iter()
            .enumerate()
            .flat_map(|(k, n)| {
                let b = batch(*n, k as i64);
                (0..*n)
                    .map(move |i| (b.t_ns[i], [0, 1, 2, 3, 4, 5].map(|j| b.increments[j][i].to_bits()), b.qc_flags[i]))
            })
            .collect();
        let have: Vec<(i64, [u64; 6], u32)> = got
            .iter()
            .flat_map(|b| {
                (0..b.t_ns.len())
                    .map(move |i| (b.t_ns[i], [0, 1, 2, 3, 4, 5].map(|j| b.increments[j][i].to_bits()), b.qc_flags[i]))
            })
            .collect();
        assert_eq!(have, want);
    }

    #[test]
    fn a_cut_or_foreign_spool_is_an_error_naming_file_and_offset() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("imu_b.spool");
        let mut w = SpoolWriter::create(&p, "imu_b").unwrap();
        w.write(&batch(10, 0)).unwrap();
        w.write(&batch(10, 1)).unwrap();
        let out = w.finish().unwrap();
        let bytes = std::fs::read(&p).unwrap();
        let block = out.bytes as usize / 2;
        for (cut, what) in [(block + 7, "inside a block header"), (block + HEADER + 9, "inside a block of 10 rows")] {
            std::fs::write(&p, &bytes[..cut]).unwrap();
            let mut r = SpoolReader::open(&p).unwrap();
            assert!(r.next_block().unwrap().is_some());
            let e = r.next_block().unwrap_err().to_string();
            assert!(e.contains("imu_b.spool") && e.contains(&format!("byte {block}")) && e.contains(what), "{e}");
        }
        // One bit flipped in the second block's flags: that block is refused, at its offset.
        let mut flipped = bytes.clone();
        flipped[block + HEADER + 10 * 56 + 5] ^= 0x10;
        std::fs::write(&p, &flipped).unwrap();
        let mut r = SpoolReader::open(&p).unwrap();
        assert!(r.next_block().unwrap().is_some());
        let e = r.next_block().unwrap_err().to_string();
        assert!(e.contains(&format!("byte {block}")) && e.contains("CRC-32") && e.contains("10 rows"), "{e}");
        let mut foreign = bytes.clone();
        foreign[0] = b'X';
        std::fs::write(&p, &foreign).unwrap();
        let e = SpoolReader::open(&p).unwrap().next_block().unwrap_err().to_string();
        assert!(e.contains("byte 0") && e.contains("not a block"), "{e}");
        // A part freed behind a last reading reads as zeros (a hole): said so, not "foreign".
        let mut holed = bytes.clone();
        holed[block..].fill(0);
        std::fs::write(&p, &holed).unwrap();
        let mut r = SpoolReader::open(&p).unwrap();
        assert!(r.next_block().unwrap().is_some());
        let e = r.next_block().unwrap_err().to_string();
        assert!(e.contains(&format!("byte {block}")) && e.contains("freed"), "{e}");
        let mut huge = bytes;
        huge[8..12].copy_from_slice(&u32::MAX.to_le_bytes());
        std::fs::write(&p, &huge).unwrap();
        let e = SpoolReader::open(&p).unwrap().next_block().unwrap_err().to_string();
        assert!(e.contains("rows"), "{e}");
    }
}
