//! Control logic of the coordinator, without any networking: the trajectory tracking
//! controller (eq. 15-17, solved with Clarabel), the target's progress and reset, the
//! obstacle-avoidance interface with the APF baseline (the learned policy and the teacher plug into it), and the velocity
//! fusion (eq. 13-14).
//!
//! - [`ttc`]: eq. 15-17 as a short sequence of SOCPs.
//! - [`target`]: the target along the trajectory, and the target reset of Section III-A.
//! - [`avoidance`]: the controller interface and the artificial potential field.
//! - [`fusion`]: eq. 13-14.
//! - [`recovery`]: a fallback avoidance controller for the primary one's stalls.
//! - [`escape`]: a way planned round all the obstacles near, for a formation no avoidance
//!   controller gets past.
//! - [`shield`]: the safety filter every command goes through (a control barrier function QP).
//! - [`sidestep`]: a base the shield holds still against its command steps aside.
//! - [`coordinator`]: one control period, all of the above.
//! - [`watch`]: when the node holds the formation still (a base silent or stopped).
//!
//! The controller's model (the OAC state, the lead, the choice of passing over) is `cdpr-oac`;
//! the scripted teacher is `cdpr-teacher`; the closed loop with the simulator in one process is
//! `cdpr-closed-loop`.

pub mod avoidance;
pub mod coordinator;
pub mod escape;
pub mod fusion;
pub mod gate;
pub mod recovery;
pub mod shield;
pub mod sidestep;
pub mod target;
pub mod ttc;
pub mod watch;

pub use avoidance::ControllerKind;
pub use coordinator::{Coordinator, CycleOutput};
