//! Simulator of the CDPR with four mobile bases (SPEC section 4), as a library: the same code
//! runs the multi-process simulation node, the in-process closed loop and training.
//!
//! - [`base`]: omnidirectional bases, velocity-commanded, saturated and acceleration-limited.
//! - [`platform`]: the MP as a dynamic point mass on four pull-only inextensible cables.
//! - [`obstacle`]: cylinders on scripted timed paths.
//! - [`collision`]: the five collision kinds with parry3d, with culling of far pairs.
//! - [`mocap`]: motion-capture emulation (noise, dropout, latency).
//! - [`world`]: everything together, stepped one control period at a time.
//! - [`oac`]: the 28-number OAC state and the costs and rewards of eq. 2-12, 18, 19.
//! - [`lead`]: the obstacle led ahead of its motion; [`over`]: the choice of passing over.
//! - [`geometry`]: closed forms (lowest point inside the cable spheres, cable-cylinder contact).
//! - [`run`]: the in-process scenario loop and its summary; [`bench`]: the speed benchmark.
#![warn(missing_docs)]

pub mod base;
pub mod bench;
pub mod collision;
pub mod geometry;
pub mod lead;
pub mod mocap;
pub mod oac;
pub mod obstacle;
pub mod over;
pub mod platform;
pub mod run;
pub mod world;

#[cfg(test)]
mod tests_support;

pub use cdpr_proto::NUM_BASES;
pub use world::{SimError, StepReport, World};
