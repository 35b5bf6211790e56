//! Run tooling: the launcher's supervision policy, the report, the fault campaign, the
//! latency benchmark and the any-arm sweep. The run log is `cdhrm_recorder::log`.

pub use cdhrm_recorder::log;

pub mod bench;
pub mod faults;
pub mod files;
pub mod launcher;
pub mod report;
pub mod scenario;
pub mod servo_watch;
pub mod supervision;
pub mod sweep;
