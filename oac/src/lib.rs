//! The obstacle-avoidance controller's model (OAC, Section III of the paper), as pure functions:
//! what the coordinator, the training environment and evaluation share, with no simulator, no
//! solver and no network.
//!
//! - [`state`]: the 28-number state in the MP's frame (Section III-A), built from a snapshot.
//! - [`costs`]: the seven costs of eq. 2-12 and the two stages' rewards, eq. 18-19.
//! - [`estimate`]: a constant-velocity Kalman filter per obstacle, its motion estimate.
//! - [`lead`]: the obstacle's position led ahead of its estimated motion.
//! - [`attention`]: which obstacle the policy's state shows when several are in view.
//! - [`over`]: the choice of passing over an obstacle or going round it.
//! - [`clearance`]: signed clearances of the robot's bodies to an obstacle, with gradients.
//! - [`geometry`]: closed forms (lowest point inside the cable spheres, cable-cylinder contact,
//!   the shortest path round a disk).

pub mod attention;
pub mod clearance;
pub mod costs;
pub mod estimate;
pub mod geometry;
pub mod lead;
pub mod over;
pub mod state;

#[cfg(test)]
mod test_support;

pub use costs::{Costs, RewardStage};
pub use state::*;
