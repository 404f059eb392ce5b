//! The actor's side of both transports: the run config, the newest weights
//! (decoded once, shared by every worker), the learner's credit (what the
//! workers may start, see [`super::credit`]), and the queue of batches the
//! workers send.

use super::verify_weights;
use crate::wire::model_from_wire;
use policy::weights::policy_from_bytes;
use policy::{Backend, Policy, PolicyConfig};
use problem::generator::ProblemClass;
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
    /// Instances to roll out: the config's `instances_per_batch`, or the
    /// smaller remainder of the credit held.
    pub instances: usize,
}

#[derive(Default)]
struct State {
    config: Option<(v1::RunConfig, ProblemClass, PolicyConfig)>,
    weights: Option<(u64, u64, Arc<Policy>)>,
    /// This process's (shared memory) or connection's (gRPC) incarnation:
    /// credit granted to another is not ours.
    incarnation: u64,
    credit: Option<Held>,
    finished: bool,
}

/// The learner's newest credit for this incarnation (set_incarnation drops
/// it), and what the workers started of it (see [`super::credit`]).
#[derive(Clone, Copy, Debug, Default)]
struct Held {
    session: u64,
    granted: u64,
    min_version: u64,
    started: u64,
}

/// Shared by an actor's workers and its transport.
pub struct Link {
    state: Mutex<State>,
    changed: Condvar,
    outgoing: mpsc::Sender<v1::TrajectoryBatch>,
    backend: Backend,
    workers: usize,
}

impl Held {
    /// Counts a batch about to start with weights `version`, or says to
    /// wait (None): no credit left, or weights older than it asks for.
    fn claim(&mut self, version: u64, batch: u64, group: u64) -> Option<u64> {
        if version < self.min_version {
            return None;
        }
        let left = self.granted.saturating_sub(self.started);
        let take = batch.min(left) / group * group;
        (take > 0).then(|| {
            self.started += take;
            take
        })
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
            workers: workers.max(1),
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
        if !(0.0..=1.0).contains(&c.heuristic_share) {
            return Err(format!(
                "run config: heuristic_share {} (a share between 0 and 1)",
                c.heuristic_share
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

    /// Worker threads: rollouts this actor runs at once, its credit window.
    pub fn workers(&self) -> u32 {
        self.workers as u32
    }

    /// The transport (re)connected as `incarnation`: credit of an earlier
    /// connection is void (the learner voided it too).
    pub fn set_incarnation(&self, incarnation: u64) {
        let mut s = self.state.lock().expect("link lock");
        s.incarnation = incarnation;
        s.credit = None;
    }

    /// Adopts the learner's credit for this actor, if it is for this
    /// incarnation and the config held; counts are cumulative, so an older
    /// message than one adopted changes nothing.
    pub fn set_credit(&self, session: u64, c: &v1::Credit) {
        let mut s = self.state.lock().expect("link lock");
        let ours = s
            .config
            .as_ref()
            .is_some_and(|(config, ..)| config.session == session && config.actor_id == c.actor_id)
            && c.incarnation == s.incarnation;
        if !ours {
            return;
        }
        let started = match s.credit {
            Some(h) if h.session == session => {
                if c.granted < h.granted {
                    return;
                }
                h.started
            }
            _ => 0,
        };
        s.credit = Some(Held {
            session,
            granted: c.granted,
            min_version: c.min_version,
            started,
        });
        drop(s);
        self.changed.notify_all();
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
    /// message ends the actor; a credit notice is adopted as credit.
    pub fn set_weights(&self, w: &v1::Weights) -> Result<bool, String> {
        if let Some(c) = &w.credit {
            self.set_credit(w.session, c);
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

    /// Blocks until a config, weights and credit for a batch are held,
    /// returning them with the batch's size and counting it as started;
    /// None once the run is finished or `stop` is set.
    pub fn wait_ready(&self, stop: &AtomicBool) -> Option<Snapshot> {
        let mut s = self.state.lock().expect("link lock");
        loop {
            if s.finished || stop.load(Ordering::Relaxed) {
                return None;
            }
            let state = &mut *s;
            if let (Some((c, class, _)), Some((session, version, p)), Some(credit)) =
                (&state.config, &state.weights, &mut state.credit)
                && credit.session == *session
                && let Some(instances) = credit.claim(
                    *version,
                    u64::from(c.instances_per_batch),
                    u64::from(c.symmetries.max(1)),
                )
            {
                return Some(Snapshot {
                    config: c.clone(),
                    class: *class,
                    session: *session,
                    version: *version,
                    policy: p.clone(),
                    instances: instances as usize,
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
    use crate::weights_message;
    use crate::wire::model_to_wire;
    use std::time::Instant;

    fn tiny() -> PolicyConfig {
        PolicyConfig {
            d_model: 16,
            n_layers: 1,
            n_heads: 2,
            d_ff: 16,
            ..PolicyConfig::default()
        }
    }

    /// A link of actor 5, incarnation 9, holding the config of session 1
    /// (batches of 4 instances, groups of `symmetries`) and weights `version`.
    fn link_at(version: u64, symmetries: u32) -> (Arc<Link>, Vec<u8>) {
        let (link, _rx) = Link::new(Backend::Flex, 1);
        let config = v1::RunConfig {
            problem: "pdp10-cluster".into(),
            model: Some(model_to_wire(&tiny())),
            instances_per_batch: 4,
            session: 1,
            actor_id: 5,
            symmetries,
            ..Default::default()
        };
        link.set_config(config).unwrap();
        link.set_incarnation(9);
        let device = Backend::Flex.device().unwrap();
        let bytes = policy::weights::policy_to_bytes(&Policy::init(&tiny(), &device, 0)).unwrap();
        assert!(
            link.set_weights(&weights_message(version, bytes.clone(), 1, false))
                .unwrap()
        );
        (link, bytes)
    }

    fn credit(granted: u64, min_version: u64) -> v1::Credit {
        v1::Credit {
            actor_id: 5,
            incarnation: 9,
            granted,
            min_version,
        }
    }

    /// The size of the batch a worker would start within `wait`, if any.
    fn ready_within(link: &Arc<Link>, wait: Duration) -> Option<(u64, usize)> {
        let (link, stop) = (link.clone(), Arc::new(AtomicBool::new(false)));
        let s = stop.clone();
        let worker = std::thread::spawn(move || link.wait_ready(&s).map(|snap| (snap.version, snap.instances)));
        // A deadline, not a sleep: a batch that can start returns at once.
        let deadline = Instant::now() + wait;
        while !worker.is_finished() && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(2));
        }
        stop.store(true, Ordering::Relaxed);
        worker.join().unwrap()
    }

    const NOW: Duration = Duration::from_secs(5);
    const NEVER: Duration = Duration::from_millis(300);

    #[test]
    fn workers_start_only_what_the_credit_covers() {
        let (link, _) = link_at(3, 1);
        assert_eq!(ready_within(&link, NEVER), None, "no credit: no batch");
        link.set_credit(1, &credit(10, 0));
        assert_eq!(ready_within(&link, NOW), Some((3, 4)));
        assert_eq!(ready_within(&link, NOW), Some((3, 4)));
        assert_eq!(
            ready_within(&link, NOW),
            Some((3, 2)),
            "the remainder, not a whole batch"
        );
        assert_eq!(ready_within(&link, NEVER), None, "10 granted, 10 started");
        // Cumulative: an older message changes nothing, a newer one adds.
        link.set_credit(1, &credit(6, 0));
        assert_eq!(ready_within(&link, NEVER), None);
        link.set_credit(1, &credit(14, 0));
        assert_eq!(ready_within(&link, NOW), Some((3, 4)));
    }

    #[test]
    fn credit_for_newer_weights_waits_for_them() {
        let (link, bytes) = link_at(3, 1);
        link.set_credit(1, &credit(4, 4));
        assert_eq!(
            ready_within(&link, NEVER),
            None,
            "weights 3 are older than the credit allows"
        );
        link.set_weights(&weights_message(4, bytes, 1, false)).unwrap();
        assert_eq!(ready_within(&link, NOW), Some((4, 4)));
    }

    #[test]
    fn credit_of_another_incarnation_session_or_actor_is_ignored() {
        let (link, _) = link_at(3, 1);
        let other_incarnation = v1::Credit {
            incarnation: 8,
            ..credit(4, 0)
        };
        let other_actor = v1::Credit {
            actor_id: 6,
            ..credit(4, 0)
        };
        link.set_credit(1, &other_incarnation);
        link.set_credit(1, &other_actor);
        link.set_credit(2, &credit(4, 0));
        assert_eq!(ready_within(&link, NEVER), None);
        // A reconnection voids what was granted to the connection before.
        link.set_credit(1, &credit(4, 0));
        link.set_incarnation(10);
        assert_eq!(ready_within(&link, NEVER), None);
        link.set_credit(
            1,
            &v1::Credit {
                incarnation: 10,
                ..credit(4, 0)
            },
        );
        assert_eq!(ready_within(&link, NOW), Some((3, 4)));
    }

    #[test]
    fn a_credit_notice_is_credit_not_weights() {
        let (link, _) = link_at(3, 1);
        let notice = v1::Weights {
            version: 0,
            session: 1,
            credit: Some(credit(4, 0)),
            ..Default::default()
        };
        assert!(!link.set_weights(&notice).unwrap(), "a notice is not weights");
        assert_eq!(link.held(), Some((1, 3)), "the weights held stay");
        assert_eq!(ready_within(&link, NOW), Some((3, 4)));
    }

    #[test]
    fn batches_are_whole_symmetry_groups() {
        let (link, _) = link_at(3, 2);
        link.set_credit(1, &credit(5, 0));
        assert_eq!(ready_within(&link, NOW), Some((3, 4)));
        assert_eq!(
            ready_within(&link, NEVER),
            None,
            "one instance left: not a group of two"
        );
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

    #[test]
    fn a_config_with_a_heuristic_share_outside_0_to_1_is_refused() {
        let (link, _rx) = Link::new(Backend::Flex, 1);
        let config = |heuristic_share| v1::RunConfig {
            problem: "pdp10-cluster".into(),
            model: Some(model_to_wire(&tiny())),
            instances_per_batch: 8,
            session: 1,
            make_targets: true,
            heuristic_share,
            ..Default::default()
        };
        for bad in [-0.1, 1.5, f64::NAN] {
            let e = link.set_config(config(bad)).unwrap_err();
            assert!(e.contains("heuristic_share"), "{e}");
        }
        assert_eq!(link.config(), None, "a refused config is not adopted");
        link.set_config(config(0.25)).unwrap();
    }
}
