//! The lab topology on this machine (`cdpr run --distributed --topology lab`,
//! `cdpr::labnet`): each agent in a network namespace of its own across a veth link, the
//! router, the coordinator and the sim in the lab's, every process a client of the router.
//!
//! - A lockstep run there equals the in-process run (the topology changes the transport, not
//!   the outcome), and its recording, from the processes' flight logs, holds every message.
//! - A real partition (robot 2's link set down for 2 s): every base comes to rest, the run
//!   resumes by itself after the heal, without contact, the cables whole (how soon is printed).
//!
//! These need root and network namespaces (FACTS.md: they work on this kind of machine); where
//! they cannot be made, the tests fail with `ip`'s message. The namespaces are deleted when
//! the fleet is dropped, also when an assertion fails.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use cdpr::launch::{Fleet, Launch, Topology};
use cdpr_chaos::analysis::{self, CarriedOut, SimEvent, StopBound};
use cdpr_chaos::plan::FaultPlan;
use cdpr_coordinator::ControllerKind;
use cdpr_proto::scenario::Scenario;
use cdpr_sim::run::{Summary, TracePoint};

mod support;
use support::{bin_dir, root};

/// One test at a time: both run real processes on two cores, one in real time.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn no_lab_namespaces_left() {
    let out = Command::new("ip").args(["netns", "list"]).output().unwrap();
    let mine = format!("cdpr-{}-", std::process::id());
    let list = String::from_utf8_lossy(&out.stdout);
    assert!(
        !list.lines().any(|l| l.starts_with(&mine)),
        "namespaces left behind: {list}"
    );
}

#[test]
fn a_lockstep_run_in_the_lab_topology_equals_the_in_process_run() {
    lockstep_lab_run_equals_the_in_process_run(false);
}

/// The same over mutual TLS, with every process filtering by the sender's certificate: the
/// certificates name the router's address on each robot's link (`cdpr certs --ip`).
#[test]
fn a_secure_lockstep_run_in_the_lab_topology_equals_the_in_process_run() {
    lockstep_lab_run_equals_the_in_process_run(true);
}

fn lockstep_lab_run_equals_the_in_process_run(secure: bool) {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let path = root().join("scenarios/low-obstacle.toml");
    let dir =
        std::env::temp_dir().join(format!("cdpr-lab-lockstep-{}-{secure}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (s, t) = (dir.join("s.json"), dir.join("t.json"));
    let mut c = Command::new(env!("CARGO_BIN_EXE_cdpr"));
    c.current_dir(root())
        .arg("run")
        .arg(&path)
        .args(["--distributed", "--topology", "lab", "--clock", "lockstep"])
        .args(["--controller", "apf", "--summary"])
        .arg(&s)
        .arg("--trace")
        .arg(&t);
    let recording = dir.join("lab.mcap");
    if secure {
        c.arg("--secure");
    } else {
        c.arg("--record").arg(&recording);
    }
    let out = c.output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.contains("lab topology"), "{stderr}");
    if secure {
        // Every process is a client of the router, on TLS (the launcher turns every endpoint
        // into a tls/ one): the one it prints is.
        assert!(stderr.contains("every key and message on tls/"), "{stderr}");
    }
    let lab: Summary = serde_json::from_str(&std::fs::read_to_string(&s).unwrap()).unwrap();
    let trace: Vec<TracePoint> =
        serde_json::from_str(&std::fs::read_to_string(&t).unwrap()).unwrap();
    if !secure {
        // Recorded from the processes' flight logs, across the namespaces: every message of
        // the run, each once. Per period a state, four commands, four applied velocities, four
        // statuses and the telemetry.
        let run = cdpr_record::RecordedRun::open(&recording).unwrap();
        assert!(run.complete);
        let raw: u64 = run
            .counts()
            .iter()
            .filter(|(k, _)| k.starts_with(&run.info.prefix))
            .map(|(_, n)| *n)
            .sum();
        assert_eq!(raw, 14 * lab.periods, "{:?}", run.counts());
    }
    std::fs::remove_dir_all(&dir).ok();
    let scenario = Scenario::from_file(&path).unwrap();
    let local = cdpr_closed_loop::run(&scenario, ControllerKind::Apf, true, |_| {}).unwrap();
    let local_trace = local.recorder.trace().unwrap();
    assert_eq!(lab.mode, "distributed");
    assert_eq!(lab.periods, local.summary.periods);
    assert!(lab.reached_goal, "{lab:#?}");
    assert_eq!(lab.collisions, local.summary.collisions);
    assert_eq!(trace.len(), local_trace.len());
    let worst = trace
        .iter()
        .zip(local_trace)
        .map(|(p, q)| (p.mp - q.mp).length())
        .fold(0.0, f64::max);
    let rms = (trace
        .iter()
        .zip(local_trace)
        .map(|(p, q)| (p.mp - q.mp).length_squared())
        .sum::<f64>()
        / trace.len() as f64)
        .sqrt();
    eprintln!(
        "lab topology (secure: {secure}), lockstep vs in-process: MP difference largest {worst:e} m, RMS {rms:e} m"
    );
    // Mutual TLS and the access control change nothing in lockstep: the run is the in-process
    // one's to the bit. (Before Zenoh's TLS link was patched, vendor/zenoh-link-tls, a secure
    // run under the full test suite came out up to 1 mm off.)
    assert_eq!(
        worst, 0.0,
        "the lab run's MP differs by {worst} m (secure: {secure})"
    );
    no_lab_namespaces_left();
}

fn events(dir: &Path) -> Vec<SimEvent> {
    support::jsonl(&dir.join("events.jsonl"))
}

fn moving(e: &SimEvent) -> bool {
    e.v.iter().any(|v| v[0].hypot(v[1]) > 1e-3)
}

/// Robot 2's link set down for 2 s in the middle of a real-time run: a partition as the lab
/// would see it (the veth down: no packet either way, the sockets learn it only from silence).
#[test]
fn a_real_partition_of_one_robot_stops_every_base_and_the_run_resumes_after_the_heal() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    bin_dir();
    let dir = std::env::temp_dir().join(format!("cdpr-lab-partition-{}", std::process::id()));
    let straight = root().join("scenarios/straight.toml");
    let (scenario, _) = cdpr::launch::cut_scenario(&straight, 14.0, &dir, "straight.toml").unwrap();
    let mut fleet = Fleet::start(&Launch {
        topology: Topology::Lab,
        ..Launch::realtime(&scenario, "ttc")
    })
    .unwrap();
    let start = Instant::now();
    while !events(&fleet.dir).iter().any(moving) {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "the bases never moved"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_secs(2));
    let lab = fleet.lab.as_ref().unwrap();
    let cut = cdpr_net::now_s();
    lab.set_robot_link(2, false).unwrap();
    std::thread::sleep(Duration::from_secs(2));
    lab.set_robot_link(2, true).unwrap();
    let heal = cdpr_net::now_s();
    let status = fleet.wait_for_sim().unwrap();
    let end = cdpr_net::now_s();
    fleet.shutdown();
    assert!(status.success());
    let summary: Summary =
        serde_json::from_str(&std::fs::read_to_string(fleet.dir.join("summary.json")).unwrap())
            .unwrap();
    let plan = FaultPlan::parse(
        "[[fault]]\nat_s = 0.0\nduration_s = 2.0\nkind = \"partition\"\ntarget = \"base-2\"\n",
    )
    .unwrap();
    let carried = CarriedOut {
        fault: plan.faults[0].clone(),
        start_wall_s: cut,
        heal_wall_s: Some(heal),
    };
    let bound = StopBound {
        detect_ms: 150.0,
        decel_mps2: cdpr_base_agent::AgentConfig::default().stop_decel_mps2,
    };
    let ev = events(&fleet.dir);
    let report = analysis::analyse(&[carried], &ev, &[], &[], end, bound).remove(0);
    eprintln!("{}", serde_json::to_string_pretty(&report).unwrap());
    drop(fleet);
    no_lab_namespaces_left();
    // The outcome is asserted: every base stopped, the run moved again by itself. How soon
    // (the bound of 150 ms plus braking, 1 s to resume) is a wall-clock figure of a busy
    // machine: printed, not asserted (README, docs/FAULTS.md).
    let rest = report
        .all_at_rest_after_ms
        .unwrap_or_else(|| panic!("not every base stopped: {report:?}"));
    let limit = bound.ms(report.speed_at_start_mps);
    let resumed = report
        .resumed_after_heal_ms
        .unwrap_or_else(|| panic!("the run never resumed: {report:?}"));
    eprintln!(
        "partition: every base at rest {rest:.0} ms after the cut (bound {limit:.0}), moving again {resumed:.0} ms after the heal (aimed at: 1000)"
    );
    assert_eq!(summary.total_collisions(), 0, "{summary:#?}");
    assert!(
        report.max_stretch_mm.unwrap() < 5.0,
        "cable stretch {report:?}"
    );
    // It went on along its path after the heal.
    assert!(summary.max_cross_track_m < 0.02, "{summary:#?}");
    std::fs::remove_dir_all(&dir).ok();
}
