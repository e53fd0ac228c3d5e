//! A rogue peer on an insecure mesh (what `--secure` shuts out): joined to every process of a
//! real-time run, it floods every key the processes subscribe to with garbage (about 10 kHz), puts a
//! 10 MB payload on each, and adds 2,000 well-formed obstacles far away. The run must go on: no
//! process dies or hangs, every base stays within its limits and clear of contact, the sim
//! keeps at most its obstacle limit, memory stays bounded.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use cdpr::launch::{Fleet, Launch};
use cdpr_net::{Mode, NetConfig};
use cdpr_proto::msg::ObstacleState;
use glam::DVec3;

mod support;
use support::root;

/// Resident memory of a process, MB.
fn rss_mb(pid: u32) -> Option<f64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let kb: f64 = s
        .lines()
        .find(|l| l.starts_with("VmRSS:"))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()?;
    Some(kb / 1024.0)
}

#[test]
fn a_flood_of_garbage_huge_payloads_and_obstacles_leaves_the_run_going() {
    let dir = std::env::temp_dir().join(format!("cdpr-rogue-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let text = std::fs::read_to_string(root().join("scenarios/straight.toml")).unwrap();
    let scenario = dir.join("straight-short.toml");
    std::fs::write(
        &scenario,
        text.replace("duration_s = 60.0", "duration_s = 16.0"),
    )
    .unwrap();
    // SAFETY: set before this test starts any thread; the same value always.
    unsafe {
        std::env::set_var(
            "CDPR_BIN_DIR",
            Path::new(env!("CARGO_BIN_EXE_cdpr")).parent().unwrap(),
        );
    }
    let mut fleet = Fleet::start(&Launch::realtime(&scenario, "apf")).unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let sent = Arc::new(AtomicU64::new(0));
    let rogue = {
        let (stop, sent) = (stop.clone(), sent.clone());
        let net = NetConfig {
            mode: Mode::Peer,
            connect: fleet.endpoints.clone(),
            prefix: fleet.prefix.clone(),
            gossip: false,
            // Zenoh's default transport: it fragments the 10 MB payloads.
            low_latency: false,
            ..NetConfig::default()
        };
        std::thread::spawn(move || {
            let rt = tokio::runtime::Builder::new_multi_thread()
                .worker_threads(1)
                .enable_all()
                .build()
                .unwrap();
            rt.block_on(async move {
                let s = net.open().await.unwrap();
                let p = net.prefix.clone();
                let mut keys = vec![format!("{p}/state"), format!("{p}/telemetry/coordinator")];
                for id in 1..=4 {
                    for k in ["cmd", "applied", "status"] {
                        keys.push(format!("{p}/base/{id}/{k}"));
                    }
                }
                keys.push(format!("{p}/obstacle/7"));
                tokio::time::sleep(Duration::from_secs(2)).await;
                let huge = vec![b'['; 10 << 20];
                for k in &keys {
                    let _ = s.put(k, huge.clone()).await;
                }
                for i in 0..2000u32 {
                    let o = ObstacleState {
                        id: 100 + i,
                        p: DVec3::new(50.0 + i as f64, 50.0, 0.0),
                        diameter_m: 0.3,
                        height_m: 0.3,
                    };
                    let _ = s
                        .put(
                            format!("{p}/obstacle/{}", o.id),
                            serde_json::to_vec(&o).unwrap(),
                        )
                        .await;
                }
                let mut x = 0x9E37_79B9_7F4A_7C15u64;
                let mut k = 0usize;
                while !stop.load(Ordering::SeqCst) {
                    // Thirty garbage payloads per millisecond at most, each of 0..200
                    // pseudo-random bytes (the sleep's granularity and the puts' own cost set
                    // the rate reached: the test prints it).
                    for _ in 0..30 {
                        x ^= x << 13;
                        x ^= x >> 7;
                        x ^= x << 17;
                        let len = (x % 200) as usize;
                        let bytes: Vec<u8> = (0..len).map(|i| (x >> (i % 57)) as u8).collect();
                        let _ = s.put(&keys[k % keys.len()], bytes).await;
                        k += 1;
                        sent.fetch_add(1, Ordering::Relaxed);
                    }
                    tokio::time::sleep(Duration::from_millis(1)).await;
                }
                let _ = s.close().await;
            });
        })
    };
    // Watch memory while the run goes.
    let pids: Vec<(String, u32)> = fleet
        .procs
        .iter()
        .map(|p| (p.name.clone(), p.child.id()))
        .collect();
    let watcher = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            let mut peak: Vec<(String, f64)> = pids.iter().map(|(n, _)| (n.clone(), 0.0)).collect();
            while !stop.load(Ordering::SeqCst) {
                for (k, (_, pid)) in pids.iter().enumerate() {
                    if let Some(mb) = rss_mb(*pid) {
                        peak[k].1 = peak[k].1.max(mb);
                    }
                }
                std::thread::sleep(Duration::from_millis(200));
            }
            peak
        })
    };
    let started = Instant::now();
    let status = fleet.wait_for_sim();
    let run_s = started.elapsed().as_secs_f64();
    stop.store(true, Ordering::SeqCst);
    rogue.join().unwrap();
    let peak = watcher.join().unwrap();
    fleet.shutdown();
    let status = status.expect("a process died or the run failed under the flood");
    assert!(status.success(), "the sim failed: {status}");
    let json = std::fs::read_to_string(fleet.dir.join("summary.json")).unwrap();
    let summary: cdpr_sim::run::Summary = serde_json::from_str(&json).unwrap();
    let sent = sent.load(Ordering::SeqCst);
    eprintln!(
        "{sent} garbage payloads in {run_s:.1} s ({:.0} per second); peak RSS MB: {peak:?}; {json}",
        sent as f64 / run_s
    );
    assert!(
        sent as f64 / run_s > 2000.0,
        "the flood was only {sent} payloads"
    );
    assert_eq!(summary.total_collisions(), 0, "{json}");
    assert!(summary.max_base_speed_mps <= 0.2 + 1e-9, "{json}");
    // The run tracked its path (16 s along the straight line, nothing in the way).
    assert!(summary.tracking_rms_m < 0.02, "{json}");
    for (name, mb) in &peak {
        assert!(*mb < 400.0, "{name} peaked at {mb:.0} MB");
    }
    std::fs::remove_dir_all(&dir).ok();
}
