//! The run's loop: collect, update (imitation or SAC), switch stages, evaluate, checkpoint,
//! report progress, and end the run.

use super::*;

impl Trainer {
    fn maybe_switch_stage(&mut self) {
        if self.stage != 1 {
            return;
        }
        let full = self.window.len() >= self.cfg.schedule.stage_window;
        let reach = self.window.iter().filter(|e| e.reached()).count() as f64
            / self.window.len().max(1) as f64;
        if (full && reach >= self.cfg.schedule.stage1_reach_rate)
            || self.sac.updates >= self.cfg.schedule.stage1_max_updates
        {
            self.stage = 2;
            self.stage2_from_update = Some(self.sac.updates);
            for e in self.envs.iter_mut() {
                e.set_stage(RewardStage::Two);
            }
            // The window now measures stage 2.
            self.window.clear();
        }
    }

    /// Runs until `max_updates`, `max_wall_s` or the success target; `log` gets each progress
    /// line; `save` gets each checkpoint and each new best policy.
    pub fn run(
        &mut self,
        mut log: impl FnMut(&str),
        mut save: impl FnMut(&Checkpoint, Option<&PolicyWeights>),
    ) -> TrainSummary {
        let start = Instant::now();
        let wall = |s: &Instant, before: f64| before + s.elapsed().as_secs_f64();
        let sched = self.cfg.schedule.clone();
        let mut last_progress = Instant::now();
        let next_multiple = |done: u64, every: u64| (done / every + 1) * every;
        let mut next_eval = next_multiple(self.total_updates(), sched.eval_every_updates);
        let mut next_ckpt = next_multiple(self.total_updates(), sched.checkpoint_every_updates);
        let mut updates_since_log = 0u64;
        let every = self.cfg.deploy.every_updates;
        let mut next_deploy = (every > 0).then(|| next_multiple(self.total_updates(), every));
        loop {
            let w = wall(&start, self.wall_before_s);
            let episodes_spent = sched.max_episodes > 0 && self.episodes >= sched.max_episodes;
            if self.total_updates() >= sched.max_updates || w >= sched.max_wall_s || episodes_spent
            {
                break;
            }
            self.collect();
            if self.replay.len() >= sched.warmup_transitions {
                let t = Instant::now();
                updates_since_log += if self.imitating() {
                    self.imitation_updates()
                } else {
                    self.sac_updates()
                };
                self.time.updates_s += t.elapsed().as_secs_f64();
            }
            self.maybe_average();
            self.maybe_switch_stage();
            if let Some(n) = next_deploy.filter(|n| self.imitating() && self.total_updates() >= *n)
            {
                next_deploy = Some(n + every);
                let t = Instant::now();
                let line = self.deploy_rollout();
                self.time.evaluation_s += t.elapsed().as_secs_f64();
                if let Some(line) = line {
                    log(&line);
                }
            }
            let w = wall(&start, self.wall_before_s);
            if self.total_updates() >= next_eval {
                next_eval += sched.eval_every_updates;
                if self.evaluate_and_save(w, &mut log, &mut save) {
                    break;
                }
            }
            if self.total_updates() >= next_ckpt {
                next_ckpt += sched.checkpoint_every_updates;
                save(&self.checkpoint(w), None);
            }
            if last_progress.elapsed().as_secs_f64() >= sched.progress_every_s {
                let dt = last_progress.elapsed().as_secs_f64();
                last_progress = Instant::now();
                let line = self.progress_line(w, updates_since_log as f64 / dt);
                log(&line);
                updates_since_log = 0;
            }
        }
        let w = wall(&start, self.wall_before_s);
        self.finish(w, &mut log, &mut save)
    }

    /// One step's behaviour-cloning updates of the imitation, each minibatch from the rollouts
    /// inside the coordinator (a share `deploy.bc_share` once they hold enough) or from the
    /// training episodes. Returns how many.
    fn imitation_updates(&mut self) -> u64 {
        let n = self.cfg.imitation.updates_per_step;
        for _ in 0..n {
            let t0 = Instant::now();
            let from_deploy = self.deploy_replay.len() >= self.cfg.deploy.min_states
                && self
                    .deploy_rng
                    .random_bool(self.cfg.deploy.bc_share.clamp(0.0, 1.0));
            self.sac.bc_clamp = self.bc_clamp();
            let replay = if from_deploy {
                &mut self.deploy_replay
            } else {
                &mut self.replay
            };
            let bc = self.sac.bc_update(replay, self.cfg.imitation.lr);
            self.update_ms.push(t0.elapsed().as_secs_f32() * 1e3);
            self.losses_finite &= bc.is_finite();
            self.last_stats.bc_loss = bc;
            self.bc_updates += 1;
        }
        n as u64
    }

    /// One step's SAC updates, with the behaviour-cloning term's weight of now and, after an
    /// imitation, the fine-tuning's settings (`finetune`). Returns how many.
    fn sac_updates(&mut self) -> u64 {
        let n = self.cfg.schedule.updates_per_step;
        for _ in 0..n {
            let t0 = Instant::now();
            self.sac.bc_weight = self.bc_weight_now() as f32;
            self.sac.bc_clamp = self.bc_clamp();
            if let (0, Some(v)) = (self.sac.updates, self.cfg.finetune.start_log_std) {
                let dev = self.sac.device().clone();
                self.sac
                    .actor
                    .set_constant_log_std(v as f32, &dev)
                    .expect("the actor's own head has its shape");
            }
            self.sac.train_actor = self.sac.updates >= self.cfg.finetune.critic_warmup_updates;
            self.sac.actor_lr =
                (self.cfg.finetune.actor_lr > 0.0).then_some(self.cfg.finetune.actor_lr);
            let st = self.sac.update(&self.replay);
            self.update_ms.push(t0.elapsed().as_secs_f32() * 1e3);
            self.losses_finite &= st.finite();
            self.last_stats = st;
        }
        n as u64
    }

    /// Evaluates the policy now, keeps it if it is the best candidate so far, logs the result
    /// and saves a checkpoint (with the policy if it is the new best). Returns whether the
    /// success target is reached.
    fn evaluate_and_save(
        &mut self,
        w: f64,
        log: &mut impl FnMut(&str),
        save: &mut impl FnMut(&Checkpoint, Option<&PolicyWeights>),
    ) -> bool {
        let t = Instant::now();
        let report = self.evaluate();
        self.time.evaluation_s += t.elapsed().as_secs_f64();
        let better = self.best.is_none_or(|(b, _)| report.success_rate >= b);
        // Candidates: the imitation's policies (the teacher weighs every cost) and stage 2's;
        // not stage 1's, which ignores most costs.
        let candidate = self.stage == 2 || self.imitating();
        if candidate && better {
            self.best = Some((report.success_rate, self.total_updates()));
            self.best_weights = Some(self.weights());
        }
        log(&format!(
            "eval @ {} updates: success {:.3} reach {:.3} collision {:.3} overstretch {:.3} return {:.0}{}",
            self.total_updates(),
            report.success_rate,
            report.reach_rate,
            report.collision_rate,
            report.overstretch_rate,
            report.mean_return,
            if candidate && better { " (best)" } else { "" }
        ));
        let done = candidate && report.success_rate >= self.cfg.schedule.stop_at_success;
        self.evals.push(EvalPoint {
            episode: self.episodes,
            updates: self.total_updates(),
            wall_s: w,
            report,
            output_gain: self.cfg.output.output_gain,
        });
        let ck = self.checkpoint(w);
        let best = if candidate && better {
            self.best_weights.as_ref()
        } else {
            None
        };
        save(&ck, best);
        done
    }

    /// The progress line: a new point of the training curve, and the learner's figures.
    fn progress_line(&mut self, w: f64, updates_per_s: f64) -> String {
        let p = self.window_point(w);
        self.curve.push(p);
        let st = self.last_stats;
        format!(
            "{} | episodes {} ({} by the teacher) | steps {}{} | updates {} ({:.1}/s) | return r2 {:.0} | reach {:.2} | success {:.2} | alpha {:.3} | q {:.1} | bc {:.4} | t {:.0}s (sim {:.0}, inference {:.0}, updates {:.0}, eval {:.0})",
            if self.imitating() {
                "imitation".to_string()
            } else {
                format!("stage {}", self.stage)
            },
            self.episodes,
            self.teacher.as_ref().map_or(0, |t| t.episodes()),
            self.transitions,
            if self.cfg.imitation.failure_replays > 0 {
                format!(" ({} of failures stored again)", self.failure_transitions)
            } else {
                String::new()
            },
            self.total_updates(),
            updates_per_s,
            p.mean_return_r2,
            p.reach_rate,
            p.success_rate,
            st.alpha,
            st.q_mean,
            st.bc_loss,
            w,
            self.time.simulation_s,
            self.time.inference_s,
            self.time.updates_s,
            self.time.evaluation_s
        )
    }

    /// The end of a run: with `schedule.export_last`, the last policy (the weight average where
    /// the run keeps one), evaluated if it was not yet, becomes the one to export; the last
    /// checkpoint is saved and the summary made.
    fn finish(
        &mut self,
        w: f64,
        log: &mut impl FnMut(&str),
        save: &mut impl FnMut(&Checkpoint, Option<&PolicyWeights>),
    ) -> TrainSummary {
        self.curve.push(self.window_point(w));
        let mut last = None;
        if self.cfg.schedule.export_last {
            // The run's last policy: the average of its samples where it keeps one.
            let averaged = match self.take_average() {
                Ok(n) => n,
                Err(e) => {
                    log(&format!("weight average not applied: {e}"));
                    None
                }
            };
            let gain = self.cfg.output.output_gain;
            if averaged.is_some()
                || self
                    .evals
                    .last()
                    .is_none_or(|e| e.updates != self.total_updates() || e.output_gain != gain)
            {
                let report = self.evaluate();
                let what = match averaged {
                    Some(n) => format!("the average of {n} policies"),
                    None => "the last".to_string(),
                };
                log(&format!(
                    "eval @ {} updates ({what}): success {:.3} reach {:.3} collision {:.3}",
                    self.total_updates(),
                    report.success_rate,
                    report.reach_rate,
                    report.collision_rate
                ));
                self.evals.push(EvalPoint {
                    episode: self.episodes,
                    updates: self.total_updates(),
                    wall_s: w,
                    report,
                    output_gain: gain,
                });
            }
            let success = self.evals.last().map_or(0.0, |e| e.report.success_rate);
            self.best = Some((success, self.total_updates()));
            self.best_weights = Some(self.weights());
            last = self.best_weights.clone();
        }
        save(&self.checkpoint(w), last.as_ref());
        let mut ms = self.update_ms.clone();
        ms.sort_by(f32::total_cmp);
        let best_eval = self
            .best
            .and_then(|(_, u)| self.evals.iter().rev().find(|e| e.updates == u).cloned());
        TrainSummary {
            config: self.cfg.clone(),
            updates: self.total_updates(),
            episodes: self.episodes,
            transitions: self.transitions,
            wall_s: w,
            stage2_from_update: self.stage2_from_update,
            best_eval,
            update_ms_median: ms.get(ms.len() / 2).map(|v| f64::from(*v)),
            losses_finite: self.losses_finite,
            curve: self.curve.clone(),
            evals: self.evals.clone(),
            time: self.time,
        }
    }
}
