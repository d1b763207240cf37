//! Observability: TensorBoard event files written by hand (TFRecord framing with masked
//! CRC32C, `Event`/`Summary` protobufs as prost structs) and Prometheus text metrics
//! served over a minimal HTTP endpoint.

use std::fs::File;
use std::io::{BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

#[derive(Debug, thiserror::Error)]
pub enum MetricsError {
    #[error("event file i/o failed on {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("event file {path} is corrupt at byte {offset}: {problem}")]
    Corrupt {
        path: PathBuf,
        offset: usize,
        problem: String,
    },
}

/// CRC-32C (Castagnoli), the checksum of TFRecord frames.
const CASTAGNOLI: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISCSI);

/// CRC32C of `data`.
pub fn crc32c(data: &[u8]) -> u32 {
    CASTAGNOLI.checksum(data)
}

/// TFRecord's masked CRC: rotate right by 15 and add a constant, so a CRC of data that
/// itself contains CRCs stays well distributed.
pub fn masked_crc32c(data: &[u8]) -> u32 {
    let c = crc32c(data);
    (c.rotate_right(15)).wrapping_add(0xa282_ead8)
}

/// `tensorflow.Event` (the fields TensorBoard needs for scalars).
#[derive(Clone, PartialEq, prost::Message)]
pub struct Event {
    #[prost(double, tag = "1")]
    pub wall_time: f64,
    #[prost(int64, tag = "2")]
    pub step: i64,
    /// `oneof what`: only one of these is set per event.
    #[prost(string, optional, tag = "3")]
    pub file_version: Option<String>,
    #[prost(message, optional, tag = "5")]
    pub summary: Option<Summary>,
}

/// `tensorflow.Summary`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct Summary {
    #[prost(message, repeated, tag = "1")]
    pub value: Vec<SummaryValue>,
}

/// `tensorflow.Summary.Value` with a scalar.
#[derive(Clone, PartialEq, prost::Message)]
pub struct SummaryValue {
    #[prost(string, tag = "1")]
    pub tag: String,
    #[prost(float, optional, tag = "2")]
    pub simple_value: Option<f32>,
}

/// Appends TFRecord-framed events to `events.out.tfevents.<time>.<host>`.
#[derive(Debug)]
pub struct EventWriter {
    path: PathBuf,
    out: BufWriter<File>,
}

impl EventWriter {
    pub fn create(dir: &Path) -> Result<Self, MetricsError> {
        let err = |path: &Path| {
            let path = path.to_owned();
            move |source| MetricsError::Io { path, source }
        };
        std::fs::create_dir_all(dir).map_err(err(dir))?;
        let host = std::fs::read_to_string("/etc/hostname")
            .map(|h| h.trim().to_owned())
            .unwrap_or_else(|_| "localhost".into());
        let path = dir.join(format!(
            "events.out.tfevents.{}.{host}.{}",
            warpzone_common::time::unix_secs_f64() as u64,
            std::process::id()
        ));
        let file = File::create(&path).map_err(err(&path))?;
        let mut w = Self {
            path,
            out: BufWriter::new(file),
        };
        w.write_event(&Event {
            wall_time: warpzone_common::time::unix_secs_f64(),
            step: 0,
            file_version: Some("brain.Event:2".into()),
            summary: None,
        })?;
        w.flush()?;
        Ok(w)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn io(&self, source: std::io::Error) -> MetricsError {
        MetricsError::Io {
            path: self.path.clone(),
            source,
        }
    }

    /// Writes one record: u64 length, masked CRC of the length, data, masked CRC of data.
    pub fn write_event(&mut self, e: &Event) -> Result<(), MetricsError> {
        let data = prost::Message::encode_to_vec(e);
        let len = (data.len() as u64).to_le_bytes();
        let mut rec = Vec::with_capacity(data.len() + 16);
        rec.extend_from_slice(&len);
        rec.extend_from_slice(&masked_crc32c(&len).to_le_bytes());
        rec.extend_from_slice(&data);
        rec.extend_from_slice(&masked_crc32c(&data).to_le_bytes());
        self.out.write_all(&rec).map_err(|e| self.io(e))
    }

    /// Scalars at one step, in one event.
    pub fn scalars(&mut self, step: u64, values: &[(&str, f64)]) -> Result<(), MetricsError> {
        let value = values
            .iter()
            .filter(|(_, v)| v.is_finite())
            .map(|(t, v)| SummaryValue {
                tag: (*t).to_owned(),
                simple_value: Some(*v as f32),
            })
            .collect();
        self.write_event(&Event {
            wall_time: warpzone_common::time::unix_secs_f64(),
            step: step as i64,
            file_version: None,
            summary: Some(Summary { value }),
        })
    }

    pub fn flush(&mut self) -> Result<(), MetricsError> {
        self.out.flush().map_err(|e| self.io(e))
    }
}

/// Reads every event of a file, checking both CRCs of each record.
pub fn read_events(path: &Path) -> Result<Vec<Event>, MetricsError> {
    let mut bytes = Vec::new();
    File::open(path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .map_err(|source| MetricsError::Io {
            path: path.to_owned(),
            source,
        })?;
    let corrupt = |offset: usize, problem: &str| MetricsError::Corrupt {
        path: path.to_owned(),
        offset,
        problem: problem.to_owned(),
    };
    let mut out = Vec::new();
    let mut i = 0;
    while i < bytes.len() {
        let head = bytes
            .get(i..i + 12)
            .ok_or_else(|| corrupt(i, "truncated header"))?;
        let (len_b, crc_b) = head.split_at(8);
        if masked_crc32c(len_b).to_le_bytes() != crc_b {
            return Err(corrupt(i, "length crc mismatch"));
        }
        let len =
            u64::from_le_bytes(len_b.try_into().map_err(|_| corrupt(i, "bad length"))?) as usize;
        let start = i + 12;
        let data = bytes
            .get(start..start + len)
            .ok_or_else(|| corrupt(start, "truncated data"))?;
        let crc = bytes
            .get(start + len..start + len + 4)
            .ok_or_else(|| corrupt(start + len, "truncated crc"))?;
        if masked_crc32c(data).to_le_bytes() != crc {
            return Err(corrupt(start, "data crc mismatch"));
        }
        out.push(
            <Event as prost::Message>::decode(data).map_err(|e| corrupt(start, &e.to_string()))?,
        );
        i = start + len + 4;
    }
    Ok(out)
}

/// An f64 gauge in an atomic.
#[derive(Debug, Default)]
pub struct Gauge(AtomicU64);

impl Gauge {
    pub fn set(&self, v: f64) {
        self.0.store(v.to_bits(), Ordering::Relaxed);
    }
    pub fn get(&self) -> f64 {
        f64::from_bits(self.0.load(Ordering::Relaxed))
    }
}

/// A monotonically increasing counter.
#[derive(Debug, Default)]
pub struct Counter(AtomicU64);

impl Counter {
    pub fn add(&self, n: u64) {
        self.0.fetch_add(n, Ordering::Relaxed);
    }
    pub fn get(&self) -> u64 {
        self.0.load(Ordering::Relaxed)
    }
}

/// Learner metrics shared by its threads; rendered in Prometheus text format.
#[derive(Debug, Default)]
pub struct Metrics {
    pub updates: Counter,
    pub samples: Counter,
    pub bad_batches: Counter,
    pub priority_updates_dropped: Counter,
    pub episodes: Counter,
    /// Seconds the training thread spent waiting for a batch (0 when replay keeps up).
    pub batch_wait_us: Counter,
    pub loss: Gauge,
    pub mean_q: Gauge,
    pub td_error: Gauge,
    pub grad_norm: Gauge,
    pub updates_per_s: Gauge,
    pub samples_per_s: Gauge,
    pub policy_lag: Gauge,
    pub weights_version: Gauge,
    pub episode_return: Gauge,
    pub eval_return: Gauge,
}

impl Metrics {
    /// Prometheus text exposition format 0.0.4.
    pub fn render(&self) -> String {
        let mut s = String::new();
        let mut counter = |name: &str, help: &str, v: f64| {
            s.push_str(&format!("# HELP warpzone_learner_{name} {help}\n# TYPE warpzone_learner_{name} counter\nwarpzone_learner_{name} {v}\n"));
        };
        counter(
            "updates_total",
            "Gradient updates done.",
            self.updates.get() as f64,
        );
        counter(
            "samples_total",
            "Transitions sampled from replay.",
            self.samples.get() as f64,
        );
        counter(
            "bad_batches_total",
            "Batches refused as malformed.",
            self.bad_batches.get() as f64,
        );
        counter(
            "priority_updates_dropped_total",
            "Priority updates dropped because the sender was behind.",
            self.priority_updates_dropped.get() as f64,
        );
        counter(
            "episodes_total",
            "Episodes reported by actors.",
            self.episodes.get() as f64,
        );
        counter(
            "batch_wait_seconds_total",
            "Time the training thread waited for batches.",
            self.batch_wait_us.get() as f64 / 1e6,
        );
        let mut gauge = |name: &str, help: &str, v: f64| {
            s.push_str(&format!("# HELP warpzone_learner_{name} {help}\n# TYPE warpzone_learner_{name} gauge\nwarpzone_learner_{name} {v}\n"));
        };
        gauge("loss", "Loss of the last logged update.", self.loss.get());
        gauge(
            "mean_q",
            "Mean online Q of the last logged batch.",
            self.mean_q.get(),
        );
        gauge(
            "td_error",
            "Mean priority (|TD| or KL) of the last logged batch.",
            self.td_error.get(),
        );
        gauge(
            "grad_norm",
            "Gradient norm before clipping.",
            self.grad_norm.get(),
        );
        gauge(
            "updates_per_second",
            "Updates per second over the last log interval.",
            self.updates_per_s.get(),
        );
        gauge(
            "samples_per_second",
            "Samples per second over the last log interval.",
            self.samples_per_s.get(),
        );
        gauge(
            "policy_lag",
            "Mean weights versions between acting and learning.",
            self.policy_lag.get(),
        );
        gauge(
            "weights_version",
            "Latest published weights version.",
            self.weights_version.get(),
        );
        gauge(
            "episode_return",
            "Mean return of recently reported episodes.",
            self.episode_return.get(),
        );
        gauge(
            "eval_return",
            "Mean return of recent evaluation episodes.",
            self.eval_return.get(),
        );
        s
    }
}
