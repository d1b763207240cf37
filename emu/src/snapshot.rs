//! Machine snapshots. Owns the [`Snapshot`] value (an in-memory copy of every mutable
//! part of the machine, taken and restored as plain clones) and its byte format:
//! `"WZSN"`, format version (u16 LE), payload length (u32 LE), CRC-32 of the payload
//! (u32 LE), payload. Decoding validates everything and never panics.

use crate::cpu::{Cpu, CpuError};
use crate::mapper::MapperState;
use crate::ppu::{LineSprite, Ppu};
use crate::state::Core;

const MAGIC: &[u8; 4] = b"WZSN";
const VERSION: u16 = 1;
const HEADER: usize = 14;

/// Problems decoding or applying a snapshot.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SnapshotError {
    /// Fewer bytes than the 14-byte header.
    #[error(
        "snapshot is {len} bytes, shorter than its 14-byte header; pass bytes made by Snapshot::to_bytes"
    )]
    TooShort {
        /// Length of the input in bytes.
        len: usize,
    },
    /// The bytes do not start with `"WZSN"`.
    #[error("snapshot magic is not \"WZSN\"; these bytes are not a warpzone snapshot")]
    BadMagic,
    /// The header's format version is not the one this build reads.
    #[error(
        "snapshot format version {found} is not supported (this build reads version {expected}); re-create the snapshot"
    )]
    BadVersion {
        /// Version in the header.
        found: u16,
        /// Version this build reads and writes.
        expected: u16,
    },
    /// The header's payload length differs from the bytes after the header.
    #[error(
        "snapshot payload length {declared} does not match the {actual} bytes present; the data is truncated or padded"
    )]
    BadLength {
        /// Payload length in the header, in bytes.
        declared: usize,
        /// Bytes actually following the header.
        actual: usize,
    },
    /// The payload's CRC-32 differs from the header's.
    #[error(
        "snapshot checksum mismatch (stored {stored:#010x}, computed {computed:#010x}); the data is corrupt"
    )]
    BadCrc {
        /// CRC-32 in the header.
        stored: u32,
        /// CRC-32 of the payload as read.
        computed: u32,
    },
    /// A payload field holds an impossible value, or the payload ends early.
    #[error("snapshot field {field} is invalid; the data is corrupt or from an incompatible build")]
    BadField {
        /// Name of the offending field.
        field: &'static str,
    },
    /// The snapshot belongs to a different cartridge ([`crate::Rom::fingerprint`] differs).
    #[error(
        "snapshot was taken with rom {found:#010x}, this machine runs rom {expected:#010x}; restore it on a machine built from the same rom"
    )]
    WrongRom {
        /// Fingerprint of the ROM this machine runs.
        expected: u32,
        /// Fingerprint stored in the snapshot.
        found: u32,
    },
}

/// The whole machine state. CHR/PRG ROM are not part of it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Snapshot {
    pub(crate) cpu: Cpu,
    pub(crate) core: Box<Core>,
    pub(crate) mapper: MapperState,
    pub(crate) rom_fingerprint: u32,
}

struct W(Vec<u8>);
impl W {
    fn u8(&mut self, v: u8) {
        self.0.push(v);
    }
    fn b(&mut self, v: bool) {
        self.0.push(v as u8);
    }
    fn u16(&mut self, v: u16) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn u32(&mut self, v: u32) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn u64(&mut self, v: u64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn bytes(&mut self, v: &[u8]) {
        self.0.extend_from_slice(v);
    }
}

struct R<'a>(&'a [u8]);
type Res<T> = Result<T, SnapshotError>;
const TRUNC: SnapshotError = SnapshotError::BadField {
    field: "payload (ends early)",
};
impl R<'_> {
    fn take(&mut self, n: usize) -> Res<&[u8]> {
        if self.0.len() < n {
            return Err(TRUNC);
        }
        let (a, b) = self.0.split_at(n);
        self.0 = b;
        Ok(a)
    }
    fn u8(&mut self) -> Res<u8> {
        Ok(self.take(1)?[0])
    }
    fn b(&mut self, field: &'static str) -> Res<bool> {
        match self.u8()? {
            0 => Ok(false),
            1 => Ok(true),
            _ => Err(SnapshotError::BadField { field }),
        }
    }
    fn u16(&mut self) -> Res<u16> {
        let s = self.take(2)?;
        Ok(u16::from_le_bytes([s[0], s[1]]))
    }
    fn u32(&mut self) -> Res<u32> {
        let s = self.take(4)?;
        Ok(u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
    }
    fn u64(&mut self) -> Res<u64> {
        let s = self.take(8)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(s);
        Ok(u64::from_le_bytes(a))
    }
    fn fill(&mut self, dst: &mut [u8]) -> Res<()> {
        let s = self.take(dst.len())?;
        dst.copy_from_slice(s);
        Ok(())
    }
}

fn check(ok: bool, field: &'static str) -> Res<()> {
    if ok {
        Ok(())
    } else {
        Err(SnapshotError::BadField { field })
    }
}

impl Snapshot {
    /// CPU cycle counter of the snapshotted machine.
    pub fn cpu_cycles(&self) -> u64 {
        self.core.cycles
    }
    /// RAM of the snapshotted machine.
    pub fn ram(&self) -> &[u8; 2048] {
        &self.core.ram
    }

    /// Encodes the snapshot (about 77 KB, mostly the frame buffer).
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut w = W(Vec::with_capacity(80 * 1024));
        w.u32(self.rom_fingerprint);
        write_cpu(&mut w, &self.cpu);
        write_core(&mut w, &self.core);
        write_ppu(&mut w, &self.core.ppu);
        write_mapper(&mut w, &self.mapper);
        let payload = w.0;
        let mut out = Vec::with_capacity(HEADER + payload.len());
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&VERSION.to_le_bytes());
        out.extend_from_slice(&(payload.len() as u32).to_le_bytes());
        out.extend_from_slice(&crc32fast::hash(&payload).to_le_bytes());
        out.extend_from_slice(&payload);
        out
    }

    /// Decodes bytes made by [`Snapshot::to_bytes`]; any other input is an error.
    pub fn from_bytes(bytes: &[u8]) -> Result<Snapshot, SnapshotError> {
        let mut r = R(checked_payload(bytes)?);
        let rom_fingerprint = r.u32()?;
        let cpu = read_cpu(&mut r)?;
        let mut core = read_core(&mut r)?;
        read_ppu(&mut r, &mut core.ppu)?;
        let mapper = read_mapper(&mut r)?;
        check(r.0.is_empty(), "payload (trailing bytes)")?;
        Ok(Snapshot {
            cpu,
            core,
            mapper,
            rom_fingerprint,
        })
    }
}

// The payload, field by field; each `read_*` mirrors the `write_*` above it and
// validates as it goes, so the first bad field is the one reported.

/// Clock values at or above this are taken as corruption: 2^60 CPU cycles is some
/// 20,000 years of emulated time.
const LIMIT: u64 = 1 << 60;

fn write_cpu(w: &mut W, c: &Cpu) {
    for v in [c.a, c.x, c.y, c.s, c.p] {
        w.u8(v);
    }
    w.u16(c.pc);
    match c.jam {
        None => w.u8(0),
        Some(CpuError::Jam { opcode, pc }) => {
            w.u8(1);
            w.u8(opcode);
            w.u16(pc);
        }
    }
}

fn read_cpu(r: &mut R) -> Res<Cpu> {
    let mut cpu = Cpu {
        a: r.u8()?,
        x: r.u8()?,
        y: r.u8()?,
        s: r.u8()?,
        p: r.u8()?,
        pc: r.u16()?,
        jam: None,
    };
    check(cpu.p & 0x30 == 0x20, "cpu.p")?;
    cpu.jam = match r.u8()? {
        0 => None,
        1 => Some(CpuError::Jam {
            opcode: r.u8()?,
            pc: r.u16()?,
        }),
        _ => return Err(SnapshotError::BadField { field: "cpu.jam" }),
    };
    Ok(cpu)
}

/// Everything in [`Core`] but its PPU.
fn write_core(w: &mut W, k: &Core) {
    w.bytes(&k.ram);
    for v in [k.cycles, k.target, k.nmi_cycle, k.next_event] {
        w.u64(v);
    }
    w.u8(k.open_bus);
    w.bytes(&k.pads);
    w.bytes(&k.shift);
    w.b(k.strobe);
    w.b(k.render);
}

/// Everything in [`Core`] but its PPU, which is left at its default.
fn read_core(r: &mut R) -> Res<Box<Core>> {
    let mut core = Box::new(Core {
        ram: [0; 2048],
        ppu: Ppu::default(),
        cycles: 0,
        target: 0,
        nmi_cycle: 0,
        next_event: 0,
        open_bus: 0,
        pads: [0; 2],
        shift: [0; 2],
        strobe: false,
        render: true,
    });
    let k = &mut *core;
    r.fill(&mut k.ram)?;
    k.cycles = r.u64()?;
    k.target = r.u64()?;
    k.nmi_cycle = r.u64()?;
    k.next_event = r.u64()?;
    check(
        k.cycles < LIMIT && k.target < LIMIT && k.next_event < LIMIT,
        "cycle counters",
    )?;
    check(k.nmi_cycle == u64::MAX || k.nmi_cycle < LIMIT, "nmi_cycle")?;
    k.open_bus = r.u8()?;
    r.fill(&mut k.pads)?;
    r.fill(&mut k.shift)?;
    k.strobe = r.b("strobe")?;
    k.render = r.b("render")?;
    Ok(core)
}

fn write_ppu(w: &mut W, p: &Ppu) {
    for v in [p.ctrl, p.mask, p.status, p.oam_addr] {
        w.u8(v);
    }
    w.bytes(p.oam());
    w.u16(p.v);
    w.u16(p.t);
    w.u8(p.fine_x);
    w.b(p.w);
    w.u8(p.read_buf);
    w.u8(p.latch);
    w.bytes(p.vram());
    w.bytes(&p.pal);
    w.u16(p.scanline);
    w.u16(p.dot);
    w.b(p.odd);
    w.u64(p.clock);
    for (list, n, has0) in [
        (&p.next_spr, p.next_n, p.next_has0),
        (&p.cur_spr, p.cur_n, p.cur_has0),
    ] {
        write_line_sprites(w, list, n, has0);
    }
    w.b(p.line_ready);
    w.u16(p.s0_dot);
    w.bytes(&p.bg);
    w.bytes(&p.spr_line);
    w.b(p.suppress_vbl);
    w.u64(p.nmi_clock);
    w.b(p.vblank_hit);
    w.u64(p.frames);
    w.bytes(&p.frame);
}

fn read_ppu(r: &mut R, p: &mut Ppu) -> Res<()> {
    p.ctrl = r.u8()?;
    p.mask = r.u8()?;
    p.status = r.u8()?;
    p.oam_addr = r.u8()?;
    let mut oam = [0u8; 256];
    r.fill(&mut oam)?;
    for (a, b) in (0..=255).zip(oam) {
        p.set_oam(a, b);
    }
    p.v = r.u16()?;
    p.t = r.u16()?;
    check(p.v < 0x8000 && p.t < 0x8000, "ppu.v/t")?;
    p.fine_x = r.u8()?;
    check(p.fine_x < 8, "ppu.fine_x")?;
    p.w = r.b("ppu.w")?;
    p.read_buf = r.u8()?;
    p.latch = r.u8()?;
    r.fill(p.vram_mut())?;
    r.fill(&mut p.pal)?;
    check(p.pal.iter().all(|&c| c < 64), "ppu.palette")?;
    p.scanline = r.u16()?;
    p.dot = r.u16()?;
    check(p.scanline < 262 && p.dot < 341, "ppu.position")?;
    p.odd = r.b("ppu.odd")?;
    p.clock = r.u64()?;
    check(p.clock < LIMIT, "ppu.clock")?;
    (p.next_spr, p.next_n, p.next_has0) = read_line_sprites(r)?;
    (p.cur_spr, p.cur_n, p.cur_has0) = read_line_sprites(r)?;
    p.line_ready = r.b("ppu.line_ready")?;
    p.s0_dot = r.u16()?;
    r.fill(&mut p.bg)?;
    r.fill(&mut p.spr_line)?;
    p.suppress_vbl = r.b("ppu.suppress_vbl")?;
    p.nmi_clock = r.u64()?;
    check(
        p.nmi_clock == u64::MAX || p.nmi_clock < LIMIT,
        "ppu.nmi_clock",
    )?;
    p.vblank_hit = r.b("ppu.vblank_hit")?;
    p.frames = r.u64()?;
    r.fill(&mut p.frame)?;
    check(p.frame.iter().all(|&c| c < 64), "ppu.frame")?;
    Ok(())
}

/// One of the PPU's two sprite lists (the next line's and the current line's): the
/// eight slots, the count in use and whether sprite 0 is among them.
fn write_line_sprites(w: &mut W, list: &[LineSprite; 8], n: u8, has0: bool) {
    for s in list.iter() {
        w.bytes(&[s.x, s.attr, s.lo, s.hi]);
    }
    w.u8(n);
    w.b(has0);
}

fn read_line_sprites(r: &mut R) -> Res<([LineSprite; 8], u8, bool)> {
    let mut list = [LineSprite::default(); 8];
    for s in list.iter_mut() {
        let b = r.take(4)?;
        *s = LineSprite {
            x: b[0],
            attr: b[1],
            lo: b[2],
            hi: b[3],
        };
    }
    let n = r.u8()?;
    check(n <= 8, "ppu.sprite_count")?;
    let has0 = r.b("ppu.sprite0")?;
    Ok((list, n, has0))
}

fn write_mapper(w: &mut W, m: &MapperState) {
    match m {
        MapperState::Nrom { chr_ram: None } => w.u8(0),
        MapperState::Nrom { chr_ram: Some(r) } => {
            w.u8(1);
            w.bytes(&r[..]);
        }
    }
}

fn read_mapper(r: &mut R) -> Res<MapperState> {
    Ok(match r.u8()? {
        0 => MapperState::Nrom { chr_ram: None },
        1 => {
            let mut ram = Box::new([0u8; 8192]);
            r.fill(&mut ram[..])?;
            MapperState::Nrom { chr_ram: Some(ram) }
        }
        _ => return Err(SnapshotError::BadField { field: "mapper" }),
    })
}

/// Validates the header (magic, version, length, CRC) and returns the payload.
fn checked_payload(bytes: &[u8]) -> Res<&[u8]> {
    if bytes.len() < HEADER {
        return Err(SnapshotError::TooShort { len: bytes.len() });
    }
    if &bytes[0..4] != MAGIC {
        return Err(SnapshotError::BadMagic);
    }
    let version = u16::from_le_bytes([bytes[4], bytes[5]]);
    if version != VERSION {
        return Err(SnapshotError::BadVersion {
            found: version,
            expected: VERSION,
        });
    }
    let declared = u32::from_le_bytes([bytes[6], bytes[7], bytes[8], bytes[9]]) as usize;
    let payload = &bytes[HEADER..];
    if declared != payload.len() {
        return Err(SnapshotError::BadLength {
            declared,
            actual: payload.len(),
        });
    }
    let stored = u32::from_le_bytes([bytes[10], bytes[11], bytes[12], bytes[13]]);
    let computed = crc32fast::hash(payload);
    if stored != computed {
        return Err(SnapshotError::BadCrc { stored, computed });
    }
    Ok(payload)
}
