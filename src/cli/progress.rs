//! Progress: an indicatif bar on an attended terminal, a log line every few seconds otherwise.

use std::io::IsTerminal;
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressStyle};

pub struct Progress {
    bar: Option<ProgressBar>,
    unit: Unit,
    last_log: Instant,
    every: Duration,
    /// The last `done` logged (seed-runs: a line at each one finished).
    logged: Option<u64>,
}

/// What the figures count.
#[derive(Clone, Copy, PartialEq)]
pub enum Unit {
    /// Bytes of the logs read.
    Bytes,
    /// Seconds of the scenario simulated (the direct path, where there is no log).
    SimulatedSeconds,
    /// Seed-runs of a study finished (`count`: running); off a terminal a line at each one.
    SeedRuns,
}

impl Progress {
    pub fn new(enabled: bool, what: &str, unit: Unit) -> Self {
        let bar = (enabled && std::io::stderr().is_terminal()).then(|| {
            let b = ProgressBar::new(0);
            let template = match unit {
                Unit::Bytes => "{prefix} [{bar:40}] {bytes}/{total_bytes} {bytes_per_sec} {msg} ETA {eta}",
                Unit::SimulatedSeconds => "{prefix} [{bar:40}] {pos}/{len} s of the scenario {msg} ETA {eta}",
                Unit::SeedRuns => "{prefix} [{bar:40}] {pos}/{len} seed-runs {msg} {elapsed_precise} ETA {eta}",
            };
            b.set_style(
                ProgressStyle::with_template(template)
                    .unwrap_or_else(|_| ProgressStyle::default_bar())
                    .progress_chars("=> "),
            );
            b.set_prefix(what.to_string());
            b
        });
        Self { bar, unit, last_log: Instant::now(), every: Duration::from_secs(5), logged: None }
    }

    /// `count`: rows written (a log's ingest) or messages handed to ingest (the direct path).
    pub fn update(&mut self, done: u64, total: u64, count: u64) {
        let (unit, counted) = match self.unit {
            Unit::Bytes => ("bytes", "rows"),
            Unit::SimulatedSeconds => ("s of the scenario", "messages"),
            Unit::SeedRuns => ("seed-runs", "running"),
        };
        if let Some(b) = &self.bar {
            b.set_length(total);
            b.set_position(done);
            b.set_message(format!("{count} {counted}"));
        } else if self.unit == Unit::SeedRuns {
            if self.logged != Some(done) {
                self.logged = Some(done);
                tracing::info!("study: {done}/{total} seed-runs finished, {count} running");
            }
        } else if self.last_log.elapsed() >= self.every {
            self.last_log = Instant::now();
            let pct = if total > 0 { 100.0 * done as f64 / total as f64 } else { 0.0 };
            tracing::info!("progress: {done}/{total} {unit} ({pct:.1} %), {count} {counted}");
        }
    }

    pub fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}
