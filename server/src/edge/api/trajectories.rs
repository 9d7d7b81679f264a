//! `/api/trajectories`: the built-in and uploaded trajectories listed, read with a preview,
//! uploaded (JSON or CSV) and deleted, over the catalogue (`service::catalog`) and the uploads.

use crate::doc::wire::people::Role;
use crate::doc::wire::{TrajectoryDoc, TrajectoryList, TrajectorySummary};
use crate::error::{ApiError, Path, Query};
use crate::guard::limits::Asker;
use crate::service::catalog::{
    add_trajectory, builtins, resolve_for, trajectory_doc, upload_spec, TrajectoryRef,
};
use crate::service::people::Caller;
use crate::service::state::AppState;
use axum::body::Bytes;
use axum::extract::State;
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use serde::Deserialize;
use utoipa::ToSchema;

type ApiResult<T> = Result<T, ApiError>;

/// Whose build a preview is: an operator's, or a watcher's (viewers and anonymous clients
/// build in their own queue, rate-limited per address).
fn asker(caller: Option<axum::Extension<Caller>>) -> Asker {
    match caller {
        Some(axum::Extension(c)) if c.role() >= Some(Role::Operator) => Asker::Operator,
        Some(axum::Extension(c)) => Asker::Watcher(c.from),
        None => Asker::Watcher(None),
    }
}

#[utoipa::path(get, path = "/api/trajectories", responses((status = 200, description = "Built-in and uploaded trajectories", body = TrajectoryList)))]
/// Built-in and uploaded trajectories.
pub async fn list_trajectories(State(s): State<AppState>) -> ApiResult<axum::Json<TrajectoryList>> {
    // The built-in trajectories are a fixed few, cached after their first build: listing them
    // is no viewer's build to limit.
    let mut v = Vec::new();
    for (name, desc) in builtins(&s) {
        let (_, plan, _) =
            resolve_for(&s, &TrajectoryRef::Name(name.clone()), Asker::Operator).await?;
        v.push(TrajectorySummary {
            name,
            builtin: true,
            duration_s: plan.traj.duration(),
            description: Some(desc),
            source: None,
        });
    }
    for (name, u) in s.uploads.all() {
        v.push(TrajectorySummary {
            name,
            builtin: false,
            duration_s: u.plan.traj.duration(),
            description: None,
            source: Some(u.source),
        });
    }
    Ok(axum::Json(TrajectoryList { trajectories: v }))
}

#[utoipa::path(get, path = "/api/trajectories/{name}", params(("name" = String, Path, description = "A trajectory name or spec")),
    responses((status = 200, description = "The trajectory with a preview", body = TrajectoryDoc),
              (status = 404, description = "No such trajectory"),
              (status = 422, description = "A spec that is invalid or unreachable")))]
/// One trajectory, with a preview.
pub async fn get_trajectory(
    State(s): State<AppState>,
    caller: Option<axum::Extension<Caller>>,
    Path(name): Path<String>,
) -> ApiResult<axum::Json<TrajectoryDoc>> {
    let upload = s.uploads.get(&name);
    let builtin = upload.is_none();
    let source = upload.map_or("spec", |u| u.source);
    let builtin_name = builtins(&s).iter().any(|(n, _)| *n == name);
    let asker = if builtin_name {
        Asker::Operator
    } else {
        asker(caller)
    };
    let (_, plan, _) = resolve_for(&s, &TrajectoryRef::Name(name.clone()), asker).await?;
    Ok(axum::Json(trajectory_doc(
        &s, &name, &plan, builtin, source,
    )))
}

/// `POST /api/trajectories` as JSON: a name and either a spec or CSV text.
#[derive(Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PostTrajectory {
    /// Name: letters, digits, `_` and `-`, at most 64.
    pub name: String,
    /// A spec as text (`sine:axis=roll_deg,amplitude=5`) or as key/values (`{"kind": "sine",
    /// "axis": "roll_deg", "amplitude": 5}`).
    pub spec: Option<TrajectoryRef>,
    /// CSV text: `t_s` then the rig's task coordinates (degrees, millimetres).
    pub csv: Option<String>,
}

/// `?name=` for a CSV upload with `Content-Type: text/csv`.
#[derive(Deserialize)]
pub struct NameQuery {
    name: Option<String>,
}

#[utoipa::path(post, path = "/api/trajectories", request_body(content = PostTrajectory, description = "JSON with a name and a spec or CSV text; or text/csv with ?name="),
    responses((status = 201, description = "Stored; the trajectory with a preview", body = TrajectoryDoc),
              (status = 409, description = "The name is a built-in (`builtin`), or the uploads are at their limit (`too_many_uploads`, `uploads_full`)"),
              (status = 422, description = "Invalid, or unreachable: the error names the time and axis")))]
/// Uploads a trajectory (checked against the workspace first).
pub async fn post_trajectory(
    State(s): State<AppState>,
    Query(q): Query<NameQuery>,
    headers: HeaderMap,
    body: Result<Bytes, axum::extract::rejection::BytesRejection>,
) -> ApiResult<Response> {
    let body = body.map_err(|e| {
        if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
            ApiError::new(
                StatusCode::PAYLOAD_TOO_LARGE,
                "body_too_large",
                "the body is larger than the server's limit",
            )
        } else {
            ApiError::bad_request(format!("cannot read the body: {}", e.body_text()))
        }
    })?;
    let ct = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("");
    let doc = if ct.starts_with("text/csv") {
        let name = q.name.ok_or_else(|| {
            ApiError::invalid("invalid_name", "give the trajectory's name as ?name=")
        })?;
        let text = String::from_utf8(body.to_vec())
            .map_err(|_| ApiError::bad_request("the CSV is not UTF-8 text"))?;
        let st = s.clone();
        s.builds
            .run(move || add_trajectory(&st, &name, None, Some(&text)))
            .await?
    } else if ct.starts_with("application/json") {
        let b: PostTrajectory = serde_json::from_slice(&body).map_err(|e| {
            if e.is_syntax() || e.is_eof() {
                ApiError::bad_request(format!("the body is not valid JSON: {e}"))
            } else {
                ApiError::invalid("invalid_body", format!("the body does not fit: {e}"))
            }
        })?;
        let spec = b.spec.as_ref().map(upload_spec).transpose()?;
        let st = s.clone();
        s.builds
            .run(move || add_trajectory(&st, &b.name, spec, b.csv.as_deref()))
            .await?
    } else {
        return Err(ApiError::new(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "unsupported_media_type",
            "send application/json or text/csv",
        ));
    };
    Ok((StatusCode::CREATED, axum::Json(doc)).into_response())
}

#[utoipa::path(delete, path = "/api/trajectories/{name}", params(("name" = String, Path, description = "An uploaded trajectory's name")),
    responses((status = 204, description = "Deleted"), (status = 404, description = "No such upload"), (status = 409, description = "A built-in (`builtin`)")))]
/// Deletes an uploaded trajectory.
pub async fn delete_trajectory(
    State(s): State<AppState>,
    Path(name): Path<String>,
) -> ApiResult<StatusCode> {
    if !s.uploads.contains(&name) {
        if builtins(&s).iter().any(|(n, _)| *n == name) {
            return Err(ApiError::conflict(
                "builtin",
                format!("`{name}` is built in and cannot be deleted"),
            ));
        }
        return Err(ApiError::not_found(format!(
            "no uploaded trajectory `{name}`"
        )));
    }
    let (rig, n) = (s.kind().name(), name.clone());
    s.store
        .call(move |st| st.delete_trajectory(rig, &n))
        .await?;
    s.uploads.remove(&name);
    Ok(StatusCode::NO_CONTENT)
}
