//! The crossing gate: when to cross the line of an obstacle that keeps moving across the path.
//!
//! The safety shield ([`crate::shield`]) looks 1.5 s ahead and the avoidance controllers react
//! to where an obstacle is; neither decides *when* to cross. An obstacle that paces across the
//! path at up to the bases' own top speed cannot be escaped once the formation stands in its
//! way: the formation, about 0.9 m deep, must move out of the obstacle's lane along the path,
//! while the obstacle closes in across it as fast as the bases can move. Where the scenarios
//! with such an obstacle failed (`cdpr eval --in-coordinator --mix never-stops`), the formation
//! had crawled into the lane at the path's speed (0.06 m/s: 20 s or more to get through) and the
//! obstacle came back before it was out.
//!
//! So, for the obstacle across the path ahead that moves across it (its speed above
//! [`GateParams::moving_above_mps`], mostly across the path), the gate decides each period:
//!
//! - **Hold**: the obstacle is in the formation's corridor (its centre within
//!   [`GateParams::corridor_half_m`] plus its radius of the path) or heading into it. The
//!   target waits [`GateParams::standoff_m`] before the obstacle's lane (the arc length the
//!   obstacle covers along the path, its radius plus [`GateParams::margin_m`] either side).
//! - **Go**: it is moving away from the path and will be out of the corridor by the time the
//!   formation's front reaches the lane at [`GateParams::dash_mps`]. The target jumps beyond the
//!   lane (the formation's reach behind the MP plus [`GateParams::beyond_m`]), so that the
//!   tracking controller crosses at the bases' top speed instead of the path's; a crossing not
//!   yet in the lane is called off if the obstacle turns back. When the MP is across, the
//!   nominal target goes on from where it stands ([`CrossingGate::take_crossed`]), so that it
//!   does not pull the MP back into the lane.
//!
//! Once the formation's front is in the lane it never holds (waiting there is the trap); the
//! shield guards it as always. An obstacle that stops, or moves slower than the threshold, is
//! the avoidance controller's to go round or over as it was trained to. The gate only moves
//! the target; the controllers, the fusion and the shield act on it as on any other. The
//! settings are
//! [`cdpr_proto::params::GateParams`] (`[params.gate]` in a scenario file).

use cdpr_proto::msg::ObstacleState;
use cdpr_proto::params::GateParams;
use cdpr_proto::path::Polyline;
use glam::DVec2;

/// What the gate says this period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GateDecision {
    /// No obstacle moving across the path ahead: the target as it is.
    Open,
    /// Wait: the target goes no further along the path than this arc length, m.
    Hold(f64),
    /// Cross: the target is at least at this arc length, m.
    Go(f64),
}

/// The gate's state: the crossing under way, if any.
#[derive(Debug, Clone)]
pub struct CrossingGate {
    config: GateParams,
    /// The obstacle being crossed and the arc length the target jumped to.
    crossing: Option<(u32, f64)>,
    /// Where the MP stood when its last crossing ended, until taken ([`Self::take_crossed`]).
    crossed: Option<f64>,
}

impl CrossingGate {
    /// A gate with these settings (`enabled` is the coordinator's to read).
    pub fn new(config: GateParams) -> Self {
        Self {
            config,
            crossing: None,
            crossed: None,
        }
    }

    /// The MP's arc length when a crossing ended this period (the MP across the lane), once:
    /// the nominal target goes on from there, so that it does not pull the MP back into the
    /// lane it crossed.
    pub fn take_crossed(&mut self) -> Option<f64> {
        self.crossed.take()
    }

    /// One period: the path, the MP's arc length on it, the obstacles and `velocity(id)`,
    /// each one's estimated velocity.
    pub fn decide(
        &mut self,
        path: &Polyline,
        s_mp: f64,
        obstacles: &[ObstacleState],
        velocity: impl Fn(u32) -> DVec2,
    ) -> GateDecision {
        let c = &self.config;
        if let Some((id, s_go)) = self.crossing {
            if s_mp >= s_go - c.beyond_m {
                // The MP is across.
                self.crossing = None;
                self.crossed = Some(s_mp);
            } else if !obstacles.iter().any(|o| o.id == id) {
                self.crossing = None;
            }
        }
        let front = s_mp + c.reach_m;
        // The nearest lane ahead of the formation's rear of an obstacle moving across the
        // path, and what it asks for.
        let mut best: Option<(f64, GateDecision, u32)> = None;
        for o in obstacles {
            let v = velocity(o.id);
            let speed = v.length();
            if speed < c.moving_above_mps {
                continue;
            }
            let p = o.p.truncate();
            let (_, s_o) = path.project_xy(p);
            let n = path.tangent_at(s_o).perp();
            let lateral = (p - path.point_at(s_o).truncate()).dot(n);
            let v_lat = v.dot(n);
            if v_lat.abs() < c.across_share * speed {
                continue;
            }
            let r = 0.5 * o.diameter_m;
            let (lane_start, lane_end) = (s_o - r - c.margin_m, s_o + r + c.margin_m);
            if lane_end < s_mp - c.reach_m || lane_start > front + c.lookahead_m {
                // Behind the formation, or too far ahead to matter yet.
                continue;
            }
            let decision = if front >= lane_start {
                // The front is in the lane: never wait there; a crossing under way goes on.
                match self.crossing {
                    Some((id, s_go)) if id == o.id => GateDecision::Go(s_go),
                    _ => GateDecision::Open,
                }
            } else {
                // Before the lane: cross once the obstacle moves away from the path and will
                // be out of the corridor by the time the front reaches the lane; else wait
                // (a crossing not yet in the lane is called off if the obstacle turns back).
                let w = c.corridor_half_m + r;
                let away = lateral * v_lat > 0.0;
                let out_in_s = (w - lateral.abs()).max(0.0) / v_lat.abs();
                let front_in_s = (lane_start - front) / c.dash_mps;
                if away && out_in_s <= front_in_s {
                    GateDecision::Go(lane_end + c.reach_m + c.beyond_m)
                } else {
                    GateDecision::Hold(lane_start - c.standoff_m)
                }
            };
            if best.as_ref().is_none_or(|(s, _, _)| lane_start < *s) {
                best = Some((lane_start, decision, o.id));
            }
        }
        match best {
            Some((_, GateDecision::Go(s), id)) => {
                self.crossing = Some((id, s));
                GateDecision::Go(s)
            }
            Some((_, d, _)) => {
                self.crossing = None;
                d
            }
            None => GateDecision::Open,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec3;

    fn line() -> Polyline {
        Polyline::new(vec![DVec3::new(0.0, 0.0, 0.26), DVec3::new(4.0, 0.0, 0.26)])
    }

    fn obstacle(x: f64, y: f64) -> ObstacleState {
        ObstacleState {
            id: 7,
            p: DVec3::new(x, y, 0.0),
            diameter_m: 0.3,
            height_m: 0.9,
        }
    }

    #[test]
    fn an_obstacle_heading_into_the_corridor_holds_the_target_before_its_lane() {
        let mut g = CrossingGate::new(GateParams::default());
        // Lane of an obstacle at x = 2: 1.77-2.23; the MP at 0.5 (front 0.97) waits at 1.17.
        let heading_in = |_| DVec2::new(0.0, -0.15);
        let d = g.decide(&line(), 0.5, &[obstacle(2.0, 1.0)], heading_in);
        assert!(
            matches!(d, GateDecision::Hold(s) if (s - 1.17).abs() < 1e-9),
            "{d:?}"
        );
        // In the corridor, moving away from the path's centre but not out of it (0.4 m at
        // 0.15 m/s) before the front (at 1.67) could reach the lane: still in the way.
        let d = g.decide(&line(), 1.2, &[obstacle(2.0, -0.3)], heading_in);
        assert!(matches!(d, GateDecision::Hold(_)), "{d:?}");
    }

    #[test]
    fn an_obstacle_out_of_the_corridor_and_moving_away_lets_the_formation_cross_at_speed() {
        let mut g = CrossingGate::new(GateParams::default());
        let away = |_| DVec2::new(0.0, -0.15);
        // 0.75 m off the path, moving off: go, the target beyond the lane (2.23 + 0.47 + 0.2).
        let d = g.decide(&line(), 0.5, &[obstacle(2.0, -0.75)], away);
        assert!(
            matches!(d, GateDecision::Go(s) if (s - 2.9).abs() < 1e-9),
            "{d:?}"
        );
        // The crossing goes on when the obstacle turns back, until the MP is there.
        let back = |_| DVec2::new(0.0, 0.15);
        let d = g.decide(&line(), 1.5, &[obstacle(2.0, -0.6)], back);
        assert!(
            matches!(d, GateDecision::Go(s) if (s - 2.9).abs() < 1e-9),
            "{d:?}"
        );
        assert_eq!(g.take_crossed(), None);
        let d = g.decide(&line(), 2.75, &[obstacle(2.0, -0.2)], back);
        assert_eq!(d, GateDecision::Open);
        assert_eq!(g.take_crossed(), Some(2.75));
        assert_eq!(g.take_crossed(), None);
    }

    #[test]
    fn obstacles_that_stand_move_along_the_path_or_lie_behind_leave_the_target_alone() {
        let mut g = CrossingGate::new(GateParams::default());
        let o = [obstacle(2.0, 0.3)];
        assert_eq!(
            g.decide(&line(), 0.5, &o, |_| DVec2::ZERO),
            GateDecision::Open
        );
        let along = |_| DVec2::new(-0.15, 0.02);
        assert_eq!(g.decide(&line(), 0.5, &o, along), GateDecision::Open);
        let across = |_| DVec2::new(0.0, 0.15);
        assert_eq!(
            g.decide(&line(), 3.0, &[obstacle(2.0, 0.3)], across),
            GateDecision::Open
        );
        // The formation's front already in the lane: never wait there.
        assert_eq!(
            g.decide(&line(), 1.4, &[obstacle(2.0, 0.3)], across),
            GateDecision::Open
        );
    }
}
