//! The learner's commands as library functions, so tests and benchmarks call
//! exactly what the `learner` binary runs.

pub mod bench;
pub mod compare;
pub mod config;
pub mod eval;
pub mod generate;
pub mod help;
pub mod local_train;
pub mod optim_args;
pub mod plot;
pub mod replay;
pub mod report;
pub mod server;
pub mod supervisor;
