//! `cdpr-sim node`: the simulator as a Zenoh process. It publishes what motion capture would
//! (the state snapshot, with the scenario's noise, dropout and latency) every control period,
//! moves each base with the velocity its agent applies, takes extra obstacles from the network,
//! and writes the same summary as an in-process run.
//!
//! Clocks: `realtime` steps once per control period of wall time (a base whose agent went quiet
//! for 80 ms, or whose agent's token went, is braked by its drive); `lockstep` publishes a state, waits until all
//! four agents have applied a velocity for it (a time-out counts as a fault and the missing base
//! gets zero), then steps: as fast as the machine allows, and deterministic.

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::Result;
use cdpr_net::NetConfig;
use cdpr_proto::NUM_BASES;
use cdpr_proto::brake::{SharedBrake, formation_speed_mps};
use cdpr_proto::keys::Role;
use cdpr_proto::msg::{AppliedVelocity, Message, ObstacleState};
use cdpr_proto::scenario::Scenario;
use cdpr_sim::World;
use cdpr_sim::mocap::Mocap;
use cdpr_sim::obstacle::Obstacle;
use cdpr_sim::run::Recorder;
use glam::DVec2;
use serde::Serialize;

/// Options of the node.
pub struct NodeOptions {
    /// Scenario file.
    pub scenario: PathBuf,
    /// Network settings.
    pub net: NetConfig,
    /// Lockstep instead of real time.
    pub lockstep: bool,
    /// How long to wait in lockstep for the agents, s.
    pub lockstep_timeout_s: f64,
    /// Write the summary here.
    pub summary: Option<PathBuf>,
    /// Write the trace here (JSON array).
    pub trace: Option<PathBuf>,
    /// Write one JSON line per period: wall time, sim time, applied velocities, latencies.
    pub events: Option<PathBuf>,
    /// Name of the controller, for the summary.
    pub controller: String,
    /// Wait at most this long for the other five processes before starting, s.
    pub startup_timeout_s: f64,
    /// Wait for a recorder's token too ([`Role::Recorder`]).
    pub wait_for_recorder: bool,
}

/// One line of the events file, per control period (`cdpr chaos` reads them: when each base
/// came to rest, the cables' stretch and the MP's swing around a fault).
#[derive(Serialize)]
struct Event {
    /// Wall clock at the end of the period, s since the UNIX epoch.
    wall_s: f64,
    /// Simulated time, s.
    t_s: f64,
    /// The state's sequence number.
    seq: u64,
    /// The velocity given to each base's motors (zero where its agent went quiet), m/s.
    applied: [[f64; 2]; NUM_BASES],
    /// Whether each agent's applied velocity was fresh.
    fresh: [bool; NUM_BASES],
    /// Each base's velocity after the period, m/s.
    v: [[f64; 2]; NUM_BASES],
    /// The MP's position, m.
    mp: [f64; 3],
    /// The largest stretch of any cable, m.
    stretch_m: f64,
    /// Any contact this period.
    contact: bool,
}

/// Latency samples, us.
#[derive(Default, Serialize)]
pub struct Latency {
    /// From publishing a state to an agent applying the command computed from it.
    pub e2e_us: Vec<f64>,
    /// The same minus the coordinator's compute time for that cycle.
    pub transport_us: Vec<f64>,
}

/// A base whose agent has sent no applied velocity for this long is braked by its drive, s:
/// four control periods (a drive's watchdog). The coordinator holds the other bases after 60 ms
/// without the frozen agent's status, and they brake from the next state on, one period later:
/// so a frozen agent's base and the others brake together (measured: `scripts/chaos-trials`).
/// A killed agent's drive brakes at once (its token goes with its links), as the others do.
/// A drive brakes as the agents do: to rest at the moment the fastest base gets there
/// ([`cdpr_proto::brake`]).
pub const MOTOR_WATCHDOG_S: f64 = 0.08;

/// An obstacle payload larger than this is refused unread, bytes (one obstacle is about 90).
pub const MAX_OBSTACLE_BYTES: usize = 4096;

/// An obstacle from the network, checked: decoded, finite, of positive size, and within the
/// world's [`cdpr_sim::world::MAX_OBSTACLES`].
fn take_obstacle(world: &mut World, bytes: &[u8]) -> Result<(), String> {
    if bytes.len() > MAX_OBSTACLE_BYTES {
        return Err(format!(
            "an obstacle of {} bytes (at most {MAX_OBSTACLE_BYTES})",
            bytes.len()
        ));
    }
    let o: ObstacleState =
        serde_json::from_slice(bytes).map_err(|e| format!("an undecodable obstacle: {e}"))?;
    o.check().map_err(|e| format!("obstacle {}: {e}", o.id))?;
    world
        .upsert_obstacle(Obstacle::placed(o.id, o.p, o.diameter_m, o.height_m))
        .map_err(|e| e.to_string())
}

/// Refused obstacles, counted, and reported at most once a second (a flood must not turn into
/// a flood of warnings).
#[derive(Default)]
struct Refused {
    count: u64,
    last_report: Option<Instant>,
    since_report: u64,
}

impl Refused {
    fn note(&mut self, r: Result<(), String>) {
        let Err(why) = r else { return };
        self.count += 1;
        self.since_report += 1;
        if self
            .last_report
            .is_none_or(|t| t.elapsed() >= Duration::from_secs(1))
        {
            eprintln!(
                "warning: refused {why} ({} refused since the last warning, {} in all)",
                self.since_report, self.count
            );
            self.last_report = Some(Instant::now());
            self.since_report = 0;
        }
    }
}

/// Runs the node until the scenario's duration is simulated (or Ctrl-C).
pub async fn run(opts: NodeOptions) -> Result<()> {
    let scenario = Scenario::from_file(&opts.scenario)?;
    let keys = opts.net.keys()?;
    let session = opts.net.open().await?;
    let delivery = cdpr_net::Delivery::for_lockstep(opts.lockstep);
    let state_pub = cdpr_net::publisher(&session, keys.state(), delivery).await?;
    let applied_sub =
        cdpr_net::subscribe(&session, format!("{}/base/*/applied", keys.prefix())).await?;
    let obstacle_sub = cdpr_net::subscribe(&session, keys.obstacles()).await?;
    // The coordinator's telemetry, for the summary's count of infeasible TTC periods.
    let telemetry_sub = cdpr_net::subscribe(&session, keys.telemetry()).await?;
    // The target the coordinator tracks (from its telemetry), for the trace.
    let mut target = scenario.path().point_at(0.0);
    let alive_sub = cdpr_net::watch_peers(&session, &keys).await?;
    // Ready: every subscription is declared.
    let _token = cdpr_net::announce(&session, &keys, Role::Sim).await?;

    let period = scenario.params.sim.control_period_s;
    let mut world = World::from_scenario(&scenario)?;
    let mut mocap = Mocap::new(&scenario.mocap, period, scenario.seed);
    let mut rec = Recorder::new(scenario.path(), opts.trace.is_some());
    let periods = (scenario.duration_s / period).round() as u64;

    // Wait for everyone: the agents hold still until they see the state anyway, but the run's
    // clock should not start before the coordinator is there. The liveliness events are the fast
    // path; a liveliness query every second without news is the second source, so that a missed
    // event cannot stall the start.
    let mut alive: std::collections::BTreeSet<Role> = Default::default();
    let mut required = Role::all();
    if opts.wait_for_recorder {
        required.push(Role::Recorder);
    }
    let start_wait = Instant::now();
    while required.iter().any(|r| !alive.contains(r)) {
        let left =
            Duration::from_secs_f64(opts.startup_timeout_s).saturating_sub(start_wait.elapsed());
        if left.is_zero() {
            let missing: Vec<String> = required
                .iter()
                .copied()
                .filter(|r| !alive.contains(r))
                .map(|r| r.name())
                .collect();
            anyhow::bail!(
                "peers missing after {} s: {} (links to {} of the {} other processes)",
                opts.startup_timeout_s,
                missing.join(", "),
                cdpr_net::linked_peers(&session).await,
                Role::all().len() - 1
            );
        }
        match tokio::time::timeout(left.min(Duration::from_secs(1)), alive_sub.recv_async()).await {
            Ok(Ok(s)) => {
                if let Some((role, up)) = cdpr_net::peer_event(&keys, &s) {
                    if up {
                        alive.insert(role);
                    } else {
                        alive.remove(&role);
                    }
                }
            }
            Ok(Err(e)) => anyhow::bail!("the liveliness subscriber closed: {e}"),
            Err(_) => alive
                .extend(cdpr_net::alive_now(&session, &keys, Duration::from_millis(500)).await?),
        }
    }

    // Nobody reads the queued peers' events from here on: stop hearing them. The drives hear
    // their agents' tokens instead: a killed agent's links close, and its drive brakes at once,
    // as a drive wired to its onboard computer notices the link drop.
    drop(alive_sub);
    let agent_gone: Arc<[AtomicBool; NUM_BASES]> = Arc::new(Default::default());
    let _drives = {
        let gone = agent_gone.clone();
        cdpr_net::watch_peers_with(&session, &keys, move |role, alive| {
            if let Role::Base(id) = role
                && let Some(g) = gone.get((id as usize).wrapping_sub(1))
            {
                g.store(!alive, Ordering::SeqCst);
            }
        })
        .await?
    };
    let mut events = match &opts.events {
        Some(p) => Some(std::io::BufWriter::new(std::fs::File::create(p)?)),
        None => None,
    };
    let mut latency = Latency::default();
    let mut publish_wall: HashMap<u64, f64> = HashMap::new();
    let mut applied = [DVec2::ZERO; NUM_BASES];
    let mut applied_at = [f64::NEG_INFINITY; NUM_BASES];
    // The drives' own stops: a quiet agent's base brakes to rest when the fastest base would, as
    // the agents brake theirs (cdpr_proto::brake), so that the four still stop together.
    let mut drive_brakes = [SharedBrake::new(); NUM_BASES];
    let mut lockstep_faults = 0u64;
    let mut last_cmd_seq = [0u64; NUM_BASES];
    let wall0 = Instant::now();
    // The real-time schedule: period k0 + j ends at tick0 + (j + 1) periods.
    let (mut tick0, mut k0) = (wall0, 0u64);
    let mut sigint = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::interrupt())?;
    let mut sigterm = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
    let mut stop = false;
    let mut refused = Refused::default();

    for k in 0..periods {
        let truth = world.snapshot();
        let measured = mocap.observe(&truth);
        let seq = measured.seq;
        let now = cdpr_net::now_s();
        publish_wall.insert(seq, now);
        publish_wall.retain(|s, _| *s + 100 > seq);
        cdpr_net::put(&state_pub, &measured).await?;

        // Collect applied velocities until the period ends (real time) or all four answered
        // this state (lockstep).
        let deadline = if opts.lockstep {
            Instant::now() + Duration::from_secs_f64(opts.lockstep_timeout_s)
        } else {
            let due = tick0 + Duration::from_secs_f64((k + 1 - k0) as f64 * period);
            if Instant::now() > due + Duration::from_secs_f64(period) {
                // Behind by more than a period (this process was stopped or starved): go on in
                // real time from now, as a motion-capture system would, instead of publishing
                // the missed periods back to back.
                (tick0, k0) = (Instant::now(), k);
                tick0 + Duration::from_secs_f64(period)
            } else {
                due
            }
        };
        let mut answered = [false; NUM_BASES];
        // Lockstep: the agents applied commands computed from this state, so the coordinator's
        // telemetry of it is on its way (it is published just after the commands). The period
        // waits for it, so that what it reports (recovery, shield) is counted in the period
        // it belongs to and the last period's is not lost when the run ends.
        let mut commanded = [false; NUM_BASES];
        let mut telemetry_in = false;
        loop {
            if opts.lockstep
                && answered.iter().all(|a| *a)
                && (telemetry_in || !commanded.iter().all(|c| *c))
            {
                break;
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                break;
            }
            tokio::select! {
                r = tokio::time::timeout(left, applied_sub.recv_async()) => {
                    let Ok(Ok(s)) = r else { continue };
                    cdpr_net::log_received(&s);
                    let Ok(a) = AppliedVelocity::from_json(&s.payload().to_bytes()) else { continue };
                    let i = (a.base_id - 1) as usize;
                    applied[i] = a.v_mps;
                    applied_at[i] = cdpr_net::now_s();
                    answered[i] |= a.state_seq == seq;
                    commanded[i] |= a.state_seq == seq && a.cmd_state_seq == seq;
                    // Latency of each command's first application only (later periods may
                    // re-apply it while waiting for the next).
                    let first = a.cmd_seq > last_cmd_seq[i];
                    last_cmd_seq[i] = last_cmd_seq[i].max(a.cmd_seq);
                    if first && let Some(t0) = publish_wall.get(&a.cmd_state_seq) {
                        let e2e = (a.t_apply_s - t0) * 1e6;
                        if e2e.is_finite() && e2e > 0.0 {
                            latency.e2e_us.push(e2e);
                            latency.transport_us.push(e2e - a.compute_us);
                        }
                    }
                }
                s = obstacle_sub.recv_async() => {
                    if let Ok(s) = s {
                        cdpr_net::log_received(&s);
                        let r = take_obstacle(&mut world, &s.payload().to_bytes());
                        refused.note(r);
                    }
                }
                s = telemetry_sub.recv_async() => {
                    if let Ok(s) = &s {
                        cdpr_net::log_received(s);
                    }
                    if let Ok(s) = s
                        && let Ok(t) = cdpr_proto::msg::Telemetry::from_json(&s.payload().to_bytes())
                    {
                        telemetry_in |= t.state_seq == seq;
                        rec.ttc_infeasible_periods += (t.ttc_status == "infeasible") as u64;
                        rec.recovery_periods += t.recovery as u64;
                        rec.record_shield(&cdpr_sim::run::ShieldReport {
                            acted: t.shield == "corrected" || t.shield == "infeasible",
                            infeasible: t.shield == "infeasible",
                            correction_mps: t
                                .shield_correction_mps
                                .iter()
                                .map(|v| v.length())
                                .fold(0.0, f64::max),
                        });
                        if t.target.is_finite() {
                            target = t.target;
                        }
                    }
                }
                _ = sigint.recv() => { stop = true; break; }
                _ = sigterm.recv() => { stop = true; break; }
            }
        }
        if stop {
            break;
        }
        if opts.lockstep && !answered.iter().all(|a| *a) {
            lockstep_faults += 1;
            for i in 0..NUM_BASES {
                if !answered[i] {
                    applied[i] = DVec2::ZERO;
                }
            }
        }
        // Motor watchdog in real time: a base whose agent went quiet stops.
        let wall = cdpr_net::now_s();
        let fresh: [bool; NUM_BASES] = std::array::from_fn(|i| {
            wall - applied_at[i] < MOTOR_WATCHDOG_S && !agent_gone[i].load(Ordering::SeqCst)
        });
        let speeds = world.bases().each_ref().map(|b| b.v);
        let fastest_mps = formation_speed_mps(&speeds);
        let decel_mps2 = world.params().robot.a_max_mps2;
        let cmds: [DVec2; NUM_BASES] = std::array::from_fn(|i| {
            if opts.lockstep || fresh[i] {
                drive_brakes[i].release();
                applied[i]
            } else {
                drive_brakes[i].step(speeds[i], fastest_mps, decel_mps2, period)
            }
        });
        let rep = world.step(&cmds)?;
        rec.record(&world, &rep, target);
        if let Some(w) = &mut events {
            use std::io::Write;
            let l = world.params().robot.cable_length_m;
            let stretch_m = world
                .platform()
                .cable_sag_m(&world.anchors(), l)
                .into_iter()
                .fold(0.0, |m: f64, s| m.max(-s));
            let mp = world.platform().p;
            let e = Event {
                wall_s: wall,
                t_s: world.time_s(),
                seq,
                applied: cmds.map(|v| [v.x, v.y]),
                fresh,
                v: world.bases().each_ref().map(|b| [b.v.x, b.v.y]),
                mp: [mp.x, mp.y, mp.z],
                stretch_m,
                contact: rep
                    .collisions
                    .unwrap_or_else(|| world.collisions())
                    .any_contact(),
            };
            writeln!(w, "{}", serde_json::to_string(&e)?)?;
        }
        if (k + 1) % (1.0 / period).round() as u64 == 0 {
            eprint!(
                "\r[{} distributed] {:>5.1} / {:.1} s, {:.1} s wall, lockstep faults {}   ",
                scenario.name,
                world.time_s(),
                scenario.duration_s,
                wall0.elapsed().as_secs_f64(),
                lockstep_faults
            );
        }
    }
    eprintln!();
    let summary = rec.summary(&world, &scenario.name, "distributed", &opts.controller);
    let json = serde_json::to_string_pretty(&summary)?;
    if let Some(p) = &opts.summary {
        std::fs::write(p, &json)?;
    }
    if let Some(p) = &opts.trace {
        std::fs::write(p, serde_json::to_string(rec.trace().unwrap_or(&[]))?)?;
    }
    let lat_path = opts
        .summary
        .as_ref()
        .map(|p| p.with_extension("latency.json"));
    if let Some(p) = lat_path {
        std::fs::write(p, serde_json::to_string(&latency)?)?;
    }
    println!("{json}");
    drop(_token);
    cdpr_net::close(session, "sim").await;
    Ok(())
}
