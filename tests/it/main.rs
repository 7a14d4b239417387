//! Integration tests: one binary, one module per area (each extra test binary would link the
//! whole stack again).

mod cli;
mod corpus;
mod determinism;
mod fixtures;
mod fuzz;
mod interop;
mod joint;
mod nav_golden;
mod psins;
mod replay;
mod report;
mod simulate;
mod tables;
mod util;
