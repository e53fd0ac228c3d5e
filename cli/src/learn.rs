//! `cdpr train` and `cdpr eval`: the learned policy's training run, its export, and the seeded
//! evaluation of every controller on the training distribution.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use cdpr_coordinator::avoidance::{AvoidanceController, WithLead};
use cdpr_coordinator::detour::{Detour, DetourConfig};
use cdpr_coordinator::in_process::ControllerKind;
use cdpr_policy::{PolicyWeights, SacController, SacPolicy, onnx};
use cdpr_proto::params::Params;
use cdpr_train::deploy::{
    CoordinatorReport, DeployConfig, ScenarioOutcome, evaluate_in_coordinator,
};
use cdpr_train::env::{EnvConfig, EpisodeStats};
use cdpr_train::eval::{
    ApfController, BatchController, EvalReport, PolicyController, TtcController, detour_controller,
    env_config_of, evaluate, progress_bar,
};
use cdpr_train::trainer::{Checkpoint, RunPaths, TrainConfig, TrainSummary, Trainer};
use serde::{Deserialize, Serialize};

/// The committed model, the default of `--model`.
pub const DEFAULT_MODEL: &str = "models/oac.onnx";

/// Options of `cdpr train`.
pub struct TrainArgs {
    /// 1 or 2 stages.
    pub stages: u8,
    /// Where the ONNX goes (summary and checkpoint beside it).
    pub out: PathBuf,
    /// A TOML file with a `TrainConfig` (defaults otherwise).
    pub config: Option<PathBuf>,
    /// Seed override.
    pub seed: Option<u64>,
    /// Wall-time budget override, minutes.
    pub max_minutes: Option<f64>,
    /// Update budget override.
    pub max_updates: Option<u64>,
    /// Go on from the checkpoint beside `out` if there is one.
    pub resume: bool,
    /// Start from this ONNX file's policy ([`Trainer::set_policy`]).
    pub init_policy: Option<PathBuf>,
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("cannot move into {}", path.display()))
}

/// Writes `w` as the ONNX file `out` with the run's configuration in its metadata.
pub fn export_model(
    w: &PolicyWeights,
    cfg: &TrainConfig,
    out: &Path,
    extra: &[(&str, String)],
) -> Result<()> {
    let json = serde_json::to_string(cfg)?;
    // The lead is named only where there is one: a file without it reads as 0.
    let mut extra = extra.to_vec();
    if cfg.env.obstacle_lead_s > 0.0 {
        extra.push((
            cdpr_policy::onnx::META_OBSTACLE_LEAD,
            cfg.env.obstacle_lead_s.to_string(),
        ));
    }
    if let Some(over) = &cfg.env.over {
        extra.push((
            cdpr_policy::onnx::META_OVER_CHOICE,
            serde_json::to_string(over)?,
        ));
    }
    let bytes = onnx::export(w, cfg.env.decision_periods, &json, &extra)
        .map_err(|e| anyhow::anyhow!("export: {e}"))?;
    write_atomic(out, &bytes)
}

/// `cdpr export`: the policy a checkpoint holds now (a run's last weights, where the exported
/// file is its best evaluation's), as an ONNX file with the run's configuration.
pub fn export_checkpoint(checkpoint: &Path, out: &Path) -> Result<u64> {
    let text = std::fs::read_to_string(checkpoint)
        .with_context(|| format!("cannot read {}", checkpoint.display()))?;
    let ck: Checkpoint = serde_json::from_str(&text)
        .with_context(|| format!("checkpoint {} is unreadable", checkpoint.display()))?;
    let trainer =
        Trainer::resume(&ck, Params::default()).map_err(|e| anyhow::anyhow!("resume: {e}"))?;
    export_model(&trainer.weights(), &ck.config, out, &[])?;
    Ok(trainer.total_updates())
}

/// One member of a soup, as its record lists it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SoupMember {
    /// The file, as given.
    pub file: String,
    /// Its training configuration (from its metadata).
    pub config: TrainConfig,
}

/// What `cdpr soup` wrote: the members whose weights were averaged.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SoupRecord {
    /// The members, in the order given.
    pub members: Vec<SoupMember>,
}

/// Metadata key of a soup: the member files, JSON array.
pub const META_SOUP: &str = "cdpr.soup_members";

/// Where `cdpr soup` writes its record: `<out>.soup.json`.
pub fn soup_record_path(out: &Path) -> PathBuf {
    out.with_extension("soup.json")
}

/// `cdpr soup`: the mean of the members' weights ([`PolicyWeights::mean`]) as one ONNX file.
/// The members must agree on everything that says what the network's input and output mean:
/// the state layout, the decision period, the obstacle's lead, the choice of passing over and
/// the environment they were trained in (from which `cdpr eval` draws its episodes); the output
/// gain and normalisation are checked by the mean. The first member's training configuration
/// goes into the file, the members' names into [`META_SOUP`] and a record beside it.
pub fn soup(members: &[PathBuf], out: &Path) -> Result<SoupRecord> {
    if members.len() < 2 {
        bail!("a soup needs at least two members, {} given", members.len());
    }
    let mut imported = Vec::with_capacity(members.len());
    let mut configs = Vec::with_capacity(members.len());
    for p in members {
        let bytes = std::fs::read(p).with_context(|| format!("cannot read {}", p.display()))?;
        let m = onnx::import(&bytes).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?;
        let json = m
            .meta(onnx::META_TRAINING)
            .with_context(|| format!("{}: no training configuration", p.display()))?;
        let cfg: TrainConfig = serde_json::from_str(json).with_context(|| {
            format!("{}: its training configuration is unreadable", p.display())
        })?;
        imported.push(m);
        configs.push(cfg);
    }
    let keys = [
        onnx::META_LAYOUT,
        onnx::META_DECISION,
        onnx::META_OBSTACLE_LEAD,
        onnx::META_OVER_CHOICE,
    ];
    let env0 = serde_json::to_value(&configs[0].env)?;
    for (k, (m, cfg)) in imported.iter().zip(&configs).enumerate().skip(1) {
        let name = members[k].display();
        for key in keys {
            if m.meta(key) != imported[0].meta(key) {
                bail!(
                    "{name}: {key} is {:?}, {} has {:?}",
                    m.meta(key),
                    members[0].display(),
                    imported[0].meta(key)
                );
            }
        }
        if serde_json::to_value(&cfg.env)? != env0 {
            bail!(
                "{name} was trained in another environment than {}",
                members[0].display()
            );
        }
    }
    let weights: Vec<PolicyWeights> = imported.into_iter().map(|m| m.weights).collect();
    let mean = PolicyWeights::mean(&weights).map_err(|e| anyhow::anyhow!("soup: {e}"))?;
    let record = SoupRecord {
        members: members
            .iter()
            .zip(configs)
            .map(|(p, config)| SoupMember {
                file: p.display().to_string(),
                config,
            })
            .collect(),
    };
    let names: Vec<&str> = record.members.iter().map(|m| m.file.as_str()).collect();
    export_model(
        &mean,
        &record.members[0].config,
        out,
        &[(META_SOUP, serde_json::to_string(&names)?)],
    )?;
    write_atomic(
        &soup_record_path(out),
        serde_json::to_string_pretty(&record)?.as_bytes(),
    )?;
    Ok(record)
}

/// What `cdpr train` did.
pub struct Trained {
    /// The run's summary (also written next to the model).
    pub summary: TrainSummary,
    /// Whether this invocation wrote the model file: a resumed run that found no better policy
    /// (and does not export its last) leaves the earlier file as it was.
    pub wrote_model: bool,
}

/// `cdpr train`.
pub fn train(args: TrainArgs) -> Result<Trained> {
    let mut cfg = match &args.config {
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("cannot read {}", p.display()))?;
            toml::from_str::<TrainConfig>(&text).with_context(|| format!("{}", p.display()))?
        }
        None => TrainConfig::default(),
    };
    if !(1..=2).contains(&args.stages) {
        bail!("--stages {}: expected 1 or 2", args.stages);
    }
    cfg.stages = args.stages;
    if let Some(s) = args.seed {
        cfg.seed = s;
    }
    if let Some(m) = args.max_minutes {
        cfg.max_wall_s = m * 60.0;
    }
    if let Some(u) = args.max_updates {
        cfg.max_updates = u;
    }
    let params = Params::default();
    let paths = RunPaths::for_model(&args.out);
    let mut trainer = if args.resume && paths.checkpoint.exists() {
        let text = std::fs::read_to_string(&paths.checkpoint)?;
        let ck: Checkpoint = serde_json::from_str(&text)
            .with_context(|| format!("checkpoint {} is unreadable", paths.checkpoint.display()))?;
        eprintln!(
            "train: resuming {} at {} updates ({} imitation, {} SAC), {} episodes, stage {}",
            paths.checkpoint.display(),
            ck.updates + ck.bc_updates,
            ck.bc_updates,
            ck.updates,
            ck.episodes,
            ck.stage
        );
        let mut ck = ck;
        // Budgets given on the command line extend a resumed run; a configuration file also
        // sets the teacher and the imitation's and the behaviour cloning's schedule (a second
        // phase).
        ck.config.max_wall_s = cfg.max_wall_s;
        ck.config.max_updates = cfg.max_updates;
        if args.config.is_some() && ck.config.take_phase(&cfg) {
            // Another teacher or output gain: a new phase, whose policy is the one to export
            // (the earlier best imitated the old teacher, or was deployed with another gain).
            eprintln!(
                "train: the teacher's settings or the output gain changed: the best evaluation restarts"
            );
            ck.best = None;
        }
        Trainer::resume(&ck, params).map_err(|e| anyhow::anyhow!("resume: {e}"))?
    } else {
        Trainer::new(cfg.clone(), params)
    };
    if let Some(p) = &args.init_policy {
        let bytes = std::fs::read(p).with_context(|| format!("cannot read {}", p.display()))?;
        let policy = onnx::import(&bytes).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?;
        trainer
            .set_policy(&policy.weights)
            .map_err(|e| anyhow::anyhow!("--init-policy {}: {e}", p.display()))?;
        eprintln!("train: the policy starts from {}", p.display());
    }
    let cfg = trainer.cfg.clone();
    cfg.validate()?;
    eprintln!(
        "train: {} stage(s), seed {}, {} envs, batch {}, {} updates per step, budget {:.0} min / {} updates -> {}",
        cfg.stages,
        cfg.seed,
        cfg.envs,
        cfg.sac.batch,
        cfg.updates_per_step,
        cfg.max_wall_s / 60.0,
        cfg.max_updates,
        args.out.display()
    );
    let out = args.out.clone();
    let ckpt_path = paths.checkpoint.clone();
    let mut save_err = None;
    let mut wrote_model = false;
    let summary = trainer.run(
        |line| eprintln!("train: {line}"),
        |ck, best| {
            let r = (|| -> Result<()> {
                write_atomic(&ckpt_path, serde_json::to_string(ck)?.as_bytes())?;
                if let Some(w) = best {
                    export_model(w, &ck.config, &out, &[])?;
                    wrote_model = true;
                }
                Ok(())
            })();
            if let Err(e) = r {
                save_err = Some(e);
            }
        },
    );
    if let Some(e) = save_err {
        return Err(e.context("saving a checkpoint failed"));
    }
    // No stage-2 evaluation yet (a short run): export the final policy so a file exists.
    if summary.best_eval.is_none() {
        export_model(&trainer.best_weights(), &cfg, &args.out, &[])?;
        wrote_model = true;
    }
    write_atomic(
        &args.out.with_extension("json"),
        serde_json::to_string_pretty(&summary)?.as_bytes(),
    )?;
    Ok(Trained {
        summary,
        wrote_model,
    })
}

/// Which controller `cdpr eval` drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EvalController {
    /// The learned policy from an ONNX file (tract).
    Sac,
    /// The artificial potential field.
    Apf,
    /// The tracking controller alone.
    Ttc,
    /// The scripted detour planner (the teacher of training).
    Detour,
}

impl EvalController {
    /// The name reports give it.
    pub fn name(self) -> &'static str {
        match self {
            EvalController::Sac => "sac",
            EvalController::Apf => "apf",
            EvalController::Ttc => "ttc",
            EvalController::Detour => "detour",
        }
    }
}

/// Options of `cdpr eval`.
pub struct EvalArgs {
    /// Controller.
    pub controller: EvalController,
    /// ONNX file for `sac`.
    pub model: PathBuf,
    /// Settings of `detour`.
    pub detour: DetourConfig,
    /// Episodes.
    pub episodes: usize,
    /// Seed of the episodes.
    pub seed: u64,
    /// Without observation noise, latency and base lag.
    pub nominal: bool,
    /// The obstacle's lead in the state of a classical controller's episodes (or, with
    /// `--in-coordinator`, in the coordinator's state for it), s (`EnvConfig::obstacle_lead_s`;
    /// a policy's is its file's).
    pub obstacle_lead_s: Option<f64>,
    /// Progress bar on stderr.
    pub progress: bool,
}

/// Why the TTC alone takes no `--obstacle-lead-s`.
const NOTHING_TO_LEAD: &str =
    "--obstacle-lead-s: the TTC alone has no avoidance controller to lead it for";

/// The avoidance controller of an in-process run (`cdpr run --obstacle-lead-s`) seeing the
/// obstacle led `lead_s` ahead ([`classical_lead`]); the TTC alone (`None`) has none to lead it
/// for.
pub fn led_avoidance(
    avoidance: Option<Box<dyn AvoidanceController>>,
    lead_s: f64,
    controller: EvalController,
) -> Result<Box<dyn AvoidanceController>> {
    let lead_s = classical_lead(lead_s, controller)?;
    match avoidance {
        Some(a) => Ok(Box::new(WithLead::new(a, lead_s))),
        None => bail!(NOTHING_TO_LEAD),
    }
}

/// `--obstacle-lead-s` for a classical controller, checked: at most `cdpr_sim::lead::MAX_LEAD_S`;
/// refused for a policy, which sees the obstacle as it was trained (its file says how).
fn classical_lead(lead_s: f64, controller: EvalController) -> Result<f64> {
    if controller == EvalController::Sac {
        bail!(
            "--obstacle-lead-s: a policy sees the obstacle as it was trained (its file says how)"
        );
    }
    cdpr_proto::error::check_range("--obstacle-lead-s", lead_s, 0.0, cdpr_sim::lead::MAX_LEAD_S)?;
    Ok(lead_s)
}

/// `cdpr eval --in-coordinator`: random scenarios like the paper's experiments, with the
/// training episodes' obstacles, through the full in-process coordinator (TTC, fusion, target
/// handling) with `args.controller` as its avoidance controller.
pub fn eval_in_coordinator(args: &EvalArgs) -> Result<(CoordinatorReport, Vec<ScenarioOutcome>)> {
    // A classical controller may see the obstacle led as the policy does (the coordinator leads
    // it for any controller that asks); a policy's lead is its file's.
    let lead = match (args.obstacle_lead_s, args.controller) {
        (None, _) => None,
        (Some(_), EvalController::Ttc) => bail!(NOTHING_TO_LEAD),
        (Some(l), c) => Some(classical_lead(l, c)?),
    };
    let mut env_cfg = EnvConfig::default();
    // The policy's file, read and checked once; each scenario gets a fresh controller from the
    // same bytes.
    let mut model_bytes = Vec::new();
    if args.controller == EvalController::Sac {
        model_bytes = std::fs::read(&args.model)
            .with_context(|| format!("cannot read {}", args.model.display()))?;
        env_cfg = env_config_of(&SacPolicy::from_bytes(&model_bytes, &args.model)?);
    }
    let name = args.controller.name();
    let model = args.model.clone();
    let detour = args.detour.clone();
    let controller = args.controller;
    let mut make =
        move |s: &cdpr_proto::scenario::Scenario| -> Option<Box<dyn AvoidanceController>> {
            let c: Option<Box<dyn AvoidanceController>> = match controller {
                EvalController::Sac => {
                    let p = SacPolicy::from_bytes(&model_bytes, &model)
                        .expect("the same bytes were loaded and checked above");
                    Some(Box::new(SacController::new(p, s.params.robot.v_max_mps)))
                }
                EvalController::Apf => ControllerKind::Apf.avoidance(s),
                EvalController::Ttc => None,
                EvalController::Detour => {
                    Some(Box::new(Detour::new(detour.clone(), &s.params.robot)))
                }
            };
            match lead {
                Some(l) => c.map(|c| Box::new(WithLead::new(c, l)) as Box<dyn AvoidanceController>),
                None => c,
            }
        };
    let label = format!("eval {name} in the coordinator");
    let mut bar = progress_bar(&label);
    let progress = args.progress;
    Ok(evaluate_in_coordinator(
        name,
        &mut make,
        &DeployConfig::default(),
        &env_cfg,
        args.episodes,
        args.seed,
        |d, t| {
            if progress {
                bar(d, t)
            }
        },
    )?)
}

/// The detour planner's settings from a TOML file (`DetourConfig`), or its defaults.
pub fn detour_config(path: Option<&Path>) -> Result<DetourConfig> {
    let Some(p) = path else {
        return Ok(DetourConfig::default());
    };
    let text = std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
    toml::from_str(&text).with_context(|| format!("{}", p.display()))
}

/// `cdpr eval`.
pub fn eval(args: &EvalArgs) -> Result<(EvalReport, Vec<EpisodeStats>)> {
    let params = Params::default();
    let mut env_cfg = EnvConfig::default();
    let mut ctrl: Box<dyn BatchController> = match args.controller {
        EvalController::Sac => {
            let p = SacPolicy::load(&args.model)?;
            env_cfg = env_config_of(&p);
            Box::new(PolicyController {
                decision_periods: p.decision_periods(),
                policy: p,
                name: "sac".into(),
            })
        }
        EvalController::Apf => Box::new(ApfController::new(&params)),
        EvalController::Ttc => Box::new(TtcController::new(&params)),
        EvalController::Detour => Box::new(detour_controller(
            &params,
            args.detour.clone(),
            env_cfg.decision_periods,
        )),
    };
    if let Some(lead) = args.obstacle_lead_s {
        env_cfg.obstacle_lead_s = classical_lead(lead, args.controller)?;
    }
    if args.controller == EvalController::Detour {
        // A teacher told the choice through the target's height: the episodes make it, as the
        // coordinator would for it.
        let teacher = Detour::new(args.detour.clone(), &params.robot);
        if let Some(over) = teacher.over_choice() {
            env_cfg.over.get_or_insert(over);
        }
    }
    if args.nominal {
        env_cfg = env_cfg.nominal();
    }
    let label = format!("eval {}", ctrl.name());
    let mut bar = progress_bar(&label);
    let progress = args.progress;
    Ok(evaluate(
        ctrl.as_mut(),
        &env_cfg,
        &params,
        args.episodes,
        args.seed,
        50,
        |d, t| {
            if progress {
                bar(d, t)
            }
        },
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn in_coordinator(controller: EvalController, lead: Option<f64>) -> Result<usize> {
        let args = EvalArgs {
            controller,
            model: PathBuf::from("no-such-model.onnx"),
            detour: DetourConfig::default(),
            episodes: 0,
            seed: 1,
            nominal: false,
            obstacle_lead_s: lead,
            progress: false,
        };
        Ok(eval_in_coordinator(&args)?.1.len())
    }

    #[test]
    fn a_lead_inside_the_coordinator_is_for_the_classical_avoidance_controllers_only() {
        for c in [EvalController::Detour, EvalController::Apf] {
            assert_eq!(in_coordinator(c, Some(0.5)).unwrap(), 0);
        }
        let err = in_coordinator(EvalController::Sac, Some(0.5)).unwrap_err();
        assert!(format!("{err:#}").contains("its file"), "{err:#}");
        let err = in_coordinator(EvalController::Ttc, Some(0.5)).unwrap_err();
        assert!(format!("{err:#}").contains("TTC alone"), "{err:#}");
        let err = in_coordinator(EvalController::Detour, Some(9.0)).unwrap_err();
        assert!(format!("{err:#}").contains("--obstacle-lead-s"), "{err:#}");
        let err = in_coordinator(EvalController::Detour, Some(f64::NAN)).unwrap_err();
        assert!(format!("{err:#}").contains("--obstacle-lead-s"), "{err:#}");
    }

    #[test]
    fn a_lead_on_the_training_episodes_is_for_the_classical_controllers_only() {
        let args = |controller, lead| EvalArgs {
            controller,
            model: Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/oac.onnx"),
            detour: DetourConfig::default(),
            episodes: 0,
            seed: 1,
            nominal: false,
            obstacle_lead_s: Some(lead),
            progress: false,
        };
        for c in [
            EvalController::Detour,
            EvalController::Apf,
            EvalController::Ttc,
        ] {
            assert_eq!(eval(&args(c, 0.5)).unwrap().1.len(), 0);
            let err = eval(&args(c, -0.1)).unwrap_err();
            assert!(format!("{err:#}").contains("--obstacle-lead-s"), "{err:#}");
        }
        let err = eval(&args(EvalController::Sac, 0.5)).unwrap_err();
        assert!(format!("{err:#}").contains("its file"), "{err:#}");
    }

    #[test]
    fn an_in_process_run_leads_the_obstacle_for_a_classical_controller_only() {
        let robot = Params::default().robot;
        let detour = || -> Option<Box<dyn AvoidanceController>> {
            Some(Box::new(Detour::new(DetourConfig::default(), &robot)))
        };
        let led = led_avoidance(detour(), 0.5, EvalController::Detour).unwrap();
        assert_eq!((led.name(), led.obstacle_lead_s()), ("detour", 0.5));
        let err = led_avoidance(None, 0.5, EvalController::Ttc).err().unwrap();
        assert!(format!("{err:#}").contains("TTC alone"), "{err:#}");
        let err = led_avoidance(detour(), 0.5, EvalController::Sac)
            .err()
            .unwrap();
        assert!(format!("{err:#}").contains("its file"), "{err:#}");
        let err = led_avoidance(detour(), 6.0, EvalController::Detour)
            .err()
            .unwrap();
        assert!(format!("{err:#}").contains("--obstacle-lead-s"), "{err:#}");
    }

    #[test]
    fn export_writes_the_checkpoints_policy_and_refuses_a_bad_file() {
        let dir = std::env::temp_dir().join(format!("cdpr-export-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let t = Trainer::new(TrainConfig::default(), Params::default());
        let ck = t.checkpoint(0.0);
        let ck_path = dir.join("run.ckpt.json");
        std::fs::write(&ck_path, serde_json::to_string(&ck).unwrap()).unwrap();
        let out = dir.join("last.onnx");
        assert_eq!(export_checkpoint(&ck_path, &out).unwrap(), 0);
        // The same bytes as exporting the trainer's weights directly.
        let direct = dir.join("direct.onnx");
        export_model(&t.weights(), &ck.config, &direct, &[]).unwrap();
        assert_eq!(
            std::fs::read(&out).unwrap(),
            std::fs::read(&direct).unwrap()
        );
        SacPolicy::load(&out).unwrap();
        // A missing or unreadable checkpoint: a clear error, nothing written.
        let err = export_checkpoint(&dir.join("nope.json"), &dir.join("x.onnx")).unwrap_err();
        assert!(format!("{err:#}").contains("cannot read"), "{err:#}");
        std::fs::write(dir.join("bad.json"), "{").unwrap();
        let err = export_checkpoint(&dir.join("bad.json"), &dir.join("x.onnx")).unwrap_err();
        assert!(format!("{err:#}").contains("unreadable"), "{err:#}");
        assert!(!dir.join("x.onnx").exists());
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_soup_averages_its_members_and_refuses_ones_that_disagree() {
        let dir = std::env::temp_dir().join(format!("cdpr-soup-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let member = |name: &str, edit: &dyn Fn(&mut TrainConfig)| {
            let mut cfg = TrainConfig::default();
            edit(&mut cfg);
            let t = Trainer::new(cfg.clone(), Params::default());
            let p = dir.join(name);
            export_model(&t.weights(), &cfg, &p, &[]).unwrap();
            (p, t.weights())
        };
        let led = |seed| {
            move |c: &mut TrainConfig| {
                c.seed = seed;
                c.env.obstacle_lead_s = 0.5;
            }
        };
        let (a, wa) = member("a.onnx", &led(1));
        let (b, wb) = member("b.onnx", &led(2));
        let (c, wc) = member("c.onnx", &led(3));
        let out = dir.join("soup.onnx");
        let record = soup(&[a.clone(), b.clone(), c.clone()], &out).unwrap();
        assert_eq!(record.members.len(), 3);
        assert_eq!(record.members[1].config.seed, 2);
        let got = onnx::import(&std::fs::read(&out).unwrap()).unwrap();
        assert_eq!(got.weights, PolicyWeights::mean(&[wa, wb, wc]).unwrap());
        assert_eq!(got.meta(onnx::META_OBSTACLE_LEAD), Some("0.5"));
        assert!(got.meta(META_SOUP).unwrap().contains("b.onnx"));
        let written: SoupRecord =
            serde_json::from_str(&std::fs::read_to_string(soup_record_path(&out)).unwrap())
                .unwrap();
        assert_eq!(written, record);
        let p = SacPolicy::load(&out).unwrap();
        assert_eq!(env_config_of(&p).obstacle_lead_s, 0.5);

        // Members that mean other things by their inputs or outputs are not averaged, and
        // nothing is written.
        let out2 = dir.join("refused.onnx");
        let (unled, _) = member("unled.onnx", &|c| c.seed = 4);
        let err = soup(&[a.clone(), unled], &out2).unwrap_err();
        assert!(
            format!("{err:#}").contains(onnx::META_OBSTACLE_LEAD),
            "{err:#}"
        );
        let (wider, _) = member("wider.onnx", &|c| {
            led(5)(c);
            c.env.lateral_offset_m = 0.3;
        });
        let err = soup(&[a.clone(), wider], &out2).unwrap_err();
        assert!(
            format!("{err:#}").contains("another environment"),
            "{err:#}"
        );
        let (gained, _) = member("gained.onnx", &|c| {
            led(6)(c);
            c.output_gain = 1.1;
        });
        let err = soup(&[a.clone(), gained], &out2).unwrap_err();
        assert!(format!("{err:#}").contains("action scale"), "{err:#}");
        let err = soup(std::slice::from_ref(&a), &out2).unwrap_err();
        assert!(format!("{err:#}").contains("at least two"), "{err:#}");
        let err = soup(&[a.clone(), dir.join("nope.onnx")], &out2).unwrap_err();
        assert!(format!("{err:#}").contains("cannot read"), "{err:#}");
        std::fs::write(dir.join("junk.onnx"), b"junk").unwrap();
        let err = soup(&[a, dir.join("junk.onnx")], &out2).unwrap_err();
        assert!(format!("{err:#}").contains("junk.onnx"), "{err:#}");
        assert!(!out2.exists());
        std::fs::remove_dir_all(&dir).ok();
    }
}
