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
use std::time::{Duration, Instant};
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
    /// (session, version): trajectories of versions <= version are not wanted.
    closed: Option<(u64, u64)>,
    /// Synchronous runs: what the workers started under the weights held.
    started: Started,
    finished: bool,
}

/// Instances this actor's workers started under one version of the weights.
/// A synchronous learner (max_staleness 0) trains on one step's worth of
/// each version and drops the rest, so past that the workers wait for the
/// next weights instead of rolling out a batch that is thrown away; without
/// this the batch started between the last useful one and the learner's
/// closed notice was, a third of all rollouts with one worker at pdp20.
#[derive(Default)]
struct Started {
    /// (session, version) counted.
    of: (u64, u64),
    instances: u64,
    /// Since when the step's worth has been started without the learner
    /// closing the version (see [`PATIENCE`]).
    full_since: Option<Instant>,
}

/// How long workers wait, having started a step's worth of instances,
/// for the learner's closed notice or new weights before they start
/// another batch anyway: a batch lost on the way (or refused) would
/// otherwise leave a synchronous learner short for good. Too short costs
/// only a batch that may be dropped; the notice usually comes within
/// milliseconds of the last batch's arrival.
pub const PATIENCE: Duration = Duration::from_secs(3);

/// Shared by an actor's workers and its transport.
pub struct Link {
    state: Mutex<State>,
    changed: Condvar,
    outgoing: mpsc::Sender<v1::TrajectoryBatch>,
    backend: Backend,
}

impl Started {
    /// Counts a batch about to start under `held`, or says to wait: the
    /// run is synchronous and a step's worth of `held` is under way,
    /// started less than `patience` ago.
    fn claim(&mut self, c: &v1::RunConfig, held: (u64, u64), patience: Duration) -> bool {
        let step = u64::from(c.instances_per_step);
        if c.max_staleness > 0 || step == 0 {
            return true;
        }
        if self.of != held {
            *self = Started {
                of: held,
                ..Started::default()
            };
        }
        if self.instances >= step {
            let since = *self.full_since.get_or_insert_with(Instant::now);
            if since.elapsed() < patience {
                return false;
            }
            // Still open: the learner lacks instances after all. One more batch.
            self.full_since = None;
        }
        self.instances += u64::from(c.instances_per_batch);
        true
    }
}

impl Link {
    /// A link for `workers` worker threads and the receiver of outgoing
    /// batches, which the transport drains. The queue holds one batch per
    /// worker: a worker reserves its slot before it rolls out (see
    /// [`Link::reserve`]), so with fewer slots the workers would take
    /// turns instead of rolling out at once, and with more, batches would
    /// pile up (and age) while the learner is away.
    pub fn new(backend: Backend, workers: usize) -> (Arc<Link>, mpsc::Receiver<v1::TrajectoryBatch>) {
        let (tx, rx) = mpsc::channel(workers.max(1));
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
        let symmetries = c.symmetries.max(1);
        if symmetries > 8 || !c.instances_per_batch.is_multiple_of(symmetries) {
            return Err(format!(
                "run config: symmetries {} (at most 8, dividing instances_per_batch {})",
                c.symmetries, c.instances_per_batch
            ));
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
        if w.closed {
            self.state.lock().expect("link lock").closed = Some((w.session, w.version));
            return Ok(false);
        }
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

    /// Blocks until a config and weights are held that the learner still
    /// wants trajectories of, returning them; None once the run is finished
    /// or `stop` is set. The caller is taken to start one batch of the
    /// config's `instances_per_batch` with them: in a synchronous run, once
    /// the workers have started the learner's step worth of a version, the
    /// next call waits for newer weights (or [`PATIENCE`]).
    pub fn wait_ready(&self, stop: &AtomicBool) -> Option<Snapshot> {
        self.wait_ready_with(stop, PATIENCE)
    }

    fn wait_ready_with(&self, stop: &AtomicBool, patience: Duration) -> Option<Snapshot> {
        let mut s = self.state.lock().expect("link lock");
        loop {
            if s.finished || stop.load(Ordering::Relaxed) {
                return None;
            }
            let state = &mut *s;
            let wanted = |session: u64, version: u64| state.closed.is_none_or(|(cs, cv)| cs != session || version > cv);
            if let (Some((c, class, _)), Some((session, version, p))) = (&state.config, &state.weights)
                && wanted(*session, *version)
                && state.started.claim(c, (*session, *version), patience)
            {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::transport::weights_message;
    use crate::wire::model_to_wire;

    fn tiny() -> PolicyConfig {
        PolicyConfig {
            d_model: 16,
            n_layers: 1,
            n_heads: 2,
            d_ff: 16,
            ..PolicyConfig::default()
        }
    }

    /// A link holding the config of session 1 and weights `version`.
    fn link_at(version: u64) -> (Arc<Link>, Vec<u8>) {
        link_of(version, 0, 0)
    }

    /// As [`link_at`], for a learner of `max_staleness` training on
    /// `instances_per_step` instances (4 per actor batch).
    fn link_of(version: u64, max_staleness: u32, instances_per_step: u32) -> (Arc<Link>, Vec<u8>) {
        let (link, _rx) = Link::new(Backend::Flex, 1);
        let config = v1::RunConfig {
            problem: "pdp10-cluster".into(),
            model: Some(model_to_wire(&tiny())),
            instances_per_batch: 4,
            session: 1,
            max_staleness,
            instances_per_step,
            ..Default::default()
        };
        link.set_config(config).unwrap();
        let device = Backend::Flex.device().unwrap();
        let bytes = crate::train::policy_to_bytes(&Policy::init(&tiny(), &device, 0)).unwrap();
        assert!(
            link.set_weights(&weights_message(version, bytes.clone(), 1, false))
                .unwrap()
        );
        (link, bytes)
    }

    fn ready_within(link: &Arc<Link>, wait: Duration) -> Option<u64> {
        let (link, stop) = (link.clone(), Arc::new(AtomicBool::new(false)));
        let s = stop.clone();
        let worker = std::thread::spawn(move || link.wait_ready(&s).map(|snap| snap.version));
        std::thread::sleep(wait);
        stop.store(true, Ordering::Relaxed);
        worker.join().unwrap()
    }

    #[test]
    fn a_closed_version_pauses_workers_until_newer_weights() {
        let (link, bytes) = link_at(3);
        assert_eq!(ready_within(&link, Duration::from_millis(50)), Some(3));
        // The learner has its batch for version 3: nothing more of it is wanted.
        let notice = v1::Weights {
            version: 3,
            session: 1,
            closed: true,
            ..Default::default()
        };
        assert!(!link.set_weights(&notice).unwrap(), "a notice is not weights");
        assert_eq!(link.held(), Some((1, 3)), "the weights held stay");
        assert_eq!(ready_within(&link, Duration::from_millis(300)), None);
        // A notice of another learner (session) does not pause this one's weights.
        let other = v1::Weights {
            session: 2,
            ..notice.clone()
        };
        link.set_weights(&other).unwrap();
        assert_eq!(ready_within(&link, Duration::from_millis(50)), Some(3));
        link.set_weights(&notice).unwrap();
        link.set_weights(&weights_message(4, bytes, 1, false)).unwrap();
        assert_eq!(ready_within(&link, Duration::from_millis(50)), Some(4));
    }

    #[test]
    fn every_worker_can_hold_a_slot_at_once() {
        let (link, _rx) = Link::new(Backend::Flex, 3);
        // Stopped, `reserve` returns a free slot at once, or None where it would wait.
        let stop = AtomicBool::new(true);
        let held: Vec<_> = (0..3).map(|_| link.reserve(&stop)).collect();
        assert!(
            held.iter().all(Option::is_some),
            "a worker would wait for another's slot"
        );
        assert!(link.reserve(&stop).is_none(), "more slots than workers");
    }

    #[test]
    fn a_synchronous_actor_starts_one_step_per_version() {
        // The learner trains on 10 instances: three batches of 4, the last split.
        let (link, bytes) = link_of(7, 0, 10);
        for _ in 0..3 {
            assert_eq!(ready_within(&link, Duration::from_millis(20)), Some(7));
        }
        assert_eq!(
            ready_within(&link, Duration::from_millis(300)),
            None,
            "a fourth batch of version 7 would only be dropped"
        );
        link.set_weights(&weights_message(8, bytes, 1, false)).unwrap();
        assert_eq!(ready_within(&link, Duration::from_millis(20)), Some(8));
    }

    #[test]
    fn a_synchronous_actor_goes_on_when_the_learner_stays_short() {
        // As if a batch of version 7 was lost: no notice, no new weights.
        let (link, _) = link_of(7, 0, 4);
        let stop = AtomicBool::new(false);
        let patience = Duration::from_millis(150);
        assert!(link.wait_ready_with(&stop, patience).is_some());
        let started = Instant::now();
        assert_eq!(link.wait_ready_with(&stop, patience).map(|s| s.version), Some(7));
        let waited = started.elapsed();
        assert!(
            waited >= patience,
            "went on after {waited:?}, before the patience of {patience:?}"
        );
        // And it waits again before the batch after that one.
        let started = Instant::now();
        assert!(link.wait_ready_with(&stop, patience).is_some());
        assert!(started.elapsed() >= patience);
    }

    #[test]
    fn an_asynchronous_actor_is_not_held_to_one_step() {
        let (link, _) = link_of(7, 1, 4);
        for _ in 0..4 {
            assert_eq!(ready_within(&link, Duration::from_millis(20)), Some(7));
        }
    }

    #[test]
    fn a_config_whose_symmetries_do_not_divide_its_batches_is_refused() {
        let (link, _rx) = Link::new(Backend::Flex, 1);
        let config = |symmetries| v1::RunConfig {
            problem: "pdp10-cluster".into(),
            model: Some(model_to_wire(&tiny())),
            instances_per_batch: 8,
            session: 1,
            symmetries,
            ..Default::default()
        };
        for bad in [3, 16] {
            let e = link.set_config(config(bad)).unwrap_err();
            assert!(e.contains(&format!("symmetries {bad}")), "{e}");
        }
        assert_eq!(link.config(), None, "a refused config is not adopted");
        for good in [0, 1, 4, 8] {
            link.set_config(config(good)).unwrap();
        }
    }
}
