//! Construction heuristics and the combined heuristic solver.

use super::local_search::{local_search_with, best_pair_insertion};
use super::{Dist, Solution};
use crate::instance::Instance;
use crate::tour::tour_cost;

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
    cheapest_insertion_with(&dist, inst.n_pairs())
}

pub(crate) fn cheapest_insertion_with(dist: &Dist, n: usize) -> Vec<usize> {
    let mut route = vec![0usize];
    let mut left: Vec<usize> = (1..=n).collect();
    while !left.is_empty() {
        let (k, ins) = left
            .iter()
            .enumerate()
            .map(|(k, &p)| (k, best_pair_insertion(dist, &route, p, p + n)))
            .min_by(|a, b| a.1.delta.total_cmp(&b.1.delta))
            .expect("left is not empty");
        let p = left.swap_remove(k);
        ins.apply(&mut route, p, p + n);
    }
    route.remove(0);
    route
}

/// Cheapest insertion and nearest neighbour, each improved by
/// [`local_search`](super::local_search), the better kept: never worse than
/// the nearest-neighbour tour by construction, since local search only
/// accepts improving moves.
#[derive(Clone, Debug, Default)]
pub struct HeuristicSolver;

impl HeuristicSolver {
    pub fn solve(&self, inst: &Instance) -> Solution {
        let dist = Dist::new(inst);
        let n = inst.n_pairs();
        let starts = [cheapest_insertion_with(&dist, n), nearest_neighbour(inst)];
        starts
            .into_iter()
            .map(|t| {
                let tour = local_search_with(&dist, n, &t);
                let cost = tour_cost(inst, &tour);
                Solution { tour, cost }
            })
            .min_by(|a, b| a.cost.total_cmp(&b.cost))
            .expect("two starts")
    }
}
