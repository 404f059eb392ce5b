//! Flow control: the learner grants each actor credit, in instances, for
//! what it will train, and an actor starts a batch only on credit.
//!
//! Without it, actors sample as fast as they can and the learner drops
//! whatever has aged past `max_staleness` by the time it is trained: with two
//! local actors about half of all rollouts. With it, the instances granted
//! and not yet delivered, plus those received and not yet trained, never
//! exceed a window the learner trains before they go stale:
//!
//! * synchronous (`max_staleness` 0): one step's batch, granted for the
//!   weights the next step trains at, so every instance is trained once,
//!   split between the actors as they deliver (a fast actor takes more);
//! * asynchronous (`max_staleness` S > 0): S steps' batches, rolled out
//!   with the newest weights published. Arrivals are trained first come,
//!   first served, B a step, so an instance waits behind at most S - 1 full
//!   batches and is trained at most S versions after its weights.
//!
//! Each actor holds at most one batch per worker at a time and gets the next
//! as it delivers, so credit goes where rollouts are made. Credit an actor
//! holds without delivering for [`Ledger::timeout`] (a stalled or vanished
//! actor) is written off and granted to the others. Counts are cumulative
//! per actor incarnation (a process over shared memory, a connection over
//! gRPC), so a lost credit message is made good by the next, and a restarted
//! actor starts from zero.
//!
//! This module only counts; the [`super::Hub`] feeds it and the transports
//! carry its [`Credit`]s. Time is passed in, so tests need no clock.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

/// The shortest time credit stays with an actor that delivers nothing.
pub const MIN_TIMEOUT: Duration = Duration::from_secs(5);

/// What one actor may start: its credit on the wire.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Credit {
    pub actor_id: u32,
    pub incarnation: u64,
    /// Instances it may have started in all, this incarnation.
    pub granted: u64,
    /// The oldest weights version it may roll out with.
    pub min_version: u64,
}

#[derive(Clone, Debug)]
struct Account {
    incarnation: u64,
    workers: u64,
    granted: u64,
    /// Granted and not yet delivered, as far as the learner can tell.
    owed: u64,
    /// Written off by [`Ledger::expire`] and not delivered since: a batch
    /// arriving late is this credit's, not the credit granted in its place.
    /// (Counting it against the new grant would leave the actor a batch ahead
    /// of the learner for good, one batch dropped stale every step.)
    written_off: u64,
    min_version: u64,
    /// Since when the actor could have delivered (its last delivery, or the
    /// grant, or the publication of the weights it had to wait for).
    ready_since: Option<Instant>,
    /// The longest it took to deliver a batch so far.
    slowest: Duration,
}

impl Account {
    /// See [`Ledger::timeout`].
    fn timeout(&self) -> Duration {
        MIN_TIMEOUT.max(self.slowest * 4)
    }
}

/// The learner's credit book (see the module's documentation).
#[derive(Clone, Debug)]
pub struct Ledger {
    batch_size: u64,
    actor_batch: u64,
    max_staleness: u64,
    /// Grants are multiples of this (instances train in groups of symmetric copies).
    group: u64,
    /// The weights version the next training batch is trained at.
    train_version: u64,
    /// The newest weights version published, and when.
    published: (u64, Instant),
    /// Instances received and not yet trained or dropped: in the transports'
    /// queue, and in the training loop's assembler.
    queued: u64,
    pending: u64,
    accounts: BTreeMap<u32, Account>,
    /// Where the next round of grants starts, so no actor is always first.
    turn: u32,
}

impl Ledger {
    /// A book for a learner at weights `version` training `batch_size`
    /// instances a step, from actor batches of `actor_batch`, in groups of `group`.
    pub fn new(batch_size: u64, actor_batch: u64, max_staleness: u64, group: u64, version: u64, now: Instant) -> Self {
        Ledger {
            batch_size: batch_size.max(1),
            actor_batch: actor_batch.max(1),
            max_staleness,
            group: group.max(1),
            train_version: version,
            published: (version, now),
            queued: 0,
            pending: 0,
            accounts: BTreeMap::new(),
            turn: 0,
        }
    }

    /// Instances granted, delivered or not, plus those held, at most.
    pub fn window(&self) -> u64 {
        self.max_staleness.max(1) * self.batch_size
    }

    /// Credit younger than this stays with an actor that has not delivered:
    /// [`MIN_TIMEOUT`], or four times the slowest delivery seen from it.
    pub fn timeout(&self, actor: u32) -> Duration {
        self.accounts.get(&actor).map_or(MIN_TIMEOUT, Account::timeout)
    }

    /// Actor `actor` (this `incarnation`, with `workers` rollouts at once) is
    /// there. A new incarnation replaces the old one, whose credit is void.
    pub fn join(&mut self, actor: u32, incarnation: u64, workers: u32) {
        let workers = u64::from(workers.max(1));
        match self.accounts.get_mut(&actor) {
            Some(a) if a.incarnation == incarnation => a.workers = workers,
            _ => {
                self.accounts.insert(
                    actor,
                    Account {
                        incarnation,
                        workers,
                        granted: 0,
                        owed: 0,
                        written_off: 0,
                        min_version: 0,
                        ready_since: None,
                        slowest: Duration::ZERO,
                    },
                );
            }
        }
    }

    /// The actor left (its gRPC stream closed, or it fell silent): its
    /// credit goes back to the others. Another incarnation's is kept.
    pub fn leave(&mut self, actor: u32, incarnation: u64) {
        if self.accounts.get(&actor).is_some_and(|a| a.incarnation == incarnation) {
            self.accounts.remove(&actor);
        }
    }

    /// Whether actor `actor` has an account (of any incarnation).
    pub fn knows(&self, actor: u32) -> bool {
        self.accounts.contains_key(&actor)
    }

    /// A batch of `instances` from `actor` arrived and waits for the training loop.
    pub fn arrived(&mut self, actor: u32, instances: u64, now: Instant) {
        self.queued += instances;
        if let Some(a) = self.accounts.get_mut(&actor) {
            let late = instances.min(a.written_off);
            a.written_off -= late;
            a.owed = a.owed.saturating_sub(instances - late);
            if let Some(t) = a.ready_since {
                a.slowest = a.slowest.max(now.saturating_duration_since(t));
            }
            a.ready_since = (a.owed > 0).then_some(now);
        }
    }

    /// The training loop took `instances` out of the queue and now holds
    /// `pending` instances in its assembler (after any drops).
    pub fn took(&mut self, instances: u64, pending: u64) {
        self.queued = self.queued.saturating_sub(instances);
        self.pending = pending;
    }

    /// The training loop took a training batch and trains it now; the next
    /// one is trained at `train_version`.
    pub fn begin_step(&mut self, train_version: u64) {
        self.train_version = train_version;
    }

    /// Weights `version` went out: actors that waited for them can start.
    pub fn published(&mut self, version: u64, now: Instant) {
        self.published = (version, now);
        for a in self.accounts.values_mut() {
            if a.owed > 0 && a.min_version <= version && a.ready_since.is_none() {
                a.ready_since = Some(now);
            }
        }
    }

    /// Writes off credit held past its timeout, returning the actors whose
    /// credit it was and how much.
    pub fn expire(&mut self, now: Instant) -> Vec<(u32, u64)> {
        let mut expired = Vec::new();
        for (&id, a) in &mut self.accounts {
            let timeout = a.timeout();
            if a.owed > 0
                && a.ready_since
                    .is_some_and(|t| now.saturating_duration_since(t) > timeout)
            {
                expired.push((id, a.owed));
                a.written_off += a.owed;
                a.owed = 0;
                a.ready_since = None;
            }
        }
        expired
    }

    /// Grants what the window has room for, a batch per worker at most to
    /// each actor, taking turns; returns whether any credit changed.
    pub fn grant(&mut self, now: Instant) -> bool {
        let mut room = self.window().saturating_sub(self.queued + self.pending + self.owed());
        // Asynchronous: the newest weights published. An instance granted
        // now waits behind at most the window, S batches, so it is trained at
        // most S versions after them; allowing older weights would age it
        // past max_staleness. Synchronous: the weights the next step trains at.
        let min_version = self.train_version.saturating_sub(self.max_staleness.min(1));
        let ready = (min_version <= self.published.0).then_some(now);
        let ids: Vec<u32> = self.accounts.keys().copied().collect();
        let Some(first) = ids
            .iter()
            .position(|&id| id >= self.turn)
            .or((!ids.is_empty()).then_some(0))
        else {
            return false;
        };
        let mut changed = false;
        for k in 0..ids.len() {
            let id = ids[(first + k) % ids.len()];
            let a = self.accounts.get_mut(&id).expect("listed");
            let free = (a.workers * self.actor_batch).saturating_sub(a.owed);
            let g = free.min(room) / self.group * self.group;
            if g == 0 {
                continue;
            }
            if a.owed == 0 {
                a.ready_since = ready;
            }
            a.granted += g;
            a.owed += g;
            a.min_version = min_version;
            room -= g;
            changed = true;
            // The next round starts after the last actor served.
            self.turn = id.wrapping_add(1);
        }
        changed
    }

    /// The credit of `actor`, if it has an account.
    pub fn credit(&self, actor: u32) -> Option<Credit> {
        self.accounts.get(&actor).map(|a| Credit {
            actor_id: actor,
            incarnation: a.incarnation,
            granted: a.granted,
            min_version: a.min_version,
        })
    }

    /// Every actor's credit.
    pub fn credits(&self) -> Vec<Credit> {
        self.accounts.keys().filter_map(|&id| self.credit(id)).collect()
    }

    /// Instances granted and not yet delivered, over all actors.
    pub fn owed(&self) -> u64 {
        self.accounts.values().map(|a| a.owed).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn book(batch: u64, actor_batch: u64, staleness: u64) -> (Ledger, Instant) {
        let now = Instant::now();
        (Ledger::new(batch, actor_batch, staleness, 1, 0, now), now)
    }

    /// Instances granted to `actor` and not yet started by it.
    fn granted(l: &Ledger, actor: u32) -> u64 {
        l.credit(actor).map_or(0, |c| c.granted)
    }

    #[test]
    fn a_synchronous_step_is_granted_once_split_between_the_actors_as_they_deliver() {
        // 10 instances a step from batches of 4: 4 + 4 + 2, never more.
        let (mut l, t) = book(10, 4, 0);
        l.join(1, 11, 1);
        l.join(2, 22, 1);
        assert!(l.grant(t));
        assert_eq!((granted(&l, 1), granted(&l, 2)), (4, 4), "one batch per worker");
        // Actor 1 is faster: it delivers and gets the rest.
        l.arrived(1, 4, t);
        l.grant(t);
        assert_eq!((granted(&l, 1), granted(&l, 2)), (6, 4), "only the step's remaining 2");
        l.arrived(2, 4, t);
        l.arrived(1, 2, t);
        assert!(!l.grant(t), "the step's 10 are in: nothing more of this version");
        // The loop takes them and trains; the next step's credit is for the weights it makes.
        l.took(10, 0);
        l.begin_step(1);
        l.grant(t);
        let c = l.credit(1).unwrap();
        assert_eq!((c.granted, c.min_version), (10, 1));
        assert_eq!(granted(&l, 2), 8, "again a batch each");
        l.arrived(2, 4, t);
        l.grant(t);
        assert_eq!(granted(&l, 1) + granted(&l, 2), 20, "10 more in all, never more");
    }

    #[test]
    fn a_late_delivery_of_written_off_credit_does_not_leave_the_actor_a_batch_ahead() {
        // One actor, synchronous, a step of one batch; the learner pauses (a
        // validation) and the actor's credit expires before its batch is seen.
        let (mut l, t) = book(4, 4, 0);
        l.join(1, 11, 1);
        l.grant(t);
        let late = t + MIN_TIMEOUT + Duration::from_millis(1);
        assert_eq!(l.expire(late), vec![(1, 4)]);
        l.grant(late);
        assert_eq!((granted(&l, 1), l.owed()), (8, 4), "granted again in its place");
        // The first batch arrives after all: it is the written-off credit's.
        l.arrived(1, 4, late);
        assert_eq!(l.owed(), 4, "the new grant is still owed");
        assert!(
            !l.grant(late),
            "nothing more: the step's 4 are in and 4 more are coming"
        );
        // The loop trains the 4; the replacement batch (version 0) will be the one
        // dropped stale, and from there the book is even: one batch per step.
        l.took(4, 0);
        l.begin_step(1);
        l.arrived(1, 4, late);
        l.took(4, 0); // dropped stale by the loop
        assert_eq!(l.owed(), 0);
        l.grant(late);
        assert_eq!(granted(&l, 1), 12, "one batch for step 1");
        l.arrived(1, 4, late);
        assert!(!l.grant(late), "and no more until step 1 is trained");
    }

    #[test]
    fn asynchronous_credit_never_exceeds_the_staleness_window() {
        let (mut l, t) = book(8, 4, 2);
        for id in 0..4 {
            l.join(id, id as u64, 2);
        }
        l.grant(t);
        let total = |l: &Ledger| (0..4).map(|id| granted(l, id)).sum::<u64>();
        assert_eq!(total(&l), 16, "two steps of 8");
        // Deliveries free room only once the loop has trained them.
        l.arrived(0, 4, t);
        l.arrived(1, 4, t);
        l.grant(t);
        assert_eq!(total(&l), 16);
        // The loop moves them to its assembler, then takes them as a training batch.
        l.took(8, 8);
        l.grant(t);
        assert_eq!(total(&l), 16, "held in the assembler, they still count");
        l.took(0, 0);
        l.begin_step(1);
        l.grant(t);
        assert_eq!(total(&l), 24);
        assert!(l.owed() + l.pending + l.queued <= l.window());
        // Asynchronous credit is for the newest weights published, 0, while step 1 trains.
        assert_eq!(l.credit(0).unwrap().min_version, 0);
        // Actor 0 delivers its other 4, the loop trains them: the room goes to
        // the next actor in turn (3), for the weights the step before made.
        l.arrived(0, 4, t);
        l.took(4, 0);
        l.begin_step(3);
        l.grant(t);
        let c = l.credit(3).unwrap();
        assert_eq!(
            (c.granted, c.min_version),
            (4, 2),
            "not max_staleness behind: queued that long it would age past it"
        );
    }

    #[test]
    fn credit_of_a_silent_actor_goes_to_the_others_after_the_timeout() {
        let (mut l, t) = book(8, 4, 0);
        l.join(1, 1, 1);
        l.join(2, 2, 1);
        l.grant(t);
        l.arrived(1, 4, t);
        l.grant(t);
        assert_eq!(
            (granted(&l, 1), granted(&l, 2)),
            (4, 4),
            "8 granted: the step is covered"
        );
        let later = t + MIN_TIMEOUT / 2;
        assert!(l.expire(later).is_empty(), "not yet");
        let late = t + MIN_TIMEOUT + Duration::from_millis(1);
        assert_eq!(l.expire(late), vec![(2, 4)]);
        l.grant(late);
        assert_eq!(granted(&l, 1), 8, "actor 1 makes actor 2's share");
    }

    #[test]
    fn waiting_for_the_next_weights_does_not_count_against_an_actor() {
        let (mut l, t) = book(4, 4, 0);
        l.join(1, 1, 1);
        l.begin_step(1);
        l.grant(t);
        assert_eq!(l.credit(1).unwrap().min_version, 1);
        // The step takes long; the credit cannot be used before version 1 is out.
        let published = t + MIN_TIMEOUT * 3;
        assert!(l.expire(published).is_empty());
        l.published(1, published);
        assert!(l.expire(published + MIN_TIMEOUT / 2).is_empty());
        assert_eq!(l.expire(published + MIN_TIMEOUT * 2), vec![(1, 4)]);
    }

    #[test]
    fn a_new_incarnation_starts_from_nothing_and_an_old_one_leaving_keeps_it() {
        let (mut l, t) = book(8, 4, 1);
        l.join(1, 100, 1);
        l.grant(t);
        assert_eq!(granted(&l, 1), 4);
        l.join(1, 200, 2);
        assert_eq!(l.credit(1).unwrap().incarnation, 200);
        assert_eq!(granted(&l, 1), 0, "the restarted actor started nothing yet");
        l.grant(t);
        assert_eq!(granted(&l, 1), 8, "two workers: two batches");
        l.leave(1, 100);
        assert!(l.knows(1), "the old incarnation's leaving does not remove the new one");
        l.leave(1, 200);
        assert!(!l.knows(1));
    }

    #[test]
    fn grants_are_whole_symmetry_groups() {
        let now = Instant::now();
        let mut l = Ledger::new(12, 8, 0, 4, 0, now);
        l.join(1, 1, 1);
        l.join(2, 2, 1);
        l.grant(now);
        assert_eq!(granted(&l, 1) + granted(&l, 2), 12);
        assert!([granted(&l, 1), granted(&l, 2)].iter().all(|g| g % 4 == 0));
    }

    #[test]
    fn turns_rotate_so_no_actor_is_always_served_first() {
        // A window of one batch: who gets it alternates.
        let (mut l, t) = book(4, 4, 1);
        l.join(1, 1, 1);
        l.join(2, 2, 1);
        let mut served = Vec::new();
        for step in 0..4 {
            let before = (granted(&l, 1), granted(&l, 2));
            l.grant(t);
            let who = if granted(&l, 1) > before.0 { 1 } else { 2 };
            served.push(who);
            l.arrived(who, 4, t);
            l.took(4, 0);
            l.begin_step(step + 1);
        }
        assert_eq!(served, [1, 2, 1, 2]);
    }
}
