//! `cdpr train` and `cdpr eval`: the learned policy's training run, its export, and the seeded
//! evaluation of every controller on the training distribution.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use cdpr_coordinator::ControllerKind;
use cdpr_coordinator::avoidance::{AvoidanceController, WithLead};
use cdpr_policy::SacPolicy;
use cdpr_proto::params::Params;
use cdpr_teacher::{Detour, DetourConfig};
use cdpr_train::deploy::{
    CoordinatorEval, CoordinatorReport, DeployConfig, ScenarioOutcome, evaluate_in_coordinator,
};
use cdpr_train::env::{EnvConfig, EpisodeStats};
use cdpr_train::eval::{
    ApfController, BatchController, EvalReport, PolicyController, TtcController, detour_controller,
    env_config_of, evaluate, progress_bar,
};
use cdpr_train::run::{self, RunOptions, Trained};

/// The committed model, the default of `--model` (built into the binary: see
/// [`cdpr_policy::read_policy`]).
pub const DEFAULT_MODEL: &str = cdpr_policy::DEFAULT_POLICY_PATH;

/// `cdpr train`: prepares the run ([`cdpr_train::run::prepare`]), says what it runs, and runs
/// it, with progress on stderr.
pub fn train(options: &RunOptions) -> Result<Trained> {
    let trainer = run::prepare(options, |line| eprintln!("train: {line}"))?;
    let cfg = &trainer.cfg;
    eprintln!(
        "train: {} stage(s), seed {}, {} envs, batch {}, {} updates per step, budget {:.0} min / {} updates -> {}",
        cfg.stages,
        cfg.seed,
        cfg.schedule.envs,
        cfg.sac.batch,
        cfg.schedule.updates_per_step,
        cfg.schedule.max_wall_s / 60.0,
        cfg.schedule.max_updates,
        options.out.display()
    );
    Ok(run::run(trainer, options, |line| {
        eprintln!("train: {line}")
    })?)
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
    /// The safety shield on the commands (in the coordinator) or on the actions (in the
    /// training episodes).
    pub shield: bool,
    /// The stall recovery for `sac` with `--in-coordinator`.
    pub recovery: bool,
    /// The crossing gate with `--in-coordinator`.
    pub gate: bool,
    /// Which random scenarios with `--in-coordinator`.
    pub mix: cdpr_train::deploy::ScenarioMix,
    /// Scenarios run at once with `--in-coordinator`.
    pub threads: usize,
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

/// `--obstacle-lead-s` for a classical controller, checked: at most `cdpr_oac::lead::MAX_LEAD_S`;
/// refused for a policy, which sees the obstacle as it was trained (its file says how).
fn classical_lead(lead_s: f64, controller: EvalController) -> Result<f64> {
    if controller == EvalController::Sac {
        bail!(
            "--obstacle-lead-s: a policy sees the obstacle as it was trained (its file says how)"
        );
    }
    cdpr_proto::error::check_range("--obstacle-lead-s", lead_s, 0.0, cdpr_oac::lead::MAX_LEAD_S)?;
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
        model_bytes = cdpr_policy::read_policy(&args.model)?.into_owned();
        env_cfg = env_config_of(&SacPolicy::from_bytes(&model_bytes, &args.model)?)?;
    }
    let name = args.controller.name();
    let model = args.model.clone();
    let detour = args.detour.clone();
    let controller = args.controller;
    let recovery = args.recovery;
    let make = move |s: &cdpr_proto::scenario::Scenario| -> Option<Box<dyn AvoidanceController>> {
        let c: Option<Box<dyn AvoidanceController>> = match controller {
            EvalController::Sac => {
                let p = SacPolicy::from_bytes(&model_bytes, &model)
                    .expect("the same bytes were loaded and checked above");
                Some(cdpr_policy::sac_avoidance(p, s, recovery))
            }
            EvalController::Apf => cdpr_closed_loop::avoidance(ControllerKind::Apf, s),
            EvalController::Ttc => None,
            EvalController::Detour => Some(Box::new(Detour::new(detour.clone(), &s.params.robot))),
        };
        match lead {
            Some(l) => c.map(|c| Box::new(WithLead::new(c, l)) as Box<dyn AvoidanceController>),
            None => c,
        }
    };
    let label = format!("eval {name} in the coordinator");
    let mut bar = progress_bar(&label);
    let progress = args.progress;
    let eval = coordinator_eval(args, env_cfg);
    Ok(evaluate_in_coordinator(name, &make, &eval, |d, t| {
        if progress {
            bar(d, t)
        }
    })?)
}

/// What `cdpr eval --in-coordinator` runs, for the training episodes' obstacles `env`.
fn coordinator_eval(args: &EvalArgs, env: EnvConfig) -> CoordinatorEval {
    CoordinatorEval {
        deploy: DeployConfig::default(),
        env,
        mix: args.mix,
        shield: args.shield,
        gate: args.gate,
        n: args.episodes,
        seed: args.seed,
        threads: args.threads,
    }
}

/// `cdpr eval --in-coordinator --failures DIR`: each failed scenario as a scenario file.
pub fn write_failures(args: &EvalArgs, outcomes: &[ScenarioOutcome], dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let mut env = EnvConfig::default();
    if args.controller == EvalController::Sac {
        env = env_config_of(&SacPolicy::load(&args.model)?)?;
    }
    let eval = coordinator_eval(args, env);
    for o in outcomes.iter().filter(|o| !o.success()) {
        let text = cdpr_train::deploy::evaluation_scenario_text(&eval, o.index)?;
        let path = dir.join(format!("failed-{}.toml", o.index));
        std::fs::write(&path, text).with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(())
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
            env_cfg = env_config_of(&p)?;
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
    env_cfg.shield = args.shield;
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
            shield: true,
            recovery: true,
            gate: true,
            mix: cdpr_train::deploy::ScenarioMix::Paper,
            threads: 1,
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
            shield: true,
            recovery: true,
            gate: true,
            mix: cdpr_train::deploy::ScenarioMix::Paper,
            threads: 1,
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
}
