//! `warpzone env trace` as a user runs it: one peer trace replayed through the binary
//! (all traces run at library level in tests/env_parity.rs), and its input errors.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

const KEYS: [&str; 14] = [
    "step", "action", "reward", "done", "coins", "flag_get", "life", "score", "stage", "status",
    "time", "world", "x_pos", "y_pos",
];

fn data_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/peer")
}

/// Runs one trace and returns the first mismatch, if any.
fn replay(name: &str, stage: &str, action_set: &str) {
    let dir = data_dir();
    let actions = dir.join(format!("{name}.actions"));
    let expected = std::fs::read_to_string(dir.join(format!("{name}.jsonl"))).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_warpzone"))
        .args(["env", "trace", "--stage", stage, "--action-set", action_set])
        .arg("--input")
        .arg(&actions)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "env trace failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let got = String::from_utf8(out.stdout).unwrap();
    let got: Vec<&str> = got.lines().collect();
    let want: Vec<&str> = expected.lines().collect();
    assert_eq!(got.len(), want.len(), "{name}: step count differs");
    for (i, (g, w)) in got.iter().zip(&want).enumerate() {
        let g: Value = serde_json::from_str(g).unwrap();
        let w: Value = serde_json::from_str(w).unwrap();
        for k in KEYS {
            let (gv, wv) = (&g[k], &w[k]);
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
fn stage_1_1_simple_matches_peer() {
    replay("1-1", "1-1", "simple");
}

#[test]
fn bad_action_line_names_the_line() {
    let out = Command::new(env!("CARGO_BIN_EXE_warpzone"))
        .args(["env", "trace", "--input", "/dev/stdin"])
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .and_then(|mut c| {
            use std::io::Write;
            c.stdin.take().unwrap().write_all(b"1\n99\n")?;
            c.wait_with_output()
        })
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("line 2") && err.contains("0..7"), "{err}");
}

#[test]
fn unknown_stage_is_a_clear_error() {
    let out = Command::new(env!("CARGO_BIN_EXE_warpzone"))
        .args(["env", "trace", "--stage", "9-1"])
        .stdin(std::process::Stdio::null())
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("unknown stage '9-1'"), "{err}");
}
