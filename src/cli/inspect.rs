//! `rinspipe inspect LOG|DIR`

use std::path::PathBuf;

use rinspipe::inspect;

use super::{Failure, EXIT_OK};

#[derive(clap::Args)]
pub struct Args {
    /// An MCAP log or an ingested dataset directory.
    path: PathBuf,
    /// Output format on stdout.
    #[arg(long, value_parser = ["text", "json"], default_value = "text")]
    format: String,
}

pub fn run(a: Args) -> Result<i32, Failure> {
    if a.path.is_dir() {
        let v = inspect::inspect_dataset(&a.path)?;
        if a.format == "json" {
            println!("{}", serde_json::to_string_pretty(&v).unwrap_or_default());
        } else {
            print_dataset(&v);
        }
        // A dataset whose tables its manifest does not vouch for: shown, then refused (exit 2).
        let bad: Vec<String> = v["tables"]
            .as_array()
            .into_iter()
            .flatten()
            .filter(|t| t["manifest"] != "ok")
            .map(|t| format!("{}: {}", t["file"].as_str().unwrap_or(""), t["manifest"].as_str().unwrap_or("")))
            .collect();
        if !bad.is_empty() {
            return Err(super::usage(format!(
                "{}: tables the manifest does not vouch for: {}",
                a.path.display(),
                bad.join("; ")
            )));
        }
        return Ok(EXIT_OK);
    }
    let s = inspect::inspect_log(&a.path)?;
    if a.format == "json" {
        println!("{}", serde_json::to_string_pretty(&s).unwrap_or_default());
        return Ok(EXIT_OK);
    }
    println!("file:        {} ({} bytes)", s.path, s.bytes);
    println!("profile:     {}", s.profile.as_deref().unwrap_or("-"));
    println!("library:     {}", s.library.as_deref().unwrap_or("-"));
    println!("summary:     {}", if s.has_summary { "present" } else { "absent (linear scan)" });
    let comp: Vec<String> =
        s.compression.iter().map(|(k, n)| format!("{}: {n}", if k.is_empty() { "none" } else { k })).collect();
    println!("chunks:      {} ({})", s.chunks, comp.join(", "));
    println!("channels:");
    for c in &s.channels {
        let span = match (c.first_t_ns, c.last_t_ns) {
            (Some(a), Some(b)) => format!("{:.3}..{:.3} s", a as f64 * 1e-9, b as f64 * 1e-9),
            _ => "-".into(),
        };
        let rate = match (c.min_rate_hz, c.max_rate_hz, c.mean_rate_hz) {
            (Some(lo), Some(hi), Some(m)) => format!("{m:.3} Hz ({lo:.3}..{hi:.3})"),
            _ => "-".into(),
        };
        println!(
            "  {:<22} {:>10} msgs  {:<36} {rate}  gaps {} ({} missing)  out-of-order {}  undecodable {}  [{}]",
            c.topic, c.messages, span, c.sequence_gaps, c.missing_samples, c.out_of_order, c.undecodable, c.schema
        );
    }
    for (name, md) in &s.metadata {
        println!("metadata {name}: {} entries", md.len());
    }
    for d in &s.damaged {
        println!("damaged: bytes {}..{} {}: {}", d.start, d.end, d.kind, d.detail);
    }
    Ok(EXIT_OK)
}

fn print_dataset(v: &serde_json::Value) {
    println!("dataset:     {}", v["dataset"].as_str().unwrap_or("-"));
    if let Some(e) = v["manifest_error"].as_str() {
        println!("manifest:    {e}");
    }
    println!("ingest exit: {}   time scale: {}", v["exit_code"], v["time_scale"].as_str().unwrap_or("-"));
    if let Some(l) = v["losses"].as_array().filter(|l| !l.is_empty()) {
        println!("losses:");
        for x in l {
            println!("  - {}", x.as_str().unwrap_or(""));
        }
    }
    println!("streams:");
    for s in v["streams"].as_array().into_iter().flatten() {
        let secs = |k: &str| s[k].as_i64().map(|t| format!("{:.3}", t as f64 * 1e-9)).unwrap_or_else(|| "-".into());
        println!(
            "  {:<12} {:>10} rows  t {}..{} s  dt {} ns  missing {}  flags {}",
            s["table"].as_str().unwrap_or(""),
            s["rows"],
            secs("first_t_ns"),
            secs("last_t_ns"),
            s["nominal_dt_ns"],
            s["missing_samples"],
            s["flag_counts"]
        );
    }
    if let Some(m) = v["clock_offset_b_vs_a"]["median_offset_b_minus_a_ns"].as_i64() {
        println!("clock offset B − A: {:.1} µs", m as f64 * 1e-3);
    }
    println!("files:");
    for t in v["tables"].as_array().into_iter().flatten() {
        let m = t["manifest"].as_str().unwrap_or("");
        println!(
            "  {:<22} {:>10} rows  {:>3} row groups  {:>12} bytes{}",
            t["file"].as_str().unwrap_or(""),
            t["rows"],
            t["row_groups"],
            t["bytes"],
            if m == "ok" { String::new() } else { format!("  manifest: {m}") }
        );
    }
}
