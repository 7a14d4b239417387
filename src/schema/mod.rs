//! Message layouts of the logs and schemas of the output tables, in one place.

pub mod flags;
pub mod messages;
pub mod tables;
