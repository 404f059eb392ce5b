//! Helpers shared by the integration tests.
#![allow(dead_code)]

use common::model::{Mixture, PolicyConfig, PomoStart, Variant};
use common::{Distribution, Generator, Instance, ProblemClass};
use std::path::PathBuf;

/// The shared data folder: `$CAADRL_DATA_DIR`, else `shared/data` beside the
/// repository (where the project's machines and CI lay it).
pub fn data_dir() -> PathBuf {
    if let Ok(d) = std::env::var("CAADRL_DATA_DIR") {
        return PathBuf::from(d);
    }
    let d = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data");
    assert!(
        d.join("README.md").exists(),
        "shared data not found at {}: set CAADRL_DATA_DIR to the folder with pdp*-v.jsonl",
        d.display()
    );
    d
}

pub const CLASSES: [(&str, u64); 8] = [
    ("pdp10-cluster", 710010002),
    ("pdp20-cluster", 710020002),
    ("pdp40-cluster", 710040002),
    ("pdp80-cluster", 710080002),
    ("pdp10-uniform", 720010002),
    ("pdp20-uniform", 720020002),
    ("pdp40-uniform", 720040002),
    ("pdp80-uniform", 720080002),
];

/// A shared validation set and its references, line for line.
pub fn shared_set(class: &str) -> (Vec<common::Instance>, Vec<common::data::Reference>) {
    let dir = data_dir();
    let insts = common::data::read_instances(&dir.join(format!("{class}-v.jsonl")))
        .unwrap()
        .strict()
        .unwrap();
    let refs = common::data::read_references(&dir.join(format!("{class}-v.ref.jsonl")))
        .unwrap()
        .strict()
        .unwrap();
    assert_eq!(
        insts.len(),
        refs.len(),
        "{class}: instances and references differ in count"
    );
    (insts, refs)
}

pub fn device() -> burn::tensor::Device {
    common::model::Backend::Flex.device().unwrap()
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

pub fn instances(n: usize, dist: Distribution, seed: u64, count: usize) -> Vec<Instance> {
    Generator::new(ProblemClass::new(n, dist), seed).take(count).collect()
}
