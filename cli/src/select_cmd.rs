//! `warpzone select`: the final selection of a run's continuous evaluation (the
//! best-screened versions replay fresh episodes; the best is exported as
//! `eval/selected.safetensors`). `warpzone train` runs it once training has stopped; the
//! command reruns it on a finished run, e.g. with more episodes.

use crate::config::RunConfig;
use crate::env_cmd::load_rom;
use anyhow::{Context, Result, bail};
use clap::Args;
use std::path::{Path, PathBuf};
use warpzone_actor::eval::EvalConfig;
use warpzone_actor::eval::select::{self, SelectionReport};
use warpzone_emu::Rom;

#[derive(Args, Debug)]
pub struct SelectArgs {
    /// The run: a folder made by `warpzone train` or `warpzone experiment run`.
    #[arg(long, value_name = "RUN_DIR")]
    run: PathBuf,
    /// Episodes per candidate (default: the run's eval.selection.episodes).
    #[arg(long)]
    episodes: Option<usize>,
}

pub fn run(rom: Option<&Path>, a: &SelectArgs) -> Result<()> {
    let config = a.run.join("config.toml");
    if !config.is_file() {
        bail!(
            "{} is not a run directory (no config.toml): pass a folder that `warpzone train` or `warpzone experiment run` made",
            a.run.display()
        );
    }
    let cfg = RunConfig::read(&config)
        .with_context(|| format!("cannot read the run's {}", config.display()))?;
    let mut e = cfg.eval;
    if let Some(n) = a.episodes {
        if n == 0 {
            bail!("--episodes must be at least 1");
        }
        e.selection.episodes = n;
    }
    let rom = load_rom(rom)?;
    // Ctrl-C stops after the candidates being played, exporting nothing.
    let cancel = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let set = cancel.clone();
    let rt = crate::rt::runtime()?;
    rt.spawn(async move {
        crate::rt::shutdown_signal().await;
        set.store(true, std::sync::atomic::Ordering::SeqCst);
    });
    if select_run(&a.run, &e, &rom, &cancel)?.is_none() {
        bail!(
            "{} has no selection candidates (no {}): the continuous evaluator keeps them while a run trains with eval.selection.candidates > 0",
            a.run.join("eval").display(),
            select::CANDIDATES_FILE
        );
    }
    Ok(())
}

/// Plays the selection of `run`'s candidates with its eval config `e` on every core,
/// printing a line per candidate; `None` when the run kept no candidates. `cancel` stops
/// it (an error saying how to rerun it).
pub fn select_run(
    run: &Path,
    e: &EvalConfig,
    rom: &Rom,
    cancel: &std::sync::atomic::AtomicBool,
) -> Result<Option<SelectionReport>> {
    let out = run.join("eval");
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    if !out.join(select::CANDIDATES_FILE).is_file() {
        eprintln!(
            "selection: no candidates in {} (no screening evaluation finished while it trained)",
            out.display()
        );
        return Ok(None);
    }
    eprintln!(
        "selection: each candidate in {} plays {} episodes at epsilon {}",
        out.join(select::CANDIDATES_DIR).display(),
        e.selection.episodes,
        e.epsilon
    );
    let started = std::time::Instant::now();
    let r = select::select(e, rom, &out, threads, cancel, |done, all, s| {
        eprintln!(
            "selection [{done}/{all}] v{}: {}/{} flags, max x {:.0} +- {:.0} (screening: {:.0}% flags)",
            s.candidate.version,
            s.flags,
            e.selection.episodes,
            s.max_x.mean,
            s.max_x.std,
            100.0 * s.candidate.win_rate
        );
    });
    let r = match r {
        Err(warpzone_actor::eval::EvalError::Shutdown) => bail!(
            "the selection was interrupted, nothing exported: rerun it with `warpzone select --run {}`",
            run.display()
        ),
        r => r.with_context(|| format!("the selection in {} failed", out.display()))?,
    };
    if let Some(r) = &r {
        eprintln!(
            "selection: v{} exported as {} ({:.0} s); scores in {}",
            r.chosen,
            out.join(select::SELECTED_FILE).display(),
            started.elapsed().as_secs_f64(),
            out.join(select::SELECTION_FILE).display()
        );
    }
    Ok(r)
}
