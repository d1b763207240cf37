//! Shared build script for every crate whose binaries or tests link libtorch.
//!
//! Why it exists: torch-sys links libtorch but leaves two things to the final binary. It sets
//! no rpath, so binaries would need `LD_LIBRARY_PATH`; and with the linker's `--as-needed`
//! default `libtorch_cuda` is dropped (nothing references it directly), so CUDA reports
//! unavailable on a GPU machine. It also skips its version check for a pip-installed torch,
//! which has no `build-version` file.

use std::path::PathBuf;

const EXPECTED_TORCH: &str = "2.11.0";

fn fail(msg: &str) -> ! {
    eprintln!("error: {msg}");
    std::process::exit(1);
}

fn installed_version(dir: &std::path::Path) -> Option<String> {
    if let Ok(v) = std::fs::read_to_string(dir.join("build-version")) {
        return Some(v.trim().to_owned());
    }
    let py = std::fs::read_to_string(dir.join("version.py")).ok()?;
    py.lines()
        .find_map(|l| l.strip_prefix("__version__ = "))
        .map(|v| v.trim().trim_matches(['\'', '"']).to_owned())
}

/// The `warpzone` binary records its commit in each run directory (run.json). Only that
/// package gets it: the rerun trigger fires on every commit, and the libtorch crates should
/// not rebuild for that.
fn git_commit() {
    if std::env::var("CARGO_PKG_NAME").as_deref() != Ok("warpzone") {
        return;
    }
    let git = |args: &[&str]| {
        std::process::Command::new("git")
            .args(args)
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_owned())
            .filter(|s| !s.is_empty())
    };
    // A trigger on a file that does not exist would rerun this script on every build.
    let branch = git(&["symbolic-ref", "-q", "HEAD"]);
    for r in ["HEAD", "packed-refs"].into_iter().chain(branch.as_deref()) {
        if let Some(p) =
            git(&["rev-parse", "--git-path", r]).filter(|p| std::path::Path::new(p).exists())
        {
            println!("cargo:rerun-if-changed={p}");
        }
    }
    let commit = git(&["rev-parse", "HEAD"]).unwrap_or_else(|| "unknown".to_owned());
    println!("cargo:rustc-env=WARPZONE_GIT_COMMIT={commit}");
}

fn main() {
    git_commit();
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    println!("cargo:rerun-if-env-changed=LIBTORCH_BYPASS_VERSION_CHECK");
    let Ok(dir) = std::env::var("LIBTORCH") else {
        fail(
            "LIBTORCH is not set: run scripts/setup.sh, or set LIBTORCH to a libtorch 2.11.0 directory",
        );
    };
    let dir = PathBuf::from(dir);
    let lib = dir.join("lib");
    if !lib.join("libtorch_cpu.so").exists() {
        fail(&format!(
            "no libtorch found at {} (missing lib/libtorch_cpu.so): run scripts/setup.sh, or set LIBTORCH to a libtorch {EXPECTED_TORCH} directory",
            dir.display()
        ));
    }
    let version = installed_version(&dir).unwrap_or_else(|| "unknown".to_owned());
    let base = version.split('+').next().unwrap_or_default();
    if base != EXPECTED_TORCH && std::env::var_os("LIBTORCH_BYPASS_VERSION_CHECK").is_none() {
        fail(&format!(
            "libtorch at {} is version {version}, warpzone needs {EXPECTED_TORCH} (tch 0.24): run scripts/setup.sh to install torch=={EXPECTED_TORCH} into .venv, or point LIBTORCH at a {EXPECTED_TORCH} libtorch",
            dir.display()
        ));
    }
    println!("cargo:rustc-env=WARPZONE_LIBTORCH_DIR={}", dir.display());
    println!("cargo:rustc-env=WARPZONE_LIBTORCH_VERSION={version}");
    println!("cargo:rustc-link-arg=-Wl,-rpath,{}", lib.display());
    if lib.join("libtorch_cuda.so").exists() {
        println!("cargo:rustc-link-arg=-Wl,--no-as-needed");
        println!("cargo:rustc-link-arg=-ltorch_cuda");
        println!("cargo:rustc-link-arg=-Wl,--as-needed");
    }
}
