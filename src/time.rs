//! Time scales. Time is integer nanoseconds everywhere; `t_ns` counts from 1970-01-01 on the
//! log's declared scale. UTC conversion uses the IERS leap-second table.

use serde::{Deserialize, Serialize};

/// The time scale of `t_ns` values in a log.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum TimeScale {
    /// UTC, ns since 1970-01-01T00:00:00Z (POSIX count, leap seconds not counted).
    Utc,
    /// GPS time, ns since 1970-01-01 on the GPS scale (GPS = TAI − 19 s; GPS − UTC = 18 s since 2017).
    Gps,
    /// TAI, ns since 1970-01-01 on the TAI scale.
    Tai,
    /// A free-running clock with no absolute epoch (e.g. seconds since power-on).
    Relative,
    /// Not declared by the log.
    Unknown,
}

/// A scale's name in any case, as configs and logs spell it.
impl<'de> Deserialize<'de> for TimeScale {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        TimeScale::parse(&s).ok_or_else(|| {
            serde::de::Error::custom(format!("time scale {s:?}: expected utc, gps, tai, relative or unknown"))
        })
    }
}

impl std::fmt::Display for TimeScale {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl TimeScale {
    pub fn parse(s: &str) -> Option<TimeScale> {
        match s.to_ascii_lowercase().as_str() {
            "utc" => Some(TimeScale::Utc),
            "gps" => Some(TimeScale::Gps),
            "tai" => Some(TimeScale::Tai),
            "relative" => Some(TimeScale::Relative),
            "unknown" => Some(TimeScale::Unknown),
            _ => None,
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            TimeScale::Utc => "utc",
            TimeScale::Gps => "gps",
            TimeScale::Tai => "tai",
            TimeScale::Relative => "relative",
            TimeScale::Unknown => "unknown",
        }
    }

    /// UTC microseconds since the Unix epoch, or `None` when the scale has no absolute epoch.
    pub fn to_utc_us(self, t_ns: i64) -> Option<i64> {
        let utc_ns = match self {
            TimeScale::Utc => t_ns,
            TimeScale::Tai => t_ns - tai_minus_utc_s(t_ns) * 1_000_000_000,
            TimeScale::Gps => t_ns - (tai_minus_utc_s(t_ns) - GPS_TAI_OFFSET_S) * 1_000_000_000,
            TimeScale::Relative | TimeScale::Unknown => return None,
        };
        Some(utc_ns.div_euclid(1000))
    }
}

/// TAI − GPS = 19 s by definition of GPS time (IS-GPS-200, §3.3.4).
pub const GPS_TAI_OFFSET_S: i64 = 19;

/// TAI − UTC in seconds from the given UTC instant (Unix seconds) on.
/// Source: IERS Bulletin C (leap seconds 1972–2017; no leap second announced since, checked
/// against Bulletin C 70, 2025). Before 1972 the offset was not an integer; 10 s is used.
const LEAP_TABLE: &[(i64, i64)] = &[
    (63_072_000, 10),    // 1972-01-01
    (78_796_800, 11),    // 1972-07-01
    (94_694_400, 12),    // 1973-01-01
    (126_230_400, 13),   // 1974-01-01
    (157_766_400, 14),   // 1975-01-01
    (189_302_400, 15),   // 1976-01-01
    (220_924_800, 16),   // 1977-01-01
    (252_460_800, 17),   // 1978-01-01
    (283_996_800, 18),   // 1979-01-01
    (315_532_800, 19),   // 1980-01-01
    (362_793_600, 20),   // 1981-07-01
    (394_329_600, 21),   // 1982-07-01
    (425_865_600, 22),   // 1983-07-01
    (489_024_000, 23),   // 1985-07-01
    (567_993_600, 24),   // 1988-01-01
    (631_152_000, 25),   // 1990-01-01
    (662_688_000, 26),   // 1991-01-01
    (709_948_800, 27),   // 1992-07-01
    (741_484_800, 28),   // 1993-07-01
    (773_020_800, 29),   // 1994-07-01
    (820_454_400, 30),   // 1996-01-01
    (867_715_200, 31),   // 1997-07-01
    (915_148_800, 32),   // 1999-01-01
    (1_136_073_600, 33), // 2006-01-01
    (1_230_768_000, 34), // 2009-01-01
    (1_341_100_800, 35), // 2012-07-01
    (1_435_708_800, 36), // 2015-07-01
    (1_483_228_800, 37), // 2017-01-01
];

/// TAI − UTC (s) at an instant given on any of the scales (the ≤ 37 s difference between the
/// argument's scale and UTC only matters within seconds of a leap second).
pub fn tai_minus_utc_s(t_ns: i64) -> i64 {
    let s = t_ns.div_euclid(1_000_000_000);
    LEAP_TABLE.iter().rev().find(|(from, _)| s >= *from).map(|(_, d)| *d).unwrap_or(10)
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn gps_is_18_s_ahead_of_utc_since_2017() {
        let t = 1_700_000_000_000_000_000i64; // 2023-11-14
        assert_eq!(TimeScale::Gps.to_utc_us(t), Some((t - 18_000_000_000) / 1000));
        assert_eq!(TimeScale::Tai.to_utc_us(t), Some((t - 37_000_000_000) / 1000));
        assert_eq!(TimeScale::Utc.to_utc_us(t), Some(t / 1000));
        assert_eq!(TimeScale::Relative.to_utc_us(t), None);
        // GPS epoch 1980-01-06: GPS − UTC was 0 s.
        assert_eq!(TimeScale::Gps.to_utc_us(315_964_800_000_000_000), Some(315_964_800_000_000));
    }
}
