//! The sensitivity report of a sweep (issue 16): each variant's ensemble statistics, per mode
//! and metric, in one table (`report/sensitivity.parquet`), `report/report.md` and a plot of each
//! metric against the swept value.

use std::fmt::Write;
use std::path::Path;

use super::frames::batch;
use super::frames::EnsembleRow;
use super::{plots, ReportError};
use crate::dataset::columns::{f64s_or_null, i64s, opt_finite as opt, strs};
use crate::dataset::{TableOutput, TableWriter};
use crate::schema::tables::REPORT_SENSITIVITY_TABLE;

/// One variant of a sweep as the sensitivity report sees it.
#[derive(Debug, Clone)]
pub struct VariantEnsemble {
    pub name: String,
    /// `{"key": value, …}` of the swept keys.
    pub values_json: String,
    /// The same, of the keys whose value differs from the first variant's (what `report.md`
    /// shows; `{}` for the first).
    pub changed_json: String,
    /// The value the plots put it at: the one swept key's when it is a number, else its index.
    pub x: Option<f64>,
    pub ensemble: Vec<EnsembleRow>,
}

/// `sensitivity.parquet`: one row per variant, mode and metric.
pub fn write_table(path: &Path, v: &[VariantEnsemble], prov: String) -> Result<TableOutput, ReportError> {
    let rows: Vec<(&VariantEnsemble, &EnsembleRow)> =
        v.iter().flat_map(|x| x.ensemble.iter().map(move |r| (x, r))).collect();
    let b = batch(
        &REPORT_SENSITIVITY_TABLE,
        vec![
            ("variant", strs(rows.iter().map(|r| r.0.name.as_str()))),
            ("values", strs(rows.iter().map(|r| r.0.values_json.as_str()))),
            ("x", f64s_or_null(rows.iter().map(|r| r.0.x.unwrap_or(f64::NAN)))),
            ("mode", strs(rows.iter().map(|r| r.1.mode.as_str()))),
            ("metric", strs(rows.iter().map(|r| r.1.metric.as_str()))),
            ("runs", i64s(rows.iter().map(|r| r.1.runs))),
            ("mean", opt(rows.iter().map(|r| r.1.mean))),
            ("std", opt(rows.iter().map(|r| r.1.std))),
            ("min", opt(rows.iter().map(|r| r.1.min))),
            ("max", opt(rows.iter().map(|r| r.1.max))),
            ("improvement_ratio", opt(rows.iter().map(|r| r.1.improvement))),
        ],
    )?;
    let mut w = TableWriter::create(path, &REPORT_SENSITIVITY_TABLE, "sensitivity")?;
    w.write(b)?;
    Ok(w.finish(prov)?)
}

fn f(v: Option<f64>, d: usize) -> String {
    v.filter(|x| x.is_finite()).map(|x| format!("{x:.d$}")).unwrap_or_else(|| "–".into())
}

/// The sensitivity table in Markdown: per variant and mode, the maximum radial error and the
/// error at 72 h (mean ± σ over the seeds) and the improvement over the baseline mode.
pub fn markdown(v: &[VariantEnsemble], baseline: &str) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "| variant | swept values (those unlike the first variant's) | mode | seeds | max radial (n mile) | at 72 h (n mile) | improvement vs {baseline} |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|");
    for x in v {
        let modes: Vec<&str> = {
            let mut m: Vec<&str> = x.ensemble.iter().map(|r| r.mode.as_str()).collect();
            m.dedup();
            m
        };
        for m in modes {
            let get = |metric: &str| x.ensemble.iter().find(|r| r.mode == m && r.metric == metric);
            let pm = |r: Option<&EnsembleRow>| match r {
                Some(r) => format!("{} ± {}", f(r.mean, 3), f(r.std, 3)),
                None => "–".into(),
            };
            let max = get("max_radial_nmi");
            let _ = writeln!(
                s,
                "| {} | `{}` | {} | {} | {} | {} | {} |",
                x.name,
                x.changed_json,
                m,
                max.map(|r| r.runs).unwrap_or(0),
                pm(max),
                pm(get("radial_72h_nmi")),
                max.and_then(|r| r.improvement).map(|v| format!("{v:.2}×")).unwrap_or_else(|| "–".into()),
            );
        }
    }
    s
}

/// `report.md` of a sweep: the sensitivity table and the plots.
pub fn report_md(v: &[VariantEnsemble], baseline: &str, files: &[String], out_dir: &Path) -> String {
    let mut s = String::from("# rinspipe sweep report\n\n");
    let _ = writeln!(
        s,
        "{} variants; each variant's ensemble is under `variant=<name>/report/`. Statistics over the seeds (σ: sample standard deviation).\n",
        v.len()
    );
    s.push_str(&markdown(v, baseline));
    s.push('\n');
    for p in files.iter().filter(|f| f.ends_with(".png")) {
        let rel = Path::new(p).strip_prefix(out_dir).map(|x| x.display().to_string()).unwrap_or_else(|_| p.clone());
        let _ = writeln!(s, "![{rel}]({rel})\n");
    }
    s
}

/// Writes the table, the plot and `report.md` into `out_dir`.
pub fn write(
    out_dir: &Path,
    v: &[VariantEnsemble],
    baseline: &str,
    x_desc: &str,
    plots_on: bool,
    prov: String,
) -> Result<(Vec<TableOutput>, Vec<String>), ReportError> {
    std::fs::create_dir_all(out_dir)
        .map_err(|source| ReportError::Io { path: out_dir.display().to_string(), source })?;
    let t = write_table(&out_dir.join("sensitivity.parquet"), v, prov)?;
    let mut files = Vec::new();
    if plots_on {
        let pdir = out_dir.join("plots");
        std::fs::create_dir_all(&pdir)
            .map_err(|source| ReportError::Io { path: pdir.display().to_string(), source })?;
        files.extend(plots::sensitivity(&pdir, v, x_desc)?);
    }
    let md = report_md(v, baseline, &files, out_dir);
    let md_path = out_dir.join("report.md");
    crate::dataset::atomic::write_atomic(&md_path, md.as_bytes())
        .map_err(|source| ReportError::Io { path: md_path.display().to_string(), source })?;
    files.push(md_path.display().to_string());
    Ok((vec![t], files))
}
