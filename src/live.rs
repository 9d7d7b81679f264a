//! `labconsole run` and `labconsole emulate`: the live rig from the command line.

use crate::args::{failed, run_experiment, usage, CliError, EmulateArgs, RunArgs};
use controller::ethercat::master::{EthercatRig, Fieldbus};
use controller::ethercat::timing::{BusTiming, PeriodStats};
use controller::live::emulator;
use controller::live::inject::{InjectSpec, MAX_INJECTED};
use controller::live::io::{RigIo, SimRig};
use controller::live::plant::{PlantSpec, PlantSpecError};
use controller::live::udp::UdpRig;
use controller::live::{Command, Event, LiveConfig, LiveHandle, LiveRun, RigKey, RunOutcome};
use controller::params::PlantParams;
use controller::rig::RigKind;
use controller::trial::TrialResult;
use server::doc::report;
use std::net::UdpSocket;
use std::process::ExitCode;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Parses `sim` or `udp://HOST:PORT` ([`PlantSpec`]'s sentences, as a usage error).
pub fn parse_plant(s: &str) -> Result<PlantSpec, CliError> {
    s.parse().map_err(|e: PlantSpecError| usage(e.to_string()))
}

/// The rig protocol's key for a plant: read from `--rig-key-file` for a `udp://` plant (which
/// needs one), none for the in-process plant (which takes none).
pub fn rig_key(spec: &PlantSpec, file: Option<&str>) -> Result<Option<RigKey>, CliError> {
    match (spec, file) {
        (PlantSpec::Sim, None) => Ok(None),
        (PlantSpec::Sim | PlantSpec::Ethercat(_), Some(_)) => Err(usage(
            "--rig-key-file is for a rig over UDP (--plant udp://...), not the in-process plant \
             or an EtherCAT chain",
        )),
        (PlantSpec::Ethercat(_), None) => Ok(None),
        (PlantSpec::Udp(_), None) => Err(usage(
            "--plant udp://... needs --rig-key-file PATH: the rig protocol's shared key (the \
             same file as the rig's; e.g. `openssl rand -hex 32 > rig.key; chmod 600 rig.key`)",
        )),
        (PlantSpec::Udp(_), Some(path)) => key_file(path).map(Some),
    }
}

/// Reads a key file, its refusal as a usage error.
fn key_file(path: &str) -> Result<RigKey, CliError> {
    RigKey::from_file(std::path::Path::new(path)).map_err(|e| usage(e.to_string()))
}

/// A rig's I/O, and an EtherCAT chain's cycle timing.
pub type OpenedRig = (Box<dyn RigIo>, Option<Arc<BusTiming>>);

/// Opens the rig's I/O (an EtherCAT chain set up as `fb` says, with its cycle's timing).
pub fn open_rig(
    (spec, fb): (&PlantSpec, &Fieldbus),
    key: Option<&RigKey>,
    kind: RigKind,
    params: PlantParams,
    seed: u64,
    rate_hz: f64,
) -> Result<OpenedRig, CliError> {
    let io: Box<dyn RigIo> = match (spec, key) {
        (PlantSpec::Sim, _) => {
            Box::new(SimRig::new(kind, params, seed, rate_hz).map_err(|e| usage(e.to_string()))?)
        }
        (PlantSpec::Udp(addr), Some(key)) => Box::new(
            UdpRig::connect(kind, *addr, key, Duration::from_secs(3))
                .map_err(|e| CliError::Failed(e.to_string()))?,
        ),
        (PlantSpec::Udp(_), None) => {
            return Err(usage("--plant udp://... needs --rig-key-file PATH"))
        }
        (PlantSpec::Ethercat(iface), _) => {
            let rig = EthercatRig::connect(*iface, params, rate_hz, *fb)
                .map_err(|e| CliError::Failed(e.to_string()))?;
            eprintln!("labconsole: {}", rig.summary());
            let timing = rig.timing();
            return Ok((Box::new(rig), Some(timing)));
        }
    };
    Ok((io, None))
}

/// `labconsole run`: one live run in real time, headless.
pub fn run(a: &RunArgs) -> Result<ExitCode, CliError> {
    let plant = parse_plant(&a.plant)?;
    let key = rig_key(&plant, a.rig_key_file.as_deref())?;
    let exp = run_experiment(a)?;
    let fb = crate::fieldbus::fieldbus(
        &plant,
        exp.kind,
        a.drive_mode.as_deref(),
        a.rig_description.as_deref(),
    )?;
    let (strategy, gains) = exp.strategies[0];
    let injections = parse_injections(&a.inject, exp.kind, false)?;
    let real = plant != PlantSpec::Sim;
    if real && !injections.is_empty() && !a.allow_inject_on_rig {
        return Err(usage(
            "--inject on a rig that is not the in-process plant falsifies its readings for the \
             whole run; add --allow-inject-on-rig to do it anyway (each injection is written \
             into the run's record)",
        ));
    }
    if real {
        // Before the rig is reached its loop delay is not measured: two ticks, a UDP round trip
        // on a quiet network (docs/SAFETY.md).
        controller::envelope::check(exp.kind, &exp.params, exp.rate_hz, strategy, &gains, 2)
            .map_err(|e| usage(e.to_string()))?;
    }
    let (io, timing) = open_rig(
        (&plant, &fb),
        key.as_ref(),
        exp.kind,
        exp.params,
        exp.seed,
        exp.rate_hz,
    )?;
    let mut cfg = LiveConfig::for_rig(exp.kind);
    cfg.rate_hz = exp.rate_hz;
    cfg.strategy = strategy;
    cfg.gains[strategy] = gains;
    cfg.v_max = exp.params.drive.v_max;
    cfg.limits.imu_lag_s = exp.params.sensors.imu_lag;
    let handle = LiveHandle::spawn(cfg, io).map_err(failed)?;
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
    let ended = wait_end(&handle, t0, limit);
    let wall_s = t0.elapsed().as_secs_f64();
    let status = handle.status();
    handle.shutdown();
    let Some(end) = ended? else {
        return Err(CliError::Failed("the run did not end in time".into()));
    };
    let result = TrialResult {
        metrics: end.metrics.finish(),
        runs: Vec::new(),
        simulated_s: end.t_s,
        wall_s,
    };
    let results = [(strategy, result)];
    let outcome = match end.outcome {
        RunOutcome::Completed => "completed",
        RunOutcome::Stopped => "stopped",
        RunOutcome::Faulted => "fault",
    };
    if a.json {
        let doc = RunDoc {
            result: report::result(&exp, &results),
            plant: handle.plant(),
            drive_mode: handle.drive_mode().name(),
            fieldbus: timing.as_ref().and_then(|t| t.stats()).map(FieldbusDoc::of),
            outcome,
            fault: end.fault.map(|f| f.to_string()),
            fault_code: end.fault.map(|f| f.code()),
            r#loop: status.as_ref().map(server::doc::wire::LoopStats::of),
            wall_s,
            injected: &a.inject,
        };
        println!("{}", report::pretty(&doc));
    } else {
        print!("{}", report::tables(&exp, &results, false));
        println!(
            "plant {} ({}) | outcome {outcome} at t = {:.3} s",
            handle.plant(),
            handle.drive_mode().name(),
            end.t_s
        );
        for spec in &a.inject {
            println!("injected: {spec}");
        }
        if let Some(st) = &status {
            print!("{}", report::loop_text(st, wall_s));
        }
    }
    match (end.outcome, end.fault) {
        (RunOutcome::Completed, _) => Ok(ExitCode::SUCCESS),
        (_, Some(f)) => {
            eprintln!("labconsole: the run faulted at t = {:.3} s: {f}", end.t_s);
            Ok(ExitCode::FAILURE)
        }
        _ => Ok(ExitCode::FAILURE),
    }
}

/// `run --json`'s `fieldbus`: the EtherCAT cycle's period as the fieldbus thread measured it.
#[derive(serde::Serialize)]
struct FieldbusDoc {
    cycles: u64,
    period_us: PeriodDoc,
}

#[derive(serde::Serialize)]
struct PeriodDoc {
    p50: f64,
    p99: f64,
    max: f64,
}

impl FieldbusDoc {
    fn of(s: PeriodStats) -> FieldbusDoc {
        FieldbusDoc {
            cycles: s.cycles,
            period_us: PeriodDoc {
                p50: s.p50,
                p99: s.p99,
                max: s.max,
            },
        }
    }
}

/// `run --json`: the metrics document (INTERFACE.md, "Metrics") and where and how the run went.
#[derive(serde::Serialize)]
struct RunDoc<'a> {
    #[serde(flatten)]
    result: server::doc::wire::trials::TrialResult,
    plant: &'a str,
    drive_mode: &'static str,
    #[serde(skip_serializing_if = "Option::is_none")]
    fieldbus: Option<FieldbusDoc>,
    outcome: &'static str,
    fault: Option<String>,
    fault_code: Option<&'static str>,
    #[serde(skip_serializing_if = "Option::is_none")]
    r#loop: Option<server::doc::wire::LoopStats>,
    wall_s: f64,
    injected: &'a [String],
}

/// How a live run ended.
struct End {
    outcome: RunOutcome,
    t_s: f64,
    metrics: controller::trial::MetricsAcc,
    fault: Option<controller::live::Fault>,
}

/// Waits for the run's end (`None` past `limit`), draining the control thread's queues; a
/// refused run or a control thread that stopped is an error.
fn wait_end(handle: &LiveHandle, t0: Instant, limit: Duration) -> Result<Option<End>, CliError> {
    let (mut events, mut tel) = (Vec::new(), Vec::new());
    loop {
        std::thread::sleep(Duration::from_millis(10));
        handle.drain_telemetry(&mut tel);
        tel.clear();
        handle.drain_events(&mut events);
        // Keeps the status ring drained, so the final status is current (the ring holds 5 s).
        let _ = handle.status();
        for e in &events {
            match e {
                Event::RunRefused { why, .. } => {
                    let why = handle
                        .status()
                        .and_then(|s| s.fault)
                        .map_or_else(|| why.to_string(), |f| format!("{why}: {f}"));
                    return Err(CliError::Failed(format!("the run was refused: {why}")));
                }
                Event::RunEnded {
                    outcome,
                    t_s,
                    metrics,
                    fault,
                    ..
                } => {
                    return Ok(Some(End {
                        outcome: *outcome,
                        t_s: *t_s,
                        metrics: *metrics,
                        fault: *fault,
                    }))
                }
                _ => {}
            }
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
            return Ok(None);
        }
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
    let kind = a.setup.kind()?;
    if !(a.rate_hz.is_finite() && (100.0..=10_000.0).contains(&a.rate_hz)) {
        return Err(usage("--rate-hz must be between 100 and 10000"));
    }
    let params = a.setup.plant(kind, controller::presets::DEFAULT_PRESET)?;
    if let Some(d) = a.duration_s {
        if !(d.is_finite() && d > 0.0) {
            return Err(usage("--duration-s must be a positive number of seconds"));
        }
    }
    let start = a
        .initial_joints_deg
        .as_deref()
        .map(|s| initial_joints(s, kind))
        .transpose()?;
    if let Some(iface) = &a.ethercat {
        return emulate_ethercat(a, kind, params, iface, start);
    }
    let injections = parse_injections(&a.inject, kind, true)?;
    let key = key_file(a.rig_key_file.as_deref().ok_or_else(|| {
        usage(
            "emulate needs --rig-key-file PATH: the rig protocol's shared key (the console's \
             --rig-key-file names the same file)",
        )
    })?)?;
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
    let cfg = emulator::EmulatorConfig {
        kind,
        params,
        seed: a.seed,
        rate_hz: a.rate_hz,
        inject: injections,
        key,
        start,
    };
    let stats = emulator::serve(socket, &cfg, || until.is_some_and(|u| t0.elapsed() >= u))
        .map_err(|e| CliError::Failed(e.to_string()))?;
    eprintln!(
        "labconsole: emulator stopped after {} ticks, {} commands, {} rejected datagrams, {} overruns",
        stats.ticks, stats.commands, stats.rejected, stats.overruns
    );
    Ok(ExitCode::SUCCESS)
}

/// `emulate --ethercat IFACE`: the rig's chain of CiA 402 drives on a raw socket.
fn emulate_ethercat(
    a: &EmulateArgs,
    kind: RigKind,
    params: PlantParams,
    iface: &str,
    start: Option<[f64; 3]>,
) -> Result<ExitCode, CliError> {
    use controller::ethercat::{rig::EmulatedRig, serve, socket::RawSocket};
    if a.rig_key_file.is_some() {
        return Err(usage(
            "--rig-key-file is for the UDP emulator; an EtherCAT chain has no key",
        ));
    }
    let drops = a
        .inject
        .iter()
        .map(|s| drop_out(s))
        .collect::<Result<Vec<_>, _>>()?;
    let desc = match &a.rig_description {
        Some(path) => crate::fieldbus::read_description(path, kind)?,
        None => controller::ethercat::description::RigDescription::emulated(kind),
    };
    let socket = RawSocket::open(iface).map_err(|e| {
        usage(format!(
            "--ethercat {iface}: cannot open it for raw Ethernet: {e} (it needs CAP_NET_RAW)"
        ))
    })?;
    let (mut rig, mut chain) = EmulatedRig::new(&desc, params, a.seed, a.rate_hz, start)
        .map_err(|e| usage(e.to_string()))?;
    eprintln!(
        "labconsole: emulating the {} rig's EtherCAT chain (three CiA 402 drives and its {}) on \
         ethercat://{iface} at {} Hz",
        kind.name(),
        if kind == RigKind::Mapaman {
            "IMU"
        } else {
            "tablet"
        },
        a.rate_hz
    );
    let t0 = Instant::now();
    let until = a.duration_s.map(Duration::from_secs_f64);
    let stats = serve::serve(&socket, &mut rig, &mut chain, a.rate_hz, &drops, || {
        until.is_some_and(|u| t0.elapsed() >= u)
    })
    .map_err(|e| CliError::Failed(e.to_string()))?;
    eprintln!(
        "labconsole: emulator stopped after {} ticks ({} on SYNC0), {} frames, {} rejected, {} \
         unsent, {} overruns",
        stats.ticks, stats.on_sync0, stats.frames, stats.rejected, stats.unsent, stats.overruns
    );
    Ok(ExitCode::SUCCESS)
}

/// Parses the EtherCAT emulator's `--inject drop_op:subdevice=N,at_s=T` (N from 1 to 4).
fn drop_out(s: &str) -> Result<controller::ethercat::serve::DropOut, CliError> {
    let bad = || {
        usage(format!(
            "--inject on an EtherCAT chain takes drop_op:subdevice=N,at_s=T (N from 1 to 4, T \
             seconds), not `{}`",
            s.escape_debug()
        ))
    };
    let rest = s.strip_prefix("drop_op:").ok_or_else(bad)?;
    let (mut sub, mut at) = (None, None);
    for kv in rest.split(',') {
        match kv.split_once('=') {
            Some(("subdevice", v)) => sub = v.parse::<usize>().ok().filter(|n| (1..=4).contains(n)),
            Some(("at_s", v)) => at = v.parse::<f64>().ok().filter(|t| t.is_finite() && *t >= 0.0),
            _ => return Err(bad()),
        }
    }
    match (sub, at) {
        (Some(subdevice), Some(at_s)) => {
            Ok(controller::ethercat::serve::DropOut { subdevice, at_s })
        }
        _ => Err(bad()),
    }
}

/// Parses `--initial-joints-deg A,B,C`: three joint angles in degrees, each inside the rig's
/// joint range (the live loop's), in radians.
fn initial_joints(s: &str, kind: RigKind) -> Result<[f64; 3], CliError> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    let bad = || {
        usage(format!(
            "--initial-joints-deg takes three angles in degrees, A,B,C, not `{s}`"
        ))
    };
    if parts.len() != 3 {
        return Err(bad());
    }
    let mut joints = [0.0; 3];
    let ranges = controller::rig::limits::joint_ranges(kind);
    for k in 0..3 {
        let v: f64 = parts[k].parse().map_err(|_| bad())?;
        let (lo, hi) = ranges[k];
        if !v.is_finite() || v.to_radians() < lo || v.to_radians() > hi {
            return Err(usage(format!(
                "--initial-joints-deg: joint {} at {v}° is outside its range [{:.1}°, {:.1}°]",
                k + 1,
                lo.to_degrees(),
                hi.to_degrees()
            )));
        }
        joints[k] = v.to_radians();
    }
    Ok(joints)
}
