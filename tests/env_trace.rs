//! `warpzone env trace` as a user runs it: one peer trace replayed through the binary
//! (all traces run at library level in tests/env_parity.rs), and its input errors.

use std::process::Command;

#[path = "trace_support.rs"]
mod trace_support;

/// Runs one trace through the binary and compares it with the peer's.
fn replay(name: &str, stage: &str, action_set: &str) {
    let actions = trace_support::peer_dir().join(format!("{name}.actions"));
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
    trace_support::assert_matches_peer(name, &String::from_utf8(out.stdout).unwrap());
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
