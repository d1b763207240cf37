//! The 2C02 PPU, run by catch-up. Owns the PPU registers, VRAM, OAM, palette RAM, the
//! loopy v/t/x/w scroll state and the frame buffer of palette indices.
//!
//! The PPU is not ticked per dot. [`Ppu::run_to`] advances it from its current dot to a
//! target dot in segments that end at scanline boundaries; within a segment the work of
//! the dots it covers is done in bulk: the pixels of the segment are composed from a
//! background "tile stream" built once per line, the v-register increments the hardware
//! performs during those dots are applied arithmetically, sprite evaluation for the next
//! line runs when dot 257 is passed, and the sprite-0 hit dot is computed once per line
//! and the flag raised when that dot is passed. The bus catches the PPU up before every
//! PPU register access, so register effects land on the dot where the CPU made them
//! (mid-line fine-x changes affect exactly the remaining pixels of the line).
//!
//! Timing choices (NTSC): 262 lines x 341 dots; vblank and NMI at line 241 dot 1; flags
//! cleared at line 261 dot 1; on odd frames with rendering (bg or sprites) enabled, dot
//! 340 of the pre-render line is skipped (hardware behaviour). Pixel x is output at dot
//! x + 1, so the sprite-0 hit flag for pixel x appears once dot x + 1 has been processed.

use crate::mapper::{Cartridge, Mapper};
use crate::rom::Mirroring;

mod mix;

pub const WIDTH: usize = 256;
pub const HEIGHT: usize = 240;
pub(crate) const NONE: u64 = u64::MAX;
const NO_DOT: u16 = 0xFFFF;

/// A sprite selected for a line: pattern bytes already fetched and horizontally flipped
/// so that bit 7 is the leftmost pixel.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(crate) struct LineSprite {
    pub x: u8,
    pub attr: u8,
    pub lo: u8,
    pub hi: u8,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct Ppu {
    pub ctrl: u8,
    pub mask: u8,
    pub status: u8,
    pub oam_addr: u8,
    /// Private so that every write goes through [`Ppu::set_oam`], which keeps
    /// `sprite_rows` in step with it.
    oam: [u8; 256],
    sprite_rows: SpriteRows,
    pub v: u16,
    pub t: u16,
    pub fine_x: u8,
    pub w: bool,
    pub read_buf: u8,
    /// The PPU's I/O data latch (what write-only registers read back as).
    pub latch: u8,
    /// Private so that every write goes through [`Ppu::vram_mut`] or `mem_write`, which
    /// keep `row_cache` in step with it.
    vram: [u8; 2048],
    row_cache: RowCache,
    pub pal: [u8; 32],
    /// Position of the next dot to process.
    pub scanline: u16,
    pub dot: u16,
    pub odd: bool,
    /// Dots processed since power on.
    pub clock: u64,
    pub next_spr: [LineSprite; 8],
    pub next_n: u8,
    pub next_has0: bool,
    pub cur_spr: [LineSprite; 8],
    pub cur_n: u8,
    pub cur_has0: bool,
    /// Whether the current line's tile stream / sprite line / hit dot are computed.
    pub line_ready: bool,
    pub s0_dot: u16,
    /// Background tile stream of the current line: pixel p of the 34 fetched tiles,
    /// `palette << 2 | colour`, 0 when transparent. Screen pixel x shows `bg[x + fine_x]`.
    pub bg: [u8; 512],
    /// Sprite pixels of the current line: `palette << 2 | colour | 0x20 if behind bg`.
    pub spr_line: [u8; 256],
    pub suppress_vbl: bool,
    /// Dot clock of an NMI edge not yet collected by the bus.
    pub nmi_clock: u64,
    /// Set when vblank starts; cleared by the frame runner.
    pub vblank_hit: bool,
    /// Number of vblank starts since power on.
    pub frames: u64,
    pub frame: [u8; WIDTH * HEIGHT],
}

impl Default for Ppu {
    fn default() -> Self {
        Ppu {
            ctrl: 0,
            mask: 0,
            status: 0,
            oam_addr: 0,
            oam: [0; 256],
            sprite_rows: SpriteRows::default(),
            v: 0,
            t: 0,
            fine_x: 0,
            w: false,
            read_buf: 0,
            latch: 0,
            vram: [0; 2048],
            row_cache: RowCache::default(),
            pal: [0; 32],
            // Power on on the pre-render line, as the peer's core does, so the first
            // vblank comes 341 * 242 + 1 dots after power on.
            scanline: 261,
            dot: 0,
            odd: false,
            clock: 0,
            next_spr: [LineSprite::default(); 8],
            next_n: 0,
            next_has0: false,
            cur_spr: [LineSprite::default(); 8],
            cur_n: 0,
            cur_has0: false,
            line_ready: false,
            s0_dot: NO_DOT,
            bg: [0; 512],
            spr_line: [0; 256],
            suppress_vbl: false,
            nmi_clock: NONE,
            vblank_hit: false,
            frames: 0,
            frame: [0; WIDTH * HEIGHT],
        }
    }
}

/// The nametable and attribute fetches of the last background line built: the other
/// seven lines of its tile row fetch the same tiles and palettes with another fine Y, and
/// these fetches were half of the background's instructions.
#[derive(Debug, Clone)]
struct RowCache {
    /// v's nametable and coarse bits (`v & 0x0FFF`) and the mirroring the row was read
    /// with; `NO_ROW` when VRAM changed since.
    key: u32,
    tiles: [u8; 34],
    pals: [u8; 34],
}

const NO_ROW: u32 = u32::MAX;

impl Default for RowCache {
    fn default() -> Self {
        Self {
            key: NO_ROW,
            tiles: [0; 34],
            pals: [0; 34],
        }
    }
}

/// A cache of VRAM: two PPUs with the same VRAM are equal whatever their caches hold.
impl PartialEq for RowCache {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}
impl Eq for RowCache {}

/// Which sprites cover each visible line: bit i of `rows[line]` is set when sprite i's Y
/// range (OAM byte 4i, `height` lines) includes `line`. It is derived from OAM and the
/// sprite height alone, so it is rebuilt, not saved: sprite evaluation scanned all 64
/// Y bytes on each of 240 lines, about a quarter of the PPU's time, where OAM changes a
/// few times a frame (the DMA in vblank).
#[derive(Debug, Clone)]
struct SpriteRows {
    rows: [u64; 240],
    /// The sprite height the rows were built for; 0 when OAM changed since.
    height: u16,
}

impl Default for SpriteRows {
    fn default() -> Self {
        Self {
            rows: [0; 240],
            height: 0,
        }
    }
}

/// A cache of OAM: two PPUs with the same OAM are equal whatever their caches hold.
impl PartialEq for SpriteRows {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}
impl Eq for SpriteRows {}

impl SpriteRows {
    fn rebuild(&mut self, oam: &[u8; 256], height: u16) {
        self.rows = [0; 240];
        for i in 0..64 {
            let y = oam[i * 4] as usize;
            let end = (y + height as usize).min(240);
            for row in self.rows.iter_mut().take(end).skip(y) {
                *row |= 1 << i;
            }
        }
        self.height = height;
    }
}

#[inline(always)]
fn nt_index(m: Mirroring, addr: u16) -> usize {
    let a = addr as usize & 0x0FFF;
    match m {
        Mirroring::Vertical | Mirroring::FourScreen => a & 0x7FF,
        Mirroring::Horizontal => ((a >> 1) & 0x400) | (a & 0x3FF),
        Mirroring::SingleScreenLower => a & 0x3FF,
        Mirroring::SingleScreenUpper => 0x400 | (a & 0x3FF),
    }
}

#[inline(always)]
fn pal_index(addr: u16) -> usize {
    let i = addr as usize & 0x1F;
    // $3F10/$3F14/$3F18/$3F1C are the same cells as $3F00/$3F04/$3F08/$3F0C.
    if i & 0x13 == 0x10 { i & 0x0F } else { i }
}

/// Adds `n` to the 6-bit (nametable-x, coarse-x) counter of a v value.
#[inline(always)]
fn add_coarse_x(v: u16, n: i32) -> u16 {
    let h = (((v >> 10) & 1) << 5) | (v & 0x1F);
    let h = ((h as i32 + n) & 63) as u16;
    (v & !0x041F) | ((h & 0x20) << 5) | (h & 0x1F)
}

#[inline(always)]
fn inc_y(v: u16) -> u16 {
    if v & 0x7000 != 0x7000 {
        return v + 0x1000;
    }
    let mut v = v & !0x7000;
    let mut y = (v & 0x03E0) >> 5;
    if y == 29 {
        y = 0;
        v ^= 0x0800;
    } else if y == 31 {
        y = 0;
    } else {
        y += 1;
    }
    (v & !0x03E0) | (y << 5)
}

impl Ppu {
    #[inline(always)]
    pub fn rendering(&self) -> bool {
        self.mask & 0x18 != 0
    }

    /// Dots from the current position until the dot that sets vblank (line 241 dot 1),
    /// 0 when that dot is the next one.
    pub fn dots_until_vblank(&self) -> u64 {
        self.dots_until(241, 1)
    }

    /// Dots from the current position until dot `dot` of line `line` is the next to run.
    pub fn dots_until(&self, line: u16, dot: u16) -> u64 {
        let pos = self.scanline as u64 * 341 + self.dot as u64;
        let vb = line as u64 * 341 + dot as u64;
        if pos <= vb {
            return vb - pos;
        }
        let mut rem = 262 * 341 - pos;
        if self.odd && self.rendering() && (self.scanline < 261 || self.dot <= 339) {
            rem -= 1;
        }
        rem + vb
    }

    /// Advances to dot clock `target`.
    pub fn run_to(&mut self, target: u64, cart: &Cartridge, render: bool) {
        while self.clock < target {
            let line_len: u16 = if self.scanline == 261 && self.odd && self.rendering() {
                340
            } else {
                341
            };
            let left = line_len.saturating_sub(self.dot) as u64;
            let n = left.min(target - self.clock) as u16;
            let from = self.dot;
            let to = from + n;
            if n > 0 {
                self.process(from, to, cart, render);
            }
            self.dot = to;
            self.clock += n as u64;
            if self.dot >= line_len {
                self.end_line();
            }
        }
    }

    fn end_line(&mut self) {
        self.dot = 0;
        self.scanline += 1;
        if self.scanline == 262 {
            self.scanline = 0;
            self.odd = !self.odd;
        }
        self.cur_spr = self.next_spr;
        self.cur_n = self.next_n;
        self.cur_has0 = self.next_has0;
        self.next_n = 0;
        self.next_has0 = false;
        self.line_ready = false;
        self.s0_dot = NO_DOT;
    }

    /// Does the work of dots `from..to` of the current line.
    fn process(&mut self, from: u16, to: u16, cart: &Cartridge, render: bool) {
        let sl = self.scanline;
        if sl < 240 {
            if self.rendering() {
                if !self.line_ready && from < 257 {
                    self.setup_line(from, cart, render);
                }
                if render && from < 257 && to > 1 {
                    let x0 = from.max(1) as usize - 1;
                    let x1 = to.min(257) as usize - 1;
                    self.compose(x0, x1);
                }
                if self.s0_dot >= from && self.s0_dot < to {
                    self.status |= 0x40;
                }
                self.scroll_updates(from, to, false);
                if from <= 257 && 257 < to {
                    self.evaluate_sprites(cart);
                }
            } else if render && from < 257 && to > 1 {
                let x0 = from.max(1) as usize - 1;
                let x1 = to.min(257) as usize - 1;
                let c = self.backdrop();
                let row = sl as usize * WIDTH;
                self.frame[row + x0..row + x1].fill(c);
            }
        } else if sl == 241 {
            if from <= 1 && 1 < to {
                if !self.suppress_vbl {
                    self.status |= 0x80;
                    if self.ctrl & 0x80 != 0 {
                        self.nmi_clock = self.clock + (1 - from) as u64;
                    }
                }
                self.suppress_vbl = false;
                self.vblank_hit = true;
                self.frames += 1;
            }
        } else if sl == 261 {
            if from <= 1 && 1 < to {
                self.status &= 0x1F;
            }
            if self.rendering() {
                self.scroll_updates(from, to, true);
            }
        }
    }

    #[inline(always)]
    fn backdrop(&self) -> u8 {
        let grey = if self.mask & 1 != 0 { 0x30 } else { 0x3F };
        self.pal[0] & grey
    }

    /// The v-register updates of dots `from..to` of a rendering line.
    #[inline]
    fn scroll_updates(&mut self, from: u16, to: u16, prerender: bool) {
        let lo = from.max(8);
        let hi = (to - 1).min(256);
        if lo <= hi {
            let count = hi / 8 - (lo - 1) / 8;
            if count > 0 {
                self.v = add_coarse_x(self.v, count as i32);
            }
        }
        if from <= 256 && 256 < to {
            self.v = inc_y(self.v);
        }
        if from <= 257 && 257 < to {
            self.v = (self.v & !0x041F) | (self.t & 0x041F);
        }
        if prerender && from <= 304 && to > 280 {
            self.v = (self.v & !0x7BE0) | (self.t & 0x7BE0);
        }
        if from <= 328 && 328 < to {
            self.v = add_coarse_x(self.v, 1);
        }
        if from <= 336 && 336 < to {
            self.v = add_coarse_x(self.v, 1);
        }
    }

    /// The v value that addresses tile 0 of this line's stream, given we are at dot `at`.
    #[inline]
    fn line_v0(&self, at: u16) -> u16 {
        let incs = if at == 0 { 0 } else { ((at - 1) / 8).min(32) };
        add_coarse_x(self.v, -(2 + incs as i32))
    }

    /// Builds what the line needs: background stream and sprite pixels (when rendering
    /// pixels) and the sprite-0 hit dot (always).
    fn setup_line(&mut self, at: u16, cart: &Cartridge, render: bool) {
        self.line_ready = true;
        let v0 = self.line_v0(at);
        let mir = cart.mirroring();
        if render {
            if self.mask & 0x08 != 0 {
                self.build_bg(v0, cart, mir);
            }
            if self.mask & 0x10 != 0 {
                self.build_sprites();
            }
        }
        self.s0_dot = NO_DOT;
        if self.cur_has0 && self.mask & 0x18 == 0x18 {
            let s = self.cur_spr[0];
            let both_left = self.mask & 0x06 == 0x06;
            for c in 0..8u16 {
                let x = s.x as u16 + c;
                if x >= 255 {
                    break;
                }
                let bit = 7 - c;
                if ((s.lo >> bit) | (s.hi >> bit)) & 1 == 0 {
                    continue;
                }
                if x < 8 && !both_left {
                    continue;
                }
                if self.bg_opaque(v0, x + self.fine_x as u16, cart, mir) {
                    let d = x + 1;
                    if d >= at {
                        self.s0_dot = d;
                    }
                    break;
                }
            }
        }
    }

    #[inline]
    fn fetch_tile(&self, v0: u16, k: u16, cart: &Cartridge, mir: Mirroring) -> (u8, u8, u8) {
        let v = add_coarse_x(v0, k as i32);
        let cx = v & 0x1F;
        let cy = (v >> 5) & 0x1F;
        let nt = (v >> 10) & 3;
        let tile = self.vram[nt_index(mir, 0x2000 | (nt << 10) | (cy << 5) | cx)];
        let at = self.vram[nt_index(mir, 0x23C0 | (nt << 10) | ((cy >> 2) << 3) | (cx >> 2))];
        let pal = (at >> (((cy & 2) << 1) | (cx & 2))) & 3;
        let table = ((self.ctrl as u16) & 0x10) << 8;
        let pa = table | ((tile as u16) << 4) | ((v0 >> 12) & 7);
        (cart.ppu_read(pa), cart.ppu_read(pa | 8), pal)
    }

    fn bg_opaque(&self, v0: u16, p: u16, cart: &Cartridge, mir: Mirroring) -> bool {
        let (lo, hi, _) = self.fetch_tile(v0, p / 8, cart, mir);
        let bit = 7 - (p % 8);
        ((lo >> bit) | (hi >> bit)) & 1 != 0
    }

    fn build_bg(&mut self, v0: u16, cart: &Cartridge, mir: Mirroring) {
        let key = (v0 & 0x0FFF) as u32 | (mir as u32) << 12;
        if self.row_cache.key != key {
            self.fetch_row(v0, mir);
            self.row_cache.key = key;
        }
        let table = ((self.ctrl as u16) & 0x10) << 8;
        let fine_y = (v0 >> 12) & 7;
        let RowCache { tiles, pals, .. } = &self.row_cache;
        for (k, (&tile, &pal)) in tiles.iter().zip(pals).enumerate() {
            // Eight pixels at once: one byte per pixel, leftmost pixel in the lowest byte.
            let px = cart.pattern_row(table | (tile as u16) << 4 | fine_y);
            let opaque = (px | (px >> 1)) & 0x0101_0101_0101_0101;
            let px = px | (opaque * ((pal as u64) << 2));
            self.bg[k * 8..k * 8 + 8].copy_from_slice(&px.to_le_bytes());
        }
    }

    /// Reads the 34 tiles and palettes of the line whose first tile `v0` addresses.
    fn fetch_row(&mut self, v0: u16, mir: Mirroring) {
        // Where each of the four logical nametables lives in VRAM under this mirroring:
        // a tile's cells are then one add away, not a mirroring decode per fetch.
        let nt_base: [usize; 4] = std::array::from_fn(|n| nt_index(mir, 0x2000 | (n as u16) << 10));
        let cy = ((v0 >> 5) & 0x1F) as usize;
        let (tile_row, attr_row) = (cy << 5, 0x3C0 | ((cy >> 2) << 3));
        let attr_shift = (cy & 2) << 1;
        // The 6-bit (nametable-x, coarse-x) counter; bit 1 of the nametable is fixed.
        let h0 = (((v0 >> 10) & 1) << 5) | (v0 & 0x1F);
        let nt_y = ((v0 >> 11) & 1) << 1;
        let RowCache { tiles, pals, .. } = &mut self.row_cache;
        for (k, (tile, pal)) in tiles.iter_mut().zip(pals.iter_mut()).enumerate() {
            let h = (h0 + k as u16) & 63;
            let cx = (h & 0x1F) as usize;
            let base = nt_base[(nt_y | (h >> 5)) as usize];
            *tile = self.vram[(base + tile_row + cx) & 0x7FF];
            let at = self.vram[(base + attr_row + (cx >> 2)) & 0x7FF];
            *pal = (at >> (attr_shift | (cx & 2))) & 3;
        }
    }

    fn build_sprites(&mut self) {
        self.spr_line.fill(0);
        let n = (self.cur_n as usize).min(8);
        for i in 0..n {
            let s = self.cur_spr[i];
            let attr = ((s.attr & 3) << 2) | if s.attr & 0x20 != 0 { 0x20 } else { 0 };
            for c in 0..8usize {
                let x = s.x as usize + c;
                if x > 255 {
                    break;
                }
                let bit = 7 - c;
                let px = ((s.lo >> bit) & 1) | (((s.hi >> bit) & 1) << 1);
                // The first opaque sprite pixel wins even if it is behind the background.
                if px != 0 && self.spr_line[x] == 0 {
                    self.spr_line[x] = attr | px;
                }
            }
        }
    }

    /// Writes pixels `x0..x1` of the current line.
    fn compose(&mut self, x0: usize, x1: usize) {
        let grey = if self.mask & 1 != 0 { 0x30 } else { 0x3F };
        let show_bg = self.mask & 0x08 != 0;
        let show_spr = self.mask & 0x10 != 0 && self.cur_n > 0;
        let bg_left = if self.mask & 0x02 != 0 { 0 } else { 8 };
        let spr_left = if self.mask & 0x04 != 0 { 0 } else { 8 };
        let fx = self.fine_x as usize;
        let x1 = x1.min(WIDTH);
        // Final colours of the 16 background and 16 sprite palette cells.
        let mut bgc = [0u8; 16];
        let mut spc = [0u8; 16];
        for i in 0..16 {
            bgc[i] = self.pal[if i & 3 == 0 { 0 } else { i }] & grey;
            spc[i] = self.pal[0x10 | i] & grey;
        }
        if !show_bg {
            bgc = [bgc[0]; 16];
        }
        let row = self.scanline as usize * WIDTH;
        let out = &mut self.frame[row..row + WIDTH];
        let mut x = x0;
        // Left-column clipping handled pixel by pixel, the rest in a tight loop.
        while x < x1 && x < 8 {
            let b = if x >= bg_left {
                self.bg[(x + fx) & 511] & 0x0F
            } else {
                0
            };
            let s = if show_spr && x >= spr_left {
                self.spr_line[x]
            } else {
                0
            };
            out[x] = mix::pixel(b, s, &bgc, &spc);
            x += 1;
        }
        if x >= x1 {
            return;
        }
        let spr = show_spr.then_some(&self.spr_line[x..x1]);
        mix::mix(&mut out[x..x1], &self.bg[x + fx..x1 + fx], spr, &bgc, &spc);
    }

    /// Sprite evaluation on line `scanline` for the next line, with the hardware's
    /// diagonal overflow scan after the eighth sprite.
    fn evaluate_sprites(&mut self, cart: &Cartridge) {
        let sl = self.scanline;
        let h: u16 = if self.ctrl & 0x20 != 0 { 16 } else { 8 };
        if self.sprite_rows.height != h {
            self.sprite_rows.rebuild(&self.oam, h);
        }
        let mut in_line = self.sprite_rows.rows[sl as usize];
        let mut n = 0usize;
        // The OAM index after the last sprite taken (where the overflow scan starts).
        let mut next = 64usize;
        self.next_has0 = false;
        while in_line != 0 && n < 8 {
            let i = in_line.trailing_zeros() as usize;
            in_line &= in_line - 1;
            let y = self.oam[i * 4];
            let tile = self.oam[i * 4 + 1];
            let attr = self.oam[i * 4 + 2];
            let x = self.oam[i * 4 + 3];
            let mut row = sl - y as u16;
            if attr & 0x80 != 0 {
                row = h - 1 - row;
            }
            let addr = if h == 8 {
                (((self.ctrl as u16) & 0x08) << 9) | ((tile as u16) << 4) | row
            } else {
                let mut t = (tile & 0xFE) as u16;
                if row >= 8 {
                    t += 1;
                    row -= 8;
                }
                (((tile as u16) & 1) << 12) | (t << 4) | row
            };
            let mut lo = cart.ppu_read(addr);
            let mut hi = cart.ppu_read(addr + 8);
            if attr & 0x40 != 0 {
                lo = lo.reverse_bits();
                hi = hi.reverse_bits();
            }
            self.next_spr[n] = LineSprite { x, attr, lo, hi };
            if i == 0 {
                self.next_has0 = true;
            }
            n += 1;
            next = i + 1;
        }
        self.next_n = n as u8;
        if n == 8 {
            let in_range = |y: u8| sl >= y as u16 && sl - (y as u16) < h;
            let mut i = next;
            let mut m = 0usize;
            while i < 64 {
                if in_range(self.oam[i * 4 + m]) {
                    self.status |= 0x20;
                    break;
                }
                i += 1;
                m = (m + 1) & 3;
            }
        }
    }

    /// The 2 KiB of nametable RAM.
    pub fn vram(&self) -> &[u8; 2048] {
        &self.vram
    }

    /// The nametable RAM for a bulk write (a snapshot restore).
    pub fn vram_mut(&mut self) -> &mut [u8; 2048] {
        self.row_cache.key = NO_ROW;
        &mut self.vram
    }

    /// OAM as the CPU and DMA wrote it.
    pub fn oam(&self) -> &[u8; 256] {
        &self.oam
    }

    /// Writes OAM byte `addr` (a $2004 write or one byte of OAM DMA).
    #[inline]
    pub fn set_oam(&mut self, addr: u8, value: u8) {
        self.oam[addr as usize] = value;
        if addr & 3 == 0 {
            self.sprite_rows.height = 0;
        }
    }

    #[inline]
    fn mem_read(&self, addr: u16, cart: &Cartridge) -> u8 {
        let addr = addr & 0x3FFF;
        if addr < 0x2000 {
            cart.ppu_read(addr)
        } else if addr < 0x3F00 {
            self.vram[nt_index(cart.mirroring(), addr)]
        } else {
            self.pal[pal_index(addr)]
        }
    }

    fn mem_write(&mut self, addr: u16, value: u8, cart: &mut Cartridge) {
        let addr = addr & 0x3FFF;
        if addr < 0x2000 {
            cart.ppu_write(addr, value);
        } else if addr < 0x3F00 {
            self.vram[nt_index(cart.mirroring(), addr)] = value;
            self.row_cache.key = NO_ROW;
        } else {
            self.pal[pal_index(addr)] = value & 0x3F;
        }
    }

    #[inline]
    fn inc_v(&mut self) {
        let step = if self.ctrl & 0x04 != 0 { 32 } else { 1 };
        self.v = (self.v + step) & 0x7FFF;
    }

    /// Mid-line writes that change what the rest of the line fetches force the line
    /// to be set up again from the current dot.
    #[inline]
    fn invalidate_line(&mut self) {
        if self.scanline < 240 && self.dot >= 1 && self.dot <= 256 {
            self.line_ready = false;
        }
    }

    /// CPU read of $2000-$3FFF (caller has caught the PPU up to this cycle).
    pub fn read_reg(&mut self, addr: u16, cart: &Cartridge) -> u8 {
        let r = match addr & 7 {
            2 => {
                let r = (self.status & 0xE0) | (self.latch & 0x1F);
                self.status &= 0x7F;
                self.w = false;
                // Reading one dot before the flag would be set: it is never set this
                // frame and no NMI fires (the well-known $2002 race).
                if self.scanline == 241 && self.dot == 1 {
                    self.suppress_vbl = true;
                }
                r
            }
            4 => {
                let v = self.oam[self.oam_addr as usize];
                if self.oam_addr & 3 == 2 { v & 0xE3 } else { v }
            }
            7 => {
                let a = self.v & 0x3FFF;
                let r = if a >= 0x3F00 {
                    self.read_buf = self.mem_read(a & 0x2FFF, cart);
                    let grey = if self.mask & 1 != 0 { 0x30 } else { 0x3F };
                    (self.latch & 0xC0) | (self.pal[pal_index(a)] & grey)
                } else {
                    let r = self.read_buf;
                    self.read_buf = self.mem_read(a, cart);
                    r
                };
                self.inc_v();
                r
            }
            _ => self.latch,
        };
        self.latch = r;
        r
    }

    /// CPU write of $2000-$3FFF. Returns true when the write raises NMI at once (NMI
    /// enabled while the vblank flag is set).
    pub fn write_reg(&mut self, addr: u16, value: u8, cart: &mut Cartridge) -> bool {
        self.latch = value;
        match addr & 7 {
            0 => {
                let was = self.ctrl & 0x80;
                self.ctrl = value;
                self.t = (self.t & !0x0C00) | (((value & 3) as u16) << 10);
                self.invalidate_line();
                return was == 0 && value & 0x80 != 0 && self.status & 0x80 != 0;
            }
            1 => self.mask = value,
            3 => self.oam_addr = value,
            4 => {
                self.set_oam(self.oam_addr, value);
                self.oam_addr = self.oam_addr.wrapping_add(1);
            }
            5 => {
                if !self.w {
                    self.t = (self.t & !0x001F) | (value >> 3) as u16;
                    self.fine_x = value & 7;
                } else {
                    self.t = (self.t & !0x73E0)
                        | (((value & 7) as u16) << 12)
                        | (((value & 0xF8) as u16) << 2);
                }
                self.w = !self.w;
            }
            6 => {
                if !self.w {
                    self.t = (self.t & 0x00FF) | (((value & 0x3F) as u16) << 8);
                } else {
                    self.t = (self.t & 0xFF00) | value as u16;
                    self.v = self.t;
                    self.invalidate_line();
                }
                self.w = !self.w;
            }
            7 => {
                let a = self.v;
                self.mem_write(a, value, cart);
                self.inc_v();
            }
            _ => {}
        }
        false
    }
}
