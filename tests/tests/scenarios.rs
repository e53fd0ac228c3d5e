//! Every shipped scenario loads and runs in process with the formation follower, and does what
//! its description says a controller without avoidance must do.

use cdpr_proto::scenario::Scenario;
use cdpr_sim::run::{FormationFollower, Summary, run_scenario};
use cdpr_tests::{scenarios_dir, shipped as load};

fn run(s: &Scenario) -> Summary {
    let f = FormationFollower::new(s);
    let (world, rec) = run_scenario(s, |m, t| f.control(m, t), false, |_| {}).unwrap();
    rec.summary(&world, &s.name, "in-process", "formation")
}

#[test]
fn every_shipped_scenario_parses() {
    let mut names: Vec<String> = std::fs::read_dir(scenarios_dir())
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .map(|p| Scenario::from_file(&p).unwrap().name)
        .collect();
    names.sort();
    assert_eq!(
        names,
        [
            "crossing",
            "curve",
            "fast-pacing",
            "head-on",
            "held-up",
            "high-obstacle",
            "low-obstacle",
            "pacing",
            "short-beat",
            "slow-pacing",
            "stall",
            "straight",
            "two-obstacles",
            "wrapped"
        ]
    );
}

#[test]
fn obstacle_free_scenarios_are_collision_free_and_reach_the_goal() {
    for name in ["straight", "curve"] {
        let s = run(&load(name));
        assert_eq!(s.total_collisions(), 0, "{name}: {s:?}");
        assert!(s.reached_goal, "{name}: {s:?}");
        assert!(s.max_base_speed_mps <= 0.2 + 1e-12);
        assert_eq!(
            s.slack_cable_periods, 0,
            "{name}: the rigid formation keeps every cable taut"
        );
        assert!(s.max_cable_stretch_m < 1e-3, "{name}: {s:?}");
    }
}

#[test]
fn obstacle_scenarios_collide_without_avoidance() {
    for name in ["low-obstacle", "high-obstacle", "crossing"] {
        let s = run(&load(name));
        assert!(s.collisions["mb_obstacle"] > 0, "{name}: {s:?}");
        assert!(
            s.collisions["mp_obstacle"] > 0,
            "{name}: the MP at 0.26 m hits it: {s:?}"
        );
        assert_eq!(s.min_clearance_m["mp_obstacle"], Some(0.0));
    }
}

#[test]
fn a_run_is_deterministic_even_with_sensor_noise() {
    let mut s = load("low-obstacle");
    s.mocap.noise_std_m = 0.002;
    s.mocap.dropout_prob = 0.05;
    s.mocap.latency_s = 0.04;
    s.duration_s = 10.0;
    let a = run(&s);
    assert_eq!(a, run(&s));
    s.seed += 1;
    assert_ne!(
        a.tracking_rms_m,
        run(&s).tracking_rms_m,
        "the seed must matter"
    );
}
