//! The actor process: fetch the run config, keep the newest weights, and let
//! each worker thread generate instances and POMO sampling rollouts and send
//! them to the learner. The transport (shared memory or gRPC) only fills the
//! [`Link`]; the workers never know which one it is.

use anyhow::{Result, bail};
use policy::Backend;
use policy::sampling::{WorkerId, generate_batch};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};
use transport::wire::batch_to_wire;
use transport::{DEFAULT_RUN, Link, check_run_name, grpc, ipc, read_pem, read_token};

/// What `actor` was asked to do.
#[derive(Clone, Debug, clap::Args)]
pub struct ActorOptions {
    /// Worker threads, each generating and rolling out its own batches.
    #[arg(long, default_value_t = 2)]
    pub workers: usize,
    /// The learner's gRPC address, e.g. http://10.0.0.5:50051. Without it the
    /// actor joins the learner of --run on this host over shared memory.
    #[arg(long, value_name = "URL")]
    pub learner: Option<String>,
    /// The run to join (the learner's --run).
    #[arg(long, value_name = "NAME", default_value = DEFAULT_RUN)]
    pub run: String,
    /// This actor's id, 0-999 (its instance streams are seeded by it); default:
    /// the learner assigns one from 1000 up.
    #[arg(long)]
    pub id: Option<u32>,
    /// gRPC: a file holding the learner's auth token (default: $CAADRL_AUTH_TOKEN
    /// when set). Kept off the command line, where `ps` would show it.
    #[arg(long, value_name = "FILE")]
    pub auth_token_file: Option<PathBuf>,
    /// gRPC over TLS (an https:// --learner URL): the CA certificate (PEM)
    /// that signed the learner's certificate.
    #[arg(long, value_name = "FILE")]
    pub tls_ca: Option<PathBuf>,
    /// Mutual TLS: this actor's certificate (PEM), signed by the CA the learner trusts.
    #[arg(long, value_name = "FILE", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// Mutual TLS: this actor's private key (PEM).
    #[arg(long, value_name = "FILE", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
    /// TLS: the name the learner's certificate carries, when it is not the URL's host.
    #[arg(long, value_name = "NAME")]
    pub tls_domain: Option<String>,
    /// Exit when the parent process does (used by `learner --actors N`).
    #[arg(long, hide = true)]
    pub exit_with_parent: bool,
    /// The burn backend of the rollouts: flex (the CPU), or ndarray / wgpu
    /// in builds with those cargo features (`--features wgpu`). Independent
    /// of the learner's.
    #[arg(long, value_name = "NAME", default_value_t = Backend::Flex)]
    pub backend: Backend,
    /// Seconds between status lines (0: none).
    #[arg(long, default_value_t = 10.0, value_name = "SECONDS")]
    pub status_every: f64,
}

/// How the actor's run went.
#[derive(Clone, Debug, Default)]
pub struct ActorReport {
    pub batches: u64,
    pub rollouts: u64,
    /// The learner said the run is over (rather than a signal stopping us).
    pub finished: bool,
}

/// Runs until the learner finishes the run or `stop` is set.
pub fn run(opts: &ActorOptions, stop: Arc<AtomicBool>) -> Result<ActorReport> {
    check_run_name(&opts.run).map_err(anyhow::Error::msg)?;
    if opts.id.is_some_and(|id| id >= 1000) {
        bail!("--id must be below 1000 (the learner assigns ids from 1000 up)");
    }
    if opts.workers == 0 {
        bail!("--workers must be at least 1");
    }
    if let Some(url) = &opts.learner {
        check_url(url)?;
    }
    opts.backend.device().map_err(anyhow::Error::msg)?;
    let (link, outgoing) = Link::new(opts.backend, opts.workers);
    let transport: std::thread::JoinHandle<Result<()>> = match &opts.learner {
        None => {
            let t = ipc::connect_actor(link.clone(), outgoing, opts.run.clone(), opts.id, stop.clone())?;
            std::thread::spawn(move || {
                let _ = t.join();
                Ok(())
            })
        }
        Some(url) => {
            let client = grpc::ClientOptions {
                url: url.clone(),
                run: opts.run.clone(),
                actor_id: opts.id,
                token: read_token(opts.auth_token_file.as_deref()).map_err(anyhow::Error::msg)?,
                tls: client_tls(opts)?,
            };
            let (l, s) = (link.clone(), stop.clone());
            std::thread::spawn(move || grpc::connect_actor(l, outgoing, client, s).map_err(Into::into))
        }
    };
    let where_ = opts
        .learner
        .clone()
        .unwrap_or_else(|| format!("shared memory, run `{}`", opts.run));
    eprintln!("actor: {} workers, joining the learner ({where_})", opts.workers);

    let batches = Arc::new(AtomicU64::new(0));
    let rollouts = Arc::new(AtomicU64::new(0));
    let workers: Vec<_> = (0..opts.workers as u32)
        .map(|w| {
            let (link, stop, b, r) = (link.clone(), stop.clone(), batches.clone(), rollouts.clone());
            std::thread::spawn(move || worker(&link, w, &stop, &b, &r))
        })
        .collect();

    let parent = std::os::unix::process::parent_id();
    let (mut last, mut last_rollouts) = (Instant::now(), 0u64);
    let mut announced = None;
    while !stop.load(Ordering::Relaxed) && !link.is_finished() && !transport.is_finished() {
        std::thread::sleep(Duration::from_millis(100));
        if opts.exit_with_parent && std::os::unix::process::parent_id() != parent {
            eprintln!("actor: the learner that started this actor is gone; exiting");
            break;
        }
        if announced.is_none()
            && let (Some(c), Some(h)) = (link.config(), link.held())
        {
            eprintln!(
                "actor {}: run `{}` ({}), weights version {}, {} instances per batch",
                c.actor_id, c.run, c.problem, h.1, c.instances_per_batch
            );
            announced = Some(c.actor_id);
        }
        let secs = last.elapsed().as_secs_f64();
        if opts.status_every > 0.0 && secs >= opts.status_every {
            let r = rollouts.load(Ordering::Relaxed);
            eprintln!(
                "actor {}: weights version {}, {} batches, {:.0} rollouts/s",
                announced.map_or("?".into(), |a| a.to_string()),
                link.held().map_or("-".into(), |h| h.1.to_string()),
                batches.load(Ordering::Relaxed),
                (r - last_rollouts) as f64 / secs
            );
            (last, last_rollouts) = (Instant::now(), r);
        }
    }
    let finished = link.is_finished();
    stop.store(true, Ordering::Relaxed);
    link.finish();
    for w in workers {
        let _ = w.join();
    }
    let transport_result = transport.join().unwrap_or(Ok(()));
    let report = ActorReport {
        batches: batches.load(Ordering::Relaxed),
        rollouts: rollouts.load(Ordering::Relaxed),
        finished,
    };
    transport_result?;
    Ok(report)
}

/// `--learner` must name a host and port: a typo should fail here, not
/// retry forever.
/// The TLS options read, or `None` without --tls-ca.
fn client_tls(opts: &ActorOptions) -> Result<Option<grpc::ClientTls>> {
    let Some(ca) = &opts.tls_ca else {
        if opts.tls_cert.is_some() {
            bail!("--tls-cert needs --tls-ca (the CA that signed the learner's certificate)");
        }
        return Ok(None);
    };
    let pem = |what: &str, p: &PathBuf| read_pem(what, p).map_err(anyhow::Error::msg);
    let identity = match (&opts.tls_cert, &opts.tls_key) {
        (Some(c), Some(k)) => Some((pem("--tls-cert", c)?, pem("--tls-key", k)?)),
        _ => None,
    };
    Ok(Some(grpc::ClientTls {
        ca_pem: pem("--tls-ca", ca)?,
        identity,
        domain: opts.tls_domain.clone(),
    }))
}

fn check_url(url: &str) -> Result<()> {
    let rest = url
        .strip_prefix("http://")
        .or_else(|| url.strip_prefix("https://"))
        .unwrap_or("");
    let hostport = rest.split('/').next().unwrap_or("");
    let ok = hostport
        .rsplit_once(':')
        .is_some_and(|(host, port)| !host.is_empty() && port.parse::<u16>().is_ok());
    if !ok {
        bail!("--learner `{url}`: expected http://HOST:PORT (or https:// with --tls-ca), e.g. http://10.0.0.5:50051");
    }
    Ok(())
}

/// One worker: batch k under the weights held (k restarts at 0 with each
/// new version, see [`policy::sampling`]), of as many instances as the
/// learner's credit covers, sent as soon as it is done.
fn worker(link: &Link, w: u32, stop: &AtomicBool, batches: &AtomicU64, rollouts: &AtomicU64) {
    let mut held = None;
    let (mut k, mut sequence) = (0u64, 0u64);
    loop {
        let Some(permit) = link.reserve(stop) else { break };
        let Some(snap) = link.wait_ready(stop) else { break };
        if held != Some((snap.session, snap.version)) {
            held = Some((snap.session, snap.version));
            k = 0;
        }
        let c = &snap.config;
        let id = WorkerId {
            actor: c.actor_id,
            worker: w,
        };
        let (mut batch, p_stay) = generate_batch(
            &snap.policy,
            snap.version,
            snap.class,
            snap.instances,
            c.symmetries.max(1) as usize,
            c.seed,
            id,
            k,
        );
        k += 1;
        if c.make_targets {
            // The imitation targets: made here, beside the rollouts, so more
            // actor hosts make more of them (see training's OptimConfig).
            batch.make_targets(c.heuristic_share);
        }
        let n = batch.trajectories() as u64;
        let msg = batch_to_wire(&batch, &c.run, sequence, p_stay.unwrap_or(f64::NAN));
        sequence += 1;
        permit.send(msg);
        batches.fetch_add(1, Ordering::Relaxed);
        rollouts.fetch_add(n, Ordering::Relaxed);
    }
}
