//! Writes dual-RINS logs in the schemas `ingest` reads (used by the simulator, the sample log and
//! the test fixtures). ROS 2 profile, `ros2msg` schemas, CDR messages.

use std::collections::BTreeMap;
use std::io::{Seek, Write};

use mcap::records::MessageHeader;
use mcap::{Compression, WriteOptions, Writer};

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

#[derive(Debug, Clone)]
pub struct LogWriterOptions {
    pub compression: LogCompression,
    /// Uncompressed chunk size target, bytes (the mcap default is 1 MiB).
    pub chunk_size: u64,
    /// Write chunk and summary indexes (a file without a summary is still valid MCAP).
    pub summary: bool,
    /// Codec level (0: the codec's default; zstd 1 is about twice as fast as its default 3).
    pub level: u32,
    /// zstd worker threads (0: compress on the writing thread). With one worker the chunks are
    /// compressed on another core while the caller keeps writing messages; zstd's output does
    /// not depend on the timing, so the log stays byte-identical for identical input.
    pub compression_threads: u32,
}

impl Default for LogWriterOptions {
    fn default() -> Self {
        Self { compression: LogCompression::Zstd, chunk_size: 1 << 20, summary: true, level: 0, compression_threads: 0 }
    }
}

/// An MCAP log writer for our topics.
pub struct LogWriter<W: Write + Seek> {
    w: Writer<W>,
    channels: BTreeMap<Stream, u16>,
    seq: BTreeMap<u16, u32>,
    buf: Vec<u8>,
}

impl<W: Write + Seek> LogWriter<W> {
    pub fn new(w: W, opts: &LogWriterOptions) -> mcap::McapResult<Self> {
        let compression = match opts.compression {
            LogCompression::Zstd => Some(Compression::Zstd),
            LogCompression::Lz4 => Some(Compression::Lz4),
            LogCompression::None => None,
        };
        let mut wo = WriteOptions::new()
            .compression(compression)
            .chunk_size(Some(opts.chunk_size))
            // Measured on 2 cores: multithreaded zstd is slower than one thread (stack.md §4).
            .compression_threads(opts.compression_threads)
            .compression_level(opts.level)
            .profile(PROFILE)
            .library(concat!("rinspipe ", env!("CARGO_PKG_VERSION")));
        if !opts.summary {
            wo = wo
                .emit_summary_records(false)
                .emit_summary_offsets(false)
                .emit_statistics(false)
                .emit_chunk_indexes(false)
                .emit_message_indexes(false)
                .emit_metadata_indexes(false)
                .emit_attachment_indexes(false);
        }
        Ok(Self { w: wo.create(w)?, channels: BTreeMap::new(), seq: BTreeMap::new(), buf: Vec::with_capacity(128) })
    }

    /// Writes the log metadata record. `entries` are merged over the format version key.
    pub fn write_log_metadata(&mut self, entries: &BTreeMap<String, String>) -> mcap::McapResult<()> {
        let mut metadata = BTreeMap::new();
        metadata.insert("rinspipe.log_format".to_string(), LOG_FORMAT_VERSION.to_string());
        metadata.extend(entries.iter().map(|(k, v)| (k.clone(), v.clone())));
        self.w.write_metadata(&mcap::records::Metadata { name: LOG_METADATA_NAME.into(), metadata })
    }

    fn channel(&mut self, s: Stream) -> mcap::McapResult<u16> {
        if let Some(id) = self.channels.get(&s) {
            return Ok(*id);
        }
        let k = s.kind();
        let schema = self.w.add_schema(k.schema_name, SCHEMA_ENCODING, k.definition.as_bytes())?;
        let id = self.w.add_channel(schema, s.topic(), MESSAGE_ENCODING, &BTreeMap::new())?;
        self.channels.insert(s, id);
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
    ) -> mcap::McapResult<u16> {
        let sid = self.w.add_schema(schema_name, schema_encoding, schema)?;
        self.w.add_channel(sid, topic, message_encoding, &BTreeMap::new())
    }

    /// Writes a message body to a channel from `add_raw_channel` (or any declared channel).
    pub fn write_raw(&mut self, channel_id: u16, log_time_ns: u64, data: &[u8]) -> mcap::McapResult<()> {
        let seq = self.seq.entry(channel_id).or_default();
        *seq = seq.wrapping_add(1);
        let header = MessageHeader { channel_id, sequence: *seq, log_time: log_time_ns, publish_time: log_time_ns };
        self.w.write_to_known_channel(&header, data)
    }

    /// Writes one of our messages on its stream's topic.
    pub fn write<M: CdrMessage>(&mut self, s: Stream, log_time_ns: u64, m: &M) -> mcap::McapResult<()> {
        let id = self.channel(s)?;
        let mut b = std::mem::take(&mut self.buf);
        b.clear();
        m.encode(&mut b);
        let r = self.write_raw(id, log_time_ns, &b);
        self.buf = b;
        r
    }

    /// Declares a stream's channel now (so channel ids are stable whatever is written first).
    pub fn declare(&mut self, s: Stream) -> mcap::McapResult<u16> {
        self.channel(s)
    }

    pub fn finish(mut self) -> mcap::McapResult<W> {
        self.w.finish()?;
        Ok(self.w.into_inner())
    }
}
