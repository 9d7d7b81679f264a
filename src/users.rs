//! `labconsole users`: the people of a console, in its store. A running console reads them
//! again every two seconds, so a change here takes effect there without a restart.

use crate::args::{failed, usage, CliError, UsersAction, UsersArgs};
use server::doc::wire::people::{NewToken, Role};
use server::service::people::{digest, new_token, LOCAL, OPERATOR};
use server::store::Store;
use std::process::ExitCode;

/// Names the console uses for itself or its single-person modes.
const RESERVED: [&str; 4] = [OPERATOR, LOCAL, "console", "nobody"];

/// Runs a `users` action.
pub fn run(a: &UsersArgs) -> Result<ExitCode, CliError> {
    let db = a.db.clone().unwrap_or_else(|| "labconsole.sqlite".into());
    let store = Store::open(std::path::Path::new(&db)).map_err(failed)?;
    match &a.action {
        UsersAction::Add { name, role, url } => {
            check_name(name)?;
            let role = Role::from_name(role).ok_or_else(|| {
                usage(format!(
                    "--role takes admin, operator or viewer, not `{}`",
                    trajectories::quote(role)
                ))
            })?;
            let url = console_url(url.as_deref())?;
            let token = new_token();
            if !store
                .add_user(name, role, &digest(&token))
                .map_err(failed)?
            {
                return Err(usage(format!(
                    "`{name}` is taken; pick another name, or `users rotate {name}` for a new token"
                )));
            }
            print_token(a.json, name, role, token, &url);
        }
        UsersAction::Rotate { name, url } => {
            let url = console_url(url.as_deref())?;
            let row = store
                .user(name)
                .map_err(failed)?
                .ok_or_else(|| no_one(name))?;
            let token = new_token();
            if !store.rotate_user(name, &digest(&token)).map_err(failed)? {
                return Err(no_one(name));
            }
            print_token(a.json, name, row.role, token, &url);
        }
        UsersAction::Remove { name } => {
            if !store.remove_user(name).map_err(failed)? {
                return Err(no_one(name));
            }
            if a.json {
                println!(
                    "{{\"removed\": {}}}",
                    serde_json::to_string(name).map_err(failed)?
                );
            } else {
                println!("removed {name}");
            }
        }
        UsersAction::List => {
            let rows: Vec<_> = store
                .users()
                .map_err(failed)?
                .iter()
                .map(|u| u.doc())
                .collect();
            if a.json {
                println!("{}", serde_json::to_string_pretty(&rows).map_err(failed)?);
            } else if rows.is_empty() {
                println!("no people: the console is in single-operator mode (--operator-token)");
            } else {
                println!("{:<24} {:<9} since", "name", "role");
                for r in rows {
                    println!("{:<24} {:<9} {}", r.name, r.role.name(), r.since);
                }
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn no_one(name: &str) -> CliError {
    usage(format!(
        "there is no `{}` (labconsole users list)",
        trajectories::quote(name)
    ))
}

/// A person's name: 1 to 64 of letters, digits, `.`, `_` and `-`, not one the console uses.
fn check_name(name: &str) -> Result<(), CliError> {
    let ok = !name.is_empty()
        && name.len() <= 64
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b'-'));
    if !ok {
        return Err(usage(format!(
            "a name is 1 to 64 letters, digits, `.`, `_` or `-`, not `{}`",
            trajectories::quote(name)
        )));
    }
    if RESERVED.contains(&name) {
        return Err(usage(format!(
            "`{name}` is a name the console uses itself; pick another"
        )));
    }
    Ok(())
}

/// The console's URL for the sign-in link: http or https, no path, query or fragment.
fn console_url(url: Option<&str>) -> Result<String, CliError> {
    let url = url.unwrap_or("http://127.0.0.1:8080").trim_end_matches('/');
    let rest = url
        .strip_prefix("http://")
        .or_else(|| url.strip_prefix("https://"));
    let ok = rest
        .is_some_and(|r| !r.is_empty() && !r.contains(['/', '?', '#', ' ', '@']) && r.is_ascii());
    if !ok {
        return Err(usage(format!(
            "--url takes the console's address like https://lab.example:8080, not `{}`",
            trajectories::quote(url)
        )));
    }
    Ok(url.to_string())
}

fn print_token(json: bool, name: &str, role: Role, token: String, url: &str) {
    // The token rides in the fragment: browsers never send it to a server, and the page
    // exchanges it for a session cookie and removes it from the address bar.
    let doc = NewToken {
        name: name.to_string(),
        role,
        sign_in_url: format!("{url}/#sign-in={token}"),
        token,
    };
    if json {
        println!("{}", serde_json::to_string_pretty(&doc).unwrap_or_default());
    } else {
        println!(
            "{} ({}): token (shown once): {}",
            doc.name,
            role.name(),
            doc.token
        );
        println!("sign-in link: {}", doc.sign_in_url);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_and_urls_are_checked() {
        assert!(check_name("ada.l-1_b").is_ok());
        for bad in ["", "a b", "operator", "console", "x/y", &"a".repeat(65)] {
            assert!(check_name(bad).is_err(), "{bad}");
        }
        assert_eq!(
            console_url(Some("https://lab.example:8080/")).unwrap(),
            "https://lab.example:8080"
        );
        for bad in [
            "ftp://x",
            "http://",
            "http://a/b",
            "http://a?b",
            "javascript:alert(1)",
        ] {
            assert!(console_url(Some(bad)).is_err(), "{bad}");
        }
    }
}
