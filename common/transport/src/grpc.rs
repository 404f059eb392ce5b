//! gRPC (tonic) across hosts: the `caadrl.v1.Learner` service, the standard
//! health service beside it, and the actor's client, which reconnects with
//! backoff when the learner goes away.
//!
//! With a token (`read_token`), every call to the Learner service must carry
//! `authorization: Bearer TOKEN`; others get UNAUTHENTICATED and are counted.
//! The health service stays open, so probes need no secret. With TLS the port
//! speaks only TLS (rustls); with a client CA too, only clients presenting a
//! certificate signed by it complete the handshake (mutual TLS).

use super::hub::Refusal;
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
    max_actors: usize,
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
            // Backpressure: unread messages stay in HTTP/2's window, so the
            // actor waits. Once the learner is stopping (intake closed),
            // nothing more is read: the actor hears that the run is finished
            // on its weights stream, so this stream is not ended under it
            // (an actor told to retry would miss that and retry forever).
            while !self.hub.has_room() || self.hub.intake_closed() {
                tokio::time::sleep(Duration::from_millis(5)).await;
            }
            let batch = match stream.message().await {
                Ok(Some(b)) => b,
                Ok(None) => break,
                Err(status) => return Err(self.refused_message(status)),
            };
            self.check_caller(batch.protocol_version, &batch.run, "batch")?;
            // One read just as the intake closed is counted as dropped at shutdown.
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
        self.check_caller(r.protocol_version, &r.run, "weights watch")?;
        let mut watch = self.hub.watch_weights();
        // The actor retries with backoff, so it takes a slot when one frees.
        let guard = self.hub.grpc_watcher(self.max_actors).ok_or_else(|| {
            Status::resource_exhausted(format!(
                "the learner serves at most {} gRPC actors at once (its max_actors); retrying",
                self.max_actors
            ))
        })?;
        // The stream is this actor's connection: its credit lives and dies with it.
        let (actor, incarnation) = (r.actor_id, r.incarnation);
        self.hub.join_grpc(actor, incarnation, r.workers);
        let member = Member {
            hub: self.hub.clone(),
            actor,
            incarnation,
        };
        let mut credits = self.hub.watch_credits();
        let hub = self.hub.clone();
        let (tx, rx) = mpsc::channel(1);
        tokio::spawn(async move {
            let (_guard, _member) = (guard, member);
            let mut sent: Option<v1::Credit> = None;
            loop {
                let w = (*watch.borrow_and_update().clone()).clone();
                let finished = w.finished;
                if tx.send(Ok(w)).await.is_err() || finished {
                    break;
                }
                // Credit notices between weights versions.
                loop {
                    if let Some(c) = hub.credit_for(actor)
                        && c.incarnation == incarnation
                        && sent.as_ref() != Some(&c)
                    {
                        sent = Some(c);
                        if tx.send(Ok(hub.credit_notice(c))).await.is_err() {
                            return;
                        }
                    }
                    tokio::select! {
                        r = watch.changed() => match r {
                            Ok(()) => break,
                            Err(_) => return,
                        },
                        r = credits.changed() => if r.is_err() {
                            return;
                        },
                    }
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
        self.check_caller(r.protocol_version, &r.run, "run config request")?;
        Ok(Response::new(self.hub.run_config_for(r.actor_id, 0)))
    }
}

impl LearnerService {
    /// The version and run every call carries: a mismatch is counted and
    /// refused with a status naming both sides.
    fn check_caller(&self, protocol_version: u32, run: &str, what: &str) -> Result<(), Status> {
        check_peer(protocol_version, run, self.hub.run()).map_err(|e| {
            self.hub.refuse((&e).into(), format!("gRPC {what}: {e}"));
            Status::failed_precondition(e.to_string())
        })
    }

    /// Counts a batch that never decoded (too large, or not protobuf) and
    /// says so to the sender; a stream cut by a vanished actor is no refusal
    /// (nothing of its half-received batch is kept either way).
    fn refused_message(&self, status: Status) -> Status {
        let reason = match status.code() {
            // tonic refuses a message over max_decoding_message_size before reading it.
            tonic::Code::OutOfRange => Refusal::Oversized,
            // tonic-prost maps prost's DecodeError to INTERNAL.
            tonic::Code::Internal if status.message().contains("failed to decode Protobuf message") => {
                Refusal::Malformed
            }
            _ => return status,
        };
        self.hub
            .refuse(reason, format!("gRPC trajectory batch: {}", status.message()));
        status
    }
}

/// A gRPC actor's place in flow control, while its weights stream is open.
struct Member {
    hub: Arc<Hub>,
    actor: u32,
    incarnation: u64,
}

impl Drop for Member {
    fn drop(&mut self) {
        self.hub.leave_grpc(self.actor, self.incarnation);
    }
}

/// Compares without an early exit, so timing does not reveal a token's prefix.
pub(crate) fn same_secret(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// TLS on the learner's port (PEM): its certificate chain and key and, for
/// mutual TLS, the CA whose client certificates it admits.
#[derive(Clone, Debug)]
pub struct ServerTls {
    pub cert_pem: Vec<u8>,
    pub key_pem: Vec<u8>,
    pub client_ca_pem: Option<Vec<u8>>,
}

/// Whom the learner's gRPC port admits, and how much.
#[derive(Clone, Debug)]
pub struct ServeOptions {
    /// The shared token every Learner call must carry.
    pub token: Option<String>,
    pub tls: Option<ServerTls>,
    /// Actors watching weights at once; more are told to retry later.
    pub max_actors: usize,
    /// The largest message either way.
    pub max_message_bytes: usize,
}

impl Default for ServeOptions {
    fn default() -> Self {
        ServeOptions {
            token: None,
            tls: None,
            max_actors: 256,
            max_message_bytes: MAX_MESSAGE_BYTES,
        }
    }
}

/// How often each side pings a gRPC connection, and how long it waits for the answer.
pub const KEEPALIVE: Duration = Duration::from_secs(15);

/// Serves the learner and health services on `listener` until `shutdown`,
/// admitting callers as `opts` says.
pub async fn serve(
    hub: Arc<Hub>,
    listener: tokio::net::TcpListener,
    opts: ServeOptions,
    shutdown: impl Future<Output = ()> + Send,
) -> Result<(), tonic::transport::Error> {
    let ServeOptions {
        token,
        tls,
        max_actors,
        max_message_bytes,
    } = opts;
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
                let what = if other.is_some() { "a wrong" } else { "no" };
                counter.refuse(Refusal::Unauthenticated, format!("gRPC call with {what} auth token"));
                Err(Status::unauthenticated(if other.is_some() {
                    "wrong auth token: give the actor the learner's (--auth-token-file or $CAADRL_AUTH_TOKEN)"
                } else {
                    "this learner requires an auth token: give the actor --auth-token-file FILE or $CAADRL_AUTH_TOKEN"
                }))
            }
        }
    };
    let service = tonic::service::interceptor::InterceptedService::new(
        LearnerServer::new(LearnerService { hub, max_actors })
            .max_decoding_message_size(max_message_bytes)
            .max_encoding_message_size(max_message_bytes),
        check,
    );
    // A peer that stops answering HTTP/2 pings (a stalled or vanished host)
    // is cut off, freeing its max_actors slot; a live actor that was merely
    // paused reconnects by itself.
    let mut builder = tonic::transport::Server::builder()
        .http2_keepalive_interval(Some(KEEPALIVE))
        .http2_keepalive_timeout(Some(KEEPALIVE));
    if let Some(t) = tls {
        let mut config = tonic::transport::ServerTlsConfig::new()
            .identity(tonic::transport::Identity::from_pem(t.cert_pem, t.key_pem));
        if let Some(ca) = t.client_ca_pem {
            config = config.client_ca_root(tonic::transport::Certificate::from_pem(ca));
        }
        builder = builder.tls_config(config)?;
    }
    builder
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

/// The actor's TLS (PEM): the CA that signed the learner's certificate, and
/// its own certificate and key when the learner asks for one (mutual TLS).
#[derive(Clone, Debug, Default)]
pub struct ClientTls {
    pub ca_pem: Vec<u8>,
    pub identity: Option<(Vec<u8>, Vec<u8>)>,
    /// The name the learner's certificate must carry (default: the URL's host).
    pub domain: Option<String>,
}

/// Where and as whom an actor connects.
#[derive(Clone, Debug)]
pub struct ClientOptions {
    /// `http://HOST:PORT`, or `https://HOST:PORT` with `tls`.
    pub url: String,
    pub run: String,
    /// The id to ask for (`None`: the learner assigns one).
    pub actor_id: Option<u32>,
    pub token: Option<String>,
    pub tls: Option<ClientTls>,
}

/// Runs the actor's side until the run is finished or `stop` is set:
/// fetch the config, watch weights into the link, push queued batches;
/// on a lost connection retry with backoff (0.5 s doubling to 10 s). A
/// wrong run, protocol version or token is final.
pub fn connect_actor(
    link: Arc<Link>,
    mut outgoing: mpsc::Receiver<v1::TrajectoryBatch>,
    opts: ClientOptions,
    stop: Arc<AtomicBool>,
) -> Result<(), ClientError> {
    let ClientOptions {
        url,
        run,
        actor_id,
        token,
        tls,
    } = opts;
    match (url.starts_with("https://"), &tls) {
        (true, None) => {
            return Err(ClientError::Setup(format!(
                "{url}: https needs the CA that signed the learner's certificate (--tls-ca FILE)"
            )));
        }
        (false, Some(_)) => {
            return Err(ClientError::Setup(format!("{url}: TLS options given, so use https://")));
        }
        _ => {}
    }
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
            let who = Who {
                url: &url,
                run: &run,
                bearer: bearer.clone(),
                tls: tls.as_ref(),
            };
            match attempt(&link, &mut outgoing, &who, &mut id, &stop).await {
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

/// One connection attempt's fixed inputs.
struct Who<'a> {
    url: &'a str,
    run: &'a str,
    bearer: Option<tonic::metadata::MetadataValue<tonic::metadata::Ascii>>,
    tls: Option<&'a ClientTls>,
}

async fn attempt(
    link: &Link,
    outgoing: &mut mpsc::Receiver<v1::TrajectoryBatch>,
    who: &Who<'_>,
    id: &mut Option<u32>,
    stop: &AtomicBool,
) -> Attempt {
    let (url, run, bearer) = (who.url, who.run, who.bearer.clone());
    let mut endpoint = match tonic::transport::Endpoint::from_shared(url.to_string()) {
        // The actor pings too: a connection cut without a word (a network
        // pulled, a host gone) otherwise leaves its streams waiting forever on
        // a peer that will never answer, and the actor out of the run.
        Ok(e) => e
            .connect_timeout(Duration::from_secs(5))
            .http2_keep_alive_interval(KEEPALIVE)
            .keep_alive_timeout(KEEPALIVE)
            .keep_alive_while_idle(true),
        Err(e) => {
            return Attempt::Fatal(ClientError::Setup(format!(
                "--learner {url}: not a URL ({e}); expected e.g. http://HOST:50051"
            )));
        }
    };
    if let Some(t) = who.tls {
        let mut config =
            tonic::transport::ClientTlsConfig::new().ca_certificate(tonic::transport::Certificate::from_pem(&t.ca_pem));
        if let Some((cert, key)) = &t.identity {
            config = config.identity(tonic::transport::Identity::from_pem(cert, key));
        }
        if let Some(d) = &t.domain {
            config = config.domain_name(d.clone());
        }
        endpoint = match endpoint.tls_config(config) {
            Ok(e) => e,
            Err(e) => return Attempt::Fatal(ClientError::Setup(format!("TLS: {e}"))),
        };
    }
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
    // A connection of its own in flow control: credit granted to an earlier
    // one is void on both sides.
    let incarnation = super::unique_id();
    link.set_incarnation(incarnation);
    let watch = v1::WatchRequest {
        run: run.to_string(),
        protocol_version: proto::PROTOCOL_VERSION,
        actor_id: id.unwrap_or_default(),
        workers: link.workers(),
        incarnation,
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
