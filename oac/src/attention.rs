//! Which obstacle the OAC's state shows when several are in view.
//!
//! The state of Section III-A has room for one obstacle, and the policy was trained with one.
//! With several, the one that matters is the one that will reach the formation first, not
//! always the nearest: an obstacle 1 m away walking in at 0.2 m/s arrives before one 0.6 m away
//! standing still while the formation creeps towards it at 0.06 m/s. So each obstacle gets a
//! time to contact,
//!
//! ```text
//! gap_o   = horizontal distance MP - obstacle surface - FORMATION_REACH_M   (>= 0)
//! close_o = (v_o - v_f) . n_o,   n_o the horizontal unit vector from the obstacle to the MP
//! tau_o   = gap_o / max(close_o, CLOSING_FLOOR_MPS)
//! ```
//!
//! with `v_o` its estimated velocity ([`crate::estimate`]) and `v_f` the formation's velocity,
//! and the state shows the obstacle of smallest `tau_o`; an obstacle already within the
//! formation's reach (`gap_o = 0`) comes first, the nearest of those first. The floor stands
//! for the formation's own motion not yet known and keeps receding obstacles ordered by
//! distance (see [`CLOSING_FLOOR_MPS`]). The fusion weight (eq. 14) and the target reset still see every obstacle, and the
//! safety shield guards against all of them.
//!
//! The obstacle in the way, the one the avoidance target lies beyond on the path ahead, is
//! shown before the others unless one of them arrives clearly first
//! ([`Attention::attend_in_the_way`]): the policy was trained on a target just beyond the
//! obstacle it sees, and with two obstacles on the path, the one just gone round is often
//! still the nearer in time while the next one is what blocks the way: a formation shown the
//! one behind it while its target lay beyond the next one drove towards the next one's barrier
//! unseen and stalled there.
//!
//! [`Attention`] adds hysteresis: the obstacle shown stays shown until another one's time to
//! contact is [`SWITCH_MARGIN_S`] shorter (or, both within reach, its surface
//! [`SWITCH_MARGIN_M`] nearer), or it is gone. Without it, two obstacles of similar times to
//! contact (one being passed, receding at the formation's speed, and the next one ahead) swap
//! from one period to the next, and an avoidance controller that commits to a side for the
//! obstacle it sees (the APF's detour, the policy's own) tears the formation apart between
//! them: an APF run past two high obstacles had 47 base-base contact periods that way, none
//! with the hysteresis.

use cdpr_proto::msg::ObstacleState;
use glam::{DVec2, DVec3};

use crate::state::surface_distance_m;

/// Horizontal reach of the formation around the MP: bases at about 0.29 m plus the half
/// diagonal of a box (0.18 m), m.
pub const FORMATION_REACH_M: f64 = 0.47;

/// Smallest closing speed a time to contact is taken at, m/s: the paper's path speed, so that
/// obstacles at rest or slower than the formation are ordered by distance (the formation's own
/// velocity, from its commands, swings too much to order them by), and only an obstacle that
/// closes in faster than the formation travels is put before a nearer one.
pub const CLOSING_FLOOR_MPS: f64 = 0.06;

/// How much shorter another obstacle's time to contact must be to take the attention, s.
pub const SWITCH_MARGIN_S: f64 = 2.0;

/// How much nearer another obstacle within reach must be to take the attention from one
/// within reach, m.
pub const SWITCH_MARGIN_M: f64 = 0.1;

/// Time to contact of obstacle `o` at velocity `v_o` with a formation around `mp` moving at
/// `v_f`, s (0 within reach).
pub fn time_to_contact_s(mp: DVec3, v_f: DVec2, o: &ObstacleState, v_o: DVec2) -> f64 {
    let gap = (surface_distance_m(mp, o) - FORMATION_REACH_M).max(0.0);
    let n = (mp.truncate() - o.p.truncate()).normalize_or_zero();
    let closing = (v_o - v_f).dot(n);
    gap / closing.max(CLOSING_FLOOR_MPS)
}

/// Index in `obstacles` of the one to attend to: smallest time to contact, then nearest
/// surface. `velocity(id)` gives each obstacle's estimated velocity.
pub fn attend(
    mp: DVec3,
    v_f: DVec2,
    obstacles: &[ObstacleState],
    velocity: impl Fn(u32) -> DVec2,
) -> Option<usize> {
    let key = |o: &ObstacleState| {
        (
            time_to_contact_s(mp, v_f, o, velocity(o.id)),
            surface_distance_m(mp, o),
        )
    };
    (0..obstacles.len()).min_by(|&a, &b| {
        let (ka, kb) = (key(&obstacles[a]), key(&obstacles[b]));
        ka.0.total_cmp(&kb.0).then(ka.1.total_cmp(&kb.1))
    })
}

/// The attention with hysteresis: which obstacle the OAC's state shows, period after period.
#[derive(Debug, Clone, Default)]
pub struct Attention {
    current: Option<u32>,
}

impl Attention {
    /// No obstacle attended yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Forgets the obstacle attended (a new run).
    pub fn reset(&mut self) {
        self.current = None;
    }

    /// Id of the obstacle attended after the last call.
    pub fn current(&self) -> Option<u32> {
        self.current
    }

    /// Index in `obstacles` of the one to show this period: the one shown before, unless
    /// [`attend`]'s choice beats it by the switching margins or it is gone.
    pub fn attend(
        &mut self,
        mp: DVec3,
        v_f: DVec2,
        obstacles: &[ObstacleState],
        velocity: impl Fn(u32) -> DVec2,
    ) -> Option<usize> {
        self.attend_in_the_way(mp, v_f, obstacles, velocity, None)
    }

    /// [`Self::attend`] with `in_the_way`, the index of the obstacle the avoidance target lies
    /// beyond: it takes the place of the one shown before (it is held like it), so that another
    /// obstacle is shown instead only if it arrives [`SWITCH_MARGIN_S`] sooner.
    pub fn attend_in_the_way(
        &mut self,
        mp: DVec3,
        v_f: DVec2,
        obstacles: &[ObstacleState],
        velocity: impl Fn(u32) -> DVec2,
        in_the_way: Option<usize>,
    ) -> Option<usize> {
        let best = attend(mp, v_f, obstacles, &velocity)?;
        let held = in_the_way.filter(|&i| i < obstacles.len()).or_else(|| {
            self.current
                .and_then(|id| obstacles.iter().position(|o| o.id == id))
        });
        let chosen = match held {
            Some(h) if h != best => {
                let tau = |i: usize| {
                    let o = &obstacles[i];
                    time_to_contact_s(mp, v_f, o, velocity(o.id))
                };
                let (tau_h, tau_b) = (tau(h), tau(best));
                let switch = if tau_h == 0.0 && tau_b == 0.0 {
                    surface_distance_m(mp, &obstacles[best]) + SWITCH_MARGIN_M
                        < surface_distance_m(mp, &obstacles[h])
                } else {
                    tau_b + SWITCH_MARGIN_S < tau_h
                };
                if switch { best } else { h }
            }
            _ => best,
        };
        self.current = Some(obstacles[chosen].id);
        Some(chosen)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::test_support::obstacle_at as at;

    #[test]
    fn a_fast_obstacle_farther_away_comes_before_a_near_one_at_rest() {
        let mp = DVec3::new(0.0, 0.0, 0.26);
        let v_f = DVec2::new(0.06, 0.0);
        let obstacles = [at(0, 1.3, 0.0), at(1, 0.0, 1.6)];
        // At rest: the one ahead, nearer, comes first.
        assert_eq!(attend(mp, v_f, &obstacles, |_| DVec2::ZERO), Some(0));
        // Obstacle 1 walks in at 0.2 m/s: it arrives first.
        let v = |id: u32| {
            if id == 1 {
                DVec2::new(0.0, -0.2)
            } else {
                DVec2::ZERO
            }
        };
        assert_eq!(attend(mp, v_f, &obstacles, v), Some(1));
        // One within reach beats everything; the nearest of two within reach first.
        let obstacles = [at(0, 1.3, 0.0), at(1, 0.5, 0.0), at(2, 0.0, 0.55)];
        assert_eq!(attend(mp, v_f, &obstacles, v), Some(1));
        assert_eq!(attend(mp, v_f, &[], v), None);
    }

    #[test]
    fn the_attention_holds_until_another_obstacle_is_clearly_first() {
        let mp = DVec3::new(0.0, 0.0, 0.26);
        let v_f = DVec2::new(0.06, 0.0);
        let mut attention = Attention::new();
        // Obstacle 0 ahead at rest, obstacle 1 to the side at rest: 0 is first.
        let obstacles = [at(0, 1.3, 0.0), at(1, 0.0, 1.6)];
        assert_eq!(
            attention.attend(mp, v_f, &obstacles, |_| DVec2::ZERO),
            Some(0)
        );
        // Obstacle 1 walks in slowly: it is first by a little, so 0 stays shown.
        let slow = |id: u32| {
            if id == 1 {
                DVec2::new(0.0, -0.09)
            } else {
                DVec2::ZERO
            }
        };
        let t0 = time_to_contact_s(mp, v_f, &obstacles[0], DVec2::ZERO);
        let t1 = time_to_contact_s(mp, v_f, &obstacles[1], slow(1));
        assert!(t1 < t0 && t1 + SWITCH_MARGIN_S > t0, "{t0} {t1}");
        assert_eq!(attend(mp, v_f, &obstacles, slow), Some(1));
        assert_eq!(attention.attend(mp, v_f, &obstacles, slow), Some(0));
        // Fast: it takes the attention, and keeps it.
        let fast = |id: u32| {
            if id == 1 {
                DVec2::new(0.0, -0.2)
            } else {
                DVec2::ZERO
            }
        };
        assert_eq!(attention.attend(mp, v_f, &obstacles, fast), Some(1));
        assert_eq!(attention.current(), Some(1));
        assert_eq!(attention.attend(mp, v_f, &obstacles, slow), Some(1));
        // Gone: the other one.
        assert_eq!(attention.attend(mp, v_f, &obstacles[..1], slow), Some(0));
        attention.reset();
        assert_eq!(attention.current(), None);
    }

    #[test]
    fn the_obstacle_in_the_way_is_shown_unless_another_arrives_clearly_first() {
        let mp = DVec3::new(0.0, 0.0, 0.26);
        let v_f = DVec2::new(0.06, 0.0);
        let mut attention = Attention::new();
        // Obstacle 0 just gone round, behind and nearer; obstacle 1 ahead on the path.
        let obstacles = [at(0, -0.8, 0.3), at(1, 0.9, 0.0)];
        let still = |_| DVec2::ZERO;
        assert_eq!(attention.attend(mp, v_f, &obstacles, still), Some(0));
        assert_eq!(
            attention.attend_in_the_way(mp, v_f, &obstacles, still, Some(1)),
            Some(1)
        );
        // Held afterwards, like any obstacle shown.
        assert_eq!(attention.attend(mp, v_f, &obstacles, still), Some(1));
        // One walking in fast from the side arrives first: it is shown.
        let obstacles = [at(0, 0.0, 1.4), at(1, 1.3, 0.0)];
        let fast = |id: u32| {
            if id == 0 {
                DVec2::new(0.0, -0.2)
            } else {
                DVec2::ZERO
            }
        };
        assert_eq!(
            attention.attend_in_the_way(mp, v_f, &obstacles, fast, Some(1)),
            Some(0)
        );
    }
}
