//! Record accounting: per input file and channel, seen = decoded + rejected + filtered, plus the
//! byte ranges that could not be framed.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::log::mcap_read::{DamagedRange, FileScan};

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChannelAccount {
    pub topic: String,
    pub schema_name: String,
    pub schema_encoding: String,
    pub message_encoding: String,
    /// Table the decoded rows went to, if any.
    pub table: Option<String>,
    pub seen: u64,
    pub decoded: u64,
    pub rejected: BTreeMap<String, u64>,
    pub filtered: BTreeMap<String, u64>,
    /// Count in the file's summary statistics, when the file has one.
    pub summary_count: Option<u64>,
    /// Messages known to be inside damaged byte ranges (never seen).
    pub lost_in_damaged_ranges: u64,
    /// Messages recovered from truncated/unclosed chunks (decoded, flagged unverified).
    pub recovered_unverified: u64,
}

impl ChannelAccount {
    pub fn rejected_total(&self) -> u64 {
        self.rejected.values().sum()
    }
    pub fn filtered_total(&self) -> u64 {
        self.filtered.values().sum()
    }
    /// seen = decoded + rejected + filtered.
    pub fn balanced(&self) -> bool {
        self.seen == self.decoded + self.rejected_total() + self.filtered_total()
    }
}

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FileAccount {
    pub path: String,
    pub format: String,
    pub bytes: u64,
    pub sha256: String,
    /// Keyed by topic (channel ids are per file; a topic is what users know).
    pub channels: BTreeMap<String, ChannelAccount>,
    pub damaged_ranges: Vec<DamagedRange>,
    pub damaged_bytes: u64,
    pub scan: Option<FileScan>,
    /// Each reason this file lost data unintentionally; empty when nothing was lost.
    pub losses: Vec<String>,
}

impl FileAccount {
    /// Derives the losses from the counts (call once the file is scanned).
    pub fn settle(&mut self) {
        self.losses.clear();
        self.damaged_bytes = self.damaged_ranges.iter().map(|d| d.end.saturating_sub(d.start)).sum();
        for d in &self.damaged_ranges {
            let lost: u64 = d.messages_lost.values().sum();
            self.losses.push(format!(
                "{}: bytes {}..{} ({}): {}{}",
                self.path,
                d.start,
                d.end,
                d.kind,
                d.detail,
                if lost > 0 { format!("; {lost} messages lost per the message index") } else { String::new() }
            ));
        }
        for (topic, c) in &self.channels {
            if c.rejected_total() > 0 {
                let reasons: Vec<String> = c.rejected.iter().map(|(r, n)| format!("{n} {r}")).collect();
                self.losses.push(format!(
                    "{}: channel {topic}: {} messages rejected ({})",
                    self.path,
                    c.rejected_total(),
                    reasons.join(", ")
                ));
            }
            if let Some(sc) = c.summary_count {
                if sc > c.seen {
                    self.losses.push(format!(
                        "{}: channel {topic}: the summary counts {sc} messages, {} were readable ({} missing)",
                        self.path,
                        c.seen,
                        sc - c.seen
                    ));
                }
            }
            if !c.balanced() {
                self.losses
                    .push(format!("{}: channel {topic}: accounting does not balance (internal error)", self.path));
            }
        }
    }
}
