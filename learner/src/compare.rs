//! `learner compare`: several runs side by side (an ablation, two seeds, two
//! staleness settings): their training curves in one figure each, and a
//! Markdown table of where each run ended.
//!
//! Each run is `LABEL=LOG[,LOG...]`: a run's log followed by the logs of
//! its resumptions, as `learner replay` takes them.

use crate::plot::{self, Series};
use crate::replay::{config_of, read_logs};
use anyhow::{Context, Result, bail};
use std::fmt::Write as _;
use std::path::PathBuf;

#[derive(Clone, Debug, clap::Args)]
pub struct CompareOptions {
    /// The runs, each LABEL=RUN.mcap[,run-from-step-N.mcap...].
    #[arg(value_name = "LABEL=LOGS", required = true, num_args = 1..)]
    pub runs: Vec<String>,
    /// Write cost.svg (batch mean cost, smoothed) and gap.svg (validation
    /// gap) into DIR, one line per run.
    #[arg(long, value_name = "DIR")]
    pub plot: Option<PathBuf>,
    /// Batch costs are averaged over this many steps before plotting.
    #[arg(long, default_value_t = 25)]
    pub smooth: usize,
}

/// One run, read.
struct Run {
    label: String,
    steps: u64,
    seconds: f64,
    /// Moving average of the batch mean cost, per step.
    cost: Vec<(f64, f64)>,
    /// (step, validation mean cost, gap %) at every evaluation.
    evals: Vec<(u64, f64, f64)>,
}

pub fn run(o: &CompareOptions) -> Result<String> {
    if o.runs.len() > COLORS.len() {
        bail!("at most {} runs in one comparison (got {})", COLORS.len(), o.runs.len());
    }
    let runs = o
        .runs
        .iter()
        .map(|r| read_run(r, o.smooth.max(1)))
        .collect::<Result<Vec<_>>>()?;
    let mut table = String::from(
        "| run | steps | training time (s) | final batch cost | validation cost (greedy) | gap % | best gap % (step) |\n\
         |---|---|---|---|---|---|---|\n",
    );
    for r in &runs {
        let last = r.evals.last();
        let best = r.evals.iter().min_by(|a, b| a.2.total_cmp(&b.2));
        let _ = writeln!(
            table,
            "| {} | {} | {:.0} | {} | {} | {} | {} |",
            r.label,
            r.steps,
            r.seconds,
            r.cost.last().map_or("-".into(), |c| format!("{:.4}", c.1)),
            last.map_or("-".into(), |e| format!("{:.4}", e.1)),
            last.map_or("-".into(), |e| format!("{:.3}", e.2)),
            best.map_or("-".into(), |e| format!("{:.3} ({})", e.2, e.0)),
        );
    }
    if let Some(dir) = &o.plot {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let series = |points: &dyn Fn(&Run) -> Vec<(f64, f64)>, dots: bool| -> Vec<Series> {
            runs.iter()
                .zip(COLORS)
                .map(|(r, color)| Series {
                    name: &r.label,
                    color,
                    points: points(r),
                    dots,
                })
                .collect()
        };
        let figures = [
            (
                "cost.svg",
                format!("batch mean tour cost ({}-step moving average)", o.smooth.max(1)),
                "mean tour length",
                series(&|r| r.cost.clone(), false),
            ),
            (
                "gap.svg",
                "validation gap to the references (greedy multi-start)".to_string(),
                "gap %",
                series(&|r| r.evals.iter().map(|e| (e.0 as f64, e.2)).collect(), true),
            ),
        ];
        for (name, title, y, s) in figures {
            if let Some(svg) = plot::line_chart(&title, "learner step", y, &s) {
                let path = dir.join(name);
                std::fs::write(&path, svg).with_context(|| format!("writing {}", path.display()))?;
            }
        }
    }
    Ok(table)
}

const COLORS: [plotters::style::RGBColor; 5] = [plot::BLUE, plot::ORANGE, plot::GREEN, plot::RED, plot::GREY];

fn read_run(spec: &str, window: usize) -> Result<Run> {
    let (label, logs) = spec
        .split_once('=')
        .with_context(|| format!("`{spec}`: give a run as LABEL=RUN.mcap[,RUN-FROM-STEP-N.mcap...]"))?;
    let logs: Vec<PathBuf> = logs.split(',').map(PathBuf::from).collect();
    let (r, seconds) = read_logs(&logs).with_context(|| format!("run `{label}`"))?;
    config_of(&r).with_context(|| format!("run `{label}`"))?;
    let costs: Vec<f64> = r.metrics.iter().map(|m| m.mean_cost).collect();
    let cost = r
        .metrics
        .iter()
        .enumerate()
        .map(|(k, m)| {
            let from = (k + 1).saturating_sub(window);
            let w = &costs[from..=k];
            (m.step as f64, w.iter().sum::<f64>() / w.len() as f64)
        })
        .collect();
    Ok(Run {
        label: label.to_string(),
        steps: r.metrics.last().map_or(0, |m| m.step),
        seconds,
        cost,
        evals: r
            .evals
            .iter()
            .map(|e| (e.step, e.mean_cost, e.mean_gap_percent))
            .collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::v1;
    use runlog::RunLog;

    /// A log of `steps` steps whose batch cost is `cost(step)`, validated every 10 steps.
    fn log(dir: &std::path::Path, name: &str, steps: u64, cost: impl Fn(u64) -> f64) -> String {
        let path = dir.join(name);
        let mut log = RunLog::create(&path).unwrap();
        let config = toml::to_string(&crate::config::ServeConfig::default()).unwrap();
        log.event(&v1::RunEvent {
            kind: "config".into(),
            text: config,
            ..Default::default()
        })
        .unwrap();
        for step in 1..=steps {
            log.metrics(&v1::TrainMetrics {
                step,
                version: step,
                mean_cost: cost(step),
                seconds: step as f64 * 0.5,
                ..Default::default()
            })
            .unwrap();
            if step % 10 == 0 {
                log.eval(&v1::EvalResult {
                    step,
                    mean_cost: cost(step),
                    mean_gap_percent: 100.0 * (cost(step) - 1.0),
                    ..Default::default()
                })
                .unwrap();
            }
            log.end_step().unwrap();
        }
        log.finish().unwrap();
        path.display().to_string()
    }

    #[test]
    fn each_run_gets_its_row_and_line() {
        let dir = tempfile::tempdir().unwrap();
        let a = log(dir.path(), "a.mcap", 30, |s| 2.0 - s as f64 / 100.0);
        let b = log(dir.path(), "b.mcap", 20, |s| 1.5 + (s % 2) as f64 * 0.1);
        let out = dir.path().join("plots");
        let table = run(&CompareOptions {
            runs: vec![format!("falling={a}"), format!("flat={b}")],
            plot: Some(out.clone()),
            smooth: 4,
        })
        .unwrap();
        let rows: Vec<&str> = table.lines().skip(2).collect();
        // Steps, the time of the last step, the mean of the last 4 costs,
        // the last validation and the best one.
        assert_eq!(
            rows[0],
            "| falling | 30 | 15 | 1.7150 | 1.7000 | 70.000 | 70.000 (30) |"
        );
        assert_eq!(rows[1], "| flat | 20 | 10 | 1.5500 | 1.5000 | 50.000 | 50.000 (10) |");
        let svg = std::fs::read_to_string(out.join("gap.svg")).unwrap();
        assert!(svg.contains("falling") && svg.contains("flat"));
        assert!(
            run(&CompareOptions {
                runs: vec![a.clone()],
                plot: None,
                smooth: 4
            })
            .unwrap_err()
            .to_string()
            .contains("LABEL=RUN.mcap")
        );
    }
}
