//! Prometheus text exposition of the table's state (served by
//! [`warpzone_proto::metrics_http`]).

use std::fmt::Write as _;

use crate::table::TableInfo;

/// Rates over the last second, kept by the server's metrics ticker.
#[derive(Debug, Default, Clone, Copy)]
pub struct Rates {
    pub inserts_per_s: f64,
    pub samples_per_s: f64,
}

pub fn render(info: &TableInfo, rates: Rates, selector: &str) -> String {
    let mut s = String::with_capacity(2048);
    let mut metric = |name: &str, kind: &str, help: &str, value: f64| {
        let _ = writeln!(s, "# HELP warpzone_replay_{name} {help}");
        let _ = writeln!(s, "# TYPE warpzone_replay_{name} {kind}");
        let _ = writeln!(
            s,
            "warpzone_replay_{name}{{selector=\"{selector}\"}} {value}"
        );
    };
    metric(
        "size",
        "gauge",
        "Transitions in the table.",
        info.size as f64,
    );
    metric(
        "capacity",
        "gauge",
        "Most transitions the table holds.",
        info.capacity as f64,
    );
    metric(
        "bytes",
        "gauge",
        "Bytes of frames and item bookkeeping.",
        info.bytes as f64,
    );
    metric(
        "byte_budget",
        "gauge",
        "Most bytes the table may use.",
        info.byte_budget as f64,
    );
    metric(
        "bytes_per_transition",
        "gauge",
        "Bytes per stored transition.",
        info.bytes_per_transition(),
    );
    metric(
        "frames",
        "gauge",
        "Distinct frames stored.",
        info.frames as f64,
    );
    metric(
        "inserts_total",
        "counter",
        "Transitions inserted.",
        info.inserts_total as f64,
    );
    metric(
        "samples_total",
        "counter",
        "Transitions sampled.",
        info.samples_total as f64,
    );
    metric(
        "evictions_total",
        "counter",
        "Transitions evicted (FIFO).",
        info.evictions_total as f64,
    );
    metric(
        "inserts_per_second",
        "gauge",
        "Transitions inserted per second, last second.",
        rates.inserts_per_s,
    );
    metric(
        "samples_per_second",
        "gauge",
        "Transitions sampled per second, last second.",
        rates.samples_per_s,
    );
    metric(
        "insert_blocked_seconds_total",
        "counter",
        "Time inserts waited on the rate limiter.",
        info.insert_blocked.as_secs_f64(),
    );
    metric(
        "sample_blocked_seconds_total",
        "counter",
        "Time samples waited on the rate limiter.",
        info.sample_blocked.as_secs_f64(),
    );
    metric(
        "inserts_waiting",
        "gauge",
        "Insert calls waiting on the rate limiter now.",
        info.inserts_waiting as f64,
    );
    metric(
        "samples_waiting",
        "gauge",
        "Sample calls waiting on the rate limiter now.",
        info.samples_waiting as f64,
    );
    metric(
        "open_streams",
        "gauge",
        "Env streams with an open episode.",
        info.open_streams as f64,
    );
    metric(
        "abandoned_steps_total",
        "counter",
        "Pending steps dropped by episodes that never ended.",
        info.abandoned_steps as f64,
    );
    metric(
        "duplicate_chunks_total",
        "counter",
        "Exact resends of stored chunks, acknowledged without storing them again.",
        info.duplicate_chunks as f64,
    );
    metric(
        "priority_max",
        "gauge",
        "Largest priority seen (new items without one get it).",
        info.priority_max,
    );
    metric(
        "priority_mean",
        "gauge",
        "Mean priority of stored items.",
        info.priority_mean,
    );
    metric(
        "restored_items",
        "gauge",
        "Transitions restored from the checkpoint at start.",
        info.restored_items as f64,
    );
    metric(
        "restored_streams",
        "gauge",
        "Open streams restored from the checkpoint at start.",
        info.restored_streams as f64,
    );
    metric(
        "checkpoints_total",
        "counter",
        "Checkpoints written.",
        info.checkpoints_total as f64,
    );
    s
}
