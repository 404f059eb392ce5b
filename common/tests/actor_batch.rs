//! The learner's side of the actor protocol: refusing bad batches with the
//! right reason and assembling training batches with exact accounting.

use common::actor_batch::{ActorBatch, Assembler, Offer, RejectReason, validate};
use common::solver::nearest_neighbour;
use common::{Distribution, Generator, ProblemClass, tour_cost};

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
    use common::actor::{WorkerId, generate_batch};
    use common::model::{Backend, PolicyConfig};
    let cfg = PolicyConfig {
        d_model: 16,
        n_layers: 1,
        n_heads: 2,
        d_ff: 16,
        ..PolicyConfig::default()
    };
    let policy = common::model::Policy::init(&cfg, &Backend::Flex.device().unwrap(), 1);
    let class = ProblemClass::new(N, Distribution::Cluster);
    let id = WorkerId { actor: 1, worker: 0 };
    let (a, p_stay) = generate_batch(&policy, 7, class, 3, 42, id, 5);
    let (b, _) = generate_batch(&policy, 7, class, 3, 42, id, 5);
    let (c, _) = generate_batch(&policy, 7, class, 3, 42, WorkerId { actor: 0, worker: 0 }, 5);
    assert_eq!(a, b);
    assert_ne!(a.instances, c.instances, "another worker draws other instances");
    assert_eq!((a.weights_version, a.actor_id, a.per_instance), (7, 1, N));
    assert!(p_stay.is_some_and(|p| (0.0..=1.0).contains(&p)));
    assert_eq!(validate(&a, N, N), Ok(()));
}
