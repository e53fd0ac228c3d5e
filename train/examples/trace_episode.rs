//! Prints one evaluation episode of the detour teacher, decision by decision, to see how it
//! fails: `cargo run --release -p cdpr-train --example trace_episode -- SEED INDEX [DETOUR.toml]
//! [MODEL.onnx]`. With a model, the policy drives and each line also gives how far its
//! velocities are from the teacher's label of the same state (`err`, m/s, the largest of the
//! four bases) and the formation's mean radius. With `TRACE_FULL=1` in the environment each
//! decision also prints the observed state, the teacher's label and the action applied, in m/s.
//! The episodes are `EnvConfig::default()`'s, with `TRACE_LEAD=L` the obstacle led L s
//! (`obstacle_lead_s`) and with `TRACE_OVER=1` the choice of passing over (`over`).

use cdpr_coordinator::avoidance::to_action;
use cdpr_oac::{OacState, RewardStage};
use cdpr_proto::NUM_BASES;
use cdpr_proto::params::Params;
use cdpr_teacher::{Detour, DetourConfig};
use cdpr_train::env::{Env, EnvConfig, episode_seed};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let seed: u64 = args.get(1).map_or(Ok(77), |s| s.parse())?;
    let k: u64 = args.get(2).map_or(Ok(0), |s| s.parse())?;
    let cfg: DetourConfig = match args.get(3) {
        Some(p) => toml::from_str(&std::fs::read_to_string(p)?)?,
        None => DetourConfig::default(),
    };
    let mut student = match args.get(4) {
        Some(p) => Some(cdpr_policy::runtime::SacPolicy::load(
            std::path::Path::new(p),
        )?),
        None => None,
    };
    let params = Params::default();
    let det = Detour::new(cfg, &params.robot);
    let mut env_cfg = EnvConfig::default();
    if let Ok(l) = std::env::var("TRACE_LEAD") {
        env_cfg.obstacle_lead_s = l.parse()?;
    }
    if std::env::var("TRACE_OVER").is_ok() {
        env_cfg.over = Some(cdpr_oac::over::OverConfig::default());
    }
    let mut env = Env::new(
        env_cfg,
        params.clone(),
        RewardStage::Two,
        episode_seed(seed, k),
    );
    println!("{:?}", env.layout());
    loop {
        // The noisy observation, as the evaluation's controllers see it.
        let o = env.observe();
        let state = OacState(std::array::from_fn(|k| f64::from(o[k])));
        let v = det.velocities(&state);
        let mode = if det.passing_over(&state) {
            "over"
        } else {
            "round"
        };
        let label = to_action(&v).map(|x| x as f32);
        let (a, err) = match student.as_mut() {
            Some(p) => {
                let a = p.act(&o)?;
                let err = (0..NUM_BASES)
                    .map(|i| (a[2 * i] - label[2 * i]).hypot(a[2 * i + 1] - label[2 * i + 1]))
                    .fold(0.0f32, f32::max);
                (a, err)
            }
            None => (label, 0.0),
        };
        let w = env.world();
        let mp = w.platform().p;
        let radius = w
            .bases()
            .iter()
            .map(|b| (b.p.truncate() - mp.truncate()).length())
            .sum::<f64>()
            / NUM_BASES as f64;
        let obstacle = env.obstacle();
        let gaps: Vec<String> = w
            .bases()
            .iter()
            .map(|b| {
                format!(
                    "{:.2}",
                    (b.p.truncate() - obstacle.p.truncate()).length() - obstacle.radius_m()
                )
            })
            .collect();
        if std::env::var("TRACE_FULL").is_ok() {
            println!(
                "  state {:?}",
                o.iter().map(|x| format!("{x:.2}")).collect::<Vec<_>>()
            );
            println!(
                "  label {:?}",
                label.iter().map(|x| format!("{x:.2}")).collect::<Vec<_>>()
            );
            println!(
                "  act   {:?}",
                a.iter().map(|x| format!("{x:.2}")).collect::<Vec<_>>()
            );
        }
        let res = env.step(&a);
        println!(
            "{mode} mp ({:.2} {:.2} {:.3}) radius {radius:.3} err {err:.3} obst ({:.2} {:.2}) base-surface {:?} contact {:?} v0 ({:.2} {:.2})",
            mp.x,
            mp.y,
            mp.z,
            obstacle.p.x,
            obstacle.p.y,
            gaps,
            env.stats().contact_periods_by_kind,
            v[0].x,
            v[0].y
        );
        if res.outcome.done() {
            println!("{:?}", env.stats());
            break;
        }
    }
    Ok(())
}
