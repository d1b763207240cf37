//! Pattern-table rows as pixels: the decoding of a tile row's two bit planes that the PPU's
//! background and the boards' decoded CHR caches share.

/// `SPREAD[b]` has byte i = bit (7 - i) of b: a pattern byte as eight 0/1 pixels.
static SPREAD: [u64; 256] = {
    let mut t = [0u64; 256];
    let mut b = 0;
    while b < 256 {
        let mut i = 0;
        while i < 8 {
            if b & (0x80 >> i) != 0 {
                t[b] |= 1 << (8 * i);
            }
            i += 1;
        }
        b += 1;
    }
    t
};

/// The eight pixels of a pattern row from its low and high planes: one byte per pixel,
/// colour 0..=3, the leftmost pixel in the lowest byte.
#[inline(always)]
pub(crate) fn pixels(lo: u8, hi: u8) -> u64 {
    SPREAD[lo as usize] | (SPREAD[hi as usize] << 1)
}

#[cfg(test)]
mod tests {
    #[test]
    fn pixels_are_the_two_planes_bit_by_bit() {
        for (lo, hi) in [
            (0u8, 0u8),
            (0xFF, 0),
            (0, 0xFF),
            (0b1010_0001, 0b0110_0011),
            (0xFF, 0xFF),
        ] {
            let got = super::pixels(lo, hi).to_le_bytes();
            for (x, &p) in got.iter().enumerate() {
                let bit = 7 - x;
                assert_eq!(
                    p,
                    ((lo >> bit) & 1) | (((hi >> bit) & 1) << 1),
                    "{lo:#x} {hi:#x} pixel {x}"
                );
            }
        }
    }
}
