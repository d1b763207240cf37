//! The compose deployment on this machine's Docker engine: builds the image from locally made
//! base images (deploy/base/make-images.sh: no registry is needed), brings up
//! deploy/docker-compose.yml with the smoke preset and 2 actors, and checks that training
//! happens (replay grows, the learner publishes, actors act with newer weights, the evaluator
//! writes a report); then scales to 4 actors, kills one actor container and sees training go
//! on, restarts the replay server and sees it restore its checkpoint, and tears everything
//! down. Containers talk on the project's private network; the test reaches them through
//! `exec` only, so no host port is opened.
//!
//! Needs Docker (the engine and `docker compose` or `docker-compose`), root for debootstrap
//! the first time, and the ROM from scripts/setup.sh. The first run builds the images (about
//! 15 minutes on 2 cores); later runs reuse the base images and Docker's layer cache.
//! `WARPZONE_COMPOSE_REUSE_IMAGE=1` skips the build and reuses `warpzone:compose-test`.

use anyhow::{Context, Result, bail};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("the cli crate sits in the workspace")
        .to_path_buf()
}

fn output_text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// One compose project; `down -v` when dropped, whatever happened.
struct Compose {
    program: Vec<String>,
    project: String,
    file: PathBuf,
    env: Vec<(String, String)>,
    /// The service whose container runs `warpzone status`.
    status_from: &'static str,
}

impl Compose {
    fn new(project: &str, env: Vec<(String, String)>) -> Result<Self> {
        let v2 = Command::new("docker")
            .args(["compose", "version"])
            .output()
            .is_ok_and(|o| o.status.success());
        let program = if v2 {
            vec!["docker".to_owned(), "compose".to_owned()]
        } else {
            let o = Command::new("docker-compose")
                .arg("version")
                .output()
                .context(
                    "neither `docker compose` nor `docker-compose` runs: install Docker Compose",
                )?;
            if !o.status.success() {
                bail!("docker-compose version failed: {}", output_text(&o));
            }
            vec!["docker-compose".to_owned()]
        };
        Ok(Self {
            program,
            project: project.to_owned(),
            file: repo().join("deploy/docker-compose.yml"),
            env,
            status_from: "replay-server",
        })
    }

    fn command(&self, args: &[&str]) -> Command {
        let mut c = Command::new(&self.program[0]);
        c.args(&self.program[1..])
            .arg("--project-name")
            .arg(&self.project)
            .arg("--file")
            .arg(&self.file)
            .args(args)
            .envs(self.env.iter().map(|(k, v)| (k, v)));
        c
    }

    /// Runs and fails with the command's output when it fails.
    fn run(&self, args: &[&str]) -> Result<String> {
        let o = self
            .command(args)
            .output()
            .with_context(|| format!("cannot run compose {args:?}"))?;
        if !o.status.success() {
            bail!("compose {args:?} failed:\n{}", output_text(&o));
        }
        Ok(String::from_utf8_lossy(&o.stdout).into_owned())
    }

    fn logs(&self, service: &str) -> String {
        self.command(&["logs", "--no-color", service])
            .output()
            .map(|o| output_text(&o))
            .unwrap_or_default()
    }

    /// What `ls PATTERNS` lists inside the evaluator's container.
    fn evaluator_files(&self, patterns: &str) -> Result<String> {
        let o = self
            .command(&[
                "exec",
                "-T",
                "evaluator",
                "sh",
                "-c",
                &format!("ls {patterns}"),
            ])
            .output()?;
        Ok(String::from_utf8_lossy(&o.stdout).into_owned())
    }

    /// Docker's health record (status, failing streak, the last probes' output) of each of
    /// `service`'s containers, for error messages.
    fn health(&self, service: &str) -> String {
        let ids = self.container_ids(service).unwrap_or_default();
        let mut out = format!("health of {service}:");
        for id in ids {
            let o = Command::new("docker")
                .args(["inspect", "--format", "{{json .State.Health}}", &id])
                .output();
            let text = o.map(|o| output_text(&o)).unwrap_or_else(|e| e.to_string());
            out.push_str(&format!("\n{id}: {}", text.trim()));
        }
        out
    }

    fn container_ids(&self, service: &str) -> Result<Vec<String>> {
        Ok(self
            .run(&["ps", "-q", service])?
            .lines()
            .map(str::trim)
            .filter(|l| !l.is_empty())
            .map(str::to_owned)
            .collect())
    }

    /// `warpzone status --json` run inside the `status_from` container, on the private
    /// network.
    fn status(&self) -> Result<Value> {
        let o = self
            .command(&[
                "exec",
                "-T",
                self.status_from,
                "warpzone",
                "status",
                "--json",
                // TLS (the CA from the secrets volume) and the token, as the services use.
                "--replay-addr=replay-server:50051",
                "--learner-addr=learner:50052",
            ])
            .output()
            .context("cannot run compose exec")?;
        let text = String::from_utf8_lossy(&o.stdout);
        let line = text.lines().last().unwrap_or_default();
        serde_json::from_str(line)
            .with_context(|| format!("status printed no JSON: {}", output_text(&o)))
    }
}

impl Drop for Compose {
    fn drop(&mut self) {
        let _ = self
            // The profile too, so a monitoring stage that failed leaves nothing behind.
            .command(&[
                "--profile",
                "monitoring",
                "down",
                "--volumes",
                "--remove-orphans",
                "--timeout",
                "20",
            ])
            .output();
    }
}

fn num(v: &Value, path: &[&str]) -> Option<u64> {
    let mut v = v;
    for p in path {
        v = v.get(p)?;
    }
    v.as_u64()
}

/// Polls `probe` until it returns `Some`, or fails after `timeout` with what it saw last.
fn wait_for<T>(
    what: &str,
    timeout: Duration,
    mut probe: impl FnMut() -> Result<Option<T>>,
) -> Result<T> {
    let start = Instant::now();
    let mut last = String::from("nothing yet");
    loop {
        match probe() {
            Ok(Some(t)) => return Ok(t),
            Ok(None) => {}
            Err(e) => last = format!("{e:#}"),
        }
        if start.elapsed() > timeout {
            bail!("timed out after {timeout:?} waiting for {what}; last: {last}");
        }
        std::thread::sleep(Duration::from_millis(1000));
    }
}

fn status_where(
    c: &Compose,
    what: &str,
    timeout: Duration,
    ok: impl Fn(&Value) -> bool,
) -> Result<Value> {
    let mut seen = Value::Null;
    wait_for(what, timeout, || {
        let s = c.status()?;
        seen = s.clone();
        Ok(ok(&s).then_some(s))
    })
    .with_context(|| format!("last status: {seen}"))
}

fn build_images(env: &[(String, String)]) -> Result<()> {
    let script = repo().join("deploy/base/make-images.sh");
    let o = Command::new("bash")
        .arg(&script)
        .envs(env.iter().map(|(k, v)| (k, v)))
        .output()
        .context("cannot run deploy/base/make-images.sh")?;
    if !o.status.success() {
        bail!("make-images.sh failed:\n{}", output_text(&o));
    }
    Ok(())
}

#[test]
fn compose_stack_trains_scales_and_recovers() -> Result<()> {
    let explicit = std::env::var_os("WARPZONE_ROM").map(PathBuf::from);
    let rom = warpzone_common::rom::locate(explicit.as_deref())
        .context("the compose test mounts the ROM into the containers: run scripts/setup.sh")?;
    let rom_file = rom.path.canonicalize()?;
    // The containers expect the file under its canonical name in the mounted folder.
    anyhow::ensure!(
        rom_file
            .file_name()
            .is_some_and(|n| n == "super-mario-bros.nes"),
        "the ROM at {} must be named super-mario-bros.nes for the compose mount",
        rom_file.display()
    );
    let assets = rom_file
        .parent()
        .context("the ROM path has a folder")?
        .to_path_buf();
    let project = format!("wztest{}", std::process::id());
    let env: Vec<(String, String)> = [
        ("WARPZONE_IMAGE", "warpzone:compose-test"),
        (
            "WARPZONE_PROMETHEUS_IMAGE",
            "warpzone-prometheus:compose-test",
        ),
        ("WARPZONE_BASE_IMAGE", "warpzone-base:bookworm"),
        ("WARPZONE_BUILDER_IMAGE", "warpzone-builder:bookworm"),
        // A quicker build than release (Cargo.toml says what it keeps).
        ("WARPZONE_CARGO_PROFILE", "image-test"),
        ("WARPZONE_PRESET", "smoke"),
        ("WARPZONE_ACTORS", "4"),
        ("WARPZONE_EVAL_EVERY", "5"),
        ("WARPZONE_EVAL_EPISODES", "2"),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_owned(), v.to_owned()))
    .chain([("WARPZONE_ASSETS".to_owned(), assets.display().to_string())])
    .collect();

    let c = Compose::new(&project, env.clone())?;
    // WARPZONE_COMPOSE_REUSE_IMAGE=1 runs the stack on the image a previous run built
    // (iterating on the compose file or this test); CI always builds.
    if std::env::var_os("WARPZONE_COMPOSE_REUSE_IMAGE").is_none() {
        build_images(&env)?;
        c.run(&["build", "replay-server"])?;
        // Before the stack runs: an image build beside it (dpkg, layer commits) starved the
        // learner's health checks on a 2-core machine until Docker marked it unhealthy.
        c.run(&["--profile", "monitoring", "build", "prometheus"])?;
    }
    let minute = Duration::from_secs(60);

    // Two actors, smoke preset.
    c.run(&["up", "-d", "--scale", "actor=2"])?;
    let first = status_where(
        &c,
        "replay to fill and the learner to publish",
        4 * minute,
        |s| {
            num(s, &["replay", "size"]).unwrap_or(0) >= 200
                && num(s, &["learner", "weights_version"]).unwrap_or(0) >= 3
        },
    )
    .with_context(|| c.logs("learner"))?;
    let grown = status_where(&c, "replay to keep growing", 2 * minute, |s| {
        num(s, &["replay", "inserts_total"]) > num(&first, &["replay", "inserts_total"])
            && num(s, &["learner", "weights_version"])
                > num(&first, &["learner", "weights_version"])
    })?;
    eprintln!("compose: training with 2 actors: {first} then {grown}");
    assert_eq!(c.container_ids("actor")?.len(), 2);
    wait_for("actors to act with newer weights", 2 * minute, || {
        Ok(c.logs("actor")
            .contains("acting with newer weights")
            .then_some(()))
    })?;
    // Continuous evaluation: one report folder per evaluated version, best.json on top.
    wait_for("the evaluator's report", 4 * minute, || {
        let listing = c.evaluator_files("/runs/eval/best.json /runs/eval/v*/report.json")?;
        Ok((listing.contains("best.json") && listing.contains("/report.json")).then_some(()))
    })
    .with_context(|| c.logs("evaluator"))?;
    monitoring(&c)?;

    // Scale to 4 actors: the new two name themselves after their containers. `--no-deps`:
    // this step is about actors, and docker-compose v1 fails at once, without waiting, when a
    // running dependency's last health checks failed; whether training goes on is checked
    // below through status.
    c.run(&[
        "up",
        "-d",
        "--no-recreate",
        "--no-deps",
        "--scale",
        "actor=4",
        "actor",
    ])
    .with_context(|| c.health("learner"))?;
    let ids = wait_for("4 running actors", 2 * minute, || {
        let ids = c.container_ids("actor")?;
        Ok((ids.len() == 4).then_some(ids))
    })?;
    // Every actor, the two new ones too, connected and acts with the learner's weights.
    wait_for("all 4 actors to stream", 2 * minute, || {
        for id in &ids {
            let o = Command::new("docker").args(["logs", id]).output()?;
            let log = output_text(&o);
            if !(log.contains("connected to the replay server")
                && log.contains("first weights received"))
            {
                return Ok(None);
            }
        }
        Ok(Some(()))
    })?;
    let before_kill = status_where(&c, "inserts from 4 actors", 2 * minute, |s| {
        num(s, &["replay", "inserts_total"]) > num(&grown, &["replay", "inserts_total"])
    })?;

    eprintln!("compose: 4 actors streaming: {before_kill}");
    // Kill one actor container outright: training goes on with the others.
    let out = Command::new("docker").args(["kill", &ids[0]]).output()?;
    assert!(out.status.success(), "docker kill: {}", output_text(&out));
    let after_kill = status_where(&c, "training to go on after the kill", 2 * minute, |s| {
        num(s, &["replay", "inserts_total"]).unwrap_or(0)
            > num(&before_kill, &["replay", "inserts_total"]).unwrap_or(0) + 200
            && num(s, &["learner", "weights_version"])
                > num(&before_kill, &["learner", "weights_version"])
    })?;

    eprintln!("compose: after killing {}: {after_kill}", ids[0]);
    // Restart the replay server: it checkpoints on SIGTERM and restores at start.
    c.run(&["restart", "replay-server"])?;
    let restored = status_where(
        &c,
        "the replay server to restore its checkpoint",
        3 * minute,
        |s| num(s, &["replay", "restored_items"]).unwrap_or(0) > 0,
    )?;
    let restored_items = num(&restored, &["replay", "restored_items"]).unwrap_or(0);
    // Every transition it held is back (eviction can only have happened at capacity).
    let held = num(&after_kill, &["replay", "size"]).unwrap_or(0);
    assert!(
        restored_items >= held.min(20_000),
        "restored {restored_items} items, but the server held {held} before the restart"
    );
    // The actors' episodes in progress came back too, so they go on without restarting.
    let restored_streams = num(&restored, &["replay", "restored_streams"]).unwrap_or(0);
    assert!(
        restored_streams > 0,
        "the restarted server restored no open streams: {restored}"
    );
    eprintln!("compose: replay server restarted: {restored}");
    // Actors reconnect and stream again.
    let inserts = num(&restored, &["replay", "inserts_total"]);
    status_where(
        &c,
        "actors to stream into the restarted server",
        3 * minute,
        |s| num(s, &["replay", "inserts_total"]) > inserts,
    )
    .with_context(|| c.logs("actor"))?;
    drop(c);
    ppo_without_replay(&project, env.clone())?;
    neat_without_replay(&project, env)
}

/// The `monitoring` profile: Prometheus (built from deploy/prometheus/) scrapes every
/// component of the running stack, both actors found through Docker's DNS, and holds their
/// samples: asked with `promtool` inside its container, on the compose network.
fn monitoring(c: &Compose) -> Result<()> {
    let prom = |args: &[&str]| -> Result<String> {
        let mut all = vec!["--profile", "monitoring"];
        all.extend_from_slice(args);
        c.run(&all)
    };
    prom(&["up", "-d", "--no-deps", "prometheus"])?;
    let query = |q: &str| {
        prom(&[
            "exec",
            "-T",
            "prometheus",
            "promtool",
            "query",
            "instant",
            "http://127.0.0.1:9090",
            q,
        ])
    };
    // `up{instance="actor:9103"...} => 1 @[...]`: one line per target, 1 when scraped.
    let up = wait_for(
        "prometheus to scrape every component",
        Duration::from_secs(180),
        || {
            let text = query("up")?;
            let healthy = |job: &str| {
                text.lines()
                    .filter(|l| l.contains(&format!("job=\"{job}\"")) && l.contains("=> 1 @"))
                    .count()
            };
            let all = healthy("replay-server") == 1
                && healthy("learner") == 1
                && healthy("actor") == 2
                && healthy("evaluator") == 1;
            Ok(all.then_some(text))
        },
    )
    .with_context(|| c.logs("prometheus"))?;
    eprintln!("compose: prometheus scrapes:\n{up}");
    // Samples of each component's own series, histograms included.
    for (q, what) in [
        ("sum(warpzone_actor_agent_steps_total)", "actor agent steps"),
        (
            "sum(warpzone_replay_insert_seconds_count)",
            "replay insert timings",
        ),
        (
            "warpzone_learner_update_seconds_count",
            "learner update timings",
        ),
        ("warpzone_evaluator_evaluations_total", "evaluations"),
    ] {
        let v = wait_for(what, Duration::from_secs(120), || {
            let text = query(q)?;
            let value = text.lines().find_map(|l| {
                l.split("=> ")
                    .nth(1)?
                    .split_whitespace()
                    .next()?
                    .parse::<f64>()
                    .ok()
            });
            Ok(value.filter(|v| *v > 0.0))
        })?;
        eprintln!("compose: prometheus has {what}: {q} = {v}");
    }
    prom(&["rm", "--stop", "--force", "prometheus"])?;
    Ok(())
}

/// The same file with a PPO preset and no replay server (`up --no-deps`): the actor streams
/// rollout segments to the learner, which publishes new versions; the evaluator plays them.
fn ppo_without_replay(project: &str, mut env: Vec<(String, String)>) -> Result<()> {
    for (k, v) in env.iter_mut() {
        match k.as_str() {
            "WARPZONE_PRESET" => *v = "ppo-tiles-1-1".into(),
            "WARPZONE_ACTORS" => *v = "1".into(),
            _ => {}
        }
    }
    let mut c = Compose::new(&format!("{project}ppo"), env)?;
    c.status_from = "learner";
    let minute = Duration::from_secs(60);
    // `--no-deps` skips the certs service: make the secrets first, as the compose file says.
    c.run(&["run", "--rm", "certs"])?;
    c.run(&["up", "-d", "--no-deps", "learner", "actor", "evaluator"])?;
    let first = status_where(&c, "the ppo learner to publish", 4 * minute, |s| {
        num(s, &["learner", "weights_version"]).unwrap_or(0) >= 3
    })
    .with_context(|| format!("{}\n{}", c.logs("learner"), c.logs("actor")))?;
    assert!(
        c.container_ids("replay-server")?.is_empty(),
        "a replay server runs in the ppo stack"
    );
    assert!(
        first.get("replay_error").is_some(),
        "no replay server should answer: {first}"
    );
    status_where(&c, "ppo versions to keep coming", 2 * minute, |s| {
        num(s, &["learner", "weights_version"]) > num(&first, &["learner", "weights_version"])
    })?;
    wait_for("the evaluator's report of ppo weights", 4 * minute, || {
        let listing = c.evaluator_files("/runs/eval/v*/report.json")?;
        Ok(listing.contains("/report.json").then_some(()))
    })
    .with_context(|| c.logs("evaluator"))?;
    eprintln!("compose: ppo without replay: {first}");
    Ok(())
}

/// The same file with the NEAT preset, the learner and one actor (`up --no-deps`): the
/// learner leases genomes, the actor scores them and generations complete.
fn neat_without_replay(project: &str, mut env: Vec<(String, String)>) -> Result<()> {
    for (k, v) in env.iter_mut() {
        match k.as_str() {
            "WARPZONE_PRESET" => *v = "neat-1-1".into(),
            "WARPZONE_ACTORS" => *v = "1".into(),
            _ => {}
        }
    }
    let c = Compose::new(&format!("{project}neat"), env)?;
    let minute = Duration::from_secs(60);
    c.run(&["run", "--rm", "certs"])?;
    c.run(&["up", "-d", "--no-deps", "learner", "actor"])?;
    wait_for("two neat generations", 5 * minute, || {
        let logs = c.logs("learner");
        Ok((logs.matches("generation done").count() >= 2).then_some(()))
    })
    .with_context(|| format!("{}\n{}", c.logs("learner"), c.logs("actor")))?;
    assert!(
        c.container_ids("replay-server")?.is_empty(),
        "a replay server runs in the neat stack"
    );
    eprintln!("compose: neat without replay: two generations done");
    Ok(())
}
