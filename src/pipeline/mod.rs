//! The whole pipeline from one config: simulate (when the config has a scenario) or take
//! logs → ingest → replay (every configured mode) → report, into one output directory with a
//! `run.json` written last; and the Monte Carlo `study` over seeds.
//!
//! Config: one TOML file. It may itself be a scenario (the top-level keys of `sim::scenario`)
//! with pipeline sections `[run]`, `[study]`, `[ingest]`, `[replay]`, `[joint]`, `[report]`, so
//! `rinspipe study sample-data/paper-typical-static.toml` needs no second file. Precedence:
//! command line > environment (`RINSPIPE_<SECTION>__<KEY>=<TOML value>`, nested keys joined by
//! `__`) > file > defaults. Unknown keys and bad values are errors naming the key's path.

mod exec;
pub mod slurm;
pub mod sweep;

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::fusion::JointConfig;
use crate::ingest::IngestOptions;
use crate::replay::{Mode, ReplayConfig};
use crate::report::ReportOptions;
use crate::sim::scenario::Scenario;

pub use exec::{
    execute_run, execute_study, execute_study_step, plan, ExecOptions, IfExists, Outcome, RunOverrides, RunPlan,
    StudyOutcome, StudyStep,
};

/// Replay modes a run performs by default: the paper's comparison.
pub const DEFAULT_MODES: [Mode; 3] = Mode::ALL;
/// Sections that belong to the pipeline; every other top-level key is the inline scenario.
const SECTIONS: [&str; 6] = ["run", "study", "ingest", "replay", "joint", "report"];
/// The bundled sample config that `rinspipe run` uses with no argument.
pub const SAMPLE_CONFIG: &str = "sample-data/sample-run.toml";

#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// A bad or inconsistent config (exit 2).
    #[error("{0}")]
    Config(String),
    /// Outputs exist and `--if-exists` says not to touch them (exit 2).
    #[error("{0}")]
    Exists(String),
    /// A thread that panicked or could not start (exit 1).
    #[error("internal error: {0}")]
    Internal(String),
    #[error(transparent)]
    Sim(#[from] crate::sim::scenario::SimError),
    #[error(transparent)]
    Ingest(#[from] crate::ingest::IngestError),
    /// (Display names the mode; the cause follows in the error chain.)
    #[error("replay {mode}")]
    Replay { mode: Mode, source: crate::replay::ReplayError },
    #[error(transparent)]
    Report(#[from] crate::report::ReportError),
    #[error("{path}: {source}")]
    Io { path: String, source: std::io::Error },
}

/// `[run]`
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RunSection {
    /// Output directory (relative to the working directory); default `out/<name>`.
    pub out: Option<PathBuf>,
    /// Scenario file to simulate, relative to the config file; the config's top-level keys, if
    /// any, override its keys (a whole config file may be named: its scenario part is used).
    pub scenario: Option<PathBuf>,
    /// Logs to ingest instead of simulating, relative to the config file.
    pub logs: Vec<PathBuf>,
    /// Replay modes, in order.
    pub modes: Vec<Mode>,
    /// Keep the simulated log in the output directory (a 72 h log is about 10.5 GB); the direct
    /// path (`log = "direct"`) writes none.
    pub keep_log: bool,
    /// Overrides the scenario's seed.
    pub seed: Option<u64>,
    /// How a simulated run reaches ingest: through an MCAP log (default) or in memory.
    pub log: LogPath,
    /// Keep the IMU and turntable tables (default); `false` removes them after the report, and
    /// on the direct path sends the IMU rows through a transient spool instead (a 72 h seed's
    /// tables are ~5 GB and most of its time to write).
    pub keep_sensor_tables: bool,
}

impl Default for RunSection {
    fn default() -> Self {
        Self {
            out: None,
            scenario: None,
            logs: Vec::new(),
            modes: DEFAULT_MODES.to_vec(),
            keep_log: true,
            seed: None,
            log: LogPath::Mcap,
            keep_sensor_tables: true,
        }
    }
}

/// How a simulated run's messages reach ingest.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum LogPath {
    /// Written as an MCAP log, which ingest reads: the log a real logger would leave (and a
    /// test of every decoder on the way).
    #[default]
    Mcap,
    /// Handed to ingest in memory ([`crate::ingest::memory`]): the same messages in the same
    /// order, so the same tables, without encoding, compressing, writing and reading the log
    /// (a 72 h seed's is 10.5 GB and most of a seed's time).
    Direct,
}

/// `[study]`
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StudySection {
    /// Number of seeds.
    pub seeds: u64,
    pub first_seed: u64,
    /// Seeds run in parallel (0: one per core).
    pub jobs: usize,
    /// Keep each seed's simulated log.
    pub keep_logs: bool,
    /// Keep each seed's IMU and turntable tables (a 72 h seed's are ~5 GB); the nav tables,
    /// reference/truth tables, `ingest.json` and reports are always kept.
    pub keep_sensor_tables: bool,
    /// How each seed's messages reach ingest (default: `run.log`).
    pub log: Option<LogPath>,
    /// Dotted config keys → the values each takes: a study over every variant
    /// (`DIR/variant=<name>/seed=<n>/`), see [`sweep`].
    pub sweep: sweep::Sweep,
    pub sweep_mode: sweep::SweepMode,
    /// The variants' names, in order (default: from the keys and values).
    pub sweep_names: Vec<String>,
    /// What `--executor slurm` asks of the scheduler.
    pub slurm: slurm::SlurmSection,
}

impl Default for StudySection {
    fn default() -> Self {
        Self {
            seeds: 8,
            first_seed: 1,
            jobs: 0,
            keep_logs: false,
            keep_sensor_tables: false,
            log: None,
            sweep: Default::default(),
            sweep_mode: Default::default(),
            sweep_names: Vec::new(),
            slurm: Default::default(),
        }
    }
}

/// Every stage's options.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct PipelineConfig {
    pub run: RunSection,
    pub study: StudySection,
    pub ingest: IngestOptions,
    pub replay: ReplayConfig,
    pub joint: JointConfig,
    pub report: ReportOptions,
}

/// A loaded config: the stages' options, the scenario (inline or from `run.scenario`) and
/// where it all came from.
#[derive(Debug, Clone)]
pub struct Resolved {
    pub config: PipelineConfig,
    pub scenario: Option<Scenario>,
    /// Where `run.scenario`, `run.logs` are relative to.
    pub base_dir: PathBuf,
    /// The config file, or "defaults".
    pub source: String,
    /// Environment overrides applied, as `section.key` paths.
    pub env_overrides: Vec<String>,
    /// Pipeline keys of the `run.scenario` file (dotted, e.g. `joint.estimate`) that this config
    /// does not set and so does not use — only the file's scenario part is taken: e.g. a
    /// realistic scenario's `joint.estimate = "apply"`. Logged as a warning, kept in run.json.
    pub unused_scenario_keys: Vec<String>,
}

impl Resolved {
    /// The checks across sections (also after command-line overrides): a scenario or logs, not
    /// both; a valid scenario; known, non-empty modes; report options; at least one seed.
    pub fn validate(&self) -> Result<(), PipelineError> {
        let source = &self.source;
        if self.scenario.is_some() && !self.config.run.logs.is_empty() {
            return Err(PipelineError::Config(format!(
                "{source}: both a scenario and run.logs; a run either simulates or ingests logs"
            )));
        }
        if let Some(s) = &self.scenario {
            s.validate().map_err(|e| PipelineError::Config(format!("{source}: {e}")))?;
        }
        if self.config.run.modes.is_empty() {
            return Err(PipelineError::Config(format!("{source}: run.modes is empty")));
        }
        self.config.report.validate().map_err(|e| PipelineError::Config(format!("{source}: {e}")))?;
        self.config.ingest.validate().map_err(|e| PipelineError::Config(format!("{source}: {e}")))?;
        if self.config.study.seeds == 0 {
            return Err(PipelineError::Config(format!("{source}: study.seeds must be at least 1")));
        }
        self.config.study.slurm.validate().map_err(|e| PipelineError::Config(format!("{source}: {e}")))?;
        Ok(())
    }

    /// Name of the run: the scenario's, else the first log's stem, else the config's stem.
    pub fn name(&self) -> String {
        if let Some(s) = &self.scenario {
            return s.name.clone();
        }
        if let Some(l) = self.config.run.logs.first() {
            return l.file_stem().and_then(|s| s.to_str()).unwrap_or("run").to_string();
        }
        Path::new(&self.source).file_stem().and_then(|s| s.to_str()).unwrap_or("run").to_string()
    }

    /// The resolved config as one JSON value (what every output embeds and `config show` prints).
    pub fn to_json(&self) -> serde_json::Value {
        let mut v = serde_json::to_value(&self.config).unwrap_or_default();
        if let (Some(o), Some(s)) = (v.as_object_mut(), &self.scenario) {
            o.insert("scenario".into(), serde_json::to_value(s).unwrap_or_default());
        }
        v
    }

    /// The resolved config as TOML: the scenario's keys at the top, then the sections.
    pub fn to_toml(&self) -> String {
        let mut out = String::new();
        if let Some(s) = &self.scenario {
            out.push_str(&toml::to_string(s).unwrap_or_default());
            out.push('\n');
        }
        out.push_str(
            &toml::to_string(&self.config).unwrap_or_else(|e| format!("# (not representable as TOML: {e})\n")),
        );
        out
    }
}

/// Applies `RINSPIPE_<SECTION>__<KEY>[__<SUBKEY>...]=<value>` overrides to a parsed config
/// table. Values are TOML (`3`, `true`, `"a"`, `[1, 2]`); a value that is not TOML is a string.
/// Variables without `__` (RINSPIPE_LOG, …) are not config.
fn apply_env(table: &mut toml::Table, env: &[(String, String)]) -> Result<Vec<String>, PipelineError> {
    let mut applied = Vec::new();
    for (k, v) in env {
        let Some(rest) = k.strip_prefix("RINSPIPE_") else { continue };
        if !rest.contains("__") {
            continue;
        }
        let path: Vec<String> = rest.split("__").map(|p| p.to_ascii_lowercase()).collect();
        if path.iter().any(|p| p.is_empty()) {
            return Err(PipelineError::Config(format!("environment {k}: empty key segment")));
        }
        let value = toml::from_str::<toml::Table>(&format!("v = {v}"))
            .ok()
            .and_then(|mut t| t.remove("v"))
            .unwrap_or_else(|| toml::Value::String(v.clone()));
        let mut t = &mut *table;
        for p in &path[..path.len() - 1] {
            let e = t.entry(p.clone()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
            t = e
                .as_table_mut()
                .ok_or_else(|| PipelineError::Config(format!("environment {k}: `{p}` is not a table in the config")))?;
        }
        t.insert(path[path.len() - 1].clone(), value);
        applied.push(path.join("."));
    }
    Ok(applied)
}

/// [`from_value`] of a JSON value (a sweep's variant).
fn from_value_json<T: serde::de::DeserializeOwned>(v: serde_json::Value, what: &str) -> Result<T, PipelineError> {
    serde_path_to_error::deserialize(v).map_err(|e| {
        let p = e.path().to_string();
        let key = if p == "." || p.is_empty() {
            what.to_string()
        } else if what.is_empty() {
            p
        } else {
            format!("{what}.{p}")
        };
        PipelineError::Config(format!("{key}: {}", e.inner()))
    })
}

/// The dotted paths of the keys under `file` (a pipeline section of a `run.scenario` file, at
/// `path`) that `own` (the config's) does not have.
fn missing_keys(file: &toml::Value, own: Option<&toml::Value>, path: &str, out: &mut Vec<String>) {
    let own_table = match own {
        Some(toml::Value::Table(o)) => Some(o),
        // The config sets this key itself (a value, or a table where the file has a value).
        Some(_) => return,
        None => None,
    };
    match file {
        toml::Value::Table(f) => {
            for (k, v) in f {
                missing_keys(v, own_table.and_then(|o| o.get(k)), &format!("{path}.{k}"), out);
            }
        }
        _ if own.is_none() => out.push(path.to_string()),
        _ => {}
    }
}

fn from_value<T: serde::de::DeserializeOwned>(v: toml::Value, what: &str) -> Result<T, PipelineError> {
    serde_path_to_error::deserialize(v).map_err(|e| {
        let p = e.path().to_string();
        let key = if p == "." || p.is_empty() { what.to_string() } else { format!("{what}.{p}") };
        PipelineError::Config(format!("{key}: {}", e.inner()))
    })
}

/// Parses a config text (`source` names it in errors; `base_dir` resolves its relative paths).
pub fn parse(text: &str, source: &str, base_dir: &Path, env: &[(String, String)]) -> Result<Resolved, PipelineError> {
    let mut table: toml::Table = toml::from_str(text).map_err(|e| PipelineError::Config(format!("{source}: {e}")))?;
    let env_overrides = apply_env(&mut table, env)?;
    let mut sections = toml::Table::new();
    for s in SECTIONS {
        if let Some(v) = table.remove(s) {
            if !v.is_table() {
                return Err(PipelineError::Config(format!("{source}: `{s}` must be a table ([{s}])")));
            }
            sections.insert(s.to_string(), v);
        }
    }
    let own = sections.clone();
    let config: PipelineConfig = from_value(toml::Value::Table(sections), "")
        .map_err(|e| PipelineError::Config(format!("{source}: {}", e.to_string().trim_start_matches('.'))))?;
    let mut unused_scenario_keys = Vec::new();
    let scenario = match &config.run.scenario {
        // A scenario file (its pipeline sections, if it is a whole config, left aside), with the
        // config's own top-level keys over it: a variant of a committed scenario.
        Some(p) => {
            let path = base_dir.join(p);
            let t = std::fs::read_to_string(&path)
                .map_err(|e| PipelineError::Config(format!("{source}: run.scenario {}: {e}", path.display())))?;
            let mut base: toml::Table =
                toml::from_str(&t).map_err(|e| PipelineError::Config(format!("{}: {e}", path.display())))?;
            for s in SECTIONS {
                if let Some(v) = base.remove(s) {
                    missing_keys(&v, own.get(s), s, &mut unused_scenario_keys);
                }
            }
            if !unused_scenario_keys.is_empty() {
                tracing::warn!(
                    "{}: {} not used: run.scenario takes the file's scenario part only (set them in {source} to use them)",
                    path.display(),
                    unused_scenario_keys.join(", ")
                );
            }
            merge(&mut base, table);
            let s: Scenario = from_value(toml::Value::Table(base), "scenario").map_err(|e| {
                PipelineError::Config(format!("{} with {source}'s top-level keys over it: {e}", path.display()))
            })?;
            s.validate().map_err(|e| PipelineError::Config(format!("{}: {e}", path.display())))?;
            Some(s)
        }
        None if table.is_empty() => None,
        None => Some(
            from_value(toml::Value::Table(table), "scenario")
                .map_err(|e| PipelineError::Config(format!("{source}: {e} (top-level keys are the scenario's)")))?,
        ),
    };
    let r = Resolved {
        config,
        scenario,
        base_dir: base_dir.to_path_buf(),
        source: source.to_string(),
        env_overrides,
        unused_scenario_keys,
    };
    r.validate()?;
    Ok(r)
}

/// `over`'s keys into `base`, tables merged key by key (a value replaces a value).
fn merge(base: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

/// Loads a config file, or the bundled sample config when `path` is none (looked up in the
/// working directory, then beside the crate's sources, so `cargo run -- run` works anywhere in
/// a clone).
pub fn load(path: Option<&Path>, env: &[(String, String)]) -> Result<Resolved, PipelineError> {
    let p = match path {
        Some(p) => p.to_path_buf(),
        None => {
            let here = PathBuf::from(SAMPLE_CONFIG);
            let crate_dir = Path::new(env!("CARGO_MANIFEST_DIR")).join(SAMPLE_CONFIG);
            if here.exists() {
                here
            } else if crate_dir.exists() {
                crate_dir
            } else {
                return Err(PipelineError::Config(format!(
                    "no config given and the bundled {SAMPLE_CONFIG} is not here or at {}",
                    crate_dir.display()
                )));
            }
        }
    };
    let text =
        std::fs::read_to_string(&p).map_err(|e| PipelineError::Config(format!("config {}: {e}", p.display())))?;
    let base = p.parent().map(Path::to_path_buf).unwrap_or_default();
    parse(&text, &p.display().to_string(), &base, env)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::{Classify, ErrorClass};

    const SCENARIO: &str = r#"
name = "t"
duration_s = 10.0
[systems.a]
turntable = { preset = "none" }
"#;

    #[test]
    fn a_scenario_file_with_sections_is_a_pipeline_config() {
        let text = format!(
            "{SCENARIO}\n[run]\nmodes = [\"single-a\"]\n[study]\nseeds = 3\n[replay.output]\nperiod_s = 60.0\n"
        );
        let r = parse(&text, "x.toml", Path::new("."), &[]).unwrap();
        assert_eq!(r.scenario.as_ref().unwrap().name, "t");
        assert_eq!(r.config.run.modes, vec![Mode::SingleA]);
        assert_eq!(r.config.study.seeds, 3);
        assert_eq!(r.config.replay.output.period_s, 60.0);
        assert_eq!(r.name(), "t");
    }

    #[test]
    fn unknown_keys_name_their_path() {
        let e = parse("[replay.initial]\nsourc = \"truth\"\n", "c.toml", Path::new("."), &[]).unwrap_err();
        let m = e.to_string();
        assert!(m.contains("replay.initial") && m.contains("sourc"), "{m}");
        assert!(e.class() == ErrorClass::Usage);
        let e = parse(&format!("{SCENARIO}\nbogus = 1\n"), "c.toml", Path::new("."), &[]).unwrap_err();
        assert!(e.to_string().contains("bogus"), "{e}");
        let e = parse("[run]\nmodes = [\"joint\", \"single-c\"]\n", "c.toml", Path::new("."), &[]).unwrap_err();
        assert!(e.to_string().contains("single-c"), "{e}");
    }

    #[test]
    fn a_scenario_file_with_the_configs_keys_over_it() {
        // The self-aligned static study: the static one's scenario (a whole config: its pipeline
        // sections are left aside) running 74 h instead of 72.
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("sample-data");
        let r = load(Some(&dir.join("paper-typical-static-aligned.toml")), &[]).unwrap();
        let base = load(Some(&dir.join("paper-typical-static.toml")), &[]).unwrap();
        let (s, b) = (r.scenario.unwrap(), base.scenario.unwrap());
        assert_eq!(s.duration_s, 266_400.0);
        assert_eq!(s.systems, b.systems);
        assert_eq!(s.motion, b.motion);
        assert_eq!(r.config.replay.initial.source, crate::replay::InitialSource::Align);
        assert_eq!(r.config.study.seeds, 8);
        assert!(r.unused_scenario_keys.is_empty(), "{:?}", r.unused_scenario_keys);
        // The realistic study's self-aligned config sets the file's pipeline keys; a config that
        // does not would silently drop `joint.estimate = "apply"`: each key is named, also
        // inside a section the config has, and with the section given only by the environment.
        let r = load(Some(&dir.join("paper-realistic-static-aligned.toml")), &[]).unwrap();
        assert!(r.unused_scenario_keys.is_empty(), "{:?}", r.unused_scenario_keys);
        assert_eq!(r.config.joint.estimate, crate::fusion::EstimateUse::Apply);
        let text = "[run]\nscenario = \"paper-realistic-static.toml\"\n[replay.initial]\nsource = \"truth\"\n";
        let env = [("RINSPIPE_JOINT__MOUNTING_PRIOR_ARCSEC".to_string(), "5".to_string())];
        let r = parse(text, "c.toml", &dir, &env).unwrap();
        assert_eq!(
            r.unused_scenario_keys,
            [
                "run.keep_log",
                "run.modes",
                "study.seeds",
                "replay.bridge_gaps_s",
                "replay.vertical.height_m",
                "replay.vertical.mode",
                "joint.estimate"
            ]
        );
        // A nested key overrides one key of its table, the rest kept.
        let text = "[run]\nscenario = \"paper-typical-static.toml\"\n[systems.b]\nclock_offset_ns = 7\n";
        let r = parse(text, "c.toml", &dir, &[]).unwrap();
        let s = r.scenario.unwrap();
        assert_eq!(s.systems["b"].clock_offset_ns, 7);
        assert_eq!(s.systems["b"].lever_arm_m, b.systems["b"].lever_arm_m);
        let e = parse("duration_s = \"x\"\n[run]\nscenario = \"paper-typical-static.toml\"\n", "c.toml", &dir, &[])
            .unwrap_err();
        assert!(e.to_string().contains("duration_s") && e.to_string().contains("paper-typical-static.toml"), "{e}");
    }

    #[test]
    fn environment_overrides_the_file_and_is_typed() {
        let env = vec![
            ("RINSPIPE_REPLAY__OUTPUT__PERIOD_S".to_string(), "5".to_string()),
            ("RINSPIPE_REPORT__BASELINE_MODE".to_string(), "single-b".to_string()),
            ("RINSPIPE_LOG".to_string(), "debug".to_string()),
        ];
        let r = parse("[replay.output]\nperiod_s = 60.0\n", "c.toml", Path::new("."), &env).unwrap();
        assert_eq!(r.config.replay.output.period_s, 5.0);
        assert_eq!(r.config.report.baseline_mode, Mode::SingleB);
        assert_eq!(r.env_overrides, vec!["replay.output.period_s", "report.baseline_mode"]);
        let bad = vec![("RINSPIPE_REPLAY__NOPE".to_string(), "1".to_string())];
        assert!(parse("", "c.toml", Path::new("."), &bad).unwrap_err().to_string().contains("nope"));
    }

    #[test]
    fn show_round_trips() {
        let r = parse(&format!("{SCENARIO}\n[run]\nmodes = [\"joint\"]\n"), "c.toml", Path::new("."), &[]).unwrap();
        let again = parse(&r.to_toml(), "shown", Path::new("."), &[]).unwrap();
        assert_eq!(again.config, r.config);
        assert_eq!(again.scenario, r.scenario);
    }

    #[test]
    fn scenario_and_logs_exclude_each_other() {
        let e = parse(&format!("{SCENARIO}\n[run]\nlogs = [\"a.mcap\"]\n"), "c.toml", Path::new("."), &[]).unwrap_err();
        assert!(e.to_string().contains("both"), "{e}");
    }
}
