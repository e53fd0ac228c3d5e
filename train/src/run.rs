//! A training run from its files, as `cdpr train` starts it: a fresh run or one resumed from
//! its checkpoint, a next phase from a configuration file, a given starting policy, then the
//! loop, saving checkpoints and the exported policy as it goes.

use std::path::PathBuf;

use cdpr_policy::onnx;
use cdpr_proto::params::Params;

use crate::config::TrainConfig;
use crate::error::TrainError;
use crate::files::{
    RunPaths, export_policy, read, read_checkpoint, read_config, write_atomic, write_json,
};
use crate::record::TrainSummary;
use crate::trainer::Trainer;

/// What to run.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// 1 or 2 stages.
    pub stages: u8,
    /// Where the ONNX goes (summary and checkpoint beside it: [`RunPaths`]).
    pub out: PathBuf,
    /// A TOML file of settings ([`TrainConfig`]; its defaults otherwise). With `resume` it sets
    /// the next phase ([`TrainConfig::take_phase`]).
    pub config: Option<PathBuf>,
    /// Seed override.
    pub seed: Option<u64>,
    /// Wall-time budget override, s.
    pub max_wall_s: Option<f64>,
    /// Update budget override.
    pub max_updates: Option<u64>,
    /// Go on from the checkpoint beside `out` if there is one.
    pub resume: bool,
    /// Start from this ONNX file's policy ([`Trainer::set_policy`]).
    pub init_policy: Option<PathBuf>,
}

/// What a run did.
#[derive(Debug, Clone)]
pub struct Trained {
    /// The run's summary (also written next to the model).
    pub summary: TrainSummary,
    /// Whether this invocation wrote the model file: a resumed run that found no better policy
    /// (and does not export its last) leaves the earlier file as it was.
    pub wrote_model: bool,
}

/// The configuration `options` ask for: the file's (or the defaults) with the command line's
/// overrides.
pub fn configuration(options: &RunOptions) -> Result<TrainConfig, TrainError> {
    let mut cfg = match &options.config {
        Some(p) => read_config(p)?,
        None => TrainConfig::default(),
    };
    if !(1..=2).contains(&options.stages) {
        return Err(TrainError::Stages(options.stages));
    }
    cfg.stages = options.stages;
    if let Some(s) = options.seed {
        cfg.seed = s;
    }
    if let Some(w) = options.max_wall_s {
        cfg.schedule.max_wall_s = w;
    }
    if let Some(u) = options.max_updates {
        cfg.schedule.max_updates = u;
    }
    Ok(cfg)
}

/// The trainer `options` ask for, before it runs: fresh, or resumed from the checkpoint beside
/// `out` (its budgets extended to the configuration's; a configuration file sets the next
/// phase, and a changed teacher, lead, choice or output gain restarts the best evaluation),
/// then given the starting policy if one is named. `log` gets what was done.
pub fn prepare(options: &RunOptions, mut log: impl FnMut(&str)) -> Result<Trainer, TrainError> {
    let cfg = configuration(options)?;
    let params = Params::default();
    let paths = RunPaths::for_model(&options.out);
    let mut trainer = if options.resume && paths.checkpoint.exists() {
        let mut ck = read_checkpoint(&paths.checkpoint)?;
        log(&format!(
            "resuming {} at {} updates ({} imitation, {} SAC), {} episodes, stage {}",
            paths.checkpoint.display(),
            ck.updates + ck.bc_updates,
            ck.bc_updates,
            ck.updates,
            ck.episodes,
            ck.stage
        ));
        // Budgets given on the command line extend a resumed run.
        ck.config.schedule.max_wall_s = cfg.schedule.max_wall_s;
        ck.config.schedule.max_updates = cfg.schedule.max_updates;
        if options.config.is_some() && ck.config.take_phase(&cfg) {
            // Another teacher or output gain: a new phase, whose policy is the one to export
            // (the earlier best imitated the old teacher, or was deployed with another gain).
            log("the teacher's settings or the output gain changed: the best evaluation restarts");
            ck.best = None;
        }
        Trainer::resume(&ck, params)?
    } else {
        Trainer::new(cfg, params)
    };
    if let Some(p) = &options.init_policy {
        let policy = onnx::import(&read(p)?).map_err(|e| TrainError::from(e).in_file(p))?;
        trainer
            .set_policy(&policy.weights)
            .map_err(|e| e.in_file(p))?;
        log(&format!("the policy starts from {}", p.display()));
    }
    trainer.cfg.validate()?;
    Ok(trainer)
}

/// Runs `trainer` to its end ([`Trainer::run`]), writing each checkpoint and each new best
/// policy as it goes, then the summary; `log` gets the progress lines.
pub fn run(
    mut trainer: Trainer,
    options: &RunOptions,
    mut log: impl FnMut(&str),
) -> Result<Trained, TrainError> {
    let paths = RunPaths::for_model(&options.out);
    let mut save_err = None;
    let mut wrote_model = false;
    let summary = trainer.run(&mut log, |ck, best| {
        let r = (|| -> Result<(), TrainError> {
            let json = serde_json::to_string(ck).map_err(|source| TrainError::Json {
                path: paths.checkpoint.clone(),
                source,
            })?;
            write_atomic(&paths.checkpoint, json.as_bytes())?;
            if let Some(w) = best {
                export_policy(w, &ck.config, &paths.model, &[])?;
                wrote_model = true;
            }
            Ok(())
        })();
        if let Err(e) = r {
            save_err = Some(e);
        }
    });
    if let Some(e) = save_err {
        return Err(e);
    }
    // No stage-2 evaluation yet (a short run): export the final policy so a file exists.
    if summary.best_eval.is_none() {
        export_policy(&trainer.best_weights(), &trainer.cfg, &paths.model, &[])?;
        wrote_model = true;
    }
    write_json(&paths.summary, &summary)?;
    Ok(Trained {
        summary,
        wrote_model,
    })
}
