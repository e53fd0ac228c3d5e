//! Going round the obstacle: the MP along the path round its disk, the formation opening a gap
//! that faces it.

use std::f64::consts::{PI, TAU};

use cdpr_oac::OacState;
use cdpr_proto::NUM_BASES;
use glam::DVec2;

use crate::Detour;
use crate::formation::{Plan, mp_height};
use crate::path::path_around_disk_on;

impl Detour {
    /// Going round: see the module's description.
    pub(crate) fn plan_around(&self, state: &OacState) -> Plan {
        let c = &self.config;
        let t3 = state.target();
        let t = t3.truncate();
        let o3 = state.obstacle();
        let o = o3.truncate();
        let r_o = 0.5 * state.diameter_m();
        let target_z = mp_height(state) + t3.z;

        // 1. The MP's path. The side of the detour: the one the formation is already moving to
        // (its mean velocity of the previous decision, which is part of the state), else the
        // shorter one. A policy that imitates this commits to a side instead of averaging the
        // two when the obstacle is dead ahead.
        // The disk never reaches out past the MP itself (an MP already closer, e.g. coming back
        // to a path that runs past the obstacle, keeps its distance instead of being pushed out
        // and round again), nor closer to the obstacle than `min_clearance_m`, and always
        // leaves the target outside.
        let disk = (r_o + c.clearance_m)
            .min(o.length() - 0.02)
            .max(r_o + c.min_clearance_m)
            .min((t - o).length() - c.target_margin_m)
            .max(0.0);
        let moving = (0..NUM_BASES).map(|i| state.prev_action(i)).sum::<DVec2>() / NUM_BASES as f64;
        let side = (moving.length() > c.commit_speed_mps).then(|| {
            let (ccw, _) = path_around_disk_on(t, o, disk, Some(1.0));
            let (cw, _) = path_around_disk_on(t, o, disk, Some(-1.0));
            if ccw.dot(moving) >= cw.dot(moving) {
                1.0
            } else {
                -1.0
            }
        });
        let (dir, remaining) = path_around_disk_on(t, o, disk, side);
        let speed = c.cruise_mps.min(c.k_target_per_s * remaining);
        let v_mp = dir * speed;

        // 2. The formation's slots.
        let surface = o.length() - r_o;
        let open = ((c.gap_far_m - surface) / (c.gap_far_m - c.gap_near_m)).clamp(0.0, 1.0);
        let radius = self.radius_for(target_z) + open * c.spread_m;
        let min_step = 2.0 * (0.5 * c.min_spacing_m / radius).clamp(0.0, 1.0).asin();
        let gap = (90.0 + open * (c.gap_near_deg - 90.0))
            .to_radians()
            .min(TAU - 3.0 * min_step)
            .max(0.5 * PI);
        let step = (TAU - gap) / 3.0;
        let theta_o = o.y.atan2(o.x);
        Plan {
            v_mp,
            radius,
            slots: std::array::from_fn(|k| theta_o + 0.5 * gap + step * k as f64),
        }
    }
}
