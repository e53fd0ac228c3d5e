//! `cdpr-coordinator`: the coordinator library behind Zenoh. State in; TTC + avoidance + fusion;
//! one command per base per control period, with sequence number and validity; telemetry on its
//! own key. It holds still (zero commands) and says so while a base is missing; when the state
//! stops, it sends nothing, and the agents stop on their own.

use std::collections::BTreeSet;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Result, bail};
use cdpr_coordinator::Coordinator;
use cdpr_coordinator::avoidance::AvoidanceController;
use cdpr_coordinator::in_process::ControllerKind;
use cdpr_net::NetConfig;
use cdpr_policy::SacController;
use cdpr_proto::NUM_BASES;
use cdpr_proto::keys::Role;
use cdpr_proto::msg::{BaseCommand, Message, SCHEMA_VERSION, StateSnapshot, Telemetry};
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
    #[arg(long, default_value = "realtime")]
    clock: String,
    /// How long a command stays valid, in control periods.
    #[arg(long, default_value_t = 2.0)]
    validity_periods: f64,
}

#[tokio::main(flavor = "multi_thread", worker_threads = 1)]
async fn main() -> Result<()> {
    cdpr_net::init_log();
    let cli = Cli::parse();
    let lockstep = cdpr_net::parse_lockstep(&cli.clock)?;
    let scenario = Scenario::from_file(&cli.scenario)?;
    // The policy file is checked before the node joins the network: a wrong file never gets to
    // command a base.
    let avoidance: Option<Box<dyn AvoidanceController>> = match cli.controller.as_str() {
        "ttc" => ControllerKind::Ttc.avoidance(&scenario),
        "apf" => ControllerKind::Apf.avoidance(&scenario),
        "detour" => ControllerKind::Detour.avoidance(&scenario),
        "sac" => Some(Box::new(SacController::load(
            &cli.model,
            scenario.params.robot.v_max_mps,
        )?)),
        other => bail!("--controller {other:?}: expected ttc, apf, detour or sac"),
    };
    let net = cli.net.apply(NetConfig::default())?;
    let keys = net.keys()?;
    let session = net.open().await?;
    let _token = cdpr_net::announce(&session, &keys, Role::Coordinator).await?;
    let state_sub = cdpr_net::subscribe(&session, keys.state()).await?;
    let alive_sub = cdpr_net::watch_peers(&session, &keys).await?;
    let mut cmd_pubs = Vec::new();
    for id in 1..=NUM_BASES as u8 {
        cmd_pubs.push(cdpr_net::publisher(&session, keys.command(id)).await?);
    }
    let telemetry_pub = cdpr_net::publisher(&session, keys.telemetry()).await?;
    let mut coord = Coordinator::for_scenario_with(&scenario, avoidance);
    let period = scenario.params.sim.control_period_s;
    let mut alive: BTreeSet<Role> = BTreeSet::new();
    let mut seq = 0u64;
    let mut sigint = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::interrupt())?;
    let mut sigterm = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
    let mut last_state = tokio::time::Instant::now();
    let mut warned_stale = false;
    loop {
        tokio::select! {
            s = alive_sub.recv_async() => {
                let Ok(s) = s else { break };
                if let Some((role, up)) = cdpr_net::peer_event(&keys, &s) {
                    if up { alive.insert(role); } else { alive.remove(&role); }
                }
            }
            s = state_sub.recv_async() => {
                let Ok(s) = s else { break };
                let snap = match StateSnapshot::from_json(&s.payload().to_bytes()) {
                    Ok(snap) => snap,
                    Err(e) => { eprintln!("warning: refused state: {e}"); continue; }
                };
                last_state = tokio::time::Instant::now();
                warned_stale = false;
                let missing: Vec<String> = (1..=NUM_BASES as u8)
                    .map(Role::Base)
                    .filter(|r| !alive.contains(r))
                    .map(|r| r.name())
                    .collect();
                let stamp = if lockstep { snap.t_s } else { cdpr_net::now_s() };
                let (commands, telemetry) = if missing.is_empty() {
                    let out = coord.cycle(&snap);
                    (out.commands, Telemetry {
                        schema: SCHEMA_VERSION,
                        state_seq: snap.seq,
                        t_s: snap.t_s,
                        target: out.target.p,
                        alpha: out.alpha,
                        v_ttc_mps: out.ttc.v_mps,
                        v_oac_mps: out.v_oac,
                        commands_mps: out.commands,
                        ttc_status: format!("{:?}", out.ttc.status).to_lowercase(),
                        holding: None,
                        cycle_us: out.cycle_us,
                    })
                } else {
                    let why = format!("holding still: {} missing", missing.join(", "));
                    ([DVec2::ZERO; NUM_BASES], Telemetry {
                        schema: SCHEMA_VERSION,
                        state_seq: snap.seq,
                        t_s: snap.t_s,
                        target: snap.mp,
                        alpha: 0.0,
                        v_ttc_mps: [DVec2::ZERO; NUM_BASES],
                        v_oac_mps: [DVec2::ZERO; NUM_BASES],
                        commands_mps: [DVec2::ZERO; NUM_BASES],
                        ttc_status: "holding".into(),
                        holding: Some(why),
                        cycle_us: 0.0,
                    })
                };
                seq += 1;
                for (i, p) in cmd_pubs.iter().enumerate() {
                    let c = BaseCommand {
                        schema: SCHEMA_VERSION,
                        base_id: i as u8 + 1,
                        seq,
                        stamp_s: stamp,
                        valid_until_s: stamp + cli.validity_periods * period,
                        v_mps: commands[i],
                        state_seq: snap.seq,
                        compute_us: telemetry.cycle_us,
                    };
                    cdpr_net::put(p, &c).await?;
                }
                cdpr_net::put(&telemetry_pub, &telemetry).await?;
            }
            _ = tokio::time::sleep(Duration::from_millis(100)) => {
                if !lockstep && !warned_stale && last_state.elapsed() > Duration::from_millis(100) && seq > 0 {
                    eprintln!("warning: state stale for 100 ms: no commands (the agents stop on their own)");
                    warned_stale = true;
                }
            }
            _ = sigint.recv() => break,
            _ = sigterm.recv() => break,
        }
    }
    drop(_token);
    session.close().await.map_err(anyhow::Error::msg)?;
    Ok(())
}
