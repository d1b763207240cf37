//! The actor's network side, on tokio: the replay insert stream with reconnection, weight
//! pulls, and episode reports.

use std::collections::{HashMap, HashSet, VecDeque};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use futures::StreamExt;
use tokio::sync::{mpsc, watch};
use warpzone_policy::model::ModelConfig;
use warpzone_policy::weights::{WeightsClient, WeightsError, WeightsSnapshot};
use warpzone_proto::v1 as pb;
use warpzone_replay::chunk::Chunk;
use warpzone_replay::client::{ClientError, InsertStream, ReplayClient};

use crate::config::{ActorConfig, Backoff, WeightSync};
use crate::stats::{ActorStats, EpisodeRecord};

/// Why the actor's network side gave up.
#[derive(Debug, thiserror::Error)]
pub enum NetError {
    /// The replay server stores another obs shape or n-step / gamma than this actor produces.
    #[error("replay server at {addr} stores {server}, but this actor produces {actor}; {fix}")]
    ReplayMismatch {
        /// The replay server's address.
        addr: String,
        /// What the server stores (obs shape, or n-step and gamma).
        server: String,
        /// What this actor produces, in the same terms.
        actor: String,
        /// How to make them agree.
        fix: &'static str,
    },
    /// The replay server could not be reached within `Backoff::max_attempts` attempts.
    #[error("gave up on the replay server at {addr} after {attempts} attempts: {last}")]
    ReplayUnavailable {
        /// The replay server's address.
        addr: String,
        /// Consecutive attempts made.
        attempts: u32,
        /// The last attempt's error.
        last: String,
    },
    /// The learner could not be reached (or published no weights) within
    /// `Backoff::max_attempts` attempts.
    #[error("gave up on the learner at {addr} after {attempts} attempts: {last}")]
    LearnerUnavailable {
        /// The learner's address.
        addr: String,
        /// Consecutive attempts made.
        attempts: u32,
        /// The last attempt's error.
        last: String,
    },
    /// Weights are for another model than the configured model config, or the env's obs shape
    /// and action count, call for.
    #[error(
        "the learner at {addr} serves weights for model {got}, but this actor needs {expected}; start the actor with the learner's env and model config"
    )]
    ModelMismatch {
        /// Where the weights came from: the learner's address, or a checkpoint path (eval).
        addr: String,
        /// The model config (JSON) or obs shape and action count the actor needs.
        expected: String,
        /// The weights' model, in the same terms.
        got: String,
    },
    /// Shutdown was requested before the first connection to the learner was made.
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
    /// Frames per stacked observation.
    pub stack: u32,
    /// Frame height, in pixels.
    pub height: u32,
    /// Frame width, in pixels.
    pub width: u32,
    /// Steps of the n-step return.
    pub n_step: u32,
    /// Discount factor per agent step.
    pub gamma: f64,
}

/// Per-env-stream state the network task shares with the acting thread: a set flag asks it
/// to restart the stream's segment (the server's view of the stream is unknown).
#[derive(Debug)]
pub struct StreamHealth {
    /// One flag per env, indexed by env: set, the stream's segment must restart.
    pub restart: Vec<AtomicBool>,
    /// Stream id of env 0; env `i` streams as `stream_base + i`.
    pub stream_base: u64,
}

impl StreamHealth {
    /// Flags for `envs` envs, none set; `stream_base` is env 0's stream id.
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

/// Acked steps and items of a stream's current segment: the difference is what the server
/// still holds back for n-step returns.
#[derive(Debug, Default, Clone, Copy)]
struct SegmentAcks {
    segment: u64,
    steps: u64,
    items: u64,
}

impl SegmentAcks {
    /// Acknowledged steps the server holds back for their n-step return.
    fn held(&self) -> u64 {
        self.steps.saturating_sub(self.items)
    }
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

/// Whether the server refused what it was sent, so that sending it again cannot help: a
/// continuation of a stream it does not know or out of order (it restarted from an older
/// checkpoint or without one), a chunk it cannot take. Anything else (the server shutting
/// down, a reset connection) is a broken connection, after which chunks are resent.
fn refused(e: &ClientError) -> bool {
    use tonic::Code;
    match e.status().map(tonic::Status::code) {
        None => false,
        Some(
            Code::Unavailable
            | Code::Unknown
            | Code::Cancelled
            | Code::DeadlineExceeded
            | Code::Aborted
            | Code::Internal,
        ) => false,
        Some(_) => true,
    }
}

/// What the sender keeps across connections.
struct Sender<'a> {
    health: &'a StreamHealth,
    stats: &'a ActorStats,
    n_step: u64,
    /// Streams whose segment is abandoned: their chunks are dropped until one starts a new
    /// segment at step 0.
    dropping: HashSet<u64>,
    segs: HashMap<u64, SegmentAcks>,
    /// Chunks handed to an insert stream and not acknowledged yet, oldest first: at most
    /// `max_in_flight + 1` (the in-flight ones and the one being sent).
    unacked: VecDeque<Chunk>,
}

impl Sender<'_> {
    /// Matches received acks (in order) to the oldest unacknowledged chunks; returns how
    /// many it matched.
    fn settle(&mut self, stream: &mut InsertStream) -> usize {
        let stats = self.stats;
        let mut matched = 0;
        for ack in stream.take_acks() {
            let Some(sent) = self.unacked.pop_front() else {
                tracing::warn!(
                    stream = ack.stream_id,
                    "replay server acknowledged more chunks than were sent"
                );
                continue;
            };
            matched += 1;
            if sent.stream_id != ack.stream_id || sent.episode_id != ack.episode_id {
                tracing::warn!(
                    sent = sent.stream_id,
                    acked = ack.stream_id,
                    "replay ack does not match the chunk sent"
                );
            }
            let steps = sent.len() as u64;
            ActorStats::add(&stats.chunks_acked, 1);
            ActorStats::add(&stats.steps_acked, steps);
            let e = self.segs.entry(sent.stream_id).or_default();
            if e.segment != sent.episode_id {
                // A new segment of the stream: the server dropped what it still held back of
                // the previous one (nothing when that one ended its episode).
                ActorStats::add(&stats.abandoned_steps, e.held());
                *e = SegmentAcks {
                    segment: sent.episode_id,
                    steps: 0,
                    items: 0,
                };
            }
            e.steps += steps;
            let items = if ack.duplicate {
                // The server had stored this chunk, and the ack of that first send was lost
                // with its item count. The server's n-step assembly fixes it: every step of
                // the segment so far but the last n-1, or all of them at the episode's end.
                ActorStats::add(&stats.duplicate_acks, 1);
                let held = if sent.ends_episode() {
                    0
                } else {
                    e.steps.min(self.n_step - 1)
                };
                (e.steps - held).saturating_sub(e.items)
            } else {
                ActorStats::add(&stats.items_acked_connection, ack.items_created);
                ack.items_created
            };
            e.items += items;
            ActorStats::add(&stats.items_acked, items);
        }
        matched
    }

    /// Counts every chunk still unacknowledged as unconfirmed and forgets it.
    fn give_up(&mut self) {
        for c in self.unacked.drain(..) {
            ActorStats::add(&self.stats.unconfirmed_steps, c.len() as u64);
        }
    }

    /// The server's view of the streams is unknown: give up what had no ack and restart
    /// every stream's segment (what the server held back of them is abandoned).
    fn reset_all(&mut self) {
        self.give_up();
        for (stream_id, s) in self.segs.drain() {
            ActorStats::add(&self.stats.abandoned_steps, s.held());
            self.dropping.insert(stream_id);
        }
        for i in 0..self.health.restart.len() {
            self.dropping.insert(self.health.stream_base + i as u64);
        }
        self.health.flag_all();
        ActorStats::add(&self.stats.segment_resets, 1);
    }

    /// A chunk that cannot be sent (no connection): it breaks its stream's continuity, so
    /// the stream restarts its segment and its chunks are dropped until then.
    fn drop_chunk(&mut self, c: &Chunk) {
        ActorStats::add(&self.stats.dropped_steps, c.len() as u64);
        self.dropping.insert(c.stream_id);
        self.health.flag(c.stream_id);
    }
}

/// The replay streaming task. Sends chunks from `rx` in order and keeps each until its ack.
///
/// On a broken connection it reconnects with backoff, dropping (and counting) the chunks
/// acting produces meanwhile so acting goes on; a dropped chunk breaks its stream's
/// continuity, so that stream restarts its segment. Once reconnected it first resends, in
/// order, every chunk that had no ack: a server that had stored one acknowledges it as a
/// duplicate without storing it again, and a server restored from the checkpoint it wrote
/// when it stopped continues every open stream, so nothing acknowledged or in flight is
/// lost. Only when the server refuses a resent or continuing chunk (it restarted from an
/// older checkpoint or without one) or the connection breaks again before the resent chunks
/// are acknowledged does it fall back to restarting every stream's segment, counting what
/// was in doubt. Returns once `rx` is closed and drained (graceful) or on a fatal mismatch.
pub(crate) async fn replay_sender(
    cfg: ActorConfig,
    expect: ReplayExpect,
    mut rx: mpsc::Receiver<Chunk>,
    health: Arc<StreamHealth>,
    stats: Arc<ActorStats>,
    mut hard_stop: watch::Receiver<bool>,
) -> Result<(), NetError> {
    let addr = cfg.replay_addr.clone();
    let mut s = Sender {
        health: &health,
        stats: &stats,
        n_step: u64::from(expect.n_step.max(1)),
        dropping: HashSet::new(),
        segs: HashMap::new(),
        unacked: VecDeque::new(),
    };
    let mut attempt = 0u32;
    let mut connected_once = false;
    loop {
        let Some((_client, mut stream)) = s
            .connect(&cfg, &expect, &mut attempt, &mut rx, &mut hard_stop)
            .await?
        else {
            return Ok(());
        };
        if connected_once {
            ActorStats::add(&stats.reconnects, 1);
            tracing::info!(addr = %addr, resending = s.unacked.len(), "reconnected to the replay server");
        } else {
            tracing::info!(addr = %addr, "connected to the replay server");
        }
        connected_once = true;
        attempt = 0;
        stats.items_acked_connection.store(0, Ordering::Relaxed);
        // What had no ack on the last connection goes first, in order, before new chunks.
        let mut resend = std::mem::take(&mut s.unacked);
        // Acks due for resent chunks: the connection is trusted once they have all come.
        let mut resend_due = resend.len();
        let broke: ClientError = loop {
            if let Some(chunk) = resend.pop_front() {
                ActorStats::add(&stats.resent_chunks, 1);
                s.unacked.push_back(chunk.clone());
                let r = tokio::select! {
                    r = stream.send(chunk) => r,
                    _ = stopped(&mut hard_stop) => {
                        s.unacked.extend(resend.drain(..));
                        s.give_up();
                        return Ok(());
                    }
                };
                if let Err(e) = r {
                    s.unacked.extend(resend.drain(..));
                    break e;
                }
                resend_due = resend_due.saturating_sub(s.settle(&mut stream));
                continue;
            }
            let next = tokio::select! {
                c = rx.recv() => c,
                r = stream.flush(), if stream.in_flight() > 0 => {
                    if let Err(e) = r { break e; }
                    resend_due = resend_due.saturating_sub(s.settle(&mut stream));
                    continue;
                }
                _ = stopped(&mut hard_stop) => {
                    s.give_up();
                    return Ok(());
                }
            };
            let Some(chunk) = next else {
                s.finish(stream, &mut hard_stop).await;
                return Ok(());
            };
            if s.dropping.contains(&chunk.stream_id) {
                if chunk.first_step == 0 {
                    s.dropping.remove(&chunk.stream_id);
                } else {
                    ActorStats::add(&stats.dropped_steps, chunk.len() as u64);
                    continue;
                }
            }
            // Counted once, when first handed over; a resend counts in `resent_chunks`.
            ActorStats::add(&stats.chunks_sent, 1);
            s.unacked.push_back(chunk.clone());
            let r = tokio::select! {
                r = stream.send(chunk) => r,
                _ = stopped(&mut hard_stop) => {
                    s.give_up();
                    return Ok(());
                }
            };
            if let Err(e) = r {
                // The chunk stays unacknowledged like the others in flight.
                break e;
            }
            resend_due = resend_due.saturating_sub(s.settle(&mut stream));
        };
        resend_due = resend_due.saturating_sub(s.settle(&mut stream));
        if refused(&broke) || resend_due > 0 {
            // The server does not continue the streams where the acks left them, or a
            // resend failed: restarting every segment is the one state both sides agree on.
            tracing::warn!(addr = %addr, error = %broke, unacked = s.unacked.len(), resend_unacked = resend_due, "replay server refused a chunk or the resend failed; restarting every stream's segment");
            s.reset_all();
        } else {
            tracing::warn!(addr = %addr, error = %broke, unacked = s.unacked.len(), "replay stream broke; reconnecting to resend what had no ack");
        }
    }
}

impl Sender<'_> {
    /// Graceful end: everything queued has been sent; waits for the acks (until a hard
    /// stop), then closes the stream.
    async fn finish(
        &mut self,
        mut stream: Box<InsertStream>,
        hard_stop: &mut watch::Receiver<bool>,
    ) {
        let r = tokio::select! {
            r = stream.flush() => r,
            _ = stopped(hard_stop) => {
                self.settle(&mut stream);
                self.give_up();
                return;
            }
        };
        self.settle(&mut stream);
        match r {
            Ok(()) => {
                let _ = stream.finish().await;
            }
            Err(e) => {
                tracing::warn!(error = %e, "replay stream failed while flushing at shutdown");
            }
        }
        self.give_up();
    }

    /// Connects to the replay server, retrying with backoff; while waiting it keeps
    /// draining `rx`, dropping (and counting) chunks, so acting never stalls on an outage.
    /// `None`: stopped (hard stop, or acting finished) before a connection was made.
    async fn connect(
        &mut self,
        cfg: &ActorConfig,
        expect: &ReplayExpect,
        attempt: &mut u32,
        rx: &mut mpsc::Receiver<Chunk>,
        hard_stop: &mut watch::Receiver<bool>,
    ) -> Result<Option<(ReplayClient, Box<InsertStream>)>, NetError> {
        let addr = &cfg.replay_addr;
        loop {
            match connect_replay(cfg, expect).await {
                Connect::Ok(c, st) => return Ok(Some((c, st))),
                Connect::Fatal(e) => {
                    self.give_up();
                    return Err(e);
                }
                Connect::Retry(why) => {
                    if cfg.backoff.max_attempts.is_some_and(|m| *attempt + 1 >= m) {
                        self.give_up();
                        return Err(NetError::ReplayUnavailable {
                            addr: addr.clone(),
                            attempts: *attempt + 1,
                            last: why,
                        });
                    }
                    let delay = cfg.backoff.delay(*attempt);
                    tracing::warn!(addr = %addr, attempt = *attempt + 1, retry_in_ms = delay.as_millis() as u64, error = %why, "replay server unavailable, retrying");
                    *attempt += 1;
                    // Keep draining while waiting: acting must not stall on an outage, and
                    // what cannot be sent is counted, not silently lost.
                    let sleep = tokio::time::sleep(delay);
                    tokio::pin!(sleep);
                    loop {
                        tokio::select! {
                            _ = &mut sleep => break,
                            _ = stopped(hard_stop) => {
                                self.give_up();
                                return Ok(None);
                            }
                            c = rx.recv() => match c {
                                Some(c) => self.drop_chunk(&c),
                                None => {
                                    self.give_up();
                                    return Ok(None);
                                }
                            },
                        }
                    }
                }
            }
        }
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
        if s.version < *version {
            tracing::warn!(
                version = s.version,
                held = *version,
                "the learner restarted from an older checkpoint: following its versions"
            );
        }
        if s.version != *version {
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
