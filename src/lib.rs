//! rinspipe: a pipeline for recorded logs of two rotating inertial navigation systems (RINS).
//!
//! Data flow: `log` (sources: MCAP framing, text formats) → `schema` (message layouts, tables)
//! → `ingest` (accounting, QC via `qc`, Parquet via `dataset`) → later stages (replay, report).
//! The numerical core (`nav`, `qc` detectors) does no I/O.

pub mod batches;
pub mod cpu;
pub mod dataset;
pub mod error;
pub mod fusion;
pub mod ingest;
pub mod inspect;
pub mod log;
pub mod nav;
pub mod pipeline;
pub mod qc;
pub mod replay;
pub mod report;
pub mod schema;
pub mod sim;
pub mod stats;
pub mod time;
