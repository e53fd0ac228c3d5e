//! The flat layout of training settings older files use (every setting at the top level),
//! mapped onto the groups of [`super::TrainConfig`].

/// Each old top-level key, the group it belongs to, and its name there.
pub const FLAT_KEYS: &[(&str, &str, &str)] = &[
    ("envs", "schedule", "envs"),
    ("warmup_transitions", "schedule", "warmup_transitions"),
    ("updates_per_step", "schedule", "updates_per_step"),
    ("max_updates", "schedule", "max_updates"),
    ("max_wall_s", "schedule", "max_wall_s"),
    ("stage1_reach_rate", "schedule", "stage1_reach_rate"),
    ("stage_window", "schedule", "stage_window"),
    ("stage1_max_updates", "schedule", "stage1_max_updates"),
    ("eval_every_updates", "schedule", "eval_every_updates"),
    ("eval_episodes", "schedule", "eval_episodes"),
    ("eval_seed", "schedule", "eval_seed"),
    ("stop_at_success", "schedule", "stop_at_success"),
    (
        "checkpoint_every_updates",
        "schedule",
        "checkpoint_every_updates",
    ),
    ("progress_every_s", "schedule", "progress_every_s"),
    ("export_last", "schedule", "export_last"),
    ("potential_per_m", "shaping", "potential_per_m"),
    ("potential_margin_m", "shaping", "potential_margin_m"),
    ("curriculum_updates", "curriculum", "updates"),
    (
        "curriculum_start_lateral_m",
        "curriculum",
        "start_lateral_m",
    ),
    ("low_static_share", "curriculum", "low_static_share"),
    ("teacher", "imitation", "teacher"),
    ("detour", "imitation", "detour"),
    ("teacher_share", "imitation", "teacher_share"),
    ("teacher_share_final", "imitation", "teacher_share_final"),
    (
        "teacher_decay_updates",
        "imitation",
        "teacher_decay_updates",
    ),
    ("imitation_updates", "imitation", "updates"),
    (
        "imitation_updates_per_step",
        "imitation",
        "updates_per_step",
    ),
    ("imitation_lr", "imitation", "lr"),
    ("teacher_noise_mps", "imitation", "teacher_noise_mps"),
    ("policy_noise_mps", "imitation", "policy_noise_mps"),
    ("over_label_weight", "imitation", "over_label_weight"),
    ("start_label_weight", "imitation", "start_label_weight"),
    (
        "start_label_decisions",
        "imitation",
        "start_label_decisions",
    ),
    ("failure_replays", "imitation", "failure_replays"),
    ("bc_weight", "imitation", "bc_weight"),
    ("bc_weight_final", "imitation", "bc_weight_final"),
    ("bc_clamped", "imitation", "bc_clamped"),
    ("bc_priority", "imitation", "bc_priority"),
    ("critic_warmup_updates", "finetune", "critic_warmup_updates"),
    ("sac_actor_lr", "finetune", "actor_lr"),
    ("sac_start_log_std", "finetune", "start_log_std"),
    ("average_from_updates", "averaging", "from_updates"),
    ("average_every_updates", "averaging", "every_updates"),
    ("action_scale_factor", "output", "action_scale_factor"),
    ("output_gain", "output", "output_gain"),
];

/// Why a flat file could not be grouped.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum LegacyError {
    /// The settings are not a table.
    #[error("training settings must be a table")]
    NotATable,
    /// A file sets one setting both at the top level (old layout) and in its group.
    #[error("`{key}` is set both at the top level and as `{group}.{name}`: keep one")]
    Both {
        /// The old key.
        key: &'static str,
        /// Its group.
        group: &'static str,
        /// Its name in the group.
        name: &'static str,
    },
}

/// Moves every old top-level key of `v` into its group (creating the group's table where
/// needed); a grouped file passes unchanged.
pub fn group(v: &mut serde_json::Value) -> Result<(), LegacyError> {
    let top = v.as_object_mut().ok_or(LegacyError::NotATable)?;
    for &(key, group, name) in FLAT_KEYS {
        let Some(value) = top.remove(key) else {
            continue;
        };
        let table = top
            .entry(group)
            .or_insert_with(|| serde_json::Value::Object(Default::default()));
        let Some(table) = table.as_object_mut() else {
            // Not a table: leave it for the deserialiser to refuse with its type.
            top.insert(key.to_string(), value);
            continue;
        };
        if table.contains_key(name) {
            return Err(LegacyError::Both { key, group, name });
        }
        table.insert(name.to_string(), value);
    }
    Ok(())
}
