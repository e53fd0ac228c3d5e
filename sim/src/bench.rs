//! The simulator's speed benchmark (`cdpr-sim bench`).
//!
//! The default model: the nominal square, four bases moving (a Lissajous sweep of the formation
//! with each base breathing radially), one obstacle of the paper's size in the sweep's way, and
//! the five collision kinds checked every control period. One thread.

use std::time::Instant;

use cdpr_proto::Params;
use cdpr_proto::frames::{nominal_bases, nominal_direction};
use glam::{DVec2, DVec3};
use serde::Serialize;

use crate::NUM_BASES;
use crate::obstacle::Obstacle;
use crate::world::World;

/// Result of [`run`].
#[derive(Debug, Clone, Serialize)]
pub struct SimBench {
    /// Simulated 20 ms control periods per wall-clock second (physics sub-steps and collision
    /// checks included).
    pub control_periods_per_s: f64,
    /// Control periods timed.
    pub periods: u64,
    /// Wall time of the timed part, s.
    pub wall_s: f64,
    /// Physics sub-steps per control period.
    pub substeps_per_period: u32,
    /// Mean exact parry3d queries per period (the rest were culled).
    pub exact_queries_per_period: f64,
    /// Periods with any contact (a sanity figure: the sweep grazes the obstacle).
    pub contact_periods: u64,
    /// Smallest MP-obstacle or base-obstacle clearance seen, m.
    pub min_obstacle_clearance_m: f64,
}

/// The commands of the benchmark's sweep at time `t_s`.
pub fn sweep_command(t_s: f64) -> [DVec2; NUM_BASES] {
    let w = std::f64::consts::TAU / 40.0;
    let formation = DVec2::new((w * t_s).cos(), (2.0 * w * t_s).sin()) * 0.15;
    std::array::from_fn(|i| formation + nominal_direction(i) * 0.02 * (0.5 * t_s + i as f64).sin())
}

/// Runs `periods` control periods after a warm-up and reports the speed.
pub fn run(periods: u64) -> SimBench {
    let params = Params::default();
    let obstacle = Obstacle::placed(0, DVec3::new(1.45, 0.45, 0.0), 0.32, 0.33);
    let mut world = World::new(&params, nominal_bases(DVec2::ZERO, 0.29), vec![obstacle])
        .expect("the nominal square is feasible");
    let period = params.sim.control_period_s;
    for _ in 0..1000 {
        let cmd = sweep_command(world.time_s());
        world.step(&cmd).expect("finite commands");
    }
    let mut exact = 0u64;
    let mut contacts = 0u64;
    let mut min_clear = f64::INFINITY;
    let start = Instant::now();
    for _ in 0..periods {
        let cmd = sweep_command(world.time_s());
        let rep = world.step(&cmd).expect("finite commands");
        let c = rep.collisions.expect("step checks collisions");
        exact += c.exact_queries as u64;
        contacts += c.any_contact() as u64;
        min_clear = min_clear
            .min(
                c.get(crate::collision::CollisionKind::MpObstacle)
                    .clearance_m,
            )
            .min(
                c.get(crate::collision::CollisionKind::MbObstacle)
                    .clearance_m,
            );
    }
    let wall_s = start.elapsed().as_secs_f64();
    let _ = period;
    SimBench {
        control_periods_per_s: periods as f64 / wall_s,
        periods,
        wall_s,
        substeps_per_period: params.sim.substeps(),
        exact_queries_per_period: exact as f64 / periods as f64,
        contact_periods: contacts,
        min_obstacle_clearance_m: min_clear,
    }
}
