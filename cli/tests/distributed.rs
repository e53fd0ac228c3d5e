//! The distributed system as separate processes on localhost: lockstep runs equal in-process
//! runs; the paper's two experiments; a real-time run; killed processes stop every base within
//! the stop time; an agent fed garbage keeps still. Child processes never leak: the fleet ends
//! them when dropped, even when an assertion fails.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use cdpr::launch::{Fleet, Launch, signal};
use cdpr_closed_loop::run;
use cdpr_coordinator::ControllerKind;
use cdpr_proto::scenario::Scenario;
use cdpr_sim::run::{Summary, TracePoint};
use serde::Deserialize;

mod support;
use support::{bin_dir, root};

/// One test of this file at a time: `cargo test` runs a binary's tests on parallel threads,
/// and several multi-process runs at once on two cores measure each other (a monitoring client
/// then misses messages the router dropped rather than hold the loop).
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

/// Runs `cdpr run SCENARIO --distributed ARGS...` from the repository root and requires success.
fn cdpr_distributed(scenario: &Path, args: &[&str]) {
    let out = Command::new(env!("CARGO_BIN_EXE_cdpr"))
        .current_dir(root())
        .arg("run")
        .arg(scenario)
        .arg("--distributed")
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn distributed(scenario: &Path, controller: &str) -> (Summary, Vec<TracePoint>) {
    distributed_with(scenario, controller, &[])
}

fn distributed_with(
    scenario: &Path,
    controller: &str,
    extra: &[&str],
) -> (Summary, Vec<TracePoint>) {
    let dir = std::env::temp_dir().join(format!("cdpr-dist-{}-{}", std::process::id(), controller));
    std::fs::create_dir_all(&dir).unwrap();
    let (s, t) = (dir.join("s.json"), dir.join("t.json"));
    let (sp, tp) = (s.to_string_lossy(), t.to_string_lossy());
    let mut args = vec![
        "--clock",
        "lockstep",
        "--controller",
        controller,
        "--summary",
        &sp,
        "--trace",
        &tp,
    ];
    args.extend_from_slice(extra);
    cdpr_distributed(scenario, &args);
    let summary = serde_json::from_str(&std::fs::read_to_string(&s).unwrap()).unwrap();
    let trace = serde_json::from_str(&std::fs::read_to_string(&t).unwrap()).unwrap();
    std::fs::remove_dir_all(&dir).ok();
    (summary, trace)
}

/// Largest distance between the MP positions of two traces of the same length, m.
fn largest_mp_difference(a: &[TracePoint], b: &[TracePoint]) -> f64 {
    assert_eq!(a.len(), b.len(), "traces of different lengths");
    a.iter()
        .zip(b)
        .map(|(p, q)| (p.mp - q.mp).length())
        .fold(0.0, f64::max)
}

#[test]
fn lockstep_runs_equal_in_process_runs_and_avoid_the_papers_obstacles() {
    let _one = one_at_a_time();
    for (name, over) in [("low-obstacle", true), ("high-obstacle", false)] {
        let path = root().join(format!("scenarios/{name}.toml"));
        let (dist, dist_trace) = distributed(&path, "apf");
        let scenario = Scenario::from_file(&path).unwrap();
        let local = run(&scenario, ControllerKind::Apf, true, |_| {}).unwrap();
        assert_eq!(dist.mode, "distributed");
        assert_eq!(dist.collisions, local.summary.collisions, "{name}");
        assert_eq!(dist.total_collisions(), 0, "{name}: {dist:#?}");
        assert!(dist.reached_goal, "{name}: {dist:#?}");
        assert_eq!(dist.mp_passed_over_obstacle, over, "{name}");
        let worst = largest_mp_difference(&dist_trace, local.recorder.trace().unwrap());
        eprintln!("{name}: lockstep vs in-process, largest MP difference {worst:e} m");
        assert!(worst < 0.01, "{name}: MP tracks differ by {worst} m");
    }
}

/// The learned-policy path (ONNX file -> tract -> SacController -> fusion) behaves the same in
/// the coordinator node as in process. The policy is a seeded, untrained network exported the
/// way `cdpr train` exports, with the obstacle led as the committed policy's: what is checked is
/// the plumbing (the lead and the stall recovery included: the obstacle moves in first), not the
/// avoidance.
#[test]
fn a_learned_policy_runs_the_same_in_lockstep_and_in_process() {
    let _one = one_at_a_time();
    let sac = cdpr_train::sac::Sac::new(Default::default(), 7);
    let w = sac.actor.to_weights(&sac.normaliser, 0.2);
    let lead = [(cdpr_policy::onnx::META_OBSTACLE_LEAD, "0.5".to_string())];
    let bytes = cdpr_policy::onnx::export(&w, 5, "{}", &lead).unwrap();
    let model = std::env::temp_dir().join(format!("cdpr-dist-{}-policy.onnx", std::process::id()));
    std::fs::write(&model, bytes).unwrap();
    let path = root().join("scenarios/high-obstacle.toml");
    let m = model.to_string_lossy().to_string();
    let (dist, dist_trace) = distributed_with(&path, "sac", &["--model", &m]);
    let scenario = Scenario::from_file(&path).unwrap();
    let policy = cdpr_policy::SacPolicy::load(&model).unwrap();
    assert_eq!(policy.obstacle_lead_s(), 0.5);
    // As the node runs it by default: with the stall recovery.
    let c = cdpr_policy::sac_avoidance(policy, &scenario, true);
    let local = cdpr_closed_loop::run_with(&scenario, Some(c), true, |_| {}).unwrap();
    std::fs::remove_file(&model).ok();
    assert_eq!(dist.controller, "sac");
    assert_eq!(dist.collisions, local.summary.collisions);
    assert_eq!(dist.recovery_periods, local.summary.recovery_periods);
    let worst = largest_mp_difference(&dist_trace, local.recorder.trace().unwrap());
    eprintln!("sac: lockstep vs in-process, largest MP difference {worst:e} m");
    assert!(worst < 0.01, "MP tracks differ by {worst} m");
}

#[derive(Deserialize)]
struct Event {
    wall_s: f64,
    applied: [[f64; 2]; 4],
}

fn events(dir: &Path) -> Vec<Event> {
    support::jsonl(&dir.join("events.jsonl"))
}

fn moving(e: &Event) -> bool {
    e.applied.iter().any(|v| v[0].hypot(v[1]) > 1e-9)
}

/// Starts a real-time fleet on the straight scenario and waits until the bases move.
fn moving_fleet() -> Fleet {
    bin_dir();
    let path = root().join("scenarios/straight.toml");
    let fleet = Fleet::start(&Launch::realtime(&path, "ttc")).unwrap();
    let start = Instant::now();
    while !events(&fleet.dir).iter().any(moving) {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "the bases never moved"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_secs(2));
    fleet
}

/// Kills `victim`, then measures from the kill to the first period in which every base's applied
/// velocity is zero, from the sim's log.
fn stop_time_after_killing(victim: &str) -> f64 {
    let mut fleet = moving_fleet();
    let kill_wall = cdpr_net::now_s();
    let p = fleet.procs.iter_mut().find(|p| p.name == victim).unwrap();
    signal(&p.child, libc_sigkill());
    std::thread::sleep(Duration::from_millis(1500));
    let ev = events(&fleet.dir);
    let stopped = ev
        .iter()
        .filter(|e| e.wall_s >= kill_wall)
        .find(|e| !moving(e))
        .map(|e| e.wall_s - kill_wall)
        .expect("the bases never stopped");
    // And they stay stopped.
    assert!(
        ev.iter()
            .filter(|e| e.wall_s > kill_wall + stopped)
            .all(|e| !moving(e))
    );
    drop(fleet);
    stopped
}

fn libc_sigkill() -> i32 {
    9
}

#[test]
fn killing_a_base_agent_stops_every_base() {
    let _one = one_at_a_time();
    // Bound: 150 ms detection plus braking from the tracking speed (< 0.2 m/s at 1 m/s^2: 0.2 s),
    // plus one period of the sim's log.
    let t = stop_time_after_killing("base-3");
    eprintln!("killed base-3: every base at rest {:.0} ms later", t * 1e3);
    assert!(t < 0.15 + 0.2 + 0.02, "stopped {t} s after the kill");
}

#[test]
fn killing_the_coordinator_stops_every_base() {
    let _one = one_at_a_time();
    let t = stop_time_after_killing("coordinator");
    eprintln!(
        "killed the coordinator: every base at rest {:.0} ms later",
        t * 1e3
    );
    assert!(t < 0.15 + 0.2 + 0.02, "stopped {t} s after the kill");
}

#[test]
fn a_real_time_run_moves_the_platform_along_its_path() {
    let _one = one_at_a_time();
    let dir = std::env::temp_dir().join(format!("cdpr-rt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let scenario = dir.join("short.toml");
    let text = std::fs::read_to_string(root().join("scenarios/straight.toml"))
        .unwrap()
        .replace("duration_s = 60.0", "duration_s = 6.0");
    std::fs::write(&scenario, text).unwrap();
    let s = dir.join("s.json");
    let sp = s.to_string_lossy();
    cdpr_distributed(
        &scenario,
        &[
            "--clock",
            "realtime",
            "--controller",
            "ttc",
            "--summary",
            &sp,
        ],
    );
    let summary: Summary = serde_json::from_str(&std::fs::read_to_string(&s).unwrap()).unwrap();
    assert_eq!(summary.mode, "distributed");
    assert_eq!(summary.periods, 300);
    assert_eq!(summary.total_collisions(), 0);
    // 6 s at 0.06 m/s: the MP is 0.36 m along, minus the tracking lag; still on the path.
    assert!(summary.final_error_m < 3.0 - 0.25, "{summary:#?}");
    assert!(summary.max_cross_track_m < 0.02, "{summary:#?}");
    std::fs::remove_dir_all(&dir).ok();
}

/// Sim and four agents, with this test playing the coordinator: it declares the coordinator's
/// liveliness token and sends each base garbage, NaN, out-of-range, stale and replayed commands.
/// No base may move.
#[test]
fn agents_fed_garbage_nan_and_stale_commands_keep_still() {
    let _one = one_at_a_time();
    bin_dir();
    let path = root().join("scenarios/straight.toml");
    let ports = cdpr::launch::free_ports(6).unwrap();
    let ep = cdpr::launch::loopback;
    let prefix = format!("cdpr/garbage-{}", std::process::id());
    let dir = std::env::temp_dir().join(format!("cdpr-garbage-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut fleet = Fleet {
        procs: cdpr::launch::Procs::default(),
        dir: dir.clone(),
        prefix: prefix.clone(),
        sim_endpoint: ep(ports[5]),
        endpoints: ports.iter().map(|p| ep(*p)).collect(),
        monitor_endpoint: None,
        lab: None,
    };
    let net = |k: usize| cdpr::launch::mesh_args(&prefix, &ports, k);
    for id in 1..=4 {
        let mut c = Command::new(cdpr::launch::sibling("cdpr-base-agent").unwrap());
        c.args(["--id", &id.to_string()])
            .args(net(id - 1))
            .stderr(std::process::Stdio::null());
        fleet.procs.spawn(format!("base-{id}"), c, 0).unwrap();
    }
    let mut c = Command::new(cdpr::launch::sibling("cdpr-sim").unwrap());
    c.arg("node")
        .arg(&path)
        .arg("--events")
        .arg(dir.join("events.jsonl"))
        .args(net(5))
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null());
    fleet.procs.spawn("sim".into(), c, 0).unwrap();

    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let net = cdpr_net::NetConfig {
            prefix: prefix.clone(),
            listen: vec![ep(ports[4])],
            // Process 4 of the mesh: it connects to the four agents, the sim connects to it.
            connect: ports[..4].iter().map(|p| ep(*p)).collect(),
            gossip: false,
            ..cdpr_net::NetConfig::default()
        };
        let keys = net.keys().unwrap();
        let session = net.open().await.unwrap();
        let _token = cdpr_net::announce(&session, &keys, cdpr_proto::keys::Role::Coordinator).await.unwrap();
        let start = Instant::now();
        let mut seq = 1_000u64;
        while start.elapsed() < Duration::from_secs(8) {
            let now = cdpr_net::now_s();
            for id in 1..=4u8 {
                let key = keys.command(id);
                // Each command names a newer snapshot, as the coordinator's do: the agents see
                // a live state, and only the refusals keep them still.
                let good = |seq: u64, v: [f64; 2], stamp: f64| {
                    serde_json::json!({"schema": 1, "base_id": id, "seq": seq, "stamp_s": stamp,
                        "valid_until_s": stamp + 0.04, "v_mps": v, "state_seq": seq, "compute_us": 0.0})
                    .to_string()
                };
                let payloads = [
                    "\u{0}\u{1}not json".to_string(),
                    r#"{"schema": 1, "base_id": 1}"#.to_string(),
                    good(seq, [f64::NAN, 0.0], now).replace("NaN", "null"),
                    good(seq + 1, [0.5, 0.0], now),          // too fast
                    good(seq + 2, [0.1, 0.0], now - 10.0),   // stale
                    good(seq + 3, [0.1, 0.0], now).replace("\"schema\":1", "\"schema\":9"),
                    good(seq + 4, [0.0, 0.0], now),          // valid: stand still
                    // Replayed: older than every command sent (the previous round's last
                    // valid one may have been lost or come too late under load, and a command
                    // newer than the last one applied is no replay).
                    good(1, [0.1, 0.0], now),
                ];
                for p in payloads {
                    session.put(key.clone(), p).await.unwrap();
                }
            }
            seq += 10;
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        session.close().await.unwrap();
    });
    let ev = events(&dir);
    assert!(ev.len() > 100, "the sim ran: {} periods", ev.len());
    assert!(ev.iter().all(|e| !moving(e)), "a base moved on garbage");
    drop(fleet);
    std::fs::remove_dir_all(&dir).ok();
}

/// The Python interpreter with Zenoh's Python API: `CDPR_PYTHON` if set (`.ci/run` sets it to
/// the virtualenv it makes with `scripts/python-env`), else `.venv/bin/python` at the
/// repository's root if that exists, else `python3`.
fn python() -> std::path::PathBuf {
    if let Some(p) = std::env::var_os("CDPR_PYTHON") {
        return p.into();
    }
    let venv = root().join(".venv/bin/python");
    if venv.exists() {
        return venv;
    }
    "python3".into()
}

/// The JSON report a Python example printed, once it exited successfully.
fn python_report(out: &std::process::Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn a_python_client_reads_the_state_and_adds_an_obstacle() {
    let _one = one_at_a_time();
    let python = python();
    let probe = Command::new(&python).args(["-c", "import zenoh"]).output();
    match probe {
        Err(e) => panic!(
            "cannot run {}: {e} (run scripts/python-env, or set CDPR_PYTHON)",
            python.display()
        ),
        Ok(o) => assert!(
            o.status.success(),
            "{} has no Zenoh Python API (run scripts/python-env, or set CDPR_PYTHON): {}",
            python.display(),
            String::from_utf8_lossy(&o.stderr)
        ),
    }
    let fleet = moving_fleet();
    let out = Command::new(&python)
        .arg(root().join("examples/python_client.py"))
        .args(["--connect", &fleet.sim_endpoint, "--prefix", &fleet.prefix])
        .output()
        .unwrap();
    let report = python_report(&out);
    assert_eq!(report["obstacle_seen"], true);
}

/// The monitor endpoint a launched run prints: a Python client in client mode with the
/// processes' transport (docs/PROTOCOL.md), connected there alone, sees every key and every message of a real-time
/// run (no gap and no repeat in any key's sequence numbers), and the router adds no copy to the
/// control path (no agent refuses a repeated command). (A lockstep run, five times faster than
/// real time here, outruns a Python client: the router then drops rather than hold the loop's
/// publishers, and the gaps show it.)
#[test]
fn a_python_monitor_on_the_routers_endpoint_sees_every_message() {
    let _one = one_at_a_time();
    let python = python();
    bin_dir();
    let dir = std::env::temp_dir().join(format!("cdpr-monitor-{}", std::process::id()));
    let straight = root().join("scenarios/straight.toml");
    let (path, _) = cdpr::launch::cut_scenario(&straight, 12.0, &dir, "straight.toml").unwrap();
    let mut fleet = Fleet::start(&Launch::realtime(&path, "ttc")).unwrap();
    let monitor = Command::new(&python)
        .arg(root().join("examples/python_monitor.py"))
        .args(["--connect", fleet.monitor_endpoint.as_deref().unwrap()])
        .args(["--prefix", &fleet.prefix])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let status = fleet.wait_for_sim().unwrap();
    assert!(status.success());
    let out = monitor.wait_with_output().unwrap();
    fleet.shutdown();
    let report = python_report(&out);
    let summary: Summary =
        serde_json::from_str(&std::fs::read_to_string(fleet.dir.join("summary.json")).unwrap())
            .unwrap();
    let periods = summary.periods;
    eprintln!("{}", serde_json::to_string_pretty(&report).unwrap());
    let keys = report["keys"].as_object().unwrap();
    let mut expected = vec!["state".to_string(), "telemetry/coordinator".into()];
    for n in 1..=4 {
        for k in ["cmd", "applied", "status"] {
            expected.push(format!("base/{n}/{k}"));
        }
    }
    for key in &expected {
        let k = &keys
            .get(key)
            .unwrap_or_else(|| panic!("the monitor saw nothing on {key}: {report}"));
        assert_eq!(k["missing"], 0, "{key}: {k}");
        // An agent applies one command for several periods when commands are late.
        if !key.ends_with("/applied") {
            assert_eq!(k["repeated"], 0, "{key}: {k}");
        }
    }
    // It joined within the run's first periods and heard it to the end.
    let states = keys["state"]["count"].as_u64().unwrap();
    assert!(states * 10 >= periods * 9, "{states} of {periods} states");
    assert_eq!(report["undecoded"], 0, "{report}");
    for (key, r) in report["rejected"].as_object().unwrap() {
        for (why, n) in r.as_object().unwrap() {
            assert_eq!(n, 0, "{key} refused {n} commands as {why}");
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}
