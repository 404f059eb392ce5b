//! The problem core of the project: single-vehicle pickup and delivery (PDTSP)
//! instances, their generators, tour checking, the interchange file formats,
//! and the classical solvers (exact dynamic program, insertion + local search
//! heuristic) that give every learned policy's gap its meaning.
//!
//! Node convention everywhere (that of `shared/data/README.md`): node 0 is the
//! depot, nodes `1..=n` are pickups and node `n + i` is the delivery paired with
//! pickup `i`. A *tour* lists the `2n` customer nodes in visiting order; the
//! route is `depot -> tour[0] -> ... -> tour[2n-1] -> depot`.

pub mod actor;
pub mod actor_batch;
pub mod allocator;
pub mod data;
pub mod generator;
pub mod instance;
pub mod model;
pub mod rng;
pub mod rollout;
pub mod runlog;
pub mod scene;
pub mod solver;
pub mod tour;
pub mod train;
pub mod transport;
pub mod wire;

pub use generator::{Distribution, Generator, ProblemClass};
pub use instance::{Instance, InstanceError, Role};
pub use tour::{TourError, check_tour, tour_cost};
