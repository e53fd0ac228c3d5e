//! SAC learns: on a one-step problem whose reward is the first action component, the critics
//! learn Q and the policy's mean moves to the best action (this fails if the policy gradient
//! does not flow through the critics), with the paper's critics and with layer-normalised ones.

use cdpr_train::nets::NetConfig;
use cdpr_train::sac::{Replay, Sac, SacConfig, Transition};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[test]
fn the_policy_climbs_the_critic() {
    climbs(false);
}

#[test]
fn the_policy_climbs_a_layer_normalised_critic() {
    climbs(true);
}

fn climbs(critic_layer_norm: bool) {
    let cfg = SacConfig {
        net: NetConfig {
            critic_layer_norm,
            ..NetConfig::default()
        },
        batch: 64,
        replay_capacity: 4096,
        lr: 1e-3,
        reward_scale: 1.0,
        ..SacConfig::default()
    };
    let mut sac = Sac::new(cfg, 5);
    let mut replay = Replay::new(4096);
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let states: Vec<[f32; 28]> = (0..16)
        .map(|_| std::array::from_fn(|_| rng.random_range(-1.0..1.0)))
        .collect();
    for k in 0..2048 {
        let a: [f32; 8] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
        let s = states[k % states.len()];
        replay.push(&Transition {
            s,
            a,
            r: a[0] - a[1],
            s2: s,
            discount: 0.0,
            teacher: [0.0; cdpr_oac::ACTION_DIM],
            teacher_w: 0.0,
        });
    }
    let before = sac.act(&states, true);
    for _ in 0..400 {
        assert!(sac.update(&replay).finite());
    }
    let after = sac.act(&states, true);
    let mean = |v: &[[f32; 8]], k: usize| v.iter().map(|a| a[k]).sum::<f32>() / v.len() as f32;
    eprintln!(
        "a0 {} -> {}, a1 {} -> {}",
        mean(&before, 0),
        mean(&after, 0),
        mean(&before, 1),
        mean(&after, 1)
    );
    assert!(mean(&after, 0) > 0.5, "a0 = {}", mean(&after, 0));
    assert!(mean(&after, 1) < -0.5, "a1 = {}", mean(&after, 1));
}
