//! Task trajectories for the arm: board writing with a built-in stroke font, straight
//! lines, arcs and waypoint files; minimum-jerk time scaling within the speed,
//! acceleration and jerk limits; and the whole-trajectory check that must pass before
//! the first setpoint is streamed.

pub mod font;
pub mod placement;
pub mod preview;
pub mod process;
pub mod scene;
pub mod task;
pub mod trajectory;

pub use placement::place_board;
pub use trajectory::{check, time_scale, CheckReport, Sample, Segment, Shape, Trajectory};
