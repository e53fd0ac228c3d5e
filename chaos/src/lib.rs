//! Chaos runs of the distributed system (`cdpr chaos`, docs/FAULTS.md), without Zenoh:
//!
//! - [`plan`]: the timed fault plan (`[[fault]]` tables: when, how long, what, on which process
//!   or link), checked before anything starts.
//! - [`proxy`]: the TCP proxy that sits on one link of the mesh and delays, throttles, black-holes
//!   or resets it.
//! - [`analysis`]: what a run did around each fault: when each base came to rest, the spread of
//!   those times, the cables' stretch and the MP's swing during the stop, when the run resumed,
//!   the commands refused and the contacts.
//!
//! Process faults (kill, freeze, restart) are signals the launcher sends; message loss and clock
//! skew are armed inside the targeted process (`cdpr_net::fault`).

pub mod analysis;
pub mod plan;
pub mod proxy;

pub use plan::{Fault, FaultKind, FaultPlan, PlanError, Target};
