//! A run's files: the exported policy (ONNX with the run's configuration in its metadata), the
//! checkpoint, the summary, and the configuration file a run starts from.

use std::path::{Path, PathBuf};

use cdpr_policy::{PolicyWeights, onnx};
use cdpr_proto::params::Params;
use serde::Serialize;

use crate::config::TrainConfig;
use crate::error::TrainError;
use crate::record::Checkpoint;
use crate::trainer::Trainer;

/// Writes `bytes` to `path` through a temporary file beside it, so that a reader (or an
/// interrupted run) never sees half a file; creates the folder.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), TrainError> {
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| TrainError::Io { path, source }
    };
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(io(dir))?;
    }
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).map_err(io(&tmp))?;
    std::fs::rename(&tmp, path).map_err(io(path))
}

/// Writes `value` as pretty JSON to `path` ([`write_atomic`]).
pub fn write_json(path: &Path, value: &impl Serialize) -> Result<(), TrainError> {
    let text = serde_json::to_string_pretty(value).map_err(|source| TrainError::Json {
        path: path.to_path_buf(),
        source,
    })?;
    write_atomic(path, text.as_bytes())
}

/// Reads a file whole.
pub fn read(path: &Path) -> Result<Vec<u8>, TrainError> {
    std::fs::read(path).map_err(|source| TrainError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Reads a training configuration (TOML, grouped or in the older flat layout).
pub fn read_config(path: &Path) -> Result<TrainConfig, TrainError> {
    let text = String::from_utf8_lossy(&read(path)?).into_owned();
    toml::from_str(&text).map_err(|e| {
        TrainError::Config(cdpr_proto::ConfigError::Parse {
            origin: path.display().to_string(),
            message: e.to_string(),
        })
    })
}

/// Reads a checkpoint (`<out>.ckpt.json`).
pub fn read_checkpoint(path: &Path) -> Result<Checkpoint, TrainError> {
    serde_json::from_slice(&read(path)?).map_err(|source| TrainError::Json {
        path: path.to_path_buf(),
        source,
    })
}

/// Writes `w` as the ONNX file `out` with the run's configuration in its metadata (and, where
/// the run has them, the obstacle's lead and the choice of passing over, which the runtime
/// reads), plus `extra` entries.
pub fn export_policy(
    w: &PolicyWeights,
    cfg: &TrainConfig,
    out: &Path,
    extra: &[(&str, String)],
) -> Result<(), TrainError> {
    let json = serde_json::to_string(cfg).map_err(TrainError::TrainingConfig)?;
    // The lead is named only where there is one: a file without it reads as 0.
    let mut extra = extra.to_vec();
    if cfg.env.obstacle_lead_s > 0.0 {
        extra.push((
            onnx::META_OBSTACLE_LEAD,
            cfg.env.obstacle_lead_s.to_string(),
        ));
    }
    if let Some(over) = &cfg.env.over {
        extra.push((
            onnx::META_OVER_CHOICE,
            serde_json::to_string(over).map_err(TrainError::TrainingConfig)?,
        ));
    }
    let bytes = onnx::export(w, cfg.env.decision_periods, &json, &extra)?;
    write_atomic(out, &bytes)
}

/// `cdpr export`: the policy a checkpoint holds now (a run's last weights, where the exported
/// file is its best evaluation's), as an ONNX file with the run's configuration. Returns the
/// checkpoint's updates.
pub fn export_checkpoint(checkpoint: &Path, out: &Path) -> Result<u64, TrainError> {
    let ck = read_checkpoint(checkpoint)?;
    let trainer = Trainer::resume(&ck, Params::default())?;
    export_policy(&trainer.weights(), &ck.config, out, &[])?;
    Ok(trainer.total_updates())
}

/// Where a run writes beside its model `<out>`: `<out>.ckpt.json` (checkpoint) and
/// `<out>.json` (summary).
#[derive(Debug, Clone)]
pub struct RunPaths {
    /// The ONNX file.
    pub model: PathBuf,
    /// Checkpoint file.
    pub checkpoint: PathBuf,
    /// Summary file.
    pub summary: PathBuf,
}

impl RunPaths {
    /// Paths next to the model file.
    pub fn for_model(model: &Path) -> Self {
        Self {
            model: model.to_path_buf(),
            checkpoint: model.with_extension("ckpt.json"),
            summary: model.with_extension("json"),
        }
    }
}
