//! Headless NES emulator core built for reinforcement-learning throughput on Super Mario
//! Bros: a 6502 (2A03) interpreter with exact cycle counts, a catch-up PPU that renders a
//! scanline segment at a time (or only computes sprite-0 / vblank timing when pixels are
//! not needed), NROM, bit-exact deterministic snapshots, and fused colour converters.
//!
//! Determinism: no randomness, no clocks, no threads; the power-on state is fixed
//! (see [`Nes::power_on`]). Same ROM + same calls = same bits.
//!
//! Known simplifications: no audio (APU registers accept writes, $4015 reads 0), no
//! APU frame IRQ, dummy cycles of read-modify-write instructions and implied opcodes are
//! not bus accesses (indexed page-cross dummy reads are), the PPU's power-on register
//! write lockout is not modelled, CLI/SEI/PLP interrupt latency is not modelled.

#![warn(missing_docs)]

pub mod cpu;
pub mod mapper;
pub mod nes;
pub mod palette;
pub(crate) mod pattern;
pub(crate) mod ppu;
pub mod rom;
pub mod snapshot;
pub(crate) mod state;

pub use cpu::{Bus, Cpu, CpuError};
pub use mapper::{Cartridge, Mapper, MapperState, Nrom};
pub use nes::{EmuError, Nes};
pub use rom::{Mirroring, Rom, RomError};
pub use snapshot::{Snapshot, SnapshotError};

/// Width of the frame buffer in pixels.
pub const FRAME_WIDTH: usize = ppu::WIDTH;
/// Height of the frame buffer in pixels.
pub const FRAME_HEIGHT: usize = ppu::HEIGHT;

/// CPU cycles in two NTSC frames (a frame is 29,780.5 cycles: 341 x 262 - 0.5 dots / 3).
pub const NTSC_CPU_CYCLES_PER_FRAME_X2: u64 = 59561;
