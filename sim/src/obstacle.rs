//! Obstacles: vertical cylinders standing on the ground, moved along a scripted timed path or
//! placed from outside (SPEC section 4).

use cdpr_proto::msg::ObstacleState;
use cdpr_proto::scenario::{ObstacleSpec, PathPoint};
use glam::DVec3;

/// How an obstacle moves.
#[derive(Debug, Clone, PartialEq)]
pub enum ObstacleMotion {
    /// Piecewise-linear timed path, held at both ends (it may stop suddenly and start again).
    Scripted(ObstacleSpec),
    /// Placed at a fixed position until moved again from outside (e.g. a network client).
    Placed(DVec3),
}

/// One cylinder obstacle.
#[derive(Debug, Clone, PartialEq)]
pub struct Obstacle {
    /// Stable id.
    pub id: u32,
    /// Diameter `d_o`, m.
    pub diameter_m: f64,
    /// Height `h_o`, m.
    pub height_m: f64,
    /// Its motion.
    pub motion: ObstacleMotion,
}

impl Obstacle {
    /// A scripted obstacle from its scenario entry.
    pub fn scripted(id: u32, spec: &ObstacleSpec) -> Self {
        Self {
            id,
            diameter_m: spec.diameter_m,
            height_m: spec.height_m,
            motion: ObstacleMotion::Scripted(spec.clone()),
        }
    }

    /// A static obstacle whose bottom centre is at `p`.
    pub fn placed(id: u32, p: DVec3, diameter_m: f64, height_m: f64) -> Self {
        Self {
            id,
            diameter_m,
            height_m,
            motion: ObstacleMotion::Placed(p),
        }
    }

    /// A static obstacle that stands at `xy` from `t = 0`.
    pub fn fixed_spec(xy: [f64; 2], diameter_m: f64, height_m: f64) -> ObstacleSpec {
        ObstacleSpec {
            diameter_m,
            height_m,
            path: vec![PathPoint { t_s: 0.0, xy }],
        }
    }

    /// Bottom centre at time `t_s`, m, F_I.
    pub fn position_at(&self, t_s: f64) -> DVec3 {
        match &self.motion {
            ObstacleMotion::Scripted(spec) => spec.position_at(t_s),
            ObstacleMotion::Placed(p) => *p,
        }
    }

    /// What motion capture sees of it at `t_s`.
    pub fn state_at(&self, t_s: f64) -> ObstacleState {
        ObstacleState {
            id: self.id,
            p: self.position_at(t_s),
            diameter_m: self.diameter_m,
            height_m: self.height_m,
        }
    }
}
