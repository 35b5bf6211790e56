//! Run tooling: the run-log format, the recorder, the report, and the launcher.

pub mod faults;
pub mod log;
pub mod report;
