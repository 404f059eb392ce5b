//! Helpers shared by the integration tests: the shared data sets and
//! generated instances (the training crate's tests include this file too).
#![allow(dead_code)]

use problem::{Distribution, Generator, Instance, ProblemClass, tour_cost};
use std::path::PathBuf;

/// The shared data folder: `$CAADRL_DATA_DIR`, else `shared/data` beside the
/// repository (where the project's machines and CI lay it).
pub fn data_dir() -> PathBuf {
    if let Ok(d) = std::env::var("CAADRL_DATA_DIR") {
        return PathBuf::from(d);
    }
    let d = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data");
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
pub fn shared_set(class: &str) -> (Vec<problem::Instance>, Vec<problem::data::Reference>) {
    let dir = data_dir();
    let insts = problem::data::read_instances(&dir.join(format!("{class}-v.jsonl")))
        .unwrap()
        .strict()
        .unwrap();
    let refs = problem::data::read_references(&dir.join(format!("{class}-v.ref.jsonl")))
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

pub fn instances(n: usize, dist: Distribution, seed: u64, count: usize) -> Vec<Instance> {
    Generator::new(ProblemClass::new(n, dist), seed).take(count).collect()
}

/// Minimum over every feasible order, by depth-first enumeration.
pub fn brute_force(inst: &Instance) -> f64 {
    brute_force_each_start(inst).into_iter().fold(f64::INFINITY, f64::min)
}

/// For each pickup `i` (entry `i - 1`), the minimum over the feasible orders
/// that begin at it, by depth-first enumeration.
pub fn brute_force_each_start(inst: &Instance) -> Vec<f64> {
    fn go(inst: &Instance, tour: &mut Vec<usize>, used: &mut [bool], best: &mut [f64]) {
        let n = inst.n_pairs();
        if tour.len() == 2 * n {
            let first = &mut best[tour[0] - 1];
            *first = first.min(tour_cost(inst, tour));
            return;
        }
        for v in 1..=2 * n {
            if !used[v] && (v <= n || used[v - n]) {
                used[v] = true;
                tour.push(v);
                go(inst, tour, used, best);
                tour.pop();
                used[v] = false;
            }
        }
    }
    let mut best = vec![f64::INFINITY; inst.n_pairs()];
    go(inst, &mut Vec::new(), &mut vec![false; inst.n_nodes()], &mut best);
    best
}
