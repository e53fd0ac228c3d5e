//! The training environment: its episodes are the ones the paper describes, reproducible, and
//! its ends and rewards follow the documented rules.

use cdpr_oac::RewardStage;
use cdpr_proto::params::Params;
use cdpr_train::env::{Env, EnvConfig, Outcome, episode_seed, start_clearance_m};
use glam::DVec2;

fn env(seed: u64) -> Env {
    Env::new(
        EnvConfig::default(),
        Params::default(),
        RewardStage::Two,
        seed,
    )
}

#[test]
fn the_same_seed_gives_the_same_episode() {
    let mut a = env(5);
    let mut b = env(5);
    assert_eq!(a.layout(), b.layout());
    for _ in 0..40 {
        let act = [0.1, 0.05, -0.1, 0.02, 0.0, 0.1, 0.2, -0.2];
        let ra = a.step(&act);
        let rb = b.step(&act);
        assert_eq!(ra, rb);
        assert_eq!(a.observe(), b.observe());
    }
    assert_ne!(env(6).layout(), env(5).layout());
}

#[test]
fn the_obstacle_stands_between_the_mp_and_the_target() {
    let cfg = EnvConfig::default();
    for k in 0..300 {
        let e = env(episode_seed(1, k));
        let l = e.layout();
        let mp = e.world().platform().p.truncate();
        let target = l.target.truncate();
        let o = l.obstacle.path.last().unwrap().xy;
        let o = DVec2::new(o[0], o[1]);
        let r = 0.5 * l.obstacle.diameter_m;
        assert!((0.25..=0.40).contains(&l.obstacle.diameter_m));
        assert!((0.20..=1.00).contains(&l.obstacle.height_m));
        // The segment MP -> target passes within the obstacle's radius plus the formation's
        // half width: moving straight there collides.
        let d = cdpr_oac::geometry::point_segment_distance_2d(o, mp, target);
        assert!(d <= cfg.lateral_offset_m + 1e-9, "episode {k}: {d}");
        assert!(d < r + 0.3);
        // The obstacle is ahead, and the target is behind it.
        assert!((o - mp).length() - r >= cfg.obstacle_surface_distance_m[0] - 0.05);
        assert!((target - mp).length() > (o - mp).length() + r);
        // No contact at the start.
        assert!(
            !e.world().collisions().any_contact(),
            "episode {k} starts in contact"
        );
    }
}

#[test]
fn standing_still_times_out_and_costs_the_target_distance() {
    let cfg = EnvConfig {
        max_episode_s: 1.0,
        moving_probability: 0.0,
        ..EnvConfig::default()
    };
    let mut e = Env::new(cfg.clone(), Params::default(), RewardStage::One, 3);
    let d0 = e.target_distance_m();
    let mut last = None;
    for _ in 0..cfg.max_decisions(&Params::default()) {
        last = Some(e.step(&[0.0; 8]));
    }
    let last = last.unwrap();
    assert_eq!(last.outcome, Outcome::TimedOut);
    assert!(!last.outcome.terminal());
    // r1 (eq. 18) with Table I's weights; the MP has not moved.
    let c = last.costs;
    assert!((c.target - d0).abs() < 0.01, "{} vs {d0}", c.target);
    let r1 = -(10.0 * c.target + 200.0 * c.bb + 20.0 * c.min + 1000.0 * c.co);
    assert!((last.reward - r1).abs() < 1e-9);
    assert_eq!(c.co, 0.0);
}

#[test]
fn pulling_the_bases_apart_overstretches_and_ends_the_episode() {
    let mut e = env(9);
    let mut out = Outcome::Running;
    for _ in 0..200 {
        // Every base straight away from the others.
        let a = [0.14, 0.14, -0.14, 0.14, -0.14, -0.14, 0.14, -0.14];
        let r = e.step(&a);
        out = r.outcome;
        if out.done() {
            assert!(r.reward < EnvConfig::default().failure_penalty + 1.0);
            break;
        }
    }
    assert_eq!(out, Outcome::Overstretched);
    assert!(out.terminal());
}

#[test]
fn non_finite_actions_are_treated_as_zero() {
    let mut a = env(4);
    let mut b = env(4);
    let ra = a.step(&[f32::NAN, 0.0, f32::INFINITY, 0.0, 0.0, 0.0, 0.0, 0.0]);
    let rb = b.step(&[0.0; 8]);
    assert_eq!(ra.costs, rb.costs);
}

#[test]
fn moving_every_base_towards_the_target_moves_the_mp_there() {
    let mut e = env(12);
    let d0 = e.target_distance_m();
    let dir = (e.target() - e.world().platform().p).truncate().normalize() * 0.2;
    let a = [dir.x as f32, dir.y as f32].repeat(4);
    let a: [f32; 8] = std::array::from_fn(|k| a[k]);
    for _ in 0..20 {
        e.step(&a);
    }
    let d1 = e.target_distance_m();
    // 2 s at up to 0.2 m/s, less the acceleration ramp and the MP's lag.
    assert!(d0 - d1 > 0.3, "{d0} -> {d1}");
}

#[test]
fn the_detour_distance_goes_around_the_disk() {
    use cdpr_oac::geometry::geodesic_around_disk as g;
    let c = DVec2::ZERO;
    // Clear line: straight.
    assert!((g(DVec2::new(-2.0, 2.0), DVec2::new(2.0, 2.0), c, 1.0) - 4.0).abs() < 1e-12);
    // Through the centre: two tangents and a quarter... : P=(-2,0), T=(2,0), r=1:
    // tangents sqrt(3) each, arc angle pi - 2 acos(1/2) = pi/3.
    let want = 2.0 * 3f64.sqrt() + std::f64::consts::FRAC_PI_3;
    assert!((g(DVec2::new(-2.0, 0.0), DVec2::new(2.0, 0.0), c, 1.0) - want).abs() < 1e-9);
    // Longer than straight whenever the line is blocked, never shorter.
    for k in 0..50 {
        let y = -1.5 + 0.06 * k as f64;
        let p = DVec2::new(-2.0, y);
        let t = DVec2::new(2.5, -0.3);
        assert!(g(p, t, c, 1.0) >= (t - p).length() - 1e-12);
    }
    // Continuous across the inflated boundary.
    let a = g(DVec2::new(-1.0 - 1e-7, 0.0), DVec2::new(2.0, 0.0), c, 1.0);
    let b = g(DVec2::new(-1.0 + 1e-7, 0.0), DVec2::new(2.0, 0.0), c, 1.0);
    assert!((a - b).abs() < 1e-5);
}

#[test]
fn the_detour_distance_is_finite_everywhere() {
    use cdpr_oac::geometry::geodesic_around_disk as g;
    let t = DVec2::new(1.0, 0.0);
    for k in 0..400 {
        let p = DVec2::new(-1.0 + 0.005 * k as f64, 0.001 * (k % 7) as f64);
        let d = g(p, t, DVec2::ZERO, 0.6);
        assert!(d.is_finite() && d >= (t - p).length() - 1e-9, "{p}: {d}");
    }
    assert!(g(DVec2::ZERO, t, DVec2::ZERO, 0.6).is_finite());
}

#[test]
fn every_episode_starts_clear_of_the_obstacle() {
    // Episodes 0..2000 of the evaluation's seed 1: without the redraw a few start within
    // 5 cm of the obstacle (episode 785 in contact), with it none.
    let closest = |min_start_clearance_m: f64| {
        let cfg = EnvConfig {
            min_start_clearance_m,
            ..EnvConfig::default()
        };
        (0..2000)
            .map(|k| {
                let e = Env::new(
                    cfg.clone(),
                    Params::default(),
                    RewardStage::Two,
                    episode_seed(1, k),
                );
                start_clearance_m(e.world())
            })
            .fold(f64::INFINITY, f64::min)
    };
    assert!(
        closest(0.0) <= 0.0,
        "the unchecked draw has a start in contact"
    );
    let c = closest(EnvConfig::default().min_start_clearance_m);
    assert!(c >= 0.05, "closest start {c} m");
}

#[test]
fn a_lead_shows_a_moving_obstacle_ahead_of_its_motion_and_a_still_one_where_it_is() {
    let led_cfg = EnvConfig {
        obstacle_lead_s: 0.5,
        ..EnvConfig::default().nominal()
    };
    let (mut moving, mut still) = (0, 0);
    for k in 0..40 {
        let seed = episode_seed(3, k);
        let mut plain = Env::new(
            EnvConfig::default().nominal(),
            Params::default(),
            RewardStage::Two,
            seed,
        );
        let mut led = Env::new(led_cfg.clone(), Params::default(), RewardStage::Two, seed);
        // The lead changes what the policy sees, never the episode.
        assert_eq!(plain.layout(), led.layout());
        let path = led.layout().obstacle.path.clone();
        for _ in 0..3 {
            plain.observe();
            led.observe();
            let hold = [0.0; 8];
            assert_eq!(plain.step(&hold), led.step(&hold));
        }
        let (a, b) = (plain.observe(), led.observe());
        let shift = DVec2::new(f64::from(b[15] - a[15]), f64::from(b[16] - a[16]));
        assert_eq!(a[17], b[17]);
        assert_eq!(a[..15], b[..15]);
        let t = led.world().time_s();
        let walking = path.len() > 1 && t < path[1].t_s - 0.2;
        if walking {
            let (p0, p1) = (DVec2::from(path[0].xy), DVec2::from(path[1].xy));
            let v = (p1 - p0) / (path[1].t_s - path[0].t_s);
            // Four observations into a walk, the Kalman filter's velocity is within 2%.
            let expected = v * 0.5;
            assert!(
                (shift - expected).length() < 0.02 * expected.length() + 1e-5,
                "{shift} vs {expected}"
            );
            moving += 1;
        } else if path.len() == 1 {
            assert!(shift.length() < 1e-6, "{shift}");
            still += 1;
        }
    }
    assert!(moving > 5 && still > 5, "{moving} moving, {still} standing");
}

#[test]
fn the_lead_is_recorded_only_where_it_is_set() {
    // A configuration without it (the committed model's) writes and reads as before.
    let plain = serde_json::to_string(&EnvConfig::default()).unwrap();
    assert!(!plain.contains("obstacle_lead_s"), "{plain}");
    let led = EnvConfig {
        obstacle_lead_s: 0.5,
        ..EnvConfig::default()
    };
    let text = serde_json::to_string(&led).unwrap();
    assert!(text.contains("\"obstacle_lead_s\":0.5"), "{text}");
    assert_eq!(serde_json::from_str::<EnvConfig>(&text).unwrap(), led);
    assert_eq!(
        serde_json::from_str::<EnvConfig>(&plain).unwrap(),
        EnvConfig::default()
    );
}

#[test]
fn the_choice_of_passing_over_raises_the_target_over_low_obstacles_that_stand_still_only() {
    use cdpr_oac::over::OverConfig;
    let over_cfg = EnvConfig {
        over: Some(OverConfig::default()),
        ..EnvConfig::default()
    };
    let params = Params::default();
    let (mut over, mut level, mut low_standing) = (0, 0, 0);
    for k in 0..200 {
        let seed = episode_seed(11, k);
        let mut plain = Env::new(EnvConfig::default(), params.clone(), RewardStage::Two, seed);
        let mut env = Env::new(over_cfg.clone(), params.clone(), RewardStage::Two, seed);
        // The choice changes the target, never the episode's layout.
        assert_eq!(plain.layout().obstacle, env.layout().obstacle);
        let layout = env.layout().clone();
        let h = layout.obstacle.height_m;
        let standing = layout.obstacle.path.len() == 1;
        low_standing += usize::from(standing && h < 0.35);
        for _ in 0..8 {
            plain.observe();
            env.observe();
            plain.step(&[0.0; 8]);
            env.step(&[0.0; 8]);
        }
        let s = env.observe();
        // The target's height above the MP (F_M) against the level target's.
        let raised = f64::from(s[2]) - f64::from(plain.observe()[2]);
        if env.stats().over_chosen {
            // Standing, low enough, and held 0.8 s still: the MP's bottom 10 cm over the top.
            assert!(standing && h < 0.36, "h {h}, standing {standing}");
            // The episode's own target stays level: the state shows it raised.
            let z = h + params.robot.mp_radius_m + 0.10;
            let level = plain.target().z;
            assert_eq!(env.target(), plain.target());
            assert!(
                (raised - (z - level)).abs() < 0.01,
                "{raised} vs {}",
                z - level
            );
            over += 1;
        } else {
            assert!(raised.abs() < 0.02, "{raised}");
            level += 1;
        }
    }
    // Most low obstacles standing from the start are passed over; the others stand too far
    // beside the MP's line to the target (`OverConfig::max_offset_m`).
    assert!(
        over * 2 >= low_standing && level > 100,
        "{over} over of {low_standing} low and standing, {level} level"
    );
}

#[test]
fn a_share_of_low_standing_obstacles_changes_only_the_training_episodes() {
    let mut a = env(21);
    a.set_low_static_share(1.0);
    for _ in 0..20 {
        a.reset();
        let o = &a.layout().obstacle;
        assert_eq!(o.path.len(), 1, "{o:?}");
        assert!((0.20..0.36).contains(&o.height_m), "{o:?}");
    }
    // Without it, the paper's heights, half of them moving.
    let mut b = env(21);
    let moving = (0..40)
        .filter(|_| {
            b.reset();
            b.layout().obstacle.path.len() > 1
        })
        .count();
    assert!((10..30).contains(&moving), "{moving} of 40 moving");
}
