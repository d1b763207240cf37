//! The 2A03's 6502 core. Owns the registers and the instruction semantics; memory, cycle
//! counting and interrupt timing belong to the [`Bus`]. Every bus call is exactly one CPU
//! cycle, so instruction timing (page-cross penalties, branch cycles, dummy cycles) falls
//! out of the access sequence itself. Decimal mode is stored in P but never used, as on
//! the NES.

/// The CPU's view of the machine. Each call is one CPU cycle.
pub trait Bus {
    /// One read cycle.
    fn read(&mut self, addr: u16) -> u8;
    /// One write cycle.
    fn write(&mut self, addr: u16, value: u8);
    /// One cycle whose bus access has no modelled effect (internal operation, dummy
    /// stack read, the dummy write of read-modify-write instructions).
    fn idle(&mut self);
}

/// Why the CPU stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum CpuError {
    /// A jam (KIL) opcode was executed; the CPU stays halted until reset or restore.
    #[error(
        "cpu halted on jam opcode {opcode:#04x} at {pc:#06x}; the program ran into data or a bad jump, call reset or restore a snapshot"
    )]
    Jam {
        /// The jam opcode byte.
        opcode: u8,
        /// Address the opcode was fetched from.
        pc: u16,
    },
}

/// Carry bit of P.
pub const FLAG_C: u8 = 0x01;
/// Zero bit of P.
pub const FLAG_Z: u8 = 0x02;
/// Interrupt-disable bit of P (masks IRQ, not NMI).
pub const FLAG_I: u8 = 0x04;
/// Decimal bit of P: stored, but has no effect on the 2A03.
pub const FLAG_D: u8 = 0x08;
/// Break bit: set only in P copies pushed by BRK/PHP, never in the register.
pub const FLAG_B: u8 = 0x10;
/// Unused bit 5 of P: always set.
pub const FLAG_U: u8 = 0x20;
/// Overflow bit of P.
pub const FLAG_V: u8 = 0x40;
/// Negative bit of P (bit 7 of the result).
pub const FLAG_N: u8 = 0x80;

/// Addressing modes; passed as constants to `#[inline(always)]` helpers so each opcode
/// arm compiles to straight-line code.
#[derive(Clone, Copy)]
enum M {
    Imm,
    Zp,
    Zpx,
    Zpy,
    Abs,
    Absx,
    Absy,
    Indx,
    Indy,
}
use M::*;

/// Register file. `p` always has bit 5 set and bit 4 (B) clear; B exists only on the stack.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Cpu {
    /// Accumulator.
    pub a: u8,
    /// X index register.
    pub x: u8,
    /// Y index register.
    pub y: u8,
    /// Stack pointer: the stack is $0100 + `s`, growing down.
    pub s: u8,
    /// Processor status, `FLAG_*` bits.
    pub p: u8,
    /// Program counter.
    pub pc: u16,
    pub(crate) jam: Option<CpuError>,
}

impl Default for Cpu {
    fn default() -> Self {
        Cpu {
            a: 0,
            x: 0,
            y: 0,
            s: 0xFD,
            p: FLAG_U | FLAG_I,
            pc: 0,
            jam: None,
        }
    }
}

impl Cpu {
    /// The error that halted the CPU, if any.
    pub fn error(&self) -> Option<&CpuError> {
        self.jam.as_ref()
    }

    /// Reset sequence (7 cycles: the three stack pushes are reads on real hardware, so S
    /// drops by 3 and nothing is written), then PC from $FFFC.
    pub fn reset<B: Bus>(&mut self, bus: &mut B) {
        for _ in 0..2 {
            bus.idle();
        }
        for _ in 0..3 {
            bus.idle();
            self.s = self.s.wrapping_sub(1);
        }
        self.p |= FLAG_I;
        let lo = bus.read(0xFFFC) as u16;
        let hi = bus.read(0xFFFD) as u16;
        self.pc = lo | (hi << 8);
        self.jam = None;
    }

    /// NMI entry: 7 cycles.
    pub fn nmi<B: Bus>(&mut self, bus: &mut B) {
        self.interrupt(bus, 0xFFFA);
    }

    /// IRQ entry (caller checks the I flag): 7 cycles.
    pub fn irq<B: Bus>(&mut self, bus: &mut B) {
        self.interrupt(bus, 0xFFFE);
    }

    fn interrupt<B: Bus>(&mut self, bus: &mut B, vector: u16) {
        bus.idle();
        bus.idle();
        self.push(bus, (self.pc >> 8) as u8);
        self.push(bus, self.pc as u8);
        self.push(bus, (self.p & !FLAG_B) | FLAG_U);
        self.p |= FLAG_I;
        let lo = bus.read(vector) as u16;
        let hi = bus.read(vector.wrapping_add(1)) as u16;
        self.pc = lo | (hi << 8);
    }

    #[inline(always)]
    fn fetch<B: Bus>(&mut self, bus: &mut B) -> u8 {
        let v = bus.read(self.pc);
        self.pc = self.pc.wrapping_add(1);
        v
    }

    #[inline(always)]
    fn fetch16<B: Bus>(&mut self, bus: &mut B) -> u16 {
        let lo = self.fetch(bus) as u16;
        let hi = self.fetch(bus) as u16;
        lo | (hi << 8)
    }

    #[inline(always)]
    fn push<B: Bus>(&mut self, bus: &mut B, v: u8) {
        bus.write(0x0100 | self.s as u16, v);
        self.s = self.s.wrapping_sub(1);
    }

    #[inline(always)]
    fn pop<B: Bus>(&mut self, bus: &mut B) -> u8 {
        self.s = self.s.wrapping_add(1);
        bus.read(0x0100 | self.s as u16)
    }

    /// Effective address. `write` selects the always-taken extra cycle of indexed stores
    /// and read-modify-writes; reads pay it only on a page cross. The extra cycle is a
    /// real read of the un-carried address, as on hardware.
    #[inline(always)]
    fn addr<B: Bus>(&mut self, bus: &mut B, m: M, write: bool) -> u16 {
        match m {
            Imm => {
                let a = self.pc;
                self.pc = self.pc.wrapping_add(1);
                a
            }
            Zp => self.fetch(bus) as u16,
            Zpx => {
                let z = self.fetch(bus);
                bus.idle();
                z.wrapping_add(self.x) as u16
            }
            Zpy => {
                let z = self.fetch(bus);
                bus.idle();
                z.wrapping_add(self.y) as u16
            }
            Abs => self.fetch16(bus),
            Absx => {
                let base = self.fetch16(bus);
                self.index(bus, base, self.x, write)
            }
            Absy => {
                let base = self.fetch16(bus);
                self.index(bus, base, self.y, write)
            }
            Indx => {
                let z = self.fetch(bus).wrapping_add(self.x);
                bus.idle();
                let lo = bus.read(z as u16) as u16;
                let hi = bus.read(z.wrapping_add(1) as u16) as u16;
                lo | (hi << 8)
            }
            Indy => {
                let z = self.fetch(bus);
                let lo = bus.read(z as u16) as u16;
                let hi = bus.read(z.wrapping_add(1) as u16) as u16;
                self.index(bus, lo | (hi << 8), self.y, write)
            }
        }
    }

    #[inline(always)]
    fn index<B: Bus>(&mut self, bus: &mut B, base: u16, i: u8, write: bool) -> u16 {
        let ea = base.wrapping_add(i as u16);
        if write || (base ^ ea) & 0xFF00 != 0 {
            bus.read((base & 0xFF00) | (ea & 0x00FF));
        }
        ea
    }

    #[inline(always)]
    fn rd<B: Bus>(&mut self, bus: &mut B, m: M) -> u8 {
        let a = self.addr(bus, m, false);
        bus.read(a)
    }

    #[inline(always)]
    fn st<B: Bus>(&mut self, bus: &mut B, m: M, v: u8) {
        let a = self.addr(bus, m, true);
        bus.write(a, v);
    }

    /// Read-modify-write: read, dummy cycle (the hardware rewrites the old value), write.
    #[inline(always)]
    fn rmw<B: Bus>(&mut self, bus: &mut B, m: M, f: impl FnOnce(&mut Self, u8) -> u8) {
        let a = self.addr(bus, m, true);
        let v = bus.read(a);
        bus.idle();
        let r = f(self, v);
        bus.write(a, r);
    }

    #[inline(always)]
    fn zn(&mut self, v: u8) {
        self.p = (self.p & !(FLAG_Z | FLAG_N)) | (v & FLAG_N) | (((v == 0) as u8) << 1);
    }

    #[inline(always)]
    fn set(&mut self, flag: u8, on: bool) {
        if on {
            self.p |= flag;
        } else {
            self.p &= !flag;
        }
    }

    #[inline(always)]
    fn lda(&mut self, v: u8) {
        self.a = v;
        self.zn(v);
    }
    #[inline(always)]
    fn ldx(&mut self, v: u8) {
        self.x = v;
        self.zn(v);
    }
    #[inline(always)]
    fn ldy(&mut self, v: u8) {
        self.y = v;
        self.zn(v);
    }
    #[inline(always)]
    fn ora(&mut self, v: u8) {
        self.lda(self.a | v);
    }
    #[inline(always)]
    fn and(&mut self, v: u8) {
        self.lda(self.a & v);
    }
    #[inline(always)]
    fn eor(&mut self, v: u8) {
        self.lda(self.a ^ v);
    }
    #[inline(always)]
    fn adc(&mut self, v: u8) {
        let sum = self.a as u16 + v as u16 + (self.p & FLAG_C) as u16;
        let r = sum as u8;
        self.set(FLAG_C, sum > 0xFF);
        self.set(FLAG_V, (!(self.a ^ v) & (self.a ^ r) & 0x80) != 0);
        self.lda(r);
    }
    #[inline(always)]
    fn sbc(&mut self, v: u8) {
        self.adc(!v);
    }
    #[inline(always)]
    fn cmp(&mut self, r: u8, v: u8) {
        self.set(FLAG_C, r >= v);
        self.zn(r.wrapping_sub(v));
    }
    #[inline(always)]
    fn bit(&mut self, v: u8) {
        self.p = (self.p & !(FLAG_Z | FLAG_V | FLAG_N)) | (v & (FLAG_V | FLAG_N));
        if self.a & v == 0 {
            self.p |= FLAG_Z;
        }
    }
    #[inline(always)]
    fn asl(&mut self, v: u8) -> u8 {
        self.set(FLAG_C, v & 0x80 != 0);
        let r = v << 1;
        self.zn(r);
        r
    }
    #[inline(always)]
    fn lsr(&mut self, v: u8) -> u8 {
        self.set(FLAG_C, v & 1 != 0);
        let r = v >> 1;
        self.zn(r);
        r
    }
    #[inline(always)]
    fn rol(&mut self, v: u8) -> u8 {
        let c = self.p & FLAG_C;
        self.set(FLAG_C, v & 0x80 != 0);
        let r = (v << 1) | c;
        self.zn(r);
        r
    }
    #[inline(always)]
    fn ror(&mut self, v: u8) -> u8 {
        let c = self.p & FLAG_C;
        self.set(FLAG_C, v & 1 != 0);
        let r = (v >> 1) | (c << 7);
        self.zn(r);
        r
    }
    #[inline(always)]
    fn inc(&mut self, v: u8) -> u8 {
        let r = v.wrapping_add(1);
        self.zn(r);
        r
    }
    #[inline(always)]
    fn dec(&mut self, v: u8) -> u8 {
        let r = v.wrapping_sub(1);
        self.zn(r);
        r
    }

    #[inline(always)]
    fn branch<B: Bus>(&mut self, bus: &mut B, cond: bool) {
        let off = self.fetch(bus) as i8;
        if cond {
            bus.idle();
            let new = self.pc.wrapping_add(off as u16);
            if (new ^ self.pc) & 0xFF00 != 0 {
                bus.idle();
            }
            self.pc = new;
        }
    }

    /// The unstable "SH*" stores: value ANDed with (high byte of the base address + 1).
    #[inline(always)]
    fn sh_store<B: Bus>(&mut self, bus: &mut B, base: u16, i: u8, v: u8) {
        let ea = base.wrapping_add(i as u16);
        bus.read((base & 0xFF00) | (ea & 0x00FF));
        let hi = ((base >> 8) as u8).wrapping_add(1);
        let val = v & hi;
        // On a page cross the stored value also replaces the address's high byte.
        let addr = if (base ^ ea) & 0xFF00 != 0 {
            ((val as u16) << 8) | (ea & 0xFF)
        } else {
            ea
        };
        bus.write(addr, val);
    }

    /// Executes one instruction and returns its opcode. A halted CPU burns one cycle.
    #[inline]
    #[rustfmt::skip]
    pub fn step<B: Bus>(&mut self, bus: &mut B) -> u8 {
        if self.jam.is_some() {
            bus.idle();
            return 0x02;
        }
        let op = self.fetch(bus);
        match op {
            // ---- loads / stores
            0xA9 => { let v = self.rd(bus, Imm); self.lda(v) }
            0xA5 => { let v = self.rd(bus, Zp); self.lda(v) }
            0xB5 => { let v = self.rd(bus, Zpx); self.lda(v) }
            0xAD => { let v = self.rd(bus, Abs); self.lda(v) }
            0xBD => { let v = self.rd(bus, Absx); self.lda(v) }
            0xB9 => { let v = self.rd(bus, Absy); self.lda(v) }
            0xA1 => { let v = self.rd(bus, Indx); self.lda(v) }
            0xB1 => { let v = self.rd(bus, Indy); self.lda(v) }
            0xA2 => { let v = self.rd(bus, Imm); self.ldx(v) }
            0xA6 => { let v = self.rd(bus, Zp); self.ldx(v) }
            0xB6 => { let v = self.rd(bus, Zpy); self.ldx(v) }
            0xAE => { let v = self.rd(bus, Abs); self.ldx(v) }
            0xBE => { let v = self.rd(bus, Absy); self.ldx(v) }
            0xA0 => { let v = self.rd(bus, Imm); self.ldy(v) }
            0xA4 => { let v = self.rd(bus, Zp); self.ldy(v) }
            0xB4 => { let v = self.rd(bus, Zpx); self.ldy(v) }
            0xAC => { let v = self.rd(bus, Abs); self.ldy(v) }
            0xBC => { let v = self.rd(bus, Absx); self.ldy(v) }
            0x85 => self.st(bus, Zp, self.a),
            0x95 => self.st(bus, Zpx, self.a),
            0x8D => self.st(bus, Abs, self.a),
            0x9D => self.st(bus, Absx, self.a),
            0x99 => self.st(bus, Absy, self.a),
            0x81 => self.st(bus, Indx, self.a),
            0x91 => self.st(bus, Indy, self.a),
            0x86 => self.st(bus, Zp, self.x),
            0x96 => self.st(bus, Zpy, self.x),
            0x8E => self.st(bus, Abs, self.x),
            0x84 => self.st(bus, Zp, self.y),
            0x94 => self.st(bus, Zpx, self.y),
            0x8C => self.st(bus, Abs, self.y),
            // ---- transfers
            0xAA => { bus.idle(); self.ldx(self.a) }
            0xA8 => { bus.idle(); self.ldy(self.a) }
            0x8A => { bus.idle(); self.lda(self.x) }
            0x98 => { bus.idle(); self.lda(self.y) }
            0xBA => { bus.idle(); self.ldx(self.s) }
            0x9A => { bus.idle(); self.s = self.x }
            // ---- stack
            0x48 => { bus.idle(); self.push(bus, self.a) }
            0x08 => { bus.idle(); self.push(bus, self.p | FLAG_B | FLAG_U) }
            0x68 => { bus.idle(); bus.idle(); let v = self.pop(bus); self.lda(v) }
            0x28 => {
                bus.idle();
                bus.idle();
                let v = self.pop(bus);
                self.p = (v & !FLAG_B) | FLAG_U;
            }
            // ---- logic / arithmetic
            0x09 => { let v = self.rd(bus, Imm); self.ora(v) }
            0x05 => { let v = self.rd(bus, Zp); self.ora(v) }
            0x15 => { let v = self.rd(bus, Zpx); self.ora(v) }
            0x0D => { let v = self.rd(bus, Abs); self.ora(v) }
            0x1D => { let v = self.rd(bus, Absx); self.ora(v) }
            0x19 => { let v = self.rd(bus, Absy); self.ora(v) }
            0x01 => { let v = self.rd(bus, Indx); self.ora(v) }
            0x11 => { let v = self.rd(bus, Indy); self.ora(v) }
            0x29 => { let v = self.rd(bus, Imm); self.and(v) }
            0x25 => { let v = self.rd(bus, Zp); self.and(v) }
            0x35 => { let v = self.rd(bus, Zpx); self.and(v) }
            0x2D => { let v = self.rd(bus, Abs); self.and(v) }
            0x3D => { let v = self.rd(bus, Absx); self.and(v) }
            0x39 => { let v = self.rd(bus, Absy); self.and(v) }
            0x21 => { let v = self.rd(bus, Indx); self.and(v) }
            0x31 => { let v = self.rd(bus, Indy); self.and(v) }
            0x49 => { let v = self.rd(bus, Imm); self.eor(v) }
            0x45 => { let v = self.rd(bus, Zp); self.eor(v) }
            0x55 => { let v = self.rd(bus, Zpx); self.eor(v) }
            0x4D => { let v = self.rd(bus, Abs); self.eor(v) }
            0x5D => { let v = self.rd(bus, Absx); self.eor(v) }
            0x59 => { let v = self.rd(bus, Absy); self.eor(v) }
            0x41 => { let v = self.rd(bus, Indx); self.eor(v) }
            0x51 => { let v = self.rd(bus, Indy); self.eor(v) }
            0x69 => { let v = self.rd(bus, Imm); self.adc(v) }
            0x65 => { let v = self.rd(bus, Zp); self.adc(v) }
            0x75 => { let v = self.rd(bus, Zpx); self.adc(v) }
            0x6D => { let v = self.rd(bus, Abs); self.adc(v) }
            0x7D => { let v = self.rd(bus, Absx); self.adc(v) }
            0x79 => { let v = self.rd(bus, Absy); self.adc(v) }
            0x61 => { let v = self.rd(bus, Indx); self.adc(v) }
            0x71 => { let v = self.rd(bus, Indy); self.adc(v) }
            0xE9 | 0xEB => { let v = self.rd(bus, Imm); self.sbc(v) }
            0xE5 => { let v = self.rd(bus, Zp); self.sbc(v) }
            0xF5 => { let v = self.rd(bus, Zpx); self.sbc(v) }
            0xED => { let v = self.rd(bus, Abs); self.sbc(v) }
            0xFD => { let v = self.rd(bus, Absx); self.sbc(v) }
            0xF9 => { let v = self.rd(bus, Absy); self.sbc(v) }
            0xE1 => { let v = self.rd(bus, Indx); self.sbc(v) }
            0xF1 => { let v = self.rd(bus, Indy); self.sbc(v) }
            0xC9 => { let v = self.rd(bus, Imm); self.cmp(self.a, v) }
            0xC5 => { let v = self.rd(bus, Zp); self.cmp(self.a, v) }
            0xD5 => { let v = self.rd(bus, Zpx); self.cmp(self.a, v) }
            0xCD => { let v = self.rd(bus, Abs); self.cmp(self.a, v) }
            0xDD => { let v = self.rd(bus, Absx); self.cmp(self.a, v) }
            0xD9 => { let v = self.rd(bus, Absy); self.cmp(self.a, v) }
            0xC1 => { let v = self.rd(bus, Indx); self.cmp(self.a, v) }
            0xD1 => { let v = self.rd(bus, Indy); self.cmp(self.a, v) }
            0xE0 => { let v = self.rd(bus, Imm); self.cmp(self.x, v) }
            0xE4 => { let v = self.rd(bus, Zp); self.cmp(self.x, v) }
            0xEC => { let v = self.rd(bus, Abs); self.cmp(self.x, v) }
            0xC0 => { let v = self.rd(bus, Imm); self.cmp(self.y, v) }
            0xC4 => { let v = self.rd(bus, Zp); self.cmp(self.y, v) }
            0xCC => { let v = self.rd(bus, Abs); self.cmp(self.y, v) }
            0x24 => { let v = self.rd(bus, Zp); self.bit(v) }
            0x2C => { let v = self.rd(bus, Abs); self.bit(v) }
            // ---- increments
            0xE6 => self.rmw(bus, Zp, Self::inc),
            0xF6 => self.rmw(bus, Zpx, Self::inc),
            0xEE => self.rmw(bus, Abs, Self::inc),
            0xFE => self.rmw(bus, Absx, Self::inc),
            0xC6 => self.rmw(bus, Zp, Self::dec),
            0xD6 => self.rmw(bus, Zpx, Self::dec),
            0xCE => self.rmw(bus, Abs, Self::dec),
            0xDE => self.rmw(bus, Absx, Self::dec),
            0xE8 => { bus.idle(); self.x = self.inc(self.x) }
            0xC8 => { bus.idle(); self.y = self.inc(self.y) }
            0xCA => { bus.idle(); self.x = self.dec(self.x) }
            0x88 => { bus.idle(); self.y = self.dec(self.y) }
            // ---- shifts
            0x0A => { bus.idle(); self.a = self.asl(self.a) }
            0x06 => self.rmw(bus, Zp, Self::asl),
            0x16 => self.rmw(bus, Zpx, Self::asl),
            0x0E => self.rmw(bus, Abs, Self::asl),
            0x1E => self.rmw(bus, Absx, Self::asl),
            0x4A => { bus.idle(); self.a = self.lsr(self.a) }
            0x46 => self.rmw(bus, Zp, Self::lsr),
            0x56 => self.rmw(bus, Zpx, Self::lsr),
            0x4E => self.rmw(bus, Abs, Self::lsr),
            0x5E => self.rmw(bus, Absx, Self::lsr),
            0x2A => { bus.idle(); self.a = self.rol(self.a) }
            0x26 => self.rmw(bus, Zp, Self::rol),
            0x36 => self.rmw(bus, Zpx, Self::rol),
            0x2E => self.rmw(bus, Abs, Self::rol),
            0x3E => self.rmw(bus, Absx, Self::rol),
            0x6A => { bus.idle(); self.a = self.ror(self.a) }
            0x66 => self.rmw(bus, Zp, Self::ror),
            0x76 => self.rmw(bus, Zpx, Self::ror),
            0x6E => self.rmw(bus, Abs, Self::ror),
            0x7E => self.rmw(bus, Absx, Self::ror),
            // ---- jumps, calls
            0x4C => self.pc = self.fetch16(bus),
            0x6C => {
                let ptr = self.fetch16(bus);
                let lo = bus.read(ptr) as u16;
                // The famous page-wrap bug: the high byte comes from the same page.
                let hi = bus.read((ptr & 0xFF00) | (ptr.wrapping_add(1) & 0x00FF)) as u16;
                self.pc = lo | (hi << 8);
            }
            0x20 => {
                let lo = self.fetch(bus) as u16;
                bus.idle();
                self.push(bus, (self.pc >> 8) as u8);
                self.push(bus, self.pc as u8);
                let hi = bus.read(self.pc) as u16;
                self.pc = lo | (hi << 8);
            }
            0x60 => {
                bus.idle();
                bus.idle();
                let lo = self.pop(bus) as u16;
                let hi = self.pop(bus) as u16;
                bus.idle();
                self.pc = (lo | (hi << 8)).wrapping_add(1);
            }
            0x40 => {
                bus.idle();
                bus.idle();
                let p = self.pop(bus);
                self.p = (p & !FLAG_B) | FLAG_U;
                let lo = self.pop(bus) as u16;
                let hi = self.pop(bus) as u16;
                self.pc = lo | (hi << 8);
            }
            0x00 => {
                self.fetch(bus); // padding byte
                self.push(bus, (self.pc >> 8) as u8);
                self.push(bus, self.pc as u8);
                self.push(bus, self.p | FLAG_B | FLAG_U);
                self.p |= FLAG_I;
                let lo = bus.read(0xFFFE) as u16;
                let hi = bus.read(0xFFFF) as u16;
                self.pc = lo | (hi << 8);
            }
            // ---- branches
            0x10 => self.branch(bus, self.p & FLAG_N == 0),
            0x30 => self.branch(bus, self.p & FLAG_N != 0),
            0x50 => self.branch(bus, self.p & FLAG_V == 0),
            0x70 => self.branch(bus, self.p & FLAG_V != 0),
            0x90 => self.branch(bus, self.p & FLAG_C == 0),
            0xB0 => self.branch(bus, self.p & FLAG_C != 0),
            0xD0 => self.branch(bus, self.p & FLAG_Z == 0),
            0xF0 => self.branch(bus, self.p & FLAG_Z != 0),
            // ---- flags
            0x18 => { bus.idle(); self.p &= !FLAG_C }
            0x38 => { bus.idle(); self.p |= FLAG_C }
            0x58 => { bus.idle(); self.p &= !FLAG_I }
            0x78 => { bus.idle(); self.p |= FLAG_I }
            0xB8 => { bus.idle(); self.p &= !FLAG_V }
            0xD8 => { bus.idle(); self.p &= !FLAG_D }
            0xF8 => { bus.idle(); self.p |= FLAG_D }
            // ---- NOPs (official and unofficial, with their operand reads)
            0xEA | 0x1A | 0x3A | 0x5A | 0x7A | 0xDA | 0xFA => bus.idle(),
            0x80 | 0x82 | 0x89 | 0xC2 | 0xE2 => { self.rd(bus, Imm); }
            0x04 | 0x44 | 0x64 => { self.rd(bus, Zp); }
            0x14 | 0x34 | 0x54 | 0x74 | 0xD4 | 0xF4 => { self.rd(bus, Zpx); }
            0x0C => { self.rd(bus, Abs); }
            0x1C | 0x3C | 0x5C | 0x7C | 0xDC | 0xFC => { self.rd(bus, Absx); }
            // ---- unofficial: combined loads / stores
            0xA7 => { let v = self.rd(bus, Zp); self.lax(v) }
            0xB7 => { let v = self.rd(bus, Zpy); self.lax(v) }
            0xAF => { let v = self.rd(bus, Abs); self.lax(v) }
            0xBF => { let v = self.rd(bus, Absy); self.lax(v) }
            0xA3 => { let v = self.rd(bus, Indx); self.lax(v) }
            0xB3 => { let v = self.rd(bus, Indy); self.lax(v) }
            0xAB => { let v = self.rd(bus, Imm); self.lax(v) }
            0x87 => self.st(bus, Zp, self.a & self.x),
            0x97 => self.st(bus, Zpy, self.a & self.x),
            0x8F => self.st(bus, Abs, self.a & self.x),
            0x83 => self.st(bus, Indx, self.a & self.x),
            // ---- unofficial: read-modify-write combos
            0x07 => self.rmw(bus, Zp, Self::slo),
            0x17 => self.rmw(bus, Zpx, Self::slo),
            0x0F => self.rmw(bus, Abs, Self::slo),
            0x1F => self.rmw(bus, Absx, Self::slo),
            0x1B => self.rmw(bus, Absy, Self::slo),
            0x03 => self.rmw(bus, Indx, Self::slo),
            0x13 => self.rmw(bus, Indy, Self::slo),
            0x27 => self.rmw(bus, Zp, Self::rla),
            0x37 => self.rmw(bus, Zpx, Self::rla),
            0x2F => self.rmw(bus, Abs, Self::rla),
            0x3F => self.rmw(bus, Absx, Self::rla),
            0x3B => self.rmw(bus, Absy, Self::rla),
            0x23 => self.rmw(bus, Indx, Self::rla),
            0x33 => self.rmw(bus, Indy, Self::rla),
            0x47 => self.rmw(bus, Zp, Self::sre),
            0x57 => self.rmw(bus, Zpx, Self::sre),
            0x4F => self.rmw(bus, Abs, Self::sre),
            0x5F => self.rmw(bus, Absx, Self::sre),
            0x5B => self.rmw(bus, Absy, Self::sre),
            0x43 => self.rmw(bus, Indx, Self::sre),
            0x53 => self.rmw(bus, Indy, Self::sre),
            0x67 => self.rmw(bus, Zp, Self::rra),
            0x77 => self.rmw(bus, Zpx, Self::rra),
            0x6F => self.rmw(bus, Abs, Self::rra),
            0x7F => self.rmw(bus, Absx, Self::rra),
            0x7B => self.rmw(bus, Absy, Self::rra),
            0x63 => self.rmw(bus, Indx, Self::rra),
            0x73 => self.rmw(bus, Indy, Self::rra),
            0xC7 => self.rmw(bus, Zp, Self::dcp),
            0xD7 => self.rmw(bus, Zpx, Self::dcp),
            0xCF => self.rmw(bus, Abs, Self::dcp),
            0xDF => self.rmw(bus, Absx, Self::dcp),
            0xDB => self.rmw(bus, Absy, Self::dcp),
            0xC3 => self.rmw(bus, Indx, Self::dcp),
            0xD3 => self.rmw(bus, Indy, Self::dcp),
            0xE7 => self.rmw(bus, Zp, Self::isc),
            0xF7 => self.rmw(bus, Zpx, Self::isc),
            0xEF => self.rmw(bus, Abs, Self::isc),
            0xFF => self.rmw(bus, Absx, Self::isc),
            0xFB => self.rmw(bus, Absy, Self::isc),
            0xE3 => self.rmw(bus, Indx, Self::isc),
            0xF3 => self.rmw(bus, Indy, Self::isc),
            // ---- unofficial: immediate combos
            0x0B | 0x2B => {
                let v = self.rd(bus, Imm);
                self.and(v);
                self.set(FLAG_C, self.a & 0x80 != 0);
            }
            0x4B => {
                let v = self.rd(bus, Imm);
                self.a = self.lsr(self.a & v);
            }
            0x6B => {
                let v = self.rd(bus, Imm);
                let t = self.a & v;
                let r = (t >> 1) | ((self.p & FLAG_C) << 7);
                self.lda(r);
                self.set(FLAG_C, r & 0x40 != 0);
                self.set(FLAG_V, ((r >> 6) ^ (r >> 5)) & 1 != 0);
            }
            0xCB => {
                let v = self.rd(bus, Imm);
                let ax = self.a & self.x;
                self.set(FLAG_C, ax >= v);
                self.ldx(ax.wrapping_sub(v));
            }
            0x8B => {
                // XAA is analog-unstable; this is the common "magic 0xEE" model.
                let v = self.rd(bus, Imm);
                self.lda((self.a | 0xEE) & self.x & v);
            }
            // ---- unofficial: unstable high-byte stores and LAS
            0x9C => { let b = self.fetch16(bus); self.sh_store(bus, b, self.x, self.y) }
            0x9E => { let b = self.fetch16(bus); self.sh_store(bus, b, self.y, self.x) }
            0x9F => { let b = self.fetch16(bus); self.sh_store(bus, b, self.y, self.a & self.x) }
            0x9B => {
                let b = self.fetch16(bus);
                self.s = self.a & self.x;
                self.sh_store(bus, b, self.y, self.s)
            }
            0x93 => {
                let z = self.fetch(bus);
                let lo = bus.read(z as u16) as u16;
                let hi = bus.read(z.wrapping_add(1) as u16) as u16;
                self.sh_store(bus, lo | (hi << 8), self.y, self.a & self.x)
            }
            0xBB => {
                let v = self.rd(bus, Absy) & self.s;
                self.s = v;
                self.x = v;
                self.lda(v);
            }
            // ---- JAM / KIL: the CPU stops fetching; report instead of panicking.
            0x02 | 0x12 | 0x22 | 0x32 | 0x42 | 0x52 | 0x62 | 0x72 | 0x92 | 0xB2 | 0xD2 | 0xF2 => {
                let pc = self.pc.wrapping_sub(1);
                self.pc = pc;
                self.jam = Some(CpuError::Jam { opcode: op, pc });
            }
        }
        op
    }

    #[inline(always)]
    fn lax(&mut self, v: u8) {
        self.x = v;
        self.lda(v);
    }
    #[inline(always)]
    fn slo(&mut self, v: u8) -> u8 {
        let r = self.asl(v);
        self.ora(r);
        r
    }
    #[inline(always)]
    fn rla(&mut self, v: u8) -> u8 {
        let r = self.rol(v);
        self.and(r);
        r
    }
    #[inline(always)]
    fn sre(&mut self, v: u8) -> u8 {
        let r = self.lsr(v);
        self.eor(r);
        r
    }
    #[inline(always)]
    fn rra(&mut self, v: u8) -> u8 {
        let r = self.ror(v);
        self.adc(r);
        r
    }
    #[inline(always)]
    fn dcp(&mut self, v: u8) -> u8 {
        let r = v.wrapping_sub(1);
        self.cmp(self.a, r);
        r
    }
    #[inline(always)]
    fn isc(&mut self, v: u8) -> u8 {
        let r = v.wrapping_add(1);
        self.sbc(r);
        r
    }
}

#[cfg(test)]
mod tests;
