//! `cdpr-sim`: the simulator's command line.
//!
//! - `cdpr-sim run SCENARIO.toml [--summary OUT.json]`: runs a scenario in process with the
//!   formation follower (no avoidance) and prints what happened.
//! - `cdpr-sim equilibrium`: settles the MP dynamically under anchor sets read from stdin.
//! - `cdpr-sim bench`: simulated control periods per second on one thread.
//! - `cdpr-sim node SCENARIO.toml`: the simulator as a Zenoh process (see `node.rs`).
//!
//! The command line is a library so that `cdpr` can run it inside itself ([`main_from`]); the
//! binary `cdpr-sim` is that function alone.

mod node;

use std::io::Read;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use cdpr_proto::Params;
use cdpr_proto::scenario::Scenario;
use cdpr_sim::platform::{PlatformModel, settle, settle_start};
use cdpr_sim::run::{FormationFollower, run_scenario};
use clap::{Parser, Subcommand};
use glam::DVec3;

#[derive(Parser)]
#[command(
    name = "cdpr-sim",
    version,
    about = "Simulator of the CDPR with four mobile bases"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run a scenario in process with the formation follower (rigid translation along the
    /// target trajectory, no obstacle avoidance) and print a JSON summary.
    Run {
        /// Scenario file (TOML, see docs/SCENARIOS.md).
        scenario: PathBuf,
        /// Also write the summary JSON here.
        #[arg(long)]
        summary: Option<PathBuf>,
        /// No progress lines.
        #[arg(long)]
        quiet: bool,
    },
    /// Read a JSON array of cases from stdin, each an array of four anchor points [x, y, z] (m),
    /// settle the MP under each with the dynamic model, and print the settled positions as a JSON
    /// array of [x, y, z], in the same order.
    Equilibrium {
        /// Parameter file (TOML); defaults to the paper's values.
        #[arg(long)]
        params: Option<PathBuf>,
        /// Longest simulated time per case, s.
        #[arg(long, default_value_t = 600.0)]
        max_time_s: f64,
    },
    /// Run the simulator as a Zenoh node: publishes the measured state, moves the bases with the
    /// velocities their agents apply, writes the summary at the end.
    Node {
        /// Scenario file.
        scenario: PathBuf,
        #[command(flatten)]
        net: cdpr_net::NetArgs,
        /// The wall clock, or the simulator's own time step by step (as fast as the machine allows).
        #[arg(long, value_enum, default_value_t = cdpr_net::Clock::Realtime)]
        clock: cdpr_net::Clock,
        /// Write the summary here.
        #[arg(long)]
        summary: Option<PathBuf>,
        /// Write the trace here.
        #[arg(long)]
        trace: Option<PathBuf>,
        /// Write one JSON line per period (wall time, applied velocities) here.
        #[arg(long)]
        events: Option<PathBuf>,
        /// Controller name for the summary.
        #[arg(long, default_value = "apf")]
        controller: String,
        /// Start only once a recorder's token is there too (it holds one once it hears every
        /// process), so that a recording holds the run from its first state.
        #[arg(long)]
        wait_for_recorder: bool,
    },
    /// Benchmark the simulator: control periods per wall-clock second on one thread (JSON).
    Bench {
        /// Control periods to time.
        #[arg(long, default_value_t = 200_000)]
        periods: u64,
    },
}

/// The `cdpr-sim` command line: parses `args` (the first is the program's name) and runs the
/// subcommand.
pub fn main_from<I, T>(args: I) -> Result<()>
where
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    cdpr_net::one_zenoh_thread();
    match Cli::parse_from(args).command {
        Command::Run {
            scenario,
            summary,
            quiet,
        } => run(&scenario, summary.as_deref(), quiet),
        Command::Equilibrium { params, max_time_s } => equilibrium(params, max_time_s),
        Command::Node {
            scenario,
            net,
            clock,
            summary,
            trace,
            events,
            controller,
            wait_for_recorder,
        } => {
            let lockstep = clock.is_lockstep();
            let net = net.apply(cdpr_net::NetConfig::default())?;
            cdpr_net::fault::install()?;
            cdpr_net::init_log();
            let rt = tokio::runtime::Builder::new_multi_thread()
                .worker_threads(2)
                .enable_all()
                .build()?;
            rt.block_on(node::run(node::NodeOptions {
                scenario,
                net,
                lockstep,
                lockstep_timeout_s: 5.0,
                summary,
                trace,
                events,
                controller,
                startup_timeout_s: 30.0,
                wait_for_recorder,
            }))
        }
        Command::Bench { periods } => {
            if periods == 0 {
                bail!("--periods must be at least 1");
            }
            println!(
                "{}",
                serde_json::to_string_pretty(&cdpr_sim::bench::run(periods))?
            );
            Ok(())
        }
    }
}

fn run(path: &std::path::Path, summary_path: Option<&std::path::Path>, quiet: bool) -> Result<()> {
    let scenario = Scenario::from_file(path)?;
    let follower = FormationFollower::new(&scenario);
    let (world, rec) = run_scenario(
        &scenario,
        |measured, t| follower.control(measured, t),
        false,
        |p| {
            if !quiet {
                eprintln!(
                    "[{:>6.1} / {:.1} s] tracking error {:.3} m, contact periods {}",
                    p.t_s, p.duration_s, p.tracking_error_m, p.collisions
                );
            }
        },
    )?;
    let summary = rec.summary(&world, &scenario.name, "in-process", "formation");
    let json = serde_json::to_string_pretty(&summary)?;
    if let Some(out) = summary_path {
        std::fs::write(out, &json).with_context(|| format!("cannot write {}", out.display()))?;
    }
    println!("{json}");
    if !quiet {
        eprintln!(
            "{}: {} contact periods ({}), final error {:.3} m, goal {}",
            scenario.name,
            summary.total_collisions(),
            summary
                .collisions
                .iter()
                .filter(|(_, n)| **n > 0)
                .map(|(k, n)| format!("{k} {n}"))
                .collect::<Vec<_>>()
                .join(", "),
            summary.final_error_m,
            if summary.reached_goal {
                "reached"
            } else {
                "not reached"
            },
        );
    }
    Ok(())
}

/// Parses the equilibrium input, naming the case and anchor of any error.
fn parse_cases(text: &str) -> Result<Vec<[DVec3; 4]>> {
    let value: serde_json::Value =
        serde_json::from_str(text).context("stdin is not JSON: expected [[[x, y, z] x 4], ...]")?;
    let cases = value
        .as_array()
        .context("expected a JSON array of cases, each an array of four [x, y, z]")?;
    cases
        .iter()
        .enumerate()
        .map(|(c, case)| {
            let anchors = case
                .as_array()
                .filter(|a| a.len() == 4)
                .with_context(|| format!("case {c}: expected an array of exactly four anchors"))?;
            let mut out = [DVec3::ZERO; 4];
            for (k, a) in anchors.iter().enumerate() {
                let xyz: Vec<f64> = a
                    .as_array()
                    .filter(|v| v.len() == 3)
                    .and_then(|v| v.iter().map(|x| x.as_f64()).collect::<Option<Vec<_>>>())
                    .with_context(|| {
                        format!("case {c}, anchor {k}: expected [x, y, z] of three numbers")
                    })?;
                out[k] = DVec3::new(xyz[0], xyz[1], xyz[2]);
            }
            Ok(out)
        })
        .collect()
}

fn equilibrium(params: Option<PathBuf>, max_time_s: f64) -> Result<()> {
    let params = match params {
        Some(p) => Params::from_file(&p)?,
        None => Params::default(),
    };
    if !(max_time_s.is_finite() && max_time_s > 0.0) {
        bail!("--max-time-s must be a positive number, got {max_time_s}");
    }
    let mut text = String::new();
    std::io::stdin()
        .read_to_string(&mut text)
        .context("cannot read stdin")?;
    let cases = parse_cases(&text)?;
    let model = PlatformModel::from_params(&params);
    let l = params.robot.cable_length_m;
    let mut out = Vec::with_capacity(cases.len());
    for (c, anchors) in cases.iter().enumerate() {
        if cdpr_oac::geometry::lowest_point_in_balls(anchors, l).is_none() {
            bail!(
                "case {c}: no point lies within {l} m of all four anchors; the cables cannot hold the MP"
            );
        }
        let s = settle(&model, anchors, settle_start(anchors, l), max_time_s);
        if !s.settled {
            eprintln!(
                "warning: case {c} still moving after {max_time_s} s simulated; printing its last position"
            );
        }
        out.push(s.p.to_array());
    }
    println!("{}", serde_json::to_string(&out)?);
    Ok(())
}
