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
    let bad = |e: &dyn std::fmt::Display| usage(format!("config file {path}: {e}"));
    let text = std::fs::read_to_string(path)
        .map_err(|e| usage(format!("cannot read the config file {path}: {e}")))?;
    toml::from_str::<ServeArgs>(&text).map_err(|e| bad(&e))?;
    let mut table: toml::Table = toml::from_str(&text).map_err(|e| bad(&e))?;
    table.extend(toml::Table::try_from(a).map_err(|e| bad(&e))?);
    table.try_into().map_err(|e| bad(&e))
}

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
    let rig_key = crate::live::rig_key(
        &crate::live::parse_plant(&plant)?,
        m.rig_key_file.as_deref(),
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
    let mut token = m.operator_token.filter(|t| !t.is_empty());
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
    let mut generated = false;
    if token.is_none() && !bind.ip().is_loopback() {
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
            operator_token: token,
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
    Ok(l)
}

/// Runs the console until Ctrl-C or SIGTERM.
pub fn serve(a: &ServeArgs) -> Result<ExitCode, CliError> {
    let (cfg, generated) = config(a)?;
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
                println!("labconsole: operator token (needed to control the rig): {t}");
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
