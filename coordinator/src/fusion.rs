//! Velocity fusion (Section III-B, eq. 13-14).

use cdpr_proto::NUM_BASES;
use cdpr_proto::params::FusionParams;
use glam::{DVec2, DVec3};

/// `alpha` of eq. 14 with the sign the paper's text describes (SPEC 10.1): the OAC dominates
/// when the obstacle's surface is nearer than `d_alpha`, the TTC far away:
/// `alpha = sigmoid(-(||p_o|| - d_o / 2 - d_alpha) / k_alpha)`, with `p_o` the obstacle's
/// bottom centre in `F_M` (its 3-D norm, as printed).
pub fn alpha(p_o_m: DVec3, d_o: f64, f: &FusionParams) -> f64 {
    let x = -(p_o_m.length() - 0.5 * d_o - f.d_alpha_m) / f.k_alpha_m;
    1.0 / (1.0 + (-x).exp())
}

/// eq. 13: `v* = alpha v_RL + (1 - alpha) v_TT`, per base.
pub fn fuse(
    alpha: f64,
    v_rl: &[DVec2; NUM_BASES],
    v_tt: &[DVec2; NUM_BASES],
) -> [DVec2; NUM_BASES] {
    std::array::from_fn(|i| alpha * v_rl[i] + (1.0 - alpha) * v_tt[i])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alpha_switches_at_d_alpha_with_the_texts_sign() {
        let f = FusionParams::default();
        // ||p_o|| - 0.16 = 0.80: alpha = 0.5.
        let p = DVec3::new(0.96, 0.0, 0.0);
        assert!((alpha(p, 0.32, &f) - 0.5).abs() < 1e-12);
        // One k_alpha nearer: sigmoid(1) = 0.731059; far away: TTC.
        assert!((alpha(DVec3::new(0.81, 0.0, 0.0), 0.32, &f) - 0.731_058_6).abs() < 1e-6);
        assert!(alpha(DVec3::new(3.0, 0.0, 0.0), 0.32, &f) < 1e-5);
        assert!(alpha(DVec3::new(0.2, 0.0, -0.26), 0.32, &f) > 0.98);
    }

    #[test]
    fn fusion_blends_per_base() {
        let rl = [DVec2::new(0.2, 0.0); 4];
        let tt = [DVec2::new(0.0, 0.1); 4];
        let v = fuse(0.25, &rl, &tt);
        assert!((v[3] - DVec2::new(0.05, 0.075)).length() < 1e-15);
    }
}
