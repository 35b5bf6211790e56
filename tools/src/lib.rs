//! The evaluators: the fault campaign, the latency benchmark, the soak and the any-arm sweep. They
//! run the launcher (`cdhrm_launcher`) and judge its runs from the run log
//! (`cdhrm_runlog::log`), the report (`cdhrm_report`) and the supervision record.

pub use cdhrm_runlog::log;

pub mod bench;
pub mod clutter;
pub mod ecat_bench;
pub mod error;
pub mod faults;
pub mod link;
pub mod netns;
pub mod procs;
pub mod soak;
pub mod stages;
pub mod sweep;
