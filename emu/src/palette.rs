//! Colour output. Owns the 2C02 RGB palette and the fused converters that go straight
//! from the frame buffer of palette indices to what an agent consumes (RGB, or
//! grayscale area-downsampled like `cv2.cvtColor(RGB2GRAY)` + `cv2.resize(INTER_AREA)`).

/// The 2C02 palette the peer renders with, RGB: nes-py's table (the same in 8.2.1, under
/// gym-super-mario-bros 7.4, and 9.0, under 9.1), so observations equal the peer's byte for
/// byte (`tests/data/peer/*.frames`, checked in tests/env_parity.rs and the Python tests).
pub const NTSC_RGB: [[u8; 3]; 64] = {
    const HEX: [u32; 64] = [
        0x7C7C7C, 0x0000FC, 0x0000BC, 0x4428BC, 0x940084, 0xA80020, 0xA81000, 0x881400, //
        0x503000, 0x007800, 0x006800, 0x005800, 0x004058, 0x000000, 0x000000, 0x000000, //
        0xBCBCBC, 0x0078F8, 0x0058F8, 0x6844FC, 0xD800CC, 0xE40058, 0xF83800, 0xE45C10, //
        0xAC7C00, 0x00B800, 0x00A800, 0x00A844, 0x008888, 0x000000, 0x000000, 0x000000, //
        0xF8F8F8, 0x3CBCFC, 0x6888FC, 0x9878F8, 0xF878F8, 0xF85898, 0xF87858, 0xFCA044, //
        0xF8B800, 0xB8F818, 0x58D854, 0x58F898, 0x00E8D8, 0x787878, 0x000000, 0x000000, //
        0xFCFCFC, 0xA4E4FC, 0xB8B8F8, 0xD8B8F8, 0xF8B8F8, 0xF8A4C0, 0xF0D0B0, 0xFCE0A8, //
        0xF8D878, 0xD8F878, 0xB8F8B8, 0xB8F8D8, 0x00FCFC, 0xF8D8F8, 0x000000, 0x000000, //
    ];
    let mut out = [[0u8; 3]; 64];
    let mut i = 0;
    while i < 64 {
        out[i] = [(HEX[i] >> 16) as u8, (HEX[i] >> 8) as u8, HEX[i] as u8];
        i += 1;
    }
    out
};

/// Gray level of each palette index, computed as OpenCV does for 8-bit RGB2GRAY:
/// fixed point `(4899 R + 9617 G + 1868 B + 8192) >> 14` (0.299/0.587/0.114, rounded).
pub fn gray_lut() -> [u8; 64] {
    let mut lut = [0u8; 64];
    for (l, c) in lut.iter_mut().zip(NTSC_RGB.iter()) {
        let v = 4899 * c[0] as u32 + 9617 * c[1] as u32 + 1868 * c[2] as u32;
        *l = ((v + 8192) >> 14) as u8;
    }
    lut
}

/// Expands 256x240 palette indices into 240x256x3 RGB (row-major, HWC).
///
/// Panics if `indices` is shorter than 61,440 or `out` shorter than 184,320 bytes.
pub fn to_rgb(indices: &[u8], out: &mut [u8]) {
    let n = crate::ppu::WIDTH * crate::ppu::HEIGHT;
    for (px, o) in indices[..n].iter().zip(out[..n * 3].chunks_exact_mut(3)) {
        o.copy_from_slice(&NTSC_RGB[(px & 63) as usize]);
    }
}

/// Grayscale + area-averaging shrink of a 256x240 index frame into `out_w x out_h`
/// (row-major), with `cv2.INTER_AREA` semantics: every output pixel is the mean of the
/// source area it covers, partial pixels weighted by the covered fraction. The weights
/// are exact integers (overlaps measured in units of 1/out_w and 1/out_h source
/// pixels), so the result is the exactly rounded area mean.
///
/// Panics unless `1 <= out_w <= 256`, `1 <= out_h <= 240`, `indices.len() >= 61_440`
/// and `out.len() >= out_w * out_h`.
pub fn downsample_gray_area(indices: &[u8], out_w: usize, out_h: usize, out: &mut [u8]) {
    const W: usize = crate::ppu::WIDTH;
    const H: usize = crate::ppu::HEIGHT;
    assert!(
        (1..=W).contains(&out_w) && (1..=H).contains(&out_h),
        "downsample only shrinks"
    );
    assert!(
        indices.len() >= W * H && out.len() >= out_w * out_h,
        "buffer too small"
    );
    let lut = gray_lut();
    // Each source column overlaps at most two output columns (the shrink factor is at
    // least 1); weights are overlaps in units of 1/out_w source pixel, summing to 256
    // per output column. Same for rows with 1/out_h units summing to 240.
    let mut col = [(0u16, 0u32, 0u32); W];
    for (sx, c) in col.iter_mut().enumerate() {
        let (a, b) = (sx * out_w, (sx + 1) * out_w);
        let dx = a / W;
        let split = ((dx + 1) * W).min(b);
        *c = (dx as u16, (split - a) as u32, (b - split) as u32);
    }
    let denom = (W * H) as u32;
    let mut acc = [[0u32; W]; 2];
    let mut h = [0u32; W + 1];
    let mut cur = 0usize; // output row held in acc[0]
    for sy in 0..H {
        let row = &indices[sy * W..sy * W + W];
        h[..=out_w].fill(0);
        for (&px, &(dx, w1, w2)) in row.iter().zip(col.iter()) {
            let g = lut[(px & 63) as usize] as u32;
            let dx = dx as usize;
            h[dx] += w1 * g;
            h[dx + 1] += w2 * g;
        }
        let (a, b) = (sy * out_h, (sy + 1) * out_h);
        let dy = a / H;
        let split = ((dy + 1) * H).min(b);
        let (wy1, wy2) = ((split - a) as u32, (b - split) as u32);
        while cur < dy {
            let o = &mut out[cur * out_w..cur * out_w + out_w];
            for (o, &s) in o.iter_mut().zip(acc[0].iter()) {
                *o = ((s + denom / 2) / denom) as u8;
            }
            acc[0] = acc[1];
            acc[1] = [0; W];
            cur += 1;
        }
        for dx in 0..out_w {
            acc[0][dx] += wy1 * h[dx];
            acc[1][dx] += wy2 * h[dx];
        }
    }
    if cur < out_h {
        let o = &mut out[cur * out_w..cur * out_w + out_w];
        for (o, &s) in o.iter_mut().zip(acc[0].iter()) {
            *o = ((s + denom / 2) / denom) as u8;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gray_matches_cv2_formula_on_known_colours() {
        let g = gray_lut();
        assert_eq!(g[0x0F], 0);
        assert_eq!(g[0x30], 252); // (252,252,252)
        // Blue 0x22 = (104,136,252): 0.299*104+0.587*136+0.114*252 = 139.66
        assert_eq!(g[0x22], 140);
    }

    #[test]
    fn area_downsample_of_flat_and_integer_cases() {
        let lut = gray_lut();
        let flat = vec![0x22u8; 256 * 240];
        let mut out = vec![0u8; 84 * 84];
        downsample_gray_area(&flat, 84, 84, &mut out);
        assert!(out.iter().all(|&v| v == lut[0x22]));
        // Integer ratio 2x2: mean of four pixels.
        let mut img = vec![0x0Fu8; 256 * 240];
        img[0] = 0x30;
        img[1] = 0x30;
        let mut o2 = vec![0u8; 128 * 120];
        downsample_gray_area(&img, 128, 120, &mut o2);
        assert_eq!(o2[0], ((252u32 * 2 + 2) / 4) as u8);
        assert_eq!(o2[1], 0);
    }

    #[test]
    fn area_downsample_non_integer_matches_float_reference() {
        let lut = gray_lut();
        let mut s: u32 = 12345;
        let img: Vec<u8> = (0..256 * 240)
            .map(|_| {
                s = s.wrapping_mul(1_103_515_245).wrapping_add(12345);
                ((s >> 16) & 63) as u8
            })
            .collect();
        let mut out = vec![0u8; 84 * 84];
        downsample_gray_area(&img, 84, 84, &mut out);
        // Float reference: explicit box integration.
        let (sx, sy) = (256.0 / 84.0, 240.0 / 84.0);
        for dy in [0usize, 1, 41, 83] {
            for dx in [0usize, 2, 40, 83] {
                let (fx0, fx1, fy0, fy1) = (
                    dx as f64 * sx,
                    (dx + 1) as f64 * sx,
                    dy as f64 * sy,
                    (dy + 1) as f64 * sy,
                );
                let mut acc = 0.0;
                for y in fy0.floor() as usize..(fy1.ceil() as usize).min(240) {
                    let wy = (fy1.min(y as f64 + 1.0) - fy0.max(y as f64)).max(0.0);
                    for x in fx0.floor() as usize..(fx1.ceil() as usize).min(256) {
                        let wx = (fx1.min(x as f64 + 1.0) - fx0.max(x as f64)).max(0.0);
                        acc += wx * wy * lut[img[y * 256 + x] as usize] as f64;
                    }
                }
                let want = (acc / (sx * sy)).round() as i32;
                assert!(
                    (out[dy * 84 + dx] as i32 - want).abs() <= 1,
                    "({dx},{dy}) {} vs {want}",
                    out[dy * 84 + dx]
                );
            }
        }
    }

    #[test]
    fn rgb_expansion() {
        let mut idx = vec![0u8; 256 * 240];
        idx[1] = 0x22;
        let mut out = vec![0u8; 256 * 240 * 3];
        to_rgb(&idx, &mut out);
        assert_eq!(&out[0..3], &[0x7C, 0x7C, 0x7C]);
        assert_eq!(&out[3..6], &[0x68, 0x88, 0xFC]);
    }
}
