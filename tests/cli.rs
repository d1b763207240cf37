//! The `warpzone` binary as a user meets it: version, doctor, and clear errors on bad ROMs.

use std::process::Command;

fn warpzone() -> Command {
    Command::new(env!("CARGO_BIN_EXE_warpzone"))
}

#[test]
fn version_prints_package_version() {
    let out = warpzone().arg("--version").output().unwrap();
    assert!(out.status.success());
    let s = String::from_utf8_lossy(&out.stdout);
    assert!(s.contains(env!("CARGO_PKG_VERSION")), "{s}");
}

#[test]
fn doctor_reports_libtorch_and_cuda_state() {
    let out = warpzone().arg("doctor").output().unwrap();
    let s = String::from_utf8_lossy(&out.stdout);
    assert!(s.contains("libtorch: 2.11.0"), "{s}");
    assert!(s.contains("[ok]   cuda:"), "{s}");
}

#[test]
fn doctor_fails_on_rom_with_bad_header() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("bad.nes");
    std::fs::write(&p, b"definitely not a rom").unwrap();
    let out = warpzone()
        .arg("doctor")
        .arg("--rom")
        .arg(&p)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let s = String::from_utf8_lossy(&out.stdout);
    assert!(s.contains("is not an iNES ROM"), "{s}");
}

#[test]
fn doctor_fails_on_missing_rom_and_names_fix() {
    let out = warpzone()
        .arg("doctor")
        .env("WARPZONE_ROM", "/nonexistent/smb.nes")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let s = String::from_utf8_lossy(&out.stdout);
    assert!(s.contains("scripts/setup.sh"), "{s}");
}

#[test]
fn unknown_preset_and_misspelt_key_are_named() {
    let out = warpzone()
        .args(["train", "--preset", "nope"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let s = String::from_utf8_lossy(&out.stderr);
    assert!(s.contains("unknown preset 'nope'"), "{s}");
    let out = warpzone()
        .args([
            "train",
            "--preset",
            "smoke",
            "--set",
            "learner.optimizer.lrate=1",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let s = String::from_utf8_lossy(&out.stderr);
    assert!(s.contains("lrate"), "{s}");
}
