//! Evaluates the mean of several exported policies' velocities on the training episodes, to see
//! whether their errors are independent enough for an ensemble to help:
//! `cargo run --release -p cdpr-train --example ensemble_eval -- SEED EPISODES A.onnx B.onnx ...`.
//! The episodes are the first model's (its training configuration's environment), as
//! `cdpr eval` builds them.

use cdpr_oac::{ACTION_DIM, STATE_DIM};
use cdpr_policy::SacPolicy;
use cdpr_proto::params::Params;
use cdpr_train::eval::{BatchPolicy, PolicyController, env_config_of, evaluate};

struct Mean(Vec<SacPolicy>);

impl BatchPolicy for Mean {
    fn act_batch(&mut self, obs: &[[f32; STATE_DIM]]) -> Vec<[f32; ACTION_DIM]> {
        let mut sum = vec![[0.0f32; ACTION_DIM]; obs.len()];
        for p in &mut self.0 {
            for (s, a) in sum.iter_mut().zip(BatchPolicy::act_batch(p, obs)) {
                for k in 0..ACTION_DIM {
                    s[k] += a[k];
                }
            }
        }
        let n = self.0.len() as f32;
        for s in &mut sum {
            for x in s.iter_mut() {
                *x /= n;
            }
        }
        sum
    }
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let seed: u64 = args[1].parse()?;
    let episodes: usize = args[2].parse()?;
    let models = args[3..]
        .iter()
        .map(|p| SacPolicy::load(std::path::Path::new(p)))
        .collect::<Result<Vec<_>, _>>()?;
    let env_cfg = env_config_of(&models[0])?;
    let mut ctrl = PolicyController {
        decision_periods: models[0].decision_periods(),
        policy: Mean(models),
        name: "ensemble".into(),
    };
    let (report, _) = evaluate(
        &mut ctrl,
        &env_cfg,
        &Params::default(),
        episodes,
        seed,
        50,
        |_, _| {},
    );
    println!(
        "seed {seed} success {:.3} reach {:.3} collision {:.3}",
        report.success_rate, report.reach_rate, report.collision_rate
    );
    Ok(())
}
