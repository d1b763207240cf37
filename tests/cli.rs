//! The `warpzone` binary as a user meets it: version, doctor, and clear errors on bad ROMs.

use std::process::Command;

#[path = "bin_support.rs"]
mod bin_support;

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

#[test]
fn select_names_what_is_missing() {
    let err = |args: &[&str]| {
        let out = warpzone().args(args).output().unwrap();
        assert!(!out.status.success(), "{args:?} succeeded");
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let s = err(&["select"]);
    assert!(
        s.contains("--run RUN_DIR") && s.contains("--eval-dir"),
        "{s}"
    );
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().display().to_string();
    let s = err(&["select", "--run", &d]);
    assert!(s.contains("is not a run directory"), "{s}");
    let s = err(&["select", "--eval-dir", &d, "--preset", "smoke"]);
    assert!(
        s.contains("has no selection candidates") && s.contains("candidates.json"),
        "{s}"
    );
    let s = err(&[
        "select",
        "--eval-dir",
        &d,
        "--preset",
        "smoke",
        "--episodes",
        "0",
    ]);
    assert!(s.contains("--episodes must be at least 1"), "{s}");
    let s = err(&["select", "--run", &d, "--set", "eval.episodes=3"]);
    assert!(s.contains("cannot be used with"), "{s}");
}

/// `config show` prints the resolved TOML that a run would start from, overrides applied;
/// `config presets` names every preset; completions come out for the usual shells.
#[test]
fn config_show_presets_and_completions() {
    let out = warpzone()
        .args([
            "config",
            "show",
            "--preset",
            "tiles-1-1",
            "--set",
            "run.minutes=7",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let t: toml::Table = toml::from_str(&text).unwrap();
    assert_eq!(t["run"]["minutes"].as_float(), Some(7.0), "{text}");
    assert_eq!(t["env"]["stage"].as_str(), Some("1-1"), "{text}");
    assert!(
        t.contains_key("learner") && t.contains_key("sampling"),
        "{text}"
    );
    // A bad key is named, as `train` names it.
    let out = warpzone()
        .args(["config", "show", "--set", "run.minuets=7"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("minuets"));

    let out = warpzone().args(["config", "presets"]).output().unwrap();
    assert!(out.status.success());
    let list = String::from_utf8(out.stdout).unwrap();
    for p in [
        "smoke",
        "ddqn-1-1",
        "tiles-1-1",
        "ppo-tiles-1-1",
        "rainbow-1-1",
    ] {
        assert!(
            list.lines().any(|l| l.starts_with(p)),
            "{p} missing: {list}"
        );
    }

    for shell in ["bash", "zsh", "fish"] {
        let out = warpzone().args(["completions", shell]).output().unwrap();
        assert!(out.status.success(), "{shell}");
        let script = String::from_utf8(out.stdout).unwrap();
        assert!(
            script.contains("warpzone") && script.contains("experiment"),
            "{shell}"
        );
    }
}

/// A report piped into a reader that has gone (`warpzone config presets | head -1`) ends
/// quietly, as other Unix tools do, instead of panicking on the broken pipe. The read end is
/// closed before the child starts, so its first line meets the closed pipe every time.
#[test]
fn a_closed_pipe_on_stdout_ends_a_report_without_a_panic() {
    use std::os::unix::process::ExitStatusExt;
    for args in [
        &["config", "presets"][..],
        &["experiment", "run", "tiles-1-1", "--dry-run"][..],
    ] {
        let (reader, writer) = std::io::pipe().unwrap();
        drop(reader);
        let out = warpzone()
            .args(args)
            .stdout(writer)
            .stderr(std::process::Stdio::piped())
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
        assert_eq!(
            out.status.signal(),
            Some(libc::SIGPIPE),
            "{args:?} should end by SIGPIPE: {:?}, {stderr}",
            out.status
        );
    }
}

/// Log lines are JSON objects with --log-format json, and text lines carry no colour escapes
/// when stderr is not a terminal (as in `train`'s logs/).
#[test]
fn logs_are_json_on_request_and_never_coloured_in_files() {
    for (format, json) in [("text", false), ("json", true)] {
        let mut child = warpzone()
            .args([
                "--log-format",
                format,
                "replay-server",
                "--listen",
                "127.0.0.1:0",
            ])
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        bin_support::listen_addr(&mut child);
        // SIGTERM: the server logs its shutdown and exits.
        unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
        let out = child.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("shutting down"), "{format}: {err}");
        assert!(!err.contains('\x1b'), "colour escapes in a log: {err}");
        for l in err.lines().filter(|l| !l.trim().is_empty()) {
            let parsed = serde_json::from_str::<serde_json::Value>(l);
            assert_eq!(parsed.is_ok(), json, "{format}: {l}");
        }
    }
}

/// Fail closed: a server refuses a reachable address without a token (before it says it
/// listens), serves it with --insecure on purpose, and a client never sends its token in
/// plaintext to another host.
#[test]
fn servers_and_clients_fail_closed_without_auth_or_tls() {
    use std::io::{BufRead, BufReader};
    let open = |args: &[&str]| {
        let mut c = warpzone();
        c.args(args)
            .env_remove("WARPZONE_TOKEN")
            .env_remove("WARPZONE_TOKEN_FILE")
            .env_remove("WARPZONE_INSECURE");
        c
    };
    for server in ["replay-server", "learner"] {
        let out = open(&[server, "--listen", "0.0.0.0:0"]).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success(),
            "{server} served 0.0.0.0 without a token"
        );
        assert!(
            err.contains("without a token")
                && err.contains("WARPZONE_TOKEN")
                && err.contains("--insecure"),
            "{server}: {err}"
        );
        assert!(!String::from_utf8_lossy(&out.stdout).contains("listening on"));
    }

    let mut child = open(&["--insecure", "replay-server", "--listen", "0.0.0.0:0"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    assert!(line.contains("listening on 0.0.0.0:"), "{line:?}");
    // The warning comes once the server is built; read stderr until it does.
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for l in BufReader::new(stderr).lines().map_while(Result::ok) {
            if l.contains("without a token (--insecure)") {
                let _ = tx.send(l);
                return;
            }
        }
    });
    let warned = rx.recv_timeout(std::time::Duration::from_secs(30));
    let _ = child.kill();
    let _ = child.wait();
    assert!(warned.is_ok(), "no warning about serving without a token");

    // 192.0.2.0/24 is TEST-NET-1: never reachable, so only the refusal can answer quickly.
    let out = open(&["health", "http://192.0.2.1:50051"])
        .env("WARPZONE_TOKEN", "s3cret")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("refusing to send the token in plaintext") && err.contains("WARPZONE_TLS_CA"),
        "{err}"
    );
}

#[test]
fn a_taken_metrics_port_is_refused_naming_the_flag() {
    // Held for the whole test, so the components' binds must fail, not serve without metrics.
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = taken.local_addr().unwrap().to_string();
    for args in [
        vec!["actor", "--metrics-listen", &addr],
        vec!["eval", "--policy", "random", "--metrics-listen", &addr],
    ] {
        let out = warpzone().args(&args).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success(),
            "{args:?} ran with its port taken: {err}"
        );
        assert!(
            err.contains("--metrics-listen") && err.contains(&addr),
            "{args:?}: {err}"
        );
    }
}

/// Out of file descriptors, a server's accept loop backs off instead of spinning a core, and
/// serves again once descriptors are free: the replay server under a low RLIMIT_NOFILE, with
/// more connections waiting in its backlog than it may open.
#[test]
fn a_server_out_of_file_descriptors_backs_off_and_recovers() {
    use std::io::{BufRead, BufReader};
    use std::os::unix::process::CommandExt;
    use std::time::Instant;
    let mut cmd = warpzone();
    cmd.args(["replay-server", "--listen", "127.0.0.1:0"])
        .env("RUST_LOG", "warn")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped());
    // SAFETY: setrlimit only reads its argument; nothing else runs between fork and exec.
    unsafe {
        cmd.pre_exec(|| {
            let lim = libc::rlimit {
                rlim_cur: 48,
                rlim_max: 48,
            };
            if libc::setrlimit(libc::RLIMIT_NOFILE, &lim) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let mut child = cmd.spawn().unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let addr = line.trim().rsplit(' ').next().unwrap().to_owned();
    assert!(line.contains("listening on"), "{line:?}");
    // More than the server may hold open: the rest wait in the kernel's backlog, and each
    // accept the server tries fails with EMFILE.
    let socks: Vec<std::net::TcpStream> = (0..80)
        .map(|_| std::net::TcpStream::connect(&addr).unwrap())
        .collect();
    let (tx, rx) = std::sync::mpsc::channel();
    let stderr = child.stderr.take().unwrap();
    std::thread::spawn(move || {
        for l in BufReader::new(stderr).lines().map_while(Result::ok) {
            if l.contains("cannot accept a connection") && tx.send(Instant::now()).is_err() {
                return;
            }
        }
    });
    let wait = std::time::Duration::from_secs(60);
    let first = rx
        .recv_timeout(wait)
        .expect("the server never ran out of descriptors");
    let mut last = first;
    for _ in 0..10 {
        last = rx
            .recv_timeout(wait)
            .expect("accept failures stopped being logged");
    }
    // Ten more failures take at least ten back-offs; a spinning loop logs them in microseconds.
    let spent = last - first;
    assert!(
        spent >= warpzone_proto::conn::ACCEPT_BACKOFF * 9,
        "ten failed accepts in {spent:?}: the accept loop spins"
    );
    drop(socks);
    let out = warpzone()
        .args(["health", &addr, "--timeout", "20"])
        .output()
        .unwrap();
    let _ = child.kill();
    let _ = child.wait();
    assert!(
        out.status.success(),
        "the server did not serve again: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// `warpzone certs` makes a set a server and a client can use as is (a TLS health check and
/// a token-protected status call), keeps it on a second run, fills in a missing evaluators'
/// token, and refuses a partial set without --force.
#[test]
fn certs_make_a_working_tls_set_and_keep_it() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("certs");
    let certs = |extra: &[&str]| {
        warpzone()
            .arg("certs")
            .arg("--out")
            .arg(&out)
            .args(["--host", "replay-server"])
            .args(extra)
            .output()
            .unwrap()
    };
    assert!(certs(&[]).status.success());
    let ca = std::fs::read(out.join("ca.pem")).unwrap();
    let mode = |f: &str| {
        use std::os::unix::fs::PermissionsExt;
        std::fs::metadata(out.join(f)).unwrap().permissions().mode() & 0o777
    };
    assert_eq!(
        (
            mode("server.key"),
            mode("token"),
            mode("evaluators/eval-token")
        ),
        (0o600, 0o600, 0o600)
    );

    let env = |c: &mut Command| {
        c.env("WARPZONE_TLS_CERT", out.join("server.pem"))
            .env("WARPZONE_TLS_KEY", out.join("server.key"))
            .env("WARPZONE_TLS_CA", out.join("ca.pem"))
            .env("WARPZONE_TOKEN_FILE", out.join("token"))
            .env_remove("WARPZONE_TOKEN");
    };
    let mut server = warpzone();
    env(&mut server);
    let mut server = server
        .args(["replay-server", "--listen", "127.0.0.1:0"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let addr = bin_support::listen_addr(&mut server);
    let port = addr.rsplit(':').next().unwrap();
    // TLS to the name in the certificate, and the token on a protected call.
    let mut status = warpzone();
    env(&mut status);
    let status = status
        .args([
            "status",
            "--json",
            "--replay-addr",
            &format!("https://localhost:{port}"),
        ])
        .args(["--learner-addr", "https://localhost:1"])
        .output()
        .unwrap();
    let _ = server.kill();
    let _ = server.wait();
    let text = String::from_utf8_lossy(&status.stdout);
    assert!(
        text.contains("\"replay\""),
        "status over TLS failed: {text} {}",
        String::from_utf8_lossy(&status.stderr)
    );
    assert!(!text.contains("replay_error"), "{text}");

    // Kept on a second run; a missing evaluators' token is added beside the kept set.
    std::fs::remove_file(out.join("evaluators/eval-token")).unwrap();
    assert!(certs(&[]).status.success());
    assert_eq!(std::fs::read(out.join("ca.pem")).unwrap(), ca);
    assert!(out.join("evaluators/eval-token").exists());
    // A partial set is refused unless replaced on purpose.
    std::fs::remove_file(out.join("token")).unwrap();
    let o = certs(&[]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--force"));
    assert!(certs(&["--force"]).status.success());
    assert_ne!(std::fs::read(out.join("ca.pem")).unwrap(), ca);
}
