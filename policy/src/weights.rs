//! The weight service (gRPC): versioned weights as safetensors bytes with the model
//! config, a poll RPC and a watch stream; the episode-stats RPC actors report to; and
//! [`WeightsClient`] for actors and evaluators.

use std::collections::VecDeque;
use std::pin::Pin;
use std::sync::{Arc, Mutex};

use futures::{Stream, StreamExt};
use prost::bytes::Bytes;
use tokio_stream::wrappers::WatchStream;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::Channel;
use tonic::{Request, Response, Status};
use warpzone_proto::net::{ClientHeaders, check_request};
use warpzone_proto::v1 as pb;

use crate::inference::QPolicy;
use crate::model::{ModelConfig, ModelError};

/// Largest message either side accepts: a Nature CNN is about 7 MB of float32, the
/// 128-filter seed net about 13 MB; tonic's 4 MB default would refuse both.
pub const MAX_MESSAGE_BYTES: usize = 256 * 1024 * 1024;

/// Why a weight-service call, or serving it, failed.
#[derive(Debug, thiserror::Error)]
pub enum WeightsError {
    /// The client could not connect to the weight service.
    #[error(
        "cannot reach the weight service at {addr}: {source}; check the learner is running and --learner-addr"
    )]
    Connect {
        /// Address dialled.
        addr: String,
        /// The transport error.
        source: tonic::transport::Error,
    },
    /// The service answered the RPC with an error status.
    #[error("weight service refused the request: {0}")]
    Rpc(#[from] Status),
    /// The service has no weights published yet.
    #[error("no weights published yet: the learner publishes version 0 at start, retry shortly")]
    NotPublished,
    /// A reply could not be used (e.g. its model config does not parse); carries why.
    #[error("weight service sent an unusable reply: {0}")]
    BadReply(String),
    /// The weights could not be turned into a model.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// The server failed to bind or serve.
    #[error("weight service failed: {0}")]
    Serve(#[from] tonic::transport::Error),
    /// TLS or token setup failed.
    #[error("transport security")]
    Security(#[from] warpzone_proto::net::NetError),
}

/// One published version.
#[derive(Debug, Clone)]
pub struct WeightsSnapshot {
    /// Weights version; a later publish has a higher one (0 = the learner's initial weights).
    pub version: u64,
    /// Learner updates (gradient steps) done when the version was published.
    pub updates: u64,
    /// The model config the weights are for.
    pub model_config: ModelConfig,
    /// `model_config` as JSON, as sent on the wire.
    pub model_config_json: String,
    /// safetensors file bytes (cheap to clone).
    pub safetensors: Bytes,
    /// When the version was published, in Unix milliseconds.
    pub published_unix_ms: i64,
    /// Agent steps the learner had seen at export (0 when it does not count them): the
    /// step evaluators log this version's results at.
    pub agent_steps: u64,
}

impl WeightsSnapshot {
    /// A snapshot stamped with the current time; `model_config_json` is derived from
    /// `model_config`.
    pub fn new(
        version: u64,
        updates: u64,
        model_config: ModelConfig,
        safetensors: Vec<u8>,
    ) -> Self {
        Self {
            version,
            updates,
            model_config_json: model_config.to_json(),
            model_config,
            safetensors: Bytes::from(safetensors),
            published_unix_ms: warpzone_common::time::unix_ms(),
            agent_steps: 0,
        }
    }

    /// The same snapshot, stamped with the agent steps the learner had seen.
    pub fn at_agent_steps(mut self, agent_steps: u64) -> Self {
        self.agent_steps = agent_steps;
        self
    }

    /// A policy from these weights; with `expected`, other model configs are refused.
    pub fn to_policy(
        &self,
        expected: Option<&ModelConfig>,
        device: tch::Device,
    ) -> Result<QPolicy, ModelError> {
        QPolicy::from_safetensors(&self.safetensors, expected, device)
    }

    fn to_reply(&self) -> pb::WeightsReply {
        pb::WeightsReply {
            version: self.version,
            unchanged: false,
            model_config_json: self.model_config_json.clone(),
            safetensors: self.safetensors.clone(),
            learner_updates: self.updates,
            published_unix_ms: self.published_unix_ms,
            agent_steps: self.agent_steps,
        }
    }

    fn from_reply(r: pb::WeightsReply) -> Result<Self, WeightsError> {
        let model_config: ModelConfig = serde_json::from_str(&r.model_config_json)
            .map_err(|e| WeightsError::BadReply(format!("model config does not parse: {e}")))?;
        Ok(Self {
            version: r.version,
            updates: r.learner_updates,
            model_config,
            model_config_json: r.model_config_json,
            safetensors: r.safetensors,
            published_unix_ms: r.published_unix_ms,
            agent_steps: r.agent_steps,
        })
    }
}

/// The latest published weights; cheap to clone and to read from any thread.
#[derive(Debug, Clone)]
pub struct WeightStore {
    tx: Arc<tokio::sync::watch::Sender<Option<Arc<WeightsSnapshot>>>>,
    // Set when the service shuts down: ends every watch stream, which graceful shutdown
    // would otherwise wait on forever.
    closed: Arc<tokio::sync::watch::Sender<bool>>,
}

impl Default for WeightStore {
    fn default() -> Self {
        Self::new()
    }
}

impl WeightStore {
    /// An empty store: nothing published, not closed.
    pub fn new() -> Self {
        Self {
            tx: Arc::new(tokio::sync::watch::channel(None).0),
            closed: Arc::new(tokio::sync::watch::channel(false).0),
        }
    }

    /// Ends all watch streams (service shutdown).
    pub fn close(&self) {
        self.closed.send_replace(true);
    }

    /// Resolves once [`WeightStore::close`] was called.
    pub fn closed(&self) -> impl std::future::Future<Output = ()> + Send + 'static {
        let mut rx = self.closed.subscribe();
        async move {
            let _ = rx.wait_for(|c| *c).await;
        }
    }

    /// Makes `s` the latest version (non-blocking; callable from the training threads).
    pub fn publish(&self, s: WeightsSnapshot) {
        self.tx.send_replace(Some(Arc::new(s)));
    }

    /// The latest published version, if any.
    pub fn latest(&self) -> Option<Arc<WeightsSnapshot>> {
        self.tx.borrow().clone()
    }

    /// A receiver that sees every later publish (only the newest value is kept).
    pub fn subscribe(&self) -> tokio::sync::watch::Receiver<Option<Arc<WeightsSnapshot>>> {
        self.tx.subscribe()
    }
}

/// Mean and count of recent evaluation episodes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EvalSummary {
    /// Mean return of the recent evaluation episodes (last 10); `-inf` before any arrived.
    pub mean: f64,
    /// Evaluation episodes received so far (grows monotonically).
    pub count: u64,
}

#[derive(Debug, Default)]
struct StatsInner {
    returns: VecDeque<f64>,
    evals: VecDeque<f64>,
    eval_count: u64,
}

/// What one episode report added, as [`EpisodeSink`] receives it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeTally {
    /// Training episodes in the report (evaluation episodes are not counted).
    pub training: u64,
    /// Agent steps of those training episodes: summed over reports, the agent steps the
    /// learner has seen, the x axis of its TensorBoard scalars.
    pub training_steps: u64,
    /// Mean return over the recent training window (NaN when empty).
    pub mean_return: f64,
    /// Mean return over the recent evaluation window (NaN when empty).
    pub mean_eval_return: f64,
}

/// Where episode statistics go as they arrive (the learner's Prometheus gauges); the
/// weight service does not know which metrics its host exposes.
pub trait EpisodeSink: std::fmt::Debug + Send + Sync {
    /// One report arrived.
    fn episodes(&self, tally: EpisodeTally);
}

/// Discards episode statistics (benchmarks and tests that need no metrics).
impl EpisodeSink for () {
    fn episodes(&self, _: EpisodeTally) {}
}

/// Episode statistics from actors: feeds metrics and best-checkpoint selection.
#[derive(Debug, Clone)]
pub struct StatsTracker {
    inner: Arc<Mutex<StatsInner>>,
    sink: Arc<dyn EpisodeSink>,
}

const RECENT_EPISODES: usize = 100;
const RECENT_EVALS: usize = 10;

impl StatsTracker {
    /// An empty tracker that reports to `sink`.
    pub fn new(sink: Arc<dyn EpisodeSink>) -> Self {
        Self {
            inner: Arc::default(),
            sink,
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, StatsInner> {
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Adds actors' finished episodes (non-finite returns are dropped) and reports the
    /// recent means to the sink.
    pub fn record(&self, episodes: &[pb::ActorEpisode]) {
        let mut g = self.lock();
        let training = episodes.iter().filter(|e| !e.evaluation);
        let training_steps = training
            .clone()
            .map(|e| e.length)
            .fold(0u64, u64::saturating_add);
        let training = training.count() as u64;
        for e in episodes.iter().filter(|e| e.episode_return.is_finite()) {
            if e.evaluation {
                g.evals.push_back(e.episode_return);
                g.eval_count += 1;
                if g.evals.len() > RECENT_EVALS {
                    g.evals.pop_front();
                }
            } else {
                g.returns.push_back(e.episode_return);
                if g.returns.len() > RECENT_EPISODES {
                    g.returns.pop_front();
                }
            }
        }
        let mean = |v: &VecDeque<f64>| {
            if v.is_empty() {
                f64::NAN
            } else {
                v.iter().sum::<f64>() / v.len() as f64
            }
        };
        self.sink.episodes(EpisodeTally {
            training,
            training_steps,
            mean_return: mean(&g.returns),
            mean_eval_return: mean(&g.evals),
        });
    }

    /// Mean over the last 10 evaluation episodes and the count so far.
    pub fn eval_summary(&self) -> EvalSummary {
        let g = self.lock();
        let mean = if g.evals.is_empty() {
            f64::NEG_INFINITY
        } else {
            g.evals.iter().sum::<f64>() / g.evals.len() as f64
        };
        EvalSummary {
            mean,
            count: g.eval_count,
        }
    }
}

/// Weight watches one learner serves at once by default (an actor or evaluator holds one).
pub const DEFAULT_MAX_WATCHERS: usize = 256;

/// The service implementation.
#[derive(Debug, Clone)]
pub struct WeightService {
    /// Where the learner publishes weights; what the RPCs serve.
    pub store: WeightStore,
    /// Episode statistics the stats RPC records.
    pub stats: StatsTracker,
    /// One permit per open watch and per GetWeights answer not yet sent in full. A client
    /// that stops reading keeps one encoded copy of the weights (megabytes) in its stream's
    /// send buffer, so their number is bounded.
    watchers: Arc<tokio::sync::Semaphore>,
    max_watchers: usize,
}

impl WeightService {
    /// Serves `store` and records into `stats`, with at most [`DEFAULT_MAX_WATCHERS`]
    /// watches open.
    pub fn new(store: WeightStore, stats: StatsTracker) -> Self {
        Self {
            store,
            stats,
            watchers: Arc::new(tokio::sync::Semaphore::new(DEFAULT_MAX_WATCHERS)),
            max_watchers: DEFAULT_MAX_WATCHERS,
        }
    }

    /// The same with at most `max` watches open and GetWeights answers unread at once; one
    /// more is refused with RESOURCE_EXHAUSTED.
    pub fn with_max_watchers(mut self, max: usize) -> Self {
        self.watchers = Arc::new(tokio::sync::Semaphore::new(max));
        self.max_watchers = max;
        self
    }

    /// The layer that makes each GetWeights answer hold one of the watch permits until it
    /// is sent or dropped.
    fn reply_budget(&self) -> warpzone_proto::limits::ReplyBudget {
        warpzone_proto::limits::ReplyBudget::new(
            &[GET_WEIGHTS_PATH],
            self.watchers.clone(),
            self.max_watchers,
            "learner.max_weight_watchers",
        )
    }
}

/// The gRPC path of GetWeights, whose answers [`WeightService::reply_budget`] bounds.
const GET_WEIGHTS_PATH: &str = "/warpzone.v1.WeightService/GetWeights";

type ReplyStream = Pin<Box<dyn Stream<Item = Result<pb::WeightsReply, Status>> + Send + 'static>>;

#[tonic::async_trait]
impl pb::weight_service_server::WeightService for WeightService {
    async fn get_weights(
        &self,
        req: Request<pb::GetWeightsRequest>,
    ) -> Result<Response<pb::WeightsReply>, Status> {
        let r = req.into_inner();
        let Some(s) = self.store.latest() else {
            return Err(Status::unavailable(
                "no weights published yet: the learner is starting, retry shortly",
            ));
        };
        // A client ahead of the latest version holds weights of a run before this one's
        // restart from an older checkpoint: it gets this run's weights, not "unchanged".
        if r.any_version || s.version != r.newer_than {
            Ok(Response::new(s.to_reply()))
        } else {
            Ok(Response::new(pb::WeightsReply {
                version: s.version,
                unchanged: true,
                ..Default::default()
            }))
        }
    }

    type WatchWeightsStream = ReplyStream;

    async fn watch_weights(
        &self,
        req: Request<pb::WatchWeightsRequest>,
    ) -> Result<Response<Self::WatchWeightsStream>, Status> {
        let newer_than = req.into_inner().newer_than;
        let max = self.max_watchers;
        let permit = self.watchers.clone().try_acquire_owned().map_err(|_| {
            Status::resource_exhausted(format!(
                "all {max} weight watches and unread weight answers are taken: stop some actors or evaluators, or raise learner.max_weight_watchers"
            ))
        })?;
        // A watch channel holds only the newest value, so a slow client skips versions
        // instead of building an unbounded backlog of 7 MB messages.
        let s = WatchStream::new(self.store.subscribe())
            .filter_map(move |s| async move {
                s.filter(|s| s.version != newer_than)
                    .map(|s| Ok(s.to_reply()))
            })
            .take_until(self.store.closed())
            // The permit goes back when the stream is dropped, however it ends.
            .map(move |r| {
                let _held = &permit;
                r
            });
        Ok(Response::new(Box::pin(s)))
    }
}

#[tonic::async_trait]
impl pb::learner_stats_service_server::LearnerStatsService for WeightService {
    async fn report_episodes(
        &self,
        req: Request<pb::ReportEpisodesRequest>,
    ) -> Result<Response<pb::ReportEpisodesReply>, Status> {
        // Evaluation episodes choose `best.safetensors`: only evaluators may send them.
        if req.get_ref().episodes.iter().any(|e| e.evaluation) {
            warpzone_proto::net::check_evaluation_report(
                warpzone_proto::net::current(),
                req.metadata(),
            )?;
        }
        let r = req.into_inner();
        self.stats.record(&r.episodes);
        let latest_version = self.store.latest().map_or(0, |s| s.version);
        Ok(Response::new(pb::ReportEpisodesReply { latest_version }))
    }
}

/// Serves the weight and stats services on `listener` until `shutdown` resolves.
pub async fn serve(
    listener: tokio::net::TcpListener,
    service: WeightService,
    shutdown: impl std::future::Future<Output = ()> + Send,
) -> Result<(), WeightsError> {
    serve_with_routes(
        listener,
        service,
        tonic::service::Routes::default(),
        shutdown,
    )
    .await
}

/// [`serve`] with more services on the same port (a PPO learner's rollout service), so
/// actors reach everything a learner offers at one address.
pub async fn serve_with_routes(
    listener: tokio::net::TcpListener,
    service: WeightService,
    extra: tonic::service::Routes,
    shutdown: impl std::future::Future<Output = ()> + Send,
) -> Result<(), WeightsError> {
    let mut builder = warpzone_proto::net::server_builder(
        listener
            .local_addr()
            .map_err(warpzone_proto::net::NetError::Listen)?,
    )?
    .layer(service.reply_budget());
    let weights = pb::weight_service_server::WeightServiceServer::new(service.clone())
        .max_encoding_message_size(MAX_MESSAGE_BYTES)
        .max_decoding_message_size(MAX_MESSAGE_BYTES);
    let store = service.store.clone();
    let stats = pb::learner_stats_service_server::LearnerStatsServiceServer::new(service);
    // Health stays outside the token check so container and Kubernetes probes need no secret.
    let (reporter, health) = tonic_health::server::health_reporter();
    let health = health.max_decoding_message_size(warpzone_proto::limits::HEALTH_MAX_REQUEST_BYTES);
    reporter
        .set_serving::<pb::weight_service_server::WeightServiceServer<WeightService>>()
        .await;
    let shutdown = async move {
        shutdown.await;
        store.close();
        reporter
            .set_not_serving::<pb::weight_service_server::WeightServiceServer<WeightService>>()
            .await;
    };
    builder
        .add_routes(extra)
        .add_service(health)
        .add_service(InterceptedService::new(weights, check_request))
        .add_service(InterceptedService::new(stats, check_request))
        .serve_with_incoming_shutdown(
            warpzone_proto::conn::incoming(listener, warpzone_proto::conn::MAX_CONNECTIONS),
            shutdown,
        )
        .await?;
    Ok(())
}

type Chan = InterceptedService<Channel, ClientHeaders>;

/// A stream of weight versions.
pub type WeightsWatch =
    Pin<Box<dyn Stream<Item = Result<WeightsSnapshot, WeightsError>> + Send + 'static>>;

/// Client for actors and evaluators.
#[derive(Debug, Clone)]
pub struct WeightsClient {
    weights: pb::weight_service_client::WeightServiceClient<Chan>,
    stats: pb::learner_stats_service_client::LearnerStatsServiceClient<Chan>,
}

impl WeightsClient {
    /// Connects to `addr` (`host:port` or a full `http(s)://` URI), with the process's
    /// transport security (token, TLS).
    pub async fn connect(addr: &str) -> Result<Self, WeightsError> {
        let endpoint = warpzone_proto::net::endpoint(addr)?;
        let channel = endpoint
            .connect()
            .await
            .map_err(|source| WeightsError::Connect {
                addr: addr.to_owned(),
                source,
            })?;
        let weights = pb::weight_service_client::WeightServiceClient::with_interceptor(
            channel.clone(),
            ClientHeaders,
        )
        .max_decoding_message_size(MAX_MESSAGE_BYTES)
        .max_encoding_message_size(MAX_MESSAGE_BYTES);
        let stats = pb::learner_stats_service_client::LearnerStatsServiceClient::with_interceptor(
            channel,
            ClientHeaders,
        );
        Ok(Self { weights, stats })
    }

    /// The latest weights, whatever their version.
    pub async fn latest(&mut self) -> Result<WeightsSnapshot, WeightsError> {
        let r = self
            .weights
            .get_weights(pb::GetWeightsRequest {
                newer_than: 0,
                any_version: true,
            })
            .await?;
        WeightsSnapshot::from_reply(r.into_inner())
    }

    /// The latest weights unless their version is `version` (`None`): newer ones, or older
    /// ones from a learner that restarted from an older checkpoint.
    pub async fn newer_than(
        &mut self,
        version: u64,
    ) -> Result<Option<WeightsSnapshot>, WeightsError> {
        let r = self
            .weights
            .get_weights(pb::GetWeightsRequest {
                newer_than: version,
                any_version: false,
            })
            .await?
            .into_inner();
        if r.unchanged {
            Ok(None)
        } else {
            WeightsSnapshot::from_reply(r).map(Some)
        }
    }

    /// Every version other than `newer_than`, pushed as published (skipping versions
    /// when this client falls behind).
    pub async fn watch(&mut self, newer_than: u64) -> Result<WeightsWatch, WeightsError> {
        let s = self
            .weights
            .watch_weights(pb::WatchWeightsRequest { newer_than })
            .await?
            .into_inner();
        Ok(Box::pin(s.map(|r| {
            r.map_err(WeightsError::from)
                .and_then(WeightsSnapshot::from_reply)
        })))
    }

    /// Reports finished episodes; returns the learner's latest weights version.
    pub async fn report_episodes(
        &mut self,
        actor_id: &str,
        episodes: Vec<pb::ActorEpisode>,
    ) -> Result<u64, WeightsError> {
        let r = self
            .stats
            .report_episodes(pb::ReportEpisodesRequest {
                actor_id: actor_id.to_owned(),
                episodes,
            })
            .await?;
        Ok(r.into_inner().latest_version)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Default)]
    struct Seen(Mutex<Vec<EpisodeTally>>);

    impl EpisodeSink for Seen {
        fn episodes(&self, tally: EpisodeTally) {
            self.0.lock().unwrap().push(tally);
        }
    }

    #[test]
    fn a_report_counts_training_episodes_and_their_steps_but_not_evaluations() {
        let seen = Arc::new(Seen::default());
        let tracker = StatsTracker::new(seen.clone());
        let ep = |ret: f64, length: u64, evaluation: bool| pb::ActorEpisode {
            episode_return: ret,
            length,
            evaluation,
            ..Default::default()
        };
        tracker.record(&[ep(1.0, 30, false), ep(9.0, 500, true), ep(3.0, 10, false)]);
        // A non-finite return is left out of the means, its steps still happened.
        tracker.record(&[ep(f64::NAN, 5, false)]);
        let seen = seen.0.lock().unwrap();
        assert_eq!((seen[0].training, seen[0].training_steps), (2, 40));
        assert_eq!((seen[0].mean_return, seen[0].mean_eval_return), (2.0, 9.0));
        assert_eq!((seen[1].training, seen[1].training_steps), (1, 5));
        assert_eq!(seen[1].mean_return, 2.0);
    }
}
