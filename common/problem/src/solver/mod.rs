//! Classical solvers: they give every learned policy's gap its meaning.
//!
//! * [`exact`]: dynamic programming over (last node, pair states), optimal for
//!   small instances (n <= 12 pairs by default memory limits).
//! * [`nearest_neighbour`]: the data README's "greedy" construction.
//! * [`heuristic`]: cheapest feasible pair insertion, then precedence-preserving
//!   local search until no move improves; any size.

mod exact;
mod heuristic;
mod local_search;

pub use exact::{ExactError, ExactSolver, dp_memory_bytes};
pub use heuristic::{HeuristicSolver, cheapest_insertion, nearest_neighbour};
pub use local_search::local_search;

/// A feasible tour (depot excluded) and its closed-route cost.
#[derive(Clone, Debug, PartialEq)]
pub struct Solution {
    pub tour: Vec<usize>,
    pub cost: f64,
}

/// A dense distance matrix, indexed by node.
#[derive(Clone, Debug)]
pub(crate) struct Dist {
    m: usize,
    d: Vec<f64>,
}

impl Dist {
    pub(crate) fn new(inst: &crate::Instance) -> Self {
        Dist {
            m: inst.n_nodes(),
            d: inst.distance_matrix(),
        }
    }

    #[inline]
    pub(crate) fn get(&self, a: usize, b: usize) -> f64 {
        self.d[a * self.m + b]
    }
}
