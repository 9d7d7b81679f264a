//! The enums of the interface: strategies, loop states, error sources and trial states. Their
//! schemas are components of the OpenAPI document; `Strategy`'s is narrowed to the strategies
//! of the server's rig when the document is served ([`crate::edge::openapi::document`]).

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

/// A control strategy (the document lists those of this server's rig).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub enum Strategy {
    /// PD on the motor encoders.
    #[serde(rename = "single")]
    Single,
    /// An outer loop on the link-side sensors.
    #[serde(rename = "dual")]
    Dual,
    /// MaPaMan-I: task-space PI, through IK, then the dual loop.
    #[serde(rename = "double-dual")]
    DoubleDual,
}

impl From<controller::rig::Strategy> for Strategy {
    fn from(s: controller::rig::Strategy) -> Self {
        match s {
            controller::rig::Strategy::Single => Strategy::Single,
            controller::rig::Strategy::Dual => Strategy::Dual,
            controller::rig::Strategy::DoubleDual => Strategy::DoubleDual,
        }
    }
}

impl Strategy {
    /// The wire name (`single`, `dual`, `double-dual`): the controller's.
    pub fn name(self) -> &'static str {
        controller::rig::Strategy::from(self).name()
    }
}

impl From<Strategy> for controller::rig::Strategy {
    fn from(s: Strategy) -> Self {
        match s {
            Strategy::Single => controller::rig::Strategy::Single,
            Strategy::Dual => controller::rig::Strategy::Dual,
            Strategy::DoubleDual => controller::rig::Strategy::DoubleDual,
        }
    }
}

/// The strategies of a rig, as wire names.
pub fn strategies(kind: controller::rig::RigKind) -> Vec<Strategy> {
    kind.strategies().iter().map(|&s| s.into()).collect()
}

/// The state of the control loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum State {
    /// No run: the drive disabled (brake applied) until a run enables it, or holding where a run
    /// ended.
    Idle,
    /// Following a trajectory (or the approach move to its start).
    Running,
    /// A run is paused: decelerated to standstill on its path.
    Paused,
    /// A fault tripped: the drive's quick stop, then torque off; latched until reset.
    Fault,
    /// Emergency stop: the drive's quick stop, then torque off; latched until reset.
    Estop,
}

impl From<controller::live::State> for State {
    fn from(s: controller::live::State) -> Self {
        match s {
            controller::live::State::Idle => State::Idle,
            controller::live::State::Running => State::Running,
            controller::live::State::Paused => State::Paused,
            controller::live::State::Fault => State::Fault,
            controller::live::State::Estop => State::Estop,
        }
    }
}

/// An error source: what the desired pose is compared with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Source {
    /// FK of the link-side encoders (MaPaMan-I rocker + strut).
    Computed,
    /// The end-effector IMU (MaPaMan-I).
    Imu,
    /// The digitiser tablet (3-RRR).
    Tablet,
    /// The simulated plant's true pose.
    Truth,
}

impl From<controller::trial::Source> for Source {
    fn from(s: controller::trial::Source) -> Self {
        match s {
            controller::trial::Source::Computed => Source::Computed,
            controller::trial::Source::Imu => Source::Imu,
            controller::trial::Source::Tablet => Source::Tablet,
            controller::trial::Source::Truth => Source::Truth,
        }
    }
}

/// Where a trial is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum TrialState {
    /// Waiting in the queue.
    Queued,
    /// Running.
    Running,
    /// Finished; its result is stored.
    Done,
    /// Ended with an error (its sentence is the trial's `error`).
    Failed,
    /// The server stopped under it.
    Aborted,
    /// Cancelled by a client.
    Cancelled,
}

impl TrialState {
    /// Every trial state.
    pub const ALL: [TrialState; 6] = [
        TrialState::Queued,
        TrialState::Running,
        TrialState::Done,
        TrialState::Failed,
        TrialState::Aborted,
        TrialState::Cancelled,
    ];

    /// The wire name (`queued`, `running`, ...), as the store records it too.
    pub fn name(self) -> &'static str {
        match self {
            TrialState::Queued => "queued",
            TrialState::Running => "running",
            TrialState::Done => "done",
            TrialState::Failed => "failed",
            TrialState::Aborted => "aborted",
            TrialState::Cancelled => "cancelled",
        }
    }

    /// The state of a wire name.
    pub fn from_name(name: &str) -> Option<TrialState> {
        TrialState::ALL.into_iter().find(|s| s.name() == name)
    }

    /// Whether the trial has ended (done, failed, aborted or cancelled).
    pub fn finished(self) -> bool {
        !matches!(self, TrialState::Queued | TrialState::Running)
    }
}

impl std::fmt::Display for TrialState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wire_names_are_the_controllers_names() {
        for kind in controller::rig::RigKind::ALL {
            for &s in kind.strategies() {
                let w = serde_json::to_value(Strategy::from(s)).unwrap();
                assert_eq!(w, s.name());
            }
        }
        use controller::live::State as L;
        for s in [L::Idle, L::Running, L::Paused, L::Fault, L::Estop] {
            assert_eq!(serde_json::to_value(State::from(s)).unwrap(), s.name());
        }
        for t in TrialState::ALL {
            assert_eq!(serde_json::to_value(t).unwrap(), t.name());
            assert_eq!(TrialState::from_name(t.name()), Some(t));
        }
        for t in crate::doc::wire::tunes::TuneState::ALL {
            assert_eq!(serde_json::to_value(t).unwrap(), t.name());
            assert_eq!(
                crate::doc::wire::tunes::TuneState::from_name(t.name()),
                Some(t)
            );
        }
        use controller::trial::Source as S;
        for s in [S::Computed, S::Imu, S::Tablet, S::Truth] {
            assert_eq!(serde_json::to_value(Source::from(s)).unwrap(), s.name());
        }
    }
}
