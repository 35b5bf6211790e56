//! Which process runs on which host, which topics cross the link and which way, and how
//! the two hosts reach each other ([`LinkArgs`]; `cdhrm-bridge` turns them into its Zenoh
//! session). Here, not in the bridge, so that the launcher plans a split without linking
//! Zenoh.
//!
//! The default split keeps the real-time pair and what feeds it at the tick's pace on the
//! arm's base controller (hal-sim, servo, and kinematics: the solver turns each task
//! point into cable lengths within the stream's lead, and its stretch compensation reads
//! the servo's status every few ticks), and puts what people use on the operator station
//! (planner, recorder, viewer). What crosses is then one small TaskSetpoint per tick
//! toward the arm, streamed 200 ticks ahead, so the link's latency and jitter only eat
//! into that lead; and the arm's samples toward the operator, for the planner's clock,
//! the record and the view, none of which is on the control path.

use crate::services::Topic;
use crate::ProcessKind;
use std::path::PathBuf;

/// The two sides of the link.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Host {
    /// The operator station: planner, recorder, viewer by default.
    Operator,
    /// The arm's base controller: hal-sim, servo, kinematics by default.
    Base,
}

impl Host {
    pub fn name(self) -> &'static str {
        match self {
            Host::Operator => "operator",
            Host::Base => "base",
        }
    }

    pub fn peer(self) -> Host {
        match self {
            Host::Operator => Host::Base,
            Host::Base => Host::Operator,
        }
    }
}

/// A process that may sit on either host. The launcher runs on both (each host's part
/// of a run has its own).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Place {
    Process(ProcessKind),
    Viewer,
}

impl Place {
    pub const ALL: [Place; 6] = [
        Place::Process(ProcessKind::HalSim),
        Place::Process(ProcessKind::Servo),
        Place::Process(ProcessKind::Kinematics),
        Place::Process(ProcessKind::Planner),
        Place::Process(ProcessKind::Recorder),
        Place::Viewer,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Place::Process(kind) => kind.name(),
            Place::Viewer => "viewer",
        }
    }

    pub fn from_name(name: &str) -> Option<Place> {
        Self::ALL.into_iter().find(|p| p.name() == name)
    }
}

/// A `--local` split that cannot run, named.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SplitError {
    #[error("--local = '{names}': no process '{name}' (one of {known})")]
    NoSuchProcess { names: String, name: String, known: String },
    #[error("--local = '{names}': the servo and hal-sim run on one host (the real-time pair never crosses a link)")]
    RealTimePairSplit { names: String },
}

/// The processes on this host; the others are on the peer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Split {
    pub host: Host,
    local: Vec<Place>,
}

impl Split {
    /// The default split for `host`.
    pub fn default_for(host: Host) -> Self {
        use ProcessKind::*;
        let base = [Place::Process(HalSim), Place::Process(Servo), Place::Process(Kinematics)];
        let local = match host {
            Host::Base => base.to_vec(),
            Host::Operator => Place::ALL.into_iter().filter(|p| !base.contains(p)).collect(),
        };
        Self { host, local }
    }

    /// `names` (comma-separated process names) on `host`, the rest on the peer.
    pub fn parse(host: Host, names: &str) -> Result<Self, SplitError> {
        let mut local = Vec::new();
        for name in names.split(',').map(str::trim).filter(|n| !n.is_empty()) {
            let place = Place::from_name(name).ok_or_else(|| SplitError::NoSuchProcess {
                names: names.into(),
                name: name.into(),
                known: Place::ALL.iter().map(|p| p.name()).collect::<Vec<_>>().join(", "),
            })?;
            if !local.contains(&place) {
                local.push(place);
            }
        }
        let split = Self { host, local };
        let servo = split.is_local(Place::Process(ProcessKind::Servo));
        if servo != split.is_local(Place::Process(ProcessKind::HalSim)) {
            return Err(SplitError::RealTimePairSplit { names: names.into() });
        }
        Ok(split)
    }

    pub fn is_local(&self, place: Place) -> bool {
        self.local.contains(&place)
    }

    pub fn local(&self) -> &[Place] {
        &self.local
    }

    /// Whether a Health sample of `kind` is this host's to send.
    pub fn is_local_kind(&self, kind: u8) -> bool {
        self.local.iter().any(|p| matches!(p, Place::Process(k) if *k as u8 == kind))
    }

    /// The topics this host sends to the peer: those whose producer is here and of which
    /// some taker is there ([`crate::dataflow::crossing`]). Health goes both ways, each
    /// host sending its own processes' (see [`Split::is_local_kind`]); the launcher's
    /// supervision notes go to the recorder's host.
    pub fn outgoing(&self) -> Vec<Topic> {
        self.crossing(|this, place| this.is_local(place), |this, place| !this.is_local(place))
    }

    /// The topics the peer sends to this host.
    pub fn incoming(&self) -> Vec<Topic> {
        self.crossing(|this, place| !this.is_local(place), |this, place| this.is_local(place))
    }

    fn crossing(&self, from: impl Fn(&Self, Place) -> bool, to: impl Fn(&Self, Place) -> bool) -> Vec<Topic> {
        crate::dataflow::crossing(|place| from(self, place), |place| to(self, place))
    }
}

/// How the two hosts' bridges reach each other (the launcher's and the bridge's options).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct LinkArgs {
    /// Accept the peer's connection on this Zenoh endpoint (e.g. `tcp/10.0.0.2:7447`,
    /// `tls/10.0.0.2:7447`). Nothing is listened on unless given; the other side then
    /// `--connect`s to it.
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Option<String>,
    /// Connect to the peer at this Zenoh endpoint (retried until it answers).
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Option<String>,
    /// TLS: the certificate authority both sides' certificates are signed by (PEM).
    /// With `--tls-cert` and `--tls-key`, the link is mutual TLS: each side proves itself
    /// to the other, and only `tls/` endpoints are allowed.
    #[arg(long, value_name = "FILE", requires_all = ["tls_cert", "tls_key"])]
    pub tls_ca: Option<PathBuf>,
    /// TLS: this side's certificate (PEM), signed by `--tls-ca`.
    #[arg(long, value_name = "FILE", requires = "tls_ca")]
    pub tls_cert: Option<PathBuf>,
    /// TLS: this side's private key (PEM).
    #[arg(long, value_name = "FILE", requires = "tls_ca")]
    pub tls_key: Option<PathBuf>,
    /// Declare the link (and the peer's processes) lost after this long without a word
    /// from the peer, ms (Zenoh's lease; keep-alives go at a quarter of it).
    #[arg(long, default_value_t = LinkArgs::DEFAULT_LEASE_MS, value_name = "MS")]
    pub lease_ms: u64,
}

/// A link option that cannot work, named.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct LinkError(pub String);

impl LinkArgs {
    /// `--lease-ms`'s default: a second without a word from the peer.
    pub const DEFAULT_LEASE_MS: u64 = 1000;

    /// A plain TCP link: listen on or connect to these endpoints, the default lease.
    pub fn tcp(listen: Option<String>, connect: Option<String>) -> Self {
        Self { listen, connect, lease_ms: Self::DEFAULT_LEASE_MS, ..Self::default() }
    }

    /// Whether the link is (mutual) TLS.
    pub fn tls(&self) -> bool {
        self.tls_ca.is_some()
    }

    /// Every endpoint checked: one given, of the link's protocol, TLS files readable.
    pub fn check(&self) -> Result<(), LinkError> {
        if self.listen.is_none() && self.connect.is_none() {
            return Err(LinkError("give --listen ENDPOINT on one host and --connect ENDPOINT on the other".into()));
        }
        let want = if self.tls() { "tls/" } else { "tcp/" };
        for (option, endpoint) in [("--listen", &self.listen), ("--connect", &self.connect)] {
            let Some(endpoint) = endpoint else { continue };
            if !endpoint.starts_with(want) {
                let why = if self.tls() { "with --tls-ca the link is TLS" } else { "without --tls-ca the link is TCP" };
                return Err(LinkError(format!("{option} = '{endpoint}': expected {want}HOST:PORT ({why})")));
            }
            let address = &endpoint[want.len()..];
            if address.rsplit_once(':').is_none_or(|(host, port)| host.is_empty() || port.parse::<u16>().is_err()) {
                return Err(LinkError(format!("{option} = '{endpoint}': expected {want}HOST:PORT")));
            }
        }
        for (option, file) in [("--tls-ca", &self.tls_ca), ("--tls-cert", &self.tls_cert), ("--tls-key", &self.tls_key)]
        {
            if let Some(file) = file {
                std::fs::metadata(file).map_err(|e| LinkError(format!("{option} = '{}': {e}", file.display())))?;
            }
        }
        if self.lease_ms < 100 {
            return Err(LinkError(format!("--lease-ms = {}: at least 100 ms", self.lease_ms)));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_split_sends_the_task_to_the_arm_and_the_arm_to_the_operator() {
        let (operator, base) = (Split::default_for(Host::Operator), Split::default_for(Host::Base));
        assert_eq!(operator.outgoing(), vec![Topic::TaskSetpoint, Topic::Health]);
        assert_eq!(operator.outgoing(), base.incoming());
        assert_eq!(base.outgoing(), operator.incoming());
        assert_eq!(
            base.outgoing(),
            vec![
                Topic::SensorFeedback,
                Topic::SimTruth,
                Topic::ActuatorCommand,
                Topic::ServoStatus,
                Topic::CableSetpoint,
                Topic::PoseEstimate,
                Topic::Tracker,
                Topic::Health,
                Topic::Supervision,
            ]
        );
        assert!(base.is_local_kind(ProcessKind::Servo as u8) && !base.is_local_kind(ProcessKind::Planner as u8));
    }

    #[test]
    fn another_split_moves_the_topics_with_the_processes() {
        // The solver on the operator station: the cable setpoints cross instead.
        let base = Split::parse(Host::Base, "hal-sim,servo").unwrap();
        assert!(base.incoming().contains(&Topic::CableSetpoint) && !base.incoming().contains(&Topic::TaskSetpoint));
        assert!(base.outgoing().contains(&Topic::ServoStatus));
        let operator = Split::parse(Host::Operator, "kinematics,planner,recorder,viewer").unwrap();
        assert_eq!(operator.outgoing(), base.incoming());
        assert_eq!(operator.incoming(), base.outgoing());
    }

    #[test]
    fn a_split_of_the_real_time_pair_or_an_unknown_name_is_refused_by_name() {
        let e = Split::parse(Host::Base, "servo,kinematics").unwrap_err().to_string();
        assert!(e.contains("'servo,kinematics'") && e.contains("real-time pair"), "{e}");
        let e = Split::parse(Host::Base, "hal-sim,servoo").unwrap_err().to_string();
        assert!(e.contains("no process 'servoo'"), "{e}");
    }

    fn args(listen: Option<&str>, connect: Option<&str>) -> LinkArgs {
        LinkArgs::tcp(listen.map(Into::into), connect.map(Into::into))
    }

    #[test]
    fn a_bad_endpoint_is_refused_by_name() {
        assert!(args(None, None).check().unwrap_err().to_string().contains("--listen ENDPOINT"));
        let e = args(Some("udp/1.2.3.4:7447"), None).check().unwrap_err().to_string();
        assert!(e.contains("--listen = 'udp/1.2.3.4:7447'") && e.contains("tcp/HOST:PORT"), "{e}");
        let e = args(None, Some("tcp/1.2.3.4:99999")).check().unwrap_err().to_string();
        assert!(e.contains("--connect = 'tcp/1.2.3.4:99999'"), "{e}");
        let mut tls = args(None, Some("tcp/1.2.3.4:7447"));
        (tls.tls_ca, tls.tls_cert, tls.tls_key) =
            (Some("/nonexistent/ca.pem".into()), Some("c".into()), Some("k".into()));
        assert!(tls.check().unwrap_err().to_string().contains("with --tls-ca the link is TLS"));
        tls.connect = Some("tls/1.2.3.4:7447".into());
        assert!(tls.check().unwrap_err().to_string().contains("--tls-ca = '/nonexistent/ca.pem'"));
    }
}
