//! Helpers shared by the integration tests: those of the problem crate's
//! tests (the shared data sets, generated instances) and small networks.
#![allow(dead_code)]

#[path = "../../../problem/tests/support/mod.rs"]
mod data;
pub use data::*;

use policy::{Mixture, PolicyConfig, PomoStart, Variant};

pub fn device() -> burn::tensor::Device {
    policy::Backend::Flex.device().unwrap()
}

/// A small network: the structure of the default, fewer channels.
pub fn small(variant: Variant, mixture: Mixture, start: PomoStart) -> PolicyConfig {
    PolicyConfig {
        d_model: 16,
        n_layers: 2,
        n_heads: 4,
        d_ff: 32,
        variant,
        mixture,
        pomo_start: start,
        ..PolicyConfig::default()
    }
}
