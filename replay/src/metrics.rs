//! Prometheus text exposition of the table's state (served by
//! [`warpzone_telemetry::metrics_http`]).

use std::fmt::Write as _;

use crate::table::TableInfo;

/// Rates over the last second, kept by the server's metrics ticker.
#[derive(Debug, Default, Clone, Copy)]
pub struct Rates {
    /// Items inserted per second.
    pub inserts_per_s: f64,
    /// Items sampled per second.
    pub samples_per_s: f64,
}

/// The table's metrics in the Prometheus text format, each labelled with `selector`.
pub fn render(info: &TableInfo, rates: Rates, selector: &str) -> String {
    let mut m = Exposition {
        text: String::with_capacity(2048),
        selector,
    };
    size(&mut m, info);
    traffic(&mut m, info, rates);
    waits(&mut m, info);
    streams(&mut m, info);
    priorities(&mut m, info);
    checkpoints(&mut m, info);
    m.text
}

/// The text being written, each metric labelled with the table's selector.
struct Exposition<'a> {
    text: String,
    selector: &'a str,
}

impl Exposition<'_> {
    fn metric(&mut self, name: &str, kind: &str, help: &str, value: f64) {
        let (s, selector) = (&mut self.text, self.selector);
        let _ = writeln!(s, "# HELP warpzone_replay_{name} {help}");
        let _ = writeln!(s, "# TYPE warpzone_replay_{name} {kind}");
        let _ = writeln!(
            s,
            "warpzone_replay_{name}{{selector=\"{selector}\"}} {value}"
        );
    }
}

/// How full the table is, in transitions and bytes.
fn size(m: &mut Exposition<'_>, info: &TableInfo) {
    m.metric(
        "size",
        "gauge",
        "Transitions in the table.",
        info.size as f64,
    );
    m.metric(
        "capacity",
        "gauge",
        "Most transitions the table holds.",
        info.capacity as f64,
    );
    m.metric(
        "bytes",
        "gauge",
        "Bytes of frames and item bookkeeping.",
        info.bytes as f64,
    );
    m.metric(
        "byte_budget",
        "gauge",
        "Most bytes the table may use.",
        info.byte_budget as f64,
    );
    m.metric(
        "bytes_per_transition",
        "gauge",
        "Bytes per stored transition.",
        info.bytes_per_transition(),
    );
    m.metric(
        "frames",
        "gauge",
        "Distinct frames stored.",
        info.frames as f64,
    );
}

/// What went in and out: totals and the last second's rates.
fn traffic(m: &mut Exposition<'_>, info: &TableInfo, rates: Rates) {
    m.metric(
        "inserts_total",
        "counter",
        "Transitions inserted.",
        info.inserts_total as f64,
    );
    m.metric(
        "samples_total",
        "counter",
        "Transitions sampled.",
        info.samples_total as f64,
    );
    m.metric(
        "evictions_total",
        "counter",
        "Transitions evicted (FIFO).",
        info.evictions_total as f64,
    );
    m.metric(
        "inserts_per_second",
        "gauge",
        "Transitions inserted per second, last second.",
        rates.inserts_per_s,
    );
    m.metric(
        "samples_per_second",
        "gauge",
        "Transitions sampled per second, last second.",
        rates.samples_per_s,
    );
}

/// Time and calls held back by the rate limiter.
fn waits(m: &mut Exposition<'_>, info: &TableInfo) {
    m.metric(
        "insert_blocked_seconds_total",
        "counter",
        "Time inserts waited on the rate limiter.",
        info.insert_blocked.as_secs_f64(),
    );
    m.metric(
        "sample_blocked_seconds_total",
        "counter",
        "Time samples waited on the rate limiter.",
        info.sample_blocked.as_secs_f64(),
    );
    m.metric(
        "inserts_waiting",
        "gauge",
        "Insert calls waiting on the rate limiter now.",
        info.inserts_waiting as f64,
    );
    m.metric(
        "samples_waiting",
        "gauge",
        "Sample calls waiting on the rate limiter now.",
        info.samples_waiting as f64,
    );
}

/// The env streams' open episodes and what they sent again or left unfinished.
fn streams(m: &mut Exposition<'_>, info: &TableInfo) {
    m.metric(
        "open_streams",
        "gauge",
        "Env streams with an open episode.",
        info.open_streams as f64,
    );
    m.metric(
        "abandoned_steps_total",
        "counter",
        "Pending steps dropped by episodes that never ended.",
        info.abandoned_steps as f64,
    );
    m.metric(
        "expired_streams_total",
        "counter",
        "Open episodes dropped because their actor disconnected and did not come back in time.",
        info.expired_streams as f64,
    );
    m.metric(
        "duplicate_chunks_total",
        "counter",
        "Exact resends of stored chunks, acknowledged without storing them again.",
        info.duplicate_chunks as f64,
    );
}

/// The priorities of stored items.
fn priorities(m: &mut Exposition<'_>, info: &TableInfo) {
    m.metric(
        "priority_max",
        "gauge",
        "Largest priority seen (new items without one get it).",
        info.priority_max,
    );
    m.metric(
        "priority_mean",
        "gauge",
        "Mean priority of stored items.",
        info.priority_mean,
    );
}

/// What came from the checkpoint at start, and checkpoints since.
fn checkpoints(m: &mut Exposition<'_>, info: &TableInfo) {
    m.metric(
        "restored_items",
        "gauge",
        "Transitions restored from the checkpoint at start.",
        info.restored_items as f64,
    );
    m.metric(
        "restored_streams",
        "gauge",
        "Open streams restored from the checkpoint at start.",
        info.restored_streams as f64,
    );
    m.metric(
        "checkpoints_total",
        "counter",
        "Checkpoints written.",
        info.checkpoints_total as f64,
    );
}
