//! `labconsole serve`: options (command line over `--config` TOML over defaults) into a
//! validated `server::Config`, then the tokio runtime and the server until Ctrl-C or SIGTERM.

use crate::cli::{usage, CliError, ServeArgs};
use controller::rig::RigKind;
use rand::Rng;
use std::net::SocketAddr;
use std::process::ExitCode;

/// Merges the options: the command line wins over the file, the file over the defaults.
fn merged(a: &ServeArgs) -> Result<ServeArgs, CliError> {
    let file: ServeArgs = match &a.config {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .map_err(|e| usage(format!("cannot read the config file {path}: {e}")))?;
            toml::from_str(&text).map_err(|e| usage(format!("config file {path}: {e}")))?
        }
        None => ServeArgs::default(),
    };
    Ok(ServeArgs {
        bind: a.bind.clone().or(file.bind),
        rig: a.rig.clone().or(file.rig),
        plant: a.plant.clone().or(file.plant),
        rate_hz: a.rate_hz.or(file.rate_hz),
        db: a.db.clone().or(file.db),
        operator_token: a.operator_token.clone().or(file.operator_token),
        allow_origin: if a.allow_origin.is_empty() {
            file.allow_origin
        } else {
            a.allow_origin.clone()
        },
        config: None,
    })
}

/// Validates the merged options; returns the config and whether a token was generated.
pub fn config(a: &ServeArgs) -> Result<(server::Config, bool), CliError> {
    let m = merged(a)?;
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
    crate::live::parse_plant(&plant)?;
    let rate_hz = m.rate_hz.unwrap_or(1000.0);
    if !(rate_hz.is_finite() && (100.0..=10_000.0).contains(&rate_hz)) {
        return Err(usage("--rate-hz must be between 100 and 10000"));
    }
    if controller::plant::Plant::new(
        rig,
        controller::params::PlantParams::for_rig(rig),
        0,
        rate_hz,
    )
    .is_err()
    {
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
    let mut token = m.operator_token.filter(|t| !t.is_empty());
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
        },
        generated,
    ))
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
        println!(
            "labconsole: {} on {} at http://{addr}",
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
            .map_err(CliError::Failed)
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
