//! One inbox per topic a party takes, opened from the data flow's table
//! ([`cdhrm_shared::dataflow`]) and drained as run-log records: the recorder's and the
//! viewer's subscriptions, so that neither lists the topics by hand (and neither can
//! miss one the table gives it).

use crate::log::RecordOf;
use cdhrm_shared::dataflow::{self, Party};
use cdhrm_shared::messages::Payload;
use cdhrm_shared::services::Topic;
use cdhrm_shared::transport::{Error, Inbox};
use cdhrm_shared::{
    ActuatorCommand, CableSetpoint, Health, LinkStatus, PoseEstimate, SensorFeedback, ServoStatus, SimTruth,
    SupervisionNote, TaskSetpoint,
};
use iceoryx2::prelude::{ipc, Node, ZeroCopySend};

/// The inboxes of every topic `by` takes, in the table's order.
pub struct TopicInboxes {
    inboxes: Vec<Box<dyn DrainRecords>>,
}

impl TopicInboxes {
    pub fn open(node: &Node<ipc::Service>, domain: &str, by: Party) -> Result<Self, Error> {
        let inboxes =
            dataflow::taken_by(by).map(|flow| open(node, domain, flow.topic, by)).collect::<Result<_, _>>()?;
        Ok(Self { inboxes })
    }

    /// Take every queued sample of every topic, handing each to `each` as a record read
    /// where it lies (no copy of its arrays); how many. The first error `each` returns
    /// stops the drain and is returned.
    pub fn drain<E>(&self, mut each: impl FnMut(&RecordOf<'_>) -> Result<(), E>) -> Result<u64, DrainError<E>> {
        let mut first_error = None;
        let mut taken = 0;
        for inbox in &self.inboxes {
            taken += inbox.drain(&mut |record| match each(record) {
                Ok(()) => true,
                Err(e) => {
                    first_error = Some(e);
                    false
                }
            })?;
            if let Some(e) = first_error.take() {
                return Err(DrainError::Taker(e));
            }
        }
        Ok(taken)
    }
}

/// Why a drain stopped short.
#[derive(Debug)]
pub enum DrainError<E> {
    Receive(Error),
    /// What the taker said of a record.
    Taker(E),
}

impl<E> From<Error> for DrainError<E> {
    fn from(e: Error) -> Self {
        DrainError::Receive(e)
    }
}

/// One topic's inbox, its payload type erased.
trait DrainRecords {
    /// Take samples until none is queued or `each` says stop; how many were taken.
    fn drain(&self, each: &mut dyn FnMut(&RecordOf<'_>) -> bool) -> Result<u64, Error>;
}

struct Typed<T: std::fmt::Debug + ZeroCopySend + Payload + 'static> {
    inbox: Inbox<T>,
}

impl<T> DrainRecords for Typed<T>
where
    T: std::fmt::Debug + ZeroCopySend + Payload + 'static,
    for<'a> RecordOf<'a>: From<&'a T>,
{
    fn drain(&self, each: &mut dyn FnMut(&RecordOf<'_>) -> bool) -> Result<u64, Error> {
        let mut taken = 0;
        while let Some(go_on) = self.inbox.try_recv_with(|s: &T| each(&RecordOf::from(s)))? {
            taken += 1;
            if !go_on {
                break;
            }
        }
        Ok(taken)
    }
}

fn typed<T>(node: &Node<ipc::Service>, domain: &str, topic: Topic, by: Party) -> Result<Box<dyn DrainRecords>, Error>
where
    T: std::fmt::Debug + ZeroCopySend + Payload + 'static,
    for<'a> RecordOf<'a>: From<&'a T>,
{
    Ok(Box::new(Typed { inbox: Inbox::<T>::taking(node, domain, topic, by)? }))
}

/// The payload type of each topic (the table's `payload` column, as a type).
fn open(node: &Node<ipc::Service>, domain: &str, topic: Topic, by: Party) -> Result<Box<dyn DrainRecords>, Error> {
    match topic {
        Topic::SensorFeedback => typed::<SensorFeedback>(node, domain, topic, by),
        Topic::SimTruth => typed::<SimTruth>(node, domain, topic, by),
        Topic::ActuatorCommand => typed::<ActuatorCommand>(node, domain, topic, by),
        Topic::ServoStatus => typed::<ServoStatus>(node, domain, topic, by),
        Topic::TaskSetpoint => typed::<TaskSetpoint>(node, domain, topic, by),
        Topic::CableSetpoint => typed::<CableSetpoint>(node, domain, topic, by),
        Topic::PoseEstimate => typed::<PoseEstimate>(node, domain, topic, by),
        Topic::Health => typed::<Health>(node, domain, topic, by),
        Topic::Supervision => typed::<SupervisionNote>(node, domain, topic, by),
        Topic::Link => typed::<LinkStatus>(node, domain, topic, by),
        Topic::Tracker => typed::<cdhrm_shared::TipMeasurement>(node, domain, topic, by),
    }
}
