//! `GET /api/health`, `GET /api/status` and `GET /api/rig`.

use super::ApiResult;
use crate::doc::wire::{self, Auth, Geometry, Health, PlantParam, Rig, Sources, Status};
use crate::service::state::AppState;
use axum::extract::State;
use axum::Json;
use controller::live::io::DriveMode;
use controller::params::PLANT_PARAMS;
use controller::rig::{Kinematics, RigKind};

#[utoipa::path(get, path = "/api/health", responses((status = 200, description = "The server is up", body = Health)))]
/// Liveness.
pub async fn health() -> Json<Health> {
    Json(Health { status: "ok" })
}

#[utoipa::path(get, path = "/api/auth", responses((status = 200, description = "The request's operator token is the server's, or the server needs none (the token is checked as on a mutation: 401 when wrong)", body = Auth)))]
/// Checks the request's operator token without changing anything: what the dashboard asks
/// when a token is entered. The access guard checks the token (and counts the request against
/// the rate limit) before this handler runs.
pub async fn auth(State(s): State<AppState>) -> Json<Auth> {
    Json(Auth {
        token_required: s.people.credentials_exist(),
    })
}

#[utoipa::path(get, path = "/api/status", responses((status = 200, description = "Rig, plant, strategy, state, fault, trajectory, progress and loop statistics", body = Status)))]
/// The live rig's status.
pub async fn status(
    State(s): State<AppState>,
    headers: axum::http::HeaderMap,
) -> ApiResult<Json<Status>> {
    let host = headers
        .get(axum::http::header::HOST)
        .and_then(|h| h.to_str().ok());
    super::status_at(&s, host).map(Json)
}

#[utoipa::path(get, path = "/api/rig", responses((status = 200, description = "Axes, units, sensors, strategies, error sources, geometry and plant parameters", body = Rig)))]
/// The rig.
pub async fn rig(State(s): State<AppState>) -> Json<Rig> {
    let kind = s.kind();
    let frame = kind.frame();
    let params = s.cfg.params;
    let plant = PLANT_PARAMS
        .iter()
        .map(|d| {
            let p = PlantParam {
                value: wire::num((d.get)(&params)),
                unit: d.unit,
                doc: d.doc,
            };
            (d.name.to_string(), p)
        })
        .collect();
    let geometry = match Kinematics::nominal(kind) {
        Kinematics::Mapaman(g) => Geometry::Mapaman {
            r_b_mm: g.legs[0].r_b * 1e3,
            l1_mm: g.legs[0].l1 * 1e3,
            l2_mm: g.legs[0].l2 * 1e3,
            e_z_mm: g.legs[0].e_z * 1e3,
            r_p_mm: g.r_p * 1e3,
            z0_mm: g.z0 * 1e3,
        },
        Kinematics::Rrr3(_) => Geometry::Rrr3 {
            b_mm: controller::rrr3::B * 1e3,
            l_mm: controller::rrr3::L * 1e3,
            r_mm: controller::rrr3::R * 1e3,
            a_mm: controller::rrr3::A * 1e3,
            working_mode: "+++",
        },
    };
    let sensors = match kind {
        RigKind::Mapaman => vec!["motor", "rocker", "strut", "imu"],
        RigKind::Rrr3 => vec!["motor", "tablet"],
    };
    Json(Rig {
        rig: kind.name(),
        rate_hz: s.live.rate_hz(),
        simulated: s.live.plant() == "sim",
        axes: wire::Axis::of(kind),
        home: frame
            .axes
            .iter()
            .zip(frame.home)
            .map(|(a, h)| (a.name.to_string(), a.unit.from_si(h)))
            .collect(),
        sensors,
        strategies: wire::names::strategies(kind),
        drive_mode: s.live.drive_mode().name(),
        strategy_drive_modes: kind
            .strategies()
            .iter()
            .map(|&st| {
                let modes = DriveMode::of_strategy(st).iter().map(|m| m.name());
                (st.name(), modes.collect())
            })
            .collect(),
        sources: Sources::of(kind),
        geometry,
        plant,
    })
}
