//! `GET /metrics`: the console's counters and gauges as OpenMetrics text, encoded by
//! `prometheus-client` from a registry built per scrape from the current values.

use crate::service::state::AppState;
use axum::http::header;
use axum::response::{IntoResponse, Response};
use prometheus_client::encoding::text::encode;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::registry::Registry;
use std::sync::atomic::{AtomicU64, Ordering};

/// The media type of what `encode` writes.
pub const CONTENT_TYPE: &str = "application/openmetrics-text; version=1.0.0; charset=utf-8";

type Labels = Vec<(&'static str, String)>;

/// Registers a counter exposed as `name` (ending in `_total`, which the encoder adds back).
fn counter(reg: &mut Registry, name: &str, help: &str, v: u64) {
    let c: Counter = Counter::default();
    c.inc_by(v);
    reg.register(counter_family(name), help, c);
}

/// The family name of counter samples named `name`.
fn counter_family(name: &str) -> &str {
    name.strip_suffix("_total").unwrap_or(name)
}

/// Registers a labelled counter family exposed as `name` (ending in `_total`).
fn counters(
    reg: &mut Registry,
    name: &str,
    help: &str,
    rows: impl IntoIterator<Item = (Labels, u64)>,
) {
    let f = Family::<Labels, Counter>::default();
    for (labels, v) in rows {
        f.get_or_create(&labels).inc_by(v);
    }
    reg.register(counter_family(name), help, f);
}

/// Registers an integer gauge.
fn gauge(reg: &mut Registry, name: &str, help: &str, v: u64) {
    let g: Gauge = Gauge::default();
    g.set(i64::try_from(v).unwrap_or(i64::MAX));
    reg.register(name, help, g);
}

/// Registers a gauge family of p50, p99 and max, labelled by `quantile`.
fn quantiles(reg: &mut Registry, name: &str, help: &str, q: &controller::live::stats::Percentiles) {
    let f = Family::<Labels, Gauge<f64, AtomicU64>>::default();
    for (label, v) in [("0.5", q.p50), ("0.99", q.p99), ("1", q.max)] {
        f.get_or_create(&vec![("quantile", label.to_string())])
            .set(v);
    }
    reg.register(name, help, f);
}

/// `GET /metrics`: OpenMetrics text exposition.
pub async fn metrics(axum::extract::State(s): axum::extract::State<AppState>) -> Response {
    let mut reg = Registry::default();
    let r = &mut reg;
    let c = &s.counters;
    if let Some(st) = s.live.status() {
        let l = &st.loop_stats;
        counter(
            r,
            "labconsole_loop_ticks_total",
            "Control ticks executed",
            l.ticks,
        );
        counter(
            r,
            "labconsole_loop_overruns_total",
            "Control deadlines missed",
            l.overruns,
        );
        quantiles(
            r,
            "labconsole_loop_period_us",
            "Control period over the last 10 s",
            &l.period,
        );
        quantiles(
            r,
            "labconsole_loop_exec_us",
            "Control tick execution time over the last 10 s",
            &l.exec,
        );
        counter(
            r,
            "labconsole_telemetry_dropped_total",
            "Telemetry samples the control thread dropped (ring full)",
            st.telemetry_dropped,
        );
    }
    gauge(
        r,
        "labconsole_ws_clients",
        "WebSocket clients connected",
        s.streams.connected() as u64,
    );
    counter(
        r,
        "labconsole_ws_dropped_frames_total",
        "Telemetry batches lagging clients lost",
        c.ws_dropped.load(Ordering::Relaxed),
    );
    counter(
        r,
        "labconsole_ws_event_overflows_total",
        "Clients closed because their event queue overflowed",
        s.streams.overflowed(),
    );
    counter(
        r,
        "labconsole_telemetry_batches_total",
        "Telemetry batches sent",
        c.batches.load(Ordering::Relaxed),
    );
    gauge(
        r,
        "labconsole_trials_pending",
        "Trials queued or running",
        s.trials.pending() as u64,
    );
    let outcome = |o: &str| vec![("outcome", o.to_string())];
    counters(
        r,
        "labconsole_trials_total",
        "Trials finished",
        [
            (outcome("done"), c.trials_done.load(Ordering::Relaxed)),
            (outcome("failed"), c.trials_failed.load(Ordering::Relaxed)),
        ],
    );
    let http: Vec<(Labels, u64)> = c
        .requests()
        .into_iter()
        .map(|((m, route, st), n)| {
            (
                vec![("method", m), ("route", route), ("status", st.to_string())],
                n,
            )
        })
        .collect();
    counters(
        r,
        "labconsole_http_requests_total",
        "HTTP requests by method, route and status",
        http,
    );
    let mut o = String::new();
    if encode(&mut o, &reg).is_err() {
        // Writing into a String does not fail; an empty exposition rather than a panic if it did.
        o.clear();
    }
    ([(header::CONTENT_TYPE, CONTENT_TYPE)], o).into_response()
}
