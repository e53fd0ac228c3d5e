//! The closed loop of simulator, coordinator and base agents in one process, at the control
//! period, as fast as the machine allows: what `cdpr run --in-process` runs, what the training's
//! deployment episodes and `cdpr eval --in-coordinator` run, and what the tests drive.
//!
//! The commands pass through four in-process base agents ([`cdpr_base_agent::AgentCore`], on the
//! simulator's clock) exactly as they do in a distributed lockstep run, so that the two modes
//! give the same trajectory.

use cdpr_proto::scenario::Scenario;
use cdpr_sim::SimError;
use cdpr_sim::run::{Control, Progress, Recorder, ShieldReport, Summary, run_scenario};

use cdpr_base_agent::{AgentConfig, AgentCore};
use cdpr_proto::NUM_BASES;
use cdpr_proto::brake::formation_speed_mps;
use cdpr_proto::keys::Role;
use cdpr_proto::msg::{BaseCommand, BaseStatus, SCHEMA_VERSION, StateSnapshot};

use cdpr_coordinator::avoidance::AvoidanceController;
use cdpr_coordinator::shield::ShieldStatus;
use cdpr_coordinator::ttc::TtcStatus;
use cdpr_coordinator::{ControllerKind, Coordinator, CycleOutput};

/// How long a command stays valid, in control periods (the coordinator node uses the same).
pub const COMMAND_VALIDITY_PERIODS: f64 = 2.0;

/// The agents' limits for a scenario: its robot's speed and acceleration.
pub fn agent_config(scenario: &Scenario) -> AgentConfig {
    let r = &scenario.params.robot;
    AgentConfig {
        v_max_mps: r.v_max_mps,
        a_max_mps2: r.a_max_mps2,
        stop_decel_mps2: r.a_max_mps2,
        ..AgentConfig::default()
    }
}

/// The avoidance controller of a classical kind for a scenario (`None` for the TTC alone).
pub fn avoidance(
    kind: ControllerKind,
    scenario: &Scenario,
) -> Option<Box<dyn AvoidanceController>> {
    cdpr_teacher::classical_avoidance(kind, &scenario.params.robot)
}

/// The coordinator for a scenario: its parameters, its trajectory, the chosen controllers.
pub fn coordinator_for(scenario: &Scenario, kind: ControllerKind) -> Coordinator {
    Coordinator::for_scenario_with(scenario, avoidance(kind, scenario))
}

/// What an in-process run produced.
pub struct InProcessRun {
    /// The summary (mode `in-process`).
    pub summary: Summary,
    /// The recorder, with the trace if one was kept.
    pub recorder: Recorder,
    /// Every period's coordinator output.
    pub cycles: Vec<CycleOutput>,
}

/// Runs a scenario with sim and coordinator in this process.
pub fn run(
    scenario: &Scenario,
    kind: ControllerKind,
    keep_trace: bool,
    progress: impl FnMut(&Progress),
) -> Result<InProcessRun, SimError> {
    run_with(scenario, avoidance(kind, scenario), keep_trace, progress)
}

/// Runs a scenario with sim and coordinator in this process, with any avoidance controller
/// and the safety shield on.
pub fn run_with(
    scenario: &Scenario,
    avoidance: Option<Box<dyn AvoidanceController>>,
    keep_trace: bool,
    progress: impl FnMut(&Progress),
) -> Result<InProcessRun, SimError> {
    run_with_shield(scenario, avoidance, true, keep_trace, progress)
}

/// What an in-process run shows an observer each period: what a distributed run would have
/// published (the recorder's input).
pub struct Period<'a> {
    /// The measured state the coordinator answered.
    pub state: &'a StateSnapshot,
    /// What the coordinator computed.
    pub out: &'a CycleOutput,
    /// The four commands, as the agents received them.
    pub commands: &'a [BaseCommand; NUM_BASES],
    /// The agents' status, every [`STATUS_EVERY`] periods (as the agents publish it).
    pub statuses: Option<[BaseStatus; NUM_BASES]>,
}

/// An agent publishes its status every this many ticks while running (`cdpr-base-agent`).
pub const STATUS_EVERY: u64 = 5;

/// Runs a scenario with sim and coordinator in this process, with any avoidance controller,
/// the safety shield on or off.
pub fn run_with_shield(
    scenario: &Scenario,
    avoidance: Option<Box<dyn AvoidanceController>>,
    shield: bool,
    keep_trace: bool,
    progress: impl FnMut(&Progress),
) -> Result<InProcessRun, SimError> {
    run_observed(scenario, avoidance, shield, keep_trace, progress, |_| {})
}

/// [`run_with_shield`], showing `observe` every period.
pub fn run_observed(
    scenario: &Scenario,
    avoidance: Option<Box<dyn AvoidanceController>>,
    shield: bool,
    keep_trace: bool,
    progress: impl FnMut(&Progress),
    mut observe: impl FnMut(&Period),
) -> Result<InProcessRun, SimError> {
    let mut coord = Coordinator::for_scenario_with(scenario, avoidance).with_shield(shield);
    let name = coord.controller_name().to_string();
    let mut cycles = Vec::new();
    let period = scenario.params.sim.control_period_s;
    let mut agents: Vec<AgentCore> = (1..=NUM_BASES as u8)
        .map(|id| {
            let mut a = AgentCore::new(id, agent_config(scenario), Role::all());
            for r in Role::all() {
                a.on_peer(r, true);
            }
            a
        })
        .collect();
    let mut seq = 0;
    let (world, recorder) = run_scenario(
        scenario,
        |measured, _t| {
            let out = coord.cycle(measured);
            cycles.push(out);
            seq += 1;
            let t = measured.t_s;
            let mut sent = [None; NUM_BASES];
            let formation_speed_mps = formation_speed_mps(&out.commands);
            let commands = std::array::from_fn(|i| {
                let a = &mut agents[i];
                a.on_state();
                let cmd = BaseCommand {
                    schema: SCHEMA_VERSION,
                    base_id: i as u8 + 1,
                    seq,
                    stamp_s: t,
                    valid_until_s: t + COMMAND_VALIDITY_PERIODS * period,
                    v_mps: out.commands[i],
                    state_seq: measured.seq,
                    compute_us: out.cycle_us,
                    formation_speed_mps,
                };
                // The coordinator's commands are always valid; a refusal would be a bug, and
                // the agent then holds its last command (or stops), as it would on the robot.
                let _ = a.on_command(cmd, t);
                sent[i] = Some(cmd);
                a.tick(t, period)
            });
            let statuses =
                (seq % STATUS_EVERY == 0).then(|| std::array::from_fn(|i| agents[i].status(t)));
            observe(&Period {
                state: measured,
                out: &out,
                commands: &sent.map(|c| c.expect("every base got its command")),
                statuses,
            });
            Control {
                commands,
                target: out.target.p,
                ttc_infeasible: out.ttc.status == TtcStatus::Infeasible,
                shield: ShieldReport {
                    acted: out.shield.status.acted(),
                    infeasible: out.shield.status == ShieldStatus::Infeasible,
                    correction_mps: out.shield.max_correction_mps,
                },
                recovering: out.recovering,
                escaping: out.escaping,
            }
        },
        keep_trace,
        progress,
    )?;
    let summary = recorder.summary(&world, &scenario.name, "in-process", &name);
    Ok(InProcessRun {
        summary,
        recorder,
        cycles,
    })
}
