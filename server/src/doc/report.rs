//! Metrics at the edge: the `--json` document of INTERFACE.md and the paper-style tables, with
//! the papers' reference values beside ours. SI → degrees and millimetres happens here.

use crate::doc::wire::num;
use crate::doc::wire::trials::{MetricsDoc, Stat, StrategyResult, TrialResult as TrialResultDoc};
use controller::experiment::Experiment;
use controller::rig::Strategy;
use controller::trial::{sources, Channel, Metrics, Source, Stat as Stats, TrialResult};
use std::fmt::Write as _;

/// A paper's value for (strategy, source, channel): (max, rms), edge units.
fn paper(exp: &Experiment, s: Strategy, src: Source, channel: &str) -> Option<(f64, f64)> {
    controller::reference::paper(exp.kind, exp.spec.as_ref(), s, src, channel)
}

/// Improvement of `x` over `base` in percent (positive = smaller error).
fn improvement(base: f64, x: f64) -> f64 {
    if base > 0.0 {
        100.0 * (base - x) / base
    } else {
        0.0
    }
}

/// A document of `m`'s every source and channel, each channel's [`Stat`] made by `stat`.
fn per_channel(m: &Metrics, stat: impl Fn(Source, &Channel, Stats) -> Stat) -> MetricsDoc {
    m.sources
        .iter()
        .map(|(src, chans)| {
            let c = chans
                .iter()
                .map(|(ch, st)| (ch.name.to_string(), stat(*src, ch, *st)))
                .collect();
            (src.name().to_string(), c)
        })
        .collect()
}

/// One set of metrics: per source, per channel, `max` and `rms` in edge units.
pub fn metrics_doc(m: &Metrics) -> MetricsDoc {
    per_channel(m, |_, ch, st| Stat {
        max: num(ch.unit.from_si(st.max)),
        rms: num(ch.unit.from_si(st.rms)),
    })
}

/// The improvement of every metric of `m` over `base`, percent.
fn improvement_doc(base: &Metrics, m: &Metrics) -> MetricsDoc {
    per_channel(m, |src, ch, st| {
        let b = base.get(src, ch.name).unwrap_or_default();
        Stat {
            max: num(improvement(b.max, st.max)),
            rms: num(improvement(b.rms, st.rms)),
        }
    })
}

/// The papers' values for the cells of `m` that the papers have (`None` when the experiment
/// is not one of theirs): source, axis, `max` and `rms`, edge units.
fn paper_doc(exp: &Experiment, s: Strategy, m: &Metrics) -> Option<MetricsDoc> {
    let mut doc = MetricsDoc::new();
    for (src, chans) in &m.sources {
        for (ch, _) in chans {
            if let Some((max, rms)) = paper(exp, s, *src, ch.name) {
                doc.entry(src.name().to_string()).or_default().insert(
                    ch.name.to_string(),
                    Stat {
                        max: num(max),
                        rms: num(rms),
                    },
                );
            }
        }
    }
    (!doc.is_empty()).then_some(doc)
}

/// Rounds to 6 decimals, so documents are stable and readable.
fn round(v: f64) -> f64 {
    (v * 1e6).round() / 1e6
}

/// The result document of an experiment (INTERFACE.md, "Metrics"): the `--json` output and,
/// with where it ran, the stored result of a trial. Built once, as its type.
pub fn result(exp: &Experiment, results: &[(Strategy, TrialResult)]) -> TrialResultDoc {
    let base = results
        .iter()
        .find(|(s, _)| *s == Strategy::Single)
        .map(|(_, r)| &r.metrics);
    // The papers' order, whatever order the request named them in.
    let mut ordered: Vec<&(Strategy, TrialResult)> = results.iter().collect();
    ordered.sort_by_key(|(s, _)| Strategy::ALL.iter().position(|x| x == s));
    let strategies = ordered
        .into_iter()
        .map(|(s, r)| {
            let doc = StrategyResult {
                metrics: metrics_doc(&r.metrics),
                improvement_pct: base.map(|b| improvement_doc(b, &r.metrics)),
                paper: paper_doc(exp, *s, &r.metrics),
                simulated_s: round(r.simulated_s),
                wall_s: round(r.wall_s),
                realtime_factor: round(r.simulated_s / r.wall_s.max(1e-9)),
            };
            (s.name().to_string(), doc)
        })
        .collect();
    TrialResultDoc {
        rig: exp.kind.name().to_string(),
        trajectory: exp.plan.traj.name.clone(),
        repeats: exp.repeats,
        seed: exp.seed,
        paired: Some(exp.paired),
        preset: Some(exp.preset.to_string()),
        rate_hz: exp.rate_hz,
        on: None,
        strategies,
    }
}

/// Pretty JSON text of a document (the CLI's `--json` output).
pub fn pretty(doc: &impl serde::Serialize) -> String {
    serde_json::to_string_pretty(doc).unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"))
}

/// The loop statistics as lines of text.
pub fn loop_text(st: &controller::live::Status, wall_s: f64) -> String {
    let l = &st.loop_stats;
    let expected = wall_s * st.rate_hz;
    format!(
        "loop: {} Hz, {} ticks in {:.3} s wall ({:.2} % of wall x rate), {} overruns ({:.3} %)\n\
         period us: p50 {:.1}  p99 {:.1}  max {:.1}\n\
         exec us:   p50 {:.1}  p99 {:.1}  max {:.1}\n\
         real-time: SCHED_FIFO {}, memory locked {}, core {}\n",
        st.rate_hz,
        l.ticks,
        wall_s,
        100.0 * l.ticks as f64 / expected.max(1.0),
        l.overruns,
        100.0 * l.overruns as f64 / (l.ticks + l.overruns).max(1) as f64,
        l.period.p50,
        l.period.p99,
        l.period.max,
        l.exec.p50,
        l.exec.p99,
        l.exec.max,
        if st.rt.fifo { "yes" } else { "no" },
        if st.rt.locked { "yes" } else { "no" },
        st.rt
            .core
            .map_or("not pinned".to_string(), |c| c.to_string()),
    )
}

fn source_title(src: Source) -> &'static str {
    match src {
        Source::Computed => "computed: FK of the rocker + strut encoders",
        Source::Imu => "imu: end-effector IMU (evaluation only)",
        Source::Tablet => "tablet: digitiser (x, y)",
        Source::Truth => "truth: the simulated plant's true pose",
    }
}

/// One error source's table: what the source is, its channels, and a row per strategy (then,
/// in a comparison, a row per strategy of its improvement over single-loop). Each cell is the
/// text both the terminal tables and the HTML report show: ours, and the paper's value in
/// brackets where the paper has one.
pub struct SourceTable {
    /// What the source is (`computed: FK of the rocker + strut encoders`).
    pub title: &'static str,
    /// Channel names with their unit (`roll_deg`).
    pub channels: Vec<&'static str>,
    /// The rows.
    pub rows: Vec<TableRow>,
}

/// A row of a [`SourceTable`].
pub struct TableRow {
    /// `dual`, or `dual %` for an improvement.
    pub label: String,
    /// Max error per channel.
    pub max: Vec<String>,
    /// RMS error per channel.
    pub rms: Vec<String>,
}

/// The tables of every source some run measured (the true pose of a real rig is left out);
/// `compare` adds the improvement rows.
pub fn source_tables(
    exp: &Experiment,
    results: &[(Strategy, TrialResult)],
    compare: bool,
) -> Vec<SourceTable> {
    let base = results
        .iter()
        .find(|(s, _)| *s == Strategy::Single)
        .map(|(_, r)| r.metrics.clone());
    let mut out = Vec::new();
    for (src, chans) in sources(exp.kind) {
        if !results
            .iter()
            .any(|(_, r)| r.metrics.sources.iter().any(|(s, _)| s == src))
        {
            continue;
        }
        let mut rows = Vec::new();
        for (s, r) in results {
            let cells = |max: bool| -> Vec<String> {
                chans
                    .iter()
                    .map(|c| {
                        let st = r.metrics.get(*src, c.name).unwrap_or_default();
                        let v = c.unit.from_si(if max { st.max } else { st.rms });
                        match paper(exp, *s, *src, c.name) {
                            Some((pm, pr)) => format!("{v:.2} [{:.2}]", if max { pm } else { pr }),
                            None => format!("{v:.3}"),
                        }
                    })
                    .collect()
            };
            rows.push(TableRow {
                label: s.name().to_string(),
                max: cells(true),
                rms: cells(false),
            });
        }
        if let (true, Some(b)) = (compare, &base) {
            for (s, r) in results.iter().filter(|(s, _)| *s != Strategy::Single) {
                let cells = |max: bool| -> Vec<String> {
                    chans
                        .iter()
                        .map(|c| {
                            let pick =
                                |st: controller::trial::Stat| if max { st.max } else { st.rms };
                            let st = r.metrics.get(*src, c.name).unwrap_or_default();
                            let bs = b.get(*src, c.name).unwrap_or_default();
                            let v = improvement(pick(bs), pick(st));
                            let paper_pct = match (
                                paper(exp, Strategy::Single, *src, c.name),
                                paper(exp, *s, *src, c.name),
                            ) {
                                (Some(pb), Some(ps)) if max => Some(improvement(pb.0, ps.0)),
                                (Some(pb), Some(ps)) => Some(improvement(pb.1, ps.1)),
                                _ => None,
                            };
                            match paper_pct {
                                Some(p) => format!("{v:+.0}% [{p:+.0}%]"),
                                None => format!("{v:+.0}%"),
                            }
                        })
                        .collect()
                };
                rows.push(TableRow {
                    label: format!("{} %", s.name()),
                    max: cells(true),
                    rms: cells(false),
                });
            }
        }
        out.push(SourceTable {
            title: source_title(*src),
            channels: chans.iter().map(|c| c.name).collect(),
            rows,
        });
    }
    out
}

/// The experiment in one line: rig, trajectory, runs, seed, rate.
pub fn heading(exp: &Experiment) -> String {
    format!(
        "rig {} | trajectory {} | {} runs per strategy, averaged | seed {} | {} Hz",
        exp.kind.name(),
        exp.plan.traj.name,
        exp.repeats,
        exp.seed,
        exp.rate_hz
    )
}

/// What the brackets hold.
pub const PAPER_NOTE: &str =
    "[in brackets: the paper's value; MaPaMan-I paper Tables III-V, 3-RRR paper Table 1]";

/// The paper-style tables; `compare` adds the improvement over single-loop.
pub fn tables(exp: &Experiment, results: &[(Strategy, TrialResult)], compare: bool) -> String {
    let mut o = String::new();
    let _ = writeln!(o, "{}", heading(exp));
    let _ = writeln!(o, "{PAPER_NOTE}");
    for t in source_tables(exp, results, compare) {
        let _ = writeln!(o, "\n{}", t.title);
        let mut head = format!("{:<14}", "max error");
        for c in &t.channels {
            let _ = write!(head, " {c:>16}");
        }
        let _ = write!(head, "   |{:<10}", " RMS error");
        for c in &t.channels {
            let _ = write!(head, " {c:>16}");
        }
        let _ = writeln!(o, "{head}");
        for row in &t.rows {
            let mut line = format!("{:<14}", row.label);
            for cell in &row.max {
                let _ = write!(line, " {cell:>16}");
            }
            let _ = write!(line, "   |{:<10}", "");
            for cell in &row.rms {
                let _ = write!(line, " {cell:>16}");
            }
            let _ = writeln!(o, "{line}");
        }
    }
    let _ = writeln!(o);
    for (s, r) in results {
        let _ = writeln!(
            o,
            "{:<12} simulated {:.1} s in {:.3} s wall: {:.0}x real time",
            s.name(),
            r.simulated_s,
            r.wall_s,
            r.simulated_s / r.wall_s.max(1e-9)
        );
    }
    o
}

#[cfg(test)]
mod tests {
    use super::*;
    use controller::experiment::{build_spec, ExperimentInput};
    use controller::rig::RigKind;

    /// The stored result is the type the API reads back: built once, it reads back equal
    /// (it was built as JSON and read back with `.ok()`, so a drift served `result: null`).
    #[test]
    fn a_result_reads_back_as_the_type_it_was_built_as() {
        let (spec, traj) = build_spec(RigKind::Rrr3, "step").unwrap();
        let exp = Experiment::new(ExperimentInput {
            kind: RigKind::Rrr3,
            traj,
            spec: Some(spec),
            strategy: None,
            strategies: &[],
            repeats: 1,
            seed: 3,
            rate_hz: 1000.0,
            overrides: &[],
            base_gains: None,
            paired: true,
            preset: None,
        })
        .unwrap();
        let results = exp.run(1, |_, _| {}).unwrap();
        let mut doc = result(&exp, &results);
        doc.on = Some(crate::doc::wire::TrialOn::Sim);
        let text = serde_json::to_string(&doc).unwrap();
        let back: TrialResultDoc = serde_json::from_str(&text).unwrap();
        assert_eq!(back, doc);
        assert_eq!(back.strategies.len(), 2);
        let dual = &back.strategies["dual"];
        assert!(dual.improvement_pct.is_some() && !dual.metrics.is_empty());
        // The CLI's document is the same without `on`.
        let cli = serde_json::to_value(result(&exp, &results)).unwrap();
        assert!(cli.get("on").is_none(), "{cli}");
        assert_eq!(
            cli["strategies"]["dual"]["metrics"],
            serde_json::to_value(&dual.metrics).unwrap()
        );
    }
}
