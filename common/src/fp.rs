//! The process's floating-point mode: subnormal numbers flushed to zero.
//!
//! Adam's second moments of weights that see almost no gradient (inputs that are nearly
//! always 0, such as grid cells Mario never reaches) decay by beta2 every update into the
//! subnormal range. On x86 every arithmetic op that reads or writes a subnormal takes a
//! microcode assist, tens to hundreds of cycles: one Adam step over the tiles-1-1 MLP took
//! 2.9 ms with subnormal moments against 0.24 ms with normal ones (the `subnormal_adam`
//! example of warpzone-learner), and a learner 17 minutes into a run spent 7% of its time
//! in MKL's subnormal path of the square root (`vssqrt_cout_rare`). PyTorch offers the
//! same switch as `torch.set_flush_denormal(True)`; tch does not expose it, so it is set
//! here. Values below 1.2e-38 carry no information a network or an optimizer uses.

/// Sets flush-to-zero and denormals-are-zero for the calling thread; threads it starts
/// afterwards inherit the mode (POSIX: a new thread copies its creator's floating-point
/// environment), so call it first thing in `main`, before libtorch starts its pool.
/// Returns whether the platform has the switch (x86-64 and aarch64 do).
pub fn flush_subnormals() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        // MXCSR bit 15 (FTZ: results) and bit 6 (DAZ: inputs). Rust's _mm_setcsr is
        // deprecated in favour of inline assembly.
        let mut csr: u32 = 0;
        // SAFETY: stmxcsr / ldmxcsr only read and write the SSE control register through
        // a pointer to a local; the mode only changes how subnormals round.
        unsafe {
            std::arch::asm!("stmxcsr [{}]", in(reg) &mut csr, options(nostack));
            csr |= (1 << 15) | (1 << 6);
            std::arch::asm!("ldmxcsr [{}]", in(reg) &csr, options(nostack, readonly));
        }
        true
    }
    #[cfg(target_arch = "aarch64")]
    {
        // FPCR bit 24 (FZ) flushes inputs and results.
        // SAFETY: reads and writes the FP control register of this thread only.
        unsafe {
            let mut fpcr: u64;
            std::arch::asm!("mrs {}, fpcr", out(reg) fpcr, options(nomem, nostack));
            fpcr |= 1 << 24;
            std::arch::asm!("msr fpcr, {}", in(reg) fpcr, options(nomem, nostack));
        }
        true
    }
    #[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
    {
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn subnormals_read_and_round_to_zero_after_the_switch() {
        // A thread of its own: the mode is per thread and must not leak into other tests.
        std::thread::spawn(|| {
            let tiny = std::hint::black_box(f32::MIN_POSITIVE / 4.0);
            assert!(
                tiny > 0.0 && !tiny.is_normal(),
                "a subnormal before the switch"
            );
            assert!(flush_subnormals());
            let tiny = std::hint::black_box(f32::MIN_POSITIVE);
            let halved = std::hint::black_box(tiny) / std::hint::black_box(4.0f32);
            assert_eq!(halved, 0.0, "a subnormal result is flushed");
            // Threads started afterwards inherit the mode.
            std::thread::spawn(|| {
                let x = std::hint::black_box(f32::MIN_POSITIVE) * std::hint::black_box(0.25f32);
                assert_eq!(x, 0.0, "inherited by a new thread");
            })
            .join()
            .unwrap();
        })
        .join()
        .unwrap();
    }
}
