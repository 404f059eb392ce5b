//! The learner's side of the actor protocol: refusing bad batches with the
//! right reason and assembling training batches with exact accounting.

use policy::sampling::ActorBatch;
use problem::solver::nearest_neighbour;
use problem::{Distribution, Generator, ProblemClass, Route, tour_cost};
use transport::intake::{Assembler, Offer, RejectReason, validate};

const N: usize = 4;
const P: usize = 3;

fn honest(actor: u32, version: u64, instances: usize, seed: u64) -> ActorBatch {
    let insts: Vec<_> = Generator::new(ProblemClass::new(N, Distribution::Uniform), seed)
        .take(instances)
        .collect();
    let mut b = ActorBatch {
        actor_id: actor,
        worker_id: 0,
        weights_version: version,
        per_instance: P,
        instances: insts.clone(),
        actions: Vec::new(),
        behaviour_log_prob: Vec::new(),
        costs: Vec::new(),
        targets: Vec::new(),
    };
    for inst in &insts {
        let tour = nearest_neighbour(inst);
        for _ in 0..P {
            b.costs.push(tour_cost(inst, &tour));
            b.actions.push(tour.clone());
            b.behaviour_log_prob.push(-1.0);
        }
    }
    b
}

fn reason(b: &ActorBatch) -> RejectReason {
    validate(b, N, P).expect_err("must be refused").reason
}

#[test]
fn honest_batches_pass_and_each_kind_of_bad_one_is_named() {
    let good = honest(1, 0, 2, 1);
    assert_eq!(validate(&good, N, P), Ok(()));
    let mut b = good.clone();
    b.per_instance = 2;
    assert_eq!(reason(&b), RejectReason::WrongSize);
    assert_eq!(validate(&good, N + 1, P).unwrap_err().reason, RejectReason::WrongSize);
    let mut b = good.clone();
    b.costs.pop();
    assert_eq!(reason(&b), RejectReason::WrongSize);
    let mut b = good.clone();
    b.costs[4] = f64::NAN;
    assert_eq!(reason(&b), RejectReason::NonFinite);
    let mut b = good.clone();
    b.behaviour_log_prob[0] = f64::INFINITY;
    assert_eq!(reason(&b), RejectReason::NonFinite);
    let mut b = good.clone();
    let t = &mut b.actions[2];
    let (pi, di) = (
        t.iter().position(|&v| v == 1).unwrap(),
        t.iter().position(|&v| v == 1 + N).unwrap(),
    );
    t.swap(pi, di); // delivery before its pickup
    let r = validate(&b, N, P).unwrap_err();
    assert_eq!(r.reason, RejectReason::InfeasibleTour);
    assert!(
        r.detail.contains("trajectory 2") && r.detail.contains("before its pickup"),
        "{r}"
    );
    let mut b = good.clone();
    b.actions[0][1] = b.actions[0][0];
    assert_eq!(reason(&b), RejectReason::InfeasibleTour);
    let mut b = good.clone();
    b.actions[0][0] = 99;
    assert_eq!(reason(&b), RejectReason::InfeasibleTour);
    let mut b = good;
    b.costs[1] *= 0.9; // claims a shorter tour than it is
    assert_eq!(reason(&b), RejectReason::WrongCost);
}

#[test]
fn imitation_targets_are_checked_like_rollouts_and_named_as_targets() {
    let mut good = honest(1, 0, 3, 2);
    good.make_targets(0.0);
    assert_eq!(
        validate(&good, N, P),
        Ok(()),
        "targets made by the actor's solvers pass"
    );
    let mut none_for_one = good.clone();
    none_for_one.targets[1] = None;
    assert_eq!(
        validate(&none_for_one, N, P),
        Ok(()),
        "an instance may go without a target"
    );
    let named = |b: &ActorBatch, want: RejectReason| {
        let r = validate(b, N, P).expect_err("must be refused");
        assert_eq!(r.reason, want, "{r}");
        assert!(r.detail.contains("target"), "{r}");
    };
    let mut b = good.clone();
    b.targets.pop();
    named(&b, RejectReason::WrongSize);
    let mut b = good.clone();
    let t = b.targets[2].as_mut().unwrap();
    let (pi, di) = (
        t.tour.iter().position(|&v| v == 2).unwrap(),
        t.tour.iter().position(|&v| v == 2 + N).unwrap(),
    );
    t.tour.swap(pi, di);
    named(&b, RejectReason::InfeasibleTour);
    let mut b = good.clone();
    b.targets[0].as_mut().unwrap().tour.truncate(N);
    named(&b, RejectReason::InfeasibleTour);
    let mut b = good.clone();
    b.targets[0].as_mut().unwrap().cost *= 0.5; // claims a better target than it is
    named(&b, RejectReason::WrongCost);
    let mut b = good;
    b.targets[1].as_mut().unwrap().cost = f64::NAN;
    named(&b, RejectReason::NonFinite);
}

/// An honest batch of an open-route class: the tours priced without the way back.
fn honest_open(actor: u32, seed: u64) -> ActorBatch {
    let mut b = honest(actor, 0, 2, seed);
    for inst in &mut b.instances {
        *inst = inst.clone().with_route(Route::Open);
    }
    for (k, tour) in b.actions.iter().enumerate() {
        b.costs[k] = tour_cost(&b.instances[k / P], tour);
    }
    b
}

#[test]
fn a_run_takes_only_batches_of_its_own_route() {
    let open = honest_open(1, 1);
    assert!(open.costs[0] < honest(1, 0, 2, 1).costs[0], "the last leg is free");
    assert_eq!(validate(&open, N, P), Ok(()), "open costs match open instances");
    let mut closed_run = Assembler::new(2, 0);
    let Offer::Rejected(r) = closed_run.offer(open.clone(), 0, N, P) else {
        panic!("a closed run must refuse open routes");
    };
    assert_eq!(r.reason, RejectReason::WrongSize);
    assert!(
        r.detail
            .contains("its route is open, the run's class has closed routes"),
        "{r}"
    );
    let mut open_run = Assembler::new(2, 0).with_route(Route::Open);
    assert_eq!(open_run.offer(open.clone(), 0, N, P), Offer::Queued);
    assert!(matches!(
        open_run.offer(honest(2, 0, 2, 2), 0, N, P),
        Offer::Rejected(_)
    ));
    // Open instances claiming their closed lengths are caught by the cost check.
    let mut lying = open;
    lying.costs = honest(1, 0, 2, 1).costs;
    assert_eq!(reason(&lying), RejectReason::WrongCost);
}

#[test]
fn assembly_splits_batches_drops_stale_ones_and_accounts_for_everything() {
    let mut a = Assembler::new(5, 1);
    let mut version = 0;
    assert_eq!(a.offer(honest(1, 0, 3, 1), version, N, P), Offer::Queued);
    assert!(a.take(version).is_none(), "3 of 5 instances");
    assert_eq!(a.offer(honest(2, 0, 3, 2), version, N, P), Offer::Queued);
    let batch = a.take(version).expect("6 >= 5 instances");
    assert_eq!(batch.iter().map(|b| b.instances.len()).sum::<usize>(), 5);
    assert_eq!(batch.iter().map(|b| b.trajectories()).sum::<usize>(), 5 * P);
    assert_eq!(a.pending_instances(), 1, "the split remainder waits");
    version = 3; // the remainder (version 0) is now 3 behind > 1
    assert!(a.take(version).is_none());
    assert_eq!(a.pending_instances(), 0);
    assert_eq!(
        a.offer(honest(1, 1, 2, 3), version, N, P),
        Offer::DroppedStale { behind: 2 }
    );
    let mut bad = honest(3, 3, 2, 4);
    bad.costs[0] = -1.0;
    assert!(matches!(a.offer(bad, version, N, P), Offer::Rejected(_)));
    assert_eq!(a.offer(honest(1, 2, 2, 5), version, N, P), Offer::Queued);
    a.shutdown();
    let acc = &a.accounting;
    assert_eq!(acc.trained, 15);
    assert_eq!(acc.dropped_stale, 3 + 6);
    assert_eq!(acc.rejected_total(), 6);
    assert_eq!(acc.dropped_at_shutdown, 6);
    assert_eq!(
        acc.received,
        acc.trained + acc.dropped_stale + acc.rejected_total() + acc.dropped_at_shutdown
    );
}

#[test]
fn synchronous_mode_takes_only_the_current_version() {
    let mut a = Assembler::new(2, 0);
    assert_eq!(a.offer(honest(1, 4, 2, 1), 5, N, P), Offer::DroppedStale { behind: 1 });
    assert_eq!(a.offer(honest(1, 5, 2, 2), 5, N, P), Offer::Queued);
    let b = a.take(5).unwrap();
    assert!(b.iter().all(|x| x.weights_version == 5));
}

#[test]
fn an_actor_workers_batch_is_reproducible_valid_and_labelled() {
    use policy::sampling::{WorkerId, generate_batch};
    use policy::{Backend, PolicyConfig};
    let cfg = PolicyConfig {
        d_model: 16,
        n_layers: 1,
        n_heads: 2,
        d_ff: 16,
        ..PolicyConfig::default()
    };
    let policy = policy::Policy::init(&cfg, &Backend::Flex.device().unwrap(), 1);
    let class = ProblemClass::new(N, Distribution::Cluster);
    let id = WorkerId { actor: 1, worker: 0 };
    let (a, p_stay) = generate_batch(&policy, 7, class, 3, 1, 42, id, 5);
    let (b, _) = generate_batch(&policy, 7, class, 3, 1, 42, id, 5);
    let (c, _) = generate_batch(&policy, 7, class, 3, 1, 42, WorkerId { actor: 0, worker: 0 }, 5);
    assert_eq!(a, b);
    assert_ne!(a.instances, c.instances, "another worker draws other instances");
    assert_eq!((a.weights_version, a.actor_id, a.per_instance), (7, 1, N));
    assert!(p_stay.is_some_and(|p| (0.0..=1.0).contains(&p)));
    assert_eq!(validate(&a, N, N), Ok(()));
    // With symmetries: 2 fresh instances, each followed by its 3 copies.
    let (s, _) = generate_batch(&policy, 7, class, 8, 4, 42, id, 5);
    assert_eq!(s.instances.len(), 8);
    assert_eq!(s.instances[0], a.instances[0], "the same fresh instances first");
    assert_eq!(s.instances[4], a.instances[1]);
    assert_eq!(validate(&s, N, N), Ok(()));
    assert_eq!(transport::intake::validate_symmetric(&s, 4), Ok(()));
}

/// `honest`'s batch with each instance followed by its first `g` symmetric
/// copies (nearest-neighbour tours of each copy).
fn honest_symmetric(instances: usize, g: usize, seed: u64) -> ActorBatch {
    let mut b = honest(1, 0, instances, seed);
    b.instances = problem::symmetry::symmetric_copies(b.instances, g);
    b.actions.clear();
    b.costs.clear();
    b.behaviour_log_prob.clear();
    for inst in &b.instances {
        let tour = nearest_neighbour(inst);
        for _ in 0..P {
            b.costs.push(tour_cost(inst, &tour));
            b.actions.push(tour.clone());
            b.behaviour_log_prob.push(-1.0);
        }
    }
    b
}

#[test]
fn symmetric_groups_are_checked_and_never_split() {
    use transport::intake::validate_symmetric;
    let g = 4;
    let good = honest_symmetric(3, g, 7);
    assert_eq!(good.instances.len(), 3 * g);
    // Copies are as long as the original: the same tour costs the same in each.
    let first = &good.instances[0];
    let tour = nearest_neighbour(first);
    for copy in &good.instances[1..g] {
        assert!((tour_cost(copy, &tour) - tour_cost(first, &tour)).abs() < 1e-5);
        assert_ne!(copy.coords(), first.coords());
    }
    assert_eq!(validate(&good, N, P), Ok(()));
    assert_eq!(validate_symmetric(&good, g), Ok(()));
    // Plain instances (an actor that ignored the setting) are refused, named.
    let plain = honest(1, 0, 2 * g, 8);
    let r = validate_symmetric(&plain, g).unwrap_err();
    assert_eq!(r.reason, RejectReason::NotSymmetric);
    assert!(r.detail.contains("instance 1 is not symmetry 1 of instance 0"), "{r}");
    // A group out of order is refused too; a size that is no multiple of g is the wrong size.
    let mut swapped = good.clone();
    swapped.instances.swap(1, 2);
    assert_eq!(
        validate_symmetric(&swapped, g).unwrap_err().reason,
        RejectReason::NotSymmetric
    );
    let short = honest_symmetric(1, 2, 9);
    assert_eq!(
        validate_symmetric(&short, g).unwrap_err().reason,
        RejectReason::WrongSize
    );

    // The assembler counts refusals and fills training batches by whole groups.
    let mut a = Assembler::new(2 * g, 0).with_symmetries(g);
    assert!(matches!(a.offer(plain, 0, N, P), Offer::Rejected(_)));
    assert_eq!(a.accounting.rejected[4], (2 * g * P) as u64);
    assert_eq!(a.offer(good.clone(), 0, N, P), Offer::Queued);
    let batch = a.take(0).expect("3 groups >= 2");
    let taken: Vec<_> = batch.iter().flat_map(|b| b.instances.iter().cloned()).collect();
    assert_eq!(taken, good.instances[..2 * g].to_vec());
    assert_eq!(a.pending_instances(), g, "one whole group waits");
}
