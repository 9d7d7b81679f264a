//! The command line's arguments (clap) and their validation into configs: exit code 2 with a
//! sentence on bad input. The commands (`cli`, `live`, `serve`, `replay`) import from here;
//! this module imports none of them.

use clap::{Args, Parser, Subcommand};
use controller::experiment::{
    build_spec, default_trajectory, Experiment, ExperimentInput, MAX_REPEATS,
};
use controller::rig::RigKind;

/// How a command failed.
#[derive(Debug)]
pub enum CliError {
    /// The user's input is wrong: exit code 2.
    Usage(String),
    /// The work itself failed: exit code 1.
    Failed(String),
}

impl From<controller::experiment::ExperimentError> for CliError {
    /// The one conversion of an experiment's error: the user's input (exit 2) or the work
    /// (exit 1), with its sentence.
    fn from(e: controller::experiment::ExperimentError) -> CliError {
        if e.is_input() {
            CliError::Usage(e.to_string())
        } else {
            CliError::Failed(e.to_string())
        }
    }
}

#[derive(Parser, Debug)]
#[command(
    name = "labconsole",
    version,
    about = "Lab console for real-time robot control experiments (MaPaMan-I, planar 3-RRR)"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Option<Command>,
}

// Parsed once per process: the size of `Serve`'s options does not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Subcommand, Debug)]
pub enum Command {
    /// Start the console: control thread, HTTP server and dashboard (the default command).
    Serve(ServeArgs),
    /// Run trials of one strategy faster than real time on the simulated plant; print metrics.
    Trial(TrialArgs),
    /// Run every strategy of a rig on one trajectory; print the paper-style tables.
    Compare(CompareArgs),
    /// One live run in real time on the rig (simulated in-process, or over UDP); headless.
    Run(RunArgs),
    /// Serve the simulated plant behind the rig wire protocol (UDP), in real time.
    Emulate(EmulateArgs),
    /// Fit plant parameters to a metrics table (the papers' or a `compare --json` document).
    Identify(IdentifyArgs),
    /// Run a sweep over gains, plant parameters, trajectories and seeds (docs/SWEEPS.md);
    /// `sweep merge` joins the shards of one.
    Sweep(SweepArgs),
    /// Tune a strategy's gains for the worst (or mean) truth RMS over a robustness set of
    /// plant variants, never proposing gains that trip the live rig's safety checks.
    Tune(TuneArgs),
    /// The people of a console and their roles: add (prints a one-time token and sign-in
    /// link), list, remove, rotate.
    Users(UsersArgs),
}

/// `labconsole users`.
#[derive(Args, Debug)]
pub struct UsersArgs {
    /// What to do.
    #[command(subcommand)]
    pub action: UsersAction,
    /// The console's store (as `serve --db`) [default: labconsole.sqlite].
    #[arg(long, global = true)]
    pub db: Option<String>,
    /// Print JSON.
    #[arg(long, global = true)]
    pub json: bool,
}

/// A `users` action.
#[derive(Subcommand, Debug)]
pub enum UsersAction {
    /// Add a person; prints their token (once: the store keeps only its SHA-256) and a
    /// sign-in link.
    Add {
        /// Their name (letters, digits, `.`, `_`, `-`; at most 64).
        name: String,
        /// `admin`, `operator` or `viewer`.
        #[arg(long)]
        role: String,
        /// The console's address, for the sign-in link [default: http://127.0.0.1:8080].
        #[arg(long = "url")]
        url: Option<String>,
    },
    /// List the people and their roles.
    List,
    /// Remove a person: their token and sessions stop working (a running console notices
    /// within two seconds), and a lease they hold passes on.
    Remove {
        /// Their name.
        name: String,
    },
    /// Give a person a new token: the old one and its sessions stop working.
    Rotate {
        /// Their name.
        name: String,
        /// The console's address, for the sign-in link [default: http://127.0.0.1:8080].
        #[arg(long = "url")]
        url: Option<String>,
    },
}

#[derive(Args, Debug)]
pub struct TuneArgs {
    #[command(flatten)]
    pub setup: PlantArgs,
    /// The strategy whose gains are tuned.
    #[arg(long, default_value = "dual")]
    pub strategy: String,
    /// Trajectory spec (default as for `trial`).
    #[arg(long)]
    pub trajectory: Option<String>,
    /// The robustness set: plant parameters over ranges, `KEY=LO..HI,KEY=V` (e.g.
    /// `backlash_deg=0.5..2,mech_seed=1..3`).
    #[arg(long, value_name = "KEY=LO..HI,...")]
    pub robust: String,
    /// `worst` or `mean` truth RMS over the variants.
    #[arg(long, default_value = "worst")]
    pub objective: String,
    /// The gains tuned, comma-separated [default: the strategy's outer-loop gains].
    #[arg(long, value_delimiter = ',', value_name = "G1,G2,...")]
    pub gains: Vec<String>,
    /// Nelder–Mead iterations (1 to 500).
    #[arg(long, default_value_t = 20)]
    pub iterations: u64,
    /// Runs per variant and candidate.
    #[arg(long, default_value_t = 1)]
    pub repeats: u32,
    /// Seed of the search's runs.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Held-out variants, drawn in the ranges with other seeds (1 to 100).
    #[arg(long = "held-out", default_value_t = 4)]
    pub held_out: usize,
    /// Print one JSON document (with the whole trace) instead of text.
    #[arg(long)]
    pub json: bool,
}

#[derive(Args, Debug)]
#[command(args_conflicts_with_subcommands = true)]
pub struct SweepArgs {
    #[command(subcommand)]
    pub command: Option<SweepCommand>,
    /// The sweep spec (TOML; see docs/SWEEPS.md).
    #[arg(value_name = "SPEC.toml")]
    pub spec: Option<std::path::PathBuf>,
    /// Output directory (created if missing): `results.parquet` and `summary.txt`; points
    /// already in it are skipped (resume).
    #[arg(long, value_name = "DIR")]
    pub out: Option<std::path::PathBuf>,
    /// Run only shard I of N (0 <= I < N): the points whose index is I modulo N.
    #[arg(long, value_name = "I/N", conflicts_with = "slurm")]
    pub shard: Option<String>,
    /// Write `DIR/submit.sh` (a Slurm job array of `--shards` tasks and the merge as a
    /// dependent job) instead of running.
    #[arg(long)]
    pub slurm: bool,
    /// Shards of the Slurm job array, with `--slurm`.
    #[arg(long, default_value_t = 4, requires = "slurm")]
    pub shards: u32,
    /// Worker threads [default: every core].
    #[arg(long)]
    pub jobs: Option<usize>,
}

#[derive(Subcommand, Debug)]
pub enum SweepCommand {
    /// Merge shards' output directories (same spec, same version) into one.
    Merge(SweepMergeArgs),
}

#[derive(Args, Debug)]
pub struct SweepMergeArgs {
    /// Output directory of the merged table.
    #[arg(long, value_name = "DIR")]
    pub out: std::path::PathBuf,
    /// The shards' output directories.
    #[arg(value_name = "PART_DIR", required = true)]
    pub parts: Vec<std::path::PathBuf>,
}

#[derive(Args, Debug)]
pub struct IdentifyArgs {
    #[command(flatten)]
    pub setup: PlantArgs,
    /// Plant parameters to fit, comma-separated [default: those of the `paper` preset].
    #[arg(long, value_delimiter = ',', value_name = "P1,P2,...")]
    pub fit: Vec<String>,
    /// `paper` (the papers' tables) or a `compare --json` document (FILE.json).
    #[arg(long, default_value = "paper", value_name = "paper|FILE.json")]
    pub target: String,
    /// Strategies whose values are fitted, comma-separated; the others are predicted.
    #[arg(long, value_delimiter = ',', default_value = "single")]
    pub strategies: Vec<String>,
    /// Runs per strategy and candidate.
    #[arg(long, default_value_t = controller::presets::PAPER_REPEATS)]
    pub repeats: u32,
    /// Base seed of the runs.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Nelder–Mead iterations (1 to 1000).
    #[arg(long, default_value_t = controller::presets::PAPER_ITERATIONS)]
    pub iterations: u64,
    /// Estimate each joint's backlash from a recording instead (motor-side against link-side
    /// encoders); needs `--recording`.
    #[arg(long)]
    pub backlash: bool,
    /// What `--backlash` reads: `trial:ID` (a stored trial in `--db`), `run:ID` (a stored live
    /// run's samples in `--db`), `FILE.csv` (the samples.csv columns) or `FILE.mcap` (a trial's
    /// or a live run's recording).
    #[arg(long, value_name = "trial:ID|run:ID|FILE.csv|FILE.mcap")]
    pub recording: Option<String>,
    /// The store `trial:ID` and `run:ID` read [default: labconsole.sqlite].
    #[arg(long)]
    pub db: Option<String>,
    /// Print one JSON document (`--backlash`, `--frequency`).
    #[arg(long)]
    pub json: bool,
    /// Measure one joint's frequency response instead, in closed loop under `--strategy`
    /// (docs/CLI.md, "identify --frequency").
    #[arg(long)]
    pub frequency: bool,
    /// The strategy under test (`--frequency`) [default: single].
    #[arg(long)]
    pub strategy: Option<String>,
    /// The joint excited, 1 to 3 (`--frequency`).
    #[arg(long)]
    pub joint: Option<usize>,
    /// The excitation: `multisine`, `chirp` or `prbs` (`--frequency`).
    #[arg(long, default_value = "multisine")]
    pub excitation: String,
    /// Lowest frequency, Hz (`--frequency`; also 1/period).
    #[arg(long, default_value_t = 1.0)]
    pub f_min_hz: f64,
    /// Highest frequency, Hz (`--frequency`; at most a third of the loop rate).
    #[arg(long, default_value_t = 300.0)]
    pub f_max_hz: f64,
    /// The travel window: the target never moves further, degrees (`--frequency`).
    #[arg(long, default_value_t = 1.0)]
    pub amplitude_deg: f64,
    /// The margin target of the suggested gains: `optimal` (45°, 8 dB), `moderate`
    /// (55°, 12 dB), `soft` (60°, 20 dB), `softest` (65°, 35 dB) (`--frequency`).
    #[arg(long, default_value = "optimal")]
    pub margins: String,
    /// Where it runs: `sim` (the twin; `--frequency`).
    #[arg(long, default_value = "sim")]
    pub plant: String,
    /// Fit the twin's `command_delay_ms` to a frequency response measured on the rig (the
    /// `result` of `GET /api/identify/frequency/{id}`, or `--frequency --json` output): the
    /// delay whose twin response's phase matches it best (`--frequency`).
    #[arg(long, value_name = "FILE.json")]
    pub fit_delay: Option<String>,
}

/// `serve`'s options, also the keys of its `--config` file (kebab-case, as the options): the
/// one type both are read into (`serve::merged`).
#[derive(Args, Debug, Default, Clone, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct ServeArgs {
    /// Listen address [default: 127.0.0.1:8080].
    #[arg(long)]
    pub bind: Option<String>,
    /// Rig: `mapaman` or `rrr3` [default: mapaman].
    #[arg(long)]
    pub rig: Option<String>,
    /// The simulated plant's preset: `ideal` or `paper` [default: the default preset].
    #[arg(long)]
    pub preset: Option<String>,
    /// A simulated plant parameter over the preset, KEY=VALUE (repeatable; gains are set over
    /// REST).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub set: Vec<String>,
    /// `sim`, `udp://HOST:PORT` or `ethercat://IFACE` [default: sim].
    #[arg(long)]
    pub plant: Option<String>,
    /// Control-loop rate, Hz [default: 1000].
    #[arg(long = "rate-hz")]
    pub rate_hz: Option<f64>,
    /// The rig protocol's shared key (hexadecimal, a file readable by its owner only), for
    /// `--plant udp://...`.
    #[arg(long = "rig-key-file", value_name = "PATH")]
    pub rig_key_file: Option<String>,
    /// The EtherCAT drives' mode, `cst` or `csp` [default: cst]; for `--plant ethercat://IFACE`.
    #[arg(long = "drive-mode", value_name = "cst|csp")]
    pub drive_mode: Option<String>,
    /// Which SubDevice of the EtherCAT chain is which part of the rig [default: the
    /// emulator's chain]; for `--plant ethercat://IFACE`.
    #[arg(long = "rig-description", value_name = "FILE.toml")]
    pub rig_description: Option<String>,
    /// Trial store (SQLite, created if missing) [default: labconsole.sqlite].
    #[arg(long)]
    pub db: Option<String>,
    /// The single-person mode's token, required on every mutating request when set (at
    /// least 16 characters on a non-loopback bind, no spaces; people get their own tokens
    /// with `labconsole users`).
    #[arg(
        long = "operator-token",
        env = "LABCONSOLE_OPERATOR_TOKEN",
        hide_env_values = true
    )]
    pub operator_token: Option<TokenArg>,
    /// The operator token read from a file (its first line, trimmed): not visible in `ps`.
    #[arg(long = "operator-token-file", value_name = "PATH")]
    pub operator_token_file: Option<String>,
    /// Extra browser origin allowed to open WebSockets and call the API (repeatable).
    #[arg(long = "allow-origin")]
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub allow_origin: Vec<String>,
    /// Extra host name the `Host` header may give besides the bind address, localhost,
    /// 127.0.0.1 and [::1] (repeatable; DNS-rebinding defence).
    #[arg(long = "allow-host", value_name = "NAME")]
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub allow_host: Vec<String>,
    /// TLS certificate chain (PEM): serve HTTPS and WSS (with --tls-key).
    #[arg(long = "tls-cert", value_name = "PEM")]
    pub tls_cert: Option<String>,
    /// TLS private key (PEM), with --tls-cert.
    #[arg(long = "tls-key", value_name = "PEM")]
    pub tls_key: Option<String>,
    /// Most WebSocket clients at once; further upgrades get a 503 [default: 256].
    #[arg(long = "max-ws-clients", value_name = "N")]
    pub max_ws_clients: Option<usize>,
    /// Recordings of live runs the store keeps (`"record": true` beyond it is refused until
    /// one is deleted) [default: 32].
    #[arg(long = "max-recordings", value_name = "N")]
    pub max_recordings: Option<usize>,
    /// The Foxglove WebSocket endpoint (`foxglove.websocket.v1`, for Foxglove, Lichtblick
    /// and PlotJuggler): HOST:PORT, or `off` [default: 127.0.0.1:8765]. A busy port is a
    /// warning, not a failed start.
    #[arg(long, value_name = "ADDR|off")]
    pub foxglove: Option<String>,
    /// Most open HTTP connections (WebSockets apart); more are refused [default: 1024].
    #[arg(long = "max-connections", value_name = "N")]
    pub max_connections: Option<usize>,
    /// Mutating requests per second per client address, also the burst; 0 turns it off
    /// (the e-stop is never limited) [default: 100].
    #[arg(long = "mutation-rate-limit", value_name = "N")]
    pub mutation_rate_limit: Option<u32>,
    /// Seconds a request head may take to arrive [default: 10] (for tests).
    #[arg(long = "header-read-timeout-s", hide = true)]
    pub header_read_timeout_s: Option<f64>,
    /// Seconds a WebSocket send may stay blocked before the client is closed [default: 5]
    /// (for tests).
    #[arg(long = "ws-send-timeout-s", hide = true)]
    pub ws_send_timeout_s: Option<f64>,
    /// Seconds a client may read nothing of an answer before its connection is closed
    /// [default: 10] (for tests).
    #[arg(long = "write-stall-timeout-s", hide = true)]
    pub write_stall_timeout_s: Option<f64>,
    /// Most open HTTP connections from one client address (IPv6: its /64); more are refused,
    /// and the e-stop keeps connections of its own [default: 64, at most --max-connections].
    #[arg(long = "max-connections-per-address", value_name = "N")]
    pub max_connections_per_address: Option<usize>,
    /// A control lease's length, seconds [default: 900].
    #[arg(long = "lease-s", value_name = "N")]
    pub lease_s: Option<f64>,
    /// The lease is released after this long without a sign of life from its holder (any
    /// request of theirs; the dashboard sends one every few seconds), seconds [default: 60].
    #[arg(long = "lease-idle-s", value_name = "N")]
    pub lease_idle_s: Option<f64>,
    /// What the gains become when the lease changes hands and the next holder did not say:
    /// `keep` or `defaults` [default: keep].
    #[arg(long = "lease-gains", value_name = "keep|defaults")]
    pub lease_gains: Option<String>,
    /// Whether people who are not signed in may watch (status, telemetry, trials) and latch
    /// the e-stop: `on` or `off` [default: on].
    #[arg(long = "anonymous-viewers", value_name = "on|off")]
    pub anonymous_viewers: Option<String>,
    /// Days the audit trail keeps a row [default: 365].
    #[arg(long = "audit-keep-days", value_name = "N")]
    pub audit_keep_days: Option<u32>,
    /// Read these options from a TOML file (keys as the options, e.g. `rate-hz = 500`);
    /// options on the command line win.
    #[arg(long)]
    #[serde(skip)]
    pub config: Option<String>,
}

/// A token given on the command line, in the environment or in the config file: `Debug`
/// shows `[redacted]`, so no debug print of the options shows it.
#[derive(Clone, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(transparent)]
pub struct TokenArg(pub String);

impl std::str::FromStr for TokenArg {
    type Err = std::convert::Infallible;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Ok(TokenArg(s.to_string()))
    }
}

impl std::fmt::Debug for TokenArg {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("[redacted]")
    }
}

#[derive(Args, Debug)]
pub struct RunArgs {
    #[command(flatten)]
    pub setup: PlantArgs,
    /// `sim` (in-process simulated plant), `udp://HOST:PORT` (a rig, or `labconsole emulate`)
    /// or `ethercat://IFACE` (EtherCAT drives, or `labconsole emulate --ethercat`).
    #[arg(long, default_value = "sim")]
    pub plant: String,
    /// Strategy.
    #[arg(long, default_value = "dual")]
    pub strategy: String,
    /// Trajectory spec (default as for `trial`).
    #[arg(long)]
    pub trajectory: Option<String>,
    /// Control-loop rate, Hz.
    #[arg(long = "rate-hz", default_value_t = 1000.0)]
    pub rate_hz: f64,
    /// Seed of the simulated plant's sensors.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Print one JSON document instead of tables.
    #[arg(long)]
    pub json: bool,
    /// Inject a sensor fault (repeatable): `KIND:sensor=rocker,joint=1,at_s=2,duration_s=0.5`.
    #[arg(long = "inject", value_name = "SPEC")]
    pub inject: Vec<String>,
    /// Allow `--inject` on a rig that is not the in-process plant (each injection is written
    /// into the run's record).
    #[arg(long = "allow-inject-on-rig")]
    pub allow_inject_on_rig: bool,
    /// The rig protocol's shared key (hexadecimal, a file readable by its owner only), for
    /// `--plant udp://...`.
    #[arg(long = "rig-key-file", value_name = "PATH")]
    pub rig_key_file: Option<String>,
    /// The EtherCAT drives' mode: `cst` (cyclic synchronous torque: the console closes every
    /// loop) or `csp` (cyclic synchronous position: the drive closes the motor loop)
    /// [default: cst]; for `--plant ethercat://IFACE`.
    #[arg(long = "drive-mode", value_name = "cst|csp")]
    pub drive_mode: Option<String>,
    /// Which SubDevice of the EtherCAT chain is which part of the rig [default: the
    /// emulator's chain]; for `--plant ethercat://IFACE`.
    #[arg(long = "rig-description", value_name = "FILE.toml")]
    pub rig_description: Option<String>,
}

#[derive(Args, Debug)]
pub struct EmulateArgs {
    /// UDP address to listen on.
    #[arg(long, default_value = "127.0.0.1:9750")]
    pub listen: String,
    /// Serve an emulated EtherCAT chain of CiA 402 drives on this network interface instead
    /// of the rig protocol over UDP (raw Ethernet: needs CAP_NET_RAW).
    #[arg(long, value_name = "IFACE", conflicts_with = "listen")]
    pub ethercat: Option<String>,
    #[command(flatten)]
    pub setup: PlantArgs,
    /// Physics-tick rate of the emulated rig, Hz.
    #[arg(long = "rate-hz", default_value_t = 1000.0)]
    pub rate_hz: f64,
    /// Seed of the simulated sensors.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Stop after this many seconds (default: run until killed).
    #[arg(long = "duration-s")]
    pub duration_s: Option<f64>,
    /// Inject a sensor or link fault (repeatable): `loss:p=0.2,at_s=1`, `restart:at_s=2`.
    #[arg(long = "inject", value_name = "SPEC")]
    pub inject: Vec<String>,
    /// The rig protocol's shared key (hexadecimal, a file readable by its owner only).
    #[arg(long = "rig-key-file", value_name = "PATH")]
    pub rig_key_file: Option<String>,
    /// Start the emulated rig with its joints at these angles, degrees (A,B,C), instead of
    /// home: a rig left displaced.
    #[arg(
        long = "initial-joints-deg",
        value_name = "A,B,C",
        allow_hyphen_values = true
    )]
    pub initial_joints_deg: Option<String>,
    /// The emulated EtherCAT chain's places, identities and encoder objects [default: the
    /// emulator's own chain]; with `--ethercat`.
    #[arg(
        long = "rig-description",
        value_name = "FILE.toml",
        requires = "ethercat"
    )]
    pub rig_description: Option<String>,
}

/// The simulated plant of a command: `--rig`, `--preset`, `--set` (the options every command
/// that simulates or drives a rig takes; `serve` has its own, which a config file can give).
#[derive(Args, Debug, Clone)]
pub struct PlantArgs {
    /// Rig: `mapaman` (MaPaMan-I) or `rrr3` (planar 3-RRR).
    #[arg(long, default_value = "mapaman")]
    pub rig: String,
    /// Plant preset: `paper` (calibrated on the papers' single-loop results) or `ideal` (the
    /// first release's plant); `--set` applies on top [default: `paper`; `identify` fits from
    /// `ideal`].
    #[arg(long)]
    pub preset: Option<String>,
    /// Override, KEY=VALUE (repeatable): a plant parameter (`backlash_deg=1.2`), or where the
    /// command runs a controller (`trial`, `compare`, `run`, `tune`) a gain as STRATEGY.NAME
    /// (`dual.kpo=0.8`; on `trial` and `tune`, a bare gain NAME too).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

impl PlantArgs {
    /// The rig of `--rig`.
    pub fn kind(&self) -> Result<RigKind, CliError> {
        rig(&self.rig)
    }

    /// The plant: the preset `--preset` names (or `default`) with every `--set` on top, each
    /// of which must be a plant parameter.
    pub fn plant(
        &self,
        kind: RigKind,
        default: &str,
    ) -> Result<controller::params::PlantParams, CliError> {
        preset_plant(kind, self.preset.as_deref(), default, &self.set)
    }

    /// The `--set` pairs, parsed.
    pub fn overrides(&self) -> Result<Vec<(String, f64)>, CliError> {
        self.set
            .iter()
            .map(|kv| parse_set(kv).map(|(k, v)| (k.to_string(), v)))
            .collect()
    }
}

#[derive(Args, Debug, Clone)]
pub struct CommonArgs {
    #[command(flatten)]
    pub setup: PlantArgs,
    /// Trajectory spec, NAME[:key=value,...] (default: bicycle8 on mapaman, the 80 mm circle
    /// at 21 mm/s on rrr3).
    #[arg(long)]
    pub trajectory: Option<String>,
    /// Runs per strategy, averaged (the papers used 5 and 10).
    #[arg(long, default_value_t = 5)]
    pub repeats: u32,
    /// Base seed of the runs (noise, encoder phases, IMU bias).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Control-loop rate, Hz.
    #[arg(long = "rate-hz", default_value_t = 1000.0)]
    pub rate_hz: f64,
    /// Print one JSON document instead of tables.
    #[arg(long)]
    pub json: bool,
    /// Give each strategy its own sensor draws (by default every strategy sees the same
    /// seeds, so a comparison differs only by the control).
    #[arg(long)]
    pub unpaired: bool,
}

#[derive(Args, Debug)]
pub struct CompareArgs {
    #[command(flatten)]
    pub common: CommonArgs,
    /// Also write a self-contained report into DIR (created if missing): `index.html` with the
    /// tables, gains, plant parameters and version, and the figures as SVG files beside it.
    #[arg(long, value_name = "DIR")]
    pub report: Option<std::path::PathBuf>,
}

#[derive(Args, Debug)]
pub struct TrialArgs {
    #[command(flatten)]
    pub common: CommonArgs,
    /// Strategy: `single`, `dual`, `double-dual` (MaPaMan-I) or `single`, `dual` (3-RRR).
    #[arg(long, default_value = "dual")]
    pub strategy: String,
    /// Re-run a stored trial: its JSON document (`GET /api/trials/{id}`) as a FILE, or its
    /// `http://` URL. Rig, trajectory, strategies, repeats, seed, rate, gains and overrides come
    /// from the trial; the metrics are reproduced bit for bit on the simulated plant.
    #[arg(long = "from-trial", value_name = "FILE|URL",
          conflicts_with_all = ["rig", "trajectory", "repeats", "seed", "rate_hz", "set", "strategy", "unpaired", "preset"])]
    pub from_trial: Option<String>,
}

/// A usage error (exit code 2).
pub fn usage(msg: impl std::fmt::Display) -> CliError {
    CliError::Usage(msg.to_string())
}

/// The work failed (exit 1), with the error's sentence.
pub fn failed(e: impl std::fmt::Display) -> CliError {
    CliError::Failed(e.to_string())
}

/// The rig of `--rig NAME`.
pub fn rig(name: &str) -> Result<RigKind, CliError> {
    RigKind::from_name(name)
        .ok_or_else(|| usage(format!("unknown rig `{name}`; rigs: mapaman, rrr3")))
}

/// Refuses `--OPTION v` outside `lo..=hi`.
pub fn in_range<T: PartialOrd + std::fmt::Display>(
    option: &str,
    v: T,
    lo: T,
    hi: T,
) -> Result<(), CliError> {
    if v < lo || v > hi {
        return Err(usage(format!(
            "--{option} must be between {lo} and {hi}, not {v}"
        )));
    }
    Ok(())
}

/// Splits a `--set KEY=VALUE` into its key and its number.
/// A plant: the preset `--preset` names (or `default`) with the `--set` plant parameters on
/// top.
pub fn preset_plant(
    kind: RigKind,
    preset: Option<&str>,
    default: &str,
    set: &[String],
) -> Result<controller::params::PlantParams, CliError> {
    let mut p = controller::presets::preset(preset.unwrap_or(default))
        .map_err(|e| usage(format!("--preset: {e}")))?
        .params(kind);
    for kv in set {
        let (k, v) = parse_set(kv)?;
        p.set(k, v).map_err(|e| usage(format!("--set: {e}")))?;
    }
    Ok(p)
}

pub fn parse_set(kv: &str) -> Result<(&str, f64), CliError> {
    let (key, value) = kv
        .split_once('=')
        .ok_or_else(|| usage(format!("--set takes KEY=VALUE, not `{kv}`")))?;
    let v: f64 = value
        .trim()
        .parse()
        .map_err(|_| usage(format!("--set {key}: `{value}` is not a number")))?;
    Ok((key.trim(), v))
}

/// Builds the validated experiment of `trial`, `compare` or `run`.
pub fn experiment(a: &CommonArgs, strategy: Option<&str>) -> Result<Experiment, CliError> {
    let kind = a.setup.kind()?;
    if let Some(s) = strategy {
        kind.strategy(s).map_err(usage)?;
    }
    if a.repeats == 0 || a.repeats > MAX_REPEATS {
        return Err(usage(format!(
            "--repeats must be between 1 and {MAX_REPEATS}, not {}",
            a.repeats
        )));
    }
    if !(a.rate_hz.is_finite() && (100.0..=10_000.0).contains(&a.rate_hz)) {
        return Err(usage("--rate-hz must be between 100 and 10000"));
    }
    let text = a
        .trajectory
        .clone()
        .unwrap_or_else(|| default_trajectory(kind).to_string());
    let (spec, traj) = build_spec(kind, &text)?;
    let overrides = a.setup.overrides()?;
    Experiment::new(ExperimentInput {
        kind,
        traj,
        spec: Some(spec),
        strategy,
        strategies: &[],
        repeats: a.repeats,
        seed: a.seed,
        rate_hz: a.rate_hz,
        overrides: &overrides,
        base_gains: None,
        paired: !a.unpaired,
        preset: a.setup.preset.as_deref(),
    })
    .map_err(|e| usage(format!("--preset/--set/--trajectory: {e}")))
}

/// The experiment of one live run from `run`'s options.
pub fn run_experiment(r: &RunArgs) -> Result<Experiment, CliError> {
    let common = CommonArgs {
        setup: r.setup.clone(),
        trajectory: r.trajectory.clone(),
        repeats: 1,
        seed: r.seed,
        rate_hz: r.rate_hz,
        json: r.json,
        unpaired: false,
    };
    experiment(&common, Some(&r.strategy))
}
