//! The per-pixel mix of a line's background and sprite pixels into final colours, the
//! PPU's innermost loop. Owns the scalar rule and, on x86_64 with SSSE3, the same rule 16
//! pixels at a time (two 16-entry table lookups per 16 pixels with `pshufb`); the two are
//! compared on random lines in the tests below.

/// A pixel's final colour from its background pixel `b` (`palette << 2 | colour`) and
/// sprite pixel `s` (`palette << 2 | colour | 0x20 if behind the background`, 0 when none):
/// an opaque sprite pixel shows unless it is behind an opaque background pixel.
#[inline(always)]
pub(super) fn pixel(b: u8, s: u8, bgc: &[u8; 16], spc: &[u8; 16]) -> u8 {
    let b = b & 15;
    if s & 3 != 0 && (b & 3 == 0 || s & 0x20 == 0) {
        spc[(s & 15) as usize]
    } else {
        bgc[b as usize]
    }
}

/// Writes `out[i]` for each i from `bg[i]` and, when sprites show, `spr[i]` (all the same
/// length), with the colour tables `bgc` (16 background cells) and `spc` (16 sprite cells).
pub(super) fn mix(out: &mut [u8], bg: &[u8], spr: Option<&[u8]>, bgc: &[u8; 16], spc: &[u8; 16]) {
    // The SSSE3 loop does the leading multiple of 16 pixels where the CPU has it.
    #[cfg(target_arch = "x86_64")]
    let done = if std::is_x86_feature_detected!("ssse3") {
        // SAFETY: SSSE3 was detected just above.
        unsafe { ssse3::mix(out, bg, spr, bgc, spc) }
    } else {
        0
    };
    #[cfg(not(target_arch = "x86_64"))]
    let done = 0;
    let (out, bg) = (&mut out[done..], &bg[done..]);
    match spr {
        None => {
            for (o, &b) in out.iter_mut().zip(bg) {
                *o = bgc[(b & 15) as usize];
            }
        }
        Some(spr) => {
            for ((o, &b), &s) in out.iter_mut().zip(bg).zip(&spr[done..]) {
                *o = pixel(b, s, bgc, spc);
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod ssse3 {
    use std::arch::x86_64::{
        __m128i, _mm_and_si128, _mm_andnot_si128, _mm_cmpeq_epi8, _mm_loadu_si128, _mm_or_si128,
        _mm_set1_epi8, _mm_setzero_si128, _mm_shuffle_epi8, _mm_storeu_si128,
    };

    /// Mixes the leading multiple of 16 pixels; returns how many it did.
    #[target_feature(enable = "ssse3")]
    pub(super) fn mix(
        out: &mut [u8],
        bg: &[u8],
        spr: Option<&[u8]>,
        bgc: &[u8; 16],
        spc: &[u8; 16],
    ) -> usize {
        let n = out
            .len()
            .min(bg.len())
            .min(spr.map_or(usize::MAX, <[u8]>::len))
            / 16
            * 16;
        let load = |s: &[u8], i: usize| {
            let c: &[u8; 16] = s[i..i + 16].try_into().expect("16 bytes");
            // SAFETY: `c` is 16 readable bytes; the load has no alignment requirement.
            unsafe { _mm_loadu_si128(c.as_ptr().cast::<__m128i>()) }
        };
        let bg_lut = load(bgc, 0);
        let spr_lut = load(spc, 0);
        let (low4, low2, behind, zero) = (
            _mm_set1_epi8(15),
            _mm_set1_epi8(3),
            _mm_set1_epi8(0x20),
            _mm_setzero_si128(),
        );
        for i in (0..n).step_by(16) {
            let b = _mm_and_si128(load(bg, i), low4);
            let bc = _mm_shuffle_epi8(bg_lut, b);
            let px = match spr {
                None => bc,
                Some(spr) => {
                    let s = load(spr, i);
                    let sc = _mm_shuffle_epi8(spr_lut, _mm_and_si128(s, low4));
                    let s_clear = _mm_cmpeq_epi8(_mm_and_si128(s, low2), zero);
                    let b_clear = _mm_cmpeq_epi8(_mm_and_si128(b, low2), zero);
                    let in_front = _mm_cmpeq_epi8(_mm_and_si128(s, behind), zero);
                    let sprite = _mm_andnot_si128(s_clear, _mm_or_si128(b_clear, in_front));
                    _mm_or_si128(_mm_and_si128(sprite, sc), _mm_andnot_si128(sprite, bc))
                }
            };
            let o: &mut [u8; 16] = (&mut out[i..i + 16]).try_into().expect("16 bytes");
            // SAFETY: `o` is 16 writable bytes; the store has no alignment requirement.
            unsafe { _mm_storeu_si128(o.as_mut_ptr().cast::<__m128i>(), px) };
        }
        n
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn mix_matches_the_pixel_rule(
            len in 0usize..300,
            seed in any::<u64>(),
            with_sprites in any::<bool>(),
        ) {
            let mut x = seed | 1;
            let mut next = move || {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                x as u8
            };
            let bg: Vec<u8> = (0..len).map(|_| next()).collect();
            // Sprite pixels as the PPU makes them: 0 or palette, colour and the behind bit.
            let spr: Vec<u8> = (0..len).map(|_| next() & 0x2F).collect();
            let bgc: [u8; 16] = std::array::from_fn(|_| next() & 0x3F);
            let spc: [u8; 16] = std::array::from_fn(|_| next() & 0x3F);
            let spr = with_sprites.then_some(&spr[..]);
            let mut out = vec![0xFFu8; len];
            mix(&mut out, &bg, spr, &bgc, &spc);
            for i in 0..len {
                let want = match spr {
                    None => bgc[(bg[i] & 15) as usize],
                    Some(s) => pixel(bg[i], s[i], &bgc, &spc),
                };
                prop_assert_eq!(out[i], want, "pixel {}", i);
            }
        }
    }
}
