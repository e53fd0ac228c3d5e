//! The SAC networks of Section III-C in burn: the policy (attention module, feature extractor
//! 128-256-256, SAC head) and the Q critics. Inputs are normalised states
//! ([`cdpr_policy::Normaliser`]); actions inside the learner are tanh's [-1, 1] (times
//! [`cdpr_policy::PolicyWeights::action_scale_mps`] on the robot).

use crate::error::TrainError;
use burn::module::{Module, Param};
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::{relu, softmax, softplus};
use burn::tensor::{Device, Tensor, TensorData};
use cdpr_oac::{ACTION_DIM, STATE_DIM};
use cdpr_policy::{ATTENTION_GAIN, Dense, Normaliser, PolicyWeights};
use serde::{Deserialize, Serialize};

/// Widths of the networks. The paper gives the feature extractor (128-256-256); the attention
/// module's hidden width is ours (SPEC 10.6).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NetConfig {
    /// Hidden width of the attention module's first layer.
    pub attention_hidden: usize,
    /// Feature extractor widths (policy and critics).
    pub features: Vec<usize>,
    /// Layer normalisation (without a learned scale and shift) after each hidden layer of the
    /// critics, before its ReLU (Ball et al. 2023, RLPD; Nauman et al. 2024, BRO): it bounds the
    /// critics' features, so that Q cannot grow without bound on actions the replay never holds.
    /// The policy is the paper's either way.
    pub critic_layer_norm: bool,
}

impl Default for NetConfig {
    fn default() -> Self {
        Self {
            attention_hidden: 64,
            features: vec![128, 256, 256],
            critic_layer_norm: false,
        }
    }
}

/// log-std bounds of the Gaussian head (the usual SAC choice).
pub const LOG_STD_MIN: f32 = -20.0;
/// Upper log-std bound.
pub const LOG_STD_MAX: f32 = 2.0;

/// The policy network.
#[derive(Module, Debug)]
pub struct Actor {
    attention_1: Linear,
    attention_2: Linear,
    features: Vec<Linear>,
    mean: Linear,
    log_std: Linear,
}

/// A Q network on (normalised state, action in [-1, 1]).
#[derive(Module, Debug)]
pub struct Critic {
    features: Vec<Linear>,
    q: Linear,
    layer_norm: bool,
}

/// The two critics of SAC (clipped double Q).
#[derive(Module, Debug)]
pub struct Critics {
    /// First Q.
    pub q1: Critic,
    /// Second Q.
    pub q2: Critic,
}

fn mlp(d_in: usize, widths: &[usize], device: &Device) -> Vec<Linear> {
    let mut d = d_in;
    widths
        .iter()
        .map(|&w| {
            let l = LinearConfig::new(d, w).init(device);
            d = w;
            l
        })
        .collect()
}

/// The layers in turn, each followed by its ReLU, and by [`layer_norm`] before it if `normalise`.
fn run_mlp(layers: &[Linear], mut x: Tensor<2>, normalise: bool) -> Tensor<2> {
    for l in layers {
        x = l.forward(x);
        if normalise {
            x = layer_norm(x);
        }
        x = relu(x);
    }
    x
}

/// Each row of `x` less its mean, over its standard deviation (`eps` 1e-5 in the variance).
fn layer_norm(x: Tensor<2>) -> Tensor<2> {
    let centred = x.clone().sub(x.mean_dim(1));
    let var = centred.clone().square().mean_dim(1);
    centred.div(var.add_scalar(1e-5).sqrt())
}

impl Actor {
    /// A freshly initialised policy.
    pub fn new(cfg: &NetConfig, device: &Device) -> Self {
        let last = *cfg.features.last().expect("at least one feature layer");
        Self {
            attention_1: LinearConfig::new(STATE_DIM, cfg.attention_hidden).init(device),
            attention_2: LinearConfig::new(cfg.attention_hidden, STATE_DIM).init(device),
            features: mlp(STATE_DIM, &cfg.features, device),
            mean: LinearConfig::new(last, ACTION_DIM).init(device),
            log_std: LinearConfig::new(last, ACTION_DIM).init(device),
        }
    }

    /// Mean and log-std of the pre-tanh Gaussian for normalised states `[N, 28]`.
    pub fn forward(&self, x: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let h = relu(self.attention_1.forward(x.clone()));
        let w = softmax(self.attention_2.forward(h), 1).mul_scalar(ATTENTION_GAIN);
        let z = run_mlp(&self.features, x.mul(w), false);
        let mean = self.mean.forward(z.clone());
        let log_std = self.log_std.forward(z).clamp(LOG_STD_MIN, LOG_STD_MAX);
        (mean, log_std)
    }

    /// A reparameterised sample `a = tanh(mean + std * eps)` and its log-probability `[N, 1]`
    /// (the tanh change of variables in its stable form
    /// `log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u))`).
    pub fn sample(&self, x: Tensor<2>, eps: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let (a, logp, _) = self.sample_with_mean(x, eps);
        (a, logp)
    }

    /// [`Actor::sample`], and the deterministic action `tanh(mean)` of the same forward pass
    /// (the behaviour-cloning term of the policy loss uses it).
    pub fn sample_with_mean(
        &self,
        x: Tensor<2>,
        eps: Tensor<2>,
    ) -> (Tensor<2>, Tensor<2>, Tensor<2>) {
        let (mean, log_std) = self.forward(x);
        let mean_action = mean.clone().tanh();
        let u = mean.add(log_std.clone().exp().mul(eps.clone()));
        let a = u.clone().tanh();
        let half_log_2pi = 0.5 * (2.0 * std::f32::consts::PI).ln();
        let gauss = eps
            .square()
            .mul_scalar(-0.5)
            .sub(log_std)
            .sub_scalar(half_log_2pi);
        let squash = softplus(u.clone().mul_scalar(-2.0), 1.0)
            .add(u)
            .neg()
            .add_scalar(std::f32::consts::LN_2)
            .mul_scalar(2.0);
        let logp = gauss.sub(squash).sum_dim(1);
        (a, logp, mean_action)
    }

    /// Makes the log-std head a constant `log_std` (zero weights): the behaviour cloning trains
    /// the mean alone and leaves this head as initialised, a standard deviation near 1 before
    /// the tanh, which turns an imitated policy's SAC episodes into noise.
    pub fn set_constant_log_std(
        &mut self,
        log_std: f32,
        device: &Device,
    ) -> Result<(), TrainError> {
        let d = dense(&self.log_std);
        let constant = Dense {
            w: vec![0.0; d.w.len()],
            b: vec![log_std; d.b.len()],
            ..d
        };
        load_dense(&mut self.log_std, &constant, device)
    }

    /// Replaces the deterministic policy's layers (attention, feature extractor, mean head)
    /// with `w`'s, keeping the log-std head: the inverse of [`Actor::to_weights`] (the
    /// normalisation and the action scale are the caller's to check). Nothing changes unless
    /// every layer has this actor's shape and only finite numbers.
    pub fn load_policy(&mut self, w: &PolicyWeights, device: &Device) -> Result<(), TrainError> {
        // Checked whole before the first layer is replaced, so that a bad layer late in `w`
        // cannot leave the actor half loaded.
        w.check()?;
        let mine: Vec<[usize; 2]> = self
            .layers()
            .iter()
            .map(|l| l.weight.val().dims())
            .collect();
        let theirs: Vec<[usize; 2]> = w.layers().map(|d| [d.d_in, d.d_out]).collect();
        // The actor's layers end with the log-std head, which `w` has not.
        if theirs[..] != mine[..mine.len() - 1] {
            return Err(TrainError::PolicyLayers {
                theirs,
                mine: mine[..mine.len() - 1].to_vec(),
            });
        }
        load_dense(&mut self.attention_1, &w.attention_1, device)?;
        load_dense(&mut self.attention_2, &w.attention_2, device)?;
        for (l, d) in self.features.iter_mut().zip(&w.features) {
            load_dense(l, d, device)?;
        }
        load_dense(&mut self.mean, &w.mean, device)
    }

    /// The deterministic action `tanh(mean)` in [-1, 1].
    pub fn deterministic(&self, x: Tensor<2>) -> Tensor<2> {
        self.forward(x).0.tanh()
    }

    /// The deterministic policy as plain numbers, for export.
    pub fn to_weights(&self, normaliser: &Normaliser, action_scale_mps: f32) -> PolicyWeights {
        PolicyWeights {
            normaliser: normaliser.clone(),
            attention_1: dense(&self.attention_1),
            attention_2: dense(&self.attention_2),
            features: self.features.iter().map(dense).collect(),
            mean: dense(&self.mean),
            action_scale_mps,
        }
    }

    /// Every layer, in a fixed order (checkpoints).
    pub fn layers(&self) -> Vec<&Linear> {
        let mut v = vec![&self.attention_1, &self.attention_2];
        v.extend(self.features.iter());
        v.push(&self.mean);
        v.push(&self.log_std);
        v
    }

    /// Every layer, mutable, in [`Actor::layers`] order.
    pub fn layers_mut(&mut self) -> Vec<&mut Linear> {
        let mut v = vec![&mut self.attention_1, &mut self.attention_2];
        v.extend(self.features.iter_mut());
        v.push(&mut self.mean);
        v.push(&mut self.log_std);
        v
    }
}

impl Critic {
    /// A freshly initialised Q network.
    pub fn new(cfg: &NetConfig, device: &Device) -> Self {
        let last = *cfg.features.last().expect("at least one feature layer");
        Self {
            features: mlp(STATE_DIM + ACTION_DIM, &cfg.features, device),
            q: LinearConfig::new(last, 1).init(device),
            layer_norm: cfg.critic_layer_norm,
        }
    }

    /// Q for normalised states `[N, 28]` and actions `[N, 8]`: `[N, 1]`.
    pub fn forward(&self, x: Tensor<2>, a: Tensor<2>) -> Tensor<2> {
        let z = run_mlp(&self.features, Tensor::cat(vec![x, a], 1), self.layer_norm);
        self.q.forward(z)
    }

    fn layers(&self) -> Vec<&Linear> {
        let mut v: Vec<&Linear> = self.features.iter().collect();
        v.push(&self.q);
        v
    }

    fn layers_mut(&mut self) -> Vec<&mut Linear> {
        let mut v: Vec<&mut Linear> = self.features.iter_mut().collect();
        v.push(&mut self.q);
        v
    }
}

impl Critics {
    /// Two freshly initialised Q networks.
    pub fn new(cfg: &NetConfig, device: &Device) -> Self {
        Self {
            q1: Critic::new(cfg, device),
            q2: Critic::new(cfg, device),
        }
    }

    /// Every layer, in a fixed order (checkpoints, Polyak averaging).
    pub fn layers(&self) -> Vec<&Linear> {
        let mut v = self.q1.layers();
        v.extend(self.q2.layers());
        v
    }

    /// Every layer, mutable, in [`Critics::layers`] order.
    pub fn layers_mut(&mut self) -> Vec<&mut Linear> {
        let mut v = self.q1.layers_mut();
        v.extend(self.q2.layers_mut());
        v
    }
}

/// One layer's numbers.
pub fn dense(l: &Linear) -> Dense {
    let w = l.weight.val();
    let [d_in, d_out] = w.dims();
    let b = match &l.bias {
        Some(b) => to_vec(b.val()),
        None => vec![0.0; d_out],
    };
    Dense {
        d_in,
        d_out,
        w: to_vec(w),
        b,
    }
}

/// Puts `d`'s numbers into `l` (same shape), keeping the parameters' identities so that an
/// optimizer's state still matches.
pub fn load_dense(l: &mut Linear, d: &Dense, device: &Device) -> Result<(), TrainError> {
    let [d_in, d_out] = l.weight.val().dims();
    if d.d_in != d_in || d.d_out != d_out {
        return Err(TrainError::LayerShape {
            d_in,
            d_out,
            found_in: d.d_in,
            found_out: d.d_out,
        });
    }
    d.check("checkpoint")?;
    let w = Tensor::<2>::from_data(TensorData::new(d.w.clone(), [d_in, d_out]), device);
    l.weight = Param::initialized(l.weight.id, w.require_grad_if(device));
    if let Some(b) = &l.bias {
        let t = Tensor::<1>::from_data(TensorData::new(d.b.clone(), [d_out]), device);
        l.bias = Some(Param::initialized(b.id, t.require_grad_if(device)));
    }
    Ok(())
}

trait RequireGradIf {
    fn require_grad_if(self, device: &Device) -> Self;
}

impl<const D: usize> RequireGradIf for Tensor<D> {
    fn require_grad_if(self, device: &Device) -> Self {
        if device.is_autodiff() {
            self.require_grad()
        } else {
            self
        }
    }
}

/// Re-initialises `layers` from `rng` the way PyTorch initialises `nn.Linear` (weights and
/// biases uniform in +-1/sqrt(fan_in)), so that a seed alone fixes the networks whatever else
/// uses burn's global generator.
pub fn reinit(layers: Vec<&mut Linear>, rng: &mut impl rand::Rng, device: &Device) {
    for l in layers {
        let [d_in, d_out] = l.weight.val().dims();
        let bound = 1.0 / (d_in as f32).sqrt();
        let d = Dense {
            d_in,
            d_out,
            w: (0..d_in * d_out)
                .map(|_| rng.random_range(-bound..bound))
                .collect(),
            b: (0..d_out)
                .map(|_| rng.random_range(-bound..bound))
                .collect(),
        };
        load_dense(l, &d, device).expect("same shape");
    }
}

/// `target <- tau * online + (1 - tau) * target`, layer by layer (Polyak averaging). `target`
/// lives without autodiff.
pub fn polyak(target: &mut [&mut Linear], online: &[&Linear], tau: f32) {
    assert_eq!(target.len(), online.len(), "same architecture");
    for (t, o) in target.iter_mut().zip(online) {
        let ow = o.weight.val().without_autodiff();
        let tw = t.weight.val();
        t.weight = Param::initialized(
            t.weight.id,
            tw.mul_scalar(1.0 - tau).add(ow.mul_scalar(tau)),
        );
        if let (Some(tb), Some(ob)) = (&t.bias, &o.bias) {
            let v = tb
                .val()
                .mul_scalar(1.0 - tau)
                .add(ob.val().without_autodiff().mul_scalar(tau));
            t.bias = Some(Param::initialized(tb.id, v));
        }
    }
}

/// A `[rows, cols]` tensor from row-major numbers.
pub fn tensor2(v: Vec<f32>, rows: usize, cols: usize, device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(v, [rows, cols]), device)
}

/// A tensor's numbers, row-major.
pub fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("float tensor")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layer_norm_leaves_each_row_with_zero_mean_and_unit_variance() {
        let dev = Device::flex();
        let x = tensor2(vec![1.0, 2.0, 3.0, 6.0, -4.0, 0.0, 0.0, 4.0], 2, 4, &dev);
        let y = to_vec(layer_norm(x));
        for row in y.chunks(4) {
            let mean = row.iter().sum::<f32>() / 4.0;
            let var = row.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / 4.0;
            assert!(mean.abs() < 1e-6 && (var - 1.0).abs() < 1e-4, "{row:?}");
        }
        // The first row, by hand: mean 3, variance 3.5.
        let want = -2.0 / 3.5f32.sqrt();
        assert!((y[0] - want).abs() < 1e-5, "{} vs {want}", y[0]);
    }

    #[test]
    fn a_layer_normalised_critic_keeps_its_q_bounded_where_the_plain_one_grows() {
        let dev = Device::flex();
        let cfg = NetConfig::default();
        let ln = NetConfig {
            critic_layer_norm: true,
            ..NetConfig::default()
        };
        let (plain, normed) = (Critic::new(&cfg, &dev), Critic::new(&ln, &dev));
        let q = |c: &Critic, scale: f32| {
            let s = tensor2(vec![scale; STATE_DIM], 1, STATE_DIM, &dev);
            let a = tensor2(vec![scale; ACTION_DIM], 1, ACTION_DIM, &dev);
            to_vec(c.forward(s, a))[0].abs()
        };
        // Inputs ten times larger, both far beyond the biases: a ReLU network's Q grows with
        // them, a normalised one's first features, and so its Q, stay the same numbers.
        let (p1, p10) = (q(&plain, 1e3), q(&plain, 1e4));
        assert!(p10 > 5.0 * p1, "plain: {p1} -> {p10}");
        let (n1, n10) = (q(&normed, 1e3), q(&normed, 1e4));
        assert!(
            (n10 - n1).abs() < 1e-2 * n1.max(1.0),
            "normalised: {n1} -> {n10}"
        );
    }
}
