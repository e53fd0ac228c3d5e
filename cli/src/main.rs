//! `cdpr`: the project's command line (the flags: [`args`]; README, "The command line at a
//! glance").
//!
//! - `cdpr demo`: the main job, the paper's low-obstacle experiment distributed in real time.
//! - `cdpr run SCENARIO.toml --in-process | --distributed`: one scenario, with its summary and
//!   plot.
//! - `cdpr train`, `cdpr export`, `cdpr soup`, `cdpr eval`, `cdpr plot-training`: the learned
//!   policy.
//! - `cdpr record`, `cdpr replay`, `cdpr plot`: recordings (MCAP) of runs, the coordinator
//!   replayed on one, its picture.
//! - `cdpr bench`: speed figures as one JSON object.
//! - `cdpr exec-node NAME ...`: a node binary run inside this one (the launcher's fallback).

use cdpr::learn::{self, DEFAULT_MODEL, EvalArgs, EvalController};
use cdpr::{chaos, launch, plot, rec};

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use cdpr_closed_loop::InProcessRun;
use cdpr_coordinator::CycleOutput;
use cdpr_coordinator::avoidance::AvoidanceController;
use cdpr_net::{Clock, Switch};
use cdpr_proto::scenario::Scenario;
use cdpr_sim::run::Progress;
use clap::{Parser, ValueEnum};

mod args;

use args::{Cli, Command, ControllerArg, EvalControllerArg, RecordArgs};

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
            shield,
            recovery,
            obstacle_lead_s,
            summary,
            plot,
            telemetry,
            trace,
            quiet,
            rec: recording,
            secure,
            topology,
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
                    shield,
                    recovery,
                    &model,
                    summary.as_deref(),
                    plot.as_deref(),
                    trace.as_deref(),
                    &recording,
                    &secure,
                    topology,
                );
            }
            if topology != launch::Topology::Mesh {
                bail!("--topology: for distributed runs");
            }
            if secure.secure {
                bail!("--secure: for distributed runs (there are no links in process)");
            }
            let scenario_path = scenario;
            let scenario = Scenario::from_file(&scenario_path)?;
            let keep_trace = plot.is_some() || trace.is_some();
            let mut avoidance =
                controller.avoidance(&scenario, &model, detour_config.as_deref(), recovery)?;
            if let Some(lead) = obstacle_lead_s {
                avoidance = Some(learn::led_avoidance(
                    avoidance,
                    lead,
                    controller.eval_kind(),
                )?);
            }
            let mut recorder = if recording.record.is_some() || recording.view.is_some() {
                let info = rec::launched_run(
                    cdpr_proto::keys::DEFAULT_PREFIX,
                    "in-process",
                    controller.name(),
                    &model,
                    shield.is_on(),
                    "lockstep",
                    &scenario_path,
                )?;
                let view = rec::start_view(recording.view)?;
                Some(rec::RunRecorder::new(
                    &info,
                    recording.record.as_deref(),
                    view,
                )?)
            } else {
                None
            };
            let out = run_in_process(
                &scenario,
                avoidance,
                shield.is_on(),
                keep_trace,
                !quiet,
                |p| {
                    if let Some(r) = &mut recorder {
                        r.period(p);
                    }
                },
            )?;
            if let Some(r) = recorder {
                rec::report(&r.finish(&serde_json::to_string(&out.summary)?)?, None);
            }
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
                write_figure(p, &svg)?;
            }
            println!("{json}");
            Ok(())
        }
        Command::Demo {
            plot,
            rec: recording,
            secure,
        } => {
            let scenario = demo_scenario()?;
            let result = run_distributed(
                &scenario,
                Clock::Realtime,
                ControllerArg::Sac,
                Switch::On,
                Switch::On,
                Path::new(DEFAULT_MODEL),
                None,
                Some(&plot),
                None,
                &recording,
                &secure,
                launch::Topology::Mesh,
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
            mix,
            shield,
            recovery,
            gate,
            threads,
            failures,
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
                shield: shield.is_on(),
                recovery: recovery.is_on(),
                gate: gate.is_on(),
                mix: mix.mix(),
                threads: threads
                    .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())),
                progress: !quiet,
            };
            let (text, each) = if in_coordinator {
                let (report, each) = learn::eval_in_coordinator(&args)?;
                if let Some(dir) = &failures {
                    learn::write_failures(&args, &each, dir)?;
                }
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
            write_figure(&out, &svg)?;
            eprintln!("plot: {}", out.display());
            Ok(())
        }
        Command::Chaos {
            scenario,
            faults,
            controller,
            model,
            shield,
            summary,
            plot,
            record,
            secure,
        } => run_chaos(
            &scenario,
            &faults,
            controller.unwrap_or(ControllerArg::Sac),
            &model,
            shield,
            (summary.as_deref(), plot.as_deref(), record.as_deref()),
            &secure,
        ),
        Command::Certs { out, ips } => {
            let ips = if ips.is_empty() {
                vec!["127.0.0.1".parse()?]
            } else {
                ips
            };
            cdpr::certs::write(&out, &ips)?;
            eprintln!(
                "certificates for {} in {} (the CA's key ca.key signs more: keep it off the robots)",
                cdpr_net::security::ROLES.join(", "),
                out.display()
            );
            Ok(())
        }
        Command::Record {
            connect,
            client,
            prefix,
            out,
            scenario,
            duration_s,
            view,
        } => {
            let scenario_toml = scenario
                .as_deref()
                .map(|p| {
                    let text = std::fs::read_to_string(p)
                        .with_context(|| format!("cannot read {}", p.display()))?;
                    Scenario::from_toml_str(&text, &p.display().to_string())?;
                    anyhow::Ok(text)
                })
                .transpose()?;
            let info = cdpr_record::RunInfo {
                prefix,
                mode: "recorder".into(),
                scenario_toml,
                ..Default::default()
            };
            launch::install_signal_handler();
            let recorder = rec::ZenohRecorder::start(rec::RecorderOptions {
                connect,
                client,
                info,
                out: Some(out.clone()),
                view: rec::start_view(view)?,
                // From CDPR_TLS_* where the system is secure.
                tls: None,
            })?;
            eprintln!("recording {} (Ctrl-C to finish)", out.display());
            rec::wait_recording(
                &recorder,
                duration_s.map(std::time::Duration::from_secs_f64),
            );
            let report = recorder.stop(None)?;
            println!("{}", serde_json::to_string_pretty(&report)?);
            Ok(())
        }
        Command::Replay {
            recording,
            controller,
            model,
            shield,
            scenario,
            per_period,
        } => {
            let (run, scenario) = rec::open(&recording, scenario.as_deref())?;
            let controller = match controller {
                Some(c) => c,
                None => match run.info.controller.as_deref() {
                    Some(name) => ControllerArg::from_str(name, true)
                        .map_err(|e| anyhow::anyhow!("recorded controller {name:?}: {e}"))?,
                    None => bail!("the recording does not name its controller: pass --controller"),
                },
            };
            let model = model
                .or_else(|| run.info.model.as_ref().map(PathBuf::from))
                .unwrap_or_else(|| PathBuf::from(DEFAULT_MODEL));
            let shield = shield.map_or(run.info.shield.unwrap_or(true), |s| s.is_on());
            let avoidance = controller.avoidance(&scenario, &model, None, Switch::On)?;
            let mut file = per_period
                .as_deref()
                .map(|p| {
                    std::fs::File::create(p)
                        .map(std::io::BufWriter::new)
                        .with_context(|| format!("cannot write {}", p.display()))
                })
                .transpose()?;
            let report = rec::replay(
                &run,
                &scenario,
                avoidance,
                shield,
                file.as_mut().map(|f| f as &mut dyn std::io::Write),
            )?;
            println!("{}", serde_json::to_string_pretty(&report)?);
            Ok(())
        }
        Command::Plot {
            recording,
            out,
            scenario,
        } => {
            let (run, scenario) = rec::open(&recording, scenario.as_deref())?;
            let trace = rec::trace_of(&run)?;
            let summary = match &run.summary_json {
                Some(j) => serde_json::from_str(j).context("the recording's summary")?,
                None => plot::summary_of_trace(&scenario, &trace, &run.info.mode),
            };
            write_figure(&out, &plot::render(&scenario, &summary, &trace))?;
            eprintln!("plot: {}", out.display());
            Ok(())
        }
        Command::Bench {
            scenario,
            shield_scenario,
            network_s,
            network_rounds,
            network_only,
        } => {
            let rounds = network_rounds as usize;
            if network_only {
                let net = cdpr::bench::network_bench(&scenario, network_s.max(1.0), rounds)?;
                println!("{}", serde_json::to_string_pretty(&net)?);
                Ok(())
            } else {
                cdpr::bench::bench(&scenario, &shield_scenario, network_s, rounds)
            }
        }
        Command::Fleet {
            scenario,
            cdprs,
            duration_s,
            model,
            summary,
        } => {
            Scenario::from_file(&scenario)?;
            launch::install_signal_handler();
            let mut rows = Vec::new();
            for n in cdprs {
                let row = cdpr::load::run(&scenario, n, duration_s, &model)?;
                eprintln!("{}", cdpr::load::table(std::slice::from_ref(&row)));
                rows.push(row);
            }
            let json = serde_json::to_string_pretty(&rows)?;
            if let Some(p) = summary {
                std::fs::write(&p, &json)
                    .with_context(|| format!("cannot write {}", p.display()))?;
            }
            println!("{json}");
            eprintln!("{}", cdpr::load::table(&rows));
            Ok(())
        }
        Command::Router { net, quiet } => cdpr::router::run(
            cdpr::router::config(net.prefix.as_deref(), net.listen, net.connect)?,
            quiet,
        ),
        Command::ZenohPong {
            prefix,
            listen,
            connect,
        } => cdpr::netbench::pong(&prefix, listen, connect),
        Command::ZenohRelay {
            net,
            base,
            bytes,
            listener,
        } => cdpr::netbench::relay(net, base, bytes, listener),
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
        "fused": v(&c.fused),
        "shield": c.shield.status,
        "shield_correction_mps": c.shield.max_correction_mps,
        "shield_worst_slack_m": if c.shield.worst_slack_m.is_finite() { Some(c.shield.worst_slack_m) } else { None },
        "shield_solve_us": c.shield.solve_us,
        "ttc_status": c.ttc.status,
        "ttc_taut_residual_m": c.ttc.taut_residual_m,
        "ttc_reseeded": c.ttc.reseeded,
        "ttc_solve_us": c.ttc.solve_us,
        "recovery": c.recovering,
        "escape": c.escaping,
        "cycle_us": c.cycle_us,
    })
    .to_string()
}

/// `cdpr chaos`: a real-time distributed run with a fault plan ([`chaos::run`]); its summary,
/// plot and recording.
fn run_chaos(
    scenario_path: &Path,
    plan_path: &Path,
    controller: ControllerArg,
    model: &Path,
    shield: Switch,
    (summary_path, plot_path, record): (Option<&Path>, Option<&Path>, Option<&Path>),
    secure: &args::SecureArgs,
) -> Result<()> {
    let plan = cdpr_chaos::FaultPlan::from_file(plan_path)?;
    Scenario::from_file(scenario_path)?;
    if controller == ControllerArg::Sac {
        cdpr_policy::SacPolicy::load(model)?;
    }
    launch::install_signal_handler();
    let scratch = cdpr::certs::Scratch::new()?;
    let certs = secure.dir(scratch.path(), false)?;
    let run = chaos::run(
        &launch::Launch {
            scenario: scenario_path,
            clock: Clock::Realtime,
            controller: controller.name(),
            model,
            trace: false,
            shield,
            recovery: Switch::On,
            secure: certs.as_deref(),
            topology: launch::Topology::Mesh,
            recorded: record.is_some(),
            flight_log: None,
        },
        &plan,
        record,
    )?;
    let json = chaos::write_summary(&run, summary_path)?;
    if let Some(p) = plot_path {
        write_figure(p, &plot::chaos_timeline(&run))?;
        eprintln!("plot: {}", p.display());
    }
    println!("{json}");
    Ok(())
}

/// A distributed run on localhost: six processes over Zenoh; the same summary and plot as an
/// in-process run, with `mode = "distributed"`.
#[allow(clippy::too_many_arguments)]
fn run_distributed(
    scenario_path: &Path,
    clock: Clock,
    controller: ControllerArg,
    shield: Switch,
    recovery: Switch,
    model: &Path,
    summary_path: Option<&Path>,
    plot: Option<&Path>,
    trace_path: Option<&Path>,
    recording: &RecordArgs,
    secure: &args::SecureArgs,
    topology: launch::Topology,
) -> Result<()> {
    let scenario = Scenario::from_file(scenario_path)?;
    let lab = topology == launch::Topology::Lab;
    if lab && recording.view.is_some() {
        bail!(
            "--view joins the mesh from this process; in the lab topology run `cdpr record \
             --client --view` inside the lab namespace (the launcher prints its name)"
        );
    }
    if controller == ControllerArg::Sac {
        // Refuse a wrong model here, with the same message the coordinator node would give.
        cdpr_policy::SacPolicy::load(model)?;
    }
    let controller = controller.name();
    launch::install_signal_handler();
    let scratch = cdpr::certs::Scratch::new()?;
    let certs = secure.dir(scratch.path(), lab)?;
    // The recording: every process's flight log, merged after the run (nothing joins the
    // network for it).
    let run_info = |prefix: &str| {
        rec::launched_run(
            prefix,
            "distributed",
            controller,
            model,
            shield.is_on(),
            clock.as_str(),
            scenario_path,
        )
    };
    let flight = recording
        .record
        .as_deref()
        .map(rec::FlightRecording::new)
        .transpose()?;
    // The live view's recorder joins before the processes start, so that it shows the run from
    // its first state (a lockstep run is under way within a second).
    let (mut fleet, viewer) = launch::Fleet::start_with(
        &launch::Launch {
            scenario: scenario_path,
            clock,
            controller,
            model,
            trace: plot.is_some() || trace_path.is_some(),
            shield,
            recovery,
            secure: certs.as_deref(),
            topology,
            recorded: recording.view.is_some(),
            flight_log: flight.as_ref().map(|f| f.dir()),
        },
        |prefix, endpoints| {
            if recording.view.is_none() {
                return Ok(None);
            }
            Ok(Some(rec::ZenohRecorder::start(rec::RecorderOptions {
                connect: endpoints.to_vec(),
                client: false,
                info: run_info(prefix)?,
                out: None,
                view: rec::start_view(recording.view)?,
                tls: certs.as_deref().map(|d| cdpr::certs::files(d, "observer")),
            })?))
        },
    )?;
    match &fleet.lab {
        None => eprintln!(
            "distributed run: 6 processes, key prefix {}; every key and message on {} (the monitor router)",
            fleet.prefix,
            fleet.monitor_endpoint.as_deref().unwrap_or("-")
        ),
        Some(lab) => eprintln!(
            "lab topology: each agent in its own network namespace, the router, coordinator and sim in {}; key prefix {}; every key and message on {} there (ip netns exec {} ...)",
            lab.lab_name(),
            fleet.prefix,
            fleet.monitor_endpoint.as_deref().unwrap_or("-"),
            lab.lab_name()
        ),
    }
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
    if let Some(v) = viewer {
        v.stop(None)?;
    }
    if let Some(f) = flight {
        let report = f.finish(&run_info(&fleet.prefix)?, Some(&json))?;
        rec::report(&report.stats, Some(report.received));
    }
    if let Some(p) = trace_path {
        write(p, &serde_json::to_string(&trace)?)?;
    }
    if let Some(p) = plot {
        write_figure(p, &plot::render(&scenario, &summary, &trace))?;
        eprintln!("plot: {}", p.display());
    }
    println!("{json}");
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}

/// Writes a figure: PNG where the name ends in `.png`, else the SVG.
fn write_figure(path: &Path, svg: &str) -> Result<()> {
    if path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("png"))
    {
        plot::write_png(svg, path)
    } else {
        write(path, svg)
    }
}

fn write(path: &Path, text: &str) -> Result<()> {
    std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))
}

fn run_in_process(
    scenario: &Scenario,
    avoidance: Option<Box<dyn AvoidanceController>>,
    shield: bool,
    keep_trace: bool,
    progress: bool,
    observe: impl FnMut(&cdpr_closed_loop::Period),
) -> Result<InProcessRun> {
    let wall = Instant::now();
    let run = cdpr_closed_loop::run_observed(
        scenario,
        avoidance,
        shield,
        keep_trace,
        |p: &Progress| {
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
        },
        observe,
    )?;
    if progress {
        eprintln!();
    }
    Ok(run)
}
