//! Security of the links (`--secure`): mutual TLS keeps out a peer without a certificate of the
//! lab's CA, and the access control keeps a peer with a certificate of the wrong role from
//! commanding a base. Every session here is a real Zenoh session with the configuration the
//! nodes use (`cdpr_net::NetConfig` with TLS files): the secure distributed run is six real
//! processes with a rogue peer beside them.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use cdpr::launch::{Fleet, Launch, free_ports};
use cdpr_net::{Mode, NetConfig};
use cdpr_proto::msg::{BaseCommand, BaseStatus, Message, SCHEMA_VERSION};
use glam::DVec2;

mod support;
use support::root;

fn certs(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("cdpr-sec-{}-{tag}", std::process::id()));
    cdpr::certs::write(&dir, &["127.0.0.1".parse().unwrap()]).unwrap();
    dir
}

fn tls(port: u16) -> String {
    format!("tls/127.0.0.1:{port}")
}

fn secure(
    dir: &Path,
    role: &str,
    prefix: &str,
    listen: Vec<String>,
    connect: Vec<String>,
) -> NetConfig {
    NetConfig {
        mode: Mode::Peer,
        listen,
        connect,
        prefix: prefix.into(),
        gossip: false,
        tls: Some(cdpr::certs::files(dir, role)),
        ..NetConfig::default()
    }
}

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

fn command(seq: u64) -> BaseCommand {
    BaseCommand {
        schema: SCHEMA_VERSION,
        base_id: 1,
        seq,
        stamp_s: cdpr_net::now_s(),
        valid_until_s: cdpr_net::now_s() + 0.04,
        v_mps: DVec2::new(0.2, 0.0),
        state_seq: seq,
        compute_us: 1.0,
        formation_speed_mps: 0.0,
    }
}

#[test]
fn a_peer_without_a_certificate_of_the_lab_cannot_join() {
    let lab = certs("lab");
    let other = certs("other");
    let port = free_ports(1).unwrap()[0];
    let prefix = "cdpr/sec-join";
    let rt = runtime();
    rt.block_on(async {
        let base = secure(&lab, "base-1", prefix, vec![tls(port)], vec![])
            .open()
            .await
            .unwrap();
        let got = Arc::new(AtomicU64::new(0));
        let g = got.clone();
        let _sub = cdpr_net::subscribe_with(&base, format!("{prefix}/base/1/cmd"), move |_| {
            g.fetch_add(1, Ordering::SeqCst);
        })
        .await
        .unwrap();
        // Plain TCP to the TLS port; TLS with the lab's CA but no certificate of its own; a
        // certificate of another CA with the coordinator's name.
        let plain = NetConfig {
            connect: vec![format!("tcp/127.0.0.1:{port}")],
            prefix: prefix.into(),
            gossip: false,
            ..NetConfig::default()
        };
        let mut no_cert = zenoh::Config::default();
        for (k, v) in [
            ("mode", "\"peer\"".to_string()),
            ("connect/endpoints", format!("[\"{}\"]", tls(port))),
            ("scouting/multicast/enabled", "false".into()),
            (
                "transport/link/tls/root_ca_certificate",
                format!("\"{}\"", lab.join("ca.pem").display()),
            ),
        ] {
            no_cert.insert_json5(k, &v).unwrap();
        }
        let impostor = secure(&other, "coordinator", prefix, vec![], vec![tls(port)]);
        let sessions = vec![
            ("plain TCP", plain.open().await.unwrap()),
            (
                "TLS without a certificate",
                zenoh::open(no_cert).await.unwrap(),
            ),
            ("another CA's coordinator", impostor.open().await.unwrap()),
        ];
        tokio::time::sleep(Duration::from_secs(2)).await;
        for (what, s) in &sessions {
            assert_eq!(cdpr_net::linked_peers(s).await, 0, "{what} joined");
            let p = cdpr_net::publisher(
                s,
                format!("{prefix}/base/1/cmd"),
                cdpr_net::Delivery::Latest,
            )
            .await
            .unwrap();
            for k in 0..20 {
                cdpr_net::put_now(&p, &command(k + 1)).unwrap();
            }
        }
        assert_eq!(
            cdpr_net::linked_peers(&base).await,
            0,
            "the base linked to an outsider"
        );
        tokio::time::sleep(Duration::from_millis(300)).await;
        assert_eq!(
            got.load(Ordering::SeqCst),
            0,
            "an outsider's command arrived"
        );
    });
    for d in [lab, other] {
        std::fs::remove_dir_all(d).ok();
    }
}

#[test]
fn only_the_coordinator_commands_a_base_and_only_base_n_reports_for_it() {
    let lab = certs("roles");
    let prefix = "cdpr/sec-roles";
    let port = free_ports(1).unwrap()[0];
    let rt = runtime();
    rt.block_on(async {
        let base = secure(&lab, "base-1", prefix, vec![tls(port)], vec![])
            .open()
            .await
            .unwrap();
        let cmds = Arc::new(std::sync::Mutex::new(Vec::<u64>::new()));
        let c = cmds.clone();
        let _sub = cdpr_net::subscribe_with(&base, format!("{prefix}/base/*/cmd"), move |s| {
            if let Ok(cmd) = BaseCommand::from_json(&s.payload().to_bytes()) {
                c.lock().unwrap().push(cmd.seq);
            }
        })
        .await
        .unwrap();
        let statuses = Arc::new(AtomicU64::new(0));
        let st = statuses.clone();
        let _status =
            cdpr_net::subscribe_with(&base, format!("{prefix}/base/*/status"), move |s| {
                if BaseStatus::from_json(&s.payload().to_bytes()).is_ok() {
                    st.fetch_add(1, Ordering::SeqCst);
                }
            })
            .await
            .unwrap();
        // Each role puts commands with its own range of sequence numbers.
        let roles = [
            ("coordinator", 1000),
            ("observer", 2000),
            ("perception", 3000),
            ("base-2", 4000),
        ];
        let mut sessions = Vec::new();
        for (role, _) in roles {
            sessions.push(
                secure(&lab, role, prefix, vec![], vec![tls(port)])
                    .open()
                    .await
                    .unwrap(),
            );
        }
        let deadline = Instant::now() + Duration::from_secs(10);
        while Instant::now() < deadline {
            let mut linked = 0;
            for s in &sessions {
                linked += cdpr_net::linked_peers(s).await;
            }
            if linked == sessions.len() {
                break;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        for ((_, seq0), s) in roles.iter().zip(&sessions) {
            assert_eq!(
                cdpr_net::linked_peers(s).await,
                1,
                "a lab certificate joins"
            );
            let p = cdpr_net::publisher(
                s,
                format!("{prefix}/base/1/cmd"),
                cdpr_net::Delivery::Latest,
            )
            .await
            .unwrap();
            let st = cdpr_net::publisher(
                s,
                format!("{prefix}/base/1/status"),
                cdpr_net::Delivery::Latest,
            )
            .await
            .unwrap();
            tokio::time::sleep(Duration::from_millis(300)).await;
            for k in 0..50 {
                cdpr_net::put_now(&p, &command(seq0 + k)).unwrap();
                let status = BaseStatus {
                    schema: SCHEMA_VERSION,
                    base_id: 1,
                    seq: k,
                    t_s: 0.0,
                    mode: cdpr_proto::msg::AgentMode::Running,
                    applied_v_mps: DVec2::ZERO,
                    last_cmd_seq: 0,
                    rejected: Default::default(),
                    stop_reason: None,
                };
                cdpr_net::put_now(&st, &status).unwrap();
            }
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
        let got = cmds.lock().unwrap().clone();
        assert_eq!(
            got.len(),
            50,
            "the coordinator's 50 commands, nobody else's: {got:?}"
        );
        assert!(got.iter().all(|s| (1000..1050).contains(s)), "{got:?}");
        // Nobody but base-1 may report for base 1 (base-2 tried, the others too).
        assert_eq!(statuses.load(Ordering::SeqCst), 0);
    });
    std::fs::remove_dir_all(lab).ok();
}

#[test]
fn a_secure_run_equals_the_plain_one_with_rogue_peers_commanding_beside_it() {
    let lab = certs("run");
    let scenario = root().join("scenarios/low-obstacle.toml");
    let run = |secure: Option<&Path>| {
        let mut fleet = Fleet::start(&Launch {
            clock: cdpr_net::Clock::Lockstep,
            secure,
            ..Launch::realtime(&scenario, "apf")
        })
        .unwrap();
        // In the secure run, an observer and a perception node join every process and command
        // every base, with sequence numbers far above the coordinator's, all along.
        let rogue = secure.map(|dir| {
            let endpoints = fleet.endpoints.clone();
            let prefix = fleet.prefix.clone();
            let dir = dir.to_path_buf();
            let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
            let stop2 = stop.clone();
            let sent = Arc::new(AtomicU64::new(0));
            let sent2 = sent.clone();
            // What the agents say they applied: the largest command sequence number of any
            // status, and the statuses heard.
            let applied = Arc::new((AtomicU64::new(0), AtomicU64::new(0)));
            let applied2 = applied.clone();
            let t = std::thread::spawn(move || {
                runtime().block_on(async move {
                    let mut pubs = Vec::new();
                    let mut sessions = Vec::new();
                    let mut subs = Vec::new();
                    for role in ["observer", "perception"] {
                        let s = secure_open(&dir, role, &prefix, endpoints.clone()).await;
                        let a = applied2.clone();
                        subs.push(
                            cdpr_net::subscribe_with(
                                &s,
                                format!("{prefix}/base/*/status"),
                                move |x| {
                                    if let Ok(st) = BaseStatus::from_json(&x.payload().to_bytes()) {
                                        a.0.fetch_max(st.last_cmd_seq, Ordering::SeqCst);
                                        a.1.fetch_add(1, Ordering::SeqCst);
                                    }
                                },
                            )
                            .await
                            .unwrap(),
                        );
                        for id in 1..=4 {
                            pubs.push(
                                cdpr_net::publisher(
                                    &s,
                                    format!("{prefix}/base/{id}/cmd"),
                                    cdpr_net::Delivery::Latest,
                                )
                                .await
                                .unwrap(),
                            );
                        }
                        sessions.push(s);
                    }
                    let mut seq = 1u64 << 40;
                    while !stop2.load(Ordering::SeqCst) {
                        for p in &pubs {
                            let _ = cdpr_net::put_now(
                                p,
                                &BaseCommand {
                                    seq,
                                    ..command(seq)
                                },
                            );
                            sent2.fetch_add(1, Ordering::Relaxed);
                        }
                        seq += 1;
                        // One command per base per control period, as the coordinator sends
                        // them (a flood is another test's: it may cost the loop messages).
                        tokio::time::sleep(Duration::from_millis(20)).await;
                    }
                    drop(subs);
                });
            });
            (stop, sent, applied, t)
        });
        let status = fleet.wait_for_sim().unwrap();
        assert!(status.success());
        fleet.shutdown();
        let sent = rogue.map(|(stop, sent, applied, t)| {
            stop.store(true, Ordering::SeqCst);
            t.join().unwrap();
            (
                sent.load(Ordering::SeqCst),
                applied.0.load(Ordering::SeqCst),
                applied.1.load(Ordering::SeqCst),
            )
        });
        let json = std::fs::read_to_string(fleet.dir.join("summary.json")).unwrap();
        let summary: cdpr_sim::run::Summary = serde_json::from_str(&json).unwrap();
        (summary, sent)
    };
    let (plain, _) = run(None);
    let (secured, rogue) = run(Some(&lab));
    let (sent, max_applied_seq, statuses) = rogue.unwrap();
    assert!(sent > 100, "the rogues sent {sent} commands");
    assert!(statuses > 100, "the rogues heard {statuses} statuses");
    // Every rogue command's sequence number is at least 2^40: no agent ever applied one.
    assert!(
        max_applied_seq < 1 << 40,
        "an agent applied command {max_applied_seq}"
    );
    // And the run is the plain run's, to the bit (lockstep; a rogue command taken would have
    // moved a base at 0.2 m/s, centimetres off). Before Zenoh's TLS link was patched
    // (vendor/zenoh-link-tls) a busy machine left records unsent and the secure run came out
    // up to 0.044 mm of RMS off.
    assert_eq!(
        secured.tracking_rms_m, plain.tracking_rms_m,
        "secure {secured:?}\nplain {plain:?}"
    );
    assert_eq!(secured.collisions, plain.collisions);
    assert!(secured.reached_goal);
    std::fs::remove_dir_all(lab).ok();
}

async fn secure_open(dir: &Path, role: &str, prefix: &str, connect: Vec<String>) -> zenoh::Session {
    secure(dir, role, prefix, vec![], connect)
        .open()
        .await
        .unwrap()
}
