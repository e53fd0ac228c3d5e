//! The teacher as a component of the run (DAgger, Ross et al. 2011): the scripted detour
//! planner (`cdpr_teacher`) labels every state the run stores with its action, drives a share
//! of the episodes (all of the warm-up's), and weighs its labels in the behaviour-cloning loss.

use cdpr_oac::{ACTION_DIM, OacState, STATE_DIM};
use cdpr_proto::params::RobotParams;
use cdpr_teacher::Detour;

use crate::config::Imitation;

/// `a` at `f = 0`, `b` at `f = 1`, linear in between (the run's schedules).
pub fn lerp(a: f64, b: f64, f: f64) -> f64 {
    a + f * (b - a)
}

/// A teacher's velocities (m/s) in the policy's [-1, 1] action units.
pub fn unit_action(v_mps: [f32; ACTION_DIM], scale_mps: f32) -> [f32; ACTION_DIM] {
    v_mps.map(|x| (x / scale_mps).clamp(-1.0, 1.0))
}

/// The teacher of one run, with its schedule.
#[derive(Debug, Clone)]
pub struct Demonstrator {
    detour: Detour,
    cfg: Imitation,
    /// Whether it drives each environment's current episode.
    drives: Vec<bool>,
    /// Episodes it drove.
    episodes: u64,
}

impl Demonstrator {
    /// The teacher of `cfg` for this robot and `envs` environments, if the run has one
    /// (`cfg.teacher`); it drives every environment's first episode.
    pub fn new(cfg: &Imitation, robot: &RobotParams, envs: usize) -> Option<Self> {
        cfg.teacher.then(|| Self {
            detour: Detour::new(cfg.detour.clone(), robot),
            cfg: cfg.clone(),
            drives: vec![true; envs],
            episodes: 0,
        })
    }

    /// The planner itself.
    pub fn detour(&self) -> &Detour {
        &self.detour
    }

    /// Whether it drives environment `k`'s current episode.
    pub fn drives(&self, k: usize) -> bool {
        self.drives[k]
    }

    /// Environment `k`'s episode ended: counts it if the teacher drove it, and says whether
    /// the teacher drives the next one.
    pub fn episode_ended(&mut self, k: usize, drives_next: bool) {
        if self.drives[k] {
            self.episodes += 1;
        }
        self.drives[k] = drives_next;
    }

    /// Episodes it drove.
    pub fn episodes(&self) -> u64 {
        self.episodes
    }

    /// Where its schedule stands after `sac_updates`: 0 at the end of the warm-up, 1 after
    /// `teacher_decay_updates`.
    fn progress(&self, sac_updates: u64) -> f64 {
        if self.cfg.teacher_decay_updates == 0 {
            return 1.0;
        }
        (sac_updates as f64 / self.cfg.teacher_decay_updates as f64).min(1.0)
    }

    /// Share of new episodes it drives: all during the warm-up, then from `teacher_share` to
    /// `teacher_share_final`.
    pub fn share_now(&self, warming_up: bool, sac_updates: u64) -> f64 {
        if warming_up {
            return 1.0;
        }
        lerp(
            self.cfg.teacher_share,
            self.cfg.teacher_share_final,
            self.progress(sac_updates),
        )
    }

    /// The behaviour-cloning weight in SAC's policy loss after `sac_updates`.
    pub fn bc_weight_now(&self, sac_updates: u64) -> f64 {
        lerp(
            self.cfg.bc_weight,
            self.cfg.bc_weight_final,
            self.progress(sac_updates),
        )
    }

    /// Its labels of the observations, in the policy's [-1, 1] units for the action scale
    /// `scale_mps`.
    pub fn labels(&mut self, obs: &[[f32; STATE_DIM]], scale_mps: f32) -> Vec<[f32; ACTION_DIM]> {
        use crate::eval::BatchPolicy;
        self.detour
            .act_batch(obs)
            .into_iter()
            .map(|v| unit_action(v, scale_mps))
            .collect()
    }

    /// The weight of its label of observation `o` in the behaviour-cloning loss:
    /// `over_label_weight` where it passes over (else 1), times `start_label_weight` where
    /// `decision` (of a training episode; `None`: a rollout in the coordinator) is one of the
    /// first `start_label_decisions`.
    pub fn label_weight(&self, o: &[f32; STATE_DIM], decision: Option<u32>) -> f32 {
        let start = match decision {
            Some(k) if k < self.cfg.start_label_decisions => self.cfg.start_label_weight as f32,
            _ => 1.0,
        };
        start * self.over_weight(o)
    }

    fn over_weight(&self, o: &[f32; STATE_DIM]) -> f32 {
        let over = self.cfg.over_label_weight != 1.0
            && self
                .detour
                .passing_over(&OacState(std::array::from_fn(|j| f64::from(o[j]))));
        if over {
            self.cfg.over_label_weight as f32
        } else {
            1.0
        }
    }
}
