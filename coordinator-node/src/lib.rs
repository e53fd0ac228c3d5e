//! `cdpr-coordinator`: the coordinator library behind Zenoh. State in; TTC + avoidance + fusion;
//! one command per base per control period, with sequence number and validity; telemetry on its
//! own key. It holds still (zero commands) and says so while a base is missing, silent or
//! stopped (`cdpr_coordinator::watch`); when the state stops, it sends nothing, and the agents
//! stop on their own.
//!
//! The node is a library so that `cdpr` can run it inside itself ([`main_from`]); the binary
//! `cdpr-coordinator` is that function alone.

use std::collections::BTreeSet;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use cdpr_coordinator::ControllerKind;
use cdpr_coordinator::Coordinator;
use cdpr_coordinator::avoidance::AvoidanceController;
use cdpr_coordinator::watch::{BaseWatch, DEFAULT_SILENCE_S};
use cdpr_net::NetConfig;
use cdpr_policy::SacPolicy;
use cdpr_proto::NUM_BASES;
use cdpr_proto::brake::formation_speed_mps;
use cdpr_proto::keys::Role;
use cdpr_proto::msg::{BaseCommand, BaseStatus, Message, SCHEMA_VERSION, StateSnapshot, Telemetry};
use cdpr_proto::scenario::Scenario;
use clap::Parser;
use glam::DVec2;

#[derive(Parser)]
#[command(
    name = "cdpr-coordinator",
    version,
    about = "The CDPR coordinator on Zenoh"
)]
struct Cli {
    /// Scenario file: the trajectory to track and the parameters.
    scenario: PathBuf,
    /// `ttc`, `apf`, `detour` (the policy's scripted teacher) or `sac` (the learned policy from
    /// `--model`).
    #[arg(long, default_value = "apf")]
    controller: String,
    /// The learned policy (ONNX) for `--controller sac`.
    #[arg(long, default_value = "models/oac.onnx")]
    model: PathBuf,
    #[command(flatten)]
    net: cdpr_net::NetArgs,
    /// `realtime` (commands stamped with the wall clock) or `lockstep` (with the state's time).
    #[arg(long, value_enum, default_value_t = cdpr_net::Clock::Realtime)]
    clock: cdpr_net::Clock,
    /// How long a command stays valid, in control periods.
    #[arg(long, default_value_t = 2.0)]
    validity_periods: f64,
    /// The safety shield on the fused command (`cdpr_coordinator::shield`).
    #[arg(long, value_enum, default_value_t = cdpr_net::Switch::On)]
    shield: cdpr_net::Switch,
    /// For `--controller sac`: the stall recovery (`cdpr_coordinator::recovery`), the policy's
    /// teacher driving where the policy makes no progress.
    #[arg(long, value_enum, default_value_t = cdpr_net::Switch::On)]
    recovery: cdpr_net::Switch,
}

/// The coordinator's state handling: states arrive in a Zenoh callback (the cycle runs and the
/// commands go out on Zenoh's receiving thread); peers and the stale-state warning in the main
/// loop. Both lock this.
struct Node {
    coord: Coordinator,
    cmd_pubs: Vec<zenoh::pubsub::Publisher<'static>>,
    telemetry_pub: zenoh::pubsub::Publisher<'static>,
    alive: BTreeSet<Role>,
    seq: u64,
    lockstep: bool,
    validity_s: f64,
    last_state: Instant,
    warned_stale: bool,
    /// Every base's token has been seen at least once.
    seen_every_base: bool,
    /// Lockstep start: the first state, held until every base is known.
    waiting: Option<StateSnapshot>,
    /// Real time: the bases' statuses (a silent or stopped base holds the formation).
    watch: BaseWatch,
    /// The watch's clock: time since the node started.
    started: Instant,
    /// The fastest base's speed in the last commands that moved the formation, m/s: what the
    /// commands say while the formation is held, so that every agent brakes to rest at the
    /// moment the fastest base does (`cdpr_proto::brake`).
    formation_speed_mps: f64,
}

impl Node {
    /// One control period: a state in, one command per base and the telemetry out.
    fn on_state(&mut self, bytes: &[u8]) -> Result<()> {
        let snap = match StateSnapshot::from_json(bytes) {
            Ok(snap) => snap,
            Err(e) => bail!("refused state: {e}"),
        };
        self.last_state = Instant::now();
        self.warned_stale = false;
        if self.lockstep && !self.seen_every_base && !self.missing().is_empty() {
            // Lockstep start: a base's token may still be on its way (it comes over another
            // link than the state). Answer once it is here, as the in-process run would.
            self.waiting = Some(snap);
            return Ok(());
        }
        self.answer(snap)
    }

    /// A peer's liveliness token came or went.
    fn on_peer(&mut self, role: Role, up: bool) -> Result<()> {
        if up {
            self.alive.insert(role);
        } else {
            self.alive.remove(&role);
        }
        self.seen_every_base |= self.missing().is_empty();
        match self.waiting.take() {
            Some(snap) if self.seen_every_base => self.answer(snap),
            other => {
                self.waiting = other;
                Ok(())
            }
        }
    }

    /// The bases whose tokens are missing.
    fn missing(&self) -> Vec<String> {
        (1..=NUM_BASES as u8)
            .map(Role::Base)
            .filter(|r| !self.alive.contains(r))
            .map(|r| r.name())
            .collect()
    }

    /// A base's status arrived (real time only: in lockstep the agents answer each state).
    fn on_status(&mut self, bytes: &[u8]) -> Result<()> {
        let status =
            BaseStatus::from_json(bytes).map_err(|e| anyhow::anyhow!("refused status: {e}"))?;
        let now = self.started.elapsed().as_secs_f64();
        self.watch.on_status(&status, now);
        Ok(())
    }

    /// Why the formation is held still now: a base's token missing, or (in real time) a base
    /// silent or not following ([`BaseWatch`]).
    fn hold_reason(&self) -> Option<String> {
        let missing = self.missing();
        if !missing.is_empty() {
            return Some(format!("{} missing", missing.join(", ")));
        }
        if self.lockstep {
            return None;
        }
        self.watch.hold_reason(self.started.elapsed().as_secs_f64())
    }

    /// Commands for one snapshot (zero while the formation is held) and the telemetry.
    fn answer(&mut self, snap: StateSnapshot) -> Result<()> {
        let stamp = if self.lockstep {
            snap.t_s
        } else {
            cdpr_net::now_s()
        };
        let (commands, telemetry) = if let Some(reason) = self.hold_reason() {
            self.coord.held();
            let why = format!("holding still: {reason}");
            (
                [DVec2::ZERO; NUM_BASES],
                Telemetry {
                    schema: SCHEMA_VERSION,
                    state_seq: snap.seq,
                    t_s: snap.t_s,
                    target: snap.mp,
                    alpha: 0.0,
                    v_ttc_mps: [DVec2::ZERO; NUM_BASES],
                    v_oac_mps: [DVec2::ZERO; NUM_BASES],
                    commands_mps: [DVec2::ZERO; NUM_BASES],
                    shield_correction_mps: [DVec2::ZERO; NUM_BASES],
                    shield: "holding".into(),
                    ttc_status: "holding".into(),
                    holding: Some(why),
                    recovery: false,
                    escape: false,
                    cycle_us: 0.0,
                },
            )
        } else {
            let out = self.coord.cycle(&snap);
            // While held, the commands go on saying the speed the formation last moved at.
            self.formation_speed_mps = formation_speed_mps(&out.commands);
            (out.commands, out.telemetry(&snap))
        };
        self.seq += 1;
        for (i, p) in self.cmd_pubs.iter().enumerate() {
            let c = BaseCommand {
                schema: SCHEMA_VERSION,
                base_id: i as u8 + 1,
                seq: self.seq,
                stamp_s: stamp,
                valid_until_s: stamp + self.validity_s,
                v_mps: commands[i],
                state_seq: snap.seq,
                compute_us: telemetry.cycle_us,
                formation_speed_mps: self.formation_speed_mps,
            };
            cdpr_net::put_now(p, &c)?;
        }
        Ok(cdpr_net::put_now(&self.telemetry_pub, &telemetry)?)
    }
}

/// The shared state of the callbacks and the main loop. A handler that panicked leaves it as it
/// was: the next event carries on with it (the agent's own checks still apply).
fn lock(m: &Mutex<Node>) -> std::sync::MutexGuard<'_, Node> {
    cdpr_net::lock(m)
}

/// The `cdpr-coordinator` command line: parses `args` (the first is the program's name) and
/// runs the node until the scenario ends, SIGINT or SIGTERM.
pub fn main_from<I, T>(args: I) -> Result<()>
where
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    cdpr_net::run_node(args, run)?
}

async fn run(cli: Cli) -> Result<()> {
    cdpr_net::init_log();
    let lockstep = cli.clock.is_lockstep();
    let scenario = Scenario::from_file(&cli.scenario)?;
    // The policy file is checked before the node joins the network: a wrong file never gets to
    // command a base.
    let avoidance: Option<Box<dyn AvoidanceController>> = match cli.controller.as_str() {
        "ttc" => cdpr_teacher::classical_avoidance(ControllerKind::Ttc, &scenario.params.robot),
        "apf" => cdpr_teacher::classical_avoidance(ControllerKind::Apf, &scenario.params.robot),
        "detour" => {
            cdpr_teacher::classical_avoidance(ControllerKind::Detour, &scenario.params.robot)
        }
        "sac" => Some(cdpr_policy::sac_avoidance(
            SacPolicy::load(&cli.model)?,
            &scenario,
            cli.recovery.is_on(),
        )),
        other => bail!("--controller {other:?}: expected ttc, apf, detour or sac"),
    };
    let net = cli.net.apply(NetConfig::default())?;
    let keys = net.keys()?;
    let session = net.open().await?;
    let alive_sub = cdpr_net::watch_peers(&session, &keys).await?;
    let delivery = cdpr_net::Delivery::for_clock(cli.clock);
    let mut cmd_pubs = Vec::new();
    for id in 1..=NUM_BASES as u8 {
        cmd_pubs.push(cdpr_net::publisher(&session, keys.command(id), delivery).await?);
    }
    let node = Arc::new(Mutex::new(Node {
        coord: Coordinator::for_scenario_with(&scenario, avoidance).with_shield(cli.shield.is_on()),
        cmd_pubs,
        telemetry_pub: cdpr_net::publisher(&session, keys.telemetry(), delivery).await?,
        alive: BTreeSet::new(),
        seq: 0,
        lockstep,
        validity_s: cli.validity_periods * scenario.params.sim.control_period_s,
        last_state: Instant::now(),
        warned_stale: false,
        seen_every_base: false,
        waiting: None,
        watch: BaseWatch::new(DEFAULT_SILENCE_S, 0.0),
        started: Instant::now(),
        formation_speed_mps: 0.0,
    }));
    let _state_sub = {
        let node = node.clone();
        cdpr_net::subscribe_with(&session, keys.state(), move |s| {
            let mut n = lock(&node);
            if let Err(e) = n.on_state(&s.payload().to_bytes()) {
                eprintln!("warning: {e:#}");
            }
        })
        .await?
    };
    // The agents' statuses: their heartbeat and mode (real time).
    let _status_sub = if lockstep {
        None
    } else {
        let node = node.clone();
        Some(
            cdpr_net::subscribe_with(
                &session,
                format!("{}/base/*/status", keys.prefix()),
                move |s| {
                    if let Err(e) = lock(&node).on_status(&s.payload().to_bytes()) {
                        eprintln!("warning: {e:#}");
                    }
                },
            )
            .await?,
        )
    };
    // The token says "ready": declared after the state subscription, so that the sim does not
    // start the run before this node hears the state (declarations reach a peer in order).
    let _token = cdpr_net::announce(&session, &keys, Role::Coordinator).await?;
    let mut sigint = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::interrupt())?;
    let mut sigterm = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
    let mut stale_check = tokio::time::interval(Duration::from_millis(100));
    loop {
        tokio::select! {
            s = alive_sub.recv_async() => {
                let Ok(s) = s else { break };
                if let Some((role, up)) = cdpr_net::peer_event(&keys, &s) {
                    let mut n = lock(&node);
                    if let Err(e) = n.on_peer(role, up) {
                        eprintln!("warning: {e:#}");
                    }
                }
            }
            _ = stale_check.tick() => {
                let mut n = lock(&node);
                if !lockstep && !n.warned_stale && n.seq > 0
                    && n.last_state.elapsed() > Duration::from_millis(100) {
                    eprintln!("warning: state stale for 100 ms: no commands (the agents stop on their own)");
                    n.warned_stale = true;
                }
            }
            _ = sigint.recv() => break,
            _ = sigterm.recv() => break,
        }
    }
    drop(_token);
    cdpr_net::close(session, "coordinator").await;
    Ok(())
}
