//! The learner's side of both transports: where trajectory batches arrive,
//! where the newest weights wait for actors, and who is connected.

use super::credit::{Credit, Ledger};
use proto::v1;
use std::collections::HashMap;
use std::sync::atomic::{AtomicU32, AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::sync::watch;

/// What became of one gRPC stream's batches, for its `PushSummary`.
#[derive(Debug, Default)]
pub struct PushTally {
    pub accepted: AtomicU64,
    pub rejected: AtomicU64,
    pub dropped_stale: AtomicU64,
    /// Batches the learner has looked at (the summary waits for all).
    pub processed: AtomicU64,
}

/// A batch as it arrived, not yet checked.
#[derive(Debug)]
pub struct Inbound {
    pub batch: v1::TrajectoryBatch,
    /// Counts for the stream that carried it (gRPC only).
    pub tally: Option<Arc<PushTally>>,
}

/// An actor heard from within this long counts as connected.
const CONNECTED_WITHIN: Duration = Duration::from_secs(5);

/// Shared by the learner's training loop and its transports.
pub struct Hub {
    config: v1::RunConfig,
    inbox: mpsc::Sender<Inbound>,
    weights: watch::Sender<Arc<v1::Weights>>,
    /// Who may start how much (see [`super::credit`]).
    ledger: Mutex<Ledger>,
    /// Bumped whenever some actor's credit changed.
    credits: watch::Sender<u64>,
    /// Credit written off since the training loop last asked: (actor, instances).
    expired: Mutex<Vec<(u32, u64)>>,
    /// Actors over shared memory, by id: their incarnation (the process's
    /// hello nonce). They leave the ledger when their heartbeats stop.
    ipc_actors: Mutex<HashMap<u32, u64>>,
    /// Open gRPC weights streams, by actor id: their incarnations. Two at once
    /// for one id share its credit account (see [`Hub::join_grpc`]).
    grpc_streams: Mutex<HashMap<u32, Vec<u64>>>,
    /// Ids that had more than one open gRPC stream since the loop last asked,
    /// with how many were open.
    shared_ids: Mutex<Vec<(u32, usize)>>,
    next_actor: AtomicU32,
    seen: Mutex<HashMap<u32, Instant>>,
    grpc_watchers: AtomicUsize,
    /// Batches submitted but not yet taken by the training loop, and the most
    /// the transports let wait: beyond it they stop reading, so actors block
    /// instead of producing trajectories that would go stale in a queue.
    queued: AtomicUsize,
    max_queued: usize,
    /// Set by [`Hub::close_intake`] when the training loop has stopped: from
    /// then on batches are counted in `late` instead of queued. Behind a lock
    /// taken by every submit, so none slips into the inbox after the loop's
    /// final drain.
    intake_closed: Mutex<bool>,
    /// Trajectories (as their messages claimed) submitted after the intake closed.
    late: AtomicU64,
    /// Messages and calls refused before a batch could be checked: per
    /// reason, how many and the newest one's detail (for the log).
    refusals: Mutex<[(u64, Option<String>); Refusal::ALL.len()]>,
}

/// Why a transport refused a message or call outright, before any batch
/// reached the checks of [`crate::intake`]. Counted in messages, not
/// trajectories: what such a message claims to carry cannot be trusted.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Refusal {
    /// Bytes that do not decode as the protobuf message expected.
    Malformed,
    /// Another protocol version (`caadrl.v1`'s PROTOCOL_VERSION).
    WrongVersion,
    /// A run name that is not this learner's.
    UnknownRun,
    /// Larger than the learner's max message size (--max-message-mib).
    Oversized,
    /// A gRPC call without the right auth token.
    Unauthenticated,
}

impl Refusal {
    pub const ALL: [Refusal; 5] = [
        Refusal::Malformed,
        Refusal::WrongVersion,
        Refusal::UnknownRun,
        Refusal::Oversized,
        Refusal::Unauthenticated,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Refusal::Malformed => "malformed",
            Refusal::WrongVersion => "wrong_version",
            Refusal::UnknownRun => "unknown_run",
            Refusal::Oversized => "oversized",
            Refusal::Unauthenticated => "unauthenticated",
        }
    }

    fn index(self) -> usize {
        Refusal::ALL.iter().position(|&r| r == self).expect("listed")
    }
}

impl From<&crate::wire::PeerError> for Refusal {
    fn from(e: &crate::wire::PeerError) -> Refusal {
        match e {
            crate::wire::PeerError::ProtocolVersion { .. } => Refusal::WrongVersion,
            crate::wire::PeerError::UnknownRun { .. } => Refusal::UnknownRun,
        }
    }
}

impl Hub {
    /// A hub serving `config` (its `session` set by the caller) with the
    /// first weights; actors that ask for an id get `first_actor_id`, then
    /// the next ones not heard from. Credit follows the config's
    /// `instances_per_step`, `instances_per_batch`, `max_staleness` and
    /// `symmetries`. Returns the hub and the inbox the training loop drains.
    pub fn new(
        config: v1::RunConfig,
        weights: v1::Weights,
        first_actor_id: u32,
        max_queued: usize,
    ) -> (Arc<Hub>, mpsc::Receiver<Inbound>) {
        let (tx, rx) = mpsc::channel();
        let ledger = Ledger::new(
            u64::from(config.instances_per_step),
            u64::from(config.instances_per_batch),
            u64::from(config.max_staleness),
            u64::from(config.symmetries.max(1)),
            weights.version,
            Instant::now(),
        );
        let hub = Hub {
            config,
            inbox: tx,
            weights: watch::Sender::new(Arc::new(weights)),
            ledger: Mutex::new(ledger),
            credits: watch::Sender::new(0),
            expired: Mutex::new(Vec::new()),
            ipc_actors: Mutex::new(HashMap::new()),
            grpc_streams: Mutex::new(HashMap::new()),
            shared_ids: Mutex::new(Vec::new()),
            next_actor: AtomicU32::new(first_actor_id),
            seen: Mutex::new(HashMap::new()),
            grpc_watchers: AtomicUsize::new(0),
            queued: AtomicUsize::new(0),
            max_queued: max_queued.max(1),
            intake_closed: Mutex::new(false),
            late: AtomicU64::new(0),
            refusals: Default::default(),
        };
        (Arc::new(hub), rx)
    }

    pub fn run(&self) -> &str {
        &self.config.run
    }

    pub fn session(&self) -> u64 {
        self.config.session
    }

    /// The run config for an actor, with the id it asked for or a fresh one.
    pub fn run_config_for(&self, requested: Option<u32>, nonce: u64) -> v1::RunConfig {
        let id = requested.unwrap_or_else(|| {
            let seen = self.seen.lock().expect("hub lock");
            loop {
                let id = self.next_actor.fetch_add(1, Ordering::Relaxed);
                if !seen.contains_key(&id) {
                    break id;
                }
            }
        });
        self.saw(id);
        v1::RunConfig {
            actor_id: id,
            nonce,
            ..self.config.clone()
        }
    }

    /// Records that actor `id` was heard from.
    pub fn saw(&self, id: u32) {
        self.seen.lock().expect("hub lock").insert(id, Instant::now());
    }

    /// Actors heard from in the last few seconds, plus open gRPC weight streams
    /// of actors not otherwise heard from.
    pub fn connected_actors(&self) -> usize {
        let now = Instant::now();
        let recent = self
            .seen
            .lock()
            .expect("hub lock")
            .values()
            .filter(|t| now.duration_since(**t) < CONNECTED_WITHIN)
            .count();
        recent.max(self.grpc_watchers.load(Ordering::Relaxed))
    }

    /// Hands a received batch to the training loop, or, once the loop has
    /// stopped taking them ([`Hub::close_intake`]), counts it as dropped at
    /// shutdown ([`Hub::late_trajectories`]).
    pub fn submit(&self, batch: v1::TrajectoryBatch, tally: Option<Arc<PushTally>>) {
        self.saw(batch.actor_id);
        let closed = self.intake_closed.lock().expect("hub lock");
        if *closed {
            self.late.fetch_add(batch.rollouts.len() as u64, Ordering::Relaxed);
            if let Some(t) = tally {
                t.processed.fetch_add(1, Ordering::Relaxed);
            }
            return;
        }
        self.queued.fetch_add(1, Ordering::Relaxed);
        // Counted before the loop can take it. Credit freed by a delivery goes
        // out at once, not at the loop's next turn: the loop may be mid-step.
        let (actor, instances) = (batch.actor_id, batch.instances.len() as u64);
        self.with_ledger(|l, now| l.arrived(actor, instances, now));
        // The loop outlives the transports; a send error means it is gone
        // and nobody is left to train on the batch.
        let _ = self.inbox.send(Inbound { batch, tally });
    }

    /// The training loop has stopped: every later batch is counted, not
    /// queued, so that the loop's final drain of the inbox sees all that was
    /// queued. Shared memory reads on (a local actor blocked on a full
    /// buffer would not see the run finish); gRPC stops reading.
    pub fn close_intake(&self) {
        *self.intake_closed.lock().expect("hub lock") = true;
    }

    /// Whether [`Hub::close_intake`] was called.
    pub fn intake_closed(&self) -> bool {
        *self.intake_closed.lock().expect("hub lock")
    }

    /// Trajectories submitted after [`Hub::close_intake`]; final once the
    /// transports have stopped.
    pub fn late_trajectories(&self) -> u64 {
        self.late.load(Ordering::Relaxed)
    }

    /// The training loop took a batch of `instances` out of the inbox and
    /// now holds `pending` instances in its assembler.
    pub fn took(&self, instances: usize, pending: usize) {
        self.queued.fetch_sub(1, Ordering::Relaxed);
        self.with_ledger(|l, _| l.took(instances as u64, pending as u64));
    }

    /// The training loop holds `pending` instances in its assembler (after
    /// taking a training batch, or dropping what went stale).
    pub fn set_pending(&self, pending: usize) {
        self.with_ledger(|l, _| l.took(0, pending as u64));
    }

    /// The training loop took its batch and trains it now: the next batch
    /// is trained at weights `train_version`.
    pub fn begin_step(&self, train_version: u64) {
        self.with_ledger(|l, _| l.begin_step(train_version));
    }

    /// Called often by the training loop: writes off credit held past its
    /// timeout (see [`Hub::expired_credit`]) and drops shared-memory actors
    /// whose heartbeats stopped.
    pub fn tick(&self) {
        let now = Instant::now();
        let gone: Vec<(u32, u64)> = {
            let seen = self.seen.lock().expect("hub lock");
            let mut ipc = self.ipc_actors.lock().expect("hub lock");
            let gone: Vec<(u32, u64)> = ipc
                .iter()
                .filter(|(id, _)| seen.get(id).is_none_or(|t| now.duration_since(*t) >= CONNECTED_WITHIN))
                .map(|(&id, &inc)| (id, inc))
                .collect();
            for (id, _) in &gone {
                ipc.remove(id);
            }
            gone
        };
        self.with_ledger(|l, now| {
            for (id, inc) in gone {
                l.leave(id, inc);
            }
            let expired = l.expire(now);
            self.expired.lock().expect("hub lock").extend(expired);
        });
    }

    /// Credit written off since the last call, (actor, instances): actors
    /// that held it past the timeout without delivering.
    pub fn expired_credit(&self) -> Vec<(u32, u64)> {
        std::mem::take(&mut *self.expired.lock().expect("hub lock"))
    }

    /// An actor (its `incarnation`: a process or a connection, with `workers`
    /// rollouts at once) takes part in flow control from now on.
    pub fn join(&self, actor: u32, incarnation: u64, workers: u32) {
        self.with_ledger(|l, _| l.join(actor, incarnation, workers));
    }

    /// An actor over shared memory said hello (see [`Hub::join`]); it leaves
    /// when its heartbeats stop.
    pub fn join_ipc(&self, actor: u32, incarnation: u64, workers: u32) {
        self.saw(actor);
        self.ipc_actors.lock().expect("hub lock").insert(actor, incarnation);
        self.join(actor, incarnation, workers);
    }

    /// The actor's incarnation is gone: its credit goes back to the others.
    pub fn leave(&self, actor: u32, incarnation: u64) {
        self.with_ledger(|l, _| l.leave(actor, incarnation));
    }

    /// A gRPC actor opened its weights stream (see [`Hub::join`]). Credit is
    /// kept per id, the newest connection's, so a second stream open at once
    /// under the same id (two actors given one `--id`, or a restart whose old
    /// connection has not closed yet) is noted for [`Hub::take_shared_ids`].
    pub fn join_grpc(&self, actor: u32, incarnation: u64, workers: u32) {
        let open = {
            let mut streams = self.grpc_streams.lock().expect("hub lock");
            let open = streams.entry(actor).or_default();
            open.push(incarnation);
            open.len()
        };
        if open > 1 {
            self.shared_ids.lock().expect("hub lock").push((actor, open));
        }
        self.join(actor, incarnation, workers);
    }

    /// A gRPC actor's weights stream closed.
    pub fn leave_grpc(&self, actor: u32, incarnation: u64) {
        {
            let mut streams = self.grpc_streams.lock().expect("hub lock");
            if let Some(open) = streams.get_mut(&actor) {
                open.retain(|&i| i != incarnation);
                if open.is_empty() {
                    streams.remove(&actor);
                }
            }
        }
        self.leave(actor, incarnation);
    }

    /// The ids that had several gRPC streams open at once since the last
    /// call, each with the most that were open.
    pub fn take_shared_ids(&self) -> Vec<(u32, usize)> {
        let noted = std::mem::take(&mut *self.shared_ids.lock().expect("hub lock"));
        let mut most = std::collections::BTreeMap::new();
        for (id, open) in noted {
            let m = most.entry(id).or_insert(open);
            *m = (*m).max(open);
        }
        most.into_iter().collect()
    }

    /// The credit of `actor`, as the wire carries it.
    pub fn credit_for(&self, actor: u32) -> Option<v1::Credit> {
        self.ledger.lock().expect("hub lock").credit(actor).map(credit_to_wire)
    }

    /// Every actor's credit, as shared memory broadcasts it.
    pub fn credits(&self) -> v1::Credits {
        v1::Credits {
            session: self.session(),
            credits: self
                .ledger
                .lock()
                .expect("hub lock")
                .credits()
                .into_iter()
                .map(credit_to_wire)
                .collect(),
        }
    }

    /// A receiver that wakes whenever some actor's credit changed.
    pub fn watch_credits(&self) -> watch::Receiver<u64> {
        self.credits.subscribe()
    }

    /// The notice gRPC sends an actor for its credit.
    pub fn credit_notice(&self, credit: v1::Credit) -> v1::Weights {
        v1::Weights {
            version: credit.min_version,
            session: self.session(),
            credit: Some(credit),
            ..Default::default()
        }
    }

    /// Applies `change`, grants what the window now has room for, and tells
    /// the transports when any credit changed.
    fn with_ledger(&self, change: impl FnOnce(&mut Ledger, Instant)) {
        let now = Instant::now();
        let changed = {
            let mut l = self.ledger.lock().expect("hub lock");
            change(&mut l, now);
            l.grant(now)
        };
        if changed {
            self.credits.send_modify(|g| *g += 1);
        }
    }

    /// Whether the training loop's queue has room for more batches.
    pub fn has_room(&self) -> bool {
        self.queued.load(Ordering::Relaxed) < self.max_queued
    }

    /// Counts a refused message or call; `detail` says what was wrong.
    pub fn refuse(&self, reason: Refusal, detail: impl Into<String>) {
        let slot = &mut self.refusals.lock().expect("hub lock")[reason.index()];
        *slot = (slot.0 + 1, Some(detail.into()));
    }

    /// Refusals so far of each reason, with the newest one's detail.
    pub fn refusals(&self) -> Vec<(Refusal, u64, Option<String>)> {
        let counts = self.refusals.lock().expect("hub lock").clone();
        Refusal::ALL
            .into_iter()
            .zip(counts)
            .map(|(r, (c, d))| (r, c, d))
            .collect()
    }

    /// Publishes new weights to every transport.
    pub fn publish(&self, weights: v1::Weights) {
        let version = weights.version;
        self.weights.send_replace(Arc::new(weights));
        self.with_ledger(|l, now| l.published(version, now));
    }

    /// The newest weights.
    pub fn weights(&self) -> Arc<v1::Weights> {
        self.weights.borrow().clone()
    }

    /// A receiver that wakes on every new version.
    pub fn watch_weights(&self) -> watch::Receiver<Arc<v1::Weights>> {
        self.weights.subscribe()
    }

    /// Counts an open gRPC weights stream until the guard drops; `None` when
    /// `cap` streams are open already.
    pub fn grpc_watcher(self: &Arc<Self>, cap: usize) -> Option<WatcherGuard> {
        if self.grpc_watchers.fetch_add(1, Ordering::Relaxed) >= cap {
            self.grpc_watchers.fetch_sub(1, Ordering::Relaxed);
            return None;
        }
        Some(WatcherGuard(self.clone()))
    }

    /// Marks the run finished: the last weights go out with `finished` set,
    /// which tells actors to exit.
    pub fn finish(&self) {
        let mut last = (*self.weights()).clone();
        last.finished = true;
        self.publish(last);
    }

    pub fn is_finished(&self) -> bool {
        self.weights.borrow().finished
    }
}

fn credit_to_wire(c: Credit) -> v1::Credit {
    v1::Credit {
        actor_id: c.actor_id,
        incarnation: c.incarnation,
        granted: c.granted,
        min_version: c.min_version,
    }
}

/// See [`Hub::grpc_watcher`].
pub struct WatcherGuard(Arc<Hub>);

impl Drop for WatcherGuard {
    fn drop(&mut self) {
        self.0.grpc_watchers.fetch_sub(1, Ordering::Relaxed);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn batch(rollouts: usize) -> v1::TrajectoryBatch {
        v1::TrajectoryBatch {
            rollouts: vec![v1::Rollout::default(); rollouts],
            ..Default::default()
        }
    }

    #[test]
    fn two_grpc_streams_open_at_once_under_one_id_are_noted_and_a_clean_restart_is_not() {
        let (hub, _inbox) = Hub::new(v1::RunConfig::default(), v1::Weights::default(), 0, 2);
        // A restart: the old stream closes before the new one opens.
        hub.join_grpc(7, 1, 1);
        hub.leave_grpc(7, 1);
        hub.join_grpc(7, 2, 1);
        hub.join_grpc(8, 3, 1);
        assert_eq!(hub.take_shared_ids(), vec![]);
        // Two actors given --id 7, then a third.
        hub.join_grpc(7, 4, 1);
        hub.join_grpc(7, 5, 1);
        assert_eq!(hub.take_shared_ids(), vec![(7, 3)]);
        assert_eq!(hub.take_shared_ids(), vec![], "each is told once");
        // The newest connection holds the id's credit account.
        assert_eq!(hub.credit_for(7).map(|c| c.incarnation), Some(5));
        hub.leave_grpc(7, 4);
        hub.leave_grpc(7, 5);
        hub.leave_grpc(7, 2);
        hub.join_grpc(7, 6, 1);
        assert_eq!(hub.take_shared_ids(), vec![]);
    }

    #[test]
    fn after_the_intake_closes_batches_are_counted_not_queued() {
        let (hub, inbox) = Hub::new(v1::RunConfig::default(), v1::Weights::default(), 0, 2);
        hub.submit(batch(3), None);
        hub.submit(batch(3), None);
        assert!(!hub.has_room(), "two of two queued: transports wait");
        hub.close_intake();
        assert!(hub.intake_closed());
        let tally = Arc::new(PushTally::default());
        hub.submit(batch(5), Some(tally.clone()));
        hub.submit(batch(7), None);
        assert_eq!(hub.late_trajectories(), 12);
        assert_eq!(
            tally.processed.load(Ordering::Relaxed),
            1,
            "the stream's summary need not wait for it"
        );
        // The inbox holds exactly what was queued before the close.
        assert_eq!(
            inbox.try_iter().map(|i| i.batch.rollouts.len()).collect::<Vec<_>>(),
            [3, 3]
        );
    }
}
