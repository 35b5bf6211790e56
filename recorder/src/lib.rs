//! The recorder process (`cdhrm-record`): every topic of a run into its log and MCAP
//! (the format, the view and the reader are `cdhrm-runlog`'s).

pub mod process;
