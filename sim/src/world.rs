//! The whole simulated CDPR: four bases, the platform on its cables, obstacles, and the
//! collision check, stepped one control period at a time.

use cdpr_proto::Params;
use cdpr_proto::frames::anchor_of;
use cdpr_proto::msg::{ObstacleState, SCHEMA_VERSION, StateSnapshot};
use cdpr_proto::scenario::Scenario;
use glam::{DVec2, DVec3};

use crate::NUM_BASES;
use crate::base::OmniBase;
use crate::collision::{CollisionChecker, CollisionReport};
use crate::obstacle::Obstacle;
use crate::platform::{Platform, PlatformModel};
use cdpr_oac::geometry::lowest_point_in_balls;

/// Why the simulator refused an input.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    /// The parameters failed validation.
    #[error("invalid parameters: {0}")]
    Params(String),
    /// No point lies within cable length of all four anchors: the cables cannot hold the MP.
    #[error("bases at {0:?} are too far apart: no MP position keeps every cable within its length")]
    InfeasibleLayout([DVec3; NUM_BASES]),
    /// A velocity command held NaN or infinity. Nothing was stepped.
    #[error("non-finite velocity command for base {base_id}: {v:?}")]
    NonFiniteCommand {
        /// Base id, 1..=4.
        base_id: usize,
        /// The command.
        v: DVec2,
    },
    /// A new obstacle when the world already holds [`MAX_OBSTACLES`]. Nothing was added.
    #[error("obstacle {id} refused: the world holds {max} obstacles already")]
    TooManyObstacles {
        /// The refused obstacle's id.
        id: u32,
        /// [`MAX_OBSTACLES`].
        max: usize,
    },
}

/// Obstacles a world holds at most, the scenario's and those added over the network together:
/// a peer that sends thousands would otherwise grow every state snapshot and every control
/// period's clearance checks without bound.
pub const MAX_OBSTACLES: usize = 32;

/// What happened during one control period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepReport {
    /// The five collision kinds at the end of the period (`None` from [`World::step_dynamics`]).
    pub collisions: Option<CollisionReport>,
    /// Which cables were slack at the end of the period.
    pub slack: [bool; NUM_BASES],
}

/// The simulated robot and its surroundings.
#[derive(Debug, Clone)]
pub struct World {
    params: Params,
    model: PlatformModel,
    checker: CollisionChecker,
    substeps: u32,
    dt_s: f64,
    t_s: f64,
    seq: u64,
    bases: [OmniBase; NUM_BASES],
    mp: Platform,
    obstacles: Vec<Obstacle>,
    obstacle_states: Vec<ObstacleState>,
}

impl World {
    /// A world with the bases at rest at `bases` (z = 0) and the MP at rest at its static
    /// equilibrium under them.
    pub fn new(
        params: &Params,
        bases: [DVec3; NUM_BASES],
        obstacles: Vec<Obstacle>,
    ) -> Result<Self, SimError> {
        params
            .validate()
            .map_err(|e| SimError::Params(e.to_string()))?;
        let anchors = bases.map(|p| anchor_of(p, params.robot.anchor_height_m));
        let mp0 = lowest_point_in_balls(&anchors, params.robot.cable_length_m)
            .ok_or(SimError::InfeasibleLayout(bases))?;
        let mut w = Self {
            params: params.clone(),
            model: PlatformModel::from_params(params),
            checker: CollisionChecker::new(&params.robot, params.sim.exact_query_within_m),
            substeps: params.sim.substeps(),
            dt_s: params.sim.physics_dt_s,
            t_s: 0.0,
            seq: 0,
            bases: bases.map(OmniBase::at_rest),
            mp: Platform::at_rest(mp0),
            obstacles,
            obstacle_states: Vec::new(),
        };
        w.refresh_obstacles();
        Ok(w)
    }

    /// The world a scenario starts in.
    pub fn from_scenario(s: &Scenario) -> Result<Self, SimError> {
        let obstacles = s
            .obstacles
            .iter()
            .enumerate()
            .map(|(k, o)| Obstacle::scripted(k as u32, o))
            .collect();
        Self::new(&s.params, s.initial_bases(), obstacles)
    }

    fn refresh_obstacles(&mut self) {
        let t = self.t_s;
        self.obstacle_states.clear();
        self.obstacle_states
            .extend(self.obstacles.iter().map(|o| o.state_at(t)));
    }

    fn check_commands(cmds: &[DVec2; NUM_BASES]) -> Result<(), SimError> {
        match cmds.iter().position(|v| !v.is_finite()) {
            Some(i) => Err(SimError::NonFiniteCommand {
                base_id: i + 1,
                v: cmds[i],
            }),
            None => Ok(()),
        }
    }

    /// Advances one control period with the commanded base velocities (m/s, saturated and
    /// acceleration-limited by the bases), without the collision check.
    pub fn step_dynamics(&mut self, cmds: &[DVec2; NUM_BASES]) -> Result<StepReport, SimError> {
        Self::check_commands(cmds)?;
        let r = &self.params.robot;
        let (v_max, a_max, h) = (r.v_max_mps, r.a_max_mps2, r.anchor_height_m);
        let dt = self.dt_s;
        for _ in 0..self.substeps {
            for (b, c) in self.bases.iter_mut().zip(cmds) {
                b.step(*c, v_max, a_max, dt);
            }
            let anchors = self.bases.map(|b| anchor_of(b.p, h));
            self.mp.step(&self.model, &anchors);
        }
        self.seq += 1;
        self.t_s = self.seq as f64 * self.params.sim.control_period_s;
        self.refresh_obstacles();
        Ok(StepReport {
            collisions: None,
            slack: self.slack(),
        })
    }

    /// Advances one control period and checks the five collision kinds at its end.
    pub fn step(&mut self, cmds: &[DVec2; NUM_BASES]) -> Result<StepReport, SimError> {
        let mut rep = self.step_dynamics(cmds)?;
        rep.collisions = Some(self.collisions());
        Ok(rep)
    }

    /// The five collision kinds now.
    pub fn collisions(&self) -> CollisionReport {
        self.checker
            .check(&self.base_positions(), self.mp.p, &self.obstacle_states)
    }

    /// Which cables are slack now.
    pub fn slack(&self) -> [bool; NUM_BASES] {
        self.mp
            .slack(&self.anchors(), self.params.robot.cable_length_m)
    }

    /// The true state, as a motion-capture snapshot would carry it.
    pub fn snapshot(&self) -> StateSnapshot {
        StateSnapshot {
            schema: SCHEMA_VERSION,
            seq: self.seq,
            t_s: self.t_s,
            mp: self.mp.p,
            bases: self.base_positions(),
            obstacles: self.obstacle_states.clone(),
        }
    }

    /// Adds an obstacle, or replaces the one with the same id.
    pub fn upsert_obstacle(&mut self, obstacle: Obstacle) -> Result<(), SimError> {
        let full = self.obstacles.len() >= MAX_OBSTACLES;
        match self.obstacles.iter_mut().find(|o| o.id == obstacle.id) {
            Some(o) => *o = obstacle,
            None if full => {
                return Err(SimError::TooManyObstacles {
                    id: obstacle.id,
                    max: MAX_OBSTACLES,
                });
            }
            None => self.obstacles.push(obstacle),
        }
        self.refresh_obstacles();
        Ok(())
    }

    /// Simulated time, s.
    pub fn time_s(&self) -> f64 {
        self.t_s
    }

    /// Control periods stepped so far.
    pub fn periods(&self) -> u64 {
        self.seq
    }

    /// The parameters.
    pub fn params(&self) -> &Params {
        &self.params
    }

    /// The platform's state.
    pub fn platform(&self) -> &Platform {
        &self.mp
    }

    /// The bases' states.
    pub fn bases(&self) -> &[OmniBase; NUM_BASES] {
        &self.bases
    }

    /// Base positions `p_i` (bottom centres), m, F_I.
    pub fn base_positions(&self) -> [DVec3; NUM_BASES] {
        self.bases.map(|b| b.p)
    }

    /// Anchor positions `b_i`, m, F_I.
    pub fn anchors(&self) -> [DVec3; NUM_BASES] {
        self.bases
            .map(|b| anchor_of(b.p, self.params.robot.anchor_height_m))
    }

    /// Obstacles as seen now.
    pub fn obstacles(&self) -> &[ObstacleState] {
        &self.obstacle_states
    }

    /// Whether the MP is above an obstacle's footprint now (its horizontal position inside
    /// the cylinder's disk): what `mp_passed_over_obstacle` of a run and the training
    /// episodes' `passed_over` record.
    pub fn mp_over_an_obstacle(&self) -> bool {
        let mp = self.platform().p.truncate();
        self.obstacles()
            .iter()
            .any(|o| (o.p.truncate() - mp).length() < o.radius_m())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cdpr_proto::frames::nominal_bases;

    fn world() -> World {
        World::new(&Params::default(), nominal_bases(DVec2::ZERO, 0.29), vec![]).unwrap()
    }

    #[test]
    fn obstacles_beyond_the_limit_are_refused_and_known_ones_still_move() {
        let mut w = world();
        let at = |x: f64| crate::obstacle::Obstacle::placed(0, DVec3::new(x, 5.0, 0.0), 0.3, 0.3);
        for id in 0..MAX_OBSTACLES as u32 {
            w.upsert_obstacle(crate::obstacle::Obstacle {
                id,
                ..at(id as f64)
            })
            .unwrap();
        }
        let e = w
            .upsert_obstacle(crate::obstacle::Obstacle { id: 999, ..at(1.0) })
            .unwrap_err();
        assert!(
            matches!(e, SimError::TooManyObstacles { id: 999, .. }),
            "{e}"
        );
        assert_eq!(w.obstacles().len(), MAX_OBSTACLES);
        w.upsert_obstacle(crate::obstacle::Obstacle { id: 3, ..at(9.0) })
            .unwrap();
        assert!(w.obstacles().iter().any(|o| o.id == 3 && o.p.x == 9.0));
    }

    #[test]
    fn formation_translation_carries_the_platform_along() {
        let mut w = world();
        let v = DVec2::new(0.1, 0.05);
        for _ in 0..500 {
            w.step(&[v; 4]).unwrap();
        }
        // 10 s at 0.1118 m/s after a 0.11 s ramp: the MP trails a little but keeps its height
        // and all four cables stay taut.
        let c = w
            .base_positions()
            .iter()
            .map(|p| p.truncate())
            .sum::<DVec2>()
            / 4.0;
        assert!((c - DVec2::new(0.99443, 0.49721)).length() < 1e-3, "{c}");
        let mp = w.platform().p;
        assert!((mp.truncate() - c).length() < 0.01, "{mp} vs {c}");
        assert!((mp.z - 0.2629).abs() < 0.005);
        assert_eq!(w.slack(), [false; 4]);
    }

    #[test]
    fn non_finite_command_is_refused_and_nothing_moves() {
        let mut w = world();
        let before = w.snapshot();
        let e = w.step(&[
            DVec2::ZERO,
            DVec2::new(f64::NAN, 0.0),
            DVec2::ZERO,
            DVec2::ZERO,
        ]);
        assert!(matches!(
            e,
            Err(SimError::NonFiniteCommand { base_id: 2, .. })
        ));
        assert_eq!(w.snapshot(), before);
    }

    #[test]
    fn bases_too_far_apart_are_refused() {
        let e = World::new(&Params::default(), nominal_bases(DVec2::ZERO, 1.2), vec![]);
        assert!(matches!(e, Err(SimError::InfeasibleLayout(_))));
    }

    #[test]
    fn same_inputs_give_the_same_trajectory() {
        let run = || {
            let mut w = world();
            for k in 0..300 {
                let a = k as f64 * 0.05;
                w.step(&[DVec2::new(a.cos(), a.sin()) * 0.2; 4]).unwrap();
            }
            w.snapshot()
        };
        assert_eq!(run(), run());
    }
}
