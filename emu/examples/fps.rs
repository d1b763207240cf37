//! Throughput check: `cargo run -p warpzone-emu --release --example fps -- <rom> [frames] [dump.ppm]`.
//! Prints NES frames/s for random pads with render=false and render=true (one core).

use std::time::Instant;

use warpzone_emu::{Nes, Rom, palette};

fn main() {
    let mut args = std::env::args().skip(1);
    let path = args
        .next()
        .unwrap_or_else(|| "../.assets/super-mario-bros.nes".into());
    let frames: u64 = args.next().and_then(|s| s.parse().ok()).unwrap_or(20_000);
    let dump = args.next();
    let bytes = std::fs::read(&path)
        .unwrap_or_else(|e| panic!("cannot read {path}: {e}; run scripts/setup.sh"));
    let rom = Rom::from_bytes(&bytes).expect("valid rom");
    let mut nes = Nes::new(&rom).expect("supported mapper");
    // Get into the game: press start a few times.
    for f in 0..300u64 {
        nes.set_pad(
            0,
            if (f / 10) % 2 == 1 && f < 120 {
                0x08
            } else {
                0
            },
        );
        nes.run_frame(false);
    }
    let mut seed: u64 = 0x1234_5678_9ABC_DEF1;
    let mut rnd = move || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        seed
    };
    for (label, render) in [("render=false", false), ("render=true", true)] {
        let start = nes.snapshot();
        let t = Instant::now();
        for f in 0..frames {
            if f % 8 == 0 {
                // Mostly run right, jump sometimes; never start/select so the game keeps going.
                let r = rnd();
                nes.set_pad(0, 0x80 | (r as u8 & 0x43));
            }
            nes.run_cycles(29_781, render);
        }
        let dt = t.elapsed().as_secs_f64();
        println!(
            "{label}: {frames} frames in {dt:.3} s = {:.0} frames/s",
            frames as f64 / dt
        );
        nes.restore(&start);
    }
    let t = Instant::now();
    let mut out = vec![0u8; 84 * 84];
    for _ in 0..frames / 4 {
        palette::downsample_gray_area(nes.frame(), 84, 84, &mut out);
    }
    let dt = t.elapsed().as_secs_f64();
    println!(
        "downsample_gray_area 84x84: {:.1} us/frame",
        dt * 1e6 / (frames / 4) as f64
    );
    if let Some(p) = dump {
        nes.run_frame(true);
        let mut rgb = vec![0u8; 256 * 240 * 3];
        palette::to_rgb(nes.frame(), &mut rgb);
        let mut f = b"P6\n256 240\n255\n".to_vec();
        f.extend_from_slice(&rgb);
        std::fs::write(&p, f).expect("write dump");
        println!(
            "frame {} written to {p}; ram[0x770]={} time digits {:?}",
            nes.frame_number(),
            nes.ram()[0x770],
            &nes.ram()[0x7F8..0x7FB]
        );
    }
}
