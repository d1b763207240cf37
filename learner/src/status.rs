//! The learner's status RPC (`LearnerStatusService`): its counters as typed fields, served
//! on the learner's port beside the weight service, and [`StatusClient`] for
//! `warpzone train`'s progress line and `warpzone status`. Prometheus is for dashboards;
//! programs that need a number ask for it here rather than parse exposition text.

use std::sync::Arc;

use tonic::service::interceptor::InterceptedService;
use tonic::transport::Channel;
use tonic::{Request, Response, Status};
use warpzone_proto::net::{ClientHeaders, check_request};
use warpzone_proto::v1 as pb;

use crate::config::Algorithm;
use crate::metrics::Metrics;

/// Why asking a learner for its status failed.
#[derive(Debug, thiserror::Error)]
pub enum StatusError {
    /// No connection could be made.
    #[error(
        "cannot reach the learner at {addr}: {source}; check the learner is running and --learner-addr"
    )]
    Connect {
        /// Address dialled.
        addr: String,
        /// The transport error.
        source: tonic::transport::Error,
    },
    /// The learner answered with an error status (an older learner without the RPC
    /// answers `unimplemented`).
    #[error("the learner refused the status request: {0}")]
    Rpc(#[from] Status),
    /// TLS or token setup failed.
    #[error("transport security: {0}")]
    Security(#[from] warpzone_proto::net::NetError),
}

/// The service: reads the learner's metrics at each call.
#[derive(Debug, Clone)]
pub struct StatusService {
    metrics: Arc<Metrics>,
    algorithm: Algorithm,
}

impl StatusService {
    /// Reports `metrics` as a learner running `algorithm`.
    pub fn new(metrics: Arc<Metrics>, algorithm: Algorithm) -> Self {
        Self { metrics, algorithm }
    }

    /// `routes` with this service added, behind the token check.
    pub fn add_to(self, routes: tonic::service::Routes) -> tonic::service::Routes {
        let svc = pb::learner_status_service_server::LearnerStatusServiceServer::new(self);
        routes.add_service(InterceptedService::new(svc, check_request))
    }

    /// The reply, as of now.
    pub fn snapshot(&self) -> pb::LearnerStatusReply {
        let m = &self.metrics;
        let neat = self.algorithm == Algorithm::Neat;
        pb::LearnerStatusReply {
            algorithm: algorithm_name(self.algorithm).to_owned(),
            updates: m.updates.get(),
            samples: m.samples.get(),
            agent_steps: m.agent_steps.get(),
            episodes: m.episodes.get(),
            weights_version: m.weights_version.get() as u64,
            loss: if neat { f64::NAN } else { m.loss.get() },
            mean_q: if self.algorithm == Algorithm::Dqn {
                m.mean_q.get()
            } else {
                f64::NAN
            },
            updates_per_s: m.updates_per_s.get(),
            stale_segments: m.stale_segments.get(),
            episode_return: m.episode_return.get(),
            eval_return: m.eval_return.get(),
            generation: if neat {
                m.weights_version.get() as u64
            } else {
                0
            },
            best_fitness: if neat { m.best_fitness.get() } else { f64::NAN },
            species: if neat { m.species.get() as u32 } else { 0 },
        }
    }
}

/// The config's spelling of `a` (`learner.algorithm`).
pub fn algorithm_name(a: Algorithm) -> &'static str {
    match a {
        Algorithm::Dqn => "dqn",
        Algorithm::Ppo => "ppo",
        Algorithm::Neat => "neat",
    }
}

#[tonic::async_trait]
impl pb::learner_status_service_server::LearnerStatusService for StatusService {
    async fn status(
        &self,
        _: Request<pb::LearnerStatusRequest>,
    ) -> Result<Response<pb::LearnerStatusReply>, Status> {
        Ok(Response::new(self.snapshot()))
    }
}

/// A client of one learner's status RPC.
#[derive(Debug, Clone)]
pub struct StatusClient {
    inner: pb::learner_status_service_client::LearnerStatusServiceClient<
        InterceptedService<Channel, ClientHeaders>,
    >,
}

impl StatusClient {
    /// Connects to `addr` (`host:port` or a full `http(s)://` URI), with the process's
    /// transport security (token, TLS).
    pub async fn connect(addr: &str) -> Result<Self, StatusError> {
        let channel = warpzone_proto::net::endpoint(addr)?
            .connect()
            .await
            .map_err(|source| StatusError::Connect {
                addr: addr.to_owned(),
                source,
            })?;
        Ok(Self {
            inner: pb::learner_status_service_client::LearnerStatusServiceClient::with_interceptor(
                channel,
                ClientHeaders,
            ),
        })
    }

    /// The learner's status now.
    pub async fn status(&mut self) -> Result<pb::LearnerStatusReply, StatusError> {
        Ok(self
            .inner
            .status(pb::LearnerStatusRequest {})
            .await?
            .into_inner())
    }
}
