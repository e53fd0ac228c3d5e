//! The deterministic policy as plain numbers: the normalisation, the attention module, the
//! feature extractor and the mean head (Section III-C), with a reference forward pass in plain
//! Rust. The trainer fills it from its network; the exporter writes it as ONNX; tests compare
//! tract's output of that file against [`PolicyWeights::forward`].

use cdpr_oac::{ACTION_DIM, STATE_DIM};
use serde::{Deserialize, Serialize};

/// Why a policy's numbers cannot make the contract's graph.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WeightsError {
    /// A layer's numbers do not fill its shape.
    #[error("layer {layer}: {weights} weights and {biases} biases for {d_in}x{d_out}")]
    LayerSize {
        /// The layer.
        layer: String,
        /// Weights found.
        weights: usize,
        /// Biases found.
        biases: usize,
        /// Inputs.
        d_in: usize,
        /// Outputs.
        d_out: usize,
    },
    /// A layer holds NaN or an infinity.
    #[error("layer {layer}: non-finite weight")]
    NotFinite {
        /// The layer.
        layer: String,
    },
    /// The normaliser does not have 28 offsets and 28 scales.
    #[error("normaliser must have 28 offsets and scales")]
    Normaliser,
    /// The attention module does not map 28 -> hidden -> 28.
    #[error("attention module must map 28 -> hidden -> 28")]
    Attention,
    /// A feature layer does not take its predecessor's outputs.
    #[error("{layer} takes {inputs} inputs, not {expected}")]
    Chain {
        /// The layer.
        layer: String,
        /// Its inputs.
        inputs: usize,
        /// Its predecessor's outputs.
        expected: usize,
    },
    /// The mean head does not map the last features to 8 velocities.
    #[error("mean head must map {width} -> 8")]
    MeanHead {
        /// The last feature layer's width.
        width: usize,
    },
    /// The action scale is not finite and positive.
    #[error("action scale {0} m/s must be finite and positive")]
    ActionScale(f32),
}

/// Why several policies cannot be averaged ([`PolicyWeights::mean`]).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SoupError {
    /// No members.
    #[error("a mean of no policies")]
    NoMembers,
    /// A member is not a valid policy.
    #[error("member {member}: {source}")]
    Invalid {
        /// Its index.
        member: usize,
        /// What is wrong with it.
        source: WeightsError,
    },
    /// A member normalises its observations otherwise.
    #[error("member {member}: another observation normalisation")]
    Normalisation {
        /// Its index.
        member: usize,
    },
    /// A member has another output gain.
    #[error(
        "member {member}: action scale {scale_mps} m/s, not {first_mps} m/s (another output gain)"
    )]
    ActionScale {
        /// Its index.
        member: usize,
        /// Its scale, m/s.
        scale_mps: f32,
        /// The first member's, m/s.
        first_mps: f32,
    },
    /// A member has other layers.
    #[error("member {member}: layers {layers:?}, not {first:?}")]
    Layers {
        /// Its index.
        member: usize,
        /// Its layers' (inputs, outputs).
        layers: Vec<(usize, usize)>,
        /// The first member's.
        first: Vec<(usize, usize)>,
    },
}

/// A fully-connected layer `y = x W + b`, `W` stored row-major as `[d_in][d_out]` (burn's
/// layout; ONNX Gemm with `transB = 0`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Dense {
    /// Input width.
    pub d_in: usize,
    /// Output width.
    pub d_out: usize,
    /// `d_in * d_out` weights, row-major `[d_in][d_out]`.
    pub w: Vec<f32>,
    /// `d_out` biases.
    pub b: Vec<f32>,
}

impl Dense {
    /// `y = x W + b` for one input.
    pub fn apply(&self, x: &[f32]) -> Vec<f32> {
        assert_eq!(x.len(), self.d_in, "input width");
        let mut y = self.b.clone();
        for (i, xi) in x.iter().enumerate() {
            let row = &self.w[i * self.d_out..(i + 1) * self.d_out];
            for (yj, wij) in y.iter_mut().zip(row) {
                *yj += xi * wij;
            }
        }
        y
    }

    /// Whether the sizes agree and every number is finite.
    pub fn check(&self, name: &str) -> Result<(), WeightsError> {
        if self.w.len() != self.d_in * self.d_out || self.b.len() != self.d_out {
            return Err(WeightsError::LayerSize {
                layer: name.to_string(),
                weights: self.w.len(),
                biases: self.b.len(),
                d_in: self.d_in,
                d_out: self.d_out,
            });
        }
        if !self.w.iter().chain(&self.b).all(|v| v.is_finite()) {
            return Err(WeightsError::NotFinite {
                layer: name.to_string(),
            });
        }
        Ok(())
    }
}

/// The fixed observation normalisation `x_n = (s - offset) * inv_scale` (SPEC 7). Fixed rather
/// than running statistics: the state's units and ranges are known (metres around the MP,
/// Table II's obstacle sizes, velocities up to 0.2 m/s), and a fixed map cannot drift between
/// training and the robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normaliser {
    /// Subtracted from each state element.
    pub offset: Vec<f32>,
    /// Multiplies each centred element.
    pub inv_scale: Vec<f32>,
}

impl Default for Normaliser {
    fn default() -> Self {
        let mut offset = vec![0.0; STATE_DIM];
        let mut inv_scale = vec![1.0; STATE_DIM];
        // Target (0..3): up to ~2 m away. Bases (3..15): ~0.3-0.7 m around the MP, and 0.26 m
        // below it. Obstacle (15..18): ~0.5-2 m away. Sizes: Table II's ranges. Previous action
        // (20..28): +-0.2 m/s.
        for v in inv_scale[0..3].iter_mut() {
            *v = 1.0;
        }
        for v in inv_scale[3..15].iter_mut() {
            *v = 1.0 / 0.4;
        }
        for v in inv_scale[15..18].iter_mut() {
            *v = 1.0;
        }
        offset[18] = 0.325;
        inv_scale[18] = 1.0 / 0.075;
        offset[19] = 0.6;
        inv_scale[19] = 1.0 / 0.4;
        for v in inv_scale[20..28].iter_mut() {
            *v = 1.0 / 0.2;
        }
        Self { offset, inv_scale }
    }
}

impl Normaliser {
    /// Normalises one state.
    pub fn apply(&self, s: &[f32]) -> Vec<f32> {
        s.iter()
            .zip(&self.offset)
            .zip(&self.inv_scale)
            .map(|((x, o), k)| (x - o) * k)
            .collect()
    }
}

/// The attention's re-weighting keeps the mean scale of the inputs: `x * (28 * softmax(.))`
/// (a softmax over 28 elements averages 1/28).
pub const ATTENTION_GAIN: f32 = STATE_DIM as f32;

/// Everything the deterministic policy needs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyWeights {
    /// Input normalisation.
    pub normaliser: Normaliser,
    /// Attention module, first layer (28 -> hidden), ReLU.
    pub attention_1: Dense,
    /// Attention module, second layer (hidden -> 28), then softmax.
    pub attention_2: Dense,
    /// Feature extractor, each followed by ReLU (128, 256, 256).
    pub features: Vec<Dense>,
    /// SAC head's mean (256 -> 8), then tanh.
    pub mean: Dense,
    /// Scale from tanh's [-1, 1] to m/s (the base speed limit).
    pub action_scale_mps: f32,
}

impl PolicyWeights {
    /// Checks shapes and numbers: the graph must take 28 numbers and give 8.
    pub fn check(&self) -> Result<(), WeightsError> {
        if self.normaliser.offset.len() != STATE_DIM || self.normaliser.inv_scale.len() != STATE_DIM
        {
            return Err(WeightsError::Normaliser);
        }
        self.attention_1.check("attention_1")?;
        self.attention_2.check("attention_2")?;
        if self.attention_1.d_in != STATE_DIM
            || self.attention_2.d_in != self.attention_1.d_out
            || self.attention_2.d_out != STATE_DIM
        {
            return Err(WeightsError::Attention);
        }
        let mut width = STATE_DIM;
        for (k, l) in self.features.iter().enumerate() {
            l.check(&format!("features[{k}]"))?;
            if l.d_in != width {
                return Err(WeightsError::Chain {
                    layer: format!("features[{k}]"),
                    inputs: l.d_in,
                    expected: width,
                });
            }
            width = l.d_out;
        }
        self.mean.check("mean")?;
        if self.mean.d_in != width || self.mean.d_out != ACTION_DIM {
            return Err(WeightsError::MeanHead { width });
        }
        if !(self.action_scale_mps.is_finite() && self.action_scale_mps > 0.0) {
            return Err(WeightsError::ActionScale(self.action_scale_mps));
        }
        Ok(())
    }

    /// The deterministic action (m/s) for one raw state (metres, F_M): the reference that the
    /// ONNX graph must reproduce.
    pub fn forward(&self, state: &[f32; STATE_DIM]) -> [f32; ACTION_DIM] {
        let x = self.normaliser.apply(state);
        let h = relu(self.attention_1.apply(&x));
        let logits = self.attention_2.apply(&h);
        let w = softmax(&logits);
        let mut z: Vec<f32> = x
            .iter()
            .zip(&w)
            .map(|(xi, wi)| xi * (wi * ATTENTION_GAIN))
            .collect();
        for l in &self.features {
            z = relu(l.apply(&z));
        }
        let m = self.mean.apply(&z);
        std::array::from_fn(|k| m[k].tanh() * self.action_scale_mps)
    }

    /// The element-wise mean of several policies' weights: a "model soup" (Wortsman et al.
    /// 2022, "Model soups: averaging weights of multiple fine-tuned models improves accuracy
    /// without increasing inference time"). It is a good policy only where the members are
    /// fine-tunes of one network, which lie in one basin of the loss; of independently trained
    /// networks it is not. The members must have the same layers, the same normalisation and
    /// the same action scale (a mean of those would change what the network means, not refine
    /// it). Means are taken in f64 and rounded once.
    pub fn mean(members: &[PolicyWeights]) -> Result<PolicyWeights, SoupError> {
        let first = members.first().ok_or(SoupError::NoMembers)?;
        for (k, m) in members.iter().enumerate() {
            m.check()
                .map_err(|source| SoupError::Invalid { member: k, source })?;
            if m.normaliser != first.normaliser {
                return Err(SoupError::Normalisation { member: k });
            }
            if m.action_scale_mps != first.action_scale_mps {
                return Err(SoupError::ActionScale {
                    member: k,
                    scale_mps: m.action_scale_mps,
                    first_mps: first.action_scale_mps,
                });
            }
            let shape = |w: &PolicyWeights| -> Vec<(usize, usize)> {
                w.layers().map(|l| (l.d_in, l.d_out)).collect()
            };
            if shape(m) != shape(first) {
                return Err(SoupError::Layers {
                    member: k,
                    layers: shape(m),
                    first: shape(first),
                });
            }
        }
        let n = members.len() as f64;
        let avg = |f: &dyn Fn(&PolicyWeights) -> &[f32], len: usize| -> Vec<f32> {
            (0..len)
                .map(|i| (members.iter().map(|m| f64::from(f(m)[i])).sum::<f64>() / n) as f32)
                .collect()
        };
        let layer = |pick: &dyn Fn(&PolicyWeights) -> &Dense| -> Dense {
            let l = pick(first);
            Dense {
                d_in: l.d_in,
                d_out: l.d_out,
                w: avg(&|m| &pick(m).w, l.w.len()),
                b: avg(&|m| &pick(m).b, l.b.len()),
            }
        };
        Ok(PolicyWeights {
            normaliser: first.normaliser.clone(),
            attention_1: layer(&|m| &m.attention_1),
            attention_2: layer(&|m| &m.attention_2),
            features: (0..first.features.len())
                .map(|k| layer(&|m| &m.features[k]))
                .collect(),
            mean: layer(&|m| &m.mean),
            action_scale_mps: first.action_scale_mps,
        })
    }

    /// Every fully-connected layer, input to output.
    pub fn layers(&self) -> impl Iterator<Item = &Dense> {
        [&self.attention_1, &self.attention_2]
            .into_iter()
            .chain(&self.features)
            .chain([&self.mean])
    }
}

fn relu(mut v: Vec<f32>) -> Vec<f32> {
    for x in v.iter_mut() {
        *x = x.max(0.0);
    }
    v
}

fn softmax(v: &[f32]) -> Vec<f32> {
    let m = v.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let e: Vec<f32> = v.iter().map(|x| (x - m).exp()).collect();
    let s: f32 = e.iter().sum();
    e.iter().map(|x| x / s).collect()
}
