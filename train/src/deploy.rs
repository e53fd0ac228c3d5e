//! DAgger on the deployment's own states (Ross et al. 2011): the policy being trained runs
//! inside the full in-process coordinator (TTC, target tracking, avoidance target, fusion of
//! eq. 13-14) on a random scenario like the paper's experiments, and the teacher labels every
//! state the policy decides on.
//!
//! Why: the training episodes end when the MP reaches a target 0.25-0.50 m past the obstacle,
//! with the policy alone in control. In the coordinator, the policy keeps deciding after that,
//! with the tracked target a few centimetres ahead, the obstacle behind and the TTC's velocities
//! mixed into its own. A policy that never saw those states can push against the TTC until the
//! fused commands cancel and the formation stalls (docs/LEARNING.md). Labels of exactly those
//! states teach it what the teacher would do there.

use cdpr_oac::over::OverConfig;
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

use cdpr_closed_loop::run_with_shield;
use cdpr_coordinator::avoidance::{AvoidanceController, HeldDecision, to_action, velocities_of};
use cdpr_oac::{ACTION_DIM, OacState, STATE_DIM};
use cdpr_policy::PolicyWeights;
use cdpr_proto::error::check_positive;
use cdpr_proto::scenario::Scenario;
use cdpr_proto::{ConfigError, NUM_BASES};
use cdpr_sim::run::Summary;
use cdpr_teacher::Detour;
use glam::DVec2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::env::{EnvConfig, episode_seed, uniform};

/// A state the policy decided on inside the coordinator, and the teacher's velocities there
/// (m/s).
pub type Labelled = ([f32; STATE_DIM], [f32; ACTION_DIM]);

/// The random scenarios of the deployment rollouts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DeployConfig {
    /// A rollout after every this many imitation updates (0: none).
    pub every_updates: u64,
    /// Share of the behaviour-cloning minibatches drawn from the rollouts' states (once
    /// `min_states` are there).
    pub bc_share: f64,
    /// Fewest labelled states before they are drawn from.
    pub min_states: usize,
    /// Most labelled states kept (the oldest go first).
    pub capacity: usize,
    /// Length of the straight target path, m.
    pub path_m: f64,
    /// Speed of the target along it, m/s (the paper's experiments: 0.06).
    pub speed_mps: f64,
    /// Where the obstacle stops, along the path from its start, m.
    pub obstacle_along_m: [f64; 2],
    /// States are labelled only while the obstacle's surface is this near the MP, m (farther,
    /// the fusion gives the policy no weight).
    pub label_within_m: f64,
    /// Share of the rollouts whose obstacle is low (`cdpr_train::env::LOW_STATIC_HEIGHT_M`,
    /// moving in or not as the others): more passes over inside the coordinator where the
    /// choice of passing over is on. The evaluation inside the coordinator keeps 0 (the
    /// training heights). 0: off.
    pub low_share: f64,
    /// Share of the rollouts drawn from [`ScenarioMix::TwoObstacles`] (0: none). Rollouts of
    /// the other mixes teach the policy the states the paper's single obstacle never leads to:
    /// a formation deformed by one detour meeting the next obstacle, an obstacle that keeps
    /// walking at it. With both shares 0 the rollouts draw exactly as before.
    pub two_obstacles_share: f64,
    /// Share of the rollouts drawn from [`ScenarioMix::NeverStops`] (0: none).
    pub never_stops_share: f64,
}

impl Default for DeployConfig {
    fn default() -> Self {
        Self {
            every_updates: 3_000,
            bc_share: 0.25,
            min_states: 2_000,
            capacity: 200_000,
            path_m: 3.0,
            speed_mps: 0.06,
            obstacle_along_m: [1.0, 2.0],
            label_within_m: 1.4,
            low_share: 0.0,
            two_obstacles_share: 0.0,
            never_stops_share: 0.0,
        }
    }
}

impl DeployConfig {
    /// Checks the fields that shape the scenarios; the error names the field (`deploy.*`).
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_positive("deploy.path_m", self.path_m)?;
        check_positive("deploy.speed_mps", self.speed_mps)?;
        check_positive("deploy.label_within_m", self.label_within_m)?;
        let [a, b] = self.obstacle_along_m;
        if !(a.is_finite() && b.is_finite() && 0.0 < a && a <= b && b < self.path_m) {
            return Err(ConfigError::invalid(
                "deploy.obstacle_along_m",
                format!("[{a}, {b}]"),
                "must be an increasing range inside the path",
            ));
        }
        if !(0.0..=1.0).contains(&self.low_share) {
            return Err(ConfigError::invalid(
                "deploy.low_share",
                self.low_share,
                "must lie in [0, 1]",
            ));
        }
        for (field, share) in [
            ("deploy.two_obstacles_share", self.two_obstacles_share),
            ("deploy.never_stops_share", self.never_stops_share),
        ] {
            if !(0.0..=1.0).contains(&share) {
                return Err(ConfigError::invalid(field, share, "must lie in [0, 1]"));
            }
        }
        if self.two_obstacles_share + self.never_stops_share > 1.0 {
            return Err(ConfigError::invalid(
                "deploy.never_stops_share",
                self.two_obstacles_share + self.never_stops_share,
                "with deploy.two_obstacles_share must sum to at most 1",
            ));
        }
        if !(0.0..=1.0).contains(&self.bc_share) {
            return Err(ConfigError::invalid(
                "deploy.bc_share",
                self.bc_share,
                "must lie in [0, 1]",
            ));
        }
        Ok(())
    }
}

/// Spacing along the path of the two obstacles of [`ScenarioMix::TwoObstacles`], centre to
/// centre, m: more than the formation's length (0.7 m) plus two radii, so that it can close up
/// between them.
pub const TWO_OBSTACLES_SPACING_M: [f64; 2] = [1.1, 1.6];

/// How much longer the path of [`ScenarioMix::TwoObstacles`] is than the paper's, m.
pub const TWO_OBSTACLES_EXTRA_PATH_M: f64 = 1.5;

/// The extra time of a [`ScenarioMix::NeverStops`] scenario, s: a formation that waits for the
/// pacing obstacle to go by, once or twice, still has the paper's time to track the path.
pub const NEVER_STOPS_EXTRA_S: f64 = 30.0;

/// Which random scenarios [`random_scenario_of`] draws.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ScenarioMix {
    /// The paper's experiments with the training episodes' obstacle: one obstacle that stands
    /// on the path or walks onto it and stops ([`random_scenario`]).
    #[default]
    Paper,
    /// Two obstacles drawn the same way one after the other, 1.1-1.6 m apart, on a path
    /// 1.5 m longer.
    TwoObstacles,
    /// One obstacle that never stops: it paces back and forth across the path, 0.8-1.5 m to
    /// either side, at the training episodes' speeds (up to the bases' top speed); 30 s more
    /// to reach the goal.
    NeverStops,
}

impl ScenarioMix {
    /// The kebab-case name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Paper => "paper",
            Self::TwoObstacles => "two-obstacles",
            Self::NeverStops => "never-stops",
        }
    }
}

/// A random scenario like the paper's experiments: a straight path of `cfg.path_m` in a random
/// heading at `cfg.speed_mps`, one obstacle as the training episodes draw it
/// ([`ScenarioMix::Paper`]).
pub fn random_scenario(
    cfg: &DeployConfig,
    env: &EnvConfig,
    rng: &mut ChaCha8Rng,
) -> Result<Scenario, ConfigError> {
    random_scenario_of(cfg, env, ScenarioMix::Paper, rng)
}

/// One obstacle's `[[obstacles]]` entry, drawn as the training episodes draw it, `along` the
/// path from its start.
fn draw_obstacle(
    cfg: &DeployConfig,
    env: &EnvConfig,
    rng: &mut ChaCha8Rng,
    dir: DVec2,
    along: Option<f64>,
) -> (String, DVec2) {
    let side = dir.perp();
    let d_o = uniform(rng, env.obstacle_diameter_m);
    let h_o = uniform(rng, env.obstacle_height_m);
    // Drawn only where asked for, so that the scenarios of a seed stay as they were without.
    let h_o = if cfg.low_share > 0.0 && rng.random_bool(cfg.low_share) {
        uniform(rng, crate::env::LOW_STATIC_HEIGHT_M)
    } else {
        h_o
    };
    let drawn = uniform(rng, cfg.obstacle_along_m);
    let along = along.unwrap_or(drawn);
    let lateral = rng.random_range(-env.lateral_offset_m..=env.lateral_offset_m);
    let stop = dir * along + side * lateral;
    let path = if rng.random_bool(env.moving_probability.clamp(0.0, 1.0)) {
        let offset = uniform(rng, env.moving_start_offset_m);
        let sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
        let start = stop + side * (sign * offset);
        let speed = uniform(rng, env.moving_speed_mps).max(1e-3);
        // It sets off at a random time, so that it arrives anywhere from well before the
        // formation to right in front of it.
        let t0 = rng.random_range(0.0..(0.8 * along / cfg.speed_mps).max(1e-3));
        format!(
            "{{ t_s = 0.0, xy = [{}, {}] }}, {{ t_s = {t0}, xy = [{}, {}] }}, {{ t_s = {}, xy = [{}, {}] }}",
            start.x,
            start.y,
            start.x,
            start.y,
            t0 + offset / speed,
            stop.x,
            stop.y
        )
    } else {
        format!("{{ t_s = 0.0, xy = [{}, {}] }}", stop.x, stop.y)
    };
    (
        format!("[[obstacles]]\ndiameter_m = {d_o}\nheight_m = {h_o}\npath = [{path}]\n"),
        stop,
    )
}

/// A pacing obstacle's `[[obstacles]]` entry: across the path at `along`, between
/// `offset` either side of it, at `speed`, for `duration_s`.
fn pacing_obstacle(
    env: &EnvConfig,
    rng: &mut ChaCha8Rng,
    dir: DVec2,
    along: f64,
    duration_s: f64,
) -> String {
    let side = dir.perp();
    let d_o = uniform(rng, env.obstacle_diameter_m);
    let h_o = uniform(rng, env.obstacle_height_m);
    let offset = uniform(rng, [0.8, 1.5]);
    let speed = uniform(rng, env.moving_speed_mps).max(1e-3);
    let sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
    // It starts anywhere on its beat.
    let phase = rng.random_range(0.0..1.0);
    let leg_s = 2.0 * offset / speed;
    let centre = dir * along;
    let end_of = |k: i64| centre + side * (sign * offset * if k % 2 == 0 { 1.0 } else { -1.0 });
    let mut points = Vec::new();
    let mut k = 0_i64;
    let mut t = -phase * leg_s;
    while t < duration_s + leg_s {
        let p = end_of(k);
        points.push(format!("{{ t_s = {t}, xy = [{}, {}] }}", p.x, p.y));
        t += leg_s;
        k += 1;
    }
    // A path starts at t = 0: clip the first leg there.
    let first = end_of(0).lerp(end_of(1), phase);
    points[0] = format!("{{ t_s = 0.0, xy = [{}, {}] }}", first.x, first.y);
    format!(
        "[[obstacles]]\ndiameter_m = {d_o}\nheight_m = {h_o}\npath = [{}]\n",
        points.join(", ")
    )
}

/// A random scenario of the given mix (see [`ScenarioMix`]). The paper's draws exactly as
/// [`random_scenario`] always has, so that its figures stay comparable.
pub fn random_scenario_of(
    cfg: &DeployConfig,
    env: &EnvConfig,
    mix: ScenarioMix,
    rng: &mut ChaCha8Rng,
) -> Result<Scenario, ConfigError> {
    let text = random_scenario_text(cfg, env, mix, rng)?;
    Scenario::from_toml_str(&text, "<deploy rollout>")
}

/// A rollout's random scenario: its mix drawn by the shares of `cfg`
/// ([`DeployConfig::two_obstacles_share`], [`DeployConfig::never_stops_share`]), the paper's
/// where both are 0 (then no number is drawn for the mix, so a seed's rollouts stay as they
/// were without these settings).
pub fn rollout_scenario(
    cfg: &DeployConfig,
    env: &EnvConfig,
    rng: &mut ChaCha8Rng,
) -> Result<(ScenarioMix, Scenario), ConfigError> {
    let mix = if cfg.two_obstacles_share > 0.0 || cfg.never_stops_share > 0.0 {
        let u: f64 = rng.random();
        if u < cfg.two_obstacles_share {
            ScenarioMix::TwoObstacles
        } else if u < cfg.two_obstacles_share + cfg.never_stops_share {
            ScenarioMix::NeverStops
        } else {
            ScenarioMix::Paper
        }
    } else {
        ScenarioMix::Paper
    };
    Ok((mix, random_scenario_of(cfg, env, mix, rng)?))
}

/// Scenario `index` of an evaluation in the coordinator, as the TOML of a scenario file (for
/// `cdpr run`: a failure reproduced at a desk).
pub fn evaluation_scenario_text(
    eval: &CoordinatorEval,
    index: usize,
) -> Result<String, ConfigError> {
    let mut rng = ChaCha8Rng::seed_from_u64(episode_seed(eval.seed, index as u64));
    let mut text = random_scenario_text(&eval.deploy, &eval.env, eval.mix, &mut rng)?;
    if !eval.gate {
        text.push_str("[params.gate]\nenabled = false\n");
    }
    Ok(text)
}

/// The TOML text of [`random_scenario_of`].
fn random_scenario_text(
    cfg: &DeployConfig,
    env: &EnvConfig,
    mix: ScenarioMix,
    rng: &mut ChaCha8Rng,
) -> Result<String, ConfigError> {
    cfg.validate()?;
    let heading = rng.random_range(0.0..std::f64::consts::TAU);
    let dir = DVec2::from_angle(heading);
    // Two obstacles one after the other need room: the path grows by their spacing.
    let path_m = match mix {
        ScenarioMix::TwoObstacles => cfg.path_m + TWO_OBSTACLES_EXTRA_PATH_M,
        _ => cfg.path_m,
    };
    let end = dir * path_m;
    // An obstacle that never stops may make the formation wait for it: more time.
    let spare_s = match mix {
        ScenarioMix::NeverStops => NEVER_STOPS_EXTRA_S,
        _ => 0.0,
    };
    let duration = path_m / cfg.speed_mps + 15.0 + spare_s;
    let (mut obstacles, stop) = draw_obstacle(cfg, env, rng, dir, None);
    let seed: u32 = rng.random();
    match mix {
        ScenarioMix::Paper => {}
        ScenarioMix::TwoObstacles => {
            // The first where the paper's stands, within its first 0.6 m; the second 1.1-1.6 m
            // further on: room for the formation to close up between them.
            let [a, _] = cfg.obstacle_along_m;
            let first = a + uniform(rng, [0.0, 0.6]);
            let (first_entry, _) = draw_obstacle(cfg, env, rng, dir, Some(first));
            let second = first + uniform(rng, TWO_OBSTACLES_SPACING_M);
            obstacles = first_entry;
            obstacles.push_str(&draw_obstacle(cfg, env, rng, dir, Some(second)).0);
        }
        ScenarioMix::NeverStops => {
            obstacles = pacing_obstacle(env, rng, dir, stop.dot(dir), duration);
        }
    }
    let text = format!(
        r#"name = "deploy-rollout"
duration_s = {duration}
seed = {seed}
[initial]
mp_xy = [0.0, 0.0]
[trajectory]
waypoints = [[0.0, 0.0], [{ex}, {ey}]]
speed_mps = {speed}
{obstacles}"#,
        ex = end.x,
        ey = end.y,
        speed = cfg.speed_mps,
    );
    Ok(text)
}

/// Why a rollout or an evaluation in the coordinator could not run.
#[derive(Debug, thiserror::Error)]
pub enum DeployError {
    /// The settings give no valid scenario.
    #[error("rollout scenario: {0}")]
    Scenario(#[from] ConfigError),
    /// The simulation failed.
    #[error("rollout: {0}")]
    Sim(#[from] cdpr_sim::SimError),
}

/// The policy being trained as the coordinator's avoidance controller: it decides every
/// `decision_periods` calls and holds its velocities in between, like `SacController`; at each
/// decision near the obstacle the teacher's velocities for the same state are recorded.
struct Labeller {
    student: PolicyWeights,
    teacher: Detour,
    hold: HeldDecision,
    obstacle_lead_s: f64,
    over: Option<OverConfig>,
    v_max_mps: f64,
    label_within_m: f64,
    out: Arc<Mutex<Vec<Labelled>>>,
}

impl AvoidanceController for Labeller {
    fn name(&self) -> &str {
        "sac"
    }

    fn targets_beyond_obstacles(&self) -> bool {
        true
    }

    fn obstacle_lead_s(&self) -> f64 {
        self.obstacle_lead_s
    }

    fn over_choice(&self) -> Option<OverConfig> {
        self.over.clone()
    }

    fn act(&mut self, state: &OacState) -> [DVec2; NUM_BASES] {
        let Self {
            student,
            teacher,
            hold,
            obstacle_lead_s: _,
            over: _,
            v_max_mps,
            label_within_m,
            out,
        } = self;
        hold.next(|| {
            let s = state.to_f32();
            let surface = state.obstacle().truncate().length() - 0.5 * state.diameter_m();
            if surface < *label_within_m {
                let label = to_action(&teacher.velocities(state)).map(|v| v as f32);
                if let Ok(mut out) = out.lock() {
                    out.push((s, label));
                }
            }
            velocities_of(&student.forward(&s), *v_max_mps).unwrap_or([DVec2::ZERO; NUM_BASES])
        })
    }
}

/// Runs `scenario` with `student` in the coordinator, deciding and seeing the obstacle as in
/// the training episodes of `env`; returns the labelled states and the run's summary.
pub fn rollout(
    scenario: &Scenario,
    student: PolicyWeights,
    teacher: Detour,
    env: &EnvConfig,
    cfg: &DeployConfig,
) -> Result<(Vec<Labelled>, Summary), cdpr_sim::SimError> {
    let out = Arc::new(Mutex::new(Vec::new()));
    let labeller = Labeller {
        student,
        teacher,
        hold: HeldDecision::new(env.decision_periods),
        obstacle_lead_s: env.obstacle_lead_s,
        over: env.over.clone(),
        v_max_mps: scenario.params.robot.v_max_mps,
        label_within_m: cfg.label_within_m,
        out: out.clone(),
    };
    // The policy's own deployment, as it was trained: the shield stays off.
    let run = run_with_shield(scenario, Some(Box::new(labeller)), false, false, |_| {})?;
    let labels = std::mem::take(&mut *out.lock().unwrap_or_else(|p| p.into_inner()));
    Ok((labels, run.summary))
}

/// One scenario of [`evaluate_in_coordinator`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScenarioOutcome {
    /// Index of the scenario in the seed's stream.
    pub index: usize,
    /// Number of obstacles.
    #[serde(default)]
    pub obstacles: usize,
    /// The first obstacle's height, m.
    pub obstacle_height_m: f64,
    /// When it stops, s (0: it stands from the start).
    pub obstacle_stops_at_s: f64,
    /// The fastest it moves, m/s (0: it stands).
    #[serde(default)]
    pub obstacle_speed_mps: f64,
    /// Control periods with a contact of any kind.
    pub contact_periods: u64,
    /// Control periods with a contact, per kind (`cdpr_sim::collision::CollisionKind`'s
    /// names).
    #[serde(default)]
    pub contact_periods_by_kind: BTreeMap<String, u64>,
    /// The MP ended within the goal tolerance of the path's end.
    pub reached_goal: bool,
    /// The MP's track crossed an obstacle's footprint.
    pub passed_over: bool,
    /// Distance of the MP to the path's end at the end, m.
    pub final_error_m: f64,
    /// When the MP first came within the goal tolerance of the path's end, s (`null`: never).
    #[serde(default)]
    pub time_to_goal_s: Option<f64>,
    /// Periods in which the shield changed the command.
    #[serde(default)]
    pub shield_active_periods: u64,
    /// Periods in which no command satisfied every barrier.
    #[serde(default)]
    pub shield_infeasible_periods: u64,
    /// Mean correction over the periods the shield acted, m/s.
    #[serde(default)]
    pub shield_mean_correction_mps: f64,
    /// Periods in which the stall recovery's fallback drove.
    #[serde(default)]
    pub recovery_periods: u64,
    /// Of those, periods in which the escape planner drove.
    #[serde(default)]
    pub escape_periods: u64,
}

impl ScenarioOutcome {
    /// No contact and the goal reached.
    pub fn success(&self) -> bool {
        self.contact_periods == 0 && self.reached_goal
    }
}

/// What [`evaluate_in_coordinator`] measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CoordinatorReport {
    /// Controller name.
    pub controller: String,
    /// Whether the safety shield was on.
    #[serde(default)]
    pub shield: bool,
    /// Whether the crossing gate was on.
    #[serde(default)]
    pub gate: bool,
    /// Which random scenarios ([`ScenarioMix`]).
    #[serde(default)]
    pub mix: ScenarioMix,
    /// Scenarios run.
    pub scenarios: usize,
    /// Seed of the scenarios.
    pub seed: u64,
    /// No contact of any kind and the goal reached.
    pub success_rate: f64,
    /// Scenarios with a contact of any kind.
    pub collision_rate: f64,
    /// Scenarios with a contact of each kind (`cdpr_sim::collision::CollisionKind`'s names).
    #[serde(default)]
    pub collision_rate_by_kind: BTreeMap<String, f64>,
    /// Scenarios whose MP reached the goal.
    pub reach_rate: f64,
    /// Mean time to the goal over the scenarios that reached it, s (none reached: `null`).
    #[serde(default)]
    pub mean_time_to_goal_s: Option<f64>,
    /// Scenarios whose MP passed over an obstacle.
    pub passed_over_rate: f64,
    /// Scenarios in which the shield acted at least once.
    #[serde(default)]
    pub shield_active_rate: f64,
    /// Periods, over all scenarios, in which no command satisfied every barrier.
    #[serde(default)]
    pub shield_infeasible_periods: u64,
    /// Mean correction over the periods the shield acted, all scenarios, m/s.
    #[serde(default)]
    pub shield_mean_correction_mps: f64,
    /// Scenarios in which the stall recovery's fallback drove at least once.
    #[serde(default)]
    pub recovery_rate: f64,
    /// Scenarios in which the escape planner drove at least once.
    #[serde(default)]
    pub escape_rate: f64,
    /// Wall time, s.
    pub wall_s: f64,
}

/// What [`evaluate_in_coordinator`] runs.
#[derive(Debug, Clone)]
pub struct CoordinatorEval {
    /// Random scenarios' settings.
    pub deploy: DeployConfig,
    /// The training episodes' obstacles.
    pub env: EnvConfig,
    /// Which random scenarios.
    pub mix: ScenarioMix,
    /// The safety shield on or off.
    pub shield: bool,
    /// The crossing gate (`cdpr_coordinator::gate`) on or off: the scenarios'
    /// `params.gate.enabled`.
    pub gate: bool,
    /// Scenarios `0..n`.
    pub n: usize,
    /// Their seed.
    pub seed: u64,
    /// Scenarios run at once (each on its own thread).
    pub threads: usize,
}

/// Builds the avoidance controller for one scenario (`None`: the TTC alone); called from the
/// evaluation's threads.
pub type MakeController<'a> =
    &'a (dyn Fn(&Scenario) -> Option<Box<dyn AvoidanceController>> + Sync);

fn outcome_of(index: usize, scenario: &Scenario, s: &Summary) -> ScenarioOutcome {
    let o = &scenario.obstacles[0];
    ScenarioOutcome {
        index,
        obstacles: scenario.obstacles.len(),
        obstacle_height_m: o.height_m,
        obstacle_stops_at_s: o.stops_at_s(),
        obstacle_speed_mps: o.top_speed_mps(),
        contact_periods: s.collisions.values().sum(),
        contact_periods_by_kind: s.collisions.clone(),
        reached_goal: s.reached_goal,
        passed_over: s.mp_passed_over_obstacle,
        final_error_m: s.final_error_m,
        time_to_goal_s: s.reached_goal.then_some(s.time_to_goal_s).flatten(),
        shield_active_periods: s.shield_active_periods,
        shield_infeasible_periods: s.shield_infeasible_periods,
        shield_mean_correction_mps: s.shield_mean_correction_mps,
        recovery_periods: s.recovery_periods,
        escape_periods: s.escape_periods,
    }
}

/// Runs scenarios `0..n` of `seed` ([`random_scenario_of`]) through the full in-process
/// coordinator with the avoidance controller `make` builds for each, the shield on or off;
/// `progress(done, n)` after each. The scenarios are independent: they run on `threads`
/// threads, and the outcome does not depend on how many.
pub fn evaluate_in_coordinator(
    name: &str,
    make: MakeController<'_>,
    eval: &CoordinatorEval,
    mut progress: impl FnMut(usize, usize),
) -> Result<(CoordinatorReport, Vec<ScenarioOutcome>), DeployError> {
    let start = std::time::Instant::now();
    let n = eval.n;
    let next = std::sync::atomic::AtomicUsize::new(0);
    let (tx, rx) = std::sync::mpsc::channel::<Result<ScenarioOutcome, DeployError>>();
    let mut out = Vec::with_capacity(n);
    let mut first_error = None;
    std::thread::scope(|scope| {
        for _ in 0..eval.threads.clamp(1, n.max(1)) {
            let tx = tx.clone();
            let next = &next;
            scope.spawn(move || {
                loop {
                    let index = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    if index >= n {
                        break;
                    }
                    let result = (|| {
                        let mut rng =
                            ChaCha8Rng::seed_from_u64(episode_seed(eval.seed, index as u64));
                        let mut scenario =
                            random_scenario_of(&eval.deploy, &eval.env, eval.mix, &mut rng)?;
                        scenario.params.gate.enabled = eval.gate;
                        let run = cdpr_closed_loop::run_with_shield(
                            &scenario,
                            make(&scenario),
                            eval.shield,
                            false,
                            |_| {},
                        )?;
                        Ok(outcome_of(index, &scenario, &run.summary))
                    })();
                    if tx.send(result).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);
        for result in rx {
            match result {
                Ok(o) => {
                    out.push(o);
                    progress(out.len(), n);
                }
                Err(e) => {
                    first_error.get_or_insert(e);
                    next.store(n, std::sync::atomic::Ordering::Relaxed);
                }
            }
        }
    });
    if let Some(e) = first_error {
        return Err(e);
    }
    out.sort_by_key(|o| o.index);
    let k = n.max(1) as f64;
    let rate =
        |f: &dyn Fn(&ScenarioOutcome) -> bool| out.iter().filter(|o| f(o)).count() as f64 / k;
    let active: u64 = out.iter().map(|o| o.shield_active_periods).sum();
    let mut by_kind = BTreeMap::new();
    for o in &out {
        for (kind, &periods) in &o.contact_periods_by_kind {
            let rate = by_kind.entry(kind.clone()).or_insert(0.0);
            if periods > 0 {
                *rate += 1.0 / k;
            }
        }
    }
    let to_goal: Vec<f64> = out.iter().filter_map(|o| o.time_to_goal_s).collect();
    let report = CoordinatorReport {
        controller: name.to_string(),
        shield: eval.shield,
        gate: eval.gate,
        mix: eval.mix,
        scenarios: n,
        seed: eval.seed,
        success_rate: rate(&|o| o.success()),
        collision_rate: rate(&|o| o.contact_periods > 0),
        collision_rate_by_kind: by_kind,
        reach_rate: rate(&|o| o.reached_goal),
        mean_time_to_goal_s: (!to_goal.is_empty())
            .then(|| to_goal.iter().sum::<f64>() / to_goal.len() as f64),
        passed_over_rate: rate(&|o| o.passed_over),
        shield_active_rate: rate(&|o| o.shield_active_periods > 0),
        shield_infeasible_periods: out.iter().map(|o| o.shield_infeasible_periods).sum(),
        shield_mean_correction_mps: if active > 0 {
            out.iter()
                .map(|o| o.shield_mean_correction_mps * o.shield_active_periods as f64)
                .sum::<f64>()
                / active as f64
        } else {
            0.0
        },
        recovery_rate: rate(&|o| o.recovery_periods > 0),
        escape_rate: rate(&|o| o.escape_periods > 0),
        wall_s: start.elapsed().as_secs_f64(),
    };
    Ok((report, out))
}

#[cfg(test)]
mod tests {
    use super::*;
    use cdpr_proto::params::Params;
    use cdpr_teacher::DetourConfig;

    #[test]
    fn settings_that_give_no_scenario_are_an_error() {
        let cfg = DeployConfig {
            speed_mps: 0.0,
            ..DeployConfig::default()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let e = random_scenario(&cfg, &EnvConfig::default(), &mut rng).unwrap_err();
        assert!(e.to_string().contains("speed_mps"), "{e}");
    }

    #[test]
    fn a_share_of_low_obstacles_changes_only_their_heights_and_a_bad_share_is_refused() {
        let env = EnvConfig::default();
        let low = DeployConfig {
            low_share: 1.0,
            ..DeployConfig::default()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for _ in 0..20 {
            let s = random_scenario(&low, &env, &mut rng).unwrap();
            let h = s.obstacles[0].height_m;
            assert!((0.20..0.36).contains(&h), "{h}");
        }
        // Without it, the training heights, drawn as before.
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let high = (0..20)
            .filter(|_| {
                let s = random_scenario(&DeployConfig::default(), &env, &mut rng).unwrap();
                s.obstacles[0].height_m > 0.36
            })
            .count();
        assert!(high > 10, "{high} of 20 above 0.36 m");
        let bad = DeployConfig {
            low_share: 1.5,
            ..DeployConfig::default()
        };
        let e = random_scenario(&bad, &env, &mut rng).unwrap_err();
        assert!(e.to_string().contains("deploy.low_share"), "{e}");
    }

    #[test]
    fn rollout_mixes_follow_their_shares_and_without_them_the_stream_is_unchanged() {
        let env = EnvConfig::default();
        let paper = DeployConfig::default();
        let mixed = DeployConfig {
            two_obstacles_share: 0.35,
            never_stops_share: 0.25,
            ..DeployConfig::default()
        };
        // Without shares, a rollout's scenario is the paper's, drawn as `random_scenario` draws.
        let (mut a, mut b) = (ChaCha8Rng::seed_from_u64(9), ChaCha8Rng::seed_from_u64(9));
        for _ in 0..5 {
            let (mix, s) = rollout_scenario(&paper, &env, &mut a).unwrap();
            assert_eq!(mix, ScenarioMix::Paper);
            assert_eq!(s, random_scenario(&paper, &env, &mut b).unwrap());
        }
        let mut rng = ChaCha8Rng::seed_from_u64(10);
        let mut count = [0usize; 3];
        for _ in 0..400 {
            let (mix, s) = rollout_scenario(&mixed, &env, &mut rng).unwrap();
            let k = match mix {
                ScenarioMix::Paper => 0,
                ScenarioMix::TwoObstacles => 1,
                ScenarioMix::NeverStops => 2,
            };
            count[k] += 1;
            assert_eq!(s.obstacles.len(), if k == 1 { 2 } else { 1 });
        }
        // 160, 140 and 100 expected; a binomial's spread is about 10.
        for (n, expected) in count.iter().zip([160.0, 140.0, 100.0]) {
            assert!((*n as f64 - expected).abs() < 45.0, "{count:?}");
        }
        let bad = DeployConfig {
            two_obstacles_share: 0.7,
            never_stops_share: 0.5,
            ..DeployConfig::default()
        };
        let e = rollout_scenario(&bad, &env, &mut rng).unwrap_err();
        assert!(e.to_string().contains("deploy.never_stops_share"), "{e}");
    }

    #[test]
    fn rollouts_label_the_states_near_the_obstacle() {
        let cfg = DeployConfig {
            path_m: 1.5,
            obstacle_along_m: [0.8, 0.9],
            ..DeployConfig::default()
        };
        let env = EnvConfig::default();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let s = random_scenario(&cfg, &env, &mut rng).unwrap();
        assert_eq!(s.obstacles.len(), 1);
        let params = Params::default();
        // An untrained student, and the teacher's labels of the states it reaches.
        let sac = crate::sac::Sac::new(crate::sac::SacConfig::default(), 1);
        let w = sac.actor.to_weights(&sac.normaliser, 0.2);
        let teacher = Detour::new(DetourConfig::default(), &params.robot);
        let (labels, summary) = rollout(&s, w, teacher, &EnvConfig::default(), &cfg).unwrap();
        assert!(!labels.is_empty(), "{summary:?}");
        for (state, label) in &labels {
            assert!(state.iter().chain(label).all(|v| v.is_finite()));
            // The teacher keeps every base within the speed limit.
            for i in 0..NUM_BASES {
                let v = DVec2::new(label[2 * i].into(), label[2 * i + 1].into());
                assert!(v.length() <= 0.2 + 1e-6, "{v}");
            }
        }
    }
}
