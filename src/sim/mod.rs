//! Log generation. `demo` is the first-order generator behind the sample log and the ingest
//! fixtures; the full simulator (exact increments, error model) builds on it.

pub mod demo;
