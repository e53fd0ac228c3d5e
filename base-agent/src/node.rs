//! `cdpr-base-agent`: one per robot, onboard. Receives its command and the shared state over
//! Zenoh, runs [`cdpr_base_agent::AgentCore`], drives its motors (the simulator over Zenoh, or a
//! dry run), publishes its status, and stops safely on its own.
//!
//! The node is in the library (feature `node`) so that `cdpr` can run it inside itself
//! ([`main_from`]); the binary `cdpr-base-agent` is that function alone.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crate::hardware::{DryRun, Motors};
use crate::{AgentConfig, AgentCore};
use anyhow::{Context, Result, bail};
use cdpr_net::NetConfig;
use cdpr_proto::keys::Role;
use cdpr_proto::msg::{AgentMode, AppliedVelocity, Message, SCHEMA_VERSION, StateStamp};
use clap::{Parser, ValueEnum};
use glam::DVec2;
use serde::Deserialize;

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum MotorsKind {
    /// The simulator's base, over Zenoh.
    Sim,
    /// Log only.
    DryRun,
}

#[derive(Parser)]
#[command(
    name = "cdpr-base-agent",
    version,
    about = "Onboard agent of one mobile base"
)]
struct Cli {
    /// Base id, 1..=4 (or `id` in the configuration file).
    #[arg(long)]
    id: Option<u8>,
    /// Robot configuration file (TOML: [net] and [agent] tables); flags override it.
    #[arg(long)]
    config: Option<PathBuf>,
    #[command(flatten)]
    net: cdpr_net::NetArgs,
    /// Motors.
    #[arg(long, value_enum, default_value = "sim")]
    motors: MotorsKind,
    /// Clock: the wall clock, or the simulator's time from the state (lockstep).
    #[arg(long, value_enum, default_value_t = cdpr_net::Clock::Realtime)]
    clock: cdpr_net::Clock,
    /// Control period, s.
    #[arg(long, default_value_t = 0.02)]
    period_s: f64,
}

/// The robot configuration file.
#[derive(Debug, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
struct RobotFile {
    id: Option<u8>,
    net: NetConfig,
    agent: AgentConfig,
}

struct SimMotors {
    publisher: zenoh::pubsub::Publisher<'static>,
    base_id: u8,
}

impl SimMotors {
    fn send(&self, v: DVec2, state_seq: u64, cmd: (u64, u64), compute_us: f64) -> Result<()> {
        let msg = AppliedVelocity {
            schema: SCHEMA_VERSION,
            base_id: self.base_id,
            state_seq,
            cmd_seq: cmd.0,
            cmd_state_seq: cmd.1,
            v_mps: v,
            compute_us,
            t_apply_s: cdpr_net::now_s(),
        };
        Ok(cdpr_net::put_now(&self.publisher, &msg)?)
    }
}

/// How long after a command's validity the agent wakes to stop on it, s: the wall clock and
/// the timer's clock are two clocks, and at the deadline the command must be past its validity
/// by both.
const DEADLINE_MARGIN_S: f64 = 0.000_5;

/// Lockstep: how long an agent waits for the command answering a state while every peer is
/// alive (a coordinator that is alive but answers nothing for this long counts as hung).
const LOCKSTEP_HUNG: Duration = Duration::from_secs(3);

/// The agent's event handling around [`AgentCore`]: commands (and in lockstep, states) arrive in
/// Zenoh callbacks, the watchdog, peers and signals in the main loop; both lock this.
struct Agent {
    id: u8,
    core: AgentCore,
    sim_motors: Option<SimMotors>,
    dry: DryRun,
    status_pub: zenoh::pubsub::Publisher<'static>,
    lockstep: bool,
    period_s: f64,
    /// Lockstep: the state this agent still has to answer, and when it arrived.
    pending: Option<(u64, f64, Instant)>,
    last_state: (u64, f64),
    last_tick: Instant,
    /// Every peer's token has been seen at least once.
    seen_every_peer: bool,
    /// Shut down and at rest: the process may end.
    done: bool,
    /// The refused commands' warnings, rate-limited.
    refusals: Throttled,
}

/// A warning printed at most once a second, with the count of those held back: a peer that
/// floods an agent with bad commands must not make it spend its time writing to stderr (the
/// status counts every refusal anyway).
struct Throttled {
    last: Option<Instant>,
    held: u64,
}

impl Throttled {
    fn note(&mut self, msg: &str) {
        if self
            .last
            .is_some_and(|t| t.elapsed() < Duration::from_secs(1))
        {
            self.held += 1;
            return;
        }
        if self.held > 0 {
            warn(&format!(
                "{msg} (and {} more refused in the last second)",
                self.held
            ));
        } else {
            warn(msg);
        }
        self.last = Some(Instant::now());
        self.held = 0;
    }
}

impl Agent {
    /// Agent time: the wall clock in real time, the simulator's in lockstep.
    fn now(&self) -> f64 {
        if self.lockstep {
            self.last_state.1
        } else {
            cdpr_net::now_s()
        }
    }

    fn on_command(&mut self, bytes: &[u8]) -> Result<()> {
        match self.core.on_command_bytes(bytes, self.now()) {
            Err(e) => {
                self.refusals.note(&format!("base {}: {e}", self.id));
                Ok(())
            }
            // In real time a valid command is applied at once (the timer is only the
            // watchdog); in lockstep when it answers the pending state.
            Ok(()) if !self.lockstep => self.tick(),
            Ok(()) => self.answer_pending(),
        }
    }

    /// Lockstep only: a state snapshot (its header) arrived.
    fn on_state(&mut self, bytes: &[u8]) -> Result<()> {
        let Ok(st) = StateStamp::from_json(bytes) else {
            return Ok(());
        };
        self.last_state = (st.seq, st.t_s);
        self.core.on_state();
        self.pending = Some((st.seq, st.t_s, Instant::now()));
        // The command for this state may have overtaken it (it comes from another process).
        self.answer_pending()
    }

    /// A peer's liveliness token came or went.
    fn on_peer(&mut self, role: Role, alive: bool) -> Result<()> {
        self.core.on_peer(role, alive);
        self.seen_every_peer |= !self.core.peer_missing();
        if self.lockstep {
            self.answer_pending()
        } else if !alive {
            // A lost peer stops this base now, not on the next watchdog tick: every agent
            // hears the loss at about the same moment, and they start braking together.
            self.tick()
        } else {
            Ok(())
        }
    }

    /// Real time: when the command followed runs out, by the monotonic clock (a little after
    /// its `valid_until_s`, so that the wall clock has passed it too). The four commands of a
    /// period share their validity, so four agents whose coordinator went silent stop at the
    /// same moment, not each on its own tick.
    fn deadline(&self) -> Option<tokio::time::Instant> {
        if self.lockstep {
            return None;
        }
        let c = self.core.command()?;
        let left_s = (c.valid_until_s - cdpr_net::now_s()).max(0.0) + DEADLINE_MARGIN_S;
        Some(tokio::time::Instant::now() + Duration::from_secs_f64(left_s.min(1.0)))
    }

    /// The deadline came: ticks if the command followed has indeed run out (a newer one may
    /// have come since the deadline was taken).
    fn on_deadline(&mut self) -> Result<()> {
        let t = self.now();
        if self.core.command().is_some_and(|c| t > c.valid_until_s) {
            self.tick()
        } else {
            Ok(())
        }
    }

    /// Lockstep: ticks once the command for the pending state is here and every peer is known.
    /// At the start a peer's token may still be on its way when the first state and command
    /// arrive (they come over other links): waiting for it keeps lockstep deterministic, where
    /// ticking at once would hold this base still for a period that the in-process run moves.
    fn answer_pending(&mut self) -> Result<()> {
        let answered = match (self.pending, self.core.command()) {
            (Some((seq, _, _)), Some(c)) => c.state_seq >= seq,
            _ => false,
        };
        if answered && !self.core.peer_missing() {
            self.tick()
        } else {
            Ok(())
        }
    }

    fn on_watchdog(&mut self) -> Result<()> {
        let tick_now = if self.lockstep {
            // No answer to the pending state: tick anyway once a peer that was there is gone
            // (or after LOCKSTEP_HUNG), so that a lost coordinator still leads to a stop on the
            // simulator's time. A slow coordinator is waited for: lockstep stays deterministic
            // on a loaded machine.
            self.pending.is_some_and(|(_, _, at)| {
                let waited = at.elapsed();
                let lost = self.seen_every_peer && self.core.peer_missing();
                (lost && waited > Duration::from_millis(50)) || waited > LOCKSTEP_HUNG
            })
        } else {
            // Only if no command made the agent tick lately. While running, commands tick it
            // every period and a lapse wakes it at the command's validity (`on_deadline`): the
            // watchdog waits a period and a half, so that commands arriving just after the
            // boundaries of the wall clock's periods (the states are published on them) do not
            // make it tick twice a period. While braking, on every boundary (a stop may have
            // begun between two), so that the four agents' brakes step in the same instants.
            let since = match self.core.mode() {
                AgentMode::Stopping => 0.25,
                AgentMode::Running => 1.5,
                _ => 0.9,
            };
            self.last_tick.elapsed().as_secs_f64() >= since * self.period_s
        };
        if tick_now { self.tick() } else { Ok(()) }
    }

    /// One step of the state machine, and the velocity it gives to the motors.
    fn tick(&mut self) -> Result<()> {
        let state_seq = self.pending.take().map_or(self.last_state.0, |p| p.0);
        let t = self.now();
        let dt = if self.lockstep {
            self.period_s
        } else {
            self.last_tick
                .elapsed()
                .as_secs_f64()
                .min(2.0 * self.period_s)
        };
        self.last_tick = Instant::now();
        let v = self.core.tick(t, dt);
        let (cmd_seq, cmd_state_seq, compute_us) = self
            .core
            .command()
            .map_or((0, 0, 0.0), |c| (c.seq, c.state_seq, c.compute_us));
        match &self.sim_motors {
            Some(m) => m.send(v, state_seq, (cmd_seq, cmd_state_seq), compute_us)?,
            None => self.dry.apply(v, state_seq, cmd_seq, compute_us)?,
        }
        // Every tick: the status is also the agent's heartbeat, by which the coordinator holds
        // the formation within a few periods when this agent freezes (a frozen process keeps its
        // sockets, so its liveliness token lasts until the link's lease runs out).
        cdpr_net::put_now(&self.status_pub, &self.core.status(t))?;
        let shut_down = self.core.stop_reason() == Some(&crate::StopReason::Shutdown);
        if shut_down && self.core.mode() == AgentMode::Stopped {
            self.done = true;
        } else if shut_down && self.lockstep {
            // Nobody ticks a lockstep agent after shutdown: brake on the wall clock.
            while self.core.mode() != AgentMode::Stopped {
                let v = self.core.tick(t, self.period_s);
                if let Some(m) = &self.sim_motors {
                    m.send(v, state_seq, (0, 0), 0.0)?;
                }
            }
            self.done = true;
        }
        Ok(())
    }
}

/// The shared state of the callbacks and the main loop. A handler that panicked leaves it as it
/// was: the next event carries on with it (the agent's own checks still apply).
fn lock(m: &Mutex<Agent>) -> std::sync::MutexGuard<'_, Agent> {
    cdpr_net::lock(m)
}

/// The `cdpr-base-agent` command line: parses `args` (the first is the program's name) and runs
/// the agent until it is told to stop.
pub fn main_from<I, T>(args: I) -> Result<()>
where
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    cdpr_net::run_node(args, run)?
}

async fn run(cli: Cli) -> Result<()> {
    cdpr_net::init_log();
    let file: RobotFile = match &cli.config {
        Some(p) => toml::from_str(
            &std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))?,
        )
        .with_context(|| format!("{}", p.display()))?,
        None => RobotFile::default(),
    };
    let id = cli
        .id
        .or(file.id)
        .context("no base id: give --id or `id` in the configuration")?;
    if !(1..=4).contains(&id) {
        bail!("base id must be 1..=4, got {id}");
    }
    let net = cli.net.apply(file.net)?;
    let keys = net.keys()?;
    let session = net.open().await?;
    let lockstep = cli.clock.is_lockstep();
    let delivery = cdpr_net::Delivery::for_clock(cli.clock);
    let sim_motors = match cli.motors {
        MotorsKind::Sim => Some(SimMotors {
            publisher: cdpr_net::publisher(&session, keys.applied(id), delivery).await?,
            base_id: id,
        }),
        MotorsKind::DryRun => None,
    };
    let mut agent_config = file.agent.clone();
    if lockstep {
        // In lockstep the agent's clock is the last state it saw, and a command computed from
        // the next state may overtake that state: no clock to disagree with.
        agent_config.max_clock_lead_s = f64::INFINITY;
    }
    let agent = Arc::new(Mutex::new(Agent {
        id,
        core: AgentCore::new(id, agent_config, Role::all()),
        sim_motors,
        dry: DryRun::default(),
        status_pub: cdpr_net::publisher(&session, keys.status(id), delivery).await?,
        lockstep,
        period_s: cli.period_s,
        pending: None,
        last_state: (0, 0.0),
        last_tick: Instant::now(),
        seen_every_peer: false,
        done: false,
        refusals: Throttled {
            last: None,
            held: 0,
        },
    }));
    // Wakes the main loop once the agent has shut down from a callback's tick.
    let finished = Arc::new(tokio::sync::Notify::new());
    // What every handler does after an event: report an error, wake the main loop when done.
    let handle = {
        let finished = finished.clone();
        Arc::new(move |what: &str, r: Result<()>, a: &Agent| {
            if let Err(e) = r {
                warn(&format!("base {}: {what}: {e:#}", a.id));
            }
            if a.done {
                finished.notify_one();
            }
        })
    };
    // Commands are handled on Zenoh's receiving thread: decoded, checked, applied and answered
    // without a hand-over to another thread.
    let _cmd_sub = {
        let (agent, handle) = (agent.clone(), handle.clone());
        cdpr_net::subscribe_with(&session, keys.command(id), move |s| {
            let mut a = lock(&agent);
            let r = a.on_command(&s.payload().to_bytes());
            handle("command", r, &a);
        })
        .await?
    };
    // In real time the agent does not subscribe to the state: every command names the snapshot
    // it was computed from, which tells the state's freshness (AgentCore::on_command), and a
    // state then wakes one process (the coordinator) instead of five. In lockstep the agent
    // runs on the simulator's clock, which it reads from the state.
    let _state_sub = if lockstep {
        let (agent, handle) = (agent.clone(), handle.clone());
        Some(
            cdpr_net::subscribe_with(&session, keys.state(), move |s| {
                let mut a = lock(&agent);
                let r = a.on_state(&s.payload().to_bytes());
                handle("state", r, &a);
            })
            .await?,
        )
    } else {
        None
    };
    // Peers' tokens on Zenoh's receiving thread, as the commands: a lost peer stops this base
    // at once, not when the main loop next runs (on a shared machine the agents, at a lower
    // priority, ran up to a period or two after the sim's drives had noticed the same loss).
    let _alive_sub = {
        let (agent, handle) = (agent.clone(), handle.clone());
        cdpr_net::watch_peers_with(&session, &keys, move |role, alive| {
            let mut a = lock(&agent);
            let r = a.on_peer(role, alive);
            handle("peer", r, &a);
        })
        .await?
    };
    // The token says "ready": declared after every subscription, so that nobody acts on this
    // agent's presence before it hears its commands (declarations reach a peer in order).
    let _token = cdpr_net::announce(&session, &keys, Role::Base(id)).await?;
    // The watchdog ticks on the wall clock's period boundaries, as every agent's does: four agents
    // that lose their commands brake in the same instants (and a clock of the lab's, PTP or
    // chrony, keeps them there), not each at the phase it happened to start with.
    let period = Duration::from_secs_f64(cli.period_s);
    let phase_s = cdpr_net::now_s().rem_euclid(cli.period_s);
    let first = tokio::time::Instant::now() + Duration::from_secs_f64(cli.period_s - phase_s);
    let mut ticker = tokio::time::interval_at(first, period);
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut sigint = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::interrupt())?;
    let mut sigterm = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
    loop {
        let deadline = lock(&agent).deadline();
        tokio::select! {
            _ = ticker.tick() => {
                let mut a = lock(&agent);
                let r = a.on_watchdog();
                handle("watchdog", r, &a);
            }
            _ = sleep_until(deadline) => {
                let mut a = lock(&agent);
                let r = a.on_deadline();
                handle("deadline", r, &a);
            }
            _ = sigint.recv() => { lock(&agent).core.shutdown(); }
            _ = sigterm.recv() => { lock(&agent).core.shutdown(); }
            _ = finished.notified() => {}
        }
        if lock(&agent).done {
            break;
        }
    }
    drop(_token);
    cdpr_net::close(session, "base agent").await;
    Ok(())
}

/// Sleeps until `at`; forever if `None`.
async fn sleep_until(at: Option<tokio::time::Instant>) {
    match at {
        Some(at) => tokio::time::sleep_until(at).await,
        None => std::future::pending().await,
    }
}

fn warn(msg: &str) {
    eprintln!("warning: {msg}");
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_example_robot_configuration_parses() {
        let text = include_str!("../../config/robot.example.toml");
        let f: super::RobotFile = toml::from_str(text).unwrap();
        assert_eq!(f.id, Some(1));
        assert_eq!(f.net.mode, cdpr_net::Mode::Client);
        assert_eq!(f.net.prefix, "cdpr/lab-a");
        f.net.zenoh_config().unwrap();
        assert!(toml::from_str::<super::RobotFile>("[net]\nmdoe = \"peer\"\n").is_err());
    }
}
