//! The config file: one TOML with a section per stage, unknown keys refused (exit 2, the key
//! named).

use std::path::Path;

use anyhow::Context;
use rinspipe::ingest::IngestOptions;
use rinspipe::replay::ReplayConfig;

use super::{usage, Failure};

#[derive(serde::Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct ConfigFile {
    #[serde(default)]
    pub ingest: Option<IngestOptions>,
    #[serde(default)]
    pub replay: Option<ReplayConfig>,
}

pub fn load(path: Option<&Path>) -> Result<ConfigFile, Failure> {
    let Some(p) = path else { return Ok(ConfigFile::default()) };
    let text = std::fs::read_to_string(p).with_context(|| format!("reading config {}", p.display()))?;
    toml::from_str(&text).map_err(|e| usage(format!("config {}: {e}", p.display())))
}
