//! Service names, in one place. Every name sits under a run's domain prefix so that
//! parallel tests and a live deployment on the same machine never meet.

/// One iceoryx2 publish-subscribe topic of the data flow.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Topic {
    TaskSetpoint,
    CableSetpoint,
    ActuatorCommand,
    SensorFeedback,
    ServoStatus,
    PoseEstimate,
    SimTruth,
    Health,
    /// The launcher's supervision events (`SupervisionNote`), for the run's record.
    Supervision,
    /// The link to the other host (`LinkStatus`), from `cdhrm-bridge`.
    Link,
    /// The tip as an external tracker measures it (`TipMeasurement`).
    Tracker,
}

impl Topic {
    pub const ALL: [Topic; 11] = [
        Topic::TaskSetpoint,
        Topic::CableSetpoint,
        Topic::ActuatorCommand,
        Topic::SensorFeedback,
        Topic::ServoStatus,
        Topic::PoseEstimate,
        Topic::SimTruth,
        Topic::Health,
        Topic::Supervision,
        Topic::Link,
        Topic::Tracker,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            Topic::TaskSetpoint => "task_setpoint",
            Topic::CableSetpoint => "cable_setpoint",
            Topic::ActuatorCommand => "actuator_command",
            Topic::SensorFeedback => "sensor_feedback",
            Topic::ServoStatus => "servo_status",
            Topic::PoseEstimate => "pose_estimate",
            Topic::SimTruth => "sim_truth",
            Topic::Health => "health",
            Topic::Supervision => "supervision",
            Topic::Link => "link",
            Topic::Tracker => "tracker",
        }
    }
}

/// The domain used when none is given: a deployment on the base controller.
pub const DEFAULT_DOMAIN: &str = "cdhrm";

/// Full service name of `topic` in `domain`, e.g. `cdhrm/sensor_feedback`.
pub fn service_name(domain: &str, topic: Topic) -> String {
    format!("{domain}/{}", topic.as_str())
}

/// Name of the event service that wakes the consumer of `topic`.
pub fn event_name(domain: &str, topic: Topic) -> String {
    format!("{domain}/{}.event", topic.as_str())
}

/// Name of the event service notified on every [`SPARSE_EVERY`]-th sample of `topic`,
/// for consumers that drain in batches (recorder, planner, pose estimate).
pub fn sparse_event_name(domain: &str, topic: Topic) -> String {
    format!("{domain}/{}.sparse", topic.as_str())
}

/// One sparse wake-up per this many samples.
pub const SPARSE_EVERY: u64 = 10;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_unique_and_prefixed() {
        let mut names: Vec<String> = Topic::ALL.iter().map(|t| service_name("run7", *t)).collect();
        names.extend(Topic::ALL.iter().map(|t| event_name("run7", *t)));
        names.extend(Topic::ALL.iter().map(|t| sparse_event_name("run7", *t)));
        assert!(names.iter().all(|n| n.starts_with("run7/")));
        let count = names.len();
        names.sort();
        names.dedup();
        assert_eq!(names.len(), count);
    }
}
