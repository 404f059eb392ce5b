//! Construction heuristics and the combined heuristic solver.

use super::local_search::{best_pair_insertion, local_search_with};
use super::{Dist, Solution};
use crate::instance::Instance;
use crate::rng::Pcg64;
use crate::tour::tour_cost;

/// Independent searches the round budget is split over.
const RESTARTS: usize = 4;

/// The data README's "greedy" tour: from the depot always go to the closest
/// unvisited pickup, or unvisited delivery whose pickup is done (ties: lower
/// node index).
pub fn nearest_neighbour(inst: &Instance) -> Vec<usize> {
    let n = inst.n_pairs();
    let mut visited = vec![false; 2 * n + 1];
    let mut tour = Vec::with_capacity(2 * n);
    let mut cur = 0;
    for _ in 0..2 * n {
        let next = (1..=2 * n)
            .filter(|&v| !visited[v] && (v <= n || visited[v - n]))
            .min_by(|&a, &b| inst.dist(cur, a).total_cmp(&inst.dist(cur, b)))
            .expect("a feasible node always remains");
        visited[next] = true;
        tour.push(next);
        cur = next;
    }
    tour
}

/// Cheapest feasible pair insertion: start from the empty route and insert,
/// one pair at a time, the pair (pickup, delivery) whose best feasible
/// insertion (pickup before delivery) adds the least length.
pub fn cheapest_insertion(inst: &Instance) -> Vec<usize> {
    let dist = Dist::new(inst);
    let mut route = vec![0usize];
    insert_pairs(&dist, &mut route, (1..=inst.n_pairs()).collect(), inst.n_pairs());
    route.remove(0);
    route
}

/// Inserts the pickups `left` (and their deliveries) into the closed `route`
/// (`route[0]` is the depot), cheapest pair first.
fn insert_pairs(dist: &Dist, route: &mut Vec<usize>, mut left: Vec<usize>, n: usize) {
    while !left.is_empty() {
        let (k, ins) = left
            .iter()
            .enumerate()
            .map(|(k, &p)| (k, best_pair_insertion(dist, route, p, p + n)))
            .min_by(|a, b| a.1.delta.total_cmp(&b.1.delta))
            .expect("left is not empty");
        let p = left.swap_remove(k);
        ins.apply(route, p, p + n);
    }
}

/// The heuristic solver for any size:
/// 1. cheapest insertion and nearest neighbour, each improved by
///    [`local_search`](super::local_search), the better kept (so never worse
///    than the nearest-neighbour tour: local search only accepts improvements);
/// 2. `iterations` rounds of ruin and recreate: remove a few pairs (a random
///    pair and its nearest pairs, or random pairs), reinsert them (cheapest
///    first, or in random order each at its best place), local search again; a new tour is accepted below a threshold
///    that shrinks linearly to zero. The rounds are split over four searches,
///    the first from the best construction and the others from random-order
///    insertions, and the best tour of all is returned.
///
/// Deterministic: the perturbations draw from a fixed seed.
#[derive(Clone, Debug, Default)]
pub struct HeuristicSolver {
    /// Ruin-and-recreate rounds; `None` scales them with the size
    /// ([`HeuristicSolver::auto_iterations`]).
    pub iterations: Option<usize>,
    pub seed: u64,
}

impl HeuristicSolver {
    /// 20 000 / n rounds, between 100 and 2000: small instances are cheap to
    /// search thoroughly, and pdp500 (n = 250) stays around a second.
    pub fn auto_iterations(n: usize) -> usize {
        (20_000 / n.max(1)).clamp(100, 2000)
    }

    pub fn solve(&self, inst: &Instance) -> Solution {
        let dist = Dist::new(inst);
        let n = inst.n_pairs();
        let a = searched(inst, &dist, &cheapest_insertion(inst));
        let b = searched(inst, &dist, &nearest_neighbour(inst));
        let mut best = if a.cost <= b.cost { a } else { b };
        let iterations = self.iterations.unwrap_or_else(|| Self::auto_iterations(n));
        if n < 2 || iterations == 0 {
            return best;
        }
        let mut rng = Pcg64::seed_entropy(&[self.seed, n as u64]);
        let per_start = iterations.div_ceil(RESTARTS);
        for restart in 0..RESTARTS {
            // The first search starts from the best construction, the others
            // from random-order insertions: independent basins.
            let start = if restart == 0 {
                best.clone()
            } else {
                let mut route = vec![0];
                let order = random_pairs(n, &mut rng, n);
                for p in order {
                    best_pair_insertion(&dist, &route, p, p + n).apply(&mut route, p, p + n);
                }
                route.remove(0);
                searched(inst, &dist, &route)
            };
            let found = ruin_and_recreate(inst, &dist, start, per_start, &mut rng);
            if found.cost < best.cost - 1e-12 {
                best = found;
            }
        }
        best
    }

    /// `tour` improved by local search, then by `rounds` of ruin and recreate
    /// from it (one search, no restarts): never longer than `tour`. The
    /// improvement operator for imitation targets, where the policy proposes
    /// the tour and the search polishes it further than local search alone.
    /// Deterministic for a given `seed`, `tour` and `rounds`.
    pub fn improve(inst: &Instance, tour: &[usize], rounds: usize, seed: u64) -> Solution {
        let dist = Dist::new(inst);
        let n = inst.n_pairs();
        let given = Solution {
            tour: tour.to_vec(),
            cost: tour_cost(inst, tour),
        };
        let start = searched(inst, &dist, tour);
        let start = if start.cost <= given.cost { start } else { given };
        if n < 2 || rounds == 0 {
            return start;
        }
        let mut rng = Pcg64::seed_entropy(&[seed, n as u64, 1]);
        ruin_and_recreate(inst, &dist, start, rounds, &mut rng)
    }
}

/// `tour` after local search, with its cost.
fn searched(inst: &Instance, dist: &Dist, tour: &[usize]) -> Solution {
    let tour = local_search_with(dist, inst.n_pairs(), tour);
    let cost = tour_cost(inst, &tour);
    Solution { tour, cost }
}

/// `rounds` of ruin and recreate from `start`: remove a few pairs (a random
/// pair and its nearest pairs, or random pairs), reinsert them (cheapest
/// first, or in random order each at its best place), local search again; a
/// new tour is accepted below a threshold that shrinks linearly to zero. The
/// best tour seen is returned (`start` if nothing beat it).
fn ruin_and_recreate(inst: &Instance, dist: &Dist, start: Solution, rounds: usize, rng: &mut Pcg64) -> Solution {
    let n = inst.n_pairs();
    let max_ruin = (n / 2).max(3).min(n).min(25);
    let start_threshold = 0.005;
    let mut best = start.clone();
    let mut current = start;
    for it in 0..rounds {
        let k = 1 + (rng.next_u64() % max_ruin as u64) as usize;
        let removed = if rng.next_u64().is_multiple_of(2) {
            nearby_pairs(inst, rng, k)
        } else {
            random_pairs(n, rng, k)
        };
        let mut route = vec![0];
        route.extend(
            current
                .tour
                .iter()
                .copied()
                .filter(|&v| !removed.contains(&(if v > n { v - n } else { v }))),
        );
        if rng.next_u64().is_multiple_of(2) {
            insert_pairs(dist, &mut route, removed, n);
        } else {
            // Random order, each pair at its best place: more diverse than
            // cheapest-first, which tends to rebuild the tour it ruined.
            for p in removed {
                best_pair_insertion(dist, &route, p, p + n).apply(&mut route, p, p + n);
            }
        }
        route.remove(0);
        let cand = searched(inst, dist, &route);
        let threshold = start_threshold * (1.0 - it as f64 / rounds as f64);
        if cand.cost < current.cost * (1.0 + threshold) {
            current = cand;
        }
        if current.cost < best.cost - 1e-12 {
            best = current.clone();
        }
    }
    best
}

/// A random pickup and the `k - 1` pairs closest to it (pickup-to-pickup plus
/// delivery-to-delivery distance): removing neighbours lets them be reordered.
fn nearby_pairs(inst: &Instance, rng: &mut Pcg64, k: usize) -> Vec<usize> {
    let n = inst.n_pairs();
    let seed = 1 + (rng.next_u64() % n as u64) as usize;
    let mut others: Vec<(f64, usize)> = (1..=n)
        .map(|p| (inst.dist(seed, p) + inst.dist(seed + n, p + n), p))
        .collect();
    others.sort_by(|a, b| a.0.total_cmp(&b.0));
    others.into_iter().take(k).map(|(_, p)| p).collect()
}

fn random_pairs(n: usize, rng: &mut Pcg64, k: usize) -> Vec<usize> {
    let mut all: Vec<usize> = (1..=n).collect();
    for i in 0..k.min(n) {
        let j = i + (rng.next_u64() % (n - i) as u64) as usize;
        all.swap(i, j);
    }
    all.truncate(k.min(n));
    all
}
