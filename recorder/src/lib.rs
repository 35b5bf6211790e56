//! The run log and its recorder: the log format and reader ([`log`]), used by every
//! evaluator, and the `cdhrm-record` process, which links nothing else (no plotting).

pub mod log;
pub mod process;
