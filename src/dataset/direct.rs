//! Large files read and written past the page cache (Linux `O_DIRECT`).
//!
//! A simulated 72 h log is 10 GB written once, front to back, and read once by ingest.
//! Through the page cache every 4 KiB page of it is allocated and copied; on the project's VM
//! that ran at 0.4 GB/s writing and 0.5 GB/s reading a file not in the cache (the kernel's
//! time, BENCHMARKS.md), where `O_DIRECT` transfers of aligned blocks run at 1.9 and 2.4 GB/s
//! and leave the cache to what is read again. The bytes are the same either way. Where the
//! file system refuses `O_DIRECT` (tmpfs, some network file systems) both fall back to
//! ordinary buffered I/O.

use std::fs::File;
use std::io::{self, Read, Seek, SeekFrom, Write};
use std::os::fd::AsRawFd;
use std::os::unix::fs::FileExt;

/// Alignment of buffer addresses, file offsets and lengths for `O_DIRECT` (the largest logical
/// block size in use; 512-byte devices accept it too).
const ALIGN: usize = 4096;
/// Bytes gathered before a write: large enough that the device streams.
const BLOCK: usize = 8 << 20;

/// A buffer of `len` bytes at an `ALIGN`ed address (inside a slightly larger allocation).
struct Block {
    storage: Vec<u8>,
    start: usize,
    len: usize,
}

impl Block {
    fn new(len: usize) -> Self {
        let storage = vec![0u8; len + ALIGN];
        let start = storage.as_ptr().align_offset(ALIGN);
        Self { storage, start, len }
    }
    fn bytes(&self) -> &[u8] {
        &self.storage[self.start..self.start + self.len]
    }
    fn bytes_mut(&mut self) -> &mut [u8] {
        &mut self.storage[self.start..self.start + self.len]
    }
}

/// A `Write` over a file opened for writing, at its start, that sends whole aligned blocks
/// with `O_DIRECT` and the unaligned tail, at `flush`, through the page cache.
pub struct DirectWriter<'a> {
    file: &'a mut File,
    buf: Block,
    filled: usize,
    pos: u64,
    direct: bool,
}

/// Sets or clears `O_DIRECT` on an open file (Linux allows changing it with `F_SETFL`).
fn set_direct(file: &File, on: bool) -> io::Result<()> {
    let fd = file.as_raw_fd();
    // SAFETY: fcntl on a file descriptor we own, with integer arguments only.
    let flags = unsafe { libc::fcntl(fd, libc::F_GETFL) };
    if flags < 0 {
        return Err(io::Error::last_os_error());
    }
    let want = if on { flags | libc::O_DIRECT } else { flags & !libc::O_DIRECT };
    // SAFETY: as above.
    if unsafe { libc::fcntl(fd, libc::F_SETFL, want) } < 0 {
        return Err(io::Error::last_os_error());
    }
    Ok(())
}

impl<'a> DirectWriter<'a> {
    /// Writes `file` from its start (it must be empty or be overwritten from offset 0).
    pub fn new(file: &'a mut File) -> io::Result<Self> {
        file.seek(SeekFrom::Start(0))?;
        let direct = set_direct(file, true).is_ok();
        Ok(Self { file, buf: Block::new(BLOCK), filled: 0, pos: 0, direct })
    }

    /// Writes the first `n` gathered bytes (a multiple of `ALIGN` while direct) and keeps the rest.
    fn write_out(&mut self, n: usize) -> io::Result<()> {
        match self.file.write_all(&self.buf.bytes()[..n]) {
            Ok(()) => {}
            // The file system took the flag but refuses the write: buffered from here on. A
            // failed O_DIRECT write has written nothing, so the file position is unchanged.
            Err(e) if self.direct && e.raw_os_error() == Some(libc::EINVAL) => {
                set_direct(self.file, false)?;
                self.direct = false;
                let offset = self.pos - self.filled as u64;
                self.file.seek(SeekFrom::Start(offset))?;
                self.file.write_all(&self.buf.bytes()[..n])?;
            }
            Err(e) => return Err(e),
        }
        self.buf.bytes_mut().copy_within(n..self.filled, 0);
        self.filled -= n;
        Ok(())
    }
}

impl Write for DirectWriter<'_> {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let n = buf.len().min(BLOCK - self.filled);
        let at = self.filled;
        self.buf.bytes_mut()[at..at + n].copy_from_slice(&buf[..n]);
        self.filled += n;
        self.pos += n as u64;
        if self.filled == BLOCK {
            self.write_out(BLOCK)?;
        }
        Ok(n)
    }

    /// Writes everything gathered: the aligned part directly, the tail buffered (so the file
    /// is complete; later writes, if any, are buffered too).
    fn flush(&mut self) -> io::Result<()> {
        if self.direct {
            let aligned = self.filled / ALIGN * ALIGN;
            if aligned > 0 {
                self.write_out(aligned)?;
            }
            if self.filled > 0 {
                set_direct(self.file, false)?;
                self.direct = false;
            }
        }
        if self.filled > 0 {
            self.write_out(self.filled)?;
        }
        self.file.flush()
    }
}

impl Seek for DirectWriter<'_> {
    /// Only the current position can be asked for: the writer is sequential.
    fn seek(&mut self, to: SeekFrom) -> io::Result<u64> {
        match to {
            SeekFrom::Current(0) => Ok(self.pos),
            _ => Err(io::Error::new(io::ErrorKind::Unsupported, "DirectWriter writes sequentially")),
        }
    }
}

/// Bytes read per block: large enough that the device streams.
const READ_BLOCK: usize = 4 << 20;

/// Reads the aligned block at `at` (`O_DIRECT` if the file has it; where the file system
/// refuses it after all, the flag is cleared and the read done buffered). Returns its length:
/// short only at the end of the file.
fn read_block(file: &File, blk: &mut Block, at: u64) -> io::Result<usize> {
    let buf = blk.bytes_mut();
    let mut got = 0;
    while got < READ_BLOCK {
        match file.read_at(&mut buf[got..], at + got as u64) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) if e.raw_os_error() == Some(libc::EINVAL) && got % ALIGN == 0 => {
                // Only a direct read fails so; a second EINVAL, buffered, is returned.
                set_direct(file, false)?;
                match file.read_at(&mut buf[got..], at + got as u64) {
                    Ok(0) => break,
                    Ok(n) => got += n,
                    Err(e) => return Err(e),
                }
            }
            Err(e) => return Err(e),
        }
        // A direct read returns short only at the end of the file.
        if got % ALIGN != 0 {
            break;
        }
    }
    Ok(got)
}

/// The block after the one just read, being read on a thread of its own meanwhile.
struct ReadAhead {
    requests: std::sync::mpsc::SyncSender<(u64, Block)>,
    done: std::sync::mpsc::Receiver<(u64, Block, io::Result<usize>)>,
    /// Offset of the block in flight, if any.
    pending: Option<u64>,
}

/// A `Read + Seek` over a file that reads aligned 4 MiB blocks with `O_DIRECT` (positioned
/// reads, so a seek costs nothing until the next read) and hands out bytes from the block.
/// While the caller works on a block the next one is read on a helper thread (a direct read
/// has no kernel read-ahead): sequential scans wait for the device only at their start.
pub struct DirectReader {
    file: File,
    block: Block,
    /// The second buffer, when it is not with the read-ahead thread.
    spare: Option<Block>,
    ahead: Option<ReadAhead>,
    /// File offset of the block in the buffer and its valid length.
    block_at: u64,
    block_len: usize,
    pos: u64,
    size: u64,
    /// Frees the blocks already read (see [`DirectReader::free_behind`]).
    freer: Option<FreeBehind>,
}

impl DirectReader {
    pub fn new(file: File) -> Self {
        let _ = set_direct(&file, true);
        let size = file.metadata().map_or(u64::MAX, |m| m.len());
        // The helper reads through its own descriptor of the same open file (same flags).
        let ahead = file.try_clone().ok().and_then(|f| {
            let (requests, work) = std::sync::mpsc::sync_channel::<(u64, Block)>(1);
            let (tx, done) = std::sync::mpsc::sync_channel(1);
            std::thread::Builder::new()
                .name("read-ahead".into())
                .spawn(move || {
                    for (at, mut blk) in work {
                        let r = read_block(&f, &mut blk, at);
                        if tx.send((at, blk, r)).is_err() {
                            break;
                        }
                    }
                })
                .ok()
                .map(|_| ReadAhead { requests, done, pending: None })
        });
        Self {
            file,
            block: Block::new(READ_BLOCK),
            spare: Some(Block::new(READ_BLOCK)),
            ahead,
            block_at: 0,
            block_len: 0,
            pos: 0,
            size,
            freer: None,
        }
    }

    /// From here on, the blocks before the one being read are given back to the file system
    /// as the reader passes them (holes punched, the size kept), on a thread of their own: for
    /// a transient file read once, front to back, and removed afterwards. Where the file
    /// system frees blocks slowly — the project's VM mounts ext4 with `discard`, and removing
    /// a 3 GB spool took 2.6–3 s, all of it waiting on the device — that wait then overlaps
    /// the reading instead of following it. A read before the freed part is an error, never
    /// zeros. Where no writable descriptor or thread can be had, or the file system cannot
    /// punch holes (`EOPNOTSUPP`), nothing is freed early; the removal frees it all as before.
    pub fn free_behind(&mut self, path: &std::path::Path) {
        self.freer = FreeBehind::start(path);
    }

    /// Makes the buffer hold the aligned block with `self.pos`, then asks for the next one.
    fn fill(&mut self) -> io::Result<()> {
        let at = self.pos / ALIGN as u64 * ALIGN as u64;
        if let Some(f) = self.freer.as_mut() {
            f.passed(at, false)?;
        }
        let mut have = None;
        if let Some(a) = self.ahead.as_mut() {
            if let Some(p) = a.pending.take() {
                let (_, blk, r) = a.done.recv().map_err(|_| io::Error::other("the read-ahead thread stopped"))?;
                if p == at {
                    self.spare = Some(std::mem::replace(&mut self.block, blk));
                    have = Some(r?);
                } else {
                    // A seek elsewhere: the block read ahead is not the one wanted.
                    self.spare = Some(blk);
                }
            }
        }
        let len = match have {
            Some(n) => n,
            None => read_block(&self.file, &mut self.block, at)?,
        };
        (self.block_at, self.block_len) = (at, len);
        let next = at + READ_BLOCK as u64;
        if let (Some(a), true) = (self.ahead.as_mut(), len == READ_BLOCK && next < self.size) {
            if let Some(blk) = self.spare.take() {
                match a.requests.send((next, blk)) {
                    Ok(()) => a.pending = Some(next),
                    Err(e) => self.spare = Some(e.0 .1),
                }
            }
        }
        Ok(())
    }
}

impl Drop for DirectReader {
    /// A file read to its end is freed to its end too.
    fn drop(&mut self) {
        if let (Some(f), true) = (self.freer.as_mut(), self.pos >= self.size) {
            let _ = f.passed(self.size, true);
        }
    }
}

/// Bytes freed at a time: one call per many blocks read, and short calls, since a punch holds
/// the file's lock and the reader's next block waits for it. 256 MiB took 0.24 s on the
/// project's VM, and the spools' read-ahead threads were seen waiting through it; 64 MiB takes
/// ~60 ms, about what the replays of a 72 h seed take to use one 4 MiB block (~80 MB/s).
const FREE_CHUNK: u64 = if cfg!(test) { READ_BLOCK as u64 } else { 64 << 20 };

/// The freeing thread's end of [`DirectReader::free_behind`].
struct FreeBehind {
    tx: std::sync::mpsc::Sender<(u64, u64)>,
    /// Bytes before this offset are freed or handed to the thread to free.
    freed: u64,
}

impl FreeBehind {
    fn start(path: &std::path::Path) -> Option<Self> {
        // fallocate needs a descriptor open for writing.
        let file = std::fs::OpenOptions::new().write(true).open(path).ok()?;
        let (tx, rx) = std::sync::mpsc::channel::<(u64, u64)>();
        let shown = path.display().to_string();
        std::thread::Builder::new()
            .name("free-behind".into())
            .spawn(move || {
                for (at, len) in rx {
                    if let Err(e) = punch_hole(&file, at, len) {
                        // Nothing lost: the file's removal frees the rest.
                        tracing::debug!("{shown}: freeing bytes {at}..{} early: {e}; left to the removal", at + len);
                        break;
                    }
                }
            })
            .ok()?;
        Some(Self { tx, freed: 0 })
    }

    /// The reader is at `at` (a block boundary, or the end when `last`): everything before it
    /// may go, in chunks (the rest at the end). A position before what is freed is refused.
    fn passed(&mut self, at: u64, last: bool) -> io::Result<()> {
        if at < self.freed {
            return Err(io::Error::other(format!(
                "a read at byte {at} of a file whose first {} bytes were already freed behind its reader",
                self.freed
            )));
        }
        if at - self.freed >= FREE_CHUNK || (last && at > self.freed) {
            // A thread that has stopped freeing only leaves more to the removal.
            let _ = self.tx.send((self.freed, at - self.freed));
            self.freed = at;
        }
        Ok(())
    }
}

/// Gives bytes `at..at + len` of `file` back to the file system, keeping its size.
fn punch_hole(file: &File, at: u64, len: u64) -> io::Result<()> {
    let (off, n) = (i64::try_from(at).map_err(io::Error::other)?, i64::try_from(len).map_err(io::Error::other)?);
    // SAFETY: fallocate on a descriptor we own, with integer arguments only.
    let r =
        unsafe { libc::fallocate(file.as_raw_fd(), libc::FALLOC_FL_PUNCH_HOLE | libc::FALLOC_FL_KEEP_SIZE, off, n) };
    if r < 0 {
        return Err(io::Error::last_os_error());
    }
    Ok(())
}

impl Read for DirectReader {
    fn read(&mut self, out: &mut [u8]) -> io::Result<usize> {
        let in_block = |r: &Self| r.pos >= r.block_at && r.pos < r.block_at + r.block_len as u64;
        if !in_block(self) {
            self.fill()?;
            if !in_block(self) {
                return Ok(0);
            }
        }
        let from = (self.pos - self.block_at) as usize;
        let n = out.len().min(self.block_len - from);
        out[..n].copy_from_slice(&self.block.bytes()[from..from + n]);
        self.pos += n as u64;
        Ok(n)
    }
}

impl Seek for DirectReader {
    fn seek(&mut self, to: SeekFrom) -> io::Result<u64> {
        let target = match to {
            SeekFrom::Start(p) => Some(p),
            SeekFrom::Current(d) => self.pos.checked_add_signed(d),
            SeekFrom::End(d) => self.file.metadata()?.len().checked_add_signed(d),
        };
        self.pos = target.ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, "seek before the start"))?;
        Ok(self.pos)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Read;

    /// Bytes in pieces of awkward sizes, across several blocks, then a flush and more.
    #[test]
    fn the_file_holds_exactly_what_was_written_in_any_piece_sizes() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("direct.bin");
        let mut f = File::create(&path).unwrap();
        let mut want = Vec::new();
        {
            let mut w = DirectWriter::new(&mut f).unwrap();
            let mut x = 1u32;
            for size in [1usize, 7, 4095, 4096, 4097, 1 << 20, BLOCK - 3, 3 * BLOCK + 11, 13] {
                let piece: Vec<u8> = (0..size)
                    .map(|_| {
                        x = x.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                        (x >> 24) as u8
                    })
                    .collect();
                w.write_all(&piece).unwrap();
                want.extend_from_slice(&piece);
                assert_eq!(w.stream_position().unwrap(), want.len() as u64);
            }
            w.flush().unwrap();
            w.write_all(b"after the flush").unwrap();
            want.extend_from_slice(b"after the flush");
            w.flush().unwrap();
            assert!(w.seek(SeekFrom::Start(0)).is_err());
        }
        let mut got = Vec::new();
        File::open(&path).unwrap().read_to_end(&mut got).unwrap();
        assert_eq!(got.len(), want.len());
        assert!(got == want, "contents differ");
    }

    #[test]
    fn reads_and_seeks_return_the_file_s_bytes() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.bin");
        let want: Vec<u8> = (0..(2 * READ_BLOCK + 12_345)).map(|i| (i * 7 % 251) as u8).collect();
        std::fs::write(&path, &want).unwrap();
        let mut r = DirectReader::new(File::open(&path).unwrap());
        let mut got = Vec::new();
        r.read_to_end(&mut got).unwrap();
        assert!(got == want, "whole file");
        // Unaligned positions inside, across a block boundary, at and past the end.
        for (at, len) in [(1usize, 10usize), (READ_BLOCK - 3, 9), (4095, 4099), (want.len() - 5, 5), (17, 3 << 20)] {
            r.seek(SeekFrom::Start(at as u64)).unwrap();
            let mut b = vec![0u8; len];
            r.read_exact(&mut b).unwrap();
            assert!(b[..] == want[at..at + len], "at {at}");
        }
        r.seek(SeekFrom::End(-2)).unwrap();
        let mut b = Vec::new();
        r.read_to_end(&mut b).unwrap();
        assert_eq!(b, want[want.len() - 2..]);
        assert!(r.seek(SeekFrom::Current(-(want.len() as i64) - 1)).is_err());
    }

    /// Allocated bytes of a file (st_blocks counts 512-byte units).
    fn allocated(path: &std::path::Path) -> u64 {
        use std::os::unix::fs::MetadataExt;
        std::fs::metadata(path).unwrap().blocks() * 512
    }

    #[test]
    fn a_file_read_to_its_end_is_freed_behind_its_reader_and_read_right() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("spool.bin");
        let want: Vec<u8> = (0..(5 * READ_BLOCK + 12_345)).map(|i| (i * 13 % 251) as u8).collect();
        std::fs::write(&path, &want).unwrap();
        let before = allocated(&path);
        assert!(before >= want.len() as u64, "the file is allocated ({before} bytes)");
        let mut r = DirectReader::new(File::open(&path).unwrap());
        r.free_behind(&path);
        let mut got = Vec::new();
        r.read_to_end(&mut got).unwrap();
        assert!(got == want, "the bytes read are the file's");
        drop(r);
        // The freeing thread finishes on its own; the size stays, the blocks go.
        let start = std::time::Instant::now();
        // (At most an extent-tree block may stay.)
        while allocated(&path) > 64 << 10 && start.elapsed().as_secs() < 20 {
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        assert!(allocated(&path) <= 64 << 10, "every block freed: {} bytes still allocated", allocated(&path));
        assert_eq!(std::fs::metadata(&path).unwrap().len(), want.len() as u64, "the size kept");
    }

    #[test]
    fn a_read_before_the_freed_part_is_an_error_not_zeros() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("spool.bin");
        std::fs::write(&path, vec![7u8; 4 * READ_BLOCK]).unwrap();
        let mut r = DirectReader::new(File::open(&path).unwrap());
        r.free_behind(&path);
        let mut b = vec![0u8; 3 * READ_BLOCK];
        r.read_exact(&mut b).unwrap();
        r.seek(SeekFrom::Start(10)).unwrap();
        let e = r.read(&mut b[..100]).unwrap_err().to_string();
        assert!(e.contains("already freed"), "{e}");
        // (The freed part reads as zeros to any other reader: the file's last reading only.)
        // A reader not freeing reads any part again.
        std::fs::write(&path, vec![7u8; 4 * READ_BLOCK]).unwrap();
        let mut r = DirectReader::new(File::open(&path).unwrap());
        r.read_exact(&mut b).unwrap();
        r.seek(SeekFrom::Start(10)).unwrap();
        r.read_exact(&mut b[..100]).unwrap();
        assert!(b[..100].iter().all(|&x| x == 7));
    }

    #[test]
    fn an_existing_file_is_overwritten_from_its_start() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("old.bin");
        std::fs::write(&path, vec![9u8; 3 * ALIGN]).unwrap();
        let mut f = std::fs::OpenOptions::new().write(true).truncate(true).open(&path).unwrap();
        let mut w = DirectWriter::new(&mut f).unwrap();
        w.write_all(&[1u8; ALIGN + 5]).unwrap();
        w.flush().unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), vec![1u8; ALIGN + 5]);
    }
}
