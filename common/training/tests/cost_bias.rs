//! `--cost-bias` on the rollouts: what it leaves alone and what it moves.

mod support;

use policy::cost_bias::CostBias;
use policy::rollout::{Decode, RolloutBatch, rollout, rollout_biased};
use policy::{Mixture, PomoStart, Variant};
use problem::instance::Costs;
use problem::rng::Pcg64;
use problem::{Distribution, Instance, tour_cost};
use std::sync::Arc;
use support::{device, instances, small};

fn tours(b: &RolloutBatch) -> Vec<Vec<usize>> {
    b.rollouts.iter().map(|r| r.actions.clone()).collect()
}

fn policy() -> policy::Policy {
    policy::Policy::init(
        &small(Variant::Caadrl, Mixture::Restricted, PomoStart::Pickups),
        &device(),
        5,
    )
}

/// No bias, or costs that are the points' lengths: the tours of the plain
/// rollout, draw for draw.
#[test]
fn the_bias_changes_nothing_where_the_costs_are_the_points_lengths() {
    let insts = instances(6, Distribution::Uniform, 43, 3);
    let refs: Vec<&Instance> = insts.iter().collect();
    let policy = policy();
    let how = Decode::Sample(48);
    let plain = rollout(&policy, &refs, &[0; 3], how, &mut Pcg64::seed(9));
    for beta in [0.0, 24.0] {
        let biased = rollout_biased(
            &policy,
            &refs,
            &[0; 3],
            how,
            CostBias::new(beta).unwrap(),
            &mut Pcg64::seed(9),
        );
        assert_eq!(tours(&biased), tours(&plain), "beta {beta}");
    }
}

/// Legs into one pickup priced far above what its point shows: the biased
/// half of the rollouts visits it later than the plain rollout's same half;
/// the unbiased half is the plain rollout's, draw for draw; every tour is
/// priced by the matrix.
#[test]
fn the_later_half_of_the_rollouts_puts_off_a_node_dearer_than_it_looks() {
    let n = 6;
    let inst = instances(n, Distribution::Uniform, 47, 1).remove(0);
    let m = inst.n_nodes();
    let dear = 3;
    let mut costs = inst.distance_matrix();
    for a in 0..m {
        if a != dear {
            costs[a * m + dear] += 1.0;
        }
    }
    let priced = inst.with_costs(Costs::Matrix(Arc::new(costs))).unwrap();
    let policy = policy();
    let k = 400;
    let how = Decode::Sample(k);
    let plain = rollout(&policy, &[&priced], &[0], how, &mut Pcg64::seed(3));
    let biased = rollout_biased(
        &policy,
        &[&priced],
        &[0],
        how,
        CostBias::new(4.0).unwrap(),
        &mut Pcg64::seed(3),
    );
    let (pt, bt) = (tours(&plain), tours(&biased));
    assert_eq!(bt[..k / 2], pt[..k / 2], "the earlier half is not biased");
    for r in &biased.rollouts {
        assert!((r.cost - tour_cost(&priced, &r.actions)).abs() < 1e-9);
    }
    // Where the dear pickup comes in the tour, over the rollouts that do
    // not start there (the start is forced).
    let position = |ts: &[Vec<usize>]| {
        let at: Vec<usize> = ts
            .iter()
            .filter(|t| t[0] != dear)
            .map(|t| t.iter().position(|&v| v == dear).unwrap())
            .collect();
        at.iter().sum::<usize>() as f64 / at.len() as f64
    };
    let (p, b) = (position(&pt[k / 2..]), position(&bt[k / 2..]));
    assert!(
        b > p + 1.5,
        "mean position of the dear node: plain {p:.2}, biased {b:.2}"
    );
}

#[test]
fn a_bias_must_be_a_finite_number_not_below_zero() {
    for bad in [-1.0, f32::NAN, f32::INFINITY] {
        assert_eq!(CostBias::new(bad), None, "{bad}");
    }
    assert_eq!(CostBias::new(0.0), Some(CostBias::NONE));
}
