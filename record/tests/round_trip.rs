//! A recording written and read back: every channel, the payloads as they travelled, the
//! publish and receive times, the metadata; a file cut short as a killed recorder leaves it;
//! and the live view as a client of the Foxglove WebSocket protocol sees it.

use std::collections::BTreeMap;

use cdpr_proto::frames::nominal_bases;
use cdpr_proto::keys::Keys;
use cdpr_proto::msg::{
    AgentMode, BaseCommand, BaseStatus, Message, ObstacleState, RejectCounts, SCHEMA_VERSION,
    StateSnapshot, Telemetry,
};
use cdpr_record::{LiveView, RecordedRun, Recording, RunInfo, topics};
use glam::{DVec2, DVec3};

const PREFIX: &str = "cdpr/test-rec";

fn info() -> RunInfo {
    RunInfo {
        prefix: PREFIX.into(),
        mode: "test".into(),
        controller: Some("sac".into()),
        model: None,
        shield: Some(true),
        clock: Some("lockstep".into()),
        scenario_toml: Some(
            std::fs::read_to_string(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/../scenarios/low-obstacle.toml"
            ))
            .unwrap(),
        ),
    }
}

fn state(seq: u64) -> StateSnapshot {
    let t = seq as f64 * 0.02;
    StateSnapshot {
        schema: SCHEMA_VERSION,
        seq,
        t_s: t,
        mp: DVec3::new(0.06 * t, 0.0, 0.26),
        bases: nominal_bases(DVec2::new(0.06 * t, 0.0), 0.29),
        obstacles: vec![ObstacleState {
            id: 3,
            p: DVec3::new(1.2, 0.1, 0.0),
            diameter_m: 0.3,
            height_m: 0.3,
        }],
    }
}

fn command(seq: u64, base_id: u8) -> BaseCommand {
    BaseCommand {
        schema: SCHEMA_VERSION,
        base_id,
        seq,
        stamp_s: seq as f64 * 0.02,
        valid_until_s: seq as f64 * 0.02 + 0.04,
        v_mps: DVec2::new(0.06, 0.001 * base_id as f64),
        state_seq: seq,
        compute_us: 800.0,
        formation_speed_mps: 0.06,
    }
}

fn telemetry(seq: u64) -> Telemetry {
    Telemetry {
        schema: SCHEMA_VERSION,
        state_seq: seq,
        t_s: seq as f64 * 0.02,
        target: DVec3::new(0.06 * seq as f64 * 0.02, 0.0, 0.26),
        alpha: 0.25,
        v_ttc_mps: [DVec2::new(0.06, 0.0); 4],
        v_oac_mps: [DVec2::new(0.0, 0.1); 4],
        commands_mps: [DVec2::new(0.05, 0.02); 4],
        shield_correction_mps: [DVec2::ZERO; 4],
        shield: "pass".into(),
        ttc_status: "solved".into(),
        holding: None,
        recovery: false,
        escape: false,
        cycle_us: 900.0,
    }
}

fn status(base_id: u8, t_s: f64) -> BaseStatus {
    BaseStatus {
        schema: SCHEMA_VERSION,
        base_id,
        seq: 1,
        t_s,
        mode: AgentMode::Running,
        applied_v_mps: DVec2::new(0.06, 0.0),
        last_cmd_seq: 1,
        rejected: RejectCounts::default(),
        stop_reason: None,
    }
}

/// Writes `n` periods of one CDPR's traffic; returns what was written, per key, in order.
fn write_periods(rec: &mut Recording, n: u64) -> BTreeMap<String, Vec<(Vec<u8>, u64, u64)>> {
    let keys = Keys::new(PREFIX).unwrap();
    let mut sent: BTreeMap<String, Vec<(Vec<u8>, u64, u64)>> = BTreeMap::new();
    let mut put =
        |rec: &mut Recording, key: String, payload: Vec<u8>, publish: u64, receive: u64| {
            rec.message(&key, &payload, publish, receive).unwrap();
            sent.entry(key)
                .or_default()
                .push((payload, publish, receive));
        };
    for seq in 0..n {
        let ns = 1_000_000_000 + seq * 20_000_000;
        put(rec, keys.state(), state(seq).to_json(), ns - 300_000, ns);
        for id in 1..=4 {
            put(
                rec,
                keys.command(id),
                command(seq, id).to_json(),
                ns + 1_000_000,
                ns + 1_200_000,
            );
        }
        put(
            rec,
            keys.telemetry(),
            telemetry(seq).to_json(),
            ns + 1_000_000,
            ns + 1_300_000,
        );
        if seq % 5 == 0 {
            for id in 1..=4 {
                put(
                    rec,
                    keys.status(id),
                    status(id, seq as f64 * 0.02).to_json(),
                    ns,
                    ns + 2_000_000,
                );
            }
        }
    }
    // A payload that is not a message of the protocol is kept as it came.
    put(rec, keys.status(2), b"not json".to_vec(), 5, 6);
    sent
}

#[test]
fn every_channel_reads_back_as_it_was_written() {
    let dir = tempdir();
    let path = dir.join("run.mcap");
    let mut rec = Recording::new(&info(), Some(&path), None).unwrap();
    let sent = write_periods(&mut rec, 200);
    let stats = rec.finish(Some("{\"reached_goal\":true}")).unwrap();
    assert_eq!(stats.total(), 200 * 6 + 40 * 4 + 1);
    assert_eq!(stats.messages["BaseStatus"], 40 * 4 + 1);
    assert_eq!(stats.undecodable, 1);
    // Per state: scene, frames, clearance; per telemetry: control; per status: agents.
    assert_eq!(stats.derived, 200 * 3 + 200 + 40 * 4);
    assert!(stats.bytes > 0);

    let run = RecordedRun::open(&path).unwrap();
    assert!(run.complete);
    assert_eq!(run.info, info());
    assert_eq!(run.summary_json.as_deref(), Some("{\"reached_goal\":true}"));
    // Raw channels: the same payloads, times and order as written.
    for (key, msgs) in &sent {
        let got: Vec<(Vec<u8>, u64, u64)> = run
            .messages
            .iter()
            .filter(|m| &m.topic == key)
            .map(|m| (m.data.clone(), m.publish_time_ns, m.log_time_ns))
            .collect();
        assert_eq!(&got, msgs, "{key}");
        let m = run.messages.iter().find(|m| &m.topic == key).unwrap();
        assert_eq!(m.encoding, "json");
    }
    let counts = run.counts();
    for topic in topics::DERIVED {
        assert!(
            counts.get(topic).copied().unwrap_or(0) > 0,
            "{topic}: {counts:?}"
        );
    }
    let scene = run
        .messages
        .iter()
        .find(|m| m.topic == topics::SCENE)
        .unwrap();
    assert_eq!(scene.schema_name.as_deref(), Some("foxglove.SceneUpdate"));
    assert_eq!(scene.encoding, "protobuf");
    let control = run
        .messages
        .iter()
        .find(|m| m.topic == topics::CONTROL)
        .unwrap();
    let v: serde_json::Value = serde_json::from_slice(&control.data).unwrap();
    assert_eq!(v["alpha"], 0.25);
    let clearance = run
        .messages
        .iter()
        .find(|m| m.topic == topics::CLEARANCE)
        .unwrap();
    let v: serde_json::Value = serde_json::from_slice(&clearance.data).unwrap();
    assert!(v["mb_obstacle"].as_f64().unwrap() > 0.0, "{v}");
    // Decoded back into the protocol's types.
    assert_eq!(
        run.states().unwrap(),
        (0..200).map(state).collect::<Vec<_>>()
    );
    assert_eq!(run.commands().unwrap().len(), 800);
    assert_eq!(run.telemetry().unwrap()[7], telemetry(7));
}

#[test]
fn a_file_cut_short_reads_up_to_its_last_complete_chunk() {
    let dir = tempdir();
    let path = dir.join("run.mcap");
    let mut rec = Recording::new(&info(), Some(&path), None).unwrap();
    // About 2.5 MB of messages before compression: several chunks.
    write_periods(&mut rec, 1500);
    rec.finish(None).unwrap();
    let full = std::fs::read(&path).unwrap();
    let whole = RecordedRun::from_bytes(&full).unwrap();
    // A killed recorder: no summary, no footer, its last chunk cut in the middle.
    let cut = &full[..full.len() * 2 / 3];
    let run = RecordedRun::from_bytes(cut).unwrap();
    assert!(!run.complete);
    assert_eq!(run.info, info());
    let states = run.states().unwrap();
    assert!(
        states.len() > 500 && states.len() < 1500,
        "{} of 1500 states",
        states.len()
    );
    // What was read is what was written, in order.
    assert_eq!(states, whole.states().unwrap()[..states.len()]);
    // A file that is not MCAP, or an MCAP file of another system, is refused with a reason.
    assert!(RecordedRun::from_bytes(b"hello").is_err());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_websocket_client_sees_the_live_scene() {
    use futures_util::{SinkExt, StreamExt};
    use tokio_tungstenite::tungstenite::{Message as Ws, client::IntoClientRequest};

    let live = tokio::task::spawn_blocking(|| LiveView::start("127.0.0.1", 0))
        .await
        .unwrap()
        .unwrap();
    let port = live.port();
    let rec = std::sync::Arc::new(std::sync::Mutex::new(
        Recording::new(&info(), None, Some(live)).unwrap(),
    ));
    // A client written from the protocol's documentation: advertise, subscribe, message data.
    let mut req = format!("ws://127.0.0.1:{port}")
        .into_client_request()
        .unwrap();
    req.headers_mut()
        .insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
    let (mut ws, _) = tokio_tungstenite::connect_async(req).await.unwrap();
    // The server greets first (serverInfo); the robot starts moving once the client is in.
    let hello = ws.next().await.unwrap().unwrap();
    assert!(hello.to_text().unwrap().contains("serverInfo"), "{hello:?}");
    // The robot moves: a state every 20 ms, from another thread.
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let writer = {
        let (rec, stop) = (rec.clone(), stop.clone());
        std::thread::spawn(move || {
            let keys = Keys::new(PREFIX).unwrap();
            let mut seq = 0;
            while !stop.load(std::sync::atomic::Ordering::SeqCst) {
                let ns = 1_000_000_000 + seq * 20_000_000;
                rec.lock()
                    .unwrap()
                    .message(&keys.state(), &state(seq).to_json(), ns, ns)
                    .unwrap();
                seq += 1;
                std::thread::sleep(std::time::Duration::from_millis(20));
            }
        })
    };
    // Subscription 1 to channel `id`.
    let subscribe = |id: u64| {
        let sub = serde_json::json!({
            "op": "subscribe",
            "subscriptions": [{ "id": 1, "channelId": id }],
        });
        Ws::Text(sub.to_string().into())
    };
    let mut scene_channel = None;
    let mut got_scene = None;
    let deadline = tokio::time::Instant::now() + std::time::Duration::from_secs(20);
    while got_scene.is_none() {
        let msg = tokio::time::timeout_at(deadline, ws.next())
            .await
            .expect("no scene within 20 s")
            .unwrap()
            .unwrap();
        match msg {
            Ws::Text(text) => {
                let v: serde_json::Value = serde_json::from_str(&text).unwrap();
                // The Foxglove SDK's server (0.30.3, `ConnectedClient::advertise_channels`)
                // sends an advertisement before it records the channel as advertised: a
                // subscription sent at once may come back "Unknown channel ID" (about one run
                // in four with the other tests of this file beside it). A client asks again.
                if let Some(id) = scene_channel
                    && v["op"] == "status"
                    && v["message"] == format!("Unknown channel ID: {id}")
                {
                    tokio::time::sleep(std::time::Duration::from_millis(20)).await;
                    ws.send(subscribe(id)).await.unwrap();
                }
                if v["op"] == "advertise" {
                    for ch in v["channels"].as_array().unwrap() {
                        if ch["topic"] == topics::SCENE && scene_channel.is_none() {
                            assert_eq!(ch["schemaName"], "foxglove.SceneUpdate");
                            let id = ch["id"].as_u64().unwrap();
                            scene_channel = Some(id);
                            ws.send(subscribe(id)).await.unwrap();
                        }
                    }
                }
            }
            // Opcode 1, message data: subscription id (u32), timestamp (u64), payload.
            Ws::Binary(b) if b[0] == 1 && u32::from_le_bytes(b[1..5].try_into().unwrap()) == 1 => {
                got_scene = Some(b[13..].to_vec());
            }
            _ => {}
        }
    }
    stop.store(true, std::sync::atomic::Ordering::SeqCst);
    writer.join().unwrap();
    // The payload is a SceneUpdate with the four bases and the obstacle.
    use foxglove::Decode;
    let scene = foxglove::messages::SceneUpdate::decode(got_scene.unwrap().as_slice()).unwrap();
    let bases = scene.entities.iter().find(|e| e.id == "bases").unwrap();
    assert_eq!(bases.cubes.len(), 4);
    let obstacles = scene.entities.iter().find(|e| e.id == "obstacles").unwrap();
    assert_eq!(obstacles.cylinders.len(), 1);
    drop(rec);
}

fn tempdir() -> std::path::PathBuf {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .subsec_nanos();
    let d = std::env::temp_dir().join(format!("cdpr-record-test-{}-{nanos}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}
