//! The exported ONNX file, run by tract, gives the training network's deterministic action.

use cdpr_oac::STATE_DIM;
use cdpr_policy::{SacPolicy, onnx};
use cdpr_train::sac::{Sac, SacConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::Path;

fn random_states(n: usize, seed: u64) -> Vec<[f32; STATE_DIM]> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let mut s: [f32; STATE_DIM] = std::array::from_fn(|_| rng.random_range(-1.5..1.5));
            s[18] = rng.random_range(0.25..0.40);
            s[19] = rng.random_range(0.2..1.0);
            for v in s[20..].iter_mut() {
                *v = rng.random_range(-0.2..0.2);
            }
            s
        })
        .collect()
}

#[test]
fn tract_runs_the_export_like_the_training_network() {
    let mut sac = Sac::new(SacConfig::default(), 3);
    // Move the weights away from their initialisation, so that the check covers trained numbers.
    let states = random_states(512, 11);
    let mut replay = cdpr_train::sac::Replay::new(1024);
    let norm = sac.normalise(&states);
    for (k, s) in norm.iter().enumerate() {
        replay.push(&cdpr_train::sac::Transition {
            s: *s,
            a: [0.1; 8],
            r: -(k as f32 % 7.0),
            s2: *s,
            discount: 0.99,
            teacher: [0.0; cdpr_oac::ACTION_DIM],
            teacher_w: 0.0,
        });
    }
    for _ in 0..3 {
        assert!(sac.update(&replay).finite());
    }
    let scale = 0.2f32;
    let w = sac.actor.to_weights(&sac.normaliser, scale);
    let bytes = onnx::export(&w, 5, "{}", &[]).expect("export");
    let mut policy = SacPolicy::from_bytes(&bytes, Path::new("test.onnx")).expect("tract loads it");
    assert_eq!(policy.decision_periods(), 5);

    let test = random_states(200, 12);
    let burn: Vec<[f32; 8]> = sac
        .act(&sac.normalise(&test), true)
        .into_iter()
        .map(|a| a.map(|v| v * scale))
        .collect();
    let batched = policy.act_batch(&test).expect("batched inference");
    let mut worst = 0.0f32;
    for (k, s) in test.iter().enumerate() {
        let single = policy.act(s).expect("inference");
        let reference = w.forward(s);
        for j in 0..8 {
            worst = worst
                .max((single[j] - burn[k][j]).abs())
                .max((batched[k][j] - burn[k][j]).abs())
                .max((reference[j] - burn[k][j]).abs());
        }
    }
    assert!(worst < 1e-5, "largest difference {worst} m/s");
}
