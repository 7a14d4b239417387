//! Writes dual-RINS logs in the schemas `ingest` reads (used by the simulator, the sample log and
//! the test fixtures). ROS 2 profile, `ros2msg` schemas, CDR messages.
//!
//! Our own MCAP writer (format: <https://mcap.dev/spec>), not the `mcap` crate's: a chunk's
//! records are assembled in memory and compressed in one call when the chunk is full. The
//! crate's writer streams every small write of every record through the compressor, and that
//! per-call cost was half of the writing thread's time at simulator rates (BENCHMARKS.md). The
//! files are standard indexed MCAP: chunks with CRCs and message indexes, then a summary
//! (schemas, channels, chunk and metadata indexes, statistics) with summary offsets and CRC;
//! the `mcap` crate's reader and Python `mcap` read them (tests).

use std::collections::BTreeMap;
use std::io::{Seek, Write};

use mcap::records::op;
use mcap::{McapError, McapResult};

use super::mcap_read::MAGIC;
use super::Stream;
use crate::schema::messages::{
    CdrMessage, LOG_FORMAT_VERSION, LOG_METADATA_NAME, MESSAGE_ENCODING, PROFILE, SCHEMA_ENCODING,
};

/// Chunk compression of a written log.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogCompression {
    Zstd,
    Lz4,
    None,
}

/// The entries of the log metadata record as a log carries them: `entries` merged over the
/// format version key (what ingest reads from a log, and gets in memory on the direct path).
pub fn log_metadata_record(entries: &BTreeMap<String, String>) -> BTreeMap<String, String> {
    let mut metadata = BTreeMap::new();
    metadata.insert("rinspipe.log_format".to_string(), LOG_FORMAT_VERSION.to_string());
    metadata.extend(entries.iter().map(|(k, v)| (k.clone(), v.clone())));
    metadata
}

#[derive(Debug, Clone)]
pub struct LogWriterOptions {
    pub compression: LogCompression,
    /// Uncompressed chunk size target, bytes (1 MiB by default, as the `mcap` crate's).
    pub chunk_size: u64,
    /// Write message indexes and the summary (a file without them is still valid MCAP: readers
    /// scan it linearly).
    pub summary: bool,
    /// Codec level (0: the codec's default; zstd 1 is about twice as fast as its default 3).
    pub level: i32,
    /// Compress (and checksum) closed chunks on a thread of their own while the next chunk is
    /// assembled. The bytes written are the same either way; at simulator rates compression is
    /// most of the writing, and on its own thread the work spreads over the cores.
    pub background: bool,
}

impl Default for LogWriterOptions {
    fn default() -> Self {
        Self { compression: LogCompression::Zstd, chunk_size: 1 << 20, summary: true, level: 0, background: false }
    }
}

/// Little-endian field encoders into a record body.
trait Put {
    fn u8(&mut self, x: u8);
    fn u16(&mut self, x: u16);
    fn u32(&mut self, x: u32);
    fn u64(&mut self, x: u64);
    fn str(&mut self, s: &str);
    fn bytes32(&mut self, b: &[u8]);
    fn str_map(&mut self, m: &BTreeMap<String, String>);
}

impl Put for Vec<u8> {
    fn u8(&mut self, x: u8) {
        self.push(x);
    }
    fn u16(&mut self, x: u16) {
        self.extend_from_slice(&x.to_le_bytes());
    }
    fn u32(&mut self, x: u32) {
        self.extend_from_slice(&x.to_le_bytes());
    }
    fn u64(&mut self, x: u64) {
        self.extend_from_slice(&x.to_le_bytes());
    }
    fn str(&mut self, s: &str) {
        self.bytes32(s.as_bytes());
    }
    fn bytes32(&mut self, b: &[u8]) {
        self.u32(b.len() as u32);
        self.extend_from_slice(b);
    }
    fn str_map(&mut self, m: &BTreeMap<String, String>) {
        let mut body = Vec::new();
        for (k, v) in m {
            body.str(k);
            body.str(v);
        }
        self.bytes32(&body);
    }
}

/// A record: opcode, body length, body.
fn record(out: &mut Vec<u8>, opcode: u8, body: &[u8]) {
    out.push(opcode);
    out.u64(body.len() as u64);
    out.extend_from_slice(body);
}

struct SchemaRec {
    id: u16,
    name: String,
    encoding: String,
    data: Vec<u8>,
}

struct ChannelRec {
    id: u16,
    schema_id: u16,
    topic: String,
    message_encoding: String,
}

impl SchemaRec {
    fn write(&self, out: &mut Vec<u8>) {
        let mut b = Vec::with_capacity(16 + self.name.len() + self.data.len());
        b.u16(self.id);
        b.str(&self.name);
        b.str(&self.encoding);
        b.bytes32(&self.data);
        record(out, op::SCHEMA, &b);
    }
}

impl ChannelRec {
    fn write(&self, out: &mut Vec<u8>) {
        let mut b = Vec::with_capacity(24 + self.topic.len());
        b.u16(self.id);
        b.u16(self.schema_id);
        b.str(&self.topic);
        b.str(&self.message_encoding);
        b.str_map(&BTreeMap::new());
        record(out, op::CHANNEL, &b);
    }
}

/// The chunk being assembled: its uncompressed records and message index (by channel id).
#[derive(Default)]
struct OpenChunk {
    records: Vec<u8>,
    start: u64,
    end: u64,
    messages: u64,
    index: Vec<Vec<(u64, u64)>>,
}

/// A closed chunk on its way through the codec: the records, their CRC and compressed form
/// (`packed`, empty when the chunk is stored uncompressed). The buffers come back for reuse.
struct ClosedChunk {
    chunk: OpenChunk,
    crc: u32,
    packed: Vec<u8>,
}

/// A chunk codec: compression and the chunk CRC, the part of writing that can run elsewhere.
struct Codec {
    compression: LogCompression,
    level: i32,
    zstd: Option<zstd::bulk::Compressor<'static>>,
}

impl Codec {
    fn new(compression: LogCompression, level: i32) -> McapResult<Self> {
        let zstd = match compression {
            LogCompression::Zstd => Some(zstd::bulk::Compressor::new(level)?),
            _ => None,
        };
        Ok(Self { compression, level, zstd })
    }

    fn pack(&mut self, c: &mut ClosedChunk) -> McapResult<()> {
        c.crc = crc32fast::hash(&c.chunk.records);
        c.packed.clear();
        match (self.compression, &mut self.zstd) {
            (LogCompression::Zstd, Some(z)) => {
                c.packed.reserve(zstd::zstd_safe::compress_bound(c.chunk.records.len()));
                z.compress_to_buffer(&c.chunk.records, &mut c.packed)?;
            }
            (LogCompression::Lz4, _) => {
                // LZ4 frame format, without block checksums (the chunk has its CRC), as the
                // `mcap` crate writes it.
                let mut e = lz4::EncoderBuilder::new()
                    .level(self.level.max(0) as u32)
                    .block_checksum(lz4::liblz4::BlockChecksum::NoBlockChecksum)
                    .build(std::mem::take(&mut c.packed))?;
                e.write_all(&c.chunk.records)?;
                let (v, r) = e.finish();
                r?;
                c.packed = v;
            }
            _ => {}
        }
        Ok(())
    }
}

/// Closed chunks in flight to the compression thread; results come back in order.
struct Background {
    tx: Option<std::sync::mpsc::SyncSender<ClosedChunk>>,
    rx: std::sync::mpsc::Receiver<McapResult<ClosedChunk>>,
    in_flight: usize,
    thread: Option<std::thread::JoinHandle<()>>,
}

/// Chunks compressed ahead of the file (each 1–4 MiB: enough to keep the codec busy).
const CHUNKS_IN_FLIGHT: usize = 2;

impl Background {
    fn start(mut codec: Codec) -> McapResult<Self> {
        let (tx, work) = std::sync::mpsc::sync_channel::<ClosedChunk>(CHUNKS_IN_FLIGHT);
        let (done, rx) = std::sync::mpsc::sync_channel(CHUNKS_IN_FLIGHT + 1);
        let thread = std::thread::Builder::new().name("compress-log".into()).spawn(move || {
            for mut c in work {
                let r = codec.pack(&mut c).map(|_| c);
                if done.send(r).is_err() {
                    break;
                }
            }
            tracing::debug!(cpu_s = crate::cpu::thread_cpu_s(), "log compression thread done");
        })?;
        Ok(Self { tx: Some(tx), rx, in_flight: 0, thread: Some(thread) })
    }

    /// The oldest chunk sent, packed.
    fn recv(&mut self) -> McapResult<ClosedChunk> {
        let c = self.rx.recv().map_err(|_| std::io::Error::other("the log compression thread stopped"))?;
        self.in_flight -= 1;
        c
    }
}

impl Drop for Background {
    fn drop(&mut self) {
        self.tx = None;
        // Unblock a worker waiting to hand back a result, then wait for it.
        while self.rx.recv().is_ok() {}
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// What the summary's chunk index says of a written chunk.
struct ChunkIndexRec {
    start: u64,
    end: u64,
    offset: u64,
    length: u64,
    message_index_offsets: Vec<(u16, u64)>,
    message_index_length: u64,
    compressed: u64,
    uncompressed: u64,
}

/// An MCAP log writer for our topics.
pub struct LogWriter<W: Write + Seek> {
    w: W,
    /// Bytes written to `w` (the offset of the next record).
    pos: u64,
    opts: LogWriterOptions,
    compression: &'static str,
    /// The codec on this thread, or the compression thread (`opts.background`).
    codec: Option<Codec>,
    background: Option<Background>,
    /// Chunk buffers back from the codec, for the next chunks.
    spare: Vec<ClosedChunk>,
    schemas: Vec<SchemaRec>,
    channels: Vec<ChannelRec>,
    /// Our streams' channel ids (a handful: a linear search is the fastest lookup).
    streams: Vec<(Stream, u16)>,
    /// Per channel id: the last sequence number and the message count.
    seq: Vec<u32>,
    channel_counts: Vec<u64>,
    chunk: OpenChunk,
    chunk_indexes: Vec<ChunkIndexRec>,
    /// (offset, length, name) of each metadata record.
    metadata_indexes: Vec<(u64, u64, String)>,
    bounds: Option<(u64, u64)>,
}

impl<W: Write + Seek> LogWriter<W> {
    pub fn new(mut w: W, opts: &LogWriterOptions) -> McapResult<Self> {
        let pos = w.stream_position()?;
        let compression = match opts.compression {
            LogCompression::Zstd => "zstd",
            LogCompression::Lz4 => "lz4",
            LogCompression::None => "",
        };
        let codec = Codec::new(opts.compression, opts.level)?;
        let (codec, background) =
            if opts.background { (None, Some(Background::start(codec)?)) } else { (Some(codec), None) };
        let mut me = Self {
            w,
            pos,
            opts: opts.clone(),
            compression,
            codec,
            background,
            spare: Vec::new(),
            schemas: Vec::new(),
            channels: Vec::new(),
            streams: Vec::new(),
            seq: Vec::new(),
            channel_counts: Vec::new(),
            chunk: OpenChunk::default(),
            chunk_indexes: Vec::new(),
            metadata_indexes: Vec::new(),
            bounds: None,
        };
        let mut b = Vec::new();
        b.str(PROFILE);
        b.str(concat!("rinspipe ", env!("CARGO_PKG_VERSION")));
        let mut head = MAGIC.to_vec();
        record(&mut head, op::HEADER, &b);
        me.emit(&head)?;
        Ok(me)
    }

    /// Writes bytes at the current offset.
    fn emit(&mut self, bytes: &[u8]) -> McapResult<()> {
        self.w.write_all(bytes)?;
        self.pos += bytes.len() as u64;
        Ok(())
    }

    /// Writes the log metadata record from its typed form.
    pub fn write_metadata(&mut self, m: &crate::log::metadata::LogMetadata) -> McapResult<()> {
        self.write_log_metadata(&m.to_map())
    }

    /// Writes the log metadata record as given (a test may write any text). `entries` are
    /// merged over the format version key.
    pub fn write_log_metadata(&mut self, entries: &BTreeMap<String, String>) -> McapResult<()> {
        let metadata = log_metadata_record(entries);
        // Metadata records live outside chunks, after the chunks before them.
        self.finish_chunk()?;
        self.drain()?;
        let mut b = Vec::new();
        b.str(LOG_METADATA_NAME);
        b.str_map(&metadata);
        let mut rec = Vec::with_capacity(b.len() + 9);
        record(&mut rec, op::METADATA, &b);
        self.metadata_indexes.push((self.pos, rec.len() as u64, LOG_METADATA_NAME.to_string()));
        self.emit(&rec)
    }

    fn add_schema(&mut self, name: &str, encoding: &str, data: &[u8]) -> u16 {
        if let Some(s) = self.schemas.iter().find(|s| s.name == name && s.encoding == encoding && s.data == data) {
            return s.id;
        }
        let s = SchemaRec {
            id: self.schemas.len() as u16 + 1,
            name: name.into(),
            encoding: encoding.into(),
            data: data.to_vec(),
        };
        // Schemas and channels go into the chunk being written, before the messages that use
        // them, as well as into the summary.
        s.write(&mut self.chunk.records);
        self.schemas.push(s);
        self.schemas.len() as u16
    }

    fn add_channel(&mut self, schema_id: u16, topic: &str, message_encoding: &str) -> McapResult<u16> {
        let id = u16::try_from(self.channels.len()).map_err(|_| McapError::TooManyChannels)?;
        let c = ChannelRec { id, schema_id, topic: topic.into(), message_encoding: message_encoding.into() };
        c.write(&mut self.chunk.records);
        self.channels.push(c);
        self.seq.push(0);
        self.channel_counts.push(0);
        Ok(id)
    }

    fn channel(&mut self, s: Stream) -> McapResult<u16> {
        if let Some((_, id)) = self.streams.iter().find(|(x, _)| *x == s) {
            return Ok(*id);
        }
        let k = s.kind();
        let schema = self.add_schema(k.schema_name, SCHEMA_ENCODING, k.definition.as_bytes());
        let id = self.add_channel(schema, s.topic(), MESSAGE_ENCODING)?;
        self.streams.push((s, id));
        Ok(id)
    }

    /// Adds a channel with any schema (for foreign channels and test fixtures).
    pub fn add_raw_channel(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema_encoding: &str,
        schema: &[u8],
        message_encoding: &str,
    ) -> McapResult<u16> {
        let sid = self.add_schema(schema_name, schema_encoding, schema);
        self.add_channel(sid, topic, message_encoding)
    }

    /// Writes a Channel record that reuses channel `id` for stream `s` (MCAP forbids it: a
    /// damaged log's fixture). Later messages to `id` belong to it.
    pub fn redefine_channel(&mut self, id: u16, s: Stream) -> McapResult<()> {
        let k = s.kind();
        let schema_id = self.add_schema(k.schema_name, SCHEMA_ENCODING, k.definition.as_bytes());
        let c = ChannelRec { id, schema_id, topic: s.topic().into(), message_encoding: MESSAGE_ENCODING.into() };
        c.write(&mut self.chunk.records);
        Ok(())
    }

    /// Writes a message body to a channel from `add_raw_channel` (or any declared channel).
    pub fn write_raw(&mut self, channel_id: u16, log_time_ns: u64, data: &[u8]) -> McapResult<()> {
        self.push_message(channel_id, log_time_ns, |r| r.extend_from_slice(data))
    }

    /// Writes one of our messages on its stream's topic.
    pub fn write<M: CdrMessage>(&mut self, s: Stream, log_time_ns: u64, m: &M) -> McapResult<()> {
        let id = self.channel(s)?;
        self.push_message(id, log_time_ns, |r| m.encode(r))
    }

    /// Appends a message record whose body `body` writes straight into the open chunk (no
    /// intermediate buffer), indexes it and closes the chunk when it is full.
    fn push_message(&mut self, channel_id: u16, log_time_ns: u64, body: impl FnOnce(&mut Vec<u8>)) -> McapResult<()> {
        if usize::from(channel_id) >= self.channels.len() {
            return Err(McapError::UnknownChannel(0, channel_id));
        }
        let ch = usize::from(channel_id);
        let seq = &mut self.seq[ch];
        *seq = seq.wrapping_add(1);
        let c = &mut self.chunk;
        if self.opts.summary {
            if c.index.len() <= ch {
                c.index.resize_with(ch + 1, Vec::new);
            }
            c.index[ch].push((log_time_ns, c.records.len() as u64));
        }
        let r = &mut c.records;
        // Opcode, length (filled in below), channel, sequence, log and publish time.
        let mut head = [0u8; 1 + 8 + 2 + 4 + 8 + 8];
        head[0] = op::MESSAGE;
        head[9..11].copy_from_slice(&channel_id.to_le_bytes());
        head[11..15].copy_from_slice(&seq.to_le_bytes());
        head[15..23].copy_from_slice(&log_time_ns.to_le_bytes());
        head[23..31].copy_from_slice(&log_time_ns.to_le_bytes());
        let len_at = r.len() + 1;
        r.extend_from_slice(&head);
        body(r);
        let len = (r.len() - len_at - 8) as u64;
        r[len_at..len_at + 8].copy_from_slice(&len.to_le_bytes());
        if c.messages == 0 {
            (c.start, c.end) = (log_time_ns, log_time_ns);
        }
        c.start = c.start.min(log_time_ns);
        c.end = c.end.max(log_time_ns);
        c.messages += 1;
        self.channel_counts[ch] += 1;
        self.bounds = Some(match self.bounds {
            None => (log_time_ns, log_time_ns),
            Some((a, b)) => (a.min(log_time_ns), b.max(log_time_ns)),
        });
        if c.records.len() as u64 >= self.opts.chunk_size {
            self.finish_chunk()?;
        }
        Ok(())
    }

    /// Declares a stream's channel now (so channel ids are stable whatever is written first).
    pub fn declare(&mut self, s: Stream) -> McapResult<u16> {
        self.channel(s)
    }

    /// Closes the open chunk (if it holds any record): compresses and writes it with its
    /// message indexes here, or hands it to the compression thread and writes the chunks that
    /// thread has finished beyond the ones allowed in flight.
    fn finish_chunk(&mut self) -> McapResult<()> {
        if self.chunk.records.is_empty() {
            return Ok(());
        }
        let mut next =
            self.spare.pop().unwrap_or_else(|| ClosedChunk { chunk: OpenChunk::default(), crc: 0, packed: Vec::new() });
        std::mem::swap(&mut next.chunk, &mut self.chunk);
        // The spare's buffers, emptied, hold the next chunk (allocated once).
        self.chunk.records.clear();
        self.chunk.index.iter_mut().for_each(Vec::clear);
        (self.chunk.start, self.chunk.end, self.chunk.messages) = (0, 0, 0);
        match (&mut self.codec, &mut self.background) {
            (Some(codec), _) => {
                codec.pack(&mut next)?;
                self.write_chunk(next)
            }
            (None, Some(bg)) => {
                bg.tx
                    .as_ref()
                    .expect("open until finish")
                    .send(next)
                    .map_err(|_| std::io::Error::other("the log compression thread stopped"))?;
                bg.in_flight += 1;
                while let Some(bg) = self.background.as_mut().filter(|b| b.in_flight > CHUNKS_IN_FLIGHT) {
                    let c = bg.recv()?;
                    self.write_chunk(c)?;
                }
                Ok(())
            }
            (None, None) => unreachable!("a writer has a codec or a compression thread"),
        }
    }

    /// Waits for the compression thread to hand back every chunk and writes them.
    fn drain(&mut self) -> McapResult<()> {
        while let Some(bg) = self.background.as_mut().filter(|b| b.in_flight > 0) {
            let c = bg.recv()?;
            self.write_chunk(c)?;
        }
        Ok(())
    }

    /// Writes a packed chunk and its message indexes at the current offset.
    fn write_chunk(&mut self, closed: ClosedChunk) -> McapResult<()> {
        let c = &closed.chunk;
        let data: &[u8] = if self.opts.compression == LogCompression::None { &c.records } else { &closed.packed };
        // The chunk record: its fields, then the (compressed) records written as they are.
        let mut head = Vec::with_capacity(64);
        let body_len = 8 + 8 + 8 + 4 + 4 + self.compression.len() as u64 + 8 + data.len() as u64;
        head.u8(op::CHUNK);
        head.u64(body_len);
        head.u64(c.start);
        head.u64(c.end);
        head.u64(c.records.len() as u64);
        head.u32(closed.crc);
        head.str(self.compression);
        head.u64(data.len() as u64);
        let offset = self.pos;
        let (length, compressed) = (head.len() as u64 + data.len() as u64, data.len() as u64);
        self.w.write_all(&head)?;
        self.w.write_all(data)?;
        self.pos += length;
        // Message index records follow their chunk, one per channel with messages in it.
        let mut message_index_offsets = Vec::new();
        let mut idx = Vec::new();
        for (ch, entries) in c.index.iter().enumerate().filter(|(_, e)| !e.is_empty()) {
            message_index_offsets.push((ch as u16, self.pos + idx.len() as u64));
            let mut b = Vec::with_capacity(6 + 16 * entries.len());
            b.u16(ch as u16);
            b.u32((16 * entries.len()) as u32);
            for (t, o) in entries {
                b.u64(*t);
                b.u64(*o);
            }
            record(&mut idx, op::MESSAGE_INDEX, &b);
        }
        self.emit(&idx)?;
        self.chunk_indexes.push(ChunkIndexRec {
            start: c.start,
            end: c.end,
            offset,
            length,
            message_index_offsets,
            message_index_length: idx.len() as u64,
            compressed,
            uncompressed: c.records.len() as u64,
        });
        self.spare.push(closed);
        Ok(())
    }

    /// Writes the last chunk, the data end, the summary, the footer and the closing magic.
    pub fn finish(mut self) -> McapResult<W> {
        self.finish_chunk()?;
        self.drain()?;
        let mut end = Vec::new();
        // Data section CRC 0: not computed (the chunks carry their own CRCs).
        record(&mut end, op::DATA_END, &0u32.to_le_bytes());
        self.emit(&end)?;
        let summary_start = self.pos;
        let mut s = Vec::new();
        let mut groups: Vec<(u8, u64, u64)> = Vec::new();
        let mut group = |s: &mut Vec<u8>, opcode: u8, write: &mut dyn FnMut(&mut Vec<u8>)| {
            let start = s.len();
            write(s);
            if s.len() > start {
                groups.push((opcode, summary_start + start as u64, (s.len() - start) as u64));
            }
        };
        if self.opts.summary {
            group(&mut s, op::SCHEMA, &mut |s| self.schemas.iter().for_each(|x| x.write(s)));
            group(&mut s, op::CHANNEL, &mut |s| self.channels.iter().for_each(|x| x.write(s)));
            group(&mut s, op::CHUNK_INDEX, &mut |s| {
                for c in &self.chunk_indexes {
                    let mut b = Vec::new();
                    b.u64(c.start);
                    b.u64(c.end);
                    b.u64(c.offset);
                    b.u64(c.length);
                    let mut m = Vec::new();
                    for (ch, o) in &c.message_index_offsets {
                        m.u16(*ch);
                        m.u64(*o);
                    }
                    b.bytes32(&m);
                    b.u64(c.message_index_length);
                    b.str(self.compression);
                    b.u64(c.compressed);
                    b.u64(c.uncompressed);
                    record(s, op::CHUNK_INDEX, &b);
                }
            });
            group(&mut s, op::METADATA_INDEX, &mut |s| {
                for (o, l, n) in &self.metadata_indexes {
                    let mut b = Vec::new();
                    b.u64(*o);
                    b.u64(*l);
                    b.str(n);
                    record(s, op::METADATA_INDEX, &b);
                }
            });
            group(&mut s, op::STATISTICS, &mut |s| {
                let (a, z) = self.bounds.unwrap_or((0, 0));
                let mut b = Vec::new();
                b.u64(self.channel_counts.iter().sum());
                b.u16(self.schemas.len() as u16);
                b.u32(self.channels.len() as u32);
                b.u32(0);
                b.u32(self.metadata_indexes.len() as u32);
                b.u32(self.chunk_indexes.len() as u32);
                b.u64(a);
                b.u64(z);
                let mut m = Vec::new();
                for (ch, n) in self.channel_counts.iter().enumerate().filter(|(_, n)| **n > 0) {
                    m.u16(ch as u16);
                    m.u64(*n);
                }
                b.bytes32(&m);
                record(s, op::STATISTICS, &b);
            });
        }
        let summary_offset_start = summary_start + s.len() as u64;
        for (opcode, start, len) in &groups {
            let mut b = Vec::new();
            b.u8(*opcode);
            b.u64(*start);
            b.u64(*len);
            record(&mut s, op::SUMMARY_OFFSET, &b);
        }
        // Footer: an empty summary is announced as offset 0.
        let (ss, sos) = if s.is_empty() { (0, 0) } else { (summary_start, summary_offset_start) };
        let mut footer = Vec::new();
        footer.push(op::FOOTER);
        footer.u64(8 + 8 + 4);
        footer.u64(ss);
        footer.u64(if groups.is_empty() { 0 } else { sos });
        // The summary CRC covers the summary section through the footer's offset fields.
        let crc = if s.is_empty() {
            0
        } else {
            let mut h = crc32fast::Hasher::new();
            h.update(&s);
            h.update(&footer);
            h.finalize()
        };
        footer.u32(crc);
        s.extend_from_slice(&footer);
        s.extend_from_slice(MAGIC);
        self.emit(&s)?;
        self.w.flush()?;
        Ok(self.w)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::log::System;
    use crate::schema::messages::ImuIncrement;

    /// A log of `n` IMU messages on two channels plus a foreign channel.
    fn log(opts: &LogWriterOptions, n: u64) -> Vec<u8> {
        let mut w = LogWriter::new(std::io::Cursor::new(Vec::new()), opts).unwrap();
        let mut meta = BTreeMap::new();
        meta.insert("systems".to_string(), "a,b".to_string());
        w.write_log_metadata(&meta).unwrap();
        w.declare(Stream::Imu(System::A)).unwrap();
        w.declare(Stream::Imu(System::B)).unwrap();
        let foreign = w.add_raw_channel("/other", "std_msgs/msg/String", "ros2msg", b"string data", "cdr").unwrap();
        for k in 0..n {
            let m = ImuIncrement { t_ns: k as i64, seq: k, dtheta_rad: [k as f64; 3], dv_mps: [1.0; 3], status: 0 };
            w.write(Stream::Imu(if k % 2 == 0 { System::A } else { System::B }), 1000 + k, &m).unwrap();
            if k % 100 == 0 {
                w.write_raw(foreign, 1000 + k, b"\x00\x01\x00\x00\x02\x00\x00\x00x\x00").unwrap();
            }
        }
        w.finish().unwrap().into_inner()
    }

    #[test]
    fn the_mcap_crate_reads_our_logs_with_their_summary_and_indexes() {
        for compression in [LogCompression::Zstd, LogCompression::Lz4, LogCompression::None] {
            let opts =
                LogWriterOptions { compression, chunk_size: 16 * 1024, summary: true, level: 1, background: false };
            let bytes = log(&opts, 5000);
            // The compression thread changes where the work is done, not a byte.
            assert_eq!(bytes, log(&LogWriterOptions { background: true, ..opts.clone() }, 5000), "{compression:?}");
            // Every message, in order, through the crate's (CRC-checking) linear reader.
            let msgs: Vec<_> = mcap::MessageStream::new(&bytes).unwrap().map(|m| m.unwrap()).collect();
            assert_eq!(msgs.len(), 5000 + 50, "{compression:?}");
            assert_eq!(msgs[1].log_time, 1000);
            assert!(msgs.windows(2).all(|w| w[0].log_time <= w[1].log_time));
            let a: Vec<_> = msgs.iter().filter(|m| m.channel.topic == Stream::Imu(System::A).topic()).collect();
            assert_eq!(a.len(), 2500);
            assert_eq!(a[3].sequence, 4);
            // The summary: statistics, chunk indexes whose message indexes the crate can read.
            let s = mcap::Summary::read(&bytes).unwrap().expect("a summary");
            let st = s.stats.as_ref().unwrap();
            assert_eq!((st.message_count, st.channel_count, st.schema_count, st.metadata_count), (5050, 3, 2, 1));
            assert_eq!((st.message_start_time, st.message_end_time), (1000, 5999));
            assert!(s.chunk_indexes.len() > 10, "{compression:?}: {} chunks", s.chunk_indexes.len());
            let mut indexed = 0;
            for ci in &s.chunk_indexes {
                let idx = s.read_message_indexes(&bytes, ci).unwrap();
                for (ch, entries) in &idx {
                    for e in entries {
                        let m = s.seek_message(&bytes, ci, e).unwrap();
                        assert_eq!(m.channel.id, ch.id);
                        assert_eq!(m.log_time, e.log_time);
                        indexed += 1;
                    }
                }
            }
            assert_eq!(indexed, 5050);
            assert_eq!(s.metadata_indexes[0].name, LOG_METADATA_NAME);
        }
    }

    #[test]
    fn without_a_summary_the_log_is_read_linearly() {
        let opts = LogWriterOptions { summary: false, chunk_size: 4096, ..Default::default() };
        let bytes = log(&opts, 300);
        assert_eq!(mcap::MessageStream::new(&bytes).unwrap().count(), 303);
        assert!(mcap::Summary::read(&bytes).unwrap().is_none());
    }

    #[test]
    fn unknown_channels_are_refused() {
        let mut w = LogWriter::new(std::io::Cursor::new(Vec::new()), &LogWriterOptions::default()).unwrap();
        assert!(matches!(w.write_raw(3, 0, b"x"), Err(McapError::UnknownChannel(_, 3))));
    }
}
