//! What `warpzone train` shows while it runs: the run's clock against its time limit, the
//! actors' episode logs as they grow, the replay server's counters and the learner's
//! metrics, printed as one progress line every `run.progress_every_s` and written as
//! tensorboard scalars.

use super::Plan;
use super::supervisor::Addrs;
use anyhow::Result;
use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::time::{Duration, Instant};
use warpzone_proto::v1::InfoResponse;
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

/// The actors' episodes so far, totalled from their episode logs.
#[derive(Default)]
pub(super) struct EpisodeTail {
    offsets: Vec<u64>,
    pub(super) episodes: u64,
    pub(super) best_x: u64,
    pub(super) flags: u64,
    frames: u64,
}

impl EpisodeTail {
    /// Reads lines appended to the actors' episode logs since the last call.
    fn poll(&mut self, logs: &[PathBuf]) {
        self.offsets.resize(logs.len(), 0);
        for (p, off) in logs.iter().zip(self.offsets.iter_mut()) {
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
            }
        }
    }
}

/// Scrapes one gauge or counter from Prometheus text.
pub(super) fn metric(text: &str, name: &str) -> Option<f64> {
    text.lines()
        .filter(|l| !l.starts_with('#'))
        .find_map(|l| l.strip_prefix(name)?.strip_prefix(' ')?.trim().parse().ok())
}

fn http_get(addr: &str, path: &str) -> Option<String> {
    let mut s =
        std::net::TcpStream::connect_timeout(&addr.parse().ok()?, Duration::from_secs(1)).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(2))).ok()?;
    write!(s, "GET {path} HTTP/1.0\r\nHost: {addr}\r\n\r\n").ok()?;
    let mut body = String::new();
    std::io::Read::read_to_string(&mut s, &mut body).ok()?;
    body.split_once("\r\n\r\n").map(|(_, b)| b.to_owned())
}

/// The progress display and the sources it reads.
pub(super) struct Progress {
    pub(super) clock: RunClock,
    tail: EpisodeTail,
    episode_logs: Vec<PathBuf>,
    rt: tokio::runtime::Runtime,
    /// None when the replay server could not be reached: the line then shows zeros.
    client: Option<ReplayClient>,
    metrics: String,
    /// On a terminal the line is redrawn in place; in a log, one line per report.
    tty: bool,
    every: Duration,
    frame_skip: u32,
    last_print: Instant,
    last_inserts: u64,
    last_t: Instant,
    tb: Option<warpzone_telemetry::EventWriter>,
}

impl Progress {
    /// Starts the run's clock and connects to the replay server.
    pub(super) fn new(plan: &Plan, addrs: &Addrs) -> Result<Self> {
        let clock = RunClock::start(plan.cfg.run.minutes);
        let rt = crate::services::runtime()?;
        let client = rt
            .block_on(ReplayClient::connect(format!("http://{}", addrs.replay)))
            .ok();
        let now = Instant::now();
        Ok(Progress {
            clock,
            tail: EpisodeTail::default(),
            episode_logs: plan.episode_logs.clone(),
            rt,
            client,
            metrics: addrs.metrics.clone(),
            tty: std::io::stderr().is_terminal(),
            every: Duration::from_secs_f64(plan.cfg.run.progress_every_s),
            frame_skip: plan.cfg.env.frame_skip,
            last_print: now,
            last_inserts: 0,
            last_t: now,
            tb: warpzone_telemetry::EventWriter::create(&plan.run_dir.join("tensorboard"))
                .map_err(|e| tracing::warn!(error = %e, "no tensorboard scalars from train"))
                .ok(),
        })
    }

    /// Reports when `run.progress_every_s` has passed since the last report.
    pub(super) fn tick(&mut self) {
        if self.last_print.elapsed() < self.every {
            return;
        }
        self.last_print = Instant::now();
        self.tail.poll(&self.episode_logs);
        let info = self.replay_info();
        let m = self.learner_metrics();
        // Without a replay server (PPO), the steps the learner has learned from count instead.
        let (size, inserts) = info.as_ref().map_or_else(
            || {
                let learned = metric(&m, "warpzone_learner_samples_total").unwrap_or(0.0);
                (0, learned as u64)
            },
            |i| (i.size, i.inserts_total),
        );
        let dt = self.last_t.elapsed().as_secs_f64().max(1e-9);
        let steps_per_s = inserts.saturating_sub(self.last_inserts) as f64 / dt;
        self.last_inserts = inserts;
        self.last_t = Instant::now();
        let ratio = info.as_ref().and_then(|i| {
            warpzone_replay::table::realised_ratio(i.samples_total, i.inserts_total, i.min_size)
        });
        if let (Some(w), Some(r)) = (self.tb.as_mut(), ratio) {
            // Step: transitions inserted, the run's agent steps (the x axis that compares
            // runs on different hardware).
            let _ = w.scalars(
                inserts,
                &[
                    ("replay/samples_per_insert", r),
                    ("replay/size", size as f64),
                    ("perf/agent_steps_per_s", steps_per_s),
                ],
            );
            let _ = w.flush();
        }
        // PPO has no replay: its segments dropped as stale say more there.
        let data = match &info {
            Some(_) => format!(
                "replay {size} spi {}",
                ratio.map_or_else(|| "-".to_owned(), |r| format!("{r:.2}"))
            ),
            None => format!(
                "stale {:.0}",
                metric(&m, "warpzone_learner_stale_segments_total").unwrap_or(0.0)
            ),
        };
        let line = format!(
            "[{}] {:>6.0} steps/s {:>6.0} frames/s | ep {} best x {} flags {} | upd {:.0} loss {:.4} | {data} | v{:.0}",
            self.clock.show(),
            steps_per_s,
            steps_per_s * self.frame_skip as f64,
            self.tail.episodes,
            self.tail.best_x,
            self.tail.flags,
            metric(&m, "warpzone_learner_updates_total").unwrap_or(0.0),
            metric(&m, "warpzone_learner_loss").unwrap_or(f64::NAN),
            metric(&m, "warpzone_learner_weights_version").unwrap_or(0.0),
        );
        if self.tty {
            eprint!("\r{line}\x1b[K");
        } else {
            eprintln!("{line}");
        }
    }

    /// Ends the redrawn line, so what follows starts on its own.
    pub(super) fn end_line(&self) {
        if self.tty {
            eprintln!();
        }
    }

    /// The episode totals, with what the actors logged since the last report.
    pub(super) fn episodes(&mut self) -> &EpisodeTail {
        self.tail.poll(&self.episode_logs);
        &self.tail
    }

    /// The replay server's counters; none when it does not answer.
    pub(super) fn replay_info(&self) -> Option<InfoResponse> {
        self.client
            .as_ref()
            .and_then(|c| self.rt.block_on(c.info()).ok())
    }

    /// The learner's Prometheus text; empty when it does not answer.
    pub(super) fn learner_metrics(&self) -> String {
        http_get(&self.metrics, "/metrics").unwrap_or_default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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

    #[test]
    fn metric_reads_one_sample_and_skips_comments() {
        let text = "# HELP warpzone_learner_loss x\nwarpzone_learner_loss 0.25\nwarpzone_learner_loss_sum 9\n";
        assert_eq!(metric(text, "warpzone_learner_loss"), Some(0.25));
        assert_eq!(metric(text, "warpzone_learner_updates_total"), None);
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
    }
}
