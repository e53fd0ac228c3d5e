//! One control period of the coordinator: measured state in, four base commands out.
//!
//! ```text
//! snapshot ─► target (progress + reset) ─► TTC (eq. 15-17) ──────────────┐
//!          └► OAC state (28) ─► avoidance controller ─► fusion (eq. 13-14) ─► v*_i
//! ```

use std::time::Instant;

use cdpr_proto::msg::StateSnapshot;
use cdpr_proto::{NUM_BASES, Params};
use cdpr_sim::base::clamp_norm;
use cdpr_sim::oac::{ACTION_DIM, build_state, nearest_obstacle};
use glam::DVec2;

use crate::avoidance::{AvoidanceController, to_action};
use crate::fusion;
use crate::target::{Target, TargetTracker};
use crate::ttc::{Ttc, TtcOutput, TtcStatus};

/// Above this fusion weight the TTC's reference is re-seeded from the measured bases each period.
pub const REFERENCE_FOLLOWS_ABOVE_ALPHA: f64 = 0.5;

/// What one period produced, for commands and telemetry.
#[derive(Debug, Clone, Copy)]
pub struct CycleOutput {
    /// Fused, saturated velocity command per base, m/s.
    pub commands: [DVec2; NUM_BASES],
    /// The target tracked this period.
    pub target: Target,
    /// Fusion weight of the OAC (0 without an avoidance controller or an obstacle).
    pub alpha: f64,
    /// TTC output (eq. 17) and its status.
    pub ttc: TtcOutput,
    /// Avoidance controller output, m/s (zero without one).
    pub v_oac: [DVec2; NUM_BASES],
    /// Wall time of the whole period (target, TTC, OAC, fusion), us.
    pub cycle_us: f64,
}

/// The coordinator's control logic, free of any networking.
pub struct Coordinator {
    params: Params,
    ttc: Ttc,
    target: TargetTracker,
    avoidance: Option<Box<dyn AvoidanceController>>,
    prev_action: [f64; ACTION_DIM],
}

impl Coordinator {
    /// A coordinator tracking `target`, with an optional avoidance controller (without one, the
    /// TTC alone drives the bases).
    pub fn new(
        params: &Params,
        ttc: Ttc,
        target: TargetTracker,
        avoidance: Option<Box<dyn AvoidanceController>>,
    ) -> Self {
        Self {
            params: params.clone(),
            ttc,
            target,
            avoidance,
            prev_action: [0.0; ACTION_DIM],
        }
    }

    /// Name of the controller combination (`ttc`, or the avoidance controller's name).
    pub fn controller_name(&self) -> &str {
        self.avoidance.as_ref().map_or("ttc", |a| a.name())
    }

    /// The target tracker.
    pub fn target(&self) -> &TargetTracker {
        &self.target
    }

    /// One control period from a measured snapshot.
    pub fn cycle(&mut self, snap: &StateSnapshot) -> CycleOutput {
        let start = Instant::now();
        let dt = self.params.sim.control_period_s;
        // The target reset is part of the OAC (Section III-A): without one, the TTC tracks the
        // nominal target.
        let reset_by: &[_] = if self.avoidance.is_some() {
            &snap.obstacles
        } else {
            &[]
        };
        let target = self.target.advance(dt, snap.mp, reset_by);
        let obstacle = nearest_obstacle(snap);
        let oac_target = if self
            .avoidance
            .as_ref()
            .is_some_and(|a| a.targets_beyond_obstacles())
        {
            self.target.avoidance_target(&target, &snap.obstacles)
        } else {
            target.p
        };
        let state = build_state(snap, oac_target, &self.prev_action, obstacle);
        let alpha = match (&self.avoidance, obstacle) {
            (Some(_), Some(o)) => {
                fusion::alpha(state.obstacle(), o.diameter_m, &self.params.fusion)
            }
            _ => 0.0,
        };
        // While the avoidance controller dominates, the TTC's reference follows the measured
        // bases instead of pulling them back to where the TTC alone would have them.
        if alpha > REFERENCE_FOLLOWS_ABOVE_ALPHA {
            self.ttc.reset();
        }
        let ttc = self.ttc.step(target.p, &snap.bases, snap.mp);
        let v_oac = match &mut self.avoidance {
            Some(oac) => {
                let v = oac.act(&state);
                self.prev_action = to_action(&v);
                v
            }
            None => [DVec2::ZERO; NUM_BASES],
        };
        // An infeasible TTC step holds still: its velocities are zero already.
        debug_assert!(ttc.status != TtcStatus::Infeasible || ttc.v_mps == [DVec2::ZERO; NUM_BASES]);
        let v_max = self.params.robot.v_max_mps;
        let commands = fusion::fuse(alpha, &v_oac, &ttc.v_mps).map(|v| clamp_norm(v, v_max));
        CycleOutput {
            commands,
            target,
            alpha,
            ttc,
            v_oac,
            cycle_us: start.elapsed().as_secs_f64() * 1e6,
        }
    }
}
