//! Checkpoint files: a table [`Snapshot`] written atomically (temp file, fsync, rename, fsync
//! of the folder) with a CRC-32 over the whole content, and read back with every length and
//! reference checked, so a torn or corrupted file is refused rather than half-loaded.
//!
//! Layout (little endian): magic `WZRPCKPT`, format version u32, stack/height/width u32,
//! next_key u64, inserts/deletes/samples u64, max_priority f64, frame count u64 then per frame
//! (id u64, len u32, bytes), item count u64 then per item (key u64, action u32, return f32,
//! discount f32, policy_version u64, priority f64, times_sampled u32, frame count u16, ids
//! u64...), then (format 2) the open streams: count u64 then per stream (stream_id u64,
//! episode_id u64, next_step u64, window_base u64, window length u32, frame ids u64...,
//! pending count u32, then per pending step t u64, action u32, reward f32, end u8 (0 goes on,
//! 1 terminated, 2 truncated), policy_version u64, has-priority u8, priority f32), then the
//! recent chunk records: stream count u64 then per stream (stream_id u64, record count u32,
//! then per record episode_id u64, first_step u64, steps u64, fingerprint u32); then the
//! CRC-32 u32 of everything before it.
//!
//! Format 1 files (no stream sections) are still read: they restore with no open streams.
//! Every stream must pass [`SnapshotStream::check`] and reference only frames of the file.

use std::fs::{self, File};
use std::io::{self, BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

use bytes::Bytes;
use warpzone_common::batch::ObsShape;

use crate::ids::IdSet;
use crate::rate_limiter::RateLimiterCounts;
use crate::table::{
    ChunkRecord, Snapshot, SnapshotItem, SnapshotPending, SnapshotRecent, SnapshotStream,
};
use warpzone_common::nstep::StepEnd;

const MAGIC: &[u8; 8] = b"WZRPCKPT";
/// The format this build writes.
const FORMAT_VERSION: u32 = 2;
/// The oldest format this build reads.
const OLDEST_FORMAT: u32 = 1;
/// The file name inside the checkpoint folder.
pub const FILE_NAME: &str = "replay.ckpt";
/// A frame larger than this in a checkpoint means corruption, whatever the checksum says.
const MAX_FRAME_BYTES: u32 = 16 << 20;

#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("checkpoint i/o on {path}: {source}")]
    Io { path: PathBuf, source: io::Error },
    #[error(
        "{path} is not a warpzone replay checkpoint (bad magic); point checkpoint.dir at a replay checkpoint folder"
    )]
    Magic { path: PathBuf },
    #[error(
        "{path} has checkpoint format {got}, this build reads formats {OLDEST_FORMAT} to {FORMAT_VERSION}; restore with the build that wrote it or delete it"
    )]
    Version { path: PathBuf, got: u32 },
    #[error("{path} is corrupt: {what}; delete it to start empty")]
    Corrupt { path: PathBuf, what: String },
    #[error(
        "{path} checksum mismatch (stored {stored:08x}, computed {computed:08x}); the file is torn or corrupted, delete it to start empty"
    )]
    Checksum {
        path: PathBuf,
        stored: u32,
        computed: u32,
    },
}

/// Checksums every byte that passes through.
struct Crc<W> {
    inner: W,
    hasher: crc32fast::Hasher,
}

impl<W: Write> Write for Crc<W> {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.hasher.update(&buf[..n]);
        Ok(n)
    }
    fn flush(&mut self) -> io::Result<()> {
        self.inner.flush()
    }
}

impl<R: Read> Read for Crc<R> {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.hasher.update(&buf[..n]);
        Ok(n)
    }
}

/// Summary of a written checkpoint.
#[derive(Debug, Clone, PartialEq)]
pub struct Written {
    pub path: PathBuf,
    pub items: u64,
    pub frames: u64,
    /// Open streams the checkpoint holds.
    pub streams: u64,
    pub bytes: u64,
}

/// Writes `snap` to `dir/replay.ckpt` atomically; the previous checkpoint stays intact until
/// the rename.
pub fn write(dir: &Path, snap: &Snapshot) -> Result<Written, CheckpointError> {
    let io_err = |path: &Path| {
        let path = path.to_path_buf();
        move |source| CheckpointError::Io {
            path: path.clone(),
            source,
        }
    };
    fs::create_dir_all(dir).map_err(io_err(dir))?;
    let path = dir.join(FILE_NAME);
    let tmp = dir.join(format!("{FILE_NAME}.tmp"));
    let file = File::create(&tmp).map_err(io_err(&tmp))?;
    let mut w = Crc {
        inner: BufWriter::with_capacity(1 << 20, file),
        hasher: crc32fast::Hasher::new(),
    };
    write_body(&mut w, snap).map_err(io_err(&tmp))?;
    let crc = w.hasher.clone().finalize();
    let mut inner = w.inner;
    inner.write_all(&crc.to_le_bytes()).map_err(io_err(&tmp))?;
    let file = inner.into_inner().map_err(|e| CheckpointError::Io {
        path: tmp.clone(),
        source: e.into_error(),
    })?;
    file.sync_all().map_err(io_err(&tmp))?;
    let bytes = file.metadata().map_err(io_err(&tmp))?.len();
    drop(file);
    fs::rename(&tmp, &path).map_err(io_err(&path))?;
    // Make the rename itself durable.
    if let Ok(d) = File::open(dir) {
        let _ = d.sync_all();
    }
    Ok(Written {
        path,
        items: snap.items.len() as u64,
        frames: snap.frames.len() as u64,
        streams: snap.streams.len() as u64,
        bytes,
    })
}

fn write_body<W: Write>(w: &mut W, snap: &Snapshot) -> io::Result<()> {
    let shape = snap.shape.unwrap_or(ObsShape {
        stack: 0,
        height: 0,
        width: 0,
    });
    w.write_all(MAGIC)?;
    w.write_all(&FORMAT_VERSION.to_le_bytes())?;
    for v in [shape.stack, shape.height, shape.width] {
        w.write_all(&(v as u32).to_le_bytes())?;
    }
    for v in [
        snap.next_key,
        snap.counts.inserts,
        snap.counts.deletes,
        snap.counts.samples,
    ] {
        w.write_all(&v.to_le_bytes())?;
    }
    w.write_all(&snap.max_priority.to_le_bytes())?;
    w.write_all(&(snap.frames.len() as u64).to_le_bytes())?;
    for (id, data) in &snap.frames {
        w.write_all(&id.to_le_bytes())?;
        w.write_all(&(data.len() as u32).to_le_bytes())?;
        w.write_all(data)?;
    }
    w.write_all(&(snap.items.len() as u64).to_le_bytes())?;
    for it in &snap.items {
        w.write_all(&it.key.to_le_bytes())?;
        w.write_all(&it.action.to_le_bytes())?;
        w.write_all(&it.ret.to_le_bytes())?;
        w.write_all(&it.discount.to_le_bytes())?;
        w.write_all(&it.policy_version.to_le_bytes())?;
        w.write_all(&it.priority.to_le_bytes())?;
        w.write_all(&it.times_sampled.to_le_bytes())?;
        w.write_all(&(it.frames.len() as u16).to_le_bytes())?;
        for id in &it.frames {
            w.write_all(&id.to_le_bytes())?;
        }
    }
    w.write_all(&(snap.streams.len() as u64).to_le_bytes())?;
    for st in &snap.streams {
        for v in [st.stream_id, st.episode_id, st.next_step, st.window_base] {
            w.write_all(&v.to_le_bytes())?;
        }
        w.write_all(&len32(st.window.len())?.to_le_bytes())?;
        for id in &st.window {
            w.write_all(&id.to_le_bytes())?;
        }
        w.write_all(&len32(st.pending.len())?.to_le_bytes())?;
        for p in &st.pending {
            w.write_all(&p.t.to_le_bytes())?;
            w.write_all(&p.action.to_le_bytes())?;
            w.write_all(&p.reward.to_le_bytes())?;
            let end: u8 = match p.end {
                StepEnd::Continue => 0,
                StepEnd::Terminated => 1,
                StepEnd::Truncated => 2,
            };
            w.write_all(&[end])?;
            w.write_all(&p.policy_version.to_le_bytes())?;
            w.write_all(&[u8::from(p.priority.is_some())])?;
            w.write_all(&p.priority.unwrap_or(0.0).to_le_bytes())?;
        }
    }
    w.write_all(&(snap.recent.len() as u64).to_le_bytes())?;
    for r in &snap.recent {
        w.write_all(&r.stream_id.to_le_bytes())?;
        w.write_all(&len32(r.chunks.len())?.to_le_bytes())?;
        for c in &r.chunks {
            for v in [c.episode_id, c.first_step, c.steps] {
                w.write_all(&v.to_le_bytes())?;
            }
            w.write_all(&c.fingerprint.to_le_bytes())?;
        }
    }
    Ok(())
}

fn len32(n: usize) -> io::Result<u32> {
    u32::try_from(n).map_err(|_| {
        io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("a list of {n} entries is too long for a checkpoint"),
        )
    })
}

/// Reads `dir/replay.ckpt`; `Ok(None)` when there is none.
pub fn read(dir: &Path) -> Result<Option<Snapshot>, CheckpointError> {
    let path = dir.join(FILE_NAME);
    let file = match File::open(&path) {
        Ok(f) => f,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(None),
        Err(source) => return Err(CheckpointError::Io { path, source }),
    };
    let len = file
        .metadata()
        .map_err(|source| CheckpointError::Io {
            path: path.clone(),
            source,
        })?
        .len();
    let mut r = Reader {
        inner: Crc {
            inner: BufReader::with_capacity(1 << 20, file),
            hasher: crc32fast::Hasher::new(),
        },
        path: &path,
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
            path: path.clone(),
            stored,
            computed,
        });
    }
    Ok(Some(snap))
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

#[cfg(test)]
mod tests {
    use super::*;

    fn pending(t: u64, priority: Option<f32>) -> SnapshotPending {
        SnapshotPending {
            t,
            action: 3,
            reward: 0.25,
            end: StepEnd::Continue,
            policy_version: 7,
            priority,
        }
    }

    fn snap() -> Snapshot {
        Snapshot {
            shape: Some(ObsShape {
                stack: 2,
                height: 2,
                width: 2,
            }),
            next_key: 9,
            counts: RateLimiterCounts {
                inserts: 9,
                deletes: 8,
                samples: 3,
            },
            max_priority: 2.5,
            frames: vec![
                (4, Bytes::from_static(b"abc")),
                (5, Bytes::from_static(b"de")),
                (6, Bytes::from_static(b"f")),
                (7, Bytes::from_static(b"gh")),
            ],
            items: vec![SnapshotItem {
                key: 8,
                frames: vec![4, 4, 5],
                action: 1,
                ret: 0.5,
                discount: 0.9,
                policy_version: 7,
                priority: 2.5,
                times_sampled: 1,
            }],
            // Steps 0..=2 sent, step 0 an item, 1 and 2 pending: the window covers positions
            // 0..=3 (step 1's stack needs positions 0 and 1).
            streams: vec![SnapshotStream {
                stream_id: 11,
                episode_id: 12,
                next_step: 3,
                window_base: 0,
                window: vec![4, 5, 6, 7],
                pending: vec![pending(1, None), pending(2, Some(0.75))],
            }],
            recent: vec![
                SnapshotRecent {
                    stream_id: 11,
                    chunks: vec![ChunkRecord {
                        episode_id: 12,
                        first_step: 0,
                        steps: 3,
                        fingerprint: 0xdead_beef,
                    }],
                },
                SnapshotRecent {
                    stream_id: 13,
                    chunks: vec![ChunkRecord {
                        episode_id: 1,
                        first_step: 4,
                        steps: 2,
                        fingerprint: 5,
                    }],
                },
            ],
        }
    }

    /// Rewrites the trailing checksum so that a test's edit reaches the structural checks.
    fn reseal(bytes: &mut [u8]) {
        let n = bytes.len() - 4;
        let crc = crc32fast::hash(&bytes[..n]);
        bytes[n..].copy_from_slice(&crc.to_le_bytes());
    }

    fn encode(snap: &Snapshot) -> Vec<u8> {
        let dir = tempfile::tempdir().unwrap();
        let w = write(dir.path(), snap).unwrap();
        fs::read(w.path).unwrap()
    }

    fn decode(bytes: &[u8]) -> Result<Option<Snapshot>, CheckpointError> {
        let dir = tempfile::tempdir().unwrap();
        fs::write(dir.path().join(FILE_NAME), bytes).unwrap();
        read(dir.path())
    }

    fn corrupt_what(r: Result<Option<Snapshot>, CheckpointError>) -> String {
        match r {
            Err(CheckpointError::Corrupt { what, .. }) => what,
            other => panic!("expected a corrupt-file error, got {other:?}"),
        }
    }

    #[test]
    fn round_trips_and_detects_corruption() {
        let dir = tempfile::tempdir().unwrap();
        let w = write(dir.path(), &snap()).unwrap();
        assert_eq!((w.items, w.frames, w.streams), (1, 4, 1));
        assert_eq!(read(dir.path()).unwrap(), Some(snap()));
        assert!(!dir.path().join("replay.ckpt.tmp").exists());

        let mut bytes = fs::read(&w.path).unwrap();
        let mid = bytes.len() / 2;
        bytes[mid] ^= 0x40;
        fs::write(&w.path, &bytes).unwrap();
        assert!(read(dir.path()).is_err());

        bytes[mid] ^= 0x40;
        bytes.truncate(bytes.len() - 9);
        fs::write(&w.path, &bytes).unwrap();
        assert!(read(dir.path()).is_err());

        fs::write(&w.path, b"nonsense, not a checkpoint").unwrap();
        assert!(matches!(
            read(dir.path()),
            Err(CheckpointError::Magic { .. })
        ));
    }

    #[test]
    fn format_1_files_still_load_without_streams() {
        // A format 1 file is a format 2 file without the two stream sections.
        let old = Snapshot {
            streams: Vec::new(),
            recent: Vec::new(),
            ..snap()
        };
        let mut bytes = encode(&old);
        bytes[8..12].copy_from_slice(&1u32.to_le_bytes());
        let crc_at = bytes.len() - 4;
        bytes.drain(crc_at - 16..crc_at);
        reseal(&mut bytes);
        assert_eq!(decode(&bytes).unwrap(), Some(old.clone()));

        // Format 1 ends after the items: anything more is refused.
        let mut longer = bytes.clone();
        let at = longer.len() - 4;
        longer.splice(at..at, [0u8; 16]);
        reseal(&mut longer);
        assert!(corrupt_what(decode(&longer)).contains("follow the last section"));

        let mut future = encode(&snap());
        future[8..12].copy_from_slice(&3u32.to_le_bytes());
        reseal(&mut future);
        let err = decode(&future).unwrap_err();
        assert!(
            matches!(err, CheckpointError::Version { got: 3, .. }),
            "{err}"
        );
        assert!(err.to_string().contains("reads formats 1 to 2"), "{err}");
    }

    #[test]
    fn inconsistent_streams_are_refused_as_corrupt() {
        type Edit = fn(&mut Snapshot);
        let cases: Vec<(&str, Edit)> = vec![
            ("which the file lacks", |s| s.streams[0].window[3] = 99),
            ("window has 3 frames", |s| s.streams[0].window.truncate(3)),
            ("past its next step", |s| {
                s.streams[0].window_base = 4;
                s.streams[0].window.clear();
            }),
            ("should be step 1", |s| s.streams[0].pending[0].t = 0),
            ("ends the episode", |s| {
                s.streams[0].pending[1].end = StepEnd::Terminated
            }),
            ("not finite", |s| s.streams[0].pending[0].reward = f32::NAN),
            ("not finite", |s| {
                s.streams[0].pending[1].priority = Some(-1.0)
            }),
            ("needs position 0", |s| {
                s.streams[0].window_base = 1;
                s.streams[0].window.remove(0);
            }),
            ("4 pending steps but only 3", |s| {
                let p = s.streams[0].pending.clone();
                s.streams[0].pending = [p.clone(), p].concat();
            }),
            ("stream 11 is listed twice", |s| {
                let st = s.streams[0].clone();
                s.streams.push(st);
            }),
            ("records of stream 13 are listed twice", |s| {
                let r = s.recent[1].clone();
                s.recent.push(r);
            }),
            ("a chunk of 0 steps", |s| s.recent[0].chunks[0].steps = 0),
        ];
        for (want, edit) in cases {
            let mut bad = snap();
            edit(&mut bad);
            let what = corrupt_what(decode(&encode(&bad)));
            assert!(what.contains(want), "expected {want:?}, got {what:?}");
        }
    }

    #[test]
    fn flipped_or_cut_stream_sections_never_load_wrongly_or_panic() {
        let good = encode(&snap());
        let plain = encode(&Snapshot {
            streams: Vec::new(),
            recent: Vec::new(),
            ..snap()
        });
        // The stream sections start where the file without them has its two zero counts.
        let start = plain.len() - 4 - 16;
        assert_eq!(good[..start], plain[..start]);
        let end = good.len() - 4;
        // Specific fields: the end flag, the priority flag and the window length.
        let window_len_at = start + 8 + 32;
        let first_pending_at = window_len_at + 4 + 4 * 8 + 4;
        for (at, value, want) in [
            (first_pending_at + 16, 7u8, "end flag 7"),
            (first_pending_at + 25, 2, "priority flag 2"),
            (window_len_at, 200, "cannot fit"),
        ] {
            let mut bad = good.clone();
            bad[at] = value;
            reseal(&mut bad);
            let what = corrupt_what(decode(&bad));
            assert!(
                what.contains(want),
                "byte {at}: expected {want:?}, got {what:?}"
            );
        }
        let mut refused = 0;
        for at in start..end {
            for x in [0x01u8, 0x80, 0xff] {
                let mut bad = good.clone();
                bad[at] ^= x;
                // Unsealed, the checksum catches what the structure does not.
                assert!(decode(&bad).is_err(), "flip {x:#x} at {at} loaded");
                reseal(&mut bad);
                match decode(&bad) {
                    Err(CheckpointError::Corrupt { .. }) => refused += 1,
                    Err(e) => panic!("flip {x:#x} at {at}: unexpected {e}"),
                    // A flip in an id, a reward or a fingerprint keeps the file consistent;
                    // it must then still read back as what it says.
                    Ok(Some(s)) => {
                        for st in &s.streams {
                            st.check(2).unwrap();
                        }
                    }
                    Ok(None) => unreachable!(),
                }
            }
        }
        assert!(refused > 50, "only {refused} flips refused");
        for cut in start..good.len() {
            let mut short = good[..cut].to_vec();
            if short.len() >= 4 {
                reseal(&mut short);
            }
            assert!(
                matches!(decode(&short), Err(CheckpointError::Corrupt { .. })),
                "a file cut at {cut} was not refused as corrupt"
            );
        }
    }

    #[test]
    fn missing_file_is_none() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(read(dir.path()).unwrap(), None);
    }
}
