//! Imitation targets made from an instance's own rollouts: the tour a
//! policy is taught because the solvers found it shorter than anything it
//! sampled. Actors make them beside their rollouts, so adding actor hosts
//! adds target making as it adds sampling.

use super::local_search::local_search_with;
use super::{Dist, HeuristicSolver, Solution};
use crate::Instance;
use crate::tour::tour_cost;

/// How an instance's target is made from its rollouts.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum TargetMaker {
    /// The shortest rollout improved by [`super::local_search`].
    Search,
    /// That, and the [`HeuristicSolver`]'s tour (its default effort); the
    /// shorter kept.
    Heuristic,
}

/// The target of `inst` from its rollouts `tours` with their `costs` (one
/// each, the same order): never longer than the shortest rollout.
///
/// Panics if `tours` is empty or its length differs from `costs`'s.
pub fn make_target(inst: &Instance, tours: &[Vec<usize>], costs: &[f64], maker: TargetMaker) -> Solution {
    assert!(!tours.is_empty() && tours.len() == costs.len(), "one cost per rollout");
    let best = (0..tours.len())
        .min_by(|&a, &b| costs[a].total_cmp(&costs[b]))
        .expect("not empty");
    let dist = Dist::new(inst);
    let tour = local_search_with(&dist, inst.n_pairs(), &tours[best]);
    let cost = tour_cost(inst, &tour);
    let searched = if cost <= costs[best] {
        Solution { tour, cost }
    } else {
        // The search only accepts improvements, but the rollout's cost came
        // from elsewhere (an actor sums f32 coordinates in f64): keep it.
        Solution {
            tour: tours[best].clone(),
            cost: tour_cost(inst, &tours[best]),
        }
    };
    match maker {
        TargetMaker::Search => searched,
        TargetMaker::Heuristic => {
            let h = HeuristicSolver::default().solve(inst);
            if h.cost < searched.cost { h } else { searched }
        }
    }
}

/// The targets of a batch's instances from number `first` on, each from its
/// `per_instance` rollouts (`tours` and `costs` row-major, instance by
/// instance): [`make_target`], with the heuristic for `heuristic_share` of
/// the batch (spread evenly, as `heuristic_turn` says).
pub fn batch_targets<'a>(
    instances: impl IntoIterator<Item = &'a Instance>,
    tours: &[Vec<usize>],
    costs: &[f64],
    per_instance: usize,
    heuristic_share: f64,
    first: usize,
) -> Vec<Option<Solution>> {
    instances
        .into_iter()
        .enumerate()
        .map(|(k, inst)| {
            let rows = k * per_instance..(k + 1) * per_instance;
            let maker = if heuristic_turn(first + k, heuristic_share) {
                TargetMaker::Heuristic
            } else {
                TargetMaker::Search
            };
            Some(make_target(inst, &tours[rows.clone()], &costs[rows], maker))
        })
        .collect()
}

/// Whether instance `k` of a batch is one of the `share` (0 to 1) whose
/// target the heuristic makes: spread evenly, `round(share * b)` of any `b`
/// consecutive ones, so a batch's cost is known before it is rolled out.
fn heuristic_turn(k: usize, share: f64) -> bool {
    let share = share.clamp(0.0, 1.0);
    ((k + 1) as f64 * share).floor() > (k as f64 * share).floor()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tour::check_tour;
    use crate::{Distribution, Generator, ProblemClass};

    fn instances(n: usize, k: usize) -> Vec<Instance> {
        let mut g = Generator::new(ProblemClass::new(n, Distribution::Uniform), 7);
        (0..k).map(|_| g.next_instance()).collect()
    }

    /// A poor tour: every pickup, then every delivery, in index order.
    fn poor_tour(n: usize) -> Vec<usize> {
        (1..=2 * n).collect()
    }

    #[test]
    fn a_target_is_feasible_and_never_longer_than_the_best_rollout() {
        for inst in instances(10, 5) {
            let tours = vec![poor_tour(10), (1..=10).flat_map(|p| [p, p + 10]).collect()];
            let costs: Vec<f64> = tours.iter().map(|t| tour_cost(&inst, t)).collect();
            for maker in [TargetMaker::Search, TargetMaker::Heuristic] {
                let t = make_target(&inst, &tours, &costs, maker);
                check_tour(&inst, &t.tour).unwrap();
                assert!((t.cost - tour_cost(&inst, &t.tour)).abs() < 1e-9);
                let best = costs.iter().copied().fold(f64::INFINITY, f64::min);
                assert!(t.cost <= best + 1e-9, "{maker:?}: {} > {best}", t.cost);
            }
        }
    }

    #[test]
    fn search_improves_a_poor_tour_and_the_heuristic_at_least_as_much() {
        let (mut searched, mut solved) = (0.0, 0.0);
        let mut poor = 0.0;
        for inst in instances(12, 8) {
            let tours = vec![poor_tour(12)];
            let costs = vec![tour_cost(&inst, &tours[0])];
            poor += costs[0];
            searched += make_target(&inst, &tours, &costs, TargetMaker::Search).cost;
            solved += make_target(&inst, &tours, &costs, TargetMaker::Heuristic).cost;
        }
        assert!(searched < 0.9 * poor, "search {searched} vs the poor tours {poor}");
        assert!(solved <= searched + 1e-9, "heuristic {solved} vs search {searched}");
    }

    #[test]
    fn the_heuristics_turns_are_its_share_spread_over_the_batch() {
        for (share, b, want) in [(0.0, 64, 0), (1.0, 64, 64), (0.25, 64, 16), (0.1, 20, 2), (0.5, 7, 3)] {
            let picked: Vec<usize> = (0..b).filter(|&k| heuristic_turn(k, share)).collect();
            assert_eq!(picked.len(), want, "share {share} of {b}: {picked:?}");
        }
        // Spread: a quarter picks every fourth instance, not the first sixteen.
        let picked: Vec<usize> = (0..16).filter(|&k| heuristic_turn(k, 0.25)).collect();
        assert_eq!(picked, [3, 7, 11, 15]);
    }
}
