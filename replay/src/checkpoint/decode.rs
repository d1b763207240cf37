//! Decoding: the bytes of a checkpoint file back into a [`Snapshot`], with every length
//! checked against what is left of the file before anything is allocated, every open stream
//! checked, and the trailing CRC-32 compared, so a torn or corrupted file is refused rather
//! than half-loaded (the layout is in the `checkpoint` module docs).

use std::io::{self, Read};
use std::path::Path;

use bytes::Bytes;
use warpzone_common::batch::ObsShape;
use warpzone_common::nstep::StepEnd;

use super::format::{CheckpointError, Crc, FORMAT_VERSION, MAGIC, MAX_FRAME_BYTES, OLDEST_FORMAT};
use crate::ids::IdSet;
use crate::rate_limiter::RateLimiterCounts;
use crate::table::{
    ChunkRecord, Snapshot, SnapshotItem, SnapshotPending, SnapshotRecent, SnapshotStream,
};

/// Reads a whole checkpoint file of `len` bytes from `inner`: the sections, then the
/// checksum, which must match everything before it. `path` names the file in errors.
pub(super) fn read_sealed<R: Read>(
    inner: R,
    path: &Path,
    len: u64,
) -> Result<Snapshot, CheckpointError> {
    let mut r = Reader {
        inner: Crc {
            inner,
            hasher: crc32fast::Hasher::new(),
        },
        path,
        remaining: len.saturating_sub(4),
    };
    let snap = read_body(&mut r)?;
    if r.remaining != 0 {
        return Err(r.corrupt(format!("{} bytes follow the last section", r.remaining)));
    }
    let computed = r.inner.hasher.clone().finalize();
    let mut tail = [0u8; 4];
    r.inner.inner.read_exact(&mut tail).map_err(|e| r.io(e))?;
    let stored = u32::from_le_bytes(tail);
    if stored != computed {
        return Err(CheckpointError::Checksum {
            path: path.to_path_buf(),
            stored,
            computed,
        });
    }
    Ok(snap)
}

struct Reader<'a, R> {
    inner: Crc<R>,
    path: &'a Path,
    /// Bytes left before the checksum, so lengths are checked before allocating.
    remaining: u64,
}

impl<R: Read> Reader<'_, R> {
    fn corrupt(&self, what: String) -> CheckpointError {
        CheckpointError::Corrupt {
            path: self.path.to_path_buf(),
            what,
        }
    }
    fn io(&self, e: io::Error) -> CheckpointError {
        if e.kind() == io::ErrorKind::UnexpectedEof {
            self.corrupt("the file ends early".into())
        } else {
            CheckpointError::Io {
                path: self.path.to_path_buf(),
                source: e,
            }
        }
    }
    fn bytes(&mut self, n: u64) -> Result<Vec<u8>, CheckpointError> {
        if n > self.remaining {
            return Err(self.corrupt(format!(
                "a field of {n} bytes runs past the end of the file"
            )));
        }
        let mut buf = vec![0u8; n as usize];
        self.inner.read_exact(&mut buf).map_err(|e| self.io(e))?;
        self.remaining -= n;
        Ok(buf)
    }
    fn array<const N: usize>(&mut self) -> Result<[u8; N], CheckpointError> {
        let v = self.bytes(N as u64)?;
        let mut a = [0u8; N];
        a.copy_from_slice(&v);
        Ok(a)
    }
    fn u8(&mut self) -> Result<u8, CheckpointError> {
        Ok(self.array::<1>()?[0])
    }
    fn u16(&mut self) -> Result<u16, CheckpointError> {
        Ok(u16::from_le_bytes(self.array()?))
    }
    fn u32(&mut self) -> Result<u32, CheckpointError> {
        Ok(u32::from_le_bytes(self.array()?))
    }
    fn u64(&mut self) -> Result<u64, CheckpointError> {
        Ok(u64::from_le_bytes(self.array()?))
    }
    fn f32(&mut self) -> Result<f32, CheckpointError> {
        Ok(f32::from_le_bytes(self.array()?))
    }
    fn f64(&mut self) -> Result<f64, CheckpointError> {
        Ok(f64::from_le_bytes(self.array()?))
    }
    /// A count of records of at least `min_record` bytes each, checked against the file size.
    fn count(&mut self, what: &str, min_record: u64) -> Result<u64, CheckpointError> {
        let n = self.u64()?;
        self.fits(n, what, min_record)
    }
    /// [`Reader::count`] of a u32 count.
    fn count32(&mut self, what: &str, min_record: u64) -> Result<u64, CheckpointError> {
        let n = u64::from(self.u32()?);
        self.fits(n, what, min_record)
    }
    fn fits(&self, n: u64, what: &str, min_record: u64) -> Result<u64, CheckpointError> {
        if n.saturating_mul(min_record) > self.remaining {
            return Err(self.corrupt(format!("{n} {what} cannot fit in the rest of the file")));
        }
        Ok(n)
    }
}

fn read_body<R: Read>(r: &mut Reader<'_, R>) -> Result<Snapshot, CheckpointError> {
    let magic: [u8; 8] = r.array()?;
    if &magic != MAGIC {
        return Err(CheckpointError::Magic {
            path: r.path.to_path_buf(),
        });
    }
    let version = r.u32()?;
    if !(OLDEST_FORMAT..=FORMAT_VERSION).contains(&version) {
        return Err(CheckpointError::Version {
            path: r.path.to_path_buf(),
            got: version,
        });
    }
    let shape = ObsShape {
        stack: r.u32()? as usize,
        height: r.u32()? as usize,
        width: r.u32()? as usize,
    };
    let next_key = r.u64()?;
    let counts = RateLimiterCounts {
        inserts: r.u64()?,
        deletes: r.u64()?,
        samples: r.u64()?,
    };
    let max_priority = r.f64()?;
    let n_frames = r.count("frames", 12)?;
    let mut frames = Vec::with_capacity(n_frames as usize);
    for _ in 0..n_frames {
        let id = r.u64()?;
        let len = r.u32()?;
        if len > MAX_FRAME_BYTES {
            return Err(r.corrupt(format!("frame {id} claims {len} bytes")));
        }
        frames.push((id, Bytes::from(r.bytes(u64::from(len))?)));
    }
    let n_items = r.count("items", 46)?;
    let mut items = Vec::with_capacity(n_items as usize);
    for _ in 0..n_items {
        let key = r.u64()?;
        let action = r.u32()?;
        let ret = r.f32()?;
        let discount = r.f32()?;
        let policy_version = r.u64()?;
        let priority = r.f64()?;
        let times_sampled = r.u32()?;
        let nf = r.u16()?;
        let mut ids = Vec::with_capacity(nf as usize);
        for _ in 0..nf {
            ids.push(r.u64()?);
        }
        items.push(SnapshotItem {
            key,
            frames: ids,
            action,
            ret,
            discount,
            policy_version,
            priority,
            times_sampled,
        });
    }
    let (streams, recent) = if version >= 2 {
        let streams = read_streams(r, shape.stack, &frames)?;
        (streams, read_recent(r)?)
    } else {
        (Vec::new(), Vec::new())
    };
    Ok(Snapshot {
        shape: Some(shape),
        next_key,
        counts,
        max_priority,
        frames,
        items,
        streams,
        recent,
    })
}

/// The open-stream section: each stream consistent, unique and referring only to `frames`.
fn read_streams<R: Read>(
    r: &mut Reader<'_, R>,
    stack: usize,
    frames: &[(u64, Bytes)],
) -> Result<Vec<SnapshotStream>, CheckpointError> {
    let n = r.count("streams", 40)?;
    let mut streams = Vec::with_capacity(n as usize);
    let mut ids = std::collections::HashSet::with_capacity(n as usize);
    let mut needed = IdSet::default();
    for _ in 0..n {
        let stream_id = r.u64()?;
        let episode_id = r.u64()?;
        let next_step = r.u64()?;
        let window_base = r.u64()?;
        let nw = r.count32("window frames", 8)?;
        let mut window = Vec::with_capacity(nw as usize);
        for _ in 0..nw {
            window.push(r.u64()?);
        }
        let np = r.count32("pending steps", 30)?;
        let mut pending = Vec::with_capacity(np as usize);
        for _ in 0..np {
            let t = r.u64()?;
            let action = r.u32()?;
            let reward = r.f32()?;
            let end = match r.u8()? {
                0 => StepEnd::Continue,
                1 => StepEnd::Terminated,
                2 => StepEnd::Truncated,
                b => {
                    return Err(r.corrupt(format!(
                        "stream {stream_id}'s pending step {t} has end flag {b}"
                    )));
                }
            };
            let policy_version = r.u64()?;
            let has_priority = r.u8()?;
            let value = r.f32()?;
            let priority = match has_priority {
                0 => None,
                1 => Some(value),
                b => {
                    return Err(r.corrupt(format!(
                        "stream {stream_id}'s pending step {t} has priority flag {b}"
                    )));
                }
            };
            pending.push(SnapshotPending {
                t,
                action,
                reward,
                end,
                policy_version,
                priority,
            });
        }
        let st = SnapshotStream {
            stream_id,
            episode_id,
            next_step,
            window_base,
            window,
            pending,
        };
        st.check(stack).map_err(|what| r.corrupt(what))?;
        if !ids.insert(stream_id) {
            return Err(r.corrupt(format!("stream {stream_id} is listed twice")));
        }
        needed.extend(st.window.iter().copied());
        streams.push(st);
    }
    if !needed.is_empty() {
        for (id, _) in frames {
            needed.remove(id);
        }
        if let Some(id) = needed.iter().min() {
            let stream = streams
                .iter()
                .find(|s| s.window.contains(id))
                .map_or(0, |s| s.stream_id);
            return Err(r.corrupt(format!(
                "stream {stream}'s window refers to frame {id}, which the file lacks"
            )));
        }
    }
    Ok(streams)
}

/// The recent chunk records section: unique streams, non-empty chunks.
fn read_recent<R: Read>(r: &mut Reader<'_, R>) -> Result<Vec<SnapshotRecent>, CheckpointError> {
    let n = r.count("chunk record lists", 12)?;
    let mut out = Vec::with_capacity(n as usize);
    let mut ids = std::collections::HashSet::with_capacity(n as usize);
    for _ in 0..n {
        let stream_id = r.u64()?;
        if !ids.insert(stream_id) {
            return Err(r.corrupt(format!(
                "the chunk records of stream {stream_id} are listed twice"
            )));
        }
        let nc = r.count32("chunk records", 28)?;
        let mut chunks = Vec::with_capacity(nc as usize);
        for _ in 0..nc {
            let c = ChunkRecord {
                episode_id: r.u64()?,
                first_step: r.u64()?,
                steps: r.u64()?,
                fingerprint: r.u32()?,
            };
            if c.steps == 0 || c.first_step.checked_add(c.steps).is_none() {
                return Err(r.corrupt(format!(
                    "stream {stream_id} records a chunk of {} steps from step {}",
                    c.steps, c.first_step
                )));
            }
            chunks.push(c);
        }
        out.push(SnapshotRecent { stream_id, chunks });
    }
    Ok(out)
}
