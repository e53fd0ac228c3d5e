//! The closed loop of sim and coordinator in one process, at the control period, as fast as the
//! machine allows: what `cdpr run --in-process` runs, and what tests drive.

use cdpr_proto::scenario::Scenario;
use cdpr_sim::SimError;
use cdpr_sim::run::{Control, Progress, Recorder, Summary, run_scenario};
use serde::{Deserialize, Serialize};

use crate::avoidance::{Apf, ApfConfig, AvoidanceController};
use crate::target::{TargetConfig, TargetTracker};
use crate::ttc::{Ttc, TtcConfig, TtcStatus};
use crate::{Coordinator, CycleOutput};

/// Which controllers move the bases.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ControllerKind {
    /// The tracking controller alone (no obstacle avoidance, no target reset).
    Ttc,
    /// The TTC fused with the artificial-potential-field avoidance baseline.
    Apf,
}

impl Coordinator {
    /// The coordinator for a scenario: its parameters, its trajectory, the chosen controllers.
    pub fn for_scenario(scenario: &Scenario, kind: ControllerKind) -> Self {
        let p = &scenario.params;
        let ttc = Ttc::new(&p.ttc, &p.robot, TtcConfig::default());
        let target = TargetTracker::new(
            scenario.path(),
            scenario.trajectory.speed_mps,
            TargetConfig::default(),
        );
        let avoidance: Option<Box<dyn AvoidanceController>> = match kind {
            ControllerKind::Ttc => None,
            ControllerKind::Apf => Some(Box::new(Apf::new(ApfConfig::default(), &p.robot))),
        };
        Coordinator::new(p, ttc, target, avoidance)
    }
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
    let mut coord = Coordinator::for_scenario(scenario, kind);
    let name = coord.controller_name().to_string();
    let mut cycles = Vec::new();
    let (world, recorder) = run_scenario(
        scenario,
        |measured, _t| {
            let out = coord.cycle(measured);
            cycles.push(out);
            Control {
                commands: out.commands,
                target: out.target.p,
                ttc_infeasible: out.ttc.status == TtcStatus::Infeasible,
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
