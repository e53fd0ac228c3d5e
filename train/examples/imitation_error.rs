//! How far a policy is from its teacher: the RMS difference of their velocities along the
//! teacher's own evaluation episodes, split by what the teacher does (passing over, going
//! round a low obstacle, going round a high one):
//! `cargo run --release -p cdpr-train --example imitation_error -- DETOUR.toml MODEL.onnx
//! [EPISODES] [SEED]` (200 episodes of seed 77 by default).

use cdpr_oac::IDX_HEIGHT;
use cdpr_proto::params::Params;
use cdpr_teacher::{Detour, DetourConfig};
use cdpr_train::env::EnvConfig;
use cdpr_train::eval::teacher_episodes;

/// Obstacles below this height count as low (the teacher's over mode reaches about 0.36 m).
const LOW_M: f32 = 0.36;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let (Some(teacher), Some(model)) = (args.get(1), args.get(2)) else {
        anyhow::bail!("usage: imitation_error DETOUR.toml MODEL.onnx [EPISODES] [SEED]");
    };
    let cfg: DetourConfig = toml::from_str(&std::fs::read_to_string(teacher)?)?;
    let mut student = cdpr_policy::runtime::SacPolicy::load(std::path::Path::new(model))?;
    let n: u64 = args.get(3).map_or(Ok(200), |s| s.parse())?;
    let seed: u64 = args.get(4).map_or(Ok(77), |s| s.parse())?;
    let params = Params::default();
    let det = Detour::new(cfg, &params.robot);
    // Passing over, round a low obstacle, round a high one: (sum of squared errors, states).
    let mut acc = [(0.0f64, 0usize); 3];
    let mut failure = None;
    teacher_episodes(&det, &EnvConfig::default(), &params, seed, n, |_, step| {
        let a = match student.act(&step.obs) {
            Ok(a) => a,
            Err(e) => {
                failure.get_or_insert(e);
                return;
            }
        };
        let e = step.sq_error(&a);
        let m = if step.passing_over {
            0
        } else if step.obs[IDX_HEIGHT] < LOW_M {
            1
        } else {
            2
        };
        acc[m].0 += f64::from(e);
        acc[m].1 += 1;
    });
    if let Some(e) = failure {
        return Err(e.into());
    }
    for (name, (s, c)) in ["over", "round, low", "round, high"].iter().zip(acc) {
        println!(
            "{name}: {c} states, RMS error {:.4} m/s",
            (s / c.max(1) as f64).sqrt()
        );
    }
    Ok(())
}
