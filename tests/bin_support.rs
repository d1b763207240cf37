//! The real `warpzone` binary for the tests of the cli package, with the ROM that
//! scripts/setup.sh fetched unless `WARPZONE_ROM` names another. Included with `#[path]`.

use std::path::PathBuf;
use std::process::Command;

pub fn warpzone() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_warpzone"));
    if std::env::var_os("WARPZONE_ROM").is_none() {
        c.env(
            "WARPZONE_ROM",
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../.assets/super-mario-bros.nes"),
        );
    }
    c
}
