//! The command line's entry point: parses the arguments (`args`) and runs the command.

use crate::args::{experiment, Cli, CliError, Command, ServeArgs};
use clap::Parser;
use controller::experiment::workers;
use server::doc::report;
use std::process::ExitCode;

/// Entry point after `main`.
pub fn main() -> Result<ExitCode, CliError> {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            // clap prints help and version to stdout (exit 0) and usage errors to stderr (2).
            let _ = e.print();
            return Ok(ExitCode::from(e.exit_code() as u8));
        }
    };
    let (exp, compare) = match &cli.command {
        None => return crate::serve::serve(&ServeArgs::default()),
        Some(Command::Serve(a)) => return crate::serve::serve(a),
        Some(Command::Trial(t)) => match &t.from_trial {
            Some(src) => {
                let exp = crate::replay::experiment(src)?;
                let several = exp.strategies.len() > 1;
                (exp, several)
            }
            None => (experiment(&t.common, Some(&t.strategy))?, false),
        },
        Some(Command::Compare(c)) => match &c.report {
            Some(dir) => {
                return crate::report::compare(&experiment(&c.common, None)?, c.common.json, dir)
            }
            None => (experiment(&c.common, None)?, true),
        },
        Some(Command::Run(r)) => return crate::live::run(r),
        Some(Command::Emulate(e)) => return crate::live::emulate(e),
        Some(Command::Identify(a)) => return crate::identify::run(a),
        Some(Command::Sweep(a)) => return crate::sweep::run(a),
        Some(Command::Tune(a)) => return crate::tune::run(a),
        Some(Command::Users(a)) => return crate::users::run(a),
    };
    let results = exp.run(workers(), |_, _| {})?;
    let json = match &cli.command {
        Some(Command::Trial(t)) => t.common.json,
        Some(Command::Compare(c)) => c.common.json,
        _ => false,
    };
    if json {
        println!("{}", report::pretty(&report::result(&exp, &results)));
    } else {
        print!("{}", report::tables(&exp, &results, compare));
    }
    Ok(ExitCode::SUCCESS)
}
