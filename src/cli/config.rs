//! The config file: one TOML with a section per stage (and optionally a scenario), layered
//! CLI > environment (`RINSPIPE_<SECTION>__<KEY>`) > file > defaults; unknown keys refused
//! (exit 2, the key's path named). `rinspipe config show` prints the resolved result.

use std::path::{Path, PathBuf};

use rinspipe::pipeline::{self, Resolved};

use super::{Failure, EXIT_OK};

fn env() -> Vec<(String, String)> {
    std::env::vars().filter(|(k, _)| k.starts_with("RINSPIPE_")).collect()
}

/// The config of `ingest`/`replay`/`report`: the file's sections, or the defaults (with the
/// environment applied either way).
pub fn load(path: Option<&Path>) -> Result<Resolved, Failure> {
    match path {
        Some(p) => Ok(pipeline::load(Some(p), &env())?),
        None => Ok(pipeline::parse("", "defaults", Path::new("."), &env())?),
    }
}

/// The config of `run`/`study`: the file, or the bundled sample config.
pub fn load_job(path: Option<&Path>) -> Result<Resolved, Failure> {
    Ok(pipeline::load(path, &env())?)
}

#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    cmd: ConfigCmd,
}

#[derive(clap::Subcommand)]
enum ConfigCmd {
    /// Print the resolved config (defaults < file < environment) on stdout.
    Show {
        /// Config file; without it, the bundled sample config that `rinspipe run` uses.
        config: Option<PathBuf>,
        #[arg(long, value_parser = ["toml", "json"], default_value = "toml")]
        format: String,
    },
}

pub fn run(a: Args) -> Result<i32, Failure> {
    match a.cmd {
        ConfigCmd::Show { config, format } => {
            let r = load_job(config.as_deref())?;
            if format == "json" {
                println!("{}", serde_json::to_string_pretty(&r.to_json()).unwrap_or_default());
            } else {
                println!(
                    "# resolved from {}{}",
                    r.source,
                    if r.env_overrides.is_empty() {
                        String::new()
                    } else {
                        format!("; environment: {}", r.env_overrides.join(", "))
                    }
                );
                if !r.unused_scenario_keys.is_empty() {
                    println!("# not used from run.scenario's file: {}", r.unused_scenario_keys.join(", "));
                }
                print!("{}", r.to_toml());
            }
            Ok(EXIT_OK)
        }
    }
}
