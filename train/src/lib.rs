//! Training of the learned obstacle-avoidance controller (OAC, Section III-C and IV-C).
//!
//! - [`env`]: the training environment on the simulator library (no network).
//! - [`nets`]: the policy (attention module, feature extractor, SAC head) and the critics, in
//!   burn (flex CPU backend).
//! - [`sac`]: Soft Actor-Critic: replay, clipped double Q, Polyak targets, automatic entropy.
//! - [`trainer`]: the loop, the two-stage reward shaping, checkpoints, progress.
//! - [`deploy`]: DAgger on the states the policy meets inside the full coordinator.
//! - [`eval`]: seeded evaluation episodes for every controller (SAC, APF, TTC).
#![warn(missing_docs)]

pub mod bench;
pub mod deploy;
pub mod env;
pub mod eval;
pub mod nets;
pub mod priority;
pub mod sac;
pub mod trainer;
