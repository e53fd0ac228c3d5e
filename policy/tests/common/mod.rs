//! Helpers shared by the policy crate's tests.

use cdpr_policy::Dense;

/// A layer of deterministic, varied weights (`k` shifts the pattern).
pub fn dense(d_in: usize, d_out: usize, k: f32) -> Dense {
    Dense {
        d_in,
        d_out,
        w: (0..d_in * d_out)
            .map(|i| ((i as f32) * 0.37 + k).sin() * 0.2)
            .collect(),
        b: (0..d_out)
            .map(|i| (i as f32 * 0.1 + k).cos() * 0.05)
            .collect(),
    }
}
