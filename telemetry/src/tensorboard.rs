//! TensorBoard event files, written and read by hand: TFRecord framing with masked CRC32C
//! around `Event` / `Summary` protobufs declared as prost structs (the fields scalars use).

use std::fs::File;
use std::io::{BufWriter, Read, Write};
use std::path::{Path, PathBuf};

/// Why writing or reading an event file failed.
#[derive(Debug, thiserror::Error)]
pub enum TensorboardError {
    /// Opening, writing, flushing or reading the file failed.
    #[error("event file i/o failed on {path}: {source}")]
    Io {
        /// The event file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A record of the file is malformed (truncated, bad CRC, undecodable event).
    #[error("event file {path} is corrupt at byte {offset}: {problem}")]
    Corrupt {
        /// The event file.
        path: PathBuf,
        /// Byte offset in the file where the problem was found.
        offset: usize,
        /// What is wrong.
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
    /// When the event was written, in Unix seconds.
    #[prost(double, tag = "1")]
    pub wall_time: f64,
    /// Training step the event belongs to.
    #[prost(int64, tag = "2")]
    pub step: i64,
    /// `oneof what`: only one of these is set per event.
    #[prost(string, optional, tag = "3")]
    pub file_version: Option<String>,
    /// The scalars, for a summary event.
    #[prost(message, optional, tag = "5")]
    pub summary: Option<Summary>,
}

/// `tensorflow.Summary`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct Summary {
    /// One entry per scalar.
    #[prost(message, repeated, tag = "1")]
    pub value: Vec<SummaryValue>,
}

/// `tensorflow.Summary.Value` with a scalar.
#[derive(Clone, PartialEq, prost::Message)]
pub struct SummaryValue {
    /// The scalar's name (its TensorBoard tag).
    #[prost(string, tag = "1")]
    pub tag: String,
    /// The scalar's value.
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
    /// Creates `dir` if needed and a new event file in it, starting with the file-version event.
    pub fn create(dir: &Path) -> Result<Self, TensorboardError> {
        let err = |path: &Path| {
            let path = path.to_owned();
            move |source| TensorboardError::Io { path, source }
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

    /// The event file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn io(&self, source: std::io::Error) -> TensorboardError {
        TensorboardError::Io {
            path: self.path.clone(),
            source,
        }
    }

    /// Writes one record: u64 length, masked CRC of the length, data, masked CRC of data.
    pub fn write_event(&mut self, e: &Event) -> Result<(), TensorboardError> {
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
    pub fn scalars(&mut self, step: u64, values: &[(&str, f64)]) -> Result<(), TensorboardError> {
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

    /// Flushes buffered records to the file.
    pub fn flush(&mut self) -> Result<(), TensorboardError> {
        self.out.flush().map_err(|e| self.io(e))
    }
}

/// Reads every event of a file, checking both CRCs of each record.
pub fn read_events(path: &Path) -> Result<Vec<Event>, TensorboardError> {
    let mut bytes = Vec::new();
    File::open(path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .map_err(|source| TensorboardError::Io {
            path: path.to_owned(),
            source,
        })?;
    let corrupt = |offset: usize, problem: &str| TensorboardError::Corrupt {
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
