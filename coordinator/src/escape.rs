//! The escape planner: a planned way out for a formation that no avoidance controller gets
//! past.
//!
//! The learned policy, and the teacher the stall recovery hands over to, see one obstacle at a
//! time (the OAC state has room for one, eq. 12; `cdpr_oac::attention` picks it). With two
//! obstacles near, a formation can end up wrapped round the first one or caught between the
//! two: whichever obstacle the controller is shown, the way it plans round that one runs into
//! the other, and the shield (`crate::shield`) holds the bases still short of it. The stall
//! recovery's teacher then drives for the rest of the run without getting by: all 10 of the
//! runs of `cdpr eval --in-coordinator --mix two-obstacles --seed 9200` that missed the goal
//! (0.975 of 400) were such formations, 1.0-2.9 m short of the goal after 27-58 s of recovery.
//!
//! What a navigation stack does there is plan in the map rather than react to the nearest
//! thing: [`Escape`] watches the MP's progress along the path and, when it has made none for
//! [`EscapeParams::after_s`] while an obstacle is near and every obstacle near stood still (the
//! whole time: a pacing obstacle stands for a moment as it turns),
//! plans a way for the MP round all of them at once ([`plan_way`]: A* on a grid whose cells
//! cost more the nearer they lie to an obstacle, every obstacle's footprint widened by the
//! formation's reach and a margin), to the first point of the path clear of them all beyond
//! them ([`rejoin_s`]). It drives the MP along that way (pure pursuit at
//! [`EscapeParams::speed_mps`]), every base on top of that to its slot of the formation's
//! square, and replans once a second from where the formation stands. At the rejoin point the
//! target jumps there and the avoidance controller drives again, started afresh; so it does
//! after [`EscapeParams::max_s`].
//!
//! The escape only replaces the fused command (eq. 13): the shield filters it like any other,
//! so it never costs a clearance, and a run that keeps making progress, or whose obstacles
//! keep moving, never escapes. Obstacles that move are left to the avoidance controller: a
//! plan on their positions would be stale before the formation got there.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use cdpr_oac::surface_distance_m;
use cdpr_proto::NUM_BASES;
use cdpr_proto::frames::nominal_direction;
use cdpr_proto::msg::ObstacleState;
use cdpr_proto::params::{EscapeParams, RobotParams};
use cdpr_proto::path::Polyline;
use glam::{DVec2, DVec3};

/// Grid cell of the planner, m.
pub const CELL_M: f64 = 0.05;
/// The grid reaches this far beyond the MP, the rejoin point and every obstacle planned round,
/// m.
pub const GRID_MARGIN_M: f64 = 1.5;
/// A cell inside an obstacle's widened footprint costs up to this many times its length more
/// (at the obstacle's surface): the way keeps clear where it can and still leaves a footprint
/// it starts in.
pub const NEAR_COST: f64 = 200.0;
/// The MP steers at the point of the way this far ahead of its nearest one, m.
pub const LOOKAHEAD_M: f64 = 0.3;
/// Nearer the rejoin point than this (horizontally) ends the escape, m.
pub const ARRIVED_M: f64 = 0.1;
/// The rejoin point lies at least this far along the path beyond the MP, m.
pub const MIN_AHEAD_M: f64 = 0.3;
/// How fast a base moves to its slot of the square, 1/s.
pub const K_SHAPE_PER_S: f64 = 1.0;
/// Progress along the path smaller than this is none, m.
pub const MIN_PROGRESS_M: f64 = 0.05;
/// Nearer the path's end than this is never a stall, m.
pub const GOAL_MARGIN_M: f64 = 0.1;
/// The way is planned again this often, s.
pub const REPLAN_S: f64 = 1.0;
/// A stall needs the target at least this far ahead of the MP along the path, m (it leads by
/// up to 0.10 m while the MP is held up; a MP ahead of the trajectory's time waits for it).
pub const TARGET_LEADS_M: f64 = 0.05;

/// A disk to plan round: an obstacle's footprint, in the plane, m.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Disk {
    /// Centre, m, F_I.
    pub c: DVec2,
    /// Radius, m.
    pub r: f64,
}

impl Disk {
    /// The footprint of an obstacle.
    pub fn of(o: &ObstacleState) -> Self {
        Self {
            c: o.p.truncate(),
            r: o.radius_m(),
        }
    }
}

/// How much more than its length a step through `p` costs: 0 farther than `clearance_m` from
/// every disk's edge, rising with the square of the depth to [`NEAR_COST`] at the edge and on
/// inside.
fn near_cost(p: DVec2, disks: &[Disk], clearance_m: f64) -> f64 {
    disks
        .iter()
        .map(|d| {
            let depth = (d.r + clearance_m - (p - d.c).length()) / clearance_m;
            NEAR_COST * depth.clamp(0.0, 1.0).powi(2)
        })
        .sum()
}

/// The arc length of the first point of `path`, at least [`MIN_AHEAD_M`] beyond `s_mp_m`, that
/// lies beyond every disk the path runs through ahead and is clear of every disk widened by
/// `clearance_m` (the path's end if none is).
pub fn rejoin_s(path: &Polyline, s_mp_m: f64, disks: &[Disk], clearance_m: f64) -> f64 {
    let end = path.length_m();
    let inside = |s: f64| {
        let p = path.point_at(s).truncate();
        disks.iter().any(|d| (p - d.c).length() < d.r + clearance_m)
    };
    let mut s = (s_mp_m + MIN_AHEAD_M).min(end);
    // Past every stretch of the path inside a widened disk that starts before the point: a
    // formation wrapped round an obstacle rejoins beyond it, not in front.
    let mut k = s_mp_m.max(0.0);
    while k < end {
        if inside(k) {
            while k < end && inside(k) {
                k += CELL_M;
            }
            s = s.max(k.min(end));
        } else if k >= s {
            break;
        }
        k += CELL_M;
    }
    s.min(end)
}

/// A* node on the heap: the smallest estimate first.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Open {
    f: f64,
    cell: usize,
}

impl Eq for Open {}

impl Ord for Open {
    fn cmp(&self, other: &Self) -> Ordering {
        other.f.total_cmp(&self.f).then(other.cell.cmp(&self.cell))
    }
}

impl PartialOrd for Open {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

/// The least-cost way from `from` to `to` round `disks`, as points every [`CELL_M`] or so, from
/// `from` to `to`: A* on an 8-connected grid, a step costing its length times one plus
/// [`near_cost`] of where it ends. Every cell can be crossed, so there is always a way; it
/// goes through a widened footprint only where no other way is shorter in that cost.
pub fn plan_way(from: DVec2, to: DVec2, disks: &[Disk], clearance_m: f64) -> Vec<DVec2> {
    let mut lo = from.min(to);
    let mut hi = from.max(to);
    for d in disks {
        lo = lo.min(d.c - DVec2::splat(d.r + clearance_m));
        hi = hi.max(d.c + DVec2::splat(d.r + clearance_m));
    }
    let lo = lo - DVec2::splat(GRID_MARGIN_M);
    let hi = hi + DVec2::splat(GRID_MARGIN_M);
    let nx = ((hi.x - lo.x) / CELL_M).ceil() as usize + 1;
    let ny = ((hi.y - lo.y) / CELL_M).ceil() as usize + 1;
    let centre = |c: usize| lo + DVec2::new((c % nx) as f64, (c / nx) as f64) * CELL_M;
    let cell_of = |p: DVec2| {
        let q = ((p - lo) / CELL_M).round();
        let (x, y) = (
            q.x.clamp(0.0, (nx - 1) as f64),
            q.y.clamp(0.0, (ny - 1) as f64),
        );
        y as usize * nx + x as usize
    };
    let (start, goal) = (cell_of(from), cell_of(to));
    let cost: Vec<f64> = (0..nx * ny)
        .map(|c| 1.0 + near_cost(centre(c), disks, clearance_m))
        .collect();
    let mut g = vec![f64::INFINITY; nx * ny];
    let mut came = vec![usize::MAX; nx * ny];
    let mut heap = BinaryHeap::new();
    g[start] = 0.0;
    heap.push(Open {
        f: (centre(start) - centre(goal)).length(),
        cell: start,
    });
    while let Some(Open { f, cell }) = heap.pop() {
        if cell == goal {
            break;
        }
        if f > g[cell] + (centre(cell) - centre(goal)).length() + 1e-9 {
            continue;
        }
        let (x, y) = ((cell % nx) as i64, (cell / nx) as i64);
        for (dx, dy) in [
            (1, 0),
            (-1, 0),
            (0, 1),
            (0, -1),
            (1, 1),
            (1, -1),
            (-1, 1),
            (-1, -1),
        ] {
            let (a, b) = (x + dx, y + dy);
            if a < 0 || b < 0 || a >= nx as i64 || b >= ny as i64 {
                continue;
            }
            let next = b as usize * nx + a as usize;
            let step = if dx != 0 && dy != 0 {
                CELL_M * std::f64::consts::SQRT_2
            } else {
                CELL_M
            };
            let tentative = g[cell] + step * cost[next];
            if tentative < g[next] {
                g[next] = tentative;
                came[next] = cell;
                heap.push(Open {
                    f: tentative + (centre(next) - centre(goal)).length(),
                    cell: next,
                });
            }
        }
    }
    let mut way = vec![to];
    let mut c = goal;
    while c != start && came[c] != usize::MAX {
        c = came[c];
        way.push(centre(c));
    }
    way.push(from);
    way.reverse();
    way
}

/// The point of `way` [`LOOKAHEAD_M`] further along than its point nearest to `p`.
fn carrot(way: &[DVec2], p: DVec2) -> DVec2 {
    let nearest = way
        .iter()
        .enumerate()
        .min_by(|a, b| (*a.1 - p).length().total_cmp(&(*b.1 - p).length()))
        .map_or(0, |(k, _)| k);
    let mut left = LOOKAHEAD_M;
    for w in way[nearest..].windows(2) {
        let l = (w[1] - w[0]).length();
        if l >= left {
            return w[0] + (w[1] - w[0]) * (left / l);
        }
        left -= l;
    }
    *way.last().unwrap_or(&p)
}

/// Base velocities that carry the MP at `v_mp` while each base moves to its slot of the square
/// of circumradius `radius_m` round the MP, the square turned as the formation stands now (the
/// cyclic assignment of bases to slots that moves them least); all four scaled down together to
/// `v_max`.
pub fn keep_square(
    mp: DVec2,
    bases: &[DVec2; NUM_BASES],
    v_mp: DVec2,
    radius_m: f64,
    v_max: f64,
) -> [DVec2; NUM_BASES] {
    let angle = |v: DVec2| v.y.atan2(v.x);
    let wrap = |a: f64| {
        (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
    };
    // For each cyclic shift, the square's turn (the circular mean of the bases' offsets from
    // their slots) and what it costs.
    let (_, shift, turn) = (0..NUM_BASES)
        .map(|k| {
            let offsets: [f64; NUM_BASES] = std::array::from_fn(|i| {
                wrap(angle(bases[i] - mp) - angle(nominal_direction((i + k) % NUM_BASES)))
            });
            let mean = offsets.iter().map(|a| DVec2::from_angle(*a)).sum::<DVec2>();
            let turn = angle(mean);
            let cost: f64 = offsets.iter().map(|a| wrap(a - turn).powi(2)).sum();
            (cost, k, turn)
        })
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .unwrap_or((0.0, 0, 0.0));
    let mut v: [DVec2; NUM_BASES] = std::array::from_fn(|i| {
        let dir = DVec2::from_angle(turn).rotate(nominal_direction((i + shift) % NUM_BASES));
        v_mp + (mp + dir * radius_m - bases[i]) * K_SHAPE_PER_S
    });
    let fastest = v.iter().map(|x| x.length()).fold(0.0, f64::max);
    if fastest > v_max {
        v.iter_mut().for_each(|x| *x *= v_max / fastest);
    }
    if v.iter().any(|x| !x.is_finite()) {
        return [DVec2::ZERO; NUM_BASES];
    }
    v
}

/// What the coordinator tells the escape each period.
#[derive(Debug, Clone, Copy)]
pub struct EscapeInput<'a> {
    /// The trajectory.
    pub path: &'a Polyline,
    /// Arc length of the MP's projection on the path, m.
    pub s_mp_m: f64,
    /// Arc length of the nominal target (before its reset), m: a formation whose target does
    /// not lead it waits for the trajectory's time, and is not stalled.
    pub s_target_m: f64,
    /// The measured MP, m, F_I.
    pub mp: DVec3,
    /// The measured bases, m, F_I.
    pub bases: &'a [DVec3; NUM_BASES],
    /// The obstacles in view.
    pub obstacles: &'a [ObstacleState],
    /// Whether an obstacle has a share of the command (the fusion weight of eq. 14 above 0).
    pub obstacle_near: bool,
    /// Whether the crossing gate decides the target this period (waiting before an obstacle's
    /// lane, or crossing it): a planned wait, not a stall.
    pub gated: bool,
}

/// What the escape does this period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum EscapeStep {
    /// Nothing: the fused command goes on.
    Idle,
    /// These base velocities replace the fused command, m/s.
    Drive([DVec2; NUM_BASES]),
    /// The escape ended (the rejoin point reached, or its time up): the target goes to arc
    /// length `s_m` and the avoidance controller drives again from this period.
    Done {
        /// Arc length of the rejoin point (the MP's projection if the time ran out), m.
        s_m: f64,
    },
}

/// An escape under way.
#[derive(Debug, Clone)]
struct Active {
    rejoin_s: f64,
    rejoin: DVec2,
    way: Vec<DVec2>,
    periods: u64,
}

/// The escape planner of a coordinator (see the module's description); one call per period.
#[derive(Debug, Clone)]
pub struct Escape {
    params: EscapeParams,
    robot: RobotParams,
    period_s: f64,
    /// The furthest the MP's projection has been along the path since the last progress, m.
    best_s_m: f64,
    /// Periods since the last progress, counted while an obstacle is near.
    still_periods: u64,
    active: Option<Active>,
    /// Escapes started, for the record.
    started: u64,
}

impl Escape {
    /// An escape planner called once every `period_s`.
    pub fn new(params: &EscapeParams, robot: &RobotParams, period_s: f64) -> Self {
        Self {
            params: params.clone(),
            robot: robot.clone(),
            period_s,
            best_s_m: f64::NEG_INFINITY,
            still_periods: 0,
            active: None,
            started: 0,
        }
    }

    /// Whether an escape is under way.
    pub fn active(&self) -> bool {
        self.active.is_some()
    }

    /// How many escapes started.
    pub fn started(&self) -> u64 {
        self.started
    }

    /// The planned way of the escape under way (empty without one), m, F_I.
    pub fn way(&self) -> &[DVec2] {
        self.active.as_ref().map_or(&[], |a| &a.way)
    }

    /// The obstacles to plan round: those whose surface lies within `near_m` of the MP.
    fn near<'a>(
        &self,
        mp: DVec3,
        obstacles: &'a [ObstacleState],
    ) -> impl Iterator<Item = &'a ObstacleState> + Clone + use<'a> {
        let near_m = self.params.near_m;
        obstacles
            .iter()
            .filter(move |o| surface_distance_m(mp, o) < near_m)
    }

    /// One period. `velocity(id)` is an obstacle's estimated velocity.
    pub fn step(&mut self, input: &EscapeInput, velocity: impl Fn(u32) -> DVec2) -> EscapeStep {
        if self.params.after_s <= 0.0 {
            return EscapeStep::Idle;
        }
        let period = self.period_s;
        // No allocation in the idle periods of the 50 Hz loop: only a plan collects the disks.
        let near = self.near(input.mp, input.obstacles);
        let standing = near
            .clone()
            .all(|o| velocity(o.id).length() < self.params.standing_mps);
        let none_near = near.clone().next().is_none();
        let disks = || -> Vec<Disk> { near.clone().map(Disk::of).collect() };
        let mp = input.mp.truncate();
        if let Some(active) = &mut self.active {
            active.periods += 1;
            let arrived = (mp - active.rejoin).length() < ARRIVED_M;
            let out_of_time = active.periods > (self.params.max_s / period).round() as u64;
            if arrived || out_of_time {
                let s_m = if arrived {
                    active.rejoin_s
                } else {
                    input.s_mp_m
                };
                self.active = None;
                self.best_s_m = input.s_mp_m;
                self.still_periods = 0;
                return EscapeStep::Done { s_m };
            }
            let replan = (REPLAN_S / period).round().max(1.0) as u64;
            if active.periods % replan == 0 {
                active.way = plan_way(mp, active.rejoin, &disks(), self.params.clearance_m);
            }
            let to_rejoin = active.rejoin - mp;
            let v_mp = if to_rejoin.length() < LOOKAHEAD_M {
                to_rejoin * (self.params.speed_mps / LOOKAHEAD_M)
            } else {
                (carrot(&active.way, mp) - mp).normalize_or_zero() * self.params.speed_mps
            };
            let bases = input.bases.map(|b| b.truncate());
            // The square as wide as the formation stands: its MP's height kept (a MP raised
            // beside or over an obstacle is not lowered onto it).
            let r = bases.iter().map(|b| (*b - mp).length()).sum::<f64>() / NUM_BASES as f64;
            return EscapeStep::Drive(keep_square(mp, &bases, v_mp, r, self.robot.v_max_mps));
        }
        // The watch: progress along the path, counted while an obstacle is near and every one
        // near stands (a pacing obstacle slows to nearly nothing as it turns: the whole window
        // must see it stand).
        let remaining = input.path.length_m() - input.s_mp_m;
        if input.s_mp_m > self.best_s_m + MIN_PROGRESS_M
            || !input.obstacle_near
            || input.gated
            || remaining < GOAL_MARGIN_M
            || !standing
            || none_near
            || input.s_target_m < input.s_mp_m + TARGET_LEADS_M
        {
            self.best_s_m = input.s_mp_m;
            self.still_periods = 0;
            return EscapeStep::Idle;
        }
        self.still_periods += 1;
        let after = (self.params.after_s / period).round() as u64;
        if self.still_periods < after {
            return EscapeStep::Idle;
        }
        let disks = disks();
        let rejoin_s = rejoin_s(input.path, input.s_mp_m, &disks, self.params.clearance_m);
        let rejoin = input.path.point_at(rejoin_s).truncate();
        let way = plan_way(mp, rejoin, &disks, self.params.clearance_m);
        self.active = Some(Active {
            rejoin_s,
            rejoin,
            way,
            periods: 0,
        });
        self.started += 1;
        self.step(input, velocity)
    }

    /// Starts again (new run, or the node held the formation still).
    pub fn reset(&mut self) {
        *self = Self::new(&self.params, &self.robot, self.period_s);
    }
}

#[cfg(test)]
mod tests {
    use cdpr_proto::frames::nominal_bases;

    use super::*;

    /// The least distance of a way's points to a centre, m.
    fn least_distance(way: &[DVec2], c: DVec2) -> f64 {
        way.iter()
            .map(|p| (*p - c).length())
            .fold(f64::INFINITY, f64::min)
    }

    fn way_length(way: &[DVec2]) -> f64 {
        way.windows(2).map(|w| (w[1] - w[0]).length()).sum()
    }

    #[test]
    fn the_way_goes_round_a_disk_clear_of_its_widened_footprint_and_not_far_round() {
        let disk = Disk {
            c: DVec2::ZERO,
            r: 0.2,
        };
        let (from, to) = (DVec2::new(-2.0, 0.05), DVec2::new(2.0, 0.0));
        let way = plan_way(from, to, &[disk], 0.6);
        assert_eq!((way[0], *way.last().unwrap()), (from, to));
        // Steps of a cell or a diagonal at most.
        assert!(
            way.windows(2)
                .all(|w| (w[1] - w[0]).length() <= CELL_M * 1.5 + 1e-9)
        );
        // Round the footprint widened by 0.6 m (0.8 m from the centre), a cell or two inside
        // it at most, and not much longer than the arc round it (4 m straight; about 4.6 m
        // round a circle of 0.8 m).
        let least = least_distance(&way, disk.c);
        assert!(least > 0.7, "{least}");
        let length = way_length(&way);
        assert!(length < 5.0, "{length}");
    }

    #[test]
    fn between_two_disks_too_close_for_the_formation_the_way_goes_round_both() {
        // Surfaces 0.8 m apart: the formation's footprint (0.47 m round the MP) does not fit
        // between them with the clearance, so the way goes round the outside.
        let disks = [
            Disk {
                c: DVec2::new(0.0, 0.6),
                r: 0.2,
            },
            Disk {
                c: DVec2::new(0.0, -0.6),
                r: 0.2,
            },
        ];
        let way = plan_way(DVec2::new(-2.5, 0.0), DVec2::new(2.5, 0.0), &disks, 0.6);
        let crosses_between = way.iter().any(|p| p.x.abs() < 0.05 && p.y.abs() < 0.4);
        assert!(!crosses_between);
        assert!(disks.iter().all(|d| least_distance(&way, d.c) > 0.7));
    }

    #[test]
    fn a_way_that_starts_inside_a_footprint_leaves_it_and_always_exists() {
        // The MP 0.3 m from an obstacle's centre (wrapped round it), the goal beyond.
        let disk = Disk {
            c: DVec2::ZERO,
            r: 0.15,
        };
        let from = DVec2::new(0.0, -0.3);
        let way = plan_way(from, DVec2::new(0.0, -2.5), &[disk], 0.6);
        assert_eq!(way[0], from);
        // Straight out: the distance to the centre grows along the way.
        let d: Vec<f64> = way.iter().map(|p| (*p - disk.c).length()).collect();
        assert!(d.windows(2).all(|w| w[1] >= w[0] - 1e-9), "{d:?}");
        // The goal itself inside a footprint: still a way there.
        let way = plan_way(DVec2::new(-2.0, 0.0), DVec2::new(0.0, -0.3), &[disk], 0.6);
        assert_eq!(*way.last().unwrap(), DVec2::new(0.0, -0.3));
    }

    #[test]
    fn the_rejoin_point_lies_beyond_every_obstacle_on_the_path_and_clear_of_all() {
        let path = Polyline::new(vec![DVec3::ZERO, DVec3::new(6.0, 0.0, 0.0)]);
        let disks = [
            Disk {
                c: DVec2::new(2.0, 0.1),
                r: 0.15,
            },
            Disk {
                c: DVec2::new(3.2, -0.3),
                r: 0.2,
            },
        ];
        // The MP wrapped round the first: beyond the second (3.2 + its widened footprint's
        // reach along the path, sqrt(0.8^2 - 0.3^2) = 0.74).
        let s = rejoin_s(&path, 2.0, &disks, 0.6);
        assert!((s - (3.2 + 0.742)).abs() < 0.06, "{s}");
        let p = path.point_at(s).truncate();
        assert!(disks.iter().all(|d| (p - d.c).length() >= d.r + 0.6));
        // Nothing on the path ahead: MIN_AHEAD_M beyond the MP; the path's end at most.
        assert_eq!(rejoin_s(&path, 4.5, &disks, 0.6), 4.5 + MIN_AHEAD_M);
        assert_eq!(rejoin_s(&path, 5.9, &disks, 0.6), 6.0);
    }

    #[test]
    fn the_square_moves_with_the_mp_and_each_base_back_to_its_slot_as_it_is_turned() {
        let mp = DVec2::new(1.0, 2.0);
        let v = DVec2::new(0.1, 0.0);
        // A square in its slots: every base at the MP's velocity.
        let bases = nominal_bases(mp, 0.29).map(|b| b.truncate());
        let out = keep_square(mp, &bases, v, 0.29, 0.2);
        assert!(out.iter().all(|u| (*u - v).length() < 1e-12));
        // The same square turned by 30 degrees, the bases named round the other way: still
        // in its slots (no turn back, no swap).
        let turn = DVec2::from_angle(30f64.to_radians());
        let turned: [DVec2; NUM_BASES] =
            std::array::from_fn(|i| mp + turn.rotate(bases[(i + 1) % NUM_BASES] - mp));
        let out = keep_square(mp, &turned, v, 0.29, 0.2);
        assert!(out.iter().all(|u| (*u - v).length() < 1e-9), "{out:?}");
        // One base 0.2 m out of its slot, the MP near the top speed: it moves back, all four
        // scaled down to the top speed.
        let mut pulled = bases;
        pulled[2] += DVec2::new(0.0, 0.2);
        let out = keep_square(mp, &pulled, DVec2::new(0.19, 0.0), 0.29, 0.2);
        let fastest = out.iter().map(|u| u.length()).fold(0.0, f64::max);
        assert!((fastest - 0.2).abs() < 1e-12);
        assert!(out[2].y < 0.0);
    }

    /// A straight path along x, one standing obstacle on it at x = 2, the MP at `x`.
    struct World {
        path: Polyline,
        bases: [DVec3; NUM_BASES],
        obstacles: Vec<ObstacleState>,
    }

    impl World {
        fn new(x: f64) -> Self {
            Self {
                path: Polyline::new(vec![DVec3::new(0.0, 0.0, 0.26), DVec3::new(6.0, 0.0, 0.26)]),
                bases: nominal_bases(DVec2::new(x, 0.0), 0.29),
                obstacles: vec![ObstacleState {
                    id: 7,
                    p: DVec3::new(2.0, 0.0, 0.0),
                    diameter_m: 0.3,
                    height_m: 0.9,
                }],
            }
        }
        fn input(&self, x: f64) -> EscapeInput<'_> {
            EscapeInput {
                path: &self.path,
                s_mp_m: x,
                s_target_m: x + 0.1,
                mp: DVec3::new(x, 0.0, 0.26),
                bases: &self.bases,
                obstacles: &self.obstacles,
                obstacle_near: true,
                gated: false,
            }
        }
    }

    fn escape() -> Escape {
        Escape::new(&EscapeParams::default(), &RobotParams::default(), 0.02)
    }

    #[test]
    fn no_progress_along_the_path_for_the_window_with_the_obstacles_standing_starts_an_escape() {
        let w = World::new(1.2);
        let standing = |_| DVec2::ZERO;
        let window = (EscapeParams::default().after_s / 0.02).round() as usize;
        let mut e = escape();
        let steps: Vec<EscapeStep> = (0..window + 1)
            .map(|_| e.step(&w.input(1.2), standing))
            .collect();
        assert!(steps[..window - 1].iter().all(|s| *s == EscapeStep::Idle));
        let EscapeStep::Drive(v) = steps[window] else {
            panic!("{:?}", steps[window]);
        };
        assert!(e.active() && e.started() == 1);
        // Off the path round the obstacle: away from it and not straight at it.
        let v_mp = v.iter().sum::<DVec2>() / NUM_BASES as f64;
        assert!(
            v_mp.length() > 0.05 && v_mp.y.abs() > 0.5 * v_mp.x.abs(),
            "{v_mp}"
        );
        // The way ends on the path beyond the obstacle, clear of its widened footprint.
        let end = *e.way().last().unwrap();
        assert!(
            end.y.abs() < 1e-9 && end.x > 2.0 + 0.15 + 0.6 - 1e-9,
            "{end}"
        );
    }

    #[test]
    fn progress_a_moving_obstacle_a_gate_or_no_obstacle_near_never_starts_one() {
        let w = World::new(1.2);
        let standing = |_| DVec2::ZERO;
        let window = (EscapeParams::default().after_s / 0.02).round() as usize;
        // Creeping along the path at 1 cm/s: 0.12 m in the window, progress.
        let mut e = escape();
        assert!((0..2 * window).all(|k| {
            let x = 1.0 + 0.0002 * k as f64;
            e.step(&w.input(x), standing) == EscapeStep::Idle
        }));
        // The obstacle moving at 5 cm/s: it is the avoidance controller's.
        let mut e = escape();
        let moving = |_| DVec2::new(0.0, 0.05);
        assert!((0..2 * window).all(|_| e.step(&w.input(1.2), moving) == EscapeStep::Idle));
        // Pacing: it stands still only as it turns, for a moment every 4 s; never a whole window.
        let mut e = escape();
        let idle = (0..4 * window).all(|k| {
            let turning = k % 200 < 10;
            let v = if turning {
                DVec2::ZERO
            } else {
                DVec2::new(0.0, 0.1)
            };
            e.step(&w.input(1.2), |_| v) == EscapeStep::Idle
        });
        assert!(idle);
        // Standing ahead of its target (ahead of the trajectory's time): it waits, no stall.
        let mut e = escape();
        let waiting = (0..2 * window).all(|_| {
            let input = EscapeInput {
                s_target_m: 1.1,
                ..w.input(1.2)
            };
            e.step(&input, standing) == EscapeStep::Idle
        });
        assert!(waiting);
        // Waiting at the crossing gate, or nothing near: a planned wait, no stall.
        for (gated, near) in [(true, true), (false, false)] {
            let mut e = escape();
            let idle = (0..2 * window).all(|_| {
                let input = EscapeInput {
                    gated,
                    obstacle_near: near,
                    ..w.input(1.2)
                };
                e.step(&input, standing) == EscapeStep::Idle
            });
            assert!(idle);
        }
        // Switched off.
        let mut e = Escape::new(
            &EscapeParams {
                after_s: 0.0,
                ..EscapeParams::default()
            },
            &RobotParams::default(),
            0.02,
        );
        assert!((0..2 * window).all(|_| e.step(&w.input(1.2), standing) == EscapeStep::Idle));
    }

    #[test]
    fn the_escape_ends_at_the_rejoin_point_or_when_its_time_is_up() {
        let standing = |_| DVec2::ZERO;
        let window = (EscapeParams::default().after_s / 0.02).round() as usize;
        let w = World::new(1.2);
        let mut e = escape();
        (0..=window).for_each(|_| {
            e.step(&w.input(1.2), standing);
        });
        assert!(e.active());
        let rejoin = *e.way().last().unwrap();
        // The MP at the rejoin point: done, the target to go there.
        let there = World::new(rejoin.x);
        let step = e.step(&there.input(rejoin.x), standing);
        assert_eq!(step, EscapeStep::Done { s_m: rejoin.x });
        assert!(!e.active());
        // Never there: done after max_s, the target where the MP stands.
        let mut e = escape();
        let max = (EscapeParams::default().max_s / 0.02).round() as usize;
        let steps: Vec<EscapeStep> = (0..=window + max + 1)
            .map(|_| e.step(&w.input(1.2), standing))
            .collect();
        assert_eq!(steps[window + max], EscapeStep::Done { s_m: 1.2 });
        assert!(
            steps[window..window + max]
                .iter()
                .all(|s| matches!(s, EscapeStep::Drive(_)))
        );
    }
}
