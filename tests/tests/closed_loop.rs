//! The in-process closed loop (sim + coordinator) on shipped scenarios and on scenarios the
//! shipped set does not list, with the numbers the control issue asks for: each controller on
//! its own, the safety shield off (`tests/shield.rs` tests what it adds).

use cdpr_closed_loop::{avoidance, run_with_shield};
use cdpr_coordinator::ControllerKind;
use cdpr_sim::run::Summary;
use cdpr_tests::{inline, offset_low, shipped};

fn summary(s: &cdpr_proto::scenario::Scenario, kind: ControllerKind) -> Summary {
    run_with_shield(s, avoidance(kind, s), false, false, |_| {})
        .unwrap()
        .summary
}

#[test]
fn ttc_alone_tracks_the_obstacle_free_scenarios() {
    for name in ["straight", "curve"] {
        let s = summary(&shipped(name), ControllerKind::Ttc);
        assert_eq!(s.total_collisions(), 0, "{name}: {s:#?}");
        assert!(s.tracking_rms_m < 0.02, "{name}: {s:#?}");
        assert!(s.final_error_m < 0.05 && s.reached_goal, "{name}: {s:#?}");
        assert_eq!(s.ttc_infeasible_periods, 0, "{name}");
        assert!(s.max_base_speed_mps <= 0.2 + 1e-12, "{name}");
        assert_eq!(
            s.slack_cable_periods, 0,
            "{name}: four taut cables throughout"
        );
    }
}

#[test]
fn ttc_alone_tracks_an_unlisted_l_shaped_path() {
    let s = summary(
        &inline(
            r#"
name = "l-path"
duration_s = 75.0
[initial]
mp_xy = [0.5, -0.5]
[trajectory]
waypoints = [[0.5, -0.5], [2.0, -0.5], [2.0, 1.0]]
speed_mps = 0.05
"#,
        ),
        ControllerKind::Ttc,
    );
    assert_eq!(s.total_collisions(), 0, "{s:#?}");
    assert!(s.tracking_rms_m < 0.02 && s.reached_goal, "{s:#?}");
    assert_eq!(s.ttc_infeasible_periods, 0);
}

#[test]
fn without_avoidance_the_papers_obstacles_are_hit() {
    for name in ["low-obstacle", "high-obstacle"] {
        let s = summary(&shipped(name), ControllerKind::Ttc);
        assert!(s.collisions["mb_obstacle"] > 0, "{name}: {s:#?}");
        assert!(s.collisions["mp_obstacle"] > 0, "{name}: {s:#?}");
    }
}

#[test]
fn apf_passes_over_the_low_obstacle_and_around_the_high_one() {
    let low = summary(&shipped("low-obstacle"), ControllerKind::Apf);
    assert_eq!(low.total_collisions(), 0, "{low:#?}");
    assert!(low.reached_goal, "{low:#?}");
    assert!(low.mp_passed_over_obstacle, "{low:#?}");
    let high = summary(&shipped("high-obstacle"), ControllerKind::Apf);
    assert_eq!(high.total_collisions(), 0, "{high:#?}");
    assert!(high.reached_goal, "{high:#?}");
    assert!(!high.mp_passed_over_obstacle, "{high:#?}");
}

#[test]
fn apf_avoids_obstacles_in_unlisted_scenarios() {
    // A low cylinder stopping slightly off the path, and two tall ones on either side of it.
    let offset_low = offset_low();
    let two_high = inline(
        r#"
name = "two-high"
duration_s = 100.0
[initial]
mp_xy = [0.0, 0.0]
[trajectory]
waypoints = [[0.0, 0.0], [4.0, 0.0]]
speed_mps = 0.06
[[obstacles]]
diameter_m = 0.3
height_m = 0.9
path = [{ t_s = 0.0, xy = [1.2, 1.0] }, { t_s = 6.0, xy = [1.2, 0.05] }]
[[obstacles]]
diameter_m = 0.3
height_m = 0.9
path = [{ t_s = 0.0, xy = [3.0, -1.0] }, { t_s = 20.0, xy = [3.0, -0.05] }]
"#,
    );
    for s in [offset_low, two_high] {
        let out = summary(&s, ControllerKind::Apf);
        assert_eq!(out.total_collisions(), 0, "{}: {out:#?}", s.name);
        assert!(out.reached_goal, "{}: {out:#?}", s.name);
    }
}

#[test]
fn the_closed_loop_is_deterministic() {
    let s = shipped("low-obstacle");
    let a = cdpr_closed_loop::run(&s, ControllerKind::Apf, true, |_| {}).unwrap();
    let b = cdpr_closed_loop::run(&s, ControllerKind::Apf, true, |_| {}).unwrap();
    assert_eq!(a.summary, b.summary);
    assert_eq!(a.recorder.trace(), b.recorder.trace());
}

/// One of the paper's experiments with the detour teacher, its over mode on or off.
fn with_teacher(name: &str, over: bool) -> Summary {
    use cdpr_teacher::DetourConfig;
    let cfg = DetourConfig {
        over,
        ..DetourConfig::default()
    };
    with_teacher_config(&shipped(name), cfg)
}

fn with_teacher_config(
    sc: &cdpr_proto::scenario::Scenario,
    cfg: cdpr_teacher::DetourConfig,
) -> Summary {
    let oac = cdpr_teacher::Detour::new(cfg, &sc.params.robot);
    run_with_shield(sc, Some(Box::new(oac)), false, false, |_| {})
        .unwrap()
        .summary
}

#[test]
fn the_detour_teacher_told_the_choice_passes_over_low_obstacles_that_stand_still() {
    // `over_told`: the coordinator makes the choice of `cdpr_oac::over` and raises the
    // avoidance target over a low obstacle that stands still; the teacher passes over where the
    // target is raised. The paper's two experiments and two unlisted ones: a low obstacle
    // standing on a diagonal path from the start (over), and one that stops 0.12 m off the
    // path (round: the line from it to the avoidance target beyond it then runs 0.35 m beside
    // the MP, more than `OverConfig::max_offset_m`).
    let cfg = cdpr_teacher::DetourConfig {
        over_told: true,
        ..Default::default()
    };
    let diagonal = cdpr_tests::diagonal_low_standing();
    let cases = [
        (shipped("low-obstacle"), true),
        (shipped("high-obstacle"), false),
        (cdpr_tests::offset_low(), false),
        (diagonal, true),
    ];
    for (sc, over) in cases {
        let s = with_teacher_config(&sc, cfg.clone());
        assert_eq!(s.total_collisions(), 0, "{}: {s:#?}", sc.name);
        assert!(s.reached_goal, "{}: {s:#?}", sc.name);
        assert_eq!(s.mp_passed_over_obstacle, over, "{}: {s:#?}", sc.name);
    }
}

#[test]
fn the_detour_teacher_passes_over_the_low_obstacle_only_in_its_over_mode() {
    // The learned policy's teacher, behind the same fusion as any avoidance controller. With
    // `over`, over the low obstacle once it has stopped (docs/LEARNING.md) and round the high
    // one; without (the default, which the committed policy imitates), round both.
    for over in [true, false] {
        for name in ["low-obstacle", "high-obstacle"] {
            let s = with_teacher(name, over);
            assert_eq!(s.total_collisions(), 0, "{name}, over {over}: {s:#?}");
            assert!(s.reached_goal, "{name}, over {over}: {s:#?}");
            let expected = over && name == "low-obstacle";
            assert_eq!(s.mp_passed_over_obstacle, expected, "{name}: {s:#?}");
        }
    }
    // `cdpr run --controller detour` runs the default settings.
    let default = cdpr_teacher::DetourConfig::default().over;
    let s = summary(&shipped("low-obstacle"), ControllerKind::Detour);
    assert_eq!(s, with_teacher("low-obstacle", default));
}
