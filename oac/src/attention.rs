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
//! distance. The fusion weight (eq. 14) and the target reset still see every obstacle, and the
//! safety shield guards against all of them.

use cdpr_proto::msg::ObstacleState;
use glam::{DVec2, DVec3};

use crate::state::surface_distance_m;

/// Horizontal reach of the formation around the MP: bases at about 0.29 m plus the half
/// diagonal of a box (0.18 m), m.
pub const FORMATION_REACH_M: f64 = 0.47;

/// Smallest closing speed a time to contact is taken at, m/s.
pub const CLOSING_FLOOR_MPS: f64 = 0.02;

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
}
