//! PNG and SVG plots with plotters: one description of a figure, drawn on both backends.
//! Text is rendered with an embedded DejaVu Sans through ab_glyph (no fontconfig needed).

use crate::replay::Mode;
use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;

use super::frames::{self, BandRow};
use super::{ReportError, RunInput, RunResult};
use crate::stats::ErrorSeries;

const FONT: &[u8] = include_bytes!("fonts/DejaVuSans.ttf");
/// Buckets per series: each keeps its minimum and maximum, so peaks survive decimation.
const PLOT_BUCKETS: usize = 2000;
const SIZE: (u32, u32) = (1200, 700);

fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // The font is compiled in; a failure here would be a broken build, and plotters then
        // reports a missing font at draw time, which surfaces as a plot error.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

fn mode_color(mode: &str, i: usize) -> RGBColor {
    match Mode::parse(mode) {
        Some(Mode::SingleA) => RGBColor(31, 119, 180),
        Some(Mode::SingleB) => RGBColor(44, 160, 44),
        Some(Mode::Joint) => RGBColor(214, 39, 40),
        None => [RGBColor(148, 103, 189), RGBColor(255, 127, 14), RGBColor(23, 190, 207)][i % 3],
    }
}

/// Min/max decimation of (x, y) to at most 2·`buckets` points.
fn decimate(x: &[f64], y: &[f64], buckets: usize) -> Vec<(f64, f64)> {
    let pts: Vec<(f64, f64)> = x.iter().zip(y).filter(|(_, y)| y.is_finite()).map(|(x, y)| (*x, *y)).collect();
    if pts.len() <= 2 * buckets {
        return pts;
    }
    let per = pts.len().div_ceil(buckets);
    let mut out = Vec::with_capacity(2 * buckets);
    for c in pts.chunks(per) {
        let (imin, imax) = c
            .iter()
            .enumerate()
            .fold((0, 0), |(a, b), (i, p)| (if p.1 < c[a].1 { i } else { a }, if p.1 > c[b].1 { i } else { b }));
        let (i, j) = (imin.min(imax), imin.max(imax));
        out.push(c[i]);
        if j != i {
            out.push(c[j]);
        }
    }
    out
}

/// A mode's error series, decimated for plotting; time in s.
pub struct ModeSeries {
    pub mode: String,
    pub radial: Vec<(f64, f64)>,
    pub north: Vec<(f64, f64)>,
    pub east: Vec<(f64, f64)>,
    pub heading: Vec<(f64, f64)>,
}

impl ModeSeries {
    pub fn of(mode: &str, e: &ErrorSeries) -> Self {
        let d = |y: &[f64]| decimate(&e.elapsed_s, y, PLOT_BUCKETS);
        Self {
            mode: mode.to_string(),
            radial: d(&e.radial_nmi),
            north: d(&e.north_m),
            east: d(&e.east_m),
            heading: d(&e.heading_err_arcmin),
        }
    }
}

struct Line {
    name: String,
    color: RGBColor,
    pts: Vec<(f64, f64)>,
}

struct Band {
    color: RGBColor,
    /// (x, lo, hi)
    pts: Vec<(f64, f64, f64)>,
}

#[derive(Default)]
struct Panel {
    title: String,
    x_desc: String,
    y_desc: String,
    lines: Vec<Line>,
    bands: Vec<Band>,
    /// Vertical markers (x) with their legend name.
    markers: Option<(String, Vec<f64>)>,
}

fn range(v: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = v.filter(|x| x.is_finite()).fold((f64::MAX, f64::MIN), |(a, b), x| (a.min(x), b.max(x)));
    if lo > hi {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-12 {
        return (lo - 0.5, hi + 0.5);
    }
    let pad = 0.05 * (hi - lo);
    (lo - pad, hi + pad)
}

fn label(v: f64, span: f64) -> String {
    if span >= 100.0 {
        format!("{v:.0}")
    } else if span >= 1.0 {
        format!("{v:.1}")
    } else if span >= 0.01 {
        format!("{v:.3}")
    } else {
        format!("{v:.2e}")
    }
}

fn draw_panel<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, p: &Panel) -> Result<(), String> {
    let xs = p
        .lines
        .iter()
        .flat_map(|l| l.pts.iter().map(|q| q.0))
        .chain(p.bands.iter().flat_map(|b| b.pts.iter().map(|q| q.0)));
    let (x0, x1) = range(xs);
    let ys = p
        .lines
        .iter()
        .flat_map(|l| l.pts.iter().map(|q| q.1))
        .chain(p.bands.iter().flat_map(|b| b.pts.iter().flat_map(|q| [q.1, q.2])));
    let (y0, y1) = range(ys);
    let mut chart = ChartBuilder::on(area)
        .caption(&p.title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(80)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|e| e.to_string())?;
    let (xs, ys) = (x1 - x0, y1 - y0);
    chart
        .configure_mesh()
        .x_desc(p.x_desc.as_str())
        .y_desc(p.y_desc.as_str())
        .x_label_formatter(&|v| label(*v, xs))
        .y_label_formatter(&|v| label(*v, ys))
        .label_style(("sans-serif", 15))
        .draw()
        .map_err(|e| e.to_string())?;
    for b in &p.bands {
        let mut poly: Vec<(f64, f64)> = b.pts.iter().map(|q| (q.0, q.2)).collect();
        poly.extend(b.pts.iter().rev().map(|q| (q.0, q.1)));
        chart
            .draw_series(std::iter::once(Polygon::new(poly, b.color.mix(0.18).filled())))
            .map_err(|e| e.to_string())?;
    }
    if let Some((name, xs)) = &p.markers {
        let c = RGBColor(214, 39, 40);
        chart
            .draw_series(xs.iter().map(|x| PathElement::new(vec![(*x, y0), (*x, y1)], c.mix(0.6))))
            .map_err(|e| e.to_string())?
            .label(name.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c));
    }
    for l in &p.lines {
        let c = l.color;
        chart
            .draw_series(LineSeries::new(l.pts.iter().copied(), c.stroke_width(2)))
            .map_err(|e| e.to_string())?
            .label(l.name.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 16))
        .draw()
        .map_err(|e| e.to_string())?;
    Ok(())
}

fn draw_all<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, panels: &[Panel]) -> Result<(), String> {
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let areas = root.split_evenly((panels.len(), 1));
    for (a, p) in areas.iter().zip(panels) {
        draw_panel(a, p)?;
    }
    root.present().map_err(|e| e.to_string())
}

/// Draws `panels` into `<dir>/<name>.png` and `.svg`, each written under a temporary name and
/// renamed, so no partial plot appears under the final name.
fn render(dir: &Path, name: &str, panels: &[Panel]) -> Result<Vec<String>, ReportError> {
    register_font();
    let size = (SIZE.0, SIZE.1.max(380 * panels.len() as u32));
    let png = dir.join(format!("{name}.png"));
    let tmp = dir.join(format!(".{name}.tmp-{}.png", std::process::id()));
    let perr = |p: &Path, what: String| ReportError::Plot { path: p.display().to_string(), what };
    crate::dataset::atomic::register_temporary(&tmp);
    let r = draw_all(BitMapBackend::new(&tmp, size).into_drawing_area(), panels)
        .and_then(|_| std::fs::rename(&tmp, &png).map_err(|e| e.to_string()));
    if let Err(e) = r {
        let _ = std::fs::remove_file(&tmp);
        crate::dataset::atomic::unregister_temporary(&tmp);
        return Err(perr(&png, e));
    }
    crate::dataset::atomic::unregister_temporary(&tmp);
    let svg = dir.join(format!("{name}.svg"));
    let mut text = String::new();
    draw_all(SVGBackend::with_string(&mut text, size).into_drawing_area(), panels).map_err(|e| perr(&svg, e))?;
    crate::dataset::atomic::write_atomic(&svg, text.as_bytes()).map_err(|e| perr(&svg, e.to_string()))?;
    Ok(vec![png.display().to_string(), svg.display().to_string()])
}

/// Hours for long runs, minutes for short ones.
fn time_axis(max_s: f64) -> (f64, &'static str) {
    if max_s >= 2.0 * 3600.0 {
        (1.0 / 3600.0, "time (h)")
    } else {
        (1.0 / 60.0, "time (min)")
    }
}

fn scaled(pts: &[(f64, f64)], k: f64) -> Vec<(f64, f64)> {
    pts.iter().map(|(x, y)| (x * k, *y)).collect()
}

/// Radial error of all modes, north and east errors, and heading error of one run.
pub fn single_run(dir: &Path, series: &[ModeSeries]) -> Result<Vec<String>, ReportError> {
    let tmax = series.iter().flat_map(|s| s.radial.last()).map(|p| p.0).fold(0.0, f64::max);
    let (k, xd) = time_axis(tmax);
    let lines = |f: fn(&ModeSeries) -> &Vec<(f64, f64)>| -> Vec<Line> {
        series
            .iter()
            .enumerate()
            .filter(|(_, s)| !f(s).is_empty())
            .map(|(i, s)| Line { name: s.mode.clone(), color: mode_color(&s.mode, i), pts: scaled(f(s), k) })
            .collect()
    };
    let panel = |title: &str, y: &str, l: Vec<Line>| Panel {
        title: title.into(),
        x_desc: xd.into(),
        y_desc: y.into(),
        lines: l,
        ..Default::default()
    };
    let mut files =
        render(dir, "radial_error", &[panel("Radial position error", "radial error (n mile)", lines(|s| &s.radial))])?;
    files.extend(render(
        dir,
        "north_east_error",
        &[
            panel("North position error", "north error (m)", lines(|s| &s.north)),
            panel("East position error", "east error (m)", lines(|s| &s.east)),
        ],
    )?);
    let h = lines(|s| &s.heading);
    if !h.is_empty() {
        files.extend(render(dir, "heading_error", &[panel("Heading error", "heading error (arcmin)", h)])?);
    }
    Ok(files)
}

/// The two turntable schedules over the first `span_s` with the joint handovers marked, when
/// the dataset has turntable tables.
pub fn schedules(dir: &Path, run: &RunInput, res: &RunResult, span_s: f64) -> Result<Option<Vec<String>>, ReportError> {
    let paths = [run.dataset.join("turntable_a.parquet"), run.dataset.join("turntable_b.parquet")];
    if !paths.iter().any(|p| p.exists()) {
        return Ok(None);
    }
    let t0 = res.modes[0].first_t_ns;
    let handovers = match res.modes.iter().find(|m| m.mode == Mode::Joint.name()) {
        Some(m) => {
            let stem = m.nav.file_stem().and_then(|s| s.to_str()).unwrap_or("nav");
            let p = m.nav.with_file_name(format!("{stem}.handovers.parquet"));
            if p.exists() {
                Some(frames::load_handovers(&p, t0, span_s)?)
            } else {
                None
            }
        }
        None => None,
    };
    let (k, xd) = time_axis(span_s);
    let mut panels = Vec::new();
    for (sys, p) in ["A", "B"].iter().zip(&paths) {
        if !p.exists() {
            continue;
        }
        let pts = frames::load_turntable(p, t0, span_s)?;
        let (x, y): (Vec<f64>, Vec<f64>) = pts.into_iter().unzip();
        panels.push(Panel {
            title: format!("Turntable of system {sys}"),
            x_desc: xd.into(),
            y_desc: "encoder angle (deg)".into(),
            lines: vec![Line {
                name: format!("system {sys}"),
                color: if *sys == "A" { RGBColor(31, 119, 180) } else { RGBColor(44, 160, 44) },
                pts: scaled(&decimate(&x, &y, PLOT_BUCKETS), k),
            }],
            markers: handovers.as_ref().map(|h| ("joint handover".to_string(), h.iter().map(|t| t * k).collect())),
            ..Default::default()
        });
    }
    Ok(Some(render(dir, "turntable_schedules", &panels)?))
}

/// Ensemble: mean radial error per mode with the min–max band over runs; CEP50 over time.
pub fn ensemble_band(dir: &Path, band: &[BandRow]) -> Result<Vec<String>, ReportError> {
    let tmax = band.iter().map(|b| b.elapsed_s).fold(0.0, f64::max);
    let (k, xd) = time_axis(tmax);
    let mut modes: Vec<&str> = band.iter().map(|b| b.mode.as_str()).collect();
    modes.dedup();
    let mut p = Panel {
        title: "Radial position error over the ensemble (line: mean, band: min–max)".into(),
        x_desc: xd.into(),
        y_desc: "radial error (n mile)".into(),
        ..Default::default()
    };
    for (i, m) in modes.iter().enumerate() {
        let rows: Vec<&BandRow> = band.iter().filter(|b| b.mode == *m).collect();
        let c = mode_color(m, i);
        p.bands.push(Band { color: c, pts: rows.iter().map(|b| (b.elapsed_s * k, b.min, b.max)).collect() });
        p.lines.push(Line {
            name: format!("{m} mean"),
            color: c,
            pts: rows.iter().map(|b| (b.elapsed_s * k, b.mean)).collect(),
        });
    }
    let mut files = render(dir, "ensemble_radial_error", &[p])?;
    // CEP50 over time.
    let mut q = Panel {
        title: "Ensemble CEP50 of the radial error".into(),
        x_desc: xd.into(),
        y_desc: "CEP50 (n mile)".into(),
        ..Default::default()
    };
    for (i, m) in modes.iter().enumerate() {
        let pts = band.iter().filter(|b| b.mode == *m).map(|b| (b.elapsed_s * k, b.cep50)).collect();
        q.lines.push(Line { name: m.to_string(), color: mode_color(m, i), pts });
    }
    files.extend(render(dir, "ensemble_cep50", &[q])?);
    Ok(files)
}

/// Each ensemble metric against the swept value (`sensitivity.png`): per mode the mean over the
/// seeds, its band mean ± σ.
pub fn sensitivity(
    dir: &Path,
    v: &[super::sensitivity::VariantEnsemble],
    x_desc: &str,
) -> Result<Vec<String>, ReportError> {
    let mut modes: Vec<&str> = v.iter().flat_map(|x| x.ensemble.iter().map(|r| r.mode.as_str())).collect();
    let mut seen = std::collections::BTreeSet::new();
    modes.retain(|m| seen.insert(*m));
    let metrics = ["max_radial_nmi", "radial_72h_nmi", "drift_rate_nmi_per_h", "heading_max_abs_arcmin"];
    let mut panels = Vec::new();
    for metric in metrics {
        let mut p = Panel {
            title: format!("{metric} over the seeds (line: mean, band: ± σ)"),
            x_desc: x_desc.into(),
            y_desc: metric.into(),
            ..Default::default()
        };
        for (i, m) in modes.iter().enumerate() {
            let pts: Vec<(f64, f64, f64)> = v
                .iter()
                .enumerate()
                .filter_map(|(k, x)| {
                    let r = x.ensemble.iter().find(|r| r.mode == *m && r.metric == metric)?;
                    let mean = r.mean?;
                    let sd = r.std.unwrap_or(0.0);
                    Some((x.x.unwrap_or(k as f64), mean - sd, mean + sd))
                })
                .collect();
            if pts.is_empty() {
                continue;
            }
            let c = mode_color(m, i);
            p.lines.push(Line {
                name: m.to_string(),
                color: c,
                pts: pts.iter().map(|q| (q.0, 0.5 * (q.1 + q.2))).collect(),
            });
            p.bands.push(Band { color: c, pts });
        }
        if !p.lines.is_empty() {
            panels.push(p);
        }
    }
    if panels.is_empty() {
        return Ok(Vec::new());
    }
    render(dir, "sensitivity", &panels)
}
