//! What `warpzone train` shows while it runs: the run's clock against its time limit, the
//! actors' episode logs as they grow, the replay server's counters and the learner's
//! metrics and the evaluator's newest report, shown every `run.progress_every_s` and written
//! as tensorboard scalars. On a terminal the line is redrawn in place (indicatif) and holds
//! the fields that fit its width, most wanted first; in a log it is one full line a report.

use super::Plan;
use super::supervisor::Addrs;
use anyhow::Result;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::{Duration, Instant};
use warpzone_learner::status::StatusClient;
use warpzone_proto::v1::{InfoResponse, LearnerStatusReply};
use warpzone_replay::client::ReplayClient;

/// Time since the children started, against `run.minutes` (none: until Ctrl-C).
pub(super) struct RunClock {
    t0: Instant,
    limit: Option<Duration>,
}

impl RunClock {
    fn start(minutes: f64) -> Self {
        let limit = (minutes > 0.0).then(|| Duration::from_secs_f64(minutes * 60.0));
        RunClock {
            t0: Instant::now(),
            limit,
        }
    }

    pub(super) fn elapsed(&self) -> Duration {
        self.t0.elapsed()
    }

    pub(super) fn timed_out(&self) -> bool {
        self.limit.is_some_and(|l| self.t0.elapsed() >= l)
    }

    /// `mm:ss`, with a bar up to the limit when there is one.
    fn show(&self) -> String {
        clock(self.t0.elapsed(), self.limit)
    }
}

fn clock(elapsed: Duration, limit: Option<Duration>) -> String {
    let fmt = |d: Duration| format!("{:02}:{:02}", d.as_secs() / 60, d.as_secs() % 60);
    match limit {
        Some(l) => {
            let frac = (elapsed.as_secs_f64() / l.as_secs_f64()).min(1.0);
            let filled = (frac * 20.0) as usize;
            format!(
                "{} {}{} {}",
                fmt(elapsed),
                "#".repeat(filled),
                "-".repeat(20 - filled),
                fmt(l)
            )
        }
        None => fmt(elapsed),
    }
}

/// One finished training episode, as an actor logged it.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Episode {
    /// The run's agent steps (all actors) when it was read: the x axis of its scalars.
    pub global_step: u64,
    pub ret: f64,
    pub length: u64,
    pub max_x: u64,
    pub flag: bool,
}

/// The actors' episodes so far, totalled from their episode logs.
#[derive(Default)]
pub(super) struct EpisodeTail {
    offsets: Vec<u64>,
    /// Each actor's newest `actor_step` (its own agent steps).
    actor_steps: Vec<u64>,
    pub(super) episodes: u64,
    pub(super) best_x: u64,
    pub(super) flags: u64,
    frames: u64,
    /// Episodes read by the last poll, for the TensorBoard charts.
    pub(super) fresh: Vec<Episode>,
}

impl EpisodeTail {
    /// Agent steps of the whole fleet up to each actor's newest finished episode.
    pub(super) fn agent_steps(&self) -> u64 {
        self.actor_steps.iter().sum()
    }

    /// Reads lines appended to the actors' episode logs since the last call.
    fn poll(&mut self, logs: &[PathBuf]) {
        self.offsets.resize(logs.len(), 0);
        self.actor_steps.resize(logs.len(), 0);
        self.fresh.clear();
        for (a, (p, off)) in logs.iter().zip(self.offsets.iter_mut()).enumerate() {
            let Ok(mut f) = std::fs::File::open(p) else {
                continue;
            };
            use std::io::{Read, Seek, SeekFrom};
            if f.seek(SeekFrom::Start(*off)).is_err() {
                continue;
            }
            let mut buf = String::new();
            if f.read_to_string(&mut buf).is_err() {
                continue;
            }
            // Only whole lines; a partial last line is read next time.
            let whole = buf.rfind('\n').map_or(0, |i| i + 1);
            *off += whole as u64;
            for line in buf[..whole].lines() {
                let Ok(v) = serde_json::from_str::<serde_json::Value>(line) else {
                    continue;
                };
                self.episodes += 1;
                let x = v.get("max_x").and_then(|x| x.as_u64()).unwrap_or(0);
                self.best_x = self.best_x.max(x);
                if v.get("flag").and_then(|f| f.as_bool()) == Some(true) {
                    self.flags += 1;
                }
                self.frames += v.get("frames").and_then(|f| f.as_u64()).unwrap_or(0);
                let step = v.get("actor_step").and_then(|s| s.as_u64()).unwrap_or(0);
                self.actor_steps[a] = self.actor_steps[a].max(step);
                self.fresh.push(Episode {
                    global_step: self.actor_steps.iter().sum(),
                    ret: v.get("return").and_then(|r| r.as_f64()).unwrap_or(f64::NAN),
                    length: v.get("length").and_then(|l| l.as_u64()).unwrap_or(0),
                    max_x: x,
                    flag: v.get("flag").and_then(|f| f.as_bool()) == Some(true),
                });
            }
        }
    }
}

/// What one report shows.
#[derive(Debug, Clone, Default, PartialEq)]
pub(super) struct Status {
    pub steps_per_s: f64,
    pub frames_per_s: f64,
    pub updates_per_s: f64,
    /// Replay size and realised samples per insert; none for PPO, which has no replay.
    pub replay: Option<(u64, Option<f64>)>,
    /// PPO's segments dropped as stale (more telling than replay there).
    pub stale: f64,
    pub episodes: u64,
    pub best_x: u64,
    pub flags: u64,
    /// The newest evaluation: mean max x and flag rate.
    pub eval: Option<(f64, f64)>,
    pub loss: f64,
    pub version: u64,
    /// A NEAT run: `version` is the generation and `updates_per_s` generations per second;
    /// it has no replay, segments, loss or evaluator.
    pub neat: bool,
}

impl Status {
    /// Each field in display order, with its priority (0 is kept longest on a narrow
    /// terminal): throughput first, then whether the agent gets anywhere.
    fn fields(&self) -> Vec<(u8, String)> {
        if self.neat {
            return vec![
                (0, format!("{:.0} steps/s", self.steps_per_s)),
                (3, format!("{:.0} frames/s", self.frames_per_s)),
                (1, format!("gen {}", self.version)),
                (4, format!("{:.1} gen/min", self.updates_per_s * 60.0)),
                (5, format!("games {}", self.episodes)),
                (2, format!("best x {}", self.best_x)),
                (1, format!("flags {}", self.flags)),
            ];
        }
        let data = match self.replay {
            Some((size, spi)) => format!(
                "replay {size} spi {}",
                spi.map_or_else(|| "-".to_owned(), |r| format!("{r:.2}"))
            ),
            None => format!("stale {:.0}", self.stale),
        };
        let eval = self.eval.map_or_else(
            || "eval -".to_owned(),
            |(x, f)| format!("eval x {x:.0} flags {:.0}%", f * 100.0),
        );
        vec![
            (0, format!("{:.0} steps/s", self.steps_per_s)),
            (3, format!("{:.0} frames/s", self.frames_per_s)),
            (4, format!("{:.1} upd/s", self.updates_per_s)),
            (6, data),
            (5, format!("ep {}", self.episodes)),
            (2, format!("best x {}", self.best_x)),
            (1, format!("flags {}", self.flags)),
            (2, eval),
            (7, format!("loss {:.4}", self.loss)),
            (8, format!("v{}", self.version)),
        ]
    }

    /// The fields that fit in `width` columns, in display order, the least wanted dropped
    /// first.
    pub(super) fn fit(&self, width: usize) -> String {
        const SEP: &str = "  ";
        let fields = self.fields();
        let mut order: Vec<usize> = (0..fields.len()).collect();
        order.sort_by_key(|&i| fields[i].0);
        let mut keep = vec![false; fields.len()];
        let mut used = 0;
        for i in order {
            let add = fields[i].1.len() + if used == 0 { 0 } else { SEP.len() };
            if used + add <= width {
                keep[i] = true;
                used += add;
            }
        }
        let kept: Vec<&str> = fields
            .iter()
            .zip(keep)
            .filter(|(_, k)| *k)
            .map(|(f, _)| f.1.as_str())
            .collect();
        kept.join(SEP)
    }
}

/// What the run is measured against, for the bar and the ETA.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Budget {
    AgentSteps(u64),
    Seconds(u64),
    Generations(u64),
    None,
}

/// How long connecting to the learner, or one status call, may take before the line shows
/// zeros for this report.
const STATUS_TIMEOUT: Duration = Duration::from_secs(2);
/// Columns the bar's template takes before the fields (see [`bar_style`]).
const BAR_PREFIX: usize = "00:00:00 [############] 100% eta 00:00:00 ".len();
const CLOCK_PREFIX: usize = "00:00:00 ".len();

fn bar_style(budget: Budget) -> ProgressStyle {
    let template = match budget {
        Budget::None => "{elapsed_precise} {msg}",
        _ => "{elapsed_precise} [{bar:12}] {percent:>3}% eta {eta_precise} {msg}",
    };
    ProgressStyle::with_template(template)
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("#>-")
}

/// The progress display and the sources it reads.
pub(super) struct Progress {
    pub(super) clock: RunClock,
    tail: EpisodeTail,
    episode_logs: Vec<PathBuf>,
    eval_dir: PathBuf,
    rt: tokio::runtime::Runtime,
    /// None when the replay server could not be reached: the line then shows zeros.
    client: Option<ReplayClient>,
    /// The learner's status RPC; connected again on the next tick when it does not answer.
    learner: Option<StatusClient>,
    learner_addr: String,
    /// On a terminal, the redrawn line; in a log, none (one line per report).
    bar: Option<ProgressBar>,
    budget: Budget,
    every: Duration,
    pub(super) frame_skip: u32,
    neat: bool,
    last_print: Instant,
    last_inserts: u64,
    last_updates: f64,
    last_t: Instant,
    /// The newest evaluation report already written to TensorBoard.
    last_eval: Option<String>,
    tb: Option<warpzone_telemetry::EventWriter>,
}

impl Progress {
    /// Starts the run's clock and connects to the replay server.
    pub(super) fn new(plan: &Plan, addrs: &Addrs) -> Result<Self> {
        let clock = RunClock::start(plan.cfg.run.minutes);
        let rt = crate::rt::runtime()?;
        let client = rt
            .block_on(ReplayClient::connect(format!("http://{}", addrs.replay)))
            .ok();
        let neat = plan.neat();
        let generations = plan.cfg.learner.neat.generations.filter(|_| neat);
        let budget = match (
            plan.cfg.run.max_agent_steps,
            generations,
            plan.cfg.run.minutes,
        ) {
            (Some(n), _, _) => Budget::AgentSteps(n),
            (None, Some(g), _) => Budget::Generations(g),
            (None, None, m) if m > 0.0 => Budget::Seconds((m * 60.0).round() as u64),
            _ => Budget::None,
        };
        let bar = std::io::stderr().is_terminal().then(|| {
            let len = match budget {
                Budget::AgentSteps(n) | Budget::Seconds(n) | Budget::Generations(n) => n,
                Budget::None => 0,
            };
            let b = ProgressBar::with_draw_target(Some(len), ProgressDrawTarget::stderr());
            b.set_style(bar_style(budget));
            b
        });
        let now = Instant::now();
        Ok(Progress {
            clock,
            tail: EpisodeTail::default(),
            episode_logs: plan.episode_logs.clone(),
            eval_dir: plan.run_dir.join("eval"),
            rt,
            client,
            learner: None,
            learner_addr: format!("http://{}", addrs.learner),
            bar,
            budget,
            every: Duration::from_secs_f64(plan.cfg.run.progress_every_s),
            frame_skip: plan.cfg.env.frame_skip,
            neat,
            last_print: now,
            last_inserts: 0,
            last_updates: 0.0,
            last_t: now,
            last_eval: None,
            tb: warpzone_telemetry::EventWriter::create(&plan.run_dir.join("tensorboard"))
                .map_err(|e| tracing::warn!(error = %e, "no tensorboard scalars from train"))
                .ok(),
        })
    }

    /// A message for the person watching: above the redrawn line on a terminal.
    pub(super) fn println(&self, msg: &str) {
        match &self.bar {
            Some(b) => b.println(msg),
            None => eprintln!("{msg}"),
        }
    }

    /// Reports when `run.progress_every_s` has passed since the last report.
    pub(super) fn tick(&mut self) {
        if self.last_print.elapsed() < self.every {
            return;
        }
        self.last_print = Instant::now();
        self.tail.poll(&self.episode_logs);
        let info = self.replay_info();
        let m = self.learner_status().unwrap_or_else(|| LearnerStatusReply {
            loss: f64::NAN,
            mean_q: f64::NAN,
            ..Default::default()
        });
        // Without a replay server (PPO), the steps the learner has learned from count instead.
        let (size, inserts) = info
            .as_ref()
            .map_or((0, m.samples), |i| (i.size, i.inserts_total));
        let updates = m.updates as f64;
        let dt = self.last_t.elapsed().as_secs_f64().max(1e-9);
        let steps_per_s = inserts.saturating_sub(self.last_inserts) as f64 / dt;
        let updates_per_s = (updates - self.last_updates).max(0.0) / dt;
        self.last_inserts = inserts;
        self.last_updates = updates;
        self.last_t = Instant::now();
        let ratio = info.as_ref().and_then(|i| {
            warpzone_replay::table::realised_ratio(i.samples_total, i.inserts_total, i.min_size)
        });
        let eval = newest_eval(&self.eval_dir);
        self.log_scalars(&TickScalars {
            agent_steps: inserts,
            ratio,
            size,
            steps_per_s,
            updates_per_s,
            learner: &m,
            eval: eval.as_ref(),
        });
        let status = Status {
            steps_per_s,
            frames_per_s: steps_per_s * self.frame_skip as f64,
            updates_per_s,
            replay: info.as_ref().map(|_| (size, ratio)),
            stale: m.stale_segments as f64,
            episodes: self.tail.episodes,
            best_x: self.tail.best_x,
            flags: self.tail.flags,
            eval: eval.as_ref().map(|e| (e.max_x, e.flag_rate)),
            loss: m.loss,
            version: m.weights_version,
            neat: self.neat,
        };
        self.show(&status, inserts);
    }

    /// TensorBoard in CleanRL's conventions: every scalar's step is the run's agent steps
    /// (env frames are `charts/env_frames`, agent steps x frame skip), grouped `charts/`,
    /// `losses/`, `eval/`, `replay/`, `perf/`; one point per training episode.
    fn log_scalars(&mut self, t: &TickScalars<'_>) {
        self.log_episodes();
        let Some(w) = self.tb.as_mut() else { return };
        let skip = self.frame_skip as f64;
        let mut tick = vec![
            ("charts/env_frames", t.agent_steps as f64 * skip),
            ("perf/agent_steps_per_s", t.steps_per_s),
            ("perf/env_frames_per_s", t.steps_per_s * skip),
            ("perf/updates_per_s", t.updates_per_s),
        ];
        for (tag, v) in [
            ("losses/loss", t.learner.loss),
            ("losses/mean_q", t.learner.mean_q),
        ] {
            if v.is_finite() {
                tick.push((tag, v));
            }
        }
        if let Some(r) = t.ratio {
            tick.push(("replay/samples_per_insert", r));
            tick.push(("replay/size", t.size as f64));
        }
        if let Some(e) = t
            .eval
            .filter(|e| self.last_eval.as_deref() != Some(&e.version))
        {
            // Logged when train first sees the report: the agent steps of that moment.
            tick.push(("eval/max_x_mean", e.max_x));
            tick.push(("eval/flag_rate", e.flag_rate));
            tick.push(("eval/return_mean", e.ret));
            self.last_eval = Some(e.version.clone());
        }
        let _ = w.scalars(t.agent_steps, &tick);
        let _ = w.flush();
    }

    fn show(&self, status: &Status, agent_steps: u64) {
        let Some(bar) = &self.bar else {
            // A log keeps every field: nobody reads it in a narrow window.
            eprintln!("[{}] {}", self.clock.show(), status.fit(usize::MAX));
            return;
        };
        let (pos, prefix) = match self.budget {
            Budget::AgentSteps(_) => (agent_steps, BAR_PREFIX),
            Budget::Seconds(_) => (self.clock.elapsed().as_secs(), BAR_PREFIX),
            Budget::Generations(_) => (status.version, BAR_PREFIX),
            Budget::None => (0, CLOCK_PREFIX),
        };
        let cols = console::Term::stderr().size().1 as usize;
        bar.set_position(pos);
        bar.set_message(status.fit(cols.saturating_sub(prefix + 1)));
    }

    /// Leaves the last line on screen, so what follows starts on its own.
    pub(super) fn end_line(&self) {
        if let Some(b) = &self.bar {
            b.abandon();
        }
    }

    /// The episode totals, with what the actors logged since the last report.
    pub(super) fn episodes(&mut self) -> &EpisodeTail {
        self.tail.poll(&self.episode_logs);
        // The episodes the actors logged after the last report reach TensorBoard too.
        self.log_episodes();
        &self.tail
    }

    /// One `charts/` point per episode read by the last poll.
    fn log_episodes(&mut self) {
        let Some(w) = self.tb.as_mut() else { return };
        for e in &self.tail.fresh {
            let _ = w.scalars(
                e.global_step,
                &[
                    ("charts/episodic_return", e.ret),
                    ("charts/episodic_length", e.length as f64),
                    ("charts/max_x", e.max_x as f64),
                    ("charts/flag", f64::from(u8::from(e.flag))),
                ],
            );
        }
        let _ = w.flush();
    }

    /// The replay server's counters; none when it does not answer.
    pub(super) fn replay_info(&self) -> Option<InfoResponse> {
        self.client
            .as_ref()
            .and_then(|c| self.rt.block_on(c.info()).ok())
    }

    /// The learner's status; none when it does not answer (the next call reconnects).
    pub(super) fn learner_status(&mut self) -> Option<LearnerStatusReply> {
        // One block: the timeouts' timers must be made in the runtime's context.
        let (addr, slot) = (&self.learner_addr, &mut self.learner);
        let status = self.rt.block_on(async {
            if slot.is_none() {
                *slot = tokio::time::timeout(STATUS_TIMEOUT, StatusClient::connect(addr))
                    .await
                    .ok()?
                    .ok();
            }
            let c = slot.as_mut()?;
            tokio::time::timeout(STATUS_TIMEOUT, c.status())
                .await
                .ok()?
                .ok()
        });
        if status.is_none() {
            self.learner = None;
        }
        status
    }
}

/// What one tick writes to TensorBoard besides the episodes.
struct TickScalars<'a> {
    agent_steps: u64,
    ratio: Option<f64>,
    size: u64,
    steps_per_s: f64,
    updates_per_s: f64,
    learner: &'a LearnerStatusReply,
    eval: Option<&'a EvalSeen>,
}

/// The evaluator's newest report, as the progress line and TensorBoard show it.
#[derive(Debug, Clone, PartialEq)]
struct EvalSeen {
    /// Its folder name, `vNNNNNN`.
    version: String,
    max_x: f64,
    flag_rate: f64,
    ret: f64,
}

/// The evaluator's newest report (`eval/vNNNNNN/report.json`).
fn newest_eval(dir: &std::path::Path) -> Option<EvalSeen> {
    let newest = std::fs::read_dir(dir)
        .ok()?
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('v') && n[1..].bytes().all(|b| b.is_ascii_digit()))
        .max()?;
    let text = std::fs::read_to_string(dir.join(&newest).join("report.json")).ok()?;
    let v: serde_json::Value = serde_json::from_str(&text).ok()?;
    Some(EvalSeen {
        max_x: v.get("max_x")?.get("mean")?.as_f64()?,
        flag_rate: v.get("win_rate")?.as_f64()?,
        ret: v.get("reward")?.get("mean")?.as_f64()?,
        version: newest,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    #[test]
    fn clock_shows_a_bar_up_to_the_limit() {
        let s = Duration::from_secs;
        assert_eq!(clock(s(75), None), "01:15");
        assert_eq!(
            clock(s(30), Some(s(60))),
            "00:30 ##########---------- 01:00"
        );
        assert_eq!(
            clock(s(90), Some(s(60))),
            "01:30 #################### 01:00"
        );
    }

    fn busy() -> Status {
        Status {
            steps_per_s: 2210.0,
            frames_per_s: 8840.0,
            updates_per_s: 11.5,
            replay: Some((100_000, Some(8.02))),
            stale: 0.0,
            episodes: 1_234,
            best_x: 3_161,
            flags: 17,
            eval: Some((2_505.4, 0.55)),
            loss: 0.0123,
            version: 456,
            neat: false,
        }
    }

    #[test]
    fn the_line_fits_80_and_120_columns_keeping_the_most_wanted_fields() {
        let s = busy();
        let full = s.fit(usize::MAX);
        for f in [
            "steps/s",
            "frames/s",
            "upd/s",
            "spi 8.02",
            "ep 1234",
            "best x 3161",
        ] {
            assert!(full.contains(f), "{f} missing from {full}");
        }
        assert!(full.contains("flags 17") && full.contains("eval x 2505 flags 55%"));
        for cols in [80, 120] {
            let msg = s.fit(cols - BAR_PREFIX - 1);
            assert!(BAR_PREFIX + 1 + msg.len() <= cols, "{cols}: {msg}");
            assert!(msg.starts_with("2210 steps/s"), "{msg}");
            assert!(msg.contains("flags 17"), "{cols}: {msg}");
        }
        let narrow = s.fit(80 - BAR_PREFIX - 1);
        assert!(!narrow.contains("loss"), "{narrow}");
        assert!(s.fit(120 - BAR_PREFIX - 1).len() > narrow.len());
        // Kept fields stay in display order.
        let wide = s.fit(120 - BAR_PREFIX - 1);
        assert!(wide.find("steps/s") < wide.find("flags"), "{wide}");
        assert_eq!(s.fit(3), "");
    }

    #[test]
    fn neat_shows_generations_instead_of_updates_loss_and_replay() {
        let s = Status {
            updates_per_s: 0.2,
            replay: None,
            eval: None,
            version: 24,
            neat: true,
            ..busy()
        };
        let full = s.fit(usize::MAX);
        assert!(
            full.contains("gen 24") && full.contains("12.0 gen/min") && full.contains("games 1234"),
            "{full}"
        );
        for gone in ["loss", "upd/s", "stale", "eval", "replay", "v24"] {
            assert!(!full.contains(gone), "{gone} in {full}");
        }
        let narrow = s.fit(80 - BAR_PREFIX - 1);
        assert!(
            narrow.contains("gen 24") && narrow.contains("flags 17"),
            "{narrow}"
        );
    }

    #[test]
    fn ppo_shows_stale_segments_instead_of_replay() {
        let s = Status {
            replay: None,
            stale: 3.0,
            eval: None,
            ..busy()
        };
        let full = s.fit(usize::MAX);
        assert!(
            full.contains("stale 3") && !full.contains("replay"),
            "{full}"
        );
        assert!(full.contains("eval -"), "{full}");
    }

    #[test]
    fn the_newest_evaluation_report_is_read() {
        let tmp = tempfile::tempdir().unwrap();
        assert_eq!(newest_eval(tmp.path()), None);
        for (v, x) in [("v000009", 100.0), ("v000012", 2500.0)] {
            let d = tmp.path().join(v);
            std::fs::create_dir_all(&d).unwrap();
            let report = serde_json::json!({
                "max_x": {"mean": x, "std": 1.0},
                "win_rate": 0.25,
                "reward": {"mean": 7.0, "std": 1.0},
            });
            std::fs::write(d.join("report.json"), report.to_string()).unwrap();
        }
        std::fs::create_dir_all(tmp.path().join("best")).unwrap();
        let e = newest_eval(tmp.path()).unwrap();
        assert_eq!(
            (e.version.as_str(), e.max_x, e.flag_rate),
            ("v000012", 2500.0, 0.25)
        );
    }

    #[test]
    fn an_episode_is_placed_at_the_agent_steps_of_all_actors() {
        let tmp = tempfile::tempdir().unwrap();
        let logs = [tmp.path().join("a0.jsonl"), tmp.path().join("a1.jsonl")];
        let line = |step: u64, ret: f64| {
            format!(
                "{{\"actor_step\": {step}, \"return\": {ret}, \"length\": 9, \"max_x\": 40, \"flag\": false}}\n"
            )
        };
        std::fs::write(&logs[0], line(100, 1.5)).unwrap();
        std::fs::write(&logs[1], line(300, 2.5)).unwrap();
        let mut t = EpisodeTail::default();
        t.poll(&logs);
        let steps: Vec<u64> = t.fresh.iter().map(|e| e.global_step).collect();
        // Actor 1's episode comes after actor 0's 100 steps and its own 300.
        assert_eq!(steps, vec![100, 400]);
        assert_eq!(t.fresh[1].ret, 2.5);
        assert_eq!(t.fresh[1].length, 9);
    }

    #[test]
    fn episode_tail_reads_only_whole_new_lines() {
        let tmp = tempfile::tempdir().unwrap();
        let log = tmp.path().join("episodes-actor-0.jsonl");
        std::fs::write(
            &log,
            "{\"max_x\": 300, \"flag\": false, \"frames\": 10}\n{\"max_x\": 900",
        )
        .unwrap();
        let logs = [log.clone()];
        let mut t = EpisodeTail::default();
        t.poll(&logs);
        assert_eq!((t.episodes, t.best_x, t.flags), (1, 300, 0));
        let mut f = std::fs::OpenOptions::new().append(true).open(&log).unwrap();
        writeln!(f, ", \"flag\": true, \"frames\": 20}}").unwrap();
        t.poll(&logs);
        assert_eq!((t.episodes, t.best_x, t.flags, t.frames), (2, 900, 1, 30));
        assert_eq!(t.fresh.len(), 1, "only the episode read by this poll");
        assert!(t.fresh[0].flag && t.fresh[0].max_x == 900);
    }
}
