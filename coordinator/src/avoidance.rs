//! Obstacle-avoidance controllers behind one interface: the 28-number OAC state in
//! (`cdpr_oac`, F_M), eight base velocities out (m/s, F_I axes).
//!
//! [`Apf`] is the classical baseline, an artificial potential field; the learned SAC policy
//! plugs into the same trait.

use cdpr_oac::over::OverConfig;
use cdpr_oac::{ACTION_DIM, OacState};
use cdpr_proto::NUM_BASES;
use cdpr_proto::frames::clamp_norm;
use cdpr_proto::frames::nominal_direction;
use cdpr_proto::params::RobotParams;
use glam::{DVec2, DVec3};
use serde::{Deserialize, Serialize};

/// Which controllers move the bases, among those that need no model file: the TTC alone, the
/// TTC fused with the APF, or with the scripted teacher (`cdpr-teacher`). The learned policy
/// (`cdpr-policy`) is built from its file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ControllerKind {
    /// The tracking controller alone (no obstacle avoidance, no target reset).
    Ttc,
    /// The TTC fused with the artificial-potential-field avoidance baseline.
    Apf,
    /// The TTC fused with the scripted detour planner (the learned policy's teacher).
    Detour,
}

/// An obstacle-avoidance controller (OAC): state in, base velocities out.
pub trait AvoidanceController: Send {
    /// Short name, used in summaries (`apf`, `sac`).
    fn name(&self) -> &str;
    /// Velocities of the four bases for this state, m/s; each within the speed limit.
    fn act(&mut self, state: &OacState) -> [DVec2; NUM_BASES];
    /// Forgets any internal state (new episode).
    fn reset(&mut self) {}
    /// Whether the state's target is the avoidance target (the path point beyond an obstacle
    /// across the path ahead, where the learned policy's training episodes put their targets:
    /// [`crate::target::TargetTracker::avoidance_target`]) instead of the tracked target. The
    /// APF was designed on the tracked target and keeps it.
    fn targets_beyond_obstacles(&self) -> bool {
        false
    }
    /// How far ahead the obstacle's position in the state is led, s (`cdpr_oac::lead`): what
    /// the controller was trained with; 0, the position as measured, for the others.
    fn obstacle_lead_s(&self) -> f64 {
        0.0
    }
    /// The choice of passing over the controller was trained with (`cdpr_oac::over`): the
    /// coordinator makes it and raises the avoidance target over an obstacle chosen to be
    /// passed over. `None` (the others): the target stays level.
    fn over_choice(&self) -> Option<OverConfig> {
        None
    }
    /// Whether a fallback drives in place of the controller this period (a stall recovered
    /// from: [`crate::recovery`]).
    fn recovering(&self) -> bool {
        false
    }
    /// Where the run stands this period (the coordinator tells it before [`Self::act`]); for a
    /// progress watch ([`crate::recovery`]). Ignored by default.
    fn headway(&mut self, _headway: &crate::recovery::Headway) {}
}

/// Any avoidance controller seeing the obstacle led `lead_s` ahead of its measured motion
/// (`cdpr_oac::lead`), as a policy trained with that lead does: the coordinator asks
/// [`AvoidanceController::obstacle_lead_s`] and leads the state's obstacle. For the teacher
/// inside the coordinator as its students see the obstacle (`cdpr eval --in-coordinator
/// --controller detour --obstacle-lead-s L`).
pub struct WithLead {
    inner: Box<dyn AvoidanceController>,
    lead_s: f64,
}

impl WithLead {
    /// `inner` with the lead `lead_s`, s (the caller checks its range).
    pub fn new(inner: Box<dyn AvoidanceController>, lead_s: f64) -> Self {
        Self { inner, lead_s }
    }
}

impl AvoidanceController for WithLead {
    fn name(&self) -> &str {
        self.inner.name()
    }
    fn act(&mut self, state: &OacState) -> [DVec2; NUM_BASES] {
        self.inner.act(state)
    }
    fn reset(&mut self) {
        self.inner.reset()
    }
    fn targets_beyond_obstacles(&self) -> bool {
        self.inner.targets_beyond_obstacles()
    }
    fn obstacle_lead_s(&self) -> f64 {
        self.lead_s
    }
    fn over_choice(&self) -> Option<OverConfig> {
        self.inner.over_choice()
    }
    fn recovering(&self) -> bool {
        self.inner.recovering()
    }
    fn headway(&mut self, headway: &crate::recovery::Headway) {
        self.inner.headway(headway)
    }
}

/// The action vector of the ONNX contract (base 1 x, base 1 y, ..., base 4 y).
pub fn to_action(v: &[DVec2; NUM_BASES]) -> [f64; ACTION_DIM] {
    std::array::from_fn(|k| if k % 2 == 0 { v[k / 2].x } else { v[k / 2].y })
}

/// The four velocities of an action vector.
pub fn from_action(a: &[f64; ACTION_DIM]) -> [DVec2; NUM_BASES] {
    std::array::from_fn(|i| DVec2::new(a[2 * i], a[2 * i + 1]))
}

/// The velocities of a policy's action vector (m/s), each base's clamped to `v_max_mps`;
/// `None` when any number is not finite.
pub fn velocities_of(a: &[f32; ACTION_DIM], v_max_mps: f64) -> Option<[DVec2; NUM_BASES]> {
    a.iter()
        .all(|v| v.is_finite())
        .then(|| from_action(&a.map(f64::from)).map(|v| clamp_norm(v, v_max_mps)))
}

/// A decision taken every `every` calls and held in between: the learned policy decides at the
/// rate it was trained at (`cdpr.decision_periods`) while the coordinator asks every period.
#[derive(Debug, Clone)]
pub struct HeldDecision {
    every: u64,
    calls: u64,
    held: [DVec2; NUM_BASES],
}

impl HeldDecision {
    /// Deciding every `every` calls (at least every call), holding zero velocity until the first.
    pub fn new(every: u32) -> Self {
        Self {
            every: u64::from(every.max(1)),
            calls: 0,
            held: [DVec2::ZERO; NUM_BASES],
        }
    }

    /// Starts again: the next call decides.
    pub fn reset(&mut self) {
        self.calls = 0;
        self.held = [DVec2::ZERO; NUM_BASES];
    }

    /// The velocities for this call: `decide()`'s on a decision call, else the held ones.
    pub fn next(&mut self, decide: impl FnOnce() -> [DVec2; NUM_BASES]) -> [DVec2; NUM_BASES] {
        if self.calls % self.every == 0 {
            self.held = decide();
        }
        self.calls += 1;
        self.held
    }
}

/// Gains and distances of the potential field.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ApfConfig {
    /// Attraction of the whole formation to the target, 1/s.
    pub k_attract_per_s: f64,
    /// Pull of each base towards its slot in the formation (a square of the desired radius
    /// around the MP), 1/s.
    pub k_shape_per_s: f64,
    /// Circumradius of the formation when nothing is near, m.
    pub nominal_radius_m: f64,
    /// Largest circumradius the field spreads the bases to (to lift the MP), m.
    pub max_radius_m: f64,
    /// Clearance the MP keeps above an obstacle it passes over, m.
    pub over_clearance_m: f64,
    /// Within this distance (surface to surface) a body's approach to the obstacle is damped,
    /// fully at contact, m.
    pub influence_m: f64,
    /// Within this distance a body is also pushed away, m.
    pub push_within_m: f64,
    /// Gain of the push, 1/s.
    pub k_push_per_s: f64,
    /// Gain of the formation's sideways detour around an obstacle too high to pass over (on
    /// the lateral shortfall) and of its forward slow-down (on the gap ahead), 1/s.
    pub k_detour_per_s: f64,
    /// Lateral clearance the formation keeps from an obstacle it goes around, m.
    pub detour_margin_m: f64,
    /// Obstacles farther ahead than this along the direction of travel are ignored, m.
    pub lookahead_m: f64,
    /// The field starts lifting the MP when the obstacle's surface is this close to it, m.
    pub lift_distance_m: f64,
    /// Bases closer than this (centre to centre) push each other apart, m (d_bb of Table I).
    pub base_spacing_m: f64,
    /// Gain of that push, 1/s.
    pub k_spacing_per_s: f64,
}

impl Default for ApfConfig {
    fn default() -> Self {
        Self {
            k_attract_per_s: 1.0,
            k_shape_per_s: 2.0,
            nominal_radius_m: 0.29,
            max_radius_m: 0.58,
            over_clearance_m: 0.06,
            influence_m: 0.25,
            push_within_m: 0.06,
            k_push_per_s: 3.0,
            k_detour_per_s: 1.5,
            detour_margin_m: 0.10,
            lookahead_m: 1.2,
            lift_distance_m: 0.9,
            base_spacing_m: 0.38,
            k_spacing_per_s: 6.0,
        }
    }
}

/// Artificial-potential-field avoidance, in the modified form that avoids the classic local
/// minima: the formation is attracted to the target; near the obstacle each body (the MP, each
/// base's box, each cable's part below the obstacle's top) has the component of its velocity
/// that approaches the obstacle damped (fully at contact) and is pushed away when very close;
/// an obstacle too high to pass over sends the formation sideways around it; one low enough
/// for the MP to clear makes the bases spread (lifting the MP) while they pass beside it; a
/// formation spring keeps each base in its slot of the square around the MP.
#[derive(Debug, Clone)]
pub struct Apf {
    config: ApfConfig,
    robot: RobotParams,
    /// The side of the current detour (+1: left of the direction of travel, -1: right), kept
    /// until the detour ends so that the formation does not dither when the obstacle is dead
    /// ahead.
    detour_side: Option<f64>,
}

impl Apf {
    /// An APF for this robot.
    pub fn new(config: ApfConfig, robot: &RobotParams) -> Self {
        Self {
            config,
            robot: robot.clone(),
            detour_side: None,
        }
    }

    /// Radius that hangs the MP at height `z`, if reachable.
    fn radius_for(&self, z: f64) -> Option<f64> {
        let (l, h) = (self.robot.cable_length_m, self.robot.anchor_height_m);
        let dz = h - z;
        (dz > 0.0 && dz <= l).then(|| (l * l - dz * dz).sqrt())
    }

    /// Damps the approach of a body at surface distance `s` along outward normal `n`, and
    /// pushes it away when very close.
    fn guard(&self, v: DVec2, s: f64, n: DVec2) -> DVec2 {
        let c = &self.config;
        if s >= c.influence_m || n == DVec2::ZERO {
            return v;
        }
        let gate = ((c.influence_m - s) / c.influence_m).clamp(0.0, 1.0);
        let approach = (-v.dot(n)).max(0.0);
        let push = c.k_push_per_s * (c.push_within_m - s).max(0.0);
        v + n * (approach * gate + push)
    }
}

/// Nearest point of the axis-aligned box `centre +- half` to `p`, in the plane.
fn nearest_on_box(p: DVec2, centre: DVec2, half: DVec2) -> DVec2 {
    (p - centre).clamp(-half, half) + centre
}

impl AvoidanceController for Apf {
    fn name(&self) -> &str {
        "apf"
    }

    fn reset(&mut self) {
        self.detour_side = None;
    }

    fn act(&mut self, state: &OacState) -> [DVec2; NUM_BASES] {
        let c = self.config.clone();
        let v_max = self.robot.v_max_mps;
        let target = state.target().truncate();
        let o = state.obstacle();
        let o_xy = o.truncate();
        let r_o = 0.5 * state.diameter_m();
        let mp_z = -o.z; // the obstacle stands on the ground; the MP is the origin of F_M
        let top = state.height_m();
        let mp_r = self.robot.mp_radius_m;
        let half = DVec2::new(
            0.5 * self.robot.base_length_m,
            0.5 * self.robot.base_width_m,
        );
        let bases: [DVec3; NUM_BASES] = std::array::from_fn(|i| state.base(i));

        // Can the MP pass over? Its bottom must clear the top by `over_clearance`.
        let r_need = self
            .radius_for(top + mp_r + c.over_clearance_m)
            .filter(|r| *r <= c.max_radius_m);
        let mp_surface = o_xy.length() - r_o - mp_r;
        let desired_radius = match r_need {
            Some(r) if mp_surface < c.lift_distance_m => r.max(c.nominal_radius_m),
            _ => c.nominal_radius_m,
        };
        let high_enough = mp_z - mp_r >= top + 0.5 * c.over_clearance_m;

        // The formation: attraction, guarded by the MP (until it is high enough to pass over),
        // or, for an obstacle too high to pass over, by its nearest body, with a detour.
        let mut common = clamp_norm(c.k_attract_per_s * target, v_max);
        let away = (-o_xy).normalize_or_zero(); // from the obstacle to the MP
        if r_need.is_some() {
            if !high_enough {
                common = self.guard(common, mp_surface, away);
            }
        } else if let Some(d) = target.try_normalize() {
            // Too high to pass over: the whole formation goes around. Along the direction of
            // travel `d`, the obstacle is `along` ahead and `lat` to the left; the formation
            // (bases' boxes) spans `width` to each side and `front` ahead of the MP.
            let side_axis = d.perp();
            let lat = side_axis.dot(o_xy);
            let along = d.dot(o_xy);
            let box_lat = side_axis.x.abs() * half.x + side_axis.y.abs() * half.y;
            let box_along = d.x.abs() * half.x + d.y.abs() * half.y;
            let width = (0..NUM_BASES)
                .map(|i| side_axis.dot(bases[i].truncate()).abs() + box_lat)
                .fold(mp_r, f64::max);
            let front = (0..NUM_BASES)
                .map(|i| d.dot(bases[i].truncate()) + box_along)
                .fold(mp_r, f64::max);
            let back = (0..NUM_BASES)
                .map(|i| -d.dot(bases[i].truncate()) + box_along)
                .fold(mp_r, f64::max);
            let needed = width + r_o + c.detour_margin_m;
            if along > -(back + r_o) && along < c.lookahead_m {
                // Go around on the side chosen when the obstacle came into range (away from
                // it; to the right if it is dead ahead). The lateral velocity is proportional to
                // the lateral shortfall, signed, so the formation settles at the offset it needs
                // instead of dithering at its edge.
                let sign = *self
                    .detour_side
                    .get_or_insert(if lat > 0.0 { -1.0 } else { 1.0 });
                let offset = -sign * lat; // > 0: the obstacle is on the side we move away from
                let shortfall = needed - offset;
                let v_lat = (c.k_detour_per_s * shortfall).clamp(-v_max, v_max);
                // Forward only as far as the gap in front allows while not yet clear.
                let mut forward = common.dot(d);
                if shortfall > 0.0 && along > 0.0 {
                    let gap = along - front - r_o - c.detour_margin_m;
                    forward = forward.min((c.k_detour_per_s * gap).max(0.0));
                }
                common = side_axis * (sign * v_lat) + d * forward;
            } else {
                self.detour_side = None;
            }
        }

        let mut v = [common; NUM_BASES];
        // The formation's centre: the slots are placed around it, not around the MP, which
        // swings behind the bases when they accelerate (chasing it would feed the swing).
        let centre = bases.iter().map(|b| b.truncate()).sum::<DVec2>() / NUM_BASES as f64;
        for i in 0..NUM_BASES {
            let b = bases[i].truncate();
            // Formation spring towards the base's slot.
            v[i] += c.k_shape_per_s * (centre + nominal_direction(i) * desired_radius - b);
            // Other bases: a stiff spring below the critical distance d_bb of Table I, and
            // their approach damped like an obstacle's (each base takes half of it).
            for (j, other) in bases.iter().enumerate() {
                if j != i {
                    let d = b - other.truncate();
                    let n = d.normalize_or_zero();
                    let short = (c.base_spacing_m - d.length()).max(0.0);
                    v[i] += c.k_spacing_per_s * short * n;
                    let gate = (short / c.base_spacing_m * 4.0).min(1.0);
                    let closing = (common - v[i]).dot(n).max(0.0);
                    v[i] += n * (0.5 * gate * closing);
                }
            }
            // The base's box.
            let q = nearest_on_box(o_xy, b, half);
            v[i] = self.guard(
                v[i],
                (q - o_xy).length() - r_o,
                (q - o_xy).normalize_or_zero(),
            );
            // Cable i: its part below the obstacle's top (plus margin). Moving the base moves
            // that part too.
            let anchor_z = bases[i].z + self.robot.anchor_height_m; // F_M: MP at z = 0
            let top_m = o.z + top + c.over_clearance_m;
            // (Going around, the formation's detour keeps the whole footprint, cables included,
            // clear; guarding the cables base by base would only tear the formation apart.)
            if r_need.is_some() && top_m > 0.0 && anchor_z > 0.0 {
                let end = b * (top_m / anchor_z).min(1.0);
                let t = cdpr_proto::path::closest_on_segment_2d(o_xy, DVec2::ZERO, end);
                let dq = end * t - o_xy;
                v[i] = self.guard(v[i], dq.length() - r_o, dq.normalize_or_zero());
            }
        }
        v.map(|vi| clamp_norm(vi, v_max))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cdpr_oac::build_state;
    use cdpr_proto::frames::nominal_bases;
    use cdpr_proto::msg::{ObstacleState, SCHEMA_VERSION, StateSnapshot};

    fn state(target: DVec3, o: ObstacleState) -> OacState {
        let snap = StateSnapshot {
            schema: SCHEMA_VERSION,
            seq: 0,
            t_s: 0.0,
            mp: DVec3::new(0.0, 0.0, 0.2629),
            bases: nominal_bases(DVec2::ZERO, 0.29),
            obstacles: vec![o],
        };
        build_state(&snap, target, &[0.0; 8], Some(&o))
    }

    fn obstacle(x: f64, y: f64, h: f64) -> ObstacleState {
        ObstacleState {
            id: 0,
            p: DVec3::new(x, y, 0.0),
            diameter_m: 0.32,
            height_m: h,
        }
    }

    #[test]
    fn a_controller_with_a_lead_acts_as_it_would_and_asks_for_the_lead() {
        let robot = RobotParams::default();
        let mut plain = Apf::new(ApfConfig::default(), &robot);
        let mut led = WithLead::new(Box::new(Apf::new(ApfConfig::default(), &robot)), 0.5);
        assert_eq!(plain.obstacle_lead_s(), 0.0);
        assert_eq!(led.obstacle_lead_s(), 0.5);
        assert_eq!(led.name(), "apf");
        assert_eq!(
            led.targets_beyond_obstacles(),
            plain.targets_beyond_obstacles()
        );
        let s = state(DVec3::new(1.5, 0.0, 0.0), obstacle(0.8, 0.05, 0.5));
        assert_eq!(led.act(&s), plain.act(&s));
    }

    #[test]
    fn far_obstacle_leaves_pure_attraction() {
        let mut apf = Apf::new(ApfConfig::default(), &RobotParams::default());
        let v = apf.act(&state(
            DVec3::new(0.1, 0.0, 0.2629),
            obstacle(5.0, 5.0, 0.9),
        ));
        for vi in v {
            // 1/s * 0.1 m, plus a formation spring of nearly zero at the nominal square.
            assert!((vi - DVec2::new(0.1, 0.0)).length() < 1e-3, "{vi}");
        }
    }

    #[test]
    fn high_obstacle_ahead_pushes_sideways_not_into_it() {
        let mut apf = Apf::new(ApfConfig::default(), &RobotParams::default());
        let ahead = |y| state(DVec3::new(1.0, 0.0, 0.2629), obstacle(0.55, y, 0.92));
        // Dead ahead, slightly left, 0.55 m away: the formation's front (0.355 m) plus the
        // radius (0.16 m) plus the margin (0.1 m) leave no gap, so no forward motion; the
        // formation needs 0.305 + 0.16 + 0.1 - 0.02 = 0.545 m to its right: full speed sideways.
        let mean = apf.act(&ahead(0.02)).iter().copied().sum::<DVec2>() / 4.0;
        assert!(mean.x < 0.02, "must not drive on into it: {mean}");
        assert!(mean.y < -0.1, "obstacle slightly left: go right: {mean}");
        // The side is kept while the detour lasts, even if the obstacle now looks right of the
        // line.
        let mean = apf.act(&ahead(-0.01)).iter().copied().sum::<DVec2>() / 4.0;
        assert!(mean.y < -0.1, "{mean}");
        // A new episode chooses afresh: now it is right of the line, so go left.
        apf.reset();
        let mean = apf.act(&ahead(-0.01)).iter().copied().sum::<DVec2>() / 4.0;
        assert!(mean.y > 0.1, "{mean}");
    }

    #[test]
    fn low_obstacle_ahead_spreads_the_bases() {
        let mut apf = Apf::new(ApfConfig::default(), &RobotParams::default());
        let s = state(DVec3::new(1.0, 0.0, 0.2629), obstacle(0.8, 0.0, 0.33));
        let v = apf.act(&s);
        for (i, vi) in v.iter().enumerate() {
            let outward = s.base(i).truncate().normalize();
            assert!(
                vi.dot(outward) > 0.05,
                "base {i} should move outwards: {vi}"
            );
        }
    }

    #[test]
    fn action_vector_round_trips() {
        let v = [DVec2::new(0.1, -0.2), DVec2::X, DVec2::Y, DVec2::ZERO];
        assert_eq!(from_action(&to_action(&v)), v);
        assert_eq!(to_action(&v)[1], -0.2);
    }
}
