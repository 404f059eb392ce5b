//! `learner replay RUN.mcap`: a run log read back: at a glance, as CSV, or
//! retrained from its logged episodes to reproduce (or debug) the run
//! without actors.

use crate::config::ServeConfig;
use anyhow::{Context, Result, bail};
use policy::Backend;
use policy::sampling::ActorBatch;
use runlog::{Recovered, read};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use training::{Learner, Trajectories};
use transport::wire::batch_from_wire;

#[derive(Clone, Debug, clap::Args)]
pub struct ReplayOptions {
    /// The run's log (LOG_DIR/run.mcap), then the logs of its resumptions
    /// (run-from-step-N.mcap) in order; a truncated log is read to its last complete chunk.
    #[arg(value_name = "RUN.mcap", required = true, num_args = 1..)]
    pub logs: Vec<PathBuf>,
    /// Print the run at a glance: config, steps, episodes, rejections, actors,
    /// evaluations and the training curve as a table (what a bare `replay` does).
    #[arg(long)]
    pub summary: bool,
    /// Write metrics.csv and evals.csv into DIR.
    #[arg(long, value_name = "DIR")]
    pub csv: Option<PathBuf>,
    /// Write SVG figures into DIR: cost.svg (batch and validation cost per
    /// step), loss.svg, gap.svg (validation gap, with references) and
    /// route-step-N.svg (each evaluation's route of the first validation instance).
    #[arg(long, value_name = "DIR")]
    pub plot: Option<PathBuf>,
    /// Feed the logged episodes, in logged order, to a fresh learner with the
    /// logged config and seed, and compare its losses with the logged ones.
    #[arg(long)]
    pub retrain: bool,
    /// --retrain: the largest loss difference accepted.
    #[arg(long, default_value_t = 1e-5)]
    pub tolerance: f64,
    /// --retrain: the burn backend to retrain on (default: the run's own);
    /// another backend than the run's shows how far the two agree.
    #[arg(long, value_name = "NAME")]
    pub backend: Option<Backend>,
}

/// The run's configuration, from its `config` event.
pub fn config_of(r: &Recovered) -> Result<ServeConfig> {
    let e = r
        .events
        .iter()
        .find(|e| e.kind == "config")
        .context("the log has no config event (not written by `learner`?)")?;
    toml::from_str(&e.text).context("the log's config event")
}

/// The logs read in order, each resumption's continuing the last; and the
/// training time, summed over the learner invocations that wrote them.
pub fn read_logs(paths: &[PathBuf]) -> Result<(Recovered, f64)> {
    let mut all: Option<Recovered> = None;
    let mut seconds = 0.0;
    for p in paths {
        let r = read(p)?;
        seconds += r.metrics.last().map_or(0.0, |m| m.seconds);
        match &mut all {
            None => all = Some(r),
            Some(a) => {
                if let (Some(start), Some(last), Some(first)) = (a.metrics.first(), a.metrics.last(), r.metrics.first())
                {
                    if first.step > last.step + 1 {
                        bail!(
                            "{} starts at step {} but the logs before it end at step {}: a log is missing",
                            p.display(),
                            first.step,
                            last.step
                        );
                    }
                    if first.step <= start.step {
                        bail!(
                            "{} starts at step {}, not after the logs before it (from step {}): give the logs in order",
                            p.display(),
                            first.step,
                            start.step
                        );
                    }
                }
                a.append(r)
            }
        }
    }
    Ok((all.unwrap_or_default(), seconds))
}

pub fn summary(paths: &[PathBuf], r: &Recovered, seconds: f64) -> String {
    let mut s = String::new();
    let names: Vec<String> = paths.iter().map(|p| p.display().to_string()).collect();
    let _ = writeln!(s, "log        {} ({} messages)", names.join(" + "), r.messages);
    let _ = writeln!(
        s,
        "time       {seconds:.0} s of training (summed over the learner runs)"
    );
    let waited: f64 = r.metrics.iter().map(|m| m.waited_seconds).sum();
    if seconds > 0.0 {
        let _ = writeln!(
            s,
            "idle       {:.1} % of it waiting for trajectories",
            100.0 * waited / seconds
        );
    }
    if let Some(t) = &r.truncated {
        let _ = writeln!(s, "truncated  read up to the last complete chunk: {t}");
    }
    if let Ok(c) = config_of(r) {
        let schedule = if c.optim.lr_milestones.is_empty() {
            String::new()
        } else {
            format!(" (x {} from steps {:?})", c.optim.lr_gamma, c.optim.lr_milestones)
        };
        let _ = writeln!(
            s,
            "run        `{}`: {}, batch {}, max staleness {}, seed {}, lr {}{schedule}",
            c.run, c.problem, c.batch_size, c.max_staleness, c.seed, c.optim.lr
        );
    }
    let (first, last) = (r.metrics.first(), r.metrics.last());
    if let (Some(f), Some(l)) = (first, last) {
        let _ = writeln!(s, "steps      {} to {} ({} logged)", f.step, l.step, r.metrics.len());
    }
    let trajectories: usize = r
        .episodes
        .iter()
        .filter_map(|e| e.batch.as_ref())
        .map(|b| b.rollouts.len())
        .sum();
    let _ = writeln!(
        s,
        "episodes   {} batches, {trajectories} trajectories",
        r.episodes.len()
    );
    let mut reasons: std::collections::BTreeMap<&str, usize> = Default::default();
    for e in r.events.iter().filter(|e| e.kind == "rejected") {
        *reasons.entry(e.reason.as_str()).or_default() += 1;
    }
    let _ = writeln!(s, "rejected   {reasons:?} (batches)");
    // One finished event per learner invocation (a resumed run has several).
    for a in r.events.iter().filter_map(|e| e.accounting.as_ref()) {
        let rejected: u64 = a.rejected.values().sum();
        let holds = a.received == a.trained + a.dropped_stale + rejected + a.dropped_at_shutdown;
        let _ = writeln!(
            s,
            "accounting received {} = trained {} + stale {} + rejected {rejected} {:?} + dropped at shutdown {} ({})",
            a.received,
            a.trained,
            a.dropped_stale,
            a.rejected,
            a.dropped_at_shutdown,
            if holds { "holds" } else { "DOES NOT HOLD" }
        );
        let refused: std::collections::BTreeMap<&String, &u64> =
            a.refused_messages.iter().filter(|r| *r.1 > 0).collect();
        if !refused.is_empty() {
            let _ = writeln!(s, "refused    {refused:?} (messages, outside the identity)");
        }
    }
    let joined: Vec<u32> = r
        .events
        .iter()
        .filter(|e| e.kind == "actor_joined")
        .map(|e| e.actor_id)
        .collect();
    let _ = writeln!(s, "actors     {joined:?}");
    if !r.evals.is_empty() {
        let _ = writeln!(
            s,
            "\n| step | dataset | mean cost | gap % | s/instance |\n|---|---|---|---|---|"
        );
        for e in &r.evals {
            let _ = writeln!(
                s,
                "| {} | {} | {:.4} | {:.3} | {:.4} |",
                e.step, e.dataset, e.mean_cost, e.mean_gap_percent, e.seconds_per_instance
            );
        }
    }
    if !r.metrics.is_empty() {
        let _ = writeln!(
            s,
            "\n| step | loss | mean cost | best cost | instances/s | staleness | rejected | stale |\n|---|---|---|---|---|---|---|---|"
        );
        let every = r.metrics.len().div_ceil(20).max(1);
        for (k, m) in r.metrics.iter().enumerate() {
            if k % every == 0 || k + 1 == r.metrics.len() {
                let _ = writeln!(
                    s,
                    "| {} | {:+.5} | {:.4} | {:.4} | {:.1} | {:.2} | {} | {} |",
                    m.step,
                    m.loss,
                    m.mean_cost,
                    m.best_cost,
                    m.instances_per_s,
                    m.staleness,
                    m.rejected,
                    m.dropped_stale
                );
            }
        }
    }
    s
}

pub fn write_csv(dir: &Path, r: &Recovered) -> Result<()> {
    std::fs::create_dir_all(dir)?;
    let mut m = String::from(
        "step,version,loss,mean_cost,best_cost,instances_per_s,staleness,rejected,dropped_stale,mean_p_stay,mean_importance_weight,seconds,waited_seconds\n",
    );
    for x in &r.metrics {
        let _ = writeln!(
            m,
            "{},{},{},{},{},{},{},{},{},{},{},{},{}",
            x.step,
            x.version,
            x.loss,
            x.mean_cost,
            x.best_cost,
            x.instances_per_s,
            x.staleness,
            x.rejected,
            x.dropped_stale,
            x.mean_p_stay,
            x.mean_importance_weight,
            x.seconds,
            x.waited_seconds
        );
    }
    std::fs::write(dir.join("metrics.csv"), m)?;
    let mut e = String::from("step,dataset,decoding,instances,mean_cost,mean_gap_percent,seconds_per_instance\n");
    for x in &r.evals {
        let _ = writeln!(
            e,
            "{},{},{},{},{},{},{}",
            x.step, x.dataset, x.decoding, x.instances, x.mean_cost, x.mean_gap_percent, x.seconds_per_instance
        );
    }
    std::fs::write(dir.join("evals.csv"), e)?;
    Ok(())
}

/// Writes the run's figures into `dir` and returns their paths.
pub fn write_plots(dir: &Path, r: &Recovered) -> Result<Vec<PathBuf>> {
    use crate::plot::{self, Series};
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut written = Vec::new();
    let mut put = |name: String, svg: Option<String>| -> Result<()> {
        if let Some(svg) = svg {
            let path = dir.join(name);
            std::fs::write(&path, svg).with_context(|| format!("writing {}", path.display()))?;
            written.push(path);
        }
        Ok(())
    };
    let curve = |f: fn(&proto::v1::TrainMetrics) -> f64| r.metrics.iter().map(|m| (m.step as f64, f(m))).collect();
    let val: Vec<(f64, f64)> = r.evals.iter().map(|e| (e.step as f64, e.mean_cost)).collect();
    let gap: Vec<(f64, f64)> = r.evals.iter().map(|e| (e.step as f64, e.mean_gap_percent)).collect();
    let run = config_of(r)
        .map(|c| format!("{} ({})", c.run, c.problem))
        .unwrap_or_default();
    put(
        "cost.svg".into(),
        plot::line_chart(
            &format!("{run}: tour cost"),
            "learner step",
            "mean tour length",
            &[
                Series {
                    name: "batch mean",
                    color: plot::BLUE,
                    points: curve(|m| m.mean_cost),
                    dots: false,
                },
                Series {
                    name: "batch best",
                    color: plot::ORANGE,
                    points: curve(|m| m.best_cost),
                    dots: false,
                },
                Series {
                    name: "validation (greedy)",
                    color: plot::GREEN,
                    points: val,
                    dots: true,
                },
            ],
        ),
    )?;
    put(
        "loss.svg".into(),
        plot::line_chart(
            &format!("{run}: POMO loss"),
            "learner step",
            "loss",
            &[Series {
                name: "loss",
                color: plot::RED,
                points: curve(|m| m.loss),
                dots: false,
            }],
        ),
    )?;
    put(
        "gap.svg".into(),
        plot::line_chart(
            &format!("{run}: validation gap to the reference"),
            "learner step",
            "mean gap %",
            &[Series {
                name: "greedy, multi-start",
                color: plot::GREEN,
                points: gap,
                dots: true,
            }],
        ),
    )?;
    for e in &r.evals {
        let Some(route) = &e.route else { continue };
        let coords: Vec<(f64, f64)> = route.coords.chunks_exact(2).map(|c| (c[0], c[1])).collect();
        let tour: Vec<usize> = route.tour.iter().map(|&v| v as usize).collect();
        let title = match runlog::scene::gap_percent(route) {
            Some(g) => format!(
                "{} at step {}: cost {:.4}, gap {g:.2} %",
                route.instance, e.step, route.cost
            ),
            None => format!("{} at step {}: cost {:.4}", route.instance, e.step, route.cost),
        };
        put(
            format!("route-step-{:06}.svg", e.step),
            Some(plot::route(&title, &coords, &tour, plot::RouteStyle::default())),
        )?;
    }
    Ok(written)
}

/// Retrains from the logged episodes on `backend` (default: the run's);
/// returns the largest loss difference.
pub fn retrain(r: &Recovered, tolerance: f64, backend: Option<Backend>) -> Result<f64> {
    let cfg = config_of(r)?;
    if r.metrics.first().is_none_or(|m| m.step != 1) {
        bail!("--retrain needs a log that starts at step 1 (this one continues a resumed run)");
    }
    if cfg.episode_sampling < 1.0 {
        bail!(
            "--retrain needs every episode; this run logged a share of {} (--episode-sampling 1)",
            cfg.episode_sampling
        );
    }
    let device = backend
        .unwrap_or(cfg.backend)
        .device()
        .map_err(anyhow::Error::msg)
        .context("--backend")?;
    let mut learner = Learner::new(&cfg.model, cfg.optim.clone(), cfg.seed, &device);
    let mut worst = 0.0f64;
    for m in &r.metrics {
        let batches: Vec<ActorBatch> = r
            .episodes
            .iter()
            .filter(|e| e.step == m.step)
            .filter_map(|e| e.batch.as_ref())
            .map(|b| batch_from_wire(b).map_err(|e| anyhow::anyhow!("step {}: a logged batch: {e}", m.step)))
            .collect::<Result<_>>()?;
        if batches.is_empty() {
            bail!("step {}: no episodes logged (the log was cut before them?)", m.step);
        }
        let stats = learner.train_step(&Trajectories::from_actor_batches(&batches));
        let diff = (stats.loss - m.loss).abs();
        worst = worst.max(diff);
        if diff > tolerance {
            bail!(
                "diverges at step {}: retrained loss {} vs logged {} (difference {diff:.3e} > {tolerance:e})",
                m.step,
                stats.loss,
                m.loss
            );
        }
    }
    Ok(worst)
}

pub fn run(o: &ReplayOptions) -> Result<()> {
    let (r, seconds) = read_logs(&o.logs)?;
    if o.summary || (o.csv.is_none() && o.plot.is_none() && !o.retrain) {
        println!("{}", summary(&o.logs, &r, seconds));
    } else {
        let state = r
            .truncated
            .as_deref()
            .map_or("complete".to_string(), |t| format!("truncated: {t}"));
        println!(
            "{} log(s): {} messages, {} steps ({state})",
            o.logs.len(),
            r.messages,
            r.metrics.len()
        );
    }
    if let Some(dir) = &o.plot {
        let files = write_plots(dir, &r)?;
        println!("wrote {} figures into {}", files.len(), dir.display());
    }
    if let Some(dir) = &o.csv {
        write_csv(dir, &r)?;
        println!("wrote {}/metrics.csv and evals.csv", dir.display());
    }
    if o.retrain {
        let worst = retrain(&r, o.tolerance, o.backend)?;
        println!(
            "retrained {} steps from the logged episodes: losses match the log (largest difference {worst:.2e})",
            r.metrics.len()
        );
    }
    Ok(())
}
