//! `learner eval`: solve every instance of a data set, write one line per
//! instance and summarise cost, gap to the references and time.

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
use policy::Backend;
use policy::cost_bias::CostBias;
use policy::rollout::{Decode, rollout_biased, rollouts_per_instance};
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
    /// Exact dynamic program: optimal, small instances only (n <= 15 pairs at the default memory limit).
    Exact,
    /// Cheapest insertion, local search, ruin and recreate: any size, about 4 s at pdp500.
    Heuristic,
    /// Nearest feasible neighbour: the data README's "greedy" baseline.
    Nearest,
    /// A trained CAADRL policy (--checkpoint DIR), decoded with --decode.
    Model,
}

/// Where the policy reads its coordinates from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum Coords {
    /// The file's coordinates (scaled into the unit square).
    #[default]
    Given,
    /// Points fitted to the instance's own costs (classical MDS of its travel
    /// times, then refined by weighted stress so the short legs fit best):
    /// for files whose costs are not the coordinates' distances, or that have
    /// no coordinates (a TSPPD JSON twin).
    Fitted,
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
    pub coords: Coords,
    /// Each step's log-probabilities moved by how much dearer each leg is
    /// than its points show (`policy::cost_bias`); none by default.
    pub cost_bias: CostBias,
}

#[derive(Clone, Debug)]
pub struct EvalOptions {
    /// Data files, or folders of them (one instance per file, as the TSPPD
    /// library ships them); all are evaluated and summarised together.
    pub data: Vec<PathBuf>,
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
    /// Mean reference cost over the instances that have one.
    pub mean_reference: Option<f64>,
    pub mean_time_s: f64,
    pub wall_s: f64,
    pub records: Vec<SolutionRecord>,
}

impl EvalOptions {
    /// The data as a summary names it: the path, or how many were given.
    pub fn data_label(&self) -> String {
        match self.data.as_slice() {
            [one] => one.display().to_string(),
            many => format!("{} and {} more", many[0].display(), many.len() - 1),
        }
    }
}

/// The extensions a folder's instance files have; `.ref.jsonl` files beside
/// them are references, not instances.
const DATA_EXTENSIONS: [&str; 5] = ["jsonl", "json", "tsp", "pdtsp", "txt"];

/// Expands folders into their instance files (sorted by name); files stay as given.
pub fn data_files(paths: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    for p in paths {
        if !p.is_dir() {
            files.push(p.clone());
            continue;
        }
        let mut inside: Vec<PathBuf> = std::fs::read_dir(p)
            .with_context(|| format!("cannot list {}", p.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|f| {
                let name = f.file_name().and_then(|n| n.to_str()).unwrap_or("");
                f.is_file()
                    && !name.ends_with(".ref.jsonl")
                    && f.extension()
                        .and_then(|e| e.to_str())
                        .is_some_and(|e| DATA_EXTENSIONS.contains(&e))
            })
            .collect();
        if inside.is_empty() {
            bail!(
                "{}: no instance files in this folder (looked for .{})",
                p.display(),
                DATA_EXTENSIONS.join(", .")
            );
        }
        inside.sort();
        files.append(&mut inside);
    }
    Ok(files)
}

/// Reads every file; a file that does not read refuses the set unless
/// `skip_bad`, which skips it (and a JSON Lines file's bad lines) with a warning.
fn read_data(files: &[PathBuf], skip_bad: bool) -> Result<(Vec<Instance>, usize)> {
    let mut instances = Vec::new();
    let mut skipped = 0;
    for f in files {
        match read_any(f) {
            Ok(d) => {
                let (mut items, bad) = report_skipped(&f.display().to_string(), d, skip_bad)?;
                instances.append(&mut items);
                skipped += bad;
            }
            Err(e) if skip_bad && files.len() > 1 => {
                eprintln!("warning: skipped {e}");
                skipped += 1;
            }
            Err(e) if files.len() > 1 => {
                bail!(
                    "{e}
(fix the file, or pass --skip-bad to evaluate the other files)"
                )
            }
            Err(e) => return Err(e.into()),
        }
    }
    Ok((instances, skipped))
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
    let files = data_files(&opts.data)?;
    let (mut instances, skipped_lines) = read_data(&files, opts.skip_bad)?;
    if instances.is_empty() {
        bail!("{}: no instances to evaluate", opts.data_label());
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
        if m.coords == Coords::Fitted {
            let placed: Vec<Instance> = instances
                .iter()
                .map(|i| i.placed_at(problem::embed::fitted_coords(i)))
                .collect();
            instances = placed;
        }
        if let Some(i) = instances.iter().find(|i| !i.has_coords()) {
            bail!(
                "instance {} has travel costs but no coordinates (a TSPPD JSON twin?): the policy reads \
                 coordinates, so give it the .tsp form, or --coords fitted (points fitted to its costs), \
                 or use --solver exact or heuristic",
                i.name
            );
        }
        solve_with_model(&instances, m, &bar)?.into_iter().map(Ok).collect()
    } else {
        solve_classical(&instances, opts, &exact, &bar)
    };
    let wall_s = start.elapsed().as_secs_f64();
    bar.finish_and_clear();
    let mut records = solved.into_iter().collect::<Result<Vec<_>>>()?;
    for (inst, r) in instances.iter().zip(&mut records) {
        check_tour(inst, &r.tour).with_context(|| format!("solver produced an infeasible tour for {}", inst.name))?;
        r.labels = inst.labels().map(|l| r.tour.iter().map(|&v| l[v].clone()).collect());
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
        mean_reference: (!gaps.is_empty()).then(|| {
            records
                .iter()
                .filter_map(|r| refs.get(&r.name).map(|rf| rf.cost))
                .sum::<f64>()
                / gaps.len() as f64
        }),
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
        (Some(m), SolverKind::Model) => format!(
            "model {}{}{}",
            m.decode,
            if m.augment { " x8" } else { "" },
            match m.cost_bias.get() {
                0.0 => String::new(),
                beta => format!(" cost bias {beta}"),
            }
        ),
        (_, s) => s.name().to_string(),
    };
    for (inst, r) in instances.iter().zip(records) {
        if !inst.has_coords() {
            eprintln!("warning: {} has no coordinates to draw; no image", inst.name);
            continue;
        }
        // Into the unit square as the policy sees them (files use any scale).
        let coords: Vec<(f64, f64)> = policy::features::model_coords(inst)
            .iter()
            .map(|c| (c[0] as f64, c[1] as f64))
            .collect();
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
        let style = crate::plot::RouteStyle {
            open: inst.route() == problem::Route::Open,
            labels: inst.labels(),
        };
        std::fs::write(&path, crate::plot::route(&title, &coords, &r.tour, style))
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    eprintln!("wrote {} route images into {}", records.len(), dir.display());
    Ok(())
}

fn load_refs(opts: &EvalOptions) -> Result<HashMap<String, Reference>> {
    if opts.no_refs {
        return Ok(HashMap::new());
    }
    let beside = match opts.data.as_slice() {
        [one] => sibling_refs(one),
        _ => None,
    };
    let Some(path) = opts.refs.clone().or(beside) else {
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
            opts.data_label(),
            self.instances,
            if self.skipped_lines > 0 {
                let one_file = matches!(opts.data.as_slice(), [f] if !f.is_dir());
                let what = if one_file { "bad lines" } else { "bad lines or files" };
                format!(", {} {what} skipped", self.skipped_lines)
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
                labels: None,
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
            let batch = rollout_biased(policy, &refs, &syms, m.decode, m.cost_bias, &mut rng);
            let per = batch.per_instance * copies;
            let time_s = t.elapsed().as_secs_f64() / chunk.len() as f64;
            for (&i, best) in chunk.iter().zip(batch.best(per)) {
                out[i] = Some(SolutionRecord {
                    name: instances[i].name.clone(),
                    cost: best.cost,
                    tour: best.actions.clone(),
                    time_s,
                    labels: None,
                });
            }
            bar.inc(chunk.len() as u64);
        }
    }
    out.into_iter().map(|r| r.expect("every instance decoded")).collect()
}
