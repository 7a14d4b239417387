//! `report`: navigation tables of one or more runs against their reference → error time
//! series, summaries, 24 h windows, ensemble statistics (Parquet), `report.md` and plots.
//!
//! The error arithmetic is `stats` (pure); this module is the I/O and the aggregation: polars
//! (lazy scans with projection and predicate push-down, dynamic windows, group-bys) does the
//! tabular work, our `dataset` writer writes the tables so they carry the same provenance,
//! schema metadata and atomic-write guarantees as every other rinspipe table.
//!
//! Runs are processed one after the other and only their summaries, windows and a decimated
//! radial-error series are kept, so memory grows with the number of runs, not their length.

mod frames;
mod markdown;
mod plots;
pub mod sensitivity;

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::dataset::provenance::Provenance;
use crate::dataset::{self, DatasetError, TableOutput};
use crate::log::System;
use crate::nav::earth::EarthModel;
use crate::replay::Mode;
use crate::stats::{self, ErrorSeries, NavColumns, StatsError, Summary};

pub use frames::{mean_of, EnsembleRow, WindowRow};
pub use markdown::{comparison_table, ensemble_table};

#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error("{path}: {what}")]
    Input { path: String, what: String },
    /// Inputs that do not belong together (a nav table of another dataset, no common time).
    #[error("{0}")]
    Mismatch(String),
    #[error("{0}")]
    Config(String),
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error("polars: {0}")]
    Polars(#[from] polars::error::PolarsError),
    #[error("plot {path}: {what}")]
    Plot { path: String, what: String },
    #[error("{path}: {source}")]
    Io { path: String, source: std::io::Error },
}

/// Which table of the reference dataset is the reference.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum ReferenceTable {
    /// `truth.parquet` when the dataset has it (simulated logs), else `reference.parquet`.
    #[default]
    Auto,
    Truth,
    Reference,
}

/// `[report]` options. Defaults are what the paper's comparison needs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReportOptions {
    pub reference_table: ReferenceTable,
    /// Largest reference gap bridged by interpolation, s.
    pub max_reference_gap_s: f64,
    /// Length of the summary windows, h (the paper's figure of merit is per 72 h; days are the
    /// usual sub-windows).
    pub window_h: f64,
    /// Mode the improvement ratios are relative to.
    pub baseline_mode: Mode,
    /// Write PNG and SVG plots.
    pub plots: bool,
    /// Span of the turntable-schedule plot from the start, s (the slots are invisible on 72 h).
    pub schedule_window_s: f64,
    /// Period of the ensemble error series (each run's series is sampled at this period), s.
    pub ensemble_period_s: f64,
}

impl Default for ReportOptions {
    fn default() -> Self {
        Self {
            reference_table: ReferenceTable::Auto,
            max_reference_gap_s: stats::DEFAULT_MAX_REFERENCE_GAP_S,
            window_h: 24.0,
            baseline_mode: Mode::SingleA,
            plots: true,
            schedule_window_s: 1200.0,
            ensemble_period_s: 60.0,
        }
    }
}

impl ReportOptions {
    pub fn validate(&self) -> Result<(), ReportError> {
        let pos = |x: f64| x.is_finite() && x > 0.0;
        if !pos(self.max_reference_gap_s)
            || !pos(self.window_h)
            || !pos(self.schedule_window_s)
            || !pos(self.ensemble_period_s)
        {
            return Err(ReportError::Config(
                "report.max_reference_gap_s, window_h, schedule_window_s and ensemble_period_s must be > 0".into(),
            ));
        }
        Ok(())
    }
}

/// One run: navigation tables of one or more modes over one dataset.
#[derive(Debug, Clone)]
pub struct RunInput {
    /// Label in the tables (`seed=3`, a trial name).
    pub label: String,
    /// The ingested dataset the navigation tables were computed from (holds the reference).
    pub dataset: PathBuf,
    pub navs: Vec<PathBuf>,
}

/// One mode of one run, evaluated.
#[derive(Debug, Clone)]
pub struct ModeResult {
    pub mode: String,
    pub nav: PathBuf,
    pub summary: Summary,
    /// Baseline's max radial error / this mode's, within the run.
    pub improvement: Option<f64>,
    pub epochs_without_reference: u64,
    /// The nav table's first epoch (the start of elapsed time), ns.
    pub first_t_ns: i64,
    /// The self-alignment the navigation started from (`<nav stem>.align.json`), if any.
    pub alignment: Option<AlignmentSummary>,
    /// Roll, pitch and heading error at the first epoch with a reference, arcsec.
    pub start_errors: Option<[f64; 3]>,
}

/// What a self-aligned run's `<nav stem>.align.json` says of the attitude the navigation
/// started from: the filter's σ at the window's end and when the heading converged.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AlignmentSummary {
    /// The aligned system the navigation started from; none: the mean of both (joint).
    pub system: Option<System>,
    pub sigma_level_arcsec: [f64; 2],
    pub sigma_heading_arcsec: f64,
    pub heading_convergence_s: Option<f64>,
    pub window_s: f64,
}

impl AlignmentSummary {
    /// The aligned system the navigation started from, in words.
    pub fn aligned(&self) -> &'static str {
        self.system.map_or("mean of a and b", |k| k.letter())
    }
}

/// The part of an alignment record the report reads (typed: a missing key is an error naming
/// it and the file).
#[derive(Debug, Deserialize)]
struct AlignRecord {
    system: System,
    window: AlignWindow,
    attitude_at_end: AlignAttitude,
    convergence_s: AlignConvergence,
}

#[derive(Debug, Deserialize)]
struct AlignWindow {
    start_ns: i64,
    end_ns: i64,
}

#[derive(Debug, Deserialize)]
struct AlignAttitude {
    sigma_arcsec: AlignSigma,
}

#[derive(Debug, Deserialize)]
struct AlignSigma {
    tilt_east: f64,
    tilt_north: f64,
    heading: f64,
}

#[derive(Debug, Deserialize)]
struct AlignConvergence {
    heading: Option<f64>,
}

/// A joint run's record: both systems and the one the navigation started from (`a`, `b`, or
/// `mean`: halfway between both).
#[derive(Debug, Deserialize)]
struct JointAlignRecord {
    systems: std::collections::BTreeMap<String, AlignRecord>,
    navigation_starts_from: String,
}

/// The alignment beside a nav table, if it has one.
fn alignment_of(nav: &Path) -> Result<Option<AlignmentSummary>, ReportError> {
    let stem = nav.file_stem().and_then(|s| s.to_str()).unwrap_or("nav");
    let p = nav.with_file_name(format!("{stem}.align.json"));
    let text = match std::fs::read_to_string(&p) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(source) => return Err(ReportError::Io { path: p.display().to_string(), source }),
    };
    let bad = |e: serde_json::Error| ReportError::Input { path: p.display().to_string(), what: e.to_string() };
    let v: serde_json::Value = serde_json::from_str(&text).map_err(bad)?;
    if v.get("systems").is_none() {
        let rec: AlignRecord = serde_json::from_value(v).map_err(bad)?;
        return Ok(Some(summary(&rec, Some(rec.system))));
    }
    let mut j: JointAlignRecord = serde_json::from_value(v).map_err(bad)?;
    let from = j.navigation_starts_from.clone();
    let missing = |k: &str| ReportError::Input {
        path: p.display().to_string(),
        what: format!("navigation_starts_from = {from:?}: system {k:?} is not among its systems"),
    };
    if from != "mean" {
        let rec = j.systems.remove(&from).ok_or_else(|| missing(&from))?;
        return Ok(Some(summary(&rec, Some(rec.system))));
    }
    // Halfway between two independent alignments: σ = ½·√(σa² + σb²); converged when both are.
    let (a, b) = (j.systems.get("a").ok_or_else(|| missing("a"))?, j.systems.get("b").ok_or_else(|| missing("b"))?);
    let (sa, sb) = (summary(a, None), summary(b, None));
    let half = |x: f64, y: f64| 0.5 * x.hypot(y);
    Ok(Some(AlignmentSummary {
        system: None,
        sigma_level_arcsec: [0, 1].map(|k| half(sa.sigma_level_arcsec[k], sb.sigma_level_arcsec[k])),
        sigma_heading_arcsec: half(sa.sigma_heading_arcsec, sb.sigma_heading_arcsec),
        heading_convergence_s: sa.heading_convergence_s.zip(sb.heading_convergence_s).map(|(x, y)| x.max(y)),
        window_s: sa.window_s,
    }))
}

/// One system's alignment record as the report shows it.
fn summary(rec: &AlignRecord, system: Option<System>) -> AlignmentSummary {
    let s = &rec.attitude_at_end.sigma_arcsec;
    AlignmentSummary {
        system,
        sigma_level_arcsec: [s.tilt_east, s.tilt_north],
        sigma_heading_arcsec: s.heading,
        heading_convergence_s: rec.convergence_s.heading,
        window_s: (rec.window.end_ns - rec.window.start_ns) as f64 * 1e-9,
    }
}

#[derive(Debug, Clone)]
pub struct RunResult {
    pub label: String,
    pub dataset: PathBuf,
    pub reference: PathBuf,
    pub modes: Vec<ModeResult>,
}

/// What a report wrote.
#[derive(Debug, Clone, Serialize)]
pub struct ReportOutputs {
    pub tables: Vec<TableOutput>,
    pub files: Vec<String>,
    #[serde(skip)]
    pub runs: Vec<RunResult>,
    #[serde(skip)]
    pub ensemble: Vec<EnsembleRow>,
}

/// Reads the sha256 of every input of a dataset (its `ingest.json`).
fn dataset_input_hashes(dataset: &Path) -> Result<BTreeSet<String>, ReportError> {
    let m = crate::dataset::manifest::IngestManifest::read(dataset).map_err(|e| ReportError::Input {
        path: dataset.join(crate::dataset::manifest::MANIFEST_FILE).display().to_string(),
        what: format!("{e} (is {} an ingested dataset?)", dataset.display()),
    })?;
    Ok(m.input_hashes())
}

/// The `sha256` of each entry of an inputs list (`ingest.json` inputs, nav `dataset_inputs`).
fn sha256s(inputs: &serde_json::Value) -> BTreeSet<String> {
    inputs.as_array().into_iter().flatten().filter_map(|i| i["sha256"].as_str().map(String::from)).collect()
}

fn reference_path(dataset: &Path, which: ReferenceTable) -> Result<PathBuf, ReportError> {
    let layout = crate::dataset::layout::Dataset::at(dataset);
    let (truth, fixes) = (layout.truth(), layout.reference());
    let p = match which {
        ReferenceTable::Truth => truth,
        ReferenceTable::Reference => fixes,
        ReferenceTable::Auto if truth.exists() => truth,
        ReferenceTable::Auto => fixes,
    };
    if !p.exists() {
        return Err(ReportError::Input {
            path: p.display().to_string(),
            what: "missing: the dataset has no reference table (report.reference_table)".into(),
        });
    }
    Ok(p)
}

/// The mode of a nav table and a check that it was computed from `dataset`.
fn nav_mode(nav: &Path, dataset: &Path, hashes: &BTreeSet<String>) -> Result<String, ReportError> {
    let prov = dataset::read_provenance(nav)?.ok_or_else(|| {
        ReportError::Mismatch(format!(
            "{}: no rinspipe provenance, so it cannot be checked against dataset {}",
            nav.display(),
            dataset.display()
        ))
    })?;
    if prov["table"].as_str() != Some("nav") {
        return Err(ReportError::Mismatch(format!(
            "{}: a {} table, not a nav table",
            nav.display(),
            prov["table"].as_str().unwrap_or("?")
        )));
    }
    let from = sha256s(&prov["dataset_inputs"]);
    if from != *hashes {
        let short =
            |s: &BTreeSet<String>| s.iter().map(|h| h.get(..12).unwrap_or(h).to_string()).collect::<Vec<_>>().join(",");
        return Err(ReportError::Mismatch(format!(
            "{} was computed from log(s) sha256 {} but dataset {} holds log(s) sha256 {}: a nav table of another dataset",
            nav.display(),
            short(&from),
            dataset.display(),
            short(hashes)
        )));
    }
    Ok(prov["mode"].as_str().unwrap_or("unknown").to_string())
}

/// Evaluates one run, handing its error series to `sink` mode by mode (so the caller can
/// stream them out) and returning the summaries.
pub fn evaluate_run(
    run: &RunInput,
    opts: &ReportOptions,
    mut sink: impl FnMut(&str, &ErrorSeries) -> Result<(), ReportError>,
) -> Result<RunResult, ReportError> {
    if run.navs.is_empty() {
        return Err(ReportError::Config(format!("run {}: no nav tables given", run.label)));
    }
    let hashes = dataset_input_hashes(&run.dataset)?;
    let ref_path = reference_path(&run.dataset, opts.reference_table)?;
    // A reference the dataset's manifest does not vouch for is refused (exit 2, naming it).
    crate::dataset::check_table(&run.dataset, &ref_path)
        .map_err(|what| ReportError::Mismatch(format!("{}: {what}", ref_path.display())))?;
    let reference = frames::load_nav_columns(&ref_path)?;
    let earth = EarthModel::default();
    let mut modes: Vec<ModeResult> = Vec::new();
    for nav_path in &run.navs {
        let mode = nav_mode(nav_path, &run.dataset, &hashes)?;
        if modes.iter().any(|m| m.mode == mode) {
            return Err(ReportError::Mismatch(format!(
                "run {}: two nav tables of mode {mode} ({} and {})",
                run.label,
                modes.iter().find(|m| m.mode == mode).map(|m| m.nav.display().to_string()).unwrap_or_default(),
                nav_path.display()
            )));
        }
        let nav = frames::load_nav_columns(nav_path)?;
        let e = stats::errors(&nav, &reference, &earth, opts.max_reference_gap_s).map_err(|err| match err {
            StatsError::NoOverlap { .. } => {
                ReportError::Mismatch(format!("{} against {}: {err}", nav_path.display(), ref_path.display()))
            }
            other => ReportError::Input { path: nav_path.display().to_string(), what: other.to_string() },
        })?;
        let period = median_step_s(&nav);
        let summary = stats::summarize(&e, period).ok_or_else(|| ReportError::Input {
            path: nav_path.display().to_string(),
            what: "no epoch with a reference".into(),
        })?;
        sink(&mode, &e)?;
        modes.push(ModeResult {
            mode,
            nav: nav_path.clone(),
            summary,
            improvement: None,
            epochs_without_reference: e.epochs_without_reference,
            first_t_ns: nav.t_ns[0],
            alignment: alignment_of(nav_path)?,
            start_errors: e
                .roll_err_arcsec
                .iter()
                .zip(&e.pitch_err_arcsec)
                .zip(&e.heading_err_arcmin)
                .find(|((r, p), h)| r.is_finite() && p.is_finite() && h.is_finite())
                .map(|((r, p), h)| [*r, *p, h * 60.0]),
        });
    }
    let base = modes.iter().find(|m| m.mode == opts.baseline_mode.name()).map(|m| m.summary.max_radial_nmi);
    for m in &mut modes {
        m.improvement = base.filter(|_| m.summary.max_radial_nmi > 0.0).map(|b| b / m.summary.max_radial_nmi);
    }
    Ok(RunResult { label: run.label.clone(), dataset: run.dataset.clone(), reference: ref_path, modes })
}

fn median_step_s(nav: &NavColumns) -> f64 {
    let d: Vec<f64> = nav.t_ns.windows(2).map(|w| (w[1] - w[0]) as f64 * 1e-9).collect();
    stats::quantile(&d, 0.5).unwrap_or(1.0)
}

/// Runs the report over `runs` into `out_dir` (created). One run: its time series, summary,
/// windows and plots. Several: the same for all (with a `run` column) plus the ensemble tables
/// and the spread plot.
pub fn report(
    runs: &[RunInput],
    opts: &ReportOptions,
    out_dir: &Path,
    config_json: &serde_json::Value,
) -> Result<ReportOutputs, ReportError> {
    opts.validate()?;
    if runs.is_empty() {
        return Err(ReportError::Config("report: no runs".into()));
    }
    let mut labels = BTreeSet::new();
    for r in runs {
        if !labels.insert(r.label.as_str()) {
            return Err(ReportError::Config(format!("report: two runs labelled {:?}", r.label)));
        }
    }
    std::fs::create_dir_all(out_dir)
        .map_err(|source| ReportError::Io { path: out_dir.display().to_string(), source })?;
    let prov = |table: &str, extra: serde_json::Value| -> String {
        let v = serde_json::json!({
            "table": table,
            "frames": {"errors": "navigation minus reference; north/east/up in the local ENU frame of the reference position; heading clockwise from true north"},
            "units": {"radial": "n mile (1852 m)", "north/east/up": "m", "velocity": "m/s", "roll/pitch": "arcsec", "heading": "arcmin"},
            "runs": runs.iter().map(|r| serde_json::json!({"label": r.label, "dataset": r.dataset.display().to_string(), "navs": r.navs.iter().map(|n| n.display().to_string()).collect::<Vec<_>>()})).collect::<Vec<_>>(),
            "config": config_json,
        });
        Provenance::new("report").extend(v).extend(extra).text()
    };
    let mut ts = frames::TimeseriesWriter::create(&out_dir.join("timeseries.parquet"))?;
    let mut windows: Vec<WindowRow> = Vec::new();
    let mut sampled = frames::SampledRadial::default();
    let mut results = Vec::new();
    let mut plot_series: Vec<plots::ModeSeries> = Vec::new();
    for run in runs {
        let r = evaluate_run(run, opts, |mode, e| {
            ts.push(&run.label, mode, e)?;
            windows.extend(frames::windows(&run.label, mode, e, opts.window_h)?);
            sampled.push(&run.label, mode, e, opts.ensemble_period_s);
            if runs.len() == 1 {
                plot_series.push(plots::ModeSeries::of(mode, e));
            }
            Ok(())
        })?;
        results.push(r);
    }
    let mut tables = vec![ts.finish(prov("timeseries", serde_json::json!({})))?];
    tables.push(frames::write_summary(
        &out_dir.join("summary.parquet"),
        &results,
        opts.baseline_mode.name(),
        prov("summary", serde_json::json!({"baseline_mode": opts.baseline_mode})),
    )?);
    tables.push(frames::write_windows(
        &out_dir.join("windows.parquet"),
        &windows,
        prov("windows", serde_json::json!({"window_h": opts.window_h})),
    )?);
    let mut ensemble = Vec::new();
    let mut band = Vec::new();
    if runs.len() > 1 {
        ensemble = frames::ensemble(&results, opts.baseline_mode.name())?;
        tables.push(frames::write_ensemble(
            &out_dir.join("ensemble.parquet"),
            &ensemble,
            prov("ensemble", serde_json::json!({"baseline_mode": opts.baseline_mode})),
        )?);
        let (t, rows) = frames::ensemble_timeseries(
            &out_dir.join("ensemble_timeseries.parquet"),
            &sampled,
            prov("ensemble_timeseries", serde_json::json!({"period_s": opts.ensemble_period_s})),
        )?;
        tables.push(t);
        band = rows;
    }
    let mut files = Vec::new();
    if opts.plots {
        let pdir = out_dir.join("plots");
        std::fs::create_dir_all(&pdir)
            .map_err(|source| ReportError::Io { path: pdir.display().to_string(), source })?;
        if runs.len() == 1 {
            files.extend(plots::single_run(&pdir, &plot_series)?);
            if let Some(f) = plots::schedules(&pdir, &runs[0], &results[0], opts.schedule_window_s)? {
                files.extend(f);
            }
        } else {
            files.extend(plots::ensemble_band(&pdir, &band)?);
        }
    }
    let md = markdown::render(&results, &ensemble, &windows, opts, &files, out_dir);
    let md_path = out_dir.join("report.md");
    crate::dataset::atomic::write_atomic(&md_path, md.as_bytes())
        .map_err(|source| ReportError::Io { path: md_path.display().to_string(), source })?;
    files.push(md_path.display().to_string());
    Ok(ReportOutputs { tables, files, runs: results, ensemble })
}

/// The ensemble statistics of `runs` (per mode and metric), also of a single run (σ none): a
/// sweep's sensitivity table has a row per variant even with one seed.
pub fn ensemble_of(runs: &[RunResult], baseline: &str) -> Result<Vec<EnsembleRow>, ReportError> {
    frames::ensemble(runs, baseline)
}

/// Groups nav tables into runs by the dataset each was computed from (matched on the sha256 of
/// the dataset's input logs); a nav table of none of the `datasets` is an error naming it.
/// Runs are labelled with their dataset directory's name.
pub fn runs_by_dataset(navs: &[PathBuf], datasets: &[PathBuf]) -> Result<Vec<RunInput>, ReportError> {
    let hashes: Vec<BTreeSet<String>> = datasets.iter().map(|d| dataset_input_hashes(d)).collect::<Result<_, _>>()?;
    let mut runs: Vec<RunInput> = datasets
        .iter()
        .map(|d| RunInput {
            label: d
                .canonicalize()
                .ok()
                .as_deref()
                .unwrap_or(d)
                .file_name()
                .and_then(|n| n.to_str())
                .unwrap_or("run")
                .to_string(),
            dataset: d.clone(),
            navs: Vec::new(),
        })
        .collect();
    for nav in navs {
        let from = dataset::read_provenance(nav)?.map(|p| sha256s(&p["dataset_inputs"])).unwrap_or_default();
        match hashes.iter().position(|h| *h == from) {
            Some(i) => runs[i].navs.push(nav.clone()),
            // Let nav_mode name the mismatch against the (first) dataset precisely.
            None => {
                nav_mode(nav, &datasets[0], &hashes[0])?;
                return Err(ReportError::Mismatch(format!(
                    "{}: belongs to none of the reference datasets",
                    nav.display()
                )));
            }
        }
    }
    if let Some(r) = runs.iter().find(|r| r.navs.is_empty()) {
        return Err(ReportError::Mismatch(format!(
            "reference dataset {} has no nav table among the inputs",
            r.dataset.display()
        )));
    }
    // Distinct labels: add the position when two dataset directories share a name.
    let names: Vec<String> = runs.iter().map(|r| r.label.clone()).collect();
    for (i, r) in runs.iter_mut().enumerate() {
        if names.iter().filter(|n| **n == r.label).count() > 1 {
            r.label = format!("{}#{}", r.label, i + 1);
        }
    }
    Ok(runs)
}
