//! Model soups: the mean of the weights of several fine-tunes of one network (Wortsman et al.
//! 2022), written as one ONNX file with a record of its members.

use std::path::{Path, PathBuf};

use cdpr_policy::{PolicyWeights, onnx};
use serde::{Deserialize, Serialize};

use crate::config::TrainConfig;
use crate::error::TrainError;
use crate::files::{export_policy, read, write_json};

/// One member of a soup, as its record lists it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SoupMember {
    /// The file, as given.
    pub file: String,
    /// Its training configuration (from its metadata).
    pub config: TrainConfig,
}

/// What [`soup`] wrote: the members whose weights were averaged.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SoupRecord {
    /// The members, in the order given.
    pub members: Vec<SoupMember>,
}

/// Metadata key of a soup: the member files, JSON array.
pub const META_SOUP: &str = "cdpr.soup_members";

/// Where [`soup`] writes its record: `<out>.soup.json`.
pub fn soup_record_path(out: &Path) -> PathBuf {
    out.with_extension("soup.json")
}

/// The metadata entries that say what a network's input and output mean: members must agree
/// on each.
const MEANING: [&str; 4] = [
    onnx::META_LAYOUT,
    onnx::META_DECISION,
    onnx::META_OBSTACLE_LEAD,
    onnx::META_OVER_CHOICE,
];

/// `cdpr soup`: the mean of the members' weights ([`PolicyWeights::mean`]) as one ONNX file.
/// The members must agree on everything that says what the network's input and output mean:
/// the state layout, the decision period, the obstacle's lead, the choice of passing over and
/// the environment they were trained in (from which `cdpr eval` draws its episodes); the output
/// gain and normalisation are checked by the mean. The first member's training configuration
/// goes into the file, the members' names into [`META_SOUP`] and a record beside it. Nothing is
/// written when a member is refused.
pub fn soup(members: &[PathBuf], out: &Path) -> Result<SoupRecord, TrainError> {
    if members.len() < 2 {
        return Err(TrainError::SoupMembers(members.len()));
    }
    let mut imported = Vec::with_capacity(members.len());
    let mut configs = Vec::with_capacity(members.len());
    for p in members {
        let m = onnx::import(&read(p)?).map_err(|e| TrainError::from(e).in_file(p))?;
        let json = m
            .meta(onnx::META_TRAINING)
            .ok_or_else(|| TrainError::NoTrainingConfig(p.clone()))?;
        let cfg: TrainConfig =
            serde_json::from_str(json).map_err(|e| TrainError::TrainingConfig(e).in_file(p))?;
        imported.push(m);
        configs.push(cfg);
    }
    let env_json =
        |c: &TrainConfig| serde_json::to_value(&c.env).map_err(TrainError::TrainingConfig);
    let env0 = env_json(&configs[0])?;
    for (k, (m, cfg)) in imported.iter().zip(&configs).enumerate().skip(1) {
        for key in MEANING {
            if m.meta(key) != imported[0].meta(key) {
                return Err(TrainError::SoupMetadata {
                    member: members[k].clone(),
                    key,
                    value: m.meta(key).map(String::from),
                    first: members[0].clone(),
                    first_value: imported[0].meta(key).map(String::from),
                });
            }
        }
        if env_json(cfg)? != env0 {
            return Err(TrainError::SoupEnvironment {
                member: members[k].clone(),
                first: members[0].clone(),
            });
        }
    }
    let weights: Vec<PolicyWeights> = imported.into_iter().map(|m| m.weights).collect();
    let mean = PolicyWeights::mean(&weights)?;
    let record = SoupRecord {
        members: members
            .iter()
            .zip(configs)
            .map(|(p, config)| SoupMember {
                file: p.display().to_string(),
                config,
            })
            .collect(),
    };
    let names: Vec<&str> = record.members.iter().map(|m| m.file.as_str()).collect();
    let names = serde_json::to_string(&names).map_err(TrainError::TrainingConfig)?;
    export_policy(&mean, &record.members[0].config, out, &[(META_SOUP, names)])?;
    write_json(&soup_record_path(out), &record)?;
    Ok(record)
}
