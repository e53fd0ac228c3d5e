//! Motion-capture emulation: what a NOKOV-like system would publish of the true state, with
//! optional Gaussian noise, per-body dropout and latency (SPEC section 4). Deterministic for a
//! given seed.

use std::collections::VecDeque;

use cdpr_proto::msg::StateSnapshot;
use cdpr_proto::scenario::MocapSpec;
use glam::DVec3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// Turns true snapshots into measured ones.
#[derive(Debug, Clone)]
pub struct Mocap {
    spec: MocapSpec,
    delay_periods: usize,
    rng: ChaCha8Rng,
    noise: Option<Normal<f64>>,
    history: VecDeque<StateSnapshot>,
    last: Option<StateSnapshot>,
}

impl Mocap {
    /// An emulator publishing once per `period_s`; latency is rounded to whole periods.
    pub fn new(spec: &MocapSpec, period_s: f64, seed: u64) -> Self {
        let noise = (spec.noise_std_m > 0.0)
            .then(|| Normal::new(0.0, spec.noise_std_m).expect("validated noise std"));
        Self {
            spec: spec.clone(),
            delay_periods: (spec.latency_s / period_s).round() as usize,
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x6d6f_6361_7000_0001),
            noise,
            history: VecDeque::new(),
            last: None,
        }
    }

    /// The measurement published now, given the true state now.
    pub fn observe(&mut self, truth: &StateSnapshot) -> StateSnapshot {
        self.history.push_back(truth.clone());
        while self.history.len() > self.delay_periods + 1 {
            self.history.pop_front();
        }
        let delayed = &self.history[0];
        let mut out = delayed.clone();
        out.seq = truth.seq;
        // The published time is the time of the measurement, so that a receiver can tell its age.
        out.t_s = delayed.t_s;
        let mut jitter = |p: &mut DVec3, with_z: bool| {
            if let Some(n) = &self.noise {
                p.x += n.sample(&mut self.rng);
                p.y += n.sample(&mut self.rng);
                if with_z {
                    p.z += n.sample(&mut self.rng);
                }
            }
        };
        jitter(&mut out.mp, true);
        for b in &mut out.bases {
            jitter(b, false);
        }
        for o in &mut out.obstacles {
            jitter(&mut o.p, false);
        }
        if let Some(last) = &self.last
            && self.spec.dropout_prob > 0.0
        {
            let p = self.spec.dropout_prob;
            if self.rng.random_bool(p) {
                out.mp = last.mp;
            }
            for (b, lb) in out.bases.iter_mut().zip(&last.bases) {
                if self.rng.random_bool(p) {
                    *b = *lb;
                }
            }
            for o in &mut out.obstacles {
                if let Some(lo) = last.obstacles.iter().find(|l| l.id == o.id)
                    && self.rng.random_bool(p)
                {
                    o.p = lo.p;
                }
            }
        }
        self.last = Some(out.clone());
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cdpr_proto::msg::SCHEMA_VERSION;

    fn truth(k: u64) -> StateSnapshot {
        StateSnapshot {
            schema: SCHEMA_VERSION,
            seq: k,
            t_s: k as f64 * 0.02,
            mp: DVec3::new(k as f64 * 0.01, 0.0, 0.26),
            bases: [DVec3::ZERO; 4],
            obstacles: vec![],
        }
    }

    #[test]
    fn latency_delays_by_whole_periods() {
        let spec = MocapSpec {
            latency_s: 0.04,
            ..MocapSpec::default()
        };
        let mut m = Mocap::new(&spec, 0.02, 1);
        let outs: Vec<_> = (0..5).map(|k| m.observe(&truth(k))).collect();
        assert_eq!(outs[4].mp.x, 0.02); // measured two periods ago
        assert!((outs[4].t_s - 0.04).abs() < 1e-12);
        assert_eq!(outs[4].seq, 4);
    }

    #[test]
    fn noise_is_seeded_and_has_the_right_spread() {
        let spec = MocapSpec {
            noise_std_m: 0.002,
            ..MocapSpec::default()
        };
        let run = |seed| {
            let mut m = Mocap::new(&spec, 0.02, seed);
            (0..2000)
                .map(|_| m.observe(&truth(0)).mp.y)
                .collect::<Vec<_>>()
        };
        let a = run(7);
        assert_eq!(a, run(7));
        assert_ne!(a, run(8));
        let var = a.iter().map(|y| y * y).sum::<f64>() / a.len() as f64;
        assert!((var.sqrt() - 0.002).abs() < 0.0002, "std {}", var.sqrt());
    }

    #[test]
    fn dropout_repeats_the_last_value() {
        let spec = MocapSpec {
            dropout_prob: 1.0,
            ..MocapSpec::default()
        };
        let mut m = Mocap::new(&spec, 0.02, 1);
        m.observe(&truth(1));
        assert_eq!(m.observe(&truth(5)).mp.x, 0.01);
    }
}
