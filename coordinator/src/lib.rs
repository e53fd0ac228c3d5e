//! Control logic of the coordinator, without any networking: the trajectory tracking
//! controller (eq. 15-17, solved with Clarabel), the target's progress and reset, the
//! obstacle-avoidance controllers (the APF baseline now, the SAC policy later), and the velocity
//! fusion (eq. 13-14).
//!
//! - [`ttc`]: eq. 15-17 as a short sequence of SOCPs.
//! - [`target`]: the target along the trajectory, and the target reset of Section III-A.
//! - [`avoidance`]: the controller interface and the artificial potential field.
//! - [`fusion`]: eq. 13-14.
//! - [`coordinator`]: one control period, all of the above; [`in_process`]: the closed loop
//!   with the simulator in one process.
#![warn(missing_docs)]

pub mod avoidance;
pub mod coordinator;
pub mod detour;
pub mod fusion;
pub mod in_process;
pub mod target;
pub mod ttc;

pub use coordinator::{Coordinator, CycleOutput};
