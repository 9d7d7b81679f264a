//! The sweep spec (TOML): its parsing with key-named refusals, its validation through
//! `controller::experiment` (an axis value is refused exactly as `--set` refuses it), and the
//! expansion into points (grid, random, Latin hypercube).

use super::error::SpecError;
use controller::experiment::{
    build_spec, Experiment, ExperimentError, ExperimentInput, MAX_REPEATS,
};
use controller::rig::RigKind;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::{BTreeMap, HashSet};
use toml::Value as Toml;

/// Most points a sweep may have (a bound on memory and on a typo's cost).
pub const MAX_POINTS: u64 = 1_000_000;

/// Plant parameters whose values are whole numbers: random and LHS sampling draw integers.
const INTEGER_PARAMS: [&str; 3] = ["mech_seed", "motor_encoder_on_output", "physics_hz"];

/// One value of an axis.
#[derive(Debug, Clone, PartialEq)]
pub enum AxisValue {
    /// A gain, a plant parameter or a seed.
    Num(f64),
    /// A trajectory spec.
    Text(String),
}

/// What an axis varies.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AxisKind {
    /// A gain (`STRATEGY.GAIN`) or a plant parameter: an override as `--set` takes it.
    Override,
    /// The trajectory (`trajectory = ["step", "bicycle8:duration_s=2"]`).
    Trajectory,
    /// The base seed of the runs (`seed = [1, 2, 3]` or `{ from = 1, to = 5 }`).
    Seed,
}

/// An axis's values: listed, or a range.
#[derive(Debug, Clone, PartialEq)]
pub enum Values {
    /// Listed values, in order.
    List(Vec<AxisValue>),
    /// `{ from, to, steps }`: `steps` evenly spaced values on a grid (both ends included);
    /// random and LHS sampling draw from the interval (and need no `steps`).
    Range {
        from: f64,
        to: f64,
        steps: Option<u32>,
    },
}

/// One axis of the sweep.
#[derive(Debug, Clone, PartialEq)]
pub struct Axis {
    /// Its key as written (`dual.kpo`, `backlash_deg`, `trajectory`, `seed`).
    pub key: String,
    /// What it varies.
    pub kind: AxisKind,
    /// Its values.
    pub values: Values,
    /// Whether its values are whole numbers (seeds, `mech_seed`).
    pub integer: bool,
}

/// How points are drawn from the axes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Sampling {
    /// Every combination.
    Grid,
    /// `n` points drawn independently.
    Random { n: u64, seed: u64 },
    /// `n` points, a Latin hypercube: each axis cut into `n` strata, each stratum used once.
    Lhs { n: u64, seed: u64 },
}

/// A validated sweep spec.
#[derive(Debug, Clone)]
pub struct SweepSpec {
    /// The rig.
    pub rig: RigKind,
    /// The trajectory of every point without a trajectory axis.
    pub trajectory: String,
    /// The strategies each point runs (one row each).
    pub strategies: Vec<String>,
    /// Runs per row, averaged.
    pub repeats: u32,
    /// Base seed of the runs (without a seed axis).
    pub seed: u64,
    /// Plant preset (`None`: the default).
    pub preset: Option<String>,
    /// Control rate, Hz.
    pub rate_hz: f64,
    /// Overrides of every point (`[set]`).
    pub set: Vec<(String, f64)>,
    /// The axes, in key order.
    pub axes: Vec<Axis>,
    /// How points are drawn.
    pub sampling: Sampling,
    /// A digest of all of the above: shards of one spec share it.
    pub hash: String,
    /// The experiments planned while the spec was checked (not part of the digest).
    planned: Planned,
}

/// Experiments planned while checking a spec, by trajectory, with the inputs they were built
/// from: the run reuses them rather than plan each trajectory a second time (a 126 s
/// `bicycle8` takes tens of milliseconds, a fixed cost of every sweep command), as long as the
/// spec's fields still say the same. Its `Debug` names the trajectories only (a plan holds
/// every sample).
#[derive(Clone, Default)]
struct Planned {
    inputs: Option<BaseInputs>,
    list: Vec<(String, Experiment)>,
}

/// What [`SweepSpec::base`] builds from, besides the trajectory.
#[derive(Debug, Clone, PartialEq)]
struct BaseInputs {
    rig: RigKind,
    strategies: Vec<String>,
    repeats: u32,
    seed: u64,
    rate_hz: f64,
    set: Vec<(String, f64)>,
    preset: Option<String>,
}

impl std::fmt::Debug for Planned {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_list()
            .entries(self.list.iter().map(|(t, _)| t))
            .finish()
    }
}

/// One point: a value per axis, in axis order.
pub type Point = Vec<AxisValue>;

fn type_name(v: &Toml) -> &'static str {
    v.type_str()
}

/// A refusal that names the key.
fn bad(key: &str, why: impl std::fmt::Display) -> SpecError {
    SpecError::Key {
        key: key.to_string(),
        why: why.to_string(),
    }
}

fn number(key: &str, v: &Toml) -> Result<f64, SpecError> {
    let x = match v {
        Toml::Integer(i) => *i as f64,
        Toml::Float(f) => *f,
        other => {
            return Err(bad(
                key,
                format!("expected a number, found a {}", type_name(other)),
            ))
        }
    };
    if !x.is_finite() {
        return Err(bad(key, "must be a finite number"));
    }
    Ok(x)
}

fn whole(key: &str, v: &Toml, lo: i64, hi: i64) -> Result<i64, SpecError> {
    match v {
        Toml::Integer(i) if (lo..=hi).contains(i) => Ok(*i),
        Toml::Integer(i) => Err(bad(key, format!("must be between {lo} and {hi}, not {i}"))),
        other => Err(bad(
            key,
            format!("expected a whole number, found a {}", type_name(other)),
        )),
    }
}

fn text<'a>(key: &str, v: &'a Toml) -> Result<&'a str, SpecError> {
    v.as_str()
        .ok_or_else(|| bad(key, format!("expected a string, found a {}", type_name(v))))
}

fn table<'a>(key: &str, v: &'a Toml) -> Result<&'a toml::Table, SpecError> {
    v.as_table()
        .ok_or_else(|| bad(key, format!("expected a table, found a {}", type_name(v))))
}

/// Refuses keys of `t` outside `known`.
fn only_keys(prefix: &str, t: &toml::Table, known: &[&str]) -> Result<(), SpecError> {
    match t.keys().find(|k| !known.contains(&k.as_str())) {
        Some(k) => Err(bad(
            &format!("{prefix}{k}"),
            format!("unknown key; known: {}", known.join(", ")),
        )),
        None => Ok(()),
    }
}

/// `strategies`: names of the rig's strategies, each once (all of them when absent).
fn strategies(doc: &toml::Table, rig: RigKind) -> Result<Vec<String>, SpecError> {
    Ok(match doc.get("strategies") {
        None => rig
            .strategies()
            .iter()
            .map(|s| s.name().to_string())
            .collect(),
        Some(Toml::Array(a)) if !a.is_empty() => {
            let mut out: Vec<String> = Vec::new();
            for (i, v) in a.iter().enumerate() {
                let key = format!("strategies[{i}]");
                let s = rig.strategy(text(&key, v)?).map_err(|e| bad(&key, e))?;
                if out.iter().any(|o| o == s.name()) {
                    return Err(bad(&key, format!("{} is listed twice", s.name())));
                }
                out.push(s.name().to_string());
            }
            out
        }
        Some(_) => {
            return Err(bad(
                "strategies",
                "expected a non-empty list of strategy names",
            ))
        }
    })
}

/// `[axes]`: each axis checked, none also given in `[set]`.
fn axes(
    doc: &toml::Table,
    strategies: &[String],
    set: &[(String, f64)],
) -> Result<Vec<Axis>, SpecError> {
    let mut axes = Vec::new();
    if let Some(v) = doc.get("axes") {
        // Keys as the overrides read them: trimmed, a bare gain name being the one
        // strategy's.
        let canonical = |k: &str| {
            let k = k.trim();
            match (strategies, k.contains('.')) {
                ([one], false) if controller::params::plant_param(k).is_none() => {
                    format!("{one}.{k}")
                }
                _ => k.to_string(),
            }
        };
        for (k, v) in table("axes", v)? {
            if let Some((s, _)) = set.iter().find(|(s, _)| canonical(s) == canonical(k)) {
                return Err(bad(
                    &format!("set.{}", s.trim()),
                    format!("is also the axis `{}`; give it in one place", k.trim()),
                ));
            }
            axes.push(axis(k, v)?);
        }
    }
    Ok(axes)
}

/// On a grid, whole-number axes step by whole numbers, and every range says its steps.
fn check_grid(axes: &[Axis]) -> Result<(), SpecError> {
    // Whole numbers on a grid: every step whole, or the rounded values repeat.
    for a in axes {
        if let Values::Range {
            from,
            to,
            steps: Some(n),
        } = a.values
        {
            if a.integer && n > 1 && ((to - from) / f64::from(n - 1)).fract() != 0.0 {
                return Err(bad(
                    &format!("axes.{}.steps", a.key),
                    format!(
                        "{n} steps from {from} to {to} are not whole numbers apart; \
                         use steps = {} (every whole number), or n with n - 1 dividing {}",
                        to - from + 1.0,
                        to - from
                    ),
                ));
            }
        }
    }
    if let Some(a) = axes
        .iter()
        .find(|a| matches!(a.values, Values::Range { steps: None, .. }))
    {
        return Err(bad(
            &format!("axes.{}.steps", a.key),
            "is missing (how many grid values from..to)",
        ));
    }
    Ok(())
}

impl SweepSpec {
    /// Parses and validates a spec: every axis value is checked on the rig (gains, plant
    /// parameters, trajectories) before anything runs. The error names the key.
    pub fn parse(source: &str) -> Result<SweepSpec, SpecError> {
        let doc: toml::Table = source
            .parse()
            .map_err(|e: toml::de::Error| SpecError::Toml(e.message().to_string()))?;
        only_keys(
            "",
            &doc,
            &[
                "rig",
                "trajectory",
                "strategies",
                "repeats",
                "seed",
                "preset",
                "rate_hz",
                "set",
                "axes",
                "sampling",
            ],
        )?;
        let rig_name = doc.get("rig").map_or(Ok("mapaman"), |v| text("rig", v))?;
        let rig = RigKind::from_name(rig_name).ok_or_else(|| {
            bad(
                "rig",
                format!(
                    "unknown rig `{}`; rigs: mapaman, rrr3",
                    trajectories::quote(rig_name)
                ),
            )
        })?;
        let trajectory = match doc.get("trajectory") {
            Some(v) => text("trajectory", v)?.to_string(),
            None => controller::experiment::default_trajectory(rig).to_string(),
        };
        let strategies = strategies(&doc, rig)?;
        let repeats = match doc.get("repeats") {
            Some(v) => whole("repeats", v, 1, i64::from(MAX_REPEATS))? as u32,
            None => 1,
        };
        let seed = match doc.get("seed") {
            Some(v) => whole("seed", v, 0, i64::MAX)? as u64,
            None => 1,
        };
        let preset = match doc.get("preset") {
            Some(v) => {
                let p = text("preset", v)?;
                controller::presets::preset(p).map_err(|e| bad("preset", e))?;
                Some(p.to_string())
            }
            None => None,
        };
        let rate_hz = match doc.get("rate_hz") {
            Some(v) => {
                let r = number("rate_hz", v)?;
                if !(100.0..=10_000.0).contains(&r) {
                    return Err(bad("rate_hz", "must be between 100 and 10000"));
                }
                r
            }
            None => 1000.0,
        };
        let mut set = Vec::new();
        if let Some(v) = doc.get("set") {
            for (k, v) in table("set", v)? {
                set.push((k.clone(), number(&format!("set.{k}"), v)?));
            }
        }
        let axes = axes(&doc, &strategies, &set)?;
        let sampling = match doc.get("sampling") {
            Some(v) => sampling(table("sampling", v)?)?,
            None => Sampling::Grid,
        };
        if sampling == Sampling::Grid {
            check_grid(&axes)?;
        }
        let mut spec = SweepSpec {
            rig,
            trajectory,
            strategies,
            repeats,
            seed,
            preset,
            rate_hz,
            set,
            axes,
            sampling,
            hash: String::new(),
            planned: Planned::default(),
        };
        spec.check()?;
        spec.hash = spec.digest();
        Ok(spec)
    }

    fn base_inputs(&self, seed: u64) -> BaseInputs {
        BaseInputs {
            rig: self.rig,
            strategies: self.strategies.clone(),
            repeats: self.repeats,
            seed,
            rate_hz: self.rate_hz,
            set: self.set.clone(),
            preset: self.preset.clone(),
        }
    }

    /// The experiment of the spec's fixed part on a trajectory (all strategies, `[set]`).
    pub fn base(&self, trajectory: &str, seed: u64) -> Result<Experiment, ExperimentError> {
        if self.planned.inputs.as_ref() == Some(&self.base_inputs(seed)) {
            if let Some((_, e)) = self.planned.list.iter().find(|(t, _)| t == trajectory) {
                return Ok(e.clone());
            }
        }
        let (spec, traj) = build_spec(self.rig, trajectory)?;
        Experiment::new(ExperimentInput {
            kind: self.rig,
            traj,
            spec: Some(spec),
            strategy: None,
            strategies: &self.strategies,
            repeats: self.repeats,
            seed,
            rate_hz: self.rate_hz,
            overrides: &self.set,
            base_gains: None,
            paired: true,
            preset: self.preset.as_deref(),
        })
    }

    /// Every value an axis can take is tried on the base experiment, alone: a gain out of
    /// range, a parameter of the other rig, a strategy not in the sweep, an unreachable
    /// trajectory are refused here, naming the key, before anything runs.
    fn check(&mut self) -> Result<(), SpecError> {
        let mut planned = Vec::new();
        let base = self.base(&self.trajectory, self.seed).map_err(|e| {
            let key = if self.set.is_empty() {
                "trajectory"
            } else {
                "trajectory/set"
            };
            bad(key, e)
        })?;
        for a in &self.axes {
            let key = format!("axes.{}", a.key);
            let probes: Vec<AxisValue> = match &a.values {
                Values::List(v) => v.clone(),
                Values::Range { from, to, .. } => vec![AxisValue::Num(*from), AxisValue::Num(*to)],
            };
            for v in probes {
                match (a.kind, v) {
                    (AxisKind::Override, AxisValue::Num(x)) => {
                        base.with_overrides(&[(a.key.clone(), x)])
                            .map_err(|e| bad(&key, e))?;
                    }
                    (AxisKind::Trajectory, AxisValue::Text(t)) => {
                        if t != self.trajectory && planned.iter().all(|(p, _)| *p != t) {
                            let e = self.base(&t, self.seed).map_err(|e| bad(&key, e))?;
                            planned.push((t, e));
                        }
                    }
                    (AxisKind::Seed, AxisValue::Num(_)) => {}
                    _ => return Err(bad(&key, "a value of the wrong type")),
                }
            }
        }
        planned.push((self.trajectory.clone(), base));
        self.planned = Planned {
            inputs: Some(self.base_inputs(self.seed)),
            list: planned,
        };
        let n = self.points_total();
        if n > MAX_POINTS {
            return Err(bad(
                "axes",
                format!("{n} points is more than the {MAX_POINTS} a sweep may have"),
            ));
        }
        Ok(())
    }

    /// A digest of the validated spec (SHA-256 of its canonical form, 16 hex digits).
    fn digest(&self) -> String {
        use sha2::Digest;
        let canonical = format!(
            "{:?}|{}|{:?}|{}|{}|{:?}|{:?}|{:?}|{:?}|{:?}",
            self.rig,
            self.trajectory,
            self.strategies,
            self.repeats,
            self.seed,
            self.preset,
            self.rate_hz.to_bits(),
            self.set,
            self.axes,
            self.sampling
        );
        let d = sha2::Sha256::digest(canonical.as_bytes());
        d.iter().take(8).map(|b| format!("{b:02x}")).collect()
    }

    /// How many points the spec has.
    pub fn points_total(&self) -> u64 {
        match self.sampling {
            Sampling::Grid => self
                .axes
                .iter()
                .map(|a| a.grid_len())
                .fold(1u64, |acc, n| acc.saturating_mul(n)),
            Sampling::Random { n, .. } | Sampling::Lhs { n, .. } => n,
        }
    }

    /// Every point, in point order (grid: the last axis varies fastest).
    pub fn points(&self) -> Vec<Point> {
        let n = self.points_total();
        match self.sampling {
            Sampling::Grid => (0..n).map(|i| self.grid_point(i)).collect(),
            Sampling::Random { n, seed } => {
                let mut rng = ChaCha8Rng::seed_from_u64(seed);
                (0..n)
                    .map(|_| self.axes.iter().map(|a| a.draw(rng.random())).collect())
                    .collect()
            }
            Sampling::Lhs { n, seed } => {
                let mut rng = ChaCha8Rng::seed_from_u64(seed);
                // Per axis, a random permutation of the n strata and a draw inside each.
                let columns: Vec<Vec<AxisValue>> = self
                    .axes
                    .iter()
                    .map(|a| {
                        let mut strata: Vec<u64> = (0..n).collect();
                        for i in (1..strata.len()).rev() {
                            let j = rng.random_range(0..=i);
                            strata.swap(i, j);
                        }
                        strata
                            .into_iter()
                            .map(|s| {
                                let u: f64 = rng.random();
                                a.draw((s as f64 + u) / n as f64)
                            })
                            .collect()
                    })
                    .collect();
                (0..n as usize)
                    .map(|i| columns.iter().map(|c| c[i].clone()).collect())
                    .collect()
            }
        }
    }

    fn grid_point(&self, mut i: u64) -> Point {
        let mut out = vec![AxisValue::Num(0.0); self.axes.len()];
        for (k, a) in self.axes.iter().enumerate().rev() {
            let len = a.grid_len();
            out[k] = a.grid_value(i % len);
            i /= len;
        }
        out
    }
}

impl Axis {
    /// How many values the axis has on a grid.
    pub fn grid_len(&self) -> u64 {
        match &self.values {
            Values::List(v) => v.len() as u64,
            Values::Range { steps, .. } => u64::from(steps.unwrap_or(1)),
        }
    }

    fn grid_value(&self, i: u64) -> AxisValue {
        match &self.values {
            Values::List(v) => v[i as usize].clone(),
            Values::Range { .. } => AxisValue::Num(self.grid_num(i)),
        }
    }

    /// Grid value `i` of a range.
    pub fn grid_num(&self, i: u64) -> f64 {
        match &self.values {
            Values::Range { from, to, steps } => {
                let steps = steps.unwrap_or(1);
                let x = if steps == 1 {
                    *from
                } else {
                    from + (to - from) * i as f64 / f64::from(steps - 1)
                };
                if self.integer {
                    x.round()
                } else {
                    x
                }
            }
            Values::List(v) => match v.get(i as usize) {
                Some(AxisValue::Num(x)) => *x,
                _ => f64::NAN,
            },
        }
    }

    /// The value at `u` in [0, 1): a listed value by index, a point of the range (whole
    /// numbers for integer axes, each equally likely).
    fn draw(&self, u: f64) -> AxisValue {
        match &self.values {
            Values::List(v) => {
                let i = ((u * v.len() as f64) as usize).min(v.len() - 1);
                v[i].clone()
            }
            Values::Range { from, to, .. } if self.integer => {
                let span = to - from + 1.0;
                AxisValue::Num((from + (u * span).floor()).min(*to))
            }
            Values::Range { from, to, .. } => AxisValue::Num(from + (to - from) * u),
        }
    }
}

fn axis(key: &str, v: &Toml) -> Result<Axis, SpecError> {
    let path = format!("axes.{key}");
    let kind = match key {
        "trajectory" => AxisKind::Trajectory,
        "seed" => AxisKind::Seed,
        _ => AxisKind::Override,
    };
    let integer = kind == AxisKind::Seed || INTEGER_PARAMS.contains(&key.trim());
    let values = match v {
        Toml::Array(items) => {
            if items.is_empty() {
                return Err(bad(&path, "lists no values"));
            }
            let mut out = Vec::new();
            // Seen values (numbers by their bits, -0 as 0): a long list is checked in linear
            // time.
            let mut seen: HashSet<Result<u64, &str>> = HashSet::new();
            for (i, item) in items.iter().enumerate() {
                let k = format!("{path}[{i}]");
                let v = match kind {
                    AxisKind::Trajectory => AxisValue::Text(text(&k, item)?.to_string()),
                    AxisKind::Seed => AxisValue::Num(whole(&k, item, 0, 1 << 53)? as f64),
                    AxisKind::Override => {
                        let x = number(&k, item)?;
                        if integer && x.fract() != 0.0 {
                            return Err(bad(&k, format!("{key} takes whole numbers, not {x}")));
                        }
                        AxisValue::Num(x)
                    }
                };
                let fresh = match (&v, item) {
                    (AxisValue::Num(x), _) => seen.insert(Ok((x + 0.0).to_bits())),
                    (AxisValue::Text(_), Toml::String(t)) => seen.insert(Err(t.as_str())),
                    (AxisValue::Text(_), _) => true,
                };
                if !fresh {
                    return Err(bad(&k, "is listed twice"));
                }
                out.push(v);
            }
            Values::List(out)
        }
        Toml::Table(t) => {
            if kind == AxisKind::Trajectory {
                return Err(bad(&path, "trajectories are listed, not a range"));
            }
            only_keys(&format!("{path}."), t, &["from", "to", "steps"])?;
            let get = |k: &str| {
                t.get(k)
                    .ok_or_else(|| bad(&format!("{path}.{k}"), "is missing"))
                    .and_then(|v| number(&format!("{path}.{k}"), v))
            };
            let (from, to) = (get("from")?, get("to")?);
            if to < from {
                return Err(bad(
                    &format!("{path}.to"),
                    format!("{to} is below from = {from}"),
                ));
            }
            if integer && (from.fract() != 0.0 || to.fract() != 0.0) {
                return Err(bad(&path, "takes whole numbers for from and to"));
            }
            // Seeds as the list form takes them: 0 to 2^53 (every one exact as a float).
            if kind == AxisKind::Seed && (from < 0.0 || to > (1u64 << 53) as f64) {
                return Err(bad(&path, "takes seeds from 0 to 2^53"));
            }
            let steps = match t.get("steps") {
                Some(s) => Some(whole(&format!("{path}.steps"), s, 1, 100_000)? as u32),
                // An integer range without steps: every whole number in it.
                None if integer && to - from < 100_000.0 => Some((to - from) as u32 + 1),
                None if from == to => Some(1),
                // Random and LHS draw from the interval; a grid refuses it (`grid_steps`).
                None => None,
            };
            if steps.is_some_and(|s| s > 1) && from == to {
                return Err(bad(
                    &format!("{path}.steps"),
                    "is more than 1 on an empty range",
                ));
            }

            Values::Range { from, to, steps }
        }
        other => {
            return Err(bad(
                &path,
                format!(
                    "expected a list of values or {{ from, to, steps }}, found a {}",
                    type_name(other)
                ),
            ))
        }
    };
    Ok(Axis {
        key: key.to_string(),
        kind,
        values,
        integer,
    })
}

fn sampling(t: &toml::Table) -> Result<Sampling, SpecError> {
    only_keys("sampling.", t, &["method", "n", "seed"])?;
    let method = t
        .get("method")
        .map_or(Ok("grid"), |v| text("sampling.method", v))?;
    let n = t
        .get("n")
        .map(|v| whole("sampling.n", v, 1, MAX_POINTS as i64))
        .transpose()?;
    let seed = t
        .get("seed")
        .map(|v| whole("sampling.seed", v, 0, i64::MAX))
        .transpose()?
        .unwrap_or(1) as u64;
    match method {
        "grid" => {
            if t.contains_key("n") {
                return Err(bad(
                    "sampling.n",
                    "is for random and lhs; a grid has every combination",
                ));
            }
            Ok(Sampling::Grid)
        }
        "random" | "lhs" => {
            let n = n.ok_or_else(|| {
                bad(
                    "sampling.n",
                    format!("is required with method = \"{method}\""),
                )
            })? as u64;
            Ok(if method == "random" {
                Sampling::Random { n, seed }
            } else {
                Sampling::Lhs { n, seed }
            })
        }
        other => Err(bad(
            "sampling.method",
            format!(
                "unknown method `{}`; methods: grid, random, lhs",
                trajectories::quote(other)
            ),
        )),
    }
}

/// The axes of a point as overrides, the point's trajectory and its seed.
pub fn resolve<'a>(
    spec: &'a SweepSpec,
    point: &'a [AxisValue],
) -> (Vec<(String, f64)>, &'a str, u64) {
    let mut overrides = Vec::new();
    let mut trajectory = spec.trajectory.as_str();
    let mut seed = spec.seed;
    for (a, v) in spec.axes.iter().zip(point) {
        match (a.kind, v) {
            (AxisKind::Override, AxisValue::Num(x)) => overrides.push((a.key.clone(), *x)),
            (AxisKind::Trajectory, AxisValue::Text(t)) => trajectory = t,
            (AxisKind::Seed, AxisValue::Num(x)) => seed = *x as u64,
            _ => {}
        }
    }
    (overrides, trajectory, seed)
}

/// Keys of a spec's axes by kind, for the table's columns.
pub fn numeric_axes(spec: &SweepSpec) -> BTreeMap<usize, &str> {
    spec.axes
        .iter()
        .enumerate()
        .filter(|(_, a)| a.kind == AxisKind::Override)
        .map(|(i, a)| (i, a.key.as_str()))
        .collect()
}

#[cfg(test)]
#[path = "spec_tests.rs"]
mod tests;

/// A point's inputs as its rows hold them: trajectory, seed, and the numeric axes' values.
pub fn inputs(spec: &SweepSpec, point: &[AxisValue]) -> (String, u64, Vec<f64>) {
    let (_, trajectory, seed) = resolve(spec, point);
    let axes = spec
        .axes
        .iter()
        .zip(point)
        .filter(|(a, _)| a.kind == AxisKind::Override)
        .map(|(_, v)| match v {
            AxisValue::Num(x) => *x,
            AxisValue::Text(_) => f64::NAN,
        })
        .collect();
    (trajectory.to_string(), seed, axes)
}
