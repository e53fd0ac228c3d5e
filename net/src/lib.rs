//! The network adapter of every CDPR process: Zenoh session configuration (peer mode with
//! explicit endpoints and multicast scouting off by default; client or router for a lab network),
//! JSON payloads with a declared encoding and a schema check, liveliness tokens, and the clock.
//!
//! Nothing here knows about control; the processes' logic lives in libraries without Zenoh.
//!
//! - [`config`]: modes, endpoints, the `CDPR_*` environment, the Zenoh configuration.
//! - [`publish`] and [`subscribe`]: typed messages out and in (JSON, schema-checked).
//! - [`liveliness`]: tokens of the processes, their events and queries.
//! - [`clock`]: real-time or lockstep, and the wall clock.
//! - [`args`]: the network flags of every node; [`runtime`]: tokio, Zenoh's threads, logging.
//! - [`security`]: mutual TLS and access control by certificate name (`--secure`).
//! - [`fault`]: message loss and clock skew a chaos run arms inside a process.
//! - [`flight`]: the flight recorder of a process, what it sent and received (`--record`).
//! - [`error`]: the errors ([`NetError`]).

pub mod args;
pub mod clock;
pub mod config;
pub mod error;
pub mod fault;
pub mod flight;
pub mod liveliness;
pub mod publish;
pub mod runtime;
pub mod security;
pub mod subscribe;

pub use args::{NetArgs, Switch};
pub use clock::{Clock, now_s};
pub use config::{Mode, NetConfig, TlsFiles};
pub use error::{NetError, Result};
pub use liveliness::{
    alive_now, announce, linked_peers, peer_event, watch_peers, watch_peers_with,
};
pub use publish::{Delivery, publisher, put, put_now};
pub use runtime::{
    ZENOH_RUNTIME_ONE_THREAD, block_on, close, init_log, lock, one_zenoh_thread, run_node,
};
pub use subscribe::{Subscriber, decode, log_received, subscribe, subscribe_with};
