//! Network figures for `cdpr bench`: the distributed loop's latency, and the raw Zenoh round
//! trip measured in the same run as a reference.

use std::os::unix::process::CommandExt;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use cdpr_proto::msg::{AppliedVelocity, BaseCommand, Message, SCHEMA_VERSION};
use cdpr_proto::scenario::Scenario;
use cdpr_sim::World;
use glam::DVec2;
use serde::Deserialize;
use zenoh::Wait;

use crate::launch::{
    Fleet, Launch, Procs, Topology, agent_niceness, free_ports, loopback, mesh_args, sibling,
};

/// Latency samples the sim node wrote, us.
#[derive(Deserialize, Default)]
pub struct LatencySamples {
    /// From publishing a state to an agent applying the command computed from it.
    pub e2e_us: Vec<f64>,
    /// The same minus the coordinator's compute time for that cycle.
    pub transport_us: Vec<f64>,
}

impl LatencySamples {
    /// Pools another run's samples with these.
    pub fn extend(&mut self, other: LatencySamples) {
        self.e2e_us.extend(other.e2e_us);
        self.transport_us.extend(other.transport_us);
    }
}

/// What joins a latency run beside the six processes.
#[derive(Debug, Clone, Copy, Default)]
pub struct LatencyRun<'a> {
    /// A recorder ([`crate::rec::ZenohRecorder`]) writing a temporary MCAP file.
    pub record: Option<RecordVia>,
    /// A monitoring client subscribed to every key at the monitor endpoint
    /// ([`crate::router`]), counting what it receives.
    pub monitor: bool,
    /// Every link over mutual TLS with the certificates in this directory (`cdpr certs`).
    pub secure: Option<&'a Path>,
    /// The localhost mesh or the lab topology.
    pub topology: Topology,
}

/// How a recorder joins a latency run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RecordVia {
    /// Each process's flight log, merged after the run ([`crate::rec::FlightRecording`]):
    /// what `cdpr run --distributed --record` does.
    FlightLog,
    /// A peer linked to every process.
    EveryProcess,
    /// A client of the monitor router.
    Router,
}

/// What a latency run measured.
pub struct Latency {
    /// The agents' samples.
    pub samples: LatencySamples,
    /// The recorder's report, where one joined.
    pub recorder: Option<crate::rec::RecorderReport>,
    /// Samples the monitoring client received, where one joined.
    pub monitored: Option<u64>,
}

/// Runs the distributed system in real time on `scenario` (the first `seconds` of it) with
/// `with` beside it, and returns the latency samples of the four agents.
pub fn distributed_latency(scenario: &Path, seconds: f64, with: LatencyRun) -> Result<Latency> {
    let dir = std::env::temp_dir().join(format!("cdpr-bench-{}", std::process::id()));
    let (short, value) = crate::launch::cut_scenario(scenario, seconds, &dir, "bench.toml")?;
    let flight = match with.record {
        Some(RecordVia::FlightLog) => {
            Some(crate::rec::FlightRecording::new(&dir.join("bench.mcap"))?)
        }
        _ => None,
    };
    let networked = with.record.filter(|v| *v != RecordVia::FlightLog);
    let mut fleet = Fleet::start(&Launch {
        secure: with.secure,
        topology: with.topology,
        recorded: networked.is_some(),
        flight_log: flight.as_ref().map(|f| f.dir()),
        ..Launch::realtime(&short, "apf")
    })?;
    let info = cdpr_record::RunInfo {
        prefix: fleet.prefix.clone(),
        mode: "distributed".into(),
        scenario_toml: Some(toml::to_string(&value)?),
        ..Default::default()
    };
    let monitor_endpoint = fleet
        .monitor_endpoint
        .clone()
        .context("no monitor router")?;
    // In the lab topology only the lab's namespace reaches the router: the recorder is a
    // `cdpr record` process there, its client, as a lab would run it.
    let mut lab_recorder = None;
    if let Some(lab) = &fleet.lab {
        match networked {
            Some(RecordVia::Router) => {
                let mut c = Command::new(sibling("cdpr")?);
                c.args(["record", "--client", "--connect", &monitor_endpoint])
                    .args(["--prefix", &fleet.prefix, "--out"])
                    .arg(dir.join("bench.mcap"))
                    .stdout(std::process::Stdio::piped())
                    .stderr(std::process::Stdio::null())
                    .process_group(0);
                lab.in_lab(&mut c);
                lab_recorder = Some(KilledOnDrop(Some(c.spawn().context("cdpr record")?)));
            }
            Some(_) => bail!("in the lab topology a recorder is a client of the router"),
            None => {}
        }
    }
    let recorder = match networked.filter(|_| fleet.lab.is_none()) {
        Some(via) => Some(crate::rec::ZenohRecorder::start(
            crate::rec::RecorderOptions {
                connect: match via {
                    RecordVia::Router => vec![monitor_endpoint.clone()],
                    _ => fleet.endpoints.clone(),
                },
                client: via == RecordVia::Router,
                info: info.clone(),
                out: Some(dir.join("bench.mcap")),
                view: None,
                tls: with.secure.map(|d| crate::certs::files(d, "observer")),
            },
        )?),
        None => None,
    };
    let monitor = if with.monitor {
        Some(Monitor::start(&monitor_endpoint, &fleet.prefix)?)
    } else {
        None
    };
    let status = fleet.wait_for_sim()?;
    fleet.shutdown();
    let report = match lab_recorder.as_mut().and_then(|r| r.0.take()) {
        // Ctrl-C finishes its file; it prints its report.
        Some(child) => {
            // SAFETY: kill takes plain integers.
            unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGINT) };
            let out = child.wait_with_output()?;
            // Its report is the pretty JSON object it prints last (Zenoh may log to stdout).
            let text = String::from_utf8_lossy(&out.stdout);
            let json = text.rfind("\n{\n").map_or(&text[..], |i| &text[i + 1..]);
            Some(serde_json::from_str(json).context("the lab's recorder printed no report")?)
        }
        None => match flight {
            Some(f) => Some(f.finish(&info, None)?),
            None => recorder.map(|r| r.stop(None)).transpose()?,
        },
    };
    let monitored = monitor.map(Monitor::stop).transpose()?;
    if !status.success() {
        bail!("the sim node failed ({status})");
    }
    let lat = std::fs::read_to_string(fleet.dir.join("summary.latency.json"))
        .context("the sim wrote no latency samples")?;
    let _ = std::fs::remove_dir_all(&fleet.dir);
    let _ = std::fs::remove_dir_all(&dir);
    Ok(Latency {
        samples: serde_json::from_str(&lat)?,
        recorder: report,
        monitored,
    })
}

/// A child process killed (and reaped) when dropped, also on an error.
struct KilledOnDrop(Option<std::process::Child>);

impl Drop for KilledOnDrop {
    fn drop(&mut self) {
        if let Some(c) = &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// A monitoring client in this process: a Zenoh client of the monitor router (with the
/// router's transport, as docs/PROTOCOL.md asks of every client), counting every sample under
/// the prefix.
struct Monitor {
    runtime: tokio::runtime::Runtime,
    session: zenoh::Session,
    count: std::sync::Arc<std::sync::atomic::AtomicU64>,
}

impl Monitor {
    fn start(endpoint: &str, prefix: &str) -> Result<Self> {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()?;
        let count = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
        let c = count.clone();
        let session = runtime.block_on(async {
            let net = cdpr_net::NetConfig {
                mode: cdpr_net::Mode::Client,
                connect: vec![endpoint.to_string()],
                ..cdpr_net::NetConfig::default().with_env()?
            };
            let session = net.open().await?;
            session
                .declare_subscriber(format!("{prefix}/**"))
                .callback(move |_| {
                    c.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                })
                .background()
                .await
                .map_err(anyhow::Error::msg)?;
            anyhow::Ok(session)
        })?;
        Ok(Monitor {
            runtime,
            session,
            count,
        })
    }

    fn stop(self) -> Result<u64> {
        let n = self.count.load(std::sync::atomic::Ordering::Relaxed);
        self.runtime
            .block_on(cdpr_net::close(self.session, "monitor"));
        Ok(n)
    }
}

/// Raw Zenoh round trips (us) of a `bytes`-long message between this process and a `cdpr
/// zenoh-pong` child, with the same session settings and QoS as the control messages: back to
/// back, or one every `pace` (the processes then sleep between messages, as in the control loop).
pub fn pingpong(bytes: usize, rounds: usize, pace: Option<Duration>) -> Result<Vec<f64>> {
    let ports = free_ports(2)?;
    let prefix = format!("cdpr/pingpong-{}", std::process::id());
    let mut pong = Command::new(sibling("cdpr")?);
    pong.args(["zenoh-pong", "--prefix", &prefix]).args([
        "--listen",
        &loopback(ports[1]),
        "--connect",
        &loopback(ports[0]),
    ]);
    // Stopped when this returns, also on an error.
    let mut procs = Procs::default();
    procs.spawn("coordinator".into(), pong, 0)?;
    cdpr_net::block_on(async {
        let net = cdpr_net::NetConfig {
            prefix: prefix.clone(),
            listen: vec![loopback(ports[0])],
            connect: vec![loopback(ports[1])],
            ..cdpr_net::NetConfig::default().with_env()?
        };
        let session = net.open().await?;
        let ping = cdpr_net::publisher(
            &session,
            format!("{prefix}/ping"),
            cdpr_net::Delivery::Latest,
        )
        .await?;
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
    })?
}

/// The pong side: echoes every ping.
pub fn pong(prefix: &str, listen: Vec<String>, connect: Vec<String>) -> Result<()> {
    cdpr_net::block_on(async {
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
        let pong = cdpr_net::publisher(
            &session,
            format!("{prefix}/pong"),
            cdpr_net::Delivery::Latest,
        )
        .await?;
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
    })?
}

/// A reference message: the sequence number, a timestamp, padded with `x` to `bytes`.
fn stamped(seq: u64, t_s: f64, bytes: usize) -> Vec<u8> {
    let mut v = Vec::with_capacity(bytes.max(16));
    v.extend_from_slice(&seq.to_le_bytes());
    v.extend_from_slice(&t_s.to_le_bytes());
    v.resize(bytes.max(16), b'x');
    v
}

fn unstamp(b: &[u8]) -> Option<(u64, f64)> {
    let seq = u64::from_le_bytes(b.get(0..8)?.try_into().ok()?);
    let t = f64::from_le_bytes(b.get(8..16)?.try_into().ok()?);
    Some((seq, t))
}

/// Sizes of the loop's own messages on the wire, for the references.
#[derive(Debug, Clone, Copy)]
pub struct WireSizes {
    /// The state snapshot (sim to coordinator) of the scenario's first period.
    pub state: usize,
    /// One base command (coordinator to each agent).
    pub command: usize,
    /// One applied velocity (each agent to the sim).
    pub applied: usize,
}

/// The loop's own messages as they go on the wire (a state, a command, an applied velocity),
/// with every number at full precision as in a run.
pub fn wire_messages(scenario: &Scenario) -> Result<[Vec<u8>; 3]> {
    let v = DVec2::new(0.061_234_567_8, -0.012_345_678_9);
    let t = 1_765_681_234.521_234;
    let state = World::from_scenario(scenario)?.snapshot();
    let command = BaseCommand {
        schema: SCHEMA_VERSION,
        base_id: 1,
        seq: 123_456,
        stamp_s: t,
        valid_until_s: 1_765_681_234.561_234,
        v_mps: v,
        state_seq: 123_456,
        compute_us: 205.123,
        formation_speed_mps: 0.071_234_567_8,
    };
    let applied = AppliedVelocity {
        schema: SCHEMA_VERSION,
        base_id: 1,
        state_seq: 123_456,
        cmd_seq: 123_456,
        cmd_state_seq: 123_456,
        v_mps: v,
        compute_us: 205.123,
        t_apply_s: t,
    };
    Ok([state.to_json(), command.to_json(), applied.to_json()])
}

impl WireSizes {
    /// The sizes in `scenario` ([`wire_messages`]).
    pub fn of(scenario: &Scenario) -> Result<Self> {
        let [state, command, applied] = wire_messages(scenario)?;
        Ok(Self {
            state: state.len(),
            command: command.len(),
            applied: applied.len(),
        })
    }
}

/// Raw Zenoh in the distributed loop's own pattern, with no control code: this process plays
/// the sim and publishes a state-sized message every `period`; a relay process plays the
/// coordinator and answers each with four command-sized messages, one per base; four relay
/// processes play the agents (with the agents' niceness) and answer with an applied-sized
/// message stamped on receipt. Returns, as `e2e_latency_us` does, the time from publishing to
/// each agent's stamp, us. Same session settings, threading and mesh as the launched nodes.
/// With `listener`, a seventh process linked to the six subscribes to every key and does
/// nothing with what it gets: what one more subscriber of every key (a recorder's traffic,
/// none of its work) costs the loop's transport.
pub fn fanout(
    sizes: WireSizes,
    rounds: usize,
    period: Duration,
    listener: bool,
) -> Result<Vec<f64>> {
    let ports = free_ports(if listener { 7 } else { 6 })?;
    let prefix = format!("cdpr/fanout-{}", std::process::id());
    // Named as the roles they play: stopped agents first when this returns, also on an error.
    let mut relays = Procs::default();
    let cdpr = sibling("cdpr")?;
    for k in 0..5 {
        let mut c = Command::new(&cdpr);
        c.arg("zenoh-relay").args(mesh_args(&prefix, &ports, k));
        if k < 4 {
            c.args(["--base", &(k + 1).to_string()]);
            c.args(["--bytes", &sizes.applied.to_string()]);
            relays.spawn(format!("base-{}", k + 1), c, agent_niceness())?;
        } else {
            c.args(["--bytes", &sizes.command.to_string()]);
            relays.spawn("coordinator".into(), c, 0)?;
        }
    }
    if listener {
        let mut c = Command::new(&cdpr);
        c.arg("zenoh-relay").args(mesh_args(&prefix, &ports, 6));
        c.args(["--listener", "--bytes", "0"]);
        relays.spawn("listener".into(), c, 0)?;
    }
    let net = cdpr_net::NetConfig {
        prefix: prefix.clone(),
        listen: vec![loopback(ports[5])],
        connect: ports[..5].iter().map(|p| loopback(*p)).collect(),
        gossip: false,
        ..cdpr_net::NetConfig::default().with_env()?
    };
    cdpr_net::block_on(async move {
        let session = net.open().await?;
        let state = cdpr_net::publisher(
            &session,
            format!("{prefix}/state"),
            cdpr_net::Delivery::Latest,
        )
        .await?;
        let applied = cdpr_net::subscribe(&session, format!("{prefix}/applied/*")).await?;
        let mut e2e = Vec::with_capacity(4 * rounds);
        let mut ticker = tokio::time::interval(period);
        ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let start = Instant::now();
        let mut seq = 0u64;
        // Samples count from 20 periods after every relay first answered.
        let mut counted_from: Option<u64> = None;
        while e2e.len() < 4 * rounds {
            ticker.tick().await;
            seq += 1;
            let t0 = cdpr_net::now_s();
            state
                .put(stamped(seq, t0, sizes.state))
                .await
                .map_err(anyhow::Error::msg)?;
            // The four answers to this state, until the period ends.
            let deadline = Instant::now() + period;
            let mut answered = 0;
            while answered < 4 {
                let left = deadline.saturating_duration_since(Instant::now());
                let Ok(Ok(s)) = tokio::time::timeout(left, applied.recv_async()).await else {
                    break;
                };
                let Some((s_seq, t_agent)) = unstamp(&s.payload().to_bytes()) else {
                    continue;
                };
                if s_seq == seq {
                    answered += 1;
                    if counted_from.is_some_and(|from| seq >= from) {
                        e2e.push((t_agent - t0) * 1e6);
                    }
                }
            }
            if counted_from.is_none() {
                if answered == 4 {
                    counted_from = Some(seq + 20);
                } else if start.elapsed() > Duration::from_secs(20) {
                    bail!("the fan-out relays did not all answer within 20 s");
                }
            }
        }
        session.close().await.map_err(anyhow::Error::msg)?;
        Ok(e2e)
    })?
}

/// A relay process of [`fanout`]: the coordinator (four commands per state) or a base (one
/// answer per command, stamped on receipt), answering in Zenoh callbacks as the nodes do; or,
/// `listener`, a subscriber of every key that answers nothing.
pub fn relay(net: cdpr_net::NetArgs, base: Option<u8>, bytes: usize, listener: bool) -> Result<()> {
    cdpr_net::block_on(async move {
        let net = net.apply(cdpr_net::NetConfig::default())?;
        let prefix = net.prefix.clone();
        let session = net.open().await?;
        let _sub = match base {
            _ if listener => {
                cdpr_net::subscribe_with(&session, format!("{prefix}/**"), |_| {}).await?
            }
            None => {
                let mut pubs = Vec::new();
                for id in 1..=4 {
                    pubs.push(
                        cdpr_net::publisher(
                            &session,
                            format!("{prefix}/cmd/{id}"),
                            cdpr_net::Delivery::Latest,
                        )
                        .await?,
                    );
                }
                cdpr_net::subscribe_with(&session, format!("{prefix}/state"), move |s| {
                    if let Some((seq, _)) = unstamp(&s.payload().to_bytes()) {
                        for p in &pubs {
                            let _ = p.put(stamped(seq, 0.0, bytes)).wait();
                        }
                    }
                })
                .await?
            }
            Some(id) => {
                let p = cdpr_net::publisher(
                    &session,
                    format!("{prefix}/applied/{id}"),
                    cdpr_net::Delivery::Latest,
                )
                .await?;
                cdpr_net::subscribe_with(&session, format!("{prefix}/cmd/{id}"), move |s| {
                    if let Some((seq, _)) = unstamp(&s.payload().to_bytes()) {
                        let _ = p.put(stamped(seq, cdpr_net::now_s(), bytes)).wait();
                    }
                })
                .await?
            }
        };
        let mut sigint = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::interrupt())?;
        sigint.recv().await;
        session.close().await.map_err(anyhow::Error::msg)?;
        Ok(())
    })?
}

#[cfg(test)]
mod tests {
    use super::{stamped, unstamp};

    #[test]
    fn a_reference_message_carries_its_sequence_and_stamp_at_the_asked_size() {
        let m = stamped(42, 1_765_681_234.5, 1234);
        assert_eq!(m.len(), 1234);
        assert_eq!(unstamp(&m), Some((42, 1_765_681_234.5)));
        // Never shorter than its header; a truncated message is refused, not misread.
        assert_eq!(stamped(7, 0.0, 3).len(), 16);
        assert_eq!(unstamp(&m[..15]), None);
    }
}

/// What [`recorder_load`] measured.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RecorderLoad {
    /// CDPRs whose traffic was published.
    pub cdprs: usize,
    /// Messages published (a state, four commands, four applied velocities and a telemetry
    /// message per CDPR and control period, the sizes of a run).
    pub published: u64,
    /// Messages the recorder received and wrote.
    pub recorded: u64,
    /// Its largest backlog, messages.
    pub max_backlog: u64,
    /// The file's size, bytes.
    pub bytes: u64,
    /// Seconds of traffic.
    pub seconds: f64,
}

/// A recorder ([`crate::rec::ZenohRecorder`]) under the traffic of `cdprs` CDPRs at the
/// control period for `seconds`, published from another Zenoh session: how many messages it
/// wrote of those published. Each CDPR's keys lie under one prefix the recorder subscribes to,
/// so they are recorded as they travelled, without a scene (the scene is drawn for one CDPR).
pub fn recorder_load(scenario: &Scenario, cdprs: usize, seconds: f64) -> Result<RecorderLoad> {
    use cdpr_proto::keys::Keys;
    let ports = free_ports(1)?;
    let prefix = format!("cdpr/load-{}", std::process::id());
    let dir = std::env::temp_dir().join(format!("cdpr-load-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let file = dir.join("load.mcap");
    let period = Duration::from_secs_f64(scenario.params.sim.control_period_s);
    let [state, command, applied] = wire_messages(scenario)?;
    // A telemetry message is about as long as a state with its eight velocities.
    let telemetry = state.clone();
    let (published, report) = cdpr_net::block_on(async {
        let net = cdpr_net::NetConfig {
            prefix: prefix.clone(),
            listen: vec![loopback(ports[0])],
            gossip: false,
            ..cdpr_net::NetConfig::default().with_env()?
        };
        let session = net.open().await?;
        let recorder = crate::rec::ZenohRecorder::start(crate::rec::RecorderOptions {
            connect: vec![loopback(ports[0])],
            client: false,
            info: cdpr_record::RunInfo {
                prefix: prefix.clone(),
                mode: "bench".into(),
                ..Default::default()
            },
            out: Some(file.clone()),
            view: None,
            tls: None,
        })?;
        // Let the link come up.
        tokio::time::sleep(Duration::from_millis(500)).await;
        let mut messages: Vec<(zenoh::pubsub::Publisher<'static>, Vec<u8>)> = Vec::new();
        for k in 0..cdprs {
            let keys = Keys::new(&format!("{prefix}/cdpr-{k}"))?;
            messages.push((
                cdpr_net::publisher(&session, keys.state(), cdpr_net::Delivery::Latest).await?,
                state.clone(),
            ));
            for id in 1..=4u8 {
                messages.push((
                    cdpr_net::publisher(&session, keys.command(id), cdpr_net::Delivery::Latest)
                        .await?,
                    command.clone(),
                ));
                messages.push((
                    cdpr_net::publisher(&session, keys.applied(id), cdpr_net::Delivery::Latest)
                        .await?,
                    applied.clone(),
                ));
            }
            messages.push((
                cdpr_net::publisher(&session, keys.telemetry(), cdpr_net::Delivery::Latest).await?,
                telemetry.clone(),
            ));
        }
        let start = Instant::now();
        let mut tick = tokio::time::interval(period);
        let mut published = 0u64;
        while start.elapsed().as_secs_f64() < seconds {
            tick.tick().await;
            for (p, payload) in &messages {
                p.put(payload.clone()).await.map_err(anyhow::Error::msg)?;
                published += 1;
            }
        }
        // Let the last messages arrive before the recorder stops.
        tokio::time::sleep(Duration::from_millis(500)).await;
        let report = recorder.stop(None)?;
        session.close().await.map_err(anyhow::Error::msg)?;
        anyhow::Ok((published, report))
    })??;
    let _ = std::fs::remove_dir_all(&dir);
    Ok(RecorderLoad {
        cdprs,
        published,
        recorded: report.stats.total(),
        max_backlog: report.max_backlog,
        bytes: report.stats.bytes,
        seconds,
    })
}
