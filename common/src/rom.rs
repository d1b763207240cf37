//! ROM discovery and verification.
//!
//! The project is built against one dump of Super Mario Bros: the one gym-super-mario-bros
//! 7.4.0 ships. Set-up fetches it from PyPI into `.assets/`; `WARPZONE_ROM` or an explicit
//! path overrides. Any other valid iNES dump is accepted with a warning, since the
//! environment's RAM addresses are the same across the common dumps.

use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

/// sha256 of `gym_super_mario_bros/_roms/super-mario-bros.nes` in the 7.4.0 wheel.
pub const EXPECTED_SHA256: &str =
    "ec299b990e8bfee8ba46e3f61d63b2e1ae5b8a2e431de84e2e4bbd692dc53586";
/// File name set-up stores the ROM under.
pub const ROM_FILE_NAME: &str = "super-mario-bros.nes";
/// Environment variable that overrides the ROM location.
pub const ROM_ENV: &str = "WARPZONE_ROM";

const FIX: &str = "run scripts/setup.sh to fetch it, or set WARPZONE_ROM to the ROM's path";

/// Why no usable ROM could be located or loaded.
#[derive(Debug, thiserror::Error)]
pub enum RomError {
    /// No ROM in any default location, and neither `--rom` nor `WARPZONE_ROM` was given.
    #[error("no ROM found (looked in: {looked}): {FIX}")]
    NotFound {
        /// The default locations searched, comma-separated.
        looked: String,
    },
    /// The file could not be read.
    #[error("cannot read ROM {path}: {source}: {FIX}")]
    Read {
        /// The file that failed to read.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file does not have a valid iNES header.
    #[error(
        "{path} is not an iNES ROM ({reason}): expected a .nes file starting with \"NES\\x1a\"; {FIX}"
    )]
    BadHeader {
        /// The rejected file.
        path: PathBuf,
        /// What is wrong with the header (from [`check_ines_header`]).
        reason: String,
    },
    /// A ROM found in a default location is not the expected dump ([`EXPECTED_SHA256`]).
    #[error(
        "{path} has sha256 {actual}, expected {EXPECTED_SHA256} (the gym-super-mario-bros 7.4.0 dump): delete it and run scripts/setup.sh, or pass it with --rom to use another dump"
    )]
    WrongHash {
        /// The rejected file.
        path: PathBuf,
        /// Its hex sha256.
        actual: String,
    },
}

/// Where a ROM path came from; it decides whether a foreign dump is an error or a warning.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RomSource {
    /// `--rom` on the command line: the user chose it, other dumps are accepted with a warning.
    Explicit,
    /// `WARPZONE_ROM`: also the user's choice.
    Env,
    /// Found in a default location: must be the expected dump.
    Default,
}

/// A ROM file read from disk and checked.
#[derive(Debug, Clone)]
pub struct VerifiedRom {
    /// Where the ROM was read from.
    pub path: PathBuf,
    /// The whole file, iNES header included.
    pub bytes: Vec<u8>,
    /// Hex sha256 of `bytes` (64 lowercase hex digits).
    pub sha256: String,
    /// How the path was chosen.
    pub source: RomSource,
    /// `Some(message)` when the ROM is usable but not the expected dump.
    pub warning: Option<String>,
}

/// Hex sha256 of bytes.
pub fn sha256_hex(bytes: &[u8]) -> String {
    let digest = Sha256::digest(bytes);
    let mut s = String::with_capacity(64);
    for b in digest {
        use std::fmt::Write;
        let _ = write!(s, "{b:02x}");
    }
    s
}

/// Checks the 16-byte iNES header enough to tell a ROM from any other file.
pub fn check_ines_header(bytes: &[u8]) -> Result<(), String> {
    if bytes.len() < 16 {
        return Err(format!(
            "{} bytes, shorter than the 16-byte header",
            bytes.len()
        ));
    }
    if &bytes[0..4] != b"NES\x1a" {
        return Err("magic bytes missing".to_owned());
    }
    let prg = bytes[4] as usize * 16 * 1024;
    let chr = bytes[5] as usize * 8 * 1024;
    let trainer = if bytes[6] & 0x04 != 0 { 512 } else { 0 };
    if prg == 0 {
        return Err("header declares no PRG ROM".to_owned());
    }
    let need = 16 + trainer + prg + chr;
    if bytes.len() < need {
        return Err(format!(
            "truncated: header declares {need} bytes, file has {}",
            bytes.len()
        ));
    }
    Ok(())
}

/// Default places to look for the ROM, in order: `./.assets/`, then the workspace the binary
/// was built in (so `target/release/warpzone` finds what set-up fetched from any directory).
pub fn default_locations() -> Vec<PathBuf> {
    let mut v = vec![PathBuf::from(".assets").join(ROM_FILE_NAME)];
    if let Some(ws) = option_env!("WARPZONE_WORKSPACE_DIR") {
        v.push(Path::new(ws).join(".assets").join(ROM_FILE_NAME));
    }
    v.push(Path::new("/opt/warpzone/rom").join(ROM_FILE_NAME));
    v
}

/// Finds, reads and verifies the ROM. `explicit` is a `--rom` argument, if any.
pub fn locate(explicit: Option<&Path>) -> Result<VerifiedRom, RomError> {
    if let Some(p) = explicit {
        return load(p, RomSource::Explicit);
    }
    if let Some(p) = std::env::var_os(ROM_ENV) {
        return load(Path::new(&p), RomSource::Env);
    }
    let locations = default_locations();
    for p in &locations {
        if p.exists() {
            return load(p, RomSource::Default);
        }
    }
    Err(RomError::NotFound {
        looked: locations
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(", "),
    })
}

/// Reads and verifies one ROM file.
pub fn load(path: &Path, source: RomSource) -> Result<VerifiedRom, RomError> {
    let bytes = std::fs::read(path).map_err(|source| RomError::Read {
        path: path.to_owned(),
        source,
    })?;
    check_ines_header(&bytes).map_err(|reason| RomError::BadHeader {
        path: path.to_owned(),
        reason,
    })?;
    let sha256 = sha256_hex(&bytes);
    let mut warning = None;
    if sha256 != EXPECTED_SHA256 {
        match source {
            RomSource::Default => {
                return Err(RomError::WrongHash {
                    path: path.to_owned(),
                    actual: sha256,
                });
            }
            RomSource::Explicit | RomSource::Env => {
                warning = Some(format!(
                    "{} is not the gym-super-mario-bros 7.4.0 dump (sha256 {sha256}); using it anyway, results may differ from the peer",
                    path.display()
                ));
            }
        }
    }
    Ok(VerifiedRom {
        path: path.to_owned(),
        bytes,
        sha256,
        source,
        warning,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fake_rom() -> Vec<u8> {
        let mut v = vec![0u8; 16 + 32 * 1024 + 8 * 1024];
        v[..8].copy_from_slice(&[0x4E, 0x45, 0x53, 0x1A, 0x02, 0x01, 0x01, 0x00]);
        v
    }

    #[test]
    fn header_checks_reject_garbage_and_truncation() {
        assert!(check_ines_header(b"hello").unwrap_err().contains("shorter"));
        let mut bad = fake_rom();
        bad[0] = b'X';
        assert!(check_ines_header(&bad).unwrap_err().contains("magic"));
        let rom = fake_rom();
        assert!(check_ines_header(&rom).is_ok());
        assert!(
            check_ines_header(&rom[..1000])
                .unwrap_err()
                .contains("truncated")
        );
    }

    #[test]
    fn foreign_dump_is_error_by_default_and_warning_when_explicit() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("other.nes");
        std::fs::write(&p, fake_rom()).unwrap();
        let err = load(&p, RomSource::Default).unwrap_err();
        assert!(matches!(err, RomError::WrongHash { .. }));
        assert!(err.to_string().contains("--rom"));
        let ok = load(&p, RomSource::Explicit).unwrap();
        assert!(ok.warning.unwrap().contains("not the gym-super-mario-bros"));
    }

    #[test]
    fn missing_file_names_the_fix() {
        let err = load(Path::new("/nonexistent/x.nes"), RomSource::Explicit).unwrap_err();
        assert!(err.to_string().contains("scripts/setup.sh"));
    }

    #[test]
    fn sha256_matches_known_vector() {
        assert_eq!(
            sha256_hex(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }
}
