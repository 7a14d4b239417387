//! Log sources: MCAP framing (damage-tolerant), message topics, the log writer, text formats.

pub mod mcap_read;
pub mod mcap_write;
pub mod metadata;
pub mod text;

use crate::schema::messages::{MessageKind, IMU_INCREMENT, NAV_STATE, TURNTABLE_ANGLE};
use crate::schema::tables::{TableDef, IMU_TABLE, REFERENCE_TABLE, TRUTH_TABLE, TURNTABLE_TABLE};
use serde::{Deserialize, Serialize};

/// `a` or `b` (either case), as configs and flags spell a system.
impl<'de> Deserialize<'de> for System {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        System::parse(&s).ok_or_else(|| serde::de::Error::custom(format!("system {s:?}: expected \"a\" or \"b\"")))
    }
}

impl std::fmt::Display for System {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.letter())
    }
}

/// One of the two RINS on board.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum System {
    A,
    B,
}

impl System {
    pub const ALL: [System; 2] = [System::A, System::B];
    /// Position in per-system pairs (A 0, B 1), the order of `ALL`.
    pub fn index(self) -> usize {
        match self {
            System::A => 0,
            System::B => 1,
        }
    }
    pub fn letter(self) -> &'static str {
        match self {
            System::A => "a",
            System::B => "b",
        }
    }
    pub fn parse(s: &str) -> Option<System> {
        match s {
            "a" | "A" => Some(System::A),
            "b" | "B" => Some(System::B),
            _ => None,
        }
    }
}

/// A logical stream: one topic in the log, one table in the dataset.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
pub enum Stream {
    Imu(System),
    Turntable(System),
    Reference,
    Truth,
}

impl Stream {
    pub const ALL: [Stream; 6] = [
        Stream::Imu(System::A),
        Stream::Imu(System::B),
        Stream::Turntable(System::A),
        Stream::Turntable(System::B),
        Stream::Reference,
        Stream::Truth,
    ];

    pub fn topic(self) -> &'static str {
        match self {
            Stream::Imu(System::A) => "/rins_a/imu",
            Stream::Imu(System::B) => "/rins_b/imu",
            Stream::Turntable(System::A) => "/rins_a/turntable",
            Stream::Turntable(System::B) => "/rins_b/turntable",
            Stream::Reference => "/reference/position",
            Stream::Truth => "/truth/nav",
        }
    }

    pub fn from_topic(topic: &str) -> Option<Stream> {
        Stream::ALL.into_iter().find(|s| s.topic() == topic)
    }

    /// File stem of the stream's table (`imu_a`, `reference`, ...).
    pub fn table_name(self) -> &'static str {
        match self {
            Stream::Imu(System::A) => "imu_a",
            Stream::Imu(System::B) => "imu_b",
            Stream::Turntable(System::A) => "turntable_a",
            Stream::Turntable(System::B) => "turntable_b",
            Stream::Reference => "reference",
            Stream::Truth => "truth",
        }
    }

    pub fn kind(self) -> MessageKind {
        match self {
            Stream::Imu(_) => IMU_INCREMENT,
            Stream::Turntable(_) => TURNTABLE_ANGLE,
            Stream::Reference | Stream::Truth => NAV_STATE,
        }
    }

    pub fn table(self) -> TableDef {
        match self {
            Stream::Imu(_) => IMU_TABLE,
            Stream::Turntable(_) => TURNTABLE_TABLE,
            Stream::Reference => REFERENCE_TABLE,
            Stream::Truth => TRUTH_TABLE,
        }
    }

    pub fn system(self) -> Option<System> {
        match self {
            Stream::Imu(s) | Stream::Turntable(s) => Some(s),
            _ => None,
        }
    }
}
