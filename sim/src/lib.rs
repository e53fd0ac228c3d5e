//! Simulator of the CDPR with four mobile bases (SPEC section 4), as a library: the same code
//! runs the multi-process simulation node, the in-process closed loop and training.
//!
//! - [`base`]: omnidirectional bases, velocity-commanded, saturated and acceleration-limited.
//! - [`platform`]: the MP as a dynamic point mass on four pull-only inextensible cables.
//! - [`obstacle`]: cylinders on scripted timed paths.
//! - [`collision`]: the five collision kinds with parry3d, with culling of far pairs.
//! - [`mocap`]: motion-capture emulation (noise, dropout, latency).
//! - [`world`]: everything together, stepped one control period at a time.
//! - [`run`]: the in-process scenario loop and its summary; [`bench`]: the speed benchmark.
//!
//! The controller's model (the OAC state, its costs, and the closed-form geometry the
//! platform's tests check against) is the crate `cdpr-oac`, which the controllers share.

pub mod base;
pub mod bench;
pub mod collision;
pub mod mocap;
pub mod obstacle;
pub mod platform;
pub mod run;
pub mod world;

#[cfg(test)]
mod tests_support;

pub use cdpr_proto::NUM_BASES;
pub use world::{SimError, StepReport, World};
