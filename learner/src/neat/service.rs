//! The NEAT coordinator's gRPC face (`warpzone.v1.NeatService`): leases and reports go to
//! the [`Coordinator`] under one lock; a finished generation (or the final selection) goes
//! to the recorder over a channel, so no file is written while the lock is held. This module is the one place
//! coordinator errors become `tonic::Status`.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use std::sync::mpsc;

use tokio::sync::Notify;
use tonic::service::interceptor::InterceptedService;
use tonic::{Request, Response, Status};
use warpzone_proto::net::check_request;
use warpzone_proto::v1 as pb;

use super::coordinator::{Coordinator, CoordinatorError, Done, GenomeReport, Outcome};

/// How long a lease request with nothing to hand out waits for the next generation before
/// it answers empty (the actor then asks again).
const LEASE_WAIT: Duration = Duration::from_secs(2);

/// Longest actor id kept (logs and lease owners).
const MAX_ACTOR_ID: usize = 128;

/// The service: shared with the recorder through the coordinator's lock.
#[derive(Clone)]
pub struct NeatService {
    coordinator: Arc<Mutex<Coordinator>>,
    advanced: Arc<Notify>,
    done: mpsc::Sender<Done>,
    lease_ms: u64,
    max_results: usize,
    metrics: Arc<crate::metrics::Metrics>,
}

impl NeatService {
    /// Serves `coordinator`; each finished generation (and the selection) is sent on `done`, the agent steps of
    /// accepted results counted in `metrics.samples`.
    pub fn new(
        coordinator: Arc<Mutex<Coordinator>>,
        lease_for: Duration,
        done: mpsc::Sender<Done>,
        metrics: Arc<crate::metrics::Metrics>,
    ) -> NeatService {
        let max_results = lock(&coordinator).pool().config().population;
        NeatService {
            coordinator,
            advanced: Arc::new(Notify::new()),
            done,
            lease_ms: lease_for.as_millis() as u64,
            max_results,
            metrics,
        }
    }

    /// The routes to mount next to the weight and stats services (token and protocol
    /// checked).
    pub fn routes(self) -> tonic::service::Routes {
        let svc = pb::neat_service_server::NeatServiceServer::new(self)
            .max_decoding_message_size(warpzone_policy::weights::MAX_MESSAGE_BYTES);
        tonic::service::Routes::new(InterceptedService::new(svc, check_request))
    }

    fn try_lease(&self, actor: &str, max: usize) -> Result<pb::LeaseGenomesReply, Status> {
        let leased = lock(&self.coordinator).lease(actor, max, Instant::now());
        let mut genomes = Vec::with_capacity(leased.genomes.len());
        for (id, g) in leased.genomes {
            let genome_json = serde_json::to_string(&g)
                .map_err(|e| Status::internal(format!("cannot encode genome {id}: {e}")))?;
            genomes.push(pb::LeasedGenome {
                genome_id: id,
                genome_json,
            });
        }
        Ok(pb::LeaseGenomesReply {
            generation: leased.generation,
            genomes,
            lease_ms: self.lease_ms,
            finished: leased.finished,
            selection: leased.selection,
        })
    }
}

fn lock(c: &Mutex<Coordinator>) -> std::sync::MutexGuard<'_, Coordinator> {
    // A panic while holding the lock leaves a coordinator whose every step completed or
    // did not start (each method changes state only after its checks).
    c.lock().unwrap_or_else(|p| p.into_inner())
}

fn status(e: CoordinatorError) -> Status {
    match e {
        CoordinatorError::UnknownGenome { .. } | CoordinatorError::BadFitness { .. } => {
            Status::invalid_argument(e.to_string())
        }
        CoordinatorError::Pool(e) => Status::internal(format!("neat pool: {e}")),
    }
}

fn actor_id(id: &str) -> Result<&str, Status> {
    if id.is_empty() || id.len() > MAX_ACTOR_ID {
        return Err(Status::invalid_argument(format!(
            "actor_id must be 1 to {MAX_ACTOR_ID} bytes, got {}: send the actor's name",
            id.len()
        )));
    }
    Ok(id)
}

#[tonic::async_trait]
impl pb::neat_service_server::NeatService for NeatService {
    async fn lease_genomes(
        &self,
        req: Request<pb::LeaseGenomesRequest>,
    ) -> Result<Response<pb::LeaseGenomesReply>, Status> {
        let req = req.into_inner();
        let actor = actor_id(&req.actor_id)?;
        if req.max_genomes == 0 {
            return Err(Status::invalid_argument(
                "max_genomes is 0: ask for at least 1 genome",
            ));
        }
        let max = req.max_genomes as usize;
        // Registered before the first try, so a generation that ends in between still wakes
        // this request.
        let advanced = self.advanced.notified();
        tokio::pin!(advanced);
        advanced.as_mut().enable();
        let reply = self.try_lease(actor, max)?;
        if !reply.genomes.is_empty() || reply.finished {
            return Ok(Response::new(reply));
        }
        let _ = tokio::time::timeout(LEASE_WAIT, advanced).await;
        Ok(Response::new(self.try_lease(actor, max)?))
    }

    async fn report_fitness(
        &self,
        req: Request<pb::ReportFitnessRequest>,
    ) -> Result<Response<pb::ReportFitnessReply>, Status> {
        let req = req.into_inner();
        actor_id(&req.actor_id)?;
        if req.results.len() > self.max_results {
            return Err(Status::invalid_argument(format!(
                "{} results in one report, at most {} (the population): report what was leased",
                req.results.len(),
                self.max_results
            )));
        }
        let results: Vec<GenomeReport> = req
            .results
            .iter()
            .map(|r| GenomeReport {
                id: r.genome_id,
                outcome: Outcome {
                    fitness: r.fitness,
                    max_x: r.max_x,
                    frames: r.frames,
                    steps: r.steps,
                    flag: r.flag,
                },
            })
            .collect();
        let reported = lock(&self.coordinator)
            .report(req.generation, &results)
            .map_err(status)?;
        self.metrics.samples.inc_by(reported.accepted_steps);
        self.metrics
            .genome_evaluations
            .inc_by(reported.accepted as u64);
        if let Some(done) = reported.done {
            let _ = self.done.send(done);
            self.advanced.notify_waiters();
        }
        Ok(Response::new(pb::ReportFitnessReply {
            accepted: reported.accepted as u32,
            ignored: reported.ignored as u32,
            generation: reported.generation,
            finished: reported.finished,
        }))
    }
}
