//! The `cdpr` command line's arguments: the subcommands and their flags, and the controller
//! each names.

use std::path::{Path, PathBuf};

use anyhow::Result;
use cdpr::launch::Topology;
use cdpr::learn::{self, DEFAULT_MODEL, EvalController};
use cdpr_coordinator::ControllerKind;
use cdpr_coordinator::avoidance::AvoidanceController;
use cdpr_net::{Clock, Switch};
use cdpr_policy::SacPolicy;
use cdpr_proto::scenario::Scenario;
use cdpr_teacher::Detour;
use clap::{Parser, Subcommand, ValueEnum};

#[derive(Parser)]
#[command(
    name = "cdpr",
    version,
    about = "CDPR with four mobile bases: run, plot, benchmark"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

/// Which controllers move the bases (see `cdpr_coordinator::ControllerKind`).
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ControllerArg {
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
    pub fn name(self) -> &'static str {
        match self {
            ControllerArg::Ttc => "ttc",
            ControllerArg::Apf => "apf",
            ControllerArg::Sac => "sac",
            ControllerArg::Detour => "detour",
        }
    }

    /// The same controller as `cdpr eval` names it.
    pub fn eval_kind(self) -> EvalController {
        match self {
            ControllerArg::Ttc => EvalController::Ttc,
            ControllerArg::Apf => EvalController::Apf,
            ControllerArg::Sac => EvalController::Sac,
            ControllerArg::Detour => EvalController::Detour,
        }
    }

    /// The avoidance controller for an in-process run.
    pub fn avoidance(
        self,
        scenario: &Scenario,
        model: &Path,
        detour: Option<&Path>,
        recovery: Switch,
    ) -> Result<Option<Box<dyn AvoidanceController>>> {
        Ok(match self {
            ControllerArg::Ttc => cdpr_closed_loop::avoidance(ControllerKind::Ttc, scenario),
            ControllerArg::Apf => cdpr_closed_loop::avoidance(ControllerKind::Apf, scenario),
            ControllerArg::Detour => Some(Box::new(Detour::new(
                learn::detour_config(detour)?,
                &scenario.params.robot,
            ))),
            ControllerArg::Sac => Some(cdpr_policy::sac_avoidance(
                SacPolicy::load(model)?,
                scenario,
                recovery.is_on(),
            )),
        })
    }
}

/// Which random scenarios `cdpr eval --in-coordinator` draws
/// (`cdpr_train::deploy::ScenarioMix`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum MixArg {
    /// One obstacle that stands on the path or walks onto it and stops.
    Paper,
    /// Two such obstacles, one after the other.
    TwoObstacles,
    /// One obstacle that paces back and forth across the path and never stops.
    NeverStops,
}

impl MixArg {
    /// The library's mix.
    pub fn mix(self) -> cdpr_train::deploy::ScenarioMix {
        match self {
            MixArg::Paper => cdpr_train::deploy::ScenarioMix::Paper,
            MixArg::TwoObstacles => cdpr_train::deploy::ScenarioMix::TwoObstacles,
            MixArg::NeverStops => cdpr_train::deploy::ScenarioMix::NeverStops,
        }
    }
}

/// Which controller `cdpr eval` drives.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum EvalControllerArg {
    /// The learned policy alone (`--model`).
    Sac,
    /// The artificial potential field alone.
    Apf,
    /// The tracking controller alone, straight at the target.
    Ttc,
    /// The scripted detour planner that teaches the policy.
    Detour,
}

#[derive(Subcommand)]
pub enum Command {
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
        /// The safety shield on every command (`cdpr_coordinator::shield`), in process and in
        /// the distributed coordinator.
        #[arg(long, value_enum, default_value_t = Switch::On)]
        shield: Switch,
        /// For `--controller sac`: the stall recovery (`cdpr_coordinator::recovery`), the
        /// policy's teacher driving where the policy makes no progress (`off`: the policy's own
        /// figure).
        #[arg(long, value_enum, default_value_t = Switch::On)]
        recovery: Switch,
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
        #[command(flatten)]
        rec: RecordArgs,
        #[command(flatten)]
        secure: SecureArgs,
        /// How a distributed run's processes are networked: `mesh` (the loopback, a full peer
        /// mesh, a monitor router beside it) or `lab` (each agent in its own network namespace
        /// across a veth link, every process a client of a router; needs root).
        #[arg(long, value_enum, default_value_t = Topology::Mesh)]
        topology: Topology,
    },
    /// The main job: the low-obstacle scenario, distributed over Zenoh on localhost, in real
    /// time, with its plot (`low-obstacle.png`).
    Demo {
        /// Where to draw the plot.
        #[arg(long, default_value = "low-obstacle.png")]
        plot: PathBuf,
        #[command(flatten)]
        rec: RecordArgs,
        #[command(flatten)]
        secure: SecureArgs,
    },
    /// A real-time distributed run with a timed fault plan: processes killed, frozen or
    /// restarted, links delayed, throttled, black-holed or cut, messages lost, a clock skewed
    /// (docs/FAULTS.md); the summary says, per fault, when each base came to rest and whether
    /// the run resumed.
    Chaos {
        /// Scenario file.
        scenario: PathBuf,
        /// The fault plan (TOML `[[fault]]` tables; examples in `faults/`).
        #[arg(long)]
        faults: PathBuf,
        /// Which controller moves the bases (default: `sac`, the committed policy).
        #[arg(long, value_enum)]
        controller: Option<ControllerArg>,
        /// The learned policy for `--controller sac`.
        #[arg(long, default_value = DEFAULT_MODEL)]
        model: PathBuf,
        /// The safety shield on every command.
        #[arg(long, value_enum, default_value_t = Switch::On)]
        shield: Switch,
        /// Write the summary JSON here (it is printed on stdout too).
        #[arg(long)]
        summary: Option<PathBuf>,
        /// Draw the bases' speeds and the cables' stretch with the faults marked: SVG, or PNG
        /// when the name ends in `.png`.
        #[arg(long)]
        plot: Option<PathBuf>,
        /// Record every message of the run into this MCAP file (docs/RECORDING.md).
        #[arg(long)]
        record: Option<PathBuf>,
        #[command(flatten)]
        secure: SecureArgs,
    },
    /// A lab CA and one certificate per role (sim, coordinator, base-1..base-4, perception,
    /// observer, router) for `--secure` and the robots' configurations (docs/PROTOCOL.md, "Security").
    Certs {
        /// The directory to write `ca.pem`, `ca.key`, `ROLE.pem` and `ROLE.key` into.
        #[arg(long)]
        out: PathBuf,
        /// An address the certificates name (repeatable; default 127.0.0.1): every address a
        /// process is reached at (Zenoh checks it on connect).
        #[arg(long = "ip")]
        ips: Vec<std::net::IpAddr>,
    },
    /// Join a running system and record every key under its prefix into an MCAP file until
    /// stopped (Ctrl-C finishes the file; docs/RECORDING.md).
    Record {
        /// Endpoint to connect to (repeatable): each process of a peer mesh, or the router.
        #[arg(long, required = true)]
        connect: Vec<String>,
        /// Join as a client of a router instead of a peer.
        #[arg(long)]
        client: bool,
        /// The key prefix of the CDPR to record.
        #[arg(long, default_value = cdpr_proto::keys::DEFAULT_PREFIX)]
        prefix: String,
        /// The MCAP file to write.
        #[arg(long)]
        out: PathBuf,
        /// The scenario the system runs, kept in the file (the scene's target path; replay and
        /// plot need it).
        #[arg(long)]
        scenario: Option<PathBuf>,
        /// Stop after this many seconds (default: at Ctrl-C).
        #[arg(long)]
        duration_s: Option<f64>,
        /// Serve the recording live over the Foxglove WebSocket protocol on this port.
        #[arg(long, num_args = 0..=1, default_missing_value = "8765")]
        view: Option<u16>,
    },
    /// Feed a recording's states to the coordinator and compare its commands with the
    /// recorded ones, period by period.
    Replay {
        /// The MCAP file.
        recording: PathBuf,
        /// The controller (default: the recorded one).
        #[arg(long, value_enum)]
        controller: Option<ControllerArg>,
        /// The policy for `--controller sac` (default: the recorded one).
        #[arg(long)]
        model: Option<PathBuf>,
        /// The safety shield (default: as recorded).
        #[arg(long, value_enum)]
        shield: Option<Switch>,
        /// The scenario, where the recording does not hold it.
        #[arg(long)]
        scenario: Option<PathBuf>,
        /// Write the per-period differences here (JSON lines).
        #[arg(long)]
        per_period: Option<PathBuf>,
    },
    /// Draw a recording's trajectory (the same picture as `cdpr run --plot`).
    Plot {
        /// The MCAP file.
        recording: PathBuf,
        /// SVG, or PNG when the name ends in `.png`.
        #[arg(long)]
        out: PathBuf,
        /// The scenario, where the recording does not hold it.
        #[arg(long)]
        scenario: Option<PathBuf>,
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
        /// With `--in-coordinator`: which random scenarios: `paper` (one obstacle, as above),
        /// `two-obstacles` (two of them 1.1-1.6 m apart on a 4.5 m path), `never-stops` (one that paces
        /// back and forth across the path).
        #[arg(long, value_enum, default_value_t = MixArg::Paper, requires = "in_coordinator")]
        mix: MixArg,
        /// The safety shield on every command: in the coordinator with `--in-coordinator`, on
        /// the policy's actions in the training episodes without.
        #[arg(long, value_enum, default_value_t = Switch::On)]
        shield: Switch,
        /// With `--in-coordinator`, for `sac`: the stall recovery (`cdpr_coordinator::recovery`),
        /// the policy's teacher driving where the policy makes no progress (`off`: the policy's
        /// own figure).
        #[arg(long, value_enum, default_value_t = Switch::On)]
        recovery: Switch,
        /// With `--in-coordinator`: the crossing gate (`cdpr_coordinator::gate`), the target
        /// held before the lane of an obstacle moving across the path until it is out of the
        /// way (`[params.gate]` in a scenario file for `cdpr run`).
        #[arg(long, value_enum, default_value_t = Switch::On)]
        gate: Switch,
        /// Scenarios run at once with `--in-coordinator` (default: the machine's cores).
        #[arg(long)]
        threads: Option<usize>,
        /// With `--in-coordinator`: write every failed scenario here as a scenario file
        /// (`failed-INDEX.toml`), to run it again with `cdpr run`.
        #[arg(long, requires = "in_coordinator")]
        failures: Option<PathBuf>,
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
        /// Scenario of the safety shield's figures (obstacles that keep moving), run with the
        /// committed policy.
        #[arg(long, default_value = "scenarios/crossing.toml")]
        shield_scenario: PathBuf,
        /// Seconds of real-time distributed run for the latency figures (0: skip them).
        #[arg(long, default_value_t = 20.0)]
        network_s: f64,
        /// Rounds of the runs without and with a recorder, alternated and pooled (the
        /// recorder's cost measured against the same stretch of the machine's load).
        #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u64).range(1..))]
        network_rounds: u64,
        /// Only the distributed loop's figures (skips the compute benchmarks).
        #[arg(long)]
        network_only: bool,
    },
    /// Several CDPRs at once on this machine, each its own processes under its own prefix, in
    /// real time: commands refused as stale, end-to-end latency, CPU per kind of process
    /// (README's load table).
    Fleet {
        /// Scenario file each CDPR runs.
        scenario: PathBuf,
        /// How many CDPRs at once; a comma-separated list runs each level in turn.
        #[arg(long, value_delimiter = ',', default_value = "1")]
        cdprs: Vec<usize>,
        /// Seconds of each run (the scenario cut to it).
        #[arg(long, default_value_t = 20.0)]
        duration_s: f64,
        /// The learned policy the coordinators run.
        #[arg(long, default_value = DEFAULT_MODEL)]
        model: PathBuf,
        /// Write the rows as JSON here (they are printed on stdout too).
        #[arg(long)]
        summary: Option<PathBuf>,
    },
    /// A Zenoh router: the monitor endpoint of a launched run (every key, every message, from
    /// one endpoint) and the lab network's router. `--listen` is where clients connect,
    /// `--connect` each process of a peer mesh it serves (docs/PROTOCOL.md, "Monitoring and the
    /// lab topology").
    Router {
        #[command(flatten)]
        net: cdpr_net::NetArgs,
        /// No line at start (a launcher's router).
        #[arg(long)]
        quiet: bool,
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
        /// Subscribe to every key and answer nothing (one more subscriber, as a recorder).
        #[arg(long)]
        listener: bool,
    },
}

/// Mutual TLS and access control on every link of a distributed run (docs/PROTOCOL.md,
/// "Security").
#[derive(Debug, Clone, Default, clap::Args)]
pub struct SecureArgs {
    /// Every link over mutual TLS, every process filtering what it accepts by the sender's
    /// certificate (a fresh lab CA and certificates for the run, or those of `--certs`).
    #[arg(long)]
    pub secure: bool,
    /// The certificates to use (`cdpr certs --out DIR`); with `--secure`.
    #[arg(long, requires = "secure")]
    pub certs: Option<PathBuf>,
}

impl SecureArgs {
    /// The certificates' directory of a secure run (written afresh into `scratch` unless
    /// `--certs` names one), or `None`.
    /// In the lab topology the certificates also name the router's address on each robot's
    /// link (Zenoh checks the name on connect).
    pub fn dir(&self, scratch: &Path, lab: bool) -> Result<Option<PathBuf>> {
        if !self.secure {
            return Ok(None);
        }
        if let Some(d) = &self.certs {
            return Ok(Some(d.clone()));
        }
        let mut ips = vec!["127.0.0.1".parse()?];
        if lab {
            ips.extend(cdpr::labnet::router_ips());
        }
        cdpr::certs::write(scratch, &ips)?;
        Ok(Some(scratch.to_path_buf()))
    }
}

/// Recording and live view of a run (`cdpr run`, `cdpr demo`).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct RecordArgs {
    /// Record every message of the run, with its 3-D scene and time series, into this MCAP file
    /// (docs/RECORDING.md).
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Serve the run live over the Foxglove WebSocket protocol (`ws://localhost:PORT`; default
    /// port 8765).
    #[arg(long, num_args = 0..=1, default_missing_value = "8765")]
    pub view: Option<u16>,
}
