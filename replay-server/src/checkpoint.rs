//! Checkpoint files: a table [`Snapshot`] written atomically (temp file, fsync, rename, fsync
//! of the folder) with a CRC-32 over the whole content, and read back with every length and
//! reference checked, so a torn or corrupted file is refused rather than half-loaded.
//!
//! Layout (little endian): magic `WZRPCKPT`, format version u32, stack/height/width u32,
//! next_key u64, inserts/deletes/samples u64, max_priority f64, frame count u64 then per frame
//! (id u64, len u32, bytes), item count u64 then per item (key u64, action u32, return f32,
//! discount f32, policy_version u64, priority f64, times_sampled u32, frame count u16, ids
//! u64...), then the CRC-32 u32 of everything before it.

use std::fs::{self, File};
use std::io::{self, BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

use bytes::Bytes;
use warpzone_common::batch::ObsShape;

use crate::rate_limiter::RateLimiterCounts;
use crate::table::{Snapshot, SnapshotItem};

const MAGIC: &[u8; 8] = b"WZRPCKPT";
const FORMAT_VERSION: u32 = 1;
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
        "{path} has checkpoint format {got}, this build reads {FORMAT_VERSION}; restore with the build that wrote it or delete it"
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
    Ok(())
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
        return Err(r.corrupt(format!("{} bytes follow the last item", r.remaining)));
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
    if version != FORMAT_VERSION {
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
    Ok(Snapshot {
        shape: Some(shape),
        next_key,
        counts,
        max_priority,
        frames,
        items,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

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
        }
    }

    #[test]
    fn round_trips_and_detects_corruption() {
        let dir = tempfile::tempdir().unwrap();
        let w = write(dir.path(), &snap()).unwrap();
        assert_eq!(w.items, 1);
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
    fn missing_file_is_none() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(read(dir.path()).unwrap(), None);
    }
}
