//! Collision geometry and the five collision kinds of SPEC section 4, with parry3d.
//!
//! Bodies: a base is a box (0.30 x 0.20 x 0.15 m, axis-aligned: bases do not yaw) plus its
//! vertical bar (a capsule up to the anchor); the MP is a ball; a cable is the segment from its
//! anchor to the MP; an obstacle is a vertical cylinder standing on the ground.
//!
//! Each control period, every pair first gets a cheap lower bound on its distance (the gap
//! between axis-aligned bounding boxes). Pairs whose bound exceeds
//! [`cdpr_proto::params::SimParams::exact_query_within_m`] skip parry's exact query and report
//! the bound as their clearance: the reported clearance is exact whenever it is below that
//! threshold, and a lower bound above it. Contacts are therefore never missed.
//!
//! Collisions are detected, not resolved: the simulator does not model contact forces, and a
//! counted collision is a failure of the controller.
//!
//! Two unrotated boxes are their own bounding boxes, so for MB-MB the cheap gap is already the
//! exact distance and parry is not called. MB-MB uses the two boxes only: each bar stands inside its box's footprint and above it, so no
//! bar is nearer to another base than that base's box is to the bar's box.

use glam::DVec3;
use parry3d_f64::math::{Pose, Vector};
use parry3d_f64::query;
use parry3d_f64::shape::{Ball, Capsule, Cuboid, Cylinder, Segment, Shape, ShapeType};
use serde::{Deserialize, Serialize};

use crate::NUM_BASES;
use cdpr_proto::msg::ObstacleState;
use cdpr_proto::params::RobotParams;

/// The five kinds of collision, counted separately.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CollisionKind {
    /// Moving platform with an obstacle.
    MpObstacle,
    /// A mobile base (box or bar) with an obstacle.
    MbObstacle,
    /// Two mobile bases.
    MbMb,
    /// The moving platform with a mobile base (box or bar).
    MpMb,
    /// A cable with an obstacle.
    CableObstacle,
}

impl CollisionKind {
    /// All kinds, in report order.
    pub const ALL: [CollisionKind; 5] = [
        Self::MpObstacle,
        Self::MbObstacle,
        Self::MbMb,
        Self::MpMb,
        Self::CableObstacle,
    ];

    /// The snake_case name used in summaries.
    pub fn name(self) -> &'static str {
        match self {
            Self::MpObstacle => "mp_obstacle",
            Self::MbObstacle => "mb_obstacle",
            Self::MbMb => "mb_mb",
            Self::MpMb => "mp_mb",
            Self::CableObstacle => "cable_obstacle",
        }
    }
}

/// Contact and clearance of one kind.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct KindReport {
    /// Whether any pair of this kind touches or overlaps.
    pub contact: bool,
    /// Smallest distance over the pairs of this kind, m (0 in contact; `INFINITY` if the kind has
    /// no pair, e.g. no obstacle). Exact below the exact-query threshold, a lower bound above.
    pub clearance_m: f64,
}

impl Default for KindReport {
    fn default() -> Self {
        Self {
            contact: false,
            clearance_m: f64::INFINITY,
        }
    }
}

/// The five kinds at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CollisionReport {
    /// Indexed like [`CollisionKind::ALL`].
    pub kinds: [KindReport; 5],
    /// Exact parry3d queries that were needed (the rest were culled).
    pub exact_queries: u32,
}

impl CollisionReport {
    /// The report of one kind.
    pub fn get(&self, kind: CollisionKind) -> KindReport {
        self.kinds[kind as usize]
    }

    /// Whether any kind is in contact.
    pub fn any_contact(&self) -> bool {
        self.kinds.iter().any(|k| k.contact)
    }
}

/// An axis-aligned box, for culling.
#[derive(Debug, Clone, Copy)]
struct Aabb {
    min: DVec3,
    max: DVec3,
}

impl Aabb {
    fn around(a: DVec3, b: DVec3, r: f64) -> Self {
        Self {
            min: a.min(b) - DVec3::splat(r),
            max: a.max(b) + DVec3::splat(r),
        }
    }

    fn gap(&self, o: &Aabb) -> f64 {
        let d = (o.min - self.max).max(self.min - o.max).max(DVec3::ZERO);
        d.length()
    }
}

/// A posed shape with its bounding box.
struct Body<S: Shape> {
    shape: S,
    pose: Pose,
    aabb: Aabb,
}

fn cylinder_pose(o: &ObstacleState) -> Pose {
    // parry's cylinder is centred on its origin with its axis along local y: turn it +90 degrees
    // about x to stand it along z, and lift it by half its height onto the ground.
    Pose::new(
        o.p + DVec3::Z * (0.5 * o.height_m),
        Vector::new(std::f64::consts::FRAC_PI_2, 0.0, 0.0),
    )
}

/// Checks the five collision kinds.
#[derive(Debug, Clone)]
pub struct CollisionChecker {
    robot: RobotParams,
    exact_within_m: f64,
}

impl CollisionChecker {
    /// A checker for this robot; pairs farther apart than `exact_within_m` (by a cheap bound) are
    /// not queried exactly.
    pub fn new(robot: &RobotParams, exact_within_m: f64) -> Self {
        Self {
            robot: robot.clone(),
            exact_within_m,
        }
    }

    /// The five kinds for bases at `bases` (bottom centres), the MP at `mp` and `obstacles`.
    pub fn check(
        &self,
        bases: &[DVec3; NUM_BASES],
        mp: DVec3,
        obstacles: &[ObstacleState],
    ) -> CollisionReport {
        let r = &self.robot;
        let half = DVec3::new(
            0.5 * r.base_length_m,
            0.5 * r.base_width_m,
            0.5 * r.base_height_m,
        );
        let boxes: [Body<Cuboid>; NUM_BASES] = bases.map(|p| {
            let c = p + DVec3::Z * half.z;
            Body {
                shape: Cuboid::new(half),
                pose: Pose::from_translation(c),
                aabb: Aabb::around(c - half, c + half, 0.0),
            }
        });
        let anchors = bases.map(|p| p + DVec3::Z * r.anchor_height_m);
        let bars: [Body<Capsule>; NUM_BASES] = std::array::from_fn(|i| {
            let a = bases[i] + DVec3::Z * r.base_height_m;
            let b = anchors[i];
            Body {
                shape: Capsule::new(a, b, r.bar_radius_m),
                pose: Pose::IDENTITY,
                aabb: Aabb::around(a, b, r.bar_radius_m),
            }
        });
        let ball = Body {
            shape: Ball::new(r.mp_radius_m),
            pose: Pose::from_translation(mp),
            aabb: Aabb::around(mp, mp, r.mp_radius_m),
        };
        let cables: [Body<Segment>; NUM_BASES] = anchors.map(|b| Body {
            shape: Segment::new(b, mp),
            pose: Pose::IDENTITY,
            aabb: Aabb::around(b, mp, 0.0),
        });

        let mut report = CollisionReport::default();
        let mut pair = |kind: CollisionKind, a: &dyn AsBody, b: &dyn AsBody| {
            let bound = a.aabb().gap(&b.aabb());
            // Two axis-aligned boxes are their own bounding boxes: the gap is their distance.
            let exact_by_construction = a.is_axis_aligned_box() && b.is_axis_aligned_box();
            let d = if bound > self.exact_within_m || exact_by_construction {
                bound
            } else {
                report.exact_queries += 1;
                // Every shape pair used here is supported by parry's default dispatcher.
                query::distance(a.pose(), a.shape(), b.pose(), b.shape())
                    .map(|d| d.distance)
                    .unwrap_or(bound)
            };
            let k = &mut report.kinds[kind as usize];
            k.clearance_m = k.clearance_m.min(d);
            k.contact |= d <= 1e-9;
        };

        for i in 0..NUM_BASES {
            for j in i + 1..NUM_BASES {
                pair(CollisionKind::MbMb, &boxes[i], &boxes[j]);
            }
            pair(CollisionKind::MpMb, &ball, &boxes[i]);
            pair(CollisionKind::MpMb, &ball, &bars[i]);
        }
        for o in obstacles {
            let pose = cylinder_pose(o);
            let cyl = Body {
                shape: Cylinder::new(0.5 * o.height_m, o.radius_m()),
                pose,
                aabb: Aabb::around(o.p, o.p + DVec3::Z * o.height_m, 0.0),
            };
            let cyl = Body {
                aabb: Aabb {
                    min: cyl.aabb.min - DVec3::new(o.radius_m(), o.radius_m(), 0.0),
                    max: cyl.aabb.max + DVec3::new(o.radius_m(), o.radius_m(), 0.0),
                },
                ..cyl
            };
            pair(CollisionKind::MpObstacle, &ball, &cyl);
            for i in 0..NUM_BASES {
                pair(CollisionKind::MbObstacle, &boxes[i], &cyl);
                pair(CollisionKind::MbObstacle, &bars[i], &cyl);
                pair(CollisionKind::CableObstacle, &cables[i], &cyl);
            }
        }
        report
    }
}

/// Object-safe view of a [`Body`], so that pairs of different shapes share one closure.
trait AsBody {
    fn shape(&self) -> &dyn Shape;
    fn pose(&self) -> &Pose;
    fn aabb(&self) -> Aabb;
    /// Whether the body is exactly its bounding box (an unrotated cuboid).
    fn is_axis_aligned_box(&self) -> bool;
}

impl<S: Shape> AsBody for Body<S> {
    fn shape(&self) -> &dyn Shape {
        &self.shape
    }
    fn pose(&self) -> &Pose {
        &self.pose
    }
    fn aabb(&self) -> Aabb {
        self.aabb
    }
    fn is_axis_aligned_box(&self) -> bool {
        self.shape.shape_type() == ShapeType::Cuboid
            && self.pose.rotation == Pose::IDENTITY.rotation
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tests_support::obstacle;
    use cdpr_oac::geometry::segment_hits_vertical_cylinder;
    use cdpr_proto::frames::nominal_bases;
    use glam::DVec2;

    fn checker(exact_within: f64) -> CollisionChecker {
        CollisionChecker::new(&RobotParams::default(), exact_within)
    }

    const MP: DVec3 = DVec3::new(0.0, 0.0, 0.262_897);

    #[test]
    fn nominal_square_without_obstacle_is_clear_with_hand_computed_gaps() {
        let bases = nominal_bases(DVec2::ZERO, 0.29);
        let rep = checker(10.0).check(&bases, MP, &[]);
        assert!(!rep.any_contact());
        // Bases at +-0.205061: x gap between boxes 1 and 2 = 0.410122 - 0.30 = 0.110122.
        assert!((rep.get(CollisionKind::MbMb).clearance_m - 0.110_122).abs() < 1e-5);
        // MP to box 1: nearest corner (0.055061, 0.105061, 0.15), MP at z 0.262897:
        // sqrt(0.055061^2 + 0.105061^2 + 0.112897^2) - 0.05 = 0.113754 (the bars are 0.225 away).
        assert!((rep.get(CollisionKind::MpMb).clearance_m - 0.113_754).abs() < 1e-5);
        assert_eq!(
            rep.get(CollisionKind::MpObstacle).clearance_m,
            f64::INFINITY
        );
    }

    #[test]
    fn each_kind_fires_on_its_own() {
        let bases = nominal_bases(DVec2::ZERO, 0.29);
        let c = checker(0.25);
        // Obstacle right under the MP, taller than the MP: MP and cables hit it.
        let rep = c.check(&bases, MP, &[obstacle(0.0, 0.0, 0.1, 0.5)]);
        assert!(rep.get(CollisionKind::MpObstacle).contact);
        assert!(rep.get(CollisionKind::CableObstacle).contact);
        assert!(!rep.get(CollisionKind::MbObstacle).contact);
        // Low obstacle under the MP, 0.1 m below it: only clearance.
        let rep = c.check(&bases, MP, &[obstacle(0.0, 0.0, 0.16, 0.11)]);
        assert!(!rep.any_contact());
        // MP at 0.2629, radius 0.05, top at 0.11: gap 0.1029.
        assert!((rep.get(CollisionKind::MpObstacle).clearance_m - 0.102_897).abs() < 1e-5);
        // Obstacle touching base 1's box from the +x side: box face at 0.355061.
        let rep = c.check(
            &bases,
            MP,
            &[obstacle(0.355_061 + 0.1 - 0.001, 0.205, 0.2, 0.3)],
        );
        assert!(rep.get(CollisionKind::MbObstacle).contact);
        // Two bases overlapping.
        let mut b2 = bases;
        b2[1].x = b2[0].x - 0.29;
        assert!(c.check(&b2, MP, &[]).get(CollisionKind::MbMb).contact);
        // MP pulled onto a bar.
        let mp = DVec3::new(bases[0].x - 0.06, bases[0].y, 0.4);
        assert!(c.check(&bases, mp, &[]).get(CollisionKind::MpMb).contact);
    }

    #[test]
    fn box_gap_equals_parry_distance() {
        let r = RobotParams::default();
        let half = DVec3::new(0.15, 0.10, 0.075);
        let a = Pose::from_translation(DVec3::new(0.0, 0.0, 0.075));
        for (x, y) in [(0.41, 0.0), (0.35, 0.27), (0.0, 0.21), (0.2, 0.1)] {
            let b = Pose::from_translation(DVec3::new(x, y, 0.075));
            let exact = query::distance(&a, &Cuboid::new(half), &b, &Cuboid::new(half))
                .unwrap()
                .distance;
            let bases = [
                DVec3::ZERO,
                DVec3::new(x, y, 0.0),
                DVec3::new(5.0, 5.0, 0.0),
                DVec3::new(-5.0, 5.0, 0.0),
            ];
            let rep = CollisionChecker::new(&r, 1.0).check(&bases, DVec3::new(9.0, 0.0, 0.3), &[]);
            let got = rep.get(CollisionKind::MbMb).clearance_m;
            assert!(
                (got - exact).abs() < 1e-9,
                "({x}, {y}): {got} vs parry {exact}"
            );
        }
    }

    #[test]
    fn culled_clearance_is_a_lower_bound_of_the_exact_one() {
        let bases = nominal_bases(DVec2::ZERO, 0.29);
        let obs = [obstacle(1.2, 0.7, 0.32, 0.92)];
        let exact = checker(100.0).check(&bases, MP, &obs);
        let culled = checker(0.0).check(&bases, MP, &obs);
        assert!(culled.exact_queries < exact.exact_queries);
        for k in CollisionKind::ALL {
            let (e, c) = (exact.get(k).clearance_m, culled.get(k).clearance_m);
            assert!(c <= e + 1e-12, "{k:?}: culled {c} > exact {e}");
        }
    }

    #[test]
    fn parry_agrees_with_the_closed_form_cable_test() {
        // Random cables against random cylinders: parry's distance is zero exactly when the
        // closed-form slab test says they touch (away from grazing cases).
        let mut state = 0x9e37_79b9_7f4a_7c15_u64;
        let mut rnd = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut hits = 0;
        for _ in 0..2000 {
            let a = DVec3::new(rnd() - 0.5, rnd() - 0.5, 0.9);
            let b = DVec3::new(rnd() - 0.5, rnd() - 0.5, 0.2 + 0.3 * rnd());
            let o = obstacle(
                rnd() - 0.5,
                rnd() - 0.5,
                0.25 + 0.15 * rnd(),
                0.2 + 0.8 * rnd(),
            );
            let seg = Segment::new(a, b);
            let cyl = Cylinder::new(0.5 * o.height_m, o.radius_m());
            let d = query::distance(&Pose::IDENTITY, &seg, &cylinder_pose(&o), &cyl)
                .unwrap()
                .distance;
            // Grazing cases (the answer flips within 1 um of the surface) prove nothing.
            let e = 1e-6;
            let inner = segment_hits_vertical_cylinder(a, b, o.p, o.radius_m() - e, o.height_m - e);
            let outer = segment_hits_vertical_cylinder(a, b, o.p, o.radius_m() + e, o.height_m + e);
            if inner != outer {
                continue;
            }
            let closed = inner;
            assert_eq!(closed, d <= 1e-9, "a={a} b={b} o={o:?} d={d}");
            hits += closed as u32;
        }
        assert!(hits > 200, "the sample must contain contacts, got {hits}");
    }
}
