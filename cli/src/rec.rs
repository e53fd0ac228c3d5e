//! Recording runs (`--record`, `--view`, `cdpr record`), replaying them (`cdpr replay`) and
//! drawing them (`cdpr plot`): the network and command-line adapters of `cdpr_record`.
//!
//! - [`RunRecorder`]: an in-process run publishes nothing; each period it records the messages
//!   a distributed run would have sent (state, commands, telemetry, the agents' status), on the
//!   same keys, at the simulator's time.
//! - [`ZenohRecorder`]: joins a running system, subscribes to every key under its prefix and
//!   records each sample as it came (publish time from the sender's Zenoh timestamp, receive
//!   time from this clock), on a thread of its own; nothing is dropped (an unbounded queue
//!   between Zenoh's callback and the writer, its high-water mark reported).
//! - [`replay`]: the recorded states through a coordinator, its commands against the recorded
//!   ones.

use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result, bail};
use cdpr_closed_loop::Period;
use cdpr_coordinator::Coordinator;
use cdpr_coordinator::avoidance::AvoidanceController;
use cdpr_net::{Mode, NetConfig};
use cdpr_proto::NUM_BASES;
use cdpr_proto::keys::{Keys, Role};
use cdpr_proto::scenario::Scenario;
use cdpr_record::{LiveView, RecordStats, RecordedRun, Recording, RunInfo};
use cdpr_sim::run::TracePoint;
use glam::DVec2;
use serde::Serialize;

/// Nanoseconds since the Unix epoch, now.
pub fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// The description of a run this binary launches (`cdpr run`, `cdpr demo`), with its
/// scenario's text.
pub fn launched_run(
    prefix: &str,
    mode: &str,
    controller: &str,
    model: &Path,
    shield: bool,
    clock: &str,
    scenario: &Path,
) -> Result<RunInfo> {
    Ok(RunInfo {
        prefix: prefix.into(),
        mode: mode.into(),
        controller: Some(controller.into()),
        model: Some(model.display().to_string()),
        shield: Some(shield),
        clock: Some(clock.into()),
        scenario_toml: Some(
            std::fs::read_to_string(scenario)
                .with_context(|| format!("cannot read {}", scenario.display()))?,
        ),
    })
}

/// Starts the live view on `port` of every interface of the loopback (`--view`).
pub fn start_view(port: Option<u16>) -> Result<Option<LiveView>> {
    port.map(|p| {
        let v = LiveView::start("127.0.0.1", p)?;
        eprintln!(
            "live view: ws://localhost:{} (Foxglove: Open connection, Foxglove WebSocket)",
            v.port()
        );
        Ok(v)
    })
    .transpose()
}

/// Records an in-process run period by period.
pub struct RunRecorder {
    rec: Recording,
    base_ns: u64,
    error: Option<anyhow::Error>,
}

impl RunRecorder {
    /// A recorder of the in-process run `info` describes, into `path` and/or a live view.
    pub fn new(info: &RunInfo, path: Option<&Path>, view: Option<LiveView>) -> Result<Self> {
        let rec = Recording::new(info, path, view)?;
        Ok(Self {
            rec,
            base_ns: now_ns(),
            error: None,
        })
    }

    fn try_period(&mut self, p: &Period) -> Result<()> {
        let ns = self.base_ns + (p.state.t_s * 1e9).round() as u64;
        let keys = self.rec.keys().clone();
        self.rec.value(&keys.state(), p.state, ns)?;
        for c in p.commands {
            self.rec.value(&keys.command(c.base_id), c, ns)?;
        }
        self.rec
            .value(&keys.telemetry(), &p.out.telemetry(p.state), ns)?;
        if let Some(st) = &p.statuses {
            for s in st {
                self.rec.value(&keys.status(s.base_id), s, ns)?;
            }
        }
        Ok(())
    }

    /// Records one period (the first error is kept for [`RunRecorder::finish`]; the run goes
    /// on).
    pub fn period(&mut self, p: &Period) {
        if self.error.is_none()
            && let Err(e) = self.try_period(p)
        {
            self.error = Some(e);
        }
    }

    /// Finishes the file with the run's summary.
    pub fn finish(self, summary_json: &str) -> Result<RecordStats> {
        if let Some(e) = self.error {
            return Err(e.context("recording the run"));
        }
        Ok(self.rec.finish(Some(summary_json))?)
    }
}

/// One sample from Zenoh's callback to the writer.
struct Sample {
    key: String,
    payload: Vec<u8>,
    publish_ns: u64,
    receive_ns: u64,
}

/// What a [`ZenohRecorder`] joins and writes.
pub struct RecorderOptions {
    /// Endpoints to connect to.
    pub connect: Vec<String>,
    /// Client of a router instead of a peer.
    pub client: bool,
    /// The run (its prefix names the keys recorded).
    pub info: RunInfo,
    /// The MCAP file.
    pub out: Option<PathBuf>,
    /// The live view.
    pub view: Option<LiveView>,
    /// The certificate files of a secure run (the observer's).
    pub tls: Option<cdpr_net::TlsFiles>,
}

/// What a [`ZenohRecorder`] did.
#[derive(Debug, Clone, Serialize, serde::Deserialize)]
pub struct RecorderReport {
    /// The recording's counts.
    pub stats: RecordStats,
    /// Samples Zenoh delivered to the recorder.
    pub received: u64,
    /// Largest number of samples waiting for the writer at once.
    pub max_backlog: u64,
}

/// A recorder joined to a running system.
pub struct ZenohRecorder {
    stop: Arc<AtomicBool>,
    received: Arc<AtomicU64>,
    summary: Arc<std::sync::Mutex<Option<String>>>,
    thread: JoinHandle<Result<RecorderReport>>,
}

impl ZenohRecorder {
    /// Joins the network and starts recording (returns once subscribed).
    pub fn start(opts: RecorderOptions) -> Result<Self> {
        let keys = Keys::new(&opts.info.prefix)?;
        let net = NetConfig {
            mode: if opts.client {
                Mode::Client
            } else {
                Mode::Peer
            },
            connect: opts.connect.clone(),
            prefix: opts.info.prefix.clone(),
            gossip: false,
            tls: opts.tls.clone(),
            ..NetConfig::default()
        }
        .with_env()?;
        let mut rec = Recording::new(&opts.info, opts.out.as_deref(), opts.view)?;
        let stop = Arc::new(AtomicBool::new(false));
        let received = Arc::new(AtomicU64::new(0));
        let summary = Arc::new(std::sync::Mutex::new(None::<String>));
        let (ready_tx, ready_rx) = mpsc::channel::<Result<()>>();
        let (stop2, received2, summary2) = (stop.clone(), received.clone(), summary.clone());
        let thread = std::thread::Builder::new().name("recorder".into()).spawn(
            move || -> Result<RecorderReport> {
                let rt = tokio::runtime::Builder::new_multi_thread()
                    .worker_threads(1)
                    .enable_all()
                    .build()?;
                let (tx, rx) = mpsc::channel::<Sample>();
                let counter = received2.clone();
                let setup = rt.block_on(async {
                    let session = net.open().await?;
                    let sub = cdpr_net::subscribe_with(&session, keys.all(), move |s| {
                        let receive_ns = now_ns();
                        let publish_ns = s
                            .timestamp()
                            .map_or(receive_ns, |t| t.get_time().to_duration().as_nanos() as u64);
                        counter.fetch_add(1, Ordering::Relaxed);
                        let _ = tx.send(Sample {
                            key: s.key_expr().as_str().to_string(),
                            payload: s.payload().to_bytes().into_owned(),
                            publish_ns,
                            receive_ns,
                        });
                    })
                    .await?;
                    // Once it hears every process, the recorder holds its token: a sim started
                    // with `--wait-for-recorder` starts the run then, so that the recording
                    // holds it from its first state.
                    let peers = cdpr_net::watch_peers(&session, &keys).await?;
                    let (s2, k2) = (session.clone(), keys.clone());
                    let token = tokio::spawn(async move {
                        let mut heard = std::collections::BTreeSet::new();
                        while Role::all().iter().any(|r| !heard.contains(r)) {
                            let s = peers.recv_async().await.map_err(anyhow::Error::msg)?;
                            if let Some((role, true)) = cdpr_net::peer_event(&k2, &s) {
                                heard.insert(role);
                            }
                        }
                        anyhow::Ok(cdpr_net::announce(&s2, &k2, Role::Recorder).await?)
                    });
                    anyhow::Ok((session, sub, token))
                });
                let (session, sub, token) = match setup {
                    Ok(x) => {
                        let _ = ready_tx.send(Ok(()));
                        x
                    }
                    Err(e) => {
                        let msg = format!("{e:#}");
                        let _ = ready_tx.send(Err(e));
                        bail!(msg);
                    }
                };
                let mut written = 0u64;
                let mut max_backlog = 0u64;
                while !stop2.load(Ordering::SeqCst) {
                    if let Ok(s) = rx.recv_timeout(Duration::from_millis(20)) {
                        rec.message(&s.key, &s.payload, s.publish_ns, s.receive_ns)?;
                        written += 1;
                        let backlog = received2.load(Ordering::Relaxed).saturating_sub(written);
                        max_backlog = max_backlog.max(backlog);
                    }
                }
                // Stop the subscription, then write what it had delivered.
                rt.block_on(async {
                    token.abort();
                    let _ = token.await;
                    let _ = sub.undeclare().await;
                    let _ = session.close().await;
                });
                while let Ok(s) = rx.try_recv() {
                    rec.message(&s.key, &s.payload, s.publish_ns, s.receive_ns)?;
                }
                let summary = summary2.lock().map(|s| s.clone()).unwrap_or(None);
                let stats = rec.finish(summary.as_deref())?;
                Ok(RecorderReport {
                    stats,
                    received: received2.load(Ordering::SeqCst),
                    max_backlog,
                })
            },
        )?;
        match ready_rx.recv() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => {
                let _ = thread.join();
                return Err(e.context("the recorder could not join the network"));
            }
            Err(_) => match thread.join() {
                Ok(Err(e)) => return Err(e),
                _ => bail!("the recorder's thread ended before it subscribed"),
            },
        }
        Ok(Self {
            stop,
            received,
            summary,
            thread,
        })
    }

    /// Samples received so far.
    pub fn received(&self) -> u64 {
        self.received.load(Ordering::Relaxed)
    }

    /// Stops recording and finishes the file, with the run's summary if given.
    pub fn stop(self, summary_json: Option<String>) -> Result<RecorderReport> {
        if let Ok(mut s) = self.summary.lock() {
            *s = summary_json;
        }
        self.stop.store(true, Ordering::SeqCst);
        match self.thread.join() {
            Ok(r) => r,
            Err(_) => bail!("the recorder's thread panicked"),
        }
    }
}

/// A distributed run recorded by its own processes: each keeps a flight log of what it sends
/// and receives ([`cdpr_net::flight`], armed by [`crate::launch::Launch::flight_log`]), and
/// [`FlightRecording::finish`] merges the logs into one MCAP file after the run. Nothing joins
/// the network, so recording adds no subscriber, no copy on the wire and no process to wake
/// each period (the cost a [`ZenohRecorder`] has: docs/RECORDING.md).
pub struct FlightRecording {
    dir: PathBuf,
    out: PathBuf,
}

impl FlightRecording {
    /// A recording into `out`, its processes' logs in a fresh directory.
    pub fn new(out: &Path) -> Result<Self> {
        let dir =
            std::env::temp_dir().join(format!("cdpr-flight-{}-{}", std::process::id(), now_ns()));
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("cannot create {}", dir.display()))?;
        Ok(Self {
            dir,
            out: out.to_path_buf(),
        })
    }

    /// Where the processes write their logs.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Merges the logs of `info`'s run into the MCAP file (with the run's summary if given);
    /// the logs go with `self`.
    pub fn finish(self, info: &RunInfo, summary_json: Option<&str>) -> Result<RecorderReport> {
        merge_flight_logs(&self.dir, info, &self.out, summary_json)
    }
}

impl Drop for FlightRecording {
    /// The logs are removed, merged or not (a run that failed leaves no directory behind).
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// Merges the flight logs in `dir` into the MCAP file `out`: each message once, as its sender
/// logged it (its key, payload and publish time), received at the earliest time any process
/// logged it arriving (the publish time if none did); a message that came from outside the run
/// (a perception client, a rogue peer) as its receivers logged it. In the order received.
pub fn merge_flight_logs(
    dir: &Path,
    info: &RunInfo,
    out: &Path,
    summary_json: Option<&str>,
) -> Result<RecorderReport> {
    let mut published = Vec::new();
    // (key, payload) -> the earliest arrival any process logged.
    let mut arrivals: HashMap<(String, Vec<u8>), u64> = HashMap::new();
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot read {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "flight"))
        .collect();
    files.sort();
    for f in &files {
        for e in cdpr_net::flight::read(f)? {
            match e.direction {
                cdpr_net::flight::Direction::Published => published.push(e),
                cdpr_net::flight::Direction::Received if !e.payload.is_empty() => {
                    let at = arrivals.entry((e.key, e.payload)).or_insert(e.time_ns);
                    *at = (*at).min(e.time_ns);
                }
                cdpr_net::flight::Direction::Received => {}
            }
        }
    }
    // (receive ns, publish ns, key, payload). What a sender logged takes its arrival out of
    // `arrivals`; what is left there came from outside the run.
    let mut messages: Vec<(u64, u64, String, Vec<u8>)> = Vec::with_capacity(published.len());
    for e in published {
        let sent = (e.key, e.payload);
        let received = arrivals
            .remove(&sent)
            .map_or(e.time_ns, |at| at.max(e.time_ns));
        messages.push((received, e.time_ns, sent.0, sent.1));
    }
    for ((key, payload), at) in arrivals {
        messages.push((at, at, key, payload));
    }
    messages.sort_by(|a, b| (a.0, a.1, &a.2).cmp(&(b.0, b.1, &b.2)));
    // Written after the run: compressed as tightly as zstd goes, since no loop waits for it.
    let mut rec = Recording::with_packing(info, Some(out), None, cdpr_record::Packing::Tight)?;
    for (received, sent, key, payload) in &messages {
        rec.message(key, payload, *sent, *received)?;
    }
    let stats = rec.finish(summary_json)?;
    Ok(RecorderReport {
        stats,
        received: messages.len() as u64,
        max_backlog: 0,
    })
}

/// How a replay's commands compare with the recorded ones.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ReplayReport {
    /// Recorded states fed to the coordinator.
    pub states: u64,
    /// Of those, states the recorded coordinator answered (commands for all four bases).
    pub compared: u64,
    /// Of those, periods whose eight velocities are identical to the bit.
    pub identical: u64,
    /// Largest difference of a base's command, m/s.
    pub max_diff_mps: f64,
    /// Mean over compared periods of the largest difference over the bases, m/s.
    pub mean_diff_mps: f64,
    /// Time of the first period that differs, s.
    pub first_diff_t_s: Option<f64>,
    /// States the recorded coordinator held still on (a base missing: its telemetry says
    /// `holding`); the replay holds too, without running the coordinator, as the node does.
    pub held: u64,
}

/// One period of a replay (`--per-period`).
#[derive(Debug, Clone, Serialize)]
struct ReplayPeriod {
    t_s: f64,
    state_seq: u64,
    replayed_mps: [DVec2; NUM_BASES],
    recorded_mps: Option<[DVec2; NUM_BASES]>,
    diff_mps: Option<f64>,
}

/// Feeds the recorded states to a coordinator for `scenario` with `avoidance` and the shield
/// on or off, comparing its commands with the recorded ones.
pub fn replay(
    run: &RecordedRun,
    scenario: &Scenario,
    avoidance: Option<Box<dyn AvoidanceController>>,
    shield: bool,
    mut per_period: Option<&mut dyn Write>,
) -> Result<ReplayReport> {
    let mut recorded: HashMap<u64, [Option<DVec2>; NUM_BASES]> = HashMap::new();
    for c in run.commands()? {
        let i = c.base_id as usize - 1;
        recorded.entry(c.state_seq).or_insert([None; NUM_BASES])[i] = Some(c.v_mps);
    }
    let held: std::collections::HashSet<u64> = run
        .telemetry()?
        .into_iter()
        .filter(|t| t.holding.is_some())
        .map(|t| t.state_seq)
        .collect();
    let mut coord = Coordinator::for_scenario_with(scenario, avoidance).with_shield(shield);
    let mut r = ReplayReport::default();
    let mut sum = 0.0;
    for s in run.states()? {
        r.states += 1;
        let commands = if held.contains(&s.seq) {
            r.held += 1;
            [DVec2::ZERO; NUM_BASES]
        } else {
            coord.cycle(&s).commands
        };
        let rec = recorded.get(&s.seq).and_then(|c| {
            c.iter()
                .all(Option::is_some)
                .then(|| c.map(|v| v.expect("all present")))
        });
        let diff = rec.map(|rec| {
            (0..NUM_BASES)
                .map(|i| (commands[i] - rec[i]).length())
                .fold(0.0, f64::max)
        });
        if let (Some(rec), Some(d)) = (rec, diff) {
            r.compared += 1;
            if rec == commands {
                r.identical += 1;
            } else if r.first_diff_t_s.is_none() {
                r.first_diff_t_s = Some(s.t_s);
            }
            r.max_diff_mps = r.max_diff_mps.max(d);
            sum += d;
        }
        if let Some(w) = per_period.as_deref_mut() {
            let line = ReplayPeriod {
                t_s: s.t_s,
                state_seq: s.seq,
                replayed_mps: commands,
                recorded_mps: rec,
                diff_mps: diff,
            };
            writeln!(w, "{}", serde_json::to_string(&line)?)?;
        }
    }
    r.mean_diff_mps = if r.compared > 0 {
        sum / r.compared as f64
    } else {
        0.0
    };
    Ok(r)
}

/// Says on stderr where a recording went and what it holds (`received`: the samples a Zenoh
/// recorder was given).
pub fn report(stats: &RecordStats, received: Option<u64>) {
    if let Some(p) = &stats.path {
        let received = received.map_or(String::new(), |n| format!("{n} messages received, "));
        eprintln!(
            "recording: {} ({received}{} recorded, {} derived, {} bytes)",
            p.display(),
            stats.total(),
            stats.derived,
            stats.bytes
        );
    }
}

/// The scenario of a recording: `explicit` if given, else the one it holds.
fn recording_scenario(run: &RecordedRun, explicit: Option<&Path>) -> Result<Scenario> {
    match explicit {
        Some(p) => Ok(Scenario::from_file(p)?),
        None => match run.info.scenario() {
            Some(s) => Ok(s?),
            None => bail!(
                "the recording does not hold its scenario (a recorder started without --scenario): pass --scenario FILE"
            ),
        },
    }
}

/// The measured trajectory of a recording, as a run's trace (the target from the telemetry
/// that answered each state; the MP where none did).
pub fn trace_of(run: &RecordedRun) -> Result<Vec<TracePoint>> {
    let targets: HashMap<u64, glam::DVec3> = run
        .telemetry()?
        .into_iter()
        .map(|t| (t.state_seq, t.target))
        .collect();
    let mut last = None;
    Ok(run
        .states()?
        .into_iter()
        .map(|s| {
            let target = targets.get(&s.seq).copied().or(last).unwrap_or(s.mp);
            last = Some(target);
            TracePoint {
                t_s: s.t_s,
                mp: s.mp,
                bases: s.bases,
                target,
            }
        })
        .collect())
}

/// Waits until Ctrl-C or `duration` has passed, printing progress.
pub fn wait_recording(rec: &ZenohRecorder, duration: Option<Duration>) {
    let start = Instant::now();
    let mut last_print = Instant::now();
    while !crate::launch::interrupted() && duration.is_none_or(|d| start.elapsed() < d) {
        std::thread::sleep(Duration::from_millis(50));
        if last_print.elapsed() > Duration::from_secs(1) {
            eprint!(
                "\rrecording: {} messages, {:.0} s   ",
                rec.received(),
                start.elapsed().as_secs_f64()
            );
            last_print = Instant::now();
        }
    }
    eprintln!();
}

/// Reads a recording (the file named in the error) and its scenario: `scenario` if given, else
/// the one it holds.
pub fn open(path: &Path, scenario: Option<&Path>) -> Result<(RecordedRun, Scenario)> {
    let run = RecordedRun::open(path)
        .with_context(|| format!("cannot read the recording {}", path.display()))?;
    let scenario = recording_scenario(&run, scenario)?;
    Ok((run, scenario))
}

#[cfg(test)]
mod tests {
    use super::*;
    use cdpr_net::flight::{Direction, Entry, encode_log};

    fn entry(direction: Direction, time_ns: u64, key: &str, payload: &str) -> Entry {
        Entry {
            direction,
            time_ns,
            key: key.into(),
            payload: payload.as_bytes().to_vec(),
        }
    }

    /// Three processes' logs: a state published by the sim and received by two processes (the
    /// earlier arrival is its receive time), a command nobody of the run logged receiving, an
    /// obstacle from outside the run, and a log torn by a kill. Each message once, in the order
    /// received.
    #[test]
    fn flight_logs_merge_into_one_recording_each_message_once() {
        let d = std::env::temp_dir().join(format!("cdpr-flight-merge-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let p = "cdpr/t";
        let state = r#"{"seq":1}"#;
        let sim = [
            entry(Direction::Published, 100, "cdpr/t/state", state),
            entry(Direction::Received, 400, "cdpr/t/obstacle/7", "{\"id\":7}"),
        ];
        let coord = [
            entry(Direction::Received, 130, "cdpr/t/state", state),
            entry(
                Direction::Published,
                150,
                "cdpr/t/base/1/cmd",
                "{\"seq\":1}",
            ),
        ];
        let agent = [
            entry(Direction::Received, 120, "cdpr/t/state", state),
            entry(
                Direction::Published,
                300,
                "cdpr/t/base/1/status",
                "{\"seq\":9}",
            ),
        ];
        std::fs::write(d.join("sim-1.flight"), encode_log(&sim)).unwrap();
        std::fs::write(d.join("coordinator-2.flight"), encode_log(&coord)).unwrap();
        let mut torn = encode_log(&agent);
        torn.truncate(torn.len() - 3);
        std::fs::write(d.join("agent-3.flight"), torn).unwrap();
        std::fs::write(d.join("notes.txt"), "not a log").unwrap();
        let out = d.join("run.mcap");
        let info = RunInfo {
            prefix: p.into(),
            mode: "distributed".into(),
            ..Default::default()
        };
        let report = merge_flight_logs(&d, &info, &out, Some("{}")).unwrap();
        assert_eq!(report.received, 3);
        let run = RecordedRun::open(&out).unwrap();
        assert!(run.complete);
        let raw: Vec<(&str, u64, u64)> = run
            .messages
            .iter()
            .filter(|m| m.topic.starts_with(p))
            .map(|m| (m.topic.as_str(), m.publish_time_ns, m.log_time_ns))
            .collect();
        assert_eq!(
            raw,
            [
                ("cdpr/t/state", 100, 120),
                ("cdpr/t/base/1/cmd", 150, 150),
                ("cdpr/t/obstacle/7", 400, 400),
            ]
        );
        let _ = std::fs::remove_dir_all(&d);
    }
}
