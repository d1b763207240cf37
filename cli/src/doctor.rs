//! `warpzone doctor`: reports what the set-up found and what to do about anything missing.

use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};
use warpzone_common::rom;

struct Report {
    problems: usize,
}

impl Report {
    fn ok(&self, what: &str, detail: &str) {
        println!("[ok]   {what}: {detail}");
    }
    fn warn(&self, what: &str, detail: &str) {
        println!("[warn] {what}: {detail}");
    }
    fn fail(&mut self, what: &str, detail: &str) {
        self.problems += 1;
        println!("[FAIL] {what}: {detail}");
    }
}

/// The libtorch_cpu shared object this process actually loaded, from the loader's map.
fn loaded_libtorch() -> Option<PathBuf> {
    let maps = std::fs::read_to_string("/proc/self/maps").ok()?;
    maps.lines()
        .filter_map(|l| l.split_whitespace().nth(5))
        .find(|p| p.ends_with("/libtorch_cpu.so"))
        .map(PathBuf::from)
}

fn libtorch_version_at(lib_dir: &Path) -> Option<String> {
    let root = lib_dir.parent()?;
    if let Ok(v) = std::fs::read_to_string(root.join("build-version")) {
        return Some(v.trim().to_owned());
    }
    let py = std::fs::read_to_string(root.join("version.py")).ok()?;
    py.lines()
        .find_map(|l| l.strip_prefix("__version__ = "))
        .map(|v| v.trim().trim_matches(['\'', '"']).to_owned())
}

/// GPU names from the NVIDIA driver's procfs, falling back to nvidia-smi.
fn gpu_names() -> Vec<String> {
    let mut names = Vec::new();
    if let Ok(dir) = std::fs::read_dir("/proc/driver/nvidia/gpus") {
        for e in dir.flatten() {
            if let Ok(info) = std::fs::read_to_string(e.path().join("information"))
                && let Some(model) = info.lines().find_map(|l| l.strip_prefix("Model:"))
            {
                names.push(model.trim().to_owned());
            }
        }
    }
    if names.is_empty()
        && let Ok(out) = Command::new("nvidia-smi")
            .args(["--query-gpu=name", "--format=csv,noheader"])
            .output()
        && out.status.success()
    {
        names = String::from_utf8_lossy(&out.stdout)
            .lines()
            .map(|l| l.trim().to_owned())
            .filter(|l| !l.is_empty())
            .collect();
    }
    names
}

fn command_output(cmd: &str, args: &[&str]) -> Option<String> {
    let out = Command::new(cmd).args(args).output().ok()?;
    if !out.status.success() {
        return None;
    }
    Some(String::from_utf8_lossy(&out.stdout).trim().to_owned())
}

pub fn run(explicit_rom: Option<&Path>) -> ExitCode {
    let mut r = Report { problems: 0 };
    println!("warpzone {}", env!("CARGO_PKG_VERSION"));

    match rom::locate(explicit_rom) {
        Ok(v) => match &v.warning {
            None => r.ok(
                "rom",
                &format!("{} (sha256 {} matches)", v.path.display(), v.sha256),
            ),
            Some(w) => r.warn("rom", w),
        },
        Err(e) => r.fail("rom", &e.to_string()),
    }

    let built = warpzone_learner::LIBTORCH_DIR;
    let built_version = warpzone_learner::LIBTORCH_VERSION;
    match loaded_libtorch() {
        Some(lib) => {
            let dir = lib.parent().map(Path::to_path_buf).unwrap_or_default();
            let version = libtorch_version_at(&dir).unwrap_or_else(|| "unknown".to_owned());
            if version.split('+').next() == Some("2.11.0") {
                r.ok(
                    "libtorch",
                    &format!(
                        "{version} loaded from {} (built against {built})",
                        dir.display()
                    ),
                );
            } else {
                r.fail(
                    "libtorch",
                    &format!(
                        "loaded {version} from {}, this build needs 2.11.0 (built against {built_version} at {built}): run scripts/setup.sh and rebuild",
                        dir.display()
                    ),
                );
            }
        }
        None => r.fail(
            "libtorch",
            "libtorch_cpu.so is not mapped into this process: run scripts/setup.sh and rebuild",
        ),
    }

    let info = warpzone_learner::torch_info();
    r.ok("torch threads", &info.threads.to_string());
    let gpus = gpu_names();
    if info.cuda_available {
        let names = if gpus.is_empty() {
            "name unknown".to_owned()
        } else {
            gpus.join(", ")
        };
        r.ok(
            "cuda",
            &format!(
                "available, {} device(s): {names}; cudnn {}",
                info.cuda_devices,
                if info.cudnn_available {
                    "available"
                } else {
                    "unavailable"
                }
            ),
        );
    } else if !gpus.is_empty() {
        r.fail(
            "cuda",
            &format!(
                "the driver sees {} but libtorch reports CUDA unavailable: check that libtorch_cuda.so is linked (ldd target/release/warpzone) and that the driver supports CUDA 13",
                gpus.join(", ")
            ),
        );
    } else {
        r.ok(
            "cuda",
            "no NVIDIA GPU on this machine; training runs on CPU",
        );
    }

    match command_output("docker", &["version", "--format", "{{.Server.Version}}"]) {
        Some(v) => {
            let compose = command_output("docker", &["compose", "version", "--short"])
                .map(|v| format!("docker compose {v}"))
                .or_else(|| {
                    command_output("docker-compose", &["version", "--short"])
                        .map(|v| format!("docker-compose {v}"))
                });
            match compose {
                Some(c) => r.ok("docker", &format!("engine {v}, {c}")),
                None => r.warn(
                    "docker",
                    &format!(
                        "engine {v} but no Compose: install the compose plugin to use deploy/"
                    ),
                ),
            }
        }
        None => r.warn(
            "docker",
            "no Docker engine reachable: only needed for `docker compose` deployment (deploy/)",
        ),
    }

    if r.problems == 0 {
        println!("all checks passed");
        ExitCode::SUCCESS
    } else {
        println!(
            "{} problem(s) found; fix them as described above",
            r.problems
        );
        ExitCode::FAILURE
    }
}
