//! Parity with the peer at the library level: every recorded trace in tests/data/peer,
//! replayed through `warpzone_env::trace::run`, must match field for field (the binary's
//! `warpzone env trace` is checked on one trace in tests/env_trace.rs), and replayed with
//! drawing on it must give the peer's RGB observation at every step, byte for byte. The
//! peer's frames are kept as a CRC-32 per step (`<trace>.frames`, made by
//! scripts/peer/record_frames.py) of the frame without line 0, where the peer draws sprites
//! the NES does not (that script says how).

use warpzone_emu::palette::to_rgb;
use warpzone_emu::{FRAME_HEIGHT, FRAME_WIDTH};
use warpzone_env::ActionSet;
use warpzone_env::smb::SmbEnv;
use warpzone_env::trace::{TraceOptions, run};

#[path = "rom_support.rs"]
mod rom_support;
#[path = "trace_support.rs"]
mod trace_support;

fn replay(name: &str, stage: &str, action_set: &str) {
    let actions = std::fs::read(trace_support::peer_dir().join(format!("{name}.actions"))).unwrap();
    let opts = TraceOptions {
        stage: if stage == "full" {
            None
        } else {
            Some(stage.parse().unwrap())
        },
        actions: ActionSet::named(action_set).unwrap(),
        frame_skip: 1,
    };
    let mut out = Vec::new();
    run(&rom_support::rom(), &opts, &actions[..], &mut out).unwrap();
    trace_support::assert_matches_peer(name, &String::from_utf8(out).unwrap());
    frames_match_peer(name, &opts);
}

fn frames_match_peer(name: &str, opts: &TraceOptions) {
    let dir = trace_support::peer_dir();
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
    let mut env = SmbEnv::new(&rom_support::rom(), opts.stage).unwrap();
    env.reset();
    let mut rgb = vec![0u8; FRAME_WIDTH * FRAME_HEIGHT * 3];
    for (step, (&a, &want)) in actions.iter().zip(&want).enumerate() {
        let out = env.step(opts.actions.pad(a).unwrap(), true).unwrap();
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
