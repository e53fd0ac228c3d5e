//! `cdpr bench`: the figures of every hot path, each beside its reference where one exists in
//! the same run (raw Zenoh for the network, onnxruntime for the policy).

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use cdpr_coordinator::ControllerKind;
use cdpr_proto::scenario::Scenario;
use serde::Serialize;

use crate::learn::DEFAULT_MODEL;

/// Median and 99th percentile.
#[derive(Debug, Clone, Serialize)]
pub struct Percentiles {
    /// Median.
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Largest.
    pub max: f64,
    /// Samples.
    pub samples: usize,
}

/// The percentiles of `v` (its order does not matter; all zero for no sample).
pub fn percentiles(mut v: Vec<f64>) -> Percentiles {
    if v.is_empty() {
        return Percentiles {
            p50: 0.0,
            p99: 0.0,
            max: 0.0,
            samples: 0,
        };
    }
    v.sort_by(f64::total_cmp);
    let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
    Percentiles {
        p50: at(0.5),
        p99: at(0.99),
        max: at(1.0),
        samples: v.len(),
    }
}

#[derive(Serialize)]
struct Bench {
    scenario: String,
    ttc_solve_us: Percentiles,
    coordinator_cycle_us: Percentiles,
    ttc_sqp_iterations_mean: f64,
    /// The scenario the shield's figures come from (obstacles that keep moving), with the
    /// committed policy.
    shield_scenario: String,
    /// The safety shield's whole filter in the periods it solved its program, us.
    shield_solve_us: Percentiles,
    /// Periods it solved (the rest passed the fused command through).
    shield_solved_periods: usize,
    /// The filter in the periods it passed the command through (the barriers' check alone), us.
    shield_pass_us: Percentiles,
    /// The coordinator's whole period on that scenario (target, TTC, policy, fusion, shield), us.
    coordinator_cycle_with_shield_us: Percentiles,
    sim_control_periods_per_s: f64,
    #[serde(flatten, skip_serializing_if = "Option::is_none")]
    network: Option<NetworkBench>,
    /// Which policy file the inference figures used.
    policy_model: String,
    /// One state through the policy with tract (the coordinator's path), us.
    policy_inference_us: Percentiles,
    /// The same file and states with onnxruntime from Python (`bench/policy_onnxruntime.py`),
    /// when python3 with onnxruntime is installed.
    #[serde(skip_serializing_if = "Option::is_none")]
    policy_inference_onnxruntime_us: Option<serde_json::Value>,
    /// Median of one SAC update at batch 256 (burn, flex backend, one thread), ms.
    sac_update_ms: f64,
    /// Training-environment decisions per second (one environment, 5 control periods each).
    env_steps_per_s: f64,
}

/// The distributed loop's figures, with the raw Zenoh reference measured in the same run.
#[derive(Serialize)]
pub struct NetworkBench {
    /// From the sim publishing a state to an agent applying the command computed from it.
    e2e_latency_us: Percentiles,
    /// The same minus the coordinator's compute time for that cycle.
    transport_overhead_us: Percentiles,
    /// Raw Zenoh round trip between two processes, back to back.
    zenoh_pingpong_us: Percentiles,
    /// The same, one round trip per control period (as the loop sends): the processes sleep
    /// between messages, as in the loop.
    zenoh_pingpong_paced_us: Percentiles,
    /// Size of the ping-pong message (a base command on the wire).
    zenoh_pingpong_bytes: usize,
    /// Raw Zenoh in the loop's own pattern and sizes, one state per control period: a state to
    /// a relay process, four commands from it to four processes, each stamping its command on
    /// receipt (`e2e_latency_us` with no control code: what the loop's transport costs at
    /// least on this machine).
    zenoh_fanout_paced_us: Percentiles,
    /// The same with one more process subscribed to every key, doing nothing with it: what a
    /// recorder's traffic alone costs the transport (alternated with the plain fan-out
    /// `--network-rounds` times, pooled).
    zenoh_fanout_paced_with_listener_us: Percentiles,
    /// Whether Zenoh's low-latency transport was on (`CDPR_LOW_LATENCY`).
    low_latency_transport: bool,
    /// `e2e_latency_us` of runs of the same length recorded by every process's flight log,
    /// merged into an MCAP file after the run: what `--record` does (`docs/RECORDING.md`).
    e2e_latency_with_flight_log_us: Percentiles,
    /// What the merged flight logs held: messages, the file's size.
    recording_flight_log: serde_json::Value,
    /// `e2e_latency_us` of runs of the same length with a recorder joined to every process
    /// over the network, writing an MCAP file.
    e2e_latency_with_recording_us: Percentiles,
    /// Samples that recorder received and wrote, its largest backlog and the file's size.
    recording: serde_json::Value,
    /// `e2e_latency_us` with the recorder a client of the monitor router instead
    /// ([`crate::router`]).
    e2e_latency_with_recording_via_router_us: Percentiles,
    /// What that recorder received and wrote.
    recording_via_router: serde_json::Value,
    /// `e2e_latency_us` of a run with a monitoring client subscribed to every key at the
    /// monitor router.
    e2e_latency_monitored_us: Percentiles,
    /// Samples that client received.
    monitored_samples: u64,
    /// `e2e_latency_us` of a run in the lab topology (each agent in its own network namespace,
    /// every process a client of a router: the router hop), or why it was not measured.
    e2e_latency_lab_us: serde_json::Value,
    /// The same with a recorder (`cdpr record`) a client of the lab's router, in the lab's
    /// namespace: the lab's own way to record, where every message passes the router anyway.
    e2e_latency_lab_with_recording_us: serde_json::Value,
    /// What that recorder received and wrote.
    recording_in_the_lab: serde_json::Value,
    /// A recorder under ten CDPRs' traffic for the same time: messages published, recorded.
    recorder_10_cdprs: crate::netbench::RecorderLoad,
    /// `e2e_latency_us` of a run of the same length with every link over mutual TLS and the
    /// access control on (`--secure`), in the same bench run.
    e2e_latency_secure_us: Percentiles,
    /// Secure runs that failed, and why (their samples are not in the figure).
    secure_runs_failed: Vec<String>,
}

/// Runs the distributed loop in real time for `network_s`, `rounds` times, plain, recorded
/// and secure; the lab topology plain and recorded; then the raw Zenoh references.
pub fn network_bench(scenario_path: &Path, network_s: f64, rounds: usize) -> Result<NetworkBench> {
    eprintln!(
        "bench: {network_s} s runs of the distributed loop in real time, then raw Zenoh references"
    );
    // Read before the run: a bad scenario fails at once.
    let scenario = Scenario::from_file(scenario_path)?;
    let period = std::time::Duration::from_secs_f64(scenario.params.sim.control_period_s);
    let sizes = crate::netbench::WireSizes::of(&scenario)?;
    use crate::netbench::{LatencyRun, LatencySamples, RecordVia, distributed_latency};
    // The plain runs, with a recorder and secure alternate, `rounds` times, and each figure
    // pools its rounds: on a shared machine the load drifts over minutes, and one run after
    // the other would compare two moments of the machine, not the recorder or TLS.
    let mut lat = LatencySamples::default();
    let mut rec = LatencySamples::default();
    let mut rec_router = LatencySamples::default();
    let mut rec_flight = LatencySamples::default();
    let (mut report, mut report_router, mut report_flight) = (Vec::new(), Vec::new(), Vec::new());
    let recorded = |via: RecordVia, samples: &mut LatencySamples, reports: &mut Vec<_>| {
        let r = distributed_latency(
            scenario_path,
            network_s,
            LatencyRun {
                record: Some(via),
                ..LatencyRun::default()
            },
        )?;
        samples.extend(r.samples);
        reports.push(r.recorder.context("a recorder was asked for")?);
        anyhow::Ok(())
    };
    let certs = crate::certs::Scratch::new()?;
    crate::certs::write(certs.path(), &["127.0.0.1".parse()?])?;
    let mut secure_lat = LatencySamples::default();
    let mut secure_failures = Vec::new();
    let secure = |into: &mut LatencySamples| {
        let r = distributed_latency(
            scenario_path,
            network_s,
            LatencyRun {
                secure: Some(certs.path()),
                ..LatencyRun::default()
            },
        )?;
        into.extend(r.samples);
        anyhow::Ok(())
    };
    for round in 1..=rounds {
        eprintln!("bench: round {round} of {rounds}: the loop alone");
        lat.extend(distributed_latency(scenario_path, network_s, LatencyRun::default())?.samples);
        eprintln!(
            "bench: round {round} of {rounds}: the same recorded by every process's flight log (--record)"
        );
        recorded(RecordVia::FlightLog, &mut rec_flight, &mut report_flight)?;
        eprintln!(
            "bench: round {round} of {rounds}: the same with a recorder joined to every process"
        );
        recorded(RecordVia::EveryProcess, &mut rec, &mut report)?;
        eprintln!(
            "bench: round {round} of {rounds}: the same with the recorder a client of the monitor router"
        );
        recorded(RecordVia::Router, &mut rec_router, &mut report_router)?;
        eprintln!("bench: round {round} of {rounds}: the same secure (mutual TLS, access control)");
        // A failed run is reported, and the bench goes on with the others.
        if let Err(e) = secure(&mut secure_lat) {
            eprintln!("bench: the secure run of round {round} failed: {e:#}");
            secure_failures.push(format!("round {round}: {e:#}"));
        }
    }
    if lat.e2e_us.is_empty() {
        bail!("the distributed run recorded no latency sample");
    }
    eprintln!("bench: the same with a monitoring client on the monitor router");
    let monitored = distributed_latency(
        scenario_path,
        network_s,
        LatencyRun {
            monitor: true,
            ..LatencyRun::default()
        },
    )?;
    eprintln!("bench: a recorder under ten CDPRs' traffic");
    let load = crate::netbench::recorder_load(&scenario, 10, network_s)?;
    eprintln!("bench: the distributed loop again, in the lab topology (network namespaces)");
    // The lab topology (root only: network namespaces), plain and with a recorder at its
    // router, alternated as above.
    let (mut lab, mut lab_rec, mut lab_reports) = (
        LatencySamples::default(),
        LatencySamples::default(),
        Vec::new(),
    );
    let lab_runs = (|| {
        for round in 1..=rounds {
            let run = |record| {
                distributed_latency(
                    scenario_path,
                    network_s,
                    LatencyRun {
                        topology: crate::launch::Topology::Lab,
                        record,
                        ..LatencyRun::default()
                    },
                )
            };
            eprintln!(
                "bench: round {round} of {rounds}: the lab topology, without, then with a recorder at its router"
            );
            lab.extend(run(None)?.samples);
            let r = run(Some(RecordVia::Router))?;
            lab_rec.extend(r.samples);
            lab_reports.push(r.recorder.context("a recorder was asked for")?);
        }
        anyhow::Ok(())
    })();
    let (e2e_latency_lab_us, e2e_latency_lab_with_recording_us) = match lab_runs {
        Ok(()) => (
            serde_json::to_value(percentiles(lab.e2e_us))?,
            serde_json::to_value(percentiles(lab_rec.e2e_us))?,
        ),
        Err(e) => {
            let why = serde_json::Value::String(format!("not measured: {e:#}"));
            (why.clone(), why)
        }
    };
    // Over the rounds: the sums, the largest backlog and file.
    let recording = |rs: &[crate::rec::RecorderReport]| {
        serde_json::json!({
            "rounds": rs.len(),
            "received": rs.iter().map(|r| r.received).sum::<u64>(),
            "recorded": rs.iter().map(|r| r.stats.total()).sum::<u64>(),
            "derived": rs.iter().map(|r| r.stats.derived).sum::<u64>(),
            "max_backlog": rs.iter().map(|r| r.max_backlog).max().unwrap_or(0),
            "bytes": rs.iter().map(|r| r.stats.bytes).max().unwrap_or(0),
        })
    };
    let (mut fanout, mut fanout_listened) = (Vec::new(), Vec::new());
    for round in 1..=rounds {
        eprintln!("bench: round {round} of {rounds}: raw Zenoh fan-out, then with a listener");
        fanout.extend(crate::netbench::fanout(sizes, 500, period, false)?);
        fanout_listened.extend(crate::netbench::fanout(sizes, 500, period, true)?);
    }
    // The ping-pong's message: a base command, the message of the last hop.
    let bytes = sizes.command;
    Ok(NetworkBench {
        e2e_latency_us: percentiles(lat.e2e_us),
        transport_overhead_us: percentiles(lat.transport_us),
        zenoh_pingpong_us: percentiles(crate::netbench::pingpong(bytes, 2000, None)?),
        zenoh_pingpong_paced_us: percentiles(crate::netbench::pingpong(bytes, 500, Some(period))?),
        zenoh_pingpong_bytes: bytes,
        zenoh_fanout_paced_us: percentiles(fanout),
        zenoh_fanout_paced_with_listener_us: percentiles(fanout_listened),
        low_latency_transport: cdpr_net::NetConfig::default().with_env()?.low_latency,
        e2e_latency_with_flight_log_us: percentiles(rec_flight.e2e_us),
        recording_flight_log: recording(&report_flight),
        e2e_latency_with_recording_us: percentiles(rec.e2e_us),
        recording: recording(&report),
        e2e_latency_with_recording_via_router_us: percentiles(rec_router.e2e_us),
        recording_via_router: recording(&report_router),
        e2e_latency_monitored_us: percentiles(monitored.samples.e2e_us),
        monitored_samples: monitored.monitored.unwrap_or(0),
        e2e_latency_lab_us,
        e2e_latency_lab_with_recording_us,
        recording_in_the_lab: recording(&lab_reports),
        recorder_10_cdprs: load,
        e2e_latency_secure_us: percentiles(secure_lat.e2e_us),
        secure_runs_failed: secure_failures,
    })
}

/// Times the policy: `model` if it exists, else a freshly initialised network exported the
/// same way (same graph, same cost).
fn policy_bench(model: &Path) -> Result<(String, Percentiles, Option<serde_json::Value>)> {
    let (path, bytes) = if model.exists() {
        (model.to_path_buf(), std::fs::read(model)?)
    } else {
        let sac = cdpr_train::sac::Sac::new(Default::default(), 1);
        let w = sac.actor.to_weights(&sac.normaliser, 0.2);
        let bytes = cdpr_policy::onnx::export(&w, 5, "{}", &[]).map_err(anyhow::Error::msg)?;
        let tmp = std::env::temp_dir().join(format!("cdpr-bench-{}.onnx", std::process::id()));
        std::fs::write(&tmp, &bytes)?;
        (tmp, bytes)
    };
    let mut policy = cdpr_policy::SacPolicy::from_bytes(&bytes, &path)?;
    let states: Vec<[f32; 28]> = (0..10_200)
        .map(|k| std::array::from_fn(|j| ((k * 31 + j * 7) as f32 * 0.013).sin()))
        .collect();
    let mut us = Vec::with_capacity(10_000);
    for (k, s) in states.iter().enumerate() {
        let t = Instant::now();
        let a = policy.act(s)?;
        std::hint::black_box(a);
        if k >= 200 {
            us.push(t.elapsed().as_secs_f64() * 1e6);
        }
    }
    let reference = std::process::Command::new("python3")
        .arg("bench/policy_onnxruntime.py")
        .arg(&path)
        .output()
        .ok()
        .filter(|o| o.status.success())
        .and_then(|o| serde_json::from_slice(&o.stdout).ok());
    if path != model {
        // The stand-in network's file served its purpose.
        let _ = std::fs::remove_file(&path);
    }
    Ok((path.display().to_string(), percentiles(us), reference))
}

/// `cdpr bench`: the solver's, the cycle's, the simulator's, the policy's and the learner's
/// figures, then (for `network_s` > 0) the distributed loop's, as JSON on stdout.
pub fn bench(
    scenario_path: &Path,
    shield_path: &Path,
    network_s: f64,
    rounds: usize,
) -> Result<()> {
    let scenario = &Scenario::from_file(scenario_path)?;
    let shield_scenario = Scenario::from_file(shield_path)?;
    let policy = cdpr_policy::SacController::load(
        Path::new(DEFAULT_MODEL),
        shield_scenario.params.robot.v_max_mps,
    )?;
    let shielded =
        cdpr_closed_loop::run_with(&shield_scenario, Some(Box::new(policy)), false, |_| {})?;
    let (solved, passed): (Vec<&cdpr_coordinator::CycleOutput>, Vec<_>) = shielded
        .cycles
        .iter()
        .partition(|c| c.shield.status.acted());
    let run = cdpr_closed_loop::run_with(
        scenario,
        cdpr_closed_loop::avoidance(ControllerKind::Apf, scenario),
        false,
        |_| {},
    )?;
    if run.cycles.is_empty() {
        bail!("the scenario has no control period");
    }
    let iters = run
        .cycles
        .iter()
        .map(|c| c.ttc.sqp_iterations as f64)
        .sum::<f64>()
        / run.cycles.len() as f64;
    let out = Bench {
        scenario: scenario.name.clone(),
        ttc_solve_us: percentiles(run.cycles.iter().map(|c| c.ttc.solve_us).collect()),
        coordinator_cycle_us: percentiles(run.cycles.iter().map(|c| c.cycle_us).collect()),
        ttc_sqp_iterations_mean: iters,
        shield_scenario: shield_scenario.name.clone(),
        shield_solve_us: percentiles(solved.iter().map(|c| c.shield.solve_us).collect()),
        shield_solved_periods: solved.len(),
        shield_pass_us: percentiles(passed.iter().map(|c| c.shield.solve_us).collect()),
        coordinator_cycle_with_shield_us: percentiles(
            shielded.cycles.iter().map(|c| c.cycle_us).collect(),
        ),
        sim_control_periods_per_s: cdpr_sim::bench::run(100_000).control_periods_per_s,
        network: None,
        policy_model: String::new(),
        policy_inference_us: percentiles(vec![0.0]),
        policy_inference_onnxruntime_us: None,
        sac_update_ms: cdpr_train::bench::sac_update_ms(256, 30),
        env_steps_per_s: cdpr_train::bench::env_steps_per_s(20_000),
    };
    let mut out = out;
    let (model, inference, reference) = policy_bench(Path::new(DEFAULT_MODEL))?;
    out.policy_model = model;
    out.policy_inference_us = inference;
    out.policy_inference_onnxruntime_us = reference;
    if network_s > 0.0 {
        out.network = Some(network_bench(scenario_path, network_s, rounds)?);
    }
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(())
}
