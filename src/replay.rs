//! `labconsole trial --from-trial FILE|URL`: a stored trial run again on the simulated plant.
//! The trial's document (`GET /api/trials/{id}`) records everything its result depends on —
//! rig, trajectory, strategies, repeats, seed, control rate, effective gains and the overrides —
//! so the same experiment rebuilt from it reproduces the metrics bit for bit. The document is
//! read as the server's own type ([`TrialRequest`]), over plain HTTP with `ureq` for a URL.

use crate::args::{usage, CliError};
use controller::experiment::{build_spec, Experiment, ExperimentError, ExperimentInput};
use controller::rig::RigKind;
use controller::strategy::GainSet;
use serde::de::IgnoredAny;
use serde::Deserialize;
use server::doc::wire::TrialRequest;
use std::io::Read;
use std::time::Duration;

/// Largest trial document read, bytes.
const MAX_DOC: u64 = 64 << 20;

/// Why a stored trial cannot be run again.
#[derive(Debug, thiserror::Error)]
enum ReplayError {
    #[error("cannot read it ({0})")]
    Read(#[from] std::io::Error),
    #[error("cannot fetch it ({0})")]
    Fetch(#[from] ureq::Error),
    #[error("the server answered {status}: {body}")]
    Status { status: u16, body: String },
    #[error("not a trial document ({0})")]
    Document(#[from] serde_json::Error),
    #[error("the trial's request has no `{0}` (stored by an older console)")]
    Missing(&'static str),
    #[error("unknown rig `{0}`")]
    UnknownRig(String),
    #[error(
        "its trajectory `{name}` cannot be rebuilt here (an upload is not stored in the \
         document): {source}"
    )]
    Trajectory {
        name: String,
        source: ExperimentError,
    },
    /// A stored gain the rig does not take.
    #[error("`gains`: {0}")]
    Gains(controller::spec::SpecError),
    #[error(transparent)]
    Experiment(#[from] ExperimentError),
}

/// The experiment of the stored trial at `src` (a file, or an `http://` URL).
pub fn experiment(src: &str) -> Result<Experiment, CliError> {
    let text = if src.starts_with("http://") {
        fetch(src)
    } else {
        read_file(src)
    };
    text.and_then(|t| request_of(&t))
        .and_then(|r| from_request(&r))
        .map_err(|e| usage(format!("--from-trial {src}: {e}")))
}

fn read_file(path: &str) -> Result<String, ReplayError> {
    let mut s = String::new();
    std::fs::File::open(path)?
        .take(MAX_DOC)
        .read_to_string(&mut s)?;
    Ok(s)
}

/// GET of `url` over plain HTTP; the body of a 200. Straight to the console named: no proxy
/// from the environment, no redirect followed (a 3xx is an answer to report, as any other
/// status); 5 s to connect, 60 s for the whole document.
fn fetch(url: &str) -> Result<String, ReplayError> {
    let agent: ureq::Agent = ureq::Agent::config_builder()
        .proxy(None)
        .max_redirects(0)
        .timeout_connect(Some(Duration::from_secs(5)))
        .timeout_global(Some(Duration::from_secs(60)))
        .http_status_as_error(false)
        .build()
        .into();
    let mut resp = agent.get(url).header("Accept", "application/json").call()?;
    let status = resp.status().as_u16();
    let body = resp
        .body_mut()
        .with_config()
        .limit(MAX_DOC)
        .read_to_string()?;
    if status != 200 {
        return Err(ReplayError::Status {
            status,
            body: body.trim().to_string(),
        });
    }
    Ok(body)
}

/// The request of a trial document (`{"request": {...}, ...}`), or of a bare request.
fn request_of(text: &str) -> Result<TrialRequest, ReplayError> {
    #[derive(Deserialize)]
    struct Probe {
        request: Option<IgnoredAny>,
    }
    #[derive(Deserialize)]
    struct Doc {
        request: TrialRequest,
    }
    // Read twice so that the error names what is wrong in the form the text has.
    Ok(match serde_json::from_str::<Probe>(text)?.request {
        Some(_) => serde_json::from_str::<Doc>(text)?.request,
        None => serde_json::from_str(text)?,
    })
}

fn from_request(req: &TrialRequest) -> Result<Experiment, ReplayError> {
    let rig = req.rig.as_deref().ok_or(ReplayError::Missing("rig"))?;
    let kind = RigKind::from_name(rig).ok_or_else(|| ReplayError::UnknownRig(rig.into()))?;
    let rate_hz = req.rate_hz.ok_or(ReplayError::Missing("rate_hz"))?;
    let (spec, traj) =
        build_spec(kind, &req.trajectory).map_err(|source| ReplayError::Trajectory {
            name: req.trajectory.clone(),
            source,
        })?;
    let strategies: Vec<String> = req
        .strategies
        .iter()
        .map(|s| s.name().to_string())
        .collect();
    let mut gains = GainSet::defaults(kind);
    for (sname, values) in req.gains.iter().flatten() {
        let st = kind.strategy(sname).map_err(ReplayError::Gains)?;
        for (g, &v) in values {
            gains[st].set(kind, st, g, v).map_err(ReplayError::Gains)?;
        }
    }
    let overrides: Vec<(String, f64)> =
        req.overrides.iter().map(|(k, &v)| (k.clone(), v)).collect();
    Ok(Experiment::new(ExperimentInput {
        kind,
        traj,
        spec: Some(spec),
        strategy: None,
        strategies: &strategies,
        repeats: req.repeats,
        seed: req.seed,
        rate_hz,
        overrides: &overrides,
        base_gains: Some(gains),
        paired: req.paired.unwrap_or(true),
        // Trials stored before presets existed ran on the first release's plant.
        preset: Some(req.preset.as_deref().unwrap_or("ideal")),
    })?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_document_or_a_bare_request_reads_and_a_broken_one_says_what_is_wrong() {
        let req = r#"{"rig": "rrr3", "rate_hz": 1000, "trajectory": "step", "strategies":
            ["single"], "repeats": 1, "seed": 3, "on": "sim", "sample_hz": 100,
            "gains_from": null, "gains": null, "plant": null, "version": null, "paired": null}"#;
        let bare = request_of(req).unwrap();
        let doc = request_of(&format!(r#"{{"id": 4, "request": {req}}}"#)).unwrap();
        assert_eq!(bare, doc);
        assert_eq!(bare.seed, 3);
        let e = request_of(r#"{"request": {"rig": "mapaman"}}"#).unwrap_err();
        assert!(e.to_string().contains("missing field"), "{e}");
        let e = request_of(r#"{"request": {"rig": 3}}"#).unwrap_err();
        assert!(matches!(e, ReplayError::Document(_)), "{e}");
        let mut r = bare.clone();
        r.rig = Some("hexapod".into());
        assert!(matches!(from_request(&r), Err(ReplayError::UnknownRig(_))));
        r.rig = None;
        assert!(matches!(from_request(&r), Err(ReplayError::Missing("rig"))));
    }
}
