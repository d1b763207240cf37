//! Parity with the peer at the library level: every recorded trace in tests/data/peer,
//! replayed through `warpzone_env::trace::run`, must match field for field. (The binary's
//! `warpzone env trace` is checked on one trace in tests/env_trace.rs.)

use warpzone_env::ActionSet;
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
