//! The training loop: several environments stepped together, SAC updates at a fixed ratio,
//! the two-stage reward shaping of Section IV-C (stage 1 on r1 until the MP reaches its
//! targets, then r2) or the one-stage reference (r2 only), periodic evaluation on fixed seeds,
//! checkpoints that survive an interrupted run, and a progress line.
//!
//! [`Trainer`] holds the run; [`collect`] steps the environments and the rollouts inside the
//! coordinator (the experience), [`schedule`] runs the loop (updates, evaluations, checkpoints,
//! the end of the run).

use std::collections::VecDeque;
use std::time::Instant;

use cdpr_oac::{ACTION_DIM, RewardStage, STATE_DIM};
use cdpr_policy::{Dense, PolicyWeights};
use cdpr_proto::params::Params;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::averaging::{Averager, WeightAverage};
use crate::config::TrainConfig;
use crate::demonstrator::{Demonstrator, lerp, unit_action};
use crate::deploy::{rollout, rollout_scenario};
use crate::env::{Env, EpisodeStats};
use crate::error::TrainError;
use crate::eval::{BatchPolicy, EvalReport, PolicyController, evaluate};
use crate::nets::{dense, load_dense};
use crate::record::{Checkpoint, CurvePoint, EvalPoint, TimeSplit, TrainSummary};
use crate::sac::{Replay, Sac, Transition, UpdateStats};

mod collect;
mod schedule;

pub use collect::detour_distance_m;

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
    /// The teacher and its schedule, if the run imitates one.
    teacher: Option<Demonstrator>,
    rng: ChaCha8Rng,
    bc_updates: u64,
    /// The teacher's labels of the states the policy met inside the coordinator.
    deploy_replay: Replay,
    deploy_rng: ChaCha8Rng,
    deploy_rollouts: u64,
    averager: Averager,
    /// Each environment's transitions of its current episode (kept for `failure_replays`).
    episode: Vec<Vec<Transition>>,
    failure_transitions: u64,
    /// Each environment's one-step transitions not yet folded into an n-step one
    /// (`schedule.n_step`).
    pending: Vec<VecDeque<Transition>>,
    /// Where this invocation's time went.
    time: TimeSplit,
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
        let envs = (0..cfg.schedule.envs)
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
            replay: Replay::prioritised(cfg.sac.replay_capacity, cfg.imitation.bc_priority),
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
            teacher: Demonstrator::new(&cfg.imitation, &params.robot, cfg.schedule.envs),
            rng: ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x7EAC_4E55),
            bc_updates: 0,
            deploy_replay: Replay::prioritised(
                cfg.deploy.capacity.max(1),
                cfg.imitation.bc_priority,
            ),
            deploy_rng: ChaCha8Rng::seed_from_u64(cfg.seed ^ 0xDE91_0700),
            deploy_rollouts: 0,
            averager: Averager::new(cfg.averaging.clone()),
            episode: vec![Vec::new(); cfg.schedule.envs],
            failure_transitions: 0,
            pending: vec![VecDeque::new(); cfg.schedule.envs],
            time: TimeSplit::default(),
            cfg,
            params,
        }
    }

    /// A run resumed from a checkpoint (its configuration wins; the replay buffer refills).
    pub fn resume(ck: &Checkpoint, params: Params) -> Result<Self, TrainError> {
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
        t.averager = Averager::resume(
            t.cfg.averaging.clone(),
            ck.average.as_ref(),
            &t.actor_layers(),
        )?;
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
    pub fn set_policy(&mut self, w: &PolicyWeights) -> Result<(), TrainError> {
        if w.normaliser != self.sac.normaliser {
            return Err(TrainError::Normalisation);
        }
        if w.action_scale_mps != self.deployed_scale_mps() {
            return Err(TrainError::ActionScale {
                policy_mps: w.action_scale_mps,
                run_mps: self.deployed_scale_mps(),
            });
        }
        let device = self.sac.device.clone();
        self.sac.actor.load_policy(w, &device)?;
        self.averager.clear();
        self.best = None;
        self.best_weights = None;
        Ok(())
    }

    /// The norm each base's action is clamped to in the imitation's loss, in units of the
    /// action's scale (`imitation.bc_clamped`).
    fn bc_clamp(&self) -> Option<f32> {
        self.cfg
            .imitation
            .bc_clamped
            .then(|| (1.0 / self.cfg.output.action_scale_factor) as f32)
    }

    /// The policy's output per unit of its tanh, m/s (`output.action_scale_factor`).
    pub fn action_scale_mps(&self) -> f32 {
        self.scale_mps(1.0)
    }

    /// The deployed policy's output per unit of its tanh, m/s: [`Trainer::action_scale_mps`]
    /// times `TrainConfig::output_gain`.
    pub fn deployed_scale_mps(&self) -> f32 {
        self.scale_mps(self.cfg.output.output_gain)
    }

    /// `v_max x action_scale_factor x gain`, m/s, rounded once.
    fn scale_mps(&self, gain: f64) -> f32 {
        (self.params.robot.v_max_mps * self.cfg.output.action_scale_factor * gain) as f32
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
            average: self.averager.average().cloned(),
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

    /// The running mean of the policy's weights so far (`averaging.from_updates`).
    pub fn average(&self) -> Option<&WeightAverage> {
        self.averager.average()
    }

    fn actor_layers(&self) -> Vec<Dense> {
        self.sac.actor.layers().into_iter().map(dense).collect()
    }

    /// Takes the policy now into the average when a sample is due ([`Averager::maybe_sample`]).
    fn maybe_average(&mut self) {
        let total = self.total_updates();
        let sac = &self.sac;
        self.averager.maybe_sample(total, || {
            sac.actor.layers().into_iter().map(dense).collect()
        });
    }

    /// Ends the average: the policy becomes the mean of its samples. Returns how many.
    fn take_average(&mut self) -> Result<Option<u64>, TrainError> {
        let Some(a) = self.averager.take() else {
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
        let n = self.cfg.schedule.eval_episodes;
        evaluate(
            &mut ctrl,
            &self.cfg.env,
            &self.params,
            n,
            self.cfg.schedule.eval_seed,
            n,
            |_, _| {},
        )
        .0
    }

    /// The obstacle's largest sideways offset for new training episodes now.
    pub fn curriculum_lateral_m(&self) -> f64 {
        let end = self.cfg.env.lateral_offset_m;
        if self.cfg.curriculum.updates == 0 {
            return end;
        }
        let f = (self.sac.updates as f64 / self.cfg.curriculum.updates as f64).min(1.0);
        lerp(self.cfg.curriculum.start_lateral_m, end, f)
    }

    /// Updates of both kinds (imitation and SAC).
    pub fn total_updates(&self) -> u64 {
        self.bc_updates + self.sac.updates
    }

    /// Whether the run is still imitating the teacher.
    pub fn imitating(&self) -> bool {
        self.teacher.is_some() && self.bc_updates < self.cfg.imitation.updates
    }

    /// Share of new episodes the teacher drives now (0 without one).
    pub fn teacher_share_now(&self) -> f64 {
        let warming_up = self.replay.len() < self.cfg.schedule.warmup_transitions;
        self.teacher
            .as_ref()
            .map_or(0.0, |t| t.share_now(warming_up, self.sac.updates))
    }

    /// The weight of the teacher's label of observation `o` in the behaviour-cloning loss
    /// ([`Demonstrator::label_weight`]; 1 without a teacher).
    pub fn label_weight(&self, o: &[f32; STATE_DIM], decision: Option<u32>) -> f32 {
        self.teacher
            .as_ref()
            .map_or(1.0, |t| t.label_weight(o, decision))
    }

    /// The behaviour-cloning weight now (0 without a teacher).
    pub fn bc_weight_now(&self) -> f64 {
        self.teacher
            .as_ref()
            .map_or(0.0, |t| t.bc_weight_now(self.sac.updates))
    }

    /// Whether the teacher drives environment `k`'s current episode.
    fn teacher_drives(&self, k: usize) -> bool {
        self.teacher.as_ref().is_some_and(|t| t.drives(k))
    }
}

fn load_layers(
    layers: Vec<&mut burn::nn::Linear>,
    numbers: &[Dense],
    device: &burn::tensor::Device,
) -> Result<(), TrainError> {
    if layers.len() != numbers.len() {
        return Err(TrainError::LayerCount {
            found: numbers.len(),
            expected: layers.len(),
        });
    }
    for (l, d) in layers.into_iter().zip(numbers) {
        load_dense(l, d, device)?;
    }
    Ok(())
}
