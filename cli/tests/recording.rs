//! Recordings made by the `cdpr` binary: lockstep runs (in process and distributed) replayed to
//! the bit, drawn from the file; and the standalone recorder joined to a publishing peer, finished by Ctrl-C and
//! killed mid-chunk.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use cdpr_proto::frames::nominal_bases;
use cdpr_proto::keys::Keys;
use cdpr_proto::msg::{Message, SCHEMA_VERSION, StateSnapshot};
use cdpr_record::RecordedRun;
use glam::{DVec2, DVec3};

fn cdpr() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_cdpr"));
    c.current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/.."));
    c
}

/// Runs `c`, which must succeed (its stderr shown if not).
fn ok(c: &mut Command) -> std::process::Output {
    let out = c.output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("cdpr-rec-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn a_lockstep_recording_replays_to_the_bit_and_draws() {
    let d = dir("replay");
    let file = d.join("low.mcap");
    ok(cdpr()
        .args([
            "run",
            "scenarios/low-obstacle.toml",
            "--in-process",
            "--quiet",
        ])
        .arg("--record")
        .arg(&file));
    let run = RecordedRun::open(&file).unwrap();
    assert!(run.complete);
    assert_eq!(run.info.controller.as_deref(), Some("sac"));
    let states = run.states().unwrap().len() as u64;
    assert_eq!(states, 3500);
    let size = std::fs::metadata(&file).unwrap().len();
    assert!(size < 8_000_000, "{size} bytes for 70 s");

    let out = ok(cdpr().arg("replay").arg(&file));
    let r: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(r["states"], states);
    assert_eq!(r["compared"], states);
    assert_eq!(r["identical"], states, "{r}");
    assert_eq!(r["max_diff_mps"], 0.0);
    // Another controller on the same states: its commands differ, and the replay says so.
    let out = ok(cdpr()
        .arg("replay")
        .arg(&file)
        .args(["--controller", "apf"]));
    let r: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(r["identical"].as_u64().unwrap() < states, "{r}");
    assert!(r["max_diff_mps"].as_f64().unwrap() > 0.0, "{r}");

    let fig = d.join("low.svg");
    ok(cdpr().arg("plot").arg(&file).arg("--out").arg(&fig));
    let svg = std::fs::read_to_string(&fig).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("low-obstacle"));
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_distributed_lockstep_recording_replays_to_the_bit() {
    let d = dir("distributed");
    let file = d.join("ls.mcap");
    let args = ["run", "scenarios/low-obstacle.toml", "--distributed"];
    ok(cdpr()
        .args(args)
        .args(["--clock", "lockstep", "--record"])
        .arg(&file));
    let run = RecordedRun::open(&file).unwrap();
    assert_eq!(run.info.mode, "distributed");
    assert!(run.complete);
    // Every process's messages are there, each once (the processes' flight logs, merged): the
    // sim's states (one per period of the 70 s), the coordinator's commands and telemetry,
    // the agents' applied velocities and status.
    assert_eq!(run.states().unwrap().len(), 3500);
    let counts = run.counts();
    let prefix = &run.info.prefix;
    for key in [
        "state",
        "base/1/cmd",
        "base/4/applied",
        "base/2/status",
        "telemetry/coordinator",
    ] {
        assert!(
            counts.get(&format!("{prefix}/{key}")).copied().unwrap_or(0) > 0,
            "{key}: {counts:?}"
        );
    }
    let out = ok(cdpr().arg("replay").arg(&file));
    let r: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(r["compared"].as_u64().unwrap() > 3000, "{r}");
    assert_eq!(r["identical"], r["compared"], "{r}");
    let _ = std::fs::remove_dir_all(&d);
}

/// A peer that publishes states on `prefix` at `hz` until `stop`; returns how many it put.
fn publisher(
    endpoint: String,
    prefix: String,
    hz: f64,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
) -> std::thread::JoinHandle<u64> {
    std::thread::spawn(move || {
        cdpr_net::block_on(async move {
            let net = cdpr_net::NetConfig {
                listen: vec![endpoint],
                prefix: prefix.clone(),
                gossip: false,
                ..Default::default()
            };
            let session = net.open().await.unwrap();
            let keys = Keys::new(&prefix).unwrap();
            let p = cdpr_net::publisher(&session, keys.state(), cdpr_net::Delivery::Latest)
                .await
                .unwrap();
            let mut seq = 0u64;
            let period = Duration::from_secs_f64(1.0 / hz);
            while !stop.load(std::sync::atomic::Ordering::SeqCst) {
                let t = seq as f64 * 0.02;
                let s = StateSnapshot {
                    schema: SCHEMA_VERSION,
                    seq,
                    t_s: t,
                    mp: DVec3::new(0.01 * t, 0.0, 0.26),
                    bases: nominal_bases(DVec2::new(0.01 * t, 0.0), 0.29),
                    obstacles: vec![],
                };
                p.put(s.to_json()).await.unwrap();
                seq += 1;
                tokio::time::sleep(period).await;
            }
            session.close().await.unwrap();
            seq
        })
        .unwrap()
    })
}

fn start_recorder(endpoint: &str, prefix: &str, file: &Path) -> std::process::Child {
    cdpr()
        .args(["record", "--connect", endpoint, "--prefix", prefix, "--out"])
        .arg(file)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap()
}

fn wait_for_size(file: &Path, bytes: u64) {
    let start = Instant::now();
    while std::fs::metadata(file).map_or(0, |m| m.len()) < bytes {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "{} never reached {bytes} bytes",
            file.display()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn the_recorder_finishes_its_file_on_ctrl_c_and_leaves_a_readable_one_when_killed() {
    let d = dir("recorder");
    let port = cdpr::launch::free_ports(1).unwrap()[0];
    let endpoint = cdpr::launch::loopback(port);
    let prefix = format!("cdpr/rec-test-{}", std::process::id());
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let pub_thread = publisher(endpoint.clone(), prefix.clone(), 500.0, stop.clone());
    std::thread::sleep(Duration::from_millis(500));

    // Ctrl-C: the file is finished, and holds every sample the recorder received.
    let file = d.join("interrupted.mcap");
    let rec = start_recorder(&endpoint, &prefix, &file);
    wait_for_size(&file, 300_000);
    unsafe { libc::kill(rec.id() as i32, libc::SIGINT) };
    let out = rec.wait_with_output().unwrap();
    assert!(out.status.success(), "{:?}", out.status);
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let run = RecordedRun::open(&file).unwrap();
    assert!(run.complete);
    let states = run.states().unwrap();
    assert!(states.len() > 100, "{} states", states.len());
    assert_eq!(report["received"], states.len() as u64, "{report}");
    // In order, none lost between the first and the last.
    for w in states.windows(2) {
        assert_eq!(w[1].seq, w[0].seq + 1);
    }
    // Publish times come from the publisher's Zenoh timestamps, no later than receipt.
    let raw = run
        .messages
        .iter()
        .find(|m| m.topic.ends_with("/state"))
        .unwrap();
    assert!(raw.publish_time_ns <= raw.log_time_ns && raw.publish_time_ns > 0);

    // SIGKILL mid-run: no footer, every complete chunk still readable.
    let file = d.join("killed.mcap");
    let mut rec = start_recorder(&endpoint, &prefix, &file);
    wait_for_size(&file, 600_000);
    rec.kill().unwrap();
    rec.wait().unwrap();
    let run = RecordedRun::open(&file).unwrap();
    assert!(!run.complete);
    let states = run.states().unwrap();
    assert!(states.len() > 100, "{} states", states.len());
    for w in states.windows(2) {
        assert_eq!(w[1].seq, w[0].seq + 1);
    }
    stop.store(true, std::sync::atomic::Ordering::SeqCst);
    assert!(pub_thread.join().unwrap() > 0);
    let _ = std::fs::remove_dir_all(&d);
}
