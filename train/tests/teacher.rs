//! The teacher (the scripted detour planner) and the imitation update: the teacher solves the
//! training episodes, and the behaviour-cloning step moves the policy towards its labels.

use cdpr_coordinator::avoidance::to_action;
use cdpr_coordinator::detour::{Detour, DetourConfig};
use cdpr_proto::params::Params;
use cdpr_sim::oac::{ACTION_DIM, OacState, RewardStage};
use cdpr_train::env::{Env, EnvConfig};
use cdpr_train::eval::{detour_controller, evaluate};
use cdpr_train::sac::{Replay, Sac, SacConfig, Transition};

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
            done: 0.0,
            teacher: label,
            teacher_w: 1.0,
        });
        o = o2;
        if res.outcome.done() {
            env.reset();
            o = env.observe();
        }
    }
    let first = sac.bc_update(&replay, 1e-3);
    let mut last = first;
    for _ in 0..300 {
        last = sac.bc_update(&replay, 1e-3);
    }
    assert!(first.is_finite() && last.is_finite());
    assert!(last < 0.5 * first, "bc loss {first} -> {last}");
}
