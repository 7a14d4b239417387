//! MCAP framing that survives damaged files and says where every byte went.
//!
//! The `mcap` crate's readers stop at the first damaged record and do not tell the byte offset
//! of a message, so this module frames the file itself (the format is a flat sequence of
//! `opcode u8, length u64, body` records, chunks holding the same inside) and uses
//! `mcap::parse_record` for the record bodies. Every length is checked against the file size
//! before anything is allocated. When the summary section is readable, its chunk index lets the
//! scan resynchronise past a record whose length is corrupt (indexed reading); without it the
//! scan is purely linear and stops at the first unframeable record, reporting the tail.
//!
//! Outcome of a scan: every message handed to the [`Visitor`] with its location, plus a
//! [`FileScan`] holding the byte ranges that could not be framed and the time they cover.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::ops::ControlFlow;
use std::path::Path;

use mcap::records::{self, Record};

use crate::dataset::direct::DirectReader;
use serde::Serialize;
use sha2::{Digest, Sha256};

/// `\x89MCAP0\r\n`
pub const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";
const OP_HEADER: u8 = 0x01;
const OP_FOOTER: u8 = 0x02;
const OP_SCHEMA: u8 = 0x03;
const OP_CHANNEL: u8 = 0x04;
const OP_MESSAGE: u8 = 0x05;
const OP_CHUNK: u8 = 0x06;
const OP_MESSAGE_INDEX: u8 = 0x07;
const OP_CHUNK_INDEX: u8 = 0x08;
// Opcodes as the MCAP specification (mcap.dev/spec, "Records") numbers them.
const OP_ATTACHMENT: u8 = 0x09;
const OP_ATTACHMENT_INDEX: u8 = 0x0A;
const OP_STATISTICS: u8 = 0x0B;
const OP_METADATA: u8 = 0x0C;
const OP_METADATA_INDEX: u8 = 0x0D;
const OP_SUMMARY_OFFSET: u8 = 0x0E;
const OP_DATA_END: u8 = 0x0F;
/// Longest Data End taken as one: its 4-byte CRC and room for fields a later version appends.
const DATA_END_MAX_LEN: u64 = 256;
/// Message record header: channel u16, sequence u32, log_time u64, publish_time u64.
const MESSAGE_HEADER_LEN: usize = 22;
/// A chunk may not claim to decompress to more than this many times its compressed size
/// (zstd's best case on constant data is ~ 1:10000; our messages compress ~1:2). Guards the
/// allocation against a hostile `uncompressed_size`.
const MAX_CHUNK_EXPANSION: u64 = 1 << 12;
/// Bounds of the largest chunk decompressed in memory ([`chunk_limit`]).
const CHUNK_LIMIT_MIN: u64 = 32 << 20;
const CHUNK_LIMIT_MAX: u64 = 128 << 20;

/// The largest chunk (compressed record or decompressed records) the scan holds in memory: an
/// eighth of the memory available, within 32–128 MiB. With the blocks in flight bounded by the
/// same number of bytes, the scan holds at most about three such buffers whatever the input —
/// under the 512 MB the issue sets for a whole ingest. Writers use chunks of 1–10 MiB (ours:
/// 1 MiB); a larger one is a damaged range naming this limit.
pub fn chunk_limit() -> u64 {
    let avail = std::fs::read_to_string("/proc/meminfo").ok().and_then(|m| {
        m.lines()
            .find(|l| l.starts_with("MemAvailable:"))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|kb| kb.parse::<u64>().ok())
            .map(|kb| kb.saturating_mul(1024))
    });
    avail.map_or(CHUNK_LIMIT_MAX, |a| (a / 8).clamp(CHUNK_LIMIT_MIN, CHUNK_LIMIT_MAX))
}

/// Errors that end the scan of a file before any message can be read from it.
#[derive(Debug, thiserror::Error)]
pub enum McapReadError {
    #[error("{path}: cannot read: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("{path}: empty file (0 bytes)")]
    Empty { path: String },
    #[error("{path}: not an MCAP file: byte 0 holds {found:02x?}, expected the MCAP magic 89 4d 43 41 50 30 0d 0a")]
    NotMcap { path: String, found: Vec<u8> },
}

/// Where a message came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Location {
    /// Offset of the top-level record (the chunk, for messages inside one).
    pub byte_offset: u64,
    /// Offset of the message record inside the decompressed chunk.
    pub offset_in_chunk: Option<u64>,
    /// Recovered from a chunk whose CRC could not be checked (truncated / unclosed).
    pub unverified: bool,
}

/// A channel as declared in the log, with its schema resolved.
#[derive(Debug, Clone, Serialize)]
pub struct ChannelInfo {
    pub id: u16,
    pub topic: String,
    pub message_encoding: String,
    pub schema_name: String,
    pub schema_encoding: String,
    #[serde(skip)]
    pub schema_data: Vec<u8>,
    pub metadata: BTreeMap<String, String>,
}

/// A message as framed.
#[derive(Debug)]
pub struct RawMessage<'a> {
    pub channel_id: u16,
    pub sequence: u32,
    pub log_time: u64,
    pub publish_time: u64,
    pub data: &'a [u8],
    pub loc: Location,
}

/// What the scan reports to its user, in file order.
pub trait Visitor {
    fn channel(&mut self, _ch: &ChannelInfo) {}
    fn metadata(&mut self, _name: &str, _map: &BTreeMap<String, String>) {}
    /// `channel` is `None` when the message names a channel id that was never declared.
    fn message(&mut self, channel: Option<&ChannelInfo>, msg: RawMessage<'_>) -> ControlFlow<()>;
    /// Bytes of the file consumed so far.
    fn progress(&mut self, _bytes: u64) {}
}

/// A byte range that could not be framed or decoded at record level.
#[derive(Debug, Clone, Serialize, serde::Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct DamagedRange {
    pub start: u64,
    pub end: u64,
    /// `truncated_record`, `truncated_chunk`, `unclosed_chunk`, `bad_chunk_crc`,
    /// `chunk_decompression`, `unsupported_compression`, `bad_record_length`, `bad_record`.
    pub kind: String,
    pub detail: String,
    /// Log-time range the range covers, when known (from the chunk header or neighbours).
    pub log_time_start: Option<u64>,
    pub log_time_end: Option<u64>,
    /// Messages known to be lost in the range, per channel id (from message indexes / chunk).
    pub messages_lost: BTreeMap<u16, u64>,
    /// Messages recovered from the range anyway (flagged unverified).
    pub messages_recovered: u64,
}

/// Everything the scan learnt about one file.
#[derive(Debug, Clone, Serialize, serde::Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct FileScan {
    pub file_size: u64,
    pub profile: Option<String>,
    pub library: Option<String>,
    pub has_summary: bool,
    /// Why the summary was not used, when the file has a footer but no usable summary.
    pub summary_problem: Option<String>,
    pub data_end_seen: bool,
    pub chunks: u64,
    /// Chunk count per compression ("" = none).
    pub compression: BTreeMap<String, u64>,
    /// Messages framed per channel id.
    pub messages_framed: BTreeMap<u16, u64>,
    /// Message counts per channel id from the summary's statistics record.
    pub summary_message_counts: Option<BTreeMap<u16, u64>>,
    pub damaged: Vec<DamagedRange>,
    /// Bytes consumed by the scan (equals file size on a complete scan).
    pub bytes_scanned: u64,
    /// Scan stopped early at the visitor's request.
    pub stopped_early: bool,
    /// sha256 of the whole file, computed while scanning (absent when the scan stopped early).
    pub sha256: Option<String>,
    /// MCAP logs framed one after another in the file (2 or more: logs concatenated into one
    /// file, each read in turn). Absent from manifests written before it was counted (read as
    /// 0: not counted); with `channels_from_earlier_file`, the keys of the manifest that have a
    /// default.
    #[serde(default)]
    pub logs: u64,
    /// Channel ids this file never defined whose messages were decoded with an earlier file's
    /// definition (`scan_in_trial`). Written only when there are any.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub channels_from_earlier_file: Vec<u16>,
}

struct Summary {
    chunk_starts: Vec<u64>,
    counts: Option<BTreeMap<u16, u64>>,
    data_end: u64,
    /// The summary's Schema and Channel records (the data section's may be in a damaged chunk).
    registry: Registry,
}

/// Sequential reader with an exact position.
struct Src {
    /// Past the page cache (`dataset::direct`): logs are large and read once.
    r: DirectReader,
    pos: u64,
    size: u64,
    /// sha256 of the file's bytes [0, hashed_upto) while reading in order; the bytes the scan
    /// skips are read through, so the whole file is hashed in the same pass.
    hash: Option<Sha256>,
    hashed_upto: u64,
}

impl Src {
    fn read_exact(&mut self, buf: &mut [u8]) -> std::io::Result<()> {
        self.r.read_exact(buf)?;
        if let Some(h) = self.hash.as_mut() {
            if self.pos == self.hashed_upto {
                h.update(&*buf);
                self.hashed_upto += buf.len() as u64;
            }
        }
        self.pos += buf.len() as u64;
        Ok(())
    }
    fn seek(&mut self, pos: u64) -> std::io::Result<()> {
        if self.hash.is_some() && pos > self.pos && self.pos == self.hashed_upto {
            // Read through what is skipped so the hash stays complete.
            let mut scratch = vec![0u8; (pos - self.pos).min(1 << 20) as usize];
            while self.pos < pos {
                let n = ((pos - self.pos) as usize).min(scratch.len());
                self.read_exact(&mut scratch[..n])?;
            }
            return Ok(());
        }
        if pos != self.pos {
            self.r.seek(SeekFrom::Start(pos))?;
            self.pos = pos;
        }
        Ok(())
    }
    fn read_vec(&mut self, buf: &mut Vec<u8>, n: u64) -> std::io::Result<()> {
        buf.clear();
        buf.resize(n as usize, 0);
        self.read_exact(buf)
    }
    /// Hashes the rest of the file (the summary section the scan does not walk) and returns the
    /// digest, or `None` when reading was not in order from the start.
    fn finish_hash(&mut self) -> std::io::Result<Option<String>> {
        if self.hash.is_none() || self.pos != self.hashed_upto {
            return Ok(None);
        }
        let size = self.size;
        self.seek(size)?;
        Ok(self.hash.take().map(|h| crate::dataset::hex(&h.finalize())))
    }
}

fn read_summary(src: &mut Src) -> Result<Option<Summary>, String> {
    let size = src.size;
    if size < 8 + 9 + 20 + 8 + 8 {
        return Ok(None);
    }
    let mut tail = [0u8; 37];
    let tail_start = size - 37;
    src.seek(tail_start).map_err(|e| e.to_string())?;
    src.read_exact(&mut tail).map_err(|e| e.to_string())?;
    if &tail[29..37] != MAGIC {
        return Ok(None); // no footer: truncated or still being written
    }
    if tail[0] != OP_FOOTER || u64::from_le_bytes(tail[1..9].try_into().unwrap_or_default()) != 20 {
        return Err(format!("end magic present but no footer record at byte {tail_start}"));
    }
    let summary_start = u64::from_le_bytes(tail[9..17].try_into().unwrap_or_default());
    if summary_start == 0 {
        // A footer without a summary section: the linear scan meets the footer and stops.
        return Ok(None);
    }
    if summary_start < 8 || summary_start > tail_start {
        return Err(format!(
            "footer at byte {tail_start} points its summary to byte {summary_start}, outside the file"
        ));
    }
    // The data section ends with its Data End record right before the summary (MCAP spec,
    // "Data End"): a footer pointing elsewhere would cut the data short, so it is not trusted.
    let mut de = [0u8; 9];
    let data_end_ok = summary_start >= 8 + 13 && {
        src.seek(summary_start - 13).map_err(|e| e.to_string())?;
        src.read_exact(&mut de).map_err(|e| e.to_string())?;
        de[0] == OP_DATA_END && u64::from_le_bytes(de[1..9].try_into().unwrap_or_default()) == 4
    };
    if !data_end_ok {
        return Err(format!(
            "footer at byte {tail_start} points its summary to byte {summary_start}, which no Data End record precedes: summary not used"
        ));
    }
    let mut buf = Vec::new();
    src.seek(summary_start).map_err(|e| e.to_string())?;
    src.read_vec(&mut buf, tail_start - summary_start).map_err(|e| e.to_string())?;
    // The footer's CRC of the summary: every byte from the summary's start through the footer's
    // summary_offset_start field (MCAP spec, "Footer"); 0 = not computed. Checked before any of
    // the summary is trusted.
    let want = u32::from_le_bytes(tail[25..29].try_into().unwrap_or_default());
    if want != 0 {
        let mut h = crc32fast::Hasher::new();
        h.update(&buf);
        h.update(&tail[..25]);
        let got = h.finalize();
        if got != want {
            return Err(format!(
                "summary CRC {got:08x} of bytes {summary_start}..{} differs from the footer's {want:08x}: summary not used",
                tail_start + 25
            ));
        }
    }
    let mut chunk_starts = Vec::new();
    let mut counts = None;
    let mut registry = Registry::default();
    let mut at = 0usize;
    while at < buf.len() {
        let (op, len) = match record_head(&buf[at..]) {
            Some(h) => h,
            None => return Err(format!("summary record at byte {} is cut off", summary_start + at as u64)),
        };
        let body_start = at + 9;
        let body_end = body_start.checked_add(len as usize).filter(|e| *e <= buf.len() && len <= buf.len() as u64);
        let Some(body_end) = body_end else {
            return Err(format!(
                "summary record at byte {} has length {len} beyond the summary",
                summary_start + at as u64
            ));
        };
        let body = &buf[body_start..body_end];
        match op {
            OP_CHUNK_INDEX => match mcap::parse_record(op, body) {
                Ok(Record::ChunkIndex(ci)) => chunk_starts.push(ci.chunk_start_offset),
                _ => return Err(format!("bad chunk index at byte {}", summary_start + at as u64)),
            },
            OP_STATISTICS => match mcap::parse_record(op, body) {
                Ok(Record::Statistics(s)) => counts = Some(s.channel_message_counts),
                _ => return Err(format!("bad statistics record at byte {}", summary_start + at as u64)),
            },
            OP_SCHEMA => {
                if !registry.schema(body) {
                    return Err(format!("bad schema record at byte {}", summary_start + at as u64));
                }
            }
            OP_CHANNEL => {
                if registry.channel(body).is_none() {
                    return Err(format!("bad channel record at byte {}", summary_start + at as u64));
                }
            }
            // The summary section's other records.
            OP_ATTACHMENT_INDEX | OP_METADATA_INDEX | OP_SUMMARY_OFFSET => {}
            _ => {
                return Err(format!(
                    "a {} record (opcode {op:#04x}) at byte {} in the summary section: summary not used",
                    opcode_name(op),
                    summary_start + at as u64
                ))
            }
        }
        at = body_end;
    }
    chunk_starts.sort_unstable();
    Ok(Some(Summary { chunk_starts, counts, data_end: summary_start, registry }))
}

fn record_head(b: &[u8]) -> Option<(u8, u64)> {
    if b.len() < 9 {
        return None;
    }
    Some((b[0], u64::from_le_bytes(b[1..9].try_into().ok()?)))
}

fn opcode_name(op: u8) -> &'static str {
    match op {
        OP_HEADER => "header",
        OP_FOOTER => "footer",
        OP_SCHEMA => "schema",
        OP_CHANNEL => "channel",
        OP_MESSAGE => "message",
        OP_CHUNK => "chunk",
        OP_MESSAGE_INDEX => "message index",
        OP_CHUNK_INDEX => "chunk index",
        OP_ATTACHMENT => "attachment",
        OP_ATTACHMENT_INDEX => "attachment index",
        OP_STATISTICS => "statistics",
        OP_METADATA => "metadata",
        OP_METADATA_INDEX => "metadata index",
        OP_SUMMARY_OFFSET => "summary offset",
        OP_DATA_END => "data end",
        _ => "unknown",
    }
}

/// Whether the Attachment record at `off` of `len` body bytes frames exactly (MCAP spec,
/// "Attachment": log time, create time, name, media type, data, CRC), read field by field
/// without its data. Leaves `src` inside the record.
fn attachment_fits(src: &mut Src, off: u64, len: u64) -> std::io::Result<bool> {
    let body = off + 9;
    let end = body + len;
    let mut field = |at: u64, n: usize| -> std::io::Result<Option<u64>> {
        if at.checked_add(n as u64).is_none_or(|e| e > end) {
            return Ok(None);
        }
        src.seek(at)?;
        let mut b = [0u8; 8];
        src.read_exact(&mut b[..n])?;
        Ok(Some(u64::from_le_bytes(b)))
    };
    // log_time (8), create_time (8), then the name's u32 length.
    let Some(name) = field(body + 16, 4)? else { return Ok(false) };
    let Some(media) = field(body + 20 + name, 4)? else { return Ok(false) };
    let Some(data) = field(body + 24 + name + media, 8)? else { return Ok(false) };
    // … the data and the CRC (4) end the record.
    // Fields a later MCAP version appends would follow (readers ignore them): not more than len.
    Ok([20, name, 4, media, 8, data, 4].into_iter().try_fold(0u64, u64::checked_add).is_some_and(|n| n <= len))
}

/// Schemas and channels seen so far.
#[derive(Default)]
struct Registry {
    schemas: BTreeMap<u16, (String, String, Vec<u8>)>,
    channels: BTreeMap<u16, ChannelInfo>,
}

impl Registry {
    /// Registers a Schema record's body; false (nothing registered) where it does not parse.
    fn schema(&mut self, body: &[u8]) -> bool {
        if let Ok(Record::Schema { header, data }) = mcap::parse_record(OP_SCHEMA, body) {
            self.schemas.insert(header.id, (header.name, header.encoding, data.into_owned()));
            return true;
        }
        false
    }

    /// Registers a Channel record's body; the channel as registered.
    fn channel(&mut self, body: &[u8]) -> Option<&ChannelInfo> {
        let Ok(Record::Channel(c)) = mcap::parse_record(OP_CHANNEL, body) else { return None };
        let ch = channel_info(&self.schemas, c);
        let id = ch.id;
        self.channels.insert(id, ch);
        self.channels.get(&id)
    }
}

/// Messages whose channel the scan has not met yet, held (up to [`DEFER_LIMIT`] bytes) until
/// its Channel record arrives later in the file, then decoded in their order; those whose
/// channel never comes are handed on as unknown at the end of the file.
#[derive(Default)]
struct Deferred {
    msgs: Vec<(u16, u32, u64, u64, Vec<u8>, Location)>,
    bytes: usize,
    /// The channels earlier files of the trial defined, and the ids taken from them.
    earlier: Channels,
    used_earlier: std::collections::BTreeSet<u16>,
}

/// Bytes of messages held for a channel defined later in the file.
const DEFER_LIMIT: usize = 16 << 20;

impl Deferred {
    /// Hands `v` the held messages of channel `id` (all of them with `id` None: with the
    /// trial's earlier definition of theirs, else as unknown).
    fn release(&mut self, id: Option<u16>, reg: &Registry, v: &mut dyn Visitor) -> ControlFlow<()> {
        let (mine, rest): (Vec<_>, Vec<_>) =
            std::mem::take(&mut self.msgs).into_iter().partition(|m| id.is_none_or(|i| m.0 == i));
        self.msgs = rest;
        self.bytes = self.msgs.iter().map(|m| m.4.len()).sum();
        for (channel_id, sequence, log_time, publish_time, data, loc) in mine {
            let msg = RawMessage { channel_id, sequence, log_time, publish_time, data: &data, loc };
            match id {
                Some(i) => v.message(reg.channels.get(&i), msg)?,
                None => {
                    let ch = self.earlier_channel(channel_id, reg, v);
                    v.message(ch, msg)?
                }
            }
        }
        ControlFlow::Continue(())
    }

    /// The trial's earlier definition of a channel this file does not define (announced to `v`
    /// the first time it is used).
    fn earlier_channel(&mut self, id: u16, reg: &Registry, v: &mut dyn Visitor) -> Option<&ChannelInfo> {
        let ch = self.earlier.get(&id)?;
        // Ids are per file: where this file has the topic under another id, the earlier
        // file's id says nothing about this one's.
        if reg.channels.values().any(|c| c.topic == ch.topic) {
            return None;
        }
        if self.used_earlier.insert(id) {
            v.channel(ch);
        }
        Some(ch)
    }
}

/// What the framing thread hands the walking thread, in file order.
enum Block {
    /// Records to walk: a decompressed chunk (`in_chunk`) or one re-framed top-level record.
    Records {
        off: u64,
        data: Vec<u8>,
        in_chunk: bool,
    },
    /// The readable prefix of a cut chunk; the walker counts its messages into `damage`.
    Recovered {
        off: u64,
        data: Vec<u8>,
        damage: DamagedRange,
    },
    Damaged(DamagedRange),
}

impl Block {
    /// Bytes of records the block holds.
    fn bytes(&self) -> u64 {
        match self {
            Block::Records { data, .. } | Block::Recovered { data, .. } => data.len() as u64,
            Block::Damaged(_) => 0,
        }
    }
}

/// The framer's count of the record bytes the walker holds.
struct InFlight {
    bytes: u64,
    limit: u64,
}

impl InFlight {
    /// A buffer the walker gave back (reused, or just counted).
    fn back(&mut self, b: Vec<u8>) -> Vec<u8> {
        self.bytes = self.bytes.saturating_sub(b.len() as u64);
        b
    }

    /// A buffer to fill: one the walker gave back if there is one, else a new one.
    fn reuse(&mut self, recycle: &std::sync::mpsc::Receiver<Vec<u8>>) -> Vec<u8> {
        let b = recycle.try_recv().unwrap_or_default();
        self.back(b)
    }

    /// Waits until `n` more bytes fit (or nothing else is in flight).
    fn admit(&mut self, n: u64, recycle: &std::sync::mpsc::Receiver<Vec<u8>>) {
        while self.bytes > 0 && self.bytes + n > self.limit {
            match recycle.recv() {
                Ok(b) => {
                    self.back(b);
                }
                Err(_) => break,
            }
        }
        self.bytes += n;
    }
}

/// Framing results that only the framing thread knows.
#[derive(Default)]
struct FrameStats {
    chunks: u64,
    compression: BTreeMap<String, u64>,
    data_end_seen: bool,
    pos: u64,
    sha256: Option<String>,
    logs: u64,
}

/// Blocks in flight between the framing and walking threads (≈ chunks, 1 MiB each by default).
const BLOCKS_IN_FLIGHT: usize = 8;

/// Scans one MCAP file and hands every message to `v`.
///
/// Two threads: one reads, frames, decompresses and checks chunks; the caller's thread walks
/// the records and runs the visitor (decoding), so decompression overlaps decoding.
pub fn scan(path: &Path, v: &mut dyn Visitor) -> Result<FileScan, McapReadError> {
    scan_in_trial(path, v, &mut Channels::new())
}

/// Channels by id, as one file of a trial defined them.
pub type Channels = BTreeMap<u16, ChannelInfo>;

/// [`scan`] of one file of a trial whose earlier files defined `trial`: a message whose channel
/// this file never defines (its Channel record was in a chunk that is lost, say) is decoded
/// with the earlier file's definition of that id, and the file's scan names each such id
/// (`channels_from_earlier_file`). On return `trial` holds this file's definitions too.
pub fn scan_in_trial(path: &Path, v: &mut dyn Visitor, trial: &mut Channels) -> Result<FileScan, McapReadError> {
    let p = path.display().to_string();
    let io = |source| McapReadError::Io { path: p.clone(), source };
    let file = File::open(path).map_err(io)?;
    let size = file.metadata().map_err(io)?.len();
    if size == 0 {
        return Err(McapReadError::Empty { path: p });
    }
    let mut src = Src { r: DirectReader::new(file), pos: 0, size, hash: None, hashed_upto: 0 };
    let mut magic = vec![0u8; size.min(8) as usize];
    src.read_exact(&mut magic).map_err(io)?;
    if magic.as_slice() != MAGIC {
        return Err(McapReadError::NotMcap { path: p, found: magic });
    }
    let mut out = FileScan { file_size: size, ..Default::default() };
    let summary = match read_summary(&mut src) {
        Ok(s) => s,
        Err(problem) => {
            out.summary_problem = Some(problem);
            None
        }
    };
    out.has_summary = summary.is_some();
    out.summary_message_counts = summary.as_ref().and_then(|s| s.counts.clone());
    let data_end = summary.as_ref().map(|s| s.data_end).unwrap_or(size);
    src.seek(8).map_err(io)?;
    let mut h = Sha256::new();
    h.update(&magic);
    src.hash = Some(h);
    src.hashed_upto = 8;
    let (chunk_starts, summary_reg) = summary.map(|s| (s.chunk_starts, s.registry)).unwrap_or_default();

    let (tx, rx) = std::sync::mpsc::sync_channel::<Block>(BLOCKS_IN_FLIGHT);
    let (recycle_tx, recycle_rx) = std::sync::mpsc::channel::<Vec<u8>>();
    // The summary's channels are known from the start: a damaged chunk that held a channel's
    // definition does not make its later messages unknown.
    for ch in summary_reg.channels.values() {
        v.channel(ch);
    }
    let mut reg = summary_reg;
    let mut last_log_time: Option<u64> = None;
    let mut deferred = Deferred { earlier: std::mem::take(trial), ..Deferred::default() };
    let stats = std::thread::scope(|sc| {
        let limit = chunk_limit();
        let framer = sc.spawn(move || frame(&mut src, data_end, &chunk_starts, &tx, &recycle_rx, limit));
        for block in rx.iter() {
            let flow = match block {
                Block::Records { off, data, in_chunk } => {
                    v.progress(off);
                    let f = walk_records(
                        off,
                        &data,
                        in_chunk,
                        false,
                        &mut reg,
                        &mut out,
                        v,
                        &mut last_log_time,
                        &mut deferred,
                    );
                    let _ = recycle_tx.send(data);
                    f
                }
                Block::Recovered { off, data, mut damage } => {
                    let before: u64 = out.messages_framed.values().sum();
                    let _ =
                        walk_records(off, &data, true, true, &mut reg, &mut out, v, &mut last_log_time, &mut deferred);
                    let _ = recycle_tx.send(data);
                    let n = out.messages_framed.values().sum::<u64>() - before;
                    damage.messages_recovered = n;
                    damage.detail = damage.detail.replace("{recovered}", &n.to_string());
                    damage.log_time_start = last_log_time.or(damage.log_time_start);
                    out.damaged.push(damage);
                    ControlFlow::Continue(())
                }
                Block::Damaged(mut d) => {
                    if d.log_time_start.is_none() {
                        d.log_time_start = last_log_time;
                    }
                    out.damaged.push(d);
                    ControlFlow::Continue(())
                }
            };
            if flow.is_break() {
                out.stopped_early = true;
                break;
            }
        }
        drop(rx);
        // A framer waiting for buffers to come back must not wait for a walker that stopped.
        drop(recycle_tx);
        // Messages whose channel never came: the trial's earlier definition, else unknown, at
        // the end of the file.
        if !out.stopped_early && deferred.release(None, &reg, v).is_break() {
            out.stopped_early = true;
        }
        framer.join()
    });
    let stats = match stats {
        Ok(Ok(s)) => s,
        Ok(Err(e)) => return Err(io(e)),
        Err(_) => return Err(io(std::io::Error::other("MCAP framing thread panicked"))),
    };
    out.channels_from_earlier_file = deferred.used_earlier.iter().copied().collect();
    *trial = std::mem::take(&mut deferred.earlier);
    trial.extend(reg.channels);
    out.chunks = stats.chunks;
    out.compression = stats.compression;
    out.data_end_seen = stats.data_end_seen;
    out.logs = stats.logs;
    out.sha256 = if out.stopped_early { None } else { stats.sha256 };
    out.bytes_scanned = if out.stopped_early { stats.pos } else { size };
    v.progress(out.bytes_scanned);
    Ok(out)
}

fn plain_damage(start: u64, end: u64, kind: &str, detail: String) -> DamagedRange {
    DamagedRange {
        start,
        end,
        kind: kind.into(),
        detail,
        log_time_start: None,
        log_time_end: None,
        messages_lost: BTreeMap::new(),
        messages_recovered: 0,
    }
}

/// The framing thread: top-level records → blocks. Returns early (Ok) when the walker stops.
fn frame(
    src: &mut Src,
    data_end: u64,
    chunk_starts: &[u64],
    tx: &std::sync::mpsc::SyncSender<Block>,
    recycle: &std::sync::mpsc::Receiver<Vec<u8>>,
    limit: u64,
) -> std::io::Result<FrameStats> {
    let size = src.size;
    let mut st = FrameStats { logs: 1, ..Default::default() };
    // How the records ended: a log's Data End and footer, or the file's end between records.
    let mut closed = false;
    let mut buf: Vec<u8> = Vec::new();
    let mut zstd_dec = zstd::bulk::Decompressor::new()?;
    // A chunk whose messages were lost: the message index records after it count them.
    let mut pending: Option<DamagedRange> = None;
    // Bytes of decompressed records handed to the walker and not yet given back: at most
    // `limit` (one chunk of the largest size, or several smaller), whatever the input.
    let mut in_flight = InFlight { bytes: 0, limit };
    macro_rules! send {
        ($b:expr) => {{
            if let Some(d) = pending.take() {
                if tx.send(Block::Damaged(d)).is_err() {
                    st.pos = src.pos;
                    return Ok(st);
                }
            }
            let b = $b;
            in_flight.admit(b.bytes(), recycle);
            if tx.send(b).is_err() {
                st.pos = src.pos;
                return Ok(st);
            }
        }};
    }
    // A record that is not read: a damaged range whose messages the message indexes that
    // follow count (where the log has them).
    macro_rules! skip_as_damage {
        ($off:expr, $end:expr, $kind:expr, $detail:expr) => {{
            if let Some(p) = pending.take() {
                send!(Block::Damaged(p));
            }
            pending = Some(plain_damage($off, $end, $kind, $detail));
            src.seek($end)?;
        }};
    }
    while src.pos < data_end {
        let off = src.pos;
        if data_end - off < 9 {
            send!(Block::Damaged(plain_damage(
                off,
                size,
                "truncated_record",
                format!("{} bytes left at byte {off}, too few for a record header", data_end - off)
            )));
            // The tail is reported as damaged; no second report that the Data End is missing.
            closed = true;
            break;
        }
        let mut head = [0u8; 9];
        src.read_exact(&mut head)?;
        let op = head[0];
        let len = u64::from_le_bytes(head[1..9].try_into().unwrap_or_default());
        let avail = data_end - off - 9;
        if len > avail {
            // The record claims more bytes than the file has: truncated tail, unclosed chunk,
            // or a corrupt length. Resynchronise at the next indexed chunk when we can.
            if let Some(next) = chunk_starts.iter().copied().find(|&c| c > off) {
                send!(Block::Damaged(plain_damage(
                    off,
                    next,
                    "bad_record_length",
                    format!(
                        "{} record at byte {off} claims {len} bytes, only {avail} remain; resumed at the next indexed chunk (byte {next})",
                        opcode_name(op)
                    )
                )));
                src.seek(next)?;
                continue;
            }
            if op == OP_CHUNK {
                // What can be recovered of a cut chunk, at most the in-memory limit of it.
                src.read_vec(&mut buf, avail.min(limit))?;
                let mut data = in_flight.reuse(recycle);
                if let Some(b) = recover_partial_chunk(off, &buf, len == u64::MAX, &mut data, &mut st, limit) {
                    send!(b);
                }
            } else {
                send!(Block::Damaged(plain_damage(
                    off,
                    size,
                    "truncated_record",
                    format!(
                        "{} record at byte {off} claims {len} bytes, only {avail} remain (file truncated)",
                        opcode_name(op)
                    )
                )));
            }
            src.pos = size;
            closed = true;
            break;
        }
        let end = off + 9 + len;
        match op {
            OP_CHUNK if len > limit => {
                st.chunks += 1;
                skip_as_damage!(
                    off,
                    end,
                    "chunk_too_large",
                    format!("chunk at byte {off}: {len} bytes, over the {limit} bytes a chunk may hold in memory (an eighth of the memory available, 32–128 MiB); not read")
                );
            }
            OP_CHUNK => {
                st.chunks += 1;
                src.read_vec(&mut buf, len)?;
                let mut data = in_flight.reuse(recycle);
                match read_chunk(off, &buf, &mut zstd_dec, &mut data, limit) {
                    Ok(hdr) => {
                        *st.compression.entry(hdr.compression).or_default() += 1;
                        send!(Block::Records { off, data, in_chunk: true });
                    }
                    Err(mut d) => {
                        d.end = end;
                        if let Some(hdr) = parse_chunk_header(&buf) {
                            *st.compression.entry(hdr.compression).or_default() += 1;
                        }
                        if let Some(p) = pending.take() {
                            send!(Block::Damaged(p));
                        }
                        pending = Some(d);
                    }
                }
            }
            // The summary's own records have no place in the data section (MCAP spec, "Data
            // section"): there one is a damaged record — a chunk whose opcode byte changed to
            // one whose body parses from the chunk's first bytes, say.
            OP_ATTACHMENT_INDEX | OP_CHUNK_INDEX | OP_METADATA_INDEX | OP_STATISTICS | OP_SUMMARY_OFFSET
                if !st.data_end_seen =>
            {
                skip_as_damage!(
                    off,
                    end,
                    "out_of_place_record",
                    format!(
                        "{} record at byte {off} ({len} bytes) in the data section, where only the summary holds one: a damaged record",
                        opcode_name(op)
                    )
                )
            }
            OP_MESSAGE_INDEX | OP_ATTACHMENT_INDEX | OP_CHUNK_INDEX | OP_METADATA_INDEX | OP_STATISTICS
            | OP_SUMMARY_OFFSET
                if len <= if op == OP_MESSAGE_INDEX { limit } else { 1 << 20 } =>
            {
                // Indexes carry no messages (a message index after a damaged chunk counts its
                // messages), but one that does not parse is a damaged record (a chunk whose
                // opcode byte changed, say).
                src.read_vec(&mut buf, len)?;
                match mcap::parse_record(op, &buf) {
                    Ok(Record::MessageIndex(mi)) => {
                        if let Some(d) = pending.as_mut() {
                            *d.messages_lost.entry(mi.channel_id).or_default() += mi.records.len() as u64;
                        }
                    }
                    Ok(_) => {}
                    Err(_) => skip_as_damage!(
                        off,
                        end,
                        "bad_record",
                        format!(
                            "{} record at byte {off} ({len} bytes) does not parse: a damaged record (a chunk's opcode, say)",
                            opcode_name(op)
                        )
                    ),
                }
            }
            // A Data End holds its data section's CRC, 4 bytes (MCAP spec, "Data End"; a later
            // version may append fields, which readers ignore): one shorter, or of chunk size, is a
            // damaged record (a chunk whose opcode byte became 0x0F, say), not the end.
            OP_DATA_END if !(4..=DATA_END_MAX_LEN).contains(&len) => skip_as_damage!(
                off,
                end,
                "bad_record",
                format!(
                    "data end record at byte {off} holds {len} bytes, not 4 (or a few more): a damaged record (a chunk's opcode, say)"
                )
            ),
            OP_DATA_END => {
                st.data_end_seen = true;
                src.seek(end)?;
                if end >= data_end {
                    closed = true;
                    break;
                }
                // No trusted summary: what follows is this log's summary section and footer,
                // framed like the data (its records carry no messages, its schemas and channels
                // repeat the data's), then possibly a further log.
            }
            OP_FOOTER => {
                src.seek(end)?;
                closed = true;
                match after_footer(src)? {
                    AfterFooter::End => break,
                    AfterFooter::NextLog => {
                        st.logs += 1;
                        closed = false;
                        // The next log has its own data section and Data End.
                        st.data_end_seen = false;
                        continue;
                    }
                    AfterFooter::Trailing(d) => {
                        send!(Block::Damaged(d));
                        src.pos = size;
                        break;
                    }
                }
            }
            OP_HEADER | OP_SCHEMA | OP_CHANNEL | OP_MESSAGE | OP_METADATA => {
                // Re-frame the single record so top-level and in-chunk records share one path.
                let mut data = in_flight.reuse(recycle);
                data.clear();
                data.extend_from_slice(&head);
                data.resize(9 + len as usize, 0);
                src.read_exact(&mut data[9..])?;
                send!(Block::Records { off, data, in_chunk: false });
            }
            OP_ATTACHMENT => {
                // Attachments carry no messages (and may be large: only their framing is read),
                // but one whose fields do not add up to its length is a damaged record (a
                // chunk whose opcode byte became 0x09, say).
                if !attachment_fits(src, off, len)? {
                    skip_as_damage!(
                        off,
                        end,
                        "bad_record",
                        format!("attachment record at byte {off} ({len} bytes): its fields do not add up to its length, a damaged record (a chunk's opcode, say)")
                    );
                }
                src.seek(end)?;
            }
            _ => {
                // An opcode MCAP does not define: a damaged opcode byte (a chunk's, say) or a
                // record of another MCAP version. Its bytes are not read; the message indexes
                // that follow count what it held.
                skip_as_damage!(
                    off,
                    end,
                    "unknown_opcode",
                    format!("record at byte {off} with opcode 0x{op:02x}, which MCAP does not define ({len} bytes not read)")
                );
            }
        }
        if src.pos != end {
            src.seek(end)?;
        }
    }
    if let Some(d) = pending.take() {
        let _ = tx.send(Block::Damaged(d));
    }
    // The file ended between two records, before any Data End or footer: a recorder that
    // stopped (or a file cut at a record boundary). What it wrote after is not in the file.
    if !closed && src.pos == size && !st.data_end_seen {
        let _ = tx.send(Block::Damaged(plain_damage(
            size,
            size,
            "missing_data_end",
            format!(
                "the log ends at byte {size} between two records, without a Data End record or footer: the recording stopped or the file was cut here; what came after is unknown"
            ),
        )));
    }
    st.pos = src.pos;
    st.sha256 = src.finish_hash()?;
    Ok(st)
}

/// What follows a footer.
enum AfterFooter {
    /// The closing magic and the end of the file.
    End,
    /// The closing magic, then another log's opening magic: logs concatenated into one file.
    NextLog,
    /// Bytes that are neither (reported as a damaged range).
    Trailing(DamagedRange),
}

fn after_footer(src: &mut Src) -> std::io::Result<AfterFooter> {
    let size = src.size;
    let start = src.pos;
    let mut m = [0u8; 8];
    if size - start >= 8 {
        src.read_exact(&mut m)?;
        if &m == MAGIC {
            if src.pos == size {
                return Ok(AfterFooter::End);
            }
            if size - src.pos >= 8 {
                let at = src.pos;
                src.read_exact(&mut m)?;
                if &m == MAGIC {
                    return Ok(AfterFooter::NextLog);
                }
                return Ok(AfterFooter::Trailing(plain_damage(
                    at,
                    size,
                    "trailing_bytes",
                    format!("{} bytes after the log's closing magic at byte {at}, not another MCAP log", size - at),
                )));
            }
        }
    }
    let at = start;
    Ok(AfterFooter::Trailing(plain_damage(
        at,
        size,
        "trailing_bytes",
        format!("{} bytes after the footer at byte {at} that are not the closing magic", size - at),
    )))
}

struct ChunkHead {
    message_start_time: u64,
    message_end_time: u64,
    uncompressed_size: u64,
    uncompressed_crc: u32,
    compression: String,
    /// Offset of the compressed records inside the chunk body.
    records_at: usize,
    records_len: u64,
}

fn parse_chunk_header(body: &[u8]) -> Option<ChunkHead> {
    let u64_at = |o: usize| body.get(o..o + 8).and_then(|s| s.try_into().ok()).map(u64::from_le_bytes);
    let message_start_time = u64_at(0)?;
    let message_end_time = u64_at(8)?;
    let uncompressed_size = u64_at(16)?;
    let uncompressed_crc = u32::from_le_bytes(body.get(24..28)?.try_into().ok()?);
    let clen = u32::from_le_bytes(body.get(28..32)?.try_into().ok()?) as usize;
    let compression = String::from_utf8_lossy(body.get(32..32usize.checked_add(clen)?)?).into_owned();
    let records_len = u64_at(32 + clen)?;
    Some(ChunkHead {
        message_start_time,
        message_end_time,
        uncompressed_size,
        uncompressed_crc,
        compression,
        records_at: 32 + clen + 8,
        records_len,
    })
}

fn damaged(off: u64, kind: &str, detail: String, hdr: Option<&ChunkHead>) -> DamagedRange {
    DamagedRange {
        start: off,
        end: off,
        kind: kind.into(),
        detail,
        log_time_start: hdr.map(|h| h.message_start_time),
        log_time_end: hdr.map(|h| h.message_end_time),
        messages_lost: BTreeMap::new(),
        messages_recovered: 0,
    }
}

/// Decompresses a complete chunk into `out` and checks its CRC.
// The error is the damage report itself, once per damaged chunk: its size does not matter.
#[allow(clippy::result_large_err)]
fn read_chunk(
    off: u64,
    body: &[u8],
    zstd_dec: &mut zstd::bulk::Decompressor<'_>,
    out: &mut Vec<u8>,
    limit: u64,
) -> Result<ChunkHead, DamagedRange> {
    let hdr = parse_chunk_header(body).ok_or_else(|| {
        damaged(off, "bad_record", format!("chunk at byte {off}: header is cut off or malformed"), None)
    })?;
    let avail = (body.len() - hdr.records_at.min(body.len())) as u64;
    if hdr.records_len > avail {
        return Err(damaged(
            off,
            "bad_record",
            format!("chunk at byte {off}: records length {} exceeds the chunk ({avail} bytes)", hdr.records_len),
            Some(&hdr),
        ));
    }
    let compressed = &body[hdr.records_at..hdr.records_at + hdr.records_len as usize];
    if hdr.uncompressed_size > limit {
        return Err(damaged(
            off,
            "chunk_too_large",
            format!(
                "chunk at byte {off}: claims {} uncompressed bytes, over the {limit} bytes a chunk may hold in memory (an eighth of the memory available, 32–128 MiB); not decompressed",
                hdr.uncompressed_size
            ),
            Some(&hdr),
        ));
    }
    let expansion = hdr.records_len.saturating_mul(MAX_CHUNK_EXPANSION).max(1 << 20);
    if hdr.uncompressed_size > expansion {
        return Err(damaged(
            off,
            "bad_record",
            format!(
                "chunk at byte {off}: claims {} uncompressed bytes from {} compressed",
                hdr.uncompressed_size, hdr.records_len
            ),
            Some(&hdr),
        ));
    }
    out.clear();
    match hdr.compression.as_str() {
        "" => out.extend_from_slice(compressed),
        "zstd" => {
            out.reserve(hdr.uncompressed_size as usize);
            if let Err(e) = zstd_dec.decompress_to_buffer(compressed, out) {
                return Err(damaged(off, "chunk_decompression", format!("chunk at byte {off}: zstd: {e}"), Some(&hdr)));
            }
        }
        "lz4" => {
            out.reserve(hdr.uncompressed_size as usize);
            let res = lz4::Decoder::new(compressed)
                .and_then(|d| d.take(hdr.uncompressed_size.saturating_add(1)).read_to_end(out));
            if let Err(e) = res {
                return Err(damaged(off, "chunk_decompression", format!("chunk at byte {off}: lz4: {e}"), Some(&hdr)));
            }
        }
        other => {
            return Err(damaged(
                off,
                "unsupported_compression",
                format!("chunk at byte {off}: compression {other:?} is not supported (zstd, lz4, none)"),
                Some(&hdr),
            ))
        }
    }
    if out.len() as u64 != hdr.uncompressed_size {
        return Err(damaged(
            off,
            "chunk_decompression",
            format!("chunk at byte {off}: decompressed to {} bytes, header says {}", out.len(), hdr.uncompressed_size),
            Some(&hdr),
        ));
    }
    if hdr.uncompressed_crc != 0 {
        let crc = crc32fast::hash(out);
        if crc != hdr.uncompressed_crc {
            return Err(damaged(
                off,
                "bad_chunk_crc",
                format!(
                    "chunk at byte {off}: CRC {crc:08x} of the decompressed records, header says {:08x}",
                    hdr.uncompressed_crc
                ),
                Some(&hdr),
            ));
        }
    }
    Ok(hdr)
}

/// Decompresses what can be read of a chunk cut off by the end of the file; the walker counts
/// the messages in it.
fn recover_partial_chunk(
    off: u64,
    body: &[u8],
    unclosed: bool,
    out: &mut Vec<u8>,
    st: &mut FrameStats,
    limit: u64,
) -> Option<Block> {
    let kind = if unclosed { "unclosed_chunk" } else { "truncated_chunk" };
    let what = if unclosed { "was never closed (record length u64::MAX)" } else { "is cut off by the end of the file" };
    let end = off + 9 + body.len() as u64;
    let Some(hdr) = parse_chunk_header(body) else {
        let mut d = damaged(
            off,
            kind,
            format!("chunk at byte {off} {what}; its header is incomplete, nothing recovered"),
            None,
        );
        d.end = end;
        return Some(Block::Damaged(d));
    };
    *st.compression.entry(hdr.compression.clone()).or_default() += 1;
    st.chunks += 1;
    let compressed = &body[hdr.records_at.min(body.len())..];
    let compressed = &compressed[..compressed.len().min(hdr.records_len as usize)];
    out.clear();
    let cap = (compressed.len() as u64).saturating_mul(MAX_CHUNK_EXPANSION).min(limit);
    // Streaming decoders give every byte they can before the cut; the error at the cut is expected.
    let _ = match hdr.compression.as_str() {
        "" => {
            out.extend_from_slice(compressed);
            Ok(0)
        }
        "zstd" => zstd::stream::read::Decoder::new(compressed).and_then(|d| d.take(cap).read_to_end(out)),
        "lz4" => lz4::Decoder::new(compressed).and_then(|d| d.take(cap).read_to_end(out)),
        _ => Ok(0),
    };
    let mut d = damaged(
        off,
        kind,
        format!(
            "chunk at byte {off} {what}; {{recovered}} messages recovered from {} of {} decompressed bytes (CRC not checkable, rows flagged unverified)",
            out.len(),
            hdr.uncompressed_size
        ),
        Some(&hdr),
    );
    d.end = end;
    Some(Block::Recovered { off, data: std::mem::take(out), damage: d })
}

/// Walks the records of a chunk (or one re-framed top-level record).
#[allow(clippy::too_many_arguments)]
fn walk_records(
    off: u64,
    data: &[u8],
    in_chunk: bool,
    unverified: bool,
    reg: &mut Registry,
    out: &mut FileScan,
    v: &mut dyn Visitor,
    last_log_time: &mut Option<u64>,
    deferred: &mut Deferred,
) -> ControlFlow<()> {
    let mut at = 0usize;
    // Records a chunk cannot hold (a chunk whose CRC is 0 is not checked, so its damage shows
    // only here): counted, and the first described.
    let mut bad: Option<(&'static str, String, u64)> = None;
    let mut note = |kind: &'static str, what: String| match bad.as_mut() {
        Some(b) => b.2 += 1,
        None => bad = Some((kind, what, 1)),
    };
    // A record that does not parse (a damaged opcode can make a chunk look like a header).
    let unparsable = |op: u8, len: u64, at: usize| {
        if in_chunk {
            format!("a {} record ({len} bytes) at offset {at} of the records of the chunk at byte {off} that does not parse", opcode_name(op))
        } else {
            format!("a {} record ({len} bytes) at byte {off} that does not parse", opcode_name(op))
        }
    };
    while at < data.len() {
        let cut = |what: &str| {
            format!(
                "{what} at offset {at} of the records of the chunk at byte {off}: the last {} bytes not read",
                data.len() - at
            )
        };
        let Some((op, len)) = record_head(&data[at..]) else {
            if !unverified {
                note("bad_record_length", cut("a record header cut off"));
            }
            break;
        };
        let body_start = at + 9;
        let Some(body_end) =
            body_start.checked_add(len as usize).filter(|e| *e <= data.len() && len <= data.len() as u64)
        else {
            // Cut off: expected in recovered chunks (their damage says so), damage elsewhere.
            if !unverified {
                note("bad_record_length", cut(&format!("a {} record claiming {len} bytes", opcode_name(op))));
            }
            break;
        };
        let body = &data[body_start..body_end];
        if in_chunk
            && !unverified
            && !(matches!(op, OP_SCHEMA | OP_CHANNEL) || op == OP_MESSAGE && body.len() >= MESSAGE_HEADER_LEN)
        {
            note("bad_record", format!(
                "a {} record ({len} bytes) at offset {at} of the records of the chunk at byte {off}, which a chunk cannot hold",
                opcode_name(op)
            ));
        }
        match op {
            OP_MESSAGE if body.len() >= MESSAGE_HEADER_LEN => {
                let channel_id = u16::from_le_bytes([body[0], body[1]]);
                let sequence = u32::from_le_bytes(body[2..6].try_into().unwrap_or_default());
                let log_time = u64::from_le_bytes(body[6..14].try_into().unwrap_or_default());
                let publish_time = u64::from_le_bytes(body[14..22].try_into().unwrap_or_default());
                *out.messages_framed.entry(channel_id).or_default() += 1;
                *last_log_time = Some(log_time);
                let loc = Location {
                    byte_offset: off,
                    offset_in_chunk: if in_chunk { Some(at as u64) } else { None },
                    unverified,
                };
                let data = &body[MESSAGE_HEADER_LEN..];
                let msg = RawMessage { channel_id, sequence, log_time, publish_time, data, loc };
                match reg.channels.get(&channel_id) {
                    Some(ch) => v.message(Some(ch), msg)?,
                    None if deferred.bytes + data.len() <= DEFER_LIMIT => {
                        deferred.bytes += data.len();
                        deferred.msgs.push((channel_id, sequence, log_time, publish_time, data.to_vec(), loc));
                    }
                    // Too much held already: unknown (the file may still define the id, so an
                    // earlier file's definition is not taken here).
                    None => v.message(None, msg)?,
                }
            }
            // (The guard registers the schema; only one that does not parse takes this arm.)
            OP_SCHEMA if !reg.schema(body) => note("bad_record", unparsable(op, len, at)),
            OP_CHANNEL => match reg.channel(body) {
                Some(ch) => {
                    v.channel(ch);
                    let id = ch.id;
                    if deferred.msgs.iter().any(|m| m.0 == id) {
                        deferred.release(Some(id), reg, v)?;
                    }
                }
                None => note("bad_record", unparsable(op, len, at)),
            },
            OP_METADATA => match mcap::parse_record(op, body) {
                Ok(Record::Metadata(m)) => v.metadata(&m.name, &m.metadata),
                _ => note("bad_record", unparsable(op, len, at)),
            },
            OP_HEADER => match mcap::parse_record(op, body) {
                Ok(Record::Header(h)) => {
                    out.profile = Some(h.profile);
                    out.library = Some(h.library);
                }
                _ => note("bad_record", unparsable(op, len, at)),
            },
            _ => {}
        }
        at = body_end;
    }
    if let Some((kind, what, n)) = bad {
        let more = if n > 1 { format!(" ({n} such records)") } else { String::new() };
        out.damaged.push(DamagedRange {
            start: off,
            end: off,
            kind: kind.into(),
            detail: format!("{what}{more}"),
            log_time_start: *last_log_time,
            log_time_end: None,
            messages_lost: BTreeMap::new(),
            messages_recovered: 0,
        });
    }
    ControlFlow::Continue(())
}

fn channel_info(schemas: &BTreeMap<u16, (String, String, Vec<u8>)>, c: records::Channel) -> ChannelInfo {
    let (schema_name, schema_encoding, schema_data) = schemas
        .get(&c.schema_id)
        .map(|(n, e, d)| (n.clone(), e.clone(), d.clone()))
        .unwrap_or_else(|| (String::new(), String::new(), Vec::new()));
    ChannelInfo {
        id: c.id,
        topic: c.topic,
        message_encoding: c.message_encoding,
        schema_name,
        schema_encoding,
        schema_data,
        metadata: c.metadata,
    }
}
