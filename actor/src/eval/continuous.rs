//! Continuous evaluation: one evaluation per Nth new weights version until shut down,
//! logged to TensorBoard, reported to the learner, the best version's weights kept, and
//! the best few kept as candidates for the final selection ([`super::select`]).
//!
//! Each version is screened under exploration draws of its own (seeded by its version), so
//! a later evaluation of the same weights with the configured seed, as the experiment
//! runner's, replays none of the episodes that chose them.

use serde::{Deserialize, Serialize};
use warpzone_emu::Rom;
use warpzone_policy::model::ModelConfig;
use warpzone_policy::weights::{WeightsClient, WeightsSnapshot};

use super::EvalError;
use super::config::{Continuous, EvalConfig};
use super::job::{Job, run_blocking};
use super::learner::report_eval_episodes;
use super::metrics::EvalMetrics;
use super::report::{BaselineSummary, EvalReport, write_file};
use super::select::{Candidates, Screening};

/// Best evaluation so far (continuous mode), written as `best.json` next to `best.safetensors`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BestRecord {
    /// Weights version evaluated.
    pub version: u64,
    /// Its mean episode return.
    pub reward_mean: f64,
    /// Its win rate (episodes reaching the flag), in [0, 1].
    pub win_rate: f64,
    /// Its report folder (`<out_dir>/vNNNNNN`).
    pub report_dir: String,
}

/// Follows the learner's weight versions, reconnecting with backoff when it goes away.
struct VersionFeed<'a> {
    addr: &'a str,
    backoff: &'a crate::config::Backoff,
    client: WeightsClient,
    watch: Option<warpzone_policy::weights::WeightsWatch>,
    pending: Option<WeightsSnapshot>,
    attempt: u32,
}

impl VersionFeed<'_> {
    /// The next snapshot: the first one handed in, then each the watch delivers.
    async fn next(&mut self, version: u64) -> WeightsSnapshot {
        use futures::StreamExt;
        if let Some(s) = self.pending.take() {
            return s;
        }
        loop {
            let next = match self.watch.as_mut() {
                Some(w) => w.next().await,
                None => None,
            };
            match next {
                Some(Ok(s)) => {
                    self.attempt = 0;
                    return s;
                }
                other => {
                    if let Some(Err(e)) = other {
                        tracing::warn!(error = %e, "weight watch failed, reconnecting");
                    }
                    // Reconnect backoff after the learner went away.
                    tokio::time::sleep(self.backoff.delay(self.attempt)).await;
                    self.attempt = self.attempt.saturating_add(1);
                    if let Ok(c) = WeightsClient::connect(self.addr).await {
                        self.client = c;
                    }
                    self.watch = self.client.watch(version).await.ok();
                }
            }
        }
    }
}

/// What the loop carries from one evaluation to the next.
#[derive(Default)]
struct Progress {
    baseline: Option<BaselineSummary>,
    history: Vec<(f64, f64)>,
    best: Option<BestRecord>,
    last: Option<EvalReport>,
    /// Versions seen, evaluated or not (every Nth is evaluated).
    seen: u64,
    done: u64,
    version: u64,
}

pub(super) async fn continuous(
    cfg: &EvalConfig,
    cont: &Continuous,
    rom: &Rom,
    addr: &str,
    mut client: WeightsClient,
    first: WeightsSnapshot,
    metrics: &EvalMetrics,
) -> Result<EvalReport, EvalError> {
    let mut tb = open_tensorboard(cont)?;
    let watch = client.watch(0).await.ok();
    let mut feed = VersionFeed {
        addr,
        backoff: &cfg.backoff,
        client,
        watch,
        pending: Some(first),
        attempt: 0,
    };
    let mut p = Progress::default();
    let mut candidates = match &cfg.out_dir {
        Some(d) => Some(Candidates::open(d, cfg.selection.candidates)?),
        None => None,
    };
    loop {
        let snap = feed.next(p.version).await;
        if !is_due(&mut p, cont, &snap) {
            continue;
        }
        let dir = cfg
            .out_dir
            .as_ref()
            .map(|d| d.join(format!("v{:06}", snap.version)));
        let r = evaluate(cfg, rom, addr, &snap, &p, dir.clone(), metrics).await?;
        p.baseline = r.baseline.clone();
        p.history.push((snap.version as f64, r.reward.mean));
        // Kept before the next await, where a shutdown may drop this loop.
        keep_best(cfg, &mut p.best, &snap, &r, dir.as_deref())?;
        if let Some(c) = candidates.as_mut() {
            c.offer(
                snap.version,
                snap.agent_steps,
                &snap.safetensors,
                Screening::from(&r),
            )?;
        }
        log_scalars(tb.as_mut(), &snap, &r);
        // Evaluation episodes drive the learner's best-checkpoint selection.
        report_eval_episodes(&mut feed.client, &r).await;
        p.last = Some(r);
        p.done += 1;
        if cont.max_evaluations.is_some_and(|m| p.done >= m) {
            break;
        }
    }
    p.last.ok_or(EvalError::Shutdown)
}

fn open_tensorboard(
    cont: &Continuous,
) -> Result<Option<warpzone_telemetry::EventWriter>, EvalError> {
    let Some(d) = &cont.tensorboard_dir else {
        return Ok(None);
    };
    warpzone_telemetry::EventWriter::create(d)
        .map(Some)
        .map_err(|e| EvalError::Write {
            path: d.clone(),
            source: std::io::Error::other(e.to_string()),
        })
}

/// Whether `snap` is evaluated: a new version, every Nth one, for the model evaluated first.
fn is_due(p: &mut Progress, cont: &Continuous, snap: &WeightsSnapshot) -> bool {
    if snap.version <= p.version && p.seen > 0 {
        return false;
    }
    p.version = snap.version;
    p.seen += 1;
    if !(p.seen - 1).is_multiple_of(cont.every_nth) {
        return false;
    }
    if snap.model_config != first_model(&p.last, snap) {
        tracing::error!(got = %snap.model_config.to_json(), "refusing weights for another model");
        return false;
    }
    true
}

async fn evaluate(
    cfg: &EvalConfig,
    rom: &Rom,
    addr: &str,
    snap: &WeightsSnapshot,
    p: &Progress,
    dir: Option<std::path::PathBuf>,
    metrics: &EvalMetrics,
) -> Result<EvalReport, EvalError> {
    let mut cfg = cfg.clone();
    cfg.seed = cfg.screening_seed(snap.version);
    let job = Job {
        cfg,
        rom: rom.clone(),
        weights: Some(snap.safetensors.to_vec()),
        model: Some(snap.model_config.clone()),
        policy: format!("learner {addr}"),
        version: Some(snap.version),
        baseline: p.baseline.clone(),
        out_dir: dir,
        history: p.history.clone(),
    };
    let r = run_blocking(job, metrics).await?;
    tracing::info!(
        version = snap.version,
        reward = r.reward.mean,
        win_rate = r.win_rate,
        "evaluated"
    );
    Ok(r)
}

/// At the agent steps the learner had seen when it exported the weights, so the curve
/// lines up with train's and the learner's; the version is a series of its own.
fn log_scalars(
    tb: Option<&mut warpzone_telemetry::EventWriter>,
    snap: &WeightsSnapshot,
    r: &EvalReport,
) {
    let Some(w) = tb else { return };
    let _ = w.scalars(
        snap.agent_steps,
        &[
            ("eval/weights_version", snap.version as f64),
            ("eval/reward_mean", r.reward.mean),
            ("eval/reward_std", r.reward.std),
            ("eval/win_rate", r.win_rate),
            ("eval/final_x_mean", r.final_x.mean),
            ("eval/speed", r.speed.mean),
        ],
    );
    let _ = w.flush();
}

/// Flags first (the point is to clear the stage), then reward; the weights saved are the
/// very version evaluated, not whatever the learner holds by the time it is done.
fn keep_best(
    cfg: &EvalConfig,
    best: &mut Option<BestRecord>,
    snap: &WeightsSnapshot,
    r: &EvalReport,
    dir: Option<&std::path::Path>,
) -> Result<(), EvalError> {
    let better = best
        .as_ref()
        .is_none_or(|b| (r.win_rate, r.reward.mean) > (b.win_rate, b.reward_mean));
    let Some(out) = cfg.out_dir.as_ref().filter(|_| better) else {
        return Ok(());
    };
    let b = BestRecord {
        version: snap.version,
        reward_mean: r.reward.mean,
        win_rate: r.win_rate,
        report_dir: dir.map(|d| d.display().to_string()).unwrap_or_default(),
    };
    write_file(&out.join("best.safetensors"), &snap.safetensors)?;
    write_file(
        &out.join("best.json"),
        &serde_json::to_vec_pretty(&b).unwrap_or_default(),
    )?;
    *best = Some(b);
    Ok(())
}

fn first_model(last: &Option<EvalReport>, snap: &WeightsSnapshot) -> ModelConfig {
    // The first evaluated version fixes the model; later versions must keep it.
    last.as_ref()
        .and_then(|r| r.model.as_ref())
        .and_then(|m| serde_json::from_str(m).ok())
        .unwrap_or_else(|| snap.model_config.clone())
}
