//! The learner's commands as library functions, so tests and benchmarks call
//! exactly what the `learner` binary runs.

pub mod eval;
pub mod generate;
