//! Ingest of messages handed over in memory rather than read from a log file: the simulator's
//! `study.log = "direct"` path. The messages go through the same stream states — reorder
//! buffer, QC, the clock and encoder-noise estimators, the column builders and table writers —
//! as a log's decoded messages, in the order a log of them would hold them; only the encoding,
//! the file and its framing checks are left out. So the tables' rows are those an ingest of
//! the same messages written as a log gives — except where a row names its place in a file:
//! a rejected message has no byte offset (0) nor record sequence here — and the manifest names
//! the source instead of a file.

use std::path::Path;

use super::{finish_streams, unit, write_dataset, AnyMsg, Ingest, IngestError, Outcome, Rejected};
use super::{IngestManifest, IngestOptions};
use crate::log::Stream;
use crate::qc::accounting::{ChannelAccount, FileAccount};
use crate::schema::messages;

/// Where in-memory messages come from, as the manifest's `inputs` records it.
#[derive(Debug, Clone)]
pub struct MessageSource {
    /// What produced them, e.g. `simulation of paper-typical-static (seed 3)`.
    pub name: String,
    /// Format name in the manifest (`simulation`).
    pub format: String,
    /// sha256 of what determines them (for a simulation: the scenario with its seed).
    pub sha256: String,
}

/// Where the IMU streams' rows go.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImuRows {
    /// Into the dataset's IMU tables, as from a log.
    Tables,
    /// Into transient spools the run's replays read and then remove ([`crate::dataset::spool`]).
    Spool,
}

/// The six streams' slots in the channel accounts.
fn slot(s: Stream) -> usize {
    use crate::log::System::{A, B};
    match s {
        Stream::Imu(A) => 0,
        Stream::Imu(B) => 1,
        Stream::Turntable(A) => 2,
        Stream::Turntable(B) => 3,
        Stream::Reference => 4,
        Stream::Truth => 5,
    }
}

/// An ingest fed message by message (see the module doc).
pub struct MessageIngest<'o> {
    ing: Ingest<'o>,
    acct: FileAccount,
    channels: [Option<ChannelAccount>; 6],
    /// Streams left out by `ingest.topics` (accounted as filtered, no table, as from a log).
    unselected: [bool; 6],
}

impl MessageIngest<'_> {
    /// The log metadata record (entries as a log carries them:
    /// [`crate::log::mcap_write::log_metadata_record`]).
    pub fn metadata(&mut self, entries: &std::collections::BTreeMap<String, String>) {
        let src = self.acct.path.clone();
        self.ing.absorb_metadata(&src, entries);
    }

    /// A stream the source carries (it gets a table even with no rows, as a declared channel).
    pub fn declare(&mut self, s: Stream) {
        let topics = &self.ing.opts.topics;
        let selected = topics.is_empty() || topics.iter().any(|t| t == s.topic());
        self.unselected[slot(s)] = !selected;
        if selected {
            self.ing.st.present.insert(s);
        }
        let k = s.kind();
        self.channels[slot(s)].get_or_insert_with(|| ChannelAccount {
            topic: s.topic().to_string(),
            schema_name: k.schema_name.to_string(),
            schema_encoding: messages::SCHEMA_ENCODING.to_string(),
            message_encoding: messages::MESSAGE_ENCODING.to_string(),
            table: selected.then(|| s.table_name().to_string()),
            ..Default::default()
        });
    }

    /// One message of stream `s` (declared), logged at `log_time_ns`: accepted into its stream,
    /// filtered (a topic not selected, outside the configured time range) or rejected (an
    /// implausible time, or late beyond the reorder window) as a log's message is
    /// ([`Ingest::admit`]), and accounted either way.
    pub(crate) fn message(&mut self, s: Stream, m: AnyMsg, log_time_ns: u64) -> Result<(), IngestError> {
        let log_time = i64::try_from(log_time_ns).ok();
        let outcome = if self.unselected[slot(s)] {
            Outcome::Filtered("topic_not_selected")
        } else {
            self.ing.admit(s, m, log_time, 0)?
        };
        outcome.count(self.account(s)?);
        let Outcome::Rejected(why, detail) = outcome else { return Ok(()) };
        let r = Rejected {
            source: self.acct.path.clone(),
            byte_offset: 0,
            offset_in_chunk: None,
            channel: Some(s.topic().to_string()),
            log_time_ns: log_time,
            sequence: None,
            reason: why.to_string(),
            detail,
        };
        self.ing.reject(r)
    }

    fn account(&mut self, s: Stream) -> Result<&mut ChannelAccount, IngestError> {
        self.channels[slot(s)]
            .as_mut()
            .ok_or_else(|| IngestError::Internal(format!("{}: a message of a stream never declared", s.topic())))
    }
}

/// Ingests the messages `feed` hands to a [`MessageIngest`] into the dataset directory
/// `out_dir`, as one unit like [`super::run`] (locked, staged, committed whole); returns the
/// manifest and what `feed` returned. `feed`'s error type takes ingest's errors.
pub fn run_messages<T, E: From<IngestError>>(
    out_dir: &Path,
    opts: &IngestOptions,
    source: &MessageSource,
    rows: ImuRows,
    feed: impl FnOnce(&mut MessageIngest<'_>) -> Result<T, E>,
) -> Result<(IngestManifest, T), E> {
    let started = std::time::Instant::now();
    opts.validate().map_err(IngestError::Usage)?;
    if let Some(f) = opts.format.filter(|f| *f != super::InputFormat::Mcap) {
        return Err(IngestError::Usage(format!(
            "ingest.format = {:?} names a log file's format; {} has none (leave ingest.format unset)",
            f.name(),
            source.name
        ))
        .into());
    }
    let lock = unit::WriteLock::acquire(out_dir).map_err(IngestError::from)?;
    unit::check_replaceable(out_dir).map_err(IngestError::from)?;
    let staging = unit::Staging::create(out_dir, &lock).map_err(IngestError::from)?;
    let mut mi = MessageIngest {
        ing: Ingest::new(opts, staging.path()),
        acct: FileAccount {
            path: source.name.clone(),
            format: source.format.clone(),
            sha256: source.sha256.clone(),
            ..Default::default()
        },
        channels: Default::default(),
        unselected: [false; 6],
    };
    if rows == ImuRows::Spool {
        for st in &mut mi.ing.st.imu {
            st.spool = true;
        }
    }
    let fed = feed(&mut mi)?;
    let MessageIngest { mut ing, mut acct, channels, .. } = mi;
    let (reports, writers, clock_summary) = finish_streams(&mut ing)?;
    acct.channels = channels.into_iter().flatten().map(|c| (c.topic.clone(), c)).collect();
    acct.settle();
    let manifest = write_dataset(ing, vec![acct], reports, writers, clock_summary, out_dir, started)?;
    staging.commit().map_err(IngestError::from)?;
    Ok((manifest, fed))
}
