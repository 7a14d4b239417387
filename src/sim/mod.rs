//! Log generation. `demo` is the first-order generator behind the sample log and the ingest
//! fixtures; `schedule` (turntable schemes), `motion` (ship truth) and `truth` (exact
//! increments by inverse mechanization) are the simulator's core.

pub mod clock;
pub mod demo;
pub mod errors;
pub mod motion;
pub mod scenario;
pub mod schedule;
pub mod truth;
