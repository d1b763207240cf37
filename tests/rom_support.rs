//! The ROM for tests: `WARPZONE_ROM`, else what scripts/setup.sh fetched. Included with
//! `#[path]` by the test files that play the real game.

use std::path::PathBuf;

pub fn rom() -> warpzone_emu::Rom {
    let path = std::env::var_os("WARPZONE_ROM")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../.assets/super-mario-bros.nes")
        });
    let bytes = std::fs::read(&path).unwrap_or_else(|e| {
        panic!(
            "the ROM is needed at {} ({e}): run scripts/setup.sh or set WARPZONE_ROM",
            path.display()
        )
    });
    warpzone_emu::Rom::from_bytes(&bytes).expect("ROM parses")
}
