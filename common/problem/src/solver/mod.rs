//! Classical solvers: they give every learned policy's gap its meaning.
//!
//! * [`exact`]: dynamic programming over (last node, pair states), optimal for
//!   small instances (n <= 15 pairs at the default memory limit).
//! * [`nearest_neighbour`]: the data README's "greedy" construction.
//! * [`heuristic`]: cheapest feasible pair insertion, then precedence-preserving
//!   local search until no move improves; any size.
//! * [`make_target`]: a rollout improved by them, for self-imitation.

mod exact;
mod heuristic;
mod local_search;
mod target;

pub use exact::{ExactError, ExactSolver, dp_memory_bytes};
pub use heuristic::{HeuristicSolver, cheapest_insertion, nearest_neighbour};
pub use local_search::local_search;
pub use target::{TargetMaker, batch_targets, make_target};

/// A feasible tour (depot excluded) and its route's cost.
#[derive(Clone, Debug, PartialEq)]
pub struct Solution {
    pub tour: Vec<usize>,
    pub cost: f64,
}

/// A dense cost matrix, indexed by node: `get(a, b)` prices the leg a -> b.
#[derive(Clone, Debug)]
pub(crate) struct Dist {
    m: usize,
    d: Vec<f64>,
    /// Every leg costs the same both ways (see [`crate::Instance::is_symmetric`]).
    pub(crate) symmetric: bool,
}

impl Dist {
    pub(crate) fn new(inst: &crate::Instance) -> Self {
        Dist {
            m: inst.n_nodes(),
            d: inst.distance_matrix(),
            symmetric: inst.is_symmetric(),
        }
    }

    #[inline]
    pub(crate) fn get(&self, a: usize, b: usize) -> f64 {
        self.d[a * self.m + b]
    }
}
