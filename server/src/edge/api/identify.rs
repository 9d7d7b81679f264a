//! `GET /api/identify/backlash`: the backlash of each joint, from motor-side against link-side
//! encoders (`controller::backlash`), for the last live run or a stored trial.

use super::ApiResult;
use crate::doc::wire::BacklashReport;
use crate::error::{ApiError, Query};
use crate::service::state::AppState;
use axum::extract::State;
use axum::Json;
use serde::Deserialize;

/// `GET /api/identify/backlash?trial=ID`.
#[derive(Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
pub struct BacklashQuery {
    /// A stored trial (every committed repeat of every strategy); without it, the last live
    /// run (or the one running now).
    pub trial: Option<i64>,
}

#[utoipa::path(get, path = "/api/identify/backlash", params(BacklashQuery),
    responses((status = 200, description = "Per joint: backlash and its uncertainty (degrees), the measured lost motion, the flank-changing reversals used; `null` values where a joint's load never reversed", body = BacklashReport),
              (status = 404, description = "No live run since the server started, or no such trial", body = Object),
              (status = 409, description = "`no_link_encoders`: the rig has no link-side joint encoders (3-RRR)", body = Object)))]
/// The backlash of each joint, estimated from the encoders' hysteresis at reversals.
pub async fn identify_backlash(
    State(s): State<AppState>,
    Query(q): Query<BacklashQuery>,
) -> ApiResult<Json<BacklashReport>> {
    let kind = s.kind();
    if let Some(why) = crate::service::backlash::unsupported(kind) {
        return Err(ApiError::conflict("no_link_encoders", why));
    }
    match q.trial {
        None => s.backlash.report().map(Json).ok_or_else(|| {
            ApiError::not_found(
                "no live run since the server started: start one (POST /api/run), then ask again",
            )
        }),
        Some(id) => {
            // A stored series that cannot be read is the server's failure: 500.
            let r = s
                .store
                .call(move |st| crate::service::backlash::of_trial(st, kind, id))
                .await
                .map_err(|e| ApiError::internal(e.to_string()))?;
            r.map(Json)
                .ok_or_else(|| ApiError::not_found(format!("no trial {id}")))
        }
    }
}
