//! Fuzzing on stable Rust: property tests of every decoder and of every input of the agent's
//! state machine, the coordinator and the sim, with random bytes and with valid payloads
//! mutated (bytes flipped, inserted, deleted; numbers replaced by extreme or non-finite ones;
//! cut short). The properties: nothing panics, every invalid payload is refused and counted,
//! a refused payload changes nothing else, and whatever is accepted is finite and in range.
//!
//! `CDPR_FUZZ_CASES` sets the cases per key (default 100,000 for the decoders and the agent;
//! the coordinator's full control cycle runs on a tenth of them).

use std::cell::{Cell, RefCell};

use cdpr_base_agent::{AgentConfig, AgentCore};
use cdpr_coordinator::Coordinator;
use cdpr_proto::keys::Role;
use cdpr_proto::msg::{
    AgentMode, AppliedVelocity, BaseCommand, BaseStatus, Message, ObstacleState, RejectCounts,
    SCHEMA_VERSION, StateSnapshot, StateStamp, Telemetry,
};
use cdpr_proto::scenario::Scenario;
use glam::{DVec2, DVec3};
use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};

fn cases(divide: u32) -> u32 {
    let n: u32 = std::env::var("CDPR_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(100_000);
    (n / divide).max(1)
}

fn runner(cases: u32) -> TestRunner {
    TestRunner::new(Config {
        cases,
        failure_persistence: None,
        ..Config::default()
    })
}

/// Numbers a hostile peer would put in a payload.
const EXTREME: [&str; 10] = [
    "1e999",
    "-1e999",
    "NaN",
    "null",
    "-0",
    "18446744073709551616",
    "-1",
    "1e-320",
    "\"0.1\"",
    "[]",
];

/// One mutation of a payload.
#[derive(Debug, Clone)]
enum Mutation {
    Flip(usize, u8),
    Insert(usize, u8),
    Delete(usize),
    Number(usize, usize),
    Truncate(usize),
}

fn apply(bytes: &[u8], mutations: &[Mutation]) -> Vec<u8> {
    let mut b = bytes.to_vec();
    for m in mutations {
        let n = b.len().max(1);
        match *m {
            Mutation::Flip(i, x) => {
                if let Some(c) = b.get_mut(i % n) {
                    *c ^= x.max(1);
                }
            }
            Mutation::Insert(i, x) => b.insert(i % (b.len() + 1), x),
            Mutation::Delete(i) => {
                if !b.is_empty() {
                    b.remove(i % b.len());
                }
            }
            Mutation::Number(k, e) => {
                // Replace the k-th number of the JSON with an extreme literal.
                let text = String::from_utf8_lossy(&b).into_owned();
                let starts: Vec<usize> = text
                    .char_indices()
                    .filter(|(i, c)| {
                        (c.is_ascii_digit() || *c == '-')
                            && (*i == 0 || !text.as_bytes()[i - 1].is_ascii_alphanumeric())
                    })
                    .map(|(i, _)| i)
                    .collect();
                if let Some(&s) = starts.get(k % starts.len().max(1)) {
                    let end = text[s..]
                        .find(|c: char| !(c.is_ascii_digit() || "-+.eE".contains(c)))
                        .map_or(text.len(), |e| s + e);
                    b = format!(
                        "{}{}{}",
                        &text[..s],
                        EXTREME[e % EXTREME.len()],
                        &text[end..]
                    )
                    .into_bytes();
                }
            }
            Mutation::Truncate(i) => b.truncate(i % n),
        }
    }
    b
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        (any::<usize>(), any::<u8>()).prop_map(|(i, x)| Mutation::Flip(i, x)),
        (any::<usize>(), any::<u8>()).prop_map(|(i, x)| Mutation::Insert(i, x)),
        any::<usize>().prop_map(Mutation::Delete),
        (any::<usize>(), any::<usize>()).prop_map(|(k, e)| Mutation::Number(k, e)),
        any::<usize>().prop_map(Mutation::Truncate),
    ]
}

/// Random bytes, or `valid` with one to four mutations.
fn payloads(valid: Vec<u8>) -> impl Strategy<Value = Vec<u8>> {
    prop_oneof![
        1 => proptest::collection::vec(any::<u8>(), 0..256),
        4 => proptest::collection::vec(mutation(), 1..5).prop_map(move |m| apply(&valid, &m)),
    ]
}

fn scenario() -> Scenario {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    Scenario::from_file(&root.join("scenarios/low-obstacle.toml")).unwrap()
}

fn snapshot() -> StateSnapshot {
    let world = cdpr_sim::World::from_scenario(&scenario()).unwrap();
    world.snapshot()
}

fn command(seq: u64) -> BaseCommand {
    BaseCommand {
        schema: SCHEMA_VERSION,
        base_id: 2,
        seq,
        stamp_s: 10.0,
        valid_until_s: 10.04,
        v_mps: DVec2::new(0.1, -0.05),
        state_seq: seq,
        compute_us: 250.0,
        formation_speed_mps: 0.1,
    }
}

/// Decodes `M` from random and mutated payloads: never panics; whatever decodes is finite and
/// re-encodes to an equal message.
fn decoder_holds<M: Message + PartialEq + std::fmt::Debug>(valid: &M) {
    let bytes = valid.to_json();
    let mut r = runner(cases(1));
    r.run(&payloads(bytes), |p| {
        if let Ok(m) = M::from_json(&p) {
            prop_assert!(m.check().is_ok());
            let again = M::from_json(&m.to_json()).ok();
            prop_assert_eq!(again.as_ref(), Some(&m));
        }
        Ok(())
    })
    .unwrap();
}

#[test]
fn every_decoder_refuses_garbage_without_panicking() {
    let state = snapshot();
    decoder_holds(&state);
    decoder_holds(&StateStamp {
        schema: SCHEMA_VERSION,
        seq: state.seq,
        t_s: state.t_s,
    });
    decoder_holds(&command(7));
    decoder_holds(&AppliedVelocity {
        schema: SCHEMA_VERSION,
        base_id: 3,
        state_seq: 9,
        cmd_seq: 8,
        cmd_state_seq: 8,
        v_mps: DVec2::new(0.02, 0.1),
        compute_us: 300.0,
        t_apply_s: 12.5,
    });
    decoder_holds(&BaseStatus {
        schema: SCHEMA_VERSION,
        base_id: 1,
        seq: 4,
        t_s: 3.0,
        mode: AgentMode::Running,
        applied_v_mps: DVec2::new(0.1, 0.0),
        last_cmd_seq: 77,
        rejected: RejectCounts::default(),
        stop_reason: None,
    });
    let telemetry = Telemetry {
        schema: SCHEMA_VERSION,
        state_seq: 1,
        t_s: 0.02,
        target: DVec3::new(0.1, 0.0, 0.5),
        alpha: 0.3,
        v_ttc_mps: [DVec2::new(0.05, 0.0); 4],
        v_oac_mps: [DVec2::ZERO; 4],
        commands_mps: [DVec2::new(0.05, 0.0); 4],
        shield_correction_mps: [DVec2::ZERO; 4],
        shield: "pass".into(),
        ttc_status: "solved".into(),
        holding: None,
        recovery: false,
        escape: false,
        cycle_us: 800.0,
    };
    // Telemetry carries no limits of its own: only that it decodes or is refused.
    let mut r = runner(cases(1));
    r.run(&payloads(telemetry.to_json()), |p| {
        let _ = Telemetry::from_json(&p);
        Ok(())
    })
    .unwrap();
    // An obstacle from the network, as the sim takes it: decoded, then checked.
    let obstacle = ObstacleState {
        id: 3,
        p: DVec3::new(1.0, 0.2, 0.0),
        diameter_m: 0.2,
        height_m: 0.3,
    };
    let mut r = runner(cases(1));
    r.run(&payloads(serde_json::to_vec(&obstacle).unwrap()), |p| {
        if let Ok(o) = serde_json::from_slice::<ObstacleState>(&p)
            && o.check().is_ok()
        {
            prop_assert!(o.p.is_finite() && o.diameter_m > 0.0 && o.height_m > 0.0);
        }
        Ok(())
    })
    .unwrap();
}

#[test]
fn an_agent_counts_every_refused_command_and_moves_on_none() {
    let mut agent = AgentCore::new(2, AgentConfig::default(), Role::all());
    for r in Role::all() {
        agent.on_peer(r, true);
    }
    let agent = RefCell::new(agent);
    let valid = command(1).to_json();
    let refused = Cell::new(0u64);
    let mut r = runner(cases(1));
    r.run(&payloads(valid), |p| {
        let mut a = agent.borrow_mut();
        let before = (a.applied(), a.command().copied(), a.mode());
        let t = 10.001;
        match a.on_command_bytes(&p, t) {
            Err(_) => {
                refused.set(refused.get() + 1);
                let r = a.rejected();
                let counted = r.malformed + r.invalid + r.stale + r.out_of_order + r.future;
                prop_assert_eq!(counted, refused.get());
                prop_assert_eq!((a.applied(), a.command().copied(), a.mode()), before);
            }
            Ok(()) => {
                // A mutation that is still a valid command for this base: it is one.
                let c = *a.command().unwrap();
                prop_assert!(c.v_mps.is_finite() && c.v_mps.length() <= 0.2 + 1e-9);
                prop_assert!(c.valid_until_s >= 10.001 && c.stamp_s <= 10.001 + 0.005);
            }
        }
        Ok(())
    })
    .unwrap();
    // Garbage alone never moves a base: a fresh agent fed only refused payloads stays at rest.
    let mut quiet = AgentCore::new(2, AgentConfig::default(), Role::all());
    for r in Role::all() {
        quiet.on_peer(r, true);
    }
    let quiet = RefCell::new(quiet);
    let mut r = runner(cases(1));
    r.run(&proptest::collection::vec(any::<u8>(), 0..256), |p| {
        let mut quiet = quiet.borrow_mut();
        let _ = quiet.on_command_bytes(&p, 10.0);
        quiet.on_state();
        prop_assert_eq!(quiet.tick(10.0, 0.02), DVec2::ZERO);
        Ok(())
    })
    .unwrap();
}

#[test]
fn the_coordinator_answers_any_valid_state_with_finite_commands_within_the_limit() {
    let scenario = scenario();
    let avoidance = cdpr_closed_loop::avoidance(cdpr_coordinator::ControllerKind::Apf, &scenario);
    let coord = RefCell::new(Coordinator::for_scenario_with(&scenario, avoidance));
    let v_max = scenario.params.robot.v_max_mps;
    let valid = snapshot().to_json();
    let answered = Cell::new(0u64);
    let mut r = runner(cases(10));
    r.run(&payloads(valid), |p| {
        if let Ok(snap) = StateSnapshot::from_json(&p) {
            let out = coord.borrow_mut().cycle(&snap);
            answered.set(answered.get() + 1);
            for v in out.commands {
                prop_assert!(v.is_finite(), "{v:?} from {snap:?}");
                prop_assert!(v.length() <= v_max + 1e-9, "{v:?}");
            }
        }
        Ok(())
    })
    .unwrap();
    assert!(
        answered.get() > 0,
        "no mutation decoded: the mutations are too coarse"
    );
    // States that decode but no motion capture would send: bases and MP anywhere, up to a
    // dozen obstacles of any size, anywhere, including on top of the robot.
    let coord = RefCell::new(Coordinator::for_scenario_with(
        &scenario,
        cdpr_closed_loop::avoidance(cdpr_coordinator::ControllerKind::Apf, &scenario),
    ));
    let xyz = |r: f64| (-r..r, -r..r, 0.0..r).prop_map(|(x, y, z)| DVec3::new(x, y, z));
    let obstacle =
        (any::<u32>(), xyz(5.0), 1e-3..3.0, 1e-3..3.0).prop_map(|(id, p, d, h)| ObstacleState {
            id: id % 16,
            p: DVec3::new(p.x, p.y, 0.0),
            diameter_m: d,
            height_m: h,
        });
    let states = (
        any::<u64>(),
        0.0..1e4,
        xyz(5.0),
        proptest::array::uniform4(xyz(5.0)),
        proptest::collection::vec(obstacle, 0..12),
    )
        .prop_map(|(seq, t_s, mp, bases, obstacles)| StateSnapshot {
            schema: SCHEMA_VERSION,
            seq,
            t_s,
            mp,
            bases: bases.map(|b| DVec3::new(b.x, b.y, 0.0)),
            obstacles,
        });
    let mut r = runner(cases(100));
    r.run(&states, |snap| {
        prop_assert!(snap.check().is_ok());
        let out = coord.borrow_mut().cycle(&snap);
        for v in out.commands {
            prop_assert!(v.is_finite() && v.length() <= v_max + 1e-9, "{v:?}");
        }
        Ok(())
    })
    .unwrap();
    eprintln!("{} mutated states decoded and answered", answered.get());
}
