//! The run log and its recorder: the log format and reader ([`log`]), used by every
//! evaluator, its MCAP view ([`mcap`]), and the `cdhrm-record` process (no plotting).

pub mod inboxes;
pub mod log;
pub mod mcap;
pub mod process;
