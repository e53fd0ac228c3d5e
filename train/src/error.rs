//! Why a run could not be built, resumed or given a policy.

use std::path::PathBuf;

use cdpr_policy::{OnnxError, SoupError, WeightsError};

/// What went wrong with a run's networks, its checkpoint or its configuration.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A network and the numbers meant for it have different numbers of layers.
    #[error("the numbers have {found} layers, the network {expected}")]
    LayerCount {
        /// Layers given.
        found: usize,
        /// Layers of the network.
        expected: usize,
    },
    /// A layer and the numbers meant for it have different shapes.
    #[error("layer is {d_in}x{d_out}, the numbers are {found_in}x{found_out}")]
    LayerShape {
        /// The network layer's inputs.
        d_in: usize,
        /// Its outputs.
        d_out: usize,
        /// The numbers' inputs.
        found_in: usize,
        /// Their outputs.
        found_out: usize,
    },
    /// The numbers are not a valid layer or policy (sizes, NaN).
    #[error(transparent)]
    Weights(#[from] WeightsError),
    /// A policy's layers are not this actor's.
    #[error("the policy's layers are {theirs:?}, this actor's {mine:?}")]
    PolicyLayers {
        /// The policy's (inputs, outputs) per layer.
        theirs: Vec<[usize; 2]>,
        /// The actor's.
        mine: Vec<[usize; 2]>,
    },
    /// A policy normalises its observations otherwise than this run.
    #[error("the policy has another observation normalisation")]
    Normalisation,
    /// A policy's deployed action scale is not this run's.
    #[error(
        "the policy's action scale is {policy_mps} m/s, this run deploys {run_mps} m/s (another output.output_gain or output.action_scale_factor)"
    )]
    ActionScale {
        /// The policy's, m/s.
        policy_mps: f32,
        /// The run's, m/s.
        run_mps: f32,
    },
    /// A checkpoint's weight average does not have its policy's shape.
    #[error("the checkpoint's weight average has another shape than its policy")]
    AverageShape,
    /// A sample of another shape than the weight average.
    #[error("a sample of another shape than the average")]
    SampleShape,
    /// The settings are invalid.
    #[error(transparent)]
    Config(#[from] cdpr_proto::ConfigError),
    /// A model's training configuration, in its metadata, does not parse.
    #[error("the policy's training configuration does not parse: {0}")]
    TrainingConfig(#[source] serde_json::Error),
    /// An ONNX file is not one this project exported.
    #[error(transparent)]
    Onnx(#[from] OnnxError),
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// A checkpoint or record does not parse.
    #[error("{path} is unreadable: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The parser's error.
        source: serde_json::Error,
    },
    /// `--stages` other than 1 or 2.
    #[error("{0} stages: expected 1 or 2")]
    Stages(u8),
    /// A soup of fewer than two members.
    #[error("a soup needs at least two members, {0} given")]
    SoupMembers(usize),
    /// A soup member's file holds no training configuration.
    #[error("{0}: no training configuration in its metadata")]
    NoTrainingConfig(PathBuf),
    /// Two soup members disagree on what the network's input or output means.
    #[error("{member}: {key} is {value:?}, {first} has {first_value:?}")]
    SoupMetadata {
        /// The member.
        member: PathBuf,
        /// The metadata entry.
        key: &'static str,
        /// Its value there.
        value: Option<String>,
        /// The first member.
        first: PathBuf,
        /// The first member's value.
        first_value: Option<String>,
    },
    /// A soup member was trained in another environment than the first.
    #[error("{member} was trained in another environment than {first}")]
    SoupEnvironment {
        /// The member.
        member: PathBuf,
        /// The first member.
        first: PathBuf,
    },
    /// The members' weights cannot be averaged.
    #[error(transparent)]
    Soup(#[from] SoupError),
    /// A file named on the command line failed, with the file it was.
    #[error("{path}: {source}")]
    In {
        /// The file.
        path: PathBuf,
        /// What went wrong with it.
        source: Box<TrainError>,
    },
}

impl TrainError {
    /// This error, located in `path`.
    pub fn in_file(self, path: impl Into<PathBuf>) -> Self {
        TrainError::In {
            path: path.into(),
            source: Box::new(self),
        }
    }
}
