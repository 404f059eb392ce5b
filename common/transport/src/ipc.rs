//! iceoryx2 shared memory between the processes of one host.
//!
//! Three publish-subscribe services per run, named after it so two runs on
//! one host never mix: `caadrl/RUN/to-learner` (many actors publish hellos
//! and trajectory batches, the learner subscribes, lossless), `caadrl/RUN/config`
//! (the learner's answers to hellos, and every local actor's credit, kept off
//! the weights service so they never displace its history) and `caadrl/RUN/weights` (history 1: a
//! late joiner gets the newest weights at once). Payloads are byte slices:
//! one kind byte, then the encoded `caadrl.v1` message.
//!
//! iceoryx2 may drop what is sent right after a port appears, so nothing
//! relies on the first message: an actor repeats its hello until it holds a
//! config and weights (then once a second, as a heartbeat), and the learner
//! answers a hello from an actor that is behind by sending config and weights
//! again; credit is cumulative and sent again at every change and every
//! heartbeat. A batch that reached no subscriber (learner not there yet, or
//! restarting) stays with the actor and is sent again. Iceoryx2 objects are
//! not `Send`: each endpoint lives on its own thread.

use super::hub::Refusal;
use super::{Hub, Link};
use crate::wire::check_peer;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::PortFactory as _;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use prost::Message;
use proto::v1;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use tokio::sync::mpsc;

const HELLO: u8 = 1;
const BATCH: u8 = 2;
const CONFIG: u8 = 3;
const WEIGHTS: u8 = 4;
/// Every local actor's credit (`Credits`, see [`super::credit`]).
const CREDITS: u8 = 6;

/// Local actor processes one run can have (subscribers of the weights).
pub const MAX_LOCAL_ACTORS: usize = 16;

#[derive(Debug, thiserror::Error)]
#[error("iceoryx2 ({what}): {message}")]
pub struct IpcError {
    what: String,
    message: String,
}

fn err(what: impl Into<String>, e: impl std::fmt::Debug) -> IpcError {
    IpcError {
        what: what.into(),
        message: format!("{e:?}"),
    }
}

type Factory = PortFactory<ipc::Service, [u8], ()>;
type Events = iceoryx2::service::port_factory::event::PortFactory<ipc::Service>;
type Listener = iceoryx2::port::listener::Listener<ipc::Service>;
type Pub = Publisher<ipc::Service, [u8], ()>;
type Sub = Subscriber<ipc::Service, [u8], ()>;

fn node() -> Result<Node<ipc::Service>, IpcError> {
    // iceoryx2 warns that it found no config file; its defaults are what we
    // want. IOX2_LOG_LEVEL=Warn (or Debug) brings its messages back.
    set_log_level_from_env_or(LogLevel::Error);
    let mut cfg = Config::global_config().clone();
    // The project's files under /dev/shm and /tmp/iceoryx2 are recognisable
    // (and removable) by their prefix; the run name in every service name
    // keeps runs apart.
    cfg.global.prefix = FileName::new(b"caadrl_").map_err(|e| err("prefix", e))?;
    NodeBuilder::new()
        .config(&cfg)
        // The binaries handle SIGINT/SIGTERM themselves (checkpoint, clean exit).
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| err("node", e))
}

struct Services {
    node: Node<ipc::Service>,
    to_learner: Factory,
    config: Factory,
    weights: Factory,
    /// Actors ring the learner after sending, so it wakes at once.
    learner_bell: Events,
}

fn services(run: &str) -> Result<Services, IpcError> {
    let node = node()?;
    let open = |topic: &str, publishers: usize, subscribers: usize, buffer: usize, history: usize, lossy: bool| {
        let name = format!("caadrl/{run}/{topic}");
        let service_name = ServiceName::new(&name).map_err(|e| err(&name, e))?;
        node.service_builder(&service_name)
            .publish_subscribe::<[u8]>()
            .max_publishers(publishers)
            .max_subscribers(subscribers)
            .max_nodes(4 * MAX_LOCAL_ACTORS)
            .subscriber_max_buffer_size(buffer)
            .subscriber_max_borrowed_samples(1)
            .history_size(history)
            .enable_safe_overflow(lossy)
            .open_or_create()
            .map_err(|e| {
                err(
                    &name,
                    format!(
                        "{e:?} (a service left by another version? remove /dev/shm/caadrl_* and \
                         /tmp/iceoryx2/*caadrl_* when no run is active, or use another --run)"
                    ),
                )
            })
    };
    let bell = |topic: &str, notifiers: usize, listeners: usize| {
        let name = format!("caadrl/{run}/{topic}");
        let service_name = ServiceName::new(&name).map_err(|e| err(&name, e))?;
        node.service_builder(&service_name)
            .event()
            .max_notifiers(notifiers)
            .max_listeners(listeners)
            .max_nodes(4 * MAX_LOCAL_ACTORS)
            .open_or_create()
            .map_err(|e| err(&name, e))
    };
    Ok(Services {
        learner_bell: bell("learner-bell", 4 * MAX_LOCAL_ACTORS, 2)?,
        // One waiting batch per actor: deeper buffers only age trajectories.
        to_learner: open("to-learner", 4 * MAX_LOCAL_ACTORS, 2, 1, 0, false)?,
        config: open("config", 2, MAX_LOCAL_ACTORS, 8, 0, true)?,
        weights: open("weights", 2, MAX_LOCAL_ACTORS, 1, 1, true)?,
        node,
    })
}

fn publisher(f: &Factory, what: &str, initial: usize) -> Result<Pub, IpcError> {
    f.publisher_builder()
        .initial_max_slice_len(initial.max(1024))
        .allocation_strategy(AllocationStrategy::PowerOfTwo)
        .backpressure_strategy(BackpressureStrategy::DiscardData)
        .max_loaned_samples(1)
        .create()
        .map_err(|e| err(what, e))
}

fn subscriber(f: &Factory, what: &str) -> Result<Sub, IpcError> {
    f.subscriber_builder().create().map_err(|e| err(what, e))
}

/// Sleeps until the bell rings or `timeout` passes.
fn wait(l: &Listener, timeout: Duration) {
    let _ = l.timed_wait(|_| {}, timeout);
}

/// Sends one message; returns how many subscribers got it.
fn send(p: &Pub, kind: u8, body: &[u8]) -> Result<usize, IpcError> {
    let sample = p.loan_slice_uninit(body.len() + 1).map_err(|e| err("loan", e))?;
    let sample = sample.write_from_fn(|i| if i == 0 { kind } else { body[i - 1] });
    sample.send().map_err(|e| err("send", e))
}

/// Drains a subscriber while `more()`, handing each (kind, body) to `f`.
fn drain(s: &Sub, more: impl Fn() -> bool, mut f: impl FnMut(u8, &[u8])) -> Result<bool, IpcError> {
    let mut any = false;
    while more()
        && let Some(sample) = s.receive().map_err(|e| err("receive", e))?
    {
        any = true;
        if let Some((&kind, body)) = sample.payload().split_first() {
            f(kind, body);
        }
    }
    Ok(any)
}

/// Runs `body` on its own thread once `setup` succeeded there, returning the
/// setup's error to the caller otherwise.
fn spawn<S: 'static>(
    name: &str,
    setup: impl FnOnce() -> Result<S, IpcError> + Send + 'static,
    body: impl FnOnce(S) + Send + 'static,
) -> Result<JoinHandle<()>, IpcError> {
    let (tx, rx) = std::sync::mpsc::channel();
    let handle = std::thread::Builder::new()
        .name(name.into())
        .spawn(move || match setup() {
            Ok(s) => {
                let _ = tx.send(Ok(()));
                body(s)
            }
            Err(e) => {
                let _ = tx.send(Err(e));
            }
        })
        .map_err(|e| err("thread", e))?;
    rx.recv().map_err(|e| err("thread", e))??;
    Ok(handle)
}

/// The learner's endpoint: forwards batches into the hub, answers hellos,
/// publishes every new weights version; returns once the run is finished
/// (after giving actors a moment to read that) or `stop` is set.
pub fn serve_learner(hub: Arc<Hub>, stop: Arc<AtomicBool>) -> Result<JoinHandle<()>, IpcError> {
    let run = hub.run().to_string();
    let size = hub.weights().encoded_len();
    let setup = move || {
        let s = services(&run)?;
        // Two learners of one run would each take some of the actors'
        // batches and publish rival weights. A learner that died (SIGKILL)
        // leaves its subscriber behind until its node is cleaned up, so clean first.
        s.node.try_cleanup_dead_nodes();
        if s.to_learner.dynamic_config().number_of_subscribers() > 0 {
            return Err(IpcError {
                what: format!("run `{run}`"),
                message: "another learner of this run is alive on this host; stop it, or give this one another --run"
                    .into(),
            });
        }
        let ports = (
            subscriber(&s.to_learner, "to-learner subscriber")?,
            publisher(&s.config, "config publisher", 4096)?,
            publisher(&s.weights, "weights publisher", size + 64)?,
        );
        let bell = s
            .learner_bell
            .listener_builder()
            .create()
            .map_err(|x| err("listener", x))?;
        Ok((s, ports, bell))
    };
    spawn("ipc-learner", setup, move |(s, (inbox, config, weights), bell)| {
        let mut watch = hub.watch_weights();
        watch.mark_changed();
        let mut credits = hub.watch_credits();
        credits.mark_changed();
        let mut finished_at: Option<Instant> = None;
        let mut last_cleanup = Instant::now();
        let mut warned = false;
        loop {
            let mut hellos = Vec::new();
            // Backpressure: what stays unread fills the actors' buffers, so they
            // wait. Once the learner is stopping, everything is read (and only
            // counted): an actor blocked on a full buffer would not see the run finish.
            let busy = drain(
                &inbox,
                || hub.has_room() || hub.intake_closed(),
                |kind, body| match kind {
                    HELLO => match v1::ActorHello::decode(body) {
                        Ok(h) => hellos.push(h),
                        Err(e) => refused(&hub, &mut warned, Refusal::Malformed, format!("hello: {e}")),
                    },
                    BATCH => match v1::TrajectoryBatch::decode(body) {
                        Ok(b) => match check_peer(b.protocol_version, &b.run, hub.run()) {
                            Ok(()) => hub.submit(b, None),
                            Err(e) => refused(&hub, &mut warned, (&e).into(), format!("batch: {e}")),
                        },
                        Err(e) => refused(&hub, &mut warned, Refusal::Malformed, format!("trajectory batch: {e}")),
                    },
                    k => refused(
                        &hub,
                        &mut warned,
                        Refusal::Malformed,
                        format!("unknown message kind {k}"),
                    ),
                },
            )
            .unwrap_or_else(|e| {
                eprintln!("learner: {e}");
                false
            });
            let current = hub.weights();
            let mut resend = watch.has_changed().unwrap_or(false);
            // Credit goes out when it changed and with every heartbeat answered,
            // so a lost message costs an actor a second at most.
            let mut resend_credits = credits.has_changed().unwrap_or(false);
            for h in hellos {
                if let Err(e) = check_peer(h.protocol_version, &h.run, hub.run()) {
                    refused(&hub, &mut warned, (&e).into(), format!("hello: {e}"));
                    continue;
                }
                if h.session != hub.session() {
                    let c = hub.run_config_for(h.actor_id, h.nonce);
                    if let Err(e) = send(&config, CONFIG, &c.encode_to_vec()) {
                        eprintln!("learner: {e}");
                    }
                    // Credit right behind the config: a joining actor rolls
                    // out as soon as it holds the weights, not a heartbeat later.
                    hub.join_ipc(c.actor_id, h.nonce, h.workers);
                    resend_credits = true;
                } else if let Some(id) = h.actor_id {
                    hub.join_ipc(id, h.nonce, h.workers);
                    resend_credits = true;
                }
                resend |= h.session != hub.session() || h.weights_version != current.version;
            }
            if resend_credits {
                credits.mark_unchanged();
                if let Err(e) = send(&config, CREDITS, &hub.credits().encode_to_vec()) {
                    eprintln!("learner: {e}");
                }
            }
            if resend {
                let w = watch.borrow_and_update().clone();
                if let Err(e) = send(&weights, WEIGHTS, &w.encode_to_vec()) {
                    eprintln!("learner: {e}");
                }
                if w.finished && finished_at.is_none() {
                    finished_at = Some(Instant::now());
                }
            }
            // Actors read the final message within their poll interval.
            if finished_at.is_some_and(|t| t.elapsed() > Duration::from_millis(500)) || stop.load(Ordering::Relaxed) {
                break;
            }
            if last_cleanup.elapsed() > Duration::from_secs(1) {
                s.node.try_cleanup_dead_nodes();
                last_cleanup = Instant::now();
            }
            if !busy {
                wait(&bell, Duration::from_millis(5));
            }
        }
    })
}

fn refused(hub: &Hub, warned: &mut bool, reason: Refusal, what: String) {
    hub.refuse(reason, format!("shared-memory {what}"));
    if !*warned {
        eprintln!("learner: refused a shared-memory message: {what} (further ones are only counted)");
        *warned = true;
    }
}

/// The actor's endpoint: hellos until the learner answered (then a heartbeat),
/// config and weights into the link, queued batches out. Returns when the
/// run is finished or `stop` is set.
pub fn connect_actor(
    link: Arc<Link>,
    mut outgoing: mpsc::Receiver<v1::TrajectoryBatch>,
    run: String,
    actor_id: Option<u32>,
    stop: Arc<AtomicBool>,
) -> Result<JoinHandle<()>, IpcError> {
    let r = run.clone();
    let setup = move || {
        let s = services(&r)?;
        let ports = (
            publisher(&s.to_learner, "to-learner publisher", 64 << 10)?,
            subscriber(&s.config, "config subscriber")?,
            subscriber(&s.weights, "weights subscriber")?,
        );
        let ring = s
            .learner_bell
            .notifier_builder()
            .create()
            .map_err(|x| err("notifier", x))?;
        Ok((s, ports, ring))
    };
    let nonce = super::unique_id();
    link.set_incarnation(nonce);
    spawn("ipc-actor", setup, move |(s, (to_learner, config, weights), ring)| {
        let mut id = actor_id;
        let mut last_hello: Option<Instant> = None;
        let mut last_cleanup = Instant::now();
        let mut pending: Option<Vec<u8>> = None;
        let mut retry_at = Instant::now();
        while !stop.load(Ordering::Relaxed) && !link.is_finished() {
            let held = link.held();
            let session = link.config().map_or(0, |c| c.session);
            let every = if held.is_some() && session != 0 {
                Duration::from_secs(1)
            } else {
                Duration::from_millis(100)
            };
            if last_hello.is_none_or(|t| t.elapsed() >= every) {
                let h = v1::ActorHello {
                    protocol_version: proto::PROTOCOL_VERSION,
                    run: run.clone(),
                    actor_id: id,
                    nonce,
                    session,
                    weights_version: held.map_or(u64::MAX, |h| h.1),
                    workers: link.workers(),
                };
                let _ = send(&to_learner, HELLO, &h.encode_to_vec());
                let _ = ring.notify();
                last_hello = Some(Instant::now());
            }
            let mut busy = drain(
                &config,
                || true,
                |kind, body| {
                    if let (CONFIG, Ok(c)) = (kind, v1::RunConfig::decode(body))
                        && c.nonce == nonce
                        && c.session != session
                    {
                        id = Some(c.actor_id);
                        if let Err(e) = link.set_config(c) {
                            eprintln!("actor: refused the learner's {e}");
                        }
                        // Say hello in the session at once: it asks for credit.
                        last_hello = None;
                    } else if let (CREDITS, Ok(all)) = (kind, v1::Credits::decode(body))
                        && let Some(c) = id.and_then(|id| all.credits.iter().find(|c| c.actor_id == id))
                    {
                        link.set_credit(all.session, c);
                    }
                },
            )
            .unwrap_or(false);
            busy |= drain(
                &weights,
                || true,
                |kind, body| {
                    if let (WEIGHTS, Ok(w)) = (kind, v1::Weights::decode(body))
                        && let Err(e) = link.set_weights(&w)
                    {
                        eprintln!("actor: refused weights: {e}");
                    }
                },
            )
            .unwrap_or(false);
            if pending.is_none()
                && let Ok(b) = outgoing.try_recv()
            {
                pending = Some(b.encode_to_vec());
            }
            if let Some(bytes) = &pending
                && Instant::now() >= retry_at
            {
                match send(&to_learner, BATCH, bytes) {
                    Ok(n) if n > 0 => {
                        pending = None;
                        busy = true;
                        let _ = ring.notify();
                    }
                    // Nobody took it (no learner, or its buffer is full): keep it.
                    Ok(_) => retry_at = Instant::now() + Duration::from_millis(1),
                    Err(e) => {
                        eprintln!("actor: {e}");
                        retry_at = Instant::now() + Duration::from_millis(500);
                    }
                }
            }
            if last_cleanup.elapsed() > Duration::from_secs(1) {
                s.node.try_cleanup_dead_nodes();
                last_cleanup = Instant::now();
            }
            if !busy {
                // Polled, not rung: the workers' queue is not an iceoryx2
                // port, and a listener's timed wait sleeps several ms at least.
                std::thread::sleep(Duration::from_micros(500));
            }
        }
    })
}
