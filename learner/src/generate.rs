//! `learner generate`: instance files from the seeded generators.

use anyhow::{Context, Result};
use problem::data::write_instances;
use problem::{Generator, Instance, ProblemClass};
use std::path::Path;

/// Draws `count` instances of `class` from `numpy.random.default_rng(seed)`'s
/// stream, named `{prefix}-{k:04}`.
pub fn generate(class: ProblemClass, seed: u64, count: usize, prefix: Option<&str>) -> Vec<Instance> {
    let mut g = Generator::new(class, seed);
    if let Some(p) = prefix {
        g = g.prefix(p);
    }
    g.take(count).collect()
}

pub fn run(class: ProblemClass, seed: u64, count: usize, prefix: Option<&str>, out: &Path) -> Result<()> {
    let instances = generate(class, seed, count, prefix);
    write_instances(out, &instances).with_context(|| format!("cannot write {}", out.display()))?;
    eprintln!("wrote {count} {class} instances (seed {seed}) to {}", out.display());
    Ok(())
}
