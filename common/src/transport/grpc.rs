//! gRPC (tonic) across hosts: the `caadrl.v1.Learner` service, the standard
//! health service beside it, and the actor's client, which reconnects with
//! backoff when the learner goes away.
//!
//! With a token (`read_token`), every call to the Learner service must carry
//! `authorization: Bearer TOKEN`; others get UNAUTHENTICATED and are counted.
//! The health service stays open, so probes need no secret.

use super::{Hub, Link, MAX_MESSAGE_BYTES, PushTally};
use crate::wire::check_peer;
use proto::v1;
use proto::v1::learner_client::LearnerClient;
use proto::v1::learner_server::{Learner, LearnerServer};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use tokio::sync::mpsc;
use tokio_stream::wrappers::{ReceiverStream, TcpListenerStream};
use tonic::{Request, Response, Status, Streaming};

/// The learner's gRPC face: everything goes through the [`Hub`].
pub struct LearnerService {
    hub: Arc<Hub>,
}

fn refuse(e: impl std::fmt::Display) -> Status {
    Status::failed_precondition(e.to_string())
}

#[tonic::async_trait]
impl Learner for LearnerService {
    async fn push_trajectories(
        &self,
        request: Request<Streaming<v1::TrajectoryBatch>>,
    ) -> Result<Response<v1::PushSummary>, Status> {
        let mut stream = request.into_inner();
        let tally = Arc::new(PushTally::default());
        let mut sent = 0u64;
        loop {
            // Backpressure: unread messages stay in HTTP/2's window, so the actor waits.
            while !self.hub.has_room() {
                tokio::time::sleep(Duration::from_millis(5)).await;
            }
            let Some(batch) = stream.message().await? else {
                break;
            };
            check_peer(batch.protocol_version, &batch.run, self.hub.run()).map_err(refuse)?;
            self.hub.submit(batch, Some(tally.clone()));
            sent += 1;
        }
        // The summary reports what the learner made of every batch.
        let deadline = Instant::now() + Duration::from_secs(30);
        while tally.processed.load(Ordering::Relaxed) < sent && Instant::now() < deadline {
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        Ok(Response::new(v1::PushSummary {
            batches_accepted: tally.accepted.load(Ordering::Relaxed),
            batches_rejected: tally.rejected.load(Ordering::Relaxed),
            batches_dropped_stale: tally.dropped_stale.load(Ordering::Relaxed),
        }))
    }

    type WatchWeightsStream = ReceiverStream<Result<v1::Weights, Status>>;

    async fn watch_weights(
        &self,
        request: Request<v1::WatchRequest>,
    ) -> Result<Response<Self::WatchWeightsStream>, Status> {
        let r = request.into_inner();
        check_peer(r.protocol_version, &r.run, self.hub.run()).map_err(refuse)?;
        let mut watch = self.hub.watch_weights();
        let guard = self.hub.grpc_watcher();
        let (tx, rx) = mpsc::channel(1);
        tokio::spawn(async move {
            let _guard = guard;
            loop {
                let w = (*watch.borrow_and_update().clone()).clone();
                let finished = w.finished;
                if tx.send(Ok(w)).await.is_err() || finished || watch.changed().await.is_err() {
                    break;
                }
            }
        });
        Ok(Response::new(ReceiverStream::new(rx)))
    }

    async fn get_run_config(
        &self,
        request: Request<v1::GetRunConfigRequest>,
    ) -> Result<Response<v1::RunConfig>, Status> {
        let r = request.into_inner();
        check_peer(r.protocol_version, &r.run, self.hub.run()).map_err(refuse)?;
        Ok(Response::new(self.hub.run_config_for(r.actor_id, 0)))
    }
}

/// Compares without an early exit, so timing does not reveal a token's prefix.
fn same_secret(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// Serves the learner and health services on `listener` until `shutdown`;
/// with `token`, the learner service admits only callers presenting it.
pub async fn serve(
    hub: Arc<Hub>,
    listener: tokio::net::TcpListener,
    token: Option<String>,
    shutdown: impl Future<Output = ()> + Send,
) -> Result<(), tonic::transport::Error> {
    let (reporter, health) = tonic_health::server::health_reporter();
    reporter.set_serving::<LearnerServer<LearnerService>>().await;
    let counter = hub.clone();
    let check = move |req: Request<()>| -> Result<Request<()>, Status> {
        let Some(want) = &token else { return Ok(req) };
        let presented = req
            .metadata()
            .get("authorization")
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.strip_prefix("Bearer "));
        match presented {
            Some(t) if same_secret(t.as_bytes(), want.as_bytes()) => Ok(req),
            other => {
                counter.unauthenticated.fetch_add(1, Ordering::Relaxed);
                Err(Status::unauthenticated(if other.is_some() {
                    "wrong auth token: give the actor the learner's (--auth-token-file or $CAADRL_AUTH_TOKEN)"
                } else {
                    "this learner requires an auth token: give the actor --auth-token-file FILE or $CAADRL_AUTH_TOKEN"
                }))
            }
        }
    };
    let service = tonic::service::interceptor::InterceptedService::new(
        LearnerServer::new(LearnerService { hub })
            .max_decoding_message_size(MAX_MESSAGE_BYTES)
            .max_encoding_message_size(MAX_MESSAGE_BYTES),
        check,
    );
    tonic::transport::Server::builder()
        .add_service(health)
        .add_service(service)
        .serve_with_incoming_shutdown(TcpListenerStream::new(listener), shutdown)
        .await
}

/// Why the actor's client gave up for good.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    #[error("the learner at {url} refused this actor: {message}")]
    Refused { url: String, message: String },
    #[error("{0}")]
    Setup(String),
}

enum Attempt {
    Done,
    Retry(String, bool),
    Fatal(ClientError),
}

/// Runs the actor's side until the run is finished or `stop` is set:
/// fetch the config, watch weights into the link, push queued batches;
/// on a lost connection retry with backoff (0.5 s doubling to 10 s). A
/// wrong run, protocol version or token is final.
pub fn connect_actor(
    link: Arc<Link>,
    mut outgoing: mpsc::Receiver<v1::TrajectoryBatch>,
    url: String,
    run: String,
    actor_id: Option<u32>,
    token: Option<String>,
    stop: Arc<AtomicBool>,
) -> Result<(), ClientError> {
    let bearer: Option<tonic::metadata::MetadataValue<tonic::metadata::Ascii>> = match token {
        Some(t) => Some(
            format!("Bearer {t}")
                .parse()
                .map_err(|_| ClientError::Setup("the auth token is not valid in a gRPC header".into()))?,
        ),
        None => None,
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .map_err(|e| ClientError::Setup(format!("tokio runtime: {e}")))?;
    rt.block_on(async move {
        let mut id = actor_id;
        let mut backoff = Duration::from_millis(500);
        loop {
            if stop.load(Ordering::Relaxed) || link.is_finished() {
                return Ok(());
            }
            match attempt(&link, &mut outgoing, &url, &run, &mut id, bearer.clone(), &stop).await {
                Attempt::Done => return Ok(()),
                Attempt::Fatal(e) => return Err(e),
                Attempt::Retry(why, connected) => {
                    if connected {
                        backoff = Duration::from_millis(500);
                    }
                    eprintln!(
                        "actor: learner at {url}: {why}; retrying in {:.1} s",
                        backoff.as_secs_f64()
                    );
                    let until = Instant::now() + backoff;
                    while Instant::now() < until && !stop.load(Ordering::Relaxed) {
                        tokio::time::sleep(Duration::from_millis(100)).await;
                    }
                    backoff = (backoff * 2).min(Duration::from_secs(10));
                }
            }
        }
    })
}

async fn attempt(
    link: &Link,
    outgoing: &mut mpsc::Receiver<v1::TrajectoryBatch>,
    url: &str,
    run: &str,
    id: &mut Option<u32>,
    bearer: Option<tonic::metadata::MetadataValue<tonic::metadata::Ascii>>,
    stop: &AtomicBool,
) -> Attempt {
    let endpoint = match tonic::transport::Endpoint::from_shared(url.to_string()) {
        Ok(e) => e.connect_timeout(Duration::from_secs(5)),
        Err(e) => {
            return Attempt::Fatal(ClientError::Setup(format!(
                "--learner {url}: not a URL ({e}); expected e.g. http://HOST:50051"
            )));
        }
    };
    let channel = match endpoint.connect().await {
        Ok(c) => c,
        Err(e) => return Attempt::Retry(format!("cannot connect ({e})"), false),
    };
    let present = move |mut req: Request<()>| {
        if let Some(b) = &bearer {
            req.metadata_mut().insert("authorization", b.clone());
        }
        Ok(req)
    };
    let mut client = LearnerClient::with_interceptor(channel, present)
        .max_decoding_message_size(MAX_MESSAGE_BYTES)
        .max_encoding_message_size(MAX_MESSAGE_BYTES);
    let status = |s: Status, connected| {
        if matches!(s.code(), tonic::Code::FailedPrecondition | tonic::Code::Unauthenticated) {
            Attempt::Fatal(ClientError::Refused {
                url: url.to_string(),
                message: s.message().to_string(),
            })
        } else {
            Attempt::Retry(format!("{}: {}", s.code(), s.message()), connected)
        }
    };
    let request = v1::GetRunConfigRequest {
        run: run.to_string(),
        protocol_version: proto::PROTOCOL_VERSION,
        actor_id: *id,
    };
    let config = match client.get_run_config(request).await {
        Ok(c) => c.into_inner(),
        Err(s) => return status(s, false),
    };
    *id = Some(config.actor_id);
    if let Err(e) = link.set_config(config) {
        return Attempt::Fatal(ClientError::Setup(format!("the learner's {e}")));
    }
    let watch = v1::WatchRequest {
        run: run.to_string(),
        protocol_version: proto::PROTOCOL_VERSION,
        actor_id: id.unwrap_or_default(),
    };
    let mut weights = match client.watch_weights(watch).await {
        Ok(w) => w.into_inner(),
        Err(s) => return status(s, true),
    };
    let (tx, rx) = mpsc::channel(1);
    let mut push_client = client.clone();
    let mut push = tokio::spawn(async move { push_client.push_trajectories(ReceiverStream::new(rx)).await });
    loop {
        tokio::select! {
            w = weights.message() => match w {
                Ok(Some(w)) => {
                    if let Err(e) = link.set_weights(&w) {
                        eprintln!("actor: refused weights: {e}");
                    }
                    if w.finished {
                        return Attempt::Done;
                    }
                }
                Ok(None) => return Attempt::Retry("the weights stream ended".into(), true),
                Err(s) => return status(s, true),
            },
            b = outgoing.recv() => match b {
                Some(b) => if tx.send(b).await.is_err() {
                    return Attempt::Retry("the trajectory stream closed (one batch lost)".into(), true);
                },
                None => return Attempt::Done,
            },
            r = &mut push => return match r {
                Ok(Err(s)) => status(s, true),
                _ => Attempt::Retry("the trajectory stream ended".into(), true),
            },
            _ = tokio::time::sleep(Duration::from_millis(200)) => if stop.load(Ordering::Relaxed) {
                return Attempt::Done;
            },
        }
    }
}
