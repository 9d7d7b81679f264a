//! The OpenAPI 3.1 document of every REST route (`GET /api/openapi.json`): the paths and their
//! typed responses ([`crate::doc::wire`]), the error component on every 4xx and 5xx, the bearer
//! scheme on every mutation that needs the token, and the strategy enum of this server's rig.

use crate::edge::api;
use utoipa::openapi::path::Operation;
use utoipa::OpenApi;

/// The document as derived from the handlers; [`document`] is what a server serves.
#[derive(OpenApi)]
#[openapi(
    info(
        title = "labconsole",
        description = "Lab console for real-time robot control experiments. Units: degrees, millimetres, seconds. Errors: {\"error\": {\"code\": \"snake_case\", \"message\": \"sentence\"}} (ErrorBody) with a 4xx for the client's fault; a refused request changes nothing. Mutating requests need `Authorization: Bearer TOKEN` (the scheme in any case) when the server has an operator token, except POST /api/estop. The WebSocket /ws and /metrics are described in docs/API.md; the frames are the `Frame` schema."
    ),
    paths(
        api::health,
        api::auth,
        api::status,
        api::rig,
        api::get_gains,
        api::put_gains,
        api::get_strategy,
        api::put_strategy,
        api::trajectories::list_trajectories,
        api::trajectories::get_trajectory,
        api::trajectories::post_trajectory,
        api::trajectories::delete_trajectory,
        api::post_run,
        api::run_stop,
        api::run_pause,
        api::run_resume,
        api::estop,
        api::reset,
        crate::edge::api::faults::list_faults,
        crate::edge::api::faults::post_fault,
        crate::edge::api::faults::clear_faults,
        api::post_trial,
        api::list_trials,
        api::get_trial,
        api::delete_trial,
        api::cancel_trial,
        api::samples_csv,
        api::samples_parquet,
        api::samples_json,
        api::trial_recording,
        api::list_recordings,
        api::identify_backlash,
        api::run_recording,
        api::delete_recording,
        api::plot_svg,
        api::plot_png,
        api::post_tune,
        api::list_tunes,
        api::get_tune,
        api::delete_tune,
        api::runs::list_runs,
        api::runs::get_run,
        api::identify::post_frequency,
        api::identify::get_frequency,
        api::identify::cancel_frequency,
        api::identify::frequency_parquet,
        api::runs::run_samples_csv,
        api::runs::run_samples_parquet,
        api::runs::run_plot_svg,
        api::runs::run_plot_png,
        api::people::get_session,
        api::people::sign_in,
        api::people::sign_out,
        api::people::get_lease,
        api::people::ask_lease,
        api::people::leave_lease,
        api::people::hand_off,
        api::people::force_lease,
        api::people::audit,
        api::people::audit_csv,
        api::people::audit_jsonl,
        openapi_json
    ),
    components(schemas(
        api::PutGains,
        api::PutStrategy,
        api::trajectories::PostTrajectory,
        api::PostRun,
        api::PostTrial,
        api::PostTune,
        crate::edge::api::faults::PostFault,
        crate::error::ErrorBody,
        crate::error::ErrorDetail,
        crate::doc::wire::Frame,
        crate::doc::wire::Source,
        crate::doc::wire::TrialState,
        crate::doc::wire::trials::StepDoc,
        crate::doc::wire::people::SignIn,
        crate::doc::wire::people::LeaseAsk,
        crate::doc::wire::people::HandOff,
        crate::doc::wire::people::Force
    )),
    modifiers(&ErrorResponses, &Bearer)
)]
pub struct ApiDoc;

/// The document this server serves: [`ApiDoc`] with the `Strategy` enum narrowed to the
/// strategies of its rig.
pub fn document(kind: controller::rig::RigKind) -> utoipa::openapi::OpenApi {
    use utoipa::openapi::schema::{ObjectBuilder, Type};
    let mut doc = ApiDoc::openapi();
    let names: Vec<&str> = kind.strategies().iter().map(|s| s.name()).collect();
    if let Some(c) = doc.components.as_mut() {
        let strategy = ObjectBuilder::new()
            .schema_type(Type::String)
            .enum_values(Some(names))
            .description(Some(format!(
                "A control strategy of this server's rig ({}), simplest first",
                kind.name()
            )));
        c.schemas.insert("Strategy".into(), strategy.into());
    }
    doc
}

/// The operations of a path item, with whether each changes something.
fn operations(item: &mut utoipa::openapi::PathItem) -> [(Option<&mut Operation>, bool); 4] {
    [
        (item.get.as_mut(), false),
        (item.put.as_mut(), true),
        (item.post.as_mut(), true),
        (item.delete.as_mut(), true),
    ]
}

/// The error responses each operation can give, all in the one error shape (`ErrorBody`,
/// which also replaces whatever body an operation's own 4xx/5xx declared):
/// every request: 400 (no Host, a malformed body or parameter), 403 (a foreign browser origin),
/// 421 (a foreign Host), 503 (the server's own state: its connection limit, no font, a dead
/// control thread for mutations); a path with a parameter, or a run or trial naming a
/// trajectory: 404; a mutation: 401 and 429 (the rate limit, a full queue: `busy`), except the
/// e-stop, which anyone may send unlimited; a body: 413, 415, 422; the routes over the store
/// and the build pool: 429 (`busy`: builds and figures queue there) and 500.
struct ErrorResponses;

impl utoipa::Modify for ErrorResponses {
    fn modify(&self, doc: &mut utoipa::openapi::OpenApi) {
        use utoipa::openapi::{ContentBuilder, Ref, RefOr, ResponseBuilder};
        let content = || {
            ContentBuilder::new()
                .schema(Some(Ref::from_schema_name("ErrorBody")))
                .build()
        };
        for (path, item) in doc.paths.paths.iter_mut() {
            let estop = path == "/api/estop";
            let stored = path.starts_with("/api/trials") || path.starts_with("/api/trajectories");
            for (op, mutating) in operations(item) {
                let Some(op) = op else { continue };
                let mut codes = vec![
                    (
                        "400",
                        "A malformed request (no Host, a body or parameter that does not parse)",
                    ),
                    ("403", "A browser origin that may not use the console"),
                    (
                        "421",
                        "The Host is not one of the server's names (DNS rebinding)",
                    ),
                    (
                        "503",
                        if mutating {
                            "A limit of the server is reached (connections), or the control thread has stopped (`control_down`); try again"
                        } else {
                            "A limit of the server is reached (connections; no font for a PNG figure); try again"
                        },
                    ),
                ];
                // A path parameter names a resource; a run or a trial names a trajectory.
                let names_trajectory = mutating && (path == "/api/run" || path == "/api/trials");
                if path.contains('{') || names_trajectory {
                    codes.push(("404", "No such resource"));
                }
                // A wrong token is refused on any route; signing in is needed to command (and,
                // with `--anonymous-viewers off`, to watch and to stop).
                if path != "/api/health" {
                    codes.push((
                        "401",
                        "A token that is not this console's, or no sign-in where one is needed",
                    ));
                }
                if mutating && !estop {
                    codes.push((
                        "409",
                        "Not possible now: the rig's state, or the control lease held by someone else (`lease_required`)",
                    ));
                }
                if (mutating && !estop) || path == "/api/auth" || stored {
                    codes.push((
                        "429",
                        "Too many changes from this address (see Retry-After), or a bounded queue is full (`busy`: commands, trials, tunings, builds, figures); try again",
                    ));
                }
                if op.request_body.is_some() {
                    codes.push(("413", "The body is over the limit (`--body-limit`)"));
                    codes.push(("415", "The body is not of a supported content type"));
                    codes.push((
                        "422",
                        "The body does not fit or its values are out of range; nothing changed",
                    ));
                }
                if stored {
                    codes.push((
                        "500",
                        "The store or a build thread failed; the message says what",
                    ));
                }
                for (code, what) in codes {
                    op.responses
                        .responses
                        .entry(code.to_string())
                        .or_insert_with(|| ResponseBuilder::new().description(what).into());
                }
                for (code, r) in op.responses.responses.iter_mut() {
                    if code.as_str() >= "400" {
                        if let RefOr::T(r) = r {
                            r.content.clear();
                            r.content.insert("application/json".into(), content());
                        }
                    }
                }
            }
        }
    }
}

/// The bearer scheme (the operator token), applied to every mutation but the e-stop, which
/// is open to anyone who sees danger (its requirement is the empty one).
struct Bearer;

impl utoipa::Modify for Bearer {
    fn modify(&self, doc: &mut utoipa::openapi::OpenApi) {
        use utoipa::openapi::security::{
            HttpAuthScheme, HttpBuilder, SecurityRequirement, SecurityScheme,
        };
        let scheme = HttpBuilder::new()
            .scheme(HttpAuthScheme::Bearer)
            .description(Some(
                "The operator token (`--operator-token`): `Authorization: Bearer TOKEN`, the scheme in any case (RFC 9110). Needed only when the server has one.",
            ))
            .build();
        doc.components
            .get_or_insert_with(Default::default)
            .add_security_scheme("bearer", SecurityScheme::Http(scheme));
        for (path, item) in doc.paths.paths.iter_mut() {
            // Open without a token: the e-stop, and signing in or out (a token is the body).
            let estop = path == "/api/estop" || path == "/api/session";
            for (op, mutating) in operations(item) {
                let Some(op) = op else { continue };
                if mutating || path == "/api/auth" {
                    op.security = Some(vec![if estop {
                        SecurityRequirement::default()
                    } else {
                        SecurityRequirement::new("bearer", Vec::<String>::new())
                    }]);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::Value;

    fn doc(kind: controller::rig::RigKind) -> Value {
        serde_json::to_value(document(kind)).unwrap()
    }

    #[test]
    fn every_response_is_typed_and_every_error_is_the_error_shape() {
        let d = doc(controller::rig::RigKind::Mapaman);
        let mut ops = 0;
        for (path, item) in d["paths"].as_object().unwrap() {
            for (method, op) in item.as_object().unwrap() {
                ops += 1;
                for (code, r) in op["responses"].as_object().unwrap() {
                    let schema = &r["content"]["application/json"]["schema"];
                    if code.as_str() >= "400" {
                        assert_eq!(
                            schema["$ref"], "#/components/schemas/ErrorBody",
                            "{method} {path} {code}"
                        );
                    } else {
                        let file = [
                            "text/csv",
                            "application/vnd.apache.parquet",
                            "image/svg+xml",
                            "image/png",
                            "application/x-mcap",
                            "application/jsonl",
                        ]
                        .iter()
                        .any(|t| r["content"][t].is_object())
                            || code == "204";
                        let typed = schema["$ref"].is_string() || schema["properties"].is_object();
                        assert!(file || typed, "{method} {path} {code}: {r}");
                        if let Some(name) = schema["$ref"].as_str() {
                            let name = name.trim_start_matches("#/components/schemas/");
                            let c = &d["components"]["schemas"][name];
                            assert!(
                                c["properties"].is_object() || c["oneOf"].is_array(),
                                "{name}: {c}"
                            );
                        }
                    }
                }
                let mutating = method != "get";
                let sec = &op["security"];
                // The token's probe needs the token as a mutation does; the e-stop and signing
                // in or out need none.
                let open = path == "/api/estop" || path == "/api/session";
                if (mutating && !open) || path == "/api/auth" {
                    assert_eq!(sec, &serde_json::json!([{"bearer": []}]), "{method} {path}");
                    assert!(op["responses"]["401"].is_object(), "{method} {path}");
                } else if !mutating {
                    assert!(sec.is_null(), "{method} {path}");
                }
            }
        }
        assert!(ops >= 25, "{ops} operations");
        for (ext, ct) in [("svg", "image/svg+xml"), ("png", "image/png")] {
            let ok =
                &d["paths"][format!("/api/trials/{{id}}/plot.{ext}")]["get"]["responses"]["200"];
            assert!(ok["content"][ct].is_object(), "plot.{ext}: {ok}");
        }
        assert_eq!(
            d["components"]["securitySchemes"]["bearer"]["scheme"],
            "bearer"
        );
        assert_eq!(
            d["paths"]["/api/estop"]["post"]["security"],
            serde_json::json!([{}])
        );
    }

    #[test]
    fn the_strategy_enum_is_the_rigs() {
        use controller::rig::RigKind;
        for kind in RigKind::ALL {
            let d = doc(kind);
            let names: Vec<&str> = kind.strategies().iter().map(|s| s.name()).collect();
            assert_eq!(
                d["components"]["schemas"]["Strategy"]["enum"],
                serde_json::json!(names)
            );
        }
        let d = doc(RigKind::Mapaman);
        let s = &d["components"]["schemas"];
        assert_eq!(
            s["State"]["enum"],
            serde_json::json!(["idle", "running", "paused", "fault", "estop"])
        );
        assert_eq!(
            s["Source"]["enum"],
            serde_json::json!(["computed", "imu", "tablet", "truth"])
        );
    }
}

#[utoipa::path(get, path = "/api/openapi.json", responses((status = 200, description = "This document (OpenAPI 3.1), for this server's rig", body = crate::doc::wire::OpenApiDocument)))]
/// The OpenAPI document.
pub async fn openapi_json(
    axum::extract::State(s): axum::extract::State<crate::service::state::AppState>,
) -> impl axum::response::IntoResponse {
    axum::Json(document(s.kind()))
}
