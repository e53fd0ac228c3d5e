//! The learned obstacle-avoidance policy's ONNX contract (SPEC 7).
//!
//! - [`weights`]: the deterministic policy as plain numbers, with a reference forward pass and
//!   the mean of several policies' weights (a model soup).
//! - [`onnx`]: writes it as one ONNX graph (normalisation, attention, feature extractor, tanh,
//!   scaling to m/s inside), with the state layout version and the training configuration in the
//!   metadata, and reads such a file back.
//! - [`runtime`]: loads a file with tract-onnx, refuses one whose shapes or layout do not match,
//!   and serves the coordinator's [`AvoidanceController`](cdpr_coordinator::avoidance::AvoidanceController).
//!
//! Only this crate depends on tract (the slowest crate of the stack to build); the onboard agent
//! and the simulator never do.

pub mod onnx;
pub mod runtime;
pub mod weights;

pub use onnx::OnnxError;
pub use runtime::{
    BUILTIN_POLICY, DEFAULT_POLICY_PATH, PolicyError, SacController, SacPolicy, read_policy,
    sac_avoidance,
};
pub use weights::{ATTENTION_GAIN, Dense, Normaliser, PolicyWeights, SoupError, WeightsError};
