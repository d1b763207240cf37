//! The real `warpzone` binary for the tests of the cli package, with the ROM that
//! scripts/setup.sh fetched unless `WARPZONE_ROM` names another. Included with `#[path]`.
#![allow(dead_code)]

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

/// Reads a started server's stdout up to its `... listening on ADDR` line and returns ADDR;
/// the rest of its stdout is drained on a thread, so the child never blocks on a full pipe.
pub fn listen_addr(child: &mut std::process::Child) -> String {
    use std::io::{BufRead, BufReader, Read};
    let mut out = BufReader::new(child.stdout.take().expect("stdout is piped"));
    let mut line = String::new();
    while !line.contains("listening on") {
        line.clear();
        let n = out
            .read_line(&mut line)
            .expect("reading the server's stdout");
        assert!(n > 0, "the server exited before it listened");
    }
    std::thread::spawn(move || {
        let _ = out.read_to_end(&mut Vec::new());
    });
    line.trim()
        .rsplit(' ')
        .next()
        .unwrap_or_default()
        .to_owned()
}

/// Spawns `cmd` (a server subcommand) with stdout piped for [`listen_addr`] and stderr
/// discarded; returns it with the address it listens on.
pub fn spawn_listening(cmd: &mut Command) -> (std::process::Child, String) {
    let mut child = cmd
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("cannot start the warpzone binary");
    let addr = listen_addr(&mut child);
    (child, addr)
}
