//! The actor's network side, on tokio: the replay insert stream with reconnection, weight
//! pulls, and episode reports.

use std::collections::{HashMap, VecDeque};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use futures::StreamExt;
use tokio::sync::{mpsc, watch};
use warpzone_learner::model::ModelConfig;
use warpzone_learner::weights::{WeightsClient, WeightsError, WeightsSnapshot};
use warpzone_proto::v1 as pb;
use warpzone_replay::chunk::Chunk;
use warpzone_replay::client::{ClientError, InsertStream, ReplayClient};

use crate::config::{ActorConfig, Backoff, WeightSync};
use crate::stats::{ActorStats, EpisodeRecord};

#[derive(Debug, thiserror::Error)]
pub enum NetError {
    #[error("replay server at {addr} stores {server}, but this actor produces {actor}; {fix}")]
    ReplayMismatch {
        addr: String,
        server: String,
        actor: String,
        fix: &'static str,
    },
    #[error("gave up on the replay server at {addr} after {attempts} attempts: {last}")]
    ReplayUnavailable {
        addr: String,
        attempts: u32,
        last: String,
    },
    #[error("gave up on the learner at {addr} after {attempts} attempts: {last}")]
    LearnerUnavailable {
        addr: String,
        attempts: u32,
        last: String,
    },
    #[error(
        "the learner at {addr} serves weights for model {got}, but this actor needs {expected}; start the actor with the learner's env and model config"
    )]
    ModelMismatch {
        addr: String,
        expected: String,
        got: String,
    },
    #[error("shut down before the connection was made")]
    Shutdown,
}

/// Resolves once `stop` turns true (or its sender is gone).
pub(crate) async fn stopped(stop: &mut watch::Receiver<bool>) {
    let _ = stop.wait_for(|s| *s).await;
}

/// Sleeps for `backoff.delay(attempt)` unless stopped first; false when stopped.
async fn backoff_sleep(backoff: &Backoff, attempt: u32, stop: &mut watch::Receiver<bool>) -> bool {
    tokio::select! {
        _ = tokio::time::sleep(backoff.delay(attempt)) => true,
        _ = stopped(stop) => false,
    }
}

/// What the actor expects the replay server to store.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReplayExpect {
    pub stack: u32,
    pub height: u32,
    pub width: u32,
    pub n_step: u32,
    pub gamma: f64,
}

/// Per-env-stream state the network task shares with the acting thread: a set flag asks it
/// to restart the stream's segment (the server's view of the stream is unknown).
#[derive(Debug)]
pub struct StreamHealth {
    pub restart: Vec<AtomicBool>,
    pub stream_base: u64,
}

impl StreamHealth {
    pub fn new(envs: usize, stream_base: u64) -> Self {
        Self {
            restart: (0..envs).map(|_| AtomicBool::new(false)).collect(),
            stream_base,
        }
    }

    fn flag(&self, stream_id: u64) {
        if let Some(f) = stream_id
            .checked_sub(self.stream_base)
            .and_then(|i| self.restart.get(i as usize))
        {
            f.store(true, Ordering::Relaxed);
        }
    }

    fn flag_all(&self) {
        for f in &self.restart {
            f.store(true, Ordering::Relaxed);
        }
    }
}

#[derive(Debug, Clone, Copy)]
struct Sent {
    stream: u64,
    segment: u64,
    steps: u64,
}

/// Acked steps and items of a stream's current segment: the difference is what the server
/// still holds back for n-step returns.
#[derive(Debug, Default, Clone, Copy)]
struct SegmentAcks {
    segment: u64,
    steps: u64,
    items: u64,
}

enum Connect {
    Ok(ReplayClient, Box<InsertStream>),
    Retry(String),
    Fatal(NetError),
}

async fn connect_replay(cfg: &ActorConfig, expect: &ReplayExpect) -> Connect {
    let addr = &cfg.replay_addr;
    let client = match ReplayClient::connect(addr).await {
        Ok(c) => c,
        Err(e) => return Connect::Retry(e.to_string()),
    };
    let info = match client.info().await {
        Ok(i) => i,
        Err(e) => return Connect::Retry(e.to_string()),
    };
    if (info.height, info.width, info.stack) != (expect.height, expect.width, expect.stack) {
        return Connect::Fatal(NetError::ReplayMismatch {
            addr: addr.clone(),
            server: format!(
                "stacks of {} frames of {}x{}",
                info.stack, info.height, info.width
            ),
            actor: format!(
                "stacks of {} frames of {}x{}",
                expect.stack, expect.height, expect.width
            ),
            fix: "start the replay server with the env's obs shape",
        });
    }
    if info.n_step != expect.n_step || (info.gamma - expect.gamma).abs() > 1e-9 {
        return Connect::Fatal(NetError::ReplayMismatch {
            addr: addr.clone(),
            server: format!("n-step {} gamma {}", info.n_step, info.gamma),
            actor: format!("n-step {} gamma {}", expect.n_step, expect.gamma),
            fix: "set the actor's n_step and gamma to the replay server's",
        });
    }
    match client.insert_stream(cfg.max_in_flight).await {
        Ok(s) => Connect::Ok(client, Box::new(s)),
        Err(e) => Connect::Retry(e.to_string()),
    }
}

/// The replay streaming task. Sends chunks from `rx` in order; on a broken connection it
/// counts what was in doubt, asks the acting thread to restart every stream's segment, and
/// reconnects with backoff, dropping (and counting) chunks meanwhile so acting goes on.
/// Returns once `rx` is closed and drained (graceful) or on a fatal mismatch.
pub(crate) async fn replay_sender(
    cfg: ActorConfig,
    expect: ReplayExpect,
    mut rx: mpsc::Receiver<Chunk>,
    health: Arc<StreamHealth>,
    stats: Arc<ActorStats>,
    mut hard_stop: watch::Receiver<bool>,
) -> Result<(), NetError> {
    let addr = cfg.replay_addr.clone();
    // Streams whose segment is abandoned: their chunks are dropped until one starts a new
    // segment at step 0.
    let mut dropping: HashMap<u64, ()> = HashMap::new();
    let mut segs: HashMap<u64, SegmentAcks> = HashMap::new();
    let mut attempt = 0u32;
    let mut connected_once = false;
    loop {
        let (_client, mut stream) = loop {
            match connect_replay(&cfg, &expect).await {
                Connect::Ok(c, s) => break (c, s),
                Connect::Fatal(e) => return Err(e),
                Connect::Retry(why) => {
                    if cfg.backoff.max_attempts.is_some_and(|m| attempt + 1 >= m) {
                        return Err(NetError::ReplayUnavailable {
                            addr,
                            attempts: attempt + 1,
                            last: why,
                        });
                    }
                    let delay = cfg.backoff.delay(attempt);
                    tracing::warn!(addr = %addr, attempt = attempt + 1, retry_in_ms = delay.as_millis() as u64, error = %why, "replay server unavailable, retrying");
                    attempt += 1;
                    // Keep draining while waiting: acting must not stall on an outage, and
                    // what cannot be sent is counted, not silently lost.
                    let sleep = tokio::time::sleep(delay);
                    tokio::pin!(sleep);
                    loop {
                        tokio::select! {
                            _ = &mut sleep => break,
                            _ = stopped(&mut hard_stop) => return Ok(()),
                            c = rx.recv() => match c {
                                Some(c) => drop_chunk(&c, &health, &stats, &mut dropping),
                                None => return Ok(()),
                            },
                        }
                    }
                }
            }
        };
        if connected_once {
            ActorStats::add(&stats.reconnects, 1);
            tracing::info!(addr = %addr, "reconnected to the replay server");
        } else {
            tracing::info!(addr = %addr, "connected to the replay server");
        }
        connected_once = true;
        attempt = 0;
        stats.items_acked_connection.store(0, Ordering::Relaxed);
        let mut unacked: VecDeque<Sent> = VecDeque::new();
        let broke: ClientError = loop {
            let next = tokio::select! {
                c = rx.recv() => c,
                r = stream.flush(), if stream.in_flight() > 0 => {
                    if let Err(e) = r { break e; }
                    settle(&mut stream, &mut unacked, &mut segs, &stats);
                    continue;
                }
                _ = stopped(&mut hard_stop) => return Ok(()),
            };
            let Some(chunk) = next else {
                // Graceful end: everything queued has been sent; wait for the acks.
                let r = tokio::select! {
                    r = stream.flush() => r,
                    _ = stopped(&mut hard_stop) => return Ok(()),
                };
                match r {
                    Ok(()) => {
                        settle(&mut stream, &mut unacked, &mut segs, &stats);
                        let _ = stream.finish().await;
                    }
                    Err(e) => {
                        tracing::warn!(error = %e, "replay stream failed while flushing at shutdown");
                        in_doubt(&mut unacked, &stats);
                    }
                }
                return Ok(());
            };
            if dropping.contains_key(&chunk.stream_id) {
                if chunk.first_step == 0 {
                    dropping.remove(&chunk.stream_id);
                } else {
                    ActorStats::add(&stats.dropped_steps, chunk.len() as u64);
                    continue;
                }
            }
            let sent = Sent {
                stream: chunk.stream_id,
                segment: chunk.episode_id,
                steps: chunk.len() as u64,
            };
            let r = tokio::select! {
                r = stream.send(chunk) => r,
                _ = stopped(&mut hard_stop) => return Ok(()),
            };
            if let Err(e) = r {
                // The chunk itself is in doubt like the others in flight.
                unacked.push_back(sent);
                break e;
            }
            ActorStats::add(&stats.chunks_sent, 1);
            unacked.push_back(sent);
            settle(&mut stream, &mut unacked, &mut segs, &stats);
        };
        settle(&mut stream, &mut unacked, &mut segs, &stats);
        tracing::warn!(addr = %addr, error = %broke, in_doubt = unacked.len(), "replay stream broke, reconnecting");
        in_doubt(&mut unacked, &stats);
        // The server may have restarted or stored part of what was in flight: restart every
        // stream's segment rather than resend (resending could store a chunk twice).
        for (stream_id, s) in segs.drain() {
            ActorStats::add(&stats.abandoned_steps, s.steps.saturating_sub(s.items));
            dropping.insert(stream_id, ());
        }
        for i in 0..health.restart.len() {
            dropping.insert(health.stream_base + i as u64, ());
        }
        health.flag_all();
    }
}

fn drop_chunk(
    c: &Chunk,
    health: &StreamHealth,
    stats: &ActorStats,
    dropping: &mut HashMap<u64, ()>,
) {
    ActorStats::add(&stats.dropped_steps, c.len() as u64);
    dropping.insert(c.stream_id, ());
    health.flag(c.stream_id);
}

fn in_doubt(unacked: &mut VecDeque<Sent>, stats: &ActorStats) {
    for s in unacked.drain(..) {
        ActorStats::add(&stats.unconfirmed_steps, s.steps);
    }
}

/// Matches received acks (in order) to sent chunks.
fn settle(
    stream: &mut InsertStream,
    unacked: &mut VecDeque<Sent>,
    segs: &mut HashMap<u64, SegmentAcks>,
    stats: &ActorStats,
) {
    for ack in stream.take_acks() {
        let Some(sent) = unacked.pop_front() else {
            tracing::warn!(
                stream = ack.stream_id,
                "replay server acknowledged more chunks than were sent"
            );
            continue;
        };
        if sent.stream != ack.stream_id || sent.segment != ack.episode_id {
            tracing::warn!(
                sent = sent.stream,
                acked = ack.stream_id,
                "replay ack does not match the chunk sent"
            );
        }
        ActorStats::add(&stats.chunks_acked, 1);
        ActorStats::add(&stats.steps_acked, sent.steps);
        ActorStats::add(&stats.items_acked, ack.items_created);
        ActorStats::add(&stats.items_acked_connection, ack.items_created);
        let e = segs.entry(sent.stream).or_default();
        if e.segment != sent.segment {
            *e = SegmentAcks {
                segment: sent.segment,
                steps: 0,
                items: 0,
            };
        }
        e.steps += sent.steps;
        e.items += ack.items_created;
    }
}

/// Whether weights fit the actor: its explicit model config, or the env's observation shape
/// and action count. The error names both sides.
pub fn check_model(
    addr: &str,
    got: &ModelConfig,
    expected: Option<&ModelConfig>,
    obs: (usize, usize, usize),
    actions: usize,
) -> Result<(), NetError> {
    if let Some(e) = expected {
        if e != got {
            return Err(NetError::ModelMismatch {
                addr: addr.to_owned(),
                expected: e.to_json(),
                got: got.to_json(),
            });
        }
        return Ok(());
    }
    let o = got.obs;
    if (o.stack, o.height, o.width) != obs || got.num_actions != actions {
        return Err(NetError::ModelMismatch {
            addr: addr.to_owned(),
            expected: format!(
                "obs {}x{}x{} (stack x height x width) with {actions} actions (the env's action set)",
                obs.0, obs.1, obs.2
            ),
            got: format!(
                "obs {}x{}x{} with {} actions ({})",
                o.stack,
                o.height,
                o.width,
                got.num_actions,
                got.to_json()
            ),
        });
    }
    Ok(())
}

/// Connects to the learner and fetches the latest weights, retrying with backoff (and a log
/// line) while the learner is not up or has published nothing yet.
pub(crate) async fn first_weights(
    addr: &str,
    backoff: &Backoff,
    mut stop: watch::Receiver<bool>,
) -> Result<(WeightsClient, WeightsSnapshot), NetError> {
    let mut attempt = 0u32;
    loop {
        let r = async {
            let mut c = WeightsClient::connect(addr).await?;
            let s = c.latest().await?;
            Ok::<_, WeightsError>((c, s))
        }
        .await;
        match r {
            Ok(v) => return Ok(v),
            Err(e) => {
                if backoff.max_attempts.is_some_and(|m| attempt + 1 >= m) {
                    return Err(NetError::LearnerUnavailable {
                        addr: addr.to_owned(),
                        attempts: attempt + 1,
                        last: e.to_string(),
                    });
                }
                tracing::warn!(addr, attempt = attempt + 1, retry_in_ms = backoff.delay(attempt).as_millis() as u64, error = %e, "learner unavailable, retrying");
                if !backoff_sleep(backoff, attempt, &mut stop).await {
                    return Err(NetError::Shutdown);
                }
                attempt += 1;
            }
        }
    }
}

/// Keeps `tx` holding the newest weights of the learner, per the configured sync mode.
/// Weights for another model are refused (logged and counted) and the old ones kept.
#[allow(clippy::too_many_arguments)]
pub(crate) async fn weights_task(
    cfg: ActorConfig,
    mut client: WeightsClient,
    model: ModelConfig,
    mut version: u64,
    tx: watch::Sender<Option<Arc<WeightsSnapshot>>>,
    mut pull_rx: mpsc::Receiver<()>,
    stats: Arc<ActorStats>,
    mut stop: watch::Receiver<bool>,
) {
    let addr = cfg.learner_addr.clone();
    let mut attempt = 0u32;
    let deliver = |s: WeightsSnapshot, version: &mut u64| {
        if s.model_config != model {
            ActorStats::add(&stats.weights_refused, 1);
            tracing::error!(expected = %model.to_json(), got = %s.model_config.to_json(), "refusing weights for another model");
            return;
        }
        if s.version > *version {
            *version = s.version;
            tx.send_replace(Some(Arc::new(s)));
        }
    };
    loop {
        let result: Result<(), WeightsError> = match cfg.weight_sync {
            WeightSync::Watch => match client.watch(version).await {
                Err(e) => Err(e),
                Ok(mut w) => loop {
                    tokio::select! {
                        m = w.next() => match m {
                            Some(Ok(s)) => { attempt = 0; deliver(s, &mut version) }
                            Some(Err(e)) => break Err(e),
                            None => break Err(WeightsError::BadReply("watch stream ended".into())),
                        },
                        _ = stopped(&mut stop) => return,
                    }
                },
            },
            WeightSync::Seconds { every } => {
                let mut tick = tokio::time::interval(std::time::Duration::from_secs_f64(every));
                tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
                loop {
                    tokio::select! {
                        _ = tick.tick() => {}
                        _ = stopped(&mut stop) => return,
                    }
                    match client.newer_than(version).await {
                        Ok(Some(s)) => {
                            attempt = 0;
                            deliver(s, &mut version)
                        }
                        Ok(None) => attempt = 0,
                        Err(e) => break Err(e),
                    }
                }
            }
            WeightSync::Steps { .. } => loop {
                tokio::select! {
                    r = pull_rx.recv() => if r.is_none() { return },
                    _ = stopped(&mut stop) => return,
                }
                match client.newer_than(version).await {
                    Ok(Some(s)) => {
                        attempt = 0;
                        deliver(s, &mut version)
                    }
                    Ok(None) => attempt = 0,
                    Err(e) => break Err(e),
                }
            },
        };
        if let Err(e) = result {
            tracing::warn!(addr = %addr, attempt = attempt + 1, error = %e, "weight pull failed, retrying");
        }
        if !backoff_sleep(&cfg.backoff, attempt, &mut stop).await {
            return;
        }
        attempt = attempt.saturating_add(1);
        if let Ok(c) = WeightsClient::connect(&addr).await {
            client = c;
        }
    }
}

/// Most episode reports held while the learner is unreachable; older ones are dropped.
const MAX_UNREPORTED: usize = 4096;

/// Batches episode reports to the learner's stats RPC, retrying while it is unreachable.
pub(crate) async fn stats_task(
    cfg: ActorConfig,
    mut client: WeightsClient,
    mut rx: mpsc::Receiver<EpisodeRecord>,
    stats: Arc<ActorStats>,
) {
    let actor_id = cfg.actor_id();
    let mut pending: VecDeque<pb::ActorEpisode> = VecDeque::new();
    let mut failures = 0u32;
    loop {
        // Wait for at least one episode, then take whatever else is queued.
        let first = if pending.is_empty() {
            rx.recv().await
        } else {
            rx.try_recv().ok()
        };
        let closed = first.is_none() && pending.is_empty();
        for r in first
            .into_iter()
            .chain(std::iter::from_fn(|| rx.try_recv().ok()))
        {
            pending.push_back(pb::ActorEpisode {
                episode_return: r.ret,
                length: r.length,
                policy_version: r.policy_version,
                evaluation: false,
                max_x: r.max_x,
                flag: r.flag,
                world: r.world as u32,
                stage: r.stage as u32,
                frames: r.frames,
                actor_id: r.actor_id.clone(),
            });
            if pending.len() > MAX_UNREPORTED {
                pending.pop_front();
                ActorStats::add(&stats.episodes_unreported, 1);
            }
        }
        if closed {
            return;
        }
        let batch: Vec<_> = pending.iter().cloned().collect();
        let n = batch.len() as u64;
        match client.report_episodes(&actor_id, batch).await {
            Ok(_) => {
                pending.clear();
                failures = 0;
                ActorStats::add(&stats.episodes_reported, n);
            }
            Err(e) => {
                failures += 1;
                let delay = cfg.backoff.delay(failures);
                tracing::warn!(error = %e, retry_in_ms = delay.as_millis() as u64, "episode report failed");
                if rx.is_closed() && failures > 3 {
                    ActorStats::add(&stats.episodes_unreported, pending.len() as u64);
                    return;
                }
                tokio::time::sleep(delay).await;
                if let Ok(c) = WeightsClient::connect(&cfg.learner_addr).await {
                    client = c;
                }
            }
        }
    }
}
