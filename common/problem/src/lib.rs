//! The problem: single-vehicle pickup and delivery (PDTSP) instances, their
//! generators and random streams, tour checking, the unit square's
//! symmetries, the interchange file formats, and the classical solvers (exact
//! dynamic program, insertion + local search heuristic) that give every
//! learned policy's gap its meaning.
//!
//! Nothing here knows of the neural network or of the network between
//! processes: the solvers and their tests build without burn, tonic,
//! iceoryx2 or mcap.
//!
//! Node convention everywhere (that of `shared/data/README.md`): node 0 is the
//! depot, nodes `1..=n` are pickups and node `n + i` is the delivery paired with
//! pickup `i`. A *tour* lists the `2n` customer nodes in visiting order; the
//! route is `depot -> tour[0] -> ... -> tour[2n-1] -> depot`, its legs priced
//! by the instance's [`Costs`] (float Euclidean unless a file says otherwise);
//! on an open [`Route`] the last leg costs nothing.

pub mod data;
pub mod embed;
pub mod generator;
pub mod instance;
pub mod rng;
pub mod solver;
pub mod symmetry;
pub mod tour;

pub use generator::{Distribution, Generator, ProblemClass};
pub use instance::{Costs, Instance, InstanceError, Role, Route};
pub use tour::{TourError, check_tour, tour_cost};
