//! Core benchmarks: `cargo bench -p problem --bench solvers`.
//!
//! Prints, per shared class, the heuristic's mean gap to the references and
//! its time per instance; the exact DP's time at n = 10 pairs; the heuristic on
//! generated pdp500 instances; and generator throughput. Wall-clock figures on
//! a shared machine are noisy: compare runs made side by side.

use problem::data::{read_instances, read_references};
use problem::solver::{ExactSolver, HeuristicSolver, nearest_neighbour};
use problem::{Distribution, Generator, ProblemClass, tour_cost};
use std::path::PathBuf;
use std::time::Instant;

fn data_dir() -> PathBuf {
    std::env::var("CAADRL_DATA_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|_| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data"))
}

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let heuristic = HeuristicSolver::default();
    println!("## heuristic (insertion + local search + 20000/n ruin-and-recreate rounds, 100..2000), one thread");
    println!("| class | instances | mean gap % | worst gap % | s per instance |");
    println!("|---|---|---|---|---|");
    for n in [10, 20, 40, 80] {
        for dist in Distribution::ALL {
            let class = format!("pdp{n}-{dist}");
            let dir = data_dir();
            let Ok(insts) = read_instances(&dir.join(format!("{class}-v.jsonl"))) else {
                println!("| {class} | missing: set CAADRL_DATA_DIR | | | |");
                continue;
            };
            let insts = insts.items;
            let refs = read_references(&dir.join(format!("{class}-v.ref.jsonl")))
                .unwrap()
                .items;
            let take = if quick { 10 } else { insts.len() };
            let t = Instant::now();
            let gaps: Vec<f64> = insts
                .iter()
                .zip(&refs)
                .take(take)
                .map(|(i, r)| 100.0 * (heuristic.solve(i).cost - r.cost) / r.cost)
                .collect();
            let per = t.elapsed().as_secs_f64() / take as f64;
            let mean = gaps.iter().sum::<f64>() / gaps.len() as f64;
            let worst = gaps.iter().cloned().fold(f64::MIN, f64::max);
            println!("| {class} | {take} | {mean:.3} | {worst:.3} | {per:.4} |");
        }
    }

    println!("\n## heuristic on generated pdp500 (250 pairs), no reference: cost against nearest neighbour");
    println!("| class | instances | mean cost | mean NN cost | improvement % | s per instance |");
    println!("|---|---|---|---|---|---|");
    for dist in Distribution::ALL {
        let insts: Vec<_> = Generator::new(ProblemClass::new(250, dist), 5)
            .take(if quick { 1 } else { 5 })
            .collect();
        let t = Instant::now();
        let costs: Vec<f64> = insts.iter().map(|i| heuristic.solve(i).cost).collect();
        let per = t.elapsed().as_secs_f64() / insts.len() as f64;
        let nn: Vec<f64> = insts.iter().map(|i| tour_cost(i, &nearest_neighbour(i))).collect();
        let (c, b) = (mean(&costs), mean(&nn));
        println!(
            "| pdp500-{dist} | {} | {c:.4} | {b:.4} | {:.2} | {per:.3} |",
            insts.len(),
            100.0 * (b - c) / b
        );
    }

    println!("\n## exact DP");
    for n in [10, 12] {
        let insts: Vec<_> = Generator::new(ProblemClass::new(n, Distribution::Uniform), 11)
            .take(if n == 10 { 20 } else { 2 })
            .collect();
        let dp = ExactSolver::default();
        let t = Instant::now();
        for i in &insts {
            dp.solve(i).unwrap();
        }
        println!(
            "n = {n} pairs: {:.4} s per instance ({} instances)",
            t.elapsed().as_secs_f64() / insts.len() as f64,
            insts.len()
        );
    }

    println!("\n## generator throughput");
    for (n, dist) in [
        (10, Distribution::Cluster),
        (10, Distribution::Uniform),
        (40, Distribution::Cluster),
    ] {
        let count = 200_000 / n;
        let t = Instant::now();
        let total: usize = Generator::new(ProblemClass::new(n, dist), 1)
            .take(count)
            .map(|i| i.n_nodes())
            .sum();
        let s = t.elapsed().as_secs_f64();
        println!(
            "pdp{}-{dist}: {:.0} instances/s ({total} nodes)",
            2 * n,
            count as f64 / s
        );
    }
}

fn mean(x: &[f64]) -> f64 {
    x.iter().sum::<f64>() / x.len() as f64
}
