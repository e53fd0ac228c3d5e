//! Wire types, parameters, frames and the scenario format of the CDPR with four mobile bases.
//!
//! This crate has no physics, no solver and no networking: it is what every process and every
//! tool agrees on.
//! - [`params`]: every number of SPEC section 2 and Table I, with the paper's values as defaults,
//!   loadable from TOML and validated.
//! - [`frames`]: `F_I` <-> `F_M` (SPEC section 3), base numbering, nominal layouts.
//! - [`keys`]: key expressions under a configurable prefix, process roles.
//! - [`msg`]: messages that cross the network (state snapshot, base command, base status), with a
//!   schema version.
//! - [`brake`]: how a base stops on its own (the agents and the sim's drives): the whole
//!   formation comes to rest at one moment.
//! - [`scenario`]: the scenario file format (SPEC section 9); [`path`]: the target polyline.

pub mod brake;
pub mod error;
pub mod frames;
pub mod keys;
pub mod msg;
pub mod params;
pub mod path;
pub mod scenario;

pub use error::ConfigError;
pub use frames::NUM_BASES;
pub use glam::{DVec2, DVec3};
pub use params::Params;
