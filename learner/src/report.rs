//! `learner report CASES.toml`: runs a list of (solver or checkpoint,
//! dataset, decoding) cases through `learner eval` and writes the paper-style
//! table (objective, gap %, time per instance) as Markdown and CSV, with the
//! machine that measured it, and below it the same rows in the paper's layout
//! (a class per row, the decodings side by side, the published figure
//! beside ours). Each case's per-instance solution lines are kept beside the
//! table, so every row can be recomputed from them.

use crate::eval::{EvalOptions, EvalSummary, ModelOptions, SolverKind};
use anyhow::{Context, Result, bail};
use clap::ValueEnum;
use policy::Backend;
use policy::rollout::Decode;
use serde::Deserialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

#[derive(Clone, Debug, clap::Args)]
pub struct ReportOptions {
    /// The cases, a TOML file: `title = "..."` and one `[[case]]` table per
    /// row with `data`, `solver` (exact | heuristic | nearest | model) and,
    /// for the model, `checkpoint`, `decode` (greedy | sample:K) and
    /// `augment` (1 | 8); `label` names the row (default: the solver's or
    /// the checkpoint's name).
    #[arg(value_name = "CASES.toml")]
    pub cases: PathBuf,
    /// Where results.md, results.csv and results-lines/ go.
    #[arg(long, default_value = "docs", value_name = "DIR")]
    pub out: PathBuf,
    /// Run only the cases whose label contains this text (the table then holds only those).
    #[arg(long, value_name = "TEXT")]
    pub only: Option<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CaseFile {
    #[serde(default)]
    title: Option<String>,
    case: Vec<Case>,
    /// Published mean costs, for the table in the paper's layout.
    #[serde(default)]
    paper: Vec<Published>,
}

/// A mean cost the paper published for one class's set.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Published {
    /// The dataset's file stem, as the rows name it (`pdp40-cluster-v`).
    pub dataset: String,
    pub cost: f64,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Case {
    label: Option<String>,
    data: PathBuf,
    solver: String,
    checkpoint: Option<PathBuf>,
    decode: Option<String>,
    #[serde(default = "one")]
    augment: usize,
    #[serde(default)]
    seed: u64,
}

fn one() -> usize {
    1
}

/// One row of the table.
#[derive(Clone, Debug, PartialEq)]
pub struct Row {
    pub label: String,
    pub dataset: String,
    pub decoding: String,
    pub instances: usize,
    pub mean_cost: f64,
    pub mean_gap_pct: Option<f64>,
    /// Mean reference cost of the instances with one.
    pub mean_reference: Option<f64>,
    pub seconds_per_instance: f64,
    /// The case's solution lines (relative to the output dir).
    pub lines: String,
}

fn stem(p: &Path) -> String {
    p.file_name()
        .map(|f| f.to_string_lossy().trim_end_matches(".jsonl").to_string())
        .unwrap_or_default()
}

impl Case {
    /// The eval options of case `k` (1-based, for messages), solutions to `lines`.
    fn options(&self, k: usize, lines: PathBuf) -> Result<(String, String, EvalOptions)> {
        let what = format!("case {k} ({})", self.data.display());
        let solver = SolverKind::from_str(&self.solver, true).map_err(|_| {
            anyhow::anyhow!(
                "{what}: solver `{}`: expected exact, heuristic, nearest or model",
                self.solver
            )
        })?;
        let model = match solver {
            SolverKind::Model => {
                let checkpoint = self
                    .checkpoint
                    .clone()
                    .with_context(|| format!("{what}: the model solver needs `checkpoint`"))?;
                let decode: Decode = self
                    .decode
                    .as_deref()
                    .unwrap_or("greedy")
                    .parse()
                    .map_err(|e| anyhow::anyhow!("{what}: decode: {e}"))?;
                if self.augment != 1 && self.augment != 8 {
                    bail!("{what}: augment {}: expected 1 or 8", self.augment);
                }
                Some(ModelOptions {
                    checkpoint,
                    decode,
                    augment: self.augment == 8,
                    seed: self.seed,
                    chunk: None,
                    backend: Backend::Flex,
                    coords: Default::default(),
                    cost_bias: policy::cost_bias::CostBias::NONE,
                })
            }
            _ => {
                if self.checkpoint.is_some() || self.decode.is_some() {
                    bail!("{what}: `checkpoint` and `decode` belong to the model solver");
                }
                None
            }
        };
        let decoding = match &model {
            Some(m) => format!("{}{}", m.decode, if m.augment { " x8" } else { "" }),
            None => "-".into(),
        };
        let label = self.label.clone().unwrap_or_else(|| match &self.checkpoint {
            Some(c) => format!("CAADRL {}", stem(c)),
            None => solver.name().to_string(),
        });
        let opts = EvalOptions {
            data: vec![self.data.clone()],
            solver,
            refs: None,
            no_refs: false,
            out: Some(lines),
            plot: None,
            skip_bad: false,
            dp_memory_mib: 2048,
            progress: std::io::IsTerminal::is_terminal(&std::io::stderr()),
            model,
        };
        Ok((label, decoding, opts))
    }
}

/// The machine line of the table: CPU model, cores, date.
fn machine() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|m| m.trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let date = std::process::Command::new("date")
        .arg("-u")
        .arg("+%Y-%m-%d")
        .output()
        .ok()
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_default();
    format!("{cpu}, {cores} threads, {date}")
}

pub fn run(o: &ReportOptions) -> Result<Vec<Row>> {
    let text = std::fs::read_to_string(&o.cases).with_context(|| format!("cannot read {}", o.cases.display()))?;
    let file: CaseFile = toml::from_str(&text).with_context(|| format!("{}", o.cases.display()))?;
    let lines_dir = o.out.join("results-lines");
    std::fs::create_dir_all(&lines_dir).with_context(|| format!("cannot create {}", lines_dir.display()))?;
    // Check every case before running any: a typo in the last one should not cost the first ones' time.
    let mut planned = Vec::new();
    for (k, case) in file.case.iter().enumerate() {
        let name = format!("{:02}.jsonl", k + 1);
        let (label, decoding, opts) = case.options(k + 1, lines_dir.join(&name))?;
        if o.only.as_deref().is_none_or(|t| label.contains(t)) {
            planned.push((label, decoding, opts, format!("results-lines/{name}")));
        }
    }
    let mut rows = Vec::new();
    for (label, decoding, opts, lines) in planned {
        eprintln!("report: {label} on {} ({decoding})", opts.data_label());
        let s: EvalSummary = crate::eval::run(&opts).with_context(|| format!("{label} on {}", opts.data_label()))?;
        rows.push(Row {
            label,
            dataset: stem(&opts.data[0]),
            decoding,
            instances: s.instances,
            mean_cost: s.mean_cost,
            mean_gap_pct: s.mean_gap_pct,
            mean_reference: s.mean_reference,
            seconds_per_instance: s.mean_time_s,
            lines,
        });
    }
    let title = file.title.unwrap_or_else(|| "Results".into());
    let command = format!("learner report {}", o.cases.display());
    let mut md = markdown(&title, &rows, &machine(), &command);
    md += &paper_layout(&rows, &file.paper);
    std::fs::write(o.out.join("results.md"), md)?;
    std::fs::write(o.out.join("results.csv"), csv(&rows))?;
    eprintln!(
        "report: wrote {} rows to {}/results.md and results.csv",
        rows.len(),
        o.out.display()
    );
    Ok(rows)
}

fn gap(g: Option<f64>) -> String {
    // An exact solver's gap is float noise around 0; print it as 0.000, not -0.000.
    g.map_or("-".into(), |g| format!("{:.3}", if g.abs() < 5e-4 { 0.0 } else { g }))
}

pub fn markdown(title: &str, rows: &[Row], machine: &str, command: &str) -> String {
    let mut s = format!("# {title}\n\nMeasured on {machine} by `{command}`.\n");
    s += "Gap: mean over instances of (cost - reference) / reference, against the `.ref.jsonl` beside each set. ";
    s += "Time: solver time per instance (a batch's wall time over its size for the model).\n\n";
    s += "| policy / solver | dataset | decoding | instances | objective | gap % | time per instance (s) |\n";
    s += "|---|---|---|---|---|---|---|\n";
    for r in rows {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {:.4} | {} | {:.5} |",
            r.label,
            r.dataset,
            r.decoding,
            r.instances,
            r.mean_cost,
            gap(r.mean_gap_pct),
            r.seconds_per_instance
        );
    }
    s
}

/// The decodings of the paper's table, in its column order.
const PAPER_DECODINGS: [&str; 3] = ["greedy", "greedy x8", "sample:1280"];

/// The table in the paper's layout: one row per class whose own policy
/// (`CAADRL CLASS` on `CLASS-v`) was measured, with the paper's published
/// mean cost, the references' mean, then per decoding the mean cost, gap
/// and time per instance. Empty when no row is a policy on its own class.
pub fn paper_layout(rows: &[Row], published: &[Published]) -> String {
    let mut classes: Vec<&str> = Vec::new();
    for r in rows {
        let class = r.dataset.strip_suffix("-v").unwrap_or(&r.dataset);
        if r.label == format!("CAADRL {class}") && !classes.contains(&class) {
            classes.push(class);
        }
    }
    if classes.is_empty() {
        return String::new();
    }
    let mut s = String::from("\n## In the paper's layout\n\n");
    s += "Each class's own policy on its set; paper: the mean cost the CAADRL paper published for the class \
          (- where it gives none); reference: the mean of the set's references. Per decoding: mean cost, gap %, \
          seconds per instance.\n\n";
    s += "| class | paper | reference |";
    for d in PAPER_DECODINGS {
        let _ = write!(s, " {d} | gap % | s |");
    }
    s += "\n|---|---|---|";
    s += &"---|---|---|".repeat(PAPER_DECODINGS.len());
    s += "\n";
    for class in classes {
        let dataset = format!("{class}-v");
        let own = |d: &str| {
            rows.iter()
                .find(|r| r.dataset == dataset && r.label == format!("CAADRL {class}") && r.decoding == d)
        };
        let paper = published
            .iter()
            .find(|p| p.dataset == dataset)
            .map_or("-".into(), |p| format!("{:.3}", p.cost));
        let reference = rows
            .iter()
            .filter(|r| r.dataset == dataset)
            .find_map(|r| r.mean_reference)
            .map_or("-".into(), |c| format!("{c:.4}"));
        let _ = write!(s, "| {class} | {paper} | {reference} |");
        for d in PAPER_DECODINGS {
            match own(d) {
                Some(r) => {
                    let _ = write!(
                        s,
                        " {:.4} | {} | {:.4} |",
                        r.mean_cost,
                        gap(r.mean_gap_pct),
                        r.seconds_per_instance
                    );
                }
                None => s += " - | - | - |",
            }
        }
        s += "\n";
    }
    s
}

pub fn csv(rows: &[Row]) -> String {
    let mut s =
        String::from("label,dataset,decoding,instances,mean_cost,mean_gap_percent,seconds_per_instance,lines\n");
    for r in rows {
        let _ = writeln!(
            s,
            "{},{},{},{},{},{},{},{}",
            r.label,
            r.dataset,
            r.decoding,
            r.instances,
            r.mean_cost,
            r.mean_gap_pct.map_or(String::new(), |g| g.to_string()),
            r.seconds_per_instance,
            r.lines
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(label: &str, dataset: &str, decoding: &str, cost: f64) -> Row {
        Row {
            label: label.into(),
            dataset: dataset.into(),
            decoding: decoding.into(),
            instances: 100,
            mean_cost: cost,
            mean_gap_pct: Some(1.0),
            mean_reference: Some(3.5),
            seconds_per_instance: 0.01,
            lines: String::new(),
        }
    }

    #[test]
    fn the_papers_layout_has_a_row_per_class_with_its_own_policy_only() {
        let rows = [
            row("heuristic", "pdp40-cluster-v", "-", 3.5),
            row("CAADRL pdp20-cluster", "pdp40-cluster-v", "greedy", 3.9),
            row("CAADRL pdp40-cluster", "pdp40-cluster-v", "greedy", 3.6),
            row("CAADRL pdp40-cluster", "pdp40-cluster-v", "sample:1280", 3.55),
            row("CAADRL pdp20-uniform", "pdp40-uniform-v", "greedy", 7.0),
        ];
        let published = [Published {
            dataset: "pdp40-cluster-v".into(),
            cost: 3.551,
        }];
        let t = paper_layout(&rows, &published);
        let lines: Vec<&str> = t.lines().filter(|l| l.starts_with("| pdp")).collect();
        assert_eq!(
            lines,
            vec!["| pdp40-cluster | 3.551 | 3.5000 | 3.6000 | 1.000 | 0.0100 | - | - | - | 3.5500 | 1.000 | 0.0100 |"],
            "{t}"
        );
        assert_eq!(paper_layout(&rows[..2], &published), "", "no class's own policy");
    }
}
