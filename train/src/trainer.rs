//! The training loop: several environments stepped together, SAC updates at a fixed ratio,
//! the two-stage reward shaping of Section IV-C (stage 1 on r1 until the MP reaches its
//! targets, then r2) or the one-stage reference (r2 only), periodic evaluation on fixed seeds,
//! checkpoints that survive an interrupted run, and a progress line.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::time::Instant;

use cdpr_policy::{Dense, PolicyWeights};
use cdpr_proto::error::{check_non_negative, check_positive, check_range};
use cdpr_proto::params::Params;
use cdpr_sim::oac::{ACTION_DIM, OacState, RewardStage, STATE_DIM};
use serde::{Deserialize, Serialize};

use crate::deploy::{DeployConfig, random_scenario, rollout};
use crate::env::{Env, EnvConfig, EpisodeStats};
use crate::eval::{BatchPolicy, EvalReport, PolicyController, evaluate};
use crate::nets::{dense, load_dense};
use crate::priority::PriorityConfig;
use crate::sac::{Replay, Sac, SacConfig, Transition, UpdateStats};
use cdpr_coordinator::detour::Detour;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// Everything a training run is made of. Serialised into the checkpoint, the model's JSON and
/// the ONNX metadata.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Seed of the networks, the exploration and the training episodes.
    pub seed: u64,
    /// 2: stage 1 on r1 then stage 2 on r2; 1: r2 only (the reference).
    pub stages: u8,
    /// Environments stepped together.
    pub envs: usize,
    /// Transitions of uniformly random actions before learning starts.
    pub warmup_transitions: usize,
    /// Gradient updates per step of all environments (update-to-data ratio = this / `envs`).
    pub updates_per_step: usize,
    /// Stop after this many updates.
    pub max_updates: u64,
    /// Stop after this much wall time, s.
    pub max_wall_s: f64,
    /// Stage 1 ends when this share of the last `stage_window` training episodes reached.
    pub stage1_reach_rate: f64,
    /// Episodes of the moving windows (stage switch, progress figures).
    pub stage_window: usize,
    /// Stage 1 ends after this many updates at the latest.
    pub stage1_max_updates: u64,
    /// Evaluate the deterministic policy every this many updates.
    pub eval_every_updates: u64,
    /// Episodes of each evaluation.
    pub eval_episodes: usize,
    /// Seed of the evaluation episodes (kept apart from `cdpr eval`'s defaults).
    pub eval_seed: u64,
    /// Stop early once an evaluation (during stage 2) reaches this success rate.
    pub stop_at_success: f64,
    /// Write a checkpoint every this many updates.
    pub checkpoint_every_updates: u64,
    /// Progress line every this many seconds.
    pub progress_every_s: f64,
    /// Potential-based shaping `F = gamma Phi(s') - Phi(s)` with `Phi = -k d_target`,
    /// `k = potential_per_m` (0: off). It leaves the optimal policy of r1 and r2 unchanged (Ng,
    /// Harada and Russell 1999; `Phi = 0` at terminal states) but turns the slow target cost
    /// into a progress signal: with `k = lambda_target / (1 - gamma)` = 1000 per metre, standing
    /// still costs nothing and every metre towards the target earns 1000. Reported returns are
    /// always the unshaped r1/r2.
    pub potential_per_m: f64,
    /// The potential's distance is the shortest way to the target around the obstacle's
    /// cylinder inflated by this margin (roughly the formation's half width), not the straight
    /// line: a straight-line potential rewards driving into the obstacle and leaves a local
    /// optimum in front of it. Any potential keeps the optimal policy; this one is not deceptive.
    pub potential_margin_m: f64,
    /// Curriculum over the obstacle's sideways offset: training episodes start with obstacles up
    /// to `curriculum_start_lateral_m` off the path and narrow linearly to `env.lateral_offset_m`
    /// over this many updates (0: off). Evaluations always use `env` as it is.
    pub curriculum_updates: u64,
    /// The curriculum's initial largest offset, m.
    pub curriculum_start_lateral_m: f64,
    /// Share of the training episodes drawn with a low obstacle standing still from the start
    /// (`Env::set_low_static_share`): more episodes of passing over where the choice of
    /// `env.over` is on (they are 6-7% of the paper's distribution). Evaluations always use
    /// `env` as it is. 0: off.
    pub low_static_share: f64,
    /// Learn with a teacher, the scripted detour planner (`cdpr_coordinator::detour`): it drives
    /// the warm-up episodes (instead of random actions) and a share of the later ones, and it
    /// labels every stored state with its action for the behaviour-cloning term of the policy
    /// loss ([`crate::sac::Sac::bc_weight`]). The critics learn from every transition, the
    /// teacher's and the policy's alike, on the stage's reward.
    pub teacher: bool,
    /// The teacher's settings.
    pub detour: cdpr_coordinator::detour::DetourConfig,
    /// Share of new episodes the teacher drives right after the warm-up.
    pub teacher_share: f64,
    /// Share it drives after `teacher_decay_updates` (linear in between).
    pub teacher_share_final: f64,
    /// Updates over which the teacher's share and the behaviour-cloning weight decay.
    pub teacher_decay_updates: u64,
    /// Imitation before SAC: this many behaviour-cloning updates of the policy alone
    /// ([`crate::sac::Sac::bc_update`]) on the teacher's labels, while the environments are
    /// driven by the teacher (`teacher_share`) or by the deterministic policy (so that the labels
    /// cover the states the policy itself reaches: DAgger, Ross et al. 2011). 0: none.
    pub imitation_updates: u64,
    /// Behaviour-cloning updates per step of all environments during imitation.
    pub imitation_updates_per_step: usize,
    /// Adam learning rate of the imitation updates.
    pub imitation_lr: f64,
    /// Standard deviation of the Gaussian noise added to each velocity component the teacher
    /// applies when it drives an episode, m/s (its labels stay clean): the demonstrations then
    /// show how the teacher recovers from small errors (DART, Laskey et al. 2017). 0: none.
    pub teacher_noise_mps: f64,
    /// The same noise, m/s, on the velocities the policy applies when it drives an episode
    /// during the imitation (the labels are the teacher's of the states reached): the policy's
    /// own episodes then also visit the states a little off its path, where its rare failures
    /// begin. 0: none.
    pub policy_noise_mps: f64,
    /// Weight of a label in the behaviour-cloning loss where the teacher passes over the
    /// obstacle, against 1 for the others: passing over is a tenth of the teacher's states and
    /// needs the formation spread to a few centimetres.
    pub over_label_weight: f64,
    /// Weight of a label in the behaviour-cloning loss in an episode's first
    /// `start_label_decisions` decisions, against 1 for the others (multiplying
    /// `over_label_weight`): from a random pose with no previous command the teacher's first
    /// velocities differ most from one episode to the next (a square turned some way, an
    /// obstacle close), and those states are a few in a hundred of an episode's.
    pub start_label_weight: f64,
    /// How many of an episode's first decisions `start_label_weight` weighs.
    pub start_label_decisions: u32,
    /// Export the run's last policy (evaluated once more at the end if need be) instead of
    /// its best evaluation's: the 200-episode evaluation cannot rank policies a few episodes
    /// in a thousand apart, and a run that anneals the learning rate ends with its best.
    pub export_last: bool,
    /// A training episode the policy drove (not the teacher) that fails (a contact, a timeout,
    /// a stretched cable) has its transitions stored this many times more: the states where the
    /// policy goes wrong, a percent or two of its episodes, weigh that much more in the
    /// behaviour cloning (and the critics' minibatches) than the states it already handles. 0:
    /// each transition once.
    pub failure_replays: usize,
    /// Iterate averaging (Polyak and Juditsky 1992; "stochastic weight averaging", Izmailov et
    /// al. 2018): from this many updates (of both kinds) on, the run keeps the running mean of
    /// the policy's weights, sampled every `average_every_updates`, and ends with that mean as
    /// its policy, evaluated and exported (needs `export_last`). At a small constant learning
    /// rate consecutive policies differ by minibatch noise a few episodes in a thousand wide;
    /// their mean sits nearer the middle of that spread. 0: off.
    pub average_from_updates: u64,
    /// Updates between two policies taken into the average.
    pub average_every_updates: u64,
    /// SAC after an imitation: its first this many updates train the critics (and their
    /// targets) alone, the policy and the temperature held, so that fresh critics first learn
    /// the imitated policy's values before their gradient moves it (a critic warm-up, as in
    /// the fine-tuning of pretrained policies). 0: none.
    pub critic_warmup_updates: u64,
    /// The policy's Adam learning rate in SAC's updates (0: `sac.lr`): a policy annealed to a
    /// small imitation learning rate is fine-tuned at a rate near that one rather than jolted
    /// at 3e-4.
    pub sac_actor_lr: f64,
    /// At the first SAC update the policy's log-std head becomes this constant (then trained
    /// as usual), where the imitation left it untrained (`Actor::set_constant_log_std`); e.g. -3:
    /// a standard deviation of 0.05 before the tanh, 0.01 m/s. None: as it is.
    pub sac_start_log_std: Option<f64>,
    /// The policy's tanh range, as a multiple of the bases' speed limit: its output is
    /// `action_scale_factor x v_max x tanh(mean)` per component, and each base's velocity is
    /// then clamped to `v_max` (in the environment, the coordinator and the agents alike). At 1
    /// a full-speed label along an axis sits at the tanh's asymptote, where the squared error's
    /// gradient vanishes; at 1.25 the same label needs a tanh of 0.8. Measured (session 11,
    /// `train/examples/label_saturation.rs`): the committed policy reaches 0.94 of the label
    /// components within 3% of `v_max`, 0.96 at 1.25 or 1.5, but its base speeds stay 0.96 of
    /// the full-speed labels either way, and 600,000 updates later the success is level with
    /// the committed policy's (docs/LEARNING.md, session 11), so the default stays 1.
    pub action_scale_factor: f64,
    /// The imitation's loss compares the velocities the bases would receive: each base's
    /// output clamped to `v_max` before the squared error ([`crate::sac::clamp_bases`]). A
    /// policy unsure of a full-speed label's direction then need not shorten its vector to
    /// average the directions, it may overshoot and be clamped as in the environment. Useful
    /// with `action_scale_factor` above 1 (at 1 an axis-aligned output cannot overshoot).
    pub bc_clamped: bool,
    /// Prioritised imitation ([`crate::priority`]): the behaviour-cloning minibatches of both
    /// replay buffers are drawn in proportion to `(w e + eps)^alpha`, `e` a state's squared
    /// distance from its label when last drawn, so that the states the policy fits worst
    /// (beside an obstacle that moved in, where the students drift off the teacher) come back
    /// more often; `beta` undoes part of the preference in the loss. `alpha` 0: uniform.
    pub bc_priority: PriorityConfig,
    /// A calibration of the deployed policy: the exported policy, the trainer's evaluations and
    /// its rollouts inside the coordinator scale the network's output by this gain (each base
    /// still clamped to `v_max`), while the imitation's loss and the training episodes the
    /// policy drives use the network's own output. A student regressing on its teacher's
    /// labels shortens them where it is unsure of their direction (the committed policy's base
    /// speeds are 0.96 of full-speed labels, `examples/label_saturation.rs`), so it is slower
    /// than its teacher and times out where the teacher just arrives; a gain a little above 1
    /// gives that speed back. A resumed phase that changes it restarts the best evaluation
    /// and evaluates its policy again. 1: none.
    pub output_gain: f64,
    /// Weight of the behaviour-cloning term at the start.
    pub bc_weight: f64,
    /// Its weight after `teacher_decay_updates` (linear in between).
    pub bc_weight_final: f64,
    /// The episodes.
    pub env: EnvConfig,
    /// The learner.
    pub sac: SacConfig,
    /// Rollouts of the policy inside the full coordinator during the imitation, labelled by the
    /// teacher (`crate::deploy`).
    pub deploy: DeployConfig,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            stages: 2,
            envs: 8,
            warmup_transitions: 5_000,
            updates_per_step: 2,
            max_updates: 230_000,
            max_wall_s: 2_400.0,
            stage1_reach_rate: 0.8,
            stage_window: 100,
            stage1_max_updates: 40_000,
            eval_every_updates: 10_000,
            eval_episodes: 200,
            eval_seed: 7_000_001,
            stop_at_success: 1.01,
            checkpoint_every_updates: 5_000,
            progress_every_s: 10.0,
            potential_per_m: 1000.0,
            potential_margin_m: 0.45,
            curriculum_updates: 0,
            curriculum_start_lateral_m: 3.0,
            low_static_share: 0.0,
            teacher: true,
            detour: cdpr_coordinator::detour::DetourConfig::default(),
            teacher_share: 0.5,
            teacher_share_final: 0.1,
            teacher_decay_updates: 30_000,
            imitation_updates: 200_000,
            imitation_updates_per_step: 4,
            imitation_lr: 1e-3,
            over_label_weight: 1.0,
            start_label_weight: 1.0,
            start_label_decisions: 10,
            export_last: false,
            failure_replays: 0,
            average_from_updates: 0,
            average_every_updates: 1_000,
            teacher_noise_mps: 0.0,
            policy_noise_mps: 0.0,
            critic_warmup_updates: 0,
            sac_actor_lr: 0.0,
            sac_start_log_std: None,
            action_scale_factor: 1.0,
            bc_clamped: false,
            bc_priority: PriorityConfig::default(),
            output_gain: 1.0,
            bc_weight: 10.0,
            bc_weight_final: 2.0,
            env: EnvConfig::default(),
            sac: SacConfig::default(),
            deploy: DeployConfig::default(),
        }
    }
}

impl TrainConfig {
    /// Refuses settings that would make the imitation meaningless (a negative or non-finite
    /// label weight or teacher noise) and an invalid rollout configuration, naming the field.
    pub fn validate(&self) -> Result<(), cdpr_proto::ConfigError> {
        check_positive("over_label_weight", self.over_label_weight)?;
        check_range("low_static_share", self.low_static_share, 0.0, 1.0)?;
        check_positive("start_label_weight", self.start_label_weight)?;
        check_non_negative("teacher_noise_mps", self.teacher_noise_mps)?;
        check_non_negative("policy_noise_mps", self.policy_noise_mps)?;
        check_non_negative("sac_actor_lr", self.sac_actor_lr)?;
        check_range("action_scale_factor", self.action_scale_factor, 1.0, 2.0)?;
        check_range("bc_priority.alpha", self.bc_priority.alpha, 0.0, 2.0)?;
        check_range("bc_priority.beta", self.bc_priority.beta, 0.0, 1.0)?;
        check_positive("bc_priority.eps", self.bc_priority.eps)?;
        check_range("output_gain", self.output_gain, 0.8, 1.25)?;
        check_range(
            "env.obstacle_lead_s",
            self.env.obstacle_lead_s,
            0.0,
            cdpr_sim::lead::MAX_LEAD_S,
        )?;
        if let Some(v) = self.sac_start_log_std {
            check_range("sac_start_log_std", v, -20.0, 2.0)?;
        }
        if let Some(over) = &self.env.over {
            over.validate()
                .map_err(|reason| cdpr_proto::ConfigError::Invalid {
                    field: "env.over".into(),
                    value: format!("{over:?}"),
                    reason,
                })?;
        }
        if self.average_from_updates > 0 {
            if !self.export_last {
                return Err(cdpr_proto::ConfigError::Invalid {
                    field: "average_from_updates".into(),
                    value: self.average_from_updates.to_string(),
                    reason: "the average is the run's last policy: set export_last = true".into(),
                });
            }
            check_positive("average_every_updates", self.average_every_updates as f64)?;
        }
        self.deploy.validate()
    }

    /// A resumed run's next phase: takes the teacher, the obstacle's lead in the observation,
    /// the choice of passing over (`env.over`) and the imitation's and behaviour cloning's settings from `next` (what a `--config` file
    /// sets when it resumes a checkpoint), keeping the rest (networks, episodes, seed) as
    /// trained. Returns whether the teacher, the lead, the choice or the output gain changed (its best
    /// evaluation then imitated another teacher, saw other states, or was of another deployed
    /// policy).
    pub fn take_phase(&mut self, next: &TrainConfig) -> bool {
        let changed = self.detour != next.detour
            || self.output_gain != next.output_gain
            || self.env.obstacle_lead_s != next.env.obstacle_lead_s
            || self.env.over != next.env.over;
        self.detour = next.detour.clone();
        // What the policy sees of the obstacle and of the choice of passing over (the
        // episodes themselves stay the run's).
        self.env.obstacle_lead_s = next.env.obstacle_lead_s;
        self.env.over = next.env.over.clone();
        self.imitation_updates = next.imitation_updates;
        self.imitation_lr = next.imitation_lr;
        self.over_label_weight = next.over_label_weight;
        self.low_static_share = next.low_static_share;
        self.start_label_weight = next.start_label_weight;
        self.start_label_decisions = next.start_label_decisions;
        self.export_last = next.export_last;
        self.failure_replays = next.failure_replays;
        self.average_from_updates = next.average_from_updates;
        self.average_every_updates = next.average_every_updates;
        self.teacher_noise_mps = next.teacher_noise_mps;
        self.policy_noise_mps = next.policy_noise_mps;
        self.critic_warmup_updates = next.critic_warmup_updates;
        self.sac_actor_lr = next.sac_actor_lr;
        self.sac_start_log_std = next.sac_start_log_std;
        self.action_scale_factor = next.action_scale_factor;
        self.bc_clamped = next.bc_clamped;
        self.bc_priority = next.bc_priority;
        self.output_gain = next.output_gain;
        self.bc_weight = next.bc_weight;
        self.bc_weight_final = next.bc_weight_final;
        self.deploy = next.deploy.clone();
        changed
    }
}

/// One point of the training curve (Fig. 7).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    /// Training episodes finished.
    pub episode: u64,
    /// Updates done.
    pub updates: u64,
    /// Wall time since the start, s (summed over resumed runs).
    pub wall_s: f64,
    /// Stage in effect (1 or 2).
    pub stage: u8,
    /// Mean accumulated r2 of the last window of training episodes.
    pub mean_return_r2: f64,
    /// Mean accumulated reward of the stage in effect, same window.
    pub mean_return_stage: f64,
    /// Reach rate of the same window.
    pub reach_rate: f64,
    /// Success rate of the same window (stochastic policy).
    pub success_rate: f64,
}

/// One evaluation during training.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalPoint {
    /// Training episodes finished.
    pub episode: u64,
    /// Updates done.
    pub updates: u64,
    /// Wall time, s.
    pub wall_s: f64,
    /// The figures.
    pub report: EvalReport,
    /// The `output_gain` the policy was evaluated with (1 in records older than it).
    #[serde(default = "unit_gain")]
    pub output_gain: f64,
}

fn unit_gain() -> f64 {
    1.0
}

/// Everything needed to go on after an interruption (the replay buffer is refilled, not saved:
/// it would be hundreds of MB; Adam's moments restart too).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Checkpoint {
    /// The run's configuration.
    pub config: TrainConfig,
    /// Policy layers.
    pub actor: Vec<Dense>,
    /// Critic layers.
    pub critics: Vec<Dense>,
    /// Target critic layers.
    pub target: Vec<Dense>,
    /// log of the entropy temperature.
    pub log_alpha: f64,
    /// Updates done.
    pub updates: u64,
    /// Imitation updates done.
    #[serde(default)]
    pub bc_updates: u64,
    /// Training episodes finished.
    pub episodes: u64,
    /// Transitions collected.
    pub transitions: u64,
    /// Stage in effect.
    pub stage: u8,
    /// Update at which stage 2 began, if it did.
    pub stage2_from_update: Option<u64>,
    /// Wall time so far, s.
    pub wall_s: f64,
    /// Training curve so far.
    pub curve: Vec<CurvePoint>,
    /// Evaluations so far.
    pub evals: Vec<EvalPoint>,
    /// Best evaluation success so far, and the update it came from.
    pub best: Option<(f64, u64)>,
    /// The running mean of the policy's weights (`average_from_updates`), if one has begun.
    #[serde(default)]
    pub average: Option<WeightAverage>,
}

/// The running mean of a network's layers, one sample at a time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WeightAverage {
    /// The mean of every layer, in the network's layer order.
    pub layers: Vec<Dense>,
    /// Samples taken.
    pub count: u64,
}

impl WeightAverage {
    /// The mean of one sample.
    pub fn new(layers: Vec<Dense>) -> Self {
        Self { layers, count: 1 }
    }

    /// Takes one more sample into the mean (`m += (x - m) / n`, which stays accurate over many
    /// samples where a running sum of f32 would not). A sample of another shape is refused.
    pub fn add(&mut self, layers: &[Dense]) -> Result<(), String> {
        if !self.has_shape_of(layers) {
            return Err("a sample of another shape than the average".into());
        }
        self.count += 1;
        let k = 1.0 / self.count as f32;
        for (m, x) in self.layers.iter_mut().zip(layers) {
            for (a, b) in m.w.iter_mut().zip(&x.w).chain(m.b.iter_mut().zip(&x.b)) {
                *a += (b - *a) * k;
            }
        }
        Ok(())
    }

    /// Whether `layers` have the average's shapes, layer by layer.
    pub fn has_shape_of(&self, layers: &[Dense]) -> bool {
        layers.len() == self.layers.len()
            && layers.iter().zip(&self.layers).all(|(a, b)| {
                (a.d_in, a.d_out, a.w.len(), a.b.len()) == (b.d_in, b.d_out, b.w.len(), b.b.len())
            })
    }
}

/// What a finished run reports.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainSummary {
    /// The configuration.
    pub config: TrainConfig,
    /// Updates done.
    pub updates: u64,
    /// Training episodes.
    pub episodes: u64,
    /// Transitions collected.
    pub transitions: u64,
    /// Wall time, s.
    pub wall_s: f64,
    /// Update at which stage 2 began.
    pub stage2_from_update: Option<u64>,
    /// The exported policy's evaluation (the best one seen; with `export_last` the last).
    pub best_eval: Option<EvalPoint>,
    /// Median time of one SAC update over the run, ms.
    pub update_ms_median: Option<f64>,
    /// Whether every loss stayed finite.
    pub losses_finite: bool,
    /// Training curve.
    pub curve: Vec<CurvePoint>,
    /// Evaluations.
    pub evals: Vec<EvalPoint>,
}

/// The burn policy as a batch policy in m/s.
pub struct BurnPolicy<'a> {
    sac: &'a mut Sac,
    scale: f32,
}

impl BatchPolicy for BurnPolicy<'_> {
    fn act_batch(&mut self, obs: &[[f32; STATE_DIM]]) -> Vec<[f32; ACTION_DIM]> {
        let x = self.sac.normalise(obs);
        self.sac
            .act(&x, true)
            .into_iter()
            .map(|a| a.map(|v| v * self.scale))
            .collect()
    }
}

/// Where a run writes: `<out>.ckpt.json` (checkpoint), `<out>.json` (summary), the ONNX at
/// `<out>` (written by the caller from [`Trainer::best_weights`]).
#[derive(Debug, Clone)]
pub struct RunPaths {
    /// Checkpoint file.
    pub checkpoint: PathBuf,
}

impl RunPaths {
    /// Paths next to the model file.
    pub fn for_model(model: &Path) -> Self {
        Self {
            checkpoint: model.with_extension("ckpt.json"),
        }
    }
}

/// The training run.
pub struct Trainer {
    /// Configuration.
    pub cfg: TrainConfig,
    params: Params,
    /// The learner.
    pub sac: Sac,
    replay: Replay,
    envs: Vec<Env>,
    /// Each environment's current observation (empty until the first step).
    obs: Vec<[f32; STATE_DIM]>,
    stage: u8,
    stage2_from_update: Option<u64>,
    episodes: u64,
    transitions: u64,
    wall_before_s: f64,
    window: VecDeque<EpisodeStats>,
    curve: Vec<CurvePoint>,
    evals: Vec<EvalPoint>,
    best: Option<(f64, u64)>,
    best_weights: Option<PolicyWeights>,
    update_ms: Vec<f32>,
    losses_finite: bool,
    last_stats: UpdateStats,
    teacher: Option<Detour>,
    /// Whether the teacher drives each environment's current episode.
    teacher_drives: Vec<bool>,
    teacher_episodes: u64,
    rng: ChaCha8Rng,
    bc_updates: u64,
    /// The teacher's labels of the states the policy met inside the coordinator.
    deploy_replay: Replay,
    deploy_rng: ChaCha8Rng,
    deploy_rollouts: u64,
    average: Option<WeightAverage>,
    /// Each environment's transitions of its current episode (kept for `failure_replays`).
    episode: Vec<Vec<Transition>>,
    failure_transitions: u64,
}

/// A teacher's velocities (m/s) in the policy's [-1, 1] action units.
fn unit_action(v_mps: [f32; ACTION_DIM], scale_mps: f32) -> [f32; ACTION_DIM] {
    v_mps.map(|x| (x / scale_mps).clamp(-1.0, 1.0))
}

/// `a` at `f = 0`, `b` at `f = 1`, linear in between (the run's schedules).
fn lerp(a: f64, b: f64, f: f64) -> f64 {
    a + f * (b - a)
}

fn stage_of(k: u8) -> RewardStage {
    if k == 1 {
        RewardStage::One
    } else {
        RewardStage::Two
    }
}

impl Trainer {
    /// A fresh run.
    pub fn new(cfg: TrainConfig, params: Params) -> Self {
        let stage = if cfg.stages >= 2 { 1 } else { 2 };
        let envs = (0..cfg.envs)
            .map(|k| {
                Env::new(
                    cfg.env.clone(),
                    params.clone(),
                    stage_of(stage),
                    cfg.seed.wrapping_mul(1_000_003).wrapping_add(k as u64),
                )
            })
            .collect();
        Self {
            sac: Sac::new(cfg.sac.clone(), cfg.seed),
            replay: Replay::prioritised(cfg.sac.replay_capacity, cfg.bc_priority),
            envs,
            obs: Vec::new(),
            stage,
            stage2_from_update: None,
            episodes: 0,
            transitions: 0,
            wall_before_s: 0.0,
            window: VecDeque::new(),
            curve: Vec::new(),
            evals: Vec::new(),
            best: None,
            best_weights: None,
            update_ms: Vec::new(),
            losses_finite: true,
            last_stats: UpdateStats::default(),
            teacher: cfg
                .teacher
                .then(|| Detour::new(cfg.detour.clone(), &params.robot)),
            teacher_drives: vec![cfg.teacher; cfg.envs],
            teacher_episodes: 0,
            rng: ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x7EAC_4E55),
            bc_updates: 0,
            deploy_replay: Replay::prioritised(cfg.deploy.capacity.max(1), cfg.bc_priority),
            deploy_rng: ChaCha8Rng::seed_from_u64(cfg.seed ^ 0xDE91_0700),
            deploy_rollouts: 0,
            average: None,
            episode: vec![Vec::new(); cfg.envs],
            failure_transitions: 0,
            cfg,
            params,
        }
    }

    /// A run resumed from a checkpoint (its configuration wins; the replay buffer refills).
    pub fn resume(ck: &Checkpoint, params: Params) -> Result<Self, String> {
        let mut t = Self::new(ck.config.clone(), params);
        let dev = t.sac.device().clone();
        let inner = t.sac.inference_device().clone();
        load_layers(t.sac.actor.layers_mut(), &ck.actor, &dev)?;
        load_layers(t.sac.critics.layers_mut(), &ck.critics, &dev)?;
        load_layers(t.sac.target.layers_mut(), &ck.target, &inner)?;
        t.sac.log_alpha = ck.log_alpha;
        t.sac.updates = ck.updates;
        t.bc_updates = ck.bc_updates;
        t.episodes = ck.episodes;
        t.transitions = ck.transitions;
        t.stage = ck.stage;
        t.stage2_from_update = ck.stage2_from_update;
        t.wall_before_s = ck.wall_s;
        t.curve = ck.curve.clone();
        t.evals = ck.evals.clone();
        t.best = ck.best;
        t.best_weights = Some(t.weights());
        // A phase that turns averaging off drops an average begun before (it would otherwise
        // become the policy at the end).
        if let Some(a) = ck
            .average
            .as_ref()
            .filter(|_| t.cfg.average_from_updates > 0)
        {
            if !a.has_shape_of(&t.actor_layers()) {
                return Err(
                    "the checkpoint's weight average has another shape than its policy".into(),
                );
            }
            t.average = Some(a.clone());
        }
        for e in t.envs.iter_mut() {
            e.set_stage(stage_of(t.stage));
            // Episodes of a resumed run come from a fresh stream.
            e.reset();
        }
        Ok(t)
    }

    /// The current deterministic policy as plain numbers, as deployed (its output scaled by
    /// `output_gain`).
    pub fn weights(&self) -> PolicyWeights {
        self.sac
            .actor
            .to_weights(&self.sac.normaliser, self.deployed_scale_mps())
    }

    /// Goes on from the policy `w` (a file `cdpr train`, `cdpr export` or `cdpr soup` wrote, as
    /// [`Trainer::weights`] gives it) instead of this run's own: its layers replace the
    /// actor's, and a weight average or best evaluation begun before is dropped (they were of
    /// the replaced policy). The critics, the log-std head and the counters stay. Refused,
    /// with nothing changed, for another normalisation, another deployed action scale (output
    /// gain) or other layers.
    pub fn set_policy(&mut self, w: &PolicyWeights) -> Result<(), String> {
        if w.normaliser != self.sac.normaliser {
            return Err("the policy has another observation normalisation".into());
        }
        if w.action_scale_mps != self.deployed_scale_mps() {
            return Err(format!(
                "the policy's action scale is {} m/s, this run deploys {} m/s (another \
                 output_gain or action_scale_factor)",
                w.action_scale_mps,
                self.deployed_scale_mps()
            ));
        }
        let device = self.sac.device.clone();
        self.sac.actor.load_policy(w, &device)?;
        self.average = None;
        self.best = None;
        self.best_weights = None;
        Ok(())
    }

    /// The norm each base's action is clamped to in the imitation's loss, in units of the
    /// action's scale (`TrainConfig::bc_clamped`).
    fn bc_clamp(&self) -> Option<f32> {
        self.cfg
            .bc_clamped
            .then(|| (1.0 / self.cfg.action_scale_factor) as f32)
    }

    /// The policy's output per unit of its tanh, m/s (`TrainConfig::action_scale_factor`).
    pub fn action_scale_mps(&self) -> f32 {
        self.scale_mps(1.0)
    }

    /// The deployed policy's output per unit of its tanh, m/s: [`Trainer::action_scale_mps`]
    /// times `TrainConfig::output_gain`.
    pub fn deployed_scale_mps(&self) -> f32 {
        self.scale_mps(self.cfg.output_gain)
    }

    /// `v_max x action_scale_factor x gain`, m/s, rounded once.
    fn scale_mps(&self, gain: f64) -> f32 {
        (self.params.robot.v_max_mps * self.cfg.action_scale_factor * gain) as f32
    }

    /// The best policy evaluated so far (or the current one).
    pub fn best_weights(&self) -> PolicyWeights {
        self.best_weights.clone().unwrap_or_else(|| self.weights())
    }

    /// The checkpoint of the run now.
    pub fn checkpoint(&self, wall_s: f64) -> Checkpoint {
        Checkpoint {
            config: self.cfg.clone(),
            actor: self.actor_layers(),
            critics: self.sac.critics.layers().into_iter().map(dense).collect(),
            target: self.sac.target.layers().into_iter().map(dense).collect(),
            log_alpha: self.sac.log_alpha,
            updates: self.sac.updates,
            bc_updates: self.bc_updates,
            episodes: self.episodes,
            transitions: self.transitions,
            stage: self.stage,
            stage2_from_update: self.stage2_from_update,
            wall_s,
            curve: self.curve.clone(),
            evals: self.evals.clone(),
            best: self.best,
            average: self.average.clone(),
        }
    }

    /// Transitions of failed policy episodes stored again so far (`failure_replays`).
    pub fn failure_transitions(&self) -> u64 {
        self.failure_transitions
    }

    /// Transitions the replay buffer holds.
    pub fn replay_len(&self) -> usize {
        self.replay.len()
    }

    /// The running mean of the policy's weights so far (`average_from_updates`).
    pub fn average(&self) -> Option<&WeightAverage> {
        self.average.as_ref()
    }

    fn actor_layers(&self) -> Vec<Dense> {
        self.sac.actor.layers().into_iter().map(dense).collect()
    }

    /// Takes the policy now into the average when a sample is due: the `k`-th (from 0) at
    /// `average_from_updates + k * average_every_updates` updates, or the first step after.
    fn maybe_average(&mut self) {
        let (from, every) = (
            self.cfg.average_from_updates,
            self.cfg.average_every_updates,
        );
        let taken = self.average.as_ref().map_or(0, |a| a.count);
        if from == 0 || self.total_updates() < from + taken * every {
            return;
        }
        let layers = self.actor_layers();
        match self.average.as_mut() {
            // The actor's shape is fixed and a resumed average was checked against it.
            Some(a) => a.add(&layers).expect("the average has the actor's shape"),
            None => self.average = Some(WeightAverage::new(layers)),
        }
    }

    /// Ends the average: the policy becomes the mean of its samples. Returns how many.
    fn take_average(&mut self) -> Result<Option<u64>, String> {
        let Some(a) = self.average.take() else {
            return Ok(None);
        };
        let dev = self.sac.device().clone();
        load_layers(self.sac.actor.layers_mut(), &a.layers, &dev)?;
        Ok(Some(a.count))
    }

    fn window_point(&self, wall_s: f64) -> CurvePoint {
        let n = self.window.len().max(1) as f64;
        CurvePoint {
            episode: self.episodes,
            updates: self.total_updates(),
            wall_s,
            stage: self.stage,
            mean_return_r2: self.window.iter().map(|e| e.ret_r2).sum::<f64>() / n,
            mean_return_stage: self.window.iter().map(|e| e.ret).sum::<f64>() / n,
            reach_rate: self.window.iter().filter(|e| e.reached()).count() as f64 / n,
            success_rate: self.window.iter().filter(|e| e.success()).count() as f64 / n,
        }
    }

    /// Evaluates the deterministic policy on the run's evaluation seeds.
    pub fn evaluate(&mut self) -> EvalReport {
        let scale = self.deployed_scale_mps();
        let mut ctrl = PolicyController {
            policy: BurnPolicy {
                sac: &mut self.sac,
                scale,
            },
            decision_periods: self.cfg.env.decision_periods,
            name: "sac".into(),
        };
        let n = self.cfg.eval_episodes;
        evaluate(
            &mut ctrl,
            &self.cfg.env,
            &self.params,
            n,
            self.cfg.eval_seed,
            n,
            |_, _| {},
        )
        .0
    }

    /// The obstacle's largest sideways offset for new training episodes now.
    pub fn curriculum_lateral_m(&self) -> f64 {
        let end = self.cfg.env.lateral_offset_m;
        if self.cfg.curriculum_updates == 0 {
            return end;
        }
        let f = (self.sac.updates as f64 / self.cfg.curriculum_updates as f64).min(1.0);
        lerp(self.cfg.curriculum_start_lateral_m, end, f)
    }

    /// Updates of both kinds (imitation and SAC).
    pub fn total_updates(&self) -> u64 {
        self.bc_updates + self.sac.updates
    }

    /// Whether the run is still imitating the teacher.
    pub fn imitating(&self) -> bool {
        self.teacher.is_some() && self.bc_updates < self.cfg.imitation_updates
    }

    /// Where the teacher's schedule stands: 0 at the end of the warm-up, 1 after
    /// `teacher_decay_updates`.
    fn teacher_progress(&self) -> f64 {
        if self.cfg.teacher_decay_updates == 0 {
            return 1.0;
        }
        (self.sac.updates as f64 / self.cfg.teacher_decay_updates as f64).min(1.0)
    }

    /// Share of new episodes the teacher drives now.
    pub fn teacher_share_now(&self) -> f64 {
        if self.teacher.is_none() {
            return 0.0;
        }
        if self.replay.len() < self.cfg.warmup_transitions {
            return 1.0;
        }
        lerp(
            self.cfg.teacher_share,
            self.cfg.teacher_share_final,
            self.teacher_progress(),
        )
    }

    /// The weight of the teacher's label of observation `o` in the behaviour-cloning loss:
    /// `over_label_weight` where the teacher passes over (else 1), times `start_label_weight`
    /// where `decision` (of a training episode; `None`: a rollout in the coordinator) is one of
    /// the first `start_label_decisions`.
    pub fn label_weight(&self, o: &[f32; STATE_DIM], decision: Option<u32>) -> f32 {
        let start = match decision {
            Some(k) if k < self.cfg.start_label_decisions => self.cfg.start_label_weight as f32,
            _ => 1.0,
        };
        start * self.over_weight(o)
    }

    fn over_weight(&self, o: &[f32; STATE_DIM]) -> f32 {
        let over = self.cfg.over_label_weight != 1.0
            && self.teacher.as_ref().is_some_and(|t| {
                t.passing_over(&OacState(std::array::from_fn(|j| f64::from(o[j]))))
            });
        if over {
            self.cfg.over_label_weight as f32
        } else {
            1.0
        }
    }

    /// The behaviour-cloning weight now.
    pub fn bc_weight_now(&self) -> f64 {
        if self.teacher.is_none() {
            return 0.0;
        }
        lerp(
            self.cfg.bc_weight,
            self.cfg.bc_weight_final,
            self.teacher_progress(),
        )
    }

    /// One step of every environment: act, store the transitions, reset finished episodes.
    fn collect(&mut self) {
        if self.obs.len() != self.envs.len() {
            self.obs = self.envs.iter_mut().map(|e| e.observe()).collect();
        }
        let x = self.sac.normalise(&self.obs);
        let scale = self.action_scale_mps();
        let warming_up = self.replay.len() < self.cfg.warmup_transitions;
        let mut actions = if warming_up && self.teacher.is_none() {
            self.sac.random_actions(self.obs.len())
        } else {
            // Imitation labels the policy's own mistakes (DAgger): its mean action.
            self.sac.act(&x, self.imitating())
        };
        // The teacher's label of every observation, in the policy's [-1, 1] units.
        let labels: Vec<Option<[f32; ACTION_DIM]>> = match self.teacher.as_mut() {
            Some(t) => t
                .act_batch(&self.obs)
                .into_iter()
                .map(|v| Some(unit_action(v, scale)))
                .collect(),
            None => vec![None; self.obs.len()],
        };
        let label_w: Vec<f32> = self
            .obs
            .iter()
            .zip(&labels)
            .zip(&self.envs)
            .map(|((o, l), env)| match l {
                Some(_) => self.label_weight(o, Some(env.decisions())),
                None => 0.0,
            })
            .collect();
        let teacher_noise = (self.cfg.teacher_noise_mps / f64::from(scale)) as f32;
        let policy_noise = if self.imitating() {
            (self.cfg.policy_noise_mps / f64::from(scale)) as f32
        } else {
            0.0
        };
        for (k, a) in actions.iter_mut().enumerate() {
            let noise = match (self.teacher_drives[k], labels[k]) {
                (true, Some(l)) => {
                    *a = l;
                    teacher_noise
                }
                _ => policy_noise,
            };
            if noise > 0.0 {
                for x in a.iter_mut() {
                    let e: f32 = self.rng.sample(StandardNormal);
                    *x = (*x + noise * e).clamp(-1.0, 1.0);
                }
            }
        }
        let share = self.teacher_share_now();
        let (k_phi, gamma) = (self.cfg.potential_per_m, f64::from(self.cfg.sac.gamma));
        let lateral = self.curriculum_lateral_m();
        for (k, env) in self.envs.iter_mut().enumerate() {
            let a = actions[k];
            let margin = self.cfg.potential_margin_m;
            let phi = -k_phi * detour_distance_m(env, margin);
            let r = env.step(&a.map(|v| v * scale));
            let phi2 = if r.outcome.terminal() {
                0.0
            } else {
                -k_phi * detour_distance_m(env, margin)
            };
            let shaped = r.reward + gamma * phi2 - phi;
            let s2 = env.observe();
            let s2n = self.sac.normaliser.apply(&s2);
            let tr = Transition {
                s: x[k],
                a,
                r: shaped as f32,
                s2: std::array::from_fn(|j| s2n[j]),
                done: if r.outcome.terminal() { 1.0 } else { 0.0 },
                teacher: labels[k].unwrap_or([0.0; ACTION_DIM]),
                teacher_w: label_w[k],
            };
            self.replay.push(&tr);
            self.transitions += 1;
            if self.cfg.failure_replays > 0 && !self.teacher_drives[k] {
                self.episode[k].push(tr);
            }
            if r.outcome.done() {
                self.episodes += 1;
                let failed = !self.teacher_drives[k] && !env.stats().success();
                let episode = std::mem::take(&mut self.episode[k]);
                if failed {
                    for _ in 0..self.cfg.failure_replays {
                        episode.iter().for_each(|t| self.replay.push(t));
                    }
                    self.failure_transitions += (episode.len() * self.cfg.failure_replays) as u64;
                }
                // The windows (stage switch, curve) measure the policy's own episodes.
                if self.teacher_drives[k] {
                    self.teacher_episodes += 1;
                } else {
                    self.window.push_back(*env.stats());
                    if self.window.len() > self.cfg.stage_window {
                        self.window.pop_front();
                    }
                }
                self.teacher_drives[k] = self.teacher.is_some() && self.rng.random_bool(share);
                env.set_lateral_offset_m(lateral);
                env.set_low_static_share(self.cfg.low_static_share);
                env.reset();
                self.obs[k] = env.observe();
            } else {
                // The next state this environment's policy sees is the one just stored.
                self.obs[k] = s2;
            }
        }
    }

    /// One rollout of the current policy inside the coordinator (`crate::deploy`); its labelled
    /// states go to the deployment buffer. Returns the log line.
    fn deploy_rollout(&mut self) -> Option<String> {
        let teacher = self.teacher.clone()?;
        let scenario = match random_scenario(&self.cfg.deploy, &self.cfg.env, &mut self.deploy_rng)
        {
            Ok(s) => s,
            Err(e) => return Some(format!("deploy rollout failed: {e}")),
        };
        let result = rollout(
            &scenario,
            self.weights(),
            teacher,
            &self.cfg.env,
            &self.cfg.deploy,
        );
        let (labels, summary) = match result {
            Ok(r) => r,
            Err(e) => return Some(format!("deploy rollout failed: {e}")),
        };
        let scale = self.action_scale_mps();
        let states: Vec<[f32; STATE_DIM]> = labels.iter().map(|(s, _)| *s).collect();
        for (s, (raw, label)) in self.sac.normalise(&states).into_iter().zip(&labels) {
            let l = unit_action(*label, scale);
            self.deploy_replay.push(&Transition {
                s,
                a: l,
                r: 0.0,
                s2: s,
                done: 1.0,
                teacher: l,
                teacher_w: self.label_weight(raw, None),
            });
        }
        self.deploy_rollouts += 1;
        let contacts: u64 = summary.collisions.values().sum();
        Some(format!(
            "deploy rollout {}: {} labelled states ({} held) | contact periods {} | goal {} | final error {:.2} m",
            self.deploy_rollouts,
            labels.len(),
            self.deploy_replay.len(),
            contacts,
            summary.reached_goal,
            summary.final_error_m
        ))
    }

    fn maybe_switch_stage(&mut self) {
        if self.stage != 1 {
            return;
        }
        let full = self.window.len() >= self.cfg.stage_window;
        let reach = self.window.iter().filter(|e| e.reached()).count() as f64
            / self.window.len().max(1) as f64;
        if (full && reach >= self.cfg.stage1_reach_rate)
            || self.sac.updates >= self.cfg.stage1_max_updates
        {
            self.stage = 2;
            self.stage2_from_update = Some(self.sac.updates);
            for e in self.envs.iter_mut() {
                e.set_stage(RewardStage::Two);
            }
            // The window now measures stage 2.
            self.window.clear();
        }
    }

    /// Runs until `max_updates`, `max_wall_s` or the success target; `log` gets each progress
    /// line; `save` gets each checkpoint and each new best policy.
    pub fn run(
        &mut self,
        mut log: impl FnMut(&str),
        mut save: impl FnMut(&Checkpoint, Option<&PolicyWeights>),
    ) -> TrainSummary {
        let start = Instant::now();
        let wall = |s: &Instant, before: f64| before + s.elapsed().as_secs_f64();
        let mut last_progress = Instant::now();
        let mut next_eval =
            (self.total_updates() / self.cfg.eval_every_updates + 1) * self.cfg.eval_every_updates;
        let mut next_ckpt = (self.total_updates() / self.cfg.checkpoint_every_updates + 1)
            * self.cfg.checkpoint_every_updates;
        let mut updates_since_log = 0u64;
        let every = self.cfg.deploy.every_updates;
        let mut next_deploy = (every > 0).then(|| (self.total_updates() / every + 1) * every);
        loop {
            let w = wall(&start, self.wall_before_s);
            if self.total_updates() >= self.cfg.max_updates || w >= self.cfg.max_wall_s {
                break;
            }
            self.collect();
            if self.imitating() {
                if self.replay.len() >= self.cfg.warmup_transitions {
                    for _ in 0..self.cfg.imitation_updates_per_step {
                        let t0 = Instant::now();
                        let from_deploy = self.deploy_replay.len() >= self.cfg.deploy.min_states
                            && self
                                .deploy_rng
                                .random_bool(self.cfg.deploy.bc_share.clamp(0.0, 1.0));
                        self.sac.bc_clamp = self.bc_clamp();
                        let replay = if from_deploy {
                            &mut self.deploy_replay
                        } else {
                            &mut self.replay
                        };
                        let bc = self.sac.bc_update(replay, self.cfg.imitation_lr);
                        self.update_ms.push(t0.elapsed().as_secs_f32() * 1e3);
                        self.losses_finite &= bc.is_finite();
                        self.last_stats.bc_loss = bc;
                        self.bc_updates += 1;
                        updates_since_log += 1;
                    }
                }
            } else if self.replay.len() >= self.cfg.warmup_transitions {
                for _ in 0..self.cfg.updates_per_step {
                    let t0 = Instant::now();
                    self.sac.bc_weight = self.bc_weight_now() as f32;
                    self.sac.bc_clamp = self.bc_clamp();
                    if let (0, Some(v)) = (self.sac.updates, self.cfg.sac_start_log_std) {
                        let dev = self.sac.device().clone();
                        self.sac
                            .actor
                            .set_constant_log_std(v as f32, &dev)
                            .expect("the actor's own head has its shape");
                    }
                    self.sac.train_actor = self.sac.updates >= self.cfg.critic_warmup_updates;
                    self.sac.actor_lr =
                        (self.cfg.sac_actor_lr > 0.0).then_some(self.cfg.sac_actor_lr);
                    let st = self.sac.update(&self.replay);
                    self.update_ms.push(t0.elapsed().as_secs_f32() * 1e3);
                    self.losses_finite &= st.finite();
                    self.last_stats = st;
                    updates_since_log += 1;
                }
            }
            self.maybe_average();
            self.maybe_switch_stage();
            if let Some(n) = next_deploy.filter(|n| self.imitating() && self.total_updates() >= *n)
            {
                next_deploy = Some(n + every);
                if let Some(line) = self.deploy_rollout() {
                    log(&line);
                }
            }
            let w = wall(&start, self.wall_before_s);
            if self.total_updates() >= next_eval {
                next_eval += self.cfg.eval_every_updates;
                let report = self.evaluate();
                let better = self.best.is_none_or(|(b, _)| report.success_rate >= b);
                // Candidates: the imitation's policies (the teacher weighs every cost) and stage
                // 2's; not stage 1's, which ignores most costs.
                let candidate = self.stage == 2 || self.imitating();
                if candidate && better {
                    self.best = Some((report.success_rate, self.total_updates()));
                    self.best_weights = Some(self.weights());
                }
                log(&format!(
                    "eval @ {} updates: success {:.3} reach {:.3} collision {:.3} overstretch {:.3} return {:.0}{}",
                    self.total_updates(),
                    report.success_rate,
                    report.reach_rate,
                    report.collision_rate,
                    report.overstretch_rate,
                    report.mean_return,
                    if candidate && better { " (best)" } else { "" }
                ));
                let done = candidate && report.success_rate >= self.cfg.stop_at_success;
                self.evals.push(EvalPoint {
                    episode: self.episodes,
                    updates: self.total_updates(),
                    wall_s: w,
                    report,
                    output_gain: self.cfg.output_gain,
                });
                let ck = self.checkpoint(w);
                save(
                    &ck,
                    if candidate && better {
                        self.best_weights.as_ref()
                    } else {
                        None
                    },
                );
                if done {
                    break;
                }
            }
            if self.total_updates() >= next_ckpt {
                next_ckpt += self.cfg.checkpoint_every_updates;
                save(&self.checkpoint(w), None);
            }
            if last_progress.elapsed().as_secs_f64() >= self.cfg.progress_every_s {
                let dt = last_progress.elapsed().as_secs_f64();
                last_progress = Instant::now();
                let p = self.window_point(w);
                self.curve.push(p);
                let st = self.last_stats;
                log(&format!(
                    "{} | episodes {} ({} by the teacher) | steps {}{} | updates {} ({:.1}/s) | return r2 {:.0} | reach {:.2} | success {:.2} | alpha {:.3} | q {:.1} | bc {:.4} | t {:.0}s",
                    if self.imitating() {
                        "imitation".to_string()
                    } else {
                        format!("stage {}", self.stage)
                    },
                    self.episodes,
                    self.teacher_episodes,
                    self.transitions,
                    if self.cfg.failure_replays > 0 {
                        format!(" ({} of failures stored again)", self.failure_transitions)
                    } else {
                        String::new()
                    },
                    self.total_updates(),
                    updates_since_log as f64 / dt,
                    p.mean_return_r2,
                    p.reach_rate,
                    p.success_rate,
                    st.alpha,
                    st.q_mean,
                    st.bc_loss,
                    w
                ));
                updates_since_log = 0;
            }
        }
        let w = wall(&start, self.wall_before_s);
        self.curve.push(self.window_point(w));
        let mut last = None;
        if self.cfg.export_last {
            // The run's last policy: the average of its samples where it keeps one.
            let averaged = match self.take_average() {
                Ok(n) => n,
                Err(e) => {
                    log(&format!("weight average not applied: {e}"));
                    None
                }
            };
            if averaged.is_some()
                || self.evals.last().is_none_or(|e| {
                    e.updates != self.total_updates() || e.output_gain != self.cfg.output_gain
                })
            {
                let report = self.evaluate();
                let what = match averaged {
                    Some(n) => format!("the average of {n} policies"),
                    None => "the last".to_string(),
                };
                log(&format!(
                    "eval @ {} updates ({what}): success {:.3} reach {:.3} collision {:.3}",
                    self.total_updates(),
                    report.success_rate,
                    report.reach_rate,
                    report.collision_rate
                ));
                self.evals.push(EvalPoint {
                    episode: self.episodes,
                    updates: self.total_updates(),
                    wall_s: w,
                    report,
                    output_gain: self.cfg.output_gain,
                });
            }
            let success = self.evals.last().map_or(0.0, |e| e.report.success_rate);
            self.best = Some((success, self.total_updates()));
            self.best_weights = Some(self.weights());
            last = self.best_weights.clone();
        }
        save(&self.checkpoint(w), last.as_ref());
        let mut ms = self.update_ms.clone();
        ms.sort_by(f32::total_cmp);
        let best_eval = self
            .best
            .and_then(|(_, u)| self.evals.iter().rev().find(|e| e.updates == u).cloned());
        TrainSummary {
            config: self.cfg.clone(),
            updates: self.total_updates(),
            episodes: self.episodes,
            transitions: self.transitions,
            wall_s: w,
            stage2_from_update: self.stage2_from_update,
            best_eval,
            update_ms_median: ms.get(ms.len() / 2).map(|v| f64::from(*v)),
            losses_finite: self.losses_finite,
            curve: self.curve.clone(),
            evals: self.evals.clone(),
        }
    }
}

/// The shaping potential's distance: from the MP to the target, horizontally, the shortest way
/// around the obstacle's disk inflated by `margin_m`, plus the height difference.
pub fn detour_distance_m(env: &Env, margin_m: f64) -> f64 {
    let mp = env.world().platform().p;
    let t = env.target();
    let o = env.obstacle();
    let r = o.radius_m() + margin_m;
    geodesic_around_disk(mp.truncate(), t.truncate(), o.p.truncate(), r) + (t.z - mp.z).abs()
}

/// Length of the shortest path from `p` to `t` that stays outside the disk of centre `c` and
/// radius `r` (shrunk so that `t` lies outside it; a `p` inside first goes radially out).
pub fn geodesic_around_disk(p: glam::DVec2, t: glam::DVec2, c: glam::DVec2, r: f64) -> f64 {
    let r = r.min(0.999 * (t - c).length());
    if r <= 1e-9 {
        return (t - p).length();
    }
    let mut dp = (p - c).length();
    let mut p = p;
    let mut inside = 0.0;
    if dp < r {
        let dir = if dp > 1e-12 {
            (p - c) / dp
        } else {
            (t - c).normalize()
        };
        inside = r - dp;
        p = c + dir * r;
        dp = r;
    }
    if cdpr_sim::geometry::point_segment_distance_2d(c, p, t) >= r * (1.0 - 1e-9) {
        return inside + (t - p).length();
    }
    let dt = (t - c).length();
    let (tp, tt) = (
        (dp * dp - r * r).max(0.0).sqrt(),
        (dt * dt - r * r).max(0.0).sqrt(),
    );
    let theta = (p - c).angle_to(t - c).abs();
    let arc =
        (theta - (r / dp).clamp(-1.0, 1.0).acos() - (r / dt).clamp(-1.0, 1.0).acos()).max(0.0);
    inside + tp + tt + r * arc
}

fn load_layers(
    layers: Vec<&mut burn::nn::Linear>,
    numbers: &[Dense],
    device: &burn::tensor::Device,
) -> Result<(), String> {
    if layers.len() != numbers.len() {
        return Err(format!(
            "checkpoint has {} layers, the network {}",
            numbers.len(),
            layers.len()
        ));
    }
    for (l, d) in layers.into_iter().zip(numbers) {
        load_dense(l, d, device)?;
    }
    Ok(())
}
