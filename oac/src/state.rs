//! The obstacle-avoidance controller's state (Section III-A), built from a state snapshot. The
//! coordinator, the training environment and evaluation all build it with [`build_state`].
//!
//! State, in the moving-platform frame `F_M` (SPEC section 6), 28 numbers:
//!
//! | index | content |
//! | --- | --- |
//! | 0..3 | `p*_m`, target position of the MP |
//! | 3..15 | `p_1 .. p_4`, base positions (bottom centres) |
//! | 15..18 | `p_o`, centre of the obstacle's bottom face |
//! | 18, 19 | `d_o`, `h_o` |
//! | 20..28 | previous OAC output, planar velocities of bases 1..4, m/s (not in F_M: velocities are frame-free under a translation) |

use cdpr_proto::frames::to_mp_frame;
use cdpr_proto::msg::{ObstacleState, StateSnapshot};
use glam::{DVec2, DVec3};
use serde::{Deserialize, Serialize};

/// Length of the OAC state.
pub const STATE_DIM: usize = 28;
/// Length of the OAC action: planar velocities of four bases.
pub const ACTION_DIM: usize = 8;
/// Version of the state layout above. The ONNX contract names it; bump it on any change.
pub const STATE_LAYOUT_VERSION: u32 = 1;

/// Index of `p*_m` in the state.
pub const IDX_TARGET: usize = 0;
/// Index of `p_1` in the state (base `i` at `IDX_BASES + 3 i`).
pub const IDX_BASES: usize = 3;
/// Index of `p_o` in the state.
pub const IDX_OBSTACLE: usize = 15;
/// Index of `d_o`.
pub const IDX_DIAMETER: usize = 18;
/// Index of `h_o`.
pub const IDX_HEIGHT: usize = 19;
/// Index of the previous action.
pub const IDX_PREV_ACTION: usize = 20;

/// Horizontal distance of the stand-in obstacle used when none is in view, m. Far beyond
/// `d_alpha`, so the fusion gives the TTC full authority and no cost fires.
pub const ABSENT_OBSTACLE_DISTANCE_M: f64 = 10.0;

/// The 28-number OAC state.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OacState(#[serde(with = "serde_big_array")] pub [f64; STATE_DIM]);

mod serde_big_array {
    use super::STATE_DIM;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub fn serialize<S: Serializer>(a: &[f64; STATE_DIM], s: S) -> Result<S::Ok, S::Error> {
        a.as_slice().serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<[f64; STATE_DIM], D::Error> {
        let v = Vec::<f64>::deserialize(d)?;
        v.try_into()
            .map_err(|v: Vec<f64>| serde::de::Error::invalid_length(v.len(), &"28 numbers"))
    }
}

impl OacState {
    fn vec3(&self, i: usize) -> DVec3 {
        DVec3::new(self.0[i], self.0[i + 1], self.0[i + 2])
    }

    /// `p*_m`, F_M.
    pub fn target(&self) -> DVec3 {
        self.vec3(IDX_TARGET)
    }

    /// `p_i` (0-based `i`), F_M.
    pub fn base(&self, i: usize) -> DVec3 {
        self.vec3(IDX_BASES + 3 * i)
    }

    /// `p_o`, F_M.
    pub fn obstacle(&self) -> DVec3 {
        self.vec3(IDX_OBSTACLE)
    }

    /// `d_o`, m.
    pub fn diameter_m(&self) -> f64 {
        self.0[IDX_DIAMETER]
    }

    /// `h_o`, m.
    pub fn height_m(&self) -> f64 {
        self.0[IDX_HEIGHT]
    }

    /// Previous OAC action of base `i` (0-based), m/s.
    pub fn prev_action(&self, i: usize) -> DVec2 {
        DVec2::new(
            self.0[IDX_PREV_ACTION + 2 * i],
            self.0[IDX_PREV_ACTION + 2 * i + 1],
        )
    }

    /// As `f32`, for the policy network.
    pub fn to_f32(&self) -> [f32; STATE_DIM] {
        self.0.map(|x| x as f32)
    }
}

/// Horizontal distance from the MP to the obstacle's surface, m (negative inside).
pub fn surface_distance_m(mp: DVec3, o: &ObstacleState) -> f64 {
    (o.p.truncate() - mp.truncate()).length() - o.radius_m()
}

/// The obstacle whose surface is nearest to the MP horizontally. The coordinator attends to the
/// one of smallest time to contact instead ([`crate::attention`]), which is this one for
/// obstacles at rest in front of the formation.
pub fn nearest_obstacle(snapshot: &StateSnapshot) -> Option<&ObstacleState> {
    snapshot.obstacles.iter().min_by(|a, b| {
        surface_distance_m(snapshot.mp, a).total_cmp(&surface_distance_m(snapshot.mp, b))
    })
}

/// Builds the OAC state (Section III-A) from a snapshot, the target `p*_m` in F_I, the previous
/// OAC output and the obstacle to attend to ([`crate::attention::attend`]). Without an obstacle,
/// a small stand-in is placed [`ABSENT_OBSTACLE_DISTANCE_M`] away along +x, on the ground.
pub fn build_state(
    snapshot: &StateSnapshot,
    target: DVec3,
    prev_action: &[f64; ACTION_DIM],
    obstacle: Option<&ObstacleState>,
) -> OacState {
    let mp = snapshot.mp;
    let mut s = [0.0; STATE_DIM];
    let mut put = |i: usize, v: DVec3| s[i..i + 3].copy_from_slice(&v.to_array());
    put(IDX_TARGET, to_mp_frame(target, mp));
    for (i, p) in snapshot.bases.iter().enumerate() {
        put(IDX_BASES + 3 * i, to_mp_frame(*p, mp));
    }
    let (p_o, d_o, h_o) = match obstacle {
        Some(o) => (o.p, o.diameter_m, o.height_m),
        None => (
            DVec3::new(mp.x + ABSENT_OBSTACLE_DISTANCE_M, mp.y, 0.0),
            0.25,
            0.2,
        ),
    };
    put(IDX_OBSTACLE, to_mp_frame(p_o, mp));
    s[IDX_DIAMETER] = d_o;
    s[IDX_HEIGHT] = h_o;
    s[IDX_PREV_ACTION..].copy_from_slice(prev_action);
    OacState(s)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::{Z_M, obstacle, snapshot};
    use cdpr_proto::frames::nominal_bases;

    #[test]
    fn state_layout_is_in_the_mp_frame() {
        let bases = nominal_bases(DVec2::new(1.0, 2.0), 0.29);
        let o = obstacle(2.0, 2.5, 0.32, 0.33);
        let prev = [0.1, 0.0, 0.0, 0.1, -0.1, 0.0, 0.0, -0.1];
        let s = build_state(
            &snapshot(bases, vec![o]),
            DVec3::new(1.5, 2.0, Z_M),
            &prev,
            Some(&o),
        );
        assert!((s.target() - DVec3::new(0.5, 0.0, 0.0)).length() < 1e-12);
        assert!((s.base(0) - DVec3::new(0.205_061, 0.205_061, -Z_M)).length() < 1e-6);
        assert!((s.obstacle() - DVec3::new(1.0, 0.5, -Z_M)).length() < 1e-12);
        assert_eq!((s.diameter_m(), s.height_m()), (0.32, 0.33));
        assert_eq!(s.prev_action(2), DVec2::new(-0.1, 0.0));
        let json = serde_json::to_string(&s).unwrap();
        let back: OacState = serde_json::from_str(&json).unwrap();
        assert_eq!(back.0.map(f64::to_bits), s.0.map(f64::to_bits));
    }

    #[test]
    fn nearest_obstacle_is_by_surface() {
        let bases = nominal_bases(DVec2::new(1.0, 2.0), 0.29);
        // Centre 0.9 m away but radius 0.4 (surface 0.5) beats centre 0.6 m, radius 0.05 (0.55).
        let a = obstacle(1.9, 2.0, 0.8, 0.3);
        let mut b = obstacle(1.0, 2.6, 0.1, 0.3);
        b.id = 1;
        let snap = snapshot(bases, vec![b, a]);
        assert_eq!(nearest_obstacle(&snap).unwrap().id, 0);
    }
}
