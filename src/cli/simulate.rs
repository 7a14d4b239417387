//! `rinspipe simulate SCENARIO.toml --out LOG.mcap`

use std::path::PathBuf;

use anyhow::Context;
use rinspipe::dataset::atomic::AtomicFile;
use rinspipe::dataset::direct::DirectWriter;
use rinspipe::sim::scenario::{simulate, Scenario};

use super::{usage, Failure, EXIT_OK};

#[derive(clap::Args)]
pub struct Args {
    /// Scenario file (TOML).
    scenario: PathBuf,
    /// Output MCAP log.
    #[arg(long, short)]
    out: PathBuf,
    /// Override the scenario's seed.
    #[arg(long)]
    seed: Option<u64>,
    /// Override the scenario's duration, s.
    #[arg(long)]
    duration_s: Option<f64>,
    /// What to do when the output exists.
    #[arg(long, value_parser = ["error", "skip", "overwrite"], default_value = "error")]
    if_exists: String,
}

pub fn run(a: Args, quiet: bool) -> Result<i32, Failure> {
    // A scenario file may carry pipeline sections ([run], [study], ...): the pipeline loader
    // separates them (and applies RINSPIPE_* overrides).
    let resolved = super::config::load_job(Some(&a.scenario))?;
    let mut s: Scenario = resolved.scenario.ok_or_else(|| {
        usage(format!(
            "{}: no scenario in this file (top-level keys name, duration_s, systems, ...)",
            a.scenario.display()
        ))
    })?;
    if let Some(seed) = a.seed {
        s.seed = seed;
    }
    if let Some(d) = a.duration_s {
        s.duration_s = d;
    }
    if a.out.exists() {
        match a.if_exists.as_str() {
            "skip" => return Ok(EXIT_OK),
            "overwrite" => {}
            _ => return Err(usage(format!("{} exists; pass --if-exists overwrite or skip", a.out.display()))),
        }
    }
    let started = std::time::Instant::now();
    let mut f = AtomicFile::create(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let w = DirectWriter::new(f.file_mut()).with_context(|| format!("writing {}", a.out.display()))?;
    let (_, report) = simulate(&s, w)?;
    f.commit().with_context(|| format!("writing {}", a.out.display()))?;
    if !quiet {
        let wall = started.elapsed().as_secs_f64();
        eprintln!(
            "simulate {}: {} messages ({:?} IMU samples, dropped {:?}, duplicated {:?}) in {wall:.2} s → {}",
            s.name,
            report.messages,
            report.imu_samples,
            report.dropped,
            report.duplicated,
            a.out.display()
        );
    }
    Ok(EXIT_OK)
}
