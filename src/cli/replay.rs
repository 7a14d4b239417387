//! `rinspipe replay DATASET --out NAV.parquet`

use std::path::PathBuf;

use rinspipe::nav::earth::GravityModel;
use rinspipe::nav::mech::Vertical;
use rinspipe::replay;

use super::{usage, Failure, EXIT_OK};

#[derive(clap::Args)]
pub struct Args {
    /// An ingested dataset directory.
    dataset: PathBuf,
    /// Output nav table (Parquet); with --modes, the directory for `nav_<mode>.parquet`.
    #[arg(long, short)]
    out: PathBuf,
    /// Several modes in one invocation, sharing one pass over the input (single-a, single-b, joint).
    #[arg(long, value_delimiter = ',', conflicts_with_all = ["system"])]
    modes: Vec<replay::Mode>,
    /// Config file (TOML); its [replay] section sets everything below.
    #[arg(long)]
    config: Option<PathBuf>,
    /// System to replay.
    #[arg(long, value_parser = super::system_arg)]
    system: Option<rinspipe::log::System>,
    /// Normal gravity formula.
    #[arg(long, value_parser = ["wgs84", "somigliana-linear", "kf-gins", "psins", "psins2014"])]
    gravity: Option<String>,
    /// Vertical channel: free, or held at --height-m.
    #[arg(long, value_parser = ["free", "hold"])]
    vertical: Option<String>,
    #[arg(long)]
    height_m: Option<f64>,
    /// Output period, s (0: every sample).
    #[arg(long)]
    output_period_s: Option<f64>,
    /// Hash the input tables in full and compare with ingest.json (default: its sha256 after
    /// checking each file's size and row count).
    #[arg(long)]
    verify_inputs: bool,
    /// What to do when the output exists.
    #[arg(long, value_parser = ["error", "skip", "overwrite"], default_value = "error")]
    if_exists: String,
    /// `single` (the --system's IMU, with its rotation), or `joint` (stationary-only splice of
    /// A and B in the ship body frame, lever arms compensated to the reference point; see --rule).
    #[arg(long, value_parser = ["single", "joint"], default_value = "single")]
    mode: String,
    /// B's clock minus A's, ns (joint; default from [joint], else ingest's estimate).
    #[arg(long)]
    clock_offset_b_ns: Option<i64>,
    /// Joint rule: one stationary system at a time, or the mean of both while both are stationary.
    #[arg(long, value_parser = ["alternate", "average"])]
    rule: Option<String>,
    /// Joint: estimate B's mounting and clock offset from the log (report, or apply them).
    #[arg(long, value_parser = ["none", "report", "apply"])]
    estimate: Option<String>,
    /// Joint: lever-arm compensation to the reference point.
    #[arg(long, value_parser = ["compensate", "off"])]
    lever_arm: Option<String>,
}

pub fn run(a: Args, quiet: bool) -> Result<i32, Failure> {
    let resolved = super::config::load(a.config.as_deref())?;
    let mut cfg = resolved.config.replay.clone();
    if let Some(s) = &a.system {
        cfg.system = *s;
    }
    if let Some(g) = &a.gravity {
        cfg.gravity = serde_json::from_value(serde_json::Value::String(g.clone())).map_err(|e| usage(e.to_string()))?;
    }
    match a.vertical.as_deref() {
        Some("free") => cfg.vertical = Vertical::Free,
        Some(_) => cfg.vertical = Vertical::Hold { height_m: a.height_m.unwrap_or(cfg.initial.height_m) },
        None => {}
    }
    if let Some(p) = a.output_period_s {
        cfg.output.period_s = p;
    }
    cfg.verify_inputs |= a.verify_inputs;
    let _: GravityModel = cfg.gravity;
    let joint_cfg = joint_config(&resolved, &a);
    if !a.modes.is_empty() {
        return run_modes(&a, &cfg, &joint_cfg, quiet);
    }
    if a.out.exists() {
        match a.if_exists.as_str() {
            "skip" => return Ok(EXIT_OK),
            "overwrite" => {}
            _ => return Err(usage(format!("{} exists; pass --if-exists overwrite or skip", a.out.display()))),
        }
    }
    if a.mode == "joint" {
        let joint = joint_cfg;
        let r = replay::run_joint(&a.dataset, &cfg, &joint, &a.out)?;
        if !quiet {
            eprintln!(
                "replay joint: {} samples integrated ({} from A, {} from B, {} fallback epochs), {} handovers (→ {}), {} output rows → {}",
                r.samples_integrated,
                r.from_a,
                r.from_b,
                r.fallback_epochs,
                r.handovers.len(),
                r.handovers_output.path,
                r.output.rows,
                r.output.path
            );
        }
        return Ok(EXIT_OK);
    }
    let r = replay::run(&a.dataset, &cfg, &a.out)?;
    if !quiet {
        eprintln!(
            "replay single-{}: {} samples integrated ({} duplicates skipped), {} output rows → {}",
            cfg.system, r.samples_integrated, r.duplicates_skipped, r.output.rows, r.output.path
        );
    }
    Ok(EXIT_OK)
}

/// The [joint] section with the command-line overrides.
fn joint_config(resolved: &rinspipe::pipeline::Resolved, a: &Args) -> rinspipe::fusion::JointConfig {
    let mut joint = resolved.config.joint;
    match a.rule.as_deref() {
        Some("average") => joint.rule = rinspipe::fusion::Rule::Average,
        Some(_) => joint.rule = rinspipe::fusion::Rule::Alternate,
        None => {}
    }
    match a.estimate.as_deref() {
        Some("report") => joint.estimate = rinspipe::fusion::EstimateUse::Report,
        Some("apply") => joint.estimate = rinspipe::fusion::EstimateUse::Apply,
        Some(_) => joint.estimate = rinspipe::fusion::EstimateUse::None,
        None => {}
    }
    match a.lever_arm.as_deref() {
        Some("off") => joint.lever_arm = rinspipe::fusion::LeverArmMode::Off,
        Some(_) => joint.lever_arm = rinspipe::fusion::LeverArmMode::Compensate,
        None => {}
    }
    if let Some(c) = a.clock_offset_b_ns {
        joint.clock_offset_b_ns = Some(c);
    }
    joint
}

fn run_modes(
    a: &Args,
    cfg: &replay::ReplayConfig,
    joint: &rinspipe::fusion::JointConfig,
    quiet: bool,
) -> Result<i32, Failure> {
    let modes: Vec<_> = a.modes.iter().map(|m| (*m, a.out.join(m.nav_file()))).collect();
    for (_, p) in &modes {
        if p.exists() && a.if_exists != "overwrite" {
            if a.if_exists == "skip" {
                return Ok(EXIT_OK);
            }
            return Err(usage(format!("{} exists; pass --if-exists overwrite or skip", p.display())));
        }
    }
    std::fs::create_dir_all(&a.out).map_err(|e| anyhow::anyhow!("creating {}: {e}", a.out.display()))?;
    for ((m, _), (r, wall)) in modes.iter().zip(replay::run_modes(&a.dataset, cfg, joint, &modes)) {
        let r = r.map_err(|e| Failure::from(anyhow::Error::from(e).context(format!("replay {m}"))))?;
        if !quiet {
            for o in r.outputs() {
                eprintln!("replay {m}: {} rows → {} ({wall:.1} s)", o.rows, o.path);
            }
        }
    }
    Ok(EXIT_OK)
}
