//! Training of the learned obstacle-avoidance controller (OAC, Section III-C and IV-C).
//!
//! - [`config`]: a run's settings, grouped by concern ([`config::TrainConfig`]).
//! - [`env`]: the training environment on the simulator library (no network).
//! - [`nets`]: the policy (attention module, feature extractor, SAC head) and the critics, in
//!   burn (flex CPU backend).
//! - [`sac`]: Soft Actor-Critic: replay, clipped double Q, Polyak targets, automatic entropy;
//!   [`priority`]: prioritised behaviour cloning.
//! - [`demonstrator`]: the teacher as a component of the run (labels, driven episodes, DAgger).
//! - [`deploy`]: DAgger on the states the policy meets inside the full coordinator.
//! - [`averaging`]: iterate averaging of the policy's weights.
//! - [`trainer`]: the loop, the two-stage reward shaping, evaluations, progress.
//! - [`record`]: the curve, evaluations, checkpoint and summary a run records.
//! - [`run`]: a run from its files (fresh, resumed, a next phase, a starting policy);
//!   [`files`]: those files; [`soup`]: the mean of several fine-tunes' weights.
//! - [`eval`]: seeded evaluation episodes for every controller (SAC, APF, TTC, the teacher).
//! - [`error`]: the errors ([`TrainError`]).

pub mod averaging;
pub mod bench;
pub mod config;
pub mod demonstrator;
pub mod deploy;
pub mod env;
pub mod error;
pub mod eval;
pub mod files;
pub mod nets;
pub mod priority;
pub mod record;
pub mod run;
pub mod sac;
pub mod soup;
pub mod trainer;

pub use config::TrainConfig;
pub use error::TrainError;
pub use trainer::Trainer;
