//! Behaviour cloning on a fixed set of the teacher's own episodes, without DAgger: whether the
//! policy network can fit the teacher's passing over as well as its going round, and how such a
//! policy does in closed loop:
//! `cargo run --release -p cdpr-train --example imitation_offline -- DETOUR.toml EPISODES
//! UPDATES OUT.onnx`, then `cdpr eval --controller sac --model OUT.onnx`. The episodes have
//! obstacles of 0.20-0.60 m (about half of them low enough to pass over); the test set is 100
//! episodes of another seed. Every 10,000 updates it prints the training loss and the RMS error
//! (m/s) on the test set, going round and passing over apart.

use cdpr_proto::params::Params;
use cdpr_teacher::{Detour, DetourConfig};
use cdpr_train::TrainConfig;
use cdpr_train::env::EnvConfig;
use cdpr_train::eval::{TeacherStep, teacher_episodes};
use cdpr_train::sac::{Replay, Sac, SacConfig, Transition};

/// Every decision of `n` teacher episodes of `seed`.
fn steps(det: &Detour, cfg: &EnvConfig, params: &Params, seed: u64, n: u64) -> Vec<TeacherStep> {
    let mut out = Vec::new();
    teacher_episodes(det, cfg, params, seed, n, |_, s| out.push(*s));
    out
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let [_, teacher, episodes, updates, out] = args.as_slice() else {
        anyhow::bail!("usage: imitation_offline DETOUR.toml EPISODES UPDATES OUT.onnx");
    };
    let dc: DetourConfig = toml::from_str(&std::fs::read_to_string(teacher)?)?;
    let (n_train, updates): (u64, u64) = (episodes.parse()?, updates.parse()?);
    let params = Params::default();
    let scale = params.robot.v_max_mps as f32;
    let det = Detour::new(dc, &params.robot);
    let cfg = EnvConfig {
        obstacle_height_m: [0.2, 0.6],
        ..EnvConfig::default()
    };
    let train = steps(&det, &cfg, &params, 1234, n_train);
    let test = steps(&det, &cfg, &params, 77, 100);
    let mut sac = Sac::new(SacConfig::default(), 1);
    let mut replay = Replay::new(train.len());
    let states: Vec<_> = train.iter().map(|t| t.obs).collect();
    for (x, t) in sac.normalise(&states).into_iter().zip(&train) {
        let l = t.label.map(|v| (v / scale).clamp(-1.0, 1.0));
        replay.push(&Transition {
            s: x,
            a: l,
            r: 0.0,
            s2: x,
            discount: 0.99,
            teacher: l,
            teacher_w: 1.0,
        });
    }
    println!(
        "{} training states ({} passing over), {} test",
        train.len(),
        train.iter().filter(|t| t.passing_over).count(),
        test.len()
    );
    let mut loss = 0.0;
    for u in 1..=updates {
        loss += sac.bc_update(&mut replay, 1e-3);
        if u % 10_000 == 0 {
            let w = sac.actor.to_weights(&sac.normaliser, scale);
            // Going round, passing over: (sum of squared errors, states).
            let mut acc = [(0.0f64, 0usize); 2];
            for t in &test {
                let e = t.sq_error(&w.forward(&t.obs));
                let m = usize::from(t.passing_over);
                acc[m].0 += f64::from(e);
                acc[m].1 += 1;
            }
            let rms = |(s, c): (f64, usize)| (s / c.max(1) as f64).sqrt();
            println!(
                "{u}: training loss {:.4} | test RMS error round {:.4}, over {:.4} m/s",
                loss / 10_000.0,
                rms(acc[0]),
                rms(acc[1])
            );
            loss = 0.0;
        }
    }
    let w = sac.actor.to_weights(&sac.normaliser, scale);
    let json = serde_json::to_string(&TrainConfig::default())?;
    let bytes = cdpr_policy::onnx::export(&w, cfg.decision_periods, &json, &[])
        .map_err(|e| anyhow::anyhow!(e))?;
    std::fs::write(out, bytes)?;
    Ok(())
}
