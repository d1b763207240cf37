//! iNES image parsing: owns the header validation and the split of a file into PRG/CHR
//! ROM. Every byte sequence is either a [`Rom`] or a [`RomError`]; nothing here panics.

use std::sync::Arc;

/// Nametable arrangement wired by the cartridge.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Mirroring {
    /// $2000=$2800, $2400=$2C00 (horizontal scrolling games such as SMB).
    Vertical,
    /// $2000=$2400, $2800=$2C00.
    Horizontal,
    /// Every nametable maps to the first 1 KiB.
    SingleScreenLower,
    /// Every nametable maps to the second 1 KiB.
    SingleScreenUpper,
    /// Cartridge provides 4 KiB of nametable RAM (treated as vertical by NROM).
    FourScreen,
}

/// Problems with an iNES image.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RomError {
    /// The image is shorter than the 16-byte header.
    #[error(
        "rom is {len} bytes, shorter than the 16-byte ines header; pass a complete .nes file (run scripts/setup.sh to fetch it)"
    )]
    TooShort {
        /// Image length in bytes.
        len: usize,
    },
    /// The first four bytes are not `NES\x1a`.
    #[error("rom does not start with the ines magic \"NES\\x1a\"; pass an ines (.nes) image")]
    BadMagic,
    /// The header declares no PRG ROM banks.
    #[error("rom declares 0 banks of prg rom; the image is corrupt, re-fetch it")]
    NoPrg,
    /// The file is shorter than the header, trainer, PRG and CHR it declares.
    #[error(
        "rom is truncated: header declares {expected} bytes (header, trainer, prg, chr) but the file has {actual}; re-fetch the image"
    )]
    Truncated {
        /// Bytes the header declares, header included.
        expected: usize,
        /// Bytes in the image.
        actual: usize,
    },
}

/// A parsed cartridge image. PRG and CHR data are reference counted so that machines and
/// snapshots share them instead of copying.
#[derive(Debug, Clone)]
pub struct Rom {
    pub(crate) prg: Arc<[u8]>,
    pub(crate) chr: Arc<[u8]>,
    mapper: u16,
    mirroring: Mirroring,
    has_battery: bool,
    trainer: Option<Arc<[u8]>>,
}

impl Rom {
    /// Parses an iNES (or NES 2.0, reading only the iNES-compatible fields plus the
    /// extended mapper number) image.
    pub fn from_bytes(bytes: &[u8]) -> Result<Rom, RomError> {
        if bytes.len() < 16 {
            return Err(RomError::TooShort { len: bytes.len() });
        }
        if &bytes[0..4] != b"NES\x1a" {
            return Err(RomError::BadMagic);
        }
        let flags6 = bytes[6];
        let flags7 = bytes[7];
        let nes2 = flags7 & 0x0C == 0x08;
        let mut prg_banks = bytes[4] as usize;
        let mut chr_banks = bytes[5] as usize;
        let mut mapper = ((flags6 >> 4) | (flags7 & 0xF0)) as u16;
        if nes2 {
            // NES 2.0 extends the bank counts with a nibble each; the exponent form
            // (nibble 0xF) is rare and is rejected as truncated via its huge size.
            let hi = bytes[9];
            prg_banks |= ((hi & 0x0F) as usize) << 8;
            chr_banks |= ((hi >> 4) as usize) << 8;
            mapper |= ((bytes[8] & 0x0F) as u16) << 8;
        } else if bytes[12..16].iter().any(|&b| b != 0) {
            // Old "DiskDude!" style dumps put junk in bytes 7..15; the upper mapper nibble
            // is then garbage, so only the lower nibble is trusted (as most emulators do).
            mapper &= 0x0F;
        }
        if prg_banks == 0 {
            return Err(RomError::NoPrg);
        }
        let has_trainer = flags6 & 0x04 != 0;
        let prg_len = prg_banks * 16 * 1024;
        let chr_len = chr_banks * 8 * 1024;
        let trainer_len = if has_trainer { 512 } else { 0 };
        let expected = 16 + trainer_len + prg_len + chr_len;
        if bytes.len() < expected {
            return Err(RomError::Truncated {
                expected,
                actual: bytes.len(),
            });
        }
        let mut off = 16;
        let trainer = if has_trainer {
            let t: Arc<[u8]> = bytes[off..off + 512].into();
            off += 512;
            Some(t)
        } else {
            None
        };
        let prg: Arc<[u8]> = bytes[off..off + prg_len].into();
        off += prg_len;
        let chr: Arc<[u8]> = bytes[off..off + chr_len].into();
        let mirroring = if flags6 & 0x08 != 0 {
            Mirroring::FourScreen
        } else if flags6 & 0x01 != 0 {
            Mirroring::Vertical
        } else {
            Mirroring::Horizontal
        };
        Ok(Rom {
            prg,
            chr,
            mapper,
            mirroring,
            has_battery: flags6 & 0x02 != 0,
            trainer,
        })
    }

    /// iNES mapper number.
    pub fn mapper(&self) -> u16 {
        self.mapper
    }
    /// PRG ROM size in bytes.
    pub fn prg_len(&self) -> usize {
        self.prg.len()
    }
    /// CHR ROM size in bytes (0 means the board has CHR RAM).
    pub fn chr_len(&self) -> usize {
        self.chr.len()
    }
    /// Nametable mirroring from the header.
    pub fn mirroring(&self) -> Mirroring {
        self.mirroring
    }
    /// Whether the header declares battery-backed PRG RAM.
    pub fn has_battery(&self) -> bool {
        self.has_battery
    }
    /// The 512-byte trainer, if the image has one (kept, not mapped: NROM games have none).
    pub fn trainer(&self) -> Option<&[u8]> {
        self.trainer.as_deref()
    }

    /// CRC-32 over PRG then CHR: identifies the cartridge inside snapshots.
    pub fn fingerprint(&self) -> u32 {
        let mut h = crc32fast::Hasher::new();
        h.update(&self.prg);
        h.update(&self.chr);
        h.finalize()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image(prg: u8, chr: u8, flags6: u8) -> Vec<u8> {
        let mut v = vec![
            b'N', b'E', b'S', 0x1A, prg, chr, flags6, 0, 0, 0, 0, 0, 0, 0, 0, 0,
        ];
        if flags6 & 4 != 0 {
            v.extend(std::iter::repeat_n(0xEE, 512));
        }
        v.extend(std::iter::repeat_n(0xAA, prg as usize * 16384));
        v.extend(std::iter::repeat_n(0x55, chr as usize * 8192));
        v
    }

    #[test]
    fn parses_header_fields() {
        let r = Rom::from_bytes(&image(2, 1, 0x01)).unwrap();
        assert_eq!((r.mapper(), r.prg_len(), r.chr_len()), (0, 32768, 8192));
        assert_eq!(r.mirroring(), Mirroring::Vertical);
        let r = Rom::from_bytes(&image(1, 0, 0x04 | 0x10)).unwrap();
        assert_eq!((r.mapper(), r.prg_len(), r.chr_len()), (1, 16384, 0));
        assert_eq!(r.mirroring(), Mirroring::Horizontal);
        assert_eq!(r.trainer().unwrap().len(), 512);
        assert!(r.trainer().unwrap().iter().all(|&b| b == 0xEE));
    }

    #[test]
    fn rejects_bad_images() {
        assert_eq!(
            Rom::from_bytes(b"NES").unwrap_err(),
            RomError::TooShort { len: 3 }
        );
        let mut bad = image(1, 1, 0);
        bad[0] = b'X';
        assert_eq!(Rom::from_bytes(&bad).unwrap_err(), RomError::BadMagic);
        assert_eq!(
            Rom::from_bytes(&image(0, 1, 0)).unwrap_err(),
            RomError::NoPrg
        );
        let mut short = image(2, 1, 0);
        short.pop();
        assert!(matches!(
            Rom::from_bytes(&short),
            Err(RomError::Truncated { .. })
        ));
        let msg = RomError::Truncated {
            expected: 10,
            actual: 5,
        }
        .to_string();
        assert!(msg.starts_with("rom is truncated") && !msg.ends_with('.'));
    }

    #[test]
    fn never_panics_on_mutations() {
        // Deterministic xorshift fuzz over random, truncated and mutated headers.
        let base = image(2, 1, 0x01);
        let mut s: u64 = 0x9E37_79B9_7F4A_7C15;
        let mut next = || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            s
        };
        for _ in 0..3000 {
            let mut v = base.clone();
            let cut = (next() % (v.len() as u64 + 1)) as usize;
            if next() % 2 == 0 {
                v.truncate(cut);
            }
            for _ in 0..(next() % 6) {
                if v.is_empty() {
                    break;
                }
                let i = (next() % v.len().min(24) as u64) as usize;
                v[i] = next() as u8;
            }
            let _ = Rom::from_bytes(&v);
            let rnd: Vec<u8> = (0..(next() % 64)).map(|_| next() as u8).collect();
            let _ = Rom::from_bytes(&rnd);
        }
    }
}
