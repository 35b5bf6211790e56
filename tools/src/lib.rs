//! Run tooling: the run-log format, the recorder, the report, the launcher, the fault
//! campaign, the latency benchmark and the any-arm sweep.

pub mod bench;
pub mod faults;
pub mod log;
pub mod report;
pub mod scenario;
pub mod servo_watch;
pub mod sweep;
