//! Frame storage: each frame an actor sends is kept once, lz4-compressed, under a u64 frame id,
//! with a reference count of the items (and open streams) that use it. Stacked observations
//! are lists of frame ids, rebuilt into pixels only at sample time (on the client).

use bytes::Bytes;

use crate::ids::IdMap;

/// Bookkeeping bytes charged per stored frame on top of its compressed data (hash-map entry
/// and `Bytes` header), so the byte budget tracks real memory rather than payload alone.
pub const FRAME_OVERHEAD_BYTES: usize = 64;

/// Why a compressed frame is unusable.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum FrameError {
    /// The bytes are not an lz4 block that decompresses within `expected` bytes.
    #[error(
        "frame is not a valid lz4 block of {expected} bytes: {reason}; compress each uint8 HxW frame with lz4 block compression"
    )]
    Corrupt {
        /// Frame size, height x width bytes.
        expected: usize,
        /// lz4's error.
        reason: String,
    },
    /// The block decompresses, but not to height x width bytes.
    #[error(
        "frame decompresses to {got} bytes but height x width is {expected}; send frames of the configured size"
    )]
    WrongSize {
        /// Frame size, height x width bytes.
        expected: usize,
        /// Bytes the block decompresses to.
        got: usize,
    },
}

/// Compresses one raw frame as an lz4 block without a size prefix (the size is H x W), with
/// lz4_flex's general-purpose encoder. Frames from actors go through [`compress_image`].
pub fn compress(frame: &[u8]) -> Bytes {
    Bytes::from(lz4_flex::block::compress(frame))
}

/// lz4 block rules every decoder relies on: a match starts at least 12 bytes before the end
/// and the last 5 bytes are literals.
const MF_LIMIT: usize = 12;
const LAST_LITERALS: usize = 5;
const HASH_BITS: u32 = 11;

/// Compresses one raw `width`-wide uint8 image as a standard lz4 block (any lz4 decoder reads
/// it), trying the row above before a hash of the next 4 bytes as lz4 does (the hash also
/// finds runs: the byte before was hashed).
///
/// Why not lz4_flex's encoder: on game frames it finds the row above for a fifth of its
/// matches and covers the rest with short-offset matches that overlap their own output, so
/// decoding copies in small pieces. On recorded 1-1 frames this gives a block as small (1,328
/// vs 1,382 bytes) that decodes in 0.9 µs instead of 1.4 µs and encodes in 4.7 µs instead of
/// 3.2 µs; sampling decodes each frame about 7 times per transition, where it is compressed
/// once, and `warpzone bench replay` samples more with it.
pub fn compress_image(frame: &[u8], width: usize) -> Bytes {
    let n = frame.len();
    let mut out = Vec::with_capacity(n / 4 + 16);
    let mut anchor = 0usize;
    if n > MF_LIMIT {
        let width = if width < 65_536 { width } else { 0 };
        let match_end = n - LAST_LITERALS;
        let start_limit = n - MF_LIMIT;
        let mut table = [0u32; 1 << HASH_BITS];
        let mut p = 0usize;
        while p < start_limit {
            // Each candidate is first checked on 4 bytes, so the literal stretches between
            // matches cost a few compares per byte.
            let v = read4(frame, p);
            let (mut len, mut off) = (0usize, 0usize);
            if width > 0 && p >= width && read4(frame, p - width) == v {
                len = common_prefix(frame, p - width, p, match_end);
                off = width;
            }
            let h = (v.wrapping_mul(2_654_435_761) >> (32 - HASH_BITS)) as usize;
            let c = table[h] as usize;
            table[h] = p as u32;
            if len < 8 && c < p && p - c < 65_536 && read4(frame, c) == v {
                let l = common_prefix(frame, c, p, match_end);
                if l > len {
                    (len, off) = (l, p - c);
                }
            }
            if len >= 4 {
                emit_sequence(&mut out, &frame[anchor..p], Some((off, len)));
                p += len;
                anchor = p;
            } else {
                // Long literal stretches (noise) are probed ever more sparsely, as lz4 does.
                p += 1 + ((p - anchor) >> 6);
            }
        }
    }
    emit_sequence(&mut out, &frame[anchor..], None);
    Bytes::from(out)
}

#[inline(always)]
fn read4(f: &[u8], i: usize) -> u32 {
    let mut b = [0u8; 4];
    b.copy_from_slice(&f[i..i + 4]);
    u32::from_le_bytes(b)
}

#[inline(always)]
fn read8(f: &[u8], i: usize) -> u64 {
    let mut b = [0u8; 8];
    b.copy_from_slice(&f[i..i + 8]);
    u64::from_le_bytes(b)
}

/// How far `f[a..]` repeats at `f[b..]` (`a < b`), stopping at `end`.
#[inline(always)]
fn common_prefix(f: &[u8], a: usize, b: usize, end: usize) -> usize {
    let mut l = 0;
    while b + l + 8 <= end {
        let x = read8(f, a + l) ^ read8(f, b + l);
        if x != 0 {
            return l + (x.trailing_zeros() / 8) as usize;
        }
        l += 8;
    }
    while b + l < end && f[a + l] == f[b + l] {
        l += 1;
    }
    l
}

/// Appends one lz4 sequence: literals, then a match of (offset, length >= 4) unless it is
/// the block's last.
fn emit_sequence(out: &mut Vec<u8>, literals: &[u8], m: Option<(usize, usize)>) {
    let ext = |out: &mut Vec<u8>, mut r: usize| {
        while r >= 255 {
            out.push(255);
            r -= 255;
        }
        out.push(r as u8);
    };
    let ll = literals.len();
    let ml = m.map_or(0, |(_, len)| len - 4);
    out.push(((ll.min(15) as u8) << 4) | ml.min(15) as u8);
    if ll >= 15 {
        ext(out, ll - 15);
    }
    out.extend_from_slice(literals);
    if let Some((offset, _)) = m {
        out.extend_from_slice(&(offset as u16).to_le_bytes());
        if ml >= 15 {
            ext(out, ml - 15);
        }
    }
}

/// Checks that `src` is a well-formed lz4 block that decompresses to exactly `expected` bytes,
/// by walking its sequences without writing any output (several times cheaper than
/// decompressing, which matters when every inserted frame is checked).
pub fn validate(src: &[u8], expected: usize) -> Result<(), FrameError> {
    let corrupt = |reason: &str| FrameError::Corrupt {
        expected,
        reason: reason.to_string(),
    };
    let mut i = 0usize;
    let mut out = 0usize;
    // Reads the 255-continued extension of a 4-bit length.
    let ext = |i: &mut usize, mut len: usize| -> Result<usize, FrameError> {
        loop {
            let b = *src
                .get(*i)
                .ok_or_else(|| corrupt("a length runs past the end"))?;
            *i += 1;
            len = len
                .checked_add(b as usize)
                .ok_or_else(|| corrupt("a length overflows"))?;
            if b != 255 {
                return Ok(len);
            }
        }
    };
    loop {
        let token = *src
            .get(i)
            .ok_or_else(|| corrupt("the block ends without a final literal run"))?;
        i += 1;
        let mut lit = (token >> 4) as usize;
        if lit == 15 {
            lit = ext(&mut i, lit)?;
        }
        i = i
            .checked_add(lit)
            .filter(|&e| e <= src.len())
            .ok_or_else(|| corrupt("literals run past the end"))?;
        out = out
            .checked_add(lit)
            .ok_or_else(|| corrupt("output size overflows"))?;
        if out > expected {
            return Err(FrameError::WrongSize { expected, got: out });
        }
        if i == src.len() {
            break;
        }
        let off = src
            .get(i..i + 2)
            .ok_or_else(|| corrupt("a match offset runs past the end"))?;
        let offset = u16::from_le_bytes([off[0], off[1]]) as usize;
        i += 2;
        if offset == 0 || offset > out {
            return Err(corrupt("a match refers before the start of the frame"));
        }
        let mut mlen = (token & 15) as usize;
        if mlen == 15 {
            mlen = ext(&mut i, mlen)?;
        }
        out = out
            .checked_add(mlen + 4)
            .ok_or_else(|| corrupt("output size overflows"))?;
        if out > expected {
            return Err(FrameError::WrongSize { expected, got: out });
        }
    }
    if out == expected {
        Ok(())
    } else {
        Err(FrameError::WrongSize { expected, got: out })
    }
}

/// Decompresses into `out`, which must be exactly the frame's raw size. Never panics, whatever
/// `src` holds.
///
/// Our own block decoder rather than lz4_flex's: game frames are mostly long runs (sky, rows
/// repeating the row above), which lz4 encodes as matches overlapping their own output, and
/// lz4_flex copies those a byte at a time. Here a match of offset 1 is a fill and any other
/// overlapping match is copied in doubling spans, so runs decode at memcpy speed.
///
/// It parses sequences the way [`validate`] does, written out again on purpose: sharing one
/// parser through a callback measured 11% fewer samples/s in `warpzone bench replay`
/// (35.7-36.3k vs 31.6-32.2k), and this loop is the sampling hot path.
pub fn decompress_into(src: &[u8], out: &mut [u8]) -> Result<(), FrameError> {
    let expected = out.len();
    let corrupt = |reason: &str| FrameError::Corrupt {
        expected,
        reason: reason.to_string(),
    };
    // Reads the 255-continued extension of a 4-bit length.
    let ext = |i: &mut usize, mut len: usize| -> Result<usize, FrameError> {
        loop {
            let b = *src
                .get(*i)
                .ok_or_else(|| corrupt("a length runs past the end"))?;
            *i += 1;
            len = len
                .checked_add(b as usize)
                .ok_or_else(|| corrupt("a length overflows"))?;
            if b != 255 {
                return Ok(len);
            }
        }
    };
    let mut i = 0usize;
    let mut o = 0usize;
    loop {
        let token = *src
            .get(i)
            .ok_or_else(|| corrupt("the block ends without a final literal run"))?;
        i += 1;
        let mut lit = (token >> 4) as usize;
        if lit == 15 {
            lit = ext(&mut i, lit)?;
        }
        let lit_end = i
            .checked_add(lit)
            .filter(|&e| e <= src.len())
            .ok_or_else(|| corrupt("literals run past the end"))?;
        let out_end = o + lit;
        if out_end > expected {
            return Err(FrameError::WrongSize {
                expected,
                got: out_end,
            });
        }
        if lit <= WILD && i + WILD <= src.len() && o + WILD <= expected {
            // Most literal runs are short: one fixed-size copy instead of a memcpy call. The
            // bytes past the run are overwritten by what follows.
            out[o..o + WILD].copy_from_slice(&src[i..i + WILD]);
        } else {
            out[o..out_end].copy_from_slice(&src[i..lit_end]);
        }
        i = lit_end;
        o = out_end;
        if i == src.len() {
            break;
        }
        let off = src
            .get(i..i + 2)
            .ok_or_else(|| corrupt("a match offset runs past the end"))?;
        let offset = u16::from_le_bytes([off[0], off[1]]) as usize;
        i += 2;
        if offset == 0 || offset > o {
            return Err(corrupt("a match refers before the start of the frame"));
        }
        let mut mlen = (token & 15) as usize;
        if mlen == 15 {
            mlen = ext(&mut i, mlen)?;
        }
        let mlen = mlen + 4;
        let end = o
            .checked_add(mlen)
            .ok_or_else(|| corrupt("output size overflows"))?;
        if end > expected {
            return Err(FrameError::WrongSize { expected, got: end });
        }
        copy_match(out, o, offset, mlen);
        o = end;
    }
    if o == expected {
        Ok(())
    } else {
        Err(FrameError::WrongSize { expected, got: o })
    }
}

/// Length of the fixed-size copies of short literal runs and matches.
const WILD: usize = 16;

/// Writes `len` bytes at `pos` repeating the `offset` bytes before it (an lz4 match); the
/// caller checked `0 < offset <= pos` and `pos + len <= out.len()`.
#[inline]
fn copy_match(out: &mut [u8], pos: usize, offset: usize, len: usize) {
    let src = pos - offset;
    if len <= WILD && offset >= WILD / 2 && pos + WILD <= out.len() {
        // Short matches dominate textured areas: two fixed-size copies, the second reading
        // what the first wrote when the offset is under 16. The bytes past the match are
        // overwritten by what follows.
        out.copy_within(src..src + WILD / 2, pos);
        out.copy_within(src + WILD / 2..src + WILD, pos + WILD / 2);
    } else if offset >= len {
        out.copy_within(src..src + len, pos);
    } else if offset == 1 {
        let b = out[src];
        out[pos..pos + len].fill(b);
    } else {
        // Copied spans stay whole periods of the pattern, so each copy may double the last.
        out.copy_within(src..pos, pos);
        let mut done = offset;
        while done < len {
            let n = done.min(len - done);
            out.copy_within(pos..pos + n, pos + done);
            done += n;
        }
    }
}

#[derive(Debug)]
struct Slot {
    data: Bytes,
    refs: u32,
}

/// Reference-counted compressed frames keyed by u64 ids, shared by items and open streams.
#[derive(Debug, Default)]
pub struct FrameStore {
    slots: IdMap<Slot>,
    next_id: u64,
    bytes: usize,
}

impl FrameStore {
    /// Stores a compressed frame with one reference held by the caller; returns its id.
    pub fn push(&mut self, data: Bytes) -> u64 {
        let id = self.next_id;
        self.next_id += 1;
        self.bytes += data.len() + FRAME_OVERHEAD_BYTES;
        self.slots.insert(id, Slot { data, refs: 1 });
        id
    }

    /// Stores a frame under a known id (checkpoint restore), with no references yet.
    pub fn insert_with_id(&mut self, id: u64, data: Bytes) {
        self.bytes += data.len() + FRAME_OVERHEAD_BYTES;
        if let Some(old) = self.slots.insert(id, Slot { data, refs: 0 }) {
            self.bytes -= old.data.len() + FRAME_OVERHEAD_BYTES;
        }
        self.next_id = self.next_id.max(id + 1);
    }

    /// Adds one reference to frame `id` (no-op for an unknown id).
    pub fn retain(&mut self, id: u64) {
        if let Some(s) = self.slots.get_mut(&id) {
            s.refs += 1;
        }
    }

    /// Drops one reference; the frame is freed when none remain.
    pub fn release(&mut self, id: u64) {
        if let Some(s) = self.slots.get_mut(&id) {
            s.refs = s.refs.saturating_sub(1);
            if s.refs == 0 {
                let len = s.data.len();
                self.slots.remove(&id);
                self.bytes -= len + FRAME_OVERHEAD_BYTES;
            }
        }
    }

    /// Frees frames nobody references (after a restore that skipped some items).
    pub fn drop_unreferenced(&mut self) {
        let mut freed = 0;
        self.slots.retain(|_, s| {
            if s.refs == 0 {
                freed += s.data.len() + FRAME_OVERHEAD_BYTES;
                false
            } else {
                true
            }
        });
        self.bytes -= freed;
    }

    /// The compressed frame `id`, if stored.
    pub fn get(&self, id: u64) -> Option<&Bytes> {
        self.slots.get(&id).map(|s| &s.data)
    }

    /// Whether frame `id` is stored.
    pub fn contains(&self, id: u64) -> bool {
        self.slots.contains_key(&id)
    }

    /// Number of frames stored.
    pub fn len(&self) -> usize {
        self.slots.len()
    }

    /// Whether no frame is stored.
    pub fn is_empty(&self) -> bool {
        self.slots.is_empty()
    }

    /// Compressed bytes plus per-frame bookkeeping.
    pub fn bytes(&self) -> usize {
        self.bytes
    }

    /// The id the next pushed frame gets; every id issued so far is below it.
    pub fn next_id(&self) -> u64 {
        self.next_id
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refcounts_free_frames() {
        let mut s = FrameStore::default();
        let id = s.push(compress(&[7u8; 100]));
        s.retain(id);
        let b = s.bytes();
        assert!(b > FRAME_OVERHEAD_BYTES);
        s.release(id);
        assert!(s.contains(id));
        s.release(id);
        assert!(!s.contains(id));
        assert_eq!(s.bytes(), 0);
    }

    #[test]
    fn decompress_checks_size_and_garbage() {
        let c = compress(&[1u8; 50]);
        let mut out = vec![0u8; 50];
        decompress_into(&c, &mut out).unwrap();
        assert_eq!(out, vec![1u8; 50]);
        let mut small = vec![0u8; 40];
        assert!(decompress_into(&c, &mut small).is_err());
        let mut big = vec![0u8; 60];
        assert!(matches!(
            decompress_into(&c, &mut big),
            Err(FrameError::WrongSize { .. })
        ));
        assert!(decompress_into(&[0xff, 0xff, 0xff], &mut out).is_err());
    }

    #[test]
    fn decoder_matches_lz4_flex_on_runs_patterns_and_noise() {
        let mut rng = warpzone_common::rng::Rng::new(5);
        let mut inputs: Vec<Vec<u8>> = vec![
            vec![],
            vec![7],
            vec![146; 7056],
            (0..7056u32).map(|i| (i % 3) as u8).collect(),
            (0..7056u32).map(|i| (i % 84 / 10) as u8).collect(),
            (0..5000).map(|_| rng.below(256) as u8).collect(),
            crate::bench::synthetic_frame(84, 84, 1234, 40),
        ];
        for period in 1..40usize {
            let mut v: Vec<u8> = (0..period).map(|_| rng.below(256) as u8).collect();
            let n = 100 + rng.below(900);
            while v.len() < n {
                v.push(v[v.len() - period]);
            }
            inputs.push(v);
        }
        // Images of several widths and noise levels, for the image encoder's row matches.
        for (w, h) in [(84usize, 84usize), (7, 30), (1, 50), (300, 3)] {
            for noise in [0u32, 3, 50, 256] {
                let mut img = vec![0u8; w * h];
                for r in 0..h {
                    for c in 0..w {
                        let base = if (r / 5 + c / 9) % 2 == 0 { 146 } else { 40 };
                        img[r * w + c] = if noise > 0 && rng.below(noise as usize) == 0 {
                            rng.below(256) as u8
                        } else {
                            base
                        };
                    }
                }
                inputs.push(img);
            }
        }
        for raw in inputs {
            for c in [
                compress(&raw),
                compress_image(&raw, 84),
                compress_image(&raw, 7),
                compress_image(&raw, 0),
                compress_image(&raw, 1),
            ] {
                let mut ours = vec![0xAAu8; raw.len()];
                decompress_into(&c, &mut ours).unwrap();
                assert_eq!(ours, raw);
                let theirs = lz4_flex::block::decompress(&c, raw.len()).unwrap();
                assert_eq!(theirs, raw);
                validate(&c, raw.len()).unwrap();
            }
        }
    }

    #[test]
    fn decoder_refuses_every_truncation_and_survives_corruption() {
        let frame = crate::bench::synthetic_frame(84, 84, 99, 50);
        let c = compress(&frame);
        let mut out = vec![0u8; frame.len()];
        for cut in 0..c.len() {
            assert!(decompress_into(&c[..cut], &mut out).is_err(), "cut {cut}");
        }
        let mut rng = warpzone_common::rng::Rng::new(11);
        for _ in 0..2000 {
            let mut bad = c.to_vec();
            for _ in 0..1 + rng.below(4) {
                let at = rng.below(bad.len());
                bad[at] = rng.below(256) as u8;
            }
            // Whatever it returns, it must not panic, and it must agree with validation.
            let d = decompress_into(&bad, &mut out).is_ok();
            assert_eq!(validate(&bad, frame.len()).is_ok(), d);
        }
    }

    #[test]
    fn validate_agrees_with_decompression() {
        let frame: Vec<u8> = (0..7056u32)
            .map(|i| if i % 84 < 40 { 146 } else { (i * 7 % 13) as u8 })
            .collect();
        let c = compress(&frame);
        validate(&c, frame.len()).unwrap();
        assert!(matches!(
            validate(&c, frame.len() + 1),
            Err(FrameError::WrongSize { .. })
        ));
        assert!(validate(&c, frame.len() - 1).is_err());
        assert!(validate(&c[..c.len() - 1], frame.len()).is_err());
        assert!(validate(&[], 0).is_err());
        validate(&compress(&[]), 0).unwrap();
        let mut out = vec![0u8; frame.len()];
        for cut in [1, 2, 5, c.len() / 2] {
            let mut bad = c.to_vec();
            bad[cut] ^= 0x5a;
            let v = validate(&bad, frame.len()).is_ok();
            let d = decompress_into(&bad, &mut out).is_ok();
            assert!(
                !v || d,
                "validate accepted what decompression refuses at {cut}"
            );
        }
    }
}
