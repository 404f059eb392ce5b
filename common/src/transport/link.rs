//! The actor's side of both transports: the run config and the newest
//! weights (decoded once, shared by every worker), and the queue of batches
//! the workers send.

use super::verify_weights;
use crate::generator::ProblemClass;
use crate::model::{Backend, Policy, PolicyConfig};
use crate::train::policy_from_bytes;
use crate::wire::model_from_wire;
use proto::v1;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;
use tokio::sync::mpsc;

/// What a worker needs for its next batch.
#[derive(Clone)]
pub struct Snapshot {
    pub config: v1::RunConfig,
    pub class: ProblemClass,
    pub session: u64,
    pub version: u64,
    pub policy: Arc<Policy>,
}

#[derive(Default)]
struct State {
    config: Option<(v1::RunConfig, ProblemClass, PolicyConfig)>,
    weights: Option<(u64, u64, Arc<Policy>)>,
    finished: bool,
}

/// Shared by an actor's workers and its transport.
pub struct Link {
    state: Mutex<State>,
    changed: Condvar,
    outgoing: mpsc::Sender<v1::TrajectoryBatch>,
    backend: Backend,
}

/// Batches waiting for the transport; small, so workers pause (rather than
/// pile up memory) while the learner is away.
const OUTGOING: usize = 1;

impl Link {
    /// A link and the receiver of outgoing batches, which the transport drains.
    pub fn new(backend: Backend) -> (Arc<Link>, mpsc::Receiver<v1::TrajectoryBatch>) {
        let (tx, rx) = mpsc::channel(OUTGOING);
        let link = Link {
            state: Mutex::new(State::default()),
            changed: Condvar::new(),
            outgoing: tx,
            backend,
        };
        (Arc::new(link), rx)
    }

    /// Adopts a run config from the learner, refusing one that does not parse.
    pub fn set_config(&self, c: v1::RunConfig) -> Result<(), String> {
        let class: ProblemClass = c.problem.parse().map_err(|e| format!("run config: problem: {e}"))?;
        let model = match &c.model {
            None => return Err("run config: model is missing".into()),
            Some(m) => model_from_wire(m).map_err(|e| format!("run config: {e}"))?,
        };
        if c.instances_per_batch == 0 {
            return Err("run config: instances_per_batch is 0".into());
        }
        let mut s = self.state.lock().expect("link lock");
        if s.config.as_ref().is_some_and(|(old, ..)| old.session != c.session) {
            // Weights of another learner belong to another model.
            s.weights = None;
        }
        s.config = Some((c, class, model));
        drop(s);
        self.changed.notify_all();
        Ok(())
    }

    /// The config held, if any.
    pub fn config(&self) -> Option<v1::RunConfig> {
        self.state
            .lock()
            .expect("link lock")
            .config
            .as_ref()
            .map(|c| c.0.clone())
    }

    /// (session, version) of the weights held.
    pub fn held(&self) -> Option<(u64, u64)> {
        self.state
            .lock()
            .expect("link lock")
            .weights
            .as_ref()
            .map(|w| (w.0, w.1))
    }

    /// Adopts weights (hash checked, decoded for the config's model) unless
    /// they are the ones held. Returns whether they were new. A `finished`
    /// message ends the actor.
    pub fn set_weights(&self, w: &v1::Weights) -> Result<bool, String> {
        if w.finished {
            self.finish();
            return Ok(false);
        }
        let model = {
            let s = self.state.lock().expect("link lock");
            if s.weights.as_ref().is_some_and(|h| (h.0, h.1) == (w.session, w.version)) {
                return Ok(false);
            }
            match &s.config {
                Some((c, _, m)) if c.session == w.session => m.clone(),
                // Weights before (or from another learner than) the config: wait for it.
                _ => return Ok(false),
            }
        };
        verify_weights(w)?;
        let device = self.backend.device()?;
        let policy = policy_from_bytes(&model, w.weights.clone(), &device)
            .map_err(|e| format!("weights version {}: {e}", w.version))?;
        self.state.lock().expect("link lock").weights = Some((w.session, w.version, Arc::new(policy)));
        self.changed.notify_all();
        Ok(true)
    }

    /// The run is over (or the actor is stopping): workers return.
    pub fn finish(&self) {
        self.state.lock().expect("link lock").finished = true;
        self.changed.notify_all();
    }

    pub fn is_finished(&self) -> bool {
        self.state.lock().expect("link lock").finished
    }

    /// Blocks until a config and weights are held, returning them; None once
    /// the run is finished or `stop` is set.
    pub fn wait_ready(&self, stop: &AtomicBool) -> Option<Snapshot> {
        let mut s = self.state.lock().expect("link lock");
        loop {
            if s.finished || stop.load(Ordering::Relaxed) {
                return None;
            }
            if let (Some((c, class, _)), Some((session, version, p))) = (&s.config, &s.weights) {
                return Some(Snapshot {
                    config: c.clone(),
                    class: *class,
                    session: *session,
                    version: *version,
                    policy: p.clone(),
                });
            }
            s = self
                .changed
                .wait_timeout(s, Duration::from_millis(200))
                .expect("link lock")
                .0;
        }
    }

    /// Waits for room in the queue; None if the actor stopped meanwhile.
    /// Workers reserve before they generate, so a batch starts from the
    /// newest weights at the moment the learner can take it, instead of
    /// waiting, finished and ageing, for a slot.
    pub fn reserve(&self, stop: &AtomicBool) -> Option<mpsc::Permit<'_, v1::TrajectoryBatch>> {
        loop {
            match self.outgoing.try_reserve() {
                Ok(p) => return Some(p),
                Err(mpsc::error::TrySendError::Closed(())) => return None,
                Err(mpsc::error::TrySendError::Full(())) => {
                    if stop.load(Ordering::Relaxed) || self.is_finished() {
                        return None;
                    }
                    // Polled, not awaited: workers are plain threads; the wait is short.
                    std::thread::sleep(Duration::from_micros(500));
                }
            }
        }
    }

    /// Queues a batch for the transport, waiting while the queue is full;
    /// false if the actor stopped meanwhile.
    pub fn send(&self, batch: v1::TrajectoryBatch, stop: &AtomicBool) -> bool {
        match self.reserve(stop) {
            Some(p) => {
                p.send(batch);
                true
            }
            None => false,
        }
    }
}
