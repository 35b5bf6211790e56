//! The run log: its checksummed format and reader ([`log`]), a run's directory of log
//! parts or its MCAP ([`run`]), the run's MCAP view and index ([`mcap`], for the file and
//! the live view alike), and the inboxes that take every topic a party records or shows
//! ([`inboxes`]). Used by the recorder, the viewer, the report and the evaluators; no
//! process here.

pub mod inboxes;
pub mod log;
pub mod mcap;
pub mod run;
