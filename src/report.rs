//! `compare --report DIR`: the comparison run with its first repeats recorded, the tables
//! printed as without `--report`, and the report's files (`server::doc::report_html`) written
//! into DIR.

use crate::args::{usage, CliError};
use controller::experiment::{workers, Experiment};
use server::doc::{report, report_html};
use std::path::Path;
use std::process::ExitCode;

/// Runs the comparison and writes its report into `dir` (created first, so that a DIR that
/// cannot be made is refused before any run).
pub fn compare(exp: &Experiment, json: bool, dir: &Path) -> Result<ExitCode, CliError> {
    std::fs::create_dir_all(dir).map_err(|e| {
        usage(format!(
            "--report: cannot create the directory `{}`: {e}",
            dir.display()
        ))
    })?;
    let rec =
        report_html::run_recorded(exp, workers()).map_err(|e| CliError::Failed(e.to_string()))?;
    if json {
        println!("{}", report::pretty(&report::result(exp, &rec.results)));
    } else {
        print!("{}", report::tables(exp, &rec.results, true));
    }
    let files = report_html::files(exp, &rec, server::VERSION)
        .map_err(|e| CliError::Failed(e.to_string()))?;
    for (name, text) in files {
        let path = dir.join(name);
        std::fs::write(&path, text)
            .map_err(|e| CliError::Failed(format!("writing {}: {e}", path.display())))?;
    }
    eprintln!("report written to {}", dir.join("index.html").display());
    Ok(ExitCode::SUCCESS)
}
