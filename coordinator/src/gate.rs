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
//! [`GateParams::moving_above_mps`], or slower once it has turned back across the path, i.e.
//! paces; mostly across the path), the gate decides each period:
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
//! **The beat planned**: an obstacle that paces back and forth leaves the corridor on each
//! side only for twice the time from the corridor's edge to the end of its beat; on a short,
//! fast beat (0.8-1.2 m either side at 0.15-0.2 m/s) that is shorter than the 7-8 s the
//! formation spends in the lane, so going as soon as it is out ends with it coming back into
//! the formation. Once the obstacle has turned back at both ends of its beat
//! ([`GateParams::plan_beat`]), the gate predicts it bouncing between them and plans the
//! crossing: for each offset to the side of the path (0.1 m apart, up to round the end of the
//! beat or [`GateParams::max_side_m`]), the first moment from which the obstacle stays out of
//! the formation's way from [`GateParams::window_margin_s`] before its front enters the lane
//! until as long after its rear has left it, once the MP stands at that offset. The plan with
//! the least wait plus way back to the path wins; it holds the target at its offset, and goes
//! when its moment is now. Crossing beside the path lengthens the window: the obstacle has the
//! offset to cover twice more before it is back; crossing beyond the end of the beat needs no
//! window at all. An obstacle on a known beat stays gated while it slows to turn.
//!
//! A crossing under way keeps its offset while its window stays clear (the MP is taken to stand
//! at it: a Go does not flicker with a Hold as the MP moves about the offset's tolerance).
//! Once the formation's front is in the lane it never holds (waiting there is the trap); the
//! shield guards it as always. The one exception: a formation pushed into the lane while it
//! waited on a known beat (its front in, the MP not yet, no crossing under way: the avoidance
//! controllers and the shield push it about) plans on as before the lane, so it goes if the
//! window is open and else backs straight out, instead of letting the nominal target crawl in. An obstacle that stops, or moves slower than the threshold, is
//! the avoidance controller's to go round or over as it was trained to. The gate only moves
//! the target; the controllers, the fusion and the shield act on it as on any other. The
//! settings are
//! [`cdpr_proto::params::GateParams`] (`[params.gate]` in a scenario file).

use std::collections::BTreeMap;

use cdpr_proto::msg::ObstacleState;
use cdpr_proto::params::GateParams;
use cdpr_proto::path::Polyline;
use glam::DVec2;

/// What the gate says this period. `lateral_m` is the target's offset from the path along its
/// left normal (the tangent turned a quarter anticlockwise), m: 0 but for a planned crossing
/// to the side.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GateDecision {
    /// No obstacle moving across the path ahead: the target as it is.
    Open,
    /// Wait: the target goes no further along the path than `s_m`, m.
    Hold {
        /// Arc length, m.
        s_m: f64,
        /// Offset to the side, m.
        lateral_m: f64,
    },
    /// Cross: the target is at least at `s_m`, m.
    Go {
        /// Arc length, m.
        s_m: f64,
        /// Offset to the side, m.
        lateral_m: f64,
    },
}

/// An obstacle's lateral speed above which its heading counts (below it, it is turning), m/s.
const TURN_SPEED_MPS: f64 = 0.03;
/// The weight of each period's lateral speed in a beat's running mean (about a second).
const SPEED_MEAN_WEIGHT: f64 = 0.02;
/// The time step of the crossing planner's look ahead, s.
const PLAN_STEP_S: f64 = 0.2;
/// The spacing of the sideways offsets the planner tries, m.
const SIDE_STEP_M: f64 = 0.1;
/// The MP counts as at its planned offset within this, m.
const SIDE_TOLERANCE_M: f64 = 0.1;
/// A crossing offset other than the one planned last period must save this much time, s: the
/// plan does not flicker between two of nearly the same cost.
const REPLAN_GAIN_S: f64 = 1.0;

/// What the gate has seen of an obstacle's motion across the path: the ends of its beat.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Beat {
    /// The lowest and highest lateral offsets seen, m.
    lo: f64,
    hi: f64,
    /// It turned back at the low (high) end: that end is known.
    lo_turned: bool,
    hi_turned: bool,
    /// The sign of its last clear lateral speed.
    heading: i8,
    /// Its lateral speed while it moves (a running mean, turns left out), m/s.
    speed_mps: f64,
}

impl Beat {
    fn new(lateral: f64, v_lat: f64) -> Self {
        let mut b = Self {
            lo: lateral,
            hi: lateral,
            lo_turned: false,
            hi_turned: false,
            heading: 0,
            speed_mps: v_lat.abs(),
        };
        b.observe(lateral, v_lat);
        b
    }

    fn observe(&mut self, lateral: f64, v_lat: f64) {
        self.lo = self.lo.min(lateral);
        self.hi = self.hi.max(lateral);
        let sign = if v_lat > TURN_SPEED_MPS {
            1
        } else if v_lat < -TURN_SPEED_MPS {
            -1
        } else {
            0
        };
        if v_lat.abs() > TURN_SPEED_MPS {
            self.speed_mps += SPEED_MEAN_WEIGHT * (v_lat.abs() - self.speed_mps);
        }
        if sign != 0 {
            self.hi_turned |= self.heading == 1 && sign == -1;
            self.lo_turned |= self.heading == -1 && sign == 1;
            self.heading = sign;
        }
    }

    /// It has turned back at an end: it paces (one that walks in to stop never turns back).
    fn paces(&self) -> bool {
        self.lo_turned || self.hi_turned
    }

    /// Both ends seen.
    fn known(&self) -> bool {
        self.lo_turned && self.hi_turned && self.hi - self.lo > SIDE_STEP_M
    }

    /// Where an obstacle at `y` moving across at `v` will be (see [`Prediction`]).
    fn predict(&self, y: f64, v: f64) -> Prediction {
        let (mut lo, mut hi) = (self.lo.min(y), self.hi.max(y));
        // Heading to an end not seen yet: it is out there at least as far as it is now, and
        // back no sooner than if it turned now.
        let heading_to_unknown = if v >= 0.0 {
            !self.hi_turned
        } else {
            !self.lo_turned
        };
        let v_now = if heading_to_unknown { -v } else { v };
        if heading_to_unknown && v >= 0.0 {
            hi = y;
        } else if heading_to_unknown {
            lo = y;
        }
        lo = lo.min(hi - 1e-6);
        let speed = v.abs().max(1e-6);
        // The prediction holds until it reaches an end not seen.
        let (first_end, first_known, second_known) = if v_now >= 0.0 {
            (hi - y, self.hi_turned, self.lo_turned || heading_to_unknown)
        } else {
            (y - lo, self.lo_turned, self.hi_turned || heading_to_unknown)
        };
        let until_s = if !first_known {
            first_end / speed
        } else if !second_known {
            (first_end + (hi - lo)) / speed
        } else {
            f64::INFINITY
        };
        Prediction {
            lo,
            hi,
            y: y.clamp(lo, hi),
            v: speed.copysign(v_now),
            until_s,
            out_there: heading_to_unknown.then_some((y, v >= 0.0)),
        }
    }
}

/// Where an obstacle on its beat will be: it bounces between the beat's ends. Heading to an
/// end it has not turned back at yet, it is taken to turn back now (it returns no sooner
/// than that, but it is out there, as far as it is now or further: the formation keeps out
/// of that side); the prediction ends when it reaches an end not seen (then anything goes).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Prediction {
    lo: f64,
    hi: f64,
    y: f64,
    v: f64,
    until_s: f64,
    /// Heading to an end not seen: where it is, and whether towards the high end.
    out_there: Option<(f64, bool)>,
}

impl Prediction {
    /// The lateral offset `t` s from now, if known.
    fn lateral_at(&self, t: f64) -> Option<f64> {
        if t > self.until_s {
            return None;
        }
        let len = self.hi - self.lo;
        let u = self.y - self.lo;
        // Unfolded, the beat is a circle of length 2 len: forward on it is towards `hi`, then
        // back.
        let phase = if self.v >= 0.0 { u } else { 2.0 * len - u };
        let p = (phase + self.v.abs() * t).rem_euclid(2.0 * len);
        Some(self.lo + if p <= len { p } else { 2.0 * len - p })
    }

    /// A formation centred `lateral` off the path, `half_m` wide either side, is in the way of
    /// the obstacle out there now (heading to an end not seen).
    fn out_there_in_the_way(&self, lateral: f64, half_m: f64) -> bool {
        match self.out_there {
            Some((y, true)) => lateral + half_m > y,
            Some((y, false)) => lateral - half_m < y,
            None => false,
        }
    }
}

/// The crossing of one lane on a known beat: how long to wait, and how far to the side.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Plan {
    wait_s: f64,
    lateral_m: f64,
}

/// What the planner needs of the formation and the obstacle.
struct Crossing<'a> {
    beat: &'a Beat,
    /// The obstacle's lateral offset and lateral speed.
    y: f64,
    v: f64,
    /// The formation's way is `half_m` either side of its centre line (the obstacle's radius
    /// in it).
    half_m: f64,
    /// The MP's lateral offset now.
    mp_lateral_m: f64,
    /// From the moment it goes: when the front enters the lane and when the rear leaves it, s.
    enter_s: f64,
    leave_s: f64,
    /// The offset planned last period, if any.
    previous: Option<f64>,
    /// The offset of the crossing under way past this obstacle, if any: the MP is taken to
    /// stand at it (else a Go flickers with a Hold as the MP moves about the tolerance).
    going: Option<f64>,
}

/// The earliest, shortest crossing that keeps the obstacle, on its beat, out of the
/// formation's way from `window_margin_s` before the front enters the lane until as long after
/// the rear has left it: for each offset to the side (up to round the beat's end), the first
/// moment from which the way stays clear, once the MP stands at that offset; the cost is the
/// wait plus the way back to the path. None if no offset within `max_side_m` ever is.
fn plan_crossing(c: &GateParams, x: &Crossing) -> Option<Plan> {
    let speed = x.beat.speed_mps.max(x.v.abs()).max(TURN_SPEED_MPS);
    let pred = x.beat.predict(x.y, speed.copysign(x.v));
    let period_s = 2.0 * (pred.hi - pred.lo) / speed;
    let reach = pred.lo.abs().max(pred.hi.abs()) + x.half_m + SIDE_STEP_M;
    let max_side = c.max_side_m.min(reach);
    let side_s = (max_side + x.mp_lateral_m.abs()) / c.dash_mps;
    // From a start, the window checked: its first and last step. While the obstacle is out
    // there it comes back later than predicted, by as much as it goes further: the way must
    // stay clear from now on.
    let out_there = pred.out_there.is_some();
    let first = ((x.enter_s - c.window_margin_s).max(0.0) / PLAN_STEP_S).floor() as usize;
    let last = ((x.leave_s + c.window_margin_s) / PLAN_STEP_S).ceil() as usize;
    // Starts over one beat's period after the MP can be anywhere: beyond it, all repeats.
    let starts = ((period_s + side_s) / PLAN_STEP_S).ceil() as usize + 1;
    let ys: Vec<Option<f64>> = (0..starts + last + 1)
        .map(|k| pred.lateral_at(k as f64 * PLAN_STEP_S))
        .collect();
    let mut blocked = vec![0u32; ys.len() + 1];
    let n = (max_side / SIDE_STEP_M).floor() as i64;
    let mut best: Option<(f64, Plan)> = None;
    for j in -n..=n {
        let lateral = j as f64 * SIDE_STEP_M;
        if pred.out_there_in_the_way(lateral, x.half_m) {
            continue;
        }
        // blocked[k] counts the steps before k in which the obstacle is (or may be) in the
        // way.
        for (k, y) in ys.iter().enumerate() {
            let in_way = y.is_none_or(|y| (y - lateral).abs() < x.half_m);
            blocked[k + 1] = blocked[k] + u32::from(in_way);
        }
        let to_side_s = if x
            .going
            .is_some_and(|g| (g - lateral).abs() < 0.5 * SIDE_STEP_M)
        {
            0.0
        } else {
            ((lateral - x.mp_lateral_m).abs() - SIDE_TOLERANCE_M).max(0.0) / c.dash_mps
        };
        let k0 = (to_side_s / PLAN_STEP_S).ceil() as usize;
        let from = |g: usize| if out_there { 0 } else { g + first };
        let Some(g) = (k0..starts).find(|g| blocked[g + last + 1] == blocked[from(*g)]) else {
            continue;
        };
        let wait_s = g as f64 * PLAN_STEP_S;
        let mut cost = wait_s + lateral.abs() / c.dash_mps;
        if x.previous
            .is_some_and(|p| (p - lateral).abs() > 0.5 * SIDE_STEP_M)
        {
            cost += REPLAN_GAIN_S;
        }
        if best.as_ref().is_none_or(|(b, _)| cost < *b) {
            best = Some((
                cost,
                Plan {
                    wait_s,
                    lateral_m: lateral,
                },
            ));
        }
    }
    best.map(|(_, p)| p)
}

/// A crossing under way: the obstacle, and where the target jumped to.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Under {
    id: u32,
    s_m: f64,
    lateral_m: f64,
}

/// The gate's state: the beats seen, the plans, the crossing under way, if any.
#[derive(Debug, Clone)]
pub struct CrossingGate {
    config: GateParams,
    /// What has been seen of each obstacle's beat, by id.
    beats: BTreeMap<u32, Beat>,
    /// The offset planned last period, by obstacle id.
    planned: BTreeMap<u32, f64>,
    crossing: Option<Under>,
    /// Where the MP stood when its last crossing ended, until taken ([`Self::take_crossed`]).
    crossed: Option<f64>,
}

impl CrossingGate {
    /// A gate with these settings (`enabled` is the coordinator's to read).
    pub fn new(config: GateParams) -> Self {
        Self {
            config,
            beats: BTreeMap::new(),
            planned: BTreeMap::new(),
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

    /// One period: the path, the MP's position (plan) and arc length on it, the obstacles and
    /// `velocity(id)`, each one's estimated velocity.
    pub fn decide(
        &mut self,
        path: &Polyline,
        mp: DVec2,
        s_mp: f64,
        obstacles: &[ObstacleState],
        velocity: impl Fn(u32) -> DVec2,
    ) -> GateDecision {
        let c = &self.config;
        if let Some(u) = self.crossing {
            if s_mp >= u.s_m - c.beyond_m {
                // The MP is across.
                self.crossing = None;
                self.crossed = Some(s_mp);
            } else if !obstacles.iter().any(|o| o.id == u.id) {
                self.crossing = None;
            }
        }
        // An obstacle gone is forgotten.
        self.beats
            .retain(|id, _| obstacles.iter().any(|o| o.id == *id));
        let front = s_mp + c.reach_m;
        // The nearest lane ahead of the formation's rear of an obstacle moving across the
        // path, and what it asks for.
        let mut best: Option<(f64, GateDecision, u32)> = None;
        let mut plans = BTreeMap::new();
        for o in obstacles {
            let v = velocity(o.id);
            let p = o.p.truncate();
            let (_, s_o) = path.project_xy(p);
            let n = path.tangent_at(s_o).perp();
            let lateral = (p - path.point_at(s_o).truncate()).dot(n);
            let v_lat = v.dot(n);
            let beat = *self
                .beats
                .entry(o.id)
                .and_modify(|b| b.observe(lateral, v_lat))
                .or_insert_with(|| Beat::new(lateral, v_lat));
            let speed = v.length();
            // An obstacle on a known beat stays gated while it slows to turn back.
            let planned = c.plan_beat && beat.known();
            let plan_it = c.plan_beat && (planned || beat.heading != 0);
            // A slow obstacle that has turned back once and moves across paces: gated too.
            let paces = c.plan_beat && beat.paces() && v_lat.abs() > TURN_SPEED_MPS;
            let slow = speed < c.moving_above_mps && !paces;
            if !planned && (slow || v_lat.abs() < c.across_share * speed) {
                continue;
            }
            let r = 0.5 * o.diameter_m;
            let (lane_start, lane_end) = (s_o - r - c.margin_m, s_o + r + c.margin_m);
            if lane_end < s_mp - c.reach_m || lane_start > front + c.lookahead_m {
                // Behind the formation, or too far ahead to matter yet.
                continue;
            }
            let s_go = lane_end + c.reach_m + c.beyond_m;
            let s_hold = lane_start - c.standoff_m;
            let w = c.corridor_half_m + r;
            let under_way = self.crossing.filter(|u| u.id == o.id);
            // A formation that drifted into the lane before it went (the MP itself not yet
            // in it) plans as before the lane: it goes, or backs out.
            let in_lane = front >= lane_start;
            let drifted_in = under_way.is_none() && s_mp < lane_start;
            let decision = if in_lane && !(plan_it && drifted_in) {
                // The front is in the lane: never wait there; a crossing under way goes on.
                match under_way {
                    Some(u) => GateDecision::Go {
                        s_m: u.s_m,
                        lateral_m: u.lateral_m,
                    },
                    None => GateDecision::Open,
                }
            } else if plan_it {
                // Before the lane of an obstacle whose beat is known: go when the plan says
                // now, else wait where it says (straight back out of the lane first, where
                // the front drifted in).
                let mp_lateral_m = (mp - path.point_at(s_o).truncate()).dot(n);
                let plan = plan_crossing(
                    c,
                    &Crossing {
                        beat: &beat,
                        y: lateral,
                        v: v_lat,
                        half_m: w + c.margin_m,
                        mp_lateral_m,
                        enter_s: (lane_start - front).max(0.0) / c.dash_mps,
                        leave_s: (lane_end + c.reach_m - s_mp) / c.dash_mps,
                        previous: self.planned.get(&o.id).copied(),
                        going: under_way.map(|u| u.lateral_m),
                    },
                );
                match plan {
                    Some(p) => {
                        plans.insert(o.id, p.lateral_m);
                        if p.wait_s == 0.0 {
                            GateDecision::Go {
                                s_m: s_go,
                                lateral_m: p.lateral_m,
                            }
                        } else {
                            GateDecision::Hold {
                                s_m: s_hold,
                                lateral_m: if in_lane { mp_lateral_m } else { p.lateral_m },
                            }
                        }
                    }
                    None => GateDecision::Hold {
                        s_m: s_hold,
                        lateral_m: if in_lane { mp_lateral_m } else { 0.0 },
                    },
                }
            } else {
                // Before the lane: cross once the obstacle moves away from the path and will
                // be out of the corridor by the time the front reaches the lane; else wait
                // (a crossing not yet in the lane is called off if the obstacle turns back).
                let away = lateral * v_lat > 0.0;
                let out_in_s = (w - lateral.abs()).max(0.0) / v_lat.abs();
                let front_in_s = (lane_start - front) / c.dash_mps;
                if away && out_in_s <= front_in_s {
                    GateDecision::Go {
                        s_m: s_go,
                        lateral_m: 0.0,
                    }
                } else {
                    GateDecision::Hold {
                        s_m: s_hold,
                        lateral_m: 0.0,
                    }
                }
            };
            if best.as_ref().is_none_or(|(s, _, _)| lane_start < *s) {
                best = Some((lane_start, decision, o.id));
            }
        }
        self.planned = plans;
        match best {
            Some((_, GateDecision::Go { s_m, lateral_m }, id)) => {
                self.crossing = Some(Under { id, s_m, lateral_m });
                GateDecision::Go { s_m, lateral_m }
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

    /// The gate going as soon as the obstacle is out (no beat planned).
    fn unplanned() -> CrossingGate {
        CrossingGate::new(GateParams {
            plan_beat: false,
            ..GateParams::default()
        })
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
        let mut g = unplanned();
        // Lane of an obstacle at x = 2: 1.77-2.23; the MP at 0.5 (front 0.97) waits at 1.17.
        let heading_in = |_| DVec2::new(0.0, -0.15);
        let d = g.decide(
            &line(),
            DVec2::new(0.5, 0.0),
            0.5,
            &[obstacle(2.0, 1.0)],
            heading_in,
        );
        assert!(
            matches!(d, GateDecision::Hold { s_m: s, lateral_m: 0.0 } if (s - 1.17).abs() < 1e-9),
            "{d:?}"
        );
        // In the corridor, moving away from the path's centre but not out of it (0.4 m at
        // 0.15 m/s) before the front (at 1.67) could reach the lane: still in the way.
        let d = g.decide(
            &line(),
            DVec2::new(1.2, 0.0),
            1.2,
            &[obstacle(2.0, -0.3)],
            heading_in,
        );
        assert!(matches!(d, GateDecision::Hold { .. }), "{d:?}");
    }

    #[test]
    fn an_obstacle_out_of_the_corridor_and_moving_away_lets_the_formation_cross_at_speed() {
        let mut g = unplanned();
        let away = |_| DVec2::new(0.0, -0.15);
        // 0.75 m off the path, moving off: go, the target beyond the lane (2.23 + 0.47 + 0.2).
        let d = g.decide(
            &line(),
            DVec2::new(0.5, 0.0),
            0.5,
            &[obstacle(2.0, -0.75)],
            away,
        );
        assert!(
            matches!(d, GateDecision::Go { s_m: s, lateral_m: 0.0 } if (s - 2.9).abs() < 1e-9),
            "{d:?}"
        );
        // The crossing goes on when the obstacle turns back, until the MP is there.
        let back = |_| DVec2::new(0.0, 0.15);
        let d = g.decide(
            &line(),
            DVec2::new(1.5, 0.0),
            1.5,
            &[obstacle(2.0, -0.6)],
            back,
        );
        assert!(
            matches!(d, GateDecision::Go { s_m: s, lateral_m: 0.0 } if (s - 2.9).abs() < 1e-9),
            "{d:?}"
        );
        assert_eq!(g.take_crossed(), None);
        let d = g.decide(
            &line(),
            DVec2::new(2.75, 0.0),
            2.75,
            &[obstacle(2.0, -0.2)],
            back,
        );
        assert_eq!(d, GateDecision::Open);
        assert_eq!(g.take_crossed(), Some(2.75));
        assert_eq!(g.take_crossed(), None);
    }

    #[test]
    fn obstacles_that_stand_move_along_the_path_or_lie_behind_leave_the_target_alone() {
        let mut g = unplanned();
        let o = [obstacle(2.0, 0.3)];
        assert_eq!(
            g.decide(&line(), DVec2::new(0.5, 0.0), 0.5, &o, |_| DVec2::ZERO),
            GateDecision::Open
        );
        let along = |_| DVec2::new(-0.15, 0.02);
        assert_eq!(
            g.decide(&line(), DVec2::new(0.5, 0.0), 0.5, &o, along),
            GateDecision::Open
        );
        let across = |_| DVec2::new(0.0, 0.15);
        assert_eq!(
            g.decide(
                &line(),
                DVec2::new(3.0, 0.0),
                3.0,
                &[obstacle(2.0, 0.3)],
                across
            ),
            GateDecision::Open
        );
        // The formation's front already in the lane: never wait there.
        assert_eq!(
            g.decide(
                &line(),
                DVec2::new(1.4, 0.0),
                1.4,
                &[obstacle(2.0, 0.3)],
                across
            ),
            GateDecision::Open
        );
    }

    #[test]
    fn a_beat_predicts_the_obstacle_turning_back_at_its_ends() {
        let b = Beat {
            lo: -1.0,
            hi: 1.0,
            lo_turned: true,
            hi_turned: true,
            heading: 1,
            speed_mps: 0.2,
        };
        let at = |y: f64, v: f64, t: f64| b.predict(y, v).lateral_at(t).unwrap();
        let close = |a: f64, e: f64| (a - e).abs() < 1e-9;
        assert!(close(at(0.5, 0.2, 2.5), 1.0));
        assert!(close(at(0.5, 0.2, 5.0), 0.5));
        assert!(close(at(0.5, 0.2, 20.0), 0.5), "one period on");
        assert!(close(at(0.5, -0.2, 2.5), 0.0));
        assert!(close(at(0.5, -0.2, 10.0), -0.5));
        // The high end not seen: heading there, it is taken to turn back now (it comes back
        // later than that: the planner keeps the way clear from now on) and it is out there.
        let half = Beat {
            hi: 0.5,
            hi_turned: false,
            ..b
        };
        let p = half.predict(0.5, 0.2);
        assert!(close(p.lateral_at(2.5).unwrap(), 0.0));
        assert!(close(p.lateral_at(7.5).unwrap(), -1.0));
        assert!(p.out_there_in_the_way(0.0, 0.6));
        assert!(!p.out_there_in_the_way(-0.2, 0.6));
        // Heading to the low end, seen: it holds until the high one is reached.
        let p = half.predict(0.0, -0.2);
        assert!(close(p.until_s, 12.5), "{p:?}");
        assert_eq!(p.out_there, None);
    }

    #[test]
    fn the_ends_of_a_beat_are_known_once_the_obstacle_turned_back_at_both() {
        let mut b = Beat::new(0.2, 0.18);
        let mut y = 0.2;
        let mut v = 0.18;
        let mut known_at = None;
        for k in 0..2000 {
            let t = k as f64 * 0.02;
            y += v * 0.02;
            if !(-0.7..=0.9).contains(&y) {
                v = -v;
            }
            b.observe(y, v);
            if b.known() && known_at.is_none() {
                known_at = Some(t);
            }
        }
        // Up to 0.9 (3.9 s), down to -0.7 (8.9 s more), and back: known on the second turn.
        let t = known_at.expect("both ends seen");
        assert!((12.0..13.5).contains(&t), "{t}");
        assert!(
            (b.hi - 0.9).abs() < 0.01 && (b.lo + 0.7).abs() < 0.01,
            "{b:?}"
        );
    }

    /// A formation that follows the gate's target at up to `dash_mps`, with an obstacle 0.3 m
    /// wide pacing across the path on a beat of +-`beat_m` at `speed_mps`: the first time the
    /// obstacle is in the formation's way (the footprint the gate plans with: its reach along
    /// the path, the corridor across, the obstacle's radius added) and when the MP is past
    /// the lane.
    fn kinematic_crossing(beat_m: f64, speed_mps: f64, plan_beat: bool) -> (Option<f64>, f64) {
        let (contact, past_s, _) = kinematic_crossing_shoved(beat_m, speed_mps, plan_beat, false);
        (contact, past_s)
    }

    /// The same; with `shove`, once the obstacle has been seen to turn at both ends, the MP
    /// waiting is shoved forward, its front 0.05 m into the lane, while the obstacle is out of
    /// its corridor (as the avoidance controllers push it about in the
    /// coordinator).
    fn kinematic_crossing_shoved(
        beat_m: f64,
        speed_mps: f64,
        plan_beat: bool,
        shove: bool,
    ) -> (Option<f64>, f64, bool) {
        let mut shoved = false;
        let c = GateParams {
            plan_beat,
            ..GateParams::default()
        };
        let mut g = CrossingGate::new(c.clone());
        let path = Polyline::new(vec![DVec3::new(0.0, 0.0, 0.26), DVec3::new(8.0, 0.0, 0.26)]);
        let dt = 0.02;
        let (mut mp, mut y, mut v, mut s_nominal) = (DVec2::ZERO, 0.0, speed_mps, 0.0);
        let r = 0.15;
        let mut contact = None;
        for k in 0..8000 {
            let t = k as f64 * dt;
            y += v * dt;
            if y.abs() > beat_m {
                v = -v;
            }
            let o = ObstacleState {
                id: 1,
                p: DVec3::new(3.0, y, 0.0),
                diameter_m: 2.0 * r,
                height_m: 0.9,
            };
            let s_mp = mp.x;
            if let Some(s) = g.take_crossed() {
                s_nominal = f64::max(s_nominal, s);
            }
            s_nominal = (s_nominal + 0.06 * dt).min(s_mp + 0.3);
            let decision = g.decide(&path, mp, s_mp, &[o], |_| DVec2::new(0.0, v));
            let target = match decision {
                GateDecision::Open => DVec2::new(s_nominal, 0.0),
                GateDecision::Hold { s_m, lateral_m } => DVec2::new(s_m.min(s_nominal), lateral_m),
                GateDecision::Go { s_m, lateral_m } => DVec2::new(s_m.max(s_nominal), lateral_m),
            };
            let step = (target - mp) * 1.5;
            mp += step.clamp_length_max(c.dash_mps) * dt;
            // Out of the formation's corridor by 0.15 m, heading in or out.
            let clear = (y - mp.y).abs() > c.corridor_half_m + r + 0.15;
            let waiting = matches!(decision, GateDecision::Hold { .. });
            if shove && !shoved && clear && waiting && t > 4.0 * beat_m / speed_mps {
                mp.x = 3.0 - r - c.margin_m - c.reach_m + 0.05;
                s_nominal = mp.x;
                shoved = true;
            }
            let in_way =
                (3.0 - mp.x).abs() < c.reach_m + r && (y - mp.y).abs() < c.corridor_half_m + r;
            if in_way && contact.is_none() {
                contact = Some(t);
            }
            if mp.x > 3.0 + r + c.reach_m + 0.1 {
                return (contact, t, shoved);
            }
        }
        (contact, f64::INFINITY, shoved)
    }

    /// No contact, and the formation past the lane within the run.
    fn assert_crossed_clear(beat_m: f64, speed: f64, contact: Option<f64>, past_s: f64) {
        let case = format!("beat {beat_m} m at {speed} m/s, past at {past_s} s");
        assert_eq!(contact, None, "{case}");
        assert!(past_s < 120.0, "{case}");
    }

    #[test]
    fn on_a_short_fast_beat_the_planned_crossing_keeps_the_obstacle_out_of_the_way() {
        // Out of the formation's way for 1 s a beat: no window on the path's centre line.
        for (beat_m, speed) in [(0.8, 0.18), (1.0, 0.2), (1.2, 0.15), (1.5, 0.2)] {
            let (contact, past_s) = kinematic_crossing(beat_m, speed, true);
            assert_crossed_clear(beat_m, speed, contact, past_s);
        }
        // Going as soon as the obstacle is out, it comes back into the way.
        let (contact, _) = kinematic_crossing(0.8, 0.18, false);
        assert!(contact.is_some());
    }

    #[test]
    fn a_slow_obstacle_is_gated_once_it_has_turned_back_and_not_while_it_walks_in() {
        // Walking in below `moving_above_mps`, it is the avoidance controller's (it may stop
        // on the path, to be gone round or passed over).
        let mut g = CrossingGate::new(GateParams::default());
        let mp = DVec2::new(0.5, 0.0);
        let walking_in = |_| DVec2::new(0.0, -0.07);
        for k in 0..100 {
            let o = obstacle(2.0, 1.0 - 0.07 * 0.02 * k as f64);
            assert_eq!(
                g.decide(&line(), mp, 0.5, &[o], walking_in),
                GateDecision::Open
            );
        }
        // Turned back, it paces: the gate plans its crossing like a fast one's (out of the
        // corridor and heading away to an end not seen yet, it says go).
        let back = |_| DVec2::new(0.0, 0.07);
        let d = g.decide(&line(), mp, 0.5, &[obstacle(2.0, 0.85)], back);
        assert!(matches!(d, GateDecision::Go { .. }), "{d:?}");
        // Slow pacers of `never-stops` (0.05-0.1 m/s) are crossed clear of, on the path or
        // round an end of the beat (ungated, a 0.09 m/s pacer met the formation in its lane).
        for (beat_m, speed) in [(0.8, 0.05), (1.2, 0.07), (1.5, 0.09)] {
            let (contact, past_s) = kinematic_crossing(beat_m, speed, true);
            assert_crossed_clear(beat_m, speed, contact, past_s);
        }
    }

    #[test]
    fn a_formation_shoved_into_the_lane_while_it_waits_backs_out_or_goes() {
        // Its front shoved into the lane before the plan's moment, the formation plans on (it
        // backs out or goes) instead of letting the nominal target crawl in.
        // (Each of these touched when the nominal target crawled on from where it was shoved.)
        for (beat_m, speed) in [
            (0.8, 0.15),
            (0.8, 0.2),
            (0.9, 0.18),
            (1.0, 0.18),
            (1.1, 0.18),
        ] {
            let (contact, past_s, shoved) = kinematic_crossing_shoved(beat_m, speed, true, true);
            assert!(shoved, "beat {beat_m} m at {speed} m/s: never shoved");
            assert_crossed_clear(beat_m, speed, contact, past_s);
        }
    }
}
