//! Pixel parity with the peer: every recorded trace in tests/data/peer, replayed with
//! drawing on, must give the peer's RGB observation at every step, byte for byte. The peer's
//! frames are kept as a CRC-32 per step (`<trace>.frames`, made by
//! scripts/peer/record_frames.py) of the frame without line 0, where the peer draws sprites
//! the NES does not (that script says how).

use warpzone_emu::palette::to_rgb;
use warpzone_emu::{FRAME_HEIGHT, FRAME_WIDTH};
use warpzone_env::ActionSet;
use warpzone_env::smb::SmbEnv;

#[path = "rom_support.rs"]
mod rom_support;

fn replay(name: &str, stage: &str, action_set: &str) {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/peer");
    let read = |ext: &str| std::fs::read_to_string(dir.join(format!("{name}.{ext}"))).unwrap();
    let actions: Vec<usize> = read("actions")
        .split_whitespace()
        .map(|a| a.parse().unwrap())
        .collect();
    let want: Vec<u32> = read("frames")
        .split_whitespace()
        .map(|c| u32::from_str_radix(c, 16).unwrap())
        .collect();
    assert_eq!(want.len(), actions.len(), "{name}: one frame per action");
    let set = ActionSet::named(action_set).unwrap();
    let stage = (stage != "full").then(|| stage.parse().unwrap());
    let mut env = SmbEnv::new(&rom_support::rom(), stage).unwrap();
    env.reset();
    let mut rgb = vec![0u8; FRAME_WIDTH * FRAME_HEIGHT * 3];
    for (step, (&a, &want)) in actions.iter().zip(&want).enumerate() {
        let out = env.step(set.pad(a).unwrap(), true).unwrap();
        to_rgb(env.frame(), &mut rgb);
        let got = crc32fast::hash(&rgb[FRAME_WIDTH * 3..]);
        assert_eq!(
            got, want,
            "{name}: frame of step {step} differs from the peer's ({got:08x} vs {want:08x})"
        );
        if out.done {
            env.reset();
        }
    }
}

#[test]
fn stage_1_1_simple() {
    replay("1-1", "1-1", "simple");
}

#[test]
fn stage_1_1_right_only_long_run() {
    replay("1-1-right", "1-1", "right-only");
}

#[test]
fn stage_1_2_intro_area() {
    replay("1-2", "1-2", "simple");
}

#[test]
fn stage_4_2_complex() {
    replay("4-2-complex", "4-2", "complex");
}

#[test]
fn stage_8_4() {
    replay("8-4", "8-4", "simple");
}

#[test]
fn full_game() {
    replay("full", "full", "simple");
}
