//! Runs the exported policy with tract-onnx, and serves the coordinator's avoidance interface.
//!
//! Loading checks the contract before anything runs: one input `[N, 28]` f32, one output
//! `[N, 8]` f32, and the state layout version in the metadata equal to this build's
//! ([`STATE_LAYOUT_VERSION`]). A file that fails any check is refused with a message naming it.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use cdpr_coordinator::avoidance::{AvoidanceController, HeldDecision, velocities_of};
use cdpr_oac::{ACTION_DIM, OacState, STATE_DIM, STATE_LAYOUT_VERSION};
use cdpr_proto::NUM_BASES;
use glam::DVec2;
use tract_onnx::prelude::*;
use tract_onnx::tract_core::dims;
use tract_onnx::tract_core::internal::DimLike;

use cdpr_oac::lead::MAX_LEAD_S;
use cdpr_oac::over::OverConfig;

use crate::onnx::{
    META_DECISION, META_LAYOUT, META_OBSTACLE_LEAD, META_OVER_CHOICE, META_TRAINING, read_metadata,
};

/// Why a policy file was refused or failed to run.
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    /// The file could not be read.
    #[error("cannot read policy file {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// Not ONNX, or tract cannot build it.
    #[error("policy file {path} is not a loadable ONNX model: {why}")]
    Model {
        /// The file.
        path: PathBuf,
        /// tract's or prost's message.
        why: String,
    },
    /// The graph's inputs or outputs do not match the contract.
    #[error(
        "policy file {path} has the wrong shape: {why} (the contract: input `state` [N, 28] f32, output `action` [N, 8] f32)"
    )]
    Shape {
        /// The file.
        path: PathBuf,
        /// What differs.
        why: String,
    },
    /// The metadata is missing or names another state layout.
    #[error("policy file {path}: {why}")]
    Metadata {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        why: String,
    },
    /// Running the graph failed.
    #[error("policy inference failed: {0}")]
    Run(String),
}

/// A loaded policy: tract's optimised plan for a batch of one (kept spawned), and one for any
/// batch size.
pub struct SacPolicy {
    state: TypedSimpleState,
    batched: Arc<TypedRunnableModel>,
    decision_periods: u32,
    obstacle_lead_s: f64,
    over_choice: Option<OverConfig>,
    metadata: Vec<(String, String)>,
    path: PathBuf,
}

impl std::fmt::Debug for SacPolicy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SacPolicy")
            .field("path", &self.path)
            .field("decision_periods", &self.decision_periods)
            .finish()
    }
}

fn facts_of(model: &InferenceModel) -> Result<(String, String), String> {
    let fmt = |f: &InferenceFact| format!("{f:?}");
    let inputs = model.input_outlets().map_err(|e| e.to_string())?;
    let outputs = model.output_outlets().map_err(|e| e.to_string())?;
    if inputs.len() != 1 || outputs.len() != 1 {
        return Err(format!(
            "{} inputs and {} outputs, expected one of each",
            inputs.len(),
            outputs.len()
        ));
    }
    let i = model.outlet_fact(inputs[0]).map_err(|e| e.to_string())?;
    let o = model.outlet_fact(outputs[0]).map_err(|e| e.to_string())?;
    Ok((fmt(i), fmt(o)))
}

/// Where the committed policy lies in the repository, and the default of every `--model`.
pub const DEFAULT_POLICY_PATH: &str = "models/oac.onnx";

/// The committed policy, built into every binary that runs the policy, so that they run from
/// any folder.
pub const BUILTIN_POLICY: &[u8] = include_bytes!("../../models/oac.onnx");

/// The bytes of the policy file `path`. The default path ([`DEFAULT_POLICY_PATH`]) where no
/// such file is (a binary run outside the repository) gives the built-in copy of the committed
/// policy ([`BUILTIN_POLICY`]); any other missing or unreadable file is an error naming it.
pub fn read_policy(path: &Path) -> Result<std::borrow::Cow<'static, [u8]>, PolicyError> {
    if path == Path::new(DEFAULT_POLICY_PATH) && !path.exists() {
        return Ok(std::borrow::Cow::Borrowed(BUILTIN_POLICY));
    }
    std::fs::read(path)
        .map(std::borrow::Cow::Owned)
        .map_err(|source| PolicyError::Read {
            path: path.to_path_buf(),
            source,
        })
}

impl SacPolicy {
    /// Loads and checks `path` ([`read_policy`]: the default path falls back to the built-in
    /// policy).
    pub fn load(path: &Path) -> Result<Self, PolicyError> {
        Self::from_bytes(&read_policy(path)?, path)
    }

    /// Loads and checks an ONNX file's bytes (`path` only names it in errors).
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Self, PolicyError> {
        let p = path.to_path_buf();
        let model_err = |why: String| PolicyError::Model {
            path: p.clone(),
            why,
        };
        let metadata = read_metadata(bytes).map_err(|e| model_err(e.to_string()))?;
        let get = |k: &str| {
            metadata
                .iter()
                .find(|(key, _)| key == k)
                .map(|(_, v)| v.clone())
        };
        let meta_err = |why: String| PolicyError::Metadata {
            path: p.clone(),
            why,
        };
        let layout = get(META_LAYOUT).ok_or_else(|| {
            meta_err(format!(
                "no `{META_LAYOUT}` metadata: not a CDPR policy export"
            ))
        })?;
        if layout != STATE_LAYOUT_VERSION.to_string() {
            return Err(meta_err(format!(
                "state layout version {layout}, this build uses {STATE_LAYOUT_VERSION}: retrain or export again"
            )));
        }
        let decision_periods: u32 = match get(META_DECISION) {
            Some(v) => v.parse().ok().filter(|&k| k >= 1).ok_or_else(|| {
                meta_err(format!("`{META_DECISION}` = {v:?}: not a positive integer"))
            })?,
            None => 1,
        };
        let obstacle_lead_s: f64 = match get(META_OBSTACLE_LEAD) {
            Some(v) => v
                .parse()
                .ok()
                .filter(|s: &f64| (0.0..=MAX_LEAD_S).contains(s))
                .ok_or_else(|| {
                    meta_err(format!(
                        "`{META_OBSTACLE_LEAD}` = {v:?}: not a lead of 0-{MAX_LEAD_S} s"
                    ))
                })?,
            None => 0.0,
        };
        let over_choice = match get(META_OVER_CHOICE) {
            Some(v) => {
                let c: OverConfig = serde_json::from_str(&v)
                    .map_err(|e| meta_err(format!("`{META_OVER_CHOICE}` = {v:?}: {e}")))?;
                c.validate()
                    .map_err(|e| meta_err(format!("`{META_OVER_CHOICE}`: {e}")))?;
                Some(c)
            }
            None => None,
        };
        let model = tract_onnx::onnx()
            .model_for_read(&mut &bytes[..])
            .map_err(|e| model_err(format!("{e:#}")))?;
        let shape_err = |why: String| PolicyError::Shape {
            path: p.clone(),
            why,
        };
        let (fi, fo) = facts_of(&model).map_err(&shape_err)?;
        let plan = |n: Option<usize>| -> Result<Arc<TypedRunnableModel>, PolicyError> {
            let mut m = model.clone();
            let fact: InferenceFact = match n {
                Some(n) => f32::fact([n, STATE_DIM]).into(),
                None => {
                    let s = m.symbols.sym("N");
                    f32::fact(dims!(s, STATE_DIM)).into()
                }
            };
            m = m
                .with_input_fact(0, fact)
                .map_err(|e| shape_err(format!("input {fi}: {e:#}")))?;
            let typed = m
                .into_typed()
                .map_err(|e| shape_err(format!("input {fi}, output {fo}: {e:#}")))?;
            let out = typed
                .output_fact(0)
                .map_err(|e| shape_err(e.to_string()))?
                .clone();
            if out.datum_type != f32::datum_type() {
                return Err(shape_err(format!("output is {:?}", out.datum_type)));
            }
            let width = out.shape.last().and_then(|d| d.to_usize().ok());
            if out.rank() != 2 || width != Some(ACTION_DIM) {
                return Err(shape_err(format!("output is {:?}", out.shape)));
            }
            typed
                .into_optimized()
                .and_then(|m| m.into_runnable())
                .map_err(|e| model_err(format!("{e:#}")))
        };
        let state = plan(Some(1))?
            .spawn()
            .map_err(|e| model_err(format!("{e:#}")))?;
        let batched = plan(None)?;
        Ok(Self {
            state,
            batched,
            decision_periods,
            obstacle_lead_s,
            over_choice,
            metadata,
            path: p,
        })
    }

    /// Control periods per decision the policy was trained with.
    pub fn decision_periods(&self) -> u32 {
        self.decision_periods
    }

    /// How far ahead the obstacle's position was led in training, s (`cdpr_oac::lead`): the
    /// coordinator must build the state the same way.
    pub fn obstacle_lead_s(&self) -> f64 {
        self.obstacle_lead_s
    }

    /// The choice of passing over it was trained with (`cdpr_oac::over`), if any: the
    /// coordinator must make it the same way.
    pub fn over_choice(&self) -> Option<&OverConfig> {
        self.over_choice.as_ref()
    }

    /// The file's metadata entries.
    pub fn metadata(&self) -> &[(String, String)] {
        &self.metadata
    }

    /// The training configuration recorded in the file (JSON), if any.
    pub fn training_config(&self) -> Option<&str> {
        self.metadata
            .iter()
            .find(|(k, _)| k == META_TRAINING)
            .map(|(_, v)| v.as_str())
    }

    /// The action (m/s, 8 numbers) for one state.
    pub fn act(&mut self, s: &[f32; STATE_DIM]) -> Result<[f32; ACTION_DIM], PolicyError> {
        let input =
            Tensor::from_shape(&[1, STATE_DIM], s).map_err(|e| PolicyError::Run(e.to_string()))?;
        let out = self.state.run(tvec!(input.into_tvalue()));
        Ok(rows(out)?[0])
    }

    /// Actions for a batch of states.
    pub fn act_batch(
        &mut self,
        s: &[[f32; STATE_DIM]],
    ) -> Result<Vec<[f32; ACTION_DIM]>, PolicyError> {
        if s.is_empty() {
            return Ok(Vec::new());
        }
        let flat: Vec<f32> = s.iter().flatten().copied().collect();
        let input = Tensor::from_shape(&[s.len(), STATE_DIM], &flat)
            .map_err(|e| PolicyError::Run(e.to_string()))?;
        rows(self.batched.run(tvec!(input.into_tvalue())))
    }
}

/// The rows of the graph's output `[N, 8]`.
fn rows(out: TractResult<TVec<TValue>>) -> Result<Vec<[f32; ACTION_DIM]>, PolicyError> {
    let out = out.map_err(|e| PolicyError::Run(format!("{e:#}")))?;
    let view = out[0]
        .to_plain_array_view::<f32>()
        .map_err(|e| PolicyError::Run(e.to_string()))?;
    let v: Vec<f32> = view.iter().copied().collect();
    Ok(v.chunks(ACTION_DIM)
        .map(|c| std::array::from_fn(|k| c[k]))
        .collect())
}

/// The learned policy as the coordinator's avoidance controller for `scenario`, with the stall
/// recovery (`cdpr_coordinator::recovery`) where `recovery` is on: the fallback is the teacher
/// the policy was trained with (its file's `imitation.detour`; a file without one gets the
/// default teacher, told the choice of passing over where the policy was trained with it).
pub fn sac_avoidance(
    policy: SacPolicy,
    scenario: &cdpr_proto::scenario::Scenario,
    recovery: bool,
) -> Box<dyn AvoidanceController> {
    let robot = &scenario.params.robot;
    let teacher = policy
        .training_config()
        .and_then(cdpr_teacher::teacher_of)
        .unwrap_or_else(|| cdpr_teacher::DetourConfig {
            over_told: policy.over_choice().is_some(),
            ..Default::default()
        });
    let sac = Box::new(SacController::new(policy, robot.v_max_mps));
    if recovery {
        cdpr_teacher::with_recovery(sac, teacher, robot, scenario.params.sim.control_period_s)
    } else {
        sac
    }
}

/// The learned policy behind the coordinator's avoidance interface. It decides every
/// `decision_periods` calls (as trained) and holds its velocities in between; a failed inference
/// or a non-finite output gives zero velocity for that decision (never garbage) and is counted.
pub struct SacController {
    policy: SacPolicy,
    v_max_mps: f64,
    hold: HeldDecision,
    failures: u64,
}

impl SacController {
    /// The controller for `policy` with the base speed limit `v_max_mps`.
    pub fn new(policy: SacPolicy, v_max_mps: f64) -> Self {
        Self {
            hold: HeldDecision::new(policy.decision_periods()),
            policy,
            v_max_mps,
            failures: 0,
        }
    }

    /// Loads `path` as a controller.
    pub fn load(path: &Path, v_max_mps: f64) -> Result<Self, PolicyError> {
        Ok(Self::new(SacPolicy::load(path)?, v_max_mps))
    }

    /// Decisions that failed (inference error or non-finite output).
    pub fn failures(&self) -> u64 {
        self.failures
    }

    /// The policy.
    pub fn policy(&self) -> &SacPolicy {
        &self.policy
    }
}

impl AvoidanceController for SacController {
    fn name(&self) -> &str {
        "sac"
    }

    /// Trained on targets 0.25-0.50 m behind the obstacle (`cdpr_train::env`).
    fn targets_beyond_obstacles(&self) -> bool {
        true
    }

    fn reset(&mut self) {
        self.hold.reset();
    }

    fn obstacle_lead_s(&self) -> f64 {
        self.policy.obstacle_lead_s()
    }

    fn over_choice(&self) -> Option<OverConfig> {
        self.policy.over_choice().cloned()
    }

    fn act(&mut self, state: &OacState) -> [DVec2; NUM_BASES] {
        let Self {
            policy,
            v_max_mps,
            hold,
            failures,
        } = self;
        hold.next(|| {
            let v = policy
                .act(&state.to_f32())
                .ok()
                .and_then(|a| velocities_of(&a, *v_max_mps));
            v.unwrap_or_else(|| {
                *failures += 1;
                [DVec2::ZERO; NUM_BASES]
            })
        })
    }
}
