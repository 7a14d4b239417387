//! `rinspipe run [CONFIG]` and `rinspipe study CONFIG`: thin over `rinspipe::pipeline`.

use std::path::PathBuf;

use rinspipe::pipeline::{self, ExecOptions, IfExists};

use super::{
    progress::{Progress, Unit},
    Common, Failure, EXIT_OK,
};

#[derive(clap::Args)]
pub struct RunArgs {
    /// Config (TOML; may be a scenario with pipeline sections). Default: the bundled
    /// sample-data/sample-run.toml on the bundled sample log.
    config: Option<PathBuf>,
    /// Output directory (default: [run] out, else out/<name>).
    #[arg(long, short)]
    out: Option<PathBuf>,
    /// Seed of the simulated log (overrides the scenario's).
    #[arg(long)]
    seed: Option<u64>,
    /// Replay modes (comma-separated: single-a,single-b,joint).
    #[arg(long, value_delimiter = ',')]
    modes: Vec<rinspipe::replay::Mode>,
    /// Validate and print the plan; write nothing.
    #[arg(long)]
    dry_run: bool,
    /// When the output directory already holds a run: error, skip (same fingerprint only), overwrite.
    #[arg(long, value_parser = ["error", "skip", "overwrite"], default_value = "error")]
    if_exists: String,
}

#[derive(clap::Args)]
pub struct StudyArgs {
    /// Config with a scenario (e.g. sample-data/paper-typical-static.toml) and a [study] section.
    config: PathBuf,
    /// Output directory (default: [run] out, else out/<name>-study).
    #[arg(long, short)]
    out: Option<PathBuf>,
    /// Number of seeds (overrides study.seeds).
    #[arg(long)]
    seeds: Option<u64>,
    #[arg(long)]
    first_seed: Option<u64>,
    /// Seeds run at once (overrides study.jobs; 0 = one per core).
    #[arg(long)]
    jobs: Option<usize>,
    /// Override the scenario's duration, s (for a quick look at a long study).
    #[arg(long)]
    duration_s: Option<f64>,
    #[arg(long)]
    dry_run: bool,
    #[arg(long, value_parser = ["error", "skip", "overwrite"], default_value = "error")]
    if_exists: String,
    /// Where the seed-runs run: `local` threads, or a Slurm job array (`sbatch`, one task per
    /// variant × seed, and a gather job after it; `--dry-run` prints both scripts).
    #[arg(long, value_parser = ["local", "slurm"], default_value = "local")]
    executor: String,
    /// Run only the N-th seed-run of the study (a Slurm array task; no report).
    #[arg(long, conflicts_with = "gather")]
    task: Option<usize>,
    /// Only the reports and study.json over the seed-runs that finished (the gather job).
    #[arg(long)]
    gather: bool,
}

fn if_exists(s: &str) -> IfExists {
    match s {
        "skip" => IfExists::Skip,
        "overwrite" => IfExists::Overwrite,
        _ => IfExists::Error,
    }
}

pub fn run(a: RunArgs, common: &Common) -> Result<i32, Failure> {
    let mut r = super::config::load_job(a.config.as_deref())?;
    if !a.modes.is_empty() {
        r.config.run.modes = a.modes.clone();
        r.validate()?;
    }
    let plan = pipeline::plan(&r, a.out.as_deref(), pipeline::RunOverrides { seed: a.seed, ..Default::default() })?;
    let opts = ExecOptions { dry_run: a.dry_run, if_exists: if_exists(&a.if_exists) };
    // The direct path has no log to count bytes of: its bar counts the scenario's seconds.
    let direct = plan.simulate.is_some() && plan.log == pipeline::LogPath::Direct;
    let (what, unit) = if direct { ("simulate+ingest", Unit::SimulatedSeconds) } else { ("ingest", Unit::Bytes) };
    let mut prog = Progress::new(common.progress && !a.dry_run, what, unit);
    let o = pipeline::execute_run(&r, &plan, opts, &mut |d, t, n| prog.update(d, t, n))?;
    prog.finish();
    if a.dry_run {
        println!("{}", serde_json::to_string_pretty(&plan).unwrap_or_default());
        if !common.quiet {
            eprintln!("run {}: dry run, config valid, nothing written ({})", plan.name, o.exit_reason);
        }
        return Ok(EXIT_OK);
    }
    if o.skipped {
        if !common.quiet {
            eprintln!("run {}: {}", plan.name, o.exit_reason);
        }
        return Ok(EXIT_OK);
    }
    print!("{}", o.comparison);
    if !common.quiet {
        for s in &o.stages {
            eprintln!("  {:<16} {:>7.1} s", s.stage, s.wall_s);
        }
        eprintln!(
            "run {}: {} → {} (run.json, report/report.md, report/plots/)",
            plan.name,
            o.exit_reason,
            plan.out.display()
        );
    }
    Ok(o.exit_code)
}

pub fn study(a: StudyArgs, common: &Common) -> Result<i32, Failure> {
    let mut r = super::config::load_job(Some(&a.config))?;
    if let Some(n) = a.seeds {
        r.config.study.seeds = n;
    }
    if let Some(s) = a.first_seed {
        r.config.study.first_seed = s;
    }
    if let Some(j) = a.jobs {
        r.config.study.jobs = j;
    }
    if let (Some(d), Some(s)) = (a.duration_s, r.scenario.as_mut()) {
        s.duration_s = d;
    }
    r.validate()?;
    let opts = ExecOptions { dry_run: a.dry_run, if_exists: if_exists(&a.if_exists) };
    let step = match (a.task, a.gather, a.executor.as_str()) {
        (Some(i), _, _) => pipeline::StudyStep::Task(i),
        (None, true, _) => pipeline::StudyStep::Gather,
        (None, false, "slurm") => pipeline::StudyStep::Slurm,
        _ => pipeline::StudyStep::Local,
    };
    // A local study's bar (or a line per seed-run finished), fed from its worker threads.
    let local = step == pipeline::StudyStep::Local && !a.dry_run;
    let prog = std::sync::Mutex::new(Progress::new(common.progress && local, "study", Unit::SeedRuns));
    let update = |d, t, n| {
        if let Ok(mut p) = prog.lock() {
            p.update(d, t, n)
        }
    };
    let o = pipeline::execute_study_step(&r, a.out.as_deref(), opts, step, if local { &update } else { &|_, _, _| {} });
    if let Ok(p) = prog.lock() {
        p.finish();
    }
    let o = o?;
    if let Some(sc) = &o.scripts {
        match &o.submitted {
            None => {
                println!(
                    "# {}
{}",
                    sc.dir.join("array.sh").display(),
                    sc.array
                );
                println!(
                    "# {}
{}",
                    sc.dir.join("gather.sh").display(),
                    sc.gather
                );
            }
            Some(s) => {
                println!("{}", serde_json::to_string_pretty(s).unwrap_or_default());
                if !common.quiet {
                    eprintln!(
                        "study {}: {} tasks submitted as Slurm job {} (array), gather job {} after it → {} (study.json when the gather job ends)",
                        r.name(),
                        s.tasks,
                        s.array_job,
                        s.gather_job,
                        o.out.display()
                    );
                }
            }
        }
        return Ok(EXIT_OK);
    }
    if let pipeline::StudyStep::Task(i) = step {
        if !common.quiet {
            let p = &o.plans[0];
            eprintln!("study {}: task {i} → {} ({})", r.name(), p.out.display(), o.seeds[0].exit_reason);
        }
        return Ok(o.exit_code);
    }
    if a.dry_run {
        println!("{}", serde_json::to_string_pretty(&o.plans).unwrap_or_default());
        if !common.quiet {
            eprintln!(
                "study {}: dry run, config valid, {} seeds → {} (nothing written)",
                r.name(),
                r.config.study.seeds,
                o.out.display()
            );
        }
        return Ok(EXIT_OK);
    }
    print!("{}", o.ensemble_table);
    if !common.quiet {
        eprintln!("study {}: {} seeds → {} (study.json, report/)", r.name(), o.seeds.len(), o.out.display());
    }
    Ok(o.exit_code)
}
