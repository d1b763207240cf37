//! Tests against the real Super Mario Bros ROM: smoke, determinism, snapshots.

use proptest::prelude::*;
use warpzone_emu::{Nes, Rom, Snapshot, SnapshotError};

fn rom() -> Rom {
    let path = std::env::var("WARPZONE_ROM")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|_| {
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../.assets/super-mario-bros.nes")
        });
    let bytes = std::fs::read(&path).unwrap_or_else(|e| {
        panic!("cannot read the smb rom at {} ({e}); run scripts/setup.sh to fetch it or set WARPZONE_ROM", path.display())
    });
    Rom::from_bytes(&bytes).expect("rom parses")
}

/// Power on, press Start until the game runs; returns the machine in level 1-1.
fn in_level() -> Nes {
    let mut nes = Nes::new(&rom()).unwrap();
    for f in 0..200u32 {
        nes.set_pad(0, if (40..50).contains(&f) { 0x08 } else { 0 });
        nes.run_frame(f >= 190);
    }
    nes
}

fn xorshift(seed: u64) -> impl FnMut() -> u64 {
    let mut s = seed | 1;
    move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        s
    }
}

fn timer(n: &Nes) -> u32 {
    let r = n.ram();
    r[0x7F8] as u32 * 100 + r[0x7F9] as u32 * 10 + r[0x7FA] as u32
}

#[test]
fn rom_header() {
    let r = rom();
    assert_eq!((r.mapper(), r.prg_len(), r.chr_len()), (0, 32768, 8192));
    assert_eq!(r.mirroring(), warpzone_emu::Mirroring::Vertical);
}

#[test]
fn smb_starts_and_renders_level() {
    let mut nes = in_level();
    assert_eq!(
        nes.ram()[0x770],
        1,
        "game mode should be 1 (playing) after start"
    );
    assert!(nes.cpu_error().is_none());
    let t0 = timer(&nes);
    for _ in 0..120 {
        nes.set_pad(0, 0x80);
        nes.run_frame(true);
    }
    let t1 = timer(&nes);
    assert!(
        t0 > 0 && t1 > 0 && t1 < t0,
        "timer should tick down: {t0} -> {t1}"
    );
    // Mario moved right.
    let x = nes.ram()[0x6D] as u32 * 256 + nes.ram()[0x86] as u32;
    assert!(x > 60, "x_pos {x}");
    let frame = nes.frame();
    assert_eq!(frame.len(), 256 * 240);
    let mut hist = [0usize; 64];
    for &p in frame {
        hist[p as usize] += 1;
    }
    let distinct = hist.iter().filter(|&&c| c > 0).count();
    assert!(distinct >= 5, "only {distinct} colours");
    let top = (0..64).max_by_key(|&i| hist[i]).unwrap();
    assert_eq!(top, 0x22, "sky blue should dominate 1-1");
}

#[test]
fn deterministic_across_machines() {
    let mut a = Nes::new(&rom()).unwrap();
    let mut b = Nes::new(&rom()).unwrap();
    let mut r = xorshift(7);
    for f in 0..1500 {
        let pad = if f < 100 {
            if (30..40).contains(&f) { 0x08 } else { 0 }
        } else {
            (r() as u8) & !0x0C
        };
        a.set_pad(0, pad);
        b.set_pad(0, pad);
        a.run_cycles(29_781, f % 3 == 0);
        b.run_cycles(29_781, f % 3 == 0);
        assert_eq!(a.ram(), b.ram(), "frame {f}");
    }
    assert_eq!(a.frame(), b.frame());
    assert_eq!(a.snapshot(), b.snapshot());
}

#[test]
fn run_cycles_boundary_relative_to_vblank() {
    // The peer steps 29,781 cycles; a frame is 29,780.5, so the boundary drifts by half
    // a cycle (1.5 dots) a frame against vblank. Check that drift.
    let mut n = Nes::new(&rom()).unwrap();
    n.run_cycles(29_781 * 10, false);
    let mut last = None;
    for _ in 0..20 {
        n.run_cycles(29_781, false);
        let (sl, dot) = n.ppu_position();
        let pos = sl as i64 * 341 + dot as i64;
        if let Some(p) = last {
            let d: i64 = pos - p;
            assert!((-30..=30).contains(&d), "boundary moved {d} dots");
        }
        last = Some(pos);
    }
}

#[test]
fn snapshot_bytes_round_trip_and_reject_garbage() {
    let nes = in_level();
    let s = nes.snapshot();
    let bytes = s.to_bytes();
    let back = Snapshot::from_bytes(&bytes).unwrap();
    assert_eq!(back, s);
    let mut m = Nes::new(&rom()).unwrap();
    m.try_restore(&back).unwrap();
    assert_eq!(m.ram(), nes.ram());
    assert_eq!(m.frame(), nes.frame());
    let mut bad = bytes.clone();
    bad[100] ^= 1;
    assert!(matches!(
        Snapshot::from_bytes(&bad),
        Err(SnapshotError::BadCrc { .. })
    ));
    assert!(matches!(
        Snapshot::from_bytes(&bytes[..bytes.len() - 1]),
        Err(SnapshotError::BadLength { .. })
    ));
    assert!(matches!(
        Snapshot::from_bytes(b"WZ"),
        Err(SnapshotError::TooShort { .. })
    ));
    let msg = SnapshotError::BadMagic.to_string();
    assert!(!msg.ends_with('.') && msg.chars().next().unwrap().is_lowercase());
}

#[test]
fn snapshot_into_overwrites_a_stale_snapshot_completely() {
    let mut nes = in_level();
    // A snapshot of another moment (other RAM, PPU, CPU and cycle count) to write over.
    let mut reused = nes.snapshot();
    let mut r = xorshift(7);
    for _ in 0..90 {
        nes.set_pad(0, (r() as u8) & !0x0C);
        nes.run_cycles(29_781, true);
    }
    let stale = reused.clone();
    nes.snapshot_into(&mut reused);
    let fresh = nes.snapshot();
    assert_ne!(stale, fresh, "the machine must have moved on");
    assert_eq!(reused, fresh);
    // And it restores to the same future as the fresh one.
    let pads: Vec<u8> = (0..40).map(|_| (r() as u8) & !0x0C).collect();
    let mut run = |s: &Snapshot| {
        nes.restore(s);
        for &p in &pads {
            nes.set_pad(0, p);
            nes.run_cycles(29_781, true);
        }
        (*nes.ram(), nes.frame().to_vec())
    };
    assert_eq!(run(&reused), run(&fresh));
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 6, ..ProptestConfig::default() })]

    #[test]
    fn snapshot_restore_replays_identically(seed in any::<u64>(), warm in 0usize..120, n in 10usize..80) {
        let mut nes = in_level();
        let mut r = xorshift(seed);
        for _ in 0..warm {
            nes.set_pad(0, (r() as u8) & !0x0C);
            nes.run_cycles(29_781, false);
        }
        let snap = nes.snapshot();
        let pads: Vec<u8> = (0..n).map(|_| (r() as u8) & !0x0C).collect();
        let mut rams = vec![];
        let mut frames = vec![];
        for &p in &pads {
            nes.set_pad(0, p);
            nes.run_cycles(29_781, true);
            rams.push(*nes.ram());
            frames.push(nes.frame().to_vec());
        }
        let end = nes.snapshot();
        nes.restore(&snap);
        for (i, &p) in pads.iter().enumerate() {
            nes.set_pad(0, p);
            nes.run_cycles(29_781, true);
            prop_assert_eq!(&rams[i][..], &nes.ram()[..]);
            prop_assert_eq!(&frames[i][..], nes.frame());
        }
        prop_assert_eq!(&end, &nes.snapshot());
        let bytes = snap.to_bytes();
        prop_assert_eq!(Snapshot::from_bytes(&bytes).unwrap(), snap);
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn snapshot_from_bytes_never_panics(junk in proptest::collection::vec(any::<u8>(), 0..200), cut in any::<usize>(), flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..4)) {
        let _ = Snapshot::from_bytes(&junk);
        let mut real = Nes::new(&rom()).unwrap().snapshot().to_bytes();
        let c = cut % (real.len() + 1);
        let _ = Snapshot::from_bytes(&real[..c]);
        let changed = !flips.is_empty();
        for (i, v) in flips {
            let i = i % real.len();
            real[i] ^= v | 1;
        }
        // Any flipped bit is caught (header checks or the CRC), never a panic.
        if changed {
            prop_assert!(Snapshot::from_bytes(&real).is_err());
        }
    }
}
