//! How far the policy falls short of the teacher's speed, by how near the label is to the
//! tanh's asymptote: `cargo run --release -p cdpr-train --example label_saturation -- SEED
//! EPISODES MODEL.onnx`. The policy drives; at each decision the teacher labels the state.
//! Prints, per bin of |label component| / v_max, the share of components and the mean of
//! student / label (1 = as fast as the teacher), and the same per base for the speed.

use cdpr_coordinator::avoidance::to_action;
use cdpr_coordinator::detour::{Detour, DetourConfig};
use cdpr_proto::NUM_BASES;
use cdpr_proto::params::Params;
use cdpr_sim::oac::{OacState, RewardStage};
use cdpr_train::env::{Env, EnvConfig, episode_seed};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let seed: u64 = args[1].parse()?;
    let episodes: u64 = args[2].parse()?;
    let mut student = cdpr_policy::runtime::SacPolicy::load(std::path::Path::new(&args[3]))?;
    let params = Params::default();
    let v_max = params.robot.v_max_mps as f32;
    let cfg = DetourConfig {
        clearance_m: 0.42,
        min_clearance_m: 0.40,
        ..DetourConfig::default()
    };
    let det = Detour::new(cfg, &params.robot);
    let bins = [0.0f32, 0.25, 0.5, 0.75, 0.9, 0.97, 1.01];
    let mut count = vec![0u64; bins.len() - 1];
    let mut ratio = vec![0f64; bins.len() - 1];
    let mut speed_count = vec![0u64; bins.len() - 1];
    let mut speed_ratio = vec![0f64; bins.len() - 1];
    for k in 0..episodes {
        let mut env = Env::new(
            EnvConfig::default(),
            params.clone(),
            RewardStage::Two,
            episode_seed(seed, k),
        );
        loop {
            let o = env.observe();
            let state = OacState(std::array::from_fn(|j| f64::from(o[j])));
            let label = to_action(&det.velocities(&state)).map(|x| x as f32);
            let a = student.act(&o)?;
            for j in 0..8 {
                let u = label[j].abs() / v_max;
                if u < 0.05 {
                    continue;
                }
                let b = bins.windows(2).position(|w| u >= w[0] && u < w[1]).unwrap();
                count[b] += 1;
                ratio[b] += f64::from(a[j] * label[j].signum() / label[j].abs());
            }
            for i in 0..NUM_BASES {
                let l = label[2 * i].hypot(label[2 * i + 1]);
                let s = a[2 * i].hypot(a[2 * i + 1]);
                let u = l / v_max;
                if u < 0.05 {
                    continue;
                }
                let b = bins.windows(2).position(|w| u >= w[0] && u < w[1]).unwrap();
                speed_count[b] += 1;
                speed_ratio[b] += f64::from(s.min(v_max) / l);
            }
            if env.step(&a).outcome.done() {
                break;
            }
        }
    }
    let total: u64 = count.iter().sum();
    for b in 0..count.len() {
        println!(
            "|label|/v_max {:.2}-{:.2}: components {:5.1}% student/label {:.3} | base speeds {:6} ratio {:.3}",
            bins[b],
            bins[b + 1],
            100.0 * count[b] as f64 / total as f64,
            ratio[b] / count[b].max(1) as f64,
            speed_count[b],
            speed_ratio[b] / speed_count[b].max(1) as f64
        );
    }
    Ok(())
}
