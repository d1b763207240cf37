//! `warpzone select`: the final selection of a run's continuous evaluation (the
//! best-screened versions replay fresh episodes; the best is exported as
//! `eval/selected.safetensors`). `warpzone train` runs it once training has stopped; the
//! command reruns it on a finished run, e.g. with more episodes.

use crate::config::{ConfigArgs, RunConfig};
use crate::env_cmd::load_rom;
use anyhow::{Context, Result, bail};
use clap::Args;
use std::path::{Path, PathBuf};
use warpzone_actor::eval::EvalConfig;
use warpzone_actor::eval::select::{self, SelectionReport};
use warpzone_emu::Rom;

#[derive(Args, Debug)]
pub struct SelectArgs {
    /// The run: a folder made by `warpzone train` or `warpzone experiment run` (its
    /// config.toml and eval/; a preset, as WARPZONE_PRESET sets in a container, is not read).
    #[arg(long, value_name = "RUN_DIR", conflicts_with_all = ["eval_dir", "config", "set"])]
    run: Option<PathBuf>,
    /// Instead of --run: a continuous evaluator's --out folder (a deployment's), with the
    /// config it ran (--preset, --config, --set).
    #[arg(long, value_name = "DIR")]
    eval_dir: Option<PathBuf>,
    #[command(flatten)]
    config: ConfigArgs,
    /// Episodes per candidate (default: the config's eval.selection.episodes).
    #[arg(long)]
    episodes: Option<usize>,
}

pub fn run(rom: Option<&Path>, a: &SelectArgs) -> Result<()> {
    let (mut e, out) = match (&a.run, &a.eval_dir) {
        (Some(run), _) => (crate::watch::read_run_config(run)?.eval, run.join("eval")),
        (None, Some(dir)) => (
            RunConfig::load(&a.config, Some("ddqn-1-1"))?.eval,
            dir.clone(),
        ),
        (None, None) => bail!(
            "say which candidates: --run RUN_DIR (a trained run), or --eval-dir DIR with --preset/--config (a continuous evaluator's --out folder)"
        ),
    };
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
    if select_in(&out, &e, &rom, &cancel)?.is_none() {
        bail!(
            "{} has no selection candidates (no {}): the continuous evaluator keeps them while it runs with eval.selection.candidates > 0",
            out.display(),
            select::CANDIDATES_FILE
        );
    }
    Ok(())
}

/// [`select_in`] the run directory `run`'s eval/.
pub fn select_run(
    run: &Path,
    e: &EvalConfig,
    rom: &Rom,
    cancel: &std::sync::atomic::AtomicBool,
) -> Result<Option<SelectionReport>> {
    select_in(&run.join("eval"), e, rom, cancel)
}

/// Plays the selection of the candidates in the evaluator folder `out` with the eval
/// config `e` on every core, printing a line per candidate; `None` when none were kept.
/// `cancel` stops it (an error saying how to rerun it).
fn select_in(
    out: &Path,
    e: &EvalConfig,
    rom: &Rom,
    cancel: &std::sync::atomic::AtomicBool,
) -> Result<Option<SelectionReport>> {
    let out = out.to_owned();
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
            "the selection was interrupted, nothing exported: rerun it with `warpzone select` (--run RUN_DIR, or --eval-dir {})",
            out.display()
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
