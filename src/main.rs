//! `labconsole`: the lab console's one binary. Thin glue: parse the command line into a plain,
//! validated config, then run it. The reusable parts are the library crates.

mod args;
mod backlash;
mod cli;
mod fieldbus;
mod frequency;
mod identify;
mod live;
mod replay;
mod report;
mod serve;
mod sweep;
mod tune;
mod users;

use std::process::ExitCode;

fn main() -> ExitCode {
    match cli::main() {
        Ok(code) => code,
        Err(args::CliError::Usage(msg)) => {
            eprintln!("labconsole: {msg}");
            ExitCode::from(2)
        }
        Err(args::CliError::Failed(msg)) => {
            eprintln!("labconsole: {msg}");
            ExitCode::from(1)
        }
    }
}
