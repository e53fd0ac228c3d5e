//! The run's experience: each step of the environments (the teacher's or the policy's actions,
//! the shaped rewards, the transitions stored, the finished episodes reset) and the rollouts of
//! the policy inside the full coordinator, labelled by the teacher.

use super::*;

impl Trainer {
    /// One step of every environment: act, store the transitions, reset finished episodes.
    pub(super) fn collect(&mut self) {
        if self.obs.len() != self.envs.len() {
            self.obs = self.envs.iter_mut().map(|e| e.observe()).collect();
        }
        let t_infer = Instant::now();
        let x = self.sac.normalise(&self.obs);
        let scale = self.action_scale_mps();
        let warming_up = self.replay.len() < self.cfg.schedule.warmup_transitions;
        let mut actions = if warming_up && self.teacher.is_none() {
            self.sac.random_actions(self.obs.len())
        } else {
            // Imitation labels the policy's own mistakes (DAgger): its mean action.
            self.sac.act(&x, self.imitating())
        };
        // The teacher's label of every observation, in the policy's [-1, 1] units.
        let labels: Vec<Option<[f32; ACTION_DIM]>> = match self.teacher.as_mut() {
            Some(t) => t.labels(&self.obs, scale).into_iter().map(Some).collect(),
            None => vec![None; self.obs.len()],
        };
        let label_w: Vec<f32> = self
            .obs
            .iter()
            .zip(&labels)
            .zip(&self.envs)
            .map(|((o, l), env)| match l {
                Some(_) => self.label_weight(o, Some(env.decisions())),
                None => 0.0,
            })
            .collect();
        let teacher_noise = (self.cfg.imitation.teacher_noise_mps / f64::from(scale)) as f32;
        let policy_noise = if self.imitating() {
            (self.cfg.imitation.policy_noise_mps / f64::from(scale)) as f32
        } else {
            0.0
        };
        for (k, a) in actions.iter_mut().enumerate() {
            let noise = match (self.teacher_drives(k), labels[k]) {
                (true, Some(l)) => {
                    *a = l;
                    teacher_noise
                }
                _ => policy_noise,
            };
            if noise > 0.0 {
                for x in a.iter_mut() {
                    let e: f32 = self.rng.sample(StandardNormal);
                    *x = (*x + noise * e).clamp(-1.0, 1.0);
                }
            }
        }
        self.time.inference_s += t_infer.elapsed().as_secs_f64();
        let t_sim = Instant::now();
        let share = self.teacher_share_now();
        let (k_phi, gamma) = (
            self.cfg.shaping.potential_per_m,
            f64::from(self.cfg.sac.gamma),
        );
        let lateral = self.curriculum_lateral_m();
        for (k, env) in self.envs.iter_mut().enumerate() {
            let a = actions[k];
            let margin = self.cfg.shaping.potential_margin_m;
            let phi = -k_phi * detour_distance_m(env, margin);
            let r = env.step(&a.map(|v| v * scale));
            let phi2 = if r.outcome.terminal() {
                0.0
            } else {
                -k_phi * detour_distance_m(env, margin)
            };
            let shaped = r.reward + gamma * phi2 - phi;
            let s2 = env.observe();
            let s2n = self.sac.normaliser.apply(&s2);
            let tr = Transition {
                s: x[k],
                a,
                r: shaped as f32,
                s2: std::array::from_fn(|j| s2n[j]),
                discount: if r.outcome.terminal() {
                    0.0
                } else {
                    gamma as f32
                },
                teacher: labels[k].unwrap_or([0.0; ACTION_DIM]),
                teacher_w: label_w[k],
            };
            self.transitions += 1;
            let teacher_drives = self.teacher.as_ref().is_some_and(|t| t.drives(k));
            let pending = &mut self.pending[k];
            pending.push_back(tr);
            for tr in n_step_ready(pending, self.cfg.schedule.n_step, r.outcome.done()) {
                self.replay.push(&tr);
                if self.cfg.imitation.failure_replays > 0 && !teacher_drives {
                    self.episode[k].push(tr);
                }
            }
            if r.outcome.done() {
                self.episodes += 1;
                let failed = !teacher_drives && !env.stats().success();
                let episode = std::mem::take(&mut self.episode[k]);
                if failed {
                    for _ in 0..self.cfg.imitation.failure_replays {
                        episode.iter().for_each(|t| self.replay.push(t));
                    }
                    self.failure_transitions +=
                        (episode.len() * self.cfg.imitation.failure_replays) as u64;
                }
                // The windows (stage switch, curve) measure the policy's own episodes.
                if !teacher_drives {
                    self.window.push_back(*env.stats());
                    if self.window.len() > self.cfg.schedule.stage_window {
                        self.window.pop_front();
                    }
                }
                if let Some(t) = self.teacher.as_mut() {
                    let next = self.rng.random_bool(share);
                    t.episode_ended(k, next);
                }
                env.set_lateral_offset_m(lateral);
                env.set_low_static_share(self.cfg.curriculum.low_static_share);
                env.reset();
                self.obs[k] = env.observe();
            } else {
                // The next state this environment's policy sees is the one just stored.
                self.obs[k] = s2;
            }
        }
        self.time.simulation_s += t_sim.elapsed().as_secs_f64();
    }

    /// One rollout of the current policy inside the coordinator (`crate::deploy`); its labelled
    /// states go to the deployment buffer. Returns the log line.
    pub(super) fn deploy_rollout(&mut self) -> Option<String> {
        let teacher = self.teacher.as_ref()?.detour().clone();
        let (mix, scenario) =
            match rollout_scenario(&self.cfg.deploy, &self.cfg.env, &mut self.deploy_rng) {
                Ok(s) => s,
                Err(e) => return Some(format!("deploy rollout failed: {e}")),
            };
        let result = rollout(
            &scenario,
            self.weights(),
            teacher,
            &self.cfg.env,
            &self.cfg.deploy,
        );
        let (labels, summary) = match result {
            Ok(r) => r,
            Err(e) => return Some(format!("deploy rollout failed: {e}")),
        };
        let scale = self.action_scale_mps();
        let states: Vec<[f32; STATE_DIM]> = labels.iter().map(|(s, _)| *s).collect();
        for (s, (raw, label)) in self.sac.normalise(&states).into_iter().zip(&labels) {
            let l = unit_action(*label, scale);
            self.deploy_replay.push(&Transition {
                s,
                a: l,
                r: 0.0,
                s2: s,
                discount: 0.0,
                teacher: l,
                teacher_w: self.label_weight(raw, None),
            });
        }
        self.deploy_rollouts += 1;
        let contacts: u64 = summary.collisions.values().sum();
        Some(format!(
            "deploy rollout {} ({}): {} labelled states ({} held) | contact periods {} | goal {} | final error {:.2} m",
            self.deploy_rollouts,
            mix.name(),
            labels.len(),
            self.deploy_replay.len(),
            contacts,
            summary.reached_goal,
            summary.final_error_m
        ))
    }
}

/// The n-step transitions that `pending` (one environment's one-step transitions, oldest first)
/// completes: the oldest once `n` are held, or all of them when the episode has ended
/// (`episode_done`), each folded up to the episode's last transition. Those returned leave
/// `pending`.
fn n_step_ready(
    pending: &mut VecDeque<Transition>,
    n: usize,
    episode_done: bool,
) -> Vec<Transition> {
    let mut out = Vec::new();
    if episode_done {
        while !pending.is_empty() {
            out.push(fold(pending.make_contiguous()));
            pending.pop_front();
        }
    } else if pending.len() >= n.max(1) {
        out.push(fold(&pending.make_contiguous()[..n.max(1)]));
        pending.pop_front();
    }
    out
}

/// One transition from consecutive ones of an episode: the first's state, action and label, the
/// discounted sum of their rewards, the last's next state, and the product of their discounts
/// (0 if the last reached a terminal state). One transition folds to itself.
fn fold(steps: &[Transition]) -> Transition {
    let mut out = steps[0];
    let mut r = 0.0f32;
    let mut discount = 1.0f32;
    for t in steps {
        r += discount * t.r;
        discount *= t.discount;
    }
    let last = steps[steps.len() - 1];
    out.r = r;
    out.s2 = last.s2;
    out.discount = discount;
    out
}

/// The shaping potential's distance: from the MP to the target, horizontally, the shortest way
/// around the obstacle's disk inflated by `margin_m`, plus the height difference.
pub fn detour_distance_m(env: &Env, margin_m: f64) -> f64 {
    let mp = env.world().platform().p;
    let t = env.target();
    let o = env.obstacle();
    let r = o.radius_m() + margin_m;
    cdpr_oac::geometry::geodesic_around_disk(mp.truncate(), t.truncate(), o.p.truncate(), r)
        + (t.z - mp.z).abs()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn step(r: f32, discount: f32, s2: f32) -> Transition {
        Transition {
            s: [r; STATE_DIM],
            a: [0.0; ACTION_DIM],
            r,
            s2: [s2; STATE_DIM],
            discount,
            teacher: [0.0; ACTION_DIM],
            teacher_w: 0.0,
        }
    }

    #[test]
    fn one_step_transitions_pass_through_unchanged() {
        let mut q = VecDeque::new();
        let t = step(-2.0, 0.99, 5.0);
        q.push_back(t);
        assert_eq!(n_step_ready(&mut q, 1, false), vec![t]);
        assert!(q.is_empty());
    }

    #[test]
    fn three_step_returns_sum_discounted_rewards_and_bootstrap_three_decisions_later() {
        let mut q = VecDeque::new();
        q.push_back(step(1.0, 0.5, 1.0));
        assert!(n_step_ready(&mut q, 3, false).is_empty());
        q.push_back(step(2.0, 0.5, 2.0));
        assert!(n_step_ready(&mut q, 3, false).is_empty());
        q.push_back(step(4.0, 0.5, 3.0));
        let out = n_step_ready(&mut q, 3, false);
        assert_eq!(out.len(), 1);
        // 1 + 0.5 * 2 + 0.25 * 4, bootstrapped from the third's next state with 0.5^3.
        assert_eq!(out[0].r, 3.0);
        assert_eq!(out[0].discount, 0.125);
        assert_eq!(out[0].s2[0], 3.0);
        assert_eq!(out[0].s[0], 1.0);
        assert_eq!(q.len(), 2);
    }

    #[test]
    fn an_ended_episode_flushes_every_pending_transition_without_bootstrap_past_a_terminal() {
        let mut q = VecDeque::new();
        q.push_back(step(1.0, 0.5, 1.0));
        assert!(n_step_ready(&mut q, 3, false).is_empty());
        q.push_back(step(2.0, 0.0, 2.0)); // terminal
        let out = n_step_ready(&mut q, 3, true);
        assert_eq!(out.len(), 2);
        assert_eq!((out[0].r, out[0].discount), (2.0, 0.0));
        assert_eq!((out[1].r, out[1].discount), (2.0, 0.0));
        assert!(q.is_empty());
        // A truncated episode (the last not terminal) still bootstraps, over fewer decisions.
        q.push_back(step(1.0, 0.5, 1.0));
        q.push_back(step(2.0, 0.5, 2.0));
        let out = n_step_ready(&mut q, 3, true);
        assert_eq!((out[0].r, out[0].discount), (2.0, 0.25));
        assert_eq!((out[1].r, out[1].discount), (2.0, 0.5));
    }
}
