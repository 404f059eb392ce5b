//! What an actor sends the learner, checked as if it came from a stranger,
//! and the assembly of training batches from whichever actors deliver.
//!
//! Transport-independent: gRPC and iceoryx2 decode their wire messages into
//! an [`ActorBatch`]; everything the learner decides about it happens here,
//! where tests can reach it.

use policy::sampling::ActorBatch;
use problem::Route;
use problem::tour::{TourError, check_tour, tour_cost};
use std::collections::VecDeque;

/// Why a batch was refused. Each reason is counted separately.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum RejectReason {
    /// Counts that disagree with each other or with the run's problem class.
    WrongSize,
    /// A NaN or infinite log-probability or cost (coordinates are refused
    /// when the instance is built from the wire).
    NonFinite,
    /// A tour that is not a feasible PDTSP solution (wrong length, unknown or
    /// repeated node, precedence broken).
    InfeasibleTour,
    /// A cost that differs from the tour's length recomputed here.
    WrongCost,
    /// In a run with a symmetric baseline, a group of instances that is not
    /// one instance and its symmetric copies (an actor that ignored the
    /// run's `symmetries`).
    NotSymmetric,
}

impl RejectReason {
    pub const ALL: [RejectReason; 5] = [
        RejectReason::WrongSize,
        RejectReason::NonFinite,
        RejectReason::InfeasibleTour,
        RejectReason::WrongCost,
        RejectReason::NotSymmetric,
    ];

    pub fn name(self) -> &'static str {
        match self {
            RejectReason::WrongSize => "wrong_size",
            RejectReason::NonFinite => "non_finite",
            RejectReason::InfeasibleTour => "infeasible_tour",
            RejectReason::WrongCost => "wrong_cost",
            RejectReason::NotSymmetric => "not_symmetric",
        }
    }
}

/// A refused batch: the reason (counted) and what exactly was wrong (logged).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{}: {detail}", reason.name())]
pub struct Rejection {
    pub reason: RejectReason,
    pub detail: String,
}

fn reject(reason: RejectReason, detail: impl Into<String>) -> Rejection {
    Rejection {
        reason,
        detail: detail.into(),
    }
}

/// Checks a batch against the run's problem size `n_pairs` and rollouts per
/// instance: sizes, finiteness, feasibility of every tour, and every cost
/// against the length recomputed from the coordinates (relative tolerance
/// 1e-6: the actor sums the same f64 edges).
pub fn validate(batch: &ActorBatch, n_pairs: usize, per_instance: usize) -> Result<(), Rejection> {
    let rows = batch.instances.len() * batch.per_instance;
    if batch.instances.is_empty() {
        return Err(reject(RejectReason::WrongSize, "no instances"));
    }
    if batch.per_instance != per_instance {
        return Err(reject(
            RejectReason::WrongSize,
            format!(
                "{} rollouts per instance, the run uses {per_instance}",
                batch.per_instance
            ),
        ));
    }
    if let Some(i) = batch.instances.iter().find(|i| i.n_pairs() != n_pairs) {
        return Err(reject(
            RejectReason::WrongSize,
            format!(
                "instance {} has {} pairs, the run's class has {n_pairs}",
                i.name,
                i.n_pairs()
            ),
        ));
    }
    for (what, len) in [
        ("actions", batch.actions.len()),
        ("behaviour_log_prob", batch.behaviour_log_prob.len()),
        ("costs", batch.costs.len()),
    ] {
        if len != rows {
            return Err(reject(
                RejectReason::WrongSize,
                format!(
                    "{what} has {len} entries, expected {rows} ({} instances x {per_instance})",
                    batch.instances.len()
                ),
            ));
        }
    }
    for (k, ((tour, &lp), &cost)) in batch
        .actions
        .iter()
        .zip(&batch.behaviour_log_prob)
        .zip(&batch.costs)
        .enumerate()
    {
        if !lp.is_finite() || lp > 1e-6 || !cost.is_finite() {
            return Err(reject(
                RejectReason::NonFinite,
                format!("trajectory {k}: log-prob {lp}, cost {cost}"),
            ));
        }
        check_priced_tour(
            &batch.instances[k / per_instance],
            tour,
            cost,
            &format!("trajectory {k}"),
        )?;
    }
    validate_targets(batch)
}

/// `tour` is a feasible tour of `inst` and `cost` its length recomputed
/// here (relative tolerance 1e-6: the actor sums the same f64 edges);
/// `what` names it in the rejection.
fn check_priced_tour(inst: &problem::Instance, tour: &[usize], cost: f64, what: &str) -> Result<(), Rejection> {
    check_tour(inst, tour).map_err(|e: TourError| reject(RejectReason::InfeasibleTour, format!("{what}: {e}")))?;
    let real = tour_cost(inst, tour);
    if (real - cost).abs() > 1e-6 * real.max(1.0) {
        return Err(reject(
            RejectReason::WrongCost,
            format!("{what}: claims {cost}, the tour is {real}"),
        ));
    }
    Ok(())
}

/// The imitation targets, when a batch has any: one slot per instance, each
/// target a feasible tour of its instance with its true cost.
fn validate_targets(batch: &ActorBatch) -> Result<(), Rejection> {
    if batch.targets.is_empty() {
        return Ok(());
    }
    if batch.targets.len() != batch.instances.len() {
        return Err(reject(
            RejectReason::WrongSize,
            format!(
                "targets has {} entries, expected none or one per instance ({})",
                batch.targets.len(),
                batch.instances.len()
            ),
        ));
    }
    for (k, (t, inst)) in batch.targets.iter().zip(&batch.instances).enumerate() {
        let Some(t) = t else { continue };
        if !t.cost.is_finite() {
            return Err(reject(RejectReason::NonFinite, format!("target {k}: cost {}", t.cost)));
        }
        check_priced_tour(inst, &t.tour, t.cost, &format!("target {k}"))?;
    }
    Ok(())
}

/// Every instance has the run's route: an actor of another class priced its
/// tours with or without the way back, so its rewards mean something else.
pub fn validate_route(batch: &ActorBatch, route: Route) -> Result<(), Rejection> {
    match batch.instances.iter().find(|i| i.route() != route) {
        None => Ok(()),
        Some(i) => Err(reject(
            RejectReason::WrongSize,
            format!(
                "instance {}: its route is {}, the run's class has {} routes",
                i.name,
                i.route().name(),
                route.name()
            ),
        )),
    }
}

/// Checks that a batch holds groups of `symmetries` instances, each an
/// instance followed by its images under the unit square's symmetries 1, 2,
/// ... (what [`problem::symmetry::symmetric_copies`] makes): the groups whose
/// rollouts share one baseline. An actor that ignored the setting would
/// otherwise have its instances trained as if they were copies.
pub fn validate_symmetric(batch: &ActorBatch, symmetries: usize) -> Result<(), Rejection> {
    if symmetries <= 1 {
        return Ok(());
    }
    if !batch.instances.len().is_multiple_of(symmetries) {
        return Err(reject(
            RejectReason::WrongSize,
            format!(
                "{} instances, not a multiple of the run's symmetries ({symmetries})",
                batch.instances.len()
            ),
        ));
    }
    for (g, group) in batch.instances.chunks(symmetries).enumerate() {
        let expected = problem::symmetry::symmetric_copies(vec![group[0].clone()], symmetries);
        for (s, (inst, want)) in group.iter().zip(&expected).enumerate().skip(1) {
            let same = want
                .coords()
                .iter()
                .zip(inst.coords())
                .all(|(p, q)| p.iter().zip(q).all(|(a, b)| (a - b).abs() <= 1e-6));
            if !same {
                return Err(reject(
                    RejectReason::NotSymmetric,
                    format!(
                        "instance {} is not symmetry {s} of instance {} (the run trains each instance in {symmetries} symmetries)",
                        g * symmetries + s,
                        g * symmetries
                    ),
                ));
            }
        }
    }
    Ok(())
}

/// Every trajectory the learner received, by what became of it. At any time
/// `received == trained + dropped_stale + rejected + pending`, and after
/// [`Assembler::shutdown`] pending is 0 and counted as dropped at shutdown.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Accounting {
    pub received: u64,
    pub trained: u64,
    pub dropped_stale: u64,
    /// Per reason, in [`RejectReason::ALL`] order.
    pub rejected: [u64; 5],
    pub dropped_at_shutdown: u64,
}

impl Accounting {
    pub fn rejected_total(&self) -> u64 {
        self.rejected.iter().sum()
    }
}

/// Collects validated batches into training batches of `batch_size`
/// instances, dropping trajectories generated more than `max_staleness`
/// versions before the current one (0: only the current version, i.e.
/// synchronous, exactly on-policy POMO). Actor batches are split at instance
/// boundaries when a training batch fills up; the remainder waits for the next.
#[derive(Debug)]
pub struct Assembler {
    pub batch_size: usize,
    pub max_staleness: u64,
    /// Instances per baseline group (see [`validate_symmetric`]); 1: none.
    /// Batches are split only at group boundaries, given that `batch_size`
    /// and every accepted batch's size are multiples of it.
    pub symmetries: usize,
    /// The run's route: a batch of the other kind was priced differently.
    pub route: Route,
    pending: VecDeque<ActorBatch>,
    pending_instances: usize,
    pub accounting: Accounting,
}

/// What became of an offered batch.
#[derive(Clone, Debug, PartialEq)]
pub enum Offer {
    Queued,
    DroppedStale { behind: u64 },
    Rejected(Rejection),
}

impl Assembler {
    pub fn new(batch_size: usize, max_staleness: u64) -> Self {
        Assembler {
            batch_size: batch_size.max(1),
            max_staleness,
            symmetries: 1,
            route: Route::Closed,
            pending: VecDeque::new(),
            pending_instances: 0,
            accounting: Accounting::default(),
        }
    }

    /// Expects groups of `symmetries` instances (see [`Assembler::symmetries`]).
    pub fn with_symmetries(mut self, symmetries: usize) -> Self {
        self.symmetries = symmetries.max(1);
        self
    }

    /// Expects instances of `route` (the run's class: `-open` or not).
    pub fn with_route(mut self, route: Route) -> Self {
        self.route = route;
        self
    }

    /// Validates and queues a batch received while the learner is at `version`.
    pub fn offer(&mut self, batch: ActorBatch, version: u64, n_pairs: usize, per_instance: usize) -> Offer {
        self.accounting.received += batch.trajectories() as u64;
        let checked = validate(&batch, n_pairs, per_instance)
            .and_then(|()| validate_route(&batch, self.route))
            .and_then(|()| validate_symmetric(&batch, self.symmetries));
        if let Err(r) = checked {
            let idx = RejectReason::ALL.iter().position(|x| *x == r.reason).expect("listed");
            self.accounting.rejected[idx] += batch.trajectories() as u64;
            return Offer::Rejected(r);
        }
        let behind = version.saturating_sub(batch.weights_version);
        if behind > self.max_staleness {
            self.accounting.dropped_stale += batch.trajectories() as u64;
            return Offer::DroppedStale { behind };
        }
        self.pending_instances += batch.instances.len();
        self.pending.push_back(batch);
        Offer::Queued
    }

    /// Counts a message refused before it became a batch (bad coordinates
    /// or sizes on the wire), `trajectories` as the message claimed.
    pub fn count_rejected(&mut self, trajectories: u64, reason: RejectReason) {
        let idx = RejectReason::ALL.iter().position(|x| *x == reason).expect("listed");
        self.accounting.received += trajectories;
        self.accounting.rejected[idx] += trajectories;
    }

    /// Counts trajectories that arrived after the learner stopped taking
    /// batches (see [`crate::Hub::close_intake`]).
    pub fn count_dropped_at_shutdown(&mut self, trajectories: u64) {
        self.accounting.received += trajectories;
        self.accounting.dropped_at_shutdown += trajectories;
    }

    /// Instances waiting.
    pub fn pending_instances(&self) -> usize {
        self.pending_instances
    }

    /// A full training batch for the learner at `version`, if enough fresh
    /// instances wait; trajectories that went stale while queued are dropped.
    pub fn take(&mut self, version: u64) -> Option<Vec<ActorBatch>> {
        let max = self.max_staleness;
        let mut stale = 0u64;
        let mut stale_instances = 0usize;
        self.pending.retain(|b| {
            let keep = version.saturating_sub(b.weights_version) <= max;
            if !keep {
                stale += b.trajectories() as u64;
                stale_instances += b.instances.len();
            }
            keep
        });
        self.accounting.dropped_stale += stale;
        self.pending_instances -= stale_instances;
        if self.pending_instances < self.batch_size {
            return None;
        }
        let mut out = Vec::new();
        let mut need = self.batch_size;
        while need > 0 {
            let mut b = self.pending.pop_front().expect("enough instances pending");
            if b.instances.len() > need {
                let rest = split_off(&mut b, need);
                self.pending.push_front(rest);
            }
            need -= b.instances.len();
            self.pending_instances -= b.instances.len();
            self.accounting.trained += b.trajectories() as u64;
            out.push(b);
        }
        Some(out)
    }

    /// Drops whatever waits (the learner is stopping), counting it.
    pub fn shutdown(&mut self) {
        let left: u64 = self.pending.drain(..).map(|b| b.trajectories() as u64).sum();
        self.accounting.dropped_at_shutdown += left;
        self.pending_instances = 0;
    }
}

/// Keeps the first `keep` instances in `b` and returns the rest as a batch.
fn split_off(b: &mut ActorBatch, keep: usize) -> ActorBatch {
    let rows = keep * b.per_instance;
    ActorBatch {
        actor_id: b.actor_id,
        worker_id: b.worker_id,
        weights_version: b.weights_version,
        per_instance: b.per_instance,
        instances: b.instances.split_off(keep),
        actions: b.actions.split_off(rows),
        behaviour_log_prob: b.behaviour_log_prob.split_off(rows),
        costs: b.costs.split_off(rows),
        targets: if b.targets.is_empty() {
            Vec::new()
        } else {
            b.targets.split_off(keep)
        },
    }
}
