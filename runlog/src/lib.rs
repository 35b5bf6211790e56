//! The run log: its checksummed format and reader ([`log`]), a run's directory of log
//! parts or its MCAP ([`run`]), the run's MCAP view and index ([`mcap`], for the file and
//! the live view alike), the inboxes that take every topic a party records or shows
//! ([`inboxes`]), and a run read as a stream of ticks ([`ticks`]) and counted once
//! ([`counts`]: ticks run, missed, lost, watchdog trips, holds). Used by the recorder, the viewer, the report and the evaluators; no
//! process here.

pub mod counts;
pub mod inboxes;
pub mod log;
pub mod mcap;
pub mod run;
pub mod ticks;
