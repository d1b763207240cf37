//! The learner as a service: the training thread plus the gRPC weight service (and an
//! optional Prometheus endpoint), stopped by a shutdown future.

use std::sync::Arc;
use std::sync::atomic::Ordering;

use std::sync::atomic::AtomicU64;

use crate::config::{Algorithm, ConfigError, LearnerConfig};
use crate::pipeline::{PipelineError, ReplayConnector, RunSummary, Shared, train};
use crate::ppo::{PpoError, PpoInputs, train_ppo};
use crate::status::StatusService;
use warpzone_policy::rollout::{RolloutCounters, RolloutServer};
use warpzone_policy::weights::{WeightService, WeightsError};

/// How long a stopping learner waits for its clients to hang up.
const SHUTDOWN_GRACE: std::time::Duration = std::time::Duration::from_secs(5);

/// Why the learner service failed.
#[derive(Debug, thiserror::Error)]
pub enum LearnerError {
    /// The config is invalid.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The training pipeline failed to start, or failed while training or checkpointing.
    #[error(transparent)]
    Pipeline(#[from] PipelineError),
    /// PPO training failed.
    #[error(transparent)]
    Ppo(#[from] PpoError),
    /// The NEAT coordinator failed to start or to record.
    #[error(transparent)]
    Neat(#[from] crate::neat::NeatRunError),
    /// The gRPC weight service failed.
    #[error(transparent)]
    Weights(#[from] WeightsError),
    /// A TensorBoard event file failed; [`run`] and [`run_with`] report these as
    /// [`LearnerError::Pipeline`] instead.
    #[error(transparent)]
    Metrics(#[from] warpzone_telemetry::TensorboardError),
    /// The training thread dropped its result without sending it (it panicked).
    #[error("the training thread ended without a result (it panicked): see the log above")]
    TrainingThread,
}

/// Listeners the learner serves on.
#[derive(Debug)]
pub struct Listeners {
    /// Weight service + episode stats (gRPC), and PPO's rollout service.
    pub weights: tokio::net::TcpListener,
    /// Prometheus metrics (`/metrics`, OpenMetrics text) over HTTP, if wanted.
    pub metrics: Option<tokio::net::TcpListener>,
}

/// Trains until `shutdown` resolves or `config.max_updates` is reached, serving weights
/// meanwhile. On shutdown the training thread finishes its update, publishes and
/// checkpoints, then the services stop.
pub async fn run(
    config: LearnerConfig,
    connector: Arc<dyn ReplayConnector>,
    listeners: Listeners,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> Result<RunSummary, LearnerError> {
    run_with(config, connector, listeners, Shared::new(), shutdown).await
}

/// [`run`] with caller-provided shared state (to read metrics or weights in-process).
/// With `algorithm = "ppo"` the replay connector is not used: actors stream rollout
/// segments to the learner's own port instead; with `algorithm = "neat"` they lease genomes
/// there.
pub async fn run_with(
    config: LearnerConfig,
    connector: Arc<dyn ReplayConnector>,
    listeners: Listeners,
    shared: Shared,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> Result<RunSummary, LearnerError> {
    config.validate()?;
    match config.algorithm {
        Algorithm::Dqn => {
            let routes = tonic::service::Routes::default();
            let watchers = config.max_weight_watchers;
            serve_and_train(
                listeners,
                shared,
                routes,
                Algorithm::Dqn,
                watchers,
                shutdown,
                move |shared| Ok(train(&config, connector, shared)?),
            )
            .await
        }
        Algorithm::Ppo => run_ppo(config, listeners, shared, shutdown).await,
        Algorithm::Neat => run_neat(config, listeners, shared, shutdown).await,
    }
}

/// The PPO learner as a service: the weight service plus the rollout service actors
/// stream segments to, on one port, and the PPO training thread.
pub async fn run_ppo(
    config: LearnerConfig,
    listeners: Listeners,
    shared: Shared,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> Result<RunSummary, LearnerError> {
    config.validate()?;
    if config.algorithm != Algorithm::Ppo {
        return Err(ConfigError::Invalid {
            field: "algorithm",
            problem: "is not \"ppo\": run the dqn family with run_with and a replay connector"
                .into(),
        }
        .into());
    }
    // Room for one update's segments while the previous update runs; beyond that the
    // service stops reading and actors wait.
    let (tx, queue) = tokio::sync::mpsc::channel(config.ppo.segments_per_update);
    let version = Arc::new(AtomicU64::new(0));
    let counters = Arc::new(RolloutCounters::default());
    let (rollouts, closer) = RolloutServer::new(
        tx,
        config.model.obs,
        config.model.num_actions,
        config.ppo.segment_len,
        version.clone(),
        counters.clone(),
    );
    let inputs = PpoInputs {
        queue,
        version,
        counters,
        runtime: tokio::runtime::Handle::current(),
    };
    let watchers = config.max_weight_watchers;
    serve_and_train(
        listeners,
        shared,
        rollouts.routes(),
        Algorithm::Ppo,
        watchers,
        shutdown,
        move |shared| {
            let trained = train_ppo(&config, &shared, inputs);
            // End the actors' open streams, so graceful shutdown need not wait for them.
            closer.close();
            Ok(trained?)
        },
    )
    .await
}

/// The NEAT learner as a service: the NEAT, weight and stats services on one port (actors
/// report episodes through the stats service as usual), and the recorder on the training
/// thread. After the generation budget the service answers `finished` until shutdown.
pub async fn run_neat(
    config: LearnerConfig,
    listeners: Listeners,
    shared: Shared,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> Result<RunSummary, LearnerError> {
    config.validate()?;
    if config.algorithm != Algorithm::Neat {
        return Err(ConfigError::Invalid {
            field: "algorithm",
            problem: "is not \"neat\": run the other algorithms with run_with".into(),
        }
        .into());
    }
    let mut neat = crate::neat::NeatRun::new(&config, &shared)?;
    let routes = neat.routes();
    serve_and_train(
        listeners,
        shared,
        routes,
        Algorithm::Neat,
        config.max_weight_watchers,
        shutdown,
        move |shared| Ok(neat.record(&shared)?),
    )
    .await
}

/// Serves weights, the status RPC (for `algorithm`), the `extra` routes and metrics while
/// `train` runs on its own thread; on shutdown, sets the stop flag and waits for `train`
/// to finish first.
async fn serve_and_train(
    listeners: Listeners,
    shared: Shared,
    extra: tonic::service::Routes,
    algorithm: Algorithm,
    max_watchers: usize,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
    train: impl FnOnce(Shared) -> Result<RunSummary, LearnerError> + Send + 'static,
) -> Result<RunSummary, LearnerError> {
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let svc = WeightService::new(shared.weights.clone(), shared.stats.clone())
        .with_max_watchers(max_watchers);
    let extra = StatusService::new(shared.metrics.clone(), algorithm).add_to(extra);
    let mut rx = stop_rx.clone();
    let server = tokio::spawn(warpzone_policy::weights::serve_with_routes(
        listeners.weights,
        svc,
        extra,
        async move {
            let _ = rx.wait_for(|s| *s).await;
        },
    ));
    let metrics_server = listeners.metrics.map(|l| {
        let mut rx = stop_rx.clone();
        tokio::spawn(warpzone_telemetry::metrics::serve(
            l,
            Arc::new(shared.metrics.registry()),
            async move {
                let _ = rx.wait_for(|s| *s).await;
            },
        ))
    });

    let (done_tx, done_rx) = tokio::sync::oneshot::channel();
    let train_shared = shared.clone();
    std::thread::Builder::new()
        .name("learner-train".into())
        .spawn(move || {
            let _ = done_tx.send(train(train_shared));
        })
        .map_err(|source| PipelineError::Spawn {
            name: "train",
            source,
        })?;

    tokio::pin!(shutdown);
    tokio::pin!(done_rx);
    let result = tokio::select! {
        r = &mut done_rx => r,
        _ = &mut shutdown => {
            shared.stop.store(true, Ordering::Relaxed);
            (&mut done_rx).await
        }
    };
    let _ = stop_tx.send(true);
    // Clients that keep a stream open (an actor still running, a half-open connection)
    // would hold graceful shutdown forever: after the grace period they are cut off.
    let mut server = server;
    let served = match tokio::time::timeout(SHUTDOWN_GRACE, &mut server).await {
        Ok(r) => r,
        Err(_) => {
            tracing::warn!(
                seconds = SHUTDOWN_GRACE.as_secs(),
                "clients still connected after the shutdown grace period; closing their connections"
            );
            server.abort();
            Ok(Ok(()))
        }
    };
    if let Some(m) = metrics_server {
        let _ = m.await;
    }
    let summary = result.map_err(|_| LearnerError::TrainingThread)??;
    if let Ok(r) = served {
        r?;
    }
    Ok(summary)
}
