//! The moving platform: a point mass under gravity held by four pull-only cables of fixed
//! length (SPEC section 4).
//!
//! Integration is position-based with compliance (XPBD: Macklin, Müller and Chentanez 2016).
//! Each sub-step the velocity is damped and accelerated by gravity, a position is predicted, and
//! the four cables pull it back: projected Gauss-Seidel on each cable's multiplier (clamped at
//! zero: a cable only pulls), warm-started from the last sub-step as contact solvers do. The
//! velocity is taken from the corrected displacement.
//!
//! The cables are very stiff springs that only pull (`cable_stiffness_npm`, 1e5 N/m by default:
//! a 0.5 kg MP stretches them about 12 um at rest). The small compliance is physical, and it
//! makes the four-cable problem well posed: a point held by four taut cables is statically
//! indeterminate, and with rigid cables the solver would hand the load from cable to cable
//! forever. The scheme is implicit in the cables, hence stable at a 1 ms step, and it swings:
//! with two loaded cables the MP is a pendulum of period 2 pi sqrt(L_eff / g).
//!
//! Damping is linear viscous, `dv/dt = g - c v`, integrated exactly over a step.
//! With damping, the motion settles at the lowest point inside all four spheres
//! ([`cdpr_oac::geometry::lowest_point_in_balls`]), which the tests check to 1e-4 m.

use glam::DVec3;

use crate::NUM_BASES;

/// A cable is reported slack when its chord is shorter than the cable by more than this, m.
pub const SLACK_TOLERANCE_M: f64 = 1e-3;

/// The projection stops once no multiplier changes by more than this in a pass, m.
const CONVERGED_M: f64 = 1e-12;

/// State of the moving platform.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Platform {
    /// Position `p_m`, m, F_I.
    pub p: DVec3,
    /// Velocity, m/s, F_I.
    pub v: DVec3,
    /// Each cable's multiplier of the last sub-step: the displacement it imposed, m (its
    /// tension is `m * multiplier / dt^2`). Warm-starts the next sub-step.
    pub multiplier_m: [f64; NUM_BASES],
}

/// Constants of the platform model for one sub-step size.
#[derive(Debug, Clone, Copy)]
pub struct PlatformModel {
    /// Cable length `l`, m.
    pub cable_length_m: f64,
    /// Sub-step, s.
    pub dt_s: f64,
    /// Gauss-Seidel passes per sub-step (at most).
    pub iterations: u32,
    /// Mass, kg.
    pub mass_kg: f64,
    /// Velocity change from gravity over a step (damping included), m/s.
    gravity_dv: DVec3,
    /// Velocity decay factor over a step, `exp(-c dt)`.
    decay: f64,
    /// Compliance in displacement units, `m / (k dt^2)`.
    beta: f64,
}

impl PlatformModel {
    /// The model for a parameter set, at its physics sub-step.
    pub fn from_params(p: &cdpr_proto::Params) -> Self {
        Self::new(p, p.sim.physics_dt_s)
    }

    /// The model for a parameter set at sub-step `dt_s`.
    pub fn new(p: &cdpr_proto::Params, dt_s: f64) -> Self {
        let c = p.sim.damping_per_s;
        let decay = (-c * dt_s).exp();
        // Exact solution of dv/dt = g - c v over dt: v' = v e^{-c dt} + g (1 - e^{-c dt}) / c.
        let gain = if c > 0.0 { (1.0 - decay) / c } else { dt_s };
        let m = p.robot.mp_mass_kg;
        Self {
            cable_length_m: p.robot.cable_length_m,
            dt_s,
            iterations: p.sim.constraint_iterations,
            mass_kg: m,
            gravity_dv: DVec3::new(0.0, 0.0, -p.sim.gravity_mps2 * gain),
            decay,
            beta: m / (p.robot.cable_stiffness_npm * dt_s * dt_s),
        }
    }
}

impl Platform {
    /// A platform at rest at `p`.
    pub fn at_rest(p: DVec3) -> Self {
        Self {
            p,
            v: DVec3::ZERO,
            multiplier_m: [0.0; NUM_BASES],
        }
    }

    /// Tension in each cable during the last sub-step, N (0 when slack).
    pub fn tension_n(&self, model: &PlatformModel) -> [f64; NUM_BASES] {
        let scale = model.mass_kg / (model.dt_s * model.dt_s);
        self.multiplier_m.map(|m| m * scale)
    }

    /// Advances one sub-step with the anchors at `anchors` (their position at the end of it).
    pub fn step(&mut self, model: &PlatformModel, anchors: &[DVec3; NUM_BASES]) {
        let dt = model.dt_s;
        let v_free = self.v * model.decay + model.gravity_dv;
        let mut x = self.p + v_free * dt;
        let (l, beta) = (model.cable_length_m, model.beta);
        let mut lam = self.multiplier_m;
        for (k, b) in anchors.iter().enumerate() {
            if lam[k] > 0.0 {
                x += (*b - x).normalize_or_zero() * lam[k];
            }
        }
        for _ in 0..model.iterations {
            let mut worst: f64 = 0.0;
            for (k, b) in anchors.iter().enumerate() {
                let d = *b - x;
                let n = d.length();
                let stretch = n - l;
                if n < 1e-12 || (stretch <= 0.0 && lam[k] == 0.0) {
                    continue;
                }
                // XPBD update of a compliant constraint, clamped so the cable only pulls.
                let new_lam = (lam[k] + (stretch - beta * lam[k]) / (1.0 + beta)).max(0.0);
                let delta = new_lam - lam[k];
                x += d * (delta / n);
                lam[k] = new_lam;
                worst = worst.max(delta.abs());
            }
            if worst < CONVERGED_M {
                break;
            }
        }
        self.multiplier_m = lam;
        self.v = (x - self.p) / dt;
        self.p = x;
    }

    /// For each cable: how much shorter its chord is than the cable, m (negative: stretched).
    pub fn cable_sag_m(
        &self,
        anchors: &[DVec3; NUM_BASES],
        cable_length_m: f64,
    ) -> [f64; NUM_BASES] {
        anchors.map(|b| cable_length_m - (self.p - b).length())
    }

    /// Which cables are slack (chord shorter than the cable by more than [`SLACK_TOLERANCE_M`]).
    pub fn slack(&self, anchors: &[DVec3; NUM_BASES], cable_length_m: f64) -> [bool; NUM_BASES] {
        self.cable_sag_m(anchors, cable_length_m)
            .map(|s| s > SLACK_TOLERANCE_M)
    }
}

/// Outcome of [`settle`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Settled {
    /// Final position, m.
    pub p: DVec3,
    /// Simulated time it took, s.
    pub time_s: f64,
    /// Whether the speed stayed below the threshold for a whole second.
    pub settled: bool,
    /// Largest stretch of any cable at the end, m (positive: longer than the cable).
    pub max_stretch_m: f64,
}

/// Lets a platform that starts at rest at `start` under fixed `anchors` fall, swing and settle
/// with the dynamic model. Stops when the speed has stayed below 1 um/s for one simulated second,
/// or after `max_time_s` (then `settled` is false).
pub fn settle(
    model: &PlatformModel,
    anchors: &[DVec3; NUM_BASES],
    start: DVec3,
    max_time_s: f64,
) -> Settled {
    let dt = model.dt_s;
    let mut mp = Platform::at_rest(start);
    let steps = (max_time_s / dt).ceil() as u64;
    let quiet_needed = (1.0 / dt).ceil() as u64;
    let mut quiet = 0;
    let mut n = 0;
    while n < steps {
        mp.step(model, anchors);
        n += 1;
        if mp.v.length() < 1e-6 {
            quiet += 1;
            if quiet >= quiet_needed {
                break;
            }
        } else {
            quiet = 0;
        }
    }
    let max_stretch_m = mp
        .cable_sag_m(anchors, model.cable_length_m)
        .iter()
        .fold(f64::NEG_INFINITY, |m, s| m.max(-s));
    Settled {
        p: mp.p,
        time_s: n as f64 * dt,
        settled: quiet >= quiet_needed,
        max_stretch_m,
    }
}

/// A starting point for [`settle`]: below the anchors' centroid, at the height of the lowest
/// anchor minus 60 % of the cable. It need not be feasible; the first projections pull it in.
pub fn settle_start(anchors: &[DVec3; NUM_BASES], cable_length_m: f64) -> DVec3 {
    let c = anchors.iter().copied().sum::<DVec3>() / NUM_BASES as f64;
    let low = anchors.iter().map(|a| a.z).fold(f64::INFINITY, f64::min);
    DVec3::new(c.x, c.y, low - 0.6 * cable_length_m)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tests_support::square_anchors;
    use cdpr_oac::geometry::lowest_point_in_balls;

    fn model() -> PlatformModel {
        PlatformModel::from_params(&cdpr_proto::Params::default())
    }

    fn check_equilibrium(anchors: [DVec3; 4]) {
        let m = model();
        let s = settle(&m, &anchors, settle_start(&anchors, 0.7), 300.0);
        let reference = lowest_point_in_balls(&anchors, 0.7).unwrap();
        assert!(s.settled, "did not settle: {s:?}");
        assert!((s.p - reference).length() < 1e-4, "{s:?} vs {reference}");
        assert!(s.max_stretch_m < 1e-4, "{s:?}");
        assert!(
            s.max_stretch_m > 0.0,
            "loaded cables stretch a little: {s:?}"
        );
    }

    #[test]
    fn settles_at_the_lowest_point_for_square_rectangle_skew_and_slack() {
        check_equilibrium(square_anchors(0.29, 0.9).try_into().unwrap());
        // Rectangle 0.5 x 0.3.
        check_equilibrium([
            DVec3::new(0.25, 0.15, 0.9),
            DVec3::new(-0.25, 0.15, 0.9),
            DVec3::new(-0.25, -0.15, 0.9),
            DVec3::new(0.25, -0.15, 0.9),
        ]);
        // Skewed quadrilateral: only two or three cables loaded.
        check_equilibrium([
            DVec3::new(0.45, 0.30, 0.9),
            DVec3::new(-0.10, 0.25, 0.9),
            DVec3::new(-0.35, -0.40, 0.9),
            DVec3::new(0.20, -0.05, 0.9),
        ]);
        // One cable slack: base 1 close to the centre.
        check_equilibrium([
            DVec3::new(0.03, 0.02, 0.9),
            DVec3::new(-0.25, 0.25, 0.9),
            DVec3::new(-0.25, -0.25, 0.9),
            DVec3::new(0.25, -0.25, 0.9),
        ]);
    }

    #[test]
    fn two_cable_swing_has_the_pendulum_period() {
        // Two anchors 0.8 m apart along x: the MP swings about the x axis on an effective
        // pendulum of length sqrt(0.49 - 0.16) = 0.57446 m: T = 2 pi sqrt(L / g) = 1.5206 s.
        let mut p = cdpr_proto::Params::default();
        p.sim.damping_per_s = 0.0;
        let m = PlatformModel::from_params(&p);
        let a = [
            DVec3::new(-0.4, 0.0, 0.9),
            DVec3::new(0.4, 0.0, 0.9),
            DVec3::new(-0.4, 0.0, 0.9),
            DVec3::new(0.4, 0.0, 0.9),
        ];
        let l_eff = (0.49f64 - 0.16).sqrt();
        let theta: f64 = 0.1;
        let mut mp = Platform::at_rest(DVec3::new(
            0.0,
            l_eff * theta.sin(),
            0.9 - l_eff * theta.cos(),
        ));
        let dt = 1e-3;
        let mut crossings = Vec::new();
        let mut prev_y = mp.p.y;
        for n in 0..6000 {
            mp.step(&m, &a);
            if prev_y > 0.0 && mp.p.y <= 0.0 {
                crossings.push(n as f64 * dt);
            }
            prev_y = mp.p.y;
        }
        let period = crossings[2] - crossings[1];
        assert!(
            (period - 1.5206).abs() < 0.02,
            "period {period}, crossings {crossings:?}"
        );
        // Small-angle pendulum with an inelastic constraint loses little energy per swing.
        assert!(mp.p.y.abs() < 0.06);
    }

    #[test]
    fn tensions_carry_the_weight_at_rest() {
        let m = model();
        let a: [DVec3; 4] = square_anchors(0.29, 0.9).try_into().unwrap();
        let mut mp = Platform::at_rest(lowest_point_in_balls(&a, 0.7).unwrap());
        for _ in 0..2000 {
            mp.step(&m, &a);
        }
        // Symmetric square: the four cables share the load equally, and their vertical
        // components sum to m g: 4 T cos(theta) = 0.5 * 9.81 with cos(theta) = 0.63710 / 0.7,
        // so T = 1.34746 N.
        let t = mp.tension_n(&m);
        for ti in t {
            assert!((ti - 1.347_46).abs() < 1e-3, "{t:?}");
        }
    }
}
