//! The lockstep start's timing, which two processes must agree on: the servo holds tick
//! 0's answer back until the planner has planned, and the hardware process waits for that
//! answer. Planning (the board's placement, the whole-trajectory check) takes seconds on a
//! loaded machine: were the clock to run on meanwhile, the arm would idle a
//! wall-clock-dependent number of ticks before the task and two runs of one task would
//! differ.

use std::time::Duration;

/// How long the servo holds tick 0 for the planner's first setpoint.
pub const START_TIMEOUT: Duration = Duration::from_secs(60);

/// How long the hardware process waits for tick 0's command: the servo's hold and 5 s
/// more, so that the servo's wait always ends first and the hardware never gives up on
/// a servo that is still waiting for its plan.
pub const FIRST_COMMAND_TIMEOUT: Duration = Duration::from_secs(START_TIMEOUT.as_secs() + 5);
