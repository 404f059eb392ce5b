//! Helpers shared by the learner's integration tests.
#![allow(dead_code)] // each test crate uses a different part

use std::path::PathBuf;

pub mod attack;
pub mod cli;
pub mod procs;

/// The shared instance sets (`CAADRL_DATA_DIR`, else `../shared/data` beside the repository).
pub fn data_dir() -> PathBuf {
    std::env::var("CAADRL_DATA_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|_| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data"))
}
