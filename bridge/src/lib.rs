//! `cdhrm-bridge`: one host's part of a run joined to the other's over Zenoh. Each host
//! keeps its own iceoryx2 domain; the bridge on each side subscribes there to the topics
//! the other side consumes, sends them over the link ([`wire`]), and publishes what
//! arrives into its own domain as the producers on the other host would. Which topics
//! cross, and which way, follows from which process runs where ([`cdhrm_shared::hosts`]).
//!
//! Liveness across the link is Zenoh's: each bridge declares a liveliness token for
//! itself (naming its build's sample layout and its config's hash, so that two that
//! disagree refuse each other before any sample flows) and one per live process of its
//! host; it publishes what it sees of the peer's as [`cdhrm_shared::LinkStatus`].

pub mod link;
pub mod run;
pub mod wire;
