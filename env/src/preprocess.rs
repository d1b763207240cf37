//! Observation preprocessing straight from the emulator's palette-index buffer: max-pool of
//! two frames, grayscale and area resize in one pass, with no RGB frame in between.
//!
//! Max-pooling here takes the maximum of the two frames' luma per pixel. The peer's wrappers
//! (MaxAndSkip, then grayscale) take the per-channel RGB maximum first; the two agree
//! wherever a pixel did not change between the frames, which is nearly everywhere.

/// NES frame width in pixels.
pub const SRC_W: usize = 256;
/// NES frame height in pixels.
pub const SRC_H: usize = 240;

/// Precomputed area-resize weights for one axis (cv2 INTER_AREA semantics for shrinking:
/// each output pixel averages the source box it covers, partial pixels weighted by overlap).
/// Every output has the same number of taps (padded with zero weights) so the inner loops
/// have a fixed shape.
#[derive(Debug, Clone)]
struct Axis {
    taps: usize,
    /// Source index of tap t of output i at `i * taps + t`.
    index: Vec<u16>,
    /// Weight of that tap in 1/65536; the taps of one output sum to exactly 65536.
    weight: Vec<u32>,
}

impl Axis {
    fn new(src: usize, dst: usize) -> Self {
        let scale = src as f64 / dst as f64;
        let mut rows: Vec<Vec<(u16, u32)>> = Vec::with_capacity(dst);
        for i in 0..dst {
            let lo = i as f64 * scale;
            let hi = ((i + 1) as f64 * scale).min(src as f64);
            let mut j = lo.floor() as usize;
            let mut row: Vec<(u16, u32)> = Vec::new();
            while (j as f64) < hi && j < src {
                let a = lo.max(j as f64);
                let b = hi.min((j + 1) as f64);
                let w = ((b - a) / scale * 65536.0).round() as u32;
                if w > 0 {
                    row.push((j as u16, w));
                }
                j += 1;
            }
            // Fold the rounding error into the largest tap, so weights sum to exactly 1.0
            // and flat areas stay exactly flat.
            let sum: i64 = row.iter().map(|&(_, w)| w as i64).sum();
            if let Some(big) = row.iter_mut().max_by_key(|t| t.1) {
                big.1 = (big.1 as i64 + (65536 - sum)) as u32;
            }
            rows.push(row);
        }
        let taps = rows.iter().map(Vec::len).max().unwrap_or(1).max(1);
        let mut index = Vec::with_capacity(dst * taps);
        let mut weight = Vec::with_capacity(dst * taps);
        for row in &rows {
            for t in 0..taps {
                let (j, w) = row.get(t).copied().unwrap_or((row[0].0, 0));
                index.push(j);
                weight.push(w);
            }
        }
        Self {
            taps,
            index,
            weight,
        }
    }

    fn taps(&self, i: usize) -> impl Iterator<Item = (u16, u32)> + '_ {
        let r = i * self.taps..(i + 1) * self.taps;
        self.index[r.clone()]
            .iter()
            .copied()
            .zip(self.weight[r].iter().copied())
    }
}

/// A grayscale (or RGB) resizer from 256x240 palette indices to `width` x `height`.
#[derive(Debug, Clone)]
pub struct Preprocessor {
    width: usize,
    height: usize,
    x: Axis,
    y: Axis,
    gray: [u8; 64],
    /// max(gray[a], gray[b]) for every pair of palette indices, indexed by a << 6 | b.
    gray_max: Vec<u8>,
    rgb: [[u8; 3]; 64],
    /// Every source row after the horizontal pass, in 1/65536 units.
    rows: Vec<u32>,
    /// One output row of the vertical pass.
    acc: Vec<u64>,
    /// Max-pooled source row of luma values.
    pooled: Vec<u8>,
}

impl Preprocessor {
    /// A resizer of the whole 256x240 frame to `width` x `height` output pixels.
    pub fn new(width: usize, height: usize) -> Self {
        Self::cropped(width, height, 0, 0)
    }

    /// Like [`Preprocessor::new`] but drops `top` and `bottom` source rows before resizing
    /// (e.g. 8 and 8 for the 224 visible rows of an NTSC television).
    pub fn cropped(width: usize, height: usize, top: usize, bottom: usize) -> Self {
        let rows = SRC_H.saturating_sub(top + bottom).max(1);
        let mut y = Axis::new(rows, height);
        for i in &mut y.index {
            *i += top.min(SRC_H - 1) as u16;
        }
        Self {
            width,
            height,
            x: Axis::new(SRC_W, width),
            y,
            gray: warpzone_emu::palette::gray_lut(),
            gray_max: {
                let g = warpzone_emu::palette::gray_lut();
                (0..4096).map(|i| g[i >> 6].max(g[i & 63])).collect()
            },
            rgb: warpzone_emu::palette::NTSC_RGB,
            rows: Vec::new(),
            acc: Vec::new(),
            pooled: vec![0; SRC_W * 3],
        }
    }

    /// Output width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }
    /// Output height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Grayscale of `a` (max-pooled with `b` if given), area-resized into `out`
    /// (`width * height` bytes).
    pub fn gray(&mut self, a: &[u8], b: Option<&[u8]>, out: &mut [u8]) {
        debug_assert!(a.len() >= SRC_W * SRC_H && out.len() >= self.width * self.height);
        let w = self.width;
        let xt = self.x.taps;
        // Horizontal pass over every source row once, then the vertical pass.
        self.rows.resize(SRC_H * w, 0);
        for sy in 0..SRC_H {
            let base = sy * SRC_W;
            let ra = &a[base..base + SRC_W];
            match b {
                Some(b) => {
                    let rb = &b[base..base + SRC_W];
                    for (p, (&ia, &ib)) in self.pooled.iter_mut().zip(ra.iter().zip(rb)) {
                        *p = self.gray_max[(((ia & 63) as usize) << 6) | (ib & 63) as usize];
                    }
                }
                None => {
                    for (p, &ia) in self.pooled.iter_mut().zip(ra) {
                        *p = self.gray[(ia & 63) as usize];
                    }
                }
            }
            let pooled = &self.pooled[..SRC_W];
            let row = &mut self.rows[sy * w..(sy + 1) * w];
            for ((r, idx), wt) in row
                .iter_mut()
                .zip(self.x.index.chunks_exact(xt))
                .zip(self.x.weight.chunks_exact(xt))
            {
                let mut acc = 0u32;
                for (&j, &wx) in idx.iter().zip(wt) {
                    acc += pooled[j as usize & (SRC_W - 1)] as u32 * wx;
                }
                *r = acc;
            }
        }
        let yt = self.y.taps;
        for (oy, dst) in out.chunks_exact_mut(w).take(self.height).enumerate() {
            self.acc.clear();
            self.acc.resize(w, 0);
            let idx = &self.y.index[oy * yt..(oy + 1) * yt];
            let wt = &self.y.weight[oy * yt..(oy + 1) * yt];
            for (&sy, &wy) in idx.iter().zip(wt) {
                let src = &self.rows[sy as usize * w..(sy as usize + 1) * w];
                for (acc, &v) in self.acc.iter_mut().zip(src) {
                    *acc += v as u64 * wy as u64;
                }
            }
            for (d, &v) in dst.iter_mut().zip(&self.acc) {
                *d = ((v + (1 << 31)) >> 32).min(255) as u8;
            }
        }
    }

    /// RGB (channel-planar, 3 x height x width) of `a`, max-pooled per channel with `b`.
    pub fn rgb_planar(&mut self, a: &[u8], b: Option<&[u8]>, out: &mut [u8]) {
        let plane = self.width * self.height;
        debug_assert!(out.len() >= 3 * plane);
        for c in 0..3 {
            let mut acc = vec![0u64; self.width];
            for oy in 0..self.height {
                acc.iter_mut().for_each(|v| *v = 0);
                for (sy, wy) in self.y.taps(oy) {
                    let base = sy as usize * SRC_W;
                    for sx in 0..SRC_W {
                        let va = self.rgb[(a[base + sx] & 63) as usize][c];
                        let v = match b {
                            Some(b) => va.max(self.rgb[(b[base + sx] & 63) as usize][c]),
                            None => va,
                        };
                        self.pooled[sx] = v;
                    }
                    for (ox, acc) in acc.iter_mut().enumerate() {
                        let s: u32 = self
                            .x
                            .taps(ox)
                            .map(|(sx, wx)| self.pooled[sx as usize] as u32 * wx)
                            .sum();
                        *acc += s as u64 * wy as u64;
                    }
                }
                let dst = &mut out[c * plane + oy * self.width..c * plane + (oy + 1) * self.width];
                for (d, &v) in dst.iter_mut().zip(&acc) {
                    *d = ((v + (1 << 31)) >> 32).min(255) as u8;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axis_weights_sum_to_one_and_cover_source() {
        for (src, dst) in [(256, 84), (240, 84), (240, 96), (256, 256), (240, 13)] {
            let a = Axis::new(src, dst);
            let mut seen = vec![false; src];
            for i in 0..dst {
                let s: u32 = a.taps(i).map(|t| t.1).sum();
                assert_eq!(s, 65536, "{src}->{dst} output {i}");
                for t in a.taps(i).filter(|t| t.1 > 0) {
                    seen[t.0 as usize] = true;
                }
            }
            assert!(seen.iter().all(|&s| s), "{src}->{dst} skips source pixels");
        }
    }

    #[test]
    fn flat_frame_stays_flat_and_max_pool_takes_brighter() {
        let mut p = Preprocessor::new(84, 84);
        let lut = warpzone_emu::palette::gray_lut();
        let a = vec![0x22u8; SRC_W * SRC_H];
        let mut out = vec![0u8; 84 * 84];
        p.gray(&a, None, &mut out);
        assert!(out.iter().all(|&v| v == lut[0x22]));
        let b = vec![0x30u8; SRC_W * SRC_H];
        p.gray(&a, Some(&b), &mut out);
        let hi = lut[0x22].max(lut[0x30]);
        assert!(out.iter().all(|&v| v == hi));
    }

    #[test]
    fn a_crop_drops_the_rows_it_names() {
        // Rows 0..8 and 232..240 are white, the rest black: cropped, only black is left.
        let lut = warpzone_emu::palette::gray_lut();
        let (black, white) = (0x0Fu8, 0x30u8);
        let a: Vec<u8> = (0..SRC_W * SRC_H)
            .map(|i| {
                let y = i / SRC_W;
                if !(8..232).contains(&y) { white } else { black }
            })
            .collect();
        let mut out = vec![0u8; 96 * 84];
        Preprocessor::cropped(96, 84, 8, 8).gray(&a, None, &mut out);
        assert!(
            out.iter().all(|&v| v == lut[black as usize]),
            "{:?}",
            &out[..8]
        );
        Preprocessor::new(96, 84).gray(&a, None, &mut out);
        assert!(out[..96].iter().all(|&v| v > lut[black as usize]));
    }

    #[test]
    fn area_average_of_a_stripe() {
        // A 2:1 shrink of alternating columns averages them exactly.
        let mut p = Preprocessor::new(128, 120);
        let lut = warpzone_emu::palette::gray_lut();
        let (c0, c1) = (0x0Fu8, 0x30u8);
        let a: Vec<u8> = (0..SRC_W * SRC_H)
            .map(|i| if i % 2 == 0 { c0 } else { c1 })
            .collect();
        let mut out = vec![0u8; 128 * 120];
        p.gray(&a, None, &mut out);
        let want = ((lut[c0 as usize] as u32 + lut[c1 as usize] as u32) as f64 / 2.0).round() as u8;
        assert!(
            out.iter().all(|&v| v.abs_diff(want) <= 1),
            "{} vs {want}",
            out[0]
        );
    }
}
