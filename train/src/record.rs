//! What a run records: its training curve (Fig. 7), its evaluations, the checkpoint that lets
//! it go on after an interruption, and the summary of a finished run.

use cdpr_policy::Dense;
use serde::{Deserialize, Serialize};

use crate::averaging::WeightAverage;
use crate::config::TrainConfig;
use crate::eval::EvalReport;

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
    /// Where this invocation's wall time went (a resumed run counts from its resumption).
    #[serde(default)]
    pub time: TimeSplit,
}

/// Where a run's wall time goes, s.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct TimeSplit {
    /// Stepping the training environments (physics, collision checks, costs, observations,
    /// the shaping potential).
    pub simulation_s: f64,
    /// The policy's forward passes that choose the training actions (and the teacher's labels).
    pub inference_s: f64,
    /// Gradient updates (SAC and behaviour cloning).
    pub updates_s: f64,
    /// Evaluations and rollouts inside the coordinator.
    pub evaluation_s: f64,
}
