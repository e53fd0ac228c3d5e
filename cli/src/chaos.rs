//! `cdpr chaos`: a real-time distributed run with a timed fault plan (docs/FAULTS.md).
//!
//! The six processes run as in `cdpr run --distributed`, with two differences:
//! - every link of the mesh goes through a [`LinkProxy`] of this process (process `k` connects
//!   to the proxies of the processes before it, each proxy to that process's listening port;
//!   gossip off, so no link bypasses them), where the link faults are made;
//! - an observer session, connected straight to every process, hears the agents' applied
//!   velocities and statuses (the measure where the sim itself is the faulted process).
//!
//! The plan's times count from the run's first state on the wall clock. Process faults are
//! signals (SIGKILL, SIGSTOP/SIGCONT, a restart with the same command line); message loss and
//! clock skew are configured in the targeted process's environment and armed by SIGUSR1,
//! disarmed by SIGUSR2 (`cdpr_net::fault`).

use std::net::SocketAddr;
use std::path::Path;
use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use cdpr_chaos::analysis::{
    self, AppliedSample, CarriedOut, FaultReport, SimEvent, StatusSample, StopBound,
};
use cdpr_chaos::plan::Proc;
use cdpr_chaos::proxy::{LinkMode, LinkProxy, Shape};
use cdpr_chaos::{Fault, FaultKind, FaultPlan, Target};
use cdpr_net::{Mode, NetConfig};
use cdpr_proto::msg::{AppliedVelocity, BaseStatus, Message, StateStamp};
use serde::Serialize;

use crate::launch::{self, Launch, PROCESS_NAMES, Procs};

/// Detection allowance of the stop bound, ms (the figure the system is held to: docs/FAULTS.md).
pub const DETECT_MS: f64 = 150.0;

/// What the observer heard.
#[derive(Default)]
struct Observed {
    /// Wall time of the first state.
    first_state_wall_s: Option<f64>,
    applied: Vec<AppliedSample>,
    statuses: Vec<StatusSample>,
}

/// One link of the mesh and its proxy.
struct Link {
    /// The process that opens the link, and the one that listens.
    from: Proc,
    to: Proc,
    proxy: LinkProxy,
}

/// The summary of a chaos run.
#[derive(Serialize)]
pub struct ChaosSummary {
    /// The scenario's name.
    pub scenario: String,
    /// The run's own summary from the sim (`null` when the sim was killed).
    pub run: Option<serde_json::Value>,
    /// What happened around each fault carried out.
    pub faults: Vec<FaultReport>,
    /// Faults of the plan the run ended before.
    pub not_carried_out: Vec<String>,
    /// Links of the mesh, each through a proxy.
    pub proxied_links: usize,
    /// End-to-end latency (state published to command applied) over the run, us: p50, p99.
    pub e2e_latency_us: Option<[f64; 2]>,
}

/// What the plot needs besides the summary.
pub struct ChaosRun {
    /// The summary.
    pub summary: ChaosSummary,
    /// The sim's events, per period.
    pub events: Vec<SimEvent>,
    /// The agents' applied velocities as heard.
    pub applied: Vec<AppliedSample>,
    /// The faults as carried out.
    pub carried: Vec<CarriedOut>,
    /// Wall time of the run's start (its first state).
    pub t0_wall_s: f64,
}

/// A step of the schedule: a fault's start or its heal.
struct Step {
    at_s: f64,
    fault: usize,
    heal: bool,
}

/// The environment that configures a process's in-process faults (loss, skew).
fn fault_env(plan: &FaultPlan, p: Proc) -> Vec<(&'static str, String)> {
    let mut env = Vec::new();
    for f in plan.faults.iter().filter(|f| f.target == Target::Proc(p)) {
        match &f.kind {
            FaultKind::Loss { key, p, seed } => {
                env.push(("CDPR_FAULT_LOSS", format!("{key}={p}")));
                env.push(("CDPR_FAULT_SEED", seed.to_string()));
            }
            FaultKind::Skew { ms } => env.push(("CDPR_FAULT_SKEW_MS", ms.to_string())),
            _ => {}
        }
    }
    env
}

/// Runs `scenario` with the fault plan; returns what was measured. With `record`, a recorder
/// joined straight to every process keeps every message of the run in that MCAP file
/// (docs/RECORDING.md), the summary in its metadata.
pub fn run(opts: &Launch, plan: &FaultPlan, record: Option<&Path>) -> Result<ChaosRun> {
    let scenario = cdpr_proto::scenario::Scenario::from_file(opts.scenario)?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    // Held while the proxies bind their ports (port 0), so that none gets a process's port.
    let (ports, held) = launch::reserve_ports(6)?;
    let (prefix, dir) = launch::run_prefix_and_dir("chaos")?;
    let addr = |k: usize| SocketAddr::from(([127, 0, 0, 1], ports[k]));
    // The links: process k opens one to every process before it, through a proxy.
    let mut links = Vec::new();
    for k in 0..6 {
        for j in 0..k {
            let proxy = rt.block_on(LinkProxy::start(addr(j), (k * 10 + j) as u64))?;
            links.push(Link {
                from: Proc::ALL[k],
                to: Proc::ALL[j],
                proxy,
            });
        }
    }
    drop(held);
    let net_args = |k: usize| -> Vec<String> {
        let mut a = vec![
            "--prefix".to_string(),
            prefix.clone(),
            "--listen".into(),
            launch::loopback(ports[k]),
        ];
        for l in links.iter().filter(|l| l.from == Proc::ALL[k]) {
            a.push("--connect".into());
            a.push(launch::loopback(l.proxy.port()));
        }
        a
    };
    let command = |k: usize| -> Result<(Command, i32)> {
        let (mut c, nice) = launch::process_command(opts, k, &net_args(k), &dir)?;
        for (var, value) in fault_env(plan, Proc::ALL[k]) {
            c.env(var, value);
        }
        Ok((c, nice))
    };
    let mut procs = Procs::default();
    for (k, name) in PROCESS_NAMES.iter().enumerate() {
        let (c, nice) = command(k)?;
        procs.spawn(name.to_string(), c, nice)?;
    }

    // The observer: straight to every process, not through the proxies.
    let observed = Arc::new(Mutex::new(Observed::default()));
    let secure = opts.secure.is_some();
    let net = NetConfig {
        mode: Mode::Peer,
        connect: ports
            .iter()
            .map(|p| launch::secured(launch::loopback(*p), secure))
            .collect(),
        prefix: prefix.clone(),
        gossip: false,
        tls: opts.secure.map(|d| crate::certs::files(d, "observer")),
        ..NetConfig::default()
    };
    let keys = net.keys()?;
    let (session, subs) = rt.block_on(async {
        let session = net.open().await?;
        let o = observed.clone();
        let applied = cdpr_net::subscribe_with(
            &session,
            format!("{}/base/*/applied", keys.prefix()),
            move |s| {
                if let Ok(a) = AppliedVelocity::from_json(&s.payload().to_bytes()) {
                    let mut o = o.lock().unwrap_or_else(|e| e.into_inner());
                    o.applied.push(AppliedSample {
                        wall_s: cdpr_net::now_s(),
                        base: a.base_id,
                        v: [a.v_mps.x, a.v_mps.y],
                    });
                }
            },
        )
        .await?;
        let o = observed.clone();
        let status = cdpr_net::subscribe_with(
            &session,
            format!("{}/base/*/status", keys.prefix()),
            move |s| {
                if let Ok(st) = BaseStatus::from_json(&s.payload().to_bytes()) {
                    let mut o = o.lock().unwrap_or_else(|e| e.into_inner());
                    o.statuses.push(StatusSample {
                        wall_s: cdpr_net::now_s(),
                        status: st,
                    });
                }
            },
        )
        .await?;
        let o = observed.clone();
        let state = cdpr_net::subscribe_with(&session, keys.state(), move |s| {
            if StateStamp::from_json(&s.payload().to_bytes()).is_ok() {
                let mut o = o.lock().unwrap_or_else(|e| e.into_inner());
                o.first_state_wall_s.get_or_insert_with(cdpr_net::now_s);
            }
        })
        .await?;
        anyhow::Ok((session, (applied, status, state)))
    })?;

    let recorder = match record {
        Some(out) => Some(crate::rec::ZenohRecorder::start(
            crate::rec::RecorderOptions {
                connect: net.connect.clone(),
                client: false,
                info: crate::rec::launched_run(
                    &prefix,
                    "chaos",
                    opts.controller,
                    opts.model,
                    opts.shield.is_on(),
                    opts.clock.as_str(),
                    opts.scenario,
                )?,
                out: Some(out.to_path_buf()),
                view: None,
                tls: net.tls.clone(),
            },
        )?),
        None => None,
    };
    eprintln!(
        "chaos run: 6 processes, {} links through proxies, key prefix {prefix}; {} faults planned",
        links.len(),
        plan.faults.len()
    );
    // Wait for the run to start.
    let started = Instant::now();
    let t0 = loop {
        if let Some(t) = observed.lock().map_or(None, |o| o.first_state_wall_s) {
            break t;
        }
        if launch::interrupted() {
            bail!("interrupted before the run started");
        }
        for p in procs.iter_mut() {
            if let Some(st) = p.child.try_wait()? {
                bail!("{} exited with {st} before the run started", p.name);
            }
        }
        if started.elapsed() > Duration::from_secs(60) {
            bail!("no state within 60 s: the run did not start");
        }
        std::thread::sleep(Duration::from_millis(5));
    };

    let mut steps: Vec<Step> = Vec::new();
    for (i, f) in plan.faults.iter().enumerate() {
        steps.push(Step {
            at_s: f.at_s,
            fault: i,
            heal: false,
        });
        if f.kind.lasts() {
            steps.push(Step {
                at_s: f.end_s(),
                fault: i,
                heal: true,
            });
        }
    }
    steps.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
    let mut carried: Vec<Option<CarriedOut>> = vec![None; plan.faults.len()];
    let mut next = 0;
    let mut sim_gone_at: Option<f64> = None;
    let sim_done = loop {
        let now = cdpr_net::now_s();
        while next < steps.len() && now >= t0 + steps[next].at_s {
            let s = &steps[next];
            let f = &plan.faults[s.fault];
            apply(f, s.heal, &mut procs, &links, &command)
                .with_context(|| format!("carrying out {}", f.label()))?;
            let wall = cdpr_net::now_s();
            if s.heal {
                if let Some(c) = carried[s.fault].as_mut() {
                    c.heal_wall_s = Some(wall);
                }
                eprintln!("[chaos] {:>6.2} s healed: {}", wall - t0, f.label());
            } else {
                carried[s.fault] = Some(CarriedOut {
                    fault: f.clone(),
                    start_wall_s: wall,
                    heal_wall_s: None,
                });
                eprintln!("[chaos] {:>6.2} s fault: {}", wall - t0, f.label());
                if matches!(f.kind, FaultKind::Kill) && f.target == Target::Proc(Proc::Sim) {
                    sim_gone_at = Some(wall);
                }
            }
            next += 1;
        }
        if launch::interrupted() {
            procs.shutdown();
            bail!("interrupted: every process stopped, bases first");
        }
        if let Some(p) = procs.iter_mut().find(|p| p.name == "sim")
            && let Some(st) = p.child.try_wait()?
            && sim_gone_at.is_none()
        {
            break st.success();
        }
        if sim_gone_at.is_some_and(|t| now > t + analysis::HOLD_WINDOW_S + 0.5) {
            break false;
        }
        std::thread::sleep(Duration::from_millis(2));
    };
    let end_wall = cdpr_net::now_s();
    procs.shutdown();
    rt.block_on(async {
        drop(subs);
        let _ = session.close().await;
    });
    let proxied_links = links.len();
    drop(links);

    let carried: Vec<CarriedOut> = carried.into_iter().flatten().collect();
    let not_carried_out: Vec<String> = plan
        .faults
        .iter()
        .filter(|f| !carried.iter().any(|c| &c.fault == *f))
        .map(Fault::label)
        .collect();
    let events: Vec<SimEvent> = std::fs::read_to_string(dir.join("events.jsonl"))
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect();
    let run_summary: Option<serde_json::Value> = if sim_done {
        std::fs::read_to_string(dir.join("summary.json"))
            .ok()
            .and_then(|j| serde_json::from_str(&j).ok())
    } else {
        None
    };
    let e2e_latency_us = std::fs::read_to_string(dir.join("summary.latency.json"))
        .ok()
        .and_then(|j| serde_json::from_str::<serde_json::Value>(&j).ok())
        .and_then(|v| {
            let mut xs: Vec<f64> = v["e2e_us"]
                .as_array()?
                .iter()
                .filter_map(|x| x.as_f64())
                .collect();
            xs.sort_by(f64::total_cmp);
            let q = |p: f64| xs[((xs.len() - 1) as f64 * p).round() as usize];
            (!xs.is_empty()).then(|| [q(0.5), q(0.99)])
        });
    let o = std::mem::take(&mut *observed.lock().unwrap_or_else(|e| e.into_inner()));
    let agent = cdpr_base_agent::AgentConfig::default();
    let bound = StopBound {
        detect_ms: DETECT_MS,
        decel_mps2: agent.stop_decel_mps2,
    };
    let faults = analysis::analyse(&carried, &events, &o.applied, &o.statuses, end_wall, bound);
    let _ = std::fs::remove_dir_all(&dir);
    if let Some(r) = recorder {
        let summary = run_summary.as_ref().map(|v| v.to_string());
        let report = r.stop(summary)?;
        crate::rec::report(&report.stats, Some(report.received));
    }
    Ok(ChaosRun {
        summary: ChaosSummary {
            scenario: scenario.name.clone(),
            run: run_summary,
            faults,
            not_carried_out,
            proxied_links,
            e2e_latency_us,
        },
        events,
        applied: o.applied,
        carried,
        t0_wall_s: t0,
    })
}

/// Carries out one step of a fault: its start, or its heal.
fn apply(
    f: &Fault,
    heal: bool,
    procs: &mut Procs,
    links: &[Link],
    command: &dyn Fn(usize) -> Result<(Command, i32)>,
) -> Result<()> {
    let set_links = |mode: LinkMode| {
        for l in links.iter().filter(|l| f.target.covers_link(l.from, l.to)) {
            l.proxy.set(mode);
        }
    };
    let Target::Proc(p) = f.target else {
        // Link faults on a link or every link.
        return link_fault(f, heal, &set_links, links);
    };
    if f.kind.on_links() {
        return link_fault(f, heal, &set_links, links);
    }
    let name = p.to_string();
    let proc = procs
        .iter_mut()
        .find(|x| x.name == name)
        .with_context(|| format!("no process {name}"))?;
    match (&f.kind, heal) {
        (FaultKind::Kill, _) | (FaultKind::Restart, false) => {
            let _ = proc.child.kill();
            let _ = proc.child.wait();
        }
        (FaultKind::Restart, true) => {
            let (c, nice) = command(p.index())?;
            let k = procs
                .iter()
                .position(|x| x.name == name)
                .context("restarted process vanished")?;
            let mut fresh = Procs::default();
            fresh.spawn(name.clone(), c, nice)?;
            let new = fresh.0.pop().context("spawn gave no process")?;
            procs.0[k] = new;
        }
        (FaultKind::Freeze, false) => launch::signal(&proc.child, libc::SIGSTOP),
        (FaultKind::Freeze, true) => launch::signal(&proc.child, libc::SIGCONT),
        (FaultKind::Loss { .. } | FaultKind::Skew { .. }, false) => {
            launch::signal(&proc.child, libc::SIGUSR1)
        }
        (FaultKind::Loss { .. } | FaultKind::Skew { .. }, true) => {
            launch::signal(&proc.child, libc::SIGUSR2)
        }
        (k, _) => bail!("{} on a process is not a process fault", k.name()),
    }
    Ok(())
}

fn link_fault(f: &Fault, heal: bool, set_links: &dyn Fn(LinkMode), links: &[Link]) -> Result<()> {
    if heal {
        set_links(LinkMode::default());
        return Ok(());
    }
    match &f.kind {
        FaultKind::Partition | FaultKind::Blackhole => set_links(LinkMode::Blackhole),
        FaultKind::Reset => {
            for l in links.iter().filter(|l| f.target.covers_link(l.from, l.to)) {
                l.proxy.reset();
            }
        }
        FaultKind::Delay {
            delay_ms,
            jitter_ms,
        } => set_links(LinkMode::Pass(Shape {
            delay: Duration::from_secs_f64(delay_ms * 1e-3),
            jitter: Duration::from_secs_f64(jitter_ms * 1e-3),
            rate_bytes_per_s: None,
        })),
        FaultKind::Bandwidth { kbps } => set_links(LinkMode::Pass(Shape {
            rate_bytes_per_s: Some(kbps * 1e3 / 8.0),
            ..Shape::default()
        })),
        k => bail!("{} is not a link fault", k.name()),
    }
    Ok(())
}

/// Writes the summary (pretty JSON) where asked.
pub fn write_summary(run: &ChaosRun, path: Option<&Path>) -> Result<String> {
    let json = serde_json::to_string_pretty(&run.summary)?;
    if let Some(p) = path {
        std::fs::write(p, &json).with_context(|| format!("cannot write {}", p.display()))?;
    }
    Ok(json)
}
