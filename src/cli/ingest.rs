//! `rinspipe ingest LOG... --out DIR`

use std::path::PathBuf;

use rinspipe::dataset::manifest::IngestManifest;
use rinspipe::ingest::{self, IngestOptions, InputFormat};

use super::{
    progress::{Progress, Unit},
    usage, Common, Failure, EXIT_DATA_LOSS, EXIT_OK,
};

#[derive(clap::Args)]
pub struct Args {
    /// Input logs: MCAP files of one trial (merged in time order), PSINS .imu or KF-GINS text.
    #[arg(required = true)]
    inputs: Vec<PathBuf>,
    /// Output dataset directory.
    #[arg(long, short)]
    out: PathBuf,
    /// Config file (TOML); its [ingest] section sets the options below.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Input format for every input (default: detected per file).
    #[arg(long, value_parser = ["mcap", "psins", "kf-gins"])]
    format: Option<String>,
    /// System that a text input (one IMU) belongs to.
    #[arg(long, value_parser = super::system_arg)]
    system: Option<rinspipe::log::System>,
    /// Only these topics (comma-separated); others are counted as filtered.
    #[arg(long, value_delimiter = ',')]
    topics: Vec<String>,
    /// Count channels that are not rinspipe's as filtered instead of rejected.
    #[arg(long)]
    skip_unknown_channels: bool,
    /// Rows per stream that may arrive out of order and still be put in place.
    #[arg(long)]
    reorder_window: Option<usize>,
    /// Override the time scale the log declares (utc, gps, tai, relative, unknown).
    #[arg(long, value_parser = super::time_scale_arg)]
    time_scale: Option<rinspipe::time::TimeScale>,
    /// Keep rows with sensor time ≥ this many ns (others are filtered).
    #[arg(long)]
    start_ns: Option<i64>,
    /// Keep rows with sensor time < this many ns.
    #[arg(long)]
    end_ns: Option<i64>,
    /// Latitude (deg) for the static specific-force vs normal-gravity check.
    #[arg(long)]
    gravity_lat_deg: Option<f64>,
    /// Height (m) for the gravity check.
    #[arg(long)]
    gravity_height_m: Option<f64>,
    /// What to do when DIR already holds a dataset.
    #[arg(long, value_parser = ["error", "skip", "overwrite"], default_value = "error")]
    if_exists: String,
    /// Print the report as JSON on stdout.
    #[arg(long, value_parser = ["text", "json"], default_value = "text")]
    format_out: String,
}

pub fn options(a: &Args) -> Result<IngestOptions, Failure> {
    let mut o = super::config::load(a.config.as_deref())?.config.ingest;
    if let Some(f) = &a.format {
        o.format = InputFormat::parse(f);
    }
    if let Some(s) = &a.system {
        o.text_system = *s;
    }
    if !a.topics.is_empty() {
        o.topics = a.topics.clone();
    }
    o.skip_unknown_channels |= a.skip_unknown_channels;
    if let Some(w) = a.reorder_window {
        o.reorder_window = w;
    }
    if a.time_scale.is_some() {
        o.time_scale = a.time_scale;
    }
    o.start_ns = a.start_ns.or(o.start_ns);
    o.end_ns = a.end_ns.or(o.end_ns);
    o.gravity_lat_deg = a.gravity_lat_deg.or(o.gravity_lat_deg);
    o.gravity_height_m = a.gravity_height_m.or(o.gravity_height_m);
    // Checked whole (and the key named) by `IngestOptions::validate` before anything is read.
    o.validate().map_err(usage)?;
    Ok(o)
}

pub fn run(a: Args, common: &Common) -> Result<i32, Failure> {
    let opts = options(&a)?;
    let summary = a.out.join("ingest.json");
    if summary.exists() {
        match a.if_exists.as_str() {
            "skip" => {
                // Only the same job is skipped: the same inputs with the same options.
                ingest::check_same_job(&a.inputs, &a.out, &opts)?;
                tracing::info!(
                    "{} exists from the same inputs and options; skipped (--if-exists skip)",
                    summary.display()
                );
                return Ok(EXIT_OK);
            }
            "overwrite" => {}
            _ => {
                return Err(usage(format!(
                    "{} already holds a dataset; pass --if-exists overwrite or skip",
                    a.out.display()
                )))
            }
        }
    }
    let mut prog = Progress::new(common.progress, "ingest", Unit::Bytes);
    let report = ingest::run(&a.inputs, &a.out, &opts, &mut |d, t, r| prog.update(d, t, r))?;
    prog.finish();
    if a.format_out == "json" {
        println!("{}", serde_json::to_string_pretty(&report).unwrap_or_default());
    }
    if !common.quiet {
        print_summary(&report);
    } else if !report.losses.is_empty() {
        for l in &report.losses {
            eprintln!("rinspipe: data loss: {l}");
        }
    }
    Ok(if report.losses.is_empty() { EXIT_OK } else { EXIT_DATA_LOSS })
}

fn secs(ns: Option<i64>) -> String {
    ns.map(|t| format!("{:.3}", t as f64 * 1e-9)).unwrap_or_else(|| "-".into())
}

/// A human summary on stderr, in the spirit of `mcap info`.
fn print_summary(r: &IngestManifest) {
    eprintln!("inputs:");
    for i in &r.inputs {
        eprintln!("  {} ({}, {} bytes, sha256 {})", i.path, i.format, i.bytes, &i.sha256[..i.sha256.len().min(16)]);
        for (topic, c) in &i.channels {
            eprintln!(
                "    {topic:<32} seen {:>10}  decoded {:>10}  rejected {:>6}  filtered {:>6}{}",
                c.seen,
                c.decoded,
                c.rejected_total(),
                c.filtered_total(),
                c.summary_count.map(|n| format!("  (summary: {n})")).unwrap_or_default()
            );
        }
        for d in &i.damaged_ranges {
            let span = match (d.log_time_start, d.log_time_end) {
                (Some(a), Some(b)) => format!(" [log time {:.6}..{:.6} s]", a as f64 * 1e-9, b as f64 * 1e-9),
                (Some(a), None) => format!(" [log time from {:.6} s]", a as f64 * 1e-9),
                _ => String::new(),
            };
            eprintln!("    damaged bytes {}..{} {}{span}: {}", d.start, d.end, d.kind, d.detail);
        }
    }
    eprintln!("tables (time scale {}):", r.time_scale);
    for s in &r.streams {
        let flags: Vec<String> = s.flag_counts.iter().map(|(k, v)| format!("{k} {v}")).collect();
        eprintln!(
            "  {:<12} {:>10} rows  t {}..{} s  dt {:.6} s  missing {}  {}",
            s.table,
            s.rows,
            secs(s.series.first_t_ns),
            secs(s.series.last_t_ns),
            s.nominal_dt_ns as f64 * 1e-9,
            s.series.missing_samples,
            if flags.is_empty() { "no flags".to_string() } else { flags.join(", ") }
        );
    }
    if let Some(c) = &r.clock_offset_b_vs_a {
        match (&c.track, c.median_offset_b_minus_a_ns) {
            (Some(t), Some(m)) => {
                let (first, last) = (&t.knots[0], &t.knots[t.knots.len() - 1]);
                eprintln!(
                    "clock offset B − A: tracked over {} windows ({} rejected, {} steps): {:.1} µs at {:.0} s → {:.1} µs at {:.0} s (median {:.1} µs, MAD {:.1} µs)",
                    t.knots.len(),
                    c.estimates_rejected,
                    t.steps.len(),
                    first.offset_ns * 1e-3,
                    first.t_ns as f64 * 1e-9,
                    last.offset_ns * 1e-3,
                    last.t_ns as f64 * 1e-9,
                    m as f64 * 1e-3,
                    c.mad_ns.unwrap_or(0) as f64 * 1e-3
                )
            }
            _ => eprintln!(
                "clock offset B − A: unobservable ({})",
                c.unobservable_reason.as_deref().unwrap_or("no estimate")
            ),
        }
    }
    for (sys, l) in &r.imu_encoder_latency {
        eprintln!(
            "IMU–encoder latency of {}: {:.3} ± {:.3} ms over {} moves (the joint replay applies it beyond 3σ)",
            sys.letter(),
            l.latency_ns * 1e-6,
            l.sigma_ns * 1e-6,
            l.moves_used
        );
    }
    eprintln!("rejected records: {}", r.rejected_total);
    if r.losses.is_empty() {
        eprintln!("result: {}", r.exit_reason);
    } else {
        eprintln!("result: DATA LOSS (exit 3):");
        for l in &r.losses {
            eprintln!("  - {l}");
        }
    }
}
