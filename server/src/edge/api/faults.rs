//! Safety over REST: fault injection into the in-process simulated plant (`/api/faults`) and
//! the guard that answers 503 `control_down` to every mutation once the control thread is dead.

use crate::error::{ApiError, Json};

type ApiResult<T> = Result<T, ApiError>;
use crate::doc::wire::{FaultListing, InjectedFault};
use crate::service::catalog::{params_as_text, NotText};
use crate::service::faults::NotAdded;
use crate::service::state::AppState;
use axum::extract::{Request, State};
use axum::http::{Method, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use controller::live::inject::{InjectSpec, MAX_INJECTED};
use controller::live::Command;
use serde_json::{Map, Value};

/// Every mutating request gets 503 `control_down` while the control thread is not alive: the
/// rig was told to hold when it stopped, and nothing would act on the request.
pub async fn control_alive(State(s): State<AppState>, req: Request, next: Next) -> Response {
    let mutating = !matches!(*req.method(), Method::GET | Method::HEAD | Method::OPTIONS);
    if mutating && !s.live.alive() {
        return ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "control_down",
            "the control thread has stopped; the rig was told to hold. Restart the console.",
        )
        .into_response();
    }
    next.run(req).await
}

/// `POST /api/faults` body: `{"fault": KIND, "sensor": ..., "joint": 1..3, "at_s": T,
/// "duration_s": D, ...kind parameters}`.
#[derive(serde::Deserialize, utoipa::ToSchema)]
#[schema(example = json!({"fault": "stuck", "sensor": "rocker", "joint": 1, "at_s": 0.5, "duration_s": 1.0}))]
pub struct PostFault(pub Map<String, Value>);

fn listing(s: &AppState) -> FaultListing {
    let now = s.live.status().map_or(0.0, |st| st.rig_time_s);
    FaultListing {
        rig_time_s: now,
        faults: s.injected.in_force(now),
    }
}

#[utoipa::path(get, path = "/api/faults", responses((status = 200, description = "The injected faults still in force, with their rig times", body = FaultListing)))]
/// The injected faults.
pub async fn list_faults(State(s): State<AppState>) -> axum::Json<FaultListing> {
    axum::Json(listing(&s))
}

#[utoipa::path(post, path = "/api/faults", request_body = PostFault,
    responses((status = 201, description = "Injected; the listing", body = FaultListing),
              (status = 409, description = "Not the in-process simulated plant (`not_simulated`), or too many faults at once (`too_many_faults`)"),
              (status = 422, description = "An unknown kind, sensor or parameter, or a value out of range (`invalid_fault`)")))]
/// Injects a sensor fault into the in-process simulated plant (times in rig seconds from now).
pub async fn post_fault(
    State(s): State<AppState>,
    Json(PostFault(body)): Json<PostFault>,
) -> ApiResult<Response> {
    if s.live.plant() != "sim" {
        return Err(ApiError::conflict(
            "not_simulated",
            "faults are injected over REST into the in-process simulated plant only; for a rig \
             over UDP use `labconsole emulate --inject`",
        ));
    }
    let kind = body
        .get("fault")
        .and_then(Value::as_str)
        .ok_or_else(|| ApiError::invalid("invalid_fault", "\"fault\" must name the kind"))?
        .to_string();
    let pairs = params_as_text(&body, "fault").map_err(|NotText(k)| {
        ApiError::invalid("invalid_fault", format!("{k} must be a number or a string"))
    })?;
    let refs: Vec<(&str, &str)> = pairs
        .iter()
        .map(|(k, v)| (k.as_str(), v.as_str()))
        .collect();
    let spec =
        InjectSpec::from_pairs(&kind, &refs).map_err(|e| ApiError::invalid("invalid_fault", e))?;
    spec.check_rig(s.kind())
        .map_err(|e| ApiError::invalid("invalid_fault", e))?;
    if spec.kind.is_link() {
        return Err(ApiError::invalid(
            "invalid_fault",
            format!(
                "{} is a link fault; the in-process plant has no link (use `labconsole emulate \
                 --inject`)",
                spec.kind.name()
            ),
        ));
    }
    let now = s.live.status().map_or(0.0, |st| st.rig_time_s);
    let from = now + spec.at_s;
    let mut request = body.clone();
    request.remove("from_rig_s");
    request.remove("until_rig_s");
    let fault = InjectedFault {
        request,
        from_rig_s: from,
        until_rig_s: spec.duration_s.map(|d| from + d),
    };
    s.injected
        .add(now, MAX_INJECTED, fault, || {
            s.live.send(Command::Inject(spec))
        })
        .map_err(|e| match e {
            NotAdded::Full => ApiError::conflict(
                "too_many_faults",
                format!("at most {MAX_INJECTED} faults at once; DELETE /api/faults clears them"),
            ),
            NotAdded::Send(_) => {
                ApiError::busy("the control thread's command queue is full; try again")
            }
        })?;
    Ok((StatusCode::CREATED, axum::Json(listing(&s))).into_response())
}

#[utoipa::path(delete, path = "/api/faults", responses((status = 200, description = "Every injected fault cleared; the (empty) listing", body = FaultListing)))]
/// Clears every injected fault.
pub async fn clear_faults(State(s): State<AppState>) -> ApiResult<axum::Json<FaultListing>> {
    s.live
        .send(Command::ClearInjected)
        .map_err(|_| ApiError::busy("the control thread's command queue is full; try again"))?;
    s.injected.clear();
    Ok(axum::Json(listing(&s)))
}
