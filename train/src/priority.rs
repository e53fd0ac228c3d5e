//! Prioritised sampling of a replay buffer's slots (Schaul et al. 2016, "Prioritized Experience
//! Replay"), here for the imitation: a labelled state is drawn with probability proportional to
//! `(w e + eps)^alpha`, `e` its squared distance from the teacher's label when it was last
//! drawn, `w` its label weight. States the policy has not learned (those beside an obstacle that
//! moved in, where the students drift off their teacher) are then drawn more often than the
//! many it already fits. A new state gets the largest priority seen, so it is drawn soon.

use serde::{Deserialize, Serialize};

/// A binary sum tree over `capacity` non-negative weights: set a weight and draw an index in
/// proportion to the weights, both in O(log capacity).
#[derive(Debug, Clone, PartialEq)]
pub struct SumTree {
    /// Leaves (a power of two, at least `capacity`).
    leaves: usize,
    /// `tree[1]` is the total, `tree[i]` the sum of `tree[2i]` and `tree[2i + 1]`, the leaves at
    /// `leaves..2 leaves`.
    tree: Vec<f64>,
}

impl SumTree {
    /// All weights zero.
    pub fn new(capacity: usize) -> Self {
        let leaves = capacity.max(1).next_power_of_two();
        Self {
            leaves,
            tree: vec![0.0; 2 * leaves],
        }
    }

    /// The sum of all weights.
    pub fn total(&self) -> f64 {
        self.tree[1]
    }

    /// Weight `i`.
    pub fn get(&self, i: usize) -> f64 {
        self.tree[self.leaves + i]
    }

    /// Sets weight `i` (non-negative and finite; anything else counts as 0). The parents are
    /// summed again from their children, so rounding does not accumulate over many updates.
    pub fn set(&mut self, i: usize, w: f64) {
        let mut k = self.leaves + i;
        self.tree[k] = if w.is_finite() && w > 0.0 { w } else { 0.0 };
        while k > 1 {
            k /= 2;
            self.tree[k] = self.tree[2 * k] + self.tree[2 * k + 1];
        }
    }

    /// The index whose cumulative range holds `u` (in `[0, total)`; values outside are
    /// clamped), never one of weight zero while the total is positive.
    pub fn find(&self, u: f64) -> usize {
        let mut u = u.clamp(0.0, self.total());
        let mut k = 1;
        while k < self.leaves {
            let left = self.tree[2 * k];
            // Go right when u lies past the left subtree, or the left one is empty.
            if (u >= left && self.tree[2 * k + 1] > 0.0) || left <= 0.0 {
                u -= left;
                k = 2 * k + 1;
            } else {
                k *= 2;
            }
        }
        k - self.leaves
    }
}

/// How strongly the imitation prefers the states it fits worst (`TrainConfig::bc_priority`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PriorityConfig {
    /// Exponent of the priority: 0 draws uniformly, 1 in proportion to the error.
    pub alpha: f64,
    /// Exponent of the importance weights `(N P(i))^-beta / max` that undo the preference in
    /// the loss's expectation: 0 keeps it (the loss itself then weighs the hard states more),
    /// 1 undoes it fully (only the variance changes).
    pub beta: f64,
    /// Added to each error before the exponent, so that a state fitted exactly is still drawn.
    pub eps: f64,
}

impl Default for PriorityConfig {
    fn default() -> Self {
        Self {
            alpha: 0.0,
            beta: 0.0,
            eps: 1e-4,
        }
    }
}

impl PriorityConfig {
    /// Whether it changes anything (else the sampling stays uniform).
    pub fn enabled(&self) -> bool {
        self.alpha > 0.0
    }
}

/// The priorities of a replay buffer's slots.
#[derive(Debug, Clone, PartialEq)]
pub struct Priorities {
    /// The settings.
    pub cfg: PriorityConfig,
    pub(crate) tree: SumTree,
    /// The largest priority set so far: a new state's.
    max: f64,
}

impl Priorities {
    /// Priorities for `capacity` slots, all empty.
    pub fn new(cfg: PriorityConfig, capacity: usize) -> Self {
        Self {
            cfg,
            tree: SumTree::new(capacity),
            max: 1.0,
        }
    }

    /// A newly stored state in slot `i`: the largest priority seen.
    pub fn stored(&mut self, i: usize) {
        self.tree.set(i, self.max);
    }

    /// Slot `i`'s state was drawn and showed weighted error `e`.
    pub fn observed(&mut self, i: usize, e: f64) {
        let p = (e.max(0.0) + self.cfg.eps).powf(self.cfg.alpha);
        if p.is_finite() {
            self.max = self.max.max(p);
            self.tree.set(i, p);
        }
    }

    /// `n` slots drawn in proportion to their priorities, one from each of `n` equal strata of
    /// the total (less variance than `n` independent draws), with their importance weights
    /// (`len` slots held; the weights' largest is 1).
    pub fn draw(&self, n: usize, len: usize, rng: &mut impl rand::Rng) -> (Vec<usize>, Vec<f32>) {
        let total = self.tree.total();
        let idx: Vec<usize> = (0..n)
            .map(|j| {
                let u = (j as f64 + rng.random::<f64>()) * total / n as f64;
                self.tree.find(u).min(len.saturating_sub(1))
            })
            .collect();
        let weights = if self.cfg.beta == 0.0 || total <= 0.0 {
            vec![1.0; n]
        } else {
            let w: Vec<f64> = idx
                .iter()
                .map(|&i| {
                    let p = self.tree.get(i) / total;
                    (len as f64 * p).powf(-self.cfg.beta)
                })
                .collect();
            let max = w.iter().copied().fold(f64::MIN_POSITIVE, f64::max);
            w.iter().map(|v| (v / max) as f32).collect()
        };
        (idx, weights)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn the_tree_sums_its_weights_and_finds_each_range() {
        let mut t = SumTree::new(5);
        for (i, w) in [1.0, 0.0, 2.0, 3.0, 4.0].into_iter().enumerate() {
            t.set(i, w);
        }
        assert_eq!(t.total(), 10.0);
        // Cumulative ranges: 0 [0,1), 2 [1,3), 3 [3,6), 4 [6,10); 1 is empty.
        let found: Vec<usize> = [0.0, 0.99, 1.0, 2.5, 3.0, 5.9, 6.0, 9.99, 10.0, 42.0]
            .into_iter()
            .map(|u| t.find(u))
            .collect();
        assert_eq!(found, vec![0, 0, 2, 2, 3, 3, 4, 4, 4, 4]);
        t.set(4, f64::NAN);
        assert_eq!(t.total(), 6.0);
        assert_eq!(t.find(5.99), 3);
        assert_eq!(t.find(6.0), 3, "an empty leaf is never found");
    }

    #[test]
    fn draws_follow_the_priorities_and_the_weights_undo_them() {
        let cfg = PriorityConfig {
            alpha: 1.0,
            beta: 1.0,
            eps: 1e-9,
        };
        let mut p = Priorities::new(cfg, 4);
        for (i, e) in [1.0, 1.0, 1.0, 5.0].into_iter().enumerate() {
            p.stored(i);
            p.observed(i, e);
        }
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut count = [0usize; 4];
        let mut weight = [0.0f32; 4];
        for _ in 0..2000 {
            let (idx, w) = p.draw(8, 4, &mut rng);
            for (i, w) in idx.into_iter().zip(w) {
                count[i] += 1;
                weight[i] = w;
            }
        }
        // Slot 3 holds 5/8 of the total.
        let share = count[3] as f64 / 16_000.0;
        assert!((share - 0.625).abs() < 0.01, "share {share}");
        // Its importance weight is 1/5 of the others' (beta 1).
        assert!((weight[3] / weight[0] - 0.2).abs() < 1e-5);
        assert_eq!(weight[0], 1.0);
    }

    #[test]
    fn a_new_state_takes_the_largest_priority_and_a_fitted_one_keeps_a_little() {
        let cfg = PriorityConfig {
            alpha: 0.5,
            ..PriorityConfig::default()
        };
        let mut p = Priorities::new(cfg, 3);
        p.stored(0);
        p.observed(0, 16.0);
        p.stored(1);
        assert_eq!(p.tree.get(1), p.tree.get(0));
        assert!((p.tree.get(0) - (16.0f64 + 1e-4).sqrt()).abs() < 1e-12);
        p.observed(1, 0.0);
        assert!((p.tree.get(1) - 1e-2).abs() < 1e-12);
        let (idx, w) = p.draw(2000, 2, &mut ChaCha8Rng::seed_from_u64(1));
        assert!(idx.contains(&1), "a fitted state is still drawn");
        assert!(idx.iter().all(|&i| i < 2));
        assert!(w.iter().all(|&w| w == 1.0), "beta 0: no importance weights");
    }
}
