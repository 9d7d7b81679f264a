//! `labconsole run` and `labconsole emulate`: the live rig from the command line.

use crate::args::{parse_set, run_experiment, usage, CliError, EmulateArgs, RunArgs};
use controller::live::emulator;
use controller::live::inject::{InjectSpec, MAX_INJECTED};
use controller::live::io::{RigIo, SimRig, UdpRig};
use controller::live::plant::{PlantSpec, PlantSpecError};
use controller::live::{Command, Event, LiveConfig, LiveHandle, LiveRun, RunOutcome};
use controller::params::PlantParams;
use controller::rig::RigKind;
use controller::trial::TrialResult;
use serde_json::json;
use server::report;
use std::net::UdpSocket;
use std::process::ExitCode;
use std::time::{Duration, Instant};

/// Parses `sim` or `udp://HOST:PORT` ([`PlantSpec`]'s sentences, as a usage error).
pub fn parse_plant(s: &str) -> Result<PlantSpec, CliError> {
    s.parse().map_err(|e: PlantSpecError| usage(e.to_string()))
}

/// Opens the rig's I/O.
pub fn open_rig(
    spec: &PlantSpec,
    kind: RigKind,
    params: PlantParams,
    seed: u64,
    rate_hz: f64,
) -> Result<Box<dyn RigIo>, CliError> {
    Ok(match spec {
        PlantSpec::Sim => {
            Box::new(SimRig::new(kind, params, seed, rate_hz).map_err(|e| usage(e.to_string()))?)
        }
        PlantSpec::Udp(addr) => Box::new(
            UdpRig::connect(kind, *addr, Duration::from_secs(3)).map_err(CliError::Failed)?,
        ),
    })
}

/// `labconsole run`: one live run in real time, headless.
pub fn run(a: &RunArgs) -> Result<ExitCode, CliError> {
    let plant = parse_plant(&a.plant)?;
    let exp = run_experiment(a)?;
    let (strategy, gains) = exp.strategies[0];
    let io = open_rig(&plant, exp.kind, exp.params, exp.seed, exp.rate_hz)?;
    let mut cfg = LiveConfig::for_rig(exp.kind);
    cfg.rate_hz = exp.rate_hz;
    cfg.strategy = strategy;
    cfg.gains[strategy] = gains;
    cfg.v_max = exp.params.drive.v_max;
    cfg.limits.imu_lag_s = exp.params.sensors.imu_lag;
    let injections = parse_injections(&a.inject, exp.kind, false)?;
    let handle = LiveHandle::spawn(cfg, io).map_err(CliError::Failed)?;
    for spec in injections {
        handle
            .send(Command::Inject(spec))
            .map_err(|_| CliError::Failed("the control thread did not take a fault".into()))?;
    }
    let t0 = Instant::now();
    let run = Box::new(LiveRun {
        id: 1,
        plan: controller::rig::Plan::clone(&exp.plan),
        strategy: None,
    });
    handle
        .send(Command::Start(run))
        .map_err(|_| CliError::Failed("the control thread did not take the run".into()))?;
    // Approach move, the trajectory, and some slack.
    let limit = Duration::from_secs_f64(exp.plan.traj.duration() + 30.0);
    let (mut events, mut tel) = (Vec::new(), Vec::new());
    let ended = loop {
        std::thread::sleep(Duration::from_millis(10));
        handle.drain_telemetry(&mut tel);
        tel.clear();
        handle.drain_events(&mut events);
        // Keeps the status ring drained, so the final status is current (the ring holds 5 s).
        let _ = handle.status();
        if let Some(e) = events.iter().find_map(|e| match e {
            Event::RunEnded {
                outcome,
                t_s,
                metrics,
                fault,
                ..
            } => Some((*outcome, *t_s, *metrics, *fault)),
            _ => None,
        }) {
            break Some(e);
        }
        events.clear();
        if !handle.alive() {
            let why = handle.status().and_then(|s| s.fault).map_or_else(
                || "the control thread stopped".to_string(),
                |f| f.to_string(),
            );
            return Err(CliError::Failed(why));
        }
        if t0.elapsed() > limit {
            break None;
        }
    };
    let wall_s = t0.elapsed().as_secs_f64();
    let status = handle.status();
    handle.shutdown();
    let Some((outcome, t_s, metrics, fault)) = ended else {
        return Err(CliError::Failed("the run did not end in time".into()));
    };
    let result = TrialResult {
        metrics: metrics.finish(),
        runs: Vec::new(),
        simulated_s: t_s,
        wall_s,
    };
    let results = [(strategy, result)];
    let outcome_name = match outcome {
        RunOutcome::Completed => "completed",
        RunOutcome::Stopped => "stopped",
        RunOutcome::Faulted => "fault",
    };
    if a.json {
        let mut doc = report::json(&exp, &results);
        doc["plant"] = json!(handle.plant());
        doc["outcome"] = json!(outcome_name);
        doc["fault"] = json!(fault.map(|f| f.to_string()));
        if let Some(st) = &status {
            doc["loop"] = report::loop_json(st);
        }
        doc["wall_s"] = json!(wall_s);
        println!("{}", report::pretty(&doc));
    } else {
        print!("{}", report::tables(&exp, &results, false));
        println!(
            "plant {} | outcome {outcome_name} at t = {t_s:.3} s",
            handle.plant()
        );
        if let Some(st) = &status {
            print!("{}", report::loop_text(st, wall_s));
        }
    }
    match (outcome, fault) {
        (RunOutcome::Completed, _) => Ok(ExitCode::SUCCESS),
        (_, Some(f)) => {
            eprintln!("labconsole: the run faulted at t = {t_s:.3} s: {f}");
            Ok(ExitCode::FAILURE)
        }
        _ => Ok(ExitCode::FAILURE),
    }
}

/// Parses `--inject` specs for rig `kind`; link kinds only where `link` (the emulator).
fn parse_injections(
    specs: &[String],
    kind: RigKind,
    link: bool,
) -> Result<Vec<InjectSpec>, CliError> {
    if specs.len() > MAX_INJECTED {
        return Err(usage(format!("at most {MAX_INJECTED} --inject faults")));
    }
    specs
        .iter()
        .map(|s| {
            let spec = InjectSpec::parse(s).map_err(|e| usage(format!("--inject {s}: {e}")))?;
            spec.check_rig(kind)
                .map_err(|e| usage(format!("--inject {s}: {e}")))?;
            if spec.kind == controller::live::inject::InjectKind::Panic && link {
                return Err(usage(format!(
                    "--inject {s}: the panic fault is for the console's in-process plant"
                )));
            }
            if spec.kind.is_link() && !link {
                return Err(usage(format!(
                    "--inject {s}: link faults ({}) are injected by `labconsole emulate`",
                    spec.kind.name()
                )));
            }
            Ok(spec)
        })
        .collect()
}

/// `labconsole emulate`: the simulated plant behind the rig protocol, until killed.
pub fn emulate(a: &EmulateArgs) -> Result<ExitCode, CliError> {
    let kind = RigKind::from_name(&a.rig)
        .ok_or_else(|| usage(format!("unknown rig `{}`; rigs: mapaman, rrr3", a.rig)))?;
    if !(a.rate_hz.is_finite() && (100.0..=10_000.0).contains(&a.rate_hz)) {
        return Err(usage("--rate-hz must be between 100 and 10000"));
    }
    let mut params = controller::presets::preset(
        a.preset
            .as_deref()
            .unwrap_or(controller::presets::DEFAULT_PRESET),
    )
    .map_err(|e| usage(format!("--preset: {e}")))?
    .params(kind);
    for kv in &a.set {
        let (k, v) = parse_set(kv)?;
        params.set(k, v).map_err(usage)?;
    }
    if let Some(d) = a.duration_s {
        if !(d.is_finite() && d > 0.0) {
            return Err(usage("--duration-s must be a positive number of seconds"));
        }
    }
    let injections = parse_injections(&a.inject, kind, true)?;
    let socket = UdpSocket::bind(&a.listen)
        .map_err(|e| usage(format!("cannot listen on {}: {e}", a.listen)))?;
    let local = socket
        .local_addr()
        .map_err(|e| CliError::Failed(e.to_string()))?;
    eprintln!(
        "labconsole: emulating the {} rig on udp://{local} at {} Hz",
        kind.name(),
        a.rate_hz
    );
    let t0 = Instant::now();
    let until = a.duration_s.map(Duration::from_secs_f64);
    let stats = emulator::serve(socket, kind, params, a.seed, a.rate_hz, &injections, || {
        until.is_some_and(|u| t0.elapsed() >= u)
    })
    .map_err(CliError::Failed)?;
    eprintln!(
        "labconsole: emulator stopped after {} ticks, {} commands, {} rejected datagrams, {} overruns",
        stats.ticks, stats.commands, stats.rejected, stats.overruns
    );
    Ok(ExitCode::SUCCESS)
}
