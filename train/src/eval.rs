//! Evaluation: N seeded episodes from the training distribution, the same episodes for every
//! controller (episode `k` of seed `S` is drawn from [`crate::env::episode_seed`]`(S, k)`).
//!
//! The learned policy acts every `decision_periods` control periods, as it was trained; the
//! classical controllers (TTC, APF) act every period, as they were designed to. Both see the
//! same layouts, noise model, latency and base lag.

use crate::error::TrainError;
use std::time::Instant;

use cdpr_coordinator::avoidance::{Apf, ApfConfig, AvoidanceController, to_action};
use cdpr_coordinator::ttc::{Ttc, TtcConfig};
use cdpr_oac::{ACTION_DIM, OacState, RewardStage, STATE_DIM};
use cdpr_proto::params::Params;
use cdpr_teacher::{Detour, DetourConfig};
use serde::{Deserialize, Serialize};

use crate::env::{Env, EnvConfig, EpisodeStats, Outcome, episode_seed};

/// A controller driving a batch of evaluation episodes.
pub trait BatchController {
    /// Name in reports (`sac`, `apf`, `ttc`).
    fn name(&self) -> String;
    /// Control periods per decision; `None`: one (classical controllers).
    fn decision_periods(&self) -> Option<u32>;
    /// New episodes in `n` environments.
    fn begin(&mut self, n: usize);
    /// Velocities (m/s) for the environments `idx` (their observations `obs`, raw metres).
    fn act(
        &mut self,
        idx: &[usize],
        envs: &[Env],
        obs: &[[f32; STATE_DIM]],
    ) -> Vec<[f32; ACTION_DIM]>;
}

/// A policy from raw states to m/s, evaluated one batch at a time (the burn network during
/// training, tract behind the ONNX file).
pub trait BatchPolicy {
    /// Actions (m/s) for raw states.
    fn act_batch(&mut self, obs: &[[f32; STATE_DIM]]) -> Vec<[f32; ACTION_DIM]>;
}

/// The exported policy run by tract, as on the robot. A failed inference (a bug in a checked
/// model) stops the bases for that decision rather than guessing.
impl BatchPolicy for cdpr_policy::SacPolicy {
    fn act_batch(&mut self, obs: &[[f32; STATE_DIM]]) -> Vec<[f32; ACTION_DIM]> {
        cdpr_policy::SacPolicy::act_batch(self, obs)
            .unwrap_or_else(|_| vec![[0.0; ACTION_DIM]; obs.len()])
    }
}

/// The environment configuration a model was trained with (from its metadata): the episodes
/// `cdpr eval` draws for it. A file without a training configuration (not one `cdpr train`
/// wrote) gets the defaults; one whose configuration does not parse is refused, rather than
/// evaluated on episodes it was not trained for.
pub fn env_config_of(policy: &cdpr_policy::SacPolicy) -> Result<EnvConfig, TrainError> {
    match policy.training_config() {
        None => Ok(EnvConfig::default()),
        Some(j) => serde_json::from_str::<crate::config::TrainConfig>(j)
            .map(|c| c.env)
            .map_err(TrainError::TrainingConfig),
    }
}

/// The learned policy as an evaluation controller.
pub struct PolicyController<P> {
    /// The policy.
    pub policy: P,
    /// Its decision period, control periods.
    pub decision_periods: u32,
    /// Name in reports.
    pub name: String,
}

impl<P: BatchPolicy> BatchController for PolicyController<P> {
    fn name(&self) -> String {
        self.name.clone()
    }
    fn decision_periods(&self) -> Option<u32> {
        Some(self.decision_periods)
    }
    fn begin(&mut self, _n: usize) {}
    fn act(
        &mut self,
        _idx: &[usize],
        _envs: &[Env],
        obs: &[[f32; STATE_DIM]],
    ) -> Vec<[f32; ACTION_DIM]> {
        self.policy.act_batch(obs)
    }
}

/// The artificial potential field, one per environment.
pub struct ApfController {
    params: Params,
    apfs: Vec<Apf>,
}

impl ApfController {
    /// With the default APF gains.
    pub fn new(params: &Params) -> Self {
        Self {
            params: params.clone(),
            apfs: Vec::new(),
        }
    }
}

fn state_of(obs: &[f32; STATE_DIM]) -> OacState {
    OacState(std::array::from_fn(|k| f64::from(obs[k])))
}

fn to_f32(v: &[glam::DVec2; 4]) -> [f32; ACTION_DIM] {
    to_action(v).map(|x| x as f32)
}

impl BatchController for ApfController {
    fn name(&self) -> String {
        "apf".into()
    }
    fn decision_periods(&self) -> Option<u32> {
        None
    }
    fn begin(&mut self, n: usize) {
        self.apfs = (0..n)
            .map(|_| Apf::new(ApfConfig::default(), &self.params.robot))
            .collect();
    }
    fn act(
        &mut self,
        idx: &[usize],
        _envs: &[Env],
        obs: &[[f32; STATE_DIM]],
    ) -> Vec<[f32; ACTION_DIM]> {
        idx.iter()
            .zip(obs)
            .map(|(&i, o)| to_f32(&self.apfs[i].act(&state_of(o))))
            .collect()
    }
}

/// The scripted detour planner (the teacher of training) is a policy of the state too.
impl BatchPolicy for Detour {
    fn act_batch(&mut self, obs: &[[f32; STATE_DIM]]) -> Vec<[f32; ACTION_DIM]> {
        obs.iter()
            .map(|o| to_f32(&self.velocities(&state_of(o))))
            .collect()
    }
}

/// The detour planner with its default settings as an evaluation controller, deciding every
/// `decision_periods` control periods like the policy it teaches.
pub fn detour_controller(
    params: &Params,
    config: DetourConfig,
    decision_periods: u32,
) -> PolicyController<Detour> {
    PolicyController {
        policy: Detour::new(config, &params.robot),
        decision_periods,
        name: "detour".into(),
    }
}

/// One decision of the teacher along its own episode: the observation it saw, its velocities
/// (m/s) and whether it was passing over.
#[derive(Debug, Clone, Copy)]
pub struct TeacherStep {
    /// The noisy observation, as every controller sees it.
    pub obs: [f32; STATE_DIM],
    /// The teacher's velocities, m/s.
    pub label: [f32; ACTION_DIM],
    /// Whether the teacher was passing over the obstacle (else going round).
    pub passing_over: bool,
}

impl TeacherStep {
    /// The mean over the eight components of the squared difference between `action` (m/s)
    /// and the teacher's label, (m/s)^2.
    pub fn sq_error(&self, action: &[f32; ACTION_DIM]) -> f32 {
        action
            .iter()
            .zip(&self.label)
            .map(|(a, l)| (a - l).powi(2))
            .sum::<f32>()
            / ACTION_DIM as f32
    }
}

/// The decisions of `teacher` driving episodes `0..n` of `seed` on `cfg`, each calling
/// `each(k, step)` (for diagnostics: how far a policy is from its teacher, cloning datasets).
pub fn teacher_episodes(
    teacher: &Detour,
    cfg: &EnvConfig,
    params: &Params,
    seed: u64,
    n: u64,
    mut each: impl FnMut(u64, &TeacherStep),
) {
    let driven = labelled_episodes(teacher, cfg, params, seed, n, |k, step| {
        each(k, step);
        Ok::<_, std::convert::Infallible>(step.label)
    });
    let Ok(()) = driven;
}

/// Episodes `0..n` of `seed` on `cfg` with `teacher` labelling every decision: `drive(k, step)`
/// returns the velocities applied (m/s; the teacher's label, or a policy's action to see how
/// far it is from its teacher in the states it reaches itself). Stops at `drive`'s first error.
pub fn labelled_episodes<E>(
    teacher: &Detour,
    cfg: &EnvConfig,
    params: &Params,
    seed: u64,
    n: u64,
    mut drive: impl FnMut(u64, &TeacherStep) -> Result<[f32; ACTION_DIM], E>,
) -> Result<(), E> {
    for k in 0..n {
        let mut env = Env::new(
            cfg.clone(),
            params.clone(),
            RewardStage::Two,
            episode_seed(seed, k),
        );
        loop {
            let obs = env.observe();
            let state = OacState(std::array::from_fn(|j| f64::from(obs[j])));
            let step = TeacherStep {
                obs,
                label: to_action(&teacher.velocities(&state)).map(|x| x as f32),
                passing_over: teacher.passing_over(&state),
            };
            let action = drive(k, &step)?;
            if env.step(&action).outcome.done() {
                break;
            }
        }
    }
    Ok(())
}

/// The tracking controller alone, steering the MP straight at the target.
pub struct TtcController {
    params: Params,
    ttcs: Vec<Ttc>,
}

impl TtcController {
    /// With the default TTC settings.
    pub fn new(params: &Params) -> Self {
        Self {
            params: params.clone(),
            ttcs: Vec::new(),
        }
    }
}

impl BatchController for TtcController {
    fn name(&self) -> String {
        "ttc".into()
    }
    fn decision_periods(&self) -> Option<u32> {
        None
    }
    fn begin(&mut self, n: usize) {
        self.ttcs = (0..n)
            .map(|_| Ttc::new(&self.params.ttc, &self.params.robot, TtcConfig::default()))
            .collect();
    }
    fn act(
        &mut self,
        idx: &[usize],
        envs: &[Env],
        _obs: &[[f32; STATE_DIM]],
    ) -> Vec<[f32; ACTION_DIM]> {
        idx.iter()
            .map(|&i| {
                let snap = envs[i].world().snapshot();
                let out = self.ttcs[i].step(envs[i].target(), &snap.bases, snap.mp);
                to_f32(&out.v_mps)
            })
            .collect()
    }
}

/// The figures `cdpr eval` writes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    /// Controller name.
    pub controller: String,
    /// Episodes run.
    pub episodes: usize,
    /// Seed of the episodes.
    pub seed: u64,
    /// Reached the target within 5 cm and no collision of any kind.
    pub success_rate: f64,
    /// Episodes with a contact of any kind.
    pub collision_rate: f64,
    /// Episodes in which the MP reached the target.
    pub reach_rate: f64,
    /// Mean accumulated r2 (eq. 19, Table I's units, summed per control period whatever the
    /// decision period).
    pub mean_return: f64,
    /// Episodes ended by overstretched cables.
    pub overstretch_rate: f64,
    /// Episodes in which the MP passed over the obstacle (its track crossed the footprint).
    #[serde(default)]
    pub passed_over_rate: f64,
    /// Episodes whose obstacle the choice of passing over ([`crate::env::EnvConfig::over`])
    /// chose to pass over (0 without it).
    #[serde(default)]
    pub over_chosen_rate: f64,
    /// Episodes with a contact of each kind (mp_obstacle, mb_obstacle, mb_mb, mp_mb,
    /// cable_obstacle).
    pub collision_rate_by_kind: [f64; 5],
    /// Mean time to reach over the reached episodes, s (none reached: `null`).
    pub mean_time_to_reach_s: Option<f64>,
    /// Wall time of the evaluation, s.
    pub wall_s: f64,
}

/// Runs episodes `0..episodes` of `seed` with `ctrl`, `batch` at a time; `progress(done, total)`
/// after each batch.
pub fn evaluate(
    ctrl: &mut dyn BatchController,
    env_cfg: &EnvConfig,
    params: &Params,
    episodes: usize,
    seed: u64,
    batch: usize,
    mut progress: impl FnMut(usize, usize),
) -> (EvalReport, Vec<EpisodeStats>) {
    let start = Instant::now();
    let mut cfg = env_cfg.clone();
    if let Some(k) = ctrl.decision_periods() {
        cfg.decision_periods = k;
    } else {
        // Classical controllers act every period: the same time limit in periods.
        cfg.decision_periods = 1;
    }
    let mut all = Vec::with_capacity(episodes);
    let batch = batch.max(1);
    let mut first = 0;
    while first < episodes {
        let n = batch.min(episodes - first);
        let mut envs: Vec<Env> = (0..n)
            .map(|j| {
                Env::new(
                    cfg.clone(),
                    params.clone(),
                    RewardStage::Two,
                    episode_seed(seed, (first + j) as u64),
                )
            })
            .collect();
        ctrl.begin(n);
        let mut running: Vec<usize> = (0..n).collect();
        while !running.is_empty() {
            let obs: Vec<[f32; STATE_DIM]> = running.iter().map(|&i| envs[i].observe()).collect();
            let actions = ctrl.act(&running, &envs, &obs);
            for (&i, a) in running.iter().zip(&actions) {
                envs[i].step(a);
            }
            running.retain(|&i| !envs[i].stats().outcome.done());
        }
        all.extend(envs.iter().map(|e| *e.stats()));
        first += n;
        progress(first, episodes);
    }
    let report = summarise(
        &ctrl.name(),
        seed,
        &all,
        params,
        &cfg,
        start.elapsed().as_secs_f64(),
    );
    (report, all)
}

fn summarise(
    name: &str,
    seed: u64,
    eps: &[EpisodeStats],
    params: &Params,
    cfg: &EnvConfig,
    wall_s: f64,
) -> EvalReport {
    let n = eps.len().max(1) as f64;
    let rate = |f: &dyn Fn(&EpisodeStats) -> bool| eps.iter().filter(|e| f(e)).count() as f64 / n;
    let dt = params.sim.control_period_s * f64::from(cfg.decision_periods);
    let reached: Vec<&EpisodeStats> = eps.iter().filter(|e| e.reached()).collect();
    EvalReport {
        controller: name.to_string(),
        episodes: eps.len(),
        seed,
        success_rate: rate(&|e| e.success()),
        collision_rate: rate(&|e| !e.collision_free()),
        reach_rate: rate(&|e| e.reached()),
        mean_return: eps.iter().map(|e| e.ret_r2).sum::<f64>() / n,
        overstretch_rate: rate(&|e| e.outcome == Outcome::Overstretched),
        passed_over_rate: rate(&|e| e.passed_over),
        over_chosen_rate: rate(&|e| e.over_chosen),
        collision_rate_by_kind: std::array::from_fn(|k| {
            rate(&|e| e.contact_periods_by_kind[k] > 0)
        }),
        mean_time_to_reach_s: (!reached.is_empty()).then(|| {
            reached
                .iter()
                .map(|e| f64::from(e.decisions) * dt)
                .sum::<f64>()
                / reached.len() as f64
        }),
        wall_s,
    }
}

/// A one-line text progress bar on stderr.
pub fn progress_bar(label: &str) -> impl FnMut(usize, usize) {
    let label = label.to_string();
    move |done, total| {
        let width = 30;
        let filled = (done * width) / total.max(1);
        eprint!(
            "\r{label} [{}{}] {done}/{total}",
            "#".repeat(filled),
            "-".repeat(width - filled)
        );
        if done >= total {
            eprintln!();
        }
    }
}
