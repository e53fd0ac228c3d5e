//! A training run's settings, grouped by concern: the schedule, the reward shaping, the
//! curriculum, the imitation of the teacher, SAC's fine-tuning of an imitated policy, weight
//! averaging, the policy's output, the episodes, the learner and the rollouts inside the
//! coordinator.
//!
//! Files name the groups as tables (`[schedule]`, `[imitation]`, ...). Files written before
//! the groups existed, with every setting at the top level, load as they are: [`legacy`]
//! moves each old key into its group (checkpoints, model records and ONNX metadata keep old
//! runs readable).

pub mod legacy;

use cdpr_proto::error::{ConfigError, check_non_negative, check_positive, check_range};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::deploy::DeployConfig;
use crate::env::EnvConfig;
use crate::priority::PriorityConfig;
use crate::sac::SacConfig;

/// Everything a training run is made of. Serialised into the checkpoint, the model's JSON and
/// the ONNX metadata.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(remote = "Self", default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Seed of the networks, the exploration and the training episodes.
    pub seed: u64,
    /// 2: stage 1 on r1 then stage 2 on r2; 1: r2 only (the reference).
    pub stages: u8,
    /// When the run steps, updates, evaluates, checkpoints and stops.
    pub schedule: Schedule,
    /// Potential-based reward shaping (the rewards themselves are eq. 18-19).
    pub shaping: Shaping,
    /// How the training episodes differ from the evaluation's while the run goes on.
    pub curriculum: Curriculum,
    /// The teacher (the scripted detour planner), its demonstrations and labels, and the
    /// behaviour cloning of them (DAgger).
    pub imitation: Imitation,
    /// SAC after an imitation: how its first updates treat the imitated policy.
    pub finetune: Finetune,
    /// Iterate averaging of the policy's weights at the end of a run.
    pub averaging: Averaging,
    /// The policy's output range and the gain it is deployed with.
    pub output: PolicyOutput,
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
            schedule: Schedule::default(),
            shaping: Shaping::default(),
            curriculum: Curriculum::default(),
            imitation: Imitation::default(),
            finetune: Finetune::default(),
            averaging: Averaging::default(),
            output: PolicyOutput::default(),
            env: EnvConfig::default(),
            sac: SacConfig::default(),
            deploy: DeployConfig::default(),
        }
    }
}

impl Serialize for TrainConfig {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        TrainConfig::serialize(self, s)
    }
}

impl<'de> Deserialize<'de> for TrainConfig {
    /// The grouped form, or the flat form of older files ([`legacy::group`]).
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let mut v = serde_json::Value::deserialize(d)?;
        legacy::group(&mut v).map_err(serde::de::Error::custom)?;
        TrainConfig::deserialize(v).map_err(serde::de::Error::custom)
    }
}

/// When the run steps, updates, evaluates, checkpoints and stops.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Schedule {
    /// Environments stepped together.
    pub envs: usize,
    /// Transitions of uniformly random actions before learning starts.
    pub warmup_transitions: usize,
    /// Gradient updates per step of all environments (update-to-data ratio = this / `envs`).
    pub updates_per_step: usize,
    /// Decisions summed into one stored transition before the critics bootstrap (n-step
    /// returns, as in Rainbow and D4PG; an off-policy bias that SAC practice accepts for small
    /// n): the reward of the target distance reaches the critics n times sooner. 1: one-step
    /// SAC.
    pub n_step: usize,
    /// Stop after this many updates.
    pub max_updates: u64,
    /// Stop after this much wall time, s.
    pub max_wall_s: f64,
    /// Stop after this many training episodes (the paper's budget is counted in episodes,
    /// Fig. 7). 0: no limit.
    pub max_episodes: u64,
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
    /// Export the run's last policy (evaluated once more at the end if need be) instead of
    /// its best evaluation's: the 200-episode evaluation cannot rank policies a few episodes
    /// in a thousand apart, and a run that anneals the learning rate ends with its best.
    pub export_last: bool,
}

impl Default for Schedule {
    fn default() -> Self {
        Self {
            envs: 8,
            warmup_transitions: 5_000,
            updates_per_step: 2,
            n_step: 1,
            max_updates: 230_000,
            max_wall_s: 2_400.0,
            max_episodes: 0,
            stage1_reach_rate: 0.8,
            stage_window: 100,
            stage1_max_updates: 40_000,
            eval_every_updates: 10_000,
            eval_episodes: 200,
            eval_seed: 7_000_001,
            stop_at_success: 1.01,
            checkpoint_every_updates: 5_000,
            progress_every_s: 10.0,
            export_last: false,
        }
    }
}

/// Potential-based reward shaping (the rewards themselves are eq. 18-19).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Shaping {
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
}

impl Default for Shaping {
    fn default() -> Self {
        Self {
            potential_per_m: 1000.0,
            potential_margin_m: 0.45,
        }
    }
}

/// How the training episodes differ from the evaluation's while the run goes on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Curriculum {
    /// Curriculum over the obstacle's sideways offset: training episodes start with obstacles up
    /// to `curriculum_start_lateral_m` off the path and narrow linearly to `env.lateral_offset_m`
    /// over this many updates (0: off). Evaluations always use `env` as it is.
    pub updates: u64,
    /// The curriculum's initial largest offset, m.
    pub start_lateral_m: f64,
    /// Share of the training episodes drawn with a low obstacle standing still from the start
    /// (`Env::set_low_static_share`): more episodes of passing over where the choice of
    /// `env.over` is on (they are 6-7% of the paper's distribution). Evaluations always use
    /// `env` as it is. 0: off.
    pub low_static_share: f64,
}

impl Default for Curriculum {
    fn default() -> Self {
        Self {
            updates: 0,
            start_lateral_m: 3.0,
            low_static_share: 0.0,
        }
    }
}

/// The teacher (the scripted detour planner), its demonstrations and labels, and the
/// behaviour cloning of them (DAgger).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Imitation {
    /// Learn with a teacher, the scripted detour planner (`cdpr_teacher`): it drives
    /// the warm-up episodes (instead of random actions) and a share of the later ones, and it
    /// labels every stored state with its action for the behaviour-cloning term of the policy
    /// loss ([`crate::sac::Sac::bc_weight`]). The critics learn from every transition, the
    /// teacher's and the policy's alike, on the stage's reward.
    pub teacher: bool,
    /// The teacher's settings.
    pub detour: cdpr_teacher::DetourConfig,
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
    pub updates: u64,
    /// Behaviour-cloning updates per step of all environments during imitation.
    pub updates_per_step: usize,
    /// Adam learning rate of the imitation updates.
    pub lr: f64,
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
    /// A training episode the policy drove (not the teacher) that fails (a contact, a timeout,
    /// a stretched cable) has its transitions stored this many times more: the states where the
    /// policy goes wrong, a percent or two of its episodes, weigh that much more in the
    /// behaviour cloning (and the critics' minibatches) than the states it already handles. 0:
    /// each transition once.
    pub failure_replays: usize,
    /// Weight of the behaviour-cloning term at the start.
    pub bc_weight: f64,
    /// Its weight after `teacher_decay_updates` (linear in between).
    pub bc_weight_final: f64,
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
}

impl Default for Imitation {
    fn default() -> Self {
        Self {
            teacher: true,
            detour: cdpr_teacher::DetourConfig::default(),
            teacher_share: 0.5,
            teacher_share_final: 0.1,
            teacher_decay_updates: 30_000,
            updates: 200_000,
            updates_per_step: 4,
            lr: 1e-3,
            teacher_noise_mps: 0.0,
            policy_noise_mps: 0.0,
            over_label_weight: 1.0,
            start_label_weight: 1.0,
            start_label_decisions: 10,
            failure_replays: 0,
            bc_weight: 10.0,
            bc_weight_final: 2.0,
            bc_clamped: false,
            bc_priority: PriorityConfig::default(),
        }
    }
}

/// SAC after an imitation: how its first updates treat the imitated policy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Finetune {
    /// SAC after an imitation: its first this many updates train the critics (and their
    /// targets) alone, the policy and the temperature held, so that fresh critics first learn
    /// the imitated policy's values before their gradient moves it (a critic warm-up, as in
    /// the fine-tuning of pretrained policies). 0: none.
    pub critic_warmup_updates: u64,
    /// The policy's Adam learning rate in SAC's updates (0: `sac.lr`): a policy annealed to a
    /// small imitation learning rate is fine-tuned at a rate near that one rather than jolted
    /// at 3e-4.
    pub actor_lr: f64,
    /// At the first SAC update the policy's log-std head becomes this constant (then trained
    /// as usual), where the imitation left it untrained (`Actor::set_constant_log_std`); e.g. -3:
    /// a standard deviation of 0.05 before the tanh, 0.01 m/s. None: as it is.
    pub start_log_std: Option<f64>,
}

impl Default for Finetune {
    fn default() -> Self {
        Self {
            critic_warmup_updates: 0,
            actor_lr: 0.0,
            start_log_std: None,
        }
    }
}

/// Iterate averaging of the policy's weights at the end of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Averaging {
    /// Iterate averaging (Polyak and Juditsky 1992; "stochastic weight averaging", Izmailov et
    /// al. 2018): from this many updates (of both kinds) on, the run keeps the running mean of
    /// the policy's weights, sampled every `average_every_updates`, and ends with that mean as
    /// its policy, evaluated and exported (needs `export_last`). At a small constant learning
    /// rate consecutive policies differ by minibatch noise a few episodes in a thousand wide;
    /// their mean sits nearer the middle of that spread. 0: off.
    pub from_updates: u64,
    /// Updates between two policies taken into the average.
    pub every_updates: u64,
}

impl Default for Averaging {
    fn default() -> Self {
        Self {
            from_updates: 0,
            every_updates: 1_000,
        }
    }
}

/// The policy's output range and the gain it is deployed with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PolicyOutput {
    /// The policy's tanh range, as a multiple of the bases' speed limit: its output is
    /// `action_scale_factor x v_max x tanh(mean)` per component, and each base's velocity is
    /// then clamped to `v_max` (in the environment, the coordinator and the agents alike). At 1
    /// a full-speed label along an axis sits at the tanh's asymptote, where the squared error's
    /// gradient vanishes; at 1.25 the same label needs a tanh of 0.8 (it did not help:
    /// docs/LEARNING.md, "What we tried"; the default stays 1).
    pub action_scale_factor: f64,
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
}

impl Default for PolicyOutput {
    fn default() -> Self {
        Self {
            action_scale_factor: 1.0,
            output_gain: 1.0,
        }
    }
}

impl TrainConfig {
    /// Refuses settings that would make the imitation meaningless (a negative or non-finite
    /// label weight or teacher noise) and an invalid rollout configuration, naming the field.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let im = &self.imitation;
        check_range("schedule.n_step", self.schedule.n_step as f64, 1.0, 20.0)?;
        check_positive("imitation.over_label_weight", im.over_label_weight)?;
        check_range(
            "curriculum.low_static_share",
            self.curriculum.low_static_share,
            0.0,
            1.0,
        )?;
        check_positive("imitation.start_label_weight", im.start_label_weight)?;
        check_non_negative("imitation.teacher_noise_mps", im.teacher_noise_mps)?;
        check_non_negative("imitation.policy_noise_mps", im.policy_noise_mps)?;
        check_non_negative("finetune.actor_lr", self.finetune.actor_lr)?;
        check_range(
            "output.action_scale_factor",
            self.output.action_scale_factor,
            1.0,
            2.0,
        )?;
        check_range(
            "imitation.bc_priority.alpha",
            im.bc_priority.alpha,
            0.0,
            2.0,
        )?;
        check_range("imitation.bc_priority.beta", im.bc_priority.beta, 0.0, 1.0)?;
        check_positive("imitation.bc_priority.eps", im.bc_priority.eps)?;
        check_range("output.output_gain", self.output.output_gain, 0.8, 1.25)?;
        check_range(
            "env.obstacle_lead_s",
            self.env.obstacle_lead_s,
            0.0,
            cdpr_oac::lead::MAX_LEAD_S,
        )?;
        if let Some(v) = self.finetune.start_log_std {
            check_range("finetune.start_log_std", v, -20.0, 2.0)?;
        }
        if let Some(over) = &self.env.over {
            over.validate().map_err(|e| match e {
                ConfigError::Invalid {
                    field,
                    value,
                    reason,
                } => ConfigError::Invalid {
                    field: format!("env.{field}"),
                    value,
                    reason,
                },
                other => other,
            })?;
        }
        if self.averaging.from_updates > 0 {
            if !self.schedule.export_last {
                return Err(ConfigError::Invalid {
                    field: "averaging.from_updates".into(),
                    value: self.averaging.from_updates.to_string(),
                    reason: "the average is the run's last policy: set schedule.export_last = true"
                        .into(),
                });
            }
            check_positive(
                "averaging.every_updates",
                self.averaging.every_updates as f64,
            )?;
        }
        self.deploy.validate()
    }

    /// A resumed run's next phase: takes from `next` (what a `--config` file sets when it
    /// resumes a checkpoint) what a phase may change: the imitation (the teacher's settings,
    /// the updates, learning rate, label weights, noise and behaviour cloning), SAC's
    /// fine-tuning, averaging, the policy's output, the rollouts, the curriculum's low standing
    /// obstacles, `schedule.export_last`, and what the policy sees of the obstacle
    /// (`env.obstacle_lead_s`, `env.over`); the rest (networks, episodes, seed, schedule) stays
    /// as trained. Returns whether the teacher, the lead, the choice or the output gain changed
    /// (the best evaluation then imitated another teacher, saw other states, or was of another
    /// deployed policy).
    pub fn take_phase(&mut self, next: &TrainConfig) -> bool {
        let changed = self.imitation.detour != next.imitation.detour
            || self.output.output_gain != next.output.output_gain
            || self.env.obstacle_lead_s != next.env.obstacle_lead_s
            || self.env.over != next.env.over;
        // What the policy sees of the obstacle and of the choice of passing over (the
        // episodes themselves stay the run's).
        self.env.obstacle_lead_s = next.env.obstacle_lead_s;
        self.env.over = next.env.over.clone();
        // The imitation's settings, but for the teacher being on and its schedule (its share of
        // the episodes and its decay), which stay as the run began.
        let kept = std::mem::replace(&mut self.imitation, next.imitation.clone());
        self.imitation.teacher = kept.teacher;
        self.imitation.teacher_share = kept.teacher_share;
        self.imitation.teacher_share_final = kept.teacher_share_final;
        self.imitation.teacher_decay_updates = kept.teacher_decay_updates;
        self.imitation.updates_per_step = kept.updates_per_step;
        self.curriculum.low_static_share = next.curriculum.low_static_share;
        self.schedule.export_last = next.schedule.export_last;
        self.averaging = next.averaging.clone();
        self.finetune = next.finetune.clone();
        self.output = next.output.clone();
        self.deploy = next.deploy.clone();
        changed
    }
}
