//! `learner`: evaluation and data commands today; the training server
//! (`learner --port 50051`) arrives with the actor-learner issue.

use anyhow::Result;
use clap::{Parser, Subcommand};
use common::ProblemClass;
use learner::eval::{EvalOptions, SolverKind};
use std::io::IsTerminal;
use std::path::PathBuf;

/// The CAADRL learner for the single-vehicle pickup and delivery problem.
///
/// Node convention of every file: 0 is the depot, 1..n the pickups, n+i the
/// delivery of pickup i; tours list the 2n customers in visiting order.
#[derive(Parser)]
#[command(version, about, long_about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Solve every instance of a data set and report mean cost, gap and time.
    ///
    /// Writes one JSON line per instance to --out:
    /// {"name", "cost", "tour", "time_s"}, and prints a summary.
    Eval {
        /// Instances: a JSON Lines file of the interchange format, or a TSPLIB
        /// PDTSP file (TYPE : PDTSP, EUC_2D) as LKH-3 reads them.
        #[arg(long, value_name = "FILE")]
        data: PathBuf,
        /// Which solver to run.
        #[arg(long, value_enum, default_value_t = SolverKind::Heuristic)]
        solver: SolverKind,
        /// Reference costs for the gap (a .ref.jsonl file, matched by instance name).
        /// Default: FILE.ref.jsonl beside FILE.jsonl when it exists.
        #[arg(long, value_name = "FILE.ref.jsonl")]
        refs: Option<PathBuf>,
        /// Do not look for references beside the data file.
        #[arg(long, conflicts_with = "refs")]
        no_refs: bool,
        /// Where to write one solution line per instance.
        #[arg(long, value_name = "OUT.jsonl")]
        out: Option<PathBuf>,
        /// Evaluate the good lines of a file that has bad ones (default: refuse the file).
        #[arg(long)]
        skip_bad: bool,
        /// Memory ceiling of the exact DP; it refuses instances that would need more.
        #[arg(long, default_value_t = 2048, value_name = "MIB")]
        dp_memory_mib: u64,
        /// Worker threads (default: all cores).
        #[arg(long)]
        threads: Option<usize>,
    },
    /// Write instances drawn by the seeded generators of shared/data/README.md.
    ///
    /// The stream is NumPy's default_rng(seed), so the public files are
    /// reproduced exactly, e.g. --problem pdp20-cluster --seed 710020002
    /// --count 100 --prefix pdp20-cluster-v.
    Generate {
        /// Class and distribution: pdpM-cluster or pdpM-uniform (M = 2n customers).
        #[arg(long, value_name = "CLASS")]
        problem: ProblemClass,
        #[arg(long)]
        seed: u64,
        #[arg(long, default_value_t = 100)]
        count: usize,
        /// Instance names are PREFIX-0000, PREFIX-0001, ... (default: CLASS-SEED).
        #[arg(long)]
        prefix: Option<String>,
        #[arg(long, value_name = "OUT.jsonl")]
        out: PathBuf,
    },
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Eval {
            data,
            solver,
            refs,
            no_refs,
            out,
            skip_bad,
            dp_memory_mib,
            threads,
        } => {
            if let Some(t) = threads {
                rayon::ThreadPoolBuilder::new().num_threads(t.max(1)).build_global()?;
            }
            let opts = EvalOptions {
                data,
                solver,
                refs,
                no_refs,
                out,
                skip_bad,
                dp_memory_mib,
                progress: std::io::stderr().is_terminal(),
            };
            let summary = learner::eval::run(&opts)?;
            println!("{}", summary.render(&opts));
        }
        Command::Generate {
            problem,
            seed,
            count,
            prefix,
            out,
        } => learner::generate::run(problem, seed, count, prefix.as_deref(), &out)?,
    }
    Ok(())
}
