//! Task trajectories for the arm: board writing with a built-in stroke font, straight
//! lines, arcs and waypoint files; minimum-jerk time scaling within the speed,
//! acceleration and jerk limits; and the whole-trajectory check that must pass before
//! the first setpoint is streamed.

pub mod excitation;
pub mod follow;
pub mod font;
pub mod placement;
pub mod preview;
pub mod process;
pub mod scene;
pub mod task;
pub mod trajectory;

pub use placement::place_board;

/// Why a task cannot be planned or its trajectory is refused. A refusal says what, the
/// value and the limit (or the reach); where a library underneath failed, its error is
/// kept as the source.
#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    #[error("{0}")]
    Refused(String),
    #[error("{at}: {source}")]
    Statics {
        at: String,
        #[source]
        source: cdhrm_kinematics::StaticsError,
    },
    #[error("{at}: {source}")]
    Ik {
        at: String,
        #[source]
        source: cdhrm_kinematics::ik::IkError,
    },
    #[error("{path}: {source}")]
    File {
        path: std::path::PathBuf,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
}

impl From<font::NotInFont> for PlanError {
    fn from(e: font::NotInFont) -> Self {
        PlanError::Refused(e.to_string())
    }
}

impl From<String> for PlanError {
    fn from(refusal: String) -> Self {
        PlanError::Refused(refusal)
    }
}
pub use trajectory::{check, time_scale, CheckReport, Sample, Segment, Shape, Trajectory};
