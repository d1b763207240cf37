//! The machine: wires CPU, PPU, RAM, controllers, OAM DMA, the APU register stubs and
//! the cartridge together, and owns the run loops, event scheduling and interrupts. The
//! state they share is `state::Core`, a plain value in a module of its own so that
//! `snapshot` can encode it without depending on the machine.
//!
//! Clocking: the CPU cycle counter is the master clock. For CPU cycle number `i`
//! (0-based) the PPU first runs its three dots `3i..3i+3` (as the peer does), so when a
//! bus access happens in that cycle the PPU is caught up to dot clock `3 * (i + 1)`. The
//! PPU is only brought up to date when the CPU touches it, at the predicted vblank, and
//! at the end of every run call.
//!
//! NMI: the edge is raised during the CPU cycle in which the PPU processes line 241 dot
//! 1; it is serviced after the current instruction if it arrived before that
//! instruction's last cycle, otherwise after the next instruction (6502 polling).
//!
//! Idle loops: after a `JMP abs` to its own address with no interrupt pending nothing
//! but time can change until the next event, so the machine adds the cycles of the
//! JMPs that would run until the first instruction boundary at which the NMI would be
//! taken or the run stops, which leaves exactly the state plain execution would.

use crate::cpu::{Bus, Cpu, CpuError};
use crate::mapper::{Cartridge, Mapper};
use crate::ppu::NONE;
use crate::rom::Rom;
use crate::snapshot::{Snapshot, SnapshotError};
use crate::state::Core;

/// Errors building a machine.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EmuError {
    /// The ROM uses a mapper other than 0 (NROM); carries its iNES mapper number.
    #[error("unsupported mapper {0}: only mapper 0 (nrom) is implemented, use an nrom image")]
    UnsupportedMapper(u16),
}

struct BusView<'a> {
    core: &'a mut Core,
    cart: &'a mut Cartridge,
}

impl Bus for BusView<'_> {
    #[inline(always)]
    fn read(&mut self, addr: u16) -> u8 {
        let c = &mut *self.core;
        c.cycles += 1;
        let v = if addr >= 0x4020 {
            match self.cart.cpu_read(addr) {
                Some(v) => v,
                None => c.open_bus,
            }
        } else if addr < 0x2000 {
            c.ram[(addr & 0x7FF) as usize]
        } else if addr < 0x4000 {
            c.catch_up(self.cart);
            c.ppu.read_reg(addr, self.cart)
        } else {
            match addr {
                0x4016 | 0x4017 => {
                    let i = (addr & 1) as usize;
                    let bit = if c.strobe {
                        c.pads[i] & 1
                    } else {
                        let b = c.shift[i] & 1;
                        // After eight reads an official pad returns 1s.
                        c.shift[i] = (c.shift[i] >> 1) | 0x80;
                        b
                    };
                    (c.open_bus & 0xE0) | bit
                }
                // APU status: every channel silent, no frame or DMC IRQ.
                0x4015 => c.open_bus & 0x20,
                _ => c.open_bus,
            }
        };
        c.open_bus = v;
        v
    }

    #[inline(always)]
    fn write(&mut self, addr: u16, value: u8) {
        let c = &mut *self.core;
        c.cycles += 1;
        c.open_bus = value;
        if addr < 0x2000 {
            c.ram[(addr & 0x7FF) as usize] = value;
        } else if addr < 0x4000 {
            c.catch_up(self.cart);
            if c.ppu.write_reg(addr, value, self.cart) {
                c.nmi_cycle = c.cycles - 1;
            }
            c.schedule();
        } else if addr < 0x4020 {
            match addr {
                0x4014 => {
                    // OAM DMA: the CPU halts for 513 cycles, 514 when the DMA starts on
                    // an odd cycle (one alignment cycle more). OAM is written at once;
                    // the PPU is caught up first so nothing before the DMA sees it.
                    c.catch_up(self.cart);
                    let page = (value as u16) << 8;
                    for i in 0..256u16 {
                        let b = c.dma_read(page | i, self.cart);
                        let a = c.ppu.oam_addr.wrapping_add(i as u8);
                        c.ppu.set_oam(a, b);
                    }
                    c.cycles += 513 + (c.cycles & 1);
                }
                0x4016 => {
                    if value & 1 != 0 || c.strobe {
                        c.shift = c.pads;
                    }
                    c.strobe = value & 1 != 0;
                }
                // Other APU registers are accepted and ignored (no audio).
                _ => {}
            }
        } else {
            self.cart.cpu_write(addr, value);
        }
    }

    #[inline(always)]
    fn idle(&mut self) {
        self.core.cycles += 1;
    }
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Stop {
    Cycles,
    Vblank,
}

/// An NES (NTSC timing) with a cartridge inserted.
#[derive(Debug, Clone)]
pub struct Nes {
    pub(crate) cpu: Cpu,
    pub(crate) core: Box<Core>,
    pub(crate) cart: Cartridge,
    pub(crate) fingerprint: u32,
}

impl Nes {
    /// Builds a machine for `rom` and powers it on.
    pub fn new(rom: &Rom) -> Result<Nes, EmuError> {
        let cart = Cartridge::new(rom).map_err(EmuError::UnsupportedMapper)?;
        let mut nes = Nes {
            cpu: Cpu::default(),
            core: Box::new(Core::new()),
            cart,
            fingerprint: rom.fingerprint(),
        };
        nes.power_on();
        Ok(nes)
    }

    /// Hard reset to the fixed power-on state: RAM, VRAM, OAM, palette and CHR RAM
    /// zeroed, PPU at the start of the pre-render line (261, 0) of an even frame, CPU
    /// registers A=X=Y=0, P=$24, S=$FD after the 7-cycle reset sequence (so
    /// `cpu_cycles()` is 7), pads released. The run target starts at 0, so the first
    /// `run_cycles(n)` includes the reset cycles.
    pub fn power_on(&mut self) {
        *self.core = Core::new();
        self.cpu = Cpu::default();
        let fresh = Cartridge::save_state(&self.cart);
        let cleared = match fresh {
            crate::mapper::MapperState::Nrom { chr_ram } => crate::mapper::MapperState::Nrom {
                chr_ram: chr_ram.map(|_| Box::new([0u8; 8192])),
            },
        };
        self.cart.load_state(&cleared);
        let mut bus = BusView {
            core: &mut self.core,
            cart: &mut self.cart,
        };
        self.cpu.reset(&mut bus);
        self.core.target = 0;
    }

    /// Soft reset (the console's reset button): CPU reset sequence, PPUCTRL/PPUMASK and
    /// the write toggle cleared; RAM, VRAM and timing are kept.
    pub fn reset(&mut self) {
        {
            let p = &mut self.core.ppu;
            p.ctrl = 0;
            p.mask = 0;
            p.w = false;
            p.read_buf = 0;
        }
        self.core.nmi_cycle = NONE;
        self.core.schedule();
        let mut bus = BusView {
            core: &mut self.core,
            cart: &mut self.cart,
        };
        self.cpu.reset(&mut bus);
    }

    /// Sets the buttons of pad `port` (0 or 1; others ignored) in the peer's layout:
    /// right 0x80, left 0x40, down 0x20, up 0x10, start 0x08, select 0x04, B 0x02, A 0x01.
    pub fn set_pad(&mut self, port: usize, buttons: u8) {
        if port < 2 {
            self.core.pads[port] = buttons;
            if self.core.strobe {
                self.core.shift[port] = buttons;
            }
        }
    }

    /// Runs at least `cpu_cycles` more CPU cycles, finishing the instruction in
    /// progress. The target is absolute and advances by exactly `cpu_cycles` per call,
    /// so the overshoot of one call is taken off the next: n calls of 29,781 end within
    /// one instruction of cycle `n * 29_781`.
    pub fn run_cycles(&mut self, cpu_cycles: u64, render: bool) {
        self.core.target = self.core.target.saturating_add(cpu_cycles);
        self.run(Stop::Cycles, render);
    }

    /// Runs until the PPU has started the next vblank (line 241 dot 1 processed) and
    /// stops at the first instruction boundary after it, before the NMI is serviced.
    /// Re-anchors the `run_cycles` target to the current cycle.
    pub fn run_frame(&mut self, render: bool) {
        self.core.ppu.vblank_hit = false;
        self.run(Stop::Vblank, render);
        self.core.target = self.core.cycles;
    }

    /// Runs until the first instruction boundary after the PPU has processed dot 0 of
    /// `scanline` (0..=261). The differential test uses it to stop where tetanes ends
    /// its frames (line 240). Re-anchors the `run_cycles` target like `run_frame`.
    pub fn run_until_scanline(&mut self, scanline: u16, render: bool) {
        let d = self.core.ppu.dots_until(scanline.min(261), 0);
        let d = if d == 0 {
            self.core.ppu.dots_until(scanline.min(261), 1) + 340
        } else {
            d
        };
        // The dot with clock D is processed in CPU cycle D / 3.
        let end = (self.core.ppu.clock + d) / 3 + 1;
        self.core.target = end;
        self.run(Stop::Cycles, render);
        self.core.target = self.core.cycles;
    }

    fn run(&mut self, stop: Stop, render: bool) {
        self.core.render = render;
        let cpu = &mut self.cpu;
        let mut bus = BusView {
            core: &mut self.core,
            cart: &mut self.cart,
        };
        loop {
            let done = match stop {
                Stop::Cycles => bus.core.cycles >= bus.core.target,
                Stop::Vblank => bus.core.ppu.vblank_hit,
            };
            if done {
                break;
            }
            if cpu.jam.is_some() {
                Self::skip_idle(&mut bus, stop, 1, false);
                if bus.core.cycles > bus.core.next_event || stop == Stop::Cycles {
                    bus.core.catch_up(bus.cart);
                }
                continue;
            }
            if bus.core.nmi_cycle != NONE && bus.core.nmi_cycle + 2 <= bus.core.cycles {
                bus.core.nmi_cycle = NONE;
                cpu.nmi(&mut bus);
                if bus.core.cycles > bus.core.next_event {
                    bus.core.catch_up(bus.cart);
                }
                continue;
            }
            let pc = cpu.pc;
            let op = cpu.step(&mut bus);
            if bus.core.cycles > bus.core.next_event {
                bus.core.catch_up(bus.cart);
            }
            if op == 0x4C && cpu.pc == pc && bus.core.nmi_cycle == NONE {
                Self::skip_idle(&mut bus, stop, 3, true);
                if bus.core.cycles > bus.core.next_event {
                    bus.core.catch_up(bus.cart);
                }
            }
        }
        bus.core.catch_up(bus.cart);
    }

    /// Adds `period`-cycle iterations of an idle loop up to the first boundary where
    /// the run stops or (if `nmi_wakes`) a vblank NMI would be serviced.
    fn skip_idle(bus: &mut BusView<'_>, stop: Stop, period: u64, nmi_wakes: bool) {
        let c = bus.core.cycles;
        let iv = bus.core.next_event;
        let ceil = |n: u64| n.div_ceil(period);
        let mut k = match stop {
            Stop::Cycles => ceil(bus.core.target.saturating_sub(c)),
            Stop::Vblank => ceil((iv + 1).saturating_sub(c)),
        };
        if nmi_wakes && bus.core.ppu.ctrl & 0x80 != 0 {
            k = k.min(ceil((iv + 2).saturating_sub(c)));
        }
        bus.core.cycles = c + k * period;
    }

    /// CPU RAM ($0000-$07FF).
    pub fn ram(&self) -> &[u8; 2048] {
        &self.core.ram
    }
    /// CPU RAM ($0000-$07FF), writable: pokes take effect at the next CPU access.
    pub fn ram_mut(&mut self) -> &mut [u8; 2048] {
        &mut self.core.ram
    }
    /// 256x240 palette indices (0..63, greyscale applied), rendered in place: after
    /// `run_frame(true)` it holds the complete frame; lines not rendered (render=false)
    /// keep their old content.
    pub fn frame(&self) -> &[u8] {
        &self.core.ppu.frame
    }
    /// Number of vblanks started since power on.
    pub fn frame_number(&self) -> u64 {
        self.core.ppu.frames
    }
    /// CPU cycles since power on.
    pub fn cpu_cycles(&self) -> u64 {
        self.core.cycles
    }
    /// (scanline, dot) of the next dot the PPU will process; 0..=261, 0..=340.
    pub fn ppu_position(&self) -> (u16, u16) {
        (self.core.ppu.scanline, self.core.ppu.dot)
    }
    /// The error that halted the CPU (a JAM opcode), if any.
    pub fn cpu_error(&self) -> Option<&CpuError> {
        self.cpu.error()
    }
    /// CPU registers (for tests and debugging).
    pub fn cpu(&self) -> &Cpu {
        &self.cpu
    }

    /// Copies the whole machine state (CHR/PRG ROM shared, not copied).
    pub fn snapshot(&self) -> Snapshot {
        Snapshot {
            cpu: self.cpu.clone(),
            core: self.core.clone(),
            mapper: self.cart.save_state(),
            rom_fingerprint: self.fingerprint,
        }
    }

    /// Like [`Nes::snapshot`] into an existing snapshot, reusing its allocations: the
    /// env takes one every agent step, and a fresh 77 KB box per step is allocator
    /// traffic that threads stepping envs in one process contend on.
    pub fn snapshot_into(&self, s: &mut Snapshot) {
        s.cpu.clone_from(&self.cpu);
        s.core.clone_from(&self.core);
        self.cart.save_state_into(&mut s.mapper);
        s.rom_fingerprint = self.fingerprint;
    }

    /// Restores a snapshot. A snapshot of another ROM restores CPU, RAM and PPU but is
    /// meaningless; [`Nes::try_restore`] refuses it.
    pub fn restore(&mut self, s: &Snapshot) {
        self.cpu.clone_from(&s.cpu);
        self.core.clone_from(&s.core);
        self.cart.load_state(&s.mapper);
    }

    /// Like [`Nes::restore`] but checks the snapshot was taken with this ROM.
    pub fn try_restore(&mut self, s: &Snapshot) -> Result<(), SnapshotError> {
        if s.rom_fingerprint != self.fingerprint {
            return Err(SnapshotError::WrongRom {
                expected: self.fingerprint,
                found: s.rom_fingerprint,
            });
        }
        self.restore(s);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// NROM image: `prog` at $8000 (reset vector), NMI handler `nmi` at $9000, CHR with
    /// tile 1 fully opaque (colour 1) and tile 2 opaque only in its left column.
    fn machine(prog: &[u8], nmi: &[u8]) -> Nes {
        let mut img = vec![
            b'N', b'E', b'S', 0x1A, 2, 1, 0x01, 0, 0, 0, 0, 0, 0, 0, 0, 0,
        ];
        let mut prg = vec![0xEAu8; 32768];
        prg[..prog.len()].copy_from_slice(prog);
        prg[0x1000..0x1000 + nmi.len()].copy_from_slice(nmi);
        prg[0x7FFA..0x8000].copy_from_slice(&[0x00, 0x90, 0x00, 0x80, 0x00, 0x90]);
        img.extend_from_slice(&prg);
        let mut chr = vec![0u8; 8192];
        chr[16..24].fill(0xFF);
        chr[32..40].fill(0x80);
        img.extend_from_slice(&chr);
        Nes::new(&Rom::from_bytes(&img).unwrap()).unwrap()
    }

    fn bus(n: &mut Nes) -> BusView<'_> {
        BusView {
            core: &mut n.core,
            cart: &mut n.cart,
        }
    }

    /// First vblank: PPU starts at (261, 0); line 241 dot 1 is dot 342 + 241 * 341 - 1 =
    /// 82,523, processed in CPU cycle 27,507 (dots 82,521..82,523).
    #[test]
    fn vblank_flag_visible_from_exact_cycle() {
        for (cycle, expect) in [(27_506u64, false), (27_507, true)] {
            let mut n = machine(&[0x4C, 0x00, 0x80], &[0x40]);
            let mut b = bus(&mut n);
            b.core.cycles = cycle; // the read below happens in CPU cycle `cycle`
            let v = b.read(0x2002);
            assert_eq!(v & 0x80 != 0, expect, "read in cycle {cycle}");
            if expect {
                // Reading clears it.
                assert_eq!(b.read(0x2002) & 0x80, 0);
            }
        }
        let mut n = machine(&[0x4C, 0x00, 0x80], &[0x40]);
        n.run_frame(false);
        assert_eq!(n.frame_number(), 1);
        let (sl, dot) = n.ppu_position();
        assert_eq!(sl, 241);
        assert!((2..=10).contains(&dot), "stopped at dot {dot}");
        // Next frames are 341 * 262 dots apart (no odd-frame skip: rendering is off).
        let c1 = n.cpu_cycles();
        n.run_frame(false);
        let c2 = n.cpu_cycles();
        assert!((c2 - c1).abs_diff(29_781) <= 3, "{}", c2 - c1);
    }

    #[test]
    fn nmi_fires_each_vblank_and_is_serviced_after_run_frame() {
        // LDA #$80; STA $2000; JMP *     NMI: INC $10; RTI
        let mut n = machine(
            &[0xA9, 0x80, 0x8D, 0x00, 0x20, 0x4C, 0x05, 0x80],
            &[0xE6, 0x10, 0x40],
        );
        for f in 1..=5u8 {
            n.run_frame(false);
            // run_frame stops at vblank start, before the handler runs.
            assert_eq!(n.ram()[0x10], f - 1);
        }
        n.run_cycles(100, false);
        assert_eq!(n.ram()[0x10], 5);
        assert_eq!(n.cpu().pc, 0x8005);
    }

    #[test]
    fn idle_loop_skip_is_exact() {
        // Same program run with the skip and with an equivalent loop the skip does not
        // recognise (JMP to a JMP): NMI count and handler entry cycle must agree.
        let idle = machine(
            &[0xA9, 0x80, 0x8D, 0x00, 0x20, 0x4C, 0x05, 0x80],
            &[0xE6, 0x10, 0xA5, 0x10, 0x40],
        );
        let busy = machine(
            &[
                0xA9, 0x80, 0x8D, 0x00, 0x20, 0x4C, 0x08, 0x80, 0x4C, 0x05, 0x80,
            ],
            &[0xE6, 0x10, 0xA5, 0x10, 0x40],
        );
        let (mut a, mut b) = (idle, busy);
        for _ in 0..10 {
            a.run_cycles(29_781, false);
            b.run_cycles(29_781, false);
            assert_eq!(a.ram()[0x10], b.ram()[0x10]);
        }
        assert_eq!(a.ram()[0x10], 10);
        // Stepping one instruction at a time around an NMI gives the same entry point.
        let mut c = machine(
            &[0xA9, 0x80, 0x8D, 0x00, 0x20, 0x4C, 0x05, 0x80],
            &[0xE6, 0x10, 0x40],
        );
        let mut d = machine(
            &[0xA9, 0x80, 0x8D, 0x00, 0x20, 0x4C, 0x05, 0x80],
            &[0xE6, 0x10, 0x40],
        );
        c.run_cycles(40_000, false);
        while d.cpu_cycles() < 40_000 {
            d.run_cycles(1, false);
        }
        assert_eq!(
            (c.cpu_cycles(), c.cpu().pc, c.ram()[0x10]),
            (d.cpu_cycles(), d.cpu().pc, d.ram()[0x10])
        );
    }

    #[test]
    fn run_cycles_averages_exactly() {
        let mut n = machine(&[0xEA, 0xEA, 0x4C, 0x00, 0x80], &[0x40]);
        for i in 1..=50u64 {
            n.run_cycles(29_781, false);
            let over = n.cpu_cycles() - i * 29_781;
            assert!(over < 7, "overshoot {over}");
        }
    }

    #[test]
    fn oam_dma_stalls_513_or_514() {
        // LDA #$02; STA $4014; LDX $00 (3 cycles: flips parity); STA $4014
        let mut n = machine(
            &[
                0xA9, 0x02, 0x8D, 0x14, 0x40, 0xA6, 0x00, 0x8D, 0x14, 0x40, 0x4C, 0x0A, 0x80,
            ],
            &[0x40],
        );
        for i in 0..256 {
            n.ram_mut()[0x200 + i] = i as u8;
        }
        n.core.target = n.cpu_cycles();
        let mut deltas = vec![];
        let mut prev = n.cpu_cycles();
        for _ in 0..4 {
            // One instruction: re-anchor so the carried overshoot does not swallow it.
            n.core.target = n.cpu_cycles();
            n.run_cycles(1, false);
            deltas.push((n.cpu_cycles() - prev, prev));
            prev = n.cpu_cycles();
        }
        assert_eq!(deltas[0].0, 2);
        for &(d, start) in [deltas[1], deltas[3]].iter() {
            // The write cycle ends at start + 4; an odd count there costs one cycle more.
            let expect = 4 + 513 + ((start + 4) & 1);
            assert_eq!(d, expect);
        }
        assert_eq!(deltas[2].0, 3);
        assert_eq!(n.core.ppu.oam()[5], 5);
        // Both parities are exercised.
        assert_ne!(deltas[1].0, deltas[3].0);
    }

    #[test]
    fn controller_serial_read() {
        // LDA #1; STA $4016; LDA #0; STA $4016; LDX #0
        // loop: LDA $4016; AND #1; STA $00,X; INX; CPX #10; BNE loop; JMP *
        let prog = [
            0xA9, 0x01, 0x8D, 0x16, 0x40, 0xA9, 0x00, 0x8D, 0x16, 0x40, 0xA2, 0x00, 0xAD, 0x16,
            0x40, 0x29, 0x01, 0x95, 0x00, 0xE8, 0xE0, 0x0A, 0xD0, 0xF4, 0x4C, 0x18, 0x80,
        ];
        let mut n = machine(&prog, &[0x40]);
        n.set_pad(0, 0x80 | 0x08 | 0x01); // right, start, A
        n.run_cycles(2000, false);
        // Wire order A, B, Select, Start, Up, Down, Left, Right, then 1s.
        assert_eq!(&n.ram()[0..10], &[1, 0, 0, 1, 0, 0, 0, 1, 1, 1]);
        // Strobe held high: every read returns A.
        let mut b = bus(&mut n);
        b.write(0x4016, 1);
        assert_eq!(b.read(0x4016) & 1, 1);
        assert_eq!(b.read(0x4016) & 1, 1);
    }

    #[test]
    fn ppudata_buffer_and_palette_mirrors() {
        let mut n = machine(&[0x4C, 0x00, 0x80], &[0x40]);
        let mut b = bus(&mut n);
        for (a, v) in [
            (0x2006, 0x21),
            (0x2006, 0x08),
            (0x2007, 0xAB),
            (0x2007, 0xCD),
        ] {
            b.write(a, v);
        }
        b.write(0x2006, 0x21);
        b.write(0x2006, 0x08);
        let stale = b.read(0x2007);
        assert_eq!(stale, 0); // buffer content before the first read
        assert_eq!(b.read(0x2007), 0xAB);
        assert_eq!(b.read(0x2007), 0xCD);
        // Vertical mirroring: $2908 is $2108.
        b.write(0x2006, 0x29);
        b.write(0x2006, 0x08);
        b.read(0x2007);
        assert_eq!(b.read(0x2007), 0xAB);
        // Palette: $3F10 mirrors $3F00 (and $3F14/$3F18/$3F1C likewise); reads unbuffered.
        for (addr, v) in [
            (0x3F10u16, 0x21u8),
            (0x3F14, 0x22),
            (0x3F18, 0x23),
            (0x3F1C, 0x24),
            (0x3F01, 0x30),
        ] {
            b.write(0x2006, (addr >> 8) as u8);
            b.write(0x2006, addr as u8);
            b.write(0x2007, v);
        }
        for (addr, v) in [
            (0x3F00u16, 0x21u8),
            (0x3F04, 0x22),
            (0x3F08, 0x23),
            (0x3F0C, 0x24),
            (0x3F21, 0x30),
        ] {
            b.write(0x2006, (addr >> 8) as u8);
            b.write(0x2006, addr as u8);
            assert_eq!(b.read(0x2007) & 0x3F, v, "{addr:#x}");
        }
        // Increment by 32.
        b.write(0x2000, 0x04);
        b.write(0x2006, 0x20);
        b.write(0x2006, 0x00);
        b.read(0x2007);
        assert_eq!(b.core.ppu.v, 0x2020);
    }

    #[test]
    fn scroll_registers_t_v_x_w() {
        let mut n = machine(&[0x4C, 0x00, 0x80], &[0x40]);
        let mut b = bus(&mut n);
        b.write(0x2000, 0x00);
        b.read(0x2002);
        b.write(0x2005, 0x7D);
        assert_eq!(
            (b.core.ppu.t, b.core.ppu.fine_x, b.core.ppu.w),
            (0x000F, 5, true)
        );
        b.write(0x2005, 0x5E);
        assert_eq!((b.core.ppu.t, b.core.ppu.w), (0x616F, false));
        b.write(0x2006, 0x3D);
        assert_eq!(b.core.ppu.t, 0x3D6F);
        b.write(0x2006, 0xF0);
        assert_eq!((b.core.ppu.t, b.core.ppu.v), (0x3DF0, 0x3DF0));
        b.write(0x2000, 0x03);
        assert_eq!(b.core.ppu.t & 0x0C00, 0x0C00);
        // $2002 read resets the write toggle.
        b.write(0x2005, 0x00);
        b.read(0x2002);
        assert!(!b.core.ppu.w);
    }

    /// Constructs a scene during vblank: nametable all tile `bg_tile`, sprite 0 at
    /// (x, y), given mask; then runs the frame dot by dot-range to find the hit dot.
    fn sprite0_hit_dot(bg_tile: u8, spr_tile: u8, x: u8, y: u8, mask: u8) -> Option<(u16, u16)> {
        let mut n = machine(&[0x4C, 0x00, 0x80], &[0x40]);
        n.run_frame(false);
        let mut b = bus(&mut n);
        b.write(0x2006, 0x20);
        b.write(0x2006, 0x00);
        for _ in 0..960 {
            b.write(0x2007, bg_tile);
        }
        for (i, v) in [y, spr_tile, 0, x].into_iter().enumerate() {
            b.core.ppu.set_oam(i as u8, v);
        }
        for i in 4..256 {
            b.core.ppu.set_oam(i as u8, 0xFF);
        }
        b.write(0x2006, 0x00);
        b.write(0x2006, 0x00);
        b.write(0x2005, 0);
        b.write(0x2005, 0);
        b.write(0x2000, 0x00);
        b.write(0x2001, mask);
        // Advance a dot at a time until the flag shows (or the frame ends).
        let cart = &*b.cart;
        let p = &mut b.core.ppu;
        loop {
            let target = p.clock + 1;
            p.run_to(target, cart, true);
            if p.status & 0x40 != 0 {
                // The hit dot has just been processed: report it.
                let (sl, dot) = (p.scanline, p.dot);
                return Some(if dot == 0 {
                    (sl - 1, 340)
                } else {
                    (sl, dot - 1)
                });
            }
            if p.scanline == 240 {
                return None;
            }
        }
    }

    #[test]
    fn sprite0_hit_exact_dot() {
        // Opaque bg and sprite: sprite at OAM y=30 shows on line 31, x=50 -> pixel 50 at dot 51.
        assert_eq!(sprite0_hit_dot(1, 1, 50, 30, 0x1E), Some((31, 51)));
        // Sprite tile 2 is opaque only in its left column: same dot.
        assert_eq!(sprite0_hit_dot(1, 2, 100, 10, 0x1E), Some((11, 101)));
        // Transparent background: no hit.
        assert_eq!(sprite0_hit_dot(0, 1, 50, 30, 0x1E), None);
        // Left 8 pixels clipped (mask bit 1/2 clear): a sprite at x=4 first hits at x=8.
        assert_eq!(sprite0_hit_dot(1, 1, 4, 30, 0x18), Some((31, 9)));
        assert_eq!(sprite0_hit_dot(1, 1, 4, 30, 0x1E), Some((31, 5)));
        assert_eq!(sprite0_hit_dot(1, 1, 0, 30, 0x18), None);
        // Never at x=255: a sprite at x=255 cannot hit; at 254 it hits at pixel 254.
        assert_eq!(sprite0_hit_dot(1, 2, 255, 30, 0x1E), None);
        assert_eq!(sprite0_hit_dot(1, 1, 254, 30, 0x1E), Some((31, 255)));
        // Sprites disabled: no hit.
        assert_eq!(sprite0_hit_dot(1, 1, 50, 30, 0x0A), None);
    }

    #[test]
    fn sprite_overflow_flag() {
        for (count, expect) in [(8usize, false), (9, true)] {
            let mut n = machine(&[0x4C, 0x00, 0x80], &[0x40]);
            n.run_frame(false);
            {
                let p = &mut n.core.ppu;
                for i in 0..=255 {
                    p.set_oam(i, 0xFF);
                }
                for i in 0..count {
                    p.set_oam(i as u8 * 4, 100);
                    p.set_oam(i as u8 * 4 + 3, (i * 10) as u8);
                }
            }
            let mut b = bus(&mut n);
            b.write(0x2001, 0x18);
            n.run_frame(false);
            // Check the flag during the frame: read status at line 150.
            let mut m = n.clone();
            m.run_frame(false);
            let _ = &mut m;
            let p = &n.core.ppu;
            assert_eq!(p.frames, 2);
            // The flag is cleared at the pre-render line; look at the line after 100.
            let mut k = machine(&[0x4C, 0x00, 0x80], &[0x40]);
            k.restore(&n.snapshot());
            let target = k.core.ppu.clock + k.core.ppu.dots_until_vblank() - 341 * 60;
            let cart = k.cart.clone();
            k.core.ppu.run_to(target, &cart, false);
            assert_eq!(k.core.ppu.status & 0x20 != 0, expect, "{count} sprites");
        }
    }
}
