//! The safety shield in the closed loop: every shipped scenario without a contact behind the
//! committed policy, obstacle-free runs untouched by it, and the classical controllers kept off
//! an obstacle that never stops.

use cdpr_closed_loop::{avoidance, run_with_shield};
use cdpr_coordinator::ControllerKind;
use cdpr_policy::SacPolicy;
use cdpr_proto::scenario::Scenario;
use cdpr_sim::run::Summary;

fn scenario(name: &str) -> Scenario {
    Scenario::from_file(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../scenarios/{name}.toml")),
    )
    .unwrap()
}

/// The committed policy as the coordinator runs it by default (with the stall recovery where
/// `recovery`), behind the shield or not.
fn with_policy_recovering(s: &Scenario, shield: bool, recovery: bool) -> Summary {
    let policy = SacPolicy::load(std::path::Path::new(cdpr_policy::DEFAULT_POLICY_PATH)).unwrap();
    let avoidance = cdpr_policy::sac_avoidance(policy, s, recovery);
    run_with_shield(s, Some(avoidance), shield, false, |_| {})
        .unwrap()
        .summary
}

fn with_policy(s: &Scenario, shield: bool) -> Summary {
    with_policy_recovering(s, shield, true)
}

/// The shipped scenarios with several obstacles or one that never stops: where the shield acts.
const ACTIVE: [&str; 7] = [
    "crossing",
    "two-obstacles",
    "pacing",
    "head-on",
    "stall",
    "fast-pacing",
    "short-beat",
];

/// Every shipped scenario, the policy behind the shield (with the stall recovery and the
/// crossing gate, as the coordinator runs it): no contact of any kind, the goal reached. The
/// scenarios with several obstacles, or with one that never stops, are where the shield acts;
/// it never runs out of a command there (`shield_infeasible_periods` may be non-zero where an
/// obstacle walks in at nearly the bases' own top speed, never a contact).
#[test]
fn every_shipped_scenario_is_contact_free_behind_the_shield() {
    let calm = ["straight", "curve", "low-obstacle", "high-obstacle"];
    for name in calm.into_iter().chain(ACTIVE) {
        let s = with_policy(&scenario(name), true);
        assert_eq!(s.total_collisions(), 0, "{name}: {s:#?}");
        assert!(s.reached_goal, "{name}: {s:#?}");
        assert!(s.max_base_speed_mps <= 0.2 + 1e-9, "{name}: {s:#?}");
        if ACTIVE.contains(&name) {
            assert!(s.shield_active_periods > 0, "{name}: {s:#?}");
        }
    }
}

/// `scenarios/stall.toml`: the committed policy stalls beside the second obstacle (no contact,
/// the goal missed) on its own; with the stall recovery its teacher drives from the stall until
/// the target lies beyond that obstacle, and the goal is reached without a contact. (The escape
/// planner, off here, would get it there too: the recovery acts first.)
#[test]
fn the_stall_recovery_takes_the_formation_past_the_obstacle_the_policy_stalls_at() {
    let mut s = scenario("stall");
    s.params.escape.after_s = 0.0;
    let run = |recovery: bool| with_policy_recovering(&s, true, recovery);
    let alone = run(false);
    assert!(!alone.reached_goal, "{alone:#?}");
    assert_eq!(alone.recovery_periods, 0);
    let recovered = run(true);
    assert!(recovered.reached_goal, "{recovered:#?}");
    assert_eq!(recovered.total_collisions(), 0, "{recovered:#?}");
    assert!(recovered.recovery_periods > 0);
}

/// The policy behind the shield on `s` as shipped: no contact, the goal reached. Then the same
/// run with the gate's settings changed by `off`, its summary for the caller to check.
fn clear_with_the_gate_and_run_without(
    mut s: Scenario,
    off: impl FnOnce(&mut cdpr_proto::params::GateParams),
) -> Summary {
    let gated = with_policy(&s, true);
    assert_eq!(gated.total_collisions(), 0, "{}: {gated:#?}", s.name);
    assert!(gated.reached_goal, "{}: {gated:#?}", s.name);
    off(&mut s.params.gate);
    with_policy(&s, true)
}

/// `scenarios/fast-pacing.toml`: a tall obstacle pacing across the path at nearly the bases'
/// top speed. Without the crossing gate the formation crawls into its lane at the path's speed
/// and the obstacle comes back through it (contact, the shield out of commands); with the
/// gate the formation waits before the lane and crosses at speed once the obstacle has gone by.
#[test]
fn the_crossing_gate_takes_the_formation_across_the_lane_of_a_fast_pacing_obstacle() {
    let s = scenario("fast-pacing");
    assert!(s.params.gate.enabled, "on by default");
    let ungated = clear_with_the_gate_and_run_without(s, |g| g.enabled = false);
    assert!(ungated.total_collisions() > 0, "{ungated:#?}");
    assert!(ungated.shield_infeasible_periods > 0, "{ungated:#?}");
}

/// `scenarios/short-beat.toml`: a tall obstacle pacing on a beat too short for the formation to
/// cross its lane on the path between two of its passes. Going as soon as the obstacle has
/// gone by, the formation meets it on its way back; once the gate has seen both ends of the
/// beat it plans the crossing (when, and how far to the side) and nothing touches.
#[test]
fn the_crossing_gate_plans_the_crossing_of_a_short_fast_beat() {
    let s = scenario("short-beat");
    assert!(s.params.gate.plan_beat, "on by default");
    let unplanned = clear_with_the_gate_and_run_without(s, |g| g.plan_beat = false);
    assert!(unplanned.total_collisions() > 0, "{unplanned:#?}");
}

/// `scenarios/slow-pacing.toml`: an obstacle pacing across the path at 0.086 m/s, below the
/// gate's `moving_above_mps`, that reaches the path as the formation does. Once it has turned
/// back at an end of its beat the gate takes it as pacing and plans the crossing: no contact.
/// With `plan_beat` off the gate leaves it to the policy, which goes round it on the side it
/// walks to; it follows the formation into its lane and under the MP.
#[test]
fn the_crossing_gate_takes_a_slow_obstacle_that_turned_back_as_pacing() {
    let s = scenario("slow-pacing");
    assert!(
        s.params.gate.moving_above_mps > 0.086,
        "slower than the threshold"
    );
    let left = clear_with_the_gate_and_run_without(s, |g| g.plan_beat = false);
    assert!(left.total_collisions() > 0, "{left:#?}");
}

/// Without an obstacle the shield passes every command through: the same run, to the bit, with
/// it on and off.
#[test]
fn obstacle_free_runs_are_the_same_with_the_shield_on_and_off() {
    for name in ["straight", "curve"] {
        let sc = scenario(name);
        let on = with_policy(&sc, true);
        let off = with_policy(&sc, false);
        assert_eq!(on.shield_active_periods, 0, "{name}");
        assert_eq!(on.tracking_rms_m, off.tracking_rms_m, "{name}");
        assert_eq!(on.final_error_m, off.final_error_m, "{name}");
    }
}

/// The obstacle of `crossing` never stops and walks at the bases' top speed: the TTC alone and
/// the APF run into it without the shield, and fewer periods touch with it (measured: see
/// README); the policy behind the shield touches nothing.
#[test]
fn the_shield_keeps_every_controller_off_an_obstacle_that_never_stops_better_than_without() {
    let sc = scenario("crossing");
    for kind in [ControllerKind::Ttc, ControllerKind::Apf] {
        let off = run_with_shield(&sc, avoidance(kind, &sc), false, false, |_| {})
            .unwrap()
            .summary;
        let on = run_with_shield(&sc, avoidance(kind, &sc), true, false, |_| {})
            .unwrap()
            .summary;
        assert!(off.total_collisions() > 0, "{kind:?}: {off:#?}");
        assert!(
            on.total_collisions() < off.total_collisions(),
            "{kind:?}: {} with the shield, {} without",
            on.total_collisions(),
            off.total_collisions()
        );
        assert!(on.shield_active_periods > 0);
    }
}

/// `scenarios/held-up.toml`: two obstacles on a 4.5 m path with the paper's 15 s to spare; the
/// detours leave the formation behind the trajectory's schedule. Tracking on at the path's
/// speed it misses the goal, whether or not a MP ahead of its target takes the target along
/// (`max_lag_m`: never past the schedule); the late target catching up on the clear stretch
/// after the second obstacle (`catch_up_mps`) gets it there in time. No contact either way; the
/// escape planner, which gets it there too, off.
#[test]
fn a_formation_held_up_by_two_detours_catches_up_and_reaches_the_goal_in_time() {
    let mut s = scenario("held-up");
    let schedule = s.params.schedule.clone();
    assert!(
        schedule.catch_up_mps > 0.0 && schedule.max_lag_m.is_finite(),
        "on by default"
    );
    s.params.escape.after_s = 0.0;
    let run = |s: &Scenario, catch_up_mps: f64, max_lag_m: f64| {
        let mut s = s.clone();
        s.params.schedule.catch_up_mps = catch_up_mps;
        s.params.schedule.max_lag_m = max_lag_m;
        with_policy(&s, true)
    };
    for lag in [schedule.max_lag_m, f64::INFINITY] {
        let on_time = run(&s, schedule.catch_up_mps, lag);
        assert_eq!(on_time.total_collisions(), 0, "{lag}: {on_time:#?}");
        assert!(on_time.reached_goal, "{lag}: {on_time:#?}");
        let late = run(&s, 0.0, lag);
        assert_eq!(late.total_collisions(), 0, "{lag}: {late:#?}");
        assert!(!late.reached_goal, "{lag}: {late:#?}");
    }
}

/// Two high obstacles, the second walking onto the path 1.2 m after the first: past the
/// first, the policy's teacher (driving in the stall recovery) sends two bases through each
/// other to swap their places round the MP, the shield holds both still against their
/// commands, and the formation stands, safe and still, until the run ends. Stepping aside
/// breaks it: the formation standing for 1 s, each held base turns its command a quarter turn
/// to its right, they pass, and the goal is reached.
/// Scenario 278 of `cdpr eval --in-coordinator --mix two-obstacles --seed 8100`.
#[test]
fn bases_the_shield_holds_against_each_other_step_aside_and_the_formation_goes_on() {
    let mut s = cdpr_tests::inline(
        r#"
name = "deadlock"
duration_s = 90.0
seed = 4043840151
[initial]
mp_xy = [0.0, 0.0]
[trajectory]
waypoints = [[0.0, 0.0], [4.4531, 0.6481]]
speed_mps = 0.06
[[obstacles]]
diameter_m = 0.3148
height_m = 0.7964
path = [{ t_s = 0.0, xy = [1.3927, 0.0623] }]
[[obstacles]]
diameter_m = 0.3585
height_m = 0.9073
path = [{ t_s = 0.0, xy = [2.5581, -0.2293] }, { t_s = 3.55, xy = [2.5581, -0.2293] }, { t_s = 8.69, xy = [2.4667, 0.3991] }]
"#,
    );
    assert!(s.params.shield.sidestep_after_s > 0.0, "on by default");
    // The deadlock as it was found: the target left behind the MP (no lag bound: by default
    // the target, taken along, leads the formation elsewhere before it arises) and no escape
    // planner (it would get the standing formation out later).
    s.params.schedule.max_lag_m = f64::INFINITY;
    s.params.escape.after_s = 0.0;
    let stepped = with_policy(&s, true);
    assert_eq!(stepped.total_collisions(), 0, "{stepped:#?}");
    assert!(stepped.reached_goal, "{stepped:#?}");
    s.params.shield.sidestep_after_s = 0.0;
    let stuck = with_policy(&s, true);
    assert_eq!(stuck.total_collisions(), 0, "{stuck:#?}");
    assert!(
        !stuck.reached_goal && stuck.final_error_m > 1.0,
        "{stuck:#?}"
    );
}

/// `scenarios/wrapped.toml`: two high obstacles walk onto the path; round the first, the
/// formation is caught between the two, and neither the policy nor, in the stall recovery, its
/// teacher gets it out (each sees one obstacle, and the way round that one runs into the
/// other). Without the escape planner the formation turns on the spot, safe, until the run
/// ends, far from the goal; with it, the formation is driven out along a way planned round both
/// and the goal is reached. No contact either way.
#[test]
fn a_formation_caught_between_two_obstacles_escapes_along_a_planned_way_and_reaches_the_goal() {
    let mut s = scenario("wrapped");
    assert!(s.params.escape.after_s > 0.0, "on by default");
    let escaped = with_policy(&s, true);
    assert_eq!(escaped.total_collisions(), 0, "{escaped:#?}");
    assert!(escaped.reached_goal, "{escaped:#?}");
    assert!(escaped.escape_periods > 0, "{escaped:#?}");
    s.params.escape.after_s = 0.0;
    let caught = with_policy(&s, true);
    assert_eq!(caught.total_collisions(), 0, "{caught:#?}");
    assert_eq!(caught.escape_periods, 0);
    assert!(
        !caught.reached_goal && caught.final_error_m > 1.0,
        "{caught:#?}"
    );
}
