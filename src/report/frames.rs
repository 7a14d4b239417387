//! The tabular side of the report: polars scans and aggregations, and the report tables.

use std::path::Path;

use arrow_array::RecordBatch;
use polars::prelude as pl;
use polars::prelude::{col, lit, IntoLazy};

use super::{ReportError, RunResult};
use crate::dataset::{TableOutput, TableWriter};
use crate::schema::tables::{
    TableDef, REPORT_ENSEMBLE_TABLE, REPORT_ENSEMBLE_TIMESERIES_TABLE, REPORT_SUMMARY_TABLE, REPORT_TIMESERIES_TABLE,
    REPORT_WINDOWS_TABLE,
};
use crate::stats::{ErrorSeries, NavColumns};

const NS_PER_H: i64 = 3_600_000_000_000;

fn input_err(path: &Path, e: impl std::fmt::Display) -> ReportError {
    ReportError::Input { path: path.display().to_string(), what: e.to_string() }
}

/// Scans a Parquet file lazily (only the named columns are read).
pub fn scan(path: &Path) -> Result<pl::LazyFrame, ReportError> {
    let s = path.to_str().ok_or_else(|| input_err(path, "path is not UTF-8"))?;
    pl::LazyFrame::scan_parquet(pl::PlRefPath::new(s), pl::ScanArgsParquet::default()).map_err(|e| input_err(path, e))
}

fn f64_column(df: &pl::DataFrame, name: &str, path: &Path) -> Result<Vec<f64>, ReportError> {
    let c = df.column(name).map_err(|e| input_err(path, e))?;
    let c = c.cast(&pl::DataType::Float64).map_err(|e| input_err(path, e))?;
    let ca = c.f64().map_err(|e| input_err(path, e))?;
    Ok(ca.iter().map(|v| v.unwrap_or(f64::NAN)).collect())
}

/// Position, velocity and attitude columns of a nav, truth or reference table (nulls → NaN).
pub fn load_nav_columns(path: &Path) -> Result<NavColumns, ReportError> {
    let names = [
        "t_ns",
        "lat_deg",
        "lon_deg",
        "height_m",
        "v_east_mps",
        "v_north_mps",
        "v_up_mps",
        "roll_deg",
        "pitch_deg",
        "heading_deg",
    ];
    let df = scan(path)?
        .select(names.iter().map(|n| col(*n)).collect::<Vec<_>>())
        .collect()
        .map_err(|e| input_err(path, format!("{e} (expected the columns of a nav or reference table)")))?;
    let t = df.column("t_ns").map_err(|e| input_err(path, e))?;
    let t = t.i64().map_err(|e| input_err(path, e))?;
    if t.null_count() > 0 {
        return Err(input_err(path, "t_ns has nulls"));
    }
    Ok(NavColumns {
        t_ns: t.into_no_null_iter().collect(),
        lat_deg: f64_column(&df, "lat_deg", path)?,
        lon_deg: f64_column(&df, "lon_deg", path)?,
        height_m: f64_column(&df, "height_m", path)?,
        v_enu_mps: [
            f64_column(&df, "v_east_mps", path)?,
            f64_column(&df, "v_north_mps", path)?,
            f64_column(&df, "v_up_mps", path)?,
        ],
        roll_deg: f64_column(&df, "roll_deg", path)?,
        pitch_deg: f64_column(&df, "pitch_deg", path)?,
        heading_deg: f64_column(&df, "heading_deg", path)?,
    })
}

/// Turntable angle (deg) against time (s from `t0_ns`) over `[t0_ns, t0_ns + span_s]`: a
/// predicate push-down scan, so a 72 h table costs only the row groups in the span.
pub fn load_turntable(path: &Path, t0_ns: i64, span_s: f64) -> Result<Vec<(f64, f64)>, ReportError> {
    let t1 = t0_ns + (span_s * 1e9) as i64;
    let df = scan(path)?
        .filter(col("t_ns").gt_eq(lit(t0_ns)).and(col("t_ns").lt_eq(lit(t1))))
        .select([col("t_ns"), col("turntable_angle_rad")])
        .collect()
        .map_err(|e| input_err(path, e))?;
    let t = df.column("t_ns").and_then(|c| c.i64().cloned()).map_err(|e| input_err(path, e))?;
    let a = f64_column(&df, "turntable_angle_rad", path)?;
    Ok(t.into_no_null_iter().zip(a).map(|(t, a)| ((t - t0_ns) as f64 * 1e-9, a.to_degrees())).collect())
}

/// Handover times (s from `t0_ns`) of a joint nav table's `<stem>.handovers.parquet`.
pub fn load_handovers(path: &Path, t0_ns: i64, span_s: f64) -> Result<Vec<f64>, ReportError> {
    let t1 = t0_ns + (span_s * 1e9) as i64;
    let df = scan(path)?
        .filter(col("t_ns").lt_eq(lit(t1)))
        .select([col("t_ns")])
        .collect()
        .map_err(|e| input_err(path, e))?;
    let t = df.column("t_ns").and_then(|c| c.i64().cloned()).map_err(|e| input_err(path, e))?;
    Ok(t.into_no_null_iter().map(|t| (t - t0_ns) as f64 * 1e-9).collect())
}

use crate::dataset::columns::{f64s, f64s_or_null as f64n, i64s, opt_finite as opt, strs};

pub(super) fn batch(def: &TableDef, cols: Vec<crate::dataset::columns::Named>) -> Result<RecordBatch, ReportError> {
    crate::dataset::columns::batch(def, cols)
        .map_err(|e| ReportError::Input { path: def.name.to_string(), what: format!("building the table: {e}") })
}

/// The error time series of all runs and modes, streamed to one table.
pub struct TimeseriesWriter {
    w: TableWriter,
}

impl TimeseriesWriter {
    pub fn create(path: &Path) -> Result<Self, ReportError> {
        Ok(Self { w: TableWriter::create(path, &REPORT_TIMESERIES_TABLE, "timeseries")? })
    }

    pub fn push(&mut self, run: &str, mode: &str, e: &ErrorSeries) -> Result<(), ReportError> {
        let n = e.t_ns.len();
        let b = batch(
            &REPORT_TIMESERIES_TABLE,
            vec![
                ("run", strs(std::iter::repeat_n(run, n))),
                ("mode", strs(std::iter::repeat_n(mode, n))),
                ("t_ns", i64s(e.t_ns.iter().copied())),
                ("elapsed_s", f64s(e.elapsed_s.iter().copied())),
                ("radial_err_nmi", f64s(e.radial_nmi.iter().copied())),
                ("north_err_m", f64s(e.north_m.iter().copied())),
                ("east_err_m", f64s(e.east_m.iter().copied())),
                ("up_err_m", f64s(e.up_m.iter().copied())),
                ("v_east_err_mps", f64n(e.v_err_enu_mps[0].iter().copied())),
                ("v_north_err_mps", f64n(e.v_err_enu_mps[1].iter().copied())),
                ("v_up_err_mps", f64n(e.v_err_enu_mps[2].iter().copied())),
                ("roll_err_arcsec", f64n(e.roll_err_arcsec.iter().copied())),
                ("pitch_err_arcsec", f64n(e.pitch_err_arcsec.iter().copied())),
                ("heading_err_arcmin", f64n(e.heading_err_arcmin.iter().copied())),
            ],
        )?;
        self.w.write(b)?;
        Ok(())
    }

    pub fn finish(self, provenance: String) -> Result<TableOutput, ReportError> {
        Ok(self.w.finish(provenance)?)
    }
}

/// One row of the windows table.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct WindowRow {
    pub run: String,
    pub mode: String,
    pub start_h: f64,
    pub end_h: f64,
    pub epochs: i64,
    pub max_radial_nmi: f64,
    pub cep50_nmi: f64,
    pub north_rmse_m: f64,
    pub east_rmse_m: f64,
    pub heading_max_abs_arcmin: Option<f64>,
    pub heading_rms_arcmin: Option<f64>,
}

fn get_f64(df: &pl::DataFrame, name: &str) -> Result<Vec<Option<f64>>, ReportError> {
    let c = df.column(name)?.cast(&pl::DataType::Float64)?;
    Ok(c.f64()?.iter().map(|v| v.filter(|x| x.is_finite())).collect())
}

fn get_i64(df: &pl::DataFrame, name: &str) -> Result<Vec<i64>, ReportError> {
    let c = df.column(name)?.cast(&pl::DataType::Int64)?;
    Ok(c.i64()?.iter().map(|v| v.unwrap_or(0)).collect())
}

fn rms_expr(name: &str) -> pl::Expr {
    col(name).pow(2).mean().sqrt()
}

/// Figures per window of `window_h` hours over one error series: windows (k·w, (k+1)·w] of
/// elapsed time (the initial epoch, whose error is zero by construction, opens no window),
/// with polars' dynamic group-by over the integer elapsed-ns index.
pub fn windows(run: &str, mode: &str, e: &ErrorSeries, window_h: f64) -> Result<Vec<WindowRow>, ReportError> {
    // Windows count from the nav's first epoch, as `elapsed_s` does (the first epoch with a
    // reference may be later); the offset is small, so rounding it is exact.
    let nav_t0 = match (e.t_ns.first(), e.elapsed_s.first()) {
        (Some(t), Some(el)) => t - (el * 1e9).round() as i64,
        _ => 0,
    };
    let elapsed_ns: Vec<i64> = e.t_ns.iter().map(|t| t - nav_t0).collect();
    let heading: Vec<Option<f64>> = e.heading_err_arcmin.iter().map(|x| x.is_finite().then_some(*x)).collect();
    let df = pl::DataFrame::new(
        elapsed_ns.len(),
        vec![
            pl::Column::new("elapsed_ns".into(), elapsed_ns),
            pl::Column::new("radial".into(), e.radial_nmi.clone()),
            pl::Column::new("north".into(), e.north_m.clone()),
            pl::Column::new("east".into(), e.east_m.clone()),
            pl::Column::new("heading".into(), heading),
        ],
    )?;
    let w_ns = ((window_h * NS_PER_H as f64).round() as i64).max(1);
    let every = pl::Duration::parse(&format!("{w_ns}i"));
    let opts = pl::DynamicGroupOptions {
        every,
        period: every,
        offset: pl::Duration::parse("0i"),
        closed_window: pl::ClosedWindow::Right,
        label: pl::Label::Left,
        ..Default::default()
    };
    let out = df
        .lazy()
        .filter(col("elapsed_ns").gt(lit(0i64)))
        .group_by_dynamic(col("elapsed_ns"), [], opts)
        .agg([
            col("radial").count().alias("epochs"),
            col("radial").max().alias("max_radial"),
            col("radial").quantile(lit(0.5), pl::QuantileMethod::Linear).alias("cep50"),
            rms_expr("north").alias("north_rmse"),
            rms_expr("east").alias("east_rmse"),
            col("heading").abs().max().alias("heading_max"),
            rms_expr("heading").alias("heading_rms"),
        ])
        .sort(["elapsed_ns"], Default::default())
        .collect()?;
    let start = get_i64(&out, "elapsed_ns")?;
    let epochs = get_i64(&out, "epochs")?;
    let (mx, c50, nr, er, hm, hr) = (
        get_f64(&out, "max_radial")?,
        get_f64(&out, "cep50")?,
        get_f64(&out, "north_rmse")?,
        get_f64(&out, "east_rmse")?,
        get_f64(&out, "heading_max")?,
        get_f64(&out, "heading_rms")?,
    );
    Ok((0..out.height())
        .map(|i| WindowRow {
            run: run.to_string(),
            mode: mode.to_string(),
            start_h: start[i] as f64 / NS_PER_H as f64,
            end_h: (start[i] + w_ns) as f64 / NS_PER_H as f64,
            epochs: epochs[i],
            max_radial_nmi: mx[i].unwrap_or(f64::NAN),
            cep50_nmi: c50[i].unwrap_or(f64::NAN),
            north_rmse_m: nr[i].unwrap_or(f64::NAN),
            east_rmse_m: er[i].unwrap_or(f64::NAN),
            heading_max_abs_arcmin: hm[i],
            heading_rms_arcmin: hr[i],
        })
        .collect())
}

pub fn write_summary(
    path: &Path,
    runs: &[RunResult],
    _baseline: &str,
    prov: String,
) -> Result<TableOutput, ReportError> {
    let rows: Vec<(&str, &super::ModeResult)> =
        runs.iter().flat_map(|r| r.modes.iter().map(move |m| (r.label.as_str(), m))).collect();
    let s = |f: fn(&super::ModeResult) -> f64| f64s(rows.iter().map(|(_, m)| f(m)));
    let o = |f: fn(&super::ModeResult) -> Option<f64>| opt(rows.iter().map(|(_, m)| f(m)));
    let b = batch(
        &REPORT_SUMMARY_TABLE,
        vec![
            ("run", strs(rows.iter().map(|(r, _)| *r))),
            ("mode", strs(rows.iter().map(|(_, m)| m.mode.as_str()))),
            ("epochs", i64s(rows.iter().map(|(_, m)| m.summary.epochs as i64))),
            ("epochs_without_reference", i64s(rows.iter().map(|(_, m)| m.epochs_without_reference as i64))),
            ("duration_h", s(|m| m.summary.duration_h)),
            ("max_radial_nmi", s(|m| m.summary.max_radial_nmi)),
            ("t_max_radial_h", s(|m| m.summary.t_max_radial_h)),
            ("radial_24h_nmi", o(|m| m.summary.radial_at_nmi[0])),
            ("radial_48h_nmi", o(|m| m.summary.radial_at_nmi[1])),
            ("radial_72h_nmi", o(|m| m.summary.radial_at_nmi[2])),
            ("final_radial_nmi", s(|m| m.summary.final_radial_nmi)),
            ("drift_rate_nmi_per_h", s(|m| m.summary.drift_rate_nmi_per_h)),
            ("lat_rmse_m", s(|m| m.summary.lat_rmse_m)),
            ("lon_rmse_m", s(|m| m.summary.lon_rmse_m)),
            ("cep50_nmi", s(|m| m.summary.cep50_nmi)),
            ("heading_max_abs_arcmin", o(|m| m.summary.heading_max_abs_arcmin)),
            ("heading_rms_arcmin", o(|m| m.summary.heading_rms_arcmin)),
            ("roll_rms_arcsec", o(|m| m.summary.roll_rms_arcsec)),
            ("pitch_rms_arcsec", o(|m| m.summary.pitch_rms_arcsec)),
            ("improvement_ratio", o(|m| m.improvement)),
        ],
    )?;
    let mut w = TableWriter::create(path, &REPORT_SUMMARY_TABLE, "summary")?;
    w.write(b)?;
    Ok(w.finish(prov)?)
}

pub fn write_windows(path: &Path, rows: &[WindowRow], prov: String) -> Result<TableOutput, ReportError> {
    let b = batch(
        &REPORT_WINDOWS_TABLE,
        vec![
            ("run", strs(rows.iter().map(|r| r.run.as_str()))),
            ("mode", strs(rows.iter().map(|r| r.mode.as_str()))),
            ("window_start_h", f64s(rows.iter().map(|r| r.start_h))),
            ("window_end_h", f64s(rows.iter().map(|r| r.end_h))),
            ("epochs", i64s(rows.iter().map(|r| r.epochs))),
            ("max_radial_nmi", f64s(rows.iter().map(|r| r.max_radial_nmi))),
            ("cep50_nmi", f64s(rows.iter().map(|r| r.cep50_nmi))),
            ("north_rmse_m", f64s(rows.iter().map(|r| r.north_rmse_m))),
            ("east_rmse_m", f64s(rows.iter().map(|r| r.east_rmse_m))),
            ("heading_max_abs_arcmin", opt(rows.iter().map(|r| r.heading_max_abs_arcmin))),
            ("heading_rms_arcmin", opt(rows.iter().map(|r| r.heading_rms_arcmin))),
        ],
    )?;
    let mut w = TableWriter::create(path, &REPORT_WINDOWS_TABLE, "windows")?;
    w.write(b)?;
    Ok(w.finish(prov)?)
}

/// One row of the ensemble table.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct EnsembleRow {
    pub mode: String,
    pub metric: String,
    pub runs: i64,
    pub mean: Option<f64>,
    pub std: Option<f64>,
    pub p95: Option<f64>,
    pub cep50: Option<f64>,
    pub min: Option<f64>,
    pub max: Option<f64>,
    pub improvement: Option<f64>,
}

/// The summary metrics the ensemble table covers.
pub const ENSEMBLE_METRICS: [&str; 7] = [
    "max_radial_nmi",
    "radial_24h_nmi",
    "radial_48h_nmi",
    "radial_72h_nmi",
    "final_radial_nmi",
    "drift_rate_nmi_per_h",
    "heading_max_abs_arcmin",
];

fn metric_of(m: &super::ModeResult, metric: &str) -> Option<f64> {
    let s = &m.summary;
    match metric {
        "max_radial_nmi" => Some(s.max_radial_nmi),
        "radial_24h_nmi" => s.radial_at_nmi[0],
        "radial_48h_nmi" => s.radial_at_nmi[1],
        "radial_72h_nmi" => s.radial_at_nmi[2],
        "final_radial_nmi" => Some(s.final_radial_nmi),
        "drift_rate_nmi_per_h" => Some(s.drift_rate_nmi_per_h),
        "heading_max_abs_arcmin" => s.heading_max_abs_arcmin,
        _ => None,
    }
}

/// Per-group statistics of one value column, the ensemble tables' columns.
struct GroupStats {
    runs: Vec<i64>,
    mean: Vec<Option<f64>>,
    std: Vec<Option<f64>>,
    p95: Vec<Option<f64>>,
    cep50: Vec<Option<f64>>,
    min: Vec<Option<f64>>,
    max: Vec<Option<f64>>,
}

/// Groups `df` by two key columns (sorted by them) and takes the count, mean, σ (n − 1), p95
/// (linear), median (the ensemble CEP50), min and max of `value` (nulls left out); returns the
/// grouped frame (for its key columns) and the statistics.
fn group_stats(df: pl::DataFrame, keys: [&str; 2], value: &str) -> Result<(pl::DataFrame, GroupStats), ReportError> {
    let out = df
        .lazy()
        .filter(col(value).is_not_null())
        .group_by([col(keys[0]), col(keys[1])])
        .agg([
            col(value).count().alias("runs"),
            col(value).mean().alias("mean"),
            col(value).std(1).alias("std"),
            col(value).quantile(lit(0.95), pl::QuantileMethod::Linear).alias("p95"),
            col(value).median().alias("cep50"),
            col(value).min().alias("min"),
            col(value).max().alias("max"),
        ])
        .sort(keys, Default::default())
        .collect()?;
    let st = GroupStats {
        runs: get_i64(&out, "runs")?,
        mean: get_f64(&out, "mean")?,
        std: get_f64(&out, "std")?,
        p95: get_f64(&out, "p95")?,
        cep50: get_f64(&out, "cep50")?,
        min: get_f64(&out, "min")?,
        max: get_f64(&out, "max")?,
    };
    Ok((out, st))
}

/// Statistics over runs per mode and metric: a long (mode, metric, value) frame grouped by
/// polars; the improvement ratio is the baseline's mean over the mode's mean, per metric.
pub fn ensemble(runs: &[RunResult], baseline: &str) -> Result<Vec<EnsembleRow>, ReportError> {
    let (mut modes, mut metrics, mut values): (Vec<String>, Vec<String>, Vec<Option<f64>>) = Default::default();
    for r in runs {
        for m in &r.modes {
            for metric in ENSEMBLE_METRICS {
                modes.push(m.mode.clone());
                metrics.push(metric.to_string());
                values.push(metric_of(m, metric));
            }
        }
    }
    let df = pl::DataFrame::new(
        modes.len(),
        vec![
            pl::Column::new("mode".into(), modes),
            pl::Column::new("metric".into(), metrics),
            pl::Column::new("value".into(), values),
        ],
    )?;
    let (out, st) = group_stats(df, ["mode", "metric"], "value")?;
    let strs_of = |name: &str| -> Result<Vec<String>, ReportError> {
        Ok(out.column(name)?.str()?.iter().map(|s| s.unwrap_or("").to_string()).collect())
    };
    let (mode, metric) = (strs_of("mode")?, strs_of("metric")?);
    let mut rows: Vec<EnsembleRow> = (0..out.height())
        .map(|i| EnsembleRow {
            mode: mode[i].clone(),
            metric: metric[i].clone(),
            runs: st.runs[i],
            mean: st.mean[i],
            std: st.std[i],
            p95: st.p95[i],
            cep50: st.cep50[i],
            min: st.min[i],
            max: st.max[i],
            improvement: None,
        })
        .collect();
    let base: Vec<(String, f64)> =
        rows.iter().filter(|r| r.mode == baseline).filter_map(|r| r.mean.map(|m| (r.metric.clone(), m))).collect();
    for r in &mut rows {
        r.improvement =
            base.iter().find(|(m, _)| *m == r.metric).and_then(|(_, b)| r.mean.filter(|m| *m > 0.0).map(|m| b / m));
    }
    Ok(rows)
}

pub fn write_ensemble(path: &Path, rows: &[EnsembleRow], prov: String) -> Result<TableOutput, ReportError> {
    let b = batch(
        &REPORT_ENSEMBLE_TABLE,
        vec![
            ("mode", strs(rows.iter().map(|r| r.mode.as_str()))),
            ("metric", strs(rows.iter().map(|r| r.metric.as_str()))),
            ("runs", i64s(rows.iter().map(|r| r.runs))),
            ("mean", opt(rows.iter().map(|r| r.mean))),
            ("std", opt(rows.iter().map(|r| r.std))),
            ("p95", opt(rows.iter().map(|r| r.p95))),
            ("cep50", opt(rows.iter().map(|r| r.cep50))),
            ("min", opt(rows.iter().map(|r| r.min))),
            ("max", opt(rows.iter().map(|r| r.max))),
            ("improvement_ratio", opt(rows.iter().map(|r| r.improvement))),
        ],
    )?;
    let mut w = TableWriter::create(path, &REPORT_ENSEMBLE_TABLE, "ensemble")?;
    w.write(b)?;
    Ok(w.finish(prov)?)
}

/// Each run's radial error sampled at a common period (the epoch nearest each multiple, within
/// half an output period), for the ensemble series and plots.
#[derive(Debug, Default)]
pub struct SampledRadial {
    pub run: Vec<String>,
    pub mode: Vec<String>,
    pub elapsed_s: Vec<f64>,
    pub radial_nmi: Vec<f64>,
}

impl SampledRadial {
    pub fn push(&mut self, run: &str, mode: &str, e: &ErrorSeries, period_s: f64) {
        let mut next = 0.0f64;
        for (s, r) in e.elapsed_s.iter().zip(&e.radial_nmi) {
            if *s + 1e-6 >= next {
                let k = (*s / period_s).round();
                if (s - k * period_s).abs() < 0.5 * period_s.min(1.0) + 1e-6 {
                    self.run.push(run.to_string());
                    self.mode.push(mode.to_string());
                    self.elapsed_s.push(k * period_s);
                    self.radial_nmi.push(*r);
                    next = (k + 1.0) * period_s - 0.5 * period_s.min(1.0);
                }
            }
        }
    }
}

/// Ensemble statistics of the sampled radial error per mode and elapsed time.
#[derive(Debug, Clone)]
pub struct BandRow {
    pub mode: String,
    pub elapsed_s: f64,
    pub mean: f64,
    pub min: f64,
    pub max: f64,
    pub cep50: f64,
}

pub fn ensemble_timeseries(
    path: &Path,
    s: &SampledRadial,
    prov: String,
) -> Result<(TableOutput, Vec<BandRow>), ReportError> {
    let df = pl::DataFrame::new(
        s.mode.len(),
        vec![
            pl::Column::new("mode".into(), s.mode.clone()),
            pl::Column::new("elapsed_s".into(), s.elapsed_s.clone()),
            pl::Column::new("radial".into(), s.radial_nmi.clone()),
        ],
    )?;
    let (out, st) = group_stats(df, ["mode", "elapsed_s"], "radial")?;
    let mode: Vec<String> = out.column("mode")?.str()?.iter().map(|s| s.unwrap_or("").to_string()).collect();
    let el = get_f64(&out, "elapsed_s")?;
    let u = |v: &[Option<f64>]| v.iter().map(|x| x.unwrap_or(f64::NAN)).collect::<Vec<_>>();
    let b = batch(
        &REPORT_ENSEMBLE_TIMESERIES_TABLE,
        vec![
            ("mode", strs(mode.iter().map(|s| s.as_str()))),
            ("elapsed_s", f64s(u(&el))),
            ("runs", i64s(st.runs.iter().copied())),
            ("radial_mean_nmi", f64s(u(&st.mean))),
            ("radial_std_nmi", opt(st.std.iter().copied())),
            ("radial_min_nmi", f64s(u(&st.min))),
            ("radial_max_nmi", f64s(u(&st.max))),
            ("radial_cep50_nmi", f64s(u(&st.cep50))),
            ("radial_p95_nmi", f64s(u(&st.p95))),
        ],
    )?;
    let mut w = TableWriter::create(path, &REPORT_ENSEMBLE_TIMESERIES_TABLE, "ensemble_timeseries")?;
    w.write(b)?;
    let t = w.finish(prov)?;
    let band = (0..out.height())
        .map(|i| BandRow {
            mode: mode[i].clone(),
            elapsed_s: el[i].unwrap_or(f64::NAN),
            mean: st.mean[i].unwrap_or(f64::NAN),
            min: st.min[i].unwrap_or(f64::NAN),
            max: st.max[i].unwrap_or(f64::NAN),
            cep50: st.cep50[i].unwrap_or(f64::NAN),
        })
        .collect();
    Ok((t, band))
}

/// Mean of the radial error of one mode over the runs (for tests and the markdown).
pub fn mean_of(rows: &[EnsembleRow], mode: &str, metric: &str) -> Option<(f64, f64)> {
    rows.iter().find(|r| r.mode == mode && r.metric == metric).and_then(|r| Some((r.mean?, r.std.unwrap_or(0.0))))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::{ModeResult, RunResult};
    use crate::stats::{self, Summary};

    /// 72 h at 60 s epochs, radial error growing 0.01 n mile/h, heading error = elapsed h (′).
    fn drift() -> ErrorSeries {
        let t: Vec<f64> = (0..=72 * 60).map(|k| k as f64 * 60.0).collect();
        let n = t.len();
        ErrorSeries {
            t_ns: t.iter().map(|s| 1_000_000_000_000 + (s * 1e9) as i64).collect(),
            elapsed_s: t.clone(),
            north_m: t.iter().map(|s| 0.01 * s / 3600.0 * 1852.0).collect(),
            east_m: vec![0.0; n],
            up_m: vec![0.0; n],
            radial_nmi: t.iter().map(|s| 0.01 * s / 3600.0).collect(),
            v_err_enu_mps: [vec![0.0; n], vec![0.0; n], vec![0.0; n]],
            roll_err_arcsec: vec![f64::NAN; n],
            pitch_err_arcsec: vec![f64::NAN; n],
            heading_err_arcmin: t.iter().map(|s| -s / 3600.0).collect(),
            epochs_without_reference: 0,
        }
    }

    #[test]
    fn day_windows_are_right_closed_and_match_direct_statistics() {
        let e = drift();
        let w = windows("r", "joint", &e, 24.0).unwrap();
        assert_eq!(w.len(), 3);
        for (k, row) in w.iter().enumerate() {
            assert_eq!((row.start_h, row.end_h), (24.0 * k as f64, 24.0 * (k + 1) as f64));
            assert_eq!(row.epochs, 1440, "(start, end]: the 72 h epoch is in the last day");
            let lo = 1 + 1440 * k;
            let slice = &e.radial_nmi[lo..lo + 1440];
            assert!((row.max_radial_nmi - 0.24 * (k + 1) as f64).abs() < 1e-12);
            assert!((row.cep50_nmi - stats::quantile(slice, 0.5).unwrap()).abs() < 1e-12);
            let ms = e.north_m[lo..lo + 1440].iter().map(|x| x * x).sum::<f64>() / 1440.0;
            assert!((row.north_rmse_m - ms.sqrt()).abs() < 1e-9);
            assert!((row.heading_max_abs_arcmin.unwrap() - 24.0 * (k + 1) as f64).abs() < 1e-9);
        }
        assert_eq!(windows("r", "joint", &e, 7.0).unwrap().len(), 11, "72/7 → 10 full windows + 1 partial");
    }

    #[test]
    fn windows_count_from_the_nav_start_when_the_reference_starts_later() {
        // The reference begins 30 h into the nav: its first epochs fall in the second day.
        let mut e = drift();
        let skip = 30 * 60;
        for v in [&mut e.elapsed_s, &mut e.radial_nmi, &mut e.north_m, &mut e.east_m, &mut e.heading_err_arcmin] {
            v.drain(..skip);
        }
        e.t_ns.drain(..skip);
        let w = windows("r", "joint", &e, 24.0).unwrap();
        assert_eq!(w.len(), 2);
        assert_eq!((w[0].start_h, w[0].epochs), (24.0, 18 * 60 + 1), "30 h … 48 h: the 30 h epoch starts it");
        assert_eq!((w[1].start_h, w[1].epochs), (48.0, 1440));
    }

    fn result(label: &str, maxes: &[(&str, f64)]) -> RunResult {
        let summary = |m: f64| Summary {
            epochs: 10,
            duration_h: 72.0,
            max_radial_nmi: m,
            t_max_radial_h: 70.0,
            radial_at_nmi: [Some(m / 3.0), None, Some(m / 2.0)],
            final_radial_nmi: m / 2.0,
            drift_rate_nmi_per_h: m / 72.0,
            lat_rmse_m: 1.0,
            lon_rmse_m: 1.0,
            cep50_nmi: m / 4.0,
            heading_max_abs_arcmin: None,
            heading_rms_arcmin: None,
            roll_rms_arcsec: None,
            pitch_rms_arcsec: None,
        };
        RunResult {
            label: label.into(),
            dataset: "d".into(),
            reference: "d/truth.parquet".into(),
            modes: maxes
                .iter()
                .map(|(m, x)| ModeResult {
                    mode: m.to_string(),
                    nav: "n".into(),
                    summary: summary(*x),
                    improvement: None,
                    epochs_without_reference: 0,
                    first_t_ns: 0,
                    alignment: None,
                    start_errors: None,
                })
                .collect(),
        }
    }

    #[test]
    fn ensemble_statistics_and_ratios() {
        let single = [2.0, 2.5, 1.5, 2.2];
        let joint = [0.7, 0.6, 0.8, 0.5];
        let runs: Vec<RunResult> =
            (0..4).map(|i| result(&format!("seed={i}"), &[("single-a", single[i]), ("joint", joint[i])])).collect();
        let rows = ensemble(&runs, "single-a").unwrap();
        let get = |mode: &str, metric: &str| rows.iter().find(|r| r.mode == mode && r.metric == metric).unwrap();
        let s = get("single-a", "max_radial_nmi");
        let (m, sd) = stats::mean_std(&single).unwrap();
        assert_eq!(s.runs, 4);
        assert!((s.mean.unwrap() - m).abs() < 1e-12 && (s.std.unwrap() - sd).abs() < 1e-12);
        assert!((s.p95.unwrap() - stats::quantile(&single, 0.95).unwrap()).abs() < 1e-12);
        assert!((s.cep50.unwrap() - stats::quantile(&single, 0.5).unwrap()).abs() < 1e-12);
        assert_eq!((s.min, s.max), (Some(1.5), Some(2.5)));
        let j = get("joint", "max_radial_nmi");
        let jm = stats::mean_std(&joint).unwrap().0;
        assert!((j.improvement.unwrap() - m / jm).abs() < 1e-12);
        assert_eq!(s.improvement, Some(1.0));
        // A horizon no run reached has no row; one every run reached has all of them.
        assert!(rows.iter().all(|r| r.metric != "radial_48h_nmi"));
        assert_eq!(get("joint", "radial_72h_nmi").runs, 4);
    }
}
