//! The training environment: the simulator library in-process, the episodes of Section IV-C,
//! the 28-number state of Section III-A, eight base velocities as the action, the rewards r1
//! (eq. 18) and r2 (eq. 19).
//!
//! # Episodes (the paper gives no length or termination; SPEC 10.6)
//! - **Reset**: a random CDPR pose (a square of half-diagonal `formation_radius_m` turned by a
//!   random angle, each base jittered) at a random place, a random heading of travel; a cylinder
//!   with `d_o`, `h_o` from Table II's ranges whose surface lies `obstacle_surface_distance_m`
//!   ahead, offset sideways by at most `lateral_offset_m` (so the straight line collides: the
//!   formation is 0.7 m wide); with probability `moving_probability` it starts beside the path
//!   and moves into it, then stops (the paper's experiments); the target lies
//!   `target_beyond_m` behind the cylinder's far side, at the MP's starting height.
//! - **Decisions**: the policy acts every `decision_periods` control periods and its velocities
//!   are held in between (the coordinator's SAC controller holds them the same way, from the
//!   ONNX metadata). The reward is eq. 18 or 19 at the state after the decision.
//! - **End**: the MP within `reach_tolerance_m` of the target ends the episode (terminal: all
//!   rewards are negative, so reaching is worth the most); cables stretched past
//!   `overstretch_m` (bases pulled apart further than the cables allow, which the real robot
//!   cannot do) end it with `failure_penalty` (terminal); `max_episode_s` truncates it (the
//!   learner bootstraps). Collisions are counted, never resolved and never ended on: the costs
//!   f_bo, f_po and f_co keep charging while they last, as in the paper.
//! - **Success** (evaluation): reached, and no collision of any of the five kinds in the episode.
//!
//! # Sim-to-real aids (SPEC 7), each a parameter
//! Observation noise on every position the policy sees; action latency (a new command takes
//! effect 0..=`action_latency_periods_max` periods later); base lag (each episode draws the
//! bases' acceleration limit from `a_max_range_mps2`). The observation normalisation is part of
//! the network (see `nets`), so the ONNX file carries it.

use cdpr_coordinator::shield::{MovingObstacle, Shield};
use cdpr_oac::estimate::ObstacleTracker;
use cdpr_oac::lead::ObstacleLead;
use cdpr_oac::over::{Choice, OverChoice, OverConfig};
use cdpr_oac::{ACTION_DIM, Costs, IDX_OBSTACLE, OacState, RewardStage, STATE_DIM, build_state};
use cdpr_proto::NUM_BASES;
use cdpr_proto::frames::{anchor_of, clamp_norm};
use cdpr_proto::msg::ObstacleState;
use cdpr_proto::params::Params;
use cdpr_proto::scenario::{ObstacleSpec, PathPoint};
use cdpr_sim::collision::CollisionKind;
use cdpr_sim::obstacle::Obstacle;
use cdpr_sim::world::World;
use glam::{DVec2, DVec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

/// Everything that shapes an episode. Defaults are the ones the committed model was trained with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EnvConfig {
    /// Control periods per policy decision (the velocities are held in between).
    pub decision_periods: u32,
    /// Time limit of an episode, s (truncation).
    pub max_episode_s: f64,
    /// The MP within this distance of the target (3-D) ends the episode as reached, m.
    pub reach_tolerance_m: f64,
    /// Range of the formation's half-diagonal at reset, m (the TTC keeps 0.29).
    pub formation_radius_m: [f64; 2],
    /// Per-base uniform jitter of the start positions, m (each axis).
    pub formation_jitter_m: f64,
    /// Range of the obstacle diameter `d_o`, m (paper: 0.25-0.40).
    pub obstacle_diameter_m: [f64; 2],
    /// Range of the obstacle height `h_o`, m (paper: 0.20-1.00).
    pub obstacle_height_m: [f64; 2],
    /// Range of the horizontal distance from the MP to the obstacle's near surface at its
    /// final position, m.
    pub obstacle_surface_distance_m: [f64; 2],
    /// Largest sideways offset of the obstacle's centre from the straight line to the target, m.
    pub lateral_offset_m: f64,
    /// Range of the distance from the obstacle's far surface to the target, m.
    pub target_beyond_m: [f64; 2],
    /// Probability that the obstacle moves into the path (else it stands there from the start).
    pub moving_probability: f64,
    /// Range of how far beside its final position a moving obstacle starts, m.
    pub moving_start_offset_m: [f64; 2],
    /// Range of a moving obstacle's speed, m/s.
    pub moving_speed_mps: [f64; 2],
    /// At reset the robot (its bases, its cables and the MP) is at least this far from the
    /// obstacle where the obstacle starts; a layout closer is drawn again, m. The draw above
    /// can put the obstacle's surface on a base of a turned square (0.45 m ahead of the MP, a
    /// corner 0.29 m ahead, the box reaching 0.18 m further), or start a moving obstacle on
    /// one: 2 episodes in 4,000 began in contact, failed by every controller whatever it did.
    pub min_start_clearance_m: f64,
    /// Standard deviation of the noise on every position in the observation, m.
    pub obs_noise_std_m: f64,
    /// Largest action latency, control periods (drawn per episode, uniform 0..=max).
    pub action_latency_periods_max: u32,
    /// Range of the bases' acceleration limit, m/s^2 (drawn per episode: base lag).
    pub a_max_range_mps2: [f64; 2],
    /// A cable longer than its length by this much ends the episode as failed, m.
    pub overstretch_m: f64,
    /// Reward added at an overstretch failure (Table I's units, negative).
    pub failure_penalty: f64,
    /// The obstacle's position in the observation is where it will be this far ahead at its
    /// velocity estimated from the observations ([`cdpr_oac::lead`]), s; 0: as measured (the
    /// paper's state). Written out only when set, so that a configuration without it reads
    /// and records as before.
    #[serde(skip_serializing_if = "is_zero")]
    pub obstacle_lead_s: f64,
    /// The choice of passing over ([`cdpr_oac::over`]): where it chooses to pass over the
    /// episode's obstacle, the target rises to the height of the pass from that decision on;
    /// `None`: the target stays level (every obstacle is gone round unless the controller
    /// chooses otherwise). Written out only when set.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub over: Option<OverConfig>,
    /// The coordinator's safety shield (`cdpr_coordinator::shield`) on the applied actions,
    /// every control period, on the true state: for evaluation (`cdpr eval --shield on`);
    /// training leaves it off. Written out only when set.
    #[serde(skip_serializing_if = "is_false")]
    pub shield: bool,
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

fn is_false(v: &bool) -> bool {
    !*v
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self {
            decision_periods: 5,
            max_episode_s: 20.0,
            reach_tolerance_m: 0.05,
            formation_radius_m: [0.28, 0.30],
            formation_jitter_m: 0.01,
            obstacle_diameter_m: [0.25, 0.40],
            obstacle_height_m: [0.20, 1.00],
            obstacle_surface_distance_m: [0.45, 1.2],
            lateral_offset_m: 0.15,
            target_beyond_m: [0.25, 0.50],
            moving_probability: 0.5,
            moving_start_offset_m: [0.3, 1.3],
            moving_speed_mps: [0.05, 0.20],
            min_start_clearance_m: 0.05,
            obs_noise_std_m: 0.002,
            action_latency_periods_max: 2,
            a_max_range_mps2: [0.7, 1.3],
            overstretch_m: 0.005,
            failure_penalty: -3000.0,
            obstacle_lead_s: 0.0,
            over: None,
            shield: false,
        }
    }
}

impl EnvConfig {
    /// Decisions per episode at most.
    pub fn max_decisions(&self, params: &Params) -> u32 {
        let dt = params.sim.control_period_s * f64::from(self.decision_periods);
        (self.max_episode_s / dt).ceil() as u32
    }

    /// The same episodes without the sim-to-real randomisation (noise, latency, lag): what the
    /// evaluation of a controller uses when asked for the nominal robot.
    pub fn nominal(&self) -> Self {
        Self {
            obs_noise_std_m: 0.0,
            action_latency_periods_max: 0,
            a_max_range_mps2: [1.0, 1.0],
            ..self.clone()
        }
    }
}

/// How an episode ended (or that it goes on).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// Still running.
    Running,
    /// The MP reached the target (terminal).
    Reached,
    /// The cables were overstretched (terminal).
    Overstretched,
    /// The time limit (truncation: not a terminal state).
    TimedOut,
}

impl Outcome {
    /// Whether the episode is over.
    pub fn done(self) -> bool {
        self != Outcome::Running
    }

    /// Whether the last state is terminal (the value beyond it is zero).
    pub fn terminal(self) -> bool {
        matches!(self, Outcome::Reached | Outcome::Overstretched)
    }
}

/// What one decision produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepResult {
    /// Reward of the stage in Table I's units (including a failure penalty).
    pub reward: f64,
    /// The seven costs at the new state.
    pub costs: Costs,
    /// How the episode stands.
    pub outcome: Outcome,
}

/// The statistics of one finished episode.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EpisodeStats {
    /// Sum of the rewards of the stage trained on (Table I's units).
    pub ret: f64,
    /// Sum of r2 (eq. 19) per control period plus penalties, whatever the stage and decision
    /// period: comparable across strategies and controllers.
    pub ret_r2: f64,
    /// Decisions taken.
    pub decisions: u32,
    /// How it ended.
    pub outcome: Outcome,
    /// Control periods with a contact of any kind.
    pub contact_periods: u32,
    /// Control periods with each kind of contact, in [`CollisionKind::ALL`] order.
    pub contact_periods_by_kind: [u32; 5],
    /// Closest approach of the MP to the target, m.
    pub min_target_distance_m: f64,
    /// The episode's obstacle: its height, m (to tell failures apart).
    #[serde(default)]
    pub obstacle_height_m: f64,
    /// When it stops, s (0: it stands from the start).
    #[serde(default)]
    pub obstacle_stops_at_s: f64,
    /// Whether the MP's horizontal track crossed the obstacle's footprint (it passed over it),
    /// as `mp_passed_over_obstacle` of a run.
    #[serde(default)]
    pub passed_over: bool,
    /// Whether the choice of passing over ([`EnvConfig::over`]) chose to pass over it.
    #[serde(default)]
    pub over_chosen: bool,
    /// Control periods in which the safety shield ([`EnvConfig::shield`]) changed the action.
    #[serde(default)]
    pub shield_active_periods: u32,
}

impl EpisodeStats {
    /// No collision of any kind.
    pub fn collision_free(&self) -> bool {
        self.contact_periods == 0
    }

    /// Reached the target.
    pub fn reached(&self) -> bool {
        self.outcome == Outcome::Reached
    }

    /// The evaluation's success: reached and collision-free.
    pub fn success(&self) -> bool {
        self.reached() && self.collision_free()
    }
}

/// The episode's layout, drawn at reset (kept for plots and tests).
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeLayout {
    /// Start positions of the bases.
    pub bases: [DVec3; NUM_BASES],
    /// The target, F_I.
    pub target: DVec3,
    /// The obstacle's script.
    pub obstacle: ObstacleSpec,
    /// Action latency this episode, control periods.
    pub latency_periods: u32,
    /// Acceleration limit this episode, m/s^2.
    pub a_max_mps2: f64,
}

/// A draw from `[r[0], r[1])` (`r[0]` when the range is empty).
pub(crate) fn uniform(rng: &mut ChaCha8Rng, r: [f64; 2]) -> f64 {
    if r[1] > r[0] {
        rng.random_range(r[0]..r[1])
    } else {
        r[0]
    }
}

/// Draws an episode's layout from `rng`.
pub fn draw_layout(cfg: &EnvConfig, params: &Params, rng: &mut ChaCha8Rng) -> EpisodeLayout {
    let centre = DVec2::new(rng.random_range(-2.0..2.0), rng.random_range(-2.0..2.0));
    let heading = rng.random_range(0.0..std::f64::consts::TAU);
    let dir = DVec2::from_angle(heading);
    let side = dir.perp();
    let r = uniform(rng, cfg.formation_radius_m);
    let turn = rng.random_range(-std::f64::consts::FRAC_PI_4..std::f64::consts::FRAC_PI_4);
    let j = cfg.formation_jitter_m;
    let bases = std::array::from_fn(|i| {
        // Counter-clockwise from the front-left corner (SPEC 3), turned as a whole.
        let a = std::f64::consts::FRAC_PI_4 + std::f64::consts::FRAC_PI_2 * i as f64 + turn;
        let jitter = if j > 0.0 {
            DVec2::new(rng.random_range(-j..j), rng.random_range(-j..j))
        } else {
            DVec2::ZERO
        };
        (centre + r * DVec2::from_angle(a) + jitter).extend(0.0)
    });
    let d_o = uniform(rng, cfg.obstacle_diameter_m);
    let h_o = uniform(rng, cfg.obstacle_height_m);
    let near = uniform(rng, cfg.obstacle_surface_distance_m);
    let lateral = rng.random_range(-cfg.lateral_offset_m..=cfg.lateral_offset_m);
    let along = near + 0.5 * d_o;
    let final_xy = centre + along * dir + lateral * side;
    let beyond = uniform(rng, cfg.target_beyond_m);
    let target_xy = centre + (along + 0.5 * d_o + beyond) * dir;
    let mp0 = params.robot.hanging_height_m(r).unwrap_or(0.263);
    let mut path = Vec::new();
    if rng.random_bool(cfg.moving_probability.clamp(0.0, 1.0)) {
        let offset = uniform(rng, cfg.moving_start_offset_m);
        let sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
        let start = final_xy + sign * offset * side;
        let speed = uniform(rng, cfg.moving_speed_mps).max(1e-3);
        path.push(PathPoint {
            t_s: 0.0,
            xy: start.to_array(),
        });
        path.push(PathPoint {
            t_s: offset / speed,
            xy: final_xy.to_array(),
        });
    } else {
        path.push(PathPoint {
            t_s: 0.0,
            xy: final_xy.to_array(),
        });
    }
    let latency_periods = rng.random_range(0..=cfg.action_latency_periods_max);
    let a_max_mps2 = uniform(rng, cfg.a_max_range_mps2);
    EpisodeLayout {
        bases,
        target: target_xy.extend(mp0),
        obstacle: ObstacleSpec {
            diameter_m: d_o,
            height_m: h_o,
            path,
        },
        latency_periods,
        a_max_mps2,
    }
}

/// The robot's smallest distance from the obstacles now (bases, cables, MP), m.
pub fn start_clearance_m(world: &World) -> f64 {
    let c = world.collisions();
    [
        CollisionKind::MbObstacle,
        CollisionKind::CableObstacle,
        CollisionKind::MpObstacle,
    ]
    .iter()
    .map(|k| c.get(*k).clearance_m)
    .fold(f64::INFINITY, f64::min)
}

/// Heights of the low obstacles of [`Env::set_low_static_share`], m: the paper's range up to
/// the highest the choice of passing over lifts the MP over ([`cdpr_oac::over`], 0.358 m).
pub const LOW_STATIC_HEIGHT_M: [f64; 2] = [0.20, 0.36];

/// One environment: a simulated CDPR, an obstacle and a target.
pub struct Env {
    cfg: EnvConfig,
    base_params: Params,
    world: World,
    layout: EpisodeLayout,
    rng: ChaCha8Rng,
    stage: RewardStage,
    prev_action: [f64; ACTION_DIM],
    /// The command in effect and the one waiting out the latency, with periods left.
    applied: [DVec2; NUM_BASES],
    decisions: u32,
    stats: EpisodeStats,
    /// The obstacle's velocity from the observations, for the lead.
    lead: ObstacleLead,
    /// The choice of passing over, where configured: the state shows the target it raises
    /// (the episode's target, which the MP must reach, stays level).
    over: Option<OverChoice>,
    /// Share of the following resets drawn with a low obstacle standing still
    /// ([`Env::set_low_static_share`]).
    low_static_share: f64,
    /// The safety shield and its obstacle estimates, where [`EnvConfig::shield`] asks for it.
    shield: Option<(Shield, ObstacleTracker)>,
}

impl Env {
    /// An environment whose episodes come from `seed`'s stream.
    pub fn new(cfg: EnvConfig, params: Params, stage: RewardStage, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (layout, world) = Self::draw_clear(&cfg, &params, &mut rng, false);
        let stats = Self::fresh_stats(&layout);
        let lead = ObstacleLead::new(cfg.obstacle_lead_s);
        let over = cfg.over.clone().map(|c| OverChoice::new(c, &params.robot));
        let shield = cfg.shield.then(|| {
            (
                Shield::new(&params.shield, &params.robot, params.sim.control_period_s),
                ObstacleTracker::new(&params.estimator),
            )
        });
        let mut env = Self {
            cfg,
            base_params: params,
            world,
            layout,
            rng,
            stage,
            prev_action: [0.0; ACTION_DIM],
            applied: [DVec2::ZERO; NUM_BASES],
            decisions: 0,
            stats,
            lead,
            over,
            low_static_share: 0.0,
            shield,
        };
        env.restart();
        env
    }

    fn fresh_stats(layout: &EpisodeLayout) -> EpisodeStats {
        EpisodeStats {
            obstacle_height_m: layout.obstacle.height_m,
            obstacle_stops_at_s: layout.obstacle.stops_at_s(),
            passed_over: false,
            over_chosen: false,
            shield_active_periods: 0,
            ret: 0.0,
            ret_r2: 0.0,
            decisions: 0,
            outcome: Outcome::Running,
            contact_periods: 0,
            contact_periods_by_kind: [0; 5],
            min_target_distance_m: f64::INFINITY,
        }
    }

    fn world_for(params: &Params, layout: &EpisodeLayout) -> World {
        let mut p = params.clone();
        p.robot.a_max_mps2 = layout.a_max_mps2;
        let obstacle = Obstacle::scripted(0, &layout.obstacle);
        // The layouts keep every base well inside cable reach, so this cannot fail.
        World::new(&p, layout.bases, vec![obstacle]).expect("episode layout is feasible")
    }

    /// Draws layouts until the robot starts at least `min_start_clearance_m` from the
    /// obstacle (at most `MAX_DRAWS`; the default ranges redraw about one layout in a hundred).
    /// With `low_static`, the obstacle is redrawn low ([`LOW_STATIC_HEIGHT_M`]) and standing
    /// at its final place from the start.
    fn draw_clear(
        cfg: &EnvConfig,
        params: &Params,
        rng: &mut ChaCha8Rng,
        low_static: bool,
    ) -> (EpisodeLayout, World) {
        const MAX_DRAWS: usize = 1_000;
        let mut draws = 0;
        loop {
            let mut layout = draw_layout(cfg, params, rng);
            if low_static {
                layout.obstacle.height_m = uniform(rng, LOW_STATIC_HEIGHT_M);
                let last = *layout.obstacle.path.last().expect("a path has a point");
                layout.obstacle.path = vec![PathPoint { t_s: 0.0, ..last }];
            }
            let world = Self::world_for(params, &layout);
            draws += 1;
            if start_clearance_m(&world) >= cfg.min_start_clearance_m || draws >= MAX_DRAWS {
                return (layout, world);
            }
        }
    }

    /// Starts the next episode of this environment's stream.
    pub fn reset(&mut self) {
        let low_static =
            self.low_static_share > 0.0 && self.rng.random_bool(self.low_static_share.min(1.0));
        (self.layout, self.world) =
            Self::draw_clear(&self.cfg, &self.base_params, &mut self.rng, low_static);
        self.restart();
    }

    /// Sets the share of the following resets whose obstacle is low
    /// ([`LOW_STATIC_HEIGHT_M`]) and stands still from the start (training only: more
    /// episodes of passing over, `TrainConfig::low_static_share`; evaluations keep the
    /// distribution of [`EnvConfig`]).
    pub fn set_low_static_share(&mut self, p: f64) {
        self.low_static_share = p;
    }

    /// Starts the episode of the layout and the world just drawn.
    fn restart(&mut self) {
        // The target at the height the MP hangs at from the start formation.
        self.layout.target.z = self.world.platform().p.z;
        self.prev_action = [0.0; ACTION_DIM];
        self.applied = [DVec2::ZERO; NUM_BASES];
        self.decisions = 0;
        self.lead.reset();
        if let Some(o) = &mut self.over {
            o.reset();
        }
        if let Some((shield, tracker)) = &mut self.shield {
            shield.reset();
            tracker.reset();
        }
        self.stats = Self::fresh_stats(&self.layout);
        self.stats.min_target_distance_m = self.target_distance_m();
    }

    /// `v` through the safety shield, where there is one, on the true state.
    fn shielded(&mut self, v: [DVec2; NUM_BASES]) -> [DVec2; NUM_BASES] {
        let Some((shield, tracker)) = &mut self.shield else {
            return v;
        };
        let snap = self.world.snapshot();
        tracker.observe(snap.t_s, &snap.obstacles);
        let moving = MovingObstacle::all(&snap.obstacles, tracker);
        let out = shield.filter(&snap.bases, snap.mp, &moving, &v);
        self.stats.shield_active_periods += out.status.acted() as u32;
        out.commands
    }

    /// Sets the largest sideways offset of the obstacle for the following resets (curriculum).
    pub fn set_lateral_offset_m(&mut self, v: f64) {
        self.cfg.lateral_offset_m = v;
    }

    /// Sets the reward stage for the following decisions.
    pub fn set_stage(&mut self, stage: RewardStage) {
        self.stage = stage;
    }

    /// The world (positions, time).
    pub fn world(&self) -> &World {
        &self.world
    }

    /// This episode's layout.
    pub fn layout(&self) -> &EpisodeLayout {
        &self.layout
    }

    /// The target, F_I.
    pub fn target(&self) -> DVec3 {
        self.layout.target
    }

    /// Decisions taken in this episode so far.
    pub fn decisions(&self) -> u32 {
        self.decisions
    }

    /// The statistics of the episode so far.
    pub fn stats(&self) -> &EpisodeStats {
        &self.stats
    }

    /// Distance from the MP to the target, m.
    pub fn target_distance_m(&self) -> f64 {
        (self.world.platform().p - self.layout.target).length()
    }

    /// The obstacle now.
    pub fn obstacle(&self) -> ObstacleState {
        self.world.obstacles()[0]
    }

    /// The exact state (no noise, the obstacle where it is), as the coordinator builds it for a
    /// controller without a lead; the costs are taken on it.
    /// The target shows at the height of passing over while the choice of [`EnvConfig::over`]
    /// raises it.
    pub fn state(&self) -> OacState {
        let snap = self.world.snapshot();
        let o = self.obstacle();
        let target = self
            .over
            .as_ref()
            .map_or(self.layout.target, |c| c.target_for(self.layout.target, &o));
        build_state(&snap, target, &self.prev_action, Some(&o))
    }

    /// The state the policy sees: [`Env::state`] with observation noise on every position, and
    /// the obstacle led by [`EnvConfig::obstacle_lead_s`] at the velocity of its noisy
    /// observations. Call it once per decision: each call is a measurement for the lead.
    pub fn observe(&mut self) -> [f32; STATE_DIM] {
        let std = self.cfg.obs_noise_std_m;
        self.choose_over(std);
        let mut s = self.state();
        if std > 0.0 {
            let n = Normal::new(0.0, std).expect("finite std");
            // Target (3), bases (12), obstacle (3): the positions; sizes and the previous action
            // are known exactly.
            for v in s.0[..18].iter_mut() {
                *v += n.sample(&mut self.rng);
            }
        }
        if self.lead.lead_s() > 0.0 {
            // The obstacle as measured, in F_I (the state holds it relative to the MP).
            let mut seen = self.obstacle();
            let o = IDX_OBSTACLE;
            seen.p = self.world.platform().p + DVec3::new(s.0[o], s.0[o + 1], s.0[o + 2]);
            self.lead.observe(self.world.time_s(), &seen);
            let shift = self.lead.led(&seen).p - seen.p;
            s.0[o] += shift.x;
            s.0[o + 1] += shift.y;
        }
        s.to_f32()
    }

    /// Feeds the choice of passing over ([`EnvConfig::over`]) the obstacle as measured (with
    /// noise of `std`): the state's target rises once it chooses to pass over, and comes down
    /// again once the MP has passed over.
    fn choose_over(&mut self, std: f64) {
        let Some(choice) = &mut self.over else {
            return;
        };
        let mut seen = self.world.obstacles()[0];
        if std > 0.0 {
            let n = Normal::new(0.0, std).expect("finite std");
            seen.p.x += n.sample(&mut self.rng);
            seen.p.y += n.sample(&mut self.rng);
        }
        let mp = self.world.platform().p;
        let target = self.layout.target;
        if let Choice::Over(_) = choice.observe(self.world.time_s(), mp, target, &seen) {
            self.stats.over_chosen = true;
        }
    }

    /// Applies one decision (eight velocities, m/s; each base's norm is clamped to the limit)
    /// for `decision_periods` control periods.
    pub fn step(&mut self, action: &[f32; ACTION_DIM]) -> StepResult {
        let v_max = self.base_params.robot.v_max_mps;
        let cmd: [DVec2; NUM_BASES] = std::array::from_fn(|i| {
            let v = DVec2::new(f64::from(action[2 * i]), f64::from(action[2 * i + 1]));
            if v.is_finite() {
                clamp_norm(v, v_max)
            } else {
                DVec2::ZERO
            }
        });
        let latency = self.layout.latency_periods;
        let mut outcome = Outcome::Running;
        for k in 0..self.cfg.decision_periods {
            if k >= latency {
                self.applied = cmd;
            }
            let applied = self.shielded(self.applied);
            let rep = self
                .world
                .step(&applied)
                .expect("finite commands by construction");
            if let Some(c) = rep.collisions {
                if c.any_contact() {
                    self.stats.contact_periods += 1;
                }
                for (n, kind) in CollisionKind::ALL.iter().enumerate() {
                    if c.get(*kind).contact {
                        self.stats.contact_periods_by_kind[n] += 1;
                    }
                }
            }
            let d = self.target_distance_m();
            self.stats.min_target_distance_m = self.stats.min_target_distance_m.min(d);
            self.stats.passed_over |= self.world.mp_over_an_obstacle();
            if d < self.cfg.reach_tolerance_m {
                outcome = Outcome::Reached;
            } else if self.overstretched() {
                outcome = Outcome::Overstretched;
            }
            if outcome.done() {
                break;
            }
        }
        self.prev_action = std::array::from_fn(|k| {
            let v = cmd[k / 2];
            if k % 2 == 0 { v.x } else { v.y }
        });
        self.decisions += 1;
        if outcome == Outcome::Running
            && self.decisions >= self.cfg.max_decisions(&self.base_params)
        {
            outcome = Outcome::TimedOut;
        }
        let costs = Costs::of(
            &self.state(),
            &self.base_params.reward,
            &self.base_params.robot,
        );
        let mut reward = costs.reward(self.stage, &self.base_params.reward);
        if outcome == Outcome::Overstretched {
            reward += self.cfg.failure_penalty;
        }
        self.stats.ret += reward;
        // r2 counted once per control period, so that controllers with different decision
        // periods compare; the failure penalty once.
        let penalty = reward - costs.reward(self.stage, &self.base_params.reward);
        self.stats.ret_r2 += costs.reward(RewardStage::Two, &self.base_params.reward)
            * f64::from(self.cfg.decision_periods)
            + penalty;
        self.stats.decisions = self.decisions;
        self.stats.outcome = outcome;
        StepResult {
            reward,
            costs,
            outcome,
        }
    }

    /// Whether some cable is longer than its length plus the tolerance.
    fn overstretched(&self) -> bool {
        let r = &self.base_params.robot;
        let mp = self.world.platform().p;
        self.world.base_positions().iter().any(|b| {
            (anchor_of(*b, r.anchor_height_m) - mp).length()
                > r.cable_length_m + self.cfg.overstretch_m
        })
    }
}

/// The seed of evaluation episode `k` of a run seeded `seed`: the same for every controller.
pub fn episode_seed(seed: u64, k: u64) -> u64 {
    // SplitMix64 of the pair, so that neighbouring seeds give unrelated episodes.
    let mut z = seed
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add(k.wrapping_mul(0xBF58_476D_1CE4_E5B9))
        .wrapping_add(0x94D0_49BB_1331_11EB);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}
