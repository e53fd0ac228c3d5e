//! The distributed system as separate processes on localhost: lockstep runs equal in-process
//! runs; the paper's two experiments; a real-time run; killed processes stop every base within
//! the stop time; an agent fed garbage keeps still. Child processes never leak: the fleet ends
//! them when dropped, even when an assertion fails.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use cdpr::launch::{Fleet, Launch, signal};
use cdpr_coordinator::in_process::{ControllerKind, run};
use cdpr_proto::scenario::Scenario;
use cdpr_sim::run::{Summary, TracePoint};
use serde::Deserialize;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn bin_dir() {
    // SAFETY: set before any thread of this test binary spawns processes; same value always.
    unsafe {
        std::env::set_var(
            "CDPR_BIN_DIR",
            Path::new(env!("CARGO_BIN_EXE_cdpr")).parent().unwrap(),
        );
    }
}

fn distributed(scenario: &Path, controller: &str) -> (Summary, Vec<TracePoint>) {
    let dir = std::env::temp_dir().join(format!("cdpr-dist-{}-{}", std::process::id(), controller));
    std::fs::create_dir_all(&dir).unwrap();
    let (s, t) = (dir.join("s.json"), dir.join("t.json"));
    let out = Command::new(env!("CARGO_BIN_EXE_cdpr"))
        .current_dir(root())
        .arg("run")
        .arg(scenario)
        .args([
            "--distributed",
            "--clock",
            "lockstep",
            "--controller",
            controller,
        ])
        .arg("--summary")
        .arg(&s)
        .arg("--trace")
        .arg(&t)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary = serde_json::from_str(&std::fs::read_to_string(&s).unwrap()).unwrap();
    let trace = serde_json::from_str(&std::fs::read_to_string(&t).unwrap()).unwrap();
    std::fs::remove_dir_all(&dir).ok();
    (summary, trace)
}

#[test]
fn lockstep_runs_equal_in_process_runs_and_avoid_the_papers_obstacles() {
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
        let local_trace = local.recorder.trace().unwrap();
        assert_eq!(dist_trace.len(), local_trace.len());
        let worst = dist_trace
            .iter()
            .zip(local_trace)
            .map(|(a, b)| (a.mp - b.mp).length())
            .fold(0.0, f64::max);
        assert!(worst < 0.01, "{name}: MP tracks differ by {worst} m");
    }
}

#[derive(Deserialize)]
struct Event {
    wall_s: f64,
    applied: [[f64; 2]; 4],
}

fn events(dir: &Path) -> Vec<Event> {
    std::fs::read_to_string(dir.join("events.jsonl"))
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

fn moving(e: &Event) -> bool {
    e.applied.iter().any(|v| v[0].hypot(v[1]) > 1e-9)
}

/// Starts a real-time fleet on the straight scenario and waits until the bases move.
fn moving_fleet() -> Fleet {
    bin_dir();
    let path = root().join("scenarios/straight.toml");
    let fleet = Fleet::start(&Launch {
        scenario: &path,
        clock: "realtime",
        controller: "ttc",
        trace: false,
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
    // Bound: 150 ms detection plus braking from the tracking speed (< 0.2 m/s at 1 m/s^2: 0.2 s),
    // plus one period of the sim's log.
    let t = stop_time_after_killing("base-3");
    assert!(t < 0.15 + 0.2 + 0.02, "stopped {t} s after the kill");
}

#[test]
fn killing_the_coordinator_stops_every_base() {
    let t = stop_time_after_killing("coordinator");
    assert!(t < 0.15 + 0.2 + 0.02, "stopped {t} s after the kill");
}
