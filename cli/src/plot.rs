//! The paper's Fig. 8 as an SVG a person reads at a glance: a top view of the MP's and the four
//! bases' tracks, the target path and the obstacles where they stopped; beside it, the MP's
//! height against the obstacles' heights over time, and the tracking error.

use std::fmt::Write;
use std::path::Path;

use anyhow::{Context, Result};

use cdpr_proto::scenario::Scenario;
use cdpr_sim::run::{Summary, TracePoint};
use glam::DVec2;

const W: f64 = 1180.0;
const H: f64 = 640.0;
const BASE_COLOURS: [&str; 4] = ["#e69f00", "#009e73", "#cc79a7", "#56b4e9"];
const MP_COLOUR: &str = "#0b3d91";
const OBSTACLE_COLOUR: &str = "#d62728";

/// A linear map from data to a pixel box.
struct Axes {
    x0: f64,
    y0: f64,
    w: f64,
    h: f64,
    lo: DVec2,
    hi: DVec2,
}

impl Axes {
    fn px(&self, p: DVec2) -> (f64, f64) {
        let u = (p.x - self.lo.x) / (self.hi.x - self.lo.x);
        let v = (p.y - self.lo.y) / (self.hi.y - self.lo.y);
        (self.x0 + u * self.w, self.y0 + (1.0 - v) * self.h)
    }

    fn scale_x(&self) -> f64 {
        self.w / (self.hi.x - self.lo.x)
    }

    fn polyline(&self, pts: impl Iterator<Item = DVec2>, style: &str) -> String {
        let mut d = String::new();
        for (k, p) in pts.enumerate() {
            let (x, y) = self.px(p);
            let _ = write!(d, "{}{x:.1},{y:.1} ", if k == 0 { "M" } else { "L" });
        }
        format!("<path d=\"{d}\" fill=\"none\" {style}/>\n")
    }

    fn frame(&self, svg: &mut String, title: &str, xlabel: &str, ylabel: &str, step: (f64, f64)) {
        let _ = writeln!(
            svg,
            "<rect x=\"{}\" y=\"{}\" width=\"{}\" height=\"{}\" fill=\"#fbfbfb\" stroke=\"#999\"/>",
            self.x0, self.y0, self.w, self.h
        );
        for (axis, s) in [(0, step.0), (1, step.1)] {
            let (lo, hi) = if axis == 0 {
                (self.lo.x, self.hi.x)
            } else {
                (self.lo.y, self.hi.y)
            };
            let mut v = (lo / s).ceil() * s;
            while v <= hi + 1e-9 {
                let (a, b) = if axis == 0 {
                    (
                        self.px(DVec2::new(v, self.lo.y)),
                        self.px(DVec2::new(v, self.hi.y)),
                    )
                } else {
                    (
                        self.px(DVec2::new(self.lo.x, v)),
                        self.px(DVec2::new(self.hi.x, v)),
                    )
                };
                let _ = writeln!(
                    svg,
                    "<line x1=\"{:.1}\" y1=\"{:.1}\" x2=\"{:.1}\" y2=\"{:.1}\" stroke=\"#e3e3e3\"/>",
                    a.0, a.1, b.0, b.1
                );
                let label = format!("{}", (v * 100.0).round() / 100.0);
                if axis == 0 {
                    let _ = writeln!(
                        svg,
                        "<text x=\"{:.1}\" y=\"{:.1}\" font-size=\"11\" text-anchor=\"middle\" fill=\"#555\">{label}</text>",
                        a.0,
                        self.y0 + self.h + 14.0
                    );
                } else {
                    let _ = writeln!(
                        svg,
                        "<text x=\"{:.1}\" y=\"{:.1}\" font-size=\"11\" text-anchor=\"end\" fill=\"#555\">{label}</text>",
                        self.x0 - 4.0,
                        a.1 + 4.0
                    );
                }
                v += s;
            }
        }
        let _ = writeln!(
            svg,
            "<text x=\"{:.1}\" y=\"{:.1}\" font-size=\"14\" font-weight=\"bold\">{title}</text>",
            self.x0,
            self.y0 - 8.0
        );
        let _ = writeln!(
            svg,
            "<text x=\"{:.1}\" y=\"{:.1}\" font-size=\"12\" text-anchor=\"middle\">{xlabel}</text>",
            self.x0 + self.w / 2.0,
            self.y0 + self.h + 30.0
        );
        let _ = writeln!(
            svg,
            "<text x=\"{:.1}\" y=\"{:.1}\" font-size=\"12\" text-anchor=\"middle\" transform=\"rotate(-90 {:.1} {:.1})\">{ylabel}</text>",
            self.x0 - 38.0,
            self.y0 + self.h / 2.0,
            self.x0 - 38.0,
            self.y0 + self.h / 2.0
        );
    }
}

fn nice_step(span: f64) -> f64 {
    let raw = span / 6.0;
    let mag = 10f64.powf(raw.log10().floor());
    [1.0, 2.0, 2.5, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag)
}

/// Renders the run as an SVG document.
#[must_use]
pub fn render(scenario: &Scenario, summary: &Summary, trace: &[TracePoint]) -> String {
    let mut svg = String::new();
    let _ = writeln!(
        svg,
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{W}\" height=\"{H}\" viewBox=\"0 0 {W} {H}\" font-family=\"DejaVu Sans, Helvetica, Arial, sans-serif\">"
    );
    let _ = writeln!(svg, "<rect width=\"100%\" height=\"100%\" fill=\"white\"/>");
    let collided: Vec<String> = summary
        .collisions
        .iter()
        .filter(|(_, n)| **n > 0)
        .map(|(k, n)| format!("{k} {n}"))
        .collect();
    let _ = writeln!(
        svg,
        "<text x=\"20\" y=\"26\" font-size=\"17\" font-weight=\"bold\">{} · controller {} · {}</text>",
        scenario.name, summary.controller, summary.mode
    );
    let _ = writeln!(
        svg,
        "<text x=\"20\" y=\"46\" font-size=\"13\" fill=\"{}\">collision periods: {} · tracking RMS {:.3} m · final error {:.3} m ({}) · MP over obstacle: {}</text>",
        if collided.is_empty() {
            "#1a7f37"
        } else {
            OBSTACLE_COLOUR
        },
        if collided.is_empty() {
            "none".to_string()
        } else {
            collided.join(", ")
        },
        summary.tracking_rms_m,
        summary.final_error_m,
        if summary.reached_goal {
            "goal reached"
        } else {
            "goal not reached"
        },
        if summary.mp_passed_over_obstacle {
            "yes"
        } else {
            "no"
        },
    );

    // Top view bounds: tracks, path, obstacles; equal scale.
    let mut lo = DVec2::splat(f64::INFINITY);
    let mut hi = DVec2::splat(f64::NEG_INFINITY);
    let mut grow = |p: DVec2, r: f64| {
        lo = lo.min(p - r);
        hi = hi.max(p + r);
    };
    for p in scenario.waypoints() {
        grow(p.truncate(), 0.0);
    }
    for t in trace {
        grow(t.mp.truncate(), 0.0);
        for b in &t.bases {
            grow(b.truncate(), 0.2);
        }
    }
    let end_t = trace.last().map_or(scenario.duration_s, |t| t.t_s);
    for o in &scenario.obstacles {
        for p in &o.path {
            grow(DVec2::from(p.xy), 0.5 * o.diameter_m);
        }
    }
    if !lo.is_finite() {
        lo = DVec2::splat(-1.0);
        hi = DVec2::splat(1.0);
    }
    let pad = 0.08 * (hi - lo).max_element().max(0.5);
    let (mut lo, mut hi) = (lo - pad, hi + pad);
    let (bw, bh) = (600.0, 540.0);
    let span = (hi - lo).x.max((hi - lo).y * bw / bh);
    let c = 0.5 * (lo + hi);
    lo = c - DVec2::new(span, span * bh / bw) / 2.0;
    hi = c + DVec2::new(span, span * bh / bw) / 2.0;
    let top = Axes {
        x0: 60.0,
        y0: 80.0,
        w: bw,
        h: bh,
        lo,
        hi,
    };
    let step = nice_step(span);
    top.frame(&mut svg, "Top view (F_I)", "x [m]", "y [m]", (step, step));
    svg += &top.polyline(
        scenario.waypoints().iter().map(|p| p.truncate()),
        "stroke=\"#777\" stroke-width=\"2\" stroke-dasharray=\"7 5\"",
    );
    let sx = top.scale_x();
    for (j, o) in scenario.obstacles.iter().enumerate() {
        svg += &top.polyline(
            o.path.iter().map(|p| DVec2::from(p.xy)),
            "stroke=\"#d62728\" stroke-width=\"1.2\" stroke-dasharray=\"2 4\"",
        );
        let (x, y) = top.px(o.position_at(end_t).truncate());
        let _ = writeln!(
            svg,
            "<circle cx=\"{x:.1}\" cy=\"{y:.1}\" r=\"{:.1}\" fill=\"{OBSTACLE_COLOUR}\" fill-opacity=\"0.35\" stroke=\"{OBSTACLE_COLOUR}\"/>",
            0.5 * o.diameter_m * sx
        );
        let _ = writeln!(
            svg,
            "<text x=\"{x:.1}\" y=\"{:.1}\" font-size=\"11\" text-anchor=\"middle\" fill=\"{OBSTACLE_COLOUR}\">obstacle {} (h {:.2} m)</text>",
            y - 0.5 * o.diameter_m * sx - 5.0,
            j + 1,
            o.height_m
        );
    }
    // Base tracks, with their footprints at start and end.
    let (bl, bwid) = (
        scenario.params.robot.base_length_m * sx,
        scenario.params.robot.base_width_m * sx,
    );
    for (i, colour) in BASE_COLOURS.iter().enumerate() {
        svg += &top.polyline(
            trace.iter().map(|t| t.bases[i].truncate()),
            &format!("stroke=\"{colour}\" stroke-width=\"1.6\""),
        );
        for (k, t) in [trace.first(), trace.last()]
            .into_iter()
            .flatten()
            .enumerate()
        {
            let (x, y) = top.px(t.bases[i].truncate());
            let _ = writeln!(
                svg,
                "<rect x=\"{:.1}\" y=\"{:.1}\" width=\"{bl:.1}\" height=\"{bwid:.1}\" fill=\"{colour}\" fill-opacity=\"{}\" stroke=\"{colour}\"/>",
                x - bl / 2.0,
                y - bwid / 2.0,
                if k == 0 { 0.15 } else { 0.45 }
            );
        }
    }
    svg += &top.polyline(
        trace.iter().map(|t| t.mp.truncate()),
        &format!("stroke=\"{MP_COLOUR}\" stroke-width=\"2.6\""),
    );
    // Legend.
    let mut ly = 92.0;
    let lx = 60.0 + bw - 150.0;
    let _ = writeln!(
        svg,
        "<rect x=\"{}\" y=\"{}\" width=\"144\" height=\"104\" fill=\"white\" fill-opacity=\"0.85\" stroke=\"#ccc\"/>",
        lx - 6.0,
        ly - 8.0
    );
    for (label, colour, dash) in [
        ("MP", MP_COLOUR, ""),
        ("target path", "#777", "stroke-dasharray=\"7 5\""),
    ]
    .into_iter()
    .chain((0..4).map(|i| {
        (
            ["base 1", "base 2", "base 3", "base 4"][i],
            BASE_COLOURS[i],
            "",
        )
    })) {
        let _ = writeln!(
            svg,
            "<line x1=\"{lx}\" y1=\"{ly}\" x2=\"{}\" y2=\"{ly}\" stroke=\"{colour}\" stroke-width=\"2.5\" {dash}/><text x=\"{}\" y=\"{}\" font-size=\"11\">{label}</text>",
            lx + 24.0,
            lx + 30.0,
            ly + 4.0
        );
        ly += 15.0;
    }

    // Side view: MP height and obstacle heights over time.
    let max_h = scenario
        .obstacles
        .iter()
        .map(|o| o.height_m)
        .chain(trace.iter().map(|t| t.mp.z))
        .fold(0.6f64, f64::max)
        * 1.08;
    let side = Axes {
        x0: 740.0,
        y0: 80.0,
        w: 410.0,
        h: 230.0,
        lo: DVec2::new(0.0, 0.0),
        hi: DVec2::new(end_t.max(1.0), max_h),
    };
    side.frame(
        &mut svg,
        "Side view: MP height",
        "t [s]",
        "z [m]",
        (nice_step(end_t.max(1.0)), nice_step(max_h)),
    );
    for o in &scenario.obstacles {
        // Shade the periods when the MP was over this obstacle's footprint.
        for w in trace.windows(2) {
            let over = (w[1].mp.truncate() - o.position_at(w[1].t_s).truncate()).length()
                < 0.5 * o.diameter_m;
            if over {
                let (x0, _) = side.px(DVec2::new(w[0].t_s, 0.0));
                let (x1, _) = side.px(DVec2::new(w[1].t_s, 0.0));
                let (_, y) = side.px(DVec2::new(0.0, o.height_m));
                let _ = writeln!(
                    svg,
                    "<rect x=\"{x0:.1}\" y=\"{y:.1}\" width=\"{:.2}\" height=\"{:.1}\" fill=\"{OBSTACLE_COLOUR}\" fill-opacity=\"0.25\"/>",
                    (x1 - x0).max(0.5),
                    side.y0 + side.h - y
                );
            }
        }
        svg += &side.polyline(
            [DVec2::new(0.0, o.height_m), DVec2::new(end_t, o.height_m)].into_iter(),
            "stroke=\"#d62728\" stroke-width=\"1.5\" stroke-dasharray=\"6 4\"",
        );
        let (x, y) = side.px(DVec2::new(0.0, o.height_m));
        let _ = writeln!(
            svg,
            "<text x=\"{:.1}\" y=\"{:.1}\" font-size=\"11\" fill=\"{OBSTACLE_COLOUR}\">obstacle top {:.2} m (shaded: MP over it)</text>",
            x + 6.0,
            y - 4.0,
            o.height_m
        );
    }
    svg += &side.polyline(
        trace.iter().map(|t| DVec2::new(t.t_s, t.mp.z)),
        &format!("stroke=\"{MP_COLOUR}\" stroke-width=\"2\""),
    );
    svg += &side.polyline(
        trace.iter().map(|t| DVec2::new(t.t_s, t.target.z)),
        "stroke=\"#777\" stroke-width=\"1.2\" stroke-dasharray=\"7 5\"",
    );

    // Tracking error over time.
    let path = scenario.path();
    let err: Vec<DVec2> = trace
        .iter()
        .map(|t| DVec2::new(t.t_s, path.project_xy(t.mp.truncate()).0))
        .collect();
    let max_e = err.iter().map(|p| p.y).fold(0.05f64, f64::max) * 1.1;
    let track = Axes {
        x0: 740.0,
        y0: 390.0,
        w: 410.0,
        h: 200.0,
        lo: DVec2::ZERO,
        hi: DVec2::new(end_t.max(1.0), max_e),
    };
    track.frame(
        &mut svg,
        "Distance of the MP to the target path",
        "t [s]",
        "m",
        (nice_step(end_t.max(1.0)), nice_step(max_e)),
    );
    svg += &track.polyline(
        err.into_iter(),
        &format!("stroke=\"{MP_COLOUR}\" stroke-width=\"1.6\""),
    );
    svg += "</svg>\n";
    svg
}

/// Rasterises an SVG document to a PNG file (resvg). Text needs a system font; without one the
/// picture is drawn without its labels, and a warning says so.
pub fn write_png(svg: &str, path: &Path) -> Result<()> {
    let mut opt = resvg::usvg::Options::default();
    opt.fontdb_mut().load_system_fonts();
    if opt.fontdb.is_empty() {
        eprintln!(
            "warning: no system font found; the PNG has no labels (install fonts-dejavu-core)"
        );
    }
    let tree = resvg::usvg::Tree::from_str(svg, &opt).context("rendering the plot")?;
    let size = tree.size().to_int_size();
    let mut pixmap = resvg::tiny_skia::Pixmap::new(size.width(), size.height())
        .context("allocating the plot's pixels")?;
    resvg::render(
        &tree,
        resvg::tiny_skia::Transform::default(),
        &mut pixmap.as_mut(),
    );
    pixmap
        .save_png(path)
        .with_context(|| format!("cannot write {}", path.display()))
}

/// Training curves like the paper's Fig. 7: the mean accumulated r2 of the recent training
/// episodes against episodes (left), and the evaluation success rate against episodes (right),
/// one colour per run (e.g. the two-stage run and the one-stage reference).
#[must_use]
pub fn training_curves(runs: &[cdpr_train::record::TrainSummary]) -> String {
    const COLOURS: [&str; 4] = ["#0b3d91", "#d62728", "#009e73", "#e69f00"];
    let mut svg = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{W}\" height=\"490\" font-family=\"DejaVu Sans, sans-serif\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n"
    );
    let label = |r: &cdpr_train::record::TrainSummary| {
        let stages = if r.config.stages >= 2 {
            "two-stage (r1, then r2)"
        } else {
            "one-stage (r2 only)"
        };
        if r.config.imitation.teacher && r.config.imitation.updates > 0 {
            format!("{stages}, imitating the teacher first")
        } else {
            format!("{stages}, plain SAC")
        }
    };
    let max_ep = runs
        .iter()
        .flat_map(|r| r.curve.iter().map(|p| p.episode as f64))
        .fold(1.0, f64::max);
    let (mut lo_r, mut hi_r) = (f64::INFINITY, f64::NEG_INFINITY);
    for p in runs.iter().flat_map(|r| r.curve.iter()) {
        if p.mean_return_r2.is_finite() && p.episode > 0 {
            lo_r = lo_r.min(p.mean_return_r2);
            hi_r = hi_r.max(p.mean_return_r2);
        }
    }
    if !lo_r.is_finite() {
        (lo_r, hi_r) = (-1.0, 0.0);
    }
    let hi_r = hi_r.max(lo_r + 1.0);
    let left = Axes {
        x0: 80.0,
        y0: 40.0,
        w: 480.0,
        h: 340.0,
        lo: DVec2::new(0.0, lo_r),
        hi: DVec2::new(max_ep, hi_r),
    };
    left.frame(
        &mut svg,
        "Accumulated reward r2 (mean of the recent training episodes)",
        "episodes",
        "accumulated reward",
        (nice_step(max_ep), nice_step(hi_r - lo_r)),
    );
    let right = Axes {
        x0: 660.0,
        y0: 40.0,
        w: 480.0,
        h: 340.0,
        lo: DVec2::ZERO,
        hi: DVec2::new(max_ep, 1.0),
    };
    right.frame(
        &mut svg,
        "Evaluation success rate (deterministic policy)",
        "episodes",
        "success rate",
        (nice_step(max_ep), 0.2),
    );
    for (k, r) in runs.iter().enumerate() {
        let c = COLOURS[k % COLOURS.len()];
        svg += &left.polyline(
            r.curve
                .iter()
                .filter(|p| p.episode > 0 && p.mean_return_r2.is_finite())
                .map(|p| DVec2::new(p.episode as f64, p.mean_return_r2)),
            &format!("stroke=\"{c}\" stroke-width=\"1.6\""),
        );
        if let Some(u) = r.stage2_from_update {
            if let Some(p) = r.curve.iter().find(|p| p.updates >= u) {
                let (x, y0) = left.px(DVec2::new(p.episode as f64, hi_r));
                let (_, y1) = left.px(DVec2::new(p.episode as f64, lo_r));
                let _ = writeln!(
                    svg,
                    "<line x1=\"{x:.1}\" y1=\"{y0:.1}\" x2=\"{x:.1}\" y2=\"{y1:.1}\" stroke=\"{c}\" stroke-dasharray=\"4 3\"/>\n<text x=\"{:.1}\" y=\"{:.1}\" font-size=\"11\" fill=\"{c}\">stage 2</text>",
                    x + 3.0,
                    y0 + 12.0
                );
            }
        }
        svg += &right.polyline(
            r.evals
                .iter()
                .map(|e| DVec2::new(e.episode as f64, e.report.success_rate)),
            &format!("stroke=\"{c}\" stroke-width=\"1.6\""),
        );
        let _ = writeln!(
            svg,
            "<rect x=\"90\" y=\"{:.0}\" width=\"14\" height=\"4\" fill=\"{c}\"/><text x=\"110\" y=\"{:.0}\" font-size=\"12\">{} ({} episodes, {:.0} min)</text>",
            440.0 + 18.0 * k as f64,
            445.0 + 18.0 * k as f64,
            label(r),
            r.episodes,
            r.wall_s / 60.0
        );
    }
    svg += "</svg>\n";
    svg
}

/// A summary of a measured trajectory alone (a recording that holds no run summary: a recorder
/// that joined a running system): tracking figures from the measured MP; no contact counts
/// (the plot shows none).
pub fn summary_of_trace(scenario: &Scenario, trace: &[TracePoint], mode: &str) -> Summary {
    let path = scenario.path();
    let cross: Vec<f64> = trace
        .iter()
        .map(|p| path.project_xy(p.mp.truncate()).0)
        .collect();
    let n = cross.len().max(1) as f64;
    let final_error_m = trace.last().map_or(f64::INFINITY, |p| {
        (p.mp.truncate() - path.end().truncate()).length()
    });
    Summary {
        scenario: scenario.name.clone(),
        mode: mode.to_string(),
        controller: "recorded".into(),
        duration_s: trace.last().map_or(0.0, |p| p.t_s) - trace.first().map_or(0.0, |p| p.t_s),
        periods: trace.len() as u64,
        collisions: Default::default(),
        min_clearance_m: Default::default(),
        tracking_rms_m: (cross.iter().map(|c| c * c).sum::<f64>() / n).sqrt(),
        max_cross_track_m: cross.iter().copied().fold(0.0, f64::max),
        final_error_m,
        reached_goal: final_error_m < cdpr_sim::run::GOAL_TOLERANCE_M,
        time_to_goal_s: trace
            .iter()
            .find(|p| {
                (p.mp.truncate() - path.end().truncate()).length() < cdpr_sim::run::GOAL_TOLERANCE_M
            })
            .map(|p| p.t_s - trace.first().map_or(0.0, |f| f.t_s)),
        max_base_speed_mps: 0.0,
        mp_passed_over_obstacle: false,
        slack_cable_periods: 0,
        max_cable_stretch_m: 0.0,
        min_mp_height_m: trace.iter().map(|p| p.mp.z).fold(f64::INFINITY, f64::min),
        ttc_infeasible_periods: 0,
        shield_active_periods: 0,
        shield_infeasible_periods: 0,
        shield_max_correction_mps: 0.0,
        shield_mean_correction_mps: 0.0,
        recovery_periods: 0,
        escape_periods: 0,
    }
}

/// The timeline of a chaos run: each base's speed (top) and the largest cable stretch (bottom)
/// against the run's time, every fault a shaded span from its start to its heal (a line where
/// it does not last), labelled.
pub fn chaos_timeline(run: &crate::chaos::ChaosRun) -> String {
    const FAULT_COLOURS: [&str; 4] = ["#d62728", "#9467bd", "#8c564b", "#17becf"];
    let t0 = run.t0_wall_s;
    // The bases' speeds: the sim's bases where its events exist, else the agents' applied ones.
    let mut speed: [Vec<DVec2>; 4] = Default::default();
    if run.events.is_empty() {
        for a in &run.applied {
            if let Some(s) = speed.get_mut((a.base as usize).wrapping_sub(1)) {
                s.push(DVec2::new(a.wall_s - t0, a.v[0].hypot(a.v[1])));
            }
        }
    } else {
        for e in &run.events {
            for (i, v) in e.v.iter().enumerate() {
                speed[i].push(DVec2::new(e.wall_s - t0, v[0].hypot(v[1])));
            }
        }
    }
    let t_max = speed
        .iter()
        .flat_map(|s| s.iter().map(|p| p.x))
        .fold(1.0, f64::max);
    let v_max = speed
        .iter()
        .flat_map(|s| s.iter().map(|p| p.y))
        .fold(0.05, f64::max)
        * 1.1;
    let stretch: Vec<DVec2> = run
        .events
        .iter()
        .map(|e| DVec2::new(e.wall_s - t0, e.stretch_m * 1e3))
        .collect();
    let s_max = stretch.iter().map(|p| p.y).fold(0.1, f64::max) * 1.1;
    let mut svg = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{W}\" height=\"{H}\" font-family=\"DejaVu Sans, sans-serif\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n"
    );
    let top = Axes {
        x0: 80.0,
        y0: 40.0,
        w: W - 120.0,
        h: 300.0,
        lo: DVec2::ZERO,
        hi: DVec2::new(t_max, v_max),
    };
    let bottom = Axes {
        x0: 80.0,
        y0: 420.0,
        w: W - 120.0,
        h: 150.0,
        lo: DVec2::ZERO,
        hi: DVec2::new(t_max, s_max),
    };
    top.frame(
        &mut svg,
        &format!("{}: base speeds under faults", run.summary.scenario),
        "time since the run's first state [s]",
        "speed [m/s]",
        (nice_step(t_max), nice_step(v_max)),
    );
    bottom.frame(
        &mut svg,
        "Largest cable stretch",
        "time [s]",
        "stretch [mm]",
        (nice_step(t_max), nice_step(s_max)),
    );
    for (k, c) in run.carried.iter().enumerate() {
        let colour = FAULT_COLOURS[k % FAULT_COLOURS.len()];
        let a = c.start_wall_s - t0;
        let b = c.heal_wall_s.map_or(a, |h| h - t0);
        for ax in [&top, &bottom] {
            let (xa, y0) = ax.px(DVec2::new(a, ax.hi.y));
            let (xb, y1) = ax.px(DVec2::new(b, ax.lo.y));
            let _ = writeln!(
                svg,
                "<rect x=\"{xa:.1}\" y=\"{y0:.1}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"{colour}\" fill-opacity=\"0.15\" stroke=\"{colour}\" stroke-opacity=\"0.6\"/>",
                (xb - xa).max(1.5),
                y1 - y0
            );
        }
        let (x, y) = top.px(DVec2::new(a, top.hi.y));
        let _ = writeln!(
            svg,
            "<text x=\"{:.1}\" y=\"{:.1}\" font-size=\"11\" fill=\"{colour}\">{}</text>",
            x + 3.0,
            y + 14.0 + 13.0 * (k % 4) as f64,
            c.fault.label()
        );
    }
    // A gap in the samples (the sim frozen) is left open, not bridged by a line.
    let pieces = |s: &[DVec2]| -> Vec<Vec<DVec2>> {
        let mut out: Vec<Vec<DVec2>> = vec![Vec::new()];
        for (k, p) in s.iter().enumerate() {
            if k > 0 && p.x - s[k - 1].x > 0.1 {
                out.push(Vec::new());
            }
            if let Some(last) = out.last_mut() {
                last.push(*p);
            }
        }
        out
    };
    for (i, s) in speed.iter().enumerate() {
        for piece in pieces(s) {
            svg += &top.polyline(
                piece.into_iter(),
                &format!("stroke=\"{}\" stroke-width=\"1.4\"", BASE_COLOURS[i]),
            );
        }
        let _ = writeln!(
            svg,
            "<rect x=\"{:.0}\" y=\"360\" width=\"14\" height=\"4\" fill=\"{}\"/><text x=\"{:.0}\" y=\"366\" font-size=\"12\">base {}</text>",
            90.0 + 90.0 * i as f64,
            BASE_COLOURS[i],
            108.0 + 90.0 * i as f64,
            i + 1
        );
    }
    for piece in pieces(&stretch) {
        svg += &bottom.polyline(
            piece.into_iter(),
            &format!("stroke=\"{MP_COLOUR}\" stroke-width=\"1.2\""),
        );
    }
    svg += "</svg>\n";
    svg
}
