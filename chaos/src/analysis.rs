//! What a run did around each fault, from what was measured: the sim's events file (each
//! period: the bases' velocities, the MP, the cables' stretch, contacts) and what an observer
//! heard on the network (the agents' applied velocities and statuses).
//!
//! For each fault ([`FaultReport`]):
//! - when each base came to rest after the fault began, and stayed at rest until the heal (or,
//!   for a fault that does not heal, for [`HOLD_WINDOW_S`]); the spread of those times;
//! - the largest cable stretch from the fault's start until half a second after the last base
//!   stopped, and the MP's swing: how far it moved horizontally in the second after that (or
//!   until the heal, if sooner), while every base stood;
//! - when the run moved again after the heal;
//! - the commands the agents refused meanwhile, by kind, and their stop reasons;
//! - the periods with a contact during the fault and after it.
//!
//! Where the sim itself is the faulted process its events stop with it: the bases' rest is then
//! read from the agents' applied velocities ([`Source::Agents`]).

use std::collections::BTreeSet;

use cdpr_proto::NUM_BASES;
use cdpr_proto::msg::{BaseStatus, RejectCounts};
use serde::{Deserialize, Serialize};

use crate::plan::{Fault, FaultKind, Proc, Target};

/// Below this speed a base is at rest, m/s (the agents and the sim brake to exactly zero).
pub const REST_MPS: f64 = 1e-6;

/// Above this speed the run moves again, m/s.
pub const MOVING_MPS: f64 = 1e-3;

/// A fault that does not heal (kill, reset) is followed this long, s.
pub const HOLD_WINDOW_S: f64 = 2.0;

/// The bound every base must be at rest within after a lost process or link: a detection time
/// plus braking from the speed it had (`v / decel`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StopBound {
    /// Detection allowance, ms.
    pub detect_ms: f64,
    /// Braking deceleration, m/s^2.
    pub decel_mps2: f64,
}

impl StopBound {
    /// The bound after a fault that began at `speed_mps`, ms.
    pub fn ms(&self, speed_mps: f64) -> f64 {
        self.detect_ms + 1e3 * speed_mps / self.decel_mps2
    }
}

/// One line of the sim's events file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimEvent {
    /// Wall clock at the end of the period, s since the UNIX epoch.
    pub wall_s: f64,
    /// Simulated time, s.
    pub t_s: f64,
    /// Each base's velocity after the period, m/s.
    pub v: [[f64; 2]; NUM_BASES],
    /// The MP's position, m.
    pub mp: [f64; 3],
    /// The largest cable stretch, m.
    pub stretch_m: f64,
    /// Any contact this period.
    pub contact: bool,
}

/// An applied velocity as an observer received it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AppliedSample {
    /// When it arrived, s since the UNIX epoch.
    pub wall_s: f64,
    /// The base, 1..=4.
    pub base: u8,
    /// The velocity, m/s.
    pub v: [f64; 2],
}

/// A status as an observer received it.
#[derive(Debug, Clone, PartialEq)]
pub struct StatusSample {
    /// When it arrived, s since the UNIX epoch.
    pub wall_s: f64,
    /// The status.
    pub status: BaseStatus,
}

/// A fault as the launcher carried it out.
#[derive(Debug, Clone, PartialEq)]
pub struct CarriedOut {
    /// The fault of the plan.
    pub fault: Fault,
    /// When it began, s since the UNIX epoch.
    pub start_wall_s: f64,
    /// When it healed, if it lasts.
    pub heal_wall_s: Option<f64>,
}

/// Where the bases' rest was read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Source {
    /// The sim's bases (what the wheels did).
    Sim,
    /// The agents' applied velocities (the sim was the faulted process).
    Agents,
}

/// What happened around one fault.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FaultReport {
    /// `freeze base-2 at 12.0 s for 2.0 s`.
    pub label: String,
    /// The fault's kind.
    pub kind: String,
    /// Its target.
    pub target: String,
    /// Where the bases' rest was read.
    pub measured_on: Source,
    /// The fastest base's speed when the fault began, m/s (braking from it takes `v / a`).
    pub speed_at_start_mps: f64,
    /// For each base, how long after the fault began it came to rest for good, ms (`null`: it
    /// did not stop).
    pub rest_after_ms: [Option<f64>; NUM_BASES],
    /// When the last base came to rest, ms (`null` unless all four stopped).
    pub all_at_rest_after_ms: Option<f64>,
    /// Spread of the four rest times, ms: the agents brake the four bases to rest at one
    /// moment, whatever their speeds (`cdpr_proto::brake`), so this is how far apart they
    /// noticed the fault, plus the sim's period.
    pub rest_spread_ms: Option<f64>,
    /// For each base, when it began the braking that brought it to rest, ms after the fault
    /// began: the last sample before its speed fell period after period at about its
    /// braking's slope (each base brakes in proportion to its speed).
    pub stop_after_ms: [Option<f64>; NUM_BASES],
    /// Spread of the four [`FaultReport::stop_after_ms`]: how far apart the bases stopped
    /// following, whatever their speeds, ms.
    pub stop_spread_ms: Option<f64>,
    /// The bound the last base must rest within ([`StopBound`] at `speed_at_start_mps`), ms.
    pub rest_bound_ms: f64,
    /// Largest cable stretch from the fault's start until half a second after the stop, mm.
    pub max_stretch_mm: Option<f64>,
    /// How far the MP moved horizontally in the second after the last base stopped (or until
    /// the heal), mm.
    pub mp_swing_mm: Option<f64>,
    /// How long after the heal the bases moved again, ms (`null`: not healed, or never).
    pub resumed_after_heal_ms: Option<f64>,
    /// Commands the agents refused from the fault's start to a second after its heal.
    pub rejected: RejectCounts,
    /// The agents' stop reasons meanwhile.
    pub stop_reasons: Vec<String>,
    /// Periods with a contact from the start to the heal.
    pub contacts_during: u64,
    /// Periods with a contact from the heal to the next fault (or the end).
    pub contacts_after: u64,
}

/// Where a fault's effect on the bases can be read.
fn source_of(f: &Fault) -> Source {
    let on_sim = match (&f.kind, f.target) {
        (FaultKind::Kill | FaultKind::Freeze | FaultKind::Partition, Target::Proc(Proc::Sim)) => {
            true
        }
        (k, Target::Proc(Proc::Sim)) => k.on_links(),
        _ => false,
    };
    if on_sim { Source::Agents } else { Source::Sim }
}

/// The velocity series of each base in a time window, from the chosen source.
fn series(
    source: Source,
    events: &[SimEvent],
    applied: &[AppliedSample],
    from: f64,
    to: f64,
) -> [Vec<(f64, f64)>; NUM_BASES] {
    let mut out: [Vec<(f64, f64)>; NUM_BASES] = Default::default();
    match source {
        Source::Sim => {
            for e in events.iter().filter(|e| e.wall_s >= from && e.wall_s <= to) {
                for (i, v) in e.v.iter().enumerate() {
                    out[i].push((e.wall_s, v[0].hypot(v[1])));
                }
            }
        }
        Source::Agents => {
            for a in applied
                .iter()
                .filter(|a| a.wall_s >= from && a.wall_s <= to)
            {
                if let Some(s) = out.get_mut((a.base as usize).wrapping_sub(1)) {
                    s.push((a.wall_s, a.v[0].hypot(a.v[1])));
                }
            }
        }
    }
    out
}

/// A base counts as stopped for good only when it stays at rest at least this long before the
/// window ends (or half the window, if that is shorter), s: a run that merely paused at the
/// window's end did not stop for the fault.
pub const MIN_REST_S: f64 = 0.3;

/// The first time of `s` from which the speed stays below [`REST_MPS`] to `window_end`, if the
/// rest lasts at least `min_rest_s`.
fn rest_time(s: &[(f64, f64)], window_end: f64, min_rest_s: f64) -> Option<f64> {
    let last_moving = s.iter().rposition(|(_, v)| *v >= REST_MPS);
    let t = match last_moving {
        None => s.first().map(|(t, _)| *t),
        Some(k) => s.get(k + 1).map(|(t, _)| *t),
    }?;
    (window_end - t >= min_rest_s).then_some(t)
}

/// When the braking that ended at rest time `rest` began: going back from the rest, the last
/// sample before the run of samples each slower than the one before by at least a quarter of
/// the braking's own slope. The agents brake every base in proportion to its speed
/// (`cdpr_proto::brake`), so the slope is the base's own: the speed just before the rest over
/// that last step (an over-estimate by up to 2x when the last step ends early, hence the
/// quarter), at most `decel`. Slower changes (following a command down) are not braking.
fn brake_onset(s: &[(f64, f64)], rest: f64, decel: f64) -> Option<f64> {
    let k = s.iter().position(|(t, _)| *t >= rest)?;
    if k == 0 {
        return Some(s[0].0);
    }
    let ((t0, v0), (t1, _)) = (s[k - 1], s[k]);
    let slope = (v0 / (t1 - t0).max(1e-6)).min(decel);
    let mut k = k - 1;
    while k > 0 {
        let ((t0, v0), (t1, v1)) = (s[k - 1], s[k]);
        if v0 > v1 && v0 - v1 >= 0.25 * slope * (t1 - t0) {
            k -= 1;
        } else {
            break;
        }
    }
    Some(s[k].0)
}

/// The report of each fault carried out, in order.
pub fn analyse(
    faults: &[CarriedOut],
    events: &[SimEvent],
    applied: &[AppliedSample],
    statuses: &[StatusSample],
    run_end_wall_s: f64,
    bound: StopBound,
) -> Vec<FaultReport> {
    faults
        .iter()
        .enumerate()
        .map(|(k, c)| {
            let next_start = faults.get(k + 1).map_or(run_end_wall_s, |n| n.start_wall_s);
            report(c, events, applied, statuses, next_start, bound)
        })
        .collect()
}

fn report(
    c: &CarriedOut,
    events: &[SimEvent],
    applied: &[AppliedSample],
    statuses: &[StatusSample],
    next_start_wall_s: f64,
    bound: StopBound,
) -> FaultReport {
    let f = &c.fault;
    let start = c.start_wall_s;
    let window_end = c.heal_wall_s.unwrap_or(start + HOLD_WINDOW_S);
    let source = source_of(f);
    // The speed when it began: the last sample of each base before the start.
    let before = series(source, events, applied, start - 0.2, start);
    let speed_at_start_mps = before
        .iter()
        .filter_map(|s| s.last().map(|(_, v)| *v))
        .fold(0.0, f64::max);
    let during = series(source, events, applied, start, window_end);
    let min_rest_s = MIN_REST_S.min(0.5 * (window_end - start));
    let rest: [Option<f64>; NUM_BASES] = std::array::from_fn(|i| {
        rest_time(&during[i], window_end, min_rest_s).map(|t| (t - start).max(0.0) * 1e3)
    });
    let all: Option<Vec<f64>> = rest.iter().copied().collect();
    let all_at_rest_after_ms = all.as_ref().map(|r| r.iter().copied().fold(0.0, f64::max));
    let rest_spread_ms = all.as_ref().map(|r| {
        r.iter().copied().fold(f64::NEG_INFINITY, f64::max)
            - r.iter().copied().fold(f64::INFINITY, f64::min)
    });
    let stopped_at = all_at_rest_after_ms.map(|ms| start + ms * 1e-3);
    let stop_after_ms: [Option<f64>; NUM_BASES] = std::array::from_fn(|i| {
        let r = start + rest[i]? * 1e-3;
        brake_onset(&during[i], r, bound.decel_mps2).map(|t| (t - start).max(0.0) * 1e3)
    });
    let stop_spread_ms = stop_after_ms
        .iter()
        .copied()
        .collect::<Option<Vec<f64>>>()
        .map(|s| {
            s.iter().copied().fold(f64::NEG_INFINITY, f64::max)
                - s.iter().copied().fold(f64::INFINITY, f64::min)
        });
    let (max_stretch_mm, mp_swing_mm) = if source == Source::Sim {
        let stretch_to = stopped_at.map_or(window_end, |t| t + 0.5);
        let stretch = events
            .iter()
            .filter(|e| e.wall_s >= start && e.wall_s <= stretch_to)
            .map(|e| e.stretch_m)
            .fold(None, |m: Option<f64>, s| Some(m.map_or(s, |m| m.max(s))));
        // The MP's own motion while every base stands: up to a second, or the heal.
        let swing = stopped_at.and_then(|t0| {
            let after: Vec<&SimEvent> = events
                .iter()
                .filter(|e| e.wall_s >= t0 && e.wall_s <= (t0 + 1.0).min(window_end))
                .collect();
            let p0 = after.first()?.mp;
            Some(
                after
                    .iter()
                    .map(|e| (e.mp[0] - p0[0]).hypot(e.mp[1] - p0[1]))
                    .fold(0.0, f64::max)
                    * 1e3,
            )
        });
        (stretch.map(|s| s * 1e3), swing)
    } else {
        (None, None)
    };
    let resumed_after_heal_ms = c.heal_wall_s.and_then(|heal| {
        let after = series(source, events, applied, heal, next_start_wall_s);
        after
            .iter()
            .filter_map(|s| s.iter().find(|(_, v)| *v > MOVING_MPS).map(|(t, _)| *t))
            .reduce(f64::min)
            .map(|t| (t - heal) * 1e3)
    });
    let counted_to = window_end + 1.0;
    let mut rejected = RejectCounts::default();
    let mut stop_reasons = BTreeSet::new();
    for id in 1..=NUM_BASES as u8 {
        let of_base = |s: &&StatusSample| s.status.base_id == id;
        let first = statuses
            .iter()
            .filter(of_base)
            .take_while(|s| s.wall_s < start)
            .last()
            .map(|s| s.status.rejected)
            .unwrap_or_default();
        let last = statuses
            .iter()
            .filter(of_base)
            .take_while(|s| s.wall_s <= counted_to)
            .last()
            .map(|s| s.status.rejected)
            .unwrap_or_default();
        rejected.malformed += last.malformed.saturating_sub(first.malformed);
        rejected.invalid += last.invalid.saturating_sub(first.invalid);
        rejected.stale += last.stale.saturating_sub(first.stale);
        rejected.out_of_order += last.out_of_order.saturating_sub(first.out_of_order);
        rejected.future += last.future.saturating_sub(first.future);
        for s in statuses
            .iter()
            .filter(of_base)
            .filter(|s| s.wall_s >= start && s.wall_s <= counted_to)
        {
            if let Some(r) = &s.status.stop_reason {
                stop_reasons.insert(format!("base-{id}: {r}"));
            }
        }
    }
    let contacts = |from: f64, to: f64| {
        events
            .iter()
            .filter(|e| e.wall_s >= from && e.wall_s < to && e.contact)
            .count() as u64
    };
    FaultReport {
        label: f.label(),
        kind: f.kind.name().to_string(),
        target: f.target.to_string(),
        measured_on: source,
        speed_at_start_mps,
        rest_after_ms: rest,
        all_at_rest_after_ms,
        rest_spread_ms,
        rest_bound_ms: bound.ms(speed_at_start_mps),
        stop_after_ms,
        stop_spread_ms,
        max_stretch_mm,
        mp_swing_mm,
        resumed_after_heal_ms,
        rejected,
        stop_reasons: stop_reasons.into_iter().collect(),
        contacts_during: contacts(start, window_end),
        contacts_after: contacts(window_end, next_start_wall_s.max(window_end)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cdpr_proto::msg::{AgentMode, SCHEMA_VERSION};
    use glam::DVec2;

    const BOUND: StopBound = StopBound {
        detect_ms: 150.0,
        decel_mps2: 1.0,
    };

    /// A run at 50 Hz: every base at 0.1 m/s, braking at 1 m/s^2 from `stop_at[i]` (wall s),
    /// moving again from `resume_at`.
    fn events(stop_at: [f64; 4], resume_at: f64) -> Vec<SimEvent> {
        (0..500)
            .map(|k| {
                let t = k as f64 * 0.02;
                let v: [[f64; 2]; 4] = std::array::from_fn(|i| {
                    let s = if t >= resume_at {
                        0.1
                    } else {
                        (0.1 - (t - stop_at[i]).max(0.0)).max(0.0)
                    };
                    [s, 0.0]
                });
                SimEvent {
                    wall_s: t,
                    t_s: t,
                    v,
                    mp: [0.1 * t.min(2.0), 0.0, 0.5],
                    stretch_m: if (2.0..2.2).contains(&t) { 0.002 } else { 1e-5 },
                    contact: (8.0..8.1).contains(&t),
                }
            })
            .collect()
    }

    fn status(t: f64, id: u8, stale: u64) -> StatusSample {
        StatusSample {
            wall_s: t,
            status: BaseStatus {
                schema: SCHEMA_VERSION,
                base_id: id,
                seq: 1,
                t_s: t,
                mode: AgentMode::Stopping,
                applied_v_mps: DVec2::ZERO,
                last_cmd_seq: 0,
                rejected: RejectCounts {
                    stale,
                    ..RejectCounts::default()
                },
                stop_reason: (stale > 0).then(|| "command stream lapsed".into()),
            },
        }
    }

    #[test]
    fn rest_times_spread_stretch_resume_and_rejections_are_read_off_the_run() {
        let ev = events([2.1, 2.1, 2.12, 2.14], 5.0);
        let fault = freeze_base_2();
        let c = CarriedOut {
            fault,
            start_wall_s: 2.0,
            heal_wall_s: Some(4.0),
        };
        let statuses = vec![status(1.9, 2, 0), status(2.5, 2, 3), status(4.5, 2, 5)];
        let r = analyse(&[c], &ev, &[], &statuses, 10.0, BOUND);
        let r = &r[0];
        assert_eq!(r.measured_on, Source::Sim);
        assert!((r.speed_at_start_mps - 0.1).abs() < 1e-12);
        // Braking from 0.1 m/s at 1 m/s^2 takes 100 ms after each stop.
        let rest: Vec<f64> = r.rest_after_ms.iter().map(|x| x.unwrap()).collect();
        for (got, want) in rest.iter().zip([200.0, 200.0, 220.0, 240.0]) {
            assert!((got - want).abs() < 20.0 + 1e-9, "{rest:?}");
        }
        assert!((r.rest_spread_ms.unwrap() - 40.0).abs() < 20.0 + 1e-9);
        // Each began braking at its own stop time, 100 ms before it stood.
        let stop: Vec<f64> = r.stop_after_ms.iter().map(|x| x.unwrap()).collect();
        for (got, want) in stop.iter().zip([100.0, 100.0, 120.0, 140.0]) {
            assert!((got - want).abs() < 20.0 + 1e-9, "{stop:?}");
        }
        assert!((r.stop_spread_ms.unwrap() - 40.0).abs() < 20.0 + 1e-9);
        assert!((r.rest_bound_ms - 250.0).abs() < 1e-9);
        assert!((r.max_stretch_mm.unwrap() - 2.0).abs() < 1e-9);
        assert!(
            r.mp_swing_mm.unwrap() < 1e-9,
            "the MP stands still once at rest"
        );
        assert!((r.resumed_after_heal_ms.unwrap() - 1000.0).abs() < 20.0 + 1e-9);
        assert_eq!(r.rejected.stale, 5);
        assert_eq!(r.stop_reasons, ["base-2: command stream lapsed"]);
        assert_eq!((r.contacts_during, r.contacts_after), (0, 5));
    }

    #[test]
    fn a_base_that_never_stops_has_no_rest_time_and_the_sims_faults_read_the_agents() {
        let ev = events([2.1, 2.1, 2.1, 99.0], 99.0);
        let c = CarriedOut {
            fault: freeze_base_2(),
            start_wall_s: 2.0,
            heal_wall_s: Some(4.0),
        };
        let r = &analyse(&[c], &ev, &[], &[], 10.0, BOUND)[0];
        assert_eq!(r.rest_after_ms[3], None);
        assert_eq!(r.all_at_rest_after_ms, None);
        assert_eq!(
            r.resumed_after_heal_ms.map(|_| ()),
            Some(()),
            "base 4 kept moving"
        );

        let applied: Vec<AppliedSample> = (0..200)
            .flat_map(|k| {
                let t = k as f64 * 0.02;
                (1..=4).map(move |b| AppliedSample {
                    wall_s: t,
                    base: b,
                    v: [if t < 2.2 { 0.1 } else { 0.0 }, 0.0],
                })
            })
            .collect();
        let c = CarriedOut {
            fault: crate::plan::FaultPlan::parse(
                "[[fault]]\nat_s = 2\nduration_s = 1\nkind = \"freeze\"\ntarget = \"sim\"\n",
            )
            .unwrap()
            .faults[0]
                .clone(),
            start_wall_s: 2.0,
            heal_wall_s: Some(3.0),
        };
        let r = &analyse(&[c], &[], &applied, &[], 10.0, BOUND)[0];
        assert_eq!(r.measured_on, Source::Agents);
        assert!((r.all_at_rest_after_ms.unwrap() - 200.0).abs() < 1e-6);
        assert_eq!(r.rest_spread_ms, Some(0.0));
        assert_eq!(r.max_stretch_mm, None);
    }

    /// Bases at four speeds braked to one rest moment, each in proportion to its speed (as the
    /// agents brake them): the slow ones' gentle braking is found as braking, and the four start
    /// and end it together.
    #[test]
    fn proportional_braking_of_bases_at_different_speeds_reads_as_one_stop() {
        let speeds = [0.1, 0.05, 0.02, 0.004];
        let ev: Vec<SimEvent> = (0..300)
            .map(|k| {
                let t = k as f64 * 0.02;
                let v = std::array::from_fn(|i| {
                    let share = (1.0 - ((t - 2.1) / 0.1).max(0.0)).max(0.0);
                    [speeds[i] * share, 0.0]
                });
                SimEvent {
                    wall_s: t,
                    t_s: t,
                    v,
                    mp: [0.0, 0.0, 0.5],
                    stretch_m: 1e-5,
                    contact: false,
                }
            })
            .collect();
        let c = CarriedOut {
            fault: freeze_base_2(),
            start_wall_s: 2.0,
            heal_wall_s: Some(4.0),
        };
        let r = &analyse(&[c], &ev, &[], &[], 6.0, BOUND)[0];
        for (rest, stop) in r.rest_after_ms.iter().zip(&r.stop_after_ms) {
            assert!((rest.unwrap() - 200.0).abs() < 1e-6, "{r:?}");
            assert!((stop.unwrap() - 100.0).abs() < 1e-6, "{r:?}");
        }
        assert!(r.rest_spread_ms.unwrap() < 1e-6);
        assert!(r.stop_spread_ms.unwrap() < 1e-6);
    }

    fn freeze_base_2() -> Fault {
        crate::plan::FaultPlan::parse(
            "[[fault]]\nat_s = 2\nduration_s = 2\nkind = \"freeze\"\ntarget = \"base-2\"\n",
        )
        .unwrap()
        .faults[0]
            .clone()
    }
}
