//! Output table schemas, in one place. `schemas/tables.json` is the committed machine-readable
//! copy; integration tests check every written Parquet file against it.

use std::collections::HashMap;
use std::sync::Arc;

use arrow_schema::{DataType, Field, Schema, TimeUnit};
use serde::Serialize;

/// Version of the table layouts (bumped on any column change).
pub const TABLE_SCHEMA_VERSION: u32 = 1;

/// Column types used in our tables (a small, reader-friendly subset of Arrow).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ColType {
    Int64,
    UInt32,
    Float64,
    Utf8,
    /// TIMESTAMP(MICROS, UTC): Spark and DuckDB mishandle nanosecond UTC timestamps.
    TimestampUsUtc,
}

impl ColType {
    pub fn arrow(self) -> DataType {
        match self {
            ColType::Int64 => DataType::Int64,
            ColType::UInt32 => DataType::UInt32,
            ColType::Float64 => DataType::Float64,
            ColType::Utf8 => DataType::Utf8,
            ColType::TimestampUsUtc => DataType::Timestamp(TimeUnit::Microsecond, Some("UTC".into())),
        }
    }
}

#[derive(Debug, Clone, Copy, Serialize)]
pub struct Column {
    pub name: &'static str,
    #[serde(rename = "type")]
    pub ty: ColType,
    pub nullable: bool,
    pub unit: &'static str,
    pub frame: &'static str,
    pub description: &'static str,
}

const fn col(
    name: &'static str,
    ty: ColType,
    nullable: bool,
    unit: &'static str,
    frame: &'static str,
    description: &'static str,
) -> Column {
    Column { name, ty, nullable, unit, frame, description }
}

use ColType::*;

const T_NS: Column = col(
    "t_ns",
    Int64,
    false,
    "ns",
    "",
    "sensor time, ns since the epoch of the time scale in the `rinspipe` metadata (time_scale)",
);
const TIME_UTC: Column = col(
    "time_utc",
    TimestampUsUtc,
    true,
    "us",
    "",
    "t_ns converted to UTC with the leap-second table; null when the time scale has no absolute epoch",
);
const LOG_TIME: Column = col("log_time_ns", Int64, true, "ns", "", "MCAP log (receive) time; null for text inputs");
const SEQ: Column = col("seq", Int64, false, "", "", "sample counter as logged");
const QC_FLAGS: Column = col(
    "qc_flags",
    UInt32,
    false,
    "",
    "",
    "QC bitmask; legend in the `rinspipe` metadata (qc_flag_legend) and schemas/tables.md",
);

pub const IMU_COLUMNS: &[Column] = &[
    T_NS,
    TIME_UTC,
    LOG_TIME,
    SEQ,
    col("dtheta_x_rad", Float64, false, "rad", "imu_rfu", "angle increment over (t_prev, t_ns], IMU x (right)"),
    col("dtheta_y_rad", Float64, false, "rad", "imu_rfu", "angle increment, IMU y (forward)"),
    col("dtheta_z_rad", Float64, false, "rad", "imu_rfu", "angle increment, IMU z (up, turntable axis)"),
    col("dv_x_mps", Float64, false, "m/s", "imu_rfu", "velocity increment over (t_prev, t_ns], IMU x (right)"),
    col("dv_y_mps", Float64, false, "m/s", "imu_rfu", "velocity increment, IMU y (forward)"),
    col("dv_z_mps", Float64, false, "m/s", "imu_rfu", "velocity increment, IMU z (up)"),
    col(
        "status",
        UInt32,
        false,
        "",
        "",
        "IMU status bits as logged (bit0 invalid, bit1 gyro saturated, bit2 accel saturated)",
    ),
    QC_FLAGS,
];

pub const TURNTABLE_COLUMNS: &[Column] = &[
    T_NS,
    TIME_UTC,
    LOG_TIME,
    SEQ,
    col(
        "turntable_angle_rad",
        Float64,
        false,
        "rad",
        "body_from_imu_z",
        "encoder angle of the IMU about body z, continuous",
    ),
    col(
        "turntable_rate_radps",
        Float64,
        true,
        "rad/s",
        "body_from_imu_z",
        "measured turntable rate; null when not logged",
    ),
    col(
        "commanded_angle_rad",
        Float64,
        true,
        "rad",
        "body_from_imu_z",
        "commanded stop position; null when not logged",
    ),
    col(
        "status",
        UInt32,
        false,
        "",
        "",
        "turntable status bits as logged (bit0 moving, bit1 stopped, bit2 rate valid, bit3 commanded valid)",
    ),
    QC_FLAGS,
];

pub const NAV_STATE_COLUMNS: &[Column] = &[
    T_NS,
    TIME_UTC,
    LOG_TIME,
    SEQ,
    col("lat_deg", Float64, false, "deg", "wgs84", "geodetic latitude"),
    col("lon_deg", Float64, false, "deg", "wgs84", "longitude"),
    col("height_m", Float64, false, "m", "wgs84", "ellipsoidal height"),
    col("v_east_mps", Float64, true, "m/s", "enu", "velocity east; null when not logged"),
    col("v_north_mps", Float64, true, "m/s", "enu", "velocity north; null when not logged"),
    col("v_up_mps", Float64, true, "m/s", "enu", "velocity up; null when not logged"),
    col("roll_deg", Float64, true, "deg", "ship_body_rfu", "roll, right wing down positive; null when not logged"),
    col("pitch_deg", Float64, true, "deg", "ship_body_rfu", "pitch, nose up positive; null when not logged"),
    col(
        "heading_deg",
        Float64,
        true,
        "deg",
        "ship_body_rfu",
        "heading clockwise from true north; null when not logged",
    ),
    col("horizontal_std_m", Float64, true, "m", "", "1-sigma horizontal uncertainty; null when not logged"),
    col("vertical_std_m", Float64, true, "m", "", "1-sigma vertical uncertainty; null when not logged"),
    col("quality", UInt32, false, "", "", "fix quality code as logged (see NavState.msg)"),
    col("status", UInt32, false, "", "", "validity bits as logged"),
    QC_FLAGS,
];

pub const QC_EVENT_COLUMNS: &[Column] = &[
    col("stream", Utf8, false, "", "", "table the event belongs to (imu_a, turntable_b, ...) or `log`"),
    col("kind", Utf8, false, "", "", "event kind (sequence_gap, time_gap, time_jump, duplicate, reordered, non_finite, saturation, stuck, gravity_mismatch, turntable_jump, turntable_rate_limit, clock_offset, late_record)"),
    col("t_ns", Int64, true, "ns", "", "time of the first affected sample"),
    col("t_end_ns", Int64, true, "ns", "", "time of the last affected sample"),
    col("count", Int64, false, "", "", "samples affected (for gaps: samples missing)"),
    col("value", Float64, true, "", "", "kind-specific figure; its unit is in `value_unit`"),
    col("value_unit", Utf8, true, "", "", "unit of `value`"),
    col("detail", Utf8, false, "", "", "human-readable detail"),
];

pub const REJECTED_COLUMNS: &[Column] = &[
    col("source", Utf8, false, "", "", "input file path as given"),
    col("byte_offset", Int64, false, "bytes", "", "offset of the record in the file (for messages inside a chunk: offset of the chunk record)"),
    col("offset_in_chunk", Int64, true, "bytes", "", "offset of the message record inside the decompressed chunk; null outside chunks"),
    col("channel", Utf8, true, "", "", "topic, when known"),
    col("log_time_ns", Int64, true, "ns", "", "MCAP log time of the record, when known"),
    col("sequence", Int64, true, "", "", "MCAP message sequence, when known"),
    col("reason", Utf8, false, "", "", "reason code (short_message, long_message, bad_encapsulation, bad_sequence, unknown_channel, unknown_schema, unknown_encoding, late_beyond_reorder_window, parse_error, invalid_utf8, unterminated_last_line, time_out_of_range)"),
    col("detail", Utf8, false, "", "", "human-readable detail"),
];

/// A table: its canonical file stem and its columns.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct TableDef {
    pub name: &'static str,
    pub description: &'static str,
    /// Columns the rows are sorted by (ascending).
    pub sorted_by: &'static [&'static str],
    pub columns: &'static [Column],
}

pub const IMU_TABLE: TableDef = TableDef {
    name: "imu_{system}",
    description: "IMU increments of one system, one row per sample, sorted by sensor time",
    sorted_by: &["t_ns"],
    columns: IMU_COLUMNS,
};
pub const TURNTABLE_TABLE: TableDef = TableDef {
    name: "turntable_{system}",
    description: "turntable encoder samples of one system",
    sorted_by: &["t_ns"],
    columns: TURNTABLE_COLUMNS,
};
pub const REFERENCE_TABLE: TableDef = TableDef {
    name: "reference",
    description: "reference positions (GNSS at sea, survey), /reference/position",
    sorted_by: &["t_ns"],
    columns: NAV_STATE_COLUMNS,
};
pub const TRUTH_TABLE: TableDef = TableDef {
    name: "truth",
    description: "simulated truth of the ship reference point, /truth/nav",
    sorted_by: &["t_ns"],
    columns: NAV_STATE_COLUMNS,
};
pub const QC_EVENTS_TABLE: TableDef = TableDef {
    name: "qc_events",
    description: "QC events found by ingest, in the order found per stream",
    sorted_by: &[],
    columns: QC_EVENT_COLUMNS,
};
pub const REJECTED_TABLE: TableDef = TableDef {
    name: "rejected",
    description: "records that could not be decoded or placed, with where and why",
    sorted_by: &[],
    columns: REJECTED_COLUMNS,
};

pub const NAV_COLUMNS: &[Column] = &[
    col("t_ns", Int64, false, "ns", "", "time of the navigation solution, on the input dataset's time scale"),
    TIME_UTC,
    col("lat_deg", Float64, false, "deg", "wgs84", "geodetic latitude"),
    col("lon_deg", Float64, false, "deg", "wgs84", "longitude"),
    col("height_m", Float64, false, "m", "wgs84", "ellipsoidal height"),
    col("v_east_mps", Float64, false, "m/s", "enu", "velocity east"),
    col("v_north_mps", Float64, false, "m/s", "enu", "velocity north"),
    col("v_up_mps", Float64, false, "m/s", "enu", "velocity up"),
    col(
        "roll_deg",
        Float64,
        false,
        "deg",
        "imu_rfu",
        "roll of the mechanized frame, right wing down positive (aerospace ZYX Euler angles)",
    ),
    col("pitch_deg", Float64, false, "deg", "imu_rfu", "pitch, nose up positive"),
    col("heading_deg", Float64, false, "deg", "imu_rfu", "heading clockwise from true north, [0, 360)"),
    col("active_system", Utf8, false, "", "", "system whose increments were integrated up to this epoch: a, b, or a+b (averaged)"),
    col(
        "nav_flags",
        UInt32,
        false,
        "",
        "",
        "bit 0: neither system stationary (the usable one still for longer was used); bit 1: both averaged; bit 2: B had no data for the interval; bit 3: A had no data for the interval; bit 4: a change of source matched (fusion::splice); bit 5: samples missing before this row were bridged by holding the last rates (single mode); bit 6: the first row of a new segment, re-initialised from a fix after neither system had data (joint)",
    ),
];

pub const NAV_TABLE: TableDef = TableDef {
    name: "nav_{mode}",
    description: "navigation solution of a replay, at the configured output epochs",
    sorted_by: &["t_ns"],
    columns: NAV_COLUMNS,
};

pub const HANDOVER_COLUMNS: &[Column] = &[
    col("t_ns", Int64, false, "ns", "", "grid epoch (A's clock) from which the new system's increments are used"),
    col("from_system", Utf8, false, "", "", "system handing over (a or b)"),
    col("to_system", Utf8, false, "", "", "system taking over"),
    col("angle_from_rad", Float64, true, "rad", "body_from_imu_z", "encoder angle of the system handing over"),
    col("angle_to_rad", Float64, true, "rad", "body_from_imu_z", "encoder angle of the system taking over"),
    col(
        "fallback",
        UInt32,
        false,
        "",
        "",
        "1 when neither system was stationary and the one still for longer was taken",
    ),
    col("gap", UInt32, false, "", "", "1 when the system handing over had no data (a dropout or its end)"),
    col(
        "matched_z_arcsec",
        Float64,
        false,
        "arcsec",
        "body_rfu",
        "body-z angle removed at the change by the handover matching (0: no both-stationary window before it)",
    ),
    col("matched_x_arcsec", Float64, false, "arcsec", "body_rfu", "body-x angle removed at the change by the matching"),
    col("matched_y_arcsec", Float64, false, "arcsec", "body_rfu", "body-y angle removed at the change by the matching"),
];

pub const HANDOVERS_TABLE: TableDef = TableDef {
    name: "handovers",
    description: "every handover of a joint replay",
    sorted_by: &["t_ns"],
    columns: HANDOVER_COLUMNS,
};

/// Per second of a self-alignment window (`nav_<mode>.align.parquet`).
pub const ALIGN_COLUMNS: &[Column] = &[
    col("system", Utf8, false, "", "", "the system aligned (a or b; the joint mode's table has both)"),
    col("t_ns", Int64, false, "ns", "", "IMU sample time, on the dataset's time scale"),
    col("phase", Utf8, false, "", "", "coarse (the inertial-frame method accumulating) or fine (the Kalman filter)"),
    col("roll_deg", Float64, true, "deg", "imu_rfu", "roll of the IMU frame (fine phase; null in the coarse)"),
    col("pitch_deg", Float64, true, "deg", "imu_rfu", "pitch of the IMU frame"),
    col("heading_deg", Float64, true, "deg", "imu_rfu", "heading of the IMU frame, clockwise from true north"),
    col("sigma_tilt_east_arcsec", Float64, true, "arcsec", "enu", "filter 1σ of the tilt about east"),
    col("sigma_tilt_north_arcsec", Float64, true, "arcsec", "enu", "filter 1σ of the tilt about north"),
    col("sigma_heading_arcsec", Float64, true, "arcsec", "enu", "filter 1σ of the heading"),
    col("gyro_bias_x_deg_per_h", Float64, true, "deg/h", "imu_rfu", "estimated gyro bias, IMU x"),
    col("gyro_bias_y_deg_per_h", Float64, true, "deg/h", "imu_rfu", "estimated gyro bias, IMU y"),
    col("gyro_bias_z_deg_per_h", Float64, true, "deg/h", "imu_rfu", "estimated gyro bias, IMU z"),
    col("sigma_gyro_bias_x_deg_per_h", Float64, true, "deg/h", "imu_rfu", "its 1σ"),
    col("sigma_gyro_bias_y_deg_per_h", Float64, true, "deg/h", "imu_rfu", "its 1σ"),
    col("sigma_gyro_bias_z_deg_per_h", Float64, true, "deg/h", "imu_rfu", "its 1σ"),
    col("accel_bias_x_ug", Float64, true, "ug", "imu_rfu", "estimated accelerometer bias, IMU x"),
    col("accel_bias_y_ug", Float64, true, "ug", "imu_rfu", "estimated accelerometer bias, IMU y"),
    col("accel_bias_z_ug", Float64, true, "ug", "imu_rfu", "estimated accelerometer bias, IMU z"),
    col("v_east_mps", Float64, true, "m/s", "enu", "the filter's velocity of the IMU"),
    col("v_north_mps", Float64, true, "m/s", "enu", "north velocity"),
    col("v_up_mps", Float64, true, "m/s", "enu", "up velocity"),
    col("sigma_position_east_m", Float64, true, "m", "enu", "filter 1σ of the IMU's east position"),
    col("sigma_position_north_m", Float64, true, "m", "enu", "filter 1σ of the IMU's north position"),
];

pub const ALIGN_TABLE: TableDef = TableDef {
    name: "align",
    description: "a self-alignment window, once a second: attitude, biases and the filter's σ",
    sorted_by: &["system", "t_ns"],
    columns: ALIGN_COLUMNS,
};

const RUN: Column =
    col("run", Utf8, false, "", "", "run label (seed=N for a study, else the dataset's directory name)");
const MODE: Column = col("mode", Utf8, false, "", "", "replay mode (single-a, single-b, joint)");

pub const REPORT_TIMESERIES_COLUMNS: &[Column] = &[
    RUN,
    MODE,
    col("t_ns", Int64, false, "ns", "", "navigation epoch, on the dataset's time scale"),
    col("elapsed_s", Float64, false, "s", "", "time since the mode's first navigation epoch"),
    col("radial_err_nmi", Float64, false, "n mile", "enu", "horizontal position error (1 n mile = 1852 m)"),
    col("north_err_m", Float64, false, "m", "enu", "north position error, navigation minus reference"),
    col("east_err_m", Float64, false, "m", "enu", "east position error"),
    col("up_err_m", Float64, false, "m", "enu", "height error"),
    col("v_east_err_mps", Float64, true, "m/s", "enu", "east velocity error; null when the reference has no velocity"),
    col("v_north_err_mps", Float64, true, "m/s", "enu", "north velocity error"),
    col("v_up_err_mps", Float64, true, "m/s", "enu", "up velocity error"),
    col(
        "roll_err_arcsec",
        Float64,
        true,
        "arcsec",
        "ship_body_rfu",
        "roll error; null when the reference has no attitude",
    ),
    col("pitch_err_arcsec", Float64, true, "arcsec", "ship_body_rfu", "pitch error"),
    col("heading_err_arcmin", Float64, true, "arcmin", "ship_body_rfu", "heading error, wrapped to (-10800, 10800]"),
];

pub const REPORT_TIMESERIES_TABLE: TableDef = TableDef {
    name: "timeseries",
    description: "error time series of every mode of every run of a report",
    sorted_by: &[],
    columns: REPORT_TIMESERIES_COLUMNS,
};

pub const REPORT_SUMMARY_COLUMNS: &[Column] = &[
    RUN,
    MODE,
    col("epochs", Int64, false, "", "", "navigation epochs with a reference"),
    col(
        "epochs_without_reference",
        Int64,
        false,
        "",
        "",
        "navigation epochs outside the reference or in its outages (not evaluated)",
    ),
    col("duration_h", Float64, false, "h", "", "evaluated span"),
    col(
        "max_radial_nmi",
        Float64,
        false,
        "n mile",
        "enu",
        "maximum radial error over the run (n mile per run length; the paper's n mile/72 h for 72 h)",
    ),
    col("t_max_radial_h", Float64, false, "h", "", "elapsed time of the maximum"),
    col("radial_24h_nmi", Float64, true, "n mile", "enu", "radial error at 24 h; null when the run is shorter"),
    col("radial_48h_nmi", Float64, true, "n mile", "enu", "radial error at 48 h"),
    col("radial_72h_nmi", Float64, true, "n mile", "enu", "radial error at 72 h"),
    col("final_radial_nmi", Float64, false, "n mile", "enu", "radial error at the last epoch"),
    col(
        "drift_rate_nmi_per_h",
        Float64,
        false,
        "n mile/h",
        "enu",
        "least-squares slope of the radial error through the origin",
    ),
    col("lat_rmse_m", Float64, false, "m", "enu", "RMS north (latitude) error"),
    col("lon_rmse_m", Float64, false, "m", "enu", "RMS east (longitude) error"),
    col("cep50_nmi", Float64, false, "n mile", "enu", "median radial error over the run"),
    col(
        "heading_max_abs_arcmin",
        Float64,
        true,
        "arcmin",
        "ship_body_rfu",
        "largest absolute heading error; null without reference attitude",
    ),
    col("heading_rms_arcmin", Float64, true, "arcmin", "ship_body_rfu", "RMS heading error"),
    col("roll_rms_arcsec", Float64, true, "arcsec", "ship_body_rfu", "RMS roll error"),
    col("pitch_rms_arcsec", Float64, true, "arcsec", "ship_body_rfu", "RMS pitch error"),
    col(
        "improvement_ratio",
        Float64,
        true,
        "",
        "",
        "max radial error of the baseline mode (metadata baseline_mode) over this mode's, same run",
    ),
];

pub const REPORT_SUMMARY_TABLE: TableDef = TableDef {
    name: "summary",
    description: "summary figures per run and mode",
    sorted_by: &[],
    columns: REPORT_SUMMARY_COLUMNS,
};

pub const REPORT_WINDOWS_COLUMNS: &[Column] = &[
    RUN,
    MODE,
    col(
        "window_start_h",
        Float64,
        false,
        "h",
        "",
        "window start, elapsed time (windows are (start, start + window_h])",
    ),
    col("window_end_h", Float64, false, "h", "", "window end"),
    col("epochs", Int64, false, "", "", "epochs in the window"),
    col("max_radial_nmi", Float64, false, "n mile", "enu", "maximum radial error in the window"),
    col("cep50_nmi", Float64, false, "n mile", "enu", "median radial error in the window"),
    col("north_rmse_m", Float64, false, "m", "enu", "RMS north error in the window"),
    col("east_rmse_m", Float64, false, "m", "enu", "RMS east error in the window"),
    col(
        "heading_max_abs_arcmin",
        Float64,
        true,
        "arcmin",
        "ship_body_rfu",
        "largest absolute heading error in the window",
    ),
    col("heading_rms_arcmin", Float64, true, "arcmin", "ship_body_rfu", "RMS heading error in the window"),
];

pub const REPORT_WINDOWS_TABLE: TableDef = TableDef {
    name: "windows",
    description: "figures per run, mode and time window",
    sorted_by: &[],
    columns: REPORT_WINDOWS_COLUMNS,
};

/// The columns an ensemble and a sweep's sensitivity table share.
const METRIC: Column =
    col("metric", Utf8, false, "", "", "summary column the statistics are of (max_radial_nmi, radial_72h_nmi, ...)");
const MIN: Column = col("min", Float64, true, "", "", "smallest value");
const MAX: Column = col("max", Float64, true, "", "", "largest value");

pub const REPORT_ENSEMBLE_COLUMNS: &[Column] = &[
    MODE,
    METRIC,
    col("runs", Int64, false, "", "", "runs with a value"),
    col("mean", Float64, true, "", "", "mean over runs (unit of the metric)"),
    col("std", Float64, true, "", "", "sample standard deviation over runs (n - 1)"),
    col("p95", Float64, true, "", "", "95th percentile over runs (linear interpolation)"),
    col("cep50", Float64, true, "", "", "median over runs: for a radial error at a horizon, the ensemble CEP50"),
    MIN,
    MAX,
    col("improvement_ratio", Float64, true, "", "", "baseline mode's mean over this mode's mean"),
];

pub const REPORT_ENSEMBLE_TABLE: TableDef = TableDef {
    name: "ensemble",
    description: "statistics over the runs of a report, per mode and metric",
    sorted_by: &[],
    columns: REPORT_ENSEMBLE_COLUMNS,
};

pub const REPORT_ENSEMBLE_TIMESERIES_COLUMNS: &[Column] = &[
    MODE,
    col("elapsed_s", Float64, false, "s", "", "elapsed time (each run sampled at the ensemble period)"),
    col("runs", Int64, false, "", "", "runs with a value at this time"),
    col("radial_mean_nmi", Float64, false, "n mile", "enu", "mean radial error over runs"),
    col("radial_std_nmi", Float64, true, "n mile", "enu", "sample standard deviation; null for one run"),
    col("radial_min_nmi", Float64, false, "n mile", "enu", "smallest radial error"),
    col("radial_max_nmi", Float64, false, "n mile", "enu", "largest radial error"),
    col("radial_cep50_nmi", Float64, false, "n mile", "enu", "median radial error over runs (ensemble CEP50)"),
    col("radial_p95_nmi", Float64, false, "n mile", "enu", "95th percentile over runs"),
];

pub const REPORT_ENSEMBLE_TIMESERIES_TABLE: TableDef = TableDef {
    name: "ensemble_timeseries",
    description: "radial error statistics over the runs at each elapsed time",
    sorted_by: &[],
    columns: REPORT_ENSEMBLE_TIMESERIES_COLUMNS,
};

pub const REPORT_SENSITIVITY_COLUMNS: &[Column] = &[
    col("variant", Utf8, false, "", "", "the sweep's variant (its directory variant=<name>)"),
    col("values", Utf8, false, "", "", "the swept keys and their values in this variant, as JSON"),
    col(
        "x",
        Float64,
        true,
        "",
        "",
        "where the plots put the variant: the one swept key's value when it is a number, else its index",
    ),
    MODE,
    METRIC,
    col("runs", Int64, false, "", "", "seeds with a value"),
    col("mean", Float64, true, "", "", "mean over the seeds (unit of the metric)"),
    col("std", Float64, true, "", "", "sample standard deviation over the seeds (n - 1)"),
    MIN,
    MAX,
    col("improvement_ratio", Float64, true, "", "", "the variant's baseline-mode mean over this mode's mean"),
];

pub const REPORT_SENSITIVITY_TABLE: TableDef = TableDef {
    name: "sensitivity",
    description: "a sweep's ensemble statistics per variant, mode and metric",
    sorted_by: &[],
    columns: REPORT_SENSITIVITY_COLUMNS,
};

pub const ALL_TABLES: &[TableDef] = &[
    IMU_TABLE,
    TURNTABLE_TABLE,
    REFERENCE_TABLE,
    TRUTH_TABLE,
    QC_EVENTS_TABLE,
    REJECTED_TABLE,
    NAV_TABLE,
    HANDOVERS_TABLE,
    ALIGN_TABLE,
    REPORT_TIMESERIES_TABLE,
    REPORT_SUMMARY_TABLE,
    REPORT_WINDOWS_TABLE,
    REPORT_ENSEMBLE_TABLE,
    REPORT_ENSEMBLE_TIMESERIES_TABLE,
    REPORT_SENSITIVITY_TABLE,
];

impl TableDef {
    /// Arrow schema with units, frames and descriptions in field metadata.
    pub fn arrow_schema(&self) -> Arc<Schema> {
        let fields: Vec<Field> = self
            .columns
            .iter()
            .map(|c| {
                let mut md = HashMap::new();
                if !c.unit.is_empty() {
                    md.insert("unit".to_string(), c.unit.to_string());
                }
                if !c.frame.is_empty() {
                    md.insert("frame".to_string(), c.frame.to_string());
                }
                md.insert("description".to_string(), c.description.to_string());
                Field::new(c.name, c.ty.arrow(), c.nullable).with_metadata(md)
            })
            .collect();
        Arc::new(Schema::new(fields))
    }

    pub fn column_index(&self, name: &str) -> Option<usize> {
        self.columns.iter().position(|c| c.name == name)
    }
}

/// The machine-readable description of every table (the content of `schemas/tables.json`).
pub fn tables_json() -> serde_json::Value {
    serde_json::json!({
        "table_schema_version": TABLE_SCHEMA_VERSION,
        "qc_flags": super::flags::LEGEND.iter().map(|(bit, name, what)| serde_json::json!({"bit": bit, "name": name, "meaning": what})).collect::<Vec<_>>(),
        "tables": ALL_TABLES,
    })
}

/// `schemas/tables.md`: the human-readable form of the same definitions.
pub fn tables_markdown() -> String {
    let mut m = String::new();
    m.push_str("# rinspipe output tables\n\n");
    m.push_str("Generated from `src/schema/tables.rs` (a test keeps this file current; the machine-readable copy is\n");
    m.push_str("`tables.json`, which the tests check every written Parquet file against).\n\n");
    m.push_str(&format!("Table schema version: {TABLE_SCHEMA_VERSION}.\n\n"));
    m.push_str("Frames: `imu_rfu` is the IMU frame p (x right, y forward, z up; the turntable turns it about z);\n");
    m.push_str("`ship_body_rfu` the ship body frame; `enu` east-north-up; `wgs84` geodetic coordinates.\n");
    m.push_str("Heading is clockwise from true north. Time is integer ns (`t_ns`) on the time scale named in the\n");
    m.push_str("`rinspipe` metadata; `time_utc` is derived from it.\n\n");
    m.push_str("Every file carries one key-value metadata entry `rinspipe` (also as Arrow schema metadata) with\n");
    m.push_str("versioned JSON provenance: schema_version, producer, producer_version, stage, table, time_scale,\n");
    m.push_str("frames, units, qc_flag_legend, inputs (path, bytes, sha256), config (sha256, json), log_metadata,\n");
    m.push_str(
        "and qc (the stream's QC figures). Units and frames are also Arrow field metadata (`unit`, `frame`).\n\n",
    );
    m.push_str("## qc_flags\n\n| bit | name | meaning |\n|---|---|---|\n");
    for (bit, name, what) in super::flags::LEGEND {
        m.push_str(&format!("| {bit} | `{name}` | {what} |\n"));
    }
    for t in ALL_TABLES {
        m.push_str(&format!("\n## `{}.parquet`\n\n{}.", t.name, t.description));
        if !t.sorted_by.is_empty() {
            m.push_str(&format!(" Sorted by `{}`.", t.sorted_by.join("`, `")));
        }
        m.push_str("\n\n| column | type | nullable | unit | frame | description |\n|---|---|---|---|---|---|\n");
        for c in t.columns {
            let ty = serde_json::to_value(c.ty).ok().and_then(|v| v.as_str().map(str::to_string)).unwrap_or_default();
            m.push_str(&format!(
                "| `{}` | {} | {} | {} | {} | {} |\n",
                c.name,
                ty,
                if c.nullable { "yes" } else { "no" },
                c.unit,
                c.frame,
                c.description.replace('|', "\\|")
            ));
        }
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn committed_tables_md_is_current() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/schemas/tables.md");
        let want = tables_markdown();
        if std::env::var_os("RINSPIPE_UPDATE_SCHEMAS").is_some() {
            std::fs::write(path, &want).unwrap();
        }
        assert!(
            std::fs::read_to_string(path).unwrap_or_default() == want,
            "schemas/tables.md is stale; rerun with RINSPIPE_UPDATE_SCHEMAS=1"
        );
    }

    #[test]
    fn committed_tables_json_is_current() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/schemas/tables.json");
        let want = serde_json::to_string_pretty(&tables_json()).unwrap() + "\n";
        if std::env::var_os("RINSPIPE_UPDATE_SCHEMAS").is_some() {
            std::fs::write(path, &want).unwrap();
        }
        let got = std::fs::read_to_string(path).unwrap_or_default();
        assert!(
            got == want,
            "schemas/tables.json differs from the table definitions in src/schema/tables.rs; \
             review the change and rerun with RINSPIPE_UPDATE_SCHEMAS=1"
        );
    }

    #[test]
    fn column_names_are_unique_and_unit_suffixed() {
        for t in ALL_TABLES {
            let mut names: Vec<_> = t.columns.iter().map(|c| c.name).collect();
            names.sort();
            names.dedup();
            assert_eq!(names.len(), t.columns.len(), "{}", t.name);
            for c in t.columns {
                if matches!(c.unit, "rad" | "m/s" | "deg" | "m" | "ns" | "rad/s") {
                    let suffix = match c.unit {
                        "rad" => "_rad",
                        "m/s" => "_mps",
                        "deg" => "_deg",
                        "m" => "_m",
                        "ns" => "_ns",
                        _ => "_radps",
                    };
                    assert!(c.name.ends_with(suffix), "{} in {} lacks {suffix}", c.name, t.name);
                }
            }
        }
    }
}
