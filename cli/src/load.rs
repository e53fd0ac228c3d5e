//! `cdpr fleet --cdprs N SCENARIO.toml`: several CDPRs at once on this machine, each its own
//! six processes and monitor router under its own key prefix, in real time; what the load does
//! to them: the agents' commands refused as stale, the loop's end-to-end latency, each kind of
//! process's CPU, the runs' outcomes.
//!
//! Measured from outside the control path: the latency from each sim's samples (state published
//! to command applied, `summary.latency.json`), the refusals from each agent's last status as a
//! client of its CDPR's monitor router heard it, the CPU from `/proc/PID/stat` (user plus system
//! time over the run's wall time; 100% is one core).

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use cdpr_proto::msg::{BaseStatus, Message, RejectCounts};
use serde::Serialize;

use crate::bench::{Percentiles, percentiles};
use crate::launch::{Fleet, Launch};

/// What one load level measured.
#[derive(Debug, Clone, Serialize)]
pub struct LoadRow {
    /// CDPRs run at once.
    pub cdprs: usize,
    /// Processes they ran (seven each: four agents, the coordinator, the sim, the router).
    pub processes: usize,
    /// Seconds of each run (the scenario cut to it).
    pub seconds: f64,
    /// Commands the coordinators sent, all CDPRs together: the sequence number of the last one
    /// each agent applied (its last status's `last_cmd_seq`).
    pub commands_sent: u64,
    /// Commands the agents refused, by reason, all CDPRs together.
    pub rejected: RejectCounts,
    /// State published to command applied, every agent of every CDPR, us.
    pub e2e_latency_us: Percentiles,
    /// CPU of each kind of process, % of one core, mean over the CDPRs.
    pub cpu_percent: BTreeMap<String, f64>,
    /// CPU of the whole machine's two cores used by the runs, % of one core.
    pub cpu_total_percent: f64,
    /// Runs without a contact.
    pub runs_without_contact: usize,
    /// Worst RMS tracking error of the runs, mm.
    pub worst_tracking_rms_mm: f64,
}

/// User plus system CPU time of a process so far, s (`None` once it is gone).
fn cpu_s(pid: u32) -> Option<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name may hold spaces: the fields after it follow its closing parenthesis.
    let rest = stat.rsplit_once(')')?.1;
    let f: Vec<&str> = rest.split_whitespace().collect();
    // utime and stime are fields 14 and 15 of stat(5); `rest` starts at field 3.
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
    Some(ticks / hz)
}

/// The kind of a process by its name (`base-3` is an agent).
fn kind(name: &str) -> &str {
    if name.starts_with("base-") {
        "agent"
    } else {
        name
    }
}

/// Last status of each agent of one CDPR, as a client of its monitor router heard it.
struct StatusWatch {
    session: zenoh::Session,
    last: Arc<Mutex<BTreeMap<u8, BaseStatus>>>,
}

impl StatusWatch {
    async fn start(endpoint: &str, prefix: &str) -> Result<Self> {
        let net = cdpr_net::NetConfig {
            mode: cdpr_net::Mode::Client,
            connect: vec![endpoint.to_string()],
            ..cdpr_net::NetConfig::default().with_env()?
        };
        let session = net.open().await?;
        let last = Arc::new(Mutex::new(BTreeMap::new()));
        let l = last.clone();
        session
            .declare_subscriber(format!("{prefix}/base/*/status"))
            .callback(move |s| {
                if let Ok(st) = BaseStatus::from_json(&s.payload().to_bytes()) {
                    l.lock()
                        .unwrap_or_else(|e| e.into_inner())
                        .insert(st.base_id, st);
                }
            })
            .background()
            .await
            .map_err(anyhow::Error::msg)?;
        Ok(StatusWatch { session, last })
    }
}

/// Runs `cdprs` CDPRs at once on the first `seconds` of `scenario` in real time.
pub fn run(scenario: &Path, cdprs: usize, seconds: f64, model: &Path) -> Result<LoadRow> {
    if cdprs == 0 {
        bail!("--cdprs: at least one");
    }
    let dir = std::env::temp_dir().join(format!("cdpr-fleet-{}-{cdprs}", std::process::id()));
    let (short, _) = crate::launch::cut_scenario(scenario, seconds, &dir, "fleet.toml")?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    let mut fleets = Vec::new();
    let mut watches = Vec::new();
    for k in 0..cdprs {
        let fleet = Fleet::start(&Launch {
            model,
            ..Launch::realtime(&short, "sac")
        })
        .with_context(|| format!("CDPR {}", k + 1))?;
        let endpoint = fleet
            .monitor_endpoint
            .clone()
            .context("no monitor router")?;
        watches.push(runtime.block_on(StatusWatch::start(&endpoint, &fleet.prefix))?);
        fleets.push(fleet);
    }
    eprintln!(
        "fleet: {cdprs} CDPRs, {} processes, {seconds} s each in real time",
        fleets.iter().map(|f| f.procs.len()).sum::<usize>()
    );
    // CPU: each process's last reading while it ran; the run's wall time from the first
    // reading to the sim's end.
    let started = Instant::now();
    let mut cpu: Vec<BTreeMap<String, f64>> = vec![BTreeMap::new(); cdprs];
    let mut done = vec![false; cdprs];
    let mut wall_s = vec![0.0; cdprs];
    let deadline = Duration::from_secs_f64(seconds * 3.0 + 60.0);
    while done.iter().any(|d| !d) {
        if crate::launch::interrupted() {
            bail!("interrupted: every process stopped, bases first");
        }
        if started.elapsed() > deadline {
            bail!("the runs did not end within {:?}", deadline);
        }
        for (k, fleet) in fleets.iter_mut().enumerate() {
            if done[k] {
                continue;
            }
            for p in fleet.procs.iter() {
                if let Some(s) = cpu_s(p.child.id()) {
                    cpu[k].insert(p.name.clone(), s);
                }
            }
            for p in fleet.procs.iter_mut() {
                if let Some(status) = p.child.try_wait()? {
                    if p.name == "sim" {
                        if !status.success() {
                            bail!("the sim of CDPR {} failed ({status})", k + 1);
                        }
                        done[k] = true;
                        wall_s[k] = started.elapsed().as_secs_f64();
                    } else if !status.success() {
                        bail!("{} of CDPR {} exited with {status}", p.name, k + 1);
                    }
                }
            }
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    let mut rejected = RejectCounts::default();
    let mut sent = 0;
    for w in &watches {
        for st in w.last.lock().unwrap_or_else(|e| e.into_inner()).values() {
            let r = st.rejected;
            rejected.malformed += r.malformed;
            rejected.invalid += r.invalid;
            rejected.stale += r.stale;
            rejected.out_of_order += r.out_of_order;
            rejected.future += r.future;
            sent += st.last_cmd_seq;
        }
    }
    for w in watches {
        runtime.block_on(cdpr_net::close(w.session, "fleet status watch"));
    }
    let mut e2e = Vec::new();
    let mut runs_without_contact = 0;
    let mut worst_rms = 0.0f64;
    for fleet in fleets.iter_mut() {
        fleet.shutdown();
        let lat: crate::netbench::LatencySamples = serde_json::from_str(
            &std::fs::read_to_string(fleet.dir.join("summary.latency.json"))
                .context("a sim wrote no latency samples")?,
        )?;
        e2e.extend(lat.e2e_us);
        let s: cdpr_sim::run::Summary =
            serde_json::from_str(&std::fs::read_to_string(fleet.dir.join("summary.json"))?)?;
        runs_without_contact += usize::from(s.total_collisions() == 0);
        worst_rms = worst_rms.max(s.tracking_rms_m * 1e3);
        let _ = std::fs::remove_dir_all(&fleet.dir);
    }
    let mut cpu_percent: BTreeMap<String, (f64, usize)> = BTreeMap::new();
    let mut total = 0.0;
    for (k, c) in cpu.iter().enumerate() {
        for (name, s) in c {
            let pct = 100.0 * s / wall_s[k];
            total += pct;
            let e = cpu_percent.entry(kind(name).to_string()).or_default();
            e.0 += pct;
            e.1 += 1;
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    Ok(LoadRow {
        cdprs,
        processes: fleets.iter().map(|f| f.procs.len()).sum(),
        seconds,
        commands_sent: sent,
        rejected,
        e2e_latency_us: percentiles(e2e),
        cpu_percent: cpu_percent
            .into_iter()
            .map(|(k, (sum, n))| (k, sum / n as f64))
            .collect(),
        cpu_total_percent: total,
        runs_without_contact,
        worst_tracking_rms_mm: worst_rms,
    })
}

/// The rows as a Markdown table (README's).
pub fn table(rows: &[LoadRow]) -> String {
    let mut t = String::from(
        "| CDPRs | processes | commands sent | refused as stale | e2e p50 / p99, ms | CPU % of a core: sim, coordinator, agent, router | runs without contact | worst tracking RMS, mm |\n| --- | --- | --- | --- | --- | --- | --- | --- |\n",
    );
    for r in rows {
        let c = |k: &str| r.cpu_percent.get(k).copied().unwrap_or(0.0);
        t.push_str(&format!(
            "| {} | {} | {} | {} | {:.2} / {:.2} | {:.1}, {:.1}, {:.1}, {:.1} | {} of {} | {:.1} |\n",
            r.cdprs,
            r.processes,
            r.commands_sent,
            r.rejected.stale,
            r.e2e_latency_us.p50 / 1e3,
            r.e2e_latency_us.p99 / 1e3,
            c("sim"),
            c("coordinator"),
            c("agent"),
            c("router"),
            r.runs_without_contact,
            r.cdprs,
            r.worst_tracking_rms_mm
        ));
    }
    t
}
