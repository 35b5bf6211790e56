//! Run tooling: the run-log format, the recorder, the report, the launcher, the fault
//! campaign and the latency benchmark.

pub mod bench;
pub mod faults;
pub mod log;
pub mod report;
pub mod scenario;
