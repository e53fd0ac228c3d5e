//! `cdpr`: the project's command line.
//!
//! - `cdpr run SCENARIO.toml --in-process [--controller ttc|apf] [--summary OUT.json]
//!   [--plot OUT.svg]`: the closed loop sim + coordinator in one process.
//! - `cdpr run SCENARIO.toml --distributed`: the same over Zenoh, one process per node.
//! - `cdpr train --stages 2 --out models/oac.onnx`: train the learned policy, export it.
//! - `cdpr eval --controller sac|apf|ttc --episodes N --seed S --json OUT`: seeded episodes.
//! - `cdpr bench`: speed figures as one JSON object.

use cdpr::learn::{self, DEFAULT_MODEL, EvalArgs, EvalController};
use cdpr::{launch, plot};

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use cdpr_closed_loop::{self as in_process, InProcessRun};
use cdpr_coordinator::ControllerKind;
use cdpr_coordinator::CycleOutput;
use cdpr_coordinator::avoidance::AvoidanceController;
use cdpr_net::Clock;
use cdpr_policy::SacController;
use cdpr_proto::scenario::Scenario;
use cdpr_sim::run::Progress;
use cdpr_teacher::Detour;
use clap::{Parser, Subcommand, ValueEnum};

#[derive(Parser)]
#[command(
    name = "cdpr",
    version,
    about = "CDPR with four mobile bases: run, plot, benchmark"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// Which controllers move the bases (see `cdpr_coordinator::ControllerKind`).
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum ControllerArg {
    /// The tracking controller alone (no obstacle avoidance, no target reset).
    Ttc,
    /// TTC fused with the artificial-potential-field avoidance baseline.
    Apf,
    /// TTC fused with the learned SAC policy (`--model`; default: the committed one, built in).
    Sac,
    /// TTC fused with the scripted detour planner that teaches the policy.
    Detour,
}

impl ControllerArg {
    fn name(self) -> &'static str {
        match self {
            ControllerArg::Ttc => "ttc",
            ControllerArg::Apf => "apf",
            ControllerArg::Sac => "sac",
            ControllerArg::Detour => "detour",
        }
    }

    /// The same controller as `cdpr eval` names it.
    fn eval_kind(self) -> EvalController {
        match self {
            ControllerArg::Ttc => EvalController::Ttc,
            ControllerArg::Apf => EvalController::Apf,
            ControllerArg::Sac => EvalController::Sac,
            ControllerArg::Detour => EvalController::Detour,
        }
    }

    /// The avoidance controller for an in-process run.
    fn avoidance(
        self,
        scenario: &Scenario,
        model: &Path,
        detour: Option<&Path>,
    ) -> Result<Option<Box<dyn AvoidanceController>>> {
        Ok(match self {
            ControllerArg::Ttc => cdpr_closed_loop::avoidance(ControllerKind::Ttc, scenario),
            ControllerArg::Apf => cdpr_closed_loop::avoidance(ControllerKind::Apf, scenario),
            ControllerArg::Detour => Some(Box::new(Detour::new(
                learn::detour_config(detour)?,
                &scenario.params.robot,
            ))),
            ControllerArg::Sac => Some(Box::new(SacController::load(
                model,
                scenario.params.robot.v_max_mps,
            )?)),
        })
    }
}

/// Which controller `cdpr eval` drives.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum EvalControllerArg {
    /// The learned policy alone (`--model`).
    Sac,
    /// The artificial potential field alone.
    Apf,
    /// The tracking controller alone, straight at the target.
    Ttc,
    /// The scripted detour planner that teaches the policy.
    Detour,
}

/// The scenario of the main job (`cdpr demo`): the paper's low-obstacle experiment.
const DEMO_SCENARIO: &str = "scenarios/low-obstacle.toml";

/// [`DEMO_SCENARIO`], built in, for a `cdpr` run outside the repository.
const BUILTIN_DEMO_SCENARIO: &str = include_str!("../../scenarios/low-obstacle.toml");

/// The demo's scenario file: [`DEMO_SCENARIO`] where it is (a run at the repository's root),
/// else the built-in copy written to a temporary file, which the nodes read.
fn demo_scenario() -> Result<PathBuf> {
    let here = PathBuf::from(DEMO_SCENARIO);
    if here.exists() {
        return Ok(here);
    }
    let p = std::env::temp_dir().join(format!(
        "cdpr-demo-{}-low-obstacle.toml",
        std::process::id()
    ));
    std::fs::write(&p, BUILTIN_DEMO_SCENARIO)
        .with_context(|| format!("cannot write the demo's scenario to {}", p.display()))?;
    Ok(p)
}

#[derive(Subcommand)]
enum Command {
    /// Run a scenario: sim and coordinator in one process, as fast as the machine allows.
    Run {
        /// Scenario file (TOML, see docs/SCENARIOS.md).
        scenario: PathBuf,
        /// Run sim and coordinator in this process.
        #[arg(
            long,
            conflicts_with = "distributed",
            required_unless_present = "distributed"
        )]
        in_process: bool,
        /// Run the sim, four base agents and the coordinator as separate processes on localhost
        /// over Zenoh.
        #[arg(long)]
        distributed: bool,
        /// Clock of a distributed run: `realtime`, or `lockstep` (deterministic, as fast as the
        /// machine allows).
        #[arg(long, value_enum, default_value_t = Clock::Realtime)]
        clock: Clock,
        /// Which controller moves the bases (default: `sac`, the committed policy).
        #[arg(long, value_enum)]
        controller: Option<ControllerArg>,
        /// The learned policy for `--controller sac`.
        #[arg(long, default_value = DEFAULT_MODEL)]
        model: PathBuf,
        /// Settings of `--controller detour` (TOML of `DetourConfig`; default: its defaults).
        #[arg(long)]
        detour_config: Option<PathBuf>,
        /// For `--controller apf` or `detour` in process: the obstacle in the avoidance
        /// controller's state led this far ahead at its estimated velocity, s, as a policy
        /// trained with that lead sees it (a policy's lead is the one in its file).
        #[arg(long)]
        obstacle_lead_s: Option<f64>,
        /// Write the summary JSON here (it is printed on stdout too).
        #[arg(long)]
        summary: Option<PathBuf>,
        /// Write the trajectory plot (top and side views, like the paper's Fig. 8) here: SVG, or
        /// PNG when the name ends in `.png` (labels need a system font, e.g. fonts-dejavu-core).
        #[arg(long)]
        plot: Option<PathBuf>,
        /// Write one JSON line per control period here: time, target, alpha, TTC and avoidance
        /// velocities, TTC status, timings.
        #[arg(long)]
        telemetry: Option<PathBuf>,
        /// Write the true state of every control period here (JSON array: t_s, mp, bases,
        /// target).
        #[arg(long)]
        trace: Option<PathBuf>,
        /// No progress line.
        #[arg(long)]
        quiet: bool,
    },
    /// The main job: the low-obstacle scenario, distributed over Zenoh on localhost, in real
    /// time, with its plot (`low-obstacle.png`).
    Demo {
        /// Where to draw the plot.
        #[arg(long, default_value = "low-obstacle.png")]
        plot: PathBuf,
    },
    /// Train the learned obstacle-avoidance policy (SAC) and export it as ONNX.
    Train {
        /// 2: stage 1 on r1, then r2 (the paper's strategy); 1: r2 only (the reference).
        #[arg(long, default_value_t = 2)]
        stages: u8,
        /// The ONNX file to write; `<out>.json` (summary) and `<out>.ckpt.json` (checkpoint) go
        /// beside it.
        #[arg(long, default_value = DEFAULT_MODEL)]
        out: PathBuf,
        /// A TOML file of training settings (`cdpr_train::TrainConfig`).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Seed.
        #[arg(long)]
        seed: Option<u64>,
        /// Wall-time budget, minutes.
        #[arg(long)]
        max_minutes: Option<f64>,
        /// Update budget.
        #[arg(long)]
        max_updates: Option<u64>,
        /// Go on from `<out>.ckpt.json` if it exists.
        #[arg(long)]
        resume: bool,
        /// Start from this exported policy's weights (a soup, say) in place of the run's own
        /// or the checkpoint's; the critics and counters are the run's.
        #[arg(long)]
        init_policy: Option<PathBuf>,
    },
    /// Seeded episodes from the training distribution, the same for every controller.
    Eval {
        /// The controller.
        #[arg(long, value_enum, default_value = "sac")]
        controller: EvalControllerArg,
        /// The policy for `sac`.
        #[arg(long, default_value = DEFAULT_MODEL)]
        model: PathBuf,
        /// Settings of `detour` (TOML of `DetourConfig`; default: its defaults).
        #[arg(long)]
        detour_config: Option<PathBuf>,
        /// Episodes.
        #[arg(long, default_value_t = 200)]
        episodes: usize,
        /// Seed of the episodes.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Write the report here (it is printed on stdout too).
        #[arg(long)]
        json: Option<PathBuf>,
        /// Without observation noise, action latency and base lag.
        #[arg(long)]
        nominal: bool,
        /// For apf, ttc and detour: the obstacle's position in the state led this far ahead at
        /// its estimated velocity, s (a policy's lead is the one in its file). With
        /// `--in-coordinator`, for apf and detour (the coordinator leads the obstacle for them).
        #[arg(long)]
        obstacle_lead_s: Option<f64>,
        /// Instead of training episodes: random scenarios like the paper's experiments (a
        /// straight 3 m path at 0.06 m/s, an obstacle of the training ranges that stops on it,
        /// half of them moving in first) through the full coordinator (TTC + avoidance +
        /// fusion); `--episodes` of them. Success: no contact and the goal reached.
        #[arg(long, conflicts_with = "nominal")]
        in_coordinator: bool,
        /// Write every episode's statistics here (JSON array).
        #[arg(long)]
        per_episode: Option<PathBuf>,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
    },
    /// Export the policy a training checkpoint holds now (its last weights; `cdpr train`
    /// exports its best evaluation's) as ONNX.
    Export {
        /// The checkpoint (`<out>.ckpt.json` of a `cdpr train` run).
        checkpoint: PathBuf,
        /// The ONNX file to write.
        #[arg(long)]
        out: PathBuf,
    },
    /// Average the weights of several exported policies fine-tuned from one network (a model
    /// soup) into one ONNX file, with a record of its members beside it (`<out>.soup.json`).
    Soup {
        /// The members: ONNX files `cdpr train` or `cdpr export` wrote, with the same
        /// environment, decision period, lead, choice of passing over and output gain.
        members: Vec<PathBuf>,
        /// The ONNX file to write.
        #[arg(long)]
        out: PathBuf,
    },
    /// Draw training curves (accumulated reward against episodes, like the paper's Fig. 7) from
    /// the summaries `cdpr train` wrote.
    PlotTraining {
        /// Summaries (`<out>.json`), one curve each.
        summaries: Vec<PathBuf>,
        /// The picture (SVG, or PNG by extension).
        #[arg(long, default_value = "docs/training-curves.svg")]
        out: PathBuf,
    },
    /// Speed figures as one JSON object.
    Bench {
        /// Scenario whose control periods are timed.
        #[arg(long, default_value = "scenarios/curve.toml")]
        scenario: PathBuf,
        /// Seconds of real-time distributed run for the latency figures (0: skip them).
        #[arg(long, default_value_t = 20.0)]
        network_s: f64,
        /// Only the distributed loop's figures (skips the compute benchmarks).
        #[arg(long)]
        network_only: bool,
    },
    /// The far side of the Zenoh ping-pong reference (used by `cdpr bench`).
    #[command(hide = true)]
    ZenohPong {
        #[arg(long)]
        prefix: String,
        #[arg(long)]
        listen: Vec<String>,
        #[arg(long)]
        connect: Vec<String>,
    },
    /// A relay of the raw Zenoh fan-out reference (used by `cdpr bench`).
    #[command(hide = true)]
    ZenohRelay {
        #[command(flatten)]
        net: cdpr_net::NetArgs,
        /// Play this base (else the coordinator).
        #[arg(long)]
        base: Option<u8>,
        /// Size of each answer, bytes.
        #[arg(long)]
        bytes: usize,
    },
}

/// Runs one of the node binaries inside this one (`cdpr exec-node NAME ARGS...`, started by the
/// launcher where the node's own binary is not installed).
fn exec_node(args: &[std::ffi::OsString]) -> Result<()> {
    let Some(name) = args.first().and_then(|n| n.to_str()) else {
        bail!(
            "{}: which node? one of {:?}",
            launch::EXEC_NODE,
            launch::NODE_BINARIES
        );
    };
    match name {
        "cdpr-sim" => cdpr_sim_cli::main_from(args),
        "cdpr-base-agent" => cdpr_base_agent::node::main_from(args),
        "cdpr-coordinator" => cdpr_coordinator_node::main_from(args),
        other => bail!(
            "{}: no node {other:?}: one of {:?}",
            launch::EXEC_NODE,
            launch::NODE_BINARIES
        ),
    }
}

fn main() -> Result<()> {
    let args: Vec<std::ffi::OsString> = std::env::args_os().collect();
    if args.get(1).is_some_and(|a| a == launch::EXEC_NODE) {
        return exec_node(&args[2..]);
    }
    // Before any thread: the ping-pong reference and the launched nodes use the same Zenoh
    // threading as the nodes themselves.
    cdpr_net::one_zenoh_thread();
    match Cli::parse().command {
        Command::Run {
            scenario,
            in_process: _,
            distributed,
            clock,
            controller,
            model,
            detour_config,
            obstacle_lead_s,
            summary,
            plot,
            telemetry,
            trace,
            quiet,
        } => {
            let controller = controller.unwrap_or(ControllerArg::Sac);
            if distributed && obstacle_lead_s.is_some() {
                bail!("--obstacle-lead-s: for in-process runs only");
            }
            if distributed {
                return run_distributed(
                    &scenario,
                    clock,
                    controller,
                    &model,
                    summary.as_deref(),
                    plot.as_deref(),
                    trace.as_deref(),
                );
            }
            let scenario = Scenario::from_file(&scenario)?;
            let keep_trace = plot.is_some() || trace.is_some();
            let mut avoidance =
                controller.avoidance(&scenario, &model, detour_config.as_deref())?;
            if let Some(lead) = obstacle_lead_s {
                avoidance = Some(learn::led_avoidance(
                    avoidance,
                    lead,
                    controller.eval_kind(),
                )?);
            }
            let out = run_in_process(&scenario, avoidance, keep_trace, !quiet)?;
            if let Some(p) = &trace {
                write(
                    p,
                    &serde_json::to_string(out.recorder.trace().unwrap_or(&[]))?,
                )?;
            }
            if let Some(p) = &telemetry {
                let period = scenario.params.sim.control_period_s;
                let lines: Vec<String> = out
                    .cycles
                    .iter()
                    .enumerate()
                    .map(|(k, c)| telemetry_line(k as f64 * period, c))
                    .collect();
                write(p, &(lines.join("\n") + "\n"))?;
            }
            let json = serde_json::to_string_pretty(&out.summary)?;
            if let Some(p) = &summary {
                write(p, &json)?;
            }
            if let Some(p) = &plot {
                let svg =
                    plot::render(&scenario, &out.summary, out.recorder.trace().unwrap_or(&[]));
                if p.extension().is_some_and(|e| e.eq_ignore_ascii_case("png")) {
                    plot::write_png(&svg, p)?;
                } else {
                    write(p, &svg)?;
                }
            }
            println!("{json}");
            Ok(())
        }
        Command::Demo { plot } => {
            let scenario = demo_scenario()?;
            let result = run_distributed(
                &scenario,
                Clock::Realtime,
                ControllerArg::Sac,
                Path::new(DEFAULT_MODEL),
                None,
                Some(&plot),
                None,
            );
            if scenario != Path::new(DEMO_SCENARIO) {
                std::fs::remove_file(&scenario).ok();
            }
            result
        }
        Command::Train {
            stages,
            out,
            config,
            seed,
            max_minutes,
            max_updates,
            resume,
            init_policy,
        } => {
            let cdpr_train::run::Trained {
                summary,
                wrote_model,
            } = learn::train(&cdpr_train::run::RunOptions {
                stages,
                out: out.clone(),
                config,
                seed,
                max_wall_s: max_minutes.map(|m| m * 60.0),
                max_updates,
                resume,
                init_policy,
            })?;
            let model = if wrote_model {
                format!("model {}", out.display())
            } else {
                format!("no better policy: {} not written", out.display())
            };
            eprintln!(
                "train: {} updates, {} episodes, {:.0} s, {model}, summary {}",
                summary.updates,
                summary.episodes,
                summary.wall_s,
                out.with_extension("json").display()
            );
            if !summary.losses_finite {
                bail!("a loss became non-finite during training");
            }
            Ok(())
        }
        Command::Eval {
            controller,
            model,
            detour_config,
            episodes,
            seed,
            json,
            nominal,
            obstacle_lead_s,
            in_coordinator,
            per_episode,
            quiet,
        } => {
            let controller = match controller {
                EvalControllerArg::Sac => EvalController::Sac,
                EvalControllerArg::Apf => EvalController::Apf,
                EvalControllerArg::Ttc => EvalController::Ttc,
                EvalControllerArg::Detour => EvalController::Detour,
            };
            let args = EvalArgs {
                controller,
                model,
                detour: learn::detour_config(detour_config.as_deref())?,
                episodes,
                seed,
                nominal,
                obstacle_lead_s,
                progress: !quiet,
            };
            let (text, each) = if in_coordinator {
                let (report, each) = learn::eval_in_coordinator(&args)?;
                (
                    serde_json::to_string_pretty(&report)?,
                    serde_json::to_string(&each)?,
                )
            } else {
                let (report, each) = learn::eval(&args)?;
                (
                    serde_json::to_string_pretty(&report)?,
                    serde_json::to_string(&each)?,
                )
            };
            if let Some(p) = &per_episode {
                write(p, &each)?;
            }
            if let Some(p) = &json {
                write(p, &text)?;
            }
            println!("{text}");
            Ok(())
        }
        Command::Export { checkpoint, out } => {
            let updates = cdpr_train::files::export_checkpoint(&checkpoint, &out)?;
            eprintln!(
                "export: the policy after {updates} updates -> {}",
                out.display()
            );
            Ok(())
        }
        Command::Soup { members, out } => {
            let record = cdpr_train::soup::soup(&members, &out)?;
            eprintln!(
                "soup: the mean of {} policies -> {} (record {})",
                record.members.len(),
                out.display(),
                cdpr_train::soup::soup_record_path(&out).display()
            );
            Ok(())
        }
        Command::PlotTraining { summaries, out } => {
            let mut runs = Vec::new();
            for p in &summaries {
                let text = std::fs::read_to_string(p)
                    .with_context(|| format!("cannot read {}", p.display()))?;
                let s: cdpr_train::record::TrainSummary = serde_json::from_str(&text)
                    .with_context(|| format!("{} is not a training summary", p.display()))?;
                runs.push(s);
            }
            let svg = plot::training_curves(&runs);
            if out
                .extension()
                .is_some_and(|e| e.eq_ignore_ascii_case("png"))
            {
                plot::write_png(&svg, &out)?;
            } else {
                write(&out, &svg)?;
            }
            eprintln!("plot: {}", out.display());
            Ok(())
        }
        Command::Bench {
            scenario,
            network_s,
            network_only,
        } => {
            if network_only {
                let net = cdpr::bench::network_bench(&scenario, network_s.max(1.0))?;
                println!("{}", serde_json::to_string_pretty(&net)?);
                Ok(())
            } else {
                cdpr::bench::bench(&scenario, network_s)
            }
        }
        Command::ZenohPong {
            prefix,
            listen,
            connect,
        } => cdpr::netbench::pong(&prefix, listen, connect),
        Command::ZenohRelay { net, base, bytes } => cdpr::netbench::relay(net, base, bytes),
    }
}

/// One period of coordinator telemetry as a JSON line.
fn telemetry_line(t_s: f64, c: &CycleOutput) -> String {
    let v = |a: &[glam::DVec2; 4]| a.map(|v| [v.x, v.y]);
    serde_json::json!({
        "t_s": t_s,
        "target": c.target.p.to_array(),
        "target_reset": c.target.reset,
        "alpha": c.alpha,
        "v_ttc": v(&c.ttc.v_mps),
        "v_oac": v(&c.v_oac),
        "commands": v(&c.commands),
        "ttc_status": c.ttc.status,
        "ttc_taut_residual_m": c.ttc.taut_residual_m,
        "ttc_reseeded": c.ttc.reseeded,
        "ttc_solve_us": c.ttc.solve_us,
        "cycle_us": c.cycle_us,
    })
    .to_string()
}

/// A distributed run on localhost: six processes over Zenoh; the same summary and plot as an
/// in-process run, with `mode = "distributed"`.
#[allow(clippy::too_many_arguments)]
fn run_distributed(
    scenario_path: &Path,
    clock: Clock,
    controller: ControllerArg,
    model: &Path,
    summary_path: Option<&Path>,
    plot: Option<&Path>,
    trace_path: Option<&Path>,
) -> Result<()> {
    let scenario = Scenario::from_file(scenario_path)?;
    if controller == ControllerArg::Sac {
        // Refuse a wrong model here, with the same message the coordinator node would give.
        cdpr_policy::SacPolicy::load(model)?;
    }
    let controller = controller.name();
    launch::install_signal_handler();
    let mut fleet = launch::Fleet::start(&launch::Launch {
        scenario: scenario_path,
        clock,
        controller,
        model,
        trace: plot.is_some() || trace_path.is_some(),
    })?;
    eprintln!(
        "distributed run: 6 processes, key prefix {}, sim listening on {}",
        fleet.prefix, fleet.sim_endpoint
    );
    let status = fleet.wait_for_sim()?;
    fleet.shutdown();
    if !status.success() {
        bail!("the sim node failed ({status})");
    }
    let dir = fleet.dir.clone();
    let json =
        std::fs::read_to_string(dir.join("summary.json")).context("the sim wrote no summary")?;
    let summary: cdpr_sim::run::Summary = serde_json::from_str(&json)?;
    if let Some(p) = summary_path {
        write(p, &json)?;
    }
    let trace: Vec<cdpr_sim::run::TracePoint> =
        match std::fs::read_to_string(dir.join("trace.json")) {
            Ok(t) => serde_json::from_str(&t)?,
            Err(_) => Vec::new(),
        };
    if let Some(p) = trace_path {
        write(p, &serde_json::to_string(&trace)?)?;
    }
    if let Some(p) = plot {
        let svg = plot::render(&scenario, &summary, &trace);
        if p.extension().is_some_and(|e| e.eq_ignore_ascii_case("png")) {
            plot::write_png(&svg, p)?;
        } else {
            write(p, &svg)?;
        }
        eprintln!("plot: {}", p.display());
    }
    println!("{json}");
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}

fn write(path: &Path, text: &str) -> Result<()> {
    std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))
}

fn run_in_process(
    scenario: &Scenario,
    avoidance: Option<Box<dyn AvoidanceController>>,
    keep_trace: bool,
    progress: bool,
) -> Result<InProcessRun> {
    let wall = Instant::now();
    let run = in_process::run_with(scenario, avoidance, keep_trace, |p: &Progress| {
        if progress {
            eprint!(
                "\r[{}] {:>5.1} / {:.1} s simulated, {:.1} s wall, tracking error {:.3} m, contact periods {}   ",
                scenario.name,
                p.t_s,
                p.duration_s,
                wall.elapsed().as_secs_f64(),
                p.tracking_error_m,
                p.collisions
            );
        }
    })?;
    if progress {
        eprintln!();
    }
    Ok(run)
}
