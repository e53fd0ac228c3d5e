//! The motors of a base, behind a small trait: the binary drives the simulator over Zenoh, a
//! dry run that only logs, or (on the robot) the motor controller.

use glam::DVec2;

/// Why the motors could not apply a velocity.
#[derive(Debug, thiserror::Error)]
pub enum MotorsError {
    /// The link to the motors (the motor controller's bus, or the simulator over the network)
    /// failed.
    #[error("motors link: {0}")]
    Link(#[source] Box<dyn std::error::Error + Send + Sync>),
    /// The motor controller refused the velocity.
    #[error("motor controller refused ({vx_mps:+.3}, {vy_mps:+.3}) m/s: {reason}")]
    Refused {
        /// The velocity asked, m/s.
        vx_mps: f64,
        /// The velocity asked, m/s.
        vy_mps: f64,
        /// The controller's reason.
        reason: String,
    },
}

/// Where the agent sends the velocity it decided.
pub trait Motors {
    /// Applies a planar velocity (m/s, F_I) for the coming period. `state_seq` is the snapshot
    /// this period answers, `cmd_seq` and `compute_us` describe the command applied (0 if none).
    fn apply(
        &mut self,
        v_mps: DVec2,
        state_seq: u64,
        cmd_seq: u64,
        compute_us: f64,
    ) -> Result<(), MotorsError>;
}

/// Motors that only log what they would do (for bench tests of the agent on a desk).
#[derive(Debug, Default)]
pub struct DryRun {
    last: Option<DVec2>,
}

impl Motors for DryRun {
    fn apply(
        &mut self,
        v_mps: DVec2,
        _state_seq: u64,
        cmd_seq: u64,
        _compute_us: f64,
    ) -> Result<(), MotorsError> {
        if self.last != Some(v_mps) {
            eprintln!(
                "dry-run motors: v = ({:+.3}, {:+.3}) m/s (command {cmd_seq})",
                v_mps.x, v_mps.y
            );
            self.last = Some(v_mps);
        }
        Ok(())
    }
}
