//! The agent's state machine, driven directly.

use super::*;
use cdpr_proto::keys::Role;

const DT: f64 = 0.02;

fn agent() -> AgentCore {
    let mut a = AgentCore::new(2, AgentConfig::default(), Role::all());
    for r in Role::all() {
        a.on_peer(r, true);
    }
    a
}

fn cmd(seq: u64, t: f64, v: DVec2) -> BaseCommand {
    BaseCommand {
        schema: SCHEMA_VERSION,
        base_id: 2,
        seq,
        stamp_s: t,
        valid_until_s: t + 0.1,
        v_mps: v,
        state_seq: seq,
        compute_us: 100.0,
        formation_speed_mps: v.length(),
    }
}

/// Runs the agent for `n` periods from `t0`, with fresh state and commands of velocity `v`.
fn drive(a: &mut AgentCore, t0: f64, n: u64, v: DVec2, seq0: u64) -> f64 {
    let mut t = t0;
    for k in 0..n {
        a.on_state();
        a.on_command(cmd(seq0 + k, t, v), t).unwrap();
        a.tick(t, DT);
        t += DT;
    }
    t
}

#[test]
fn follows_valid_commands_with_the_acceleration_limit() {
    let mut a = agent();
    assert_eq!(a.mode(), AgentMode::Idle);
    let v = DVec2::new(0.15, 0.0);
    a.on_state();
    a.on_command(cmd(1, 0.0, v), 0.0).unwrap();
    // 1 m/s^2 over 20 ms: 0.02 m/s per period.
    assert!((a.tick(0.0, DT) - DVec2::new(0.02, 0.0)).length() < 1e-12);
    assert_eq!(a.mode(), AgentMode::Running);
    drive(&mut a, DT, 20, v, 2);
    assert!((a.applied() - v).length() < 1e-12);
}

#[test]
fn refuses_bad_commands_and_counts_them() {
    let mut a = agent();
    a.on_state();
    a.on_command(cmd(5, 1.0, DVec2::new(0.1, 0.0)), 1.0)
        .unwrap();
    // Replayed and older.
    assert!(matches!(
        a.on_command(cmd(5, 1.0, DVec2::ZERO), 1.0),
        Err(Rejection::OutOfOrder { .. })
    ));
    assert!(matches!(
        a.on_command(cmd(4, 1.0, DVec2::ZERO), 1.0),
        Err(Rejection::OutOfOrder { .. })
    ));
    // Stale: made at 0.5, valid until 0.6, arriving at 1.0.
    assert!(matches!(
        a.on_command(cmd(6, 0.5, DVec2::ZERO), 1.0),
        Err(Rejection::Stale { .. })
    ));
    // Too fast, non-finite, other base.
    assert!(matches!(
        a.on_command(cmd(7, 1.0, DVec2::new(0.3, 0.0)), 1.0),
        Err(Rejection::Invalid(_))
    ));
    assert!(matches!(
        a.on_command(cmd(8, 1.0, DVec2::new(f64::NAN, 0.0)), 1.0),
        Err(Rejection::Invalid(_))
    ));
    let mut other = cmd(9, 1.0, DVec2::ZERO);
    other.base_id = 3;
    assert!(matches!(
        a.on_command(other, 1.0),
        Err(Rejection::Invalid(_))
    ));
    // Garbage bytes and another schema.
    assert!(matches!(
        a.on_command_bytes(b"\x00\xffgarbage", 1.0),
        Err(Rejection::Malformed(_))
    ));
    let mut v2 = cmd(10, 1.0, DVec2::ZERO);
    v2.schema = 2;
    assert!(matches!(
        a.on_command_bytes(&v2.to_json(), 1.0),
        Err(Rejection::Malformed(_))
    ));
    let r = a.rejected();
    assert_eq!(
        (r.out_of_order, r.stale, r.invalid, r.malformed),
        (2, 1, 3, 2)
    );
    // The valid command is still the one followed.
    assert_eq!(a.command().unwrap().seq, 5);
}

#[test]
fn an_agent_fed_only_garbage_keeps_still() {
    let mut a = agent();
    let mut t = 0.0;
    for k in 0..100 {
        a.on_state();
        let _ = a.on_command_bytes(b"{\"v_mps\": [1, 1]}", t);
        let _ = a.on_command(cmd(k + 1, t - 1.0, DVec2::new(0.2, 0.0)), t); // all stale
        assert_eq!(a.tick(t, DT), DVec2::ZERO);
        t += DT;
    }
    assert_eq!(a.mode(), AgentMode::Idle);
}

fn stops_within_bound(
    mut a: AgentCore,
    lose: impl FnOnce(&mut AgentCore),
    keep_state: bool,
    keep_cmds: bool,
) -> StopReason {
    let v = DVec2::new(0.2, 0.0);
    let mut t = drive(&mut a, 0.0, 50, v, 1);
    lose(&mut a);
    let lost_at = t;
    let mut seq = 1000;
    // The snapshot the commands are computed from: it moves on only while the state does.
    let mut state_seq = 1000;
    while a.applied() != DVec2::ZERO {
        if keep_state {
            a.on_state();
            state_seq += 1;
        }
        if keep_cmds {
            let _ = a.on_command(
                BaseCommand {
                    state_seq,
                    ..cmd(seq, t, v)
                },
                t,
            );
            seq += 1;
        }
        a.tick(t, DT);
        t += DT;
        assert!(t - lost_at < 1.0, "never stopped");
    }
    let bound = AgentConfig::default().worst_stop_time_s() + 2.0 * DT;
    assert!(
        t - lost_at <= bound,
        "stopped after {} s > {bound} s",
        t - lost_at
    );
    assert!(matches!(a.mode(), AgentMode::Stopped));
    a.stop_reason().cloned().unwrap()
}

#[test]
fn stops_on_its_own_when_anything_is_lost() {
    // Command stream lapses (state still fresh).
    assert_eq!(
        stops_within_bound(agent(), |_| {}, true, false),
        StopReason::CommandLapsed
    );
    // State goes stale (commands still arriving, all computed from the last snapshot).
    assert_eq!(
        stops_within_bound(agent(), |_| {}, false, true),
        StopReason::StateStale
    );
    // Another base vanishes: stop at once although commands and state keep coming.
    assert_eq!(
        stops_within_bound(agent(), |a| a.on_peer(Role::Base(4), false), true, true),
        StopReason::PeerLost(Role::Base(4))
    );
    assert_eq!(
        stops_within_bound(agent(), |a| a.on_peer(Role::Coordinator, false), true, true),
        StopReason::PeerLost(Role::Coordinator)
    );
    assert_eq!(
        stops_within_bound(agent(), AgentCore::shutdown, true, true),
        StopReason::Shutdown
    );
}

#[test]
fn commands_from_newer_snapshots_keep_the_state_fresh_without_a_state_subscription() {
    // The real-time agent does not subscribe to the state: each command names its snapshot.
    let mut a = agent();
    let v = DVec2::new(0.1, 0.0);
    let mut t = 0.0;
    for k in 1..=50 {
        a.on_command(cmd(k, t, v), t).unwrap();
        a.tick(t, DT);
        t += DT;
    }
    assert_eq!(a.mode(), AgentMode::Running);
    assert!((a.applied() - v).length() < 1e-12);
    // The coordinator goes on commanding from snapshot 50 (its state input froze): stale.
    let frozen_at = t;
    for k in 51.. {
        if a.mode() == AgentMode::Stopped {
            break;
        }
        assert!(t - frozen_at < 1.0, "never stopped");
        a.on_command(
            BaseCommand {
                state_seq: 50,
                ..cmd(k, t, v)
            },
            t,
        )
        .unwrap();
        a.tick(t, DT);
        t += DT;
    }
    assert_eq!(a.mode(), AgentMode::Stopped);
    assert_eq!(a.stop_reason(), Some(&StopReason::StateStale));
    assert!(t - frozen_at <= AgentConfig::default().worst_stop_time_s() + 2.0 * DT);
}

#[test]
fn resumes_only_with_everything_back_and_a_fresh_command() {
    let mut a = agent();
    let v = DVec2::new(0.1, 0.0);
    let mut t = drive(&mut a, 0.0, 20, v, 1);
    a.on_peer(Role::Sim, false);
    for _ in 0..20 {
        a.on_state();
        let _ = a.on_command(cmd(100 + (t * 1000.0) as u64, t, v), t);
        a.tick(t, DT);
        t += DT;
    }
    assert_eq!(a.mode(), AgentMode::Stopped);
    assert_eq!(a.applied(), DVec2::ZERO);
    a.on_peer(Role::Sim, true);
    t = drive(&mut a, t, 10, v, 10_000);
    assert_eq!(a.mode(), AgentMode::Running);
    assert!(a.applied().x > 0.0);
    let s = a.status(t);
    assert_eq!(s.base_id, 2);
    assert!(s.stop_reason.is_none());
}

#[test]
fn a_shutdown_before_any_command_ends_at_rest_at_once() {
    // Started without its peers, the agent idles; SIGTERM must still end it.
    let mut a = AgentCore::new(2, AgentConfig::default(), Role::all());
    assert_eq!(a.tick(0.0, DT), DVec2::ZERO);
    assert_eq!(a.mode(), AgentMode::Idle);
    a.shutdown();
    assert_eq!(a.tick(DT, DT), DVec2::ZERO);
    assert_eq!(a.mode(), AgentMode::Stopped);
    assert_eq!(a.stop_reason(), Some(&StopReason::Shutdown));
}

#[test]
fn a_clock_behind_or_ahead_never_applies_a_command_past_its_validity() {
    let v = DVec2::new(0.1, 0.0);
    // Made at t = 10 s (coordinator's clock), valid for 40 ms, received 1 ms later.
    let c = |seq| BaseCommand {
        valid_until_s: 10.04,
        ..cmd(seq, 10.0, v)
    };
    let arrival = 10.001;
    for (skew_s, expect) in [(0.0, None), (-0.1, Some("future")), (0.1, Some("stale"))] {
        let mut a = agent();
        let r = a.on_command(c(1), arrival + skew_s);
        let got = match r {
            Ok(()) => None,
            Err(Rejection::Future { .. }) => Some("future"),
            Err(Rejection::Stale { .. }) => Some("stale"),
            Err(e) => panic!("{e}"),
        };
        assert_eq!(got, expect, "skew {skew_s}");
        let counts = a.rejected();
        assert_eq!(counts.future, (expect == Some("future")) as u64);
        assert_eq!(counts.stale, (expect == Some("stale")) as u64);
        if expect.is_some() {
            a.on_state();
            assert_eq!(a.tick(arrival + skew_s, DT), DVec2::ZERO, "skew {skew_s}");
        }
    }
}

#[test]
fn a_restarted_coordinator_starts_a_new_command_sequence() {
    let mut a = agent();
    let v = DVec2::new(0.1, 0.0);
    let t = drive(&mut a, 0.0, 10, v, 500);
    // The coordinator dies: its token goes; the agent brakes to rest.
    a.on_peer(Role::Coordinator, false);
    let mut t = t;
    while a.mode() != AgentMode::Stopped {
        a.tick(t, DT);
        t += DT;
    }
    // A new coordinator process counts from 1: refused while the old sequence holds ...
    assert!(matches!(
        a.on_command(cmd(1, t, v), t),
        Err(Rejection::OutOfOrder { .. })
    ));
    // ... accepted once its token says it is a new coordinator.
    a.on_peer(Role::Coordinator, true);
    a.on_state();
    a.on_command(cmd(1, t, v), t).unwrap();
    a.tick(t, DT);
    assert_eq!(a.mode(), AgentMode::Running);
}

/// Four agents at different speeds, commanded in the same periods, whose coordinator goes
/// silent (or whose commands go to zero): each brakes in proportion to its speed, and all four
/// come to rest in the same period, when the fastest does at the full deceleration.
#[test]
fn four_bases_at_different_speeds_come_to_rest_together() {
    let speeds = [0.2, 0.12, 0.05, 0.0];
    let dirs = [
        DVec2::X,
        DVec2::new(0.6, 0.8),
        DVec2::NEG_Y,
        DVec2::new(-1.0, 0.0),
    ];
    for zero_commands in [false, true] {
        let mut agents: Vec<AgentCore> = (1..=4u8)
            .map(|id| {
                let mut a = AgentCore::new(id, AgentConfig::default(), Role::all());
                for r in Role::all() {
                    a.on_peer(r, true);
                }
                a
            })
            .collect();
        let command = |id: usize, seq: u64, t: f64, v: DVec2| BaseCommand {
            base_id: id as u8 + 1,
            formation_speed_mps: 0.2,
            valid_until_s: t + 0.03,
            ..cmd(seq, t, v)
        };
        let mut t = 0.0;
        for seq in 1..=40 {
            for (i, a) in agents.iter_mut().enumerate() {
                a.on_state();
                a.on_command(command(i, seq, t, dirs[i] * speeds[i]), t)
                    .unwrap();
                a.tick(t, DT);
            }
            t += DT;
        }
        for (i, a) in agents.iter().enumerate() {
            assert!((a.applied().length() - speeds[i]).abs() < 1e-12);
        }
        let lost_at = t;
        let mut rest_at = [None; 4];
        let mut seq = 41;
        while rest_at.iter().any(Option::is_none) {
            for (i, a) in agents.iter_mut().enumerate() {
                let before = a.applied();
                if zero_commands {
                    a.on_state();
                    a.on_command(command(i, seq, t, DVec2::ZERO), t).unwrap();
                }
                let v = a.tick(t, DT);
                // Never harder than the full deceleration, always along its own direction.
                assert!((before - v).length() <= 1.0 * DT + 1e-12);
                assert!(v.perp_dot(dirs[i]).abs() < 1e-12);
                if v == DVec2::ZERO && rest_at[i].is_none() {
                    rest_at[i] = Some(t - lost_at);
                }
            }
            seq += 1;
            t += DT;
            assert!(t - lost_at < 1.0, "never stopped");
        }
        let moving: Vec<f64> = rest_at[..3].iter().map(|r| r.unwrap()).collect();
        // The zero command brakes from the first tick on; the last command runs out 10 ms after
        // that tick, so the lapse brakes from the next. Braking from 0.2 m/s at 1 m/s^2 takes
        // 200 ms: the last step (to rest) is the tenth.
        let expect = if zero_commands { 0.18 } else { 0.20 };
        for r in &moving {
            assert!(
                (r - moving[0]).abs() < 1e-9,
                "{zero_commands}: rest at {rest_at:?}"
            );
            assert!(
                (r - expect).abs() < 1e-9,
                "{zero_commands}: rest at {rest_at:?}"
            );
        }
    }
}
