//! `report.md`: the tables a reader looks at first. Numbers only, no wall-clock time, so the
//! same inputs give the same file.

use std::fmt::Write;
use std::path::Path;

use super::{EnsembleRow, ReportOptions, RunResult, WindowRow};

fn f(v: Option<f64>, digits: usize) -> String {
    match v {
        Some(x) if x.is_finite() => format!("{x:.digits$}"),
        _ => "–".into(),
    }
}

/// The comparison table of one run's modes (also printed by `run`).
pub fn comparison_table(r: &RunResult, baseline: &str) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "| mode | max radial (n mile) | at 24 h | at 48 h | at 72 h | drift (n mile/h) | CEP50 (n mile) | heading max (′) | heading RMS (′) | improvement vs {baseline} |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|---|");
    for m in &r.modes {
        let x = &m.summary;
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            m.mode,
            f(Some(x.max_radial_nmi), 3),
            f(x.radial_at_nmi[0], 3),
            f(x.radial_at_nmi[1], 3),
            f(x.radial_at_nmi[2], 3),
            f(Some(x.drift_rate_nmi_per_h), 4),
            f(Some(x.cep50_nmi), 3),
            f(x.heading_max_abs_arcmin, 2),
            f(x.heading_rms_arcmin, 2),
            m.improvement.map(|v| format!("{v:.2}×")).unwrap_or_else(|| "–".into()),
        );
    }
    s
}

/// The self-alignment each mode started from, beside its errors at the start (empty when no
/// mode aligned itself): the filter's σ against the attitude error the reference shows.
pub fn alignment_table(r: &RunResult) -> String {
    let mut s = String::new();
    if r.modes.iter().all(|m| m.alignment.is_none()) {
        return s;
    }
    let _ = writeln!(s, "Self-alignment (the navigation starts at the window's end; errors at its first epoch):\n");
    let _ = writeln!(
        s,
        "| mode | aligned system | window (h) | σ level (″) | σ heading (″) | heading converged after (s) | roll / pitch error at start (″) | heading error at start (″) |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|");
    for m in &r.modes {
        let Some(a) = &m.alignment else { continue };
        let e = &m.start_errors;
        let _ = writeln!(
            s,
            "| {} | {} | {:.2} | {:.2} / {:.2} | {:.1} | {} | {} / {} | {} |",
            m.mode,
            a.aligned(),
            a.window_s / 3600.0,
            a.sigma_level_arcsec[0],
            a.sigma_level_arcsec[1],
            a.sigma_heading_arcsec,
            f(a.heading_convergence_s, 0),
            f(e.map(|x| x[0]), 1),
            f(e.map(|x| x[1]), 1),
            f(e.map(|x| x[2]), 1),
        );
    }
    s.push('\n');
    s
}

/// The ensemble table (max radial error and the horizons) per mode.
pub fn ensemble_table(rows: &[EnsembleRow], baseline: &str) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "| mode | metric | runs | mean | σ | p95 | CEP50 (median) | min | max | improvement vs {baseline} |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|---|");
    for r in rows.iter().filter(|r| r.metric != "heading_max_abs_arcmin" && r.metric != "drift_rate_nmi_per_h") {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            r.mode,
            r.metric,
            r.runs,
            f(r.mean, 3),
            f(r.std, 3),
            f(r.p95, 3),
            f(r.cep50, 3),
            f(r.min, 3),
            f(r.max, 3),
            r.improvement.map(|v| format!("{v:.2}×")).unwrap_or_else(|| "–".into()),
        );
    }
    s
}

pub fn render(
    runs: &[RunResult],
    ensemble: &[EnsembleRow],
    windows: &[WindowRow],
    opts: &ReportOptions,
    files: &[String],
    out_dir: &Path,
) -> String {
    let mut s = String::from("# rinspipe report\n\n");
    let _ = writeln!(
        s,
        "Errors are navigation minus reference; radial error in n mile (1852 m). Reference: {}.\n",
        runs.first()
            .map(|r| r.reference.file_name().and_then(|n| n.to_str()).unwrap_or("?").to_string())
            .unwrap_or_default()
    );
    if !ensemble.is_empty() {
        let _ = writeln!(s, "## Ensemble over {} runs\n", runs.len());
        s.push_str(&ensemble_table(ensemble, opts.baseline_mode.name()));
        s.push('\n');
    }
    for r in runs {
        let _ = writeln!(s, "## Run {} (dataset `{}`)\n", r.label, r.dataset.display());
        s.push_str(&comparison_table(r, opts.baseline_mode.name()));
        s.push('\n');
        s.push_str(&alignment_table(r));
        let w: Vec<&WindowRow> = windows.iter().filter(|w| w.run == r.label).collect();
        if w.len() > r.modes.len() {
            let _ = writeln!(s, "Windows of {} h:\n", opts.window_h);
            let _ = writeln!(
                s,
                "| mode | window (h) | max radial (n mile) | CEP50 (n mile) | north RMS (m) | east RMS (m) |"
            );
            let _ = writeln!(s, "|---|---|---|---|---|---|");
            for x in w {
                let _ = writeln!(
                    s,
                    "| {} | {:.0}–{:.0} | {:.3} | {:.3} | {:.1} | {:.1} |",
                    x.mode, x.start_h, x.end_h, x.max_radial_nmi, x.cep50_nmi, x.north_rmse_m, x.east_rmse_m
                );
            }
            s.push('\n');
        }
    }
    let plots: Vec<&String> = files.iter().filter(|f| f.ends_with(".png")).collect();
    if !plots.is_empty() {
        s.push_str("## Plots\n\n");
        for p in plots {
            let rel = Path::new(p).strip_prefix(out_dir).map(|x| x.display().to_string()).unwrap_or_else(|_| p.clone());
            let _ = writeln!(s, "![{rel}]({rel})\n");
        }
    }
    s
}
