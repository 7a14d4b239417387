//! `--executor slurm` (issue 16): a study's seed-runs as one Slurm job array — one task per
//! variant × seed, each `rinspipe study CONFIG --task $SLURM_ARRAY_TASK_ID` — and a gather job
//! after it that writes the reports and `study.json`. The scripts are pure text from the plan
//! ([`scripts`]); [`submit`] is the thin shell that writes them and calls `sbatch --parsable`.
//!
//! The gather job depends on the array with `afterany`, not `afterok`: a failed task must be
//! reported in `study.json` with its job id and log, and an `afterok` gather never runs then.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::PipelineError;

/// `[study.slurm]`: what the scripts ask of the scheduler.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct SlurmSection {
    pub partition: Option<String>,
    /// `--time` (e.g. "02:00:00"): one seed-run's limit.
    pub time: Option<String>,
    /// `--mem` (e.g. "2G"): one seed-run's memory.
    pub mem: Option<String>,
    pub cpus_per_task: Option<u32>,
    /// At most this many tasks at once (`--array=0-N%T`).
    pub array_throttle: Option<u32>,
    /// Further `#SBATCH` lines, as given (`--account=nav`, `--qos=long`).
    pub extra: Vec<String>,
}

impl SlurmSection {
    pub fn validate(&self) -> Result<(), String> {
        let fields = [&self.partition, &self.time, &self.mem];
        let lines = fields.iter().filter_map(|x| x.as_deref()).chain(self.extra.iter().map(String::as_str));
        for l in lines {
            if l.contains('\n') || l.contains('\r') || l.trim().is_empty() {
                return Err(format!("study.slurm: {l:?} must be one non-empty line"));
            }
        }
        if self.array_throttle == Some(0) || self.cpus_per_task == Some(0) {
            return Err("study.slurm: array_throttle and cpus_per_task must be at least 1".into());
        }
        Ok(())
    }
}

/// The two scripts of a study and where they go.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Scripts {
    pub dir: PathBuf,
    pub array: String,
    pub gather: String,
    pub tasks: usize,
}

/// Single-quoted for a POSIX shell.
fn quote(p: &Path) -> String {
    format!("'{}'", p.display().to_string().replace('\'', r"'\''"))
}

/// The array and gather scripts: `exe` the rinspipe binary, `config` the resolved config the
/// tasks read (written beside the scripts), `root` the study's output directory.
pub fn scripts(s: &SlurmSection, name: &str, exe: &Path, config: &Path, root: &Path, tasks: usize) -> Scripts {
    let dir = root.join("slurm");
    let mut head = String::from("#!/bin/bash\n");
    let mut sb = |l: String| {
        head.push_str("#SBATCH ");
        head.push_str(&l);
        head.push('\n');
    };
    sb(format!("--job-name=rinspipe-{name}"));
    if let Some(p) = &s.partition {
        sb(format!("--partition={p}"));
    }
    if let Some(t) = &s.time {
        sb(format!("--time={t}"));
    }
    if let Some(m) = &s.mem {
        sb(format!("--mem={m}"));
    }
    if let Some(c) = s.cpus_per_task {
        sb(format!("--cpus-per-task={c}"));
    }
    for e in &s.extra {
        sb(e.clone());
    }
    let throttle = s.array_throttle.map(|t| format!("%{t}")).unwrap_or_default();
    let last = tasks.saturating_sub(1);
    let array = format!(
        "{head}#SBATCH --array=0-{last}{throttle}\n#SBATCH --output={}\n# One seed-run of the study per task (a variant × seed; study.json lists them in order).\n# A task already done with the same fingerprint is skipped, so the array can be resubmitted.\nexec {} study {} --out {} --task \"$SLURM_ARRAY_TASK_ID\" --if-exists skip\n",
        dir.join("task-%A_%a.out").display(),
        quote(exe),
        quote(config),
        quote(root),
    );
    let gather = format!(
        "{head}#SBATCH --output={}\n# The reports and study.json over the tasks that finished (a failed one is listed with its log).\nexec {} study {} --out {} --gather\n",
        dir.join("gather-%j.out").display(),
        quote(exe),
        quote(config),
        quote(root),
    );
    Scripts { dir, array, gather, tasks }
}

/// What `submit` did.
#[derive(Debug, Clone, Serialize)]
pub struct Submitted {
    pub array_job: String,
    pub gather_job: String,
    pub array_script: PathBuf,
    pub gather_script: PathBuf,
    pub tasks: usize,
}

/// The job id from `sbatch --parsable` ("id" or "id;cluster").
fn parse_job_id(out: &str) -> Option<String> {
    let id = out.trim().split(';').next()?.trim();
    (!id.is_empty() && id.chars().all(|c| c.is_ascii_digit())).then(|| id.to_string())
}

fn sbatch(args: &[&str], script: &Path) -> Result<String, PipelineError> {
    let o = std::process::Command::new("sbatch")
        .arg("--parsable")
        .args(args)
        .arg(script)
        .output()
        .map_err(|e| PipelineError::Config(format!("sbatch: {e} (is Slurm installed here?)")))?;
    let stdout = String::from_utf8_lossy(&o.stdout);
    if !o.status.success() {
        return Err(PipelineError::Internal(format!(
            "sbatch {} failed ({}): {}",
            script.display(),
            o.status,
            String::from_utf8_lossy(&o.stderr).trim()
        )));
    }
    parse_job_id(&stdout).ok_or_else(|| PipelineError::Internal(format!("sbatch printed no job id: {stdout:?}")))
}

/// Writes the config and scripts into `<root>/slurm/` and submits the array, then the gather
/// job after it; `submitted.json` records the job ids.
pub fn submit(sc: &Scripts, config_toml: &str, config_path: &Path) -> Result<Submitted, PipelineError> {
    let io = |p: &Path| {
        let p = p.display().to_string();
        move |source| PipelineError::Io { path: p.clone(), source }
    };
    std::fs::create_dir_all(&sc.dir).map_err(io(&sc.dir))?;
    crate::dataset::atomic::write_atomic(config_path, config_toml.as_bytes()).map_err(io(config_path))?;
    let (a, g) = (sc.dir.join("array.sh"), sc.dir.join("gather.sh"));
    crate::dataset::atomic::write_atomic(&a, sc.array.as_bytes()).map_err(io(&a))?;
    crate::dataset::atomic::write_atomic(&g, sc.gather.as_bytes()).map_err(io(&g))?;
    let array_job = sbatch(&[], &a)?;
    let gather_job = sbatch(&[&format!("--dependency=afterany:{array_job}")], &g)?;
    let s = Submitted { array_job, gather_job, array_script: a, gather_script: g, tasks: sc.tasks };
    let p = sc.dir.join("submitted.json");
    crate::dataset::atomic::write_atomic(&p, serde_json::to_string_pretty(&s).unwrap_or_default().as_bytes())
        .map_err(io(&p))?;
    Ok(s)
}

/// The array job id and the log of task `i`, as the array script names it, from
/// `submitted.json` (none when the study was not submitted through Slurm).
pub fn task_log(root: &Path, i: usize) -> Option<(String, PathBuf)> {
    let dir = root.join("slurm");
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("submitted.json")).ok()?).ok()?;
    let id = v["array_job"].as_str()?.to_string();
    Some((format!("{id}_{i}"), dir.join(format!("task-{id}_{i}.out"))))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_scripts_carry_the_settings_and_quote_the_paths() {
        let s = SlurmSection {
            partition: Some("nav".into()),
            time: Some("02:00:00".into()),
            mem: Some("2G".into()),
            cpus_per_task: Some(2),
            array_throttle: Some(8),
            extra: vec!["--account=lab".into()],
        };
        let sc = scripts(&s, "t", Path::new("/opt/rinspipe"), Path::new("/d/it's/c.toml"), Path::new("/d/out"), 24);
        for l in ["--partition=nav", "--time=02:00:00", "--mem=2G", "--cpus-per-task=2", "--account=lab"] {
            assert!(
                sc.array.contains(&format!("#SBATCH {l}\n")) && sc.gather.contains(&format!("#SBATCH {l}\n")),
                "{l}"
            );
        }
        assert!(sc.array.contains("#SBATCH --array=0-23%8\n"), "{}", sc.array);
        assert!(sc.array.contains("--task \"$SLURM_ARRAY_TASK_ID\" --if-exists skip"));
        assert!(sc.array.contains(r"'/d/it'\''s/c.toml'"), "{}", sc.array);
        assert!(sc.gather.contains("--gather") && !sc.gather.contains("--array"));
        assert_eq!(parse_job_id("123;cluster\n"), Some("123".into()));
        assert_eq!(parse_job_id("Submitted batch job 5"), None);
        assert!(SlurmSection { extra: vec!["a\nb".into()], ..Default::default() }.validate().is_err());
        assert!(SlurmSection { array_throttle: Some(0), ..Default::default() }.validate().is_err());
    }
}
