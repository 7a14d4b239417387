//! Running the stages: the plan (what will be written), its execution, and `run.json`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::Serialize;

use super::{PipelineError, Resolved};
use crate::dataset::{self, atomic::AtomicFile};
use crate::ingest::memory::ImuRows;
use crate::ingest::AnyMsg;
use crate::log::Stream;
use crate::replay::Mode;
use crate::report::{self, ReportOutputs, RunInput};

/// What to do when a run's outputs exist.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IfExists {
    Error,
    /// Skip when the existing `run.json` has the same fingerprint; refuse when it differs.
    Skip,
    Overwrite,
}

#[derive(Clone, Copy)]
pub struct ExecOptions {
    pub dry_run: bool,
    pub if_exists: IfExists,
}

/// Version of the `run.json` / `study.json` layout.
pub const RUN_SUMMARY_VERSION: u32 = 1;

/// Everything a run will read and write.
#[derive(Debug, Clone, Serialize)]
pub struct RunPlan {
    pub name: String,
    pub out: PathBuf,
    /// Simulated into `log`, when the config has a scenario.
    pub simulate: Option<u64>,
    pub logs: Vec<PathBuf>,
    pub dataset: PathBuf,
    pub navs: Vec<(Mode, PathBuf)>,
    pub report: PathBuf,
    pub run_json: PathBuf,
    pub keep_log: bool,
    /// How the simulated messages reach ingest (`mcap`: through `logs[0]`; `direct`: in memory,
    /// no log).
    pub log: super::LogPath,
    /// Keep the IMU and turntable tables after the run (else removed after the report; on the
    /// direct path the IMU rows then go through a transient spool instead of tables).
    pub keep_sensor_tables: bool,
    /// sha256 of the resolved config JSON and the inputs' paths and sizes: equal fingerprints
    /// mean the same job, which `--if-exists skip` may skip.
    pub fingerprint: String,
}

fn sha256_hex(b: &[u8]) -> String {
    use sha2::Digest;
    dataset::hex(&sha2::Sha256::digest(b))
}

/// `[run]` keys that do not change a run's outputs: where it writes, what it keeps, the route
/// of the messages (both routes give the same tables, tested).
const RUN_KEYS_NOT_IN_OUTPUTS: [&str; 4] = ["out", "keep_log", "log", "keep_sensor_tables"];

/// The config as a run's fingerprint sees it: the keys that differ from their defaults (so a
/// key a later version adds, at a default that keeps what earlier versions did, leaves their
/// runs skippable: a key added with `run.log` once made every finished seed-run "another
/// config"), without the keys that do not change a run's outputs (where it writes, whether it
/// keeps its log and tables, the route of the messages — both give the same tables, tested —
/// and the `[study]` section, whose sweep is already in each variant's config).
fn fingerprint_config(r: &Resolved) -> serde_json::Value {
    fn prune(v: &mut serde_json::Value, d: &serde_json::Value) {
        if let (Some(o), Some(d)) = (v.as_object_mut(), d.as_object()) {
            o.retain(|k, x| match d.get(k) {
                Some(dx) if dx == x => false,
                Some(dx) => {
                    prune(x, dx);
                    true
                }
                None => true,
            });
        }
    }
    let json = |x: serde_json::Result<serde_json::Value>| x.unwrap_or_default();
    let mut v = r.to_json();
    prune(&mut v, &json(serde_json::to_value(super::PipelineConfig::default())));
    if let Some(sc) = v.get_mut("scenario") {
        prune(sc, &json(serde_json::to_value(crate::sim::scenario::Scenario::default())));
        let d = json(serde_json::to_value(crate::sim::scenario::SystemSpec::default()));
        for sys in sc.get_mut("systems").and_then(|x| x.as_object_mut()).into_iter().flat_map(|o| o.values_mut()) {
            prune(sys, &d);
        }
    }
    if let Some(o) = v.as_object_mut() {
        o.remove("study");
        if let Some(run) = o.get_mut("run").and_then(|x| x.as_object_mut()) {
            for k in RUN_KEYS_NOT_IN_OUTPUTS {
                run.remove(k);
            }
        }
    }
    v
}

/// What a study (or the command line) sets for one run instead of its `[run]` section.
#[derive(Debug, Clone, Copy, Default)]
pub struct RunOverrides {
    pub seed: Option<u64>,
    pub keep_log: Option<bool>,
    pub log: Option<super::LogPath>,
    pub keep_sensor_tables: Option<bool>,
}

/// The plan of a run into `out` (the study passes each seed's directory, seed and settings).
pub fn plan(r: &Resolved, out: Option<&Path>, o: RunOverrides) -> Result<RunPlan, PipelineError> {
    let RunOverrides { seed, keep_log, log, keep_sensor_tables } = o;
    let c = &r.config;
    let name = r.name();
    let out =
        out.map(Path::to_path_buf).or_else(|| c.run.out.clone()).unwrap_or_else(|| PathBuf::from("out").join(&name));
    let seed = seed.or(c.run.seed);
    let log = log.unwrap_or(c.run.log);
    let direct = log == super::LogPath::Direct;
    // `run.keep_log` (default true) has nothing to keep on the direct path; a study's
    // `keep_logs = true` asks for logs it would not get.
    let keep_log = match keep_log {
        Some(true) if direct => {
            return Err(PipelineError::Config(format!(
                "{}: study.keep_logs asks for the seeds' logs, but the direct path (study.log / run.log = \"direct\") writes none",
                r.source
            )))
        }
        Some(k) => k,
        None => c.run.keep_log && !direct,
    };
    let (simulate, logs) = match &r.scenario {
        Some(s) if direct => (Some(seed.unwrap_or(s.seed)), Vec::new()),
        Some(s) => (Some(seed.unwrap_or(s.seed)), vec![out.join("log.mcap")]),
        None if direct => {
            return Err(PipelineError::Config(format!(
                "{}: run.log / study.log = \"direct\" hands a simulation to ingest: it needs a scenario, not run.logs",
                r.source
            )))
        }
        None if c.run.logs.is_empty() => {
            return Err(PipelineError::Config(format!(
                "{}: nothing to run: give a scenario (inline or run.scenario) or run.logs",
                r.source
            )))
        }
        None => (None, c.run.logs.iter().map(|l| r.base_dir.join(l)).collect()),
    };
    let navs: Vec<(Mode, PathBuf)> = c.run.modes.iter().map(|m| (*m, out.join(m.nav_file()))).collect();
    let mut fp = serde_json::json!({"config": fingerprint_config(r), "seed": simulate});
    if simulate.is_none() {
        let mut inputs = Vec::new();
        for l in &logs {
            let md =
                std::fs::metadata(l).map_err(|e| PipelineError::Config(format!("run.logs: {}: {e}", l.display())))?;
            inputs.push(serde_json::json!({"path": l.display().to_string(), "bytes": md.len()}));
        }
        fp["inputs"] = inputs.into();
    }
    let plan = RunPlan {
        name,
        dataset: out.join("dataset"),
        report: out.join("report"),
        run_json: out.join("run.json"),
        navs,
        simulate,
        logs,
        keep_log,
        log,
        keep_sensor_tables: keep_sensor_tables.unwrap_or(c.run.keep_sensor_tables),
        fingerprint: sha256_hex(fp.to_string().as_bytes()),
        out,
    };
    // Never write over an input.
    if plan.simulate.is_none() {
        let outputs: Vec<PathBuf> = [plan.dataset.clone(), plan.report.clone(), plan.run_json.clone()]
            .into_iter()
            .chain(plan.navs.iter().map(|n| n.1.clone()))
            .collect();
        for l in &plan.logs {
            let lc = l.canonicalize().unwrap_or_else(|_| l.clone());
            for o in &outputs {
                let oc = o.canonicalize().unwrap_or_else(|_| o.clone());
                if lc == oc || lc.starts_with(&oc) {
                    return Err(PipelineError::Config(format!(
                        "input {} lies in the output {}: choose another run.out",
                        l.display(),
                        o.display()
                    )));
                }
            }
        }
    }
    Ok(plan)
}

/// A stage's record in `run.json`.
#[derive(Debug, Clone, Serialize)]
pub struct StageRecord {
    pub stage: String,
    pub wall_s: f64,
    pub outputs: Vec<dataset::TableOutput>,
    pub detail: serde_json::Value,
}

/// The result of a run.
#[derive(Debug, Clone, Serialize)]
pub struct Outcome {
    pub plan: RunPlan,
    pub skipped: bool,
    pub exit_code: i32,
    pub exit_reason: String,
    pub stages: Vec<StageRecord>,
    /// The comparison table (markdown) of the run's modes.
    pub comparison: String,
    /// The transient files the run removed, relative to its directory (a log not kept, the IMU
    /// spools, the sensor tables not kept); of a skipped run, what the run that wrote its
    /// `run.json` recorded.
    pub removed: Vec<String>,
    #[serde(skip)]
    pub report: Option<ReportOutputs>,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> PipelineError + '_ {
    move |source| PipelineError::Io { path: path.display().to_string(), source }
}

/// Checks `--if-exists` against an existing `run.json`; `Ok(true)` means skip.
fn check_existing(r: &Resolved, plan: &RunPlan, if_exists: IfExists) -> Result<bool, PipelineError> {
    if !plan.run_json.exists() {
        return Ok(false);
    }
    let old: serde_json::Value =
        std::fs::read(&plan.run_json).ok().and_then(|b| serde_json::from_slice(&b).ok()).unwrap_or_default();
    let same = old["fingerprint"].as_str() == Some(plan.fingerprint.as_str());
    match if_exists {
        IfExists::Overwrite => Ok(false),
        IfExists::Skip if same && old["exit_code"].as_i64().is_some_and(|c| c == 0 || c == 3) => {
            match not_skippable(r, plan, &old) {
                None => Ok(true),
                Some(why) => Err(PipelineError::Exists(format!(
                    "{} exists from the same config, but {why}; not skipped: pass --if-exists overwrite",
                    plan.run_json.display()
                ))),
            }
        }
        IfExists::Skip => Err(PipelineError::Exists(format!(
            "{} exists from {} (fingerprint {}); not skipped: pass --if-exists overwrite or another output directory",
            plan.run_json.display(),
            if same { "the same job, which failed" } else { "another config or input" },
            old["fingerprint"].as_str().unwrap_or("none")
        ))),
        IfExists::Error => Err(PipelineError::Exists(format!(
            "{} exists; pass --if-exists skip (same job) or overwrite",
            plan.run_json.display()
        ))),
    }
}

/// Why a finished run with the same fingerprint is still not this job, if it is not: a default
/// that changed since (the fingerprint leaves keys at their defaults out, so a changed default
/// shows only in the full config `run.json` keeps), or a file this run is to keep that that
/// run did not keep.
fn not_skippable(r: &Resolved, plan: &RunPlan, old: &serde_json::Value) -> Option<String> {
    fn diff(a: &serde_json::Value, b: &serde_json::Value, path: &str, out: &mut Vec<String>) {
        match (a.as_object(), b.as_object()) {
            (Some(x), Some(y)) => {
                for (k, v) in x {
                    if let Some(w) = y.get(k) {
                        diff(v, w, &if path.is_empty() { k.clone() } else { format!("{path}.{k}") }, out);
                    }
                }
            }
            _ if a != b => out.push(format!("{path} = {a} then, {b} now")),
            _ => {}
        }
    }
    let mut changed = Vec::new();
    diff(&old["config"], &r.to_json(), "", &mut changed);
    let ignored = |p: &str| {
        p.starts_with("study.") || p.strip_prefix("run.").is_some_and(|k| RUN_KEYS_NOT_IN_OUTPUTS.contains(&k))
    };
    changed.retain(|p| !ignored(p.split(' ').next().unwrap_or_default()));
    if !changed.is_empty() {
        return Some(format!("a default changed since: {}", changed.join(", ")));
    }
    if plan.keep_log && plan.simulate.is_some() && plan.logs.iter().any(|l| !l.exists()) {
        return Some("that run did not keep its log".into());
    }
    if plan.keep_sensor_tables {
        let m = crate::dataset::manifest::IngestManifest::read(&plan.dataset).ok()?;
        let gone =
            m.outputs.iter().any(|o| SENSOR_TABLES.iter().any(|t| o.path.ends_with(t)) && !Path::new(&o.path).exists());
        if gone || !m.spooled.is_empty() {
            return Some("that run did not keep its sensor tables".into());
        }
    }
    None
}

/// Runs one job: simulate or the given logs → ingest → the replays → report → `run.json`.
/// `progress` gets ingest's (done, total, records) figures.
pub fn execute_run(
    r: &Resolved,
    plan: &RunPlan,
    opts: ExecOptions,
    progress: crate::ingest::Progress<'_>,
) -> Result<Outcome, PipelineError> {
    let mut out = Outcome {
        plan: plan.clone(),
        skipped: false,
        exit_code: 0,
        exit_reason: "ok".into(),
        stages: Vec::new(),
        comparison: String::new(),
        removed: Vec::new(),
        report: None,
    };
    if check_existing(r, plan, opts.if_exists)? {
        out.skipped = true;
        out.removed = recorded_removals(&plan.run_json).unwrap_or_else(|| planned_removals(plan));
        out.exit_reason = format!("skipped: {} exists with the same fingerprint", plan.run_json.display());
        return Ok(out);
    }
    if opts.dry_run {
        for l in plan.logs.iter().filter(|_| plan.simulate.is_none()) {
            std::fs::File::open(l).map_err(|e| PipelineError::Config(format!("run.logs: {}: {e}", l.display())))?;
        }
        out.exit_reason = "dry run: nothing written".into();
        return Ok(out);
    }
    let started_unix = unix_now();
    std::fs::create_dir_all(&plan.out).map_err(io(&plan.out))?;
    // A stale run.json must not describe the new outputs while they are being written.
    if plan.run_json.exists() {
        std::fs::remove_file(&plan.run_json).map_err(io(&plan.run_json))?;
    }
    let c = &r.config;
    let (ing, log_removal) = match (plan.simulate, &r.scenario) {
        (Some(seed), Some(s)) if plan.log == super::LogPath::Direct => {
            (simulate_direct(s, seed, plan, c, &mut out, progress)?, None)
        }
        _ => {
            let (ing, log) = simulate_and_ingest(r, plan, &mut out, progress)?;
            // A log not kept goes while the replays run.
            (ing, Some(log.remove_in_background()))
        }
    };
    // The IMU spools and the IMU tables not kept serve the replays only, the turntable tables
    // not kept the replays and the report: they go when the run ends, failed or not.
    let unkept = |tables: &[&str]| {
        let exist = tables.iter().map(|t| plan.dataset.join(t)).filter(|f| f.exists());
        if plan.keep_sensor_tables {
            Vec::new()
        } else {
            exist.collect()
        }
    };
    let spools = ing.spooled.iter().map(|s| PathBuf::from(&s.path));
    let replay_only = Transient::of(spools.chain(unkept(&SENSOR_TABLES[..2])));
    let mut unkept = Transient::of(unkept(&SENSOR_TABLES[2..]));
    if !ing.losses.is_empty() {
        out.exit_code = 3;
        out.exit_reason = format!("records were lost in ingest: {}", ing.losses.join("; "));
    }
    // replays: all modes at once (each streams its own tables), the spools' last reading
    let results = crate::replay::run_modes_last(&plan.dataset, &c.replay, &c.joint, &plan.navs);
    // What only the replays read goes while the report runs.
    let read_removal = replay_only.remove_in_background();
    for ((mode, nav), (res, wall)) in plan.navs.iter().zip(results) {
        let rep = res.map_err(|source| PipelineError::Replay { mode: *mode, source })?;
        let detail = match &rep {
            crate::replay::ModeReport::Joint(j) => {
                serde_json::json!({"samples_integrated": j.samples_integrated, "from_a": j.from_a, "from_b": j.from_b, "fallback_epochs": j.fallback_epochs, "averaged_epochs": j.averaged_epochs, "handovers": j.handovers.len(), "clock_offset_b_ns": j.clock_offset_b_ns, "clock_offset_source": j.clock_offset_source, "alignment": j.alignment, "estimates": j.estimates_output})
            }
            crate::replay::ModeReport::Single(s) => {
                serde_json::json!({"samples_integrated": s.samples_integrated, "duplicates_skipped": s.duplicates_skipped})
            }
        };
        tracing::info!("{}: replay {mode} in {wall:.1} s → {}", plan.name, nav.display());
        out.stages.push(StageRecord { stage: format!("replay {mode}"), wall_s: wall, outputs: rep.outputs(), detail });
    }
    // report
    let t = Instant::now();
    let run_input = RunInput {
        label: plan.name.clone(),
        dataset: plan.dataset.clone(),
        navs: plan.navs.iter().map(|n| n.1.clone()).collect(),
    };
    let rep = report::report(&[run_input], &c.report, &plan.report, &r.to_json())?;
    out.comparison = report::comparison_table(&rep.runs[0], c.report.baseline_mode.name());
    out.stages.push(StageRecord {
        stage: "report".into(),
        wall_s: t.elapsed().as_secs_f64(),
        outputs: rep.tables.clone(),
        detail: serde_json::json!({"files": rep.files}),
    });
    tracing::info!("{}: report in {:.1} s → {}", plan.name, t.elapsed().as_secs_f64(), plan.report.display());
    out.report = Some(rep);
    let mut removed = unkept.remove()?;
    removed.extend(read_removal.wait()?);
    if let Some(r) = log_removal {
        removed.extend(r.wait()?);
    }
    out.removed = relative_to(&plan.out, removed);
    write_summary(&plan.run_json, "run", r, &out, started_unix)?;
    Ok(out)
}

/// Simulates the scenario into its log (`plan.logs[0]`) and ingests the log (or ingests the
/// given logs), recording both stages.
fn simulate_and_ingest(
    r: &Resolved,
    plan: &RunPlan,
    out: &mut Outcome,
    progress: crate::ingest::Progress<'_>,
) -> Result<(crate::dataset::manifest::IngestManifest, Transient), PipelineError> {
    let c = &r.config;
    let mut transient = Transient::of([]);
    // simulate
    if let (Some(seed), Some(s)) = (plan.simulate, &r.scenario) {
        let t = Instant::now();
        let mut s = s.clone();
        s.seed = seed;
        let log = &plan.logs[0];
        let mut f = AtomicFile::create(log).map_err(io(log))?;
        let w = crate::dataset::direct::DirectWriter::new(f.file_mut()).map_err(io(log))?;
        let (_, rep) = crate::sim::scenario::simulate(&s, w)?;
        f.commit().map_err(io(log))?;
        if !plan.keep_log {
            transient.push(log.clone());
        }
        tracing::info!(
            "{}: simulated {} messages in {:.1} s → {}",
            plan.name,
            rep.messages,
            t.elapsed().as_secs_f64(),
            log.display()
        );
        out.stages.push(StageRecord {
            stage: "simulate".into(),
            wall_s: t.elapsed().as_secs_f64(),
            outputs: Vec::new(),
            detail: serde_json::json!({"seed": seed, "log": log.display().to_string(), "report": rep}),
        });
    }
    // ingest
    let t = Instant::now();
    let ing = crate::ingest::run(&plan.logs, &plan.dataset, &c.ingest, progress)?;
    tracing::info!(
        "{}: ingested {} tables in {:.1} s{}",
        plan.name,
        ing.outputs.len(),
        t.elapsed().as_secs_f64(),
        if ing.losses.is_empty() { String::new() } else { format!(" — {} losses", ing.losses.len()) }
    );
    out.stages.push(ingest_stage(&ing, t.elapsed().as_secs_f64(), plan));
    Ok((ing, transient))
}

/// Simulates the scenario and hands its messages to ingest in memory (`log = "direct"`): one
/// stage, the two running side by side.
fn simulate_direct(
    s: &crate::sim::scenario::Scenario,
    seed: u64,
    plan: &RunPlan,
    c: &super::PipelineConfig,
    out: &mut Outcome,
    progress: crate::ingest::Progress<'_>,
) -> Result<crate::dataset::manifest::IngestManifest, PipelineError> {
    use crate::sim::scenario::Msg;
    let t = Instant::now();
    let mut s = s.clone();
    s.seed = seed;
    let md = crate::sim::scenario::log_metadata(&s);
    let source = crate::ingest::memory::MessageSource {
        name: format!("simulation of {} (seed {seed}), in memory", s.name),
        format: "simulation".into(),
        sha256: sha256_hex(md.trial.get("scenario_toml").map(String::as_bytes).unwrap_or_default()),
    };
    let streams = crate::sim::scenario::streams(&s)?;
    let rows = if plan.keep_sensor_tables { ImuRows::Tables } else { ImuRows::Spool };
    let (ing, rep) = crate::ingest::memory::run_messages(&plan.dataset, &c.ingest, &source, rows, |mi| {
        mi.metadata(&crate::log::mcap_write::log_metadata_record(&md.to_map()));
        for st in &streams {
            mi.declare(*st);
        }
        // Progress in seconds of the scenario, by the log time of each batch's last message.
        let (t0_ns, total_s) = (s.t0_ns, s.duration_s.max(0.0) as u64);
        let (_, rep) = crate::sim::scenario::simulate_into(&s, "ingest-direct", |rx| {
            let (mut messages, mut last_ns) = (0u64, 0u64);
            while let Some(batch) = rx.recv() {
                for m in &batch {
                    let (stream, msg, lt) = match m {
                        Msg::Imu(sys, lt, m) => (Stream::Imu(*sys), AnyMsg::Imu(*m), *lt),
                        Msg::Table(sys, lt, m) => (Stream::Turntable(*sys), AnyMsg::Turntable(*m), *lt),
                        Msg::Nav(st, lt, m) => (*st, AnyMsg::Nav(**m), *lt),
                    };
                    mi.message(stream, msg, lt)?;
                    last_ns = lt;
                }
                messages += batch.len() as u64;
                let done_s = (last_ns as i64).saturating_sub(t0_ns).max(0) as u64 / 1_000_000_000;
                progress(done_s.min(total_s), total_s, messages);
                rx.recycle(batch);
            }
            Ok::<_, PipelineError>(())
        })?;
        Ok::<_, PipelineError>(rep)
    })?;
    let wall = t.elapsed().as_secs_f64();
    tracing::info!(
        "{}: simulated {} messages into ingest in memory, {} tables in {wall:.1} s",
        plan.name,
        rep.messages,
        ing.outputs.len()
    );
    out.stages.push(StageRecord {
        stage: "simulate".into(),
        wall_s: wall,
        outputs: Vec::new(),
        detail: serde_json::json!({"seed": seed, "log": null, "direct": "messages handed to ingest in memory; the wall time is the two stages together (ingest's says 0)", "report": rep}),
    });
    // Ingest ran inside the simulate stage: its wall time is counted there once.
    out.stages.push(ingest_stage(&ing, 0.0, plan));
    Ok(ing)
}

/// Ingest's record in `run.json`.
fn ingest_stage(ing: &crate::dataset::manifest::IngestManifest, wall_s: f64, plan: &RunPlan) -> StageRecord {
    StageRecord {
        stage: "ingest".into(),
        wall_s,
        outputs: ing.outputs.clone(),
        detail: serde_json::json!({
            "inputs": ing.inputs.iter().map(|i| serde_json::json!({"path": i.path, "bytes": i.bytes, "sha256": i.sha256})).collect::<Vec<_>>(),
            "losses": ing.losses,
            "rejected_total": ing.rejected_total,
            "clock_offset_b_vs_a": ing.clock_offset_b_vs_a,
            "summary": crate::dataset::layout::Dataset::at(&plan.dataset).manifest_path().display().to_string(),
        }),
    }
}

/// Files a run removes when it is done with them, and on a failure once they are written: the
/// simulated log it does not keep (a 72 h log is 10.5 GB: a failed seed must not leave one
/// behind for the next seeds to run out of disk on), the IMU spools of the direct path, the
/// sensor tables it does not keep.
/// They are registered with the interrupt handler too, so Ctrl-C or SIGTERM removes them.
struct Transient(Vec<PathBuf>);

impl Transient {
    fn of(paths: impl IntoIterator<Item = PathBuf>) -> Self {
        let mut t = Transient(Vec::new());
        for p in paths {
            t.push(p);
        }
        t
    }

    fn push(&mut self, p: PathBuf) {
        crate::dataset::atomic::register_temporary(&p);
        self.0.push(p);
    }

    /// Removes every file (all are tried), returning those removed or the first error.
    fn remove(&mut self) -> Result<Vec<PathBuf>, PipelineError> {
        let (mut first, mut removed) = (None, Vec::new());
        for p in std::mem::take(&mut self.0) {
            crate::dataset::atomic::unregister_temporary(&p);
            match std::fs::remove_file(&p) {
                Ok(()) => removed.push(p),
                Err(e) if e.kind() != std::io::ErrorKind::NotFound && first.is_none() => first = Some(io(&p)(e)),
                Err(_) => {}
            }
        }
        first.map_or(Ok(removed), Err)
    }

    /// Removes the files on a thread of their own, while the run goes on: a file system that
    /// frees blocks slowly makes a removal wait on the device (ext4 mounted with `discard`,
    /// as on the project's VM: 2.6–3 s for 3 GB; a 72 h log is 10 GB). [`Removal::wait`]
    /// returns its first error.
    fn remove_in_background(mut self) -> Removal {
        let mut files = Transient(std::mem::take(&mut self.0));
        if files.0.is_empty() {
            return Removal(None);
        }
        let paths = files.0.clone();
        match std::thread::Builder::new().name("remove-transient".into()).spawn(move || files.remove()) {
            Ok(h) => Removal(Some(Ok(h))),
            // A thread that cannot start drops `files`, which removes them then and there.
            Err(e) => {
                tracing::debug!("no thread for the removal ({e}): removed in place");
                Removal(Some(Err(paths.into_iter().filter(|p| !p.exists()).collect())))
            }
        }
    }
}

/// Transient files being removed ([`Transient::remove_in_background`]), or already removed
/// (no thread could start); dropping it waits too.
struct Removal(Option<Result<RemovalThread, Vec<PathBuf>>>);

/// The thread removing, with the files it removed or the first error.
type RemovalThread = std::thread::JoinHandle<Result<Vec<PathBuf>, PipelineError>>;

impl Removal {
    /// The files removed, or the first error.
    fn wait(mut self) -> Result<Vec<PathBuf>, PipelineError> {
        match self.0.take() {
            None => Ok(Vec::new()),
            Some(Ok(h)) => {
                h.join().unwrap_or_else(|_| Err(PipelineError::Internal("the removal thread panicked".into())))
            }
            Some(Err(removed)) => Ok(removed),
        }
    }
}

impl Drop for Removal {
    fn drop(&mut self) {
        if let Some(Ok(h)) = self.0.take() {
            let _ = h.join();
        }
    }
}

impl Drop for Transient {
    fn drop(&mut self) {
        for p in self.0.drain(..) {
            crate::dataset::atomic::unregister_temporary(&p);
            let _ = std::fs::remove_file(p);
        }
    }
}

/// `paths` relative to `dir` where they are inside it, sorted.
fn relative_to(dir: &Path, paths: Vec<PathBuf>) -> Vec<String> {
    let mut v: Vec<String> = paths.iter().map(|p| p.strip_prefix(dir).unwrap_or(p).display().to_string()).collect();
    v.sort();
    v
}

/// What an earlier run recorded in its `run.json` as removed (None: a run.json from before
/// the record).
fn recorded_removals(run_json: &Path) -> Option<Vec<String>> {
    let old: serde_json::Value =
        std::fs::read(run_json).ok().and_then(|b| serde_json::from_slice(&b).ok()).unwrap_or_default();
    old["removed"].as_array().map(|a| a.iter().filter_map(|x| x.as_str().map(String::from)).collect())
}

/// What a run of `plan` removes by its settings (for a skipped run that recorded nothing): its
/// simulated log unless kept, and unless the sensor tables are kept, the IMU spools (direct) or
/// IMU tables, and the turntable tables.
fn planned_removals(plan: &RunPlan) -> Vec<String> {
    let direct = plan.simulate.is_some() && plan.log == super::LogPath::Direct;
    let mut v: Vec<PathBuf> = Vec::new();
    if plan.simulate.is_some() && !direct && !plan.keep_log {
        v.extend(plan.logs.iter().cloned());
    }
    if !plan.keep_sensor_tables {
        let imu = if direct { crate::dataset::layout::SPOOL_FILES } else { [SENSOR_TABLES[0], SENSOR_TABLES[1]] };
        v.extend(imu.iter().chain(&SENSOR_TABLES[2..]).map(|t| plan.dataset.join(t)));
    }
    relative_to(&plan.out, v)
}

fn unix_now() -> f64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs_f64()).unwrap_or(0.0)
}

fn summary_rows(rep: &Option<ReportOutputs>) -> serde_json::Value {
    let Some(rep) = rep else { return serde_json::Value::Null };
    rep.runs
        .iter()
        .flat_map(|r| {
            r.modes.iter().map(move |m| serde_json::json!({"run": r.label, "mode": m.mode, "summary": m.summary, "improvement_ratio": m.improvement}))
        })
        .collect::<Vec<_>>()
        .into()
}

/// `run.json`: written last, atomically; wall-clock times live here and nowhere else.
fn write_summary(
    path: &Path,
    command: &str,
    r: &Resolved,
    o: &Outcome,
    started_unix: f64,
) -> Result<(), PipelineError> {
    let v = serde_json::json!({
        "run_summary_version": RUN_SUMMARY_VERSION,
        "producer": "rinspipe",
        "producer_version": env!("CARGO_PKG_VERSION"),
        "command": command,
        "name": o.plan.name,
        "fingerprint": o.plan.fingerprint,
        "config_source": r.source,
        "env_overrides": r.env_overrides,
        "unused_scenario_keys": r.unused_scenario_keys,
        "config": r.to_json(),
        "config_sha256": sha256_hex(r.to_json().to_string().as_bytes()),
        "plan": o.plan,
        "stages": o.stages,
        "summary": summary_rows(&o.report),
        "removed": o.removed,
        "exit_code": o.exit_code,
        "exit_reason": o.exit_reason,
        "started_unix_s": started_unix,
        "finished_unix_s": unix_now(),
    });
    let text = serde_json::to_string_pretty(&v).unwrap_or_default();
    crate::dataset::atomic::write_atomic(path, text.as_bytes()).map_err(io(path))
}

/// The tables of a seed's dataset that a study removes after the seed's run unless
/// `study.keep_sensor_tables` (a 72 h seed's are ~5 GB).
const SENSOR_TABLES: [&str; 4] = crate::dataset::layout::SENSOR_FILES;

/// The result of a study.
#[derive(Debug, Clone)]
pub struct StudyOutcome {
    pub out: PathBuf,
    pub seeds: Vec<Outcome>,
    pub report: Option<ReportOutputs>,
    pub exit_code: i32,
    pub ensemble_table: String,
    /// Every seed's plan (what `--dry-run` prints).
    pub plans: Vec<RunPlan>,
    /// `--executor slurm`: the array and gather scripts, and the jobs once submitted.
    pub scripts: Option<super::slurm::Scripts>,
    pub submitted: Option<super::slurm::Submitted>,
}

/// One seed-run of a study: the variant it belongs to (none without a sweep), its config and plan.
struct StudyJob<'a> {
    variant: Option<usize>,
    seed: u64,
    r: &'a Resolved,
    plan: RunPlan,
}

/// Monte Carlo over seeds: each seed a full run into `<out>/seed=N/` (in parallel, at most
/// `study.jobs` at a time), then the ensemble report into `<out>/report/` and
/// `<out>/study.json` last. With `[study.sweep]` each variant's seeds run into
/// `<out>/variant=<name>/seed=N/` with the variant's ensemble in `variant=<name>/report/`, and
/// `<out>/report/` holds the sensitivity table over the variants (a Hive-partitioned layout:
/// DuckDB and Spark read `variant=*/seed=*/report/summary.parquet` with the partitions as columns).
pub fn execute_study(r: &Resolved, out: Option<&Path>, opts: ExecOptions) -> Result<StudyOutcome, PipelineError> {
    execute_study_step(r, out, opts, StudyStep::Local, &|_, _, _| {})
}

/// A local study's progress, from its worker threads: (seed-runs finished, all of them, running).
pub type StudyProgress<'a> = &'a (dyn Fn(u64, u64, u64) + Sync);

/// What a `study` invocation does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StudyStep {
    /// Every seed-run on local threads, then the reports.
    Local,
    /// Submits the seed-runs as a Slurm job array and the gather job after it.
    Slurm,
    /// One seed-run (a Slurm array task): the i-th of the study's order.
    Task(usize),
    /// The reports and study.json over the seed-runs that finished (the gather job).
    Gather,
}

/// [`execute_study`] one step at a time (the executors).
pub fn execute_study_step(
    r: &Resolved,
    out: Option<&Path>,
    opts: ExecOptions,
    step: StudyStep,
    progress: StudyProgress<'_>,
) -> Result<StudyOutcome, PipelineError> {
    let c = &r.config;
    if r.scenario.is_none() {
        return Err(PipelineError::Config(format!("{}: a study needs a scenario (inline or run.scenario)", r.source)));
    }
    let name = r.name();
    let root = out
        .map(Path::to_path_buf)
        .or_else(|| c.run.out.clone())
        .unwrap_or_else(|| PathBuf::from("out").join(format!("{name}-study")));
    let seeds: Vec<u64> = (0..c.study.seeds).map(|k| c.study.first_seed + k).collect();
    let variants = super::sweep::variants(r)?;
    let mut jobs_list: Vec<StudyJob> = Vec::new();
    if variants.is_empty() {
        for &s in &seeds {
            let plan = plan(r, Some(&root.join(format!("seed={s}"))), study_overrides(c, s))?;
            jobs_list.push(StudyJob { variant: None, seed: s, r, plan });
        }
    } else {
        for (i, v) in variants.iter().enumerate() {
            for &s in &seeds {
                let dir = root.join(format!("variant={}", v.name)).join(format!("seed={s}"));
                let plan = plan(&v.resolved, Some(&dir), study_overrides(c, s))?;
                jobs_list.push(StudyJob { variant: Some(i), seed: s, r: &v.resolved, plan });
            }
        }
    }
    let study_json = root.join("study.json");
    let empty = |root: PathBuf, plans: Vec<RunPlan>| StudyOutcome {
        out: root,
        seeds: Vec::new(),
        report: None,
        exit_code: 0,
        ensemble_table: String::new(),
        plans,
        scripts: None,
        submitted: None,
    };
    if step == StudyStep::Slurm {
        let (scripts, submitted) = slurm_step(r, &root, &name, jobs_list.len(), opts.dry_run)?;
        let mut o = empty(root, jobs_list.into_iter().map(|j| j.plan).collect());
        (o.scripts, o.submitted) = (Some(scripts), submitted);
        return Ok(o);
    }
    // A dry run, and a local study before any work, check every seed-run against
    // `--if-exists` (a refusal once came after every other seed had run, and then without the
    // ensemble report); a task checks its own, the gather job lists the refused as failed.
    if opts.dry_run || step == StudyStep::Local {
        for j in &jobs_list {
            check_existing(j.r, &j.plan, opts.if_exists)?;
        }
    }
    if opts.dry_run {
        return Ok(empty(root, jobs_list.into_iter().map(|j| j.plan).collect()));
    }
    if let StudyStep::Task(i) = step {
        let n = jobs_list.len();
        let j = jobs_list.get(i).ok_or_else(|| {
            PipelineError::Config(format!("--task {i}: the study has {n} seed-runs (tasks 0–{})", n.saturating_sub(1)))
        })?;
        let o = run_jobs(std::slice::from_ref(j), 1, opts, &|_, _, _| {}).remove(0)?;
        let mut out = empty(root, vec![j.plan.clone()]);
        out.exit_code = o.exit_code;
        out.seeds = vec![o];
        return Ok(out);
    }
    std::fs::create_dir_all(&root).map_err(io(&root))?;
    if study_json.exists() {
        std::fs::remove_file(&study_json).map_err(io(&study_json))?;
    }
    let started_unix = unix_now();
    let jobs = if c.study.jobs == 0 {
        std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)
    } else {
        c.study.jobs
    };
    // Each seed-run's outcome; the gather job takes those that finished and lists the others.
    let (done, failed) = if step == StudyStep::Gather {
        gather(&jobs_list, &root, &variants)?
    } else {
        let mut v = Vec::new();
        for res in run_jobs(&jobs_list, jobs, opts, progress) {
            v.push(Some(res?));
        }
        (v, Vec::new())
    };
    let runs_of = |v: Option<usize>| -> Vec<RunInput> {
        jobs_list
            .iter()
            .zip(&done)
            .filter(|(j, _)| j.variant == v)
            .filter_map(|(j, o)| {
                let o = o.as_ref()?;
                Some(RunInput {
                    label: format!("seed={}", j.seed),
                    dataset: o.plan.dataset.clone(),
                    navs: o.plan.navs.iter().map(|n| n.1.clone()).collect(),
                })
            })
            .collect()
    };
    let failure_code = if failed.is_empty() { 0 } else { crate::error::ErrorClass::Failure.exit_code() };
    let exit_code = done.iter().flatten().map(|o| o.exit_code).max().unwrap_or(0).max(failure_code);
    let seeds_json: Vec<serde_json::Value> = jobs_list
        .iter()
        .zip(&done)
        .filter_map(|(j, o)| {
            let o = o.as_ref()?;
            Some(serde_json::json!({"variant": j.variant.map(|i| variants[i].name.clone()), "seed": j.seed, "out": o.plan.out, "skipped": o.skipped, "exit_code": o.exit_code, "wall_s": o.stages.iter().map(|x| x.wall_s).sum::<f64>(), "removed": o.removed}))
        })
        .collect();
    let (rep, ensemble_table, variants_json, sensitivity) = if variants.is_empty() {
        let rep = report::report(&runs_of(None), &c.report, &root.join("report"), &r.to_json())?;
        let t = report::ensemble_table(&rep.ensemble, c.report.baseline_mode.name());
        (rep, t, serde_json::Value::Null, serde_json::Value::Null)
    } else {
        sweep_reports(r, &root, &variants, &runs_of)?
    };
    let seeds_out: Vec<Outcome> = done.into_iter().flatten().collect();
    let v = serde_json::json!({
        "run_summary_version": RUN_SUMMARY_VERSION,
        "producer": "rinspipe",
        "producer_version": env!("CARGO_PKG_VERSION"),
        "command": "study",
        "name": name,
        "config_source": r.source,
        "env_overrides": r.env_overrides,
        "unused_scenario_keys": r.unused_scenario_keys,
        "config": r.to_json(),
        "config_sha256": sha256_hex(r.to_json().to_string().as_bytes()),
        "seeds": seeds_json,
        "failed": failed,
        "executor": match step { StudyStep::Gather => "slurm", _ => "local" },
        "variants": variants_json,
        "sensitivity": sensitivity,
        "ensemble": rep.ensemble,
        "report": {"tables": rep.tables, "files": rep.files},
        "jobs": jobs,
        "removed_after_each_seed": removed_after_each_seed(&seeds_out),
        "exit_code": exit_code,
        "started_unix_s": started_unix,
        "finished_unix_s": unix_now(),
    });
    crate::dataset::atomic::write_atomic(&study_json, serde_json::to_string_pretty(&v).unwrap_or_default().as_bytes())
        .map_err(io(&study_json))?;
    let plans = jobs_list.into_iter().map(|j| j.plan).collect();
    Ok(StudyOutcome {
        out: root,
        seeds: seeds_out,
        report: Some(rep),
        exit_code,
        ensemble_table,
        plans,
        scripts: None,
        submitted: None,
    })
}

/// `--executor slurm`: the array and gather scripts for `tasks` seed-runs and, unless a dry run,
/// their submission. The tasks read the resolved config from `DIR/slurm/`: its scenario inline
/// (not `run.scenario`, relative to a directory they do not run in), its logs absolute.
fn slurm_step(
    r: &Resolved,
    root: &Path,
    name: &str,
    tasks: usize,
    dry_run: bool,
) -> Result<(super::slurm::Scripts, Option<super::slurm::Submitted>), PipelineError> {
    let exe =
        std::env::current_exe().map_err(|e| PipelineError::Internal(format!("the rinspipe binary's path: {e}")))?;
    let cwd = std::env::current_dir().map_err(io(root))?;
    let root_abs = cwd.join(root);
    let config = root_abs.join("slurm").join("config.toml");
    let sc = super::slurm::scripts(&r.config.study.slurm, name, &exe, &config, &root_abs, tasks);
    if dry_run {
        return Ok((sc, None));
    }
    let mut standalone = r.clone();
    standalone.config.run.scenario = None;
    standalone.config.run.logs = r.config.run.logs.iter().map(|l| cwd.join(r.base_dir.join(l))).collect();
    let submitted = super::slurm::submit(&sc, &standalone.to_toml(), &config)?;
    Ok((sc, Some(submitted)))
}

/// Per seed-run its outcome (none: not finished), and a record of each that did not finish.
type Gathered = (Vec<Option<Outcome>>, Vec<serde_json::Value>);

/// The gather step: the outcome of each seed-run that finished with the same fingerprint (none
/// for the others), and a record of each that did not (task, seed, Slurm job id and log).
fn gather(jobs_list: &[StudyJob], root: &Path, variants: &[super::sweep::Variant]) -> Result<Gathered, PipelineError> {
    let skip = ExecOptions { dry_run: false, if_exists: IfExists::Skip };
    let mut failed = Vec::new();
    let mut done = Vec::new();
    for (i, j) in jobs_list.iter().enumerate() {
        let why = match check_existing(j.r, &j.plan, IfExists::Skip) {
            Ok(true) => {
                done.push(Some(execute_run(j.r, &j.plan, skip, &mut |_, _, _| {})?));
                continue;
            }
            Ok(false) => format!("{} does not exist: the task did not finish", j.plan.run_json.display()),
            Err(e) => e.to_string(),
        };
        let (job, log) = super::slurm::task_log(root, i).unzip();
        failed.push(serde_json::json!({"task": i, "variant": j.variant.map(|v| variants[v].name.clone()), "seed": j.seed, "job_id": job, "log": log, "reason": why}));
        done.push(None);
    }
    Ok((done, failed))
}

/// What the seed-runs removed of their directories (study.json; each seed's own list is in its
/// entry and its run.json): every file any of them removed, relative to its seed directory.
fn removed_after_each_seed(seeds: &[Outcome]) -> Vec<String> {
    let mut v: Vec<String> = seeds.iter().flat_map(|o| o.removed.iter().cloned()).collect();
    v.sort();
    v.dedup();
    v
}

/// What a study sets for each seed-run.
fn study_overrides(c: &super::PipelineConfig, seed: u64) -> RunOverrides {
    RunOverrides {
        seed: Some(seed),
        keep_log: Some(c.study.keep_logs),
        log: c.study.log,
        keep_sensor_tables: Some(c.study.keep_sensor_tables),
    }
}

/// Runs the seed-runs on `jobs` plain threads taking the next one from a counter. Not a rayon
/// pool: a rayon worker that waits for another pool (polars' in the report) runs queued jobs of
/// its own pool meanwhile, so a seed's report waited for a whole other seed (measured: a 1.5 s
/// report took 677 s).
fn run_jobs(
    list: &[StudyJob],
    jobs: usize,
    opts: ExecOptions,
    progress: StudyProgress<'_>,
) -> Vec<Result<Outcome, PipelineError>> {
    let next = std::sync::atomic::AtomicUsize::new(0);
    // (finished, running), told to `progress` under the lock so the figures arrive in order.
    let (counts, total) = (std::sync::Mutex::new((0u64, 0u64)), list.len() as u64);
    let note = |change: fn(&mut (u64, u64))| {
        if let Ok(mut c) = counts.lock() {
            change(&mut c);
            progress(c.0, total, c.1);
        }
    };
    note(|_| {});
    let slots: Vec<std::sync::Mutex<Option<Result<Outcome, PipelineError>>>> =
        list.iter().map(|_| std::sync::Mutex::new(None)).collect();
    std::thread::scope(|sc| {
        for w in 0..jobs.min(list.len()) {
            let (next, slots, note) = (&next, &slots, &note);
            let spawned = std::thread::Builder::new().name(format!("study-{w}")).spawn_scoped(sc, move || loop {
                let i = next.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                let Some(j) = list.get(i) else { break };
                let p = &j.plan;
                note(|c| c.1 += 1);
                let r = execute_run(j.r, p, opts, &mut |_, _, _| {});
                note(|c| *c = (c.0 + 1, c.1.saturating_sub(1)));
                if let Ok(mut s) = slots[i].lock() {
                    *s = Some(r);
                }
            });
            if spawned.is_err() {
                tracing::warn!("study: could not start worker {w}; running with fewer");
            }
        }
    });
    slots
        .into_iter()
        .map(|m| {
            m.into_inner().ok().flatten().unwrap_or_else(|| {
                Err(PipelineError::Internal(
                    "study: a seed did not run (its worker thread panicked or none started)".into(),
                ))
            })
        })
        .collect()
}

/// A sweep's reports: each variant's ensemble into `variant=<name>/report/`, the sensitivity
/// table over them into `report/`. Returns the sensitivity report (as the study's), its
/// Markdown table, and the variants and sensitivity rows for `study.json`.
fn sweep_reports(
    r: &Resolved,
    root: &Path,
    variants: &[super::sweep::Variant],
    runs_of: &dyn Fn(Option<usize>) -> Vec<RunInput>,
) -> Result<(ReportOutputs, String, serde_json::Value, serde_json::Value), PipelineError> {
    use crate::report::sensitivity::{self, VariantEnsemble};
    let c = &r.config;
    let mut ens = Vec::new();
    let mut vj = Vec::new();
    // A plot's x: the swept value when one key varies and it is a number, else the index.
    let single_numeric = c.study.sweep.len() == 1 && variants.iter().all(|v| v.numeric[0].is_some());
    for (i, v) in variants.iter().enumerate() {
        let dir = root.join(format!("variant={}", v.name)).join("report");
        let values: serde_json::Map<String, serde_json::Value> = v.values.iter().cloned().collect();
        let runs = runs_of(Some(i));
        if runs.is_empty() {
            // Every seed of it failed (the gather job): listed, no ensemble.
            vj.push(serde_json::json!({"name": v.name, "values": values, "report": null, "ensemble": [], "no_finished_seeds": true}));
            continue;
        }
        let mut rep = report::report(&runs, &v.resolved.config.report, &dir, &v.resolved.to_json())?;
        if rep.ensemble.is_empty() {
            // One seed: its own figures (the report writes no ensemble table for one run).
            rep.ensemble = report::ensemble_of(&rep.runs, v.resolved.config.report.baseline_mode.name())?;
        }
        vj.push(serde_json::json!({"name": v.name, "values": values, "report": dir, "ensemble": rep.ensemble}));
        let changed: serde_json::Map<String, serde_json::Value> =
            v.values.iter().zip(&variants[0].values).filter(|(a, b)| a.1 != b.1).map(|(a, _)| a.clone()).collect();
        ens.push(VariantEnsemble {
            name: v.name.clone(),
            changed_json: serde_json::Value::Object(changed).to_string(),
            values_json: serde_json::Value::Object(values).to_string(),
            x: Some(if single_numeric { v.numeric[0].unwrap_or(i as f64) } else { i as f64 }),
            ensemble: rep.ensemble,
        });
    }
    let x_desc = if single_numeric {
        c.study.sweep.keys().next().cloned().unwrap_or_default()
    } else {
        "variant (index, in the order of the sensitivity table)".into()
    };
    let prov = crate::dataset::provenance::Provenance::new("report")
        .extend(serde_json::json!({"table": "sensitivity", "config": r.to_json(), "sweep_mode": c.study.sweep_mode}))
        .text();
    let out = root.join("report");
    let baseline = c.report.baseline_mode.name();
    let (tables, files) = sensitivity::write(&out, &ens, baseline, &x_desc, c.report.plots, prov)?;
    let table = sensitivity::markdown(&ens, baseline);
    let rows: Vec<serde_json::Value> = ens
        .iter()
        .flat_map(|v| v.ensemble.iter().map(move |e| serde_json::json!({"variant": v.name, "row": e})))
        .collect();
    let rep = ReportOutputs { tables, files, runs: Vec::new(), ensemble: Vec::new() };
    Ok((rep, table, vj.into(), rows.into()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn resolved(extra: &str) -> Resolved {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("sample-data");
        let text = format!("[run]\nscenario = \"dual-rins-sample.toml\"\n{extra}");
        super::super::parse(&text, "c.toml", &dir, &[]).unwrap()
    }

    /// A finished run as `run.json` records it: its fingerprint, full config and exit code.
    fn finished(plan: &RunPlan, config: serde_json::Value) {
        std::fs::create_dir_all(&plan.out).unwrap();
        let v = serde_json::json!({"fingerprint": plan.fingerprint, "config": config, "exit_code": 0});
        std::fs::write(&plan.run_json, v.to_string()).unwrap();
    }

    #[test]
    fn the_fingerprint_leaves_out_defaults_and_what_does_not_change_the_outputs() {
        let d = tempfile::tempdir().unwrap();
        let fp = |extra: &str| plan(&resolved(extra), Some(d.path()), RunOverrides::default()).unwrap().fingerprint;
        let base = fp("");
        // A key at its default, the message route, what is kept, the study section: the same job.
        assert_eq!(
            fp("log = \"direct\"\nkeep_sensor_tables = false\n[joint]\nestimate = \"none\"\n[study]\njobs = 1\n"),
            base
        );
        // A key that changes the outputs, another seed: another job.
        assert_ne!(fp("[joint]\nestimate = \"apply\"\n"), base);
        assert_ne!(fp("seed = 2\n"), base);
        assert_ne!(fp("[report]\nschedule_window_s = 7.0\n"), base);
    }

    #[test]
    fn a_finished_run_is_not_skipped_when_a_default_changed_since_or_it_kept_less() {
        let d = tempfile::tempdir().unwrap();
        let r = resolved("");
        let p = plan(&r, Some(&d.path().join("run")), RunOverrides::default()).unwrap();
        finished(&p, r.to_json());
        std::fs::write(&p.logs[0], b"x").unwrap();
        assert!(check_existing(&r, &p, IfExists::Skip).unwrap(), "the same job is skipped");
        // The same fingerprint, but the full config shows a default the run had then.
        let mut then = r.to_json();
        then["replay"]["output"]["period_s"] = serde_json::json!(7.5);
        finished(&p, then);
        let e = check_existing(&r, &p, IfExists::Skip).unwrap_err().to_string();
        assert!(e.contains("a default changed since") && e.contains("replay.output.period_s = 7.5 then"), "{e}");
        // A key the run did not know yet (added later at a neutral default) is no reason.
        let mut then = r.to_json();
        then["replay"].as_object_mut().unwrap().remove("output");
        finished(&p, then);
        assert!(check_existing(&r, &p, IfExists::Skip).unwrap());
        // This run keeps its log (run.keep_log, default), the finished one did not.
        assert!(p.keep_log);
        finished(&p, r.to_json());
        std::fs::remove_file(&p.logs[0]).unwrap();
        let e = check_existing(&r, &p, IfExists::Skip).unwrap_err().to_string();
        assert!(e.contains("did not keep its log"), "{e}");
    }
}
