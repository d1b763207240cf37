//! The wire form of a sampled batch: deduplicated lz4 frames plus, per transition, the frame
//! indices of its obs and next-obs stacks. Decoding it rebuilds the learner's
//! [`SampledBatch`] (uint8 stacks), each distinct frame decompressed once.

use bytes::Bytes;
use warpzone_common::batch::{ObsShape, SampledBatch};
use warpzone_proto::v1;

use crate::frames::{self, FrameError};

/// Why a [`CompressedBatch`] from the server could not be decoded.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum BatchError {
    /// A per-transition field has the wrong number of entries.
    #[error(
        "batch has {got} entries in {field} but {want} were expected; the server sent a malformed batch"
    )]
    Length {
        /// Name of the offending field (`"obs_frames"`, `"actions"`, ...).
        field: &'static str,
        /// Entries the field has.
        got: usize,
        /// Entries expected: transitions, times `stack` for the frame-index fields.
        want: usize,
    },
    /// A stack refers to a frame index past the batch's frames.
    #[error(
        "batch refers to frame {index} but carries only {frames} frames; the server sent a malformed batch"
    )]
    FrameIndex {
        /// The frame index referred to.
        index: u32,
        /// Frames the batch carries.
        frames: usize,
    },
    /// `frame_ends` decrease somewhere or point past the end of `frame_data`.
    #[error(
        "batch frame ends are not increasing within its {len} bytes of frame data; the server sent a malformed batch"
    )]
    FrameEnds {
        /// Length of `frame_data`, in bytes.
        len: usize,
    },
    /// A frame does not decompress to one H x W frame.
    #[error("batch frame {index}: {source}")]
    Frame {
        /// Index of the frame in the batch's distinct frames.
        index: usize,
        /// What is wrong with the frame.
        source: FrameError,
    },
    /// A decoding thread panicked (a bug).
    #[error("a batch decoder thread panicked; this is a bug in warpzone-replay")]
    DecoderPanicked,
    /// The obs shape has a zero dimension, more than 64 frames per stack, or frames above
    /// 2^24 bytes.
    #[error("batch obs shape {stack}x{height}x{width} is empty or too large")]
    Shape {
        /// Frames per stack.
        stack: u32,
        /// Frame height, in pixels.
        height: u32,
        /// Frame width, in pixels.
        width: u32,
    },
}

/// A sampled batch on the wire: each distinct frame lz4-compressed once, stacks as frame
/// indices. Row-major like [`SampledBatch`]: transition `i`'s stack is
/// `obs_frames[i * stack..(i + 1) * stack]`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CompressedBatch {
    /// Shape of each stacked observation; `None` only in a `Default` (empty) batch.
    pub shape: Option<ObsShape>,
    /// Replay item keys, for priority updates.
    pub keys: Vec<u64>,
    /// The distinct lz4 frames, back to back; frame `i` ends at `frame_ends[i]`.
    pub frame_data: Bytes,
    /// End offset in `frame_data` of each distinct frame, in bytes; non-decreasing.
    pub frame_ends: Vec<u32>,
    /// Frame indices of each transition's observation stack, `stack` per transition.
    pub obs_frames: Vec<u32>,
    /// Frame indices of each transition's bootstrap (next) observation stack, `stack` per
    /// transition.
    pub next_obs_frames: Vec<u32>,
    /// Action index taken at each transition's first step.
    pub actions: Vec<u32>,
    /// n-step discounted return of each transition.
    pub returns: Vec<f32>,
    /// gamma^k for bootstrapping from the next observation; 0 when the episode terminated.
    pub discounts: Vec<f32>,
    /// Importance-sampling weights, normalised so the largest is 1.
    pub weights: Vec<f32>,
    /// Policy version each transition was acted with.
    pub policy_versions: Vec<u64>,
}

impl CompressedBatch {
    /// Number of transitions.
    pub fn len(&self) -> usize {
        self.keys.len()
    }

    /// Whether the batch holds no transitions.
    pub fn is_empty(&self) -> bool {
        self.keys.is_empty()
    }

    /// Appends a frame to the packed frames; returns its index.
    pub fn push_frame(&mut self, data: &[u8], packed: &mut Vec<u8>) -> u32 {
        packed.extend_from_slice(data);
        self.frame_ends.push(packed.len() as u32);
        self.frame_ends.len() as u32 - 1
    }

    /// Frame `i` of the packed frames; the caller checked the ends (see `check_frame_ends`).
    fn frame(&self, i: usize) -> &[u8] {
        let start = if i == 0 {
            0
        } else {
            self.frame_ends[i - 1] as usize
        };
        &self.frame_data[start..self.frame_ends[i] as usize]
    }

    fn check_frame_ends(&self) -> Result<(), BatchError> {
        let mut prev = 0u32;
        for &end in &self.frame_ends {
            if end < prev || end as usize > self.frame_data.len() {
                return Err(BatchError::FrameEnds {
                    len: self.frame_data.len(),
                });
            }
            prev = end;
        }
        Ok(())
    }

    /// Converts into the protobuf message (an unset shape becomes 0x0x0).
    pub fn into_proto(self) -> v1::SampleResponse {
        let s = self.shape.unwrap_or(ObsShape {
            stack: 0,
            height: 0,
            width: 0,
        });
        v1::SampleResponse {
            stack: s.stack as u32,
            height: s.height as u32,
            width: s.width as u32,
            keys: self.keys,
            frame_data: self.frame_data,
            frame_ends: self.frame_ends,
            obs_frames: self.obs_frames,
            next_obs_frames: self.next_obs_frames,
            actions: self.actions,
            returns: self.returns,
            discounts: self.discounts,
            weights: self.weights,
            policy_versions: self.policy_versions,
        }
    }

    /// Takes the protobuf message as is; [`CompressedBatch::decode`] validates it.
    pub fn from_proto(p: v1::SampleResponse) -> Self {
        CompressedBatch {
            shape: Some(ObsShape {
                stack: p.stack as usize,
                height: p.height as usize,
                width: p.width as usize,
            }),
            keys: p.keys,
            frame_data: p.frame_data,
            frame_ends: p.frame_ends,
            obs_frames: p.obs_frames,
            next_obs_frames: p.next_obs_frames,
            actions: p.actions,
            returns: p.returns,
            discounts: p.discounts,
            weights: p.weights,
            policy_versions: p.policy_versions,
        }
    }

    /// Rebuilds uint8 stacks. Each distinct frame is decompressed once, straight into the first
    /// place it appears; its other appearances are copies of that place.
    pub fn decode(&self) -> Result<SampledBatch, BatchError> {
        self.decode_reusing(Vec::new(), Vec::new())
    }

    /// [`CompressedBatch::decode`] into the `obs` and `next_obs` buffers of an earlier batch.
    /// A batch of 256 4x84x84 stacks is 14 MB; fresh memory that size costs page faults and
    /// the kernel's zeroing of every page, as much CPU as the decompression itself, while
    /// reused buffers of the right length are overwritten in place without even a memset.
    pub fn decode_reusing(
        &self,
        mut obs: Vec<u8>,
        mut next_obs: Vec<u8>,
    ) -> Result<SampledBatch, BatchError> {
        let shape = self.shape.unwrap_or(ObsShape {
            stack: 0,
            height: 0,
            width: 0,
        });
        let fl = shape.frame_len();
        if shape.stack == 0 || fl == 0 || shape.stack > 64 || fl > (1 << 24) {
            return Err(BatchError::Shape {
                stack: shape.stack as u32,
                height: shape.height as u32,
                width: shape.width as u32,
            });
        }
        let n = self.keys.len();
        let want_idx = n * shape.stack;
        for (field, got, want) in [
            ("obs_frames", self.obs_frames.len(), want_idx),
            ("next_obs_frames", self.next_obs_frames.len(), want_idx),
            ("actions", self.actions.len(), n),
            ("returns", self.returns.len(), n),
            ("discounts", self.discounts.len(), n),
            ("weights", self.weights.len(), n),
            ("policy_versions", self.policy_versions.len(), n),
        ] {
            if got != want {
                return Err(BatchError::Length { field, got, want });
            }
        }
        self.check_frame_ends()?;
        for &index in self.obs_frames.iter().chain(&self.next_obs_frames) {
            if index as usize >= self.frame_ends.len() {
                return Err(BatchError::FrameIndex {
                    index,
                    frames: self.frame_ends.len(),
                });
            }
        }

        // Every byte is written below (each frame slot is decompressed, length checked, or
        // copied), so what an old buffer held never shows; only growth is zero-filled.
        obs.resize(want_idx * fl, 0);
        next_obs.resize(want_idx * fl, 0);
        // Decompression dominates; split large batches across two threads by transition
        // (each half decompresses the frames it uses, straight into its own rows).
        if n >= 64 {
            let half = n / 2;
            let (o1, o2) = obs.split_at_mut(half * shape.stack * fl);
            let (n1, n2) = next_obs.split_at_mut(half * shape.stack * fl);
            let (r1, r2) = std::thread::scope(|s| {
                let h = s.spawn(|| self.decode_rows(0, half, shape, o1, n1));
                let r2 = self.decode_rows(half, n, shape, o2, n2);
                (h.join(), r2)
            });
            r1.unwrap_or(Err(BatchError::DecoderPanicked))?;
            r2?;
        } else {
            self.decode_rows(0, n, shape, &mut obs, &mut next_obs)?;
        }
        Ok(SampledBatch {
            shape: Some(shape),
            keys: self.keys.clone(),
            obs,
            next_obs,
            actions: self.actions.clone(),
            returns: self.returns.clone(),
            discounts: self.discounts.clone(),
            weights: self.weights.clone(),
            policy_versions: self.policy_versions.clone(),
        })
    }
}

impl CompressedBatch {
    /// Fills the stacks of transitions `lo..hi` into `obs` / `next_obs` (their rows only).
    ///
    /// Transition by transition, each distinct frame is decompressed once into a small scratch
    /// ring that stays in L1, then streamed to every stack slot that shows it. Decompressing
    /// straight into a 14 MB batch made every output cache line a read-for-ownership miss
    /// (1.7x the time of decompressing into hot memory); the stacks are written once and only
    /// read by the learner later, so on x86_64 they are written with non-temporal stores.
    fn decode_rows(
        &self,
        lo: usize,
        hi: usize,
        shape: ObsShape,
        obs: &mut [u8],
        next_obs: &mut [u8],
    ) -> Result<(), BatchError> {
        let fl = shape.frame_len();
        let st = shape.stack;
        // Recently decompressed frames: a frame's stacks are next to each other, so a ring of
        // two stacks' worth catches every repeat within a transition and between neighbours.
        let ring_len = 2 * st;
        let mut ring = vec![0u8; ring_len * fl];
        let mut ring_ids = vec![u32::MAX; ring_len];
        let mut next_slot = 0usize;
        // Where each distinct frame was first written: (in next_obs?, offset), for repeats
        // that have left the ring.
        let mut first: Vec<Option<(bool, usize)>> = vec![None; self.frame_ends.len()];
        for t in lo..hi {
            for (is_next, idx) in [(false, &self.obs_frames), (true, &self.next_obs_frames)] {
                for k in 0..st {
                    let fi = idx[t * st + k];
                    let dst = ((t - lo) * st + k) * fl;
                    let r = match ring_ids.iter().position(|&id| id == fi) {
                        Some(r) => r,
                        None => {
                            let r = next_slot;
                            next_slot = (next_slot + 1) % ring_len;
                            let slot = &mut ring[r * fl..(r + 1) * fl];
                            match first[fi as usize] {
                                // Rare: a frame shared by transitions far apart in the batch.
                                Some((from_next, src)) => {
                                    let from = if from_next { &*next_obs } else { &*obs };
                                    slot.copy_from_slice(&from[src..src + fl]);
                                }
                                None => {
                                    frames::decompress_into(self.frame(fi as usize), slot)
                                        .map_err(|source| BatchError::Frame {
                                            index: fi as usize,
                                            source,
                                        })?;
                                    first[fi as usize] = Some((is_next, dst));
                                }
                            }
                            ring_ids[r] = fi;
                            r
                        }
                    };
                    let out = if is_next { &mut *next_obs } else { &mut *obs };
                    stream_copy(&mut out[dst..dst + fl], &ring[r * fl..(r + 1) * fl]);
                }
            }
        }
        stream_fence();
        Ok(())
    }
}

/// Copies `src` into `dst` (same length), bypassing the cache where the CPU can.
#[inline]
fn stream_copy(dst: &mut [u8], src: &[u8]) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{__m128i, _mm_loadu_si128, _mm_stream_si128};
        let n = dst.len().min(src.len());
        let head = dst.as_ptr().align_offset(16).min(n);
        dst[..head].copy_from_slice(&src[..head]);
        let body = (n - head) / 16;
        // SAFETY: every 16-byte access is within `dst[head..head + body * 16]` (aligned to 16
        // by `head`) and `src[head..head + body * 16]`; SSE2 is part of x86_64.
        unsafe {
            let d = dst.as_mut_ptr().add(head) as *mut __m128i;
            let s = src.as_ptr().add(head) as *const __m128i;
            for i in 0..body {
                _mm_stream_si128(d.add(i), _mm_loadu_si128(s.add(i)));
            }
        }
        let tail = head + body * 16;
        dst[tail..n].copy_from_slice(&src[tail..n]);
    }
    #[cfg(not(target_arch = "x86_64"))]
    dst.copy_from_slice(src);
}

/// Orders the non-temporal stores of [`stream_copy`] before the batch is handed on.
#[inline]
fn stream_fence() {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: sfence has no preconditions; SSE is part of x86_64.
    unsafe {
        std::arch::x86_64::_mm_sfence()
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decode_matches_a_naive_rebuild_whatever_frames_repeat() {
        // Frames reused within a transition, by neighbours, and far apart (out of the
        // decoder's ring), in batches above and below the two-thread split.
        let shape = ObsShape {
            stack: 4,
            height: 6,
            width: 7,
        };
        let fl = shape.frame_len();
        let mut rng = warpzone_common::rng::Rng::new(3);
        let raw: Vec<Vec<u8>> = (0..40)
            .map(|_| (0..fl).map(|_| rng.below(4) as u8 * 60).collect())
            .collect();
        for n in [1usize, 5, 63, 64, 150] {
            let mut b = CompressedBatch {
                shape: Some(shape),
                ..Default::default()
            };
            let mut packed = Vec::new();
            for f in &raw {
                b.push_frame(&frames::compress_image(f, shape.width), &mut packed);
            }
            b.frame_data = packed.into();
            for t in 0..n {
                let base = rng.below(raw.len() - 8) as u32;
                for k in 0..4u32 {
                    // Sometimes a padded stack (a frame repeated), sometimes any frame.
                    let pick = |rng: &mut warpzone_common::rng::Rng, j: u32| match rng.below(5) {
                        0 => rng.below(raw.len()) as u32,
                        1 => base,
                        _ => base + j,
                    };
                    let o = pick(&mut rng, k);
                    let x = pick(&mut rng, k + 3);
                    b.obs_frames.push(o);
                    b.next_obs_frames.push(x);
                }
                b.keys.push(t as u64);
                b.actions.push(0);
                b.returns.push(0.0);
                b.discounts.push(1.0);
                b.weights.push(1.0);
                b.policy_versions.push(0);
            }
            // Reused buffers holding something else must be overwritten everywhere.
            let s = b
                .decode_reusing(vec![0xEE; 3 * n * 4 * fl], vec![0x11; n])
                .unwrap();
            let naive = |idx: &[u32]| -> Vec<u8> {
                idx.iter().flat_map(|&i| raw[i as usize].clone()).collect()
            };
            assert_eq!(s.obs, naive(&b.obs_frames), "obs, batch of {n}");
            assert_eq!(
                s.next_obs,
                naive(&b.next_obs_frames),
                "next_obs, batch of {n}"
            );
        }
    }

    #[test]
    fn decode_rebuilds_stacks_and_rejects_bad_indices() {
        let shape = ObsShape {
            stack: 2,
            height: 1,
            width: 2,
        };
        let mut b = CompressedBatch {
            shape: Some(shape),
            keys: vec![5],
            obs_frames: vec![0, 1],
            next_obs_frames: vec![1, 2],
            actions: vec![1],
            returns: vec![0.5],
            discounts: vec![0.9],
            weights: vec![1.0],
            policy_versions: vec![3],
            ..Default::default()
        };
        let mut packed = Vec::new();
        for i in 0..3u8 {
            b.push_frame(&frames::compress(&[i, i + 10]), &mut packed);
        }
        b.frame_data = packed.into();
        let s = b.decode().unwrap();
        assert_eq!(s.obs, vec![0, 10, 1, 11]);
        assert_eq!(s.next_obs, vec![1, 11, 2, 12]);
        b.next_obs_frames[1] = 9;
        assert!(matches!(
            b.decode(),
            Err(BatchError::FrameIndex { index: 9, .. })
        ));
        b.next_obs_frames[1] = 2;
        let ends = b.frame_ends.clone();
        b.frame_ends[1] = b.frame_data.len() as u32 + 1;
        assert!(matches!(b.decode(), Err(BatchError::FrameEnds { .. })));
        b.frame_ends = vec![ends[1], ends[0], ends[2]];
        assert!(matches!(b.decode(), Err(BatchError::FrameEnds { .. })));
        b.frame_ends = ends;
        assert!(b.decode().is_ok());
        b.next_obs_frames.pop();
        assert!(matches!(b.decode(), Err(BatchError::Length { .. })));
    }
}
