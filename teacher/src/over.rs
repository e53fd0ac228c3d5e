//! Passing over a low obstacle: waiting before it while the formation spreads wide across the
//! path, passing with the bases on both sides, closing again past it; or, told the choice
//! (`over_told`), following the raised target the coordinator sets.

use std::f64::consts::PI;

use cdpr_oac::OacState;
use glam::DVec2;

use crate::Detour;
use crate::formation::{Plan, mp_height, spreading_mps};

impl Detour {
    pub(crate) fn plan_over_or_told(&self, state: &OacState) -> Option<Plan> {
        if self.config.over_told {
            self.plan_told(state)
        } else {
            self.plan_over(state)
        }
    }

    /// Passing over where the target is raised over the obstacle (`over_told`): the formation
    /// spreads at once to the circle that hangs the MP at the target's height (wide across the
    /// line from the obstacle to the target, the bases at `over_angle_deg` from it); the MP
    /// waits `over_standoff_m` before the surface until it is high enough, then passes over
    /// the centre to `over_pass_m` past the far side, the bases straddling the obstacle. There
    /// the choice lowers the target again (`OverConfig::release_m`, the same 0.30 m), and the
    /// formation closes on the same lines as it goes on to the target. The same waiting, gate
    /// and following as [`Self::plan_over`], without its choice: a target that is not raised
    /// (`None`), with no lifted formation past the obstacle to close, is gone round.
    pub(crate) fn plan_told(&self, state: &OacState) -> Option<Plan> {
        let c = &self.config;
        let h = state.height_m();
        let t3 = state.target();
        let t = t3.truncate();
        let o = state.obstacle().truncate();
        let r_o = 0.5 * state.diameter_m();
        let r_mp = self.robot.mp_radius_m;
        let mp_z = mp_height(state);
        let target_z = mp_z + t3.z;
        let d = (t - o).try_normalize()?;
        let past = -o.dot(d);
        let lat = (-o).dot(d.perp());
        if target_z < h + r_mp + c.over_told_lift_m {
            // Level: closing past an obstacle just passed over, else going round.
            let closing = mp_z > target_z + c.over_high_m && past >= r_o && lat.abs() < 0.2;
            if !closing {
                return None;
            }
            let v = t.normalize_or_zero() * c.cruise_mps.min(c.k_target_per_s * t.length());
            return Some(self.over_slots(d, v, self.radius_for(target_z)));
        }
        let radius = self
            .radius_for(target_z)
            .max((r_o + c.over_base_clearance_m) / c.over_angle_deg.to_radians().sin());
        let surface = o.length() - r_o;
        let clearing = mp_z - r_mp - (h + 0.5 * c.over_clearance_m);
        let committed = past >= -(r_o + c.over_standoff_m) + 0.01 && lat.abs() < 0.06;
        let v = self.wait_or_pass(d, past, lat, r_o, surface, clearing, committed);
        Some(self.over_slots(d, v, radius))
    }

    /// Whether the MP can pass over an obstacle of height `h`.
    pub(crate) fn can_pass_over(&self, h: f64) -> bool {
        let c = &self.config;
        let top = self.robot.anchor_height_m
            - (self.robot.cable_length_m.powi(2) - c.over_max_radius_m.powi(2))
                .max(0.0)
                .sqrt();
        c.over && h <= c.over_max_height_m && h + self.robot.mp_radius_m + c.over_clearance_m <= top
    }

    /// Passing over a low obstacle, told apart from the state alone:
    /// 1. **Wait**: the MP goes to a point `over_standoff_m` before the obstacle's surface, on
    ///    the line from the obstacle's centre to the target (sideways onto the line first), and
    ///    follows that point as the obstacle moves (at `over_follow_per_s` x its distance),
    ///    while the bases spread into a rectangle wide across the path, lifting the MP.
    /// 2. **Pass**: over the obstacle's centre to `over_pass_m` past its far side, the bases on
    ///    both sides, following the obstacle sideways. A gate blends waiting into passing: open
    ///    once the MP is high enough to clear the top, shut 2 cm lower (continuous, so that a
    ///    policy imitating it has no edge to learn). Past the waiting point the pass goes on
    ///    (backing off with the bases astride the obstacle is no safer), unless the MP is too
    ///    low near the obstacle.
    /// 3. **Close**: past it, the MP holds while the formation closes to the target's height,
    ///    then goes to the target.
    ///
    /// Moving obstacles come in from the side: the standoff keeps the front bases clear of one
    /// that walks across the path, and the spreading takes long enough for most to stop first.
    /// `None`: the obstacle is too high, off the MP's line to the target (or too near to spread
    /// in time: a late one is gone round), or behind and the formation closed.
    pub(crate) fn plan_over(&self, state: &OacState) -> Option<Plan> {
        let c = &self.config;
        let h = state.height_m();
        if !self.can_pass_over(h) {
            return None;
        }
        let t3 = state.target();
        let t = t3.truncate();
        let o = state.obstacle().truncate();
        let r_o = 0.5 * state.diameter_m();
        let mp_z = mp_height(state);
        let target_z = mp_z + t3.z;
        let r_nom = self.radius_for(target_z);
        // Along the line from the obstacle to the target (steady while the MP overshoots the
        // target to close the formation): how far the MP is past the obstacle's centre, and
        // how far beside that line.
        let d = (t - o).try_normalize()?;
        let past = -o.dot(d);
        let lat = (-o).dot(d.perp());
        let high = mp_z > target_z + c.over_high_m;
        let surface = o.length() - r_o;
        let offset = cdpr_oac::geometry::point_segment_distance_2d(o, DVec2::ZERO, t);
        // How far the MP's bottom is above the height it needs to clear the top.
        let clearing = mp_z - self.robot.mp_radius_m - (h + 0.5 * c.over_clearance_m);
        let wait_at = -(r_o + c.over_standoff_m);

        if past >= r_o + c.over_pass_m - 0.05 {
            // Past it: hold while the formation closes and the MP sinks (then go round, i.e.
            // straight to the target).
            if !high || lat.abs() > 0.1 {
                return None;
            }
            return Some(self.over_slots(d, DVec2::ZERO, r_nom));
        }
        // Past the waiting point the pass goes on (the bases straddle the obstacle: backing
        // off is no safer than going on), following sideways.
        let committed = past >= wait_at + 0.01 && lat.abs() < 0.06;
        let spreading =
            c.over_spread_commit_mps > 0.0 && spreading_mps(state) > c.over_spread_commit_mps;
        if !(committed
            || (offset <= c.over_max_offset_m && surface >= c.over_commit_m)
            || ((high || spreading) && past < wait_at + 0.03 && lat.abs() < c.over_corridor_m))
        {
            return None;
        }
        let lift = self
            .radius_for(
                h + self.robot.mp_radius_m + c.over_clearance_m + 0.02 + c.over_lift_margin_m,
            )
            .max((r_o + c.over_base_clearance_m) / c.over_angle_deg.to_radians().sin());
        let spread = r_nom + (lift.min(c.over_max_radius_m) - r_nom).max(0.0);
        let open = ((c.over_lift_m - surface) / 0.25).clamp(0.0, 1.0);
        let v = self.wait_or_pass(d, past, lat, r_o, surface, clearing, committed);
        Some(self.over_slots(d, v, r_nom + open * (spread - r_nom)))
    }

    /// The MP's velocity while passing over along `d` (the line from the obstacle's centre to
    /// the target): waiting `over_standoff_m` before the surface (sideways onto the line first,
    /// closer only once on it, following the obstacle as it moves) until the MP is high enough
    /// (`clearing`, m above the least height, >= 0), then passing over the centre to
    /// `over_pass_m` past the far side. The gate from waiting to passing opens once the MP is
    /// high enough to clear the top (shut 2 cm lower); past the waiting point (`committed`) the
    /// pass goes on unless the MP is too low near the obstacle. `past` and `lat`: where the MP
    /// is along and beside the line, m.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn wait_or_pass(
        &self,
        d: DVec2,
        past: f64,
        lat: f64,
        r_o: f64,
        surface: f64,
        clearing: f64,
        committed: bool,
    ) -> DVec2 {
        let c = &self.config;
        let high_enough = (clearing / 0.02).clamp(0.0, 1.0);
        let gate = if committed && surface >= 0.15 {
            1.0
        } else {
            high_enough
        };
        let k_lat = if committed {
            c.k_shape_per_s
        } else {
            c.over_follow_per_s
        };
        let wait = {
            let along = -(r_o + c.over_standoff_m) - past;
            let near_line = (1.0 - lat.abs() / 0.1).clamp(0.0, 1.0);
            c.over_follow_per_s
                * if along > 0.0 {
                    along * near_line
                } else {
                    along
                }
        };
        let to_go = (r_o + c.over_pass_m + 0.05 - past).max(0.0);
        let pass = c.cruise_mps.min(c.k_target_per_s * to_go).max(0.06);
        let along = (1.0 - gate) * wait + gate * pass;
        (d * along - d.perp() * (k_lat * lat)).clamp_length_max(c.cruise_mps)
    }

    /// The plan of passing over along `d`: the MP at `v_mp`, the bases on the circle of
    /// `radius` at `over_angle_deg` either side of `d` and of its opposite (kept at least
    /// `min_spacing_m` apart).
    pub(crate) fn over_slots(&self, d: DVec2, v_mp: DVec2, radius: f64) -> Plan {
        let c = &self.config;
        let phi = c
            .over_angle_deg
            .to_radians()
            .min((0.5 * c.min_spacing_m / radius).clamp(-1.0, 1.0).acos());
        let th = d.y.atan2(d.x);
        Plan {
            v_mp,
            radius,
            slots: [th - PI + phi, th - phi, th + phi, th + PI - phi],
        }
    }
}
