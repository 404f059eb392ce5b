//! `learner eval`: solve every instance of a data set, write one line per
//! instance and summarise cost, gap to the references and time.

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
use policy::Backend;
use policy::rollout::{Decode, rollout, rollouts_per_instance};
use policy::weights::load_policy;
use problem::data::{DataError, Dataset, Reference, SolutionRecord, read_any, read_references, write_jsonl};
use problem::rng::Pcg64;
use problem::solver::{ExactSolver, HeuristicSolver, Solution, nearest_neighbour};
use problem::tour::gap_percent;
use problem::{Instance, check_tour, tour_cost};
use rayon::prelude::*;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Which solver `eval` runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum SolverKind {
    /// Exact dynamic program: optimal, small instances only (n <= 14 pairs at the default memory limit).
    Exact,
    /// Cheapest insertion, local search, ruin and recreate: any size, about 4 s at pdp500.
    Heuristic,
    /// Nearest feasible neighbour: the data README's "greedy" baseline.
    Nearest,
    /// A trained CAADRL policy (--checkpoint DIR), decoded with --decode.
    Model,
}

/// How the model solver decodes.
#[derive(Clone, Debug)]
pub struct ModelOptions {
    pub checkpoint: PathBuf,
    pub decode: Decode,
    /// Also decode the eight symmetric copies of each instance, keep the best.
    pub augment: bool,
    pub seed: u64,
    /// Instances encoded and decoded together; `None` sizes batches so that
    /// copies x rollouts x nodes stays near two million decoding entries.
    pub chunk: Option<usize>,
    pub backend: Backend,
}

#[derive(Clone, Debug)]
pub struct EvalOptions {
    pub data: PathBuf,
    pub solver: SolverKind,
    /// References; `None` looks for `FILE.ref.jsonl` beside `FILE.jsonl`.
    pub refs: Option<PathBuf>,
    pub no_refs: bool,
    pub out: Option<PathBuf>,
    /// Where to draw one SVG per instance (its tour, cost and gap).
    pub plot: Option<PathBuf>,
    pub skip_bad: bool,
    pub dp_memory_mib: u64,
    pub progress: bool,
    /// Required by the model solver.
    pub model: Option<ModelOptions>,
}

/// What `eval` measured.
#[derive(Clone, Debug)]
pub struct EvalSummary {
    pub instances: usize,
    pub skipped_lines: usize,
    pub mean_cost: f64,
    /// Mean gap in percent over the instances that have a reference.
    pub mean_gap_pct: Option<f64>,
    pub with_reference: usize,
    pub mean_time_s: f64,
    pub wall_s: f64,
    pub records: Vec<SolutionRecord>,
}

/// The reference file that conventionally sits beside a data file.
pub fn sibling_refs(data: &Path) -> Option<PathBuf> {
    let name = data.file_name()?.to_str()?;
    let stem = name.strip_suffix(".jsonl")?;
    let p = data.with_file_name(format!("{stem}.ref.jsonl"));
    p.exists().then_some(p)
}

fn report_skipped<T>(what: &str, d: Dataset<T>, skip_bad: bool) -> Result<(Vec<T>, usize)> {
    if d.skipped.is_empty() {
        return Ok((d.items, 0));
    }
    for e in d.skipped.iter().take(10) {
        eprintln!("error: {e}");
    }
    if d.skipped.len() > 10 {
        eprintln!("... and {} more bad lines", d.skipped.len() - 10);
    }
    if !skip_bad {
        bail!(
            "{what}: {} bad lines (listed above), {} good; fix the file or pass --skip-bad to evaluate the good lines only",
            d.skipped.len(),
            d.items.len()
        );
    }
    eprintln!(
        "warning: {what}: read {}, skipped {} bad lines",
        d.items.len(),
        d.skipped.len()
    );
    Ok((d.items, d.skipped.len()))
}

impl SolverKind {
    pub fn name(self) -> &'static str {
        match self {
            SolverKind::Exact => "exact",
            SolverKind::Heuristic => "heuristic",
            SolverKind::Nearest => "nearest",
            SolverKind::Model => "model",
        }
    }
}

pub fn solve(kind: SolverKind, exact: &ExactSolver, inst: &Instance) -> Result<Solution> {
    Ok(match kind {
        SolverKind::Exact => exact.solve(inst).with_context(|| format!("instance {}", inst.name))?,
        SolverKind::Heuristic => HeuristicSolver::default().solve(inst),
        SolverKind::Nearest => {
            let tour = nearest_neighbour(inst);
            let cost = tour_cost(inst, &tour);
            Solution { tour, cost }
        }
        SolverKind::Model => bail!("the model solver decodes batches: use solve_with_model"),
    })
}

pub fn run(opts: &EvalOptions) -> Result<EvalSummary> {
    let data = read_any(&opts.data).map_err(anyhow::Error::from)?;
    let (instances, skipped_lines) = report_skipped(&opts.data.display().to_string(), data, opts.skip_bad)?;
    if instances.is_empty() {
        bail!("{}: no instances to evaluate", opts.data.display());
    }
    let refs = load_refs(opts)?;

    let exact = ExactSolver::with_limit_mib(opts.dp_memory_mib);
    if opts.solver == SolverKind::Exact {
        // Refuse up front rather than after solving the small ones.
        let largest = instances.iter().map(Instance::n_pairs).max().unwrap_or(0);
        exact.check(largest).with_context(|| "exact solver")?;
    }
    let bar = progress_bar(instances.len() as u64, opts.progress);
    let start = Instant::now();
    let solved: Vec<Result<SolutionRecord>> = if opts.solver == SolverKind::Model {
        let m = opts.model.as_ref().context("the model solver needs --checkpoint DIR")?;
        solve_with_model(&instances, m, &bar)?.into_iter().map(Ok).collect()
    } else {
        solve_classical(&instances, opts, &exact, &bar)
    };
    let wall_s = start.elapsed().as_secs_f64();
    bar.finish_and_clear();
    let records = solved.into_iter().collect::<Result<Vec<_>>>()?;
    for (inst, r) in instances.iter().zip(&records) {
        check_tour(inst, &r.tour).with_context(|| format!("solver produced an infeasible tour for {}", inst.name))?;
    }

    if let Some(out) = &opts.out {
        write_jsonl(out, &records).with_context(|| format!("cannot write {}", out.display()))?;
    }
    if let Some(dir) = &opts.plot {
        plot_routes(dir, opts, &instances, &records, &refs)?;
    }
    let count = records.len() as f64;
    let gaps: Vec<f64> = records
        .iter()
        .filter_map(|r| refs.get(&r.name).map(|rf| gap_percent(r.cost, rf.cost)))
        .collect();
    Ok(EvalSummary {
        instances: records.len(),
        skipped_lines,
        mean_cost: records.iter().map(|r| r.cost).sum::<f64>() / count,
        mean_gap_pct: (!gaps.is_empty()).then(|| gaps.iter().sum::<f64>() / gaps.len() as f64),
        with_reference: gaps.len(),
        mean_time_s: records.iter().map(|r| r.time_s).sum::<f64>() / count,
        wall_s,
        records,
    })
}

/// One SVG per instance: `DIR/NAME.svg`, its title the solver, cost and gap.
fn plot_routes(
    dir: &Path,
    opts: &EvalOptions,
    instances: &[Instance],
    records: &[SolutionRecord],
    refs: &HashMap<String, Reference>,
) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let solver = match (&opts.model, opts.solver) {
        (Some(m), SolverKind::Model) => format!("model {}{}", m.decode, if m.augment { " x8" } else { "" }),
        (_, s) => s.name().to_string(),
    };
    for (inst, r) in instances.iter().zip(records) {
        let coords: Vec<(f64, f64)> = inst.coords().iter().map(|c| (c[0] as f64, c[1] as f64)).collect();
        let gap = refs
            .get(&r.name)
            .map(|rf| format!(", gap {:.2} %", gap_percent(r.cost, rf.cost)))
            .unwrap_or_default();
        let title = format!("{} ({solver}): cost {:.4}{gap}", r.name, r.cost);
        // Instance names come from files: keep the file name to safe characters.
        let safe: String = r
            .name
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || "-_.".contains(c) {
                    c
                } else {
                    '_'
                }
            })
            .collect();
        let path = dir.join(format!("{safe}.svg"));
        std::fs::write(&path, crate::plot::route(&title, &coords, &r.tour))
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    eprintln!("wrote {} route images into {}", records.len(), dir.display());
    Ok(())
}

fn load_refs(opts: &EvalOptions) -> Result<HashMap<String, Reference>> {
    if opts.no_refs {
        return Ok(HashMap::new());
    }
    let Some(path) = opts.refs.clone().or_else(|| sibling_refs(&opts.data)) else {
        return Ok(HashMap::new());
    };
    let d = read_references(&path).map_err(|e: DataError| anyhow::anyhow!(e))?;
    let (refs, _) = report_skipped(&path.display().to_string(), d, opts.skip_bad)?;
    if opts.refs.is_none() {
        eprintln!("using references from {}", path.display());
    }
    Ok(refs.into_iter().map(|r| (r.name.clone(), r)).collect())
}

fn progress_bar(len: u64, show: bool) -> ProgressBar {
    if !show {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(len);
    bar.set_style(
        ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:40} {pos}/{len} instances, eta {eta}")
            .expect("valid template"),
    );
    bar
}

impl EvalSummary {
    /// The human-readable summary `eval` prints.
    pub fn render(&self, opts: &EvalOptions) -> String {
        let mut s = format!(
            "data       {} ({} instances{})\nsolver     {}\nmean cost  {:.6}\n",
            opts.data.display(),
            self.instances,
            if self.skipped_lines > 0 {
                format!(", {} bad lines skipped", self.skipped_lines)
            } else {
                String::new()
            },
            opts.solver.name(),
            self.mean_cost
        );
        match self.mean_gap_pct {
            Some(g) => {
                s += &format!(
                    "mean gap   {g:.4} % over {} instances with a reference ({} without)\n",
                    self.with_reference,
                    self.instances - self.with_reference
                )
            }
            None => s += "mean gap   - (no references: pass --refs FILE.ref.jsonl)\n",
        }
        s += &format!(
            "time       {:.6} s per instance (solver), {:.3} s wall for all ({:.6} s per instance)",
            self.mean_time_s,
            self.wall_s,
            self.wall_s / self.instances as f64
        );
        s
    }
}

fn solve_classical(
    instances: &[Instance],
    opts: &EvalOptions,
    exact: &ExactSolver,
    bar: &ProgressBar,
) -> Vec<Result<SolutionRecord>> {
    instances
        .par_iter()
        .map(|inst| {
            let t = Instant::now();
            let sol = solve(opts.solver, exact, inst)?;
            let time_s = t.elapsed().as_secs_f64();
            bar.inc(1);
            Ok(SolutionRecord {
                name: inst.name.clone(),
                cost: sol.cost,
                tour: sol.tour,
                time_s,
            })
        })
        .collect()
}

/// Decodes instances with a checkpoint's policy, `chunk` instances at a time
/// (instances of one size per batch). `time_s` of each instance is its batch's
/// wall time divided by the batch size, as the paper counts time per instance.
pub fn solve_with_model(instances: &[Instance], m: &ModelOptions, bar: &ProgressBar) -> Result<Vec<SolutionRecord>> {
    let device = m.backend.device().map_err(anyhow::Error::msg)?;
    let policy = load_policy(&m.checkpoint, &device)?;
    Ok(solve_with_policy(&policy, instances, m, bar))
}

/// [`solve_with_model`] with a policy in hand (the learner's validation);
/// `m.checkpoint` and `m.backend` are not used.
pub fn solve_with_policy(
    policy: &policy::Policy,
    instances: &[Instance],
    m: &ModelOptions,
    bar: &ProgressBar,
) -> Vec<SolutionRecord> {
    let mut rng = Pcg64::seed(m.seed);
    let copies = if m.augment { 8 } else { 1 };
    let mut out: Vec<Option<SolutionRecord>> = vec![None; instances.len()];
    // Group by size, keeping file order within a group.
    let mut by_size: std::collections::BTreeMap<usize, Vec<usize>> = Default::default();
    for (i, inst) in instances.iter().enumerate() {
        by_size.entry(inst.n_pairs()).or_default().push(i);
    }
    for (&n, idxs) in &by_size {
        let per_step = copies * rollouts_per_instance(n, m.decode) * (2 * n + 1);
        let size = m.chunk.unwrap_or_else(|| (2_000_000 / per_step).clamp(1, 64)).max(1);
        for chunk in idxs.chunks(size) {
            let t = Instant::now();
            let refs: Vec<&Instance> = chunk
                .iter()
                .flat_map(|&i| std::iter::repeat_n(&instances[i], copies))
                .collect();
            let syms: Vec<usize> = (0..refs.len()).map(|k| k % copies).collect();
            let batch = rollout(policy, &refs, &syms, m.decode, &mut rng);
            let per = batch.per_instance * copies;
            let time_s = t.elapsed().as_secs_f64() / chunk.len() as f64;
            for (&i, best) in chunk.iter().zip(batch.best(per)) {
                out[i] = Some(SolutionRecord {
                    name: instances[i].name.clone(),
                    cost: best.cost,
                    tour: best.actions.clone(),
                    time_s,
                });
            }
            bar.inc(chunk.len() as u64);
        }
    }
    out.into_iter().map(|r| r.expect("every instance decoded")).collect()
}
