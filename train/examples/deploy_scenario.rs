//! Writes one of `cdpr eval --in-coordinator`'s random scenarios as a scenario file, to run it
//! on its own (`cdpr run FILE --in-process --plot ...`) and see how a failure happens:
//! `cargo run --release -p cdpr-train --example deploy_scenario -- SEED INDEX [MIX] > FILE.toml`,
//! MIX one of `paper` (the default), `two-obstacles`, `never-stops` (`--mix`).
//! The evaluation draws its scenarios with the default `DeployConfig` and the obstacle ranges of
//! the policy's `EnvConfig`, the defaults for the committed policy, as here.

use cdpr_train::deploy::{DeployConfig, ScenarioMix, random_scenario_of};
use cdpr_train::env::{EnvConfig, episode_seed};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let seed: u64 = args.get(1).map_or(Ok(2027), |s| s.parse())?;
    let index: u64 = args.get(2).map_or(Ok(0), |s| s.parse())?;
    let mix = match args.get(3).map(String::as_str) {
        None | Some("paper") => ScenarioMix::Paper,
        Some("two-obstacles") => ScenarioMix::TwoObstacles,
        Some("never-stops") => ScenarioMix::NeverStops,
        Some(other) => anyhow::bail!("unknown mix {other:?}: paper, two-obstacles or never-stops"),
    };
    let mut rng = ChaCha8Rng::seed_from_u64(episode_seed(seed, index));
    let scenario = random_scenario_of(
        &DeployConfig::default(),
        &EnvConfig::default(),
        mix,
        &mut rng,
    )?;
    print!("{}", toml::to_string(&scenario)?);
    Ok(())
}
