//! The seven costs of the obstacle-avoidance controller (eq. 2-12) and the rewards of the two
//! training stages (eq. 18, 19), as pure functions of the state ([`crate::state::OacState`]).
//!
//! With SPEC section 10's readings:
//! - eq. 2: `f_target = ||p*_m||`.
//! - eq. 3-4: `f_bb = sum_i sum_{j != i} max(0, d_bb - ||p_i - p_j||)`; the double sum counts each
//!   unordered pair twice, as printed.
//! - eq. 5-6: `f_bo = sum_i max(0, d_bo - s_i)`, `s_i` the horizontal distance from the base
//!   centre to the cylinder's surface (SPEC 10.4; negative inside).
//! - eq. 7-8, 9-10: `f_min`, `f_max` on the horizontal base-to-MP distance (SPEC 10.3).
//! - eq. 11: `f_po = p_oz + h_o + d_po` if that is positive and the MP is over the footprint,
//!   `||[p_ox, p_oy]|| < d_o / 2`; else 0.
//! - eq. 12: `f_co = 1` if any cable (MP to anchor `p_i + [0, 0, eps4]`) touches the cylinder.
//! - eq. 18: `r1 = -(l_target f_target + l_bb f_bb + l_min f_min + l_co f_co)`.
//! - eq. 19: `r2 = -(all seven)`.

use cdpr_proto::NUM_BASES;
use cdpr_proto::params::{RewardParams, RobotParams};
use glam::DVec3;
use serde::{Deserialize, Serialize};

use crate::geometry::segment_hits_vertical_cylinder;
use crate::state::OacState;

/// The seven costs of eq. 2-12 at one state.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Costs {
    /// eq. 2, m.
    pub target: f64,
    /// eq. 3-4, m.
    pub bb: f64,
    /// eq. 5-6, m.
    pub bo: f64,
    /// eq. 7-8, m.
    pub min: f64,
    /// eq. 9-10, m.
    pub max: f64,
    /// eq. 11, m.
    pub po: f64,
    /// eq. 12, 0 or 1.
    pub co: f64,
}

/// The reward of each training stage (Section IV-C).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RewardStage {
    /// eq. 18: target, base-to-base, minimum distance, cable-obstacle.
    One,
    /// eq. 19: all seven costs.
    Two,
}

impl Costs {
    /// Evaluates eq. 2-12 at `s`.
    pub fn of(s: &OacState, reward: &RewardParams, robot: &RobotParams) -> Self {
        let bases: [DVec3; NUM_BASES] = std::array::from_fn(|i| s.base(i));
        let p_o = s.obstacle();
        let (d_o, h_o) = (s.diameter_m(), s.height_m());
        let r_o = 0.5 * d_o;

        // eq. 3-4: ordered pairs, as printed.
        let mut bb = 0.0;
        for i in 0..NUM_BASES {
            for j in 0..NUM_BASES {
                if i != j {
                    bb += (reward.d_bb_m - (bases[i] - bases[j]).length()).max(0.0);
                }
            }
        }
        let mut bo = 0.0;
        let mut min = 0.0;
        let mut max = 0.0;
        let mut co = 0.0;
        for b in &bases {
            // eq. 5-6 with SPEC 10.4: distance from the base centre to the cylinder's surface.
            let surface = (p_o.truncate() - b.truncate()).length() - r_o;
            bo += (reward.d_bo_m - surface).max(0.0);
            // eq. 7-10 with SPEC 10.3: horizontal distance to the MP (the origin of F_M).
            let horizontal = b.truncate().length();
            min += (reward.d_min_m - horizontal).max(0.0);
            max += (horizontal - reward.d_max_m).max(0.0);
            // eq. 12: the cable runs from the MP (origin) to the anchor above the base.
            let anchor = *b + DVec3::Z * robot.anchor_height_m;
            if segment_hits_vertical_cylinder(DVec3::ZERO, anchor, p_o, r_o, h_o) {
                co = 1.0;
            }
        }
        // eq. 11.
        let clear = p_o.z + h_o + reward.d_po_m;
        let po = if clear > 0.0 && p_o.truncate().length() < r_o {
            clear
        } else {
            0.0
        };
        Self {
            target: s.target().length(),
            bb,
            bo,
            min,
            max,
            po,
            co,
        }
    }

    /// The weighted sum `-sum lambda_k f_k` of the stage's costs (eq. 18 or 19).
    pub fn reward(&self, stage: RewardStage, w: &RewardParams) -> f64 {
        let shaped = w.lambda_target * self.target
            + w.lambda_bb * self.bb
            + w.lambda_min * self.min
            + w.lambda_co * self.co;
        match stage {
            RewardStage::One => -shaped,
            RewardStage::Two => {
                -(shaped + w.lambda_bo * self.bo + w.lambda_max * self.max + w.lambda_po * self.po)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::state::build_state;
    use crate::test_support::{Z_M, obstacle, snapshot};
    use cdpr_proto::frames::nominal_bases;
    use cdpr_proto::msg::ObstacleState;
    use glam::DVec2;

    /// The state of an MP at (1, 2) targeting itself, with bases `bases` and obstacle `o`.
    fn state_with(bases: [DVec3; 4], o: ObstacleState) -> OacState {
        build_state(
            &snapshot(bases, vec![o]),
            DVec3::new(1.0, 2.0, Z_M),
            &[0.0; 8],
            Some(&o),
        )
    }

    fn costs(s: &OacState) -> Costs {
        Costs::of(s, &RewardParams::default(), &RobotParams::default())
    }

    #[test]
    fn nominal_square_far_from_the_obstacle_costs_only_the_target() {
        let bases = nominal_bases(DVec2::new(1.0, 2.0), 0.29);
        let s = build_state(
            &snapshot(bases, vec![]),
            DVec3::new(1.3, 2.4, Z_M),
            &[0.0; 8],
            None,
        );
        let c = costs(&s);
        // ||(0.3, 0.4, 0)|| = 0.5; sides 0.41 > d_bb = 0.38; 0.29 in [0.2, 0.5]; no obstacle.
        assert!((c.target - 0.5).abs() < 1e-12);
        assert_eq!(
            Costs { target: 0.0, ..c },
            Costs::default(),
            "only the target costs"
        );
        let w = RewardParams::default();
        assert!((c.reward(RewardStage::One, &w) + 5.0).abs() < 1e-12);
        assert!((c.reward(RewardStage::Two, &w) + 5.0).abs() < 1e-12);
    }

    #[test]
    fn base_to_base_counts_ordered_pairs() {
        // Bases 1 and 2 0.30 m apart, the others far: 2 * (0.38 - 0.30) = 0.16.
        let mut bases = nominal_bases(DVec2::new(1.0, 2.0), 0.29);
        bases[0] = DVec3::new(1.15, 2.2, 0.0);
        bases[1] = DVec3::new(0.85, 2.2, 0.0);
        let s = build_state(
            &snapshot(bases, vec![]),
            DVec3::new(1.0, 2.0, Z_M),
            &[0.0; 8],
            None,
        );
        let c = costs(&s);
        assert!((c.bb - 0.16).abs() < 1e-12, "{c:?}");
        // Both are 0.2512 m from the MP horizontally: no f_min.
        assert_eq!(c.min, 0.0);
    }

    #[test]
    fn min_and_max_use_horizontal_distance() {
        let mut bases = nominal_bases(DVec2::new(1.0, 2.0), 0.29);
        bases[0] = DVec3::new(1.05, 2.0, 0.0); // 0.05 from the MP: f_min = 0.15
        bases[2] = DVec3::new(1.0, 1.4, 0.0); // 0.60 from the MP: f_max = 0.10
        let s = build_state(
            &snapshot(bases, vec![]),
            DVec3::new(1.0, 2.0, Z_M),
            &[0.0; 8],
            None,
        );
        let c = costs(&s);
        assert!(
            (c.min - 0.15).abs() < 1e-12 && (c.max - 0.10).abs() < 1e-12,
            "{c:?}"
        );
        // r1 = -(20 * 0.15 + bb) ; bb from base 1 (at 0.05 m) to bases 2 and 4 (0.2998 and
        // 0.2998 m... computed below) is positive too.
        assert!(c.bb > 0.0);
        let w = RewardParams::default();
        let r1 = c.reward(RewardStage::One, &w);
        assert!((r1 + 20.0 * 0.15 + 200.0 * c.bb).abs() < 1e-9);
        let r2 = c.reward(RewardStage::Two, &w);
        assert!((r2 - r1 + 20.0 * 0.10).abs() < 1e-9);
    }

    #[test]
    fn base_to_obstacle_uses_the_surface_distance() {
        let bases = nominal_bases(DVec2::new(1.0, 2.0), 0.29);
        // Obstacle of radius 0.16 whose surface is 0.05 m from base 1's centre, along +x.
        let b1 = bases[0];
        let o = obstacle(b1.x + 0.21, b1.y, 0.32, 0.2);
        let s = state_with(bases, o);
        let c = costs(&s);
        // f_bo = 0.20 - 0.05 = 0.15 from base 1; base 4 is 0.21^2 + 0.41^2 -> 0.4607 - 0.16 = 0.30 away.
        assert!((c.bo - 0.15).abs() < 1e-9, "{c:?}");
        assert_eq!(c.po, 0.0);
    }

    #[test]
    fn platform_over_the_obstacle_and_cable_contact() {
        let bases = nominal_bases(DVec2::new(1.0, 2.0), 0.29);
        // Low obstacle (0.15 m) right under the MP at 0.2629: p_oz + h + d_po = -0.2629 + 0.15
        // + 0.2 = 0.0871 > 0 and the MP is over the footprint.
        let o = obstacle(1.0, 2.0, 0.32, 0.15);
        let s = state_with(bases, o);
        let c = costs(&s);
        assert!((c.po - 0.087_103).abs() < 1e-6, "{c:?}");
        // Cables start at the MP, above the top: no contact.
        assert_eq!(c.co, 0.0);
        // A tall one (1.0 m) there swallows the MP and the cables.
        let o = obstacle(1.0, 2.0, 0.32, 1.0);
        let s = state_with(bases, o);
        let c = costs(&s);
        assert_eq!(c.co, 1.0);
        assert!((c.po - (1.0 + 0.2 - Z_M)).abs() < 1e-6);
        let w = RewardParams::default();
        // r1 has the 1000 of f_co but not f_po nor f_bo.
        let r1 = c.reward(RewardStage::One, &w);
        assert!((r1 + 1000.0 + 10.0 * c.target + 200.0 * c.bb + 20.0 * c.min).abs() < 1e-9);
    }
}
