//! Cartridge boards. Owns the [`Mapper`] trait (CPU $4020-$FFFF, PPU pattern tables,
//! mirroring) and the concrete boards. Dispatch goes through the [`Cartridge`] enum, so
//! every memory access is a `match` the optimiser can inline, never a virtual call.

use std::sync::Arc;

use crate::pattern;
use crate::rom::{Mirroring, Rom};

/// What a cartridge board does with the buses it sees.
pub trait Mapper {
    /// CPU read in $4020-$FFFF; `None` means nothing drives the bus (open bus).
    fn cpu_read(&self, addr: u16) -> Option<u8>;
    /// CPU write in $4020-$FFFF.
    fn cpu_write(&mut self, addr: u16, value: u8);
    /// PPU read in $0000-$1FFF (pattern tables).
    fn ppu_read(&self, addr: u16) -> u8;
    /// The eight pixels of the pattern row at `addr` (bit 3 clear): the reads at `addr`
    /// and `addr | 8` decoded, one byte per pixel, colour 0..=3, leftmost pixel lowest.
    /// Boards with CHR ROM may answer from a decoded copy.
    #[inline(always)]
    fn pattern_row(&self, addr: u16) -> u64 {
        crate::pattern::pixels(self.ppu_read(addr), self.ppu_read(addr | 8))
    }
    /// PPU write in $0000-$1FFF (ignored for CHR ROM).
    fn ppu_write(&mut self, addr: u16, value: u8);
    /// Current nametable mirroring.
    fn mirroring(&self) -> Mirroring;
    /// The board's mutable state (banks, CHR RAM...) for snapshots.
    fn save_state(&self) -> MapperState;
    /// Like [`Mapper::save_state`] into an existing value, reusing its buffers, so that
    /// taking a snapshot every step allocates nothing.
    fn save_state_into(&self, state: &mut MapperState) {
        *state = self.save_state();
    }
    /// Restores what [`Mapper::save_state`] produced; mismatched state is ignored.
    fn load_state(&mut self, state: &MapperState);
}

/// Mutable state of a board, separated from the shared ROM data.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum MapperState {
    /// NROM; `chr_ram` is present only when the board has CHR RAM.
    Nrom {
        /// The 8 KiB of CHR RAM; `None` on CHR ROM boards.
        chr_ram: Option<Box<[u8; 8192]>>,
    },
}

/// NROM (mapper 0): 16 or 32 KiB PRG (16 KiB mirrored), 8 KiB CHR ROM or CHR RAM.
#[derive(Debug, Clone)]
pub struct Nrom {
    /// Always 32 KiB: a 16 KiB image is stored twice so `addr & 0x7FFF` needs no check.
    prg: Arc<[u8; 32768]>,
    chr_rom: Arc<[u8; 8192]>,
    /// `chr_rom` decoded, row r of tile t at `t * 8 + r` (see [`Mapper::pattern_row`]):
    /// decoding two planes per background tile was a tenth of the PPU's instructions.
    chr_rows: Arc<[u64; 4096]>,
    chr_ram: Option<Box<[u8; 8192]>>,
    mirroring: Mirroring,
}

impl Nrom {
    fn new(rom: &Rom) -> Nrom {
        let mut prg = Box::new([0u8; 32768]);
        for (i, b) in prg.iter_mut().enumerate() {
            *b = rom.prg[i % rom.prg.len()];
        }
        let mut chr_rom = Box::new([0u8; 8192]);
        let chr_ram = if rom.chr.is_empty() {
            Some(Box::new([0u8; 8192]))
        } else {
            let n = rom.chr.len().min(8192);
            chr_rom[..n].copy_from_slice(&rom.chr[..n]);
            None
        };
        let mirroring = match rom.mirroring() {
            Mirroring::FourScreen => Mirroring::Vertical,
            m => m,
        };
        let mut chr_rows = Box::new([0u64; 4096]);
        for (i, row) in chr_rows.iter_mut().enumerate() {
            let addr = (i >> 3) << 4 | (i & 7);
            *row = pattern::pixels(chr_rom[addr], chr_rom[addr | 8]);
        }
        Nrom {
            prg: Arc::from(prg),
            chr_rom: Arc::from(chr_rom),
            chr_rows: Arc::from(chr_rows),
            chr_ram,
            mirroring,
        }
    }
}

impl Mapper for Nrom {
    #[inline(always)]
    fn cpu_read(&self, addr: u16) -> Option<u8> {
        if addr >= 0x8000 {
            Some(self.prg[(addr & 0x7FFF) as usize])
        } else {
            None
        }
    }
    #[inline(always)]
    fn cpu_write(&mut self, _addr: u16, _value: u8) {}
    #[inline(always)]
    fn ppu_read(&self, addr: u16) -> u8 {
        match &self.chr_ram {
            None => self.chr_rom[(addr & 0x1FFF) as usize],
            Some(ram) => ram[(addr & 0x1FFF) as usize],
        }
    }
    #[inline(always)]
    fn pattern_row(&self, addr: u16) -> u64 {
        match &self.chr_ram {
            None => self.chr_rows[((addr as usize & 0x1FF0) >> 1) | (addr as usize & 7)],
            Some(ram) => {
                let a = (addr & 0x1FF7) as usize;
                pattern::pixels(ram[a], ram[a | 8])
            }
        }
    }
    #[inline(always)]
    fn ppu_write(&mut self, addr: u16, value: u8) {
        if let Some(ram) = &mut self.chr_ram {
            ram[(addr & 0x1FFF) as usize] = value;
        }
    }
    #[inline(always)]
    fn mirroring(&self) -> Mirroring {
        self.mirroring
    }
    fn save_state(&self) -> MapperState {
        MapperState::Nrom {
            chr_ram: self.chr_ram.clone(),
        }
    }
    fn save_state_into(&self, state: &mut MapperState) {
        let MapperState::Nrom { chr_ram } = state;
        match (chr_ram, &self.chr_ram) {
            (Some(dst), Some(src)) => dst.copy_from_slice(&src[..]),
            (dst, src) => dst.clone_from(src),
        }
    }
    fn load_state(&mut self, state: &MapperState) {
        let MapperState::Nrom { chr_ram } = state;
        if let (Some(dst), Some(src)) = (&mut self.chr_ram, chr_ram) {
            dst.copy_from_slice(&src[..]);
        }
    }
}

/// All supported boards (static dispatch).
#[derive(Debug, Clone)]
pub enum Cartridge {
    /// Mapper 0.
    Nrom(Nrom),
}

impl Cartridge {
    /// Builds the board for `rom`; `Err(mapper number)` when the board is not supported.
    pub fn new(rom: &Rom) -> Result<Cartridge, u16> {
        match rom.mapper() {
            0 => Ok(Cartridge::Nrom(Nrom::new(rom))),
            n => Err(n),
        }
    }
}

impl Mapper for Cartridge {
    #[inline(always)]
    fn cpu_read(&self, addr: u16) -> Option<u8> {
        match self {
            Cartridge::Nrom(m) => m.cpu_read(addr),
        }
    }
    #[inline(always)]
    fn cpu_write(&mut self, addr: u16, value: u8) {
        match self {
            Cartridge::Nrom(m) => m.cpu_write(addr, value),
        }
    }
    #[inline(always)]
    fn ppu_read(&self, addr: u16) -> u8 {
        match self {
            Cartridge::Nrom(m) => m.ppu_read(addr),
        }
    }
    #[inline(always)]
    fn pattern_row(&self, addr: u16) -> u64 {
        match self {
            Cartridge::Nrom(m) => m.pattern_row(addr),
        }
    }
    #[inline(always)]
    fn ppu_write(&mut self, addr: u16, value: u8) {
        match self {
            Cartridge::Nrom(m) => m.ppu_write(addr, value),
        }
    }
    #[inline(always)]
    fn mirroring(&self) -> Mirroring {
        match self {
            Cartridge::Nrom(m) => m.mirroring(),
        }
    }
    fn save_state(&self) -> MapperState {
        match self {
            Cartridge::Nrom(m) => m.save_state(),
        }
    }
    fn save_state_into(&self, state: &mut MapperState) {
        match self {
            Cartridge::Nrom(m) => m.save_state_into(state),
        }
    }
    fn load_state(&mut self, state: &MapperState) {
        match self {
            Cartridge::Nrom(m) => m.load_state(state),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An NROM image with pseudo-random CHR (`chr_banks` 0: CHR RAM).
    fn board(chr_banks: u8) -> Cartridge {
        let mut img = vec![
            b'N', b'E', b'S', 0x1A, 1, chr_banks, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
        ];
        img.extend(std::iter::repeat_n(0xEA, 16384));
        let mut x = 0x9E37_79B9u32;
        img.extend((0..chr_banks as usize * 8192).map(|_| {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            x as u8
        }));
        Cartridge::new(&Rom::from_bytes(&img).unwrap()).unwrap()
    }

    #[test]
    fn decoded_pattern_rows_match_the_two_plane_reads() {
        let mut ram = board(0);
        for a in 0..0x2000u16 {
            ram.ppu_write(a, (a.wrapping_mul(31) >> 3) as u8);
        }
        for cart in [board(1), ram] {
            for addr in (0..0x2000u16).filter(|a| a & 8 == 0) {
                let want = pattern::pixels(cart.ppu_read(addr), cart.ppu_read(addr | 8));
                assert_eq!(cart.pattern_row(addr), want, "row at {addr:#06x}");
            }
        }
    }
}
