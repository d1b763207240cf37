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
//! Every stream must pass [`SnapshotStream::check`](crate::table::SnapshotStream::check) and
//! reference only frames of the file.
//!
//! The parts: `format` (magic, versions, limits, the CRC-32 wrapper, [`CheckpointError`]) at
//! the bottom, `encode` and `decode` on it, and this module on those: the files themselves
//! (atomic replacement, reading back, a missing file).

mod decode;
mod encode;
mod format;

use std::fs::{self, File};
use std::io::{self, BufReader, BufWriter};
use std::path::{Path, PathBuf};

pub use format::CheckpointError;

use crate::table::Snapshot;

/// The file name inside the checkpoint folder.
pub const FILE_NAME: &str = "replay.ckpt";

/// Summary of a written checkpoint.
#[derive(Debug, Clone, PartialEq)]
pub struct Written {
    /// The checkpoint file.
    pub path: PathBuf,
    /// Items written.
    pub items: u64,
    /// Frames written.
    pub frames: u64,
    /// Open streams the checkpoint holds.
    pub streams: u64,
    /// Size of the file, in bytes.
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
    let inner = encode::write_sealed(BufWriter::with_capacity(1 << 20, file), snap)
        .map_err(io_err(&tmp))?;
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
    decode::read_sealed(BufReader::with_capacity(1 << 20, file), &path, len).map(Some)
}

#[cfg(test)]
mod tests {
    use bytes::Bytes;
    use warpzone_common::batch::ObsShape;
    use warpzone_common::nstep::StepEnd;

    use super::*;
    use crate::rate_limiter::RateLimiterCounts;
    use crate::table::{
        ChunkRecord, SnapshotItem, SnapshotPending, SnapshotRecent, SnapshotStream,
    };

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
