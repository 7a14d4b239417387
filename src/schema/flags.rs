//! The `qc_flags` bitmask carried by every decoded row. Flags annotate rows; they never remove them.

/// A sequence gap or time gap precedes this sample (samples are missing before it).
pub const GAP_BEFORE: u32 = 1 << 0;
/// The time step before this sample is inconsistent with the sequence counter / nominal rate
/// (a clock jump), or exceeds the time-jump limit.
pub const TIME_JUMP: u32 = 1 << 1;
/// This sample arrived out of sensor-time order in the log; ingest moved it into place.
pub const REORDERED: u32 = 1 << 2;
/// Same time stamp and sequence as the previous sample (a duplicate record); replay skips it.
pub const DUPLICATE: u32 = 1 << 3;
/// Same time stamp as the previous sample but different sequence or content.
pub const TIME_NOT_INCREASING: u32 = 1 << 4;
/// At least one value is NaN or infinite.
pub const NON_FINITE: u32 = 1 << 5;
/// At least one axis is at or beyond its configured saturation limit (or the IMU says so).
pub const SATURATED: u32 = 1 << 6;
/// At least one axis has repeated the same value for the stuck-run limit or longer.
pub const STUCK: u32 = 1 << 7;
/// The IMU or turntable marked this sample invalid in its own status word.
pub const SENSOR_INVALID: u32 = 1 << 8;
/// Turntable angle step inconsistent with the rate limit (encoder jump).
pub const TURNTABLE_JUMP: u32 = 1 << 9;
/// Turntable rate (measured or derived) above the configured limit.
pub const TURNTABLE_RATE_LIMIT: u32 = 1 << 10;
/// Recovered from a truncated or unclosed chunk whose CRC could not be checked.
pub const UNVERIFIED: u32 = 1 << 11;
/// A position or attitude value is outside its valid range (|lat| > 90°, …).
pub const OUT_OF_RANGE: u32 = 1 << 12;

/// (bit, name, meaning) for every flag; written into the metadata of every table.
pub const LEGEND: &[(u32, &str, &str)] = &[
    (0, "gap_before", "samples are missing before this one (sequence or time gap)"),
    (1, "time_jump", "time step inconsistent with the sequence counter or nominal rate, or above the jump limit"),
    (2, "reordered", "arrived out of sensor-time order; moved into place by ingest"),
    (3, "duplicate", "same t_ns and seq as the previous row; replay skips it"),
    (4, "time_not_increasing", "same t_ns as the previous row with different seq or content"),
    (5, "non_finite", "a value is NaN or infinite"),
    (6, "saturated", "an axis is at or beyond its saturation limit, or the sensor reports saturation"),
    (7, "stuck", "an axis repeated one value for the stuck-run limit or longer"),
    (8, "sensor_invalid", "the sensor marked the sample invalid"),
    (9, "turntable_jump", "turntable angle step inconsistent with the rate limit"),
    (10, "turntable_rate_limit", "turntable rate above the configured limit"),
    (11, "unverified", "recovered from a truncated or unclosed chunk; chunk CRC not checkable"),
    (12, "out_of_range", "a position or attitude value outside its valid range"),
];

/// Flags after which a row must not be used as navigation input without a decision.
pub const UNUSABLE: u32 = DUPLICATE | NON_FINITE;

/// Names of the flags set in `bits`.
pub fn names(bits: u32) -> Vec<&'static str> {
    LEGEND.iter().filter(|(b, _, _)| bits & (1 << b) != 0).map(|(_, n, _)| *n).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn legend_matches_constants() {
        let consts = [
            GAP_BEFORE,
            TIME_JUMP,
            REORDERED,
            DUPLICATE,
            TIME_NOT_INCREASING,
            NON_FINITE,
            SATURATED,
            STUCK,
            SENSOR_INVALID,
            TURNTABLE_JUMP,
            TURNTABLE_RATE_LIMIT,
            UNVERIFIED,
            OUT_OF_RANGE,
        ];
        assert_eq!(consts.len(), LEGEND.len());
        for (c, (bit, _, _)) in consts.iter().zip(LEGEND) {
            assert_eq!(*c, 1 << bit);
        }
        assert_eq!(names(DUPLICATE | STUCK), ["duplicate", "stuck"]);
    }
}
