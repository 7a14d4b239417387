//! Regenerates the bundled sample log `sample-data/dual-rins-demo.mcap`:
//! `cargo run --example write_sample_log [OUT] [DURATION_S]`.

use std::fs::File;
use std::io::BufWriter;

use rinspipe::log::mcap_write::LogWriterOptions;
use rinspipe::sim::demo::{write_demo, DemoSpec};

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let out = args.next().unwrap_or_else(|| "sample-data/dual-rins-demo.mcap".into());
    let duration_s: f64 = args.next().map(|s| s.parse()).transpose()?.unwrap_or(180.0);
    let spec = DemoSpec { duration_s, ..DemoSpec::default() };
    let (w, n) = write_demo(BufWriter::new(File::create(&out)?), &spec, &LogWriterOptions::default())?;
    drop(w);
    eprintln!("wrote {out}: {n} messages, {duration_s} s");
    Ok(())
}
