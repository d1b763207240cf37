//! The path of this warpzone binary, for the commands that start more of it: train's
//! children, an experiment's runs, the benchmarks' servers.

use std::path::PathBuf;

/// This binary's path. Linux names a running binary whose file was replaced (rebuilt
/// during an hour-long experiment, say) `<path> (deleted)`, and starting that fails; the
/// file now at `<path>` is the rebuilt binary, which is started instead, with a warning.
pub fn warpzone_exe() -> std::io::Result<PathBuf> {
    std::env::current_exe().map(live_path)
}

fn live_path(exe: PathBuf) -> PathBuf {
    let replaced = exe
        .to_str()
        .and_then(|s| s.strip_suffix(" (deleted)"))
        .map(PathBuf::from)
        .filter(|orig| !exe.exists() && orig.is_file());
    match replaced {
        Some(orig) => {
            tracing::warn!(
                binary = %orig.display(),
                "this binary's file was replaced while it ran (a rebuild?): starting the new one"
            );
            orig
        }
        None => exe,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    #[test]
    fn a_replaced_binary_starts_the_file_now_at_its_path() {
        let dir = tempfile::tempdir().unwrap();
        let bin = dir.path().join("warpzone");
        let deleted = |p: &Path| PathBuf::from(format!("{} (deleted)", p.display()));
        // Nothing at the original path: the name is kept (and starting it fails loudly).
        assert_eq!(live_path(deleted(&bin)), deleted(&bin));
        std::fs::write(&bin, b"new build").unwrap();
        assert_eq!(live_path(deleted(&bin)), bin);
        assert_eq!(live_path(bin.clone()), bin, "a live binary is itself");
        // A file really named "... (deleted)" is not second-guessed.
        std::fs::write(deleted(&bin), b"odd name").unwrap();
        assert_eq!(live_path(deleted(&bin)), deleted(&bin));
    }
}
