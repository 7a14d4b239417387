//! The replay modes: the one list every stage, config and flag refers to.

use crate::log::System;

/// A replay mode: one system's IMU alone, or the joint stationary-only splice of both.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Mode {
    SingleA,
    SingleB,
    Joint,
}

impl Mode {
    /// Every mode, in the paper's order of comparison.
    pub const ALL: [Mode; 3] = [Mode::SingleA, Mode::SingleB, Mode::Joint];
    /// The names, as a flag's help and an error list them.
    pub const NAMES: &'static str = "single-a, single-b, joint";

    pub fn name(self) -> &'static str {
        match self {
            Mode::SingleA => "single-a",
            Mode::SingleB => "single-b",
            Mode::Joint => "joint",
        }
    }

    pub fn parse(s: &str) -> Option<Mode> {
        Mode::ALL.into_iter().find(|m| m.name() == s)
    }

    /// The single mode of system `s`.
    pub fn single(s: System) -> Mode {
        match s {
            System::A => Mode::SingleA,
            System::B => Mode::SingleB,
        }
    }

    /// The system a single mode navigates on (None for joint).
    pub fn system(self) -> Option<System> {
        match self {
            Mode::SingleA => Some(System::A),
            Mode::SingleB => Some(System::B),
            Mode::Joint => None,
        }
    }

    /// The mode's nav table file name (`nav_<mode>.parquet`).
    pub fn nav_file(self) -> String {
        format!("nav_{}.parquet", self.name())
    }
}

impl std::fmt::Display for Mode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Mode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Mode::parse(s).ok_or_else(|| format!("unknown mode {s:?} ({})", Mode::NAMES))
    }
}

impl serde::Serialize for Mode {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

impl<'de> serde::Deserialize<'de> for Mode {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        s.parse().map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_an_unknown_one_lists_the_modes() {
        for m in Mode::ALL {
            assert_eq!(Mode::parse(m.name()), Some(m));
            assert_eq!(serde_json::to_string(&m).unwrap(), format!("\"{m}\""));
            assert_eq!(serde_json::from_str::<Mode>(&format!("\"{m}\"")).unwrap(), m);
            if let Some(s) = m.system() {
                assert_eq!(Mode::single(s), m);
            }
        }
        let e = "single-c".parse::<Mode>().unwrap_err();
        assert!(e.contains("single-c") && e.contains(Mode::NAMES), "{e}");
    }
}
