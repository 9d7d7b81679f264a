//! `labconsole serve`: options (command line over `--config` TOML over defaults) into a
//! validated `server::Config`, then the tokio runtime and the server until Ctrl-C or SIGTERM.

use crate::args::{usage, CliError, ServeArgs};
use controller::rig::RigKind;
use rand::Rng;
use std::net::SocketAddr;
use std::process::ExitCode;

/// Merges the options: the command line wins over the file, the file over the defaults. Both
/// go through the one type: the file is read as `ServeArgs` (its errors name the line), the
/// command line's options that were given (`None` and empty lists are left out) are laid over
/// the file's table, key by key, and the result is read back as `ServeArgs`.
fn merged(a: &ServeArgs) -> Result<ServeArgs, CliError> {
    let Some(path) = &a.config else {
        return Ok(a.clone());
    };
    let text = std::fs::read_to_string(path)
        .map_err(|e| usage(format!("cannot read the config file {path}: {e}")))?;
    let bad = |e: toml::de::Error| usage(format!("config file {path}: {}", toml_error(&text, &e)));
    toml::from_str::<ServeArgs>(&text).map_err(bad)?;
    let mut table: toml::Table = toml::from_str(&text).map_err(bad)?;
    let ours = toml::Table::try_from(a).map_err(|e| usage(format!("config file {path}: {e}")))?;
    table.extend(ours);
    table.try_into().map_err(bad)
}

/// A config file's error without the file's text: toml's own message quotes the offending
/// line, which may hold the operator token. The line number and the message stay; a message
/// about a line that names a token is replaced by one that quotes nothing.
fn toml_error(text: &str, e: &toml::de::Error) -> String {
    let line = e
        .span()
        .map(|sp| text[..sp.start.min(text.len())].matches('\n').count() + 1);
    let on_token_line = line
        .and_then(|n| text.lines().nth(n - 1))
        .is_some_and(|l| l.to_ascii_lowercase().contains("token"));
    let message = if on_token_line {
        "this line is not a valid setting (its value is not shown: it may be a secret)".to_string()
    } else {
        e.message().trim().to_string()
    };
    match line {
        Some(n) => format!("line {n}: {message}"),
        None => message,
    }
}

/// Checks a token: not empty (an unset variable in a unit or compose file makes
/// `LABCONSOLE_OPERATOR_TOKEN=`), no white space (the header's token is trimmed, so it could
/// never match), and at least 16 characters when the console is reachable beyond loopback.
fn check_token(token: &str, public: bool) -> Result<(), CliError> {
    if token.is_empty() {
        return Err(usage(
            "the operator token is empty (LABCONSOLE_OPERATOR_TOKEN set to nothing?): give a \
             token, or leave the option and the variable out",
        ));
    }
    if token.chars().any(char::is_whitespace) {
        return Err(usage(
            "the operator token has white space in it, which no Authorization header can carry; \
             use letters, digits and punctuation",
        ));
    }
    if public && token.chars().count() < MIN_PUBLIC_TOKEN {
        return Err(usage(format!(
            "the operator token is shorter than {MIN_PUBLIC_TOKEN} characters, too short for a \
             console reachable beyond this machine; leave it out and one is generated"
        )));
    }
    Ok(())
}

/// The shortest operator token a console reachable beyond loopback takes.
const MIN_PUBLIC_TOKEN: usize = 16;

/// Validates the merged options; returns the config and whether a token was generated.
pub fn config(a: &ServeArgs) -> Result<(server::Config, bool), CliError> {
    let m = merged(a)?;
    let limits = limits(&m)?;
    let bind_text = m.bind.unwrap_or_else(|| "127.0.0.1:8080".into());
    let bind: SocketAddr = bind_text.parse().map_err(|_| {
        usage(format!(
            "--bind takes HOST:PORT with an IP address, not `{bind_text}`"
        ))
    })?;
    let rig_name = m.rig.unwrap_or_else(|| "mapaman".into());
    let rig = RigKind::from_name(&rig_name)
        .ok_or_else(|| usage(format!("unknown rig `{rig_name}`; rigs: mapaman, rrr3")))?;
    let plant = m.plant.unwrap_or_else(|| "sim".into());
    let spec = crate::live::parse_plant(&plant)?;
    let rig_key = crate::live::rig_key(&spec, m.rig_key_file.as_deref())?;
    let fieldbus = crate::fieldbus::fieldbus(
        &spec,
        rig,
        m.drive_mode.as_deref(),
        m.rig_description.as_deref(),
    )?;
    let rate_hz = m.rate_hz.unwrap_or(1000.0);
    if !(rate_hz.is_finite() && (100.0..=10_000.0).contains(&rate_hz)) {
        return Err(usage("--rate-hz must be between 100 and 10000"));
    }
    let params = serve_plant(rig, m.preset.as_deref(), &m.set)?;
    if controller::plant::Plant::new(rig, params, 0, rate_hz).is_err() {
        return Err(usage(format!(
            "--rate-hz {rate_hz} must divide the simulated plant's 10 kHz physics rate"
        )));
    }
    for o in &m.allow_origin {
        if !(o.starts_with("http://") || o.starts_with("https://")) || o.ends_with('/') {
            return Err(usage(format!(
                "--allow-origin takes an origin like http://host:port, not `{o}`"
            )));
        }
    }
    for h in &m.allow_host {
        if server::guard::security::split_host(h.trim()).is_none_or(|(_, port)| port.is_some()) {
            return Err(usage(format!(
                "--allow-host takes a host name without a port, like demo.example, not `{h}`"
            )));
        }
    }
    let mut token = m.operator_token.clone().map(|t| t.0);
    if let Some(path) = &m.operator_token_file {
        if token.is_some() {
            return Err(usage(
                "give the operator token with --operator-token or --operator-token-file, not both",
            ));
        }
        token = Some(token_file(path)?);
    }
    let tls = match (m.tls_cert, m.tls_key) {
        (Some(cert), Some(key)) => {
            let t = server::service::state::TlsFiles {
                cert: cert.into(),
                key: key.into(),
            };
            server::edge::net::tls_acceptor(&t.cert, &t.key).map_err(usage)?;
            Some(t)
        }
        (None, None) => None,
        _ => return Err(usage("--tls-cert and --tls-key go together")),
    };
    let foxglove_text = m.foxglove.unwrap_or_else(|| "127.0.0.1:8765".into());
    let foxglove = match foxglove_text.as_str() {
        "off" => None,
        a => Some(a.parse::<SocketAddr>().map_err(|_| {
            usage(format!(
                "--foxglove takes HOST:PORT with an IP address, or `off`, not `{a}`"
            ))
        })?),
    };
    // Reachable beyond this machine: by the HTTP bind or by the Foxglove endpoint's.
    let public = !bind.ip().is_loopback() || foxglove.is_some_and(|a| !a.ip().is_loopback());
    if let Some(t) = &token {
        check_token(t, public)?;
    }
    let mut generated = false;
    if token.is_none() && public {
        let mut rng = rand::rng();
        token = Some(
            (0..32)
                .map(|_| format!("{:x}", rng.random_range(0..16u8)))
                .collect(),
        );
        generated = true;
    }
    Ok((
        server::Config {
            bind,
            rig,
            plant,
            rate_hz,
            db: m.db.unwrap_or_else(|| "labconsole.sqlite".into()).into(),
            operator_token: token.map(server::guard::security::Secret::new),
            anonymous_viewers: on_off(m.anonymous_viewers.as_deref(), "--anonymous-viewers", true)?,
            lease: secs_in(m.lease_s, "--lease-s", 10.0..=86_400.0, 900.0)?,
            lease_idle: secs_in(m.lease_idle_s, "--lease-idle-s", 5.0..=86_400.0, 60.0)?,
            lease_gains: match m.lease_gains.as_deref() {
                None | Some("keep") => server::doc::wire::people::LeaseGains::Keep,
                Some("defaults") => server::doc::wire::people::LeaseGains::Defaults,
                Some(other) => {
                    return Err(usage(format!(
                        "--lease-gains takes keep or defaults, not `{}`",
                        trajectories::quote(other)
                    )))
                }
            },
            audit_keep_days: match m.audit_keep_days {
                None => 365,
                Some(n) if (1..=36_500).contains(&n) => n,
                Some(_) => return Err(usage("--audit-keep-days must be between 1 and 36500")),
            },
            allow_origin: m.allow_origin,
            body_limit: 1 << 20,
            max_queued_trials: 16,
            max_csv_rows: trajectories::MAX_CSV_ROWS,
            allow_host: m.allow_host,
            tls,
            limits,
            foxglove,
            params,
            rig_key,
            fieldbus,
        },
        generated,
    ))
}

/// The simulated plant of `serve`: the preset (default: the default preset) with `--set` on
/// top; gains are not plant parameters here (the console sets them over REST).
fn serve_plant(
    rig: RigKind,
    preset: Option<&str>,
    set: &[String],
) -> Result<controller::params::PlantParams, CliError> {
    for kv in set {
        let (k, _) = crate::args::parse_set(kv)?;
        if k.contains('.') {
            return Err(usage(format!(
                "--set {}: serve takes plant parameters; set gains with PUT /api/gains",
                trajectories::quote(k)
            )));
        }
    }
    crate::args::preset_plant(rig, preset, controller::presets::DEFAULT_PRESET, set)
}

/// The operator token from a file: its first line, trimmed; empty or unreadable is a usage
/// error.
fn token_file(path: &str) -> Result<String, CliError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| usage(format!("--operator-token-file {path}: cannot read it: {e}")))?;
    let token = text.lines().next().unwrap_or("").trim();
    if token.is_empty() {
        return Err(usage(format!(
            "--operator-token-file {path}: its first line is empty; write the token there"
        )));
    }
    Ok(token.to_string())
}

/// `on` or `off`.
fn on_off(v: Option<&str>, name: &str, default: bool) -> Result<bool, CliError> {
    match v {
        None => Ok(default),
        Some("on") => Ok(true),
        Some("off") => Ok(false),
        Some(other) => Err(usage(format!(
            "{name} takes on or off, not `{}`",
            trajectories::quote(other)
        ))),
    }
}

/// A duration option in seconds within `range`.
fn secs_in(
    v: Option<f64>,
    name: &str,
    range: std::ops::RangeInclusive<f64>,
    default: f64,
) -> Result<std::time::Duration, CliError> {
    match v {
        None => Ok(std::time::Duration::from_secs_f64(default)),
        Some(s) if s.is_finite() && range.contains(&s) => Ok(std::time::Duration::from_secs_f64(s)),
        Some(_) => Err(usage(format!(
            "{name} must be between {} and {} seconds",
            range.start(),
            range.end()
        ))),
    }
}

/// The limits from the options, over the defaults.
fn limits(m: &ServeArgs) -> Result<server::guard::limits::Limits, CliError> {
    let mut l = server::guard::limits::Limits::default();
    if let Some(n) = m.max_ws_clients {
        if !(1..=100_000).contains(&n) {
            return Err(usage("--max-ws-clients must be between 1 and 100000"));
        }
        l.max_ws_clients = n;
    }
    if let Some(n) = m.max_connections {
        if !(1..=1_000_000).contains(&n) {
            return Err(usage("--max-connections must be between 1 and 1000000"));
        }
        l.max_connections = n;
    }
    if let Some(n) = m.max_connections_per_address {
        if !(1..=l.max_connections).contains(&n) {
            return Err(usage(format!(
                "--max-connections-per-address must be between 1 and --max-connections ({})",
                l.max_connections
            )));
        }
        l.max_connections_per_address = n;
    } else {
        l.max_connections_per_address = l.max_connections_per_address.min(l.max_connections);
    }
    if let Some(n) = m.max_recordings {
        if n > 100_000 {
            return Err(usage("--max-recordings must be between 0 and 100000"));
        }
        l.max_recordings = n;
    }
    if let Some(n) = m.mutation_rate_limit {
        l.mutation_rate_limit = n;
    }
    let secs = |v: Option<f64>, name: &str, default: std::time::Duration| match v {
        None => Ok(default),
        Some(s) if s.is_finite() && (0.1..=3600.0).contains(&s) => {
            Ok(std::time::Duration::from_secs_f64(s))
        }
        Some(_) => Err(usage(format!(
            "{name} must be between 0.1 and 3600 seconds"
        ))),
    };
    l.header_read_timeout = secs(
        m.header_read_timeout_s,
        "--header-read-timeout-s",
        l.header_read_timeout,
    )?;
    l.ws_send_timeout = secs(
        m.ws_send_timeout_s,
        "--ws-send-timeout-s",
        l.ws_send_timeout,
    )?;
    l.write_stall_timeout = secs(
        m.write_stall_timeout_s,
        "--write-stall-timeout-s",
        l.write_stall_timeout,
    )?;
    Ok(l)
}

/// Whether the store at `db` has people (`labconsole users`); a store that cannot be read
/// has none here (the server reports why when it opens it).
fn has_people(db: &std::path::Path) -> bool {
    server::store::Store::open(db)
        .and_then(|s| s.users())
        .is_ok_and(|u| !u.is_empty())
}

/// Runs the console until Ctrl-C or SIGTERM.
pub fn serve(a: &ServeArgs) -> Result<ExitCode, CliError> {
    let (mut cfg, mut generated) = config(a)?;
    // A lecture hall of viewers (--max-ws-clients, 2048) and the connections beside them need
    // more descriptors than the usual soft limit of 1024.
    controller::live::os::raise_fd_limit();
    // A console with people needs no generated operator token: its people sign in.
    if generated && has_people(&cfg.db) {
        cfg.operator_token = None;
        generated = false;
    }
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(|e| CliError::Failed(format!("cannot start the runtime: {e}")))?;
    rt.block_on(async move {
        let listener = tokio::net::TcpListener::bind(cfg.bind)
            .await
            .map_err(|e| CliError::Failed(format!("cannot listen on {}: {e}", cfg.bind)))?;
        let addr = listener
            .local_addr()
            .map_err(|e| CliError::Failed(e.to_string()))?;
        if cfg.tls.is_none() && cfg.foxglove.is_some_and(|f| !f.ip().is_loopback()) {
            eprintln!(
                "labconsole: WARNING: the Foxglove endpoint listens on {}, beyond this machine, \
                 without TLS: tokens and telemetry cross the network in clear text (docs/SECURITY.md).",
                cfg.foxglove.map(|f| f.to_string()).unwrap_or_default()
            );
        }
        if cfg.tls.is_none() && !addr.ip().is_loopback() {
            eprintln!(
                "labconsole: WARNING: listening on {addr}, beyond this machine, without TLS: \
                 the operator token and all traffic cross the network in clear text. Serve \
                 HTTPS with --tls-cert and --tls-key, or put a TLS reverse proxy in front \
                 (docs/SECURITY.md)."
            );
        }
        let scheme = if cfg.tls.is_some() { "https" } else { "http" };
        println!(
            "labconsole: {} on {} at {scheme}://{addr}",
            cfg.rig.name(),
            cfg.plant
        );
        if generated {
            // Printed once, here, and never logged.
            if let Some(t) = &cfg.operator_token {
                println!(
                    "labconsole: operator token (needed to control the rig): {}",
                    t.expose()
                );
            }
        }
        use std::io::Write as _;
        let _ = std::io::stdout().flush();
        server::serve(cfg, listener, shutdown_signal())
            .await
            .map_err(|e| CliError::Failed(e.to_string()))
    })?;
    Ok(ExitCode::SUCCESS)
}

async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        if let Ok(mut s) = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        {
            s.recv().await;
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {}
        _ = term => {}
    }
}
