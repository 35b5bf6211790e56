//! The data flow, declared once: every topic with its payload, its producer, who takes it
//! and how each is woken, whether it is recorded, its MCAP channel. What used to be
//! written out beside each other is derived from [`DATAFLOW`]: the topics that cross
//! between the two hosts ([`crate::hosts::Split`]), how the bridge wakes for each, the
//! neighbours each process watches, the launcher's start and stop order, the recorder's
//! and the viewer's subscriptions, the MCAP channels, and the graph in
//! `docs/ARCHITECTURE.md` ([`markdown`], compared by a test). A process opens its ports
//! through the table ([`crate::transport::Inbox::taking`]), so one that takes a topic the
//! table does not give it fails at start, naming both.
//!
//! A new topic is one row here, its payload in `messages.rs`, and its record in the run
//! log.

use crate::hosts::{Host, Place, Split};
use crate::services::Topic;
use crate::ProcessKind;

/// Who publishes or takes a topic: a process of the run (on either host), or one of the
/// two coordinators every host runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Party {
    Process(ProcessKind),
    Viewer,
    /// The launcher and supervisor of this host.
    Launcher,
    /// `cdhrm-bridge`: the link to the other host.
    Bridge,
}

impl Party {
    pub const HAL_SIM: Party = Party::Process(ProcessKind::HalSim);
    pub const SERVO: Party = Party::Process(ProcessKind::Servo);
    pub const KINEMATICS: Party = Party::Process(ProcessKind::Kinematics);
    pub const PLANNER: Party = Party::Process(ProcessKind::Planner);
    pub const RECORDER: Party = Party::Process(ProcessKind::Recorder);

    pub fn name(self) -> &'static str {
        match self {
            Party::Process(kind) => kind.name(),
            Party::Viewer => "viewer",
            Party::Launcher => "launcher",
            Party::Bridge => "bridge",
        }
    }

    /// Where it runs in a two-host split (the coordinators run on both).
    pub fn place(self) -> Option<Place> {
        match self {
            Party::Process(kind) => Some(Place::Process(kind)),
            Party::Viewer => Some(Place::Viewer),
            Party::Launcher | Party::Bridge => None,
        }
    }
}

/// How a taker is woken by a topic's samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Wake {
    /// At every sample: the stream a control process waits for.
    Each,
    /// Every [`crate::services::SPARSE_EVERY`]-th sample: consumers that drain in batches.
    Sparse,
    /// Never: drained on the taker's own schedule (each listener costs the publisher a
    /// system call per notification, on the control path).
    Polled,
}

impl Wake {
    pub fn name(self) -> &'static str {
        match self {
            Wake::Each => "each sample",
            Wake::Sparse => "every 10th",
            Wake::Polled => "polled",
        }
    }
}

/// One taker of a topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Take {
    pub by: Party,
    pub wake: Wake,
    /// Whether the taker watches the producer's node and says its death (Health
    /// Degraded, `Fault::NeighbourDead`). The real-time pair does not: each has its own
    /// staleness watchdog on the other's samples, which acts within ticks.
    pub watches: bool,
}

const fn take(by: Party, wake: Wake) -> Take {
    Take { by, wake, watches: false }
}

const fn watching(by: Party, wake: Wake) -> Take {
    Take { by, wake, watches: true }
}

/// Who publishes a topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Producer {
    One(Party),
    /// Every process of the run (each its own samples).
    EveryProcess,
}

/// How a topic appears in the run's MCAP and the live view.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Shown {
    /// On its own channel, this topic.
    Channel(&'static str),
    /// As lines on `/log` (foxglove.Log).
    Log,
    /// Not shown (in the run log only).
    No,
}

/// One topic of the data flow.
#[derive(Debug, Clone, Copy)]
pub struct Flow {
    pub topic: Topic,
    /// The payload's type in `messages.rs`.
    pub payload: &'static str,
    pub producer: Producer,
    pub takers: &'static [Take],
    pub shown: Shown,
    /// How the bridge that forwards it to the other host is woken: at most as often as
    /// this, and only as often as a taker on the other side is ([`Flow::bridge_wake`]).
    pub across: Wake,
    /// Why it exists, in a line.
    pub what: &'static str,
}

use Party as P;
use Wake::{Each, Polled, Sparse};

/// The data flow. Row order is the run log's and the MCAP's channel order.
pub const DATAFLOW: [Flow; 11] = [
    Flow {
        topic: Topic::SensorFeedback,
        payload: "SensorFeedback",
        producer: Producer::One(P::HAL_SIM),
        takers: &[
            take(P::SERVO, Each),
            take(P::KINEMATICS, Sparse),
            take(P::PLANNER, Sparse),
            take(P::Launcher, Sparse),
            watching(P::RECORDER, Polled),
            take(P::Viewer, Polled),
        ],
        shown: Shown::Channel("/sensor/feedback"),
        across: Sparse,
        what: "the encoders at each tick: the one clock",
    },
    Flow {
        topic: Topic::SimTruth,
        payload: "SimTruth",
        producer: Producer::One(P::HAL_SIM),
        takers: &[take(P::RECORDER, Polled), take(P::Viewer, Polled)],
        shown: Shown::Channel("/sim/truth"),
        across: Polled,
        what: "the simulated arm's true state (the record and the view only)",
    },
    Flow {
        topic: Topic::ActuatorCommand,
        payload: "ActuatorCommand",
        producer: Producer::One(P::SERVO),
        takers: &[take(P::HAL_SIM, Each), watching(P::RECORDER, Polled), take(P::Viewer, Polled)],
        shown: Shown::Channel("/servo/command"),
        across: Polled,
        what: "each drive's speed for the tick",
    },
    Flow {
        topic: Topic::ServoStatus,
        payload: "ServoStatus",
        producer: Producer::One(P::SERVO),
        takers: &[watching(P::KINEMATICS, Sparse), take(P::RECORDER, Polled), take(P::Viewer, Polled)],
        shown: Shown::Channel("/servo/status"),
        across: Polled,
        what: "the servo's errors, mode and reference (the solver's stretch compensation)",
    },
    Flow {
        topic: Topic::TaskSetpoint,
        payload: "TaskSetpoint",
        producer: Producer::One(P::PLANNER),
        takers: &[
            watching(P::KINEMATICS, Each),
            take(P::Launcher, Polled),
            watching(P::RECORDER, Polled),
            take(P::Viewer, Polled),
        ],
        shown: Shown::Channel("/planner/task"),
        across: Each,
        what: "the task's joint angles for a tick, streamed ahead",
    },
    Flow {
        topic: Topic::CableSetpoint,
        payload: "CableSetpoint",
        producer: Producer::One(P::KINEMATICS),
        takers: &[take(P::SERVO, Each), watching(P::RECORDER, Polled), take(P::Viewer, Polled)],
        shown: Shown::Channel("/kinematics/cable_setpoint"),
        across: Each,
        what: "each cable's displacement for a tick",
    },
    Flow {
        topic: Topic::PoseEstimate,
        payload: "PoseEstimate",
        producer: Producer::One(P::KINEMATICS),
        takers: &[take(P::PLANNER, Each), take(P::RECORDER, Polled), take(P::Viewer, Polled)],
        shown: Shown::Channel("/kinematics/pose"),
        across: Polled,
        what: "the joint angles the cables say (the planner's first pose)",
    },
    Flow {
        topic: Topic::Tracker,
        payload: "TipMeasurement",
        producer: Producer::One(P::HAL_SIM),
        takers: &[take(P::KINEMATICS, Polled), take(P::RECORDER, Polled), take(P::Viewer, Polled)],
        shown: Shown::Channel("/tracker"),
        across: Polled,
        what: "the tip as an external tracker measures it (calibration, the tip loop)",
    },
    Flow {
        topic: Topic::Health,
        payload: "Health",
        producer: Producer::EveryProcess,
        takers: &[take(P::Launcher, Each), take(P::RECORDER, Polled), take(P::Viewer, Polled)],
        shown: Shown::Channel("/health"),
        across: Polled,
        what: "each process's state and fault",
    },
    Flow {
        topic: Topic::Supervision,
        payload: "SupervisionNote",
        producer: Producer::One(P::Launcher),
        takers: &[take(P::RECORDER, Polled), take(P::Viewer, Polled)],
        shown: Shown::Log,
        across: Polled,
        what: "the launcher's supervision events, for the record",
    },
    Flow {
        topic: Topic::Link,
        payload: "LinkStatus",
        producer: Producer::One(P::Bridge),
        takers: &[
            take(P::SERVO, Polled),
            take(P::PLANNER, Polled),
            take(P::Launcher, Polled),
            take(P::RECORDER, Polled),
            take(P::Viewer, Polled),
        ],
        shown: Shown::No,
        across: Polled,
        what: "the link to the other host and the peer's processes (never crosses)",
    },
];

/// The row of `topic`.
pub fn flow(topic: Topic) -> &'static Flow {
    DATAFLOW.iter().find(|f| f.topic == topic).expect("every topic has a row (a test checks)")
}

impl Flow {
    /// Whether the recorder writes it to the run log (the recorder is among its takers).
    pub fn recorded(&self) -> bool {
        self.taken_by(P::RECORDER).is_some()
    }

    /// How `by` takes this topic, if it does.
    pub fn taken_by(&self, by: Party) -> Option<&'static Take> {
        self.takers.iter().find(|t| t.by == by)
    }

    /// Whether the publisher notifies at every sample (some taker waits for each).
    /// Every publisher wakes the sparse takers anyway.
    pub fn notifies_each(&self) -> bool {
        self.takers.iter().any(|t| t.wake == Each)
    }

    /// How the bridge forwarding this topic is woken when the takers on the other side
    /// are `remote`: as often as the most urgent of them, but no more than `across`.
    pub fn bridge_wake(&self, remote: impl Fn(Party) -> bool) -> Wake {
        let most_urgent = self.takers.iter().filter(|t| remote(t.by)).map(|t| t.wake).min().unwrap_or(Polled);
        most_urgent.max(self.across)
    }
}

/// The topics `by` takes, in table order.
pub fn taken_by(by: Party) -> impl Iterator<Item = &'static Flow> {
    DATAFLOW.iter().filter(move |f| f.taken_by(by).is_some())
}

/// The processes whose nodes `kind` watches: the producers of what it takes with
/// [`Take::watches`].
pub fn neighbours_of(kind: ProcessKind) -> Vec<ProcessKind> {
    let mut neighbours = Vec::new();
    for flow in DATAFLOW.iter().filter(|f| f.taken_by(Party::Process(kind)).is_some_and(|t| t.watches)) {
        if let Producer::One(Party::Process(producer)) = flow.producer {
            if !neighbours.contains(&producer) {
                neighbours.push(producer);
            }
        }
    }
    neighbours
}

/// The order the launcher starts a run's processes: first those that publish nothing
/// the others take (the recorder: a subscriber only sees what is published after it
/// exists, and the log must hold the run from its first tick); then the hardware
/// process, which owns the clock; then up the command path, each process after the one
/// it commands (the servo after the hardware, the solver after the servo, the planner
/// after the solver), so that nothing is commanded before its taker is there.
pub fn start_order() -> Vec<ProcessKind> {
    let produces_for_others = |kind: ProcessKind| {
        DATAFLOW.iter().any(|f| {
            f.producer == Producer::One(Party::Process(kind)) && f.takers.iter().any(|t| t.by != Party::Viewer)
        })
    };
    let mut order: Vec<ProcessKind> =
        ProcessKind::ALL.into_iter().filter(|k| *k != ProcessKind::HalSim && !produces_for_others(*k)).collect();
    let mut next = Some(ProcessKind::HalSim);
    while let Some(kind) = next {
        order.push(kind);
        // Who commands `kind`: the producer of what it waits for at each sample.
        next = DATAFLOW.iter().find_map(|f| match (f.producer, f.taken_by(Party::Process(kind))) {
            (Producer::One(Party::Process(p)), Some(t)) if t.wake == Each && !order.contains(&p) => Some(p),
            _ => None,
        });
    }
    for kind in ProcessKind::ALL {
        if !order.contains(&kind) {
            order.push(kind);
        }
    }
    order
}

/// The order the launcher stops them: the control chain first, from the hardware up
/// (the drives disabled before anything that feeds them goes), and what only records
/// last, so that it sees every other process's last samples.
pub fn stop_order() -> Vec<ProcessKind> {
    let start = start_order();
    let first_control = start.iter().position(|k| *k == ProcessKind::HalSim).unwrap_or(0);
    let (recorders, control) = start.split_at(first_control);
    control.iter().chain(recorders).copied().collect()
}

/// The topics that cross from the host where `from` holds to the one where `to` holds,
/// for [`Split::outgoing`] and [`Split::incoming`]: those whose producer is on the
/// sending side and some taker on the receiving one. Health goes both ways (each host
/// sends its own processes'). Each host's launcher has its notes, which go one way
/// only, toward the record: to the recorder's host (the viewer there shows them; a
/// viewer on the other host shows its own launcher's), since a bridge that forwarded
/// them both ways would send each note back. The link's status never crosses.
pub fn crossing(from: impl Fn(Place) -> bool, to: impl Fn(Place) -> bool) -> Vec<Topic> {
    let on = |f: &dyn Fn(Place) -> bool, party: Party| party.place().is_some_and(f);
    DATAFLOW
        .iter()
        .filter(|flow| match flow.producer {
            Producer::EveryProcess => true,
            Producer::One(Party::Bridge) => false,
            Producer::One(Party::Launcher) => flow.recorded() && on(&to, P::RECORDER) && !on(&from, P::RECORDER),
            Producer::One(producer) => on(&from, producer) && flow.takers.iter().any(|t| on(&to, t.by)),
        })
        .map(|flow| flow.topic)
        .collect()
}

/// The data flow as Markdown: a Mermaid graph and the table, as `docs/ARCHITECTURE.md`
/// shows it between its `dataflow` markers.
pub fn markdown() -> String {
    let base = Split::default_for(Host::Base);
    let host_of = |party: Party| match party.place() {
        Some(place) if base.is_local(place) => "base",
        Some(_) => "operator",
        None => "both",
    };
    let producer_name = |p: Producer| match p {
        Producer::One(party) => party.name(),
        Producer::EveryProcess => "every process",
    };
    let mut out = String::from("```mermaid\nflowchart LR\n");
    for flow in &DATAFLOW {
        for take in flow.takers.iter().filter(|t| t.wake != Polled) {
            let arrow = if take.wake == Each { "-->" } else { "-.->" };
            out += &format!("  {}{arrow}|{}| {}\n", node(flow.producer), flow.topic.as_str(), party_node(take.by));
        }
    }
    out += "```\n\nSolid: woken at each sample; dotted: every 10th. The recorder and the viewer poll every topic.\n\n";
    out += "| topic | payload | producer | takers (wake; * watches the producer) | recorded | MCAP | lives on (default split) |\n";
    out += "|---|---|---|---|---|---|---|\n";
    for flow in &DATAFLOW {
        let takers: Vec<String> = flow
            .takers
            .iter()
            .map(|t| format!("{}{} ({})", t.by.name(), if t.watches { "*" } else { "" }, t.wake.name()))
            .collect();
        let shown = match flow.shown {
            Shown::Channel(c) => format!("`{c}`"),
            Shown::Log => "`/log` lines".into(),
            Shown::No => "-".into(),
        };
        let lives = match flow.producer {
            Producer::One(party) => host_of(party),
            Producer::EveryProcess => "both",
        };
        out += &format!(
            "| `{}` | `{}` | {} | {} | {} | {} | {} |\n",
            flow.topic.as_str(),
            flow.payload,
            producer_name(flow.producer),
            takers.join(", "),
            if flow.recorded() { "yes" } else { "no" },
            shown,
            lives
        );
    }
    let names = |order: Vec<ProcessKind>| order.iter().map(|k| k.name()).collect::<Vec<_>>().join(", ");
    out += &format!("\nStart order: {}. Stop order: {}.\n", names(start_order()), names(stop_order()));
    out
}

fn party_node(party: Party) -> String {
    party.name().replace('-', "_")
}

fn node(producer: Producer) -> String {
    match producer {
        Producer::One(party) => party_node(party),
        Producer::EveryProcess => "every_process".into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_topic_has_one_row_and_every_row_its_payload() {
        for topic in Topic::ALL {
            assert_eq!(DATAFLOW.iter().filter(|f| f.topic == topic).count(), 1, "{topic:?}");
        }
        let type_names = [
            (Topic::SensorFeedback, std::any::type_name::<crate::SensorFeedback>()),
            (Topic::SimTruth, std::any::type_name::<crate::SimTruth>()),
            (Topic::ActuatorCommand, std::any::type_name::<crate::ActuatorCommand>()),
            (Topic::ServoStatus, std::any::type_name::<crate::ServoStatus>()),
            (Topic::TaskSetpoint, std::any::type_name::<crate::TaskSetpoint>()),
            (Topic::CableSetpoint, std::any::type_name::<crate::CableSetpoint>()),
            (Topic::PoseEstimate, std::any::type_name::<crate::PoseEstimate>()),
            (Topic::Health, std::any::type_name::<crate::Health>()),
            (Topic::Supervision, std::any::type_name::<crate::SupervisionNote>()),
            (Topic::Link, std::any::type_name::<crate::LinkStatus>()),
            (Topic::Tracker, std::any::type_name::<crate::TipMeasurement>()),
        ];
        for (topic, type_name) in type_names {
            assert!(type_name.ends_with(&format!("::{}", flow(topic).payload)), "{topic:?}: {type_name}");
        }
        assert!(DATAFLOW.iter().all(Flow::recorded), "the recorder takes every topic");
    }

    #[test]
    fn the_derived_orders_and_neighbours_are_the_runs() {
        use ProcessKind::*;
        assert_eq!(start_order(), vec![Recorder, HalSim, Servo, Kinematics, Planner]);
        assert_eq!(stop_order(), vec![HalSim, Servo, Kinematics, Planner, Recorder]);
        assert_eq!(neighbours_of(Kinematics), vec![Servo, Planner]);
        assert_eq!(neighbours_of(Recorder), vec![HalSim, Servo, Planner, Kinematics]);
        assert!(neighbours_of(Servo).is_empty() && neighbours_of(HalSim).is_empty());
    }

    #[test]
    fn the_bridge_wakes_as_often_as_the_taker_across_needs_and_no_more() {
        let remote = |names: &'static [Party]| move |p: Party| names.contains(&p);
        let task = flow(Topic::TaskSetpoint);
        assert_eq!(task.bridge_wake(remote(&[P::KINEMATICS, P::RECORDER])), Each);
        assert_eq!(task.bridge_wake(remote(&[P::RECORDER])), Polled);
        assert_eq!(flow(Topic::SensorFeedback).bridge_wake(remote(&[P::PLANNER, P::RECORDER])), Sparse);
        // The planner waits for its first pose; across, the bridge polls it.
        assert_eq!(flow(Topic::PoseEstimate).bridge_wake(remote(&[P::PLANNER])), Polled);
    }

    /// `docs/ARCHITECTURE.md` shows the table as [`markdown`] draws it, between its
    /// markers. `CDHRM_UPDATE_DOCS=1 cargo test -p cdhrm-shared dataflow` writes it there.
    #[test]
    fn the_architecture_page_shows_this_table() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/ARCHITECTURE.md");
        let page = std::fs::read_to_string(&path).unwrap();
        let (begin, end) = ("<!-- dataflow: generated from shared/src/dataflow.rs -->\n", "<!-- dataflow: end -->");
        let (a, b) = (page.find(begin).expect("begin marker") + begin.len(), page.find(end).expect("end marker"));
        if std::env::var_os("CDHRM_UPDATE_DOCS").is_some() {
            std::fs::write(&path, format!("{}{}{}", &page[..a], markdown(), &page[b..])).unwrap();
            return;
        }
        assert_eq!(
            page[a..b],
            markdown(),
            "docs/ARCHITECTURE.md's data flow is not the table's: CDHRM_UPDATE_DOCS=1 cargo test -p cdhrm-shared dataflow"
        );
    }
}
