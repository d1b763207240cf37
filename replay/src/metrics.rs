//! The replay server's Prometheus metrics: the table's state, encoded from a
//! [`TableInfo`] snapshot taken at scrape time ([`TableCollector`]), and the server's
//! insert and sample latencies ([`ServerMetrics`]). Served by
//! [`warpzone_telemetry::metrics::serve`].

use std::sync::{Arc, Mutex};

use warpzone_telemetry::metrics::prometheus_client::encoding::{
    DescriptorEncoder, EncodeCounterValue, EncodeGaugeValue,
};
use warpzone_telemetry::metrics::prometheus_client::metrics::counter::ConstCounter;
use warpzone_telemetry::metrics::prometheus_client::metrics::gauge::ConstGauge;
use warpzone_telemetry::metrics::{Collector, Histogram, Registry, encode_value};

use crate::table::{Table, TableInfo};

/// Rates over the last second, kept by the server's metrics ticker.
#[derive(Debug, Default, Clone, Copy)]
pub struct Rates {
    /// Items inserted per second.
    pub inserts_per_s: f64,
    /// Items sampled per second.
    pub samples_per_s: f64,
}

/// What the server measures as it handles requests.
#[derive(Debug, Clone)]
pub struct ServerMetrics {
    /// Seconds from an insert chunk's arrival to the table holding it (decoding, checks and
    /// any wait for the lock or the rate limiter), once per chunk.
    pub insert_seconds: Histogram,
    /// Seconds to draw one sample batch, any wait for the rate limiter included.
    pub sample_seconds: Histogram,
}

impl Default for ServerMetrics {
    fn default() -> Self {
        ServerMetrics {
            insert_seconds: warpzone_telemetry::metrics::latency_histogram(),
            sample_seconds: warpzone_telemetry::metrics::latency_histogram(),
        }
    }
}

/// The replay server's registry (`warpzone_replay_*`): the table's state from `table` and
/// `rates` at each scrape, and `server`'s histograms.
pub fn registry(table: Arc<Table>, rates: Arc<Mutex<Rates>>, server: &ServerMetrics) -> Registry {
    let mut r = warpzone_telemetry::metrics::registry("replay");
    r.register_collector(Box::new(TableCollector { table, rates }));
    r.register(
        "insert_seconds",
        "Seconds from an insert chunk's arrival to the table holding it",
        server.insert_seconds.clone(),
    );
    r.register(
        "sample_seconds",
        "Seconds to draw one sample batch, rate-limiter waits included",
        server.sample_seconds.clone(),
    );
    r
}

/// Encodes the table's state as it is when scraped, each value labelled with `selector`.
#[derive(Debug)]
pub struct TableCollector {
    table: Arc<Table>,
    rates: Arc<Mutex<Rates>>,
}

impl Collector for TableCollector {
    fn encode(&self, encoder: DescriptorEncoder<'_>) -> Result<(), std::fmt::Error> {
        let info = self.table.info();
        let rates = *self.rates.lock().unwrap_or_else(|e| e.into_inner());
        encode_info(encoder, &info, rates, self.table.selector_kind().name())
    }
}

/// Encodes `info` and `rates`, each value labelled with `selector`.
pub fn encode_info(
    encoder: DescriptorEncoder<'_>,
    info: &TableInfo,
    rates: Rates,
    selector: &str,
) -> Result<(), std::fmt::Error> {
    let mut m = Exposition {
        encoder,
        labels: [("selector", selector)],
    };
    size(&mut m, info)?;
    traffic(&mut m, info, rates)?;
    waits(&mut m, info)?;
    streams(&mut m, info)?;
    priorities(&mut m, info)?;
    checkpoints(&mut m, info)
}

/// The exposition being written, each value labelled with the table's selector.
struct Exposition<'e, 's> {
    encoder: DescriptorEncoder<'e>,
    labels: [(&'static str, &'s str); 1],
}

type Written = Result<(), std::fmt::Error>;

impl Exposition<'_, '_> {
    // Generic over u64 and f64: the snapshot holds both.
    fn gauge<N: EncodeGaugeValue>(&mut self, name: &str, help: &str, v: N) -> Written {
        encode_value(
            &mut self.encoder,
            name,
            help,
            &self.labels,
            &ConstGauge::new(v),
        )
    }
    /// `name` without `_total`: the encoder appends it.
    fn counter<N: EncodeCounterValue>(&mut self, name: &str, help: &str, v: N) -> Written {
        encode_value(
            &mut self.encoder,
            name,
            help,
            &self.labels,
            &ConstCounter::new(v),
        )
    }
}

/// How full the table is, in transitions and bytes.
fn size(m: &mut Exposition<'_, '_>, info: &TableInfo) -> Written {
    m.gauge("size", "Transitions in the table.", info.size)?;
    m.gauge(
        "capacity",
        "Most transitions the table holds.",
        info.capacity,
    )?;
    m.gauge("bytes", "Bytes of frames and item bookkeeping.", info.bytes)?;
    m.gauge(
        "byte_budget",
        "Most bytes the table may use.",
        info.byte_budget,
    )?;
    m.gauge(
        "bytes_per_transition",
        "Bytes per stored transition.",
        info.bytes_per_transition(),
    )?;
    m.gauge("frames", "Distinct frames stored.", info.frames)
}

/// What went in and out: totals and the last second's rates.
fn traffic(m: &mut Exposition<'_, '_>, info: &TableInfo, rates: Rates) -> Written {
    m.counter("inserts", "Transitions inserted.", info.inserts_total)?;
    m.counter("samples", "Transitions sampled.", info.samples_total)?;
    m.counter(
        "evictions",
        "Transitions evicted (FIFO).",
        info.evictions_total,
    )?;
    m.gauge(
        "inserts_per_second",
        "Transitions inserted per second, last second.",
        rates.inserts_per_s,
    )?;
    m.gauge(
        "samples_per_second",
        "Transitions sampled per second, last second.",
        rates.samples_per_s,
    )
}

/// Time and calls held back by the rate limiter.
fn waits(m: &mut Exposition<'_, '_>, info: &TableInfo) -> Written {
    m.counter(
        "insert_blocked_seconds",
        "Time inserts waited on the rate limiter.",
        info.insert_blocked.as_secs_f64(),
    )?;
    m.counter(
        "sample_blocked_seconds",
        "Time samples waited on the rate limiter.",
        info.sample_blocked.as_secs_f64(),
    )?;
    m.gauge(
        "inserts_waiting",
        "Insert calls waiting on the rate limiter now.",
        info.inserts_waiting,
    )?;
    m.gauge(
        "samples_waiting",
        "Sample calls waiting on the rate limiter now.",
        info.samples_waiting,
    )
}

/// The env streams' open episodes and what they sent again or left unfinished.
fn streams(m: &mut Exposition<'_, '_>, info: &TableInfo) -> Written {
    m.gauge(
        "open_streams",
        "Env streams with an open episode.",
        info.open_streams,
    )?;
    m.counter(
        "abandoned_steps",
        "Pending steps dropped by episodes that never ended.",
        info.abandoned_steps,
    )?;
    m.counter(
        "expired_streams",
        "Open episodes dropped because their actor disconnected and did not come back in time.",
        info.expired_streams,
    )?;
    m.counter(
        "duplicate_chunks",
        "Exact resends of stored chunks, acknowledged without storing them again.",
        info.duplicate_chunks,
    )
}

/// The priorities of stored items.
fn priorities(m: &mut Exposition<'_, '_>, info: &TableInfo) -> Written {
    m.gauge(
        "priority_max",
        "Largest priority seen (new items without one get it).",
        info.priority_max,
    )?;
    m.gauge(
        "priority_mean",
        "Mean priority of stored items.",
        info.priority_mean,
    )
}

/// What came from the checkpoint at start, and checkpoints since.
fn checkpoints(m: &mut Exposition<'_, '_>, info: &TableInfo) -> Written {
    m.gauge(
        "restored_items",
        "Transitions restored from the checkpoint at start.",
        info.restored_items,
    )?;
    m.gauge(
        "restored_streams",
        "Open streams restored from the checkpoint at start.",
        info.restored_streams,
    )?;
    m.counter(
        "checkpoints",
        "Checkpoints written.",
        info.checkpoints_total,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug)]
    struct Fixed(TableInfo);

    impl Collector for Fixed {
        fn encode(&self, e: DescriptorEncoder<'_>) -> Result<(), std::fmt::Error> {
            let rates = Rates {
                inserts_per_s: 12.5,
                samples_per_s: 0.0,
            };
            encode_info(e, &self.0, rates, "prioritized")
        }
    }

    #[test]
    fn the_snapshot_keeps_todays_names_and_values() {
        let info = TableInfo {
            size: 10,
            inserts_total: 12,
            checkpoints_total: 2,
            insert_blocked: std::time::Duration::from_millis(1500),
            ..TableInfo::default()
        };
        let mut r = warpzone_telemetry::metrics::registry("replay");
        r.register_collector(Box::new(Fixed(info)));
        let text = warpzone_telemetry::metrics::render(&r).unwrap();
        for line in [
            "warpzone_replay_size{selector=\"prioritized\"} 10",
            "warpzone_replay_inserts_total{selector=\"prioritized\"} 12",
            "warpzone_replay_checkpoints_total{selector=\"prioritized\"} 2",
            "warpzone_replay_insert_blocked_seconds_total{selector=\"prioritized\"} 1.5",
            "warpzone_replay_inserts_per_second{selector=\"prioritized\"} 12.5",
            "# TYPE warpzone_replay_evictions counter",
            "# HELP warpzone_replay_size Transitions in the table.",
        ] {
            assert!(
                text.contains(&format!("{line}\n")),
                "missing {line:?} in\n{text}"
            );
        }
        assert!(!text.contains("_total_total"), "{text}");
    }
}
