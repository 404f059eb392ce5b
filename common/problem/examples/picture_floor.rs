//! How far the coordinates a policy reads with `learner eval --coords fitted`
//! can carry it: each instance is placed at the points fitted to its costs
//! (`problem::embed`), the heuristic solves that picture (Euclidean lengths
//! of the points), and its tour is priced by the instance's own costs and
//! compared with the reference. A policy that solved its picture perfectly
//! would land there; sampling and picking by the real costs can go below.
//!
//!   cargo run --release -p problem --example picture_floor -- REFS.jsonl FILE_OR_FOLDER...
//!
//! Prints the mean gap over all instances and per size (pairs).

use problem::data::read_references;
use problem::solver::HeuristicSolver;
use problem::{Costs, tour_cost};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage = "usage: picture_floor REFS.jsonl FILE_OR_FOLDER...";
    let [refs, data @ ..] = args.as_slice() else {
        return Err(usage.into());
    };
    if data.is_empty() {
        return Err(format!("{usage} (no instance files given)").into());
    }
    let refs: HashMap<String, f64> = read_references(Path::new(refs))?
        .strict()?
        .into_iter()
        .map(|r| (r.name, r.cost))
        .collect();
    let mut files: Vec<PathBuf> = Vec::new();
    for d in data {
        let p = PathBuf::from(d);
        if p.is_dir() {
            let mut inside: Vec<PathBuf> = std::fs::read_dir(&p)?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|f| f.extension().is_some_and(|x| x == "tsp"))
                .collect();
            inside.sort();
            files.extend(inside);
        } else {
            files.push(p);
        }
    }
    let solver = HeuristicSolver::default();
    let mut by_size: BTreeMap<usize, Vec<f64>> = BTreeMap::new();
    for f in &files {
        for inst in problem::data::read_any(f)?.strict()? {
            let Some(&best) = refs.get(&inst.name) else {
                return Err(format!("{}: no reference named `{}`", f.display(), inst.name).into());
            };
            let picture = inst
                .placed_at(problem::embed::fitted_coords(&inst))
                .with_costs(Costs::Euclidean)?;
            let tour = solver.solve(&picture).tour;
            let gap = 100.0 * (tour_cost(&inst, &tour) - best) / best;
            by_size.entry(inst.n_pairs()).or_default().push(gap);
        }
    }
    let mean = |g: &[f64]| g.iter().sum::<f64>() / g.len().max(1) as f64;
    let all: Vec<f64> = by_size.values().flatten().copied().collect();
    println!(
        "{} instances: mean gap {:.3} % of the picture's best tour, priced by the costs",
        all.len(),
        mean(&all)
    );
    for (n, g) in &by_size {
        println!("{n:>3} pairs: {:.3} % ({} instances)", mean(g), g.len());
    }
    Ok(())
}
