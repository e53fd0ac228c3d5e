//! `cdpr`: the project's command line.
//!
//! - `cdpr run SCENARIO.toml --in-process [--controller ttc|apf] [--summary OUT.json]
//!   [--plot OUT.svg]`: the closed loop sim + coordinator in one process.
//! - `cdpr bench`: speed figures as one JSON object.

use cdpr::{launch, plot};

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use cdpr_coordinator::CycleOutput;
use cdpr_coordinator::in_process::{self, ControllerKind, InProcessRun};
use cdpr_proto::scenario::Scenario;
use cdpr_sim::run::Progress;
use clap::{Parser, Subcommand, ValueEnum};
use serde::Serialize;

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

/// Which controllers move the bases (see `cdpr_coordinator::in_process::ControllerKind`).
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum ControllerArg {
    /// The tracking controller alone (no obstacle avoidance, no target reset).
    Ttc,
    /// TTC fused with the artificial-potential-field avoidance baseline.
    Apf,
}

impl From<ControllerArg> for ControllerKind {
    fn from(c: ControllerArg) -> Self {
        match c {
            ControllerArg::Ttc => ControllerKind::Ttc,
            ControllerArg::Apf => ControllerKind::Apf,
        }
    }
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
        #[arg(long, default_value = "realtime")]
        clock: String,
        /// Which controller moves the bases.
        #[arg(long, value_enum, default_value = "apf")]
        controller: ControllerArg,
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
    /// Speed figures as one JSON object.
    Bench {
        /// Scenario whose control periods are timed.
        #[arg(long, default_value = "scenarios/curve.toml")]
        scenario: PathBuf,
        /// Seconds of real-time distributed run for the latency figures (0: skip them).
        #[arg(long, default_value_t = 20.0)]
        network_s: f64,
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
}

fn main() -> Result<()> {
    match Cli::parse().command {
        Command::Run {
            scenario,
            in_process: _,
            distributed,
            clock,
            controller,
            summary,
            plot,
            telemetry,
            trace,
            quiet,
        } => {
            if distributed {
                return run_distributed(
                    &scenario,
                    &clock,
                    controller,
                    summary.as_deref(),
                    plot.as_deref(),
                    trace.as_deref(),
                );
            }
            let scenario = Scenario::from_file(&scenario)?;
            let keep_trace = plot.is_some() || trace.is_some();
            let out = run_in_process(&scenario, controller.into(), keep_trace, !quiet)?;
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
        Command::Demo { plot } => run_distributed(
            Path::new("scenarios/low-obstacle.toml"),
            "realtime",
            ControllerArg::Apf,
            None,
            Some(&plot),
            None,
        ),
        Command::Bench {
            scenario,
            network_s,
        } => bench(&scenario, network_s),
        Command::ZenohPong {
            prefix,
            listen,
            connect,
        } => cdpr::netbench::pong(&prefix, listen, connect),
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
fn run_distributed(
    scenario_path: &Path,
    clock: &str,
    controller: ControllerArg,
    summary_path: Option<&Path>,
    plot: Option<&Path>,
    trace_path: Option<&Path>,
) -> Result<()> {
    if !matches!(clock, "realtime" | "lockstep") {
        bail!("--clock {clock:?}: expected realtime or lockstep");
    }
    let scenario = Scenario::from_file(scenario_path)?;
    let controller = match controller {
        ControllerArg::Ttc => "ttc",
        ControllerArg::Apf => "apf",
    };
    launch::install_signal_handler();
    let mut fleet = launch::Fleet::start(&launch::Launch {
        scenario: scenario_path,
        clock,
        controller,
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
    kind: ControllerKind,
    keep_trace: bool,
    progress: bool,
) -> Result<InProcessRun> {
    let wall = Instant::now();
    let run = in_process::run(scenario, kind, keep_trace, |p: &Progress| {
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

/// Median and 99th percentile.
#[derive(Debug, Serialize)]
struct Percentiles {
    p50: f64,
    p99: f64,
    max: f64,
    samples: usize,
}

fn percentiles(mut v: Vec<f64>) -> Percentiles {
    v.sort_by(f64::total_cmp);
    let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
    Percentiles {
        p50: at(0.5),
        p99: at(0.99),
        max: at(1.0),
        samples: v.len(),
    }
}

#[derive(Serialize)]
struct Bench {
    scenario: String,
    ttc_solve_us: Percentiles,
    coordinator_cycle_us: Percentiles,
    ttc_sqp_iterations_mean: f64,
    sim_control_periods_per_s: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    e2e_latency_us: Option<Percentiles>,
    #[serde(skip_serializing_if = "Option::is_none")]
    transport_overhead_us: Option<Percentiles>,
    #[serde(skip_serializing_if = "Option::is_none")]
    zenoh_pingpong_us: Option<Percentiles>,
    #[serde(skip_serializing_if = "Option::is_none")]
    zenoh_pingpong_bytes: Option<usize>,
}

fn bench(scenario_path: &Path, network_s: f64) -> Result<()> {
    let scenario = &Scenario::from_file(scenario_path)?;
    let run = run_in_process(scenario, ControllerKind::Apf, false, false)?;
    if run.cycles.is_empty() {
        bail!("the scenario has no control period");
    }
    let iters = run
        .cycles
        .iter()
        .map(|c| c.ttc.sqp_iterations as f64)
        .sum::<f64>()
        / run.cycles.len() as f64;
    let out = Bench {
        scenario: scenario.name.clone(),
        ttc_solve_us: percentiles(run.cycles.iter().map(|c| c.ttc.solve_us).collect()),
        coordinator_cycle_us: percentiles(run.cycles.iter().map(|c| c.cycle_us).collect()),
        ttc_sqp_iterations_mean: iters,
        sim_control_periods_per_s: cdpr_sim::bench::run(100_000).control_periods_per_s,
        e2e_latency_us: None,
        transport_overhead_us: None,
        zenoh_pingpong_us: None,
        zenoh_pingpong_bytes: None,
    };
    let mut out = out;
    if network_s > 0.0 {
        eprintln!(
            "bench: {network_s} s of the distributed loop in real time, then a Zenoh ping-pong"
        );
        let lat = cdpr::netbench::distributed_latency(scenario_path, network_s)?;
        if lat.e2e_us.is_empty() {
            bail!("the distributed run recorded no latency sample");
        }
        out.e2e_latency_us = Some(percentiles(lat.e2e_us));
        out.transport_overhead_us = Some(percentiles(lat.transport_us));
        // The size of a base command on the wire, the message of the last hop.
        let bytes = cdpr_proto::msg::Message::to_json(&cdpr_proto::msg::BaseCommand {
            schema: cdpr_proto::msg::SCHEMA_VERSION,
            base_id: 1,
            seq: 123_456,
            stamp_s: 1_765_681_234.521_234,
            valid_until_s: 1_765_681_234.561_234,
            v_mps: glam::DVec2::new(0.061_234_567_8, -0.012_345_678_9),
            state_seq: 123_456,
            compute_us: 205.123,
        })
        .len();
        out.zenoh_pingpong_us = Some(percentiles(cdpr::netbench::pingpong(bytes, 2000)?));
        out.zenoh_pingpong_bytes = Some(bytes);
    }
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(())
}
