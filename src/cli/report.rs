//! `rinspipe report NAV.parquet... --reference DATASET --out DIR`

use std::path::PathBuf;

use rinspipe::report::{self, ReferenceTable};

use super::{usage, Failure, EXIT_OK};

#[derive(clap::Args)]
pub struct Args {
    /// Nav tables written by `replay` (any modes; of one or more datasets).
    #[arg(required = true)]
    navs: Vec<PathBuf>,
    /// Ingested dataset(s) the nav tables were computed from; its truth (or reference) table
    /// is the reference. Several: an ensemble report over them.
    #[arg(long, short, required = true)]
    reference: Vec<PathBuf>,
    /// Output directory.
    #[arg(long, short)]
    out: PathBuf,
    /// Config file; its [report] section sets the options below.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Reference table of the dataset.
    #[arg(long, value_parser = ["auto", "truth", "reference"])]
    reference_table: Option<String>,
    /// Mode the improvement ratios are relative to.
    #[arg(long)]
    baseline: Option<rinspipe::replay::Mode>,
    /// Window length of the windows table, h.
    #[arg(long)]
    window_h: Option<f64>,
    /// No PNG/SVG plots.
    #[arg(long)]
    no_plots: bool,
    #[arg(long, value_parser = ["error", "skip", "overwrite"], default_value = "error")]
    if_exists: String,
}

pub fn run(a: Args, quiet: bool) -> Result<i32, Failure> {
    let resolved = super::config::load(a.config.as_deref())?;
    let mut o = resolved.config.report.clone();
    match a.reference_table.as_deref() {
        Some("truth") => o.reference_table = ReferenceTable::Truth,
        Some("reference") => o.reference_table = ReferenceTable::Reference,
        Some(_) => o.reference_table = ReferenceTable::Auto,
        None => {}
    }
    if let Some(b) = a.baseline {
        o.baseline_mode = b;
    }
    if let Some(w) = a.window_h {
        o.window_h = w;
    }
    o.plots &= !a.no_plots;
    if a.out.join("summary.parquet").exists() {
        match a.if_exists.as_str() {
            "skip" => return Ok(EXIT_OK),
            "overwrite" => {}
            _ => {
                return Err(usage(format!(
                    "{} already holds a report; pass --if-exists overwrite or skip",
                    a.out.display()
                )))
            }
        }
    }
    let runs = report::runs_by_dataset(&a.navs, &a.reference)?;
    let mut cfg = resolved.to_json();
    cfg["report"] = serde_json::to_value(&o).unwrap_or_default();
    let rep = report::report(&runs, &o, &a.out, &cfg)?;
    if rep.ensemble.is_empty() {
        print!("{}", report::comparison_table(&rep.runs[0], o.baseline_mode.name()));
    } else {
        print!("{}", report::ensemble_table(&rep.ensemble, o.baseline_mode.name()));
    }
    if !quiet {
        for t in &rep.tables {
            eprintln!("  {:<22} {:>9} rows  {}", t.table, t.rows, t.path);
        }
        eprintln!("report: {} files → {}", rep.files.len(), a.out.display());
    }
    Ok(EXIT_OK)
}
