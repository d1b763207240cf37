//! The machine's mutable state apart from the CPU registers and the cartridge: RAM, PPU,
//! the master clock with its next scheduled event, and the controller latches. It is a
//! plain value so that snapshots are clones of it; `nes` runs it and `snapshot` encodes it.

use crate::mapper::{Cartridge, Mapper};
use crate::ppu::{NONE, Ppu};

/// Everything mutable except the cartridge: a plain value, cloned for snapshots.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct Core {
    pub ram: [u8; 2048],
    pub ppu: Ppu,
    /// CPU cycles since power on.
    pub cycles: u64,
    /// Absolute cycle target of `run_cycles` (carries the overshoot).
    pub target: u64,
    /// CPU cycle index in which a not yet serviced NMI edge arrived (`NONE` if none).
    pub nmi_cycle: u64,
    /// The PPU must be caught up once `cycles` passes this (the predicted vblank cycle).
    pub next_event: u64,
    pub open_bus: u8,
    pub pads: [u8; 2],
    pub shift: [u8; 2],
    pub strobe: bool,
    pub render: bool,
}

impl Core {
    pub(crate) fn new() -> Core {
        let mut c = Core {
            ram: [0; 2048],
            ppu: Ppu::default(),
            cycles: 0,
            target: 0,
            nmi_cycle: NONE,
            next_event: 0,
            open_bus: 0,
            pads: [0; 2],
            shift: [0; 2],
            strobe: false,
            render: true,
        };
        c.schedule();
        c
    }

    /// Recomputes the cycle in which the next vblank dot will be processed.
    #[inline]
    pub(crate) fn schedule(&mut self) {
        let dv = self.ppu.clock + self.ppu.dots_until_vblank();
        self.next_event = dv / 3;
    }

    #[inline]
    pub(crate) fn catch_up(&mut self, cart: &Cartridge) {
        self.ppu.run_to(self.cycles * 3, cart, self.render);
        if self.ppu.nmi_clock != NONE {
            self.nmi_cycle = self.ppu.nmi_clock / 3;
            self.ppu.nmi_clock = NONE;
        }
        self.schedule();
    }

    #[inline]
    pub(crate) fn dma_read(&self, addr: u16, cart: &Cartridge) -> u8 {
        if addr < 0x2000 {
            self.ram[(addr & 0x7FF) as usize]
        } else if addr >= 0x4020 {
            cart.cpu_read(addr).unwrap_or(self.open_bus)
        } else {
            self.open_bus
        }
    }
}
