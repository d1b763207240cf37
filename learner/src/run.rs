//! The learner as a service: the training thread plus the gRPC weight service (and an
//! optional Prometheus endpoint), stopped by a shutdown future.

use std::sync::Arc;
use std::sync::atomic::Ordering;

use crate::config::{ConfigError, LearnerConfig};
use crate::pipeline::{PipelineError, ReplayConnector, RunSummary, Shared, train};
use warpzone_policy::weights::{WeightService, WeightsError};

/// Why the learner service failed.
#[derive(Debug, thiserror::Error)]
pub enum LearnerError {
    /// The config is invalid.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The training pipeline failed to start, or failed while training or checkpointing.
    #[error(transparent)]
    Pipeline(#[from] PipelineError),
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
    /// Weight service + episode stats (gRPC).
    pub weights: tokio::net::TcpListener,
    /// Prometheus text metrics over HTTP, if wanted.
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
pub async fn run_with(
    config: LearnerConfig,
    connector: Arc<dyn ReplayConnector>,
    listeners: Listeners,
    shared: Shared,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> Result<RunSummary, LearnerError> {
    config.validate()?;
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let svc = WeightService {
        store: shared.weights.clone(),
        stats: shared.stats.clone(),
    };
    let mut rx = stop_rx.clone();
    let server = tokio::spawn(warpzone_policy::weights::serve(
        listeners.weights,
        svc,
        async move {
            let _ = rx.wait_for(|s| *s).await;
        },
    ));
    let metrics_server = listeners.metrics.map(|l| {
        let mut rx = stop_rx.clone();
        let metrics = shared.metrics.clone();
        tokio::spawn(warpzone_telemetry::metrics_http::serve_metrics(
            l,
            move || metrics.render(),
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
            let _ = done_tx.send(train(&config, connector, train_shared));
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
    let served = server.await;
    if let Some(m) = metrics_server {
        let _ = m.await;
    }
    let summary = result.map_err(|_| LearnerError::TrainingThread)??;
    if let Ok(r) = served {
        r?;
    }
    Ok(summary)
}
