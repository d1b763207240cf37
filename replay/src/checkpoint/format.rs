//! What the encoder and the decoder share: the magic, the formats written and read, the
//! frame size limit, the CRC-32 stream wrapper, and [`CheckpointError`] (which names the
//! formats).

use std::io::{self, Read, Write};
use std::path::PathBuf;

pub(super) const MAGIC: &[u8; 8] = b"WZRPCKPT";
/// The format this build writes.
pub(super) const FORMAT_VERSION: u32 = 2;
/// The oldest format this build reads.
pub(super) const OLDEST_FORMAT: u32 = 1;
/// A frame larger than this in a checkpoint means corruption, whatever the checksum says.
pub(super) const MAX_FRAME_BYTES: u32 = 16 << 20;

/// Why a checkpoint could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// Reading, writing or renaming the file failed.
    #[error("checkpoint i/o on {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: io::Error,
    },
    /// The file does not start with the checkpoint magic.
    #[error(
        "{path} is not a warpzone replay checkpoint (bad magic); point checkpoint.dir at a replay checkpoint folder"
    )]
    Magic {
        /// The file.
        path: PathBuf,
    },
    /// The file's format version is one this build does not read.
    #[error(
        "{path} has checkpoint format {got}, this build reads formats {OLDEST_FORMAT} to {FORMAT_VERSION}; restore with the build that wrote it or delete it"
    )]
    Version {
        /// The file.
        path: PathBuf,
        /// The format version the file has.
        got: u32,
    },
    /// The file's contents are malformed (truncated, impossible sizes, inconsistent tables).
    #[error("{path} is corrupt: {what}; delete it to start empty")]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        what: String,
    },
    /// The CRC-32 stored in the file differs from the one computed over its contents.
    #[error(
        "{path} checksum mismatch (stored {stored:08x}, computed {computed:08x}); the file is torn or corrupted, delete it to start empty"
    )]
    Checksum {
        /// The file.
        path: PathBuf,
        /// CRC-32 stored in the file.
        stored: u32,
        /// CRC-32 computed over what was read.
        computed: u32,
    },
}

/// Checksums every byte that passes through.
pub(super) struct Crc<W> {
    pub(super) inner: W,
    pub(super) hasher: crc32fast::Hasher,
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
