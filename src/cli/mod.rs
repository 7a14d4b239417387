//! Command line: one module per verb, progress and logging setup, and the one place where
//! outcomes become exit codes.

mod config;
mod ingest;
mod inspect;
mod progress;
mod replay;
mod report;
mod run;
mod simulate;

use clap::{Parser, Subcommand};
use rinspipe::error::ErrorClass;

/// Exit codes, documented in `--help` and in every run summary.
pub const EXIT_OK: i32 = 0;
pub const EXIT_USAGE: i32 = ErrorClass::Usage.exit_code();
pub const EXIT_DATA_LOSS: i32 = ErrorClass::DataLoss.exit_code();

const AFTER_HELP: &str = "Exit codes:\n  0  success\n  1  failure (I/O, unreadable input, internal error)\n  2  usage or configuration error\n  3  finished, but records were rejected or unreadable (details on stderr and in the run summary)";

#[derive(Parser)]
#[command(name = "rinspipe", version, about = "Dual rotating-INS log pipeline: MCAP ingest to Parquet, strapdown replay and joint fusion, error reports", after_help = AFTER_HELP)]
pub struct Cli {
    /// More log output (-v debug, -vv trace).
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    verbose: u8,
    /// Only errors on stderr.
    #[arg(short, long, global = true)]
    quiet: bool,
    /// Log line format on stderr.
    #[arg(long, value_parser = ["text", "json"], default_value = "text", global = true)]
    log_format: String,
    /// Hide progress bars.
    #[arg(long, global = true)]
    no_progress: bool,
    /// Also write every log event at debug level, as JSON lines, to this file.
    #[arg(long, global = true)]
    log_file: Option<std::path::PathBuf>,
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Read logs (MCAP, PSINS .imu, KF-GINS text) into Parquet tables, accounting for every record.
    #[command(after_help = AFTER_HELP)]
    Ingest(Box<ingest::Args>),
    /// Summarise a log or an ingested dataset (channels, counts, rates, time span, gaps).
    #[command(after_help = AFTER_HELP)]
    Inspect(inspect::Args),
    /// Strapdown mechanization of one system's IMU table of a dataset (pure inertial).
    #[command(after_help = AFTER_HELP)]
    Replay(Box<replay::Args>),
    /// Write a dual-RINS MCAP log with exact truth from a scenario (motion, turntables, sensor errors).
    #[command(after_help = AFTER_HELP)]
    Simulate(simulate::Args),
    /// Error statistics of nav tables against their dataset's truth or reference: Parquet
    /// time series, summary, windows, ensembles, report.md and PNG/SVG plots.
    #[command(after_help = AFTER_HELP)]
    Report(report::Args),
    /// The whole pipeline from one config: simulate or logs → ingest → replays → report, with
    /// run.json. No argument: the bundled sample.
    #[command(after_help = AFTER_HELP)]
    Run(run::RunArgs),
    /// Monte Carlo over seeds of a scenario (parallel), then the ensemble report.
    #[command(after_help = AFTER_HELP)]
    Study(run::StudyArgs),
    /// Show the resolved config (defaults < file < RINSPIPE_<SECTION>__<KEY> environment).
    #[command(after_help = AFTER_HELP)]
    Config(config::Args),
}

/// A failure with its exit code.
pub struct Failure {
    pub code: i32,
    pub err: anyhow::Error,
}

impl<E: Into<anyhow::Error>> From<E> for Failure {
    fn from(e: E) -> Self {
        let err = e.into();
        let code = rinspipe::error::class_of(err.as_ref()).exit_code();
        Failure { code, err }
    }
}

/// `--system`: a or b.
pub fn system_arg(s: &str) -> Result<rinspipe::log::System, String> {
    rinspipe::log::System::parse(s).ok_or_else(|| format!("{s:?}: expected a or b"))
}

/// `--time-scale`: utc, gps, tai, relative or unknown.
pub fn time_scale_arg(s: &str) -> Result<rinspipe::time::TimeScale, String> {
    rinspipe::time::TimeScale::parse(s).ok_or_else(|| format!("{s:?}: expected utc, gps, tai, relative or unknown"))
}

pub fn usage(msg: impl Into<String>) -> Failure {
    Failure { code: EXIT_USAGE, err: anyhow::anyhow!(msg.into()) }
}

pub struct Common {
    pub progress: bool,
    pub quiet: bool,
}

pub fn main() -> i32 {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let code = if e.use_stderr() { EXIT_USAGE } else { EXIT_OK };
            let _ = e.print();
            return code;
        }
    };
    init_logging(&cli);
    let common = Common {
        progress: !cli.no_progress && !cli.quiet && std::env::var_os("NO_PROGRESS").is_none(),
        quiet: cli.quiet,
    };
    let r = match cli.cmd {
        Cmd::Ingest(a) => ingest::run(*a, &common),
        Cmd::Inspect(a) => inspect::run(a),
        Cmd::Replay(a) => replay::run(*a, common.quiet),
        Cmd::Simulate(a) => simulate::run(a, common.quiet),
        Cmd::Report(a) => report::run(a, common.quiet),
        Cmd::Run(a) => run::run(a, &common),
        Cmd::Study(a) => run::study(a, &common),
        Cmd::Config(a) => config::run(a),
    };
    match r {
        Ok(code) => code,
        Err(f) => {
            eprintln!("rinspipe: error: {:#}", f.err);
            f.code
        }
    }
}

fn init_logging(cli: &Cli) {
    use tracing_subscriber::layer::SubscriberExt;
    use tracing_subscriber::util::SubscriberInitExt;
    use tracing_subscriber::{EnvFilter, Layer};
    let level = if cli.quiet {
        "error"
    } else {
        match cli.verbose {
            0 => "info",
            1 => "debug",
            _ => "trace",
        }
    };
    let filter = EnvFilter::try_from_env("RINSPIPE_LOG").unwrap_or_else(|_| EnvFilter::new(level));
    let no_color = std::env::var_os("NO_COLOR").is_some() || !std::io::IsTerminal::is_terminal(&std::io::stderr());
    let json = cli.log_format == "json";
    let stderr_layer = tracing_subscriber::fmt::layer().with_writer(std::io::stderr).with_target(false);
    let stderr_layer = if json {
        stderr_layer.json().with_filter(filter).boxed()
    } else {
        stderr_layer.with_ansi(!no_color).with_filter(filter).boxed()
    };
    // --log-file: full detail (debug) in JSON lines, whatever stderr shows.
    let file_layer = cli.log_file.as_ref().and_then(|p| match std::fs::File::create(p) {
        Ok(f) => Some(
            tracing_subscriber::fmt::layer()
                .json()
                .with_writer(std::sync::Mutex::new(f))
                .with_filter(EnvFilter::new("debug"))
                .boxed(),
        ),
        Err(e) => {
            eprintln!("rinspipe: warning: --log-file {}: {e}", p.display());
            None
        }
    });
    tracing_subscriber::registry().with(stderr_layer).with(file_layer).init();
}

#[cfg(test)]
mod tests {
    use super::*;
    use rinspipe::{ingest::IngestError, pipeline::PipelineError, replay::ReplayError, sim::scenario::SimError};
    const EXIT_FAILURE: i32 = ErrorClass::Failure.exit_code();

    /// A thread that panicked or could not start is a failure (1), never a usage error (2):
    /// the class of the error decides the code, wherever it is wrapped.
    #[test]
    fn internal_errors_exit_1_and_config_errors_2() {
        let code = |e: anyhow::Error| Failure::from(e).code;
        let replay = |source| PipelineError::Replay { mode: rinspipe::replay::Mode::Joint, source };
        assert_eq!(code(ReplayError::Internal("the mechanization thread panicked".into()).into()), EXIT_FAILURE);
        assert_eq!(code(replay(ReplayError::Internal("x".into())).into()), EXIT_FAILURE);
        assert_eq!(code(replay(ReplayError::Config("x".into())).into()), EXIT_USAGE);
        assert_eq!(code(IngestError::Internal("x".into()).into()), EXIT_FAILURE);
        assert_eq!(code(PipelineError::Ingest(IngestError::Internal("x".into())).into()), EXIT_FAILURE);
        assert_eq!(code(PipelineError::Ingest(IngestError::Usage("x".into())).into()), EXIT_USAGE);
        assert_eq!(code(PipelineError::Sim(SimError::Internal("x".into())).into()), EXIT_FAILURE);
        assert_eq!(code(PipelineError::Sim(SimError::Scenario("x".into())).into()), EXIT_USAGE);
        assert_eq!(code(PipelineError::Internal("x".into()).into()), EXIT_FAILURE);
        // A real panic, joined the way the replay joins its threads.
        let joined = std::thread::spawn(|| -> Result<(), ReplayError> { panic!("boom") })
            .join()
            .unwrap_or_else(|_| Err(ReplayError::Internal("a replay thread panicked".into())));
        assert_eq!(code(joined.unwrap_err().into()), EXIT_FAILURE);
        // A context around the error keeps its class.
        let e = anyhow::Error::from(ReplayError::Config("x".into())).context("replay joint");
        assert_eq!(code(e), EXIT_USAGE);
    }
}
