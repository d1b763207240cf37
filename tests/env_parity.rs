//! Parity with the peer at the library level: every recorded trace in tests/data/peer,
//! replayed through `warpzone_env::trace::run`, must match field for field. (The binary's
//! `warpzone env trace` is checked on one trace in tests/env_trace.rs.)

use serde_json::Value;
use std::path::{Path, PathBuf};
use warpzone_env::ActionSet;
use warpzone_env::trace::{TraceOptions, run};

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn rom() -> warpzone_emu::Rom {
    let path = std::env::var_os("WARPZONE_ROM")
        .map(PathBuf::from)
        .unwrap_or_else(|| workspace().join(".assets/super-mario-bros.nes"));
    let bytes = std::fs::read(&path).unwrap_or_else(|e| {
        panic!(
            "cannot read the ROM at {} ({e}): run scripts/setup.sh",
            path.display()
        )
    });
    warpzone_emu::Rom::from_bytes(&bytes).unwrap()
}

fn replay(name: &str, stage: &str, action_set: &str) {
    let dir = workspace().join("tests/data/peer");
    let actions = std::fs::read(dir.join(format!("{name}.actions"))).unwrap();
    let expected = std::fs::read_to_string(dir.join(format!("{name}.jsonl"))).unwrap();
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
    run(&rom(), &opts, &actions[..], &mut out).unwrap();
    let got = String::from_utf8(out).unwrap();
    let got: Vec<&str> = got.lines().collect();
    let want: Vec<&str> = expected.lines().collect();
    assert_eq!(got.len(), want.len(), "{name}: step count differs");
    for (i, (g, w)) in got.iter().zip(&want).enumerate() {
        let g: Value = serde_json::from_str(g).unwrap();
        let w: Value = serde_json::from_str(w).unwrap();
        let gm = g.as_object().unwrap();
        let wm = w.as_object().unwrap();
        assert_eq!(
            gm.len(),
            wm.len(),
            "{name}: step {i} has other keys: {g} vs {w}"
        );
        for (k, wv) in wm {
            let gv = &gm[k];
            let same = match (gv.as_f64(), wv.as_f64()) {
                (Some(a), Some(b)) => a == b,
                _ => gv == wv,
            };
            assert!(
                same,
                "{name}: step {i} field {k}: warpzone {gv} vs peer {wv}\n  warpzone: {g}\n  peer:     {w}"
            );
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
