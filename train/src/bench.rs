//! Speed figures of the learning stack, for `cdpr bench`.

use std::time::Instant;

use cdpr_oac::{ACTION_DIM, RewardStage, STATE_DIM};
use cdpr_proto::params::Params;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::env::{Env, EnvConfig};
use crate::sac::{Replay, Sac, SacConfig, Transition};

/// Median wall time of one SAC update (both critics, the policy with its behaviour-cloning term,
/// the temperature, Polyak), ms, over `n` updates at `batch` after two warm-up updates.
pub fn sac_update_ms(batch: usize, n: usize) -> f64 {
    let cfg = SacConfig {
        batch,
        replay_capacity: 4096,
        ..SacConfig::default()
    };
    let mut sac = Sac::new(cfg, 1);
    sac.bc_weight = 1.0;
    let mut replay = Replay::new(4096);
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    for _ in 0..4096 {
        replay.push(&Transition {
            s: std::array::from_fn(|_| rng.random_range(-1.0..1.0)),
            a: std::array::from_fn(|_| rng.random_range(-1.0..1.0)),
            r: rng.random_range(-20.0..0.0),
            s2: std::array::from_fn(|_| rng.random_range(-1.0..1.0)),
            discount: 0.99,
            teacher: std::array::from_fn(|_| rng.random_range(-1.0..1.0)),
            teacher_w: 1.0,
        });
    }
    for _ in 0..2 {
        sac.update(&replay);
    }
    let mut ms: Vec<f64> = (0..n.max(1))
        .map(|_| {
            let t = Instant::now();
            sac.update(&replay);
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    ms.sort_by(f64::total_cmp);
    ms[ms.len() / 2]
}

/// Environment decisions per second (one environment, random actions, the default episode
/// configuration: five control periods, each with 20 physics sub-steps and the collision check).
pub fn env_steps_per_s(steps: usize) -> f64 {
    let params = Params::default();
    let mut env = Env::new(EnvConfig::default(), params, RewardStage::Two, 3);
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let t = Instant::now();
    let mut sink = 0.0f32;
    for _ in 0..steps {
        let obs: [f32; STATE_DIM] = env.observe();
        sink += obs[0];
        let a: [f32; ACTION_DIM] = std::array::from_fn(|_| rng.random_range(-0.2..0.2));
        if env.step(&a).outcome.done() {
            env.reset();
        }
    }
    std::hint::black_box(sink);
    steps as f64 / t.elapsed().as_secs_f64()
}
