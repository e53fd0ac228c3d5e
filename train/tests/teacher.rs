//! The teacher (the scripted detour planner) and the imitation update: the teacher solves the
//! training episodes, and the behaviour-cloning step moves the policy towards its labels.

use cdpr_coordinator::avoidance::to_action;
use cdpr_oac::{ACTION_DIM, OacState, RewardStage};
use cdpr_proto::params::Params;
use cdpr_teacher::{Detour, DetourConfig};
use cdpr_train::env::{Env, EnvConfig};
use cdpr_train::eval::{detour_controller, evaluate};
use cdpr_train::sac::{Replay, Sac, SacConfig, Transition};
use cdpr_train::{TrainConfig, Trainer};

/// `base` with `edit` applied: the settings of one test.
fn with(base: TrainConfig, edit: impl FnOnce(&mut TrainConfig)) -> TrainConfig {
    let mut c = base;
    edit(&mut c);
    c
}

#[test]
fn the_teacher_solves_the_training_episodes() {
    let params = Params::default();
    let cfg = EnvConfig::default();
    let mut ctrl = detour_controller(&params, DetourConfig::default(), cfg.decision_periods);
    let (r, _) = evaluate(&mut ctrl, &cfg, &params, 100, 424_242, 50, |_, _| {});
    // Measured 0.995, 0.999 and 0.994 on 1000 episodes of seeds 77, 5 and 2024
    // (`cdpr eval --controller detour --episodes 1000 --seed S`).
    assert!(r.success_rate >= 0.95, "{r:#?}");
    assert_eq!(r.overstretch_rate, 0.0, "{r:#?}");
}

#[test]
fn the_over_teacher_passes_over_only_low_obstacles() {
    let params = Params::default();
    let cfg = EnvConfig::default();
    let over = DetourConfig {
        over: true,
        over_max_height_m: 0.34,
        ..DetourConfig::default()
    };
    let mut ctrl = detour_controller(&params, over, cfg.decision_periods);
    let (r, eps) = evaluate(&mut ctrl, &cfg, &params, 60, 424_242, 60, |_, _| {});
    // `cdpr eval --controller detour --detour-config config/detour-over.toml --episodes 1000`
    // passes over in 12% of the episodes (heights 0.20-1.00 m).
    assert!(r.passed_over_rate > 0.0, "{r:#?}");
    assert!(r.success_rate >= 0.9, "{r:#?}");
    for e in eps.iter().filter(|e| e.passed_over) {
        assert!(e.obstacle_height_m <= 0.34, "{e:?}");
    }
    let mut round = detour_controller(&params, DetourConfig::default(), cfg.decision_periods);
    let (r, _) = evaluate(&mut round, &cfg, &params, 60, 424_242, 60, |_, _| {});
    assert_eq!(r.passed_over_rate, 0.0, "{r:#?}");
}

/// A one-environment trainer whose teacher passes over, with passing-over labels weighted 4
/// and `start` (weight, decisions) for the labels of an episode's first decisions; the teacher
/// alone, to compare with.
fn weighted_trainer(start: (f64, u32)) -> (Trainer, Detour) {
    let params = Params::default();
    let over = DetourConfig {
        over: true,
        ..DetourConfig::default()
    };
    let trainer = Trainer::new(
        with(TrainConfig::default(), |c| {
            c.schedule.envs = 1;
            c.imitation.over_label_weight = 4.0;
            c.imitation.start_label_weight = start.0;
            c.imitation.start_label_decisions = start.1;
            c.imitation.detour = over.clone();
            c.sac = SacConfig {
                replay_capacity: 1000,
                ..SacConfig::default()
            };
        }),
        params.clone(),
    );
    (trainer, Detour::new(over, &params.robot))
}

#[test]
fn the_labels_of_passing_over_weigh_more_in_the_imitation() {
    let params = Params::default();
    let (trainer, det) = weighted_trainer((1.0, 0));
    // The teacher's own episodes: weight 4 exactly where it passes over.
    let mut seen = [false; 2];
    for seed in 0..40 {
        let mut env = Env::new(EnvConfig::default(), params.clone(), RewardStage::Two, seed);
        loop {
            let o = env.observe();
            let state = OacState(std::array::from_fn(|k| f64::from(o[k])));
            let over = det.passing_over(&state);
            let expected = if over { 4.0 } else { 1.0 };
            assert_eq!(trainer.label_weight(&o, None), expected);
            seen[usize::from(over)] = true;
            let v = to_action(&det.velocities(&state)).map(|x| x as f32);
            if env.step(&v).outcome.done() {
                break;
            }
        }
        if seen == [true; 2] {
            break;
        }
    }
    assert_eq!(seen, [true; 2], "states of both kinds");
}

#[test]
fn the_labels_of_an_episodes_first_decisions_weigh_more_in_the_imitation() {
    let params = Params::default();
    let (trainer, det) = weighted_trainer((3.0, 5));
    let mut env = Env::new(EnvConfig::default(), params.clone(), RewardStage::Two, 3);
    for k in 0..8 {
        let o = env.observe();
        let state = OacState(std::array::from_fn(|j| f64::from(o[j])));
        let over = if det.passing_over(&state) { 4.0 } else { 1.0 };
        let start = if k < 5 { 3.0 } else { 1.0 };
        assert_eq!(env.decisions(), k);
        assert_eq!(trainer.label_weight(&o, Some(k)), start * over);
        // A rollout in the coordinator has no episode start.
        assert_eq!(trainer.label_weight(&o, None), over);
        let v = to_action(&det.velocities(&state)).map(|x| x as f32);
        env.step(&v);
    }
}

#[test]
fn behaviour_cloning_moves_the_policy_towards_the_teacher() {
    let params = Params::default();
    let det = Detour::new(DetourConfig::default(), &params.robot);
    let mut sac = Sac::new(
        SacConfig {
            batch: 64,
            ..SacConfig::default()
        },
        3,
    );
    let mut replay = Replay::new(4096);
    let mut env = Env::new(EnvConfig::default(), params.clone(), RewardStage::Two, 5);
    let mut o = env.observe();
    while replay.len() < 1024 {
        let v = to_action(&det.velocities(&OacState(std::array::from_fn(|k| f64::from(o[k])))));
        let label: [f32; ACTION_DIM] = std::array::from_fn(|k| (v[k] / 0.2) as f32);
        let res = env.step(&label.map(|x| x * 0.2));
        let o2 = env.observe();
        let x = sac.normalise(&[o, o2]);
        replay.push(&Transition {
            s: x[0],
            a: label,
            r: res.reward as f32,
            s2: x[1],
            discount: 0.99,
            teacher: label,
            teacher_w: 1.0,
        });
        o = o2;
        if res.outcome.done() {
            env.reset();
            o = env.observe();
        }
    }
    let first = sac.bc_update(&mut replay, 1e-3);
    let mut last = first;
    for _ in 0..300 {
        last = sac.bc_update(&mut replay, 1e-3);
    }
    assert!(first.is_finite() && last.is_finite());
    assert!(last < 0.5 * first, "bc loss {first} -> {last}");
}
