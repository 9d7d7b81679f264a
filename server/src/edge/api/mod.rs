//! REST handlers under `/api`, one file per resource. Every request is validated at this
//! edge; a refused request changes nothing. The documents they answer with are
//! [`crate::doc::wire`] types.

use crate::error::ApiError;
use crate::service::state::AppState;

pub(crate) type ApiResult<T> = Result<T, ApiError>;

pub mod faults;
pub mod gains;
pub mod guard;
pub mod identify;
pub mod people;
pub mod plots;
pub mod recordings;
pub mod run;
pub mod runs;
pub mod samples;
pub mod status;
pub mod trajectories;
pub mod trials;
pub mod tunes;
pub use gains::*;
pub use identify::*;
pub use plots::*;
pub use recordings::*;
pub use run::*;
pub use samples::*;
pub use status::*;
pub use trials::*;
pub use tunes::*;

/// The status now, or 503 before the control thread's first report.
pub(crate) fn status_now(s: &AppState) -> ApiResult<crate::doc::wire::Status> {
    status_at(s, None)
}

/// [`status_now`] for a request that named `host`.
pub(crate) fn status_at(s: &AppState, host: Option<&str>) -> ApiResult<crate::doc::wire::Status> {
    s.status_for(host).ok_or_else(|| {
        ApiError::new(
            axum::http::StatusCode::SERVICE_UNAVAILABLE,
            "not_reported",
            "the control thread has not reported its status yet; try again",
        )
    })
}

/// 409 while a trial runs on the rig: it has taken the rig's strategy and gains.
pub(crate) fn rig_free(s: &AppState) -> ApiResult<()> {
    if s.console.held_by_trial() {
        return Err(ApiError::conflict(
            "rig_busy",
            "a trial is running on the rig; its strategy and gains are the trial's until it ends",
        ));
    }
    Ok(())
}

/// The gains a fresh console starts with.
pub fn default_gains(kind: controller::rig::RigKind) -> controller::strategy::GainSet {
    controller::strategy::GainSet::defaults(kind)
}
