//! `learner`: the training server (`learner --port 50051`, actors join it)
//! and the evaluation, data and benchmark commands.

/// mimalloc rather than glibc's malloc: the tensors of tens to hundreds of
/// MB that every step allocates went to mmap and back to the OS, so every
/// step paid page faults, page zeroing and TLB shootdowns (measured: pdp80
/// training 14.0 -> 15.0 instances/s, pdp80 rollouts 58 -> 63); `main` also
/// turns mimalloc's purging off (see `policy::allocator`).
#[global_allocator]
static GLOBAL: policy::allocator::MiMalloc = policy::allocator::MiMalloc;

use anyhow::Result;
use clap::{CommandFactory, FromArgMatches, Parser, Subcommand};
use learner::eval::{EvalOptions, ModelOptions, SolverKind};
use policy::Backend;
use policy::cost_bias::CostBias;
use policy::rollout::Decode;
use problem::ProblemClass;
use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

/// The CAADRL learner for the single-vehicle pickup and delivery problem.
///
/// Without a subcommand it is the training server: actors (`actor --workers 2`
/// on this host over shared memory, or `actor --learner http://HOST:50051`
/// from anywhere over gRPC) stream POMO trajectories, the learner checks each
/// one (sizes, finiteness, feasibility, cost recomputed), trains on batches of
/// --batch-size instances and broadcasts the new weights. `--actors N` starts
/// N local actors itself. Metrics, checkpoints and a summary go to --log-dir;
/// Ctrl-C (or SIGTERM) writes a checkpoint and stops, --resume continues.
/// `--live PORT` serves the run to Foxglove as it trains (docs/live.md).
///
/// Example: learner --actors 2 --problem pdp10-cluster --batch-size 64 --max-steps 100
///
/// Node convention of every file: 0 is the depot, 1..n the pickups, n+i the
/// delivery of pickup i; tours list the 2n customers in visiting order.
#[derive(Parser)]
#[command(version, about, long_about, args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(flatten)]
    serve: learner::config::ServeArgs,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    /// Solve every instance of a data set and report mean cost, gap and time.
    ///
    /// Writes one JSON line per instance to --out:
    /// {"name", "cost", "tour", "time_s"} (and "labels", the tour in the file's
    /// own node labels, for TSPPD library files), and prints one summary.
    Eval {
        /// Instances, in any of these formats (picked by content):
        /// a JSON Lines file of the interchange format (float Euclidean costs,
        /// `"route": "open"` optional); a TSPLIB PDTSP file as LKH-3 reads it
        /// (TYPE : PDTSP, EUC_2D); a TSPPD library file (+i/-i nodes,
        /// PRECEDENCE_SECTION, EDGE_WEIGHT_TYPE EXPLICIT in any TSPLIB layout
        /// or EUC_2D rounded as TSPLIB does; zero costs into -0 make an open
        /// route) or its JSON twin. Several files, or folders of them, are
        /// evaluated together.
        #[arg(long, value_name = "FILE|DIR", num_args = 1.., required = true)]
        data: Vec<PathBuf>,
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
        /// Draw each instance's tour into DIR/NAME.svg: depot, pickups and
        /// deliveries apart, each pair's link faint, the tour with its
        /// direction, the cost and gap in the title.
        #[arg(long, value_name = "DIR")]
        plot: Option<PathBuf>,
        /// Evaluate the good lines of a file that has bad ones, and the good files
        /// of a set that has bad ones (default: refuse).
        #[arg(long)]
        skip_bad: bool,
        /// Memory ceiling of the exact DP; it refuses instances that would need more.
        #[arg(long, default_value_t = 2048, value_name = "MIB")]
        dp_memory_mib: u64,
        /// Worker threads (default: all cores).
        #[arg(long)]
        threads: Option<usize>,
        /// Model solver: the checkpoint directory (holds state.json and model.bpk).
        #[arg(long, value_name = "DIR", required_if_eq("solver", "model"))]
        checkpoint: Option<PathBuf>,
        /// Model solver: `greedy` (multi-start, one rollout per pickup),
        /// `sample:K` (K sampled rollouts per instance), or `sample:K@T` (K
        /// samples at temperature T: T > 1 spreads them, for costs the
        /// coordinates describe only roughly); the best tour is kept.
        #[arg(long, default_value = "greedy", value_name = "greedy|sample:K|sample:K@T")]
        decode: Decode,
        /// Model solver: 8 also decodes the eight symmetric copies of each
        /// instance (x8 augmentation) and keeps the best; 1 decodes as given.
        #[arg(long, default_value_t = 1, value_parser = parse_augment)]
        augment: usize,
        /// Model solver: seed of the sampling RNG.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Model solver: instances decoded together in one batch (default: sized
        /// to the decoding, about two million rollout-node entries per step).
        #[arg(long)]
        chunk: Option<usize>,
        /// Model solver: burn backend (flex, or ndarray / wgpu when built with those features).
        #[arg(long, default_value = "flex")]
        backend: Backend,
        /// Model solver: the coordinates the policy reads. `fitted` places the
        /// nodes where Euclidean distances best match the file's own costs
        /// (classical MDS, refined by stress weighted to the short legs), for
        /// travel-time matrices that the coordinates match
        /// poorly, or files without coordinates; tours are scored by the costs
        /// either way.
        #[arg(long, value_enum, default_value_t = learner::eval::Coords::Given)]
        coords: learner::eval::Coords,
        /// Model solver: at each step, moves the log-probability of the leg
        /// to node j by -BETA x (its cost - the distance between the points
        /// the policy reads) / the points' scale, then renormalises: a leg
        /// dearer than it looks is taken less often, a cheaper one more. Only
        /// the later half of each instance's rollouts is biased; the earlier
        /// half samples the policy as trained, and the best of all is kept.
        /// For travel-time files (with --coords fitted or given); 0 (the
        /// default) is the policy as trained, and costs that are the points'
        /// Euclidean lengths are unchanged by any BETA. The values chosen for
        /// the TSPPD library: docs/evaluation.md.
        #[arg(long, default_value = "0", value_name = "BETA", value_parser = parse_cost_bias, allow_negative_numbers = true)]
        cost_bias: CostBias,
    },
    /// Measure one speed figure with the default model; prints one JSON line.
    ///
    /// The same fields as shared/reference/pomo_reference.py prints for the
    /// same arguments, so the two can be run side by side.
    Bench(learner::bench::BenchOptions),
    /// Train a policy in one process (rollouts and learner steps in turn).
    ///
    /// The reference loop of the actor-learner system; handy for small runs.
    /// Writes a checkpoint to --out every --checkpoint-every steps and at the
    /// end; --resume continues from the checkpoint in --out.
    Train(learner::local_train::LocalTrain),
    /// Read a run's MCAP log: the run at a glance, CSV, SVG figures (curves
    /// and routes), or a retraining that reproduces its losses from the
    /// logged episodes.
    ///
    /// A log cut short (the learner was killed) is read up to its last
    /// complete chunk, and the summary says so.
    Replay(learner::replay::ReplayOptions),
    /// Several runs side by side (an ablation, two seeds): a Markdown table
    /// of where each ended, and with --plot their curves in one figure each.
    ///
    ///   learner compare full=runs/a/run.mcap no-gate=runs/b/run.mcap,runs/b/run-from-step-500.mcap --plot out/
    Compare(learner::compare::CompareOptions),
    /// Run a list of evaluation cases and write the paper-style table.
    ///
    /// Each case (a solver or a checkpoint, a dataset, a decoding) runs as
    /// `learner eval` would; the table (objective, gap %, time per instance,
    /// and the machine) goes to OUT/results.md and OUT/results.csv, each
    /// case's solution lines to OUT/results-lines/. See docs/report.toml.
    Report(learner::report::ReportOptions),
    /// Write an inference-only copy of a checkpoint: the policy (f16 unless
    /// --f32) and state.json, without the optimiser, for shipping. `learner
    /// eval --checkpoint OUT` reads it; training cannot resume from it.
    Export {
        /// The checkpoint directory (LOG_DIR/checkpoint).
        #[arg(long, value_name = "DIR")]
        checkpoint: PathBuf,
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        /// Keep the weights in f32 (twice the bytes).
        #[arg(long)]
        f32: bool,
    },
    /// Write instances drawn by the seeded generators of shared/data/README.md.
    ///
    /// The stream is NumPy's default_rng(seed), so the public files are
    /// reproduced exactly, e.g. --problem pdp20-cluster --seed 710020002
    /// --count 100 --prefix pdp20-cluster-v.
    Generate {
        /// Class and distribution: pdpM-cluster, pdpM-uniform or pdpM-local (M = 2n customers), -open for open routes.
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
    policy::allocator::keep_freed_memory();
    policy::default_device_on_cpu();
    // The server flags' --help defaults come from the configuration's.
    let matches = learner::help::with_defaults(Cli::command()).get_matches();
    let cli = Cli::from_arg_matches(&matches).unwrap_or_else(|e| e.exit());
    let Some(command) = cli.command else {
        return serve(&cli.serve);
    };
    match command {
        Command::Eval {
            data,
            solver,
            refs,
            no_refs,
            out,
            plot,
            skip_bad,
            dp_memory_mib,
            threads,
            checkpoint,
            decode,
            augment,
            seed,
            chunk,
            backend,
            coords,
            cost_bias,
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
                plot,
                skip_bad,
                dp_memory_mib,
                progress: std::io::stderr().is_terminal(),
                model: checkpoint.map(|checkpoint| ModelOptions {
                    checkpoint,
                    decode,
                    augment: augment == 8,
                    seed,
                    chunk,
                    backend,
                    coords,
                    cost_bias,
                }),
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
        Command::Bench(o) => {
            let r = learner::bench::run(&o)?;
            println!("{}", serde_json::to_string(&r)?);
        }
        Command::Train(t) => learner::local_train::run(&t)?,
        Command::Replay(o) => learner::replay::run(&o)?,
        Command::Compare(o) => print!("{}", learner::compare::run(&o)?),
        Command::Report(o) => {
            learner::report::run(&o)?;
        }
        Command::Export { checkpoint, out, f32 } => {
            let device = policy::Backend::Flex.device().map_err(anyhow::Error::msg)?;
            training::export_policy(&checkpoint, &out, !f32, &device)?;
            let bytes = std::fs::metadata(out.join("model.bpk"))?.len();
            println!(
                "wrote {} ({:.1} MB of {} weights)",
                out.display(),
                bytes as f64 / 1e6,
                if f32 { "f32" } else { "f16" }
            );
        }
    }
    Ok(())
}

/// The training server, stopped (with a checkpoint) by SIGINT or SIGTERM; a
/// second Ctrl-C exits at once.
fn serve(args: &learner::config::ServeArgs) -> Result<()> {
    let cfg = args.resolve()?;
    if args.print_config {
        print!("{}", toml::to_string(&cfg)?);
        return Ok(());
    }
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register_conditional_shutdown(sig, 130, stop.clone())?;
        signal_hook::flag::register(sig, stop.clone())?;
    }
    let s = learner::server::serve(&cfg, stop)?;
    let rejected: u64 = s.rejected.values().sum();
    eprintln!(
        "learner: {} steps ({:.3} steps/s, {:.1} instances/s trained, {:.0} rollouts/s received); \
         trajectories received {}, trained {}, stale {}, rejected {rejected}, dropped at shutdown {}",
        s.steps,
        s.steps_per_s,
        s.instances_per_s,
        s.rollouts_received_per_s,
        s.received,
        s.trained,
        s.dropped_stale,
        s.dropped_at_shutdown
    );
    Ok(())
}

fn parse_cost_bias(s: &str) -> Result<CostBias, String> {
    s.parse::<f32>()
        .ok()
        .and_then(CostBias::new)
        .ok_or_else(|| format!("`{s}`: --cost-bias takes a number >= 0 (0: no bias; docs/evaluation.md has the values chosen for travel-time files)"))
}

fn parse_augment(s: &str) -> Result<usize, String> {
    match s {
        "1" => Ok(1),
        "8" => Ok(8),
        _ => Err(format!(
            "`{s}`: --augment takes 1 (none) or 8 (the eight symmetries of the unit square)"
        )),
    }
}
