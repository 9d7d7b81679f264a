//! `labconsole identify --backlash --recording SRC`: each joint's backlash from a recorded
//! series (`server::service::backlash` reads it, `controller::backlash` estimates).

use crate::args::{usage, CliError, IdentifyArgs};
use controller::backlash::{Config, Observer};
use controller::rig::RigKind;
use server::doc::wire::BacklashReport;
use std::io::Read;
use std::path::Path;
use std::process::ExitCode;

/// `identify --backlash`.
pub fn run(a: &IdentifyArgs) -> Result<ExitCode, CliError> {
    let kind = a.setup.kind()?;
    if let Some(why) = server::service::backlash::unsupported(kind) {
        return Err(usage(format!("--backlash: {why}")));
    }
    if !a.fit.is_empty() {
        return Err(usage("--backlash estimates backlash; it takes no --fit"));
    }
    let src = a.recording.as_deref().ok_or_else(|| {
        usage("--backlash needs --recording trial:ID, run:ID, FILE.csv or FILE.mcap")
    })?;
    let report = if let Some(id) = src.strip_prefix("trial:") {
        if a.setup.preset.is_some() || !a.setup.set.is_empty() {
            return Err(usage(
                "--recording trial:ID takes the trial's own plant; --preset and --set are for files",
            ));
        }
        let id: i64 = id
            .parse()
            .map_err(|_| usage(format!("--recording trial:ID takes a number, not `{id}`")))?;
        let (db, store) = open_db(a)?;
        server::service::backlash::of_trial(&store, kind, id)
            .map_err(|e| usage(format!("--db {db}: {e}")))?
            .ok_or_else(|| usage(format!("--recording trial:{id}: no such trial in {db}")))?
    } else if let Some(id) = src.strip_prefix("run:") {
        let id: u64 = id
            .parse()
            .map_err(|_| usage(format!("--recording run:ID takes a number, not `{id}`")))?;
        of_run(a, kind, id)?
    } else {
        if a.db.is_some() {
            return Err(usage("--db goes with --recording trial:ID or run:ID"));
        }
        of_file(a, kind, src)?
    };
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&report).unwrap_or_default()
        );
    } else {
        print!("{}", table(&report));
    }
    Ok(ExitCode::SUCCESS)
}

/// The store of `--db` (default `labconsole.sqlite`), which must exist.
fn open_db(a: &IdentifyArgs) -> Result<(&str, server::store::Store), CliError> {
    let db = a.db.as_deref().unwrap_or("labconsole.sqlite");
    if !Path::new(db).is_file() {
        return Err(usage(format!("--db {db}: no trial store there")));
    }
    let store =
        server::store::Store::open(Path::new(db)).map_err(|e| usage(format!("--db {db}: {e}")))?;
    Ok((db, store))
}

/// A stored live run's samples, with the nominal plant of `--preset` and `--set` (a run's
/// document does not store its plant).
fn of_run(a: &IdentifyArgs, kind: RigKind, id: u64) -> Result<BacklashReport, CliError> {
    use server::service::backlash::RunEstimate;
    let params = a.setup.plant(kind, controller::presets::DEFAULT_PRESET)?;
    let (db, store) = open_db(a)?;
    match server::service::backlash::of_run(&store, kind, &params, id)
        .map_err(|e| usage(format!("--db {db}: {e}")))?
    {
        RunEstimate::Report(r) => Ok(r),
        RunEstimate::NoRun => Err(usage(format!(
            "--recording run:{id}: no run {id} of the {} in {db}",
            kind.name()
        ))),
        RunEstimate::NoSamples => Err(usage(format!(
            "--recording run:{id}: the run is stored without its samples (only the newest \
             {} runs keep theirs)",
            server::store::runs::KEEP_SAMPLES
        ))),
    }
}

/// A CSV or MCAP file, read with the nominal plant of `--preset` and `--set`.
fn of_file(a: &IdentifyArgs, kind: RigKind, path: &str) -> Result<BacklashReport, CliError> {
    let params = a.setup.plant(kind, controller::presets::DEFAULT_PRESET)?;
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .and_then(|f| {
            f.take(server::service::backlash::MAX_FILE + 1)
                .read_to_end(&mut bytes)
        })
        .map_err(|e| usage(format!("--recording {path}: cannot read it: {e}")))?;
    if bytes.len() as u64 > server::service::backlash::MAX_FILE {
        return Err(usage(format!("--recording {path}: larger than 1 GiB")));
    }
    let mut obs = Observer::new(Config::of(&params));
    let lower = path.to_ascii_lowercase();
    let read = if lower.ends_with(".mcap") {
        server::service::backlash::of_mcap(&mut obs, &bytes)
    } else if lower.ends_with(".csv") {
        let text = String::from_utf8(bytes)
            .map_err(|_| usage(format!("--recording {path}: not UTF-8 text")))?;
        server::service::backlash::of_csv(&mut obs, &text)
    } else {
        return Err(usage(format!(
            "--recording {path}: give a .csv or .mcap file, trial:ID or run:ID"
        )));
    };
    read.map_err(|e| usage(format!("--recording {path}: {e}")))?;
    let name = Path::new(path)
        .file_name()
        .map_or(path.into(), |n| n.to_string_lossy().into_owned());
    Ok(BacklashReport::new(name, obs.samples(), &obs.estimate()))
}

/// The report as a table.
fn table(r: &BacklashReport) -> String {
    use std::fmt::Write as _;
    let mut out = format!("backlash from {} ({} samples)\n", r.source, r.samples);
    let _ = writeln!(
        out,
        "| joint | backlash ° | ± ° (1σ) | lost motion ° | reversals |"
    );
    let _ = writeln!(out, "| --- | --- | --- | --- | --- |");
    let f = |v: Option<f64>| v.map_or("–".into(), |v| format!("{v:.3}"));
    for j in &r.joints {
        if j.observable {
            let _ = writeln!(
                out,
                "| {} | {} | {} | {} | {} |",
                j.joint,
                f(j.backlash_deg),
                f(j.uncertainty_deg),
                f(j.lost_motion_deg),
                j.reversals
            );
        } else {
            let _ = writeln!(
                out,
                "| {} | not observable | | | {} |",
                j.joint, j.reversals
            );
        }
    }
    if r.joints.iter().any(|j| !j.observable) {
        out.push_str(
            "not observable: fewer than 2 reversals moved the gear's contact to the other \
             flank (a load that never reverses, such as gravity above link friction, keeps \
             one flank whatever the backlash; excite the joint with a move that reverses it)\n",
        );
    }
    out.push_str(
        "backlash = lost motion minus the gear's elastic windup (nominal stiffness \
         gear_stiffness_nm_per_rad of the plant; half the correction is in the uncertainty)\n",
    );
    out
}
