//! Network figures for `cdpr bench`: the distributed loop's latency, and the raw Zenoh round
//! trip measured in the same run as a reference.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use serde::Deserialize;

use crate::launch::{Fleet, Launch, free_ports, sibling, signal};

/// Latency samples the sim node wrote, us.
#[derive(Deserialize)]
pub struct LatencySamples {
    /// From publishing a state to an agent applying the command computed from it.
    pub e2e_us: Vec<f64>,
    /// The same minus the coordinator's compute time for that cycle.
    pub transport_us: Vec<f64>,
}

/// Runs the distributed system in real time on `scenario` (the first `seconds` of it) and returns
/// the latency samples of the four agents.
pub fn distributed_latency(scenario: &Path, seconds: f64) -> Result<LatencySamples> {
    let dir = std::env::temp_dir().join(format!("cdpr-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let text = std::fs::read_to_string(scenario)
        .with_context(|| format!("cannot read {}", scenario.display()))?;
    let mut value: toml::Value = toml::from_str(&text)?;
    value["duration_s"] = toml::Value::Float(seconds);
    let short = dir.join("bench.toml");
    std::fs::write(&short, toml::to_string(&value)?)?;
    let mut fleet = Fleet::start(&Launch {
        scenario: &short,
        clock: "realtime",
        controller: "apf",
        model: std::path::Path::new(crate::learn::DEFAULT_MODEL),
        trace: false,
    })?;
    let status = fleet.wait_for_sim()?;
    fleet.shutdown();
    if !status.success() {
        bail!("the sim node failed ({status})");
    }
    let lat = std::fs::read_to_string(fleet.dir.join("summary.latency.json"))
        .context("the sim wrote no latency samples")?;
    let _ = std::fs::remove_dir_all(&fleet.dir);
    let _ = std::fs::remove_dir_all(&dir);
    Ok(serde_json::from_str(&lat)?)
}

/// Raw Zenoh round trips (us) of a `bytes`-long message between this process and a `cdpr
/// zenoh-pong` child, with the same session settings and QoS as the control messages: back to
/// back, or one every `pace` (the processes then sleep between messages, as in the control loop).
pub fn pingpong(bytes: usize, rounds: usize, pace: Option<Duration>) -> Result<Vec<f64>> {
    let ports = free_ports(2)?;
    let ep = |p: u16| format!("tcp/127.0.0.1:{p}");
    let prefix = format!("cdpr/pingpong-{}", std::process::id());
    let mut child = Command::new(sibling("cdpr")?)
        .args([
            "zenoh-pong",
            "--prefix",
            &prefix,
            "--listen",
            &ep(ports[1]),
            "--connect",
            &ep(ports[0]),
        ])
        .spawn()
        .context("cannot start the pong process")?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    let result = rt.block_on(async {
        let net = cdpr_net::NetConfig {
            prefix: prefix.clone(),
            listen: vec![ep(ports[0])],
            connect: vec![ep(ports[1])],
            ..cdpr_net::NetConfig::default().with_env()?
        };
        let session = net.open().await?;
        let ping = cdpr_net::publisher(&session, format!("{prefix}/ping")).await?;
        let pong = session
            .declare_subscriber(format!("{prefix}/pong"))
            .await
            .map_err(anyhow::Error::msg)?;
        let payload = vec![b'x'; bytes];
        // Wait for the other side.
        let start = Instant::now();
        loop {
            ping.put(payload.clone())
                .await
                .map_err(anyhow::Error::msg)?;
            if tokio::time::timeout(Duration::from_millis(100), pong.recv_async())
                .await
                .is_ok()
            {
                break;
            }
            if start.elapsed() > Duration::from_secs(20) {
                bail!("no pong after 20 s");
            }
        }
        let mut rtt = Vec::with_capacity(rounds);
        let warm_up = if pace.is_some() { 20 } else { 200 };
        let mut ticker = pace.map(|p| {
            let mut t = tokio::time::interval(p);
            t.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
            t
        });
        for k in 0..rounds + warm_up {
            if let Some(t) = &mut ticker {
                t.tick().await;
            }
            let t = Instant::now();
            ping.put(payload.clone())
                .await
                .map_err(anyhow::Error::msg)?;
            tokio::time::timeout(Duration::from_secs(1), pong.recv_async())
                .await
                .context("pong lost")?
                .map_err(anyhow::Error::msg)?;
            if k >= warm_up {
                rtt.push(t.elapsed().as_secs_f64() * 1e6);
            }
        }
        session.close().await.map_err(anyhow::Error::msg)?;
        Ok(rtt)
    });
    signal(&child, libc::SIGINT);
    let _ = child.wait();
    result
}

/// The pong side: echoes every ping.
pub fn pong(prefix: &str, listen: Vec<String>, connect: Vec<String>) -> Result<()> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    rt.block_on(async {
        let net = cdpr_net::NetConfig {
            prefix: prefix.to_string(),
            listen,
            connect,
            ..cdpr_net::NetConfig::default().with_env()?
        };
        let session = net.open().await?;
        let ping = session
            .declare_subscriber(format!("{prefix}/ping"))
            .await
            .map_err(anyhow::Error::msg)?;
        let pong = cdpr_net::publisher(&session, format!("{prefix}/pong")).await?;
        let mut sigint = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::interrupt())?;
        loop {
            tokio::select! {
                s = ping.recv_async() => {
                    let Ok(s) = s else { break };
                    pong.put(s.payload().clone()).await.map_err(anyhow::Error::msg)?;
                }
                _ = sigint.recv() => break,
            }
        }
        session.close().await.map_err(anyhow::Error::msg)?;
        Ok(())
    })
}
