//! Trajectories as requests name them: an upload's name or a spec (text or object), resolved
//! without ever reading a file; the built-in and uploaded catalogue (its handlers are
//! `edge::api::trajectories`). Builds and
//! uploads run off the async workers, through [`crate::guard::limits::Builds`].

use crate::doc::wire::{self, TrajectoryDoc};
use crate::error::ApiError;
use crate::service::state::AppState;
use crate::service::uploads::{Refused, Uploaded};
use controller::rig::Plan;
use serde::Deserialize;
use serde_json::{Map, Value};
use trajectories::{Spec, BUILTIN};
use utoipa::ToSchema;

type ApiResult<T> = Result<T, ApiError>;

/// The built-in trajectories of a rig: (name, description).
pub fn builtins(state: &AppState) -> Vec<(String, String)> {
    let kind = state.kind();
    let desc = |k: &str| {
        BUILTIN
            .iter()
            .find(|(n, _)| *n == k)
            .map_or(String::new(), |(_, d)| d.to_string())
    };
    let mut v = Vec::new();
    match kind {
        controller::rig::RigKind::Mapaman => v.push(("bicycle8".to_string(), desc("bicycle8"))),
        controller::rig::RigKind::Rrr3 => {
            for (r, s) in [(80, 21), (40, 21), (80, 42), (40, 42)] {
                v.push((
                    format!("circle:radius_mm={r},speed_mm_s={s}"),
                    desc("circle"),
                ));
            }
        }
    }
    v.push(("sine".to_string(), desc("sine")));
    v.push(("step".to_string(), desc("step")));
    v
}

/// How a request names a trajectory: an upload's name or a spec as text
/// (`circle:radius_mm=80`), or a spec as an object (`{"kind": "circle", "radius_mm": 80}`).
#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
pub enum TrajectoryRef {
    /// An uploaded trajectory's name, or a spec as text.
    Name(String),
    /// A spec as key/values, with its `kind`.
    Spec(Map<String, Value>),
}

impl utoipa::PartialSchema for TrajectoryRef {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
        use utoipa::openapi::schema::{ObjectBuilder, OneOfBuilder, Type};
        OneOfBuilder::new()
            .item(
                ObjectBuilder::new()
                    .schema_type(Type::String)
                    .description(Some(
                        "An upload's name, or a spec as text: `circle:radius_mm=80,speed_mm_s=21`",
                    )),
            )
            .item(
                ObjectBuilder::new()
                    .schema_type(Type::Object)
                    .description(Some(
                        "A spec as key/values: `{\"kind\": \"circle\", \"radius_mm\": 80}`",
                    )),
            )
            .into()
    }
}

impl ToSchema for TrajectoryRef {}

/// The refusal of every `file` spec: the server never reads files, and says nothing of any.
fn file_not_allowed() -> ApiError {
    ApiError::invalid(
        "file_not_allowed",
        "the server does not read files: upload the trajectory (POST /api/trajectories) and name it by its upload name",
    )
}

/// Decodes `%XX` escapes (invalid ones stay as they are).
fn percent_decode(text: &str) -> String {
    let b = text.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        let hex = |c: u8| (c as char).to_digit(16);
        if b[i] == b'%' && i + 2 < b.len() {
            if let (Some(h), Some(l)) = (hex(b[i + 1]), hex(b[i + 2])) {
                out.push((h * 16 + l) as u8);
                i += 3;
                continue;
            }
        }
        out.push(b[i]);
        i += 1;
    }
    String::from_utf8_lossy(&out).into_owned()
}

/// Whether a trajectory text names the `file` kind in any spelling the parser, or a client
/// decoding it once more, could take for it: spaces, case, percent-encoding (up to three
/// times over).
pub fn names_a_file(text: &str) -> bool {
    let mut t = text.to_string();
    for _ in 0..4 {
        let kind = t.split(':').next().unwrap_or("").trim();
        if kind.eq_ignore_ascii_case("file") {
            return true;
        }
        let next = percent_decode(&t);
        if next == t {
            break;
        }
        t = next;
    }
    false
}

/// Parses a trajectory named by a request into a spec, refusing `file` in every form before
/// anything is read: `Ok(None)` is an upload's name.
fn parse_ref(state: &AppState, t: &TrajectoryRef) -> ApiResult<Option<Spec>> {
    let spec = match t {
        TrajectoryRef::Name(name) => {
            if state.uploads.contains(name) {
                return Ok(None);
            }
            if names_a_file(name) {
                return Err(file_not_allowed());
            }
            name.parse::<Spec>().map_err(|e| {
                // A bare name that is no trajectory kind nor upload is an unknown trajectory
                // (the typo `bicyle8`); a spec that does not parse is an invalid one. Both are
                // the request's fault, 422, wherever a trajectory is named.
                if name.contains(':') {
                    ApiError::invalid("invalid_trajectory", e.to_string())
                } else {
                    ApiError::invalid(
                        "unknown_trajectory",
                        format!("no trajectory `{}`: {e}", trajectories::quote(name)),
                    )
                }
            })?
        }
        TrajectoryRef::Spec(m) => spec_from_json(m)?,
    };
    if matches!(spec, Spec::File { .. }) {
        return Err(file_not_allowed());
    }
    Ok(Some(spec))
}

/// Resolves a trajectory named by a request: an upload, or a spec built and planned off the
/// async workers (and cached). Returns its spec, its plan and its name for the status.
pub async fn resolve(
    state: &AppState,
    t: &TrajectoryRef,
) -> ApiResult<(Option<Spec>, std::sync::Arc<Plan>, String)> {
    resolve_for(state, t, crate::guard::limits::Asker::Operator).await
}

/// As [`resolve`], for `asker` (a watcher's preview builds in the watchers' own queue).
pub async fn resolve_for(
    state: &AppState,
    t: &TrajectoryRef,
    asker: crate::guard::limits::Asker,
) -> ApiResult<(Option<Spec>, std::sync::Arc<Plan>, String)> {
    match parse_ref(state, t)? {
        None => {
            let TrajectoryRef::Name(name) = t else {
                return Err(ApiError::internal("an upload named by an object"));
            };
            let plan = state.uploads.get(name).map(|u| u.plan).ok_or_else(|| {
                ApiError::invalid(
                    "unknown_trajectory",
                    format!("no trajectory `{}`", trajectories::quote(name)),
                )
            })?;
            Ok((None, plan, name.clone()))
        }
        Some(spec) => {
            let name = match t {
                TrajectoryRef::Name(n) => n.clone(),
                TrajectoryRef::Spec(_) => spec.to_string(),
            };
            let plan = state.builds.plan(state.kind(), spec.clone(), asker).await?;
            Ok((Some(spec), plan, name))
        }
    }
}

/// A trajectory document with a preview of at most 1000 points, edge units.
pub fn trajectory_doc(
    state: &AppState,
    name: &str,
    plan: &Plan,
    builtin: bool,
    source: &'static str,
) -> TrajectoryDoc {
    let frame = state.kind().frame();
    let tr = &plan.traj;
    let step = (tr.samples.len() / 1000).max(1);
    let idx: Vec<usize> = (0..tr.samples.len()).step_by(step).collect();
    let mut preview = std::collections::BTreeMap::new();
    preview.insert(
        "t_s",
        idx.iter().map(|&k| wire::num(k as f64 * tr.dt)).collect(),
    );
    for (a, axis) in frame.axes.iter().enumerate() {
        preview.insert(
            axis.name,
            idx.iter()
                .map(|&k| wire::num(axis.unit.from_si(tr.samples[k][a])))
                .collect(),
        );
    }
    TrajectoryDoc {
        name: name.to_string(),
        builtin,
        source,
        duration_s: tr.duration(),
        measure_s: [tr.measure.0, tr.measure.1],
        preview,
    }
}

fn check_name(name: &str) -> ApiResult<()> {
    let ok = !name.is_empty()
        && name.len() <= 64
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
    if !ok {
        return Err(ApiError::invalid(
            "invalid_name",
            "a trajectory name is 1 to 64 letters, digits, `_` or `-`",
        ));
    }
    if BUILTIN.iter().any(|(k, _)| *k == name) || name == "file" {
        return Err(ApiError::conflict(
            "builtin",
            format!("`{name}` is a built-in trajectory"),
        ));
    }
    Ok(())
}

/// A parameter of a request's object that is neither a number nor a string: its key.
#[derive(Debug)]
pub struct NotText(pub String);

/// The parameters of a request's object as text (numbers as written), all but `skip`: what a
/// spec or a fault takes as `key=value`.
pub fn params_as_text(
    m: &Map<String, Value>,
    skip: &str,
) -> Result<Vec<(String, String)>, NotText> {
    let mut out = Vec::new();
    for (k, v) in m {
        if k == skip {
            continue;
        }
        let text = match v {
            Value::String(s) => s.clone(),
            Value::Number(n) => n.to_string(),
            _ => return Err(NotText(k.clone())),
        };
        out.push((k.clone(), text));
    }
    Ok(out)
}

fn spec_from_json(m: &Map<String, Value>) -> ApiResult<Spec> {
    let kind = m
        .get("kind")
        .and_then(Value::as_str)
        .ok_or_else(|| ApiError::invalid("invalid_trajectory", "a spec needs a `kind` string"))?;
    if names_a_file(kind) {
        return Err(file_not_allowed());
    }
    let params = params_as_text(m, "kind").map_err(|NotText(k)| {
        ApiError::invalid(
            "invalid_trajectory",
            format!("spec parameter `{k}` must be a number or a string"),
        )
    })?;
    Spec::from_params(kind, &params)
        .map_err(|e| ApiError::invalid("invalid_trajectory", e.to_string()))
}

/// The spec of an upload, in either form; never a file.
pub fn upload_spec(t: &TrajectoryRef) -> ApiResult<Spec> {
    let spec = match t {
        TrajectoryRef::Name(text) if names_a_file(text) => return Err(file_not_allowed()),
        TrajectoryRef::Name(text) => text
            .parse::<Spec>()
            .map_err(|e| ApiError::invalid("invalid_trajectory", e.to_string()))?,
        TrajectoryRef::Spec(m) => spec_from_json(m)?,
    };
    if matches!(spec, Spec::File { .. }) {
        return Err(file_not_allowed());
    }
    Ok(spec)
}

/// Builds, checks and stores an upload.
pub fn add_trajectory(
    s: &AppState,
    name: &str,
    spec: Option<Spec>,
    csv: Option<&str>,
) -> ApiResult<TrajectoryDoc> {
    check_name(name)?;
    let kind = s.kind();
    let frame = kind.frame();
    let (traj, source, body) = match (spec, csv) {
        (Some(spec), None) => {
            if matches!(spec, Spec::File { .. }) {
                return Err(file_not_allowed());
            }
            let t = spec
                .build(&frame)
                .map_err(|e| ApiError::invalid("invalid_trajectory", e.to_string()))?;
            (t, "spec", StoredUpload::Spec(spec.to_string()))
        }
        (None, Some(text)) => {
            let rows = text.lines().count();
            if rows > s.cfg.max_csv_rows + 1 {
                return Err(ApiError::invalid(
                    "too_many_rows",
                    format!(
                        "the CSV has {rows} lines; the limit is {}",
                        s.cfg.max_csv_rows
                    ),
                ));
            }
            let t = trajectories::from_csv(text, &frame, name)
                .map_err(|e| ApiError::invalid("invalid_csv", e.to_string()))?;
            (t, "csv", StoredUpload::Csv(text.to_string()))
        }
        _ => {
            return Err(ApiError::invalid(
                "invalid_body",
                "give exactly one of `spec` or `csv`",
            ))
        }
    };
    let mut traj = traj;
    traj.name = name.to_string();
    let plan = controller::experiment::plan(kind, &traj)?;
    let doc = trajectory_doc(s, name, &plan, false, source);
    // Checked and stored under the uploads' lock, so two uploads cannot both take the last
    // place; a refused upload stores nothing.
    let lim = &s.cfg.limits;
    let up = Uploaded {
        plan: std::sync::Arc::new(plan),
        source,
    };
    s.uploads
        .add(name, up, (lim.max_uploads, lim.upload_samples), || {
            s.store.save_trajectory(kind.name(), name, &body.text())
        })
        .map_err(|r| match r {
            Refused::Count(count) => ApiError::conflict(
                "too_many_uploads",
                format!("{count} trajectories are uploaded, the limit; delete one first"),
            ),
            Refused::Samples { this, others } => ApiError::conflict(
                "uploads_full",
                format!(
                    "this upload has {this} samples and the others {others}; together they may \
                     have {} ({} MB in memory); delete one first",
                    lim.upload_samples,
                    lim.upload_samples * 48 / 1_000_000
                ),
            ),
            Refused::Store(e) => ApiError::from(e),
        })?;
    Ok(doc)
}

/// An upload as the store keeps it: `{"spec": TEXT}` or `{"csv": TEXT}`.
#[derive(serde::Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
enum StoredUpload {
    /// A spec's text.
    Spec(String),
    /// CSV text.
    Csv(String),
}

impl StoredUpload {
    fn text(&self) -> String {
        serde_json::to_string(self).unwrap_or_default()
    }
}

/// Loads the stored uploads at start-up (skipping any that no longer check out).
pub fn load_uploads(s: &AppState) {
    let Ok(rows) = s.store.trajectories(s.kind().name()) else {
        return;
    };
    for (name, body) in rows {
        let Ok(stored) = serde_json::from_str::<StoredUpload>(&body) else {
            continue;
        };
        let r = match stored {
            StoredUpload::Spec(spec) => spec
                .parse::<Spec>()
                .map_err(|e| e.to_string())
                .and_then(|sp| add_trajectory(s, &name, Some(sp), None).map_err(|e| e.message)),
            StoredUpload::Csv(csv) => {
                add_trajectory(s, &name, None, Some(&csv)).map_err(|e| e.message)
            }
        };
        if let Err(e) = r {
            tracing::warn!("stored trajectory {name} no longer loads: {e}");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::names_a_file;

    #[test]
    fn every_spelling_of_file_is_recognised() {
        for t in [
            "file:/etc/shadow",
            "FILE:/x",
            " file :x",
            "File\t:x",
            "file",
            "%66ile:x",
            "file%3A%2Fetc",
            "fi%6Ce%253A",
            "%2566ile:x",
        ] {
            assert!(names_a_file(t), "{t}");
        }
        for t in [
            "bicycle8",
            "sine:axis=roll_deg",
            "profile:x",
            "files:x",
            "my-file",
        ] {
            assert!(!names_a_file(t), "{t}");
        }
    }
}
