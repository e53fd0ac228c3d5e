//! `cdpr-base-agent`: one per robot, onboard. Receives its command and the shared state over
//! Zenoh, runs [`cdpr_base_agent::AgentCore`], drives its motors (the simulator over Zenoh, or a
//! dry run), publishes its status, and stops safely on its own.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use cdpr_base_agent::hardware::{DryRun, Motors};
use cdpr_base_agent::{AgentConfig, AgentCore};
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

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Clock {
    /// Tick every control period on the wall clock.
    Realtime,
    /// Tick once per state snapshot, on the simulator's time (tests, reproducible runs).
    Lockstep,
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
    /// Clock.
    #[arg(long, value_enum, default_value = "realtime")]
    clock: Clock,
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
    async fn send(&self, v: DVec2, state_seq: u64, cmd: (u64, u64), compute_us: f64) -> Result<()> {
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
        cdpr_net::put(&self.publisher, &msg).await
    }
}

#[tokio::main(flavor = "multi_thread", worker_threads = 1)]
async fn main() -> Result<()> {
    cdpr_net::init_log();
    let cli = Cli::parse();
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
    let cli_id = id;
    let net = cli.net.apply(file.net)?;
    let keys = net.keys()?;
    let session = net.open().await?;
    let _token = cdpr_net::announce(&session, &keys, Role::Base(cli_id)).await?;
    let cmd_sub = cdpr_net::subscribe(&session, keys.command(cli_id)).await?;
    let state_sub = cdpr_net::subscribe(&session, keys.state()).await?;
    let alive_sub = cdpr_net::watch_peers(&session, &keys).await?;
    let status_pub = cdpr_net::publisher(&session, keys.status(cli_id)).await?;
    let sim_motors = match cli.motors {
        MotorsKind::Sim => Some(SimMotors {
            publisher: cdpr_net::publisher(&session, keys.applied(cli_id)).await?,
            base_id: cli_id,
        }),
        MotorsKind::DryRun => None,
    };
    let mut dry = DryRun::default();
    let mut core = AgentCore::new(cli_id, file.agent.clone(), Role::all());
    let mut ticker = tokio::time::interval(Duration::from_secs_f64(cli.period_s));
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut sigint = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::interrupt())?;
    let mut sigterm = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
    // Lockstep: the state this agent still has to answer, and when it arrived.
    let mut pending: Option<(u64, f64, tokio::time::Instant)> = None;
    let mut last_state: (u64, f64) = (0, 0.0);
    let mut ticks: u64 = 0;
    let mut last_tick = tokio::time::Instant::now();
    let lockstep = cli.clock == Clock::Lockstep;
    let now = |last_state: (u64, f64)| {
        if lockstep {
            last_state.1
        } else {
            cdpr_net::now_s()
        }
    };
    loop {
        let mut tick_now = false;
        tokio::select! {
            s = cmd_sub.recv_async() => {
                let Ok(s) = s else { break };
                let t = now(last_state);
                match core.on_command_bytes(&s.payload().to_bytes(), t) {
                    Err(e) => tracing_warn(&format!("base {}: {e}", cli_id)),
                    // In real time a valid command is applied at once (the timer below is only
                    // the watchdog); in lockstep when it answers the pending state.
                    Ok(()) if !lockstep => tick_now = true,
                    Ok(()) => {}
                }
                if let (Some((seq, _, _)), Some(c)) = (pending, core.command())
                    && c.state_seq >= seq {
                        tick_now = true;
                    }
            }
            s = state_sub.recv_async() => {
                let Ok(s) = s else { break };
                if let Ok(st) = StateStamp::from_json(&s.payload().to_bytes()) {
                    last_state = (st.seq, st.t_s);
                    core.on_state(now(last_state));
                    if lockstep {
                        pending = Some((st.seq, st.t_s, tokio::time::Instant::now()));
                        // The command for this state may have overtaken it (it comes from
                        // another process).
                        tick_now = core.command().is_some_and(|c| c.state_seq >= st.seq);
                    }
                }
            }
            s = alive_sub.recv_async() => {
                let Ok(s) = s else { break };
                if let Some((role, alive)) = cdpr_net::peer_event(&keys, &s) {
                    core.on_peer(role, alive);
                }
            }
            _ = ticker.tick() => {
                if lockstep {
                    // No command for the pending state within 300 ms: tick anyway, so that a lost
                    // coordinator still leads to a stop on the simulator's time.
                    if let Some((_, _, at)) = pending && at.elapsed() > Duration::from_millis(300) {
                        tick_now = true;
                    }
                } else {
                    // Watchdog tick: only if no command made the agent tick for a period.
                    tick_now = last_tick.elapsed().as_secs_f64() >= 0.9 * cli.period_s;
                }
            }
            _ = sigint.recv() => { core.shutdown(); }
            _ = sigterm.recv() => { core.shutdown(); }
        }
        if !tick_now {
            continue;
        }
        let state_seq = pending.take().map_or(last_state.0, |p| p.0);
        let t = now(last_state);
        let dt = if lockstep {
            cli.period_s
        } else {
            last_tick.elapsed().as_secs_f64().min(2.0 * cli.period_s)
        };
        last_tick = tokio::time::Instant::now();
        let v = core.tick(t, dt);
        let (cmd_seq, cmd_state_seq, compute_us) = core
            .command()
            .map_or((0, 0, 0.0), |c| (c.seq, c.state_seq, c.compute_us));
        match &sim_motors {
            Some(m) => {
                m.send(v, state_seq, (cmd_seq, cmd_state_seq), compute_us)
                    .await?
            }
            None => dry.apply(v, state_seq, cmd_seq, compute_us)?,
        }
        ticks += 1;
        if ticks % 5 == 0 || core.mode() != AgentMode::Running {
            cdpr_net::put(&status_pub, &core.status(t)).await?;
        }
        if core.stop_reason() == Some(&cdpr_base_agent::StopReason::Shutdown)
            && core.mode() == AgentMode::Stopped
        {
            break;
        }
        if core.stop_reason() == Some(&cdpr_base_agent::StopReason::Shutdown) && lockstep {
            // Nobody ticks a lockstep agent after shutdown: brake on the wall clock.
            while core.mode() != AgentMode::Stopped {
                let v = core.tick(t, cli.period_s);
                if let Some(m) = &sim_motors {
                    m.send(v, state_seq, (0, 0), 0.0).await?;
                }
            }
            break;
        }
    }
    drop(_token);
    session.close().await.map_err(anyhow::Error::msg)?;
    Ok(())
}

fn tracing_warn(msg: &str) {
    eprintln!("warning: {msg}");
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_example_robot_configuration_parses() {
        let text = include_str!("../../../config/robot.example.toml");
        let f: super::RobotFile = toml::from_str(text).unwrap();
        assert_eq!(f.id, Some(1));
        assert_eq!(f.net.mode, cdpr_net::Mode::Client);
        assert_eq!(f.net.prefix, "cdpr/lab-a");
        f.net.zenoh_config().unwrap();
        assert!(toml::from_str::<super::RobotFile>("[net]\nmdoe = \"peer\"\n").is_err());
    }
}
