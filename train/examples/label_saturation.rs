//! How far the policy falls short of the teacher's speed, by how near the label is to the
//! tanh's asymptote: `cargo run --release -p cdpr-train --example label_saturation -- SEED
//! EPISODES MODEL.onnx`. The policy drives; at each decision the teacher labels the state.
//! Prints, per bin of |label component| / v_max, the share of components and the mean of
//! student / label (1 = as fast as the teacher), and the same per base for the speed; then, for
//! gains on the policy's output (`TrainConfig::output_gain`), the RMS distance of what the bases
//! would receive (each base's velocity times the gain, clamped to v_max) from the labels.

use cdpr_proto::NUM_BASES;
use cdpr_proto::params::Params;
use cdpr_teacher::{Detour, DetourConfig};
use cdpr_train::env::EnvConfig;
use cdpr_train::eval::labelled_episodes;

/// Gains on the policy's output compared.
const GAINS: [f64; 6] = [1.0, 1.02, 1.03, 1.04, 1.05, 1.08];

/// Bin edges of |label| / v_max.
const EDGES: [f32; 7] = [0.0, 0.25, 0.5, 0.75, 0.9, 0.97, 1.01];

/// Ratios student / label summed per bin of the label's size (labels below 5% of v_max are
/// left out: their ratio means nothing).
#[derive(Default)]
struct Bins {
    count: [u64; EDGES.len() - 1],
    sum: [f64; EDGES.len() - 1],
}

impl Bins {
    fn add(&mut self, u: f32, ratio: f32) {
        if u < 0.05 {
            return;
        }
        if let Some(b) = EDGES.windows(2).position(|w| u >= w[0] && u < w[1]) {
            self.count[b] += 1;
            self.sum[b] += f64::from(ratio);
        }
    }

    fn mean(&self, b: usize) -> f64 {
        self.sum[b] / self.count[b].max(1) as f64
    }
}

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
    let mut components = Bins::default();
    let mut speeds = Bins::default();
    let mut gain_sq = [0.0f64; GAINS.len()];
    let mut bases = 0u64;
    labelled_episodes(
        &det,
        &EnvConfig::default(),
        &params,
        seed,
        episodes,
        |_, step| {
            let (label, a) = (step.label, student.act(&step.obs)?);
            for j in 0..8 {
                // The student's component along the label's sign, per unit of the label.
                components.add(
                    label[j].abs() / v_max,
                    a[j] * label[j].signum() / label[j].abs(),
                );
            }
            for i in 0..NUM_BASES {
                let l = label[2 * i].hypot(label[2 * i + 1]);
                let s = a[2 * i].hypot(a[2 * i + 1]).min(v_max);
                speeds.add(l / v_max, s / l);
                let v = glam::DVec2::new(f64::from(a[2 * i]), f64::from(a[2 * i + 1]));
                let want = glam::DVec2::new(f64::from(label[2 * i]), f64::from(label[2 * i + 1]));
                for (sq, g) in gain_sq.iter_mut().zip(GAINS) {
                    *sq += ((v * g).clamp_length_max(f64::from(v_max)) - want).length_squared();
                }
                bases += 1;
            }
            Ok::<_, anyhow::Error>(a)
        },
    )?;
    let total: u64 = components.count.iter().sum();
    for b in 0..EDGES.len() - 1 {
        println!(
            "|label|/v_max {:.2}-{:.2}: components {:5.1}% student/label {:.3} | base speeds {:6} ratio {:.3}",
            EDGES[b],
            EDGES[b + 1],
            100.0 * components.count[b] as f64 / total as f64,
            components.mean(b),
            speeds.count[b],
            speeds.mean(b)
        );
    }
    for (sq, g) in gain_sq.iter().zip(GAINS) {
        println!(
            "gain {g:.2}: RMS distance of the clamped base velocities from the labels {:.4} m/s",
            (sq / bases.max(1) as f64).sqrt()
        );
    }
    Ok(())
}
