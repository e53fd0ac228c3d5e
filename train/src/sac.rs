//! Soft Actor-Critic (Haarnoja et al. 2018, the paper's [29]) with burn: two Q critics and their
//! Polyak-averaged targets, clipped double-Q, automatic entropy temperature, a uniform replay
//! buffer. Single-threaded and seeded: the same seed and data give the same networks.

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor};
use cdpr_oac::{ACTION_DIM, STATE_DIM};
use cdpr_policy::Normaliser;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::nets::{Actor, Critics, NetConfig, polyak, reinit, tensor2, to_vec};
use crate::priority::{Priorities, PriorityConfig};

/// The learner's hyper-parameters (the paper gives none; SPEC 10.6). Defaults follow
/// stable-baselines3's SAC, with the reward scaled so that Q stays O(10-100).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SacConfig {
    /// Network widths.
    pub net: NetConfig,
    /// Discount per decision (Table I: 0.99).
    pub gamma: f32,
    /// Polyak factor of the target critics.
    pub tau: f32,
    /// Adam learning rate of the policy and the critics.
    pub lr: f64,
    /// Adam learning rate of the entropy temperature.
    pub alpha_lr: f64,
    /// Initial entropy temperature.
    pub alpha_init: f32,
    /// Target entropy (the usual `-dim(action)`).
    pub target_entropy: f32,
    /// Minibatch size.
    pub batch: usize,
    /// Replay capacity, transitions.
    pub replay_capacity: usize,
    /// Rewards are multiplied by this inside the learner (Table I's weights give rewards of
    /// -10 to -1000 per decision).
    pub reward_scale: f32,
}

impl Default for SacConfig {
    fn default() -> Self {
        Self {
            net: NetConfig::default(),
            gamma: 0.99,
            tau: 0.005,
            lr: 3e-4,
            alpha_lr: 3e-4,
            alpha_init: 0.1,
            target_entropy: -(ACTION_DIM as f32),
            batch: 256,
            replay_capacity: 1_000_000,
            reward_scale: 0.02,
        }
    }
}

/// One transition, states normalised.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transition {
    /// Normalised state.
    pub s: [f32; STATE_DIM],
    /// Action in [-1, 1].
    pub a: [f32; ACTION_DIM],
    /// Reward, Table I's units.
    pub r: f32,
    /// Normalised next state.
    pub s2: [f32; STATE_DIM],
    /// Discount of the bootstrap from `s2`: `gamma^k` where `s2` lies `k` decisions after `s`
    /// (1 for one-step transitions, up to `n` for n-step returns, `r` then being the discounted
    /// sum of the `k` rewards), 0 where `s2` is terminal (no bootstrap).
    pub discount: f32,
    /// The teacher's action for `s`, in [-1, 1] (see [`Sac::bc_weight`]).
    pub teacher: [f32; ACTION_DIM],
    /// 1 if `teacher` holds a label, 0 if not.
    pub teacher_w: f32,
}

/// A ring buffer of transitions, stored column by column for cheap batching; sampled
/// uniformly, or for the imitation by priority ([`Replay::prioritised`]).
pub struct Replay {
    capacity: usize,
    len: usize,
    next: usize,
    s: Vec<f32>,
    a: Vec<f32>,
    r: Vec<f32>,
    s2: Vec<f32>,
    discount: Vec<f32>,
    teacher: Vec<f32>,
    teacher_w: Vec<f32>,
    /// Each slot's priority for [`Sac::bc_update`] (`None`: uniform).
    priorities: Option<Priorities>,
}

impl Replay {
    /// An empty buffer for `capacity` transitions.
    pub fn new(capacity: usize) -> Self {
        Self {
            capacity,
            len: 0,
            next: 0,
            s: vec![0.0; capacity * STATE_DIM],
            a: vec![0.0; capacity * ACTION_DIM],
            r: vec![0.0; capacity],
            s2: vec![0.0; capacity * STATE_DIM],
            discount: vec![0.0; capacity],
            teacher: vec![0.0; capacity * ACTION_DIM],
            teacher_w: vec![0.0; capacity],
            priorities: None,
        }
    }

    /// An empty buffer whose behaviour-cloning minibatches are drawn by priority
    /// ([`crate::priority`]); uniform where `cfg` is not [`PriorityConfig::enabled`].
    pub fn prioritised(capacity: usize, cfg: PriorityConfig) -> Self {
        let mut r = Self::new(capacity);
        r.priorities = cfg.enabled().then(|| Priorities::new(cfg, capacity));
        r
    }

    /// Transitions held.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether it holds none.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Adds one, overwriting the oldest when full.
    pub fn push(&mut self, t: &Transition) {
        let k = self.next;
        self.s[k * STATE_DIM..(k + 1) * STATE_DIM].copy_from_slice(&t.s);
        self.a[k * ACTION_DIM..(k + 1) * ACTION_DIM].copy_from_slice(&t.a);
        self.r[k] = t.r;
        self.s2[k * STATE_DIM..(k + 1) * STATE_DIM].copy_from_slice(&t.s2);
        self.discount[k] = t.discount;
        self.teacher[k * ACTION_DIM..(k + 1) * ACTION_DIM].copy_from_slice(&t.teacher);
        self.teacher_w[k] = t.teacher_w;
        if let Some(p) = self.priorities.as_mut() {
            p.stored(k);
        }
        self.next = (k + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
    }

    fn gather(&self, idx: &[usize]) -> Batch {
        let mut b = Batch {
            n: idx.len(),
            s: Vec::with_capacity(idx.len() * STATE_DIM),
            a: Vec::with_capacity(idx.len() * ACTION_DIM),
            r: Vec::with_capacity(idx.len()),
            s2: Vec::with_capacity(idx.len() * STATE_DIM),
            discount: Vec::with_capacity(idx.len()),
            teacher: Vec::with_capacity(idx.len() * ACTION_DIM),
            teacher_w: Vec::with_capacity(idx.len()),
        };
        for &k in idx {
            b.s.extend_from_slice(&self.s[k * STATE_DIM..(k + 1) * STATE_DIM]);
            b.a.extend_from_slice(&self.a[k * ACTION_DIM..(k + 1) * ACTION_DIM]);
            b.r.push(self.r[k]);
            b.s2.extend_from_slice(&self.s2[k * STATE_DIM..(k + 1) * STATE_DIM]);
            b.discount.push(self.discount[k]);
            b.teacher
                .extend_from_slice(&self.teacher[k * ACTION_DIM..(k + 1) * ACTION_DIM]);
            b.teacher_w.push(self.teacher_w[k]);
        }
        b
    }
}

struct Batch {
    n: usize,
    s: Vec<f32>,
    a: Vec<f32>,
    r: Vec<f32>,
    s2: Vec<f32>,
    discount: Vec<f32>,
    teacher: Vec<f32>,
    teacher_w: Vec<f32>,
}

/// What one update measured.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct UpdateStats {
    /// Mean squared Bellman error of the two critics (scaled rewards).
    pub critic_loss: f32,
    /// Policy loss `E[alpha log pi - min Q]`.
    pub actor_loss: f32,
    /// Entropy temperature after the update.
    pub alpha: f32,
    /// Mean log-probability of the sampled actions.
    pub log_prob: f32,
    /// Mean Q of the batch.
    pub q_mean: f32,
    /// Mean squared distance of the deterministic action from the teacher's, over the labelled
    /// transitions of the batch (0 without labels).
    pub bc_loss: f32,
}

impl UpdateStats {
    /// Whether every figure is finite.
    pub fn finite(&self) -> bool {
        [
            self.critic_loss,
            self.actor_loss,
            self.alpha,
            self.log_prob,
            self.q_mean,
            self.bc_loss,
        ]
        .iter()
        .all(|v| v.is_finite())
    }
}

/// Each base's velocity (a pair of columns of [n, 8]) clamped to norm `r`, as the environment,
/// the coordinator and the agents clamp a command (`clamp_norm`), differentiably:
/// `v min(1, r / |v|)`. Where the clamp acts the gradient keeps the direction only.
pub fn clamp_bases(a: Tensor<2>, r: f32) -> Tensor<2> {
    let [n, d] = a.dims();
    let v = a.reshape([n, d / 2, 2]);
    let norm = v.clone().square().sum_dim(2).add_scalar(1e-12).sqrt();
    let k = norm.recip().mul_scalar(r).clamp_max(1.0);
    v.mul(k.repeat_dim(2, 2)).reshape([n, d])
}

/// The behaviour-cloning loss: `sum(w ||action - teacher||^2) / sum(w)` over a batch
/// (`teacher` row-major [n, 8], `w` per row: 0 without a label, else the label's weight, times
/// an importance weight where the batch was drawn by priority), with each row's squared
/// distance `||action - teacher||^2` ([n, 1], for the priorities); `None` without a label. With
/// `clamp`, each base's action is first clamped to that norm ([`clamp_bases`]).
fn bc_loss(
    action: Tensor<2>,
    teacher: Vec<f32>,
    w: Vec<f32>,
    clamp: Option<f32>,
    dev: &Device,
) -> Option<(Tensor<1>, Tensor<2>)> {
    let labelled: f32 = w.iter().sum();
    if labelled <= 0.0 {
        return None;
    }
    let n = w.len();
    let teacher = tensor2(teacher, n, ACTION_DIM, dev);
    let w = tensor2(w, n, 1, dev);
    let action = match clamp {
        Some(r) => clamp_bases(action, r),
        None => action,
    };
    let rows = action.sub(teacher).square().sum_dim(1);
    Some((rows.clone().mul(w).sum().div_scalar(labelled), rows))
}

/// Adam for one scalar (the entropy temperature's log).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ScalarAdam {
    m: f64,
    v: f64,
    t: u64,
}

impl ScalarAdam {
    /// The step for gradient `g` at learning rate `lr` (betas 0.9, 0.999, eps 1e-8).
    pub fn step(&mut self, g: f64, lr: f64) -> f64 {
        self.t += 1;
        self.m = 0.9 * self.m + 0.1 * g;
        self.v = 0.999 * self.v + 0.001 * g * g;
        let mh = self.m / (1.0 - 0.9f64.powi(self.t as i32));
        let vh = self.v / (1.0 - 0.999f64.powi(self.t as i32));
        -lr * mh / (vh.sqrt() + 1e-8)
    }
}

/// The SAC learner.
pub struct Sac {
    /// Hyper-parameters.
    pub cfg: SacConfig,
    /// The input normalisation (fixed).
    pub normaliser: Normaliser,
    pub(crate) device: Device,
    inner: Device,
    /// The policy (autodiff device).
    pub actor: Actor,
    /// The critics (autodiff device).
    pub critics: Critics,
    /// The target critics (no autodiff).
    pub target: Critics,
    actor_opt: ModuleOptimizer,
    critic_opt: ModuleOptimizer,
    /// log of the entropy temperature.
    pub log_alpha: f64,
    alpha_opt: ScalarAdam,
    rng: ChaCha8Rng,
    /// Updates done.
    pub updates: u64,
    /// Weight of the behaviour-cloning term added to the policy loss: `bc_weight *
    /// mean(w ||tanh(mean(s)) - a_teacher||^2)` over the batch (w = 1 for labelled transitions).
    /// It pulls the policy towards a teacher's actions where the critics know no better (SAC
    /// with demonstrations, as in Nair et al. 2018 and TD3+BC, Fujimoto and Gu 2021); 0: plain
    /// SAC.
    pub bc_weight: f32,
    /// Whether [`Sac::update`] steps the policy and the temperature too (else the critics and
    /// their targets alone: a critic warm-up before fine-tuning a policy that was imitated).
    pub train_actor: bool,
    /// The policy's Adam learning rate in [`Sac::update`] (`None`: `SacConfig::lr`).
    pub actor_lr: Option<f64>,
    /// The behaviour-cloning loss compares each base's action clamped to this norm (in units
    /// of the action's scale: the speed limit over the scale), what a base would receive, so
    /// that a policy may overshoot a full-speed label along its direction at no cost. `None`:
    /// the action as it is.
    pub bc_clamp: Option<f32>,
}

impl Sac {
    /// A learner with fresh networks from `seed`.
    pub fn new(cfg: SacConfig, seed: u64) -> Self {
        let inner = Device::flex();
        inner.seed(seed);
        let device = inner.clone().autodiff();
        let mut init = ChaCha8Rng::seed_from_u64(seed);
        let mut actor = Actor::new(&cfg.net, &device);
        reinit(actor.layers_mut(), &mut init, &device);
        let mut critics = Critics::new(&cfg.net, &device);
        reinit(critics.layers_mut(), &mut init, &device);
        let target = critics.valid();
        let adam = AdamConfig::new().with_epsilon(1e-8);
        Self {
            log_alpha: f64::from(cfg.alpha_init).ln(),
            cfg,
            normaliser: Normaliser::default(),
            device,
            inner,
            actor,
            critics,
            target,
            actor_opt: adam.init(),
            critic_opt: adam.init(),
            alpha_opt: ScalarAdam::default(),
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x5AC),
            updates: 0,
            bc_weight: 0.0,
            train_actor: true,
            actor_lr: None,
            bc_clamp: None,
        }
    }

    /// The device without autodiff (inference).
    pub fn inference_device(&self) -> &Device {
        &self.inner
    }

    /// The autodiff device.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// The entropy temperature.
    pub fn alpha(&self) -> f32 {
        self.log_alpha.exp() as f32
    }

    /// Normalises raw states (metres) into a flat row-major vector.
    pub fn normalise(&self, states: &[[f32; STATE_DIM]]) -> Vec<[f32; STATE_DIM]> {
        states
            .iter()
            .map(|s| {
                let v = self.normaliser.apply(s);
                std::array::from_fn(|k| v[k])
            })
            .collect()
    }

    fn gaussian(&mut self, n: usize) -> Vec<f32> {
        (0..n * ACTION_DIM)
            .map(|_| self.rng.sample::<f32, _>(StandardNormal))
            .collect()
    }

    /// Actions in [-1, 1] for normalised states: sampled (exploration) or the mean.
    pub fn act(
        &mut self,
        states: &[[f32; STATE_DIM]],
        deterministic: bool,
    ) -> Vec<[f32; ACTION_DIM]> {
        let n = states.len();
        let flat: Vec<f32> = states.iter().flatten().copied().collect();
        let actor = self.actor.valid();
        let x = tensor2(flat, n, STATE_DIM, &self.inner);
        let a = if deterministic {
            actor.deterministic(x)
        } else {
            let eps = tensor2(self.gaussian(n), n, ACTION_DIM, &self.inner);
            actor.sample(x, eps).0
        };
        let v = to_vec(a);
        v.chunks(ACTION_DIM)
            .map(|c| std::array::from_fn(|k| c[k]))
            .collect()
    }

    /// Uniformly random actions in [-1, 1] (the warm-up before learning starts).
    pub fn random_actions(&mut self, n: usize) -> Vec<[f32; ACTION_DIM]> {
        (0..n)
            .map(|_| std::array::from_fn(|_| self.rng.random_range(-1.0f32..1.0)))
            .collect()
    }

    /// One gradient step of the critics, the policy and the temperature, and the Polyak update,
    /// on a minibatch drawn from `replay`.
    pub fn update(&mut self, replay: &Replay) -> UpdateStats {
        let b = self.sample(replay);
        self.update_on(b)
    }

    /// A uniform minibatch of `batch` transitions (fewer while the buffer holds fewer).
    fn sample(&mut self, replay: &Replay) -> Batch {
        let n = self.cfg.batch.min(replay.len());
        let idx: Vec<usize> = (0..n)
            .map(|_| self.rng.random_range(0..replay.len()))
            .collect();
        replay.gather(&idx)
    }

    /// One behaviour-cloning step of the policy alone (the imitation phase before SAC): the
    /// deterministic action's squared distance from the teacher's, over a minibatch of labelled
    /// transitions, drawn uniformly or, where `replay` keeps priorities
    /// ([`Replay::prioritised`]), by priority, whose drawn slots then take their new errors.
    /// Returns the loss (weighted as it was minimised). About a third of a SAC update's work.
    pub fn bc_update(&mut self, replay: &mut Replay, lr: f64) -> f32 {
        // By priority: the slots drawn and their importance weights.
        let n = self.cfg.batch.min(replay.len());
        let drawn = (replay.priorities.as_ref()).map(|p| p.draw(n, replay.len(), &mut self.rng));
        let b = match &drawn {
            Some((idx, _)) => replay.gather(idx),
            None => self.sample(replay),
        };
        let dev = self.device.clone();
        let s = tensor2(b.s, b.n, STATE_DIM, &dev);
        let action = self.actor.deterministic(s);
        let w = match &drawn {
            Some((_, iw)) => b.teacher_w.iter().zip(iw).map(|(t, i)| t * i).collect(),
            None => b.teacher_w.clone(),
        };
        let Some((loss, rows)) = bc_loss(action, b.teacher, w, self.bc_clamp, &dev) else {
            return 0.0;
        };
        let v = to_vec(loss.clone())[0];
        if let (Some(p), Some((idx, _))) = (replay.priorities.as_mut(), &drawn) {
            let rows = to_vec(rows);
            for ((&k, e), tw) in idx.iter().zip(rows).zip(&b.teacher_w) {
                p.observed(k, f64::from(tw * e));
            }
        }
        let grads = GradientsParams::from_grads(loss.backward(), &self.actor);
        self.actor = self.actor_opt.step(lr, self.actor.clone(), grads);
        v
    }

    /// The policy's step against the critics just updated (held constant), with the
    /// behaviour-cloning term, and the temperature's. Returns the policy loss, the
    /// behaviour-cloning loss and the mean log-probability.
    fn actor_step(
        &mut self,
        s: Tensor<2>,
        alpha: f32,
        teacher: Vec<f32>,
        teacher_w: Vec<f32>,
        dev: &Device,
    ) -> (f32, f32, f32) {
        let n = s.dims()[0];
        let eps = tensor2(self.gaussian(n), n, ACTION_DIM, dev);
        let (a_new, logp, mean_action) = self.actor.sample_with_mean(s.clone(), eps);
        let frozen = self.critics.valid();
        let q_pi = frozen
            .q1
            .forward(s.clone(), a_new.clone())
            .min_pair(frozen.q2.forward(s, a_new));
        let mut actor_loss = logp.clone().mul_scalar(alpha).sub(q_pi).mean();
        let actor_loss_v = to_vec(actor_loss.clone())[0];
        let mut bc_loss_v = 0.0;
        if let Some((bc, _)) = bc_loss(mean_action, teacher, teacher_w, self.bc_clamp, dev) {
            bc_loss_v = to_vec(bc.clone())[0];
            if self.bc_weight > 0.0 {
                actor_loss = actor_loss.add(bc.mul_scalar(self.bc_weight));
            }
        }
        let log_prob = to_vec(logp.without_autodiff().mean())[0];
        let grads = GradientsParams::from_grads(actor_loss.backward(), &self.actor);
        let actor_lr = self.actor_lr.unwrap_or(self.cfg.lr);
        self.actor = self.actor_opt.step(actor_lr, self.actor.clone(), grads);

        // Temperature: J(log alpha) = -log alpha * (log pi + target entropy).
        let g = -(f64::from(log_prob) + f64::from(self.cfg.target_entropy));
        self.log_alpha += self.alpha_opt.step(g, self.cfg.alpha_lr);
        (actor_loss_v, bc_loss_v, log_prob)
    }

    fn update_on(&mut self, b: Batch) -> UpdateStats {
        let n = b.n;
        let cfg = self.cfg.clone();
        let alpha = self.alpha();
        let (dev, inner) = (self.device.clone(), self.inner.clone());

        // Bellman target, without gradients: y = s r + g (min Q'(s', a') - alpha log pi(a'|s')),
        // g the transition's discount (gamma^k after k decisions, 0 at a terminal state).
        let s2 = tensor2(b.s2, n, STATE_DIM, &inner);
        let eps2 = tensor2(self.gaussian(n), n, ACTION_DIM, &inner);
        let (a2, logp2) = self.actor.valid().sample(s2.clone(), eps2);
        let q_next = self
            .target
            .q1
            .forward(s2.clone(), a2.clone())
            .min_pair(self.target.q2.forward(s2, a2))
            .sub(logp2.mul_scalar(alpha));
        let r = tensor2(b.r, n, 1, &inner).mul_scalar(cfg.reward_scale);
        let discount = tensor2(b.discount, n, 1, &inner);
        let y = r.add(discount.mul(q_next));
        let y = y.autodiff();

        // Critics.
        let s = tensor2(b.s, n, STATE_DIM, &dev);
        let a = tensor2(b.a, n, ACTION_DIM, &dev);
        let q1 = self.critics.q1.forward(s.clone(), a.clone());
        let q2 = self.critics.q2.forward(s.clone(), a);
        let q_mean = to_vec(q1.clone().mean())[0];
        let critic_loss = q1
            .sub(y.clone())
            .square()
            .mean()
            .add(q2.sub(y).square().mean())
            .mul_scalar(0.5);
        let critic_loss_v = to_vec(critic_loss.clone())[0];
        let grads = GradientsParams::from_grads(critic_loss.backward(), &self.critics);
        self.critics = self.critic_opt.step(cfg.lr, self.critics.clone(), grads);

        // Policy and temperature (held during a critic warm-up).
        let (actor_loss_v, bc_loss_v, log_prob) = if self.train_actor {
            self.actor_step(s, alpha, b.teacher, b.teacher_w, &dev)
        } else {
            (0.0, 0.0, 0.0)
        };

        // Targets.
        let online = self.critics.layers();
        polyak(&mut self.target.layers_mut(), &online, cfg.tau);
        self.updates += 1;
        UpdateStats {
            critic_loss: critic_loss_v,
            actor_loss: actor_loss_v,
            alpha: self.alpha(),
            log_prob,
            q_mean,
            bc_loss: bc_loss_v,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clamping_shortens_only_the_bases_that_are_too_fast() {
        let dev = Device::flex();
        let a = tensor2(
            vec![0.3, 0.4, 0.1, 0.0, 0.0, -0.25, 0.0, 0.0],
            1,
            ACTION_DIM,
            &dev,
        );
        let c = to_vec(clamp_bases(a, 0.25));
        let want = [0.15, 0.2, 0.1, 0.0, 0.0, -0.25, 0.0, 0.0];
        for (x, y) in c.iter().zip(want) {
            assert!((x - y).abs() < 1e-6, "{c:?}");
        }
    }

    #[test]
    fn the_clamped_loss_lets_an_overshoot_along_a_full_speed_label_cost_nothing() {
        let dev = Device::flex();
        let label = vec![0.8, 0.0, 0.0, 0.8, 0.0, 0.0, 0.0, 0.0];
        let long = || {
            tensor2(
                vec![0.9, 0.0, 0.0, 0.95, 0.0, 0.0, 0.0, 0.0],
                1,
                ACTION_DIM,
                &dev,
            )
        };
        let loss = |clamp| {
            to_vec(
                bc_loss(long(), label.clone(), vec![1.0], clamp, &dev)
                    .unwrap()
                    .0,
            )[0]
        };
        assert!(loss(Some(0.8)) < 1e-10, "{}", loss(Some(0.8)));
        assert!(
            (loss(None) - (0.01 + 0.0225)).abs() < 1e-6,
            "{}",
            loss(None)
        );
        // Short of the label, the clamp changes nothing.
        let short = tensor2(
            vec![0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            1,
            ACTION_DIM,
            &dev,
        );
        let l = to_vec(
            bc_loss(short, label.clone(), vec![1.0], Some(0.8), &dev)
                .unwrap()
                .0,
        )[0];
        assert!((l - (0.09 + 0.64)).abs() < 1e-6, "{l}");
    }

    /// 512 states, one in 32 labelled far from what a fresh policy outputs (the others near
    /// it), in a buffer of `replay`'s kind.
    fn hard_and_easy(mut replay: Replay) -> Replay {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        for k in 0..512 {
            let label = if k % 32 == 0 {
                [0.9; ACTION_DIM]
            } else {
                [0.0; ACTION_DIM]
            };
            let s = std::array::from_fn(|_| rng.random_range(-1.0f32..1.0));
            replay.push(&Transition {
                s,
                a: label,
                r: 0.0,
                s2: s,
                discount: 0.99,
                teacher: label,
                teacher_w: 1.0,
            });
        }
        replay
    }

    #[test]
    fn prioritised_cloning_draws_the_states_it_fits_worst_more_often() {
        let mut sac = Sac::new(
            SacConfig {
                batch: 64,
                ..SacConfig::default()
            },
            1,
        );
        let cfg = PriorityConfig {
            alpha: 1.0,
            ..PriorityConfig::default()
        };
        let mut replay = hard_and_easy(Replay::prioritised(512, cfg));
        // Learning rate 0: the policy stays, each drawn state takes its error as priority.
        for _ in 0..40 {
            assert!(sac.bc_update(&mut replay, 0.0).is_finite());
        }
        let p = replay.priorities.as_ref().expect("prioritised");
        let (hard, easy) = (p.tree.get(0), p.tree.get(1));
        assert!(hard > 20.0 * easy, "priorities {hard} against {easy}");
        let (idx, _) = p.draw(4096, replay.len(), &mut ChaCha8Rng::seed_from_u64(3));
        let share = idx.iter().filter(|&&k| k % 32 == 0).count() as f64 / 4096.0;
        assert!(
            share > 0.5,
            "hard states are {share} of the draws (1/32 of the buffer)"
        );
        // A uniform buffer keeps no priorities.
        assert!(hard_and_easy(Replay::new(512)).priorities.is_none());
        assert!(
            Replay::prioritised(8, PriorityConfig::default())
                .priorities
                .is_none()
        );
    }
}
