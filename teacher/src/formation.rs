//! The formation: the circle of the bases that hangs the MP at a height, and the base
//! velocities that carry the MP along its path while each base moves to its slot.

use std::f64::consts::{PI, TAU};

use cdpr_oac::OacState;
use cdpr_proto::NUM_BASES;
use glam::DVec2;

use crate::Detour;

/// What a planner wants: the MP's velocity and the formation's circle and slot angles
/// (counter-clockwise).
pub(crate) struct Plan {
    pub(crate) v_mp: DVec2,
    pub(crate) radius: f64,
    pub(crate) slots: [f64; NUM_BASES],
}

/// The MP's height: the bases stand on the ground, so it is minus their z in F_M.
pub(crate) fn mp_height(state: &OacState) -> f64 {
    -(0..NUM_BASES).map(|i| state.base(i).z).sum::<f64>() / NUM_BASES as f64
}

/// How the previous command moved the formation about the MP: the mean over the bases of their
/// velocity relative to the mean, along the direction from the MP to the base (spreading,
/// outwards positive) and across it (turning, counter-clockwise positive), m/s.
pub(crate) fn formation_motion_mps(state: &OacState) -> DVec2 {
    let mean = (0..NUM_BASES).map(|i| state.prev_action(i)).sum::<DVec2>() / NUM_BASES as f64;
    (0..NUM_BASES)
        .map(|i| {
            let out = state.base(i).truncate().normalize_or_zero();
            let v = state.prev_action(i) - mean;
            DVec2::new(v.dot(out), v.dot(out.perp()))
        })
        .sum::<DVec2>()
        / NUM_BASES as f64
}

/// How fast the previous command moved the bases apart (see [`formation_motion_mps`]), m/s.
pub(crate) fn spreading_mps(state: &OacState) -> f64 {
    formation_motion_mps(state).x
}

/// Angle wrapped into (-pi, pi].
pub(crate) fn wrap(a: f64) -> f64 {
    let mut a = a.rem_euclid(TAU);
    if a > PI {
        a -= TAU;
    }
    a
}

impl Detour {
    /// The formation radius that hangs the MP at height `z` (clamped to the cables' reach).
    pub(crate) fn radius_for(&self, z: f64) -> f64 {
        let (l, h) = (self.robot.cable_length_m, self.robot.anchor_height_m);
        let dz = (h - z).clamp(0.5 * l, l);
        (l * l - dz * dz).sqrt()
    }

    /// Base velocities for a plan: each base to its slot (the cyclic assignment that moves the
    /// bases least), on top of the MP's velocity, all four scaled down together.
    pub(crate) fn drive(&self, state: &OacState, plan: Plan) -> [DVec2; NUM_BASES] {
        let c = &self.config;
        let v_max = self.robot.v_max_mps;
        let Plan {
            v_mp,
            radius,
            slots,
        } = plan;
        let bases: [DVec2; NUM_BASES] = std::array::from_fn(|i| state.base(i).truncate());
        let angles: [f64; NUM_BASES] = std::array::from_fn(|i| bases[i].y.atan2(bases[i].x));
        let cost = |shift: usize| -> f64 {
            (0..NUM_BASES)
                .map(|i| wrap(slots[(i + shift) % NUM_BASES] - angles[i]).powi(2))
                .sum()
        };
        // The mean turn of an assignment, rad (counter-clockwise positive).
        let turn = |shift: usize| -> f64 {
            (0..NUM_BASES)
                .map(|i| wrap(slots[(i + shift) % NUM_BASES] - angles[i]))
                .sum::<f64>()
                / NUM_BASES as f64
        };
        // The cheapest assignment among those `allowed`.
        let least = |allowed: &dyn Fn(usize) -> bool| {
            (0..NUM_BASES)
                .filter(|&k| allowed(k))
                .min_by(|a, b| cost(*a).total_cmp(&cost(*b)))
        };
        let turning = formation_motion_mps(state).y;
        let committed = c.rotation_commit_mps > 0.0 && turning.abs() > c.rotation_commit_mps;
        let max_turn = c.rotation_commit_deg.to_radians();
        let shift = committed
            .then(|| least(&|k| turn(k) * turning > 0.0 && turn(k).abs() <= max_turn))
            .flatten()
            .or_else(|| least(&|_| true))
            .unwrap_or(0);

        // 3. Velocities, scaled together.
        let mut v: [DVec2; NUM_BASES] = std::array::from_fn(|i| {
            let to_slot = wrap(slots[(i + shift) % NUM_BASES] - angles[i]);
            if c.drive_on_circle {
                // Radially to the circle, along it to the slot.
                let out = DVec2::from_angle(angles[i]);
                let r = bases[i].length();
                v_mp + (out * (radius - r) + out.perp() * (radius * to_slot)) * c.k_shape_per_s
            } else {
                let slot = DVec2::from_angle(angles[i] + to_slot) * radius;
                v_mp + (slot - bases[i]) * c.k_shape_per_s
            }
        });
        let fastest = v.iter().map(|x| x.length()).fold(0.0, f64::max);
        if fastest > v_max {
            let k = v_max / fastest;
            v.iter_mut().for_each(|x| *x *= k);
        }
        if v.iter().any(|x| !x.is_finite()) {
            return [DVec2::ZERO; NUM_BASES];
        }
        v
    }
}
